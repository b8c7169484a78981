"""Real ngspice (Debian's libngspice0) through PySpice's shared-library interface, stepped one macro step at a time.

The transducer sits in the netlist as a voltage q/C(t) whose charge q is the integral of its own current:

    Vsense t tx DC 0             (the transducer's current)
    Bt tx 0 V = v(qt)/v(ccap)     (its voltage: charge over capacitance)
    Fq 0 qt Vsense 1              (the current charges an integrator ...)
    Cq qt 0 1n                    (... so that v(qt) = q / 1 nF)
    Rq qt 0 1e20                  (a DC path that leaks nothing measurable)
    Vcap ccap 0 external          (the capacitance in nF, from the FMU)

This charge form conserves charge exactly in open circuit, whatever the capacitance does (the plain capacitance
form, I = C dV/dt, loses it), and, unlike ngspice's behavioural charge capacitor ``Q='...'``, it does not fail
with "timestep too small" next to diodes at zero bias, which the harvesting circuit has. Time-dependent sources
are external too, driven by Python functions of absolute time.

Two ways to step it. ``Circuit.running`` (the master's implicit and explicit couplings): one transient for the
whole run, stopped at each macro time and resumed in the foreground (a breakpoint and ``stop when``, about 5 us a
command), never restarted; the transducer's capacitance is then a law in its own charge whose coefficients the
master sets at every stop with ``alter`` (``RunningTransient``), so that ngspice closes the electrical loop
itself. ``Circuit.step`` (the ``-restart`` couplings, the scheme before): each macro step a fresh transient from
the saved state (``.ic`` on the charge integrator and on every other node that carries charge), so a step can be
run again with another capacitance path, which lets the master iterate although ngspice itself cannot roll back;
over a step the capacitance follows the straight line between its values at the two ends, and the callback is a
pure function of time, as ngspice requires (it is called at rejected time points too). A restarted step costs
about 1-4 ms; a running one 0.3-1 ms, most of it ngspice's own time points (20 or more a step: its maximum step
is h/20, and its truncation-error control at reltol 1e-9, trtol 0.1 asks for about that).

ngspice is a process-wide singleton (PySpice ``new_instance``); one circuit at a time.
"""
import functools
import logging
import math
import os
import re
import time
from pathlib import Path

import numpy as np

from .netlist import CircuitError, NetlistError, check_interface, load_netlist, param_pairs as _param_pairs

LIBRARY_CANDIDATES = ("/usr/lib/x86_64-linux-gnu/libngspice.so.0", "/usr/lib/aarch64-linux-gnu/libngspice.so.0",
                      "/usr/lib/libngspice.so.0")


_ENGINE = None
_VALIDATED = set()


def _check():
    """Child process of ``Circuit._validate``: load the netlist from stdin, print {"ok", "messages"} as JSON."""
    import json
    import sys

    text = sys.stdin.read()
    ng = engine()
    try:
        ng.load_circuit(text)
        ok = True
    except Exception:
        ok = False
    # ngspice reports most errors in the netlist ("Error on line ...", "unknown parameter", an unknown model) on its
    # stderr and loads the circuit all the same; any of them is a rejection
    msgs = [m for m in ng.messages if m.startswith("stderr")]
    print(json.dumps({"ok": ok and not msgs, "messages": msgs}))


def engine():
    """The process's ngspice, loaded once."""
    global _ENGINE
    if _ENGINE is not None:
        return _ENGINE
    if "NGSPICE_LIBRARY_PATH" not in os.environ:
        for cand in LIBRARY_CANDIDATES:
            if os.path.exists(cand):
                os.environ["NGSPICE_LIBRARY_PATH"] = cand
                break
        else:
            raise CircuitError("libngspice not found (install Debian's libngspice0, or set NGSPICE_LIBRARY_PATH)")
    logging.getLogger("PySpice").setLevel(logging.ERROR)
    from PySpice.Spice.NgSpice.Shared import NgSpiceShared

    class _Engine(NgSpiceShared):
        externals = {}
        t_offset = 0.0
        messages = []

        def get_vsrc_data(self, voltage, time, node, ngspice_id):
            fn = self.externals.get(node.lower())
            voltage[0] = fn(self.t_offset + time) if fn is not None else 0.0
            return 0

        def send_char(self, message, ngspice_id):
            self.messages.append(message)
            del self.messages[:-200]
            return 0

    _ENGINE = _start(_Engine)
    _lean_source_callback(_ENGINE)
    return _ENGINE


