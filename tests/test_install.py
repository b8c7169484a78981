"""A regular install (``pip install .``, not editable) works from another folder: the FMU builds (its C loader is
package data), the default scenario runs (scenarios and circuits are packed into the package), curves trace."""
import json
import os
import shutil
import subprocess
import sys
import zipfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    base = tmp_path_factory.mktemp("install")
    src = base / "src"
    # a copy of the checkout, so that the build leaves nothing in it
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", ".venv", "out", "build", "*.egg-info",
                                                              "__pycache__"))
    target = base / "site"
    p = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(src)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    elsewhere = base / "elsewhere"
    elsewhere.mkdir()
    # the installed package first on the path (before this checkout's editable install), run from another folder
    env = dict(os.environ, PYTHONPATH=str(target), DETUBE_CACHE=str(base / "cache"))
    return target, elsewhere, env


def _detube(installed, *args):
    target, cwd, env = installed
    return subprocess.run([sys.executable, "-m", "detube", *args], capture_output=True, text=True, timeout=600,
                          cwd=str(cwd), env=env)


def test_the_installed_package_is_the_one_that_runs(installed):
    target, cwd, env = installed
    p = subprocess.run([sys.executable, "-c", "import detube; print(detube.__file__)"], capture_output=True,
                       text=True, cwd=str(cwd), env=env)
    assert p.stdout.strip().startswith(str(target))
    assert (target / "detube" / "_data" / "circuits" / "drive.cir").is_file()
    assert (target / "detube" / "kernel.c").is_file()  # the solver's kernel, compiled at first use


def test_build_fmu_run_and_curve_from_another_folder(installed):
    target, cwd, env = installed
    p = _detube(installed, "build-fmu", str(cwd / "fmu"))
    assert p.returncode == 0, p.stderr[-2000:]
    fmu = cwd / "fmu" / "DielectricTube.fmu"
    names = zipfile.ZipFile(fmu).namelist()
    assert "binaries/linux64/DielectricTube.so" in names
    # the FMU ships the model's modules only
    shipped = {n.split("/", 2)[2] for n in names if n.startswith("resources/_detube_")}
    assert "fmu/model.py" in shipped and "tube.py" in shipped and "_kernel.so" in shipped
    assert not {"cli.py", "scenario.py", "bench.py", "paper.py", "cosim/master.py"} & shipped
    p = _detube(installed, "run", "actuator-step", "--step", "0.004", "--fmu", str(fmu), "--out", str(cwd / "run"))
    assert p.returncode == 0, p.stderr[-2000:]
    summary = json.loads((cwd / "run" / "summary.json").read_text())
    assert summary["steps"] == 75 and summary["peak_stroke_m"] > 1e-3
    p = _detube(installed, "curve", "--aspect", "2", "--prestretch", "3", "--force", "1", "--json")
    assert p.returncode == 0, p.stderr[-2000:]
    assert json.loads(p.stdout)["end_reason"] == "loss_of_tension"
