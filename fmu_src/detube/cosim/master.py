"""The co-simulation master, on FMPy's low-level API: DielectricTube.fmu, optionally an ngspice circuit, optionally
a mass-spring load, advanced together in macro steps of fixed size h.

Two algebraic loops close at every macro step:

* electrical (with a circuit): the circuit gives the transducer's charge, the FMU (charge control) its voltage and
  capacitance. Closing on charge stays valid through an electromechanical pull-in, where closing on voltage with a
  lagged capacitance is a fixed-point iteration of gain d ln C / d ln V that diverges.
* mechanical (with a load): the mass gives the stroke, the quasi-static tube the force that produces it.

``coupling="implicit"``: at each macro step the circuit step is run again (from its saved state) with the
capacitance path updated, and the mass's trapezoidal step is solved together with the tube by Newton's method on
the force using the FMU's compliance output, until both residuals are below ``tol``: the relative change of the end
capacitance between two circuit passes, and the stroke mismatch relative to the rest separation. The fixed point
in the capacitance is accelerated by the secant method. The FMU's outputs follow its inputs without a step (direct
feedthrough), so iterating needs no rollback; getFMUstate/setFMUstate protect each step all the same.

``coupling="explicit"``: one pass per step, the baseline: the circuit sees the capacitance of the last step, the
mass the tube force of the last step, and the tube's force is updated from the stroke with its compliance.

Either way the scheme is second order in h when converged (trapezoidal mechanics, capacitance linear over the step,
ngspice's own error far smaller); the explicit one is first order.
"""
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import DetubeError
from .fmu_driver import FmuRefused, FmuTube

OUTPUTS = ["stroke", "charge", "capacitance", "terminal_voltage", "separation", "compliance", "max_field",
           "ring_hoop_stress", "incremental_capacitance", "free_energy", "wrinkled_length"]
FLAGS = ["tension_lost", "snap_through", "breakdown"]
#: the time series a run records, in this order; each from the master's state, the FMU's outputs, or the run
COLUMNS = ("time", "voltage", "charge", "capacitance", "force", "stroke", "velocity", "separation", "max_field",
           "ring_hoop_stress", "free_energy", "wrinkled_length", "iterations", "residual", "work_mech", "work_el")
_FROM_STATE = {"time": "t", "force": "P", "stroke": "x", "velocity": "v"}
_FROM_OUTPUT = {"voltage": "terminal_voltage", **{k: k for k in ("charge", "capacitance", "separation", "max_field",
                                                               "ring_hoop_stress", "free_energy", "wrinkled_length")}}


class CosimError(DetubeError):
    """The run stopped; ``results`` holds what was computed up to then."""

    def __init__(self, message, results=None):
        super().__init__(message)
        self.results = results


@dataclass
class Results:
    columns: dict
    flags: list = field(default_factory=list)
    stopped: str = ""
    runtime_s: float = 0.0
    steps: int = 0
    max_residual: float = 0.0
    failure: bool = False

    def array(self, name):
        return np.asarray(self.columns[name], dtype=float)


