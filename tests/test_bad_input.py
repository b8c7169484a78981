"""Every bad input gets a one-line named error and its exit status (issue 14), from the real command line.

One table: the input (arguments, and a scenario made from a short copy of a shipped one with one change), the
exit status expected (2 bad input, 1 a failure during a run, 3 stopped at a limit of the model, 0 done) and a word
of the message. Never a traceback, never the catch-all "internal error".
"""
import json
import os
import re
import shutil
import subprocess
import sys
import zipfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CURVE = ("curve", "--aspect", "6", "--prestretch", "3", "--force", "1")


def scenario_text(name, duration="3 ms"):
    text = open(os.path.join(ROOT, "scenarios", name, "scenario.toml")).read()
    text = text.replace("../../circuits/", os.path.join(ROOT, "circuits", ""))
    return re.sub(r'(?m)^duration = .*$', f'duration = "{duration}"', text, count=1)


ACT = scenario_text("actuator-step")
SINE = scenario_text("sine-drive", "1 s")
GEN = scenario_text("generator-cycle", "3 s")
NOCIRCUIT = scenario_text("force-sweep", "10 ms")
ACT_STEP = 'step = "1 ms"'
RUN = ("run", "SCEN", "--fmu", "FMU")


def edit(text, old, new):
    assert old in text, old
    return text.replace(old, new, 1)


