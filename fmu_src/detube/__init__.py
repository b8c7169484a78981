"""detube: the ring-clamped dielectric elastomer tube of Lu et al. (J. Appl. Phys. 115, 2014) as a quasi-static
solver, an FMI 2.0 co-simulation FMU and coupled circuit scenarios.

The common case in one call each::

    from detube import Tube, TubeSolver, trace_curve
    curve = trace_curve(TubeSolver(Tube(aspect=6, prestretch=3)), force=1.0)
    state = TubeSolver(Tube(6, 3)).solve(voltage=0.2, force=1.0)
"""
import os

# One BLAS thread unless the user chose otherwise (effective only if numpy is not imported yet): the solver's dense
# systems (order 2M, at most about 800) gain nothing from BLAS threads, and on a shared 2-core machine OpenBLAS's
# spinning threads fight the other processes (one curve took 21 s with the default threads against 0.6 s with one,
# at load 5).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from .continuation import Curve, trace_curve  # noqa: E402
from .errors import DetubeError, LimitExceeded, ParameterError, SolverError  # noqa: E402
from .material import GentDielectric  # noqa: E402
from .params import TubeDesign  # noqa: E402
from .tube import Tube, TubeSolver, TubeState  # noqa: E402

__version__ = "0.1.0"
__all__ = ["Curve", "trace_curve", "DetubeError", "LimitExceeded", "ParameterError", "SolverError",
           "GentDielectric", "TubeDesign", "Tube", "TubeSolver", "TubeState"]
