"""The tests drive the real FMU through the package's FMPy driver."""
from detube.cosim.fmu_driver import FmuTube as Tube  # noqa: F401
