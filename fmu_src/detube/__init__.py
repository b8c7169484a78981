"""detube: the ring-clamped dielectric elastomer tube of Lu et al. (J. Appl. Phys. 115, 2014) as a quasi-static
solver, an FMI 2.0 co-simulation FMU and coupled circuit scenarios.

The common case in one call each::

    from detube import Tube, TubeSolver, trace_curve
    curve = trace_curve(TubeSolver(Tube(aspect=6, prestretch=3)), force=1.0)
    state = TubeSolver(Tube(6, 3)).solve(voltage=0.2, force=1.0)
"""
from .continuation import Curve, trace_curve
from .errors import DetubeError, LimitExceeded, ParameterError, SolverError
from .material import GentDielectric
from .params import TubeDesign
from .tube import Tube, TubeSolver, TubeState

__version__ = "0.1.0"
__all__ = ["Curve", "trace_curve", "DetubeError", "LimitExceeded", "ParameterError", "SolverError",
           "GentDielectric", "TubeDesign", "Tube", "TubeSolver", "TubeState"]
