"""Quasi-static equilibrium of the ring-clamped dielectric elastomer tube (MODEL.md), by spectral collocation.

What it solves
--------------
On the half tube 0 < Z < L/2 (lengths by B, stresses by mu, voltage phi = Phi/(H sqrt(mu/eps)), force
f = P/(2 pi mu B H)), for the unknown functions r(Z), theta(Z), lambda1(Z):

    dr/dZ     = lambda1 cos(theta)                      (kinematics, MODEL.md eq. 2)
    dtheta/dZ = -s2 sin(theta)^2 / f                    (equilibrium, = -(s2/s1) sin(theta), eq. 11)
    s1 sin(theta) = f                                   (axial balance, eq. 12, algebraic)
    theta(0) = pi/2,  r(L/2) = b/B,  lambda2 = r

with s1, s2 the Gent ideal-dielectric stresses of ``material``. The separation is l = 2 int_0^{L/2} lambda1
sin(theta) dZ and the charge Q = 2 phi int_0^{L/2} lambda1^2 lambda2^2 dZ (in units of 2 pi B^2 sqrt(mu eps)).

Method, and why
---------------
Chebyshev collocation, reduced by the tube's symmetry to the points with Z > 0 (``chebyshev.HalfGrid``), and
Newton's method on all nodal values at once with the analytic Jacobian. The solution is analytic in Z while the
membrane is taut, so the error falls geometrically with the number of points: 20 to 60 unknowns per field reach
1e-10. Points cluster at the ring, where the fields of a long tube vary in a boundary layer. Unlike shooting from
the middle (the paper's method, ``shooting``), whose sensitivity to the initial radius grows like exp(L/B) so that
long tubes become ill-conditioned, a global method is uniformly well conditioned; unlike general-purpose BVP
solvers (``scipy.integrate.solve_bvp``) it needs no mesh adaption and, warm-started from the previous step, one
to three Newton iterations with a dense system of order 3M, which is what makes it cheap enough for every
co-simulation step.

The same Newton iteration, bordered with one extra unknown (the voltage) and one extra equation, serves charge
control (phi C = q), the location of events (for example sigma2 at the ring = 0) and pseudo-arclength continuation
(``continuation``).

Accuracy and failure
--------------------
Newton stops when its estimated error in the nodal values is below ``xtol`` (default 1e-11); the discretisation
error is estimated from the decay of the Chebyshev coefficients of r and lambda1 (``TubeState.resolution_error``)
and the solver raises rather than return a state whose estimate exceeds ``max_resolution_error``. When Newton
does not converge, or a state would leave the domain of the Gent law, it raises ``SolverError`` naming the load
and the reason; it never returns NaN.
"""
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .chebyshev import HalfGrid
from .errors import LimitExceeded, ParameterError, SolverError, check_range
from .material import GENT_MARGIN, GentDielectric
from . import membranes

#: ranges that the solver is validated for (tests/test_range.py); outside them it refuses with ParameterError
ASPECT_RANGE = (0.05, 20.0)
FORCE_RANGE = (0.05, 5.0)
#: Jlim: at least 1; at most 1e8, where the Gent law is the neo-Hookean one to 1e-7 at these stretches (and beyond
#: which the bound on the pre-stretch, max_prestretch, can no longer be bracketed in double precision)
JLIM_RANGE = (1.0, 1e8)


@dataclass(frozen=True)
class Tube:
    """A tube in normalised form: aspect ``L/B``, hoop pre-stretch ``b/B``, Gent constant ``Jlim``."""

    aspect: float
    prestretch: float
    jlim: float = 120.0

    def __post_init__(self):
        check_range("aspect L/B", self.aspect, *ASPECT_RANGE)
        check_range("Jlim", self.jlim, *JLIM_RANGE)
        bmax = self.material.max_prestretch()
        try:
            check_range("pre-stretch b/B", self.prestretch, lo=1.0, hi=bmax, hi_open=True)
        except ParameterError as e:  # say where the upper limit comes from
            raise ParameterError(f"{e} (the Gent limit of Jlim = {self.jlim:g}: b^2 + 2/b - 3 < Jlim)"
                                 if "must be <" in str(e) else str(e)) from None

    @cached_property
    def material(self):
        return GentDielectric(self.jlim)


def check_force(force):
    """Normalised force f = P/(2 pi mu B H): the membrane carries no compression, and the solver is validated in
    FORCE_RANGE."""
    f = check_range("force P/(2 pi mu B H)", force, lo=0.0, lo_open=True)
    return check_range("force P/(2 pi mu B H)", f, *FORCE_RANGE)


