"""The solver's hot loop compiled (``kernel.c``), called through ctypes: ``TubeSolver.residual`` (the Gent
dielectric's stresses and their derivatives, the collocation residual and the Newton step's ``Linearisation``), a
state's stresses, and the bordered Newton step (assembly of the reduced matrix, LU and back-substitutions with
scipy's own LAPACK) - each one call instead of tens of numpy calls on arrays of 10 to 100 values, where each numpy
call costs about as much as its arithmetic. The numpy code in ``tube.py`` and ``material.py`` stays: it is the
reference the tests hold this to (the same results to round-off, most of them to the bit), and what runs where no
kernel can be had.

``residual``, ``state_stresses``, ``bordered``, ``bordered_back``, ``hoop_min`` (the common cases of a state's
smallest hoop stress), ``admissible`` and ``resolution`` (a state's resolution estimate) are the loaded functions,
or None each. Where ``kernel.c`` is (a checkout, an installed package) they come from its build with gcc (``$CC``)
into the cache folder (``$DETUBE_CACHE`` or ``~/.cache/detube``) under the hash of the source, once per machine and
source; inside the FMU, which ships no source, from the ``_kernel.so`` compiled next to this module when the FMU was
built. No compiler, a failed build or ``DETUBE_KERNEL=0`` in the environment: None, and the solver runs its numpy
code (about twice the time a curve point).
"""
import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from .paths import cache_root, make_shared

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "kernel.c"
SHIPPED = HERE / "_kernel.so"
#: the sizes of the functions' output blocks, in multiples of the half grid's number of points m
OUT_BLOCK, STATE_BLOCK = 24, 6


class CompileError(RuntimeError):
    pass


def compile_shared(sources, dest, flags=(), libs=(), what="a shared library"):
    """Compile C ``sources`` into the shared library ``dest`` with gcc (``$CC``): the command, and its errors in
    a CompileError. Written to a temporary name and moved into place, so that processes building at once (Dask
    workers, FMU instances) never load a half-written file."""
    cc = shutil.which(os.environ.get("CC", "gcc"))
    if cc is None:
        raise CompileError(f"no C compiler (gcc) found: it is needed to build {what}")
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=dest.parent)
    os.close(fd)
    cmd = [cc, "-O2", "-Wall", "-shared", "-fPIC", *flags, "-o", tmp, *map(str, sources), *libs]
    try:
        try:
            p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        except subprocess.TimeoutExpired:
            raise CompileError(f"compiling {what} took more than 300 s: {' '.join(cmd)}") from None
        if p.returncode != 0:
            raise CompileError(f"compiling {what} failed: {' '.join(cmd)}\n{p.stderr}")
        make_shared(tmp)  # mkstemp's file is 0600: a library others load (the FMU's) must be readable
        os.replace(tmp, dest)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return dest


def build(dest):
    """``kernel.c`` compiled to ``dest`` (plain IEEE arithmetic: no -ffast-math, no contraction into FMA)."""
    return compile_shared([SOURCE], dest, flags=["-ffp-contract=off"], libs=["-lm"], what="the solver's kernel")


#: the signatures of scipy's exported LAPACK routines that kernel.c calls (32-bit integers, Fortran convention)
LAPACK_SIGNATURES = {"dgetrf": "void (int *, int *, {d} *, int *, int *, int *)",
                     "dgetrs": "void (char *, int *, int *, {d} *, int *, int *, {d} *, int *, int *)"}
DOUBLE_NAMES = ("double", "__pyx_t_5scipy_6linalg_13cython_lapack_d")


def _load():
    if os.environ.get("DETUBE_KERNEL", "1") == "0":
        return (None,) * 7
    if SOURCE.exists():  # a checkout or an installed package: the build of this source (never a stale copy)
        try:
            path = cache_root() / f"kernel-{hashlib.sha256(SOURCE.read_bytes()).hexdigest()[:16]}.so"
            if not path.exists():
                build(path)
        except Exception:  # no compiler, no home, an unwritable cache: the numpy code runs
            return (None,) * 7
    elif SHIPPED.exists():  # inside the FMU, which ships the library compiled with it and not the source
        path = SHIPPED
    else:
        return (None,) * 7
    try:
        lib = ctypes.CDLL(str(path))
        fns = (lib.detube_residual, lib.detube_state_stresses, lib.detube_bordered, lib.detube_bordered_back,
               lib.detube_hoop_min, lib.detube_admissible, lib.detube_resolution)
        lib.detube_set_lapack(ctypes.c_void_p(_lapack("dgetrf")), ctypes.c_void_p(_lapack("dgetrs")))
    except (OSError, AttributeError, KeyError, ValueError):
        return (None,) * 7
    p, d, i = ctypes.c_void_p, ctypes.c_double, ctypes.c_int
    for fn, args in zip(fns, ([i, p, d, d, d, d, p, p, p, p], [i, p, d, d, p], [i, p, p, p, d, p, d, p, p],
                              [i, p, p, p, p], [i, p, p, p, d, p, p, p, p], [i, p, d], [i, i, p, p])):
        fn.argtypes, fn.restype = args, ctypes.c_int
    fns[6].restype = ctypes.c_double  # the resolution estimate
    return fns


def _lapack(name):
    """The address of scipy's LAPACK routine ``name``: the Fortran routine of the OpenBLAS scipy bundles
    (``scipy_direct.lapack_address``), or else ``scipy.linalg.cython_lapack``'s exported C function (the same
    library, which ``scipy.linalg.lapack`` calls too)."""
    from .scipy_direct import cython_lapack, lapack_address

    address = lapack_address(name)
    if address:
        return address

    capsule = cython_lapack().__pyx_capi__[name]
    api = ctypes.pythonapi
    api.PyCapsule_GetName.restype = ctypes.c_char_p
    api.PyCapsule_GetName.argtypes = [ctypes.py_object]
    api.PyCapsule_GetPointer.restype = ctypes.c_void_p
    api.PyCapsule_GetPointer.argtypes = [ctypes.py_object, ctypes.c_char_p]
    signature = api.PyCapsule_GetName(capsule)
    # the double type is a typedef whose name scipy may change; the integers must stay 32-bit
    if signature.decode() not in {LAPACK_SIGNATURES[name].format(d=d) for d in DOUBLE_NAMES}:
        raise ValueError(f"scipy's {name} has the signature {signature.decode()!r}, not the one kernel.c calls")
    return api.PyCapsule_GetPointer(capsule, signature)


#: the compiled functions, or None each (see the module's docstring)
residual, state_stresses, bordered, bordered_back, hoop_min, admissible, resolution = _load()
