"""The solver's hot loop compiled (``kernel.c``): ``TubeSolver.residual`` - the Gent dielectric's stresses and
their derivatives, the collocation residual and the Newton step's ``Linearisation`` - in one C call instead of
about 70 numpy calls on arrays of 10 to 100 values (each numpy call costs about as much as its arithmetic there).
The numpy code in ``tube.py`` and ``material.py`` stays: it is the reference the tests hold this to, and what runs
where no kernel can be had.

``residual`` and ``state_stresses`` (a state's true stresses, invariant and hoop-stress derivatives) are the
loaded functions, or None. It comes from, first found: ``_kernel.so`` next to this module (the
FMU ships one, compiled when the FMU is built), or ``kernel.c`` compiled with gcc (``$CC``) into the cache folder
(``$DETUBE_CACHE`` or ``~/.cache/detube``) under the hash of its source, once per machine and source. No compiler,
a failed build or ``DETUBE_KERNEL=0`` in the environment: None, and the solver runs its numpy code (same results
to round-off, about a third more time a curve point).
"""
import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "kernel.c"
SHIPPED = HERE / "_kernel.so"
#: the sizes of the functions' output blocks, in multiples of the half grid's number of points m
OUT_BLOCK, STATE_BLOCK = 21, 6


class CompileError(RuntimeError):
    pass


def cache_root():
    """The folder of detube's builds (FMUs, this kernel): ``$DETUBE_CACHE`` or ``~/.cache/detube``."""
    return Path(os.environ.get("DETUBE_CACHE") or Path.home() / ".cache" / "detube")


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
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode != 0:
            raise CompileError(f"compiling {what} failed: {' '.join(cmd)}\n{p.stderr}")
        os.replace(tmp, dest)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return dest


def build(dest):
    """``kernel.c`` compiled to ``dest`` (plain IEEE arithmetic: no -ffast-math, no contraction into FMA)."""
    return compile_shared([SOURCE], dest, flags=["-ffp-contract=off"], libs=["-lm"], what="the solver's kernel")


def _load():
    if os.environ.get("DETUBE_KERNEL", "1") == "0":
        return None, None
    paths = [SHIPPED] if SHIPPED.exists() else []
    if SOURCE.exists():
        path = cache_root() / f"kernel-{hashlib.sha256(SOURCE.read_bytes()).hexdigest()[:16]}.so"
        if not path.exists():
            try:
                build(path)
            except (CompileError, OSError):
                path = None
        if path is not None:
            paths.append(path)
    for path in paths:
        try:
            lib = ctypes.CDLL(str(path))
            fns = lib.detube_residual, lib.detube_state_stresses
        except (OSError, AttributeError):
            continue
        p, d, i = ctypes.c_void_p, ctypes.c_double, ctypes.c_int
        fns[0].argtypes = [i, p, d, d, d, d, p, p, p, p]
        fns[1].argtypes = [i, p, d, d, p]
        for fn in fns:
            fn.restype = ctypes.c_int
        return fns
    return None, None


#: the compiled functions, or None each (see the module's docstring)
residual, state_stresses = _load()
