"""Chebyshev collocation on [-1, 1] reduced to one half by parity, optionally on a mapped coordinate.

The tube is symmetric about its middle: r, lambda1 and the stresses are even in Z, theta - pi/2 and z are odd.
With an odd number N of Chebyshev intervals the N + 1 Gauss-Lobatto points s_j = cos(j pi / N) come in mirror pairs
and none lies at s = 0. A function of known parity is fixed by its values at the M = (N + 1)/2 points with s > 0,
and differentiation, integration and interpolation fold onto those M values. Two consequences matter:

* the symmetry conditions (theta(0) = pi/2, z(0) = 0) hold exactly by construction, not as equations;
* the points cluster only at s = 1, the clamped ring.

The tube's coordinate x = 2Z/L need not be the Chebyshev variable s itself: with a ``LayerMap`` the points sit at
x_j = x(s_j) for an odd, increasing map, which puts a share of them in a layer inside the tube (where a weak force
against a large hoop tension folds the meridian from radial to axial over a length ~ f/s2; see ``tube``). The
operators below are all with respect to x; the map only moves the points. A function smooth in x stays smooth in s
(the map is analytic), so the convergence stays geometric, at a rate set by the layer's width relative to the map's.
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


class LayerMap:
    """An odd, increasing map of [-1, 1] onto itself that crowds points at layers x = +-x_k of widths e_k.

    Given through its inverse, s(x) = c (x + sum_k a_k [asinh((x - x_k)/e_k) + asinh((x + x_k)/e_k)]), with the
    a_k chosen so that the layers together take ``share`` of the Chebyshev variable's range, in equal parts (c
    normalises s(1) = 1). s'(x) peaks at each +-x_k and falls like 1/|x - x_k| outside it, so the density of
    points (Chebyshev in s) is raised there (doubled within e_k of x_k for one layer of share 0.5 at 101
    intervals) and stays Chebyshev-like elsewhere; the map is
    analytic off x = +-x_k +- i e_k, so a solution with a layer of width ~ e_k converges geometrically in s.
    A centre 0 is a layer at the middle of the tube (its two terms coincide), 1 one at the ring. ``layers`` is a
    sequence of (centre, width). x(s) is found to round-off by Newton's method safeguarded by bisection (``x``).
    """

    def __init__(self, layers, share=0.5):
        layers = tuple((float(c), float(e)) for c, e in layers)
        if not layers or not 0.0 < share < 1.0 or any(not (0.0 <= c <= 1.0 and e > 0.0) for c, e in layers):
            raise ValueError(f"layer map: centres must lie in [0, 1], widths be > 0, share in (0, 1): {layers}, "
                             f"{share}")
        self.layers, self.share = layers, float(share)
        self._x0 = np.array([c for c, _ in layers])[:, None]
        self._e = np.array([e for _, e in layers])[:, None]
        jump = (np.arcsinh((1.0 - self._x0) / self._e) + np.arcsinh((1.0 + self._x0) / self._e))
        # each layer's a_k * jump_k is share / ((1 - share) * K) of the linear part's range 1
        self._a = share / ((1.0 - share) * len(layers) * jump)
        self.c = 1.0 / (1.0 + float(np.sum(self._a * jump)))

    @property
    def width(self):
        """The narrowest layer's width."""
        return min(e for _, e in self.layers)

    def s(self, x):
        x = np.asarray(x, dtype=float)
        x0, e = self._x0, self._e
        return self.c * (x + np.sum(self._a * (np.arcsinh((x - x0) / e) + np.arcsinh((x + x0) / e)), axis=0))

    def ds(self, x):
        x = np.asarray(x, dtype=float)
        x0, e = self._x0, self._e
        return self.c * (1.0 + np.sum(self._a * (1.0 / np.sqrt((x - x0) ** 2 + e * e)
                                                 + 1.0 / np.sqrt((x + x0) ** 2 + e * e)), axis=0))

    def x(self, s):
        """The map itself, x(s): Newton's method safeguarded by bisection (s(x) is increasing), each point started
        from a bracket read off a table of s(x) at points that resolve every layer, so that a handful of steps
        reach round-off. (Plain Newton from x = s overshoots across a layer narrower than about 0.02 and cycles;
        the points it returned were then not the map's images of the Chebyshev points, and the operators built on
        them were wrong.) Raises ValueError if it does not converge."""
        s = np.asarray(s, dtype=float)
        t = [np.linspace(-1.0, 1.0, 513)]
        for c, e in self.layers:
            u = e * np.sinh(np.linspace(-1.0, 1.0, 257) * np.arcsinh(2.0 / e))
            t += [c + u, -c + u]
        xt = np.unique(np.clip(np.concatenate(t), -1.0, 1.0))
        st = self.s(xt)
        i = np.clip(np.searchsorted(st, s), 1, xt.size - 1)
        lo, hi = xt[i - 1], xt[i]
        x = lo + (hi - lo) * (s - st[i - 1]) / (st[i] - st[i - 1])
        for _ in range(60):
            g = self.s(x) - s
            below = g < 0.0
            lo = np.where(below, x, lo)
            hi = np.where(below, hi, x)
            xn = x - g / self.ds(x)
            xn = np.where((xn >= lo) & (xn <= hi), xn, 0.5 * (lo + hi))
            step = np.abs(xn - x).max()
            x = xn
            if step <= 1e-15:
                return x
        if np.abs(self.s(x) - s).max() > 1e-13:
            raise ValueError(f"{self!r}: the inverse map did not converge")
        return x

    def __repr__(self):
        return "LayerMap(" + ", ".join(f"{c:.6g}+-{e:.3g}" for c, e in self.layers) + f"; share {self.share:g})"