class Master:
    def __init__(self, fmu_path, params=None, circuit=None, load=None, force=None, voltage=None,
                 coupling="implicit", tol=1e-9, max_iter=40, progress=None):
        if circuit is None and voltage is None:
            raise DetubeError("without a circuit the scenario needs a prescribed voltage")
        if load is None and force is None:
            raise DetubeError("without a mechanical load the scenario needs a prescribed force")
        if coupling not in ("implicit", "explicit"):
            raise DetubeError(f"coupling = {coupling!r} must be 'implicit' or 'explicit'")
        self.circuit, self.load, self.force, self.voltage = circuit, load, force, voltage
        self.coupling, self.tol, self.max_iter = coupling, tol, max_iter
        self.progress = progress
        p = dict(params or {})
        p["control"] = 1 if circuit is not None else 0
        P0 = load.tension if load is not None else force(0.0)
        start = {"force": P0}
        if circuit is None:
            start["voltage"] = voltage(0.0)
        self.fmu = FmuTube(fmu_path, params=p, start=start)
        if self.fmu.init_error is not None:
            raise FmuRefused(f"the FMU did not initialise: {self.fmu.refusal()}")

    # ------------------------------------------------------------------ one macro step
    def _tube(self, P, elec):
        """Set the tube's inputs and read its outputs (no step)."""
        f = self.fmu
        f.set("force", P)
        if self.circuit is not None:
            f.set("charge_in", elec)
        else:
            f.set("voltage", elec)
        out = f.reals(OUTPUTS)
        out["status"] = f.get("solver_status")
        if out["status"] != 0:
            raise _StepFailure(f.get("solver_message") or f.last_message() or "the FMU reported a problem")
        return out

    def _mechanics(self, t, h, s, elec, P_guess, implicit):
        """Mass and tube at t + h for a given electrical input: (P1, x1, v1, tube outputs, mech residual)."""
        ld = self.load
        if ld is None:
            P1 = self.force(t + h)
            out = self._tube(P1, elec)
            return P1, out["stroke"], 0.0, out, 0.0
        if not implicit:
            # the mass steps with the lagged tube force; then one Newton correction of the force from the tube's
            # stroke at the new electrical state, with its compliance (no iteration)
            x1, v1, _, _ = ld.trapezoid(t, h, s["x"], s["v"], s["P"], s["P"])
            probe = self._tube(s["P"], elec)
            P1 = s["P"] - (probe["stroke"] - x1) / probe["compliance"]
            out = self._tube(P1, elec)
            return P1, x1, v1, out, abs(out["stroke"] - x1) / self.scale
        P = P_guess
        for _ in range(30):
            x1, v1, dx, _ = ld.trapezoid(t, h, s["x"], s["v"], s["P"], P)
            out = self._tube(P, elec)
            r = out["stroke"] - x1
            if abs(r) <= self.tol * self.scale:
                return P, x1, v1, out, abs(r) / self.scale
            P -= r / (out["compliance"] - dx)
            if not (P > 0 and math.isfinite(P)):
                raise _StepFailure(f"the tube force in the mechanical loop left the physical range (P = {P:g} N)")
        raise _StepFailure(f"the mechanical loop did not converge at t = {t + h:.6g} s (residual {r:.3e} m)")

    def _step(self, t, h, s, prev):
        implicit = self.coupling == "implicit"
        if self.circuit is None:
            V1 = self.voltage(t + h)
            P1, x1, v1, out, res = self._mechanics(t, h, s, V1, s["P"], implicit)
            return dict(P=P1, x=x1, v=v1, out=out, circ=None, iters=1, res=res, w_el=0.5 * (s["V"] + V1) * (
                out["charge"] - s["Q"]))
        C0 = s["C"]
        C1 = C0 if (not implicit or prev is None) else max(C0 + (C0 - prev["C"]), 0.5 * C0)
        hist = []
        P = s["P"]
        for k in range(1, (self.max_iter if implicit else 1) + 1):
            r = self.circuit.step(t, h, C0, C1 if implicit else C0)
            P, x1, v1, out, mres = self._mechanics(t, h, s, r["q"], P, implicit)
            C_new = out["capacitance"]
            cres = abs(C_new - C1) / C_new
            if not implicit:
                return dict(P=P, x=x1, v=v1, out=out, circ=r, iters=1, res=max(abs(C_new - C0) / C_new, mres),
                            w_el=r["w_el"])
            if cres <= self.tol:
                return dict(P=P, x=x1, v=v1, out=out, circ=r, iters=k, res=max(cres, mres), w_el=r["w_el"])
            hist.append((C1, C_new - C1))
            if len(hist) >= 2 and hist[-1][1] != hist[-2][1]:
                (ca, ra), (cb, rb) = hist[-2], hist[-1]
                C1 = cb - rb * (cb - ca) / (rb - ra)          # secant on the fixed point C = g(C)
            else:
                C1 = C_new
            if not (C1 > 0):
                C1 = C_new
        raise _StepFailure(f"the electrical loop did not converge in {self.max_iter} passes at t = {t + h:.6g} s "
                           f"(capacitance residual {cres:.2e})")

    # ------------------------------------------------------------------ the run
    def run(self, t_end, h, until=None):
        """Advance to ``t_end`` in steps of ``h`` (or until ``until(results)``, asked after every step, is true);
        a limit or failure stops the run with ``stopped`` set and the results so far."""
        if not (h > 0 and t_end > 0 and math.isfinite(h) and math.isfinite(t_end)):
            raise DetubeError(f"step = {h!r} s and duration = {t_end!r} s must be positive and finite")
        n = int(round(t_end / h))
        f = self.fmu
        out = f.reals(OUTPUTS)
        self.scale = out["separation"]
        if self.circuit is not None:
            # a primed transducer: its initial charge q0 = C(q0) V0, by fixed point (C depends weakly on q)
            for _ in range(50):
                self.circuit.start(out["capacitance"])
                f.set("charge_in", self.circuit.charge)
                new = f.reals(OUTPUTS)
                if abs(new["capacitance"] - out["capacitance"]) <= 1e-13 * new["capacitance"]:
                    break
                out = new
            out = new
        s = dict(t=0.0, P=self.load.tension if self.load is not None else self.force(0.0), x=out["stroke"], v=0.0,
                 Q=out["charge"], V=out["terminal_voltage"], C=out["capacitance"], compliance=out["compliance"])
        cols = {k: [] for k in COLUMNS}
        if self.circuit is not None:
            for node in self.circuit.cap_nodes:
                cols[f"v({node})"] = []
        res = Results(cols)
        w_mech = w_el = 0.0

        def record(st, o, iters, resid):
            run = {"iterations": iters, "residual": resid, "work_mech": w_mech, "work_el": w_el}
            for k in COLUMNS:
                cols[k].append(st[_FROM_STATE[k]] if k in _FROM_STATE else o[_FROM_OUTPUT[k]] if k in _FROM_OUTPUT
                               else run[k])
            if self.circuit is not None:
                for node in self.circuit.cap_nodes:
                    cols[f"v({node})"].append(self.circuit.state[node])

        record(s, out, 0, 0.0)
        t0 = time.perf_counter()
        prev = None
        report_every = max(1, n // 10)
        for i in range(n):
            t = i * h
            saved = f.s.getFMUstate()
            try:
                st = self._step(t, h, s, prev)
            except (_StepFailure, DetubeError) as e:
                flags = {k: f.get(k) for k in FLAGS}
                f.s.setFMUstate(saved)
                for k, v in flags.items():
                    if v:
                        res.flags.append({"flag": k, "time": t + h})
                res.stopped = f"stopped at t = {t + h:.6g} s: {e}"
                res.failure = not any(flags.values())  # a limit of the model is a result; anything else a failure
                break
            finally:
                f.s.freeFMUstate(saved)
            status = f.step(h)
            if status != 0:
                res.stopped = f"the FMU refused the step at t = {t + h:.6g} s: {f.last_message()}"
                break
            if st["circ"] is not None:
                self.circuit.accept(st["circ"])
            o = st["out"]
            w_mech += 0.5 * (s["P"] + st["P"]) * (st["x"] - s["x"])
            w_el += st["w_el"]
            prev = s
            s = dict(t=t + h, P=st["P"], x=st["x"], v=st["v"], Q=o["charge"], V=o["terminal_voltage"],
                     C=o["capacitance"], compliance=o["compliance"])
            res.max_residual = max(res.max_residual, st["res"])
            record(s, o, st["iters"], st["res"])
            res.steps = i + 1
            if self.progress and (i + 1) % report_every == 0:
                self.progress(i + 1, n)
            if until is not None and until(res):
                break
        res.runtime_s = time.perf_counter() - t0
        return res

    def close(self):
        self.fmu.close()


class _StepFailure(Exception):
    pass