def _start(cls):
    """Start the shared library away from every file a user might not have chosen to run. At start-up ngspice
    sources ``spinit`` (from its scripts folder) and then ``.spiceinit`` from the current folder, or else from the
    home folder: command files whose ``shell`` runs any program, and one of them could sit in the scenario's folder
    if a user runs detube from there. So the start-up happens in an empty private folder that is also HOME, with
    ``SPICE_SCRIPTS`` pointing at it and an ``spinit`` there that does nothing: no user file is read, and
    ngspice's "Note: can't find the initialization file spinit." (Debian's libngspice0 ships no spinit; it would
    only load XSPICE code models, which detube does not use) is not printed. The folder is removed afterwards.
    (Newer ngspice has ngSpice_nospiceinit() for this; Debian's libngspice0 39 does not export it.) os.chdir is
    process-wide: this runs once, when the engine is first needed."""
    import shutil
    import tempfile

    saved_env = {k: os.environ.get(k) for k in ("HOME", "SPICE_SCRIPTS")}
    cwd = os.getcwd()
    empty = tempfile.mkdtemp(prefix="detube-ngspice-")
    try:
        with open(os.path.join(empty, "spinit"), "w") as fh:
            fh.write("* detube: nothing to initialise\n")
        os.environ["HOME"] = os.environ["SPICE_SCRIPTS"] = empty
        os.chdir(empty)
        return cls.new_instance(send_data=False)
    finally:
        os.chdir(cwd)
        for k, v in saved_env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        shutil.rmtree(empty, ignore_errors=True)


def _lean_source_callback(ng):
    """Register a leaner external-source callback than PySpice's (which decodes the source's name at every call):
    ngspice calls it once per Newton iteration of every time point, rejected ones included, so over a run it is
    called hundreds of thousands of times. The functions are looked up by the address of the name ngspice passes
    (fixed per source instance), decoded once. Same contract as ``get_vsrc_data``: a value of the source at
    ``t_offset + time``, 0 for a source without a function."""
    from PySpice.Spice.NgSpice.Shared import ffi

    by_address = {}

    def callback(voltage, time, node, ngspice_id, user_data):
        entry = by_address.get(node)        # a cffi pointer hashes by its address
        if entry is None or entry[0] is not ng.externals:
            entry = (ng.externals, ng.externals.get(ffi.string(node).decode("utf8", "replace").lower()))
            by_address[node] = entry
        fn = entry[1]
        voltage[0] = fn(ng.t_offset + time) if fn is not None else 0.0
        return 0

    ng._lean_vsrc_c = ffi.callback("int (double *, double, char *, int, void *)", callback)
    rc = ng._ngspice_shared.ngSpice_Init_Sync(ng._lean_vsrc_c, ng._get_isrc_data_c, ffi.NULL, ng._ngspice_id,
                                              ng._self_c)
    if rc:
        raise CircuitError(f"ngspice refused the source callback (ngSpice_Init_Sync returned {rc})")


@functools.lru_cache(maxsize=None)
def _ngspice_identity():
    """Which ngspice checks a netlist: the shared library's path, size and time (a new ngspice checks again)."""
    import ctypes.util

    name = ctypes.util.find_library("ngspice") or "libngspice.so.0"
    for folder in ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib", "/usr/local/lib"):
        path = Path(folder) / name
        if path.exists():
            st = path.resolve().stat()
            return f"{path.resolve()} {st.st_size} {st.st_mtime_ns}"
    return name


def _validated_stamp(key):
    """The file that records that ngspice accepted the netlist text of ``key``."""
    from ..paths import cache_root

    return cache_root() / "ngspice-accepted" / key


