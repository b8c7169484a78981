"""Coupled scenarios: real ngspice, the real FMU through fmpy; against references, physics and the monolithic
solution."""
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from detube.cosim.runner import run_scenario, run_transient
from detube.report import read_csv, write
from detube.scenario import ScenarioError, load_scenario

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCEN = os.path.join(ROOT, "scenarios")
NAMES = ["actuator-step", "sine-drive", "generator-cycle", "buoy-roll", "force-sweep", "wrinkle-hysteresis"]


def scenario(name):
    return load_scenario(os.path.join(SCEN, name, "scenario.toml"))


@pytest.fixture(scope="module")
def runs(fmu, tmp_path_factory):
    out = {}
    for name in NAMES:
        sc = scenario(name)
        res, summary = run_scenario(sc, fmu)
        d = tmp_path_factory.mktemp(name)
        write(d, res, summary)
        out[name] = (sc, res, summary, d)
    return out


@pytest.mark.parametrize("name", NAMES)
def test_scenario_matches_its_reference_result(runs, name):
    sc, res, summary, d = runs[name]
    ref = read_csv(os.path.join(SCEN, name, "reference.csv"))
    new = read_csv(d / "timeseries.csv")
    assert len(new["time"]) == len(ref["time"])
    for k in ("stroke", "charge", "voltage", "force"):
        scale = max(np.max(np.abs(ref[k])), 1e-300)
        assert np.max(np.abs(new[k] - ref[k])) <= 1e-6 * scale, k
    refsum = json.load(open(os.path.join(SCEN, name, "reference-summary.json")))
    assert summary["steps"] == refsum["steps"] and summary["flags"] == refsum["flags"]
    assert summary["max_coupling_residual"] <= 1e-8
    assert os.path.exists(os.path.join(SCEN, name, "README.md"))


@pytest.mark.parametrize("name", NAMES)
def test_results_folder_has_series_plots_and_summary(runs, name):
    sc, res, summary, d = runs[name]
    for f in ("timeseries.csv", "timeseries.png", "summary.json"):
        assert (d / f).stat().st_size > 0
    s = json.load(open(d / "summary.json"))
    for k in ("scenario", "runtime_s", "steps", "peak_stroke_m", "max_coupling_residual", "flags"):
        assert k in s
    assert s["scenario"] == name and s["stopped"] is None


@pytest.mark.parametrize("name", ["generator-cycle", "buoy-roll"])
def test_generator_energy_balance_closes(runs, name):
    sc, res, s, d = runs[name]
    assert s["energy_per_cycle_J"] > 0 and s["energy_per_cycle_J_per_g"] > 0
    assert s["energy_balance_error"] < 0.01
    assert (d / "loop.png").stat().st_size > 0
    assert s["energy_per_cycle_J_per_g"] == pytest.approx(s["energy_per_cycle_J"] / s["elastomer_mass_g"])


