"""The tests drive the real FMU through the package's FMPy driver."""
import subprocess
import sys

from detube.cosim.fmu_driver import FmuTube as Tube  # noqa: F401


def run_script(path, code, fmu, timeout=300):
    """``code`` written to ``path`` and run in a fresh Python with the FMU's path as its argument: the finished
    process (``returncode``, ``stdout``, ``stderr``)."""
    path.write_text(code)
    return subprocess.run([sys.executable, str(path), str(fmu)], capture_output=True, text=True, timeout=timeout)