# (id, arguments (SCEN: the scenario file, OUT: a results folder, FMU: the built FMU), scenario text, status, word)
CASES = [
    # curve: the FMU's rule for nodes, limits up front, where a limit comes from
    ("scenario-name-typo", ("run", "actuator-stpe"), None, 2, "did you mean 'actuator-step'?"),
    ("nodes-even", CURVE + ("--nodes", "4"), None, 2, "odd number from 5 to 401"),
    ("nodes-1", CURVE + ("--nodes", "1"), None, 2, "--nodes = 1 is out of range"),
    ("nodes-3", CURVE + ("--nodes", "3"), None, 2, "--nodes = 3 is out of range"),
    ("nodes-huge", CURVE + ("--nodes", "100001"), None, 2, "401"),
    ("nodes-text", CURVE + ("--nodes", "ünf"), None, 2, "not a whole number"),
    ("points-huge", CURVE + ("--points", "100000"), None, 2, "must be <= 10000"),
    ("points-0", CURVE + ("--points", "0"), None, 2, "must be at least 1"),
    ("jlim-names-gent", CURVE + ("--jlim", "5"), None, 2, "the Gent limit of Jlim = 5"),
    ("aspect-huge", ("curve", "--aspect", "1e308", "--prestretch", "3", "--force", "1"), None, 2, "aspect L/B"),
    ("force-overflow", ("curve", "--aspect", "6", "--prestretch", "3", "--force", "1e999"), None, 2, "not finite"),
    ("jlim-huge", CURVE + ("--jlim", "1e300"), None, 2, "Jlim = 1e+300 is out of range: it must be <= 1e+08"),
    ("gent-margin", CURVE + ("--gent-margin", "2"), None, 2, "gent margin = 2"),
    # run: arguments
    ("step-0", ("run", "SCEN", "--step", "0", "--out", "OUT", "--fmu", "FMU"), ACT, 2, "--step = 0 s is out of range"),
    ("step-long", ("run", "SCEN", "--step", "10", "--out", "OUT", "--fmu", "FMU"), ACT, 2, "longer than the duration"),
    ("step-negative", ("run", "SCEN", "--step", "-1", "--out", "OUT", "--fmu", "FMU"), ACT, 2, "must be > 0"),
    ("step-nan", ("run", "SCEN", "--step", "nan", "--out", "OUT", "--fmu", "FMU"), ACT, 2, "not finite"),
    ("step-not-dividing", ("run", "SCEN", "--step", "0.0007", "--out", "OUT", "--fmu", "FMU"), ACT, 2,
     "does not divide"),
    ("fmu-missing", ("run", "SCEN", "--out", "OUT", "--fmu", "NOFILE"), ACT, 2, "no such file"),
    ("fmu-not-zip", ("run", "SCEN", "--out", "OUT", "--fmu", "SCEN"), ACT, 2, "not an FMU (an FMU is a zip archive"),
    ("fmu-a-folder", ("run", "SCEN", "--out", "OUT", "--fmu", "DIR"), ACT, 2, "not a regular file"),
    ("fmu-zip-not-fmu", ("run", "SCEN", "--out", "OUT", "--fmu", "ZIP"), ACT, 2, "no modelDescription.xml"),
    ("check-fmu-not-zip", ("check", "--fmu", "SCEN"), ACT, 2, "not an FMU (an FMU is a zip archive"),
    ("out-not-writable", ("run", "SCEN", "--out", "/dev/null/x", "--fmu", "FMU"), ACT, 2, "Not a directory"),
    ("figures-not-writable", ("figures", "/dev/null/x"), None, 2, "cannot write results"),
    ("build-fmu-not-writable", ("build-fmu", "/dev/null/x"), None, 2, "cannot write results"),
    ("scenario-missing", ("run", "NOFILE"), None, 2, "does not exist"),
    ("scenario-folder-without-toml", ("run", "DIR"), None, 2, "folder/scenario.toml does not exist"),
    # scenario files: empty, not text, not TOML, duplicate keys, huge and unicode values
    ("empty-file", RUN, "", 2, "missing section [scenario]"),
    ("binary-file", RUN, b"\x89PNG\r\n\x1a\n\xff\xfe", 2, "is not UTF-8 text (byte 0)"),
    ("nested-arrays", RUN, "a = " + "[" * 100000 + "]" * 100000 + "\n", 2, "nested too deeply"),
    ("duplicate-key", RUN, edit(ACT, ACT_STEP, ACT_STEP + "\nstep = \"2 ms\""), 2, "not valid TOML"),
    ("duration-inf", RUN, edit(ACT, 'duration = "3 ms"', "duration = 1e400"), 2, "not finite"),
    ("duration-bare-string", RUN, edit(ACT, 'duration = "3 ms"', 'duration = "100"'), 2, "has no unit"),
    ("unicode-unit", RUN, edit(ACT, 'duration = "3 ms"', 'duration = "3 ſ"'), 2, "unknown unit"),
    ("too-many-steps", RUN, edit(ACT, ACT_STEP, 'step = "1 ns"'), 2, "at most 1000000"),
    ("step-not-dividing-file", RUN, edit(ACT, ACT_STEP, 'step = "0.7 ms"'), 2, "does not divide"),
    ("tolerance-0", RUN, edit(ACT, "tolerance = 1e-9", "tolerance = 0"), 2, "tolerance = 0 is out of range"),
    ("name-empty", RUN, edit(ACT, 'name = "actuator-step"', 'name = ""'), 2, "name = ''"),
    ("name-escapes-out", RUN, edit(ACT, 'name = "actuator-step"', 'name = "../../x"'),
     2, "it names the results folder"),
    ("description-not-text", RUN, re.sub(r'(?m)^description = .*$', 'description = 5', ACT),
     2, "description = 5"),
    ("description-escapes", RUN, re.sub(r'(?m)^description = .*$', r'description = "\\u001b]0;owned\\u0007"', ACT),
     2, "no control characters"),
    # the tube: the FMU's own checks, before the FMU
    ("B-negative", RUN, ACT + '[tube]\nB = "-1 cm"\n', 2, "B [m] = -0.01 is out of range"),
    ("L-zero", RUN, ACT + '[tube]\nL = 0\n', 2, "L [m] = 0 is out of range"),
    ("b-below-B", RUN, ACT + '[tube]\nb = "5 mm"\n', 2, "below the tube radius"),
    ("Jlim-1", RUN, ACT + "[tube]\nJlim = 1\n", 2, "Jlim = 1"),
    ("tube-overflows", RUN, ACT + '[tube]\nB = "1e200 m"\nL = "2e200 m"\nb = "3e200 m"\nH = "5e198 m"\n', 2,
     "force scale = inf is not a positive finite number"),
    ("just-past-a-limit", RUN, ACT + "[tube]\nH = 1.0000000000000002e-3\n", 2,
     "H/B (membrane thickness over radius) = 0.10000000000000002 is out of range: it must be <= 0.1"),
    ("micro-sign", RUN, ACT + '[tube]\nL = "5 µm"\n', 2, "aspect L/B"),
    # loads and forces
    ("tension-100N", RUN, edit(ACT, 'tension = "1.5708 N"', 'tension = "100 N"'), 2, "tension = 100 N is out of range"),
    ("mass-inf", RUN, edit(ACT, 'mass = "100 g"', "mass = inf"), 2, "not finite"),
    ("mass-nan", RUN, edit(ACT, 'mass = "100 g"', "mass = nan"), 2, "not finite"),
    ("mass-huge-string", RUN, edit(ACT, 'mass = "100 g"', 'mass = "1e999 g"'), 2, "not finite"),
    ("force-negative-start", RUN, edit(NOCIRCUIT, 'start = "0.7854 N"', 'start = "-1 N"'),
     2, "carries no compression"),
    ("force-too-large-later", RUN, edit(NOCIRCUIT, 'end = "4.7124 N"', 'end = "4 kN"'),
     2, "the force at t = 0.005 s = 20.7815 N is out of range"),
    ("drive-nan", RUN, edit(NOCIRCUIT, 'value = "3 kV"', "value = nan"), 2, "not finite"),
    ("rise-negative", RUN, edit(ACT, 'rise = "5 ms"', 'rise = "-5 ms"'), 2, "rise = -0.005 s"),
    ("shape-a-list", RUN, edit(ACT, 'shape = "step"', "shape = []"), 2, "shape = []"),
    # the circuit
    ("node-zz", RUN, edit(ACT, 'node = "t"', 'node = "zz"'), 2, "node = 'zz'"),
    ("Rout-negative", RUN, edit(ACT, 'Rout = "10 MOhm"', 'Rout = "-10 MOhm"'), 2,
     "Rout = -1e+07 is out of range: it is the value of resistor Rout"),
    ("param-undeclared", RUN, edit(ACT, 'Rout = "10 MOhm"', 'Rbad = "10 MOhm"'), 2, "'Rbad' is not declared"),
    ("netlist-a-folder", RUN,
     edit(ACT, os.path.join(ROOT, "circuits", "drive.cir"), os.path.join(ROOT, "circuits")), 2, "not a regular file"),
    ("netlist-outside", RUN, edit(ACT, os.path.join(ROOT, "circuits", "drive.cir"),
                                                             "/etc/passwd"), 2, "outside the folders"),
    ("netlist-not-a-string", RUN,
     edit(ACT, f'netlist = "{os.path.join(ROOT, "circuits", "drive.cir")}"', "netlist = 5"), 2, "netlist = 5"),
    ("params-not-a-table", RUN,
     edit(ACT, '[circuit.params]\nRout = "10 MOhm"\nRel = "10 kOhm"', "").replace('node = "t"', 'node = "t"\nparams = 3'),
     2, "[circuit.params] must be a table"),
    # sweeps and generators
    ("frequencies-empty", RUN, SINE[:SINE.index("frequencies")] + "frequencies = []\n"
     "cycles = 6\n", 2, "must be a non-empty list"),
    ("sweep-max-cycles-huge", RUN, edit(SINE, "max_cycles = 200", "max_cycles = 10000"), 2,
     "max_cycles = 10000 of each frequency can take 3.2e+06 steps"),
    ("cycles-0", RUN, edit(SINE, "cycles = 6", "cycles = 0"), 2, "cycles = 0 is out of range"),
    ("cycles-fraction", RUN, edit(SINE, "cycles = 6", "cycles = 1.5"), 2, "must be a whole number"),
    ("cycles-text", RUN, edit(GEN, "cycles = 3", 'cycles = "x"'), 2, "must be a whole number"),
    ("generator-cycles-beyond-duration", RUN, edit(GEN, "cycles = 3", "cycles = 9"), 2, "need a duration of 9 s"),
    # results over the run's inputs, or into the scenario's folder uninvited
    ("out-over-netlist", ("run", "SCEN", "--out", "DIR", "--fmu", "FMU"), "NETLIST-IN-DIR", 2,
     "would overwrite an input of the run"),
    ("default-out-is-scenario-folder", ("run", "out/actuator-step/scenario.toml", "--fmu", "FMU"), "SCENARIO-IN-OUT",
     2, "is the scenario's own folder"),
    # --reference over a folder whose saved result is another command's (the envelope study's JSON)
    ("reference-over-envelope-study", ("run", "SCEN", "--reference", "--fmu", "FMU"), "ENVELOPE-STUDY", 2,
     "is not a saved run"),
    # the FMU's own words when it refuses the start, and a run that stops at a model limit: exit 3
    ("drive-1-GV", ("run", "SCEN", "--out", "OUT", "--fmu", "FMU"), edit(NOCIRCUIT, 'value = "3 kV"', 'value = "1 GV"'),
     2, "the FMU did not initialise: voltage = 1e+09 V is past loss of tension"),
]


