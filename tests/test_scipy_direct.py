"""scipy's compiled routines loaded without their packages (detube.scipy_direct): the same answers as the public
scipy functions to the last bit, the same errors, and scipy imported afterwards in the process shares them."""
import math
import subprocess
import sys

import pytest
from scipy.optimize import brentq as scipy_brentq

from detube.scipy_direct import brentq


@pytest.mark.parametrize("f, a, b, kw", [
    (lambda x: x * x - 2.0, 0.0, 2.0, {}),
    (lambda x: math.cos(x) - x, 0.0, 1.0, {"xtol": 1e-15, "rtol": 1e-15}),
    (lambda x: math.exp(x) - 1e3, -5.0, 20.0, {"xtol": 1e-13}),
    (lambda x, c: math.tanh(x) - c, -3.0, 3.0, {"args": (0.3,), "maxiter": 60}),
])
def test_brentq_is_scipys_to_the_last_bit(f, a, b, kw):
    assert brentq(f, a, b, **kw) == scipy_brentq(f, a, b, **kw)
    assert brentq(f, a, b, full_output=True, disp=False, **kw)[0] == scipy_brentq(f, a, b, **kw)


def test_brentq_refuses_as_scipy_does():
    with pytest.raises(ValueError, match="different signs"):
        brentq(lambda x: x * x + 1.0, -1.0, 1.0)
    with pytest.raises(ValueError, match="NaN"):
        brentq(lambda x: math.nan if x > 0.5 else -1.0, 0.0, 1.0)
    with pytest.raises(RuntimeError):
        brentq(lambda x: x ** 3 - 0.3, 0.0, 1.0, xtol=1e-300, maxiter=3)


def test_the_fmu_model_imports_neither_scipy_optimize_nor_scipy_linalg_and_scipy_after_it_shares_the_modules():
    code = ("import sys, detube.fmu.model as m, detube.scipy_direct as d\n"
            "print(sorted(k for k in ('scipy.optimize', 'scipy.linalg') if k in sys.modules))\n"
            "import scipy.linalg, scipy.optimize\n"
            "from scipy.linalg import cython_lapack, lapack\n"
            "print(cython_lapack is d.cython_lapack(), lapack.dgesv is d.lapack.dgesv)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.stdout.split("\n")[:2] == ["[]", "True True"], p.stdout + p.stderr


@pytest.mark.parametrize("f, lo, hi, xatol", [
    (lambda x: (x - 0.3) ** 2, 0.0, 1.0, 1e-12),
    (lambda x: math.cos(3.0 * x) + 0.1 * x, 0.0, 2.0, 1e-13),
    (lambda x: abs(x - 1.7), 1.0, 3.0, 1e-10),
    (lambda x: x ** 4 - x, -1.0, 0.0, 1e-5),   # the minimum at an end
])
def test_the_bounded_minimiser_is_scipys_to_the_last_bit(f, lo, hi, xatol):
    from scipy.optimize import minimize_scalar

    from detube.scipy_direct import minimize_bounded

    ref = minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": xatol})
    r = minimize_bounded(f, lo, hi, xatol=xatol)
    assert (r.x, r.fun, r.status, r.nfev) == (ref.x, ref.fun, ref.status, ref.nfev)


def test_the_kernels_lapack_is_the_routine_scipy_calls_and_loading_it_runs_no_scipy_init():
    """``lapack_address('dgetrf')``, called through ctypes, factorises as ``scipy.linalg.lapack.dgetrf`` does, to the
    last bit (the same OpenBLAS routine); and the solver with its kernel loads in a process that never runs scipy's
    ``__init__``."""
    import ctypes

    import numpy as np
    from scipy.linalg import lapack

    from detube.scipy_direct import lapack_address

    address = lapack_address("dgetrf")
    if address is None:
        pytest.skip("this scipy does not bundle its OpenBLAS (the kernel takes cython_lapack's routine then)")
    a = np.random.default_rng(3).standard_normal((37, 37))
    lu0, piv0, info0 = lapack.dgetrf(a)
    c_int_p = ctypes.POINTER(ctypes.c_int)
    getrf = ctypes.CFUNCTYPE(None, c_int_p, c_int_p, ctypes.c_void_p, c_int_p, ctypes.c_void_p, c_int_p)(address)
    lu, piv, n, info = np.asfortranarray(a.copy()), np.zeros(37, dtype=np.int32), ctypes.c_int(37), ctypes.c_int(-9)
    getrf(ctypes.byref(n), ctypes.byref(n), lu.ctypes.data, ctypes.byref(n), piv.ctypes.data, ctypes.byref(info))
    assert info.value == info0 == 0
    assert np.array_equal(lu, lu0) and np.array_equal(piv - 1, piv0)   # LAPACK's pivots count from 1, f2py's from 0

    code = ("import sys, numpy as np\nfrom detube import kernel\nfrom detube.tube import Tube, TubeSolver\n"
            "st = TubeSolver(Tube(2.0, 3.0)).solve(0.1, 1.0)\n"
            "print(kernel.residual is not None, 'scipy' in sys.modules, float(st.separation))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    on, scipy_loaded, _ = p.stdout.split()
    assert (on, scipy_loaded) == ("True", "False"), p.stdout + p.stderr