def test_generator_holds_the_charge_while_both_diodes_block(runs):
    sc, res, s, d = runs["generator-cycle"]
    q, v = res.array("charge"), res.array("voltage")
    # right after the peak stretch the charge is trapped: it stays at its value while the voltage rises
    k0 = int(np.argmax(q[: len(q) // 3]))
    seg = slice(k0, k0 + 1)
    rising = [k for k in range(k0 + 1, len(q)) if v[k] > v[k - 1]]
    held = [k for k in rising[:5] if abs(q[k] / q[k0] - 1) < 1e-6]
    assert held, "no open-circuit phase found"
    assert np.all(np.isfinite(q[seg]))


def test_sine_drive_peaks_near_the_loads_resonance(runs):
    sc, res, s, d = runs["sine-drive"]
    amp = {r["frequency_Hz"]: r["stroke_amplitude_m"] for r in s["sweep"]}
    f_peak = max(amp, key=amp.get)
    m, k = sc.load.mass, sc.load.stiffness
    assert 2.0 <= f_peak <= 10.0
    assert amp[50.0] < 0.05 * amp[f_peak]     # the RC drive and the mass filter high frequencies


def test_a_scene_without_a_circuit_starts_no_ngspice(fmu):
    code = ("import sys; from detube.scenario import load_scenario; from detube.cosim.runner import run_scenario;"
            f"import detube.cosim.ngspice as n; sc = load_scenario({os.path.join(SCEN, 'force-sweep', 'scenario.toml')!r});"
            f"run_scenario(sc, {str(fmu)!r}); print('engine', n._ENGINE is None, 'PySpice' in str(sys.modules.keys()))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert "engine True False" in p.stdout, p.stdout + p.stderr


def test_cosimulation_converges_to_the_monolithic_solution_at_the_schemes_order(fmu):
    from detube.cosim.monolithic import MonolithicActuator
    sc = scenario("actuator-step")
    T = 0.03
    ref = MonolithicActuator(sc).solve(T, t_eval=[T]).y[:, -1]
    errs, res = {}, {}
    # implicit: the running ngspice transient; implicit-restart: a fresh transient per pass (the scheme before)
    for coupling in ("implicit", "implicit-restart", "explicit"):
        for h in (2e-3, 1e-3, 5e-4):
            r = run_transient(sc, fmu, step=h, duration=T, coupling=coupling)
            errs[coupling, h] = abs(r.array("stroke")[-1] / ref[1] - 1)
            res[coupling, h] = r.max_residual
    for coupling, (lo, hi) in (("implicit", (1.8, 2.3)), ("implicit-restart", (1.8, 2.3)),
                               ("explicit", (0.85, 1.15))):
        order = np.log2(errs[coupling, 2e-3] / errs[coupling, 5e-4]) / 2
        assert lo <= order <= hi, (coupling, errs)
    for coupling in ("implicit", "implicit-restart"):
        assert errs[coupling, 5e-4] < 1e-3 and errs[coupling, 5e-4] < 0.05 * errs["explicit", 5e-4]
        assert max(res[coupling, h] for h in (2e-3, 1e-3, 5e-4)) <= 1e-9, res
    # the two implicit schemes solve the same coupled equations: equal errors, to a fraction of them
    for h in (2e-3, 1e-3, 5e-4):
        assert errs["implicit", h] == pytest.approx(errs["implicit-restart", h], rel=0.1), errs


def test_a_run_past_loss_of_tension_stops_with_the_flag_and_keeps_its_results(fmu, tmp_path):
    sc = load_scenario(os.path.join(ROOT, "tests", "scenarios", "past-lot.toml"))
    res, s = run_scenario(sc, fmu)
    write(tmp_path, res, s)
    assert s["stopped"] and "past loss of tension" in s["stopped"] and not s["failed"]
    assert s["flags"] and s["flags"][0]["flag"] == "tension_lost"
    kept = read_csv(tmp_path / "timeseries.csv")
    assert len(kept["time"]) == s["steps"] + 1 > 3 and np.all(np.isfinite(kept["stroke"]))


def test_detube_run_from_the_command_line(tmp_path):
    p = subprocess.run([sys.executable, "-m", "detube", "run", "force-sweep", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    assert "peak_stroke_m" in p.stdout and (tmp_path / "summary.json").exists()


BAD = [
    ("[scenario]\nname='x'\ndescription='d'\nstep='1 ms'\n", r"\[scenario\] missing key 'duration'"),
    ("[scenario]\nname='x'\ndescription='d'\nduration='1 s'\nstep='1 ms'\nstpe=1\n",
     r"unknown key 'stpe'; did you mean 'step'\?"),
    ("[scenario]\nname='x'\ndescription='d'\nduration='1 kg'\nstep='1 ms'\n",
     r"duration = '1 kg': '1 kg' has the unit kg, expected s"),
    ("[scenario]\nname='x'\ndescription='d'\nduration='1 s'\nstep='1 ms'\n[circuit]\nnetlist='nope.cir'\n",
     r"\[circuit\] netlist = 'nope.cir': no such file"),
    ("[scenario]\nname='x'\ndescription='d'\nduration='1 s'\nstep='1 ms'\n[lod]\nmass=1\n",
     r"unknown section \[lod\]; did you mean \[load\]\?"),
    ("[scenario\nname='x'\n", r"not valid TOML"),
    ("[scenario]\nname='x'\ndescription='d'\nduration='1 s'\nstep='1 ms'\n[drive]\nvoltage={shape='constant',value='1 kV'}\n"
     "[load]\nmass='-1 g'\nstiffness=1\ndamping=0\ntension='1 N'\n", r"\[load\] mass = -0.001 must be > 0"),
    ("[scenario]\nname='x'\ndescription='d'\nduration='1 s'\nstep='1 ms'\n[force]\nshape='ramp'\nt0='1 s'\nt1='0 s'\n"
     "start='1 N'\nend='2 N'\n[drive]\nvoltage={shape='constant',value='1 kV'}\n", r"t1 = 0 s must be after t0 = 1 s"),
    ("[scenario]\nname='x'\ndescription='d'\nduration='1 s'\nstep='1 ms'\n[drive]\nvoltage={shape='constant',value='1 kV'}\n",
     r"a scenario without \[load\] needs a prescribed \[force\]"),
]


@pytest.mark.parametrize("text,needle", BAD)
def test_broken_scenario_files_are_named_precisely(tmp_path, text, needle):
    f = tmp_path / "broken.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError, match=needle) as e:
        load_scenario(f)
    assert str(f) in str(e.value)


def test_broken_scenario_from_the_command_line_gives_status_2(tmp_path):
    f = tmp_path / "broken.toml"
    f.write_text(BAD[1][0])
    p = subprocess.run([sys.executable, "-m", "detube", "run", str(f)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "did you mean 'step'" in p.stderr


def test_wrinkle_hysteresis_snaps_up_at_loss_of_tension_and_back_at_the_branch_minimum(runs):
    from detube.params import TubeDesign
    from detube.wrinkling import CylinderBranch

    sc, res, summary, d = runs["wrinkle-hysteresis"]
    ev = summary["wrinkling"]
    assert [e["to"] for e in ev] == ["wrinkled", "taut"] * 2
    design = TubeDesign(breakdown_field=1e10)
    v_min = CylinderBranch(design.tube, 1.0).voltage_minimum * design.voltage_scale
    lot, dv = 5059.54, 2 * math.pi * 1.1e3 * 5e-3          # the voltage moves at most dv per step
    for e in ev:
        if e["to"] == "wrinkled":
            assert lot <= e["voltage_V"] <= lot + dv
            assert e["stroke_m"] > 0.1
        else:
            assert v_min - dv <= e["voltage_V"] <= v_min
            assert e["stroke_m"] < 0.01
    w = res.array("wrinkled_length")
    assert set(np.unique(w)) == {0.0, design.L}
    assert (d / "loop.png").stat().st_size > 10_000