def default_nodes(aspect):
    """Number of Chebyshev intervals (odd) for a tube: enough for a discretisation error near 1e-9 (see the
    convergence table of ``detube bench solver``); the ring boundary layer of long tubes needs more points."""
    n = int(round(25 + 3.0 * aspect))
    return n + 1 if n % 2 == 0 else n


def rest_shape(tube, f, Z):
    """A starting shape at zero voltage, at heights Z: the clamped membrane's stretch at the rings, relaxing towards
    the uniaxial state in the middle of a long tube over a length of the order of the radius. Returns
    (r, theta - pi/2, lambda1)."""
    mat, b, half = tube.material, tube.prestretch, 0.5 * tube.aspect
    l1c = membranes.clamped_rest_stretch(mat, b, f)
    l1u = membranes.unclamped_rest_stretch(mat, f)
    ru = l1u ** -0.5
    delta = 0.5 * (b + ru)
    w = np.cosh(Z / delta) / np.cosh(half / delta)
    r = ru + (b - ru) * w
    l1 = l1c * w + l1u * (1 - w)
    drdZ = (b - ru) * np.sinh(Z / delta) / (delta * np.cosh(half / delta))
    t = -np.arcsin(np.clip(drdZ / l1, -0.9, 0.9))
    return r, t, l1


MAX_NODES = 401


class ResolutionError(SolverError):
    """The state is solved, but the grid is too coarse for the requested accuracy; use ``TubeSolver.refined``."""


class Extra:
    """One extra scalar equation g(y, phi) = 0 with phi as an extra unknown (a bordered Newton system)."""

    def __call__(self, solver, y, phi, lin):
        """Return (g, dg/dy, dg/dphi) at (y, phi); ``lin`` is the Linearisation there."""
        raise NotImplementedError


class ChargeEquation(Extra):
    """phi C(y) = q: charge control."""

    def __init__(self, q):
        self.q = q

    def __call__(self, solver, y, phi, lin):
        cap, dcap = solver.capacitance_and_gradient(y)
        return phi * cap - self.q, phi * dcap, cap


class RingHoopStress(Extra):
    """s2 at the ring = 0: loss of tension (sigma2 = s2 lambda2 has the sign of s2)."""

    def __call__(self, solver, y, phi, lin):
        m = solver.m
        s1, s2, d11, d12, d22, s1p, s2p = lin.parts
        g = np.zeros(3 * m)
        g[0] = d22[0]
        g[2 * m] = d12[0]
        return s2[0], g, s2p[0]


class Linearisation:
    """The Jacobian of the collocation equations at one point, kept in its sparse block form.

    The rows of the algebraic equation (R3) and the columns of lambda1 couple node by node (diagonal blocks), so
    lambda1 is eliminated exactly (a Schur complement that only changes diagonals) and each Newton step solves a
    dense system of order 2M instead of 3M: about a third of the cost. ``a[i][j]`` is the diagonal of block
    d R_i / d y_j (the differentiation matrices are added by the solver), ``p`` the derivative of R by phi,
    ``q`` by the force.
    """

    __slots__ = ("a01", "a02", "a10", "a11", "a12", "a20", "a21", "a22", "p2", "p3", "q2", "q3", "parts")

    def __init__(self, solver, y, phi, f, parts, sn, cs):
        s1, s2, d11, d12, d22, s1p, s2p = parts
        sn2f = sn * sn / f
        self.parts = parts
        self.a01 = y[2 * solver.m:] * sn
        self.a02 = -cs
        self.a10 = d22 * sn2f
        self.a11 = 2.0 * s2 * sn * cs / f
        self.a12 = d12 * sn2f
        self.a20 = d12 * sn / f
        self.a21 = s1 * cs / f
        self.a22 = d11 * sn / f
        self.p2 = s2p * sn2f
        self.p3 = s1p * sn / f
        self.q2 = -s2 * sn2f / f
        self.q3 = -s1 * sn / (f * f)