def detube(*argv, cwd=None):
    """The real command line, in a process of its own, on this tree's sources."""
    return subprocess.run([sys.executable, "-m", "detube", *argv], capture_output=True, text=True, timeout=300,
                          cwd=cwd, env=dict(os.environ, PYTHONPATH=os.path.join(ROOT, "fmu_src")))


def _materialise(tmp_path, fmu, args, text):
    """Write the scenario (and the odd files some cases need); return the argument list."""
    d = tmp_path / "case"
    d.mkdir()
    (d / "folder").mkdir()
    scen = d / "scenario.toml"
    cwd = d
    if text == "NETLIST-IN-DIR":
        # the netlist lives in the results folder under the name of a results file
        (d / "folder" / "timeseries.csv").write_text(open(os.path.join(ROOT, "circuits", "drive.cir")).read())
        scen = d / "folder" / "scenario.toml"
        scen.write_text(edit(ACT, os.path.join(ROOT, "circuits", "drive.cir"), "timeseries.csv"))
    elif text == "SCENARIO-IN-OUT":
        (d / "out" / "actuator-step").mkdir(parents=True)
        (d / "out" / "actuator-step" / "scenario.toml").write_text(ACT)
    elif text == "ENVELOPE-STUDY":
        for f in ("scenario.toml", "reference-summary.json"):
            shutil.copy(os.path.join(ROOT, "scenarios", "harvest-envelope", f), d / f)
    elif isinstance(text, bytes):
        scen.write_bytes(text)
    elif text is not None:
        scen.write_text(text)
    with zipfile.ZipFile(d / "other.zip", "w") as z:
        z.writestr("readme.txt", "a zip that is no FMU")
    subst = {"SCEN": str(scen), "OUT": str(d / "results"), "FMU": str(fmu), "NOFILE": str(d / "missing"),
             "DIR": str(d / "folder"), "ZIP": str(d / "other.zip")}
    return [subst.get(a, a) for a in args], cwd


