"""The command-line contract of ``detube curve`` (users script it), run as a real process."""
import json
import subprocess
import sys

import pytest


def detube(*args):
    return subprocess.run([sys.executable, "-m", "detube", *args], capture_output=True, text=True, timeout=300)


def test_curve_json_contract():
    p = detube("curve", "--aspect", "6", "--prestretch", "3", "--force", "1", "--points", "40", "--json")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    for key in ("rest_separation", "max_actuation_strain", "end_voltage", "end_reason", "field_ratio",
                "snap_through_voltage", "runtime_s", "points"):
        assert key in d
    assert d["end_reason"] == "loss_of_tension" and d["snap_through_voltage"] is None
    assert len(d["points"]) >= 40
    assert set(d["points"][0]) >= {"voltage", "strain", "charge", "separation"}
    assert d["points"][0]["voltage"] == 0.0 and d["points"][-1]["voltage"] == pytest.approx(d["end_voltage"])
    assert d["max_actuation_strain"] == pytest.approx(max(p["strain"] for p in d["points"]))
    assert d["rest_separation"] == pytest.approx(d["points"][0]["separation"])
    assert 0 < d["runtime_s"] < 60


def test_curve_with_interior_loss_of_tension_has_no_snap_through():
    d = json.loads(detube("curve", "--aspect", "2", "--prestretch", "6", "--force", "1", "--json").stdout)
    v = [p["voltage"] for p in d["points"]]
    assert d["end_reason"] == "loss_of_tension" and d["snap_through_voltage"] is None
    assert all(x < y for x, y in zip(v, v[1:]))             # monotone: no voltage maximum on the taut curve


def test_curve_human_summary():
    p = detube("curve", "--aspect", "0.5", "--prestretch", "3", "--force", "1")
    assert p.returncode == 0 and "max actuation strain" in p.stdout and "loss_of_tension" in p.stdout


@pytest.mark.parametrize("args,needle", [
    (("--aspect", "6", "--prestretch", "3", "--force", "-1"), "force P/(2 pi mu B H) = -1 is out of range"),
    (("--aspect", "6", "--prestretch", "3", "--force", "nan"), "'nan' is not finite"),
    (("--aspect", "100", "--prestretch", "3", "--force", "1"), "aspect L/B = 100 is out of range: it must be <= 20"),
    (("--aspect", "6", "--prestretch", "3"), "required: --force"),
    (("--aspect", "x", "--prestretch", "3", "--force", "1"), "'x' is not a number"),
])
def test_bad_arguments_give_one_line_and_status_2(args, needle):
    p = detube("curve", *args)
    assert p.returncode == 2
    assert needle in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_curve_past_loss_of_tension_names_the_limit_that_ended_it():
    p = detube("curve", "--aspect", "0.5", "--prestretch", "3", "--force", "1", "--past-loss-of-tension",
               "--breakdown", "5.77", "--json")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert d["end_reason"] == "breakdown"
    lot = d["loss_of_tension"]
    assert lot["whole_tube"] and not lot["jump"] and lot["wrinkle_boundary_Z"] == 0.0
    states = [q["state"] for q in d["points"]]
    k = states.index("wrinkled")
    assert set(states[:k]) == {"taut"} and set(states[k:]) == {"wrinkled"}
    assert d["points"][k - 1]["strain"] == pytest.approx(lot["strain"])
    assert d["end_strain"] > lot["strain"]
    p = detube("curve", "--aspect", "6", "--prestretch", "3", "--force", "1", "--past-loss-of-tension")
    assert p.returncode == 0, p.stderr
    assert "wrinkles at Z/B = 3; the curve jumps at that voltage" in p.stdout
    assert "(gent_limit)" in p.stdout


def test_a_command_that_stops_at_bad_input_does_not_import_the_solver(tmp_path):
    """``import detube`` and building the parser are light: a sweep file that does not exist is answered before
    scipy (the solver's imports) is loaded."""
    code = ("import sys\nfrom detube import cli\ntry:\n    cli.main(['sweep', sys.argv[1]])\nexcept SystemExit:\n"
            "    pass\nprint('scipy' in sys.modules, 'detube.tube' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "none.toml")], capture_output=True, text=True,
                       timeout=120)
    assert r.stdout.split() == ["False", "False"], r.stdout + r.stderr
    assert "does not exist" in r.stderr


def test_the_command_leaves_with_its_status_its_output_flushed_and_its_exit_handlers_run(tmp_path):
    """``cli.leave`` (how the ``detube`` command ends, without the interpreter's teardown): the status, output
    still in the buffer, the exit handlers (the FMU folders' removal is one); and where a thread other than the main
    one still runs, the ordinary exit that waits for it."""
    code = ("import atexit, sys, threading, time\nfrom pathlib import Path\nfrom detube.cli import leave\n"
            "out = Path(sys.argv[1])\n"
            "atexit.register(lambda: (out / 'handler').write_text('ran'))\n"
            "if sys.argv[2] == 'thread':\n"
            "    threading.Thread(target=lambda: (time.sleep(0.3), (out / 'thread').write_text('done'))).start()\n"
            "sys.stdout.write('unflushed')\nleave(3)\n")
    for mode in ("plain", "thread"):
        d = tmp_path / mode
        d.mkdir()
        p = subprocess.run([sys.executable, "-c", code, str(d), mode], capture_output=True, text=True, timeout=60)
        assert (p.returncode, p.stdout) == (3, "unflushed"), p.stderr
        assert (d / "handler").read_text() == "ran"
        assert (d / "thread").exists() == (mode == "thread")
    # output that cannot be written at the end (a full disk: a stream whose writes fail with ENOSPC) is not a
    # success: the message, and Python's own status for it
    full = ("import errno, io, sys\nfrom detube.cli import leave\n"
            "class Full(io.RawIOBase):\n    def writable(self):\n        return True\n"
            "    def write(self, b):\n        raise OSError(errno.ENOSPC, 'No space left on device')\n"
            "sys.stdout = io.TextIOWrapper(io.BufferedWriter(Full()))\nprint('result')\nleave(0)\n")
    p = subprocess.run([sys.executable, "-c", full], capture_output=True, text=True, timeout=60)
    assert p.returncode == 120 and "output not written: [Errno 28]" in p.stderr, p.stderr
