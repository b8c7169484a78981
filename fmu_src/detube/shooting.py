"""Independent ODE-based solutions of the tube problem: the paper's shooting method, and scipy's solve_bvp.

Both integrate the same first-order system in Z (normalised as in ``tube``), with lambda1 carried as a state whose
derivative follows from differentiating the axial balance s1 sin(theta) = f along Z:

    r'  = l1 cos(theta)
    theta' = -(s2 / s1) sin(theta)
    l1' = -(d12 r' sin(theta) + s1 cos(theta) theta') / (d11 sin(theta))
    z'  = l1 sin(theta),    c' = l1^2 r^2        (separation and capacitance integrals)

The starting lambda1 solves the axial balance itself (as in the paper, section III), so the balance holds along the
solution to the integration tolerance. They exist to cross-check the collocation solver (tests) and as baselines
in ``detube bench solver``; they are slower, and shooting loses accuracy on long tubes because the end radius
depends on the middle radius like exp(L/B).
"""
import numpy as np
from scipy.integrate import solve_bvp, solve_ivp
from scipy.optimize import brentq

from .errors import SolverError
from . import membranes
from .tube import rest_shape


def _rhs(mat, phi, f):
    def rhs(Z, y):
        r, th, l1 = y[0], y[1], y[2]
        s1, s2, d11, d12, d22, _, _ = mat.stress_jacobian(l1, r, phi)
        sn, cs = np.sin(th), np.cos(th)
        dr = l1 * cs
        dth = -(s2 / s1) * sn
        dl1 = -(d12 * dr * sn + s1 * cs * dth) / (d11 * sn)
        return np.array([dr, dth, dl1, l1 * sn, (l1 * r) ** 2])

    return rhs


def _axial_stretch(mat, r, phi, f):
    """lambda1 with s1(l1, r, phi) = f at theta = pi/2: the root nearest the Gent-admissible lower end."""
    lo, hi = membranes.clamped_stretch_range(mat, r)
    a = np.geomspace(lo * (1 + 1e-9), hi * (1 - 1e-9), 400)
    g = mat.stresses(a, r, phi)[0] - f
    k = np.nonzero(np.sign(g[:-1]) != np.sign(g[1:]))[0]
    if k.size == 0:
        raise SolverError(f"no axial stretch balances force {f:g} at radius {r:g}, voltage {phi:g}")
    i = k[0]
    return brentq(lambda x: mat.stresses(x, r, phi)[0] - f, a[i], a[i + 1], xtol=1e-15, rtol=1e-15)


class ShootingResult:
    def __init__(self, tube, phi, f, sol, r0, shots):
        half = 0.5 * tube.aspect
        end = sol.y[:, -1]
        self.voltage, self.force = phi, f
        self.centre_radius = r0
        self.separation = 2.0 * end[3]
        self.capacitance = 2.0 * end[4]
        self.charge = phi * self.capacitance
        self.shots = shots
        self.ring_radius_error = end[0] - tube.prestretch
        self.sol = sol
        self.half = half


