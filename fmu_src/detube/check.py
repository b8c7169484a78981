"""Numerical stability on stiff and extreme cases: ``detube check`` and ``tests/test_stability.py`` run these.

Each case returns ``(passed, detail)``. A case passes when it ends with finite results and the right flags, or
with a clear error that names the value and the limit; never with NaN. Where a case compares the couplings, the
iterated (implicit) one must stay stable and the detail says what the explicit one did.
"""
import copy
import math

import numpy as np

from .errors import DetubeError, SolverError

def _sc(name):
    from .paths import scenario_file
    from .scenario import load_scenario

    return load_scenario(scenario_file(name))


def _finite(res, *cols):
    return all(np.all(np.isfinite(res.array(c))) for c in cols)


def _run(sc, fmu, **kw):
    from .cosim.runner import run_transient

    return run_transient(sc, fmu, **kw)


def electrical_fast(fmu):
    """Electrical time constant far below the macro step: 1 kOhm output, tau about 2 us, h = 1 ms."""
    sc = _sc("actuator-step")
    sc.circuit["params"] = dict(Rout=1e3, Rel=10.0)
    r = _run(sc, fmu, duration=0.03)
    v = r.array("voltage")
    ok = _finite(r, "stroke", "charge", "voltage") and not r.stopped and abs(v[-1] / 4000.0 - 1) < 1e-3
    return ok, f"voltage follows the source within one step: {v[-1]:.2f} V of 4000 V at 30 ms, " \
               f"max residual {r.max_residual:.1e}, {np.mean(r.array('iterations')[1:]):.1f} passes/step"


def electrical_slow(fmu):
    """Electrical time constant far above the macro step: 1 GOhm output, tau about 2 s, h = 1 ms."""
    sc = _sc("actuator-step")
    sc.circuit["params"] = dict(Rout=1e9, Rel=1e4)
    r = _run(sc, fmu, duration=0.05)
    q = r.array("charge")
    C = r.array("capacitance")[-1]
    expect = C * 4000.0 * (1 - math.exp(-0.04 / (1e9 * C)))  # the source is up from about 10 ms
    ok = _finite(r, "stroke", "charge") and not r.stopped and 0.5 < q[-1] / expect < 1.5
    return ok, f"charge {q[-1]:.3e} C after 50 ms (RC estimate {expect:.3e} C), max residual {r.max_residual:.1e}"


def stiff_mechanics(fmu):
    """A very light mass (10 mg), h = 1 ms: with the tube's stiffness (about 90 N/m) it gives omega h of about 3,
    past the explicit coupling's stability limit of 2, where the lagged tube force pumps energy into the mass; the
    iterated coupling, which solves the mass and the tube together, stays stable. (A stiff spring to ground alone
    does not do it: the master's trapezoidal step treats the spring implicitly in both couplings.)"""
    sc = _sc("actuator-step")
    sc.load = copy.copy(sc.load)
    sc.load.mass, sc.load.stiffness, sc.load.damping = 1e-5, 50.0, 0.01
    imp = _run(sc, fmu, duration=0.05, coupling="implicit")
    exp = _run(sc, fmu, duration=0.05, coupling="explicit")
    xi = np.max(np.abs(imp.array("stroke")))
    xe = np.max(np.abs(exp.array("stroke")))
    diverged = bool(exp.stopped) or not _finite(exp, "stroke") or xe > 10 * xi
    ok = _finite(imp, "stroke", "force") and not imp.stopped and diverged
    what = exp.stopped or f"peak stroke {xe:.3e} m"
    return ok, f"implicit: peak stroke {xi:.3e} m, stable; explicit: {what}"


def stiff_spring(fmu):
    """A very stiff spring to ground (1e5 N/m, 2000 times the default): both couplings stay finite; the stroke is
    held back by the spring."""
    sc = _sc("actuator-step")
    sc.load = copy.copy(sc.load)
    sc.load.stiffness = 1e5
    imp = _run(sc, fmu, duration=0.05, coupling="implicit")
    exp = _run(sc, fmu, duration=0.05, coupling="explicit")
    xi, xe = imp.array("stroke")[-1], exp.array("stroke")[-1]
    ok = _finite(imp, "stroke") and _finite(exp, "stroke") and not imp.stopped and 0 < xi < 1e-4
    return ok, f"stroke after 50 ms: implicit {xi:.3e} m, explicit {xe:.3e} m"


