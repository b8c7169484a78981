"""Chebyshev collocation on [-1, 1] reduced to one half by parity.

The tube is symmetric about its middle: r, lambda1 and the stresses are even in Z, theta - pi/2 and z are odd.
With an odd number N of Chebyshev intervals the N + 1 Gauss-Lobatto points x_j = cos(j pi / N) come in mirror pairs
and none lies at x = 0. A function of known parity is fixed by its values at the M = (N + 1)/2 points with x > 0,
and differentiation, integration and interpolation fold onto those M values. Two consequences matter:

* the symmetry conditions (theta(0) = pi/2, z(0) = 0) hold exactly by construction, not as equations;
* the points cluster only at x = 1, the clamped ring, where the boundary layer of a long tube sits.
"""
from functools import lru_cache

import numpy as np


@lru_cache(maxsize=64)
def _full(n):
    """Gauss-Lobatto points, differentiation matrix and Clenshaw-Curtis weights on [-1, 1] (Trefethen)."""
    j = np.arange(n + 1)
    x = np.cos(np.pi * j / n)
    c = np.where((j == 0) | (j == n), 2.0, 1.0) * (-1.0) ** j
    X = x[:, None] - x[None, :]
    D = np.outer(c, 1.0 / c) / (X + np.eye(n + 1))
    D -= np.diag(D.sum(axis=1))
    # Clenshaw-Curtis weights
    theta = np.pi * j / n
    w = np.zeros(n + 1)
    v = np.ones(n - 1)
    inner = slice(1, n)
    if n % 2 == 0:
        w[0] = w[n] = 1.0 / (n * n - 1)
        for k in range(1, n // 2):
            v -= 2.0 * np.cos(2 * k * theta[inner]) / (4 * k * k - 1)
        v -= np.cos(n * theta[inner]) / (n * n - 1)
    else:
        w[0] = w[n] = 1.0 / (n * n)
        for k in range(1, (n - 1) // 2 + 1):
            v -= 2.0 * np.cos(2 * k * theta[inner]) / (4 * k * k - 1)
    w[inner] = 2.0 * v / n
    # barycentric weights of the Lobatto points
    bw = (-1.0) ** j
    bw[0] *= 0.5
    bw[n] *= 0.5
    return x, D, w, bw


class HalfGrid:
    """Parity-folded Chebyshev operators on the M = (N+1)/2 points x_j > 0 (x_0 = 1 is the ring).

    Attributes: ``x`` (points), ``D_even``/``D_odd`` (derivative of an even/odd function, as values at the points),
    ``w`` (weights so that sum(w * u) = integral_0^1 u dx for even u), ``D_odd_inv`` (integration of an even
    function to the odd one that vanishes at 0).
    """

    def __init__(self, n):
        if n < 3 or n % 2 == 0:
            raise ValueError(f"the number of Chebyshev intervals must be odd and >= 3, not {n}")
        x, D, w, bw = _full(n)
        m = (n + 1) // 2
        self.n, self.m = n, m
        self.x = x[:m].copy()
        mirror = D[:m, ::-1][:, :m]
        self.D_even = D[:m, :m] + mirror
        self.D_odd = D[:m, :m] - mirror
        self.D_odd_inv = np.linalg.inv(self.D_odd)
        self.w = w[:m].copy()
        # value at x = 0 of an even function: barycentric formula with mirrored values
        t = bw / (0.0 - x)
        t /= t.sum()
        self.centre = t[:m] + t[::-1][:m]
        # the four highest Chebyshev coefficients of an even function from its values (for error estimates)
        eye = np.eye(m)
        full = np.vstack([eye, eye[::-1]])  # (n+1) x m: values at all points
        ext = np.vstack([full, full[-2:0:-1]])
        coef = np.real(np.fft.fft(ext, axis=0))[: n + 1] / n
        coef[n] /= 2
        self.tail = coef[n - 3:].copy()

    def at_centre(self, u_even):
        """Value at x = 0 of the even polynomial with values ``u_even`` at the points."""
        return float(self.centre @ u_even)

    def interpolate(self, u, xi, parity):
        """Values at points ``xi`` in [-1, 1] of the polynomial of the given parity (+1 even, -1 odd)."""
        x, _, _, bw = _full(self.n)
        full = np.concatenate([u, parity * u[::-1]])
        xi = np.atleast_1d(np.asarray(xi, dtype=float))
        d = xi[:, None] - x[None, :]
        exact = np.isclose(d, 0.0, atol=1e-15)
        d[exact] = 1.0
        t = bw[None, :] / d
        out = (t @ full) / t.sum(axis=1)
        hit = exact.any(axis=1)
        out[hit] = full[exact.argmax(axis=1)[hit]]
        return out
