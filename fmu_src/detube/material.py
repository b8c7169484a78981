"""Material law: an ideal dielectric elastomer with Gent elasticity (MODEL.md, "Material").

Everything here is normalised: stretches are dimensionless, stresses and energies are divided by the shear
modulus ``mu``, and the voltage is ``phi = Phi / (H sqrt(mu/eps))``, so that ``eps (Phi/H)^2 / mu = phi^2``.

    Ws / mu  = -(Jlim/2) ln(1 - (I - 3)/Jlim),      I = l1^2 + l2^2 + l1^-2 l2^-2
    s1 / mu  = dWs/dl1 - phi^2 l1 l2^2
    s2 / mu  = dWs/dl2 - phi^2 l1^2 l2

The stresses are the derivatives of the electric enthalpy at fixed voltage,
``Wt = Ws - phi^2 l1^2 l2^2 / 2``; its Hessian (``stress_jacobian``) is symmetric. All derivatives are
analytic; ``tests/test_material.py`` holds each one against finite differences.
"""
from dataclasses import dataclass

import numpy as np

from .errors import check_range

#: a state whose (I - 3)/Jlim exceeds 1 - GENT_MARGIN anywhere counts as at the Gent limit (chains near full
#: extension; the stiffening there is so steep that real membranes rupture, and the fields need ever finer grids)
GENT_MARGIN = 0.01


@dataclass(frozen=True)
class GentDielectric:
    """Ideal dielectric (constant permittivity) with Gent elasticity; ``jlim`` is the Gent constant Jlim."""

    jlim: float = 120.0

    def __post_init__(self):
        check_range("Jlim", self.jlim, lo=0.0, lo_open=True)

    def invariant(self, l1, l2):
        """First invariant I = l1^2 + l2^2 + (l1 l2)^-2 of the incompressible membrane."""
        return l1 * l1 + l2 * l2 + 1.0 / (l1 * l1 * l2 * l2)

    def gent_fraction(self, l1, l2):
        """(I - 3) / Jlim: 0 in the reference state, 1 at the Gent limit (chains fully extended)."""
        return (self.invariant(l1, l2) - 3.0) / self.jlim

    def energy(self, l1, l2):
        """Elastic energy density Ws / mu (infinite at and past the Gent limit)."""
        g = 1.0 - self.gent_fraction(l1, l2)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(g > 0, -0.5 * self.jlim * np.log(np.where(g > 0, g, 1.0)), np.inf)

    def enthalpy(self, l1, l2, phi):
        """Electric enthalpy density at fixed voltage, Wt / mu = Ws/mu - phi^2 l1^2 l2^2 / 2."""
        return self.energy(l1, l2) - 0.5 * phi * phi * (l1 * l2) ** 2

    def stresses(self, l1, l2, phi):
        """Nominal stresses (s1, s2) / mu."""
        inv12 = 1.0 / (l1 * l1 * l2 * l2)
        a1 = l1 - inv12 / l1
        a2 = l2 - inv12 / l2
        G = 1.0 / (1.0 - (l1 * l1 + l2 * l2 + inv12 - 3.0) / self.jlim)
        p2 = phi * phi
        return G * a1 - p2 * l1 * l2 * l2, G * a2 - p2 * l1 * l1 * l2

    def stress_jacobian(self, l1, l2, phi):
        """Stresses and their derivatives.

        Returns ``(s1, s2, d11, d12, d22, s1_phi, s2_phi)`` where ``dij = d si / d lj`` (``d21 = d12``) and
        ``si_phi = d si / d phi``; all divided by mu.
        """
        inv12 = 1.0 / (l1 * l1 * l2 * l2)
        a1 = l1 - inv12 / l1
        a2 = l2 - inv12 / l2
        G = 1.0 / (1.0 - (l1 * l1 + l2 * l2 + inv12 - 3.0) / self.jlim)
        p2 = phi * phi
        c = 2.0 * G * G / self.jlim
        s1 = G * a1 - p2 * l1 * l2 * l2
        s2 = G * a2 - p2 * l1 * l1 * l2
        d11 = c * a1 * a1 + G * (1.0 + 3.0 * inv12 / (l1 * l1)) - p2 * l2 * l2
        d22 = c * a2 * a2 + G * (1.0 + 3.0 * inv12 / (l2 * l2)) - p2 * l1 * l1
        d12 = c * a1 * a2 + 2.0 * G * inv12 / (l1 * l2) - 2.0 * p2 * l1 * l2
        return s1, s2, d11, d12, d22, -2.0 * phi * l1 * l2 * l2, -2.0 * phi * l1 * l1 * l2

    def true_stresses(self, l1, l2, phi):
        """True (Cauchy) stresses sigma1 = s1 l1, sigma2 = s2 l2, divided by mu."""
        s1, s2 = self.stresses(l1, l2, phi)
        return s1 * l1, s2 * l2

    def field(self, l1, l2, phi):
        """True electric field E / sqrt(mu/eps) = phi l1 l2 (thickness h = H / (l1 l2))."""
        return phi * l1 * l2

    def max_prestretch(self):
        """Largest hoop stretch the Gent law admits at all: b^2 + 2/b - 3 = Jlim (I minimised over l1)."""
        from scipy.optimize import brentq

        return brentq(lambda b: b * b + 2.0 / b - 3.0 - self.jlim, 1.0, np.sqrt(self.jlim + 3.0) + 1.0, xtol=1e-14)
