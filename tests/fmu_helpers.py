"""The tests drive the real FMU through the package's FMPy driver."""
import json
import subprocess
import sys

from detube.cosim.fmu_driver import FmuTube as Tube  # noqa: F401


def run_script(tmp_path, code, *args, timeout=300):
    """Run ``code`` as a script of its own in a fresh Python (nothing of the test process shared) with ``args``;
    assert it exits 0 and return the JSON object of its last line of output (None if it prints nothing)."""
    script = tmp_path / "script.py"
    script.write_text(code)
    p = subprocess.run([sys.executable, str(script), *map(str, args)], capture_output=True, text=True,
                       timeout=timeout)
    assert p.returncode == 0, p.stderr[-2000:]
    lines = p.stdout.strip().splitlines()
    return json.loads(lines[-1]) if lines else None
