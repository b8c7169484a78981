"""The actuator with its drive circuit and mass-spring load solved as one system with scipy: the reference that the
co-simulation must converge to as its macro step shrinks.

Same physics, none of the co-simulation: no FMU, no ngspice, no splitting. For the drive netlist (a source
through ``Rout + Rel`` to the transducer) and a mass-spring load, the state (q, x, v) obeys

    dq/dt = (V_src(t) - V(q, x)) / (Rout + Rel)
    dx/dt = v,    m dv/dt = F_ext(t) - k x - c v - P(q, x)

where the tube (``TubeCoSim``, charge control) gives the voltage V and the force P that make its stroke equal x at
charge q. Integrated by Radau (implicit, order 5) to a relative tolerance of 1e-10.
"""
from scipy.integrate import solve_ivp

from ..errors import DetubeError
from ..fmu.model import OK, TubeCoSim


class MonolithicActuator:
    def __init__(self, sc):
        if sc.circuit is None or sc.circuit["netlist"].name != "drive.cir" or sc.load is None:
            raise DetubeError(f"{sc.path}: the monolithic reference covers the drive circuit with a mass-spring load")
        p = sc.circuit["params"]
        self.R = p.get("Rout", 1e6) + p.get("Rel", 1e4)
        self.src = sc.circuit["sources"]["Vsrc"]
        self.load = sc.load
        self.tube = TubeCoSim()
        self.tube.params.update(sc.tube)
        self.tube.params["control"] = 1
        self.tube.inputs["force"] = sc.load.tension
        self.tube.initialize()
        self.scale = self.tube.evaluate()["separation"]
        self._P = sc.load.tension
        self.evaluations = 0

    def tube_at(self, q, x):
        """(P, outputs) with the tube's stroke equal to x at charge q (Newton on P with the compliance)."""
        m = self.tube
        m.inputs["charge_in"] = q
        P = self._P
        for _ in range(40):
            m.inputs["force"] = P
            out = m.evaluate()
            if m.status != OK:
                raise DetubeError(f"monolithic reference: the tube failed at q = {q:g} C, x = {x:g} m: {m.message}")
            r = out["stroke"] - x
            if abs(r) <= 1e-13 * self.scale:
                m.commit()  # a warm start for the next evaluation
                self._P = P
                return P, out
            Pn = P - r / out["compliance"]
            P = Pn if Pn > 0 else 0.5 * P  # the membrane carries no compression: halve instead
        raise DetubeError(f"monolithic reference: no tube force gives stroke {x:g} m at charge {q:g} C")

    def rhs(self, t, y):
        q, x, v = y
        P, out = self.tube_at(q, x)
        self.evaluations += 1
        dq = (self.src(t) - out["terminal_voltage"]) / self.R
        return [dq, v, self.load.acceleration_force(t, x, v, P) / self.load.mass]

    def solve(self, t_end, t_eval=None, rtol=1e-10, max_step=1e-4):
        """Integrate to t_end; ``max_step`` keeps Radau's Newton trials near the physical range (the source switches
        on after a quiet start, which an unbounded step would jump over)."""
        sol = solve_ivp(self.rhs, (0.0, t_end), [0.0, 0.0, 0.0], method="Radau", rtol=rtol,
                        atol=[1e-18, 1e-14, 1e-12], t_eval=t_eval, dense_output=t_eval is None, max_step=max_step)
        if not sol.success:
            raise DetubeError(f"monolithic reference failed: {sol.message}")
        return sol
