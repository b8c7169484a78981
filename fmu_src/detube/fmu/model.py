"""The co-simulation model behind DielectricTube.fmu, in plain Python (the pythonfmu slave is a thin adapter).

The tube is quasi-static: its outputs are algebraic functions of the inputs at the same instant (direct
feedthrough), computed lazily when an output is read after an input changed, warm-started from the state committed
at the last communication point. ``commit`` (called by doStep) makes the present solution the new committed state.
The committed state is the FMU state that get/set FMU state saves and restores: the solver's nodal values, the
loads, the charge held in open circuit and the flags, so a master that rolls back and iterates gets bit-identical
results.

Past loss of tension the tube wrinkles (``wrinkling``): the FMU goes on with the relaxed (tension-field)
membrane, a wrinkled cylinder of radius b, and says so with the outputs ``wrinkled`` and ``wrinkled_length``.
Under voltage control it jumps there at the voltage of loss of tension (a snap-through: the stroke jumps), and
stays on the wrinkled branch while the voltage falls until the branch ends at its voltage minimum, where it
snaps back to the taut tube - a hysteresis that the committed state (part of the FMU state) carries. Under charge
control it follows the wrinkled branch at the requested charge. Where no relaxed equilibrium exists the step
fails with a message that says so.

Generator mode: with ``open_circuit`` true the charge is the one committed when the circuit opened, and the voltage
follows from the tube (charge control); ``control = 1`` makes ``charge_in`` the electrical input instead of
``voltage``. The model is even in the voltage: a negative voltage (or charge) gives the same deformation with the
charge (or voltage) of the same sign.
"""
import math

import numpy as np

from ..errors import DetubeError, LimitExceeded, ParameterError, SolverError
from ..params import TubeDesign
from ..continuation import first_limit, limit_margins
from ..tube import FORCE_RANGE, GENT_MARGIN, ResolutionError, TubeSolver, TubeState
from ..wrinkling import CylinderBranch, WrinkledCylinder, solve_cylinder
from .interface import INPUTS, PARAMETERS

OK, LIMIT, INVALID, FAILURE = 0, 1, 2, 3


class InputError(DetubeError):
    pass


