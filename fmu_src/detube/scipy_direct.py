"""The scipy routines the solver calls from its first solve on, without the ``__init__`` of ``scipy.optimize`` and
``scipy.linalg``, which import the whole of both packages: most of the time a fresh FMU instance took to set up
(``detube bench fmu``, the set-up rows).

Brent's root finder and LAPACK (f2py's ``_flapack``; for the kernel, the routines of the OpenBLAS scipy bundles,
or else ``cython_lapack``'s C functions) are scipy's compiled modules, loaded from their files: the ones
``scipy.optimize.brentq`` and ``scipy.linalg.lapack`` call, so the results are the same to the last bit. Each is
registered under its own name, so that scipy, imported later in the process, uses the same module; where scipy's layout is not the one expected, the public
modules are imported instead. The bounded scalar minimiser is pure Python in scipy, transcribed here
(``minimize_bounded``). ``tests/test_scipy_direct.py`` holds all of them to scipy's answers."""
import importlib.machinery
import importlib.util
import operator
import os
import sys
from types import SimpleNamespace

import numpy as np

#: scipy.optimize.brentq's defaults
XTOL, RTOL, MAXITER = 2e-12, 4 * np.finfo(float).eps, 100


def _scipy_folder():
    """scipy's package folder, found without running its ``__init__`` (version checks and helpers the compiled
    modules do not need); None without scipy."""
    spec = importlib.util.find_spec("scipy")
    if spec is None or not spec.submodule_search_locations:
        return None
    return list(spec.submodule_search_locations)[0]