@pytest.mark.parametrize("case,args,text,status,word", CASES, ids=[c[0] for c in CASES])
def test_bad_input_gets_a_named_one_line_error_and_its_status(tmp_path, fmu, case, args, text, status, word):
    argv, cwd = _materialise(tmp_path, fmu, args, text)
    p = detube(*argv, cwd=cwd)
    assert p.returncode == status, p.stdout + p.stderr
    assert "Traceback" not in p.stderr and "internal error" not in p.stderr, p.stderr
    if status == 2:
        assert word in p.stderr, p.stderr
        assert len(p.stderr.strip().splitlines()) == 1, p.stderr
        assert not (tmp_path / "case" / "results").exists()        # nothing written, no folder left
    else:
        assert word in p.stdout + p.stderr


def test_a_run_stopped_at_a_model_limit_keeps_its_results_and_says_so(tmp_path, fmu):
    """Exit 3 comes with the flag and its time in summary.json, and finite results up to then (a regression check
    of the past-lot case: an 8 kV step through 100 kOhm passes loss of tension within 30 ms)."""
    out = tmp_path / "r"
    p = detube("run", os.path.join(ROOT, "tests", "scenarios", "past-lot.toml"), "--out", str(out), "--fmu", str(fmu))
    assert p.returncode == 3, p.stderr
    s = json.load(open(out / "summary.json"))
    assert s["stopped"] and s["flags"][0]["flag"] == "tension_lost" and not s["failed"]
    assert "non_finite" not in s and s["steps"] >= 3