class Circuit:
    """A netlist from ``circuits/`` with the transducer between ``node`` and ground.

    ``params``: SPICE ``.param`` values (SI floats); ``sources``: {source name: function of time}; ``initial``:
    {node: voltage} at t = 0 (the transducer node's initial voltage sets its initial charge, see ``start``).
    ``capacitor_nodes``: the nodes whose voltage is saved between steps (every node with a capacitor to it); the
    transducer's charge integrator ``qt`` is saved too.
    """

    def __init__(self, netlist, params=None, sources=None, initial=None, transducer_node="t",
                 capacitor_nodes=None, reltol=1e-9, points_per_step=20, roots=None):
        # the text check first (netlist.py): only a checked text, with its includes in place, reaches ngspice.
        # ``roots``: the folders the netlist and its includes may come from (default: its own and circuits/)
        self.path = Path(netlist)
        checked = load_netlist(self.path, roots=roots)
        self.text = checked.text
        self.files = checked.files
        self.params = dict(params or {})
        self.sources = {k.lower(): v for k, v in (sources or {}).items()}
        self.node = str(transducer_node).lower()
        nodes = [str(n).lower() for n in (capacitor_nodes or [transducer_node])]
        check_interface(checked, self.params, self.sources, self.node, nodes, initial or {})
        self.cap_nodes = [n for n in nodes if n != self.node] + ["qt"]
        self.state = {n: 0.0 for n in self.cap_nodes}
        self.initial_voltage = 0.0
        self._complete = False
        for n, v in (initial or {}).items():
            n = str(n).lower()
            if n == self.node:
                self.initial_voltage = float(v)
            else:
                self.state[n] = float(v)
        self.reltol = reltol
        self.points = points_per_step
        self.busy_s = 0.0   # wall time in ngspice (steps, advances, law changes): the benchmark's split
        self._validate()

    def _validate(self):
        """Parse the netlist once in a separate process first: a netlist that ngspice rejects leaves the shared
        library unusable for the rest of the process ("cannot recover and awaits to be detached"), which would
        take every later circuit of the host down with it."""
        import hashlib
        import json
        import subprocess
        import sys

        text = self._netlist(self.state)
        key = hashlib.sha256((_ngspice_identity() + "\n" + text).encode()).hexdigest()
        # a text this ngspice accepted once is accepted again: remembered in the process and on disk, so that a
        # run of a known circuit starts no child process (most of a short scenario's set-up otherwise)
        stamp = _validated_stamp(key)
        if key in _VALIDATED or stamp.exists():
            return
        p = subprocess.run([sys.executable, "-c", "from detube.cosim.ngspice import _check; _check()"],
                           input=text, capture_output=True, text=True, timeout=120,
                           env=dict(os.environ, PYTHONPATH=os.pathsep.join(
                               [str(Path(__file__).resolve().parents[2]), os.environ.get("PYTHONPATH", "")])))
        try:
            verdict = json.loads(p.stdout.strip().splitlines()[-1])
        except (ValueError, IndexError):
            raise CircuitError(f"netlist {self.path}: the ngspice check failed to run: {p.stderr[-500:]}") from None
        if not verdict["ok"]:
            raise NetlistError(f"ngspice rejects netlist {self.path}: " + " | ".join(verdict["messages"][-6:]))
        _VALIDATED.add(key)
        try:
            stamp.parent.mkdir(parents=True, exist_ok=True)
            stamp.touch()
        except OSError:
            pass  # a cache that cannot be written costs only the check next time

    def _netlist(self, state):
        lines = []
        for ln in self.text.splitlines():
            pairs = _param_pairs(ln)
            if pairs:
                ln = ".param " + " ".join(f"{k}={float(self.params[k])!r}" if k in self.params else f"{k}={v}"
                                          for k, v in pairs)
            if ln.strip().lower() == ".end":
                continue
            lines.append(ln)
        ics = " ".join(f"v({n})={float(v)!r}" for n, v in state.items())
        lines.append(f".ic {ics}")
        # trtol=0.1 tightens the truncation-error control: about 3e-7 relative on RC charging (tests/test_circuits).
        # Right after the title, before the netlist's own cards: ngspice applies .options in order, so an option
        # that a netlist sets for itself (self-priming.cir's abstol) wins over the host's default
        lines.insert(1, f".options reltol={self.reltol:g} abstol=1e-15 vntol=1e-9 trtol=0.1 method=gear")
        lines.append(".end")
        return "\n".join(lines) + "\n"

    def start(self, c0):
        """Set the transducer's initial charge from its initial voltage and capacitance c0 [F]."""
        self.state["qt"] = c0 * self.initial_voltage * 1e9
        self._complete = False

    @property
    def charge(self):
        return self.state["qt"] * 1e-9

    def step(self, t0, h, c0, c1, state=None):
        """Run [t0, t0 + h] from ``state`` (default: the saved one) with the transducer's capacitance going
        linearly from c0 to c1 [F]. Returns a dict: ``state`` (node voltages at the end), ``v`` (transducer voltage
        at the end), ``q`` (its charge), ``w_el`` (int v dq over the step: electrical energy into the transducer),
        ``t``, ``vt``, ``qt`` (the ngspice time points). Does not change the saved state (``accept`` does)."""
        start = time.perf_counter()
        try:
            return self._step(t0, h, c0, c1, state)
        finally:
            self.busy_s += time.perf_counter() - start

    def _step(self, t0, h, c0, c1, state=None):
        ng = engine()
        state = dict(self.state if state is None else state)
        cn0, cn1 = c0 * 1e9, c1 * 1e9

        def cap(t, t0=t0, h=h):
            s = (t - t0) / h
            return cn0 + (cn1 - cn0) * min(max(s, 0.0), 1.0)

        ng.externals = dict(self.sources)
        ng.externals["vcap"] = cap
        ng.t_offset = t0
        net = self._netlist(state)
        try:
            ng.load_circuit(net)
        except Exception as e:
            raise CircuitError(f"ngspice rejected netlist {self.path}: {e}; last messages: "
                               f"{' | '.join(ng.messages[-5:])}") from None
        dt = h / self.points
        try:
            # from a full saved state: uic (no operating point, the state is the initial solution); the first step
            # of a run knows only the charge-carrying nodes: an operating point under those .ic
            uic = " uic" if self._complete else ""
            ng.exec_command(f"tran {dt:.12g} {h:.12g} 0 {dt:.12g}{uic}")
            plot = ng.plot(None, ng.last_plot)
            # copies: the vectors live in ngspice's memory, freed by "destroy all" below
            t = np.array(plot["time"]._data, dtype=float)
            nodes = {n: np.array(v._data, dtype=float) for n, v in plot.items()
                     if n != "time" and "#" not in n}
        except Exception as e:
            raise CircuitError(f"ngspice transient failed for {self.path} at t = {t0:.6g} s: {e}; last messages: "
                               f"{' | '.join(ng.messages[-5:])}") from None
        finally:
            # drop the plot and the circuit: ngspice keeps every one, and the cost of each command grows with
            # their number (about 4 times over 600 steps when nothing is dropped)
            for cmd in ("destroy all", "remcirc"):
                try:
                    ng.exec_command(cmd)
                except Exception:
                    pass
        if t.size < 2 or not math.isclose(t[-1], h, rel_tol=1e-6):
            raise CircuitError(f"ngspice stopped early for {self.path} at t = {t0 + (t[-1] if t.size else 0):.6g} s; "
                               f"last messages: {' | '.join(ng.messages[-5:])}")
        if self.node not in nodes or "qt" not in nodes:
            raise CircuitError(f"ngspice returned no voltage of node {self.node!r} for {self.path} "
                               f"(nodes: {sorted(nodes)})")
        vt = nodes[self.node]
        qt = 1e-9 * nodes["qt"]
        w = float(np.sum(0.5 * (vt[1:] + vt[:-1]) * np.diff(qt)))
        # every node's voltage is saved, the driven ones too: with uic the next step starts from exactly this
        # consistent state (a node left out starts at 0 V: next to a diode, or under Bt's division by v(ccap), that
        # stalls ngspice)
        end = {n: float(v[-1]) for n, v in nodes.items()}
        if not all(math.isfinite(x) for x in end.values()):
            raise CircuitError(f"ngspice returned a non-finite node voltage for {self.path} at t = {t0 + h:.6g} s")
        return {"state": end, "v": float(vt[-1]), "q": float(qt[-1]), "w_el": w, "t": t0 + t, "vt": vt, "qt": qt}

    def accept(self, result):
        self.state = dict(result["state"])
        self._complete = True

    def running(self, t_end, h, c0):
        """Start one transient for a whole run from the present state, the transducer at capacitance c0 [F]: a
        ``RunningTransient`` (stepped by its ``advance``), instead of a fresh transient per ``step``."""
        return RunningTransient(self, t_end, h, c0)


