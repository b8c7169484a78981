"""A plain C host (tests/c_host/host.c, compiled with gcc) loads DielectricTube.fmu as system simulators do."""
import os
import shutil
import subprocess
import sysconfig

import pytest
from fmpy import extract, read_model_description

from fmu_helpers import Tube

HERE = os.path.dirname(os.path.abspath(__file__))


@pytest.fixture(scope="module")
def host(tmp_path_factory):
    exe = tmp_path_factory.mktemp("host") / "host"
    subprocess.run(["gcc", "-O1", "-o", str(exe), os.path.join(HERE, "c_host", "host.c"), "-ldl"], check=True)
    return str(exe)


def host_env():
    # what the README tells a C host: a Python with numpy and scipy for the embedded interpreter
    env = dict(os.environ, PYTHONPATH=sysconfig.get_paths()["purelib"])
    env.pop("PYTHONHOME", None)
    return env


def run_host(host, fmu, dirs, steps=5, vmax=3000.0):
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    args = [host, dirs[0], md.guid, str(vr["voltage"]), str(vr["stroke"]), str(vr["charge"]),
            str(vr["capacitance"]), str(steps), repr(vmax)] + dirs[1:]
    return subprocess.run(args, capture_output=True, text=True, env=host_env(), timeout=300)


def rows(stdout):
    lines = stdout.strip().splitlines()
    return [list(map(float, ln.split(","))) for ln in lines[1:]]


def test_c_host_gets_the_numbers_fmpy_gets_and_exits_0(host, fmu):
    p = run_host(host, fmu, [extract(str(fmu))])
    assert p.returncode == 0, p.stderr[-2000:]
    got = rows(p.stdout)
    t = Tube(fmu)
    for r in got:
        t.step(h=0.2, voltage=r[1])
        assert r[2] == t.get("stroke") and r[3] == t.get("charge") and r[4] == t.get("capacitance")
    assert got[-1][2] > 1e-3
    t.close()


def test_c_host_loads_the_fmu_twice_and_exits_0_every_time(host, fmu):
    dirs = [extract(str(fmu)), extract(str(fmu))]
    for _ in range(5):   # the abort at exit was intermittent in plain pythonfmu FMUs: repeat
        p = run_host(host, fmu, dirs, steps=3)
        assert p.returncode == 0, p.stderr[-2000:]
        for r in rows(p.stdout):
            assert r[2:5] == r[5:8]


def test_without_the_loader_the_c_host_cannot_load_the_fmu(host, fmu):
    # the check can fail: pythonfmu's own binary in place of the loader does not load in a C host
    d = extract(str(fmu))
    lib = os.path.join(d, "binaries", "linux64")
    shutil.copy(os.path.join(lib, "pythonfmu-export.so"), os.path.join(lib, "DielectricTube.so"))
    p = run_host(host, fmu, [d], steps=1)
    assert p.returncode != 0
    assert "undefined symbol" in p.stderr