def shoot(tube, voltage, force, rtol=1e-11, xtol=1e-14):
    """The paper's shooting method: guess r(0), solve lambda1(0) from the axial balance, integrate from the middle
    to the ring (DOP853), and adjust r(0) (Brent's method) until r(L/2) = b.

    Returns a ShootingResult (separation, capacitance, charge, centre_radius, shots). Raises SolverError when no
    bracket of r(0) is found.
    """
    mat = tube.material
    phi, f = float(voltage), float(force)
    b, half = tube.prestretch, 0.5 * tube.aspect
    rhs = _rhs(mat, phi, f)
    shots = [0]

    def run(r0, dense=False):
        shots[0] += 1
        l10 = _axial_stretch(mat, r0, phi, f)

        def escape(Z, y):  # the radius runs away or the meridian turns over: the miss is decided
            return min(y[0] - 0.02 * b, 10.0 * b - y[0], y[1] - 1e-3, np.pi - 1e-3 - y[1])

        escape.terminal = True
        sol = solve_ivp(rhs, (0.0, half), [r0, 0.5 * np.pi, l10, 0.0, 0.0], method="DOP853", rtol=rtol,
                        atol=rtol * 1e-2, events=escape, dense_output=dense)
        return sol

    def miss(r0):
        sol = run(r0)
        if sol.status == 1:  # stopped by the escape event
            return 1.0 if sol.y[0, -1] > b else -1.0
        if not sol.success:
            raise SolverError(f"shooting: integration failed from r(0) = {r0:g}: {sol.message}")
        return sol.y[0, -1] - b

    hi = b
    if miss(hi) < 0:
        hi = b
        while miss(hi) < 0:
            hi *= 1.1
            if hi > 10 * b:
                raise SolverError("shooting: no middle radius above the ring radius reaches the ring")
    lo = hi
    while True:
        lo *= 0.9
        if miss(lo) < 0:
            break
        if lo < 0.02 * b:
            raise SolverError("shooting: no bracket for the middle radius")
    r0 = brentq(miss, lo, hi if lo != hi else b, xtol=xtol, rtol=4 * np.finfo(float).eps)
    sol = run(r0, dense=True)
    return ShootingResult(tube, phi, f, sol, r0, shots[0])


def bvp(tube, voltage, force, tol=1e-8, nodes=20, guess=None):
    """The same problem by ``scipy.integrate.solve_bvp`` (collocation with mesh adaption), as a baseline.

    Boundary conditions: theta(0) = pi/2, s1(0) = f, z(0) = 0, c(0) = 0, r(L/2) = b. Returns a dict with
    ``separation``, ``capacitance``, ``charge``, ``mesh`` (number of mesh points) and the scipy result ``sol``.
    """
    mat = tube.material
    phi, f = float(voltage), float(force)
    b, half = tube.prestretch, 0.5 * tube.aspect
    rhs = _rhs(mat, phi, f)

    def bc(ya, yb):
        s1 = mat.stresses(ya[2], ya[0], phi)[0]
        return np.array([ya[1] - 0.5 * np.pi, s1 - f, ya[3], ya[4], yb[0] - b])

    if guess is None:
        Z = np.linspace(0.0, half, nodes)
        r, t, l1 = rest_shape(tube, f, Z)
        y = np.vstack([r, 0.5 * np.pi + t, l1, np.cumsum(l1) * Z[1], np.cumsum((l1 * r) ** 2) * Z[1]])
    else:
        Z, y = guess
    sol = solve_bvp(rhs, bc, Z, y, tol=tol, max_nodes=100000)
    if not sol.success:
        raise SolverError(f"solve_bvp failed at phi = {phi:g}: {sol.message}")
    end = sol.y[:, -1]
    return {"separation": 2.0 * end[3], "capacitance": 2.0 * end[4], "charge": 2.0 * phi * end[4],
            "mesh": sol.x.size, "sol": sol}


class _NoRelaxedState(Exception):
    pass