class TubeSolver:
    """Collocation solver for one tube. ``nodes`` is the (odd) number of Chebyshev intervals of the full tube.

    >>> s = TubeSolver(Tube(aspect=0.5, prestretch=3.0)).solve(voltage=0.5, force=1.0)
    >>> round(s.separation, 6) > 0
    True
    """

    def __init__(self, tube, nodes=None, xtol=1e-11, max_iter=40, max_resolution_error=1e-6):
        self.tube = tube
        self.mat = tube.material
        self.grid = HalfGrid(nodes or default_nodes(tube.aspect))
        self.xtol = xtol
        self.max_iter = max_iter
        self.max_resolution_error = max_resolution_error
        m = self.m = self.grid.m
        k = 2.0 / tube.aspect  # d/dZ = (2/L) d/dx
        self._kD_even = k * self.grid.D_even
        self._kD_odd = k * self.grid.D_odd
        K = np.zeros((2 * m, 2 * m))
        K[:m, :m] = self._kD_even
        K[0, :] = 0.0
        K[0, 0] = 1.0  # r(ring) = b replaces the kinematic equation at the ring point
        K[m:, m:] = self._kD_odd
        self._K0 = K
        i = np.arange(m)
        self._d00 = i[1:] * (2 * m + 1)                  # flat indices of the diagonals of the four blocks
        self._d01 = i[1:] * (2 * m) + m + i[1:]
        self._d10 = (m + i) * (2 * m) + i
        self._d11 = (m + i) * (2 * m + 1)
        self._wL = self.grid.w * tube.aspect  # sum(wL * u) = int_{-L/2}^{L/2} u dZ for even u
        self._kappa = 1e3  # estimate of the quadratic-convergence constant (updated by newton)

    # ------------------------------------------------------------------ equations
    def unpack(self, y):
        m = self.m
        return y[:m], y[m:2 * m], y[2 * m:]

    def residual(self, y, phi, f):
        """Residual of the collocation equations and its Linearisation at (y, phi, f)."""
        m = self.m
        r, t, l1 = y[:m], y[m:2 * m], y[2 * m:]
        parts = self.mat.stress_jacobian(l1, r, phi)
        s1, s2 = parts[0], parts[1]
        sn, cs = np.cos(t), -np.sin(t)  # sin(theta), cos(theta) with theta = pi/2 + t
        R = np.empty(3 * m)
        R[:m] = self._kD_even @ r - l1 * cs
        R[0] = r[0] - self.tube.prestretch
        R[m:2 * m] = self._kD_odd @ t + s2 * sn * sn / f
        R[2 * m:] = s1 * sn / f - 1.0
        return R, Linearisation(self, y, phi, f, parts, sn, cs)

    def linear_solve(self, lin, b, border=None):
        """Solve J d = b for the full Jacobian J (3M unknowns), or the bordered system with ``border`` =
        (column of J for the extra unknown phi, 3M-vector row for the extra equation, corner), b of length 3M+1.

        Without a border ``b`` may have several columns. lambda1 is eliminated node by node (see
        ``Linearisation``).
        """
        m = self.m
        a22 = lin.a22
        if np.min(np.abs(a22)) < 1e-12 * max(1.0, np.max(np.abs(a22))):
            raise SolverError("the axial balance is singular at a node (d s1 / d lambda1 = 0): a local "
                              "electromechanical instability of the membrane")
        c0 = lin.a02 / a22
        c0[0] = 0.0
        c1 = lin.a12 / a22
        K = self._K0.copy()
        K.flat[self._d00] += -c0[1:] * lin.a20[1:]
        K.flat[self._d01] = (lin.a01 - c0 * lin.a21)[1:]
        K.flat[self._d10] = lin.a10 - c1 * lin.a20
        K.flat[self._d11] += lin.a11 - c1 * lin.a21
        b = np.asarray(b, dtype=float)
        b3 = b[2 * m:3 * m]
        rhs = np.empty((2 * m + (border is not None),) + b.shape[1:])
        rhs[:m] = b[:m] - (c0 * b3.T).T
        rhs[m:2 * m] = b[m:2 * m] - (c1 * b3.T).T
        if border is None:
            dd = np.linalg.solve(K, rhs)
            d3 = ((b3.T - lin.a20 * dd[:m].T - lin.a21 * dd[m:].T) / a22).T
            return np.concatenate((dd, d3))
        col, row, corner = border
        col3 = col[2 * m:]
        gl = row[2 * m:] / a22
        A = np.empty((2 * m + 1, 2 * m + 1))
        A[:2 * m, :2 * m] = K
        A[:m, 2 * m] = col[:m] - c0 * col3
        A[m:2 * m, 2 * m] = col[m:2 * m] - c1 * col3
        A[2 * m, :m] = row[:m] - gl * lin.a20
        A[2 * m, m:2 * m] = row[m:2 * m] - gl * lin.a21
        A[2 * m, 2 * m] = corner - gl @ col3
        rhs[2 * m] = b[3 * m] - (gl @ b3)
        dd = np.linalg.solve(A, rhs)
        d3 = (b3 - lin.a20 * dd[:m] - lin.a21 * dd[m:2 * m] - dd[2 * m] * col3) / a22
        return np.concatenate((dd[:2 * m], d3, dd[2 * m:]))

    def phi_column(self, lin):
        m = self.m
        return np.concatenate((np.zeros(m), lin.p2, lin.p3))

    def force_column(self, lin):
        m = self.m
        return np.concatenate((np.zeros(m), lin.q2, lin.q3))

    def capacitance_and_gradient(self, y):
        """Normalised capacitance C = int l1^2 l2^2 dZ over the tube (units 2 pi B^2 eps / H) and dC/dy."""
        r, _, l1 = self.unpack(y)
        a = l1 * r
        cap = float(self._wL @ (a * a))
        g = np.zeros(3 * self.m)
        g[:self.m] = self._wL * 2.0 * a * l1
        g[2 * self.m:] = self._wL * 2.0 * a * r
        return cap, g

    def separation_and_gradient(self, y):
        """Normalised separation l/B = int l1 sin(theta) dZ over the tube, and its gradient."""
        _, t, l1 = self.unpack(y)
        sep = float(self._wL @ (l1 * np.cos(t)))
        g = np.zeros(3 * self.m)
        g[self.m:2 * self.m] = -self._wL * l1 * np.sin(t)
        g[2 * self.m:] = self._wL * np.cos(t)
        return sep, g

    # ------------------------------------------------------------------ Newton
    def _admissible(self, y):
        """Positive stretches, a meridian that does not turn over, inside the Gent limit (NaN fails each test)."""
        m = self.m
        r, t, l1 = y[:m], y[m:2 * m], y[2 * m:]
        if not (r.min() > 0.0 and l1.min() > 0.0 and np.abs(t).max() < 0.5 * np.pi):
            return False
        return bool(self.mat.gent_fraction(l1, r).max() < 1.0)

    def newton(self, y, phi, f, extra=None, max_iter=None):
        """Newton's method from ``y`` (and ``phi``); with ``extra``, phi is an unknown too.

        Returns (y, phi, iterations, lin) at the converged point, ``lin`` the Linearisation there (one Newton
        step old, which is what sensitivities need to within the tolerance). Raises SolverError on failure.
        Steps are damped (halved) until the iterate stays in the domain of the Gent law and, on the plain system,
        the residual decreases.
        """
        y = np.array(y, dtype=float)
        max_iter = max_iter or self.max_iter
        if not self._admissible(y):
            raise SolverError("initial guess is outside the domain of the Gent law", value=phi)
        n = 3 * self.m
        prev = None
        step = np.inf
        R, lin = self.residual(y, phi, f)
        for it in range(1, max_iter + 1):
            if extra is None:
                d = self.linear_solve(lin, -R)
                dp = 0.0
                norm0 = np.max(np.abs(R))
            else:
                g, gy, gp = extra(self, y, phi, lin)
                d = self.linear_solve(lin, -np.append(R, g), border=(self.phi_column(lin), gy, gp))
                dp = d[n]
                d = d[:n]
                norm0 = max(np.max(np.abs(R)), abs(g))
            if not np.all(np.isfinite(d)) or not np.isfinite(dp):
                raise SolverError(f"non-finite Newton step at phi = {phi:.6g}, f = {f:.6g}", value=phi)
            step = max(np.max(np.abs(d)), abs(dp))
            # error left after this step: |d| theta/(1 - theta) with the contraction theta of the last two steps,
            # or, on the first step, kappa |d|^2 with the largest quadratic-convergence constant kappa seen lately
            # on this tube; when it is below xtol the step is taken without evaluating the residual again
            if prev is not None and step < 0.5 * prev:
                theta = step / prev
                self._kappa = max(0.5 * self._kappa, step / (prev * prev))
                done = step * theta / (1.0 - theta) <= self.xtol
            else:
                done = prev is None and self._kappa * step * step <= self.xtol
            if done or step <= 1e-14:
                yn = y + d
                if self._admissible(yn):
                    return yn, phi + dp, it, lin
            lam = 1.0
            while True:
                yn, pn = y + lam * d, phi + lam * dp
                if self._admissible(yn):
                    Rn, linn = self.residual(yn, pn, f)
                    normn = np.max(np.abs(Rn))
                    if np.isfinite(normn) and (extra is not None or normn < norm0 or norm0 < 1e-8 or lam < 1e-3):
                        break
                lam *= 0.5
                if lam < 1e-4:
                    raise SolverError(f"Newton cannot stay in the domain of the Gent law at phi = {phi:.6g}, "
                                      f"f = {f:.6g}", value=phi, limit="gent_limit")
            y, phi, R, lin = yn, pn, Rn, linn
            if lam == 1.0 and prev is None and step <= self.xtol:
                return y, phi, it, lin
            prev = lam * step if lam == 1.0 else None
        raise SolverError(f"Newton did not converge in {max_iter} iterations at phi = {phi:.6g}, f = {f:.6g} "
                          f"(last step {step:.2e})", value=phi)

    # ------------------------------------------------------------------ guesses
    def rest_guess(self, f):
        """Nodal values of ``rest_shape`` (a starting shape at zero voltage)."""
        r, t, l1 = rest_shape(self.tube, f, 0.5 * self.tube.aspect * self.grid.x)
        return np.concatenate((r, t, l1))

    def _cold_rest(self, f):
        """The rest state (zero voltage) without a guess: Newton from ``rest_shape``; failing that, continuation in
        the aspect ratio from a short tube; failing that, continuation in the force from a larger one."""
        try:
            return self.newton(self.rest_guess(f), 0.0, f, max_iter=80)[0]
        except SolverError:
            pass
        try:
            return self._aspect_homotopy(f)
        except SolverError:
            pass
        f_hi = max(2.0, 4.0 * f)
        y = self._aspect_homotopy(f_hi)
        fk, step = f_hi, 0.5
        gent_max = 1.0 - GENT_MARGIN

        def gent(yy):
            return float(np.max(self.mat.gent_fraction(yy[2 * self.m:], yy[:self.m])))

        while fk > f:
            fn = max(f, fk * (1.0 - step))
            try:
                yn = self.newton(y, 0.0, fn)[0]
                self._state(yn, 0.0, fn, 0, None)  # ResolutionError if the grid no longer resolves it
            except ResolutionError:
                raise
            except SolverError:
                step *= 0.5
                if step < 1e-6:
                    raise SolverError(
                        f"no rest state found for L/B = {self.tube.aspect:g}, b/B = {self.tube.prestretch:g} under "
                        f"force {f:g}: following it down from force {f_hi:g}, Newton's method fails below force "
                        f"{fk:.6g} (largest (I-3)/Jlim there {gent(y):.3f})", value=f, limit=fk) from None
                continue
            if gent(yn) >= gent_max:
                # the rest state reaches the Gent margin between fn and fk: locate the force by bisection
                lo, hi, ylo = fn, fk, y
                while hi - lo > 1e-10 * hi:
                    mid = 0.5 * (lo + hi)
                    ym = self.newton(ylo, 0.0, mid)[0]
                    if gent(ym) >= gent_max:
                        lo = mid
                    else:
                        hi, ylo = mid, ym
                raise LimitExceeded(
                    f"no taut rest state for L/B = {self.tube.aspect:g}, b/B = {self.tube.prestretch:g} under "
                    f"force {f:g}: below force {hi:.8g} the rest state passes the Gent limit margin "
                    f"((I-3)/Jlim > {gent_max:g}): the force is too small to hold the pre-stretched tube open "
                    "against its hoop tension", "gent_limit", value=f, limit=hi)
            y, fk = yn, fn
            step = min(0.5, step * 1.5)
        return y

    def _aspect_homotopy(self, f):
        y = None
        for a in np.geomspace(min(0.5, self.tube.aspect), self.tube.aspect, 12):
            s = TubeSolver(Tube(a, self.tube.prestretch, self.tube.jlim), nodes=self.grid.n, xtol=self.xtol)
            y = s.newton(s.rest_guess(f) if y is None else y, 0.0, f, max_iter=80)[0]
        return y

    # ------------------------------------------------------------------ public API
    def solve(self, voltage, force, guess=None, previous=None):
        """Equilibrium under normalised voltage and force.

        ``guess`` is a TubeState to start from (warm start) or None; with ``previous`` as well (the state before
        ``guess`` on the same path) the start is extrapolated linearly along the load path, which saves about one
        Newton iteration per step. Without a guess the solver finds the rest state and ramps the voltage; if a
        warm start fails it ramps from the guess. Raises ``SolverError`` if no equilibrium is found. The state may
        lie past a limit of the model (see ``TubeState.limits``): the caller decides what that means.
        """
        phi = check_range("voltage", voltage, lo=0.0)
        f = check_force(force)
        if guess is not None:
            y0 = guess.y
            if previous is not None:
                dold = np.array([guess.voltage - previous.voltage, guess.force - previous.force])
                dnew = np.array([phi - guess.voltage, f - guess.force])
                nn = dold @ dold
                if nn > 0:
                    y1 = guess.y + (dold @ dnew / nn) * (guess.y - previous.y)
                    if self._admissible(y1):
                        y0 = y1
            try:
                y, phi, it, lin = self.newton(y0, phi, f)
                return self._state(y, phi, f, it, lin)
            except ResolutionError:
                raise  # solved, but the grid is too coarse: the caller refines (solve_resolved)
            except SolverError:
                start = guess
        else:
            start = None
        return self._ramp(start, phi, f)

    def solve_charge(self, charge, force, guess=None):
        """Equilibrium under normalised charge q = Q/(2 pi B^2 sqrt(mu eps)) and force (charge control)."""
        q = check_range("charge", charge, lo=0.0)
        f = check_force(force)
        eq = ChargeEquation(q)
        if guess is None:
            guess = self.solve(0.0, f)
            if q > 0:
                # first voltage estimate from the rest capacitance
                guess = self._state(guess.y, q / guess.capacitance, f, 0, None)
        try:
            y, phi, it, lin = self.newton(guess.y, guess.voltage, f, extra=eq)
        except SolverError:
            # ramp the charge from the rest state
            s = self.solve(0.0, f)
            for qk in np.linspace(0, q, 17)[1:]:
                y, phi, it, lin = self.newton(s.y, s.voltage, f, extra=ChargeEquation(qk))
                s = self._state(y, phi, f, it, lin)
        if phi < 0:
            if phi > -1e-12:
                phi = 0.0 if q < 1e-14 else -phi  # round-off at vanishing charge; the model is even in phi
            else:
                raise SolverError(f"charge control gave a negative voltage {phi:.6g} for charge {q:.6g}", value=q)
        return self._state(y, phi, f, it, lin)

    def _ramp(self, start, phi, f):
        """Continue from ``start`` (or the rest state under f) to (phi, f) along the straight load path in
        (voltage, force), in ever more steps; a warm start that cannot be continued is retried once from the
        rest state under f (a large force change near a limit can block the straight path)."""
        warm = start is not None
        if start is None:
            y = self._cold_rest(f)
            start = self._state(y, 0.0, f, 0, None)
            if phi == 0.0:
                return self.solve(0.0, f, guess=start)
        p0, f0 = start.voltage, start.force
        n = 8
        while True:
            s = start
            try:
                for a in np.linspace(0.0, 1.0, n + 1)[1:]:
                    pk, fk = p0 + (phi - p0) * a, f0 + (f - f0) * a
                    y, pk, it, lin = self.newton(s.y, pk, fk)
                    s = self._state(y, pk, fk, it, lin)
                return s
            except ResolutionError:
                raise
            except SolverError as e:
                n *= 4
                if n > 512:
                    if warm and f0 != f:
                        return self._ramp(None, phi, f)
                    raise SolverError(f"no equilibrium found at voltage {phi:.6g} (force {f:.6g}): {e}. "
                                      "The voltage may lie past a snap-through; trace the curve with "
                                      "`detube curve` or use charge control.", value=phi) from None

    def _state(self, y, phi, f, it, lin):
        st = TubeState(self, y, float(phi), float(f), it, lin)
        if self.max_resolution_error is not None:
            err = st.resolution_error
            if err > self.max_resolution_error:
                raise ResolutionError(f"discretisation too coarse: estimated error {err:.2e} > "
                                      f"{self.max_resolution_error:.0e} with {self.grid.n} intervals at "
                                      f"phi = {phi:.6g}; use more nodes", value=phi, limit=self.grid.n)
        return st

    def refined(self, factor=1.5):
        """A solver for the same tube with about ``factor`` times as many points (same tolerances)."""
        n = int(self.grid.n * factor) | 1
        if n > MAX_NODES:
            raise SolverError(f"the boundary layer at the rings is too thin to resolve with {MAX_NODES} Chebyshev "
                              f"intervals (L/B = {self.tube.aspect:g}, b/B = {self.tube.prestretch:g}): the "
                              "hoop tension far exceeds the axial force; raise the force or shorten the tube",
                              limit=MAX_NODES)
        return TubeSolver(self.tube, nodes=n, xtol=self.xtol, max_iter=self.max_iter,
                          max_resolution_error=self.max_resolution_error)

    def transfer(self, state):
        """A state of this solver's grid interpolated from a state on another grid (a starting guess)."""
        if state.solver.grid.n == self.grid.n:
            return state
        g, x = state.solver.grid, self.grid.x
        y = np.concatenate((g.interpolate(state.r, x, +1), g.interpolate(state.y[g.m:2 * g.m], x, -1),
                            g.interpolate(state.lambda1, x, +1)))
        return TubeState(self, y, state.voltage, state.force, 0, None)

    def solve_resolved(self, voltage, force, guess=None):
        """``solve``, moving to finer solvers while the discretisation error estimate is too large.
        Returns (state, solver) where solver is the one that resolved it."""
        solver = self
        while True:
            try:
                g = solver.transfer(guess) if guess is not None else None
                return solver.solve(voltage, force, guess=g), solver
            except ResolutionError:
                solver = solver.refined()