def high_frequency_resonance(fmu):
    """Excitation near the load's resonance and far above it (sine drive at 6 Hz and 200 Hz, 40 steps a period)."""
    from .cosim.loads import Waveform

    sc = _sc("sine-drive")
    base = sc.circuit["sources"]["Vsrc"]
    out = []
    ok = True
    for f in (6.0, 200.0):
        src = Waveform("sine", dict(base.p, frequency=f))
        r = _run(sc, fmu, step=1 / f / 40, duration=4 / f, source_override={"Vsrc": src})
        ok &= _finite(r, "stroke", "charge") and not r.stopped
        out.append(f"{f:g} Hz: stroke amplitude {0.5 * np.ptp(r.array('stroke')[-40:]):.2e} m")
    return ok, "; ".join(out)


def _curve_case(aspect, prestretch, force, jlim=120.0):
    from .continuation import trace_curve
    from .tube import Tube, TubeSolver

    try:
        c = trace_curve(TubeSolver(Tube(aspect, prestretch, jlim)), force)
    except SolverError as e:
        msg = str(e)
        return ("value" in msg or "=" in msg or "thin" in msg), f"clear error: {msg[:160]}"
    arr = c.arrays()
    ok = all(np.all(np.isfinite(v)) for v in arr.values()) and c.end_reason in (
        "loss_of_tension", "snap_through", "breakdown", "gent_limit")
    return ok, f"ends at {c.end_reason}, phi = {c.end.voltage:.5f}, max strain {c.max_actuation_strain:.4f}, " \
               f"{c.end.solver.grid.n} intervals"


def long_tube(fmu):
    """L/B = 20."""
    return _curve_case(20.0, 3.0, 1.0)


def short_tube(fmu):
    """L/B = 0.05."""
    return _curve_case(0.05, 3.0, 1.0)


def near_gent_prestretch(fmu):
    """Pre-stretch b/B = 10.5, near the Gent limit (11.0 for Jlim = 120)."""
    return _curve_case(2.0, 10.5, 1.0)


def small_jlim(fmu):
    """Jlim = 10."""
    return _curve_case(2.0, 3.0, 1.0, jlim=10.0)


def tiny_force(fmu):
    """Normalised force 0.05."""
    return _curve_case(2.0, 2.0, 0.05)


def ramp_through_loss_of_tension(fmu):
    """A voltage ramp past loss of tension in the FMU. With the default film (200 MV/m) the tube wrinkles and snaps
    to a wrinkled cylinder past its breakdown strength: Discard, the breakdown flag, the message names the loss of
    tension and where it lies, and the next step works. With a strong film (10 GV/m) the ramp goes on wrinkled to
    the Gent margin, and comes back taut."""
    from .cosim.fmu_driver import FmuTube

    def ramp(t):
        status, v, wrinkled = 0, 0.0, False
        while status == 0 and v < 40000:
            v += 250.0
            status = t.step(voltage=v)
            wrinkled = wrinkled or (status == 0 and t.get("wrinkled"))
        return status, v, wrinkled

    t = FmuTube(fmu)
    status, v, _ = ramp(t)
    msg = t.get("solver_message")
    flag = t.get("breakdown")
    back = t.step(voltage=4000.0)
    t.close()
    ok = status == 2 and flag and "past loss of tension at 5059.54 V" in msg and back == 0
    s = FmuTube(fmu, params=dict(breakdown_field=1e10))
    status2, v2, wrinkled = ramp(s)
    msg2 = s.get("solver_message")
    gent = "Gent limit" in msg2
    back2 = s.step(voltage=4000.0)
    taut_again = back2 == 0 and not s.get("wrinkled")
    s.close()
    ok = ok and status2 == 2 and wrinkled and gent and taut_again
    return ok, (f"200 MV/m: refused at {v:g} V ({'breakdown' if flag else 'no flag'}, loss of tension at 5059.54 V "
                f"{'named' if '5059.54' in msg else 'not named'}), next step status {back}; 10 GV/m: wrinkled "
                f"{'yes' if wrinkled else 'no'}, refused at {v2:g} V ({'Gent limit' if gent else msg2[:60]}), "
                f"taut again at 4 kV: {'yes' if taut_again else 'no'}")


