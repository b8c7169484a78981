from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class MassSpring(Fmi2Slave):
    """A mass m hung from the tube's ring by a spring k with damping c: m y'' = k (x - y) - c y', x the ring's
    stroke (input); the force on the tube (output) is the preload plus the spring's pull, F0 + k (x - y).
    Integrated exactly for constant x over a step (the linear oscillator's closed form)."""

    author = "detube tests"
    description = "mass on a spring, driven by a position"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.m, self.k, self.c, self.F0 = 0.05, 50.0, 2.0, 1.5707963267948966
        self.x, self.y, self.v, self.force = 0.0, 0.0, 0.0, self.F0
        for name in ("m", "k", "c", "F0"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        self.register_variable(Real("x", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        self.register_variable(Real("force", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        import cmath
        import math
        w2, z = self.k / self.m, self.c / self.m
        # e = y - x: e'' + z e' + w2 e = 0
        e, de = self.y - self.x, self.v
        r1 = (-z + cmath.sqrt(z * z - 4 * w2)) / 2
        r2 = (-z - cmath.sqrt(z * z - 4 * w2)) / 2
        a = (de - r2 * e) / (r1 - r2)
        b = e - a
        t = step_size
        e1 = a * cmath.exp(r1 * t) + b * cmath.exp(r2 * t)
        de1 = a * r1 * cmath.exp(r1 * t) + b * r2 * cmath.exp(r2 * t)
        self.y, self.v = self.x + e1.real, de1.real
        self.force = self.F0 + self.k * (self.x - self.y)
        return math.isfinite(self.y)