@dataclass
class TubeState:
    """One equilibrium. Fields are normalised (MODEL.md): lengths by B, stresses by mu, field by sqrt(mu/eps).

    Node arrays run from the ring (index 0, Z = L/2) towards the middle. ``Z``, ``r``, ``z``, ``theta``,
    ``lambda1``, ``lambda2``, ``sigma1``, ``sigma2``, ``field``; scalars ``separation`` (l/B), ``charge``
    (Q/(2 pi B^2 sqrt(mu eps))), ``capacitance`` (C/(2 pi B^2 eps/H)), ``max_field``, ``field_ratio``, ...
    """

    solver: TubeSolver
    y: np.ndarray
    voltage: float
    force: float
    iterations: int
    lin: object = field(default=None, repr=False)

    # what it shares with the wrinkled state (wrinkling.WrinkledCylinder): the membrane is taut
    wrinkled = False
    state_name = "taut"
    wrinkled_length = 0.0

    @property
    def tube(self):
        return self.solver.tube

    @property
    def Z(self):
        return 0.5 * self.tube.aspect * self.solver.grid.x

    @property
    def r(self):
        return self.y[:self.solver.m]

    @property
    def theta(self):
        return 0.5 * np.pi + self.y[self.solver.m:2 * self.solver.m]

    @property
    def lambda1(self):
        return self.y[2 * self.solver.m:]

    @property
    def lambda2(self):
        return self.r

    @cached_property
    def _stresses(self):
        return self.solver.mat.true_stresses(self.lambda1, self.lambda2, self.voltage)

    @property
    def sigma1(self):
        return self._stresses[0]

    @property
    def sigma2(self):
        return self._stresses[1]

    @property
    def field(self):
        return self.solver.mat.field(self.lambda1, self.lambda2, self.voltage)

    @cached_property
    def z(self):
        """Axial position of each node, z(0) = 0."""
        g = self.solver.grid
        return 0.5 * self.tube.aspect * (g.D_odd_inv @ (self.lambda1 * np.sin(self.theta)))

    @cached_property
    def separation(self):
        return self.solver.separation_and_gradient(self.y)[0]

    @cached_property
    def capacitance(self):
        return self.solver.capacitance_and_gradient(self.y)[0]

    @property
    def charge(self):
        return self.voltage * self.capacitance

    @property
    def ring_hoop_stress(self):
        return float(self.sigma2[0])

    @property
    def min_hoop_stress(self):
        """The smallest true hoop stress along the tube: loss of tension where it reaches zero. For the paper's
        cases it sits at the ring; with a large pre-stretch it can sit inside the tube, between points."""
        return self.hoop_stress_minimum[1]

    @cached_property
    def hoop_stress_minimum(self):
        """(Z, sigma2) of the smallest true hoop stress along the tube, from the interpolating polynomials of r and
        lambda1, not only at the points: an interior minimum can be a narrow dip between two points (b/B = 6: a dip
        to -0.021 mu next to a point whose value is 0). At each local minimum of the nodal values the slope of
        sigma2 (Chebyshev derivative at that point) says on which side the polynomial goes lower; Brent's method
        finds the minimum in that interval, Z to about 1e-12 of L/2, wherever the slope could take it to zero or
        below the smallest nodal value. Elsewhere - sigma2 clearly positive, far from loss of tension - the
        smallest nodal value stands (within a slope times an interval of the true one), which keeps the common
        case at the cost of one slope per local minimum."""
        from scipy.optimize import minimize_scalar

        g, mat, phi = self.solver.grid, self.solver.mat, self.voltage
        sig = self.sigma2
        x, m = g.x, g.m

        def at(xs):
            xs = np.atleast_1d(xs)
            return mat.true_stresses(g.interpolate(self.lambda1, xs, +1), g.interpolate(self.r, xs, +1), phi)[1]

        best = (float(x[int(np.argmin(sig))]), float(np.min(sig)))
        left = np.concatenate(([np.inf], sig[:-1]))
        right = np.concatenate((sig[1:], [sig[-1]]))
        mins = np.nonzero((sig <= left) & (sig <= right))[0]
        # d sigma2/dx at the local minima, sigma2 = s2 r: d12 r l1' + (d22 r + s2) r'  (' = d/dx; nominal s2)
        r = self.r[mins]
        _, s2n, _, d12, d22, _, _ = mat.stress_jacobian(self.lambda1[mins], r, phi)
        slopes = d12 * r * (g.D_even[mins] @ self.lambda1) + (d22 * r + s2n) * (g.D_even[mins] @ self.r)
        for i, slope in zip(mins, slopes):
            if slope > 0:      # lower towards the middle (smaller x)
                lo, hi = (x[i + 1] if i + 1 < m else 0.0), x[i]
            elif slope < 0 and i > 0:
                lo, hi = x[i], x[i - 1]
            else:
                continue
            if sig[i] - abs(slope) * (hi - lo) >= min(best[1], 0.0):
                continue  # even falling at this slope across the interval it stays positive (or above the best)
            res = minimize_scalar(lambda t: float(at(t)[0]), bounds=(lo, hi), method="bounded",
                                  options={"xatol": 1e-12})
            if res.fun < best[1]:
                best = (float(res.x), float(res.fun))
        return 0.5 * self.tube.aspect * best[0], best[1]

    def weakest_point(self, strength):
        """(Z, E, E_b) where E_b - E is smallest along the tube for a ``breakdown.BreakdownStrength``: over the
        points and the middle, Z = 0, which is not a point (odd number of intervals) and where a strength rising
        with the thinning faster than the field (exponent > 1) is weakest."""
        g = self.solver.grid
        l1 = np.append(self.lambda1, g.at_centre(self.lambda1))
        l2 = np.append(self.lambda2, g.at_centre(self.r))
        E, Eb = self.solver.mat.field(l1, l2, self.voltage), strength.at(l1, l2)
        i = int(np.argmin(Eb - E))
        return (float(self.Z[i]) if i < self.Z.size else 0.0), float(E[i]), float(Eb[i])

    def breakdown_margin(self, strength):
        """min (E_b - E) along the tube (``weakest_point``): zero at breakdown."""
        _, E, Eb = self.weakest_point(strength)
        return Eb - E

    @property
    def max_field(self):
        return float(np.max(self.field))

    @property
    def centre_radius(self):
        return self.solver.grid.at_centre(self.r)

    @property
    def field_ratio(self):
        """Field at the ring over field at the middle."""
        f = self.lambda1 * self.lambda2
        return float(f[0] / self.solver.grid.at_centre(f))

    @property
    def elastic_energy(self):
        """Elastic energy of the membrane, in units of 2 pi mu B^2 H: int Ws/mu dZ over the tube."""
        return float(self.solver._wL @ self.solver.mat.energy(self.lambda1, self.lambda2))

    @property
    def gent_fraction(self):
        """Largest (I - 3)/Jlim along the tube (1 is the Gent limit)."""
        return float(np.max(self.solver.mat.gent_fraction(self.lambda1, self.lambda2)))

    @cached_property
    def resolution_error(self):
        """Estimate of the discretisation error: the size of the highest Chebyshev coefficients of r and lambda1
        relative to their largest, from the values at the points."""
        tail = self.solver.grid.tail
        return float(max(np.max(np.abs(tail @ u)) / np.max(np.abs(u)) for u in (self.r, self.lambda1)))

    def sensitivities(self):
        """Derivatives of separation and charge with respect to voltage and force at fixed other load.

        Returns a dict with ``dsep_dphi``, ``dsep_df``, ``dq_dphi``, ``dq_df``, ``dcap_dphi``, ``dcap_df``
        (normalised), from the Jacobian of the converged Newton iteration (implicit differentiation).
        """
        cached = self.__dict__.get("_sensitivities")
        if cached is not None:
            return dict(cached)
        s = self.solver
        lin = self.lin if self.lin is not None else s.residual(self.y, self.voltage, self.force)[1]
        dy = s.linear_solve(lin, -np.column_stack((s.phi_column(lin), s.force_column(lin))))
        sep, gs = s.separation_and_gradient(self.y)
        cap, gc = s.capacitance_and_gradient(self.y)
        dsep = gs @ dy
        dcap = gc @ dy
        out = {
            "dsep_dphi": float(dsep[0]),
            "dsep_df": float(dsep[1]),
            "dq_dphi": float(cap + self.voltage * dcap[0]),
            "dq_df": float(self.voltage * dcap[1]),
            "dcap_dphi": float(dcap[0]),
            "dcap_df": float(dcap[1]),
        }
        self.__dict__["_sensitivities"] = out
        return dict(out)

    @property
    def limits(self):
        """Which limits this state is past: a dict of booleans."""
        return {
            "tension_lost": bool(self.min_hoop_stress < 0.0),
            "gent_limit": bool(self.gent_fraction >= 1.0),
        }