def test_a_non_finite_summary_value_is_named_not_hidden(tmp_path):
    """report.write names a NaN it had to write as null, and fails (exit status 1 from the CLI) after writing."""
    from detube.report import ReportError, write

    with pytest.raises(ReportError, match=r"energy_balance_error"):
        write(tmp_path, None, {"scenario": "x", "peak_stroke_m": 1e-3, "energy_balance_error": float("nan"),
                               "energy_per_cycle_J": None})
    s = json.load(open(tmp_path / "summary.json"))
    assert s["energy_balance_error"] is None and s["non_finite"] == ["energy_balance_error"]
    assert s["energy_per_cycle_J"] is None and s["peak_stroke_m"] == 1e-3   # a null set on purpose stays unnamed


def test_the_fmu_refuses_with_the_same_words_as_the_loader(fmu):
    """The FMU's own refusal, read back through the driver (the logged message, not pythonfmu's wrapper text), says
    what the scenario loader's checks say for the same value."""
    from detube.cosim.fmu_driver import FmuTube
    from detube.errors import ParameterError
    from detube.params import TubeDesign, check_nodes

    for params, start, check in (({"H": -1e-3}, None, lambda: TubeDesign(H=-1e-3)),
                                 (None, {"force": 100.0}, lambda: TubeDesign().normal_force(100.0)),
                                 ({"nodes": 4}, None, lambda: check_nodes(4))):
        t = FmuTube(fmu, params=params, start=start)
        assert t.init_error is not None
        with pytest.raises(ParameterError) as e:
            check()
        ours = str(e.value)
        # nodes: the same rule; the bound 401 is the loader's addition until the FMU calls params.check_nodes
        assert t.refusal() == ours or ours.startswith(t.refusal().split(" or an odd number")[0]), (t.refusal(), ours)
        assert "Fatal py exception" not in t.refusal()


def test_one_definition_of_each_check():
    """The checks the CLI and the scenario loader use are the FMU's: the same limits, the same words."""
    from detube.errors import ParameterError
    from detube.params import TubeDesign, check_nodes
    from detube.tube import FORCE_RANGE, MAX_NODES

    assert [check_nodes(n) for n in (0, 5, 7, MAX_NODES)] == [0, 5, 7, MAX_NODES]
    for n in (1, 3, 4, 6, MAX_NODES + 2, -1, 2.5, True, float("nan")):
        with pytest.raises(ParameterError):
            check_nodes(n)
    d = TubeDesign()
    lo, hi = (x * d.force_scale for x in FORCE_RANGE)
    assert d.normal_force(lo) == pytest.approx(FORCE_RANGE[0]) and d.normal_force(hi) == pytest.approx(FORCE_RANGE[1])
    for bad in (0.999 * lo, 1.001 * hi, 0.0, -1.0, float("inf")):
        with pytest.raises(ParameterError):
            d.normal_force(bad)


def test_bad_input_and_failures_are_told_apart_by_their_class():
    """The rule the command line's exit status (and a sweep's worker) relies on: errors.is_bad_input."""
    from detube.cosim.fmu_driver import FmuFileError, FmuRefused
    from detube.cosim.master import CosimError
    from detube.cosim.netlist import CircuitError, NetlistError
    from detube.errors import LimitExceeded, ParameterError, SolverError, is_bad_input
    from detube.report import OutputError, ReportError
    from detube.scenario import ScenarioError

    for cls in (ParameterError, ScenarioError, NetlistError, FmuFileError, FmuRefused, OutputError):
        assert is_bad_input(cls("x")), cls
    for err in (SolverError("x"), LimitExceeded("x", "breakdown"), CircuitError("x"), CosimError("x"),
                ReportError("x"), ValueError("x")):
        assert not is_bad_input(err), err