class RunningTransient:
    """One ngspice transient of a ``Circuit``, advanced in the foreground from stop to stop (``advance``) and never
    restarted: ngspice cannot go back, so whatever the master iterates it iterates outside ngspice, and the
    transducer's inputs for the time after the present stop may be changed at every stop.

    The transducer's capacitance is a law in its own charge, ``C = a(t) + d(t) q``, a and d linear in time between
    two stops (``law``): ``Vcap`` of the netlist becomes ``Bcap ccap 0 V = v(capa) + v(capb)*time + (v(capd) +
    v(cape)*time)*v(qt)`` with four DC sources that ``alter`` sets at each stop (5 us each; an external source
    would cost a Python callback at every Newton iteration of every time point). With d = 0 it is the
    prescribed capacitance of the restarted steps; with the tube's slope dC/dq at a solved state ngspice closes
    the electrical loop itself, at each of its time points, around that state.

    ``advance(T)`` runs to T (a breakpoint and a stop) and returns the transducer's charge, its current and the
    current's slope there, the charge-carrying nodes' voltages and the electrical work int v dq since the last
    stop (trapezoidal over ngspice's own time points, as ``Circuit.step``). The analysis' stop time lies beyond
    the run (``resume`` on a finished analysis would restart from zero). When ngspice stops short of T or returns
    a non-finite voltage, ``CircuitError`` names the netlist and the time; ``close`` frees the circuit."""

    def __init__(self, circuit, t_end, h, c0):
        self.c = circuit
        ng = engine()
        self.ng, self.lib = ng, ng._ngspice_shared
        self.k_law = [c0 * 1e9, 0.0, 0.0, 0.0]
        ng.externals = dict(circuit.sources)
        ng.t_offset = 0.0
        law = ("Bcap ccap 0 V = v(capa) + v(capb)*time + (v(capd) + v(cape)*time)*v(qt)\n"
               + "\n".join(f"Vcap{x} cap{x} 0 DC {v!r}" for x, v in zip("abde", self.k_law)))
        text = re.sub(r"^\s*vcap\s+ccap\s+0\s+external\s*$", law, circuit._netlist(circuit.state), count=1,
                      flags=re.M | re.I)
        self.dt = h / circuit.points
        try:
            ng.load_circuit(text)
        except Exception as e:
            raise CircuitError(f"ngspice rejected netlist {circuit.path}: {e}; last messages: "
                               f"{' | '.join(ng.messages[-5:])}") from None
        self.t_stop = t_end + 4 * h
        # each stop makes ngspice report "condition met ... simulation interrupted" on its error channel, which
        # PySpice logs as errors: three lines a macro step on stderr. Quiet while the run lasts (a failure still
        # raises CircuitError with ngspice's last messages, kept by the engine's send_char).
        self._log = logging.getLogger("PySpice")
        self._log_level = self._log.level
        self._log.setLevel(logging.CRITICAL)
        self.started = False
        self.t = 0.0
        self.k = 0          # index of the last point read
        self.nodes = list(circuit.cap_nodes)

    def _cmd(self, text):
        # ngSpice_Command directly: PySpice's exec_command treats the "simulation interrupted" of a stop as an error
        return self.lib.ngSpice_Command(text.encode())

    def _vec(self, name, k0):
        vi = self.lib.ngGet_Vec_Info(name.encode())
        if vi == _ffi_null():
            raise CircuitError(f"ngspice has no vector {name!r} for {self.c.path}")
        n = vi.v_length
        return np.frombuffer(_ffi().buffer(vi.v_realdata + k0, (n - k0) * 8), dtype=float).copy()

    def law(self, t0, a0, d0, t1, a1, d1):
        """From the present stop on: C = a + d q (C in nF, q in nF V, i.e. q / 1 nF), a and d linear in time through
        (a0, d0) at t0 and (a1, d1) at t1."""
        start = time.perf_counter()
        self._law(t0, a0, d0, t1, a1, d1)
        self.c.busy_s += time.perf_counter() - start

    def _law(self, t0, a0, d0, t1, a1, d1):
        kb = (a1 - a0) / (t1 - t0)
        ke = (d1 - d0) / (t1 - t0)
        k = [float(x) for x in (a0 - kb * t0, kb, d0 - ke * t0, ke)]
        for x, old, new in zip("abde", self.k_law, k):
            if new != old:
                self._cmd(f"alter vcap{x} dc = {new!r}")
        self.k_law = k

    def slope(self):
        """dC/dq of the law now in force at the present stop."""
        return self.k_law[2] + self.k_law[3] * self.t

    def capacitance(self, q, t=None):
        """The capacitance [F] that the law now in force gives at charge q [C] at the present stop (or at time t)."""
        ka, kb, kd, ke = self.k_law
        t = self.t if t is None else t
        return (ka + kb * t + (kd + ke * t) * q * 1e9) * 1e-9

    def breakpoints(self, times):
        """Times ngspice must land on exactly, set before it starts on the way to them: one set at a stop just
        before it can be stepped over (ngspice has chosen its next step already)."""
        for T in times:
            self.lib.ngSpice_SetBkpt(T)

    def advance(self, T, exact=True):
        """Run to T, a time given to ``breakpoints`` before (or the next stop time at the least). ``exact=False``:
        a stop anywhere from T to the last breakpoint will do (ngspice may merge close breakpoints); the stop's
        time is the result's ``t``."""
        start = time.perf_counter()
        try:
            return self._advance(T, exact)
        finally:
            self.c.busy_s += time.perf_counter() - start

    def _advance(self, T, exact=True):
        if not T > self.t:
            raise CircuitError(f"ngspice cannot go back: asked for t = {T!r} s at t = {self.t!r} s")
        self._cmd("delete all")
        self.lib.ngSpice_SetBkpt(T)
        # ngspice takes a time within MINBREAK (5e-5 of its maximum step) of a breakpoint for the breakpoint and
        # may step over the rest: stop there, and carry the charge over the last sliver with its current
        sliver = 5.1e-5 * self.dt
        self._cmd(f"stop when time >= {T - sliver!r}")
        if not self.started:
            self.started = True
            self._cmd(f"tran {self.dt:.12g} {self.t_stop:.12g} 0 {self.dt:.12g}")
        else:
            self._cmd("resume")
        self.ng.clear_output()           # PySpice keeps every message until a command of its own clears them
        k0 = max(self.k - 1, 0)          # the last point of the previous stop, to integrate across it
        t = self._vec("time", k0)
        if not exact and t.size and t[-1] > T:
            T = float(t[-1])
        if t.size == 0 or not (T - sliver * 1.01 <= t[-1] <= T + 1e-9 * self.dt):
            raise CircuitError(f"ngspice stopped early for {self.c.path} at t = {t[-1] if t.size else 0:.9g} s "
                               f"(asked for {T:.9g} s); last messages: {' | '.join(self.ng.messages[-5:])}")
        n = k0 + t.size
        q = 1e-9 * self._vec("qt", k0)
        vt = self._vec(self.c.node, k0)
        end = {nd: float(q[-1] * 1e9 if nd == "qt" else self._vec(nd, n - 1)[-1]) for nd in self.nodes}
        if not all(math.isfinite(x) for x in end.values()) or not math.isfinite(q[-1]):
            raise CircuitError(f"ngspice returned a non-finite node voltage for {self.c.path} at t = {T:.6g} s")
        # the transducer's current (= dq/dt) at T and its slope over ngspice's last interval
        i = self._vec("vsense#branch", max(n - 2, 0))
        tt = t[-2:] if t.size >= 2 else self._vec("time", max(n - 2, 0))
        di = (i[-1] - i[-2]) / (tt[-1] - tt[-2]) if i.size == 2 and tt.size == 2 and tt[-1] > tt[-2] else 0.0
        # the work up to ngspice's last point; the sliver after it is in the next stop's sum, which starts there
        w = float(np.sum(0.5 * (vt[1:] + vt[:-1]) * np.diff(q)))
        gap = T - t[-1]
        q_end = float(q[-1] + i[-1] * gap + 0.5 * di * gap * gap)
        self.k, self.t = n, T
        self.c.state = end
        self.c.state["qt"] = q_end * 1e9
        return {"t": T, "q": q_end, "v": float(vt[-1]), "i": float(i[-1] + di * gap), "di": float(di), "w_el": w,
                "state": end}

    def close(self):
        for cmd in ("delete all", "destroy all", "remcirc"):
            self._cmd(cmd)
        self.ng.clear_output()
        self._log.setLevel(self._log_level)


def _ffi():
    from PySpice.Spice.NgSpice.Shared import ffi

    return ffi


def _ffi_null():
    return _ffi().NULL