class TubeCoSim:
    def __init__(self):
        self.params = {v.name: v.start for v in PARAMETERS}
        self.inputs = {v.name: v.start for v in INPUTS}
        self.design = None
        self.status, self.message = OK, ""
        self.flags = {"tension_lost": False, "snap_through": False, "breakdown": False}
        self._solvers = {}
        self._cache_key = None
        self._outputs = None
        self._pending = None      # (state, held charge) solved for the present inputs, not yet committed
        self.committed = None     # TubeState at the last communication point
        self._last = None         # the last state solved since (a warm start)
        self.last_taut = None     # the last committed taut state (the way back from the wrinkled branch)
        self._branches = {}
        self._wrinkle_from = None       # force -> CylinderBranch (the wrinkled branch, searched once per force)
        self.committed_inputs = None
        self.previous = None      # the one before (for extrapolated warm starts)
        self.held_charge = 0.0    # C, the charge of the committed state (kept exactly in open circuit)
        self.rest_separation = None

    # ------------------------------------------------------------------ set-up
    def initialize(self):
        """Validate the parameters, solve the rest state under the start force, and commit it."""
        p = {k: float(v) for k, v in self.params.items() if k not in ("control", "nodes")}
        self.design = TubeDesign(**p)
        control = int(self.params["control"])
        if control not in (0, 1):
            raise ParameterError(f"control = {control} is out of range: it must be 0 (voltage) or 1 (charge)")
        nodes = int(self.params["nodes"])
        if nodes < 0 or (nodes and (nodes % 2 == 0 or nodes < 5)):
            raise ParameterError(f"nodes = {nodes} must be 0 (automatic) or an odd number >= 5")
        tube = self.design.tube
        self.solver = TubeSolver(tube, nodes=nodes or None)
        f = self._normal_force(self.inputs["force"])
        rest, self.solver = self.solver.solve_resolved(0.0, f)
        self.rest_separation = rest.separation * self.design.B
        self.committed = rest
        self.last_taut = rest
        self.held_charge = 0.0
        self._cache_key = None
        # the start inputs (a voltage or charge may be set already)
        self.evaluate()
        if self.status == OK:
            self.commit()
        return self.status

    def _normal_force(self, force):
        d = self.design
        F = _finite("force", force, "N")
        lo, hi = FORCE_RANGE[0] * d.force_scale, FORCE_RANGE[1] * d.force_scale
        if F <= 0.0:
            raise InputError(f"force = {F:g} N is out of range: the membrane carries no compression, it must be > 0 N")
        if not lo <= F <= hi:
            raise InputError(f"force = {F:g} N is out of range: it must lie in [{lo:.6g}, {hi:.6g}] N "
                             f"(P/(2 pi mu B H) in [{FORCE_RANGE[0]:g}, {FORCE_RANGE[1]:g}])")
        return F / d.force_scale

    # ------------------------------------------------------------------ solving
    def _key(self):
        return (self.inputs["voltage"], self.inputs["force"], self.inputs["charge_in"], bool(self.inputs["open_circuit"]),
                id(self.committed))

    def evaluate(self):
        """Outputs for the present inputs (solved if the inputs changed). Never raises: problems set ``status``,
        ``message`` and the flags, and the outputs hold the last valid state."""
        key = self._key()
        if key == self._cache_key and self._outputs is not None:
            return self._outputs
        self._cache_key = key
        self.flags = {k: False for k in self.flags}
        try:
            if self.committed_inputs == self.inputs and self.committed is not None:
                state, held = self.committed, self.held_charge   # nothing changed since the last commit
            else:
                state, held = self._solve()
            self._check_limits(state)
            self.status, self.message = OK, ""
            self._pending = (state, held)
            self._last = state
            self._outputs = self._make_outputs(state, held)
        except LimitExceeded as e:
            self.status, self.message = LIMIT, str(e)
            flag = {"loss_of_tension": "tension_lost", "snap_through": "snap_through", "breakdown": "breakdown"}
            if e.reason in flag:
                self.flags[flag[e.reason]] = True
            self._hold()
        except (InputError, ParameterError) as e:
            self.status, self.message = INVALID, str(e)
            self._hold()
        except (SolverError, DetubeError, np.linalg.LinAlgError, FloatingPointError, ValueError) as e:
            self.status, self.message = FAILURE, f"solver failure: {e}"
            self._hold()
        return self._outputs

    def _hold(self):
        self._pending = None
        self._outputs = dict(self._make_outputs(self.committed, self.held_charge), **self._flag_outputs())

    def _flag_outputs(self):
        return {k: v for k, v in self.flags.items()}

    def _solve(self):
        d = self.design
        f = self._normal_force(self.inputs["force"])
        # warm start from the last state solved since the last commit (a master iterating a loop moves little
        # between its passes), else from the committed one; both are part of the FMU state, so a rollback
        # repeats the same sequence bit for bit
        base = self._last if self._last is not None else self.committed
        self._wrinkle_from = None
        open_c = bool(self.inputs["open_circuit"])
        if open_c or int(self.params["control"]) == 1:
            Q = self.held_charge if open_c else _finite("charge_in", self.inputs["charge_in"], "C")
            q = abs(Q) / d.charge_scale
            if isinstance(base, WrinkledCylinder):
                try:
                    return solve_cylinder(d.tube, f, base, charge=q), Q
                except SolverError:
                    base = self.last_taut  # off the wrinkled branch: back to the taut tube
            try:
                state = self._with_refinement(lambda s, g: s.solve_charge(q, f, guess=g), base)
            except ResolutionError:
                raise
            except SolverError:
                state = None
            if state is None or state.min_hoop_stress < 0.0:
                br = self._branch(f)
                w = br.at_charge(q)
                if w is None:
                    if state is None:
                        raise SolverError(f"no equilibrium at charge {Q:g} C, force {f * d.force_scale:g} N")
                    q0 = br.at_stretch(br.l1_lot).charge * d.charge_scale
                    raise LimitExceeded(f"charge {Q:.6g} C is past loss of tension and no wrinkled equilibrium "
                                        f"holds that charge: wrinkled states hold {q0:.6g} C or more; in between "
                                        "the quasi-static model has none (the film at the ring is past its local "
                                        "stability, and the tube would snap)", "loss_of_tension", value=Q,
                                        limit=q0)
                return w, Q
            if state.voltage < 0:
                raise SolverError(f"charge control gave a negative voltage at charge {Q:g} C")
            return state, Q
        V = _finite("voltage", self.inputs["voltage"], "V")
        phi = abs(V) / d.voltage_scale
        if isinstance(base, WrinkledCylinder):
            try:
                w = solve_cylinder(d.tube, f, base, voltage=phi)
                if w.uniaxial_stiffness > 0:
                    return w, math.copysign(w.charge * d.charge_scale, V)
            except SolverError:
                pass
            base = self.last_taut  # below the wrinkled branch's voltage minimum: the tube snaps back, taut
        try:
            state = self._with_refinement(lambda s, g: s.solve(phi, f, guess=g, previous=self._prev_for(g)), base)
        except ResolutionError:
            raise
        except SolverError:
            state = None
        unstable = (state is not None and base is not None and state.voltage > base.voltage
                    and state.sensitivities()["dsep_dphi"] < 0)
        if state is None or unstable or not self._within_limits(state):
            # name the first limit on the way from the committed state, and where it lies
            start = self.solver.transfer(base)
            if abs(start.force - f) > 1e-14 * f:
                try:
                    start = self._with_refinement(lambda s, g: s.solve(start.voltage, f, guess=g), base)
                except ResolutionError:
                    raise
                except SolverError:
                    # no taut state at the old voltage under the new force (it lies past a limit there):
                    # follow the new force's curve from its rest state instead
                    start = self._with_refinement(lambda s, g: s.solve(0.0, f), None)
            hit = first_limit(start, phi, breakdown_field=d.breakdown_normalised)
            if hit is None and state is None:
                raise SolverError(f"no equilibrium at voltage {V:g} V, force {f * d.force_scale:g} N")
            if hit is not None and hit[0] == "loss_of_tension":
                br = self._branch(f)
                w = br.stable_at_voltage(phi)  # the tube wrinkles and snaps to the wrinkled cylinder
                self._wrinkle_from = at_V = hit[1] * d.voltage_scale
                if w is not None:
                    return w, math.copysign(w.charge * d.charge_scale, V)
                where = f"voltage = {V:g} V is past loss of tension at {at_V:.6g} V (force {f * d.force_scale:.6g} N)"
                if phi > br.phi[-1]:
                    raise LimitExceeded(f"{where}: the tube wrinkles, and the wrinkled tube reaches the Gent limit "
                                        f"margin ((I-3)/Jlim = {1 - GENT_MARGIN:g}) at "
                                        f"{br.phi[-1] * d.voltage_scale:.6g} V", "gent_limit", value=V,
                                        limit=br.phi[-1] * d.voltage_scale)
                vmin = br.voltage_minimum
                need = "" if vmin is None else f" (stable wrinkled states need {vmin * d.voltage_scale:.6g} V or more)"
                raise LimitExceeded(f"{where}, and no wrinkled equilibrium exists at this voltage{need}",
                                    "loss_of_tension", value=V, limit=at_V)
            if hit is not None:
                reason, at = hit
                what = {"loss_of_tension": "loss of tension (the hoop stress falls to zero in the membrane, which "
                                           "wrinkles there)",
                        "snap_through": "a snap-through (voltage maximum; use charge control, control = 1, to "
                                        "pass it)",
                        "breakdown": f"electrical breakdown ({d.breakdown.describe()})",
                        "gent_limit": f"the Gent limit ((I-3)/Jlim = {1 - GENT_MARGIN:g})"}[reason]
                raise LimitExceeded(f"voltage = {V:g} V is past {what} at {at * d.voltage_scale:.6g} V "
                                    f"(force {f * d.force_scale:.6g} N)", reason, value=V, limit=at * d.voltage_scale)
        return state, math.copysign(state.charge * d.charge_scale, V)

    def _branch(self, f):
        if f not in self._branches:
            if len(self._branches) > 8:
                self._branches.clear()
            self._branches[f] = CylinderBranch(self.design.tube, f)
        return self._branches[f]

    def _within_limits(self, st):
        g = limit_margins(st, self.design.breakdown_normalised)
        return g["loss_of_tension"] >= 0.0 and g["breakdown"] > 0.0 and g["gent_limit"] > 0.0

    def _prev_for(self, guess):
        return self.previous if (isinstance(self.previous, TubeState) and guess is self.committed and
                                 self.previous.solver is guess.solver) else None

    def _with_refinement(self, solve, base):
        solver = self.solver
        while True:
            g = solver.transfer(base) if base is not None else None
            try:
                st = solve(solver, g)
                self.solver = solver
                return st
            except ResolutionError:
                solver = solver.refined()

    def _check_limits(self, st):
        """Limits of a charge-controlled state (voltage-controlled ones are checked on the way, in _solve)."""
        d = self.design
        if self._within_limits(st):
            return
        Q = st.charge * d.charge_scale
        if st.min_hoop_stress < 0.0:
            raise LimitExceeded(f"charge {Q:.6g} C (voltage {st.voltage * d.voltage_scale:.6g} V) is past loss of "
                                f"tension: the smallest hoop stress would be {st.min_hoop_stress * d.mu:.4g} Pa",
                                "loss_of_tension", value=Q)
        bd = d.breakdown_normalised
        snap = ""
        if isinstance(st, WrinkledCylinder) and not isinstance(self.committed, WrinkledCylinder):
            at = "" if self._wrinkle_from is None else f" at {self._wrinkle_from:.6g} V"
            snap = (f"past loss of tension{at} the tube wrinkles and snaps to a wrinkled cylinder (stroke "
                    f"{(st.separation * d.B - self.rest_separation) * 1e3:.4g} mm, voltage "
                    f"{st.voltage * d.voltage_scale:.6g} V); there ")
        if st.breakdown_margin(bd) <= 0.0:
            Z, E, Eb = st.weakest_point(bd)
            where = "all along the tube" if isinstance(st, WrinkledCylinder) else f"at Z = {Z * d.B:.4g} m"
            raise LimitExceeded(f"{snap}field {E * d.field_scale:.6g} V/m {where}, charge "
                                f"{Q:.6g} C, reaches the breakdown strength there, "
                                f"{Eb * d.field_scale:.6g} V/m"
                                + (f" ({d.breakdown.describe()})" if d.breakdown_exponent else ""),
                                "breakdown", value=Q)
        raise LimitExceeded(f"{snap}charge {Q:.6g} C: the stretch reaches the Gent limit margin ((I-3)/Jlim = "
                            f"{st.gent_fraction:.4f} >= {1 - GENT_MARGIN:g})", "gent_limit", value=Q)

    def _make_outputs(self, st, held):
        d = self.design
        sens = st.sensitivities()
        charge_mode = bool(self.inputs["open_circuit"]) or int(self.params["control"]) == 1
        dsep_df = sens["dsep_df"]
        if charge_mode and sens["dq_dphi"] != 0.0:
            dsep_df -= sens["dsep_dphi"] * sens["dq_df"] / sens["dq_dphi"]
        sign = -1.0 if held < 0 else 1.0
        sep = st.separation * d.B
        out = {
            "stroke": sep - self.rest_separation,
            "charge": held,
            "capacitance": st.capacitance * d.capacitance_scale,
            "terminal_voltage": sign * st.voltage * d.voltage_scale,
            "separation": sep,
            "actuation_strain": sep / self.rest_separation - 1.0,
            "max_field": st.max_field * d.field_scale,
            "ring_hoop_stress": st.ring_hoop_stress * d.mu,
            "compliance": dsep_df * d.B / d.force_scale,
            "incremental_capacitance": sens["dq_dphi"] * d.charge_scale / d.voltage_scale,
            "elastomer_mass": d.mass,
            "free_energy": st.elastic_energy * 2.0 * math.pi * d.mu * d.B ** 2 * d.H
                           + 0.5 * held * sign * st.voltage * d.voltage_scale,
            "resolution_error": st.resolution_error,
            "wrinkled": bool(getattr(st, "wrinkled", False)),
            "wrinkled_length": getattr(st, "wrinkled_length", 0.0) * d.B if getattr(st, "wrinkled", False) else 0.0,
            "newton_iterations": st.iterations,
            "solver_status": self.status,
        }
        out.update(self._flag_outputs())
        return out

    def output(self, name):
        out = self.evaluate()
        if name == "solver_status":
            return self.status
        if name == "solver_message":
            return self.message
        return out[name]

    # ------------------------------------------------------------------ stepping and state
    def commit(self):
        """Accept the solution for the present inputs as the state at the new communication point.
        Returns True, or False (and keeps the old state) when the present inputs have no valid solution."""
        self.evaluate()
        if self.status != OK or self._pending is None:
            return False
        state, held = self._pending
        if state is not self.committed:
            self.previous, self.committed = self.committed, state
        if not isinstance(state, WrinkledCylinder):
            self.last_taut = state
        self.held_charge = held
        self._last = None
        self.committed_inputs = dict(self.inputs)
        self._cache_key = self._key()
        return True

    def get_state(self):
        def pack(st):
            if st is None:
                return None
            if isinstance(st, WrinkledCylinder):
                return {"wrinkled": [st.l1, st.m2], "voltage": st.voltage, "force": st.force}
            return {"y": st.y.tolist(), "voltage": st.voltage, "force": st.force, "n": st.solver.grid.n}

        return {"inputs": dict(self.inputs), "params": dict(self.params), "committed": pack(self.committed),
                "committed_inputs": dict(self.committed_inputs) if self.committed_inputs else None,
                "previous": pack(self.previous), "last_taut": pack(self.last_taut), "held_charge": self.held_charge,
                "rest_separation": self.rest_separation, "nodes_now": self.solver.grid.n if self.design else None,
                # the solver's convergence estimate decides when Newton stops: part of the state for exact replays
                "kappa": self.solver._kappa if self.design else None}

    def set_state(self, s):
        self.inputs = dict(s["inputs"])
        self.params = dict(s["params"])
        if self.design is None:
            self.initialize()

        def unpack(p):
            if p is None:
                return None
            if "wrinkled" in p:
                return WrinkledCylinder(self.design.tube, p["voltage"], p["force"], *p["wrinkled"])
            solver = self._solver_for(p["n"])
            return TubeState(solver, np.array(p["y"], dtype=float), p["voltage"], p["force"], 0, None)

        self.committed = unpack(s["committed"])
        self.previous = unpack(s["previous"])
        self.last_taut = unpack(s.get("last_taut")) or self.committed
        self.held_charge = s["held_charge"]
        self.committed_inputs = dict(s["committed_inputs"]) if s.get("committed_inputs") else None
        self.rest_separation = s["rest_separation"]
        self.solver = self._solver_for(s["nodes_now"])
        if s.get("kappa") is not None:
            self.solver._kappa = s["kappa"]
        self._last = None
        self._cache_key = None
        self._outputs = None

    def _solver_for(self, n):
        if self.solver.grid.n == n:
            return self.solver
        if n not in self._solvers:
            self._solvers[n] = TubeSolver(self.design.tube, nodes=n)
        return self._solvers[n]


def _finite(name, value, unit):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} = {value!r} is not a number") from None
    if not math.isfinite(v):
        raise InputError(f"{name} = {v} {unit} is not finite")
    return v