def relaxed_trajectory(tube, voltage, force, r0, l1_0=None, rtol=1e-9, window=0.1):
    """Integrate the relaxed (tension-field) tube equations from the middle, r(0) = r0, theta(0) = pi/2, to the
    ring height Z = L/2 or until they cannot go on; an independent check of ``wrinkling``'s statements, built on
    ``material.relaxed_stresses`` alone:

        r' = l1 cos(theta),   theta' = -(s2r / s1r) sin(theta),   s1r(l1, r) sin(theta) = f

    with (s1r, s2r) the relaxed stresses of envelope stretches (l1, r). l1 is followed continuously: at each
    step it is the root of the axial balance within ``window`` (relative) of its last value. ``l1_0`` picks the
    starting root (default: the taut one, as in ``shoot``). Returns a dict: ``reached`` (Z = L/2 was reached),
    ``Z``, ``r``, ``theta``, ``l1`` (at the last point), ``states`` (state codes met), and ``reason`` when it
    stopped early (``no_relaxed_state``: the balance has no root near the last l1, ``escape``).
    """
    from .material import WRINKLED_HOOP, material_stretches, relaxed_stresses

    mat = tube.material
    phi, f = float(voltage), float(force)
    half = 0.5 * tube.aspect
    last = {"l1": _axial_stretch(mat, r0, phi, f) if l1_0 is None else float(l1_0)}
    seen = set()

    def axial(r, th):
        S = f / np.sin(th)
        a = last["l1"]
        t = a  # the taut root by Newton first (cheap); accepted if it is taut and near the last value
        for _ in range(30):
            s1, s2, d11 = mat.stress_jacobian(t, r, phi)[:3]
            step = (s1 - S) / d11
            t -= step
            if not 0 < t < 10 * a:
                break
            if abs(step) < 1e-14 * t:
                if mat.stresses(t, r, phi)[1] >= 0.0 and abs(t - a) <= window * a:
                    last["l1"] = t
                    return t
                break
        if "m2" in last:  # then the wrinkled root: Newton on s1(l1, m2) = S, s2(l1, m2) = 0 from the last pair
            t, m = a, last["m2"]
            for _ in range(30):
                s1, s2, d11, d12, d22 = mat.stress_jacobian(t, m, phi)[:5]
                det = d11 * d22 - d12 * d12
                dt = ((s1 - S) * d22 - s2 * d12) / det
                dm = (s2 * d11 - (s1 - S) * d12) / det
                t, m = t - dt, m - dm
                if abs(dt) < 1e-14 * t and abs(dm) < 1e-14 * m:
                    if m >= r and abs(t - a) <= window * a:
                        last["l1"], last["m2"] = t, m
                        return t
                    break
        x = a * np.linspace(1.0 - window, 1.0 + window, 41)
        g = relaxed_stresses(mat, x, np.full(x.size, r), phi)[0] - S
        k = np.nonzero(np.sign(g[:-1]) != np.sign(g[1:]))[0]
        if k.size == 0:
            raise _NoRelaxedState
        i = k[np.argmin(np.abs(x[k] - a))]
        l1 = brentq(lambda t: float(relaxed_stresses(mat, np.array([t]), np.array([r]), phi)[0][0]) - S,
                    x[i], x[i + 1], xtol=1e-14, rtol=1e-14)
        last["l1"] = l1
        m1, m2, st = material_stretches(mat, np.array([l1]), np.array([r]), phi)
        if st[0] == WRINKLED_HOOP:
            last["m2"] = float(m2[0])
        return l1

    def rhs(Z, y):
        r, th = y
        l1 = axial(r, th)
        s1, s2, st = relaxed_stresses(mat, np.array([l1]), np.array([r]), phi)
        seen.add(int(st[0]))
        return [l1 * np.cos(th), -(s2[0] / s1[0]) * np.sin(th)]

    def escape(Z, y):
        return min(y[0] - 0.02 * tube.prestretch, 10 * tube.prestretch - y[0], y[1] - 1e-3, np.pi - 1e-3 - y[1])

    escape.terminal = True
    Zs, ys = [0.0], [np.array([r0, 0.5 * np.pi])]
    reason = None
    # stepped in pieces so that a stop keeps the last good point
    for Z0, Z1 in zip(np.linspace(0, half, 201)[:-1], np.linspace(0, half, 201)[1:]):
        try:
            sol = solve_ivp(rhs, (Z0, Z1), ys[-1], method="RK45", rtol=rtol, atol=rtol * 1e-2, events=escape)
        except _NoRelaxedState:
            reason = "no_relaxed_state"
            break
        Zs.append(sol.t[-1])
        ys.append(sol.y[:, -1])
        if sol.status == 1:
            reason = "escape"
            break
    return {"reached": reason is None, "Z": Zs[-1], "r": float(ys[-1][0]), "theta": float(ys[-1][1]),
            "l1": last["l1"], "states": sorted(seen), "reason": reason}