class HalfGrid:
    """Parity-folded Chebyshev operators on the M = (N+1)/2 points x_j > 0 (x_0 = 1 is the ring).

    Attributes: ``x`` (points, in the tube's coordinate x = 2Z/L), ``D_even``/``D_odd`` (d/dx of an even/odd
    function, as values at the points), ``w`` (weights so that sum(w * u) = integral_0^1 u dx for even u),
    ``D_odd_inv`` (integration of an even function to the odd one that vanishes at 0), ``tail`` (the four highest
    Chebyshev coefficients, in the Chebyshev variable s, of an even function from its values), ``map`` (None or the
    ``LayerMap``).
    """

    def __init__(self, n, map=None):
        if n < 3 or n % 2 == 0:
            raise ValueError(f"the number of Chebyshev intervals must be odd and >= 3, not {n}")
        s, D, w, bw = _full(n)
        m = (n + 1) // 2
        self.n, self.m, self.map = n, m, map
        self.s = s[:m].copy()
        mirror = D[:m, ::-1][:, :m]
        D_even = D[:m, :m] + mirror
        D_odd = D[:m, :m] - mirror
        w = w[:m].copy()
        if map is None:
            self.x = self.s
            self.D_even, self.D_odd, self.w = D_even, D_odd, w
        else:
            self.x = map.x(self.s)
            self.x[0] = 1.0
            dsdx = map.ds(self.x)
            self.D_even = dsdx[:, None] * D_even   # d/dx = (ds/dx) d/ds
            self.D_odd = dsdx[:, None] * D_odd
            self.w = w / dsdx                      # dx = ds / (ds/dx)
        self.D_odd_inv = np.linalg.inv(self.D_odd)
        # value at x = 0 (s = 0: the map is odd) of an even function: barycentric formula with mirrored values
        t = bw / (0.0 - s)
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
        """Values at points ``xi`` in [-1, 1] (tube coordinate x) of the interpolant of the given parity (+1 even,
        -1 odd): the polynomial in the Chebyshev variable s."""
        s, _, _, bw = _full(self.n)
        full = np.concatenate([u, parity * u[::-1]])
        xi = np.atleast_1d(np.asarray(xi, dtype=float))
        if self.map is not None:
            xi = self.map.s(xi)
        d = xi[:, None] - s[None, :]
        exact = np.isclose(d, 0.0, atol=1e-15)
        d[exact] = 1.0
        t = bw[None, :] / d
        out = (t @ full) / t.sum(axis=1)
        hit = exact.any(axis=1)
        out[hit] = full[exact.argmax(axis=1)[hit]]
        return out
