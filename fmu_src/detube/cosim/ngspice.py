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

Each macro step is a fresh transient from the saved state (``.ic`` on the charge integrator and on every other
node that carries charge), so a step can be run again with another capacitance path: this is what lets the master
iterate the electrical loop to convergence (an implicit coupling) although ngspice itself cannot roll back. Over a
step the capacitance follows the straight line between its values at the two ends, and the callback is a pure
function of time, as ngspice requires (it is called at rejected time points too). A step costs about 1-4 ms.

ngspice is a process-wide singleton (PySpice ``new_instance``); one circuit at a time.
"""
import math
import os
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
    import logging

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
        key = hashlib.sha256(text.encode()).hexdigest()
        if key in _VALIDATED:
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
        # trtol=0.1 tightens the truncation-error control: about 3e-7 relative on RC charging (tests/test_circuits)
        lines.append(f".options reltol={self.reltol:g} abstol=1e-15 vntol=1e-9 trtol=0.1 method=gear")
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