def _extension(package, name):
    """The compiled module scipy.<package>.<name>, loaded from its file; None where there is none (or it does not
    load)."""
    full = f"scipy.{package}.{name}"
    if full in sys.modules:
        return sys.modules[full]
    scipy_folder = _scipy_folder()
    if scipy_folder is None:
        return None
    folder = os.path.join(scipy_folder, package)
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = os.path.join(folder, name + suffix)
        if not os.path.isfile(path):
            continue
        spec = importlib.util.spec_from_file_location(full, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[full] = module
        try:
            spec.loader.exec_module(module)
        except (ImportError, OSError):
            del sys.modules[full]
            return None
        return module
    return None


def _lapack():
    m = _extension("linalg", "_flapack")
    if m is None or not all(hasattr(m, n) for n in ("dgesv", "dgetrf", "dgetrs")):
        from scipy.linalg import lapack as m
    return m


#: LAPACK's double routines as ``scipy.linalg.lapack`` has them (dgesv, dgetrf, dgetrs)
lapack = _lapack()


def lapack_address(name):
    """The address of LAPACK's Fortran routine ``name`` (``dgetrf``) in the OpenBLAS that scipy's wheels bundle
    (``scipy.libs/libscipy_openblas*.so``, 32-bit integers, its symbols prefixed ``scipy_``): the function that
    ``_flapack`` and ``cython_lapack`` call, reached without loading ``cython_lapack``, whose import runs scipy's
    ``__init__`` (most of a first FMU instance's instantiate). None where scipy is laid out otherwise (a distribution's scipy
    on the system's LAPACK, a 64-bit integer build): ``cython_lapack`` is the way then."""
    import ctypes
    import glob

    scipy_folder = _scipy_folder()
    if scipy_folder is None:
        return None
    libs = os.path.join(os.path.dirname(scipy_folder), "scipy.libs")
    found = [p for p in glob.glob(os.path.join(libs, "libscipy_openblas*.so*"))
             if not os.path.basename(p).startswith("libscipy_openblas64")]
    if len(found) != 1:
        return None
    try:
        fn = getattr(ctypes.CDLL(found[0]), f"scipy_{name}_")   # the loaded library's handle, if loaded already
    except (OSError, AttributeError):
        return None
    return ctypes.cast(fn, ctypes.c_void_p).value


def cython_lapack():
    """``scipy.linalg.cython_lapack``: its ``__pyx_capi__`` holds the C functions of LAPACK."""
    m = _extension("linalg", "cython_lapack")
    if m is None or not hasattr(m, "__pyx_capi__"):
        from scipy.linalg import cython_lapack as m
    return m


def brentq(f, a, b, args=(), xtol=XTOL, rtol=RTOL, maxiter=MAXITER, full_output=False, disp=True):
    """``scipy.optimize.brentq``: a root of f in [a, b] (f(a), f(b) of opposite signs) by Brent's method, to
    |x - x0| <= xtol + rtol |x0|, with the same arguments, compiled routine, results and errors (ValueError for
    a bracket without a sign change or a NaN value of f, RuntimeError past ``maxiter`` when ``disp``). With
    ``full_output`` returns (x, r), r with ``iterations``, ``function_calls`` and ``converged``."""
    zeros = _extension("optimize", "_zeros")
    if zeros is None or not hasattr(zeros, "_brentq"):
        from scipy.optimize import brentq as scipy_brentq

        return scipy_brentq(f, a, b, args=args, xtol=xtol, rtol=rtol, maxiter=maxiter, full_output=full_output,
                            disp=disp)
    if not isinstance(args, tuple):
        args = (args,)
    maxiter = operator.index(maxiter)
    if xtol <= 0:
        raise ValueError(f"xtol too small ({xtol:g} <= 0)")
    if rtol < RTOL:
        raise ValueError(f"rtol too small ({rtol:g} < {RTOL:g})")

    def checked(x, *fargs):   # as scipy: a NaN stops the search
        fx = f(x, *fargs)
        if np.isnan(fx):
            raise ValueError(f"The function value at x={x} is NaN; solver cannot continue.")
        return fx

    r = zeros._brentq(checked, a, b, xtol, rtol, maxiter, args, full_output, disp)
    if not full_output:
        return r
    x, calls, iterations, flag = r
    return x, SimpleNamespace(root=x, iterations=iterations, function_calls=calls, converged=flag == 0)


def minimize_bounded(func, lo, hi, xatol=1e-5, maxiter=500):
    """``scipy.optimize.minimize_scalar(func, bounds=(lo, hi), method="bounded", options={"xatol": xatol,
    "maxiter": maxiter})``: the minimum of func on [lo, hi] by Brent's bounded method (golden sections and
    parabolic steps), to ``xatol`` in x. Returns r with ``x``, ``fun``, ``status`` (0 converged, 1 out of
    iterations, 2 NaN), ``success`` and ``nfev``. A transcription of scipy's ``_minimize_scalar_bounded`` (scipy
    1.17, BSD-3-Clause), operation for operation, so the same result to the last bit; it is pure Python in
    scipy, where importing it imports all of scipy.optimize."""
    if not (np.size(lo) == 1 and np.isfinite(lo) and np.size(hi) == 1 and np.isfinite(hi)):
        raise ValueError("Optimization bounds must be finite scalars.")
    if lo > hi:
        raise ValueError("The lower bound exceeds the upper bound.")
    flag = 0
    sqrt_eps = np.sqrt(2.2e-16)
    golden_mean = 0.5 * (3.0 - np.sqrt(5.0))
    a, b = lo, hi
    fulc = a + golden_mean * (b - a)
    nfc, xf = fulc, fulc
    rat = e = 0.0
    x = xf
    fx = func(x)
    num = 1
    fu = np.inf
    ffulc = fnfc = fx
    xm = 0.5 * (a + b)
    tol1 = sqrt_eps * np.abs(xf) + xatol / 3.0
    tol2 = 2.0 * tol1
    while np.abs(xf - xm) > (tol2 - 0.5 * (b - a)):
        golden = 1
        if np.abs(e) > tol1:   # a parabolic step, if it falls inside and shrinks
            golden = 0
            r = (xf - nfc) * (fx - ffulc)
            q = (xf - fulc) * (fx - fnfc)
            p = (xf - fulc) * q - (xf - nfc) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                p = -p
            q = np.abs(q)
            r = e
            e = rat
            if (np.abs(p) < np.abs(0.5 * q * r)) and (p > q * (a - xf)) and (p < q * (b - xf)):
                rat = (p + 0.0) / q
                x = xf + rat
                if ((x - a) < tol2) or ((b - x) < tol2):
                    si = np.sign(xm - xf) + ((xm - xf) == 0)
                    rat = tol1 * si
            else:
                golden = 1
        if golden:
            e = a - xf if xf >= xm else b - xf
            rat = golden_mean * e
        si = np.sign(rat) + (rat == 0)
        x = xf + si * np.maximum(np.abs(rat), tol1)
        fu = func(x)
        num += 1
        if fu <= fx:
            if x >= xf:
                a = xf
            else:
                b = xf
            fulc, ffulc = nfc, fnfc
            nfc, fnfc = xf, fx
            xf, fx = x, fu
        else:
            if x < xf:
                a = x
            else:
                b = x
            if (fu <= fnfc) or (nfc == xf):
                fulc, ffulc = nfc, fnfc
                nfc, fnfc = x, fu
            elif (fu <= ffulc) or (fulc == xf) or (fulc == nfc):
                fulc, ffulc = x, fu
        xm = 0.5 * (a + b)
        tol1 = sqrt_eps * np.abs(xf) + xatol / 3.0
        tol2 = 2.0 * tol1
        if num >= maxiter:
            flag = 1
            break
    if np.isnan(xf) or np.isnan(fx) or np.isnan(fu):
        flag = 2
    fun = np.asarray(fx)[()]
    return SimpleNamespace(x=np.reshape(xf, fun.shape)[()], fun=fun, status=flag, success=flag == 0, nfev=num)
