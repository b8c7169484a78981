"""Parity-folded Chebyshev operators are exact on polynomials of their degree."""
import numpy as np
import pytest

from detube.chebyshev import HalfGrid


@pytest.mark.parametrize("n", [5, 11, 31])
def test_derivatives_integrals_and_interpolation_are_exact_on_polynomials(n):
    g = HalfGrid(n)
    x = g.x
    even = 3 * x ** 4 - x ** 2 + 0.5          # degree 4 <= n - 1
    odd = x ** 5 - 2 * x ** 3 + x             # degree 5 <= n
    assert g.D_even @ even == pytest.approx(12 * x ** 3 - 2 * x, abs=1e-10)
    assert g.D_odd @ odd == pytest.approx(5 * x ** 4 - 6 * x ** 2 + 1, abs=1e-10)
    assert g.w @ even == pytest.approx(3 / 5 - 1 / 3 + 0.5, abs=1e-13)
    assert g.at_centre(even) == pytest.approx(0.5, abs=1e-12)
    xi = np.linspace(-1, 1, 7)
    assert g.interpolate(odd, xi, -1) == pytest.approx(xi ** 5 - 2 * xi ** 3 + xi, abs=1e-12)
    # D_odd^-1 integrates an even function to the odd one vanishing at 0
    assert g.D_odd_inv @ (5 * x ** 4 - 6 * x ** 2 + 1) == pytest.approx(odd, abs=1e-10)
    # the tail is the Chebyshev coefficients of degrees n-3..n (numpy's conversion is the oracle): zero for the
    # degree-4 polynomial when n >= 9, its top coefficients when n = 5
    cheb = np.zeros(n + 1)
    cheb[:5] = np.polynomial.chebyshev.poly2cheb([0.5, 0.0, -1.0, 0.0, 3.0])
    assert g.tail @ even == pytest.approx(cheb[n - 3:], abs=1e-12)


def test_even_n_is_refused():
    with pytest.raises(ValueError, match="odd"):
        HalfGrid(10)