def force_jump_past_loss_of_tension(fmu):
    """Just below loss of tension (5046 V, default force), the force jumps to 3.04 N, whose loss of tension lies
    lower (4808.74 V): the FMU must name that limit (default film: breakdown in the snap) or, with a strong film,
    go on wrinkled - not fail."""
    from .cosim.fmu_driver import FmuTube

    t = FmuTube(fmu)
    t.step(voltage=5046.0)
    status = t.step(voltage=5046.0, force=3.0411)
    msg = t.get("solver_message")
    code = t.get("solver_status")
    t.close()
    s = FmuTube(fmu, params=dict(breakdown_field=1e10))
    s.step(voltage=5046.0)
    status2 = s.step(voltage=5046.0, force=3.0411)
    wrinkled = status2 == 0 and s.get("wrinkled")
    s.close()
    ok = status == 2 and code == 1 and "past loss of tension at 4808.74 V" in msg and wrinkled
    return ok, (f"200 MV/m: status {status}, solver_status {code} ({msg[:60]}...); 10 GV/m: "
                f"{'wrinkled' if wrinkled else f'status {status2}'}")


def ramp_through_snap_through(fmu):
    """A voltage ramp towards the voltage maximum of the taut equations (L/B = 2, b/B = 6): the membrane loses
    tension first (inside the tube), which is what the FMU must report; the equations' maximum lies beyond."""
    from .continuation import trace_curve
    from .cosim.fmu_driver import FmuTube
    from .params import TubeDesign
    from .tube import TubeSolver

    d = TubeDesign(b=0.06, breakdown_field=1e9)
    c = trace_curve(TubeSolver(d.tube), 1.0, ignore=("loss_of_tension",))
    v_snap = c.snap_through_voltage * d.voltage_scale
    t = FmuTube(fmu, params=dict(b=0.06, breakdown_field=1e9))
    status, v = 0, 0.0
    while status == 0 and v < 1.1 * v_snap:
        v += 0.02 * v_snap
        status = t.step(voltage=v)
    msg = t.get("solver_message")
    lost = t.get("tension_lost")
    t.close()
    ok = status == 2 and lost and math.isfinite(v)
    return ok, f"equations' voltage maximum at {v_snap:.1f} V; the FMU stops at {v:.1f} V: {msg[:90]}"


def sudden_release_open_circuit(fmu):
    """A sudden release of the force in open circuit: the charge is held exactly, the voltage jumps."""
    from .cosim.fmu_driver import FmuTube
    from .params import TubeDesign

    F0 = TubeDesign().force_scale
    t = FmuTube(fmu)
    t.step(voltage=3000.0, force=2.5 * F0)
    q0 = t.get("charge")
    t.step(open_circuit=True)
    st = t.step(force=0.6 * F0)
    q1, v1 = t.get("charge"), t.get("terminal_voltage")
    msg = t.get("solver_message")
    t.close()
    if st == 0:
        ok = q1 == q0 and math.isfinite(v1) and v1 > 3000.0
        return ok, f"charge held ({q1:.6e} C), voltage 3000 V -> {v1:.1f} V in one step"
    ok = math.isfinite(v1) and bool(msg)
    return ok, f"refused with a message: {msg[:120]}"


CASES = [
    ("electrical time constant far below the step", electrical_fast),
    ("electrical time constant far above the step", electrical_slow),
    ("very light mass (explicit diverges)", stiff_mechanics),
    ("very stiff spring", stiff_spring),
    ("excitation near resonance and far above", high_frequency_resonance),
    ("long tube L/B = 20", long_tube),
    ("short tube L/B = 0.05", short_tube),
    ("pre-stretch near the Gent limit", near_gent_prestretch),
    ("small Jlim = 10", small_jlim),
    ("tiny force f = 0.05", tiny_force),
    ("voltage ramp through loss of tension", ramp_through_loss_of_tension),
    ("force jump past loss of tension", force_jump_past_loss_of_tension),
    ("voltage ramp towards a snap-through", ramp_through_snap_through),
    ("sudden release in open circuit", sudden_release_open_circuit),
]


def run_checks(fmu, names=None, log=None):
    rows = []
    for name, fn in CASES:
        if names and name not in names:
            continue
        try:
            passed, detail = fn(fmu)
        except DetubeError as e:
            passed, detail = False, f"error: {e}"
        rows.append({"case": name, "passed": bool(passed), "detail": detail})
        if log:
            log(rows[-1])
    return rows
