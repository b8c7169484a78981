"""Benchmarks that print figures (``detube bench solver``). Targets live here and in the README, not in tests.

Solver benchmark, for L/B in {0.5, 6, 20} at b/B = 3, P/(2 pi mu B H) = 1, at 80% of the voltage of loss of tension:

* collocation (this solver) for several grid sizes: cold-solve time (rest state and voltage ramp from nothing),
  warm-step time (median over a 1000-point voltage ramp from zero, each step started from the previous two
  states), and the relative error of separation and charge against a converged reference (361 intervals);
* ``scipy.integrate.solve_bvp`` for several tolerances, cold (from the same starting shape) and warm (from the
  solution one ramp step earlier);
* the paper's shooting method for several integration tolerances (cold).
"""
import json
import platform
import time

import numpy as np

from .continuation import trace_curve
from .tube import Tube, TubeSolver
from . import shooting

ASPECTS = (0.5, 6.0, 20.0)
NODES = (11, 15, 21, 31, 41, 61, 81, 121)
BVP_TOLS = (1e-4, 1e-6, 1e-8)
SHOOT_TOLS = (1e-6, 1e-8, 1e-10)


def _median_time(fn, repeat):
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def _rel(a, b):
    return abs(a / b - 1.0)


def machine():
    import os

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}"


def solver_bench(quick=False, out=print):
    ramp_n = 100 if quick else 1000
    repeat = 1 if quick else 3
    rows = []
    for a in ASPECTS:
        tube = Tube(a, 3.0)
        lot = trace_curve(TubeSolver(tube), 1.0).end.voltage
        phi = 0.8 * lot
        ref = TubeSolver(tube, nodes=361, xtol=1e-13, max_resolution_error=None).solve(phi, 1.0)
        out(f"\nL/B = {a:g}: phi = {phi:.6f} (80% of loss of tension at {lot:.6f}); reference: 361 intervals, "
            f"separation {ref.separation:.12f}, charge {ref.charge:.12f}")
        out(f"{'method':<12}{'setting':>12}{'err sep':>10}{'err charge':>12}{'cold ms':>10}{'warm ms':>10}{'iters':>7}")
        ramp = np.linspace(0.0, phi, ramp_n + 1)
        for n in NODES:
            s = TubeSolver(tube, nodes=n, max_resolution_error=None)
            st = s.solve(phi, 1.0)
            cold = _median_time(lambda: TubeSolver(tube, nodes=n, max_resolution_error=None).solve(phi, 1.0), repeat)
            prev, cur = None, s.solve(0.0, 1.0)
            ts, its = [], []
            for v in ramp[1:]:
                t0 = time.perf_counter()
                nxt = s.solve(v, 1.0, guess=cur, previous=prev)
                ts.append(time.perf_counter() - t0)
                its.append(nxt.iterations)
                prev, cur = cur, nxt
            row = dict(aspect=a, method="collocation", setting=f"N={n}", err_sep=_rel(st.separation, ref.separation),
                       err_charge=_rel(st.charge, ref.charge), cold_ms=1e3 * cold, warm_ms=1e3 * float(np.median(ts)),
                       iters=float(np.median(its)))
            rows.append(row)
            _print_row(out, row)
        for tol in BVP_TOLS:
            try:
                r = shooting.bvp(tube, phi, 1.0, tol=tol)
                cold = _median_time(lambda: shooting.bvp(tube, phi, 1.0, tol=tol), repeat)
                prev_sol = shooting.bvp(tube, ramp[-2], 1.0, tol=tol)["sol"]  # one ramp step earlier, same tol
                g = (prev_sol.x, prev_sol.y)
                warm = _median_time(lambda: shooting.bvp(tube, phi, 1.0, tol=tol, guess=g), repeat)
                row = dict(aspect=a, method="solve_bvp", setting=f"tol={tol:.0e}",
                           err_sep=_rel(r["separation"], ref.separation), err_charge=_rel(r["charge"], ref.charge),
                           cold_ms=1e3 * cold, warm_ms=1e3 * warm, iters=float(r["mesh"]))
            except Exception as e:  # a baseline's failure is a result to print, not a crash
                row = dict(aspect=a, method="solve_bvp", setting=f"tol={tol:.0e}", failed=str(e))
            rows.append(row)
            _print_row(out, row)
        for tol in SHOOT_TOLS:
            try:
                t0 = time.perf_counter()
                r = shooting.shoot(tube, phi, 1.0, rtol=tol)
                cold = time.perf_counter() - t0
                row = dict(aspect=a, method="shooting", setting=f"rtol={tol:.0e}",
                           err_sep=_rel(r.separation, ref.separation), err_charge=_rel(r.charge, ref.charge),
                           cold_ms=1e3 * cold, warm_ms=float("nan"), iters=float(r.shots))
            except Exception as e:
                row = dict(aspect=a, method="shooting", setting=f"rtol={tol:.0e}", failed=str(e))
            rows.append(row)
            _print_row(out, row)
    out("\n(iters: median Newton iterations per warm step for collocation; mesh points for solve_bvp; "
        "shots for shooting)")
    _speedup(rows, out)
    out(f"machine: {machine()}")
    return rows


def _print_row(out, r):
    if "failed" in r:
        out(f"{r['method']:<12}{r['setting']:>12}  failed: {r['failed'][:70]}")
        return
    out(f"{r['method']:<12}{r['setting']:>12}{r['err_sep']:>10.1e}{r['err_charge']:>12.1e}{r['cold_ms']:>10.2f}"
        f"{r['warm_ms']:>10.3f}{r['iters']:>7.0f}")


def _speedup(rows, out):
    """For each tube: the cheapest collocation setting with both errors <= 1e-6 against the cheapest warm
    solve_bvp with errors at least as small."""
    out("\ntarget: warm step <= 0.5 ms at errors <= 1e-6, >= 20x faster than solve_bvp at equal error")
    for a in ASPECTS:
        ok = [r for r in rows if r["aspect"] == a and r["method"] == "collocation" and "failed" not in r
              and max(r["err_sep"], r["err_charge"]) <= 1e-6]
        if not ok:
            out(f"L/B = {a:g}: no collocation setting reached 1e-6")
            continue
        best = min(ok, key=lambda r: r["warm_ms"])
        err = max(best["err_sep"], best["err_charge"])
        bv = [r for r in rows if r["aspect"] == a and r["method"] == "solve_bvp" and "failed" not in r
              and max(r["err_sep"], r["err_charge"]) <= max(err, 1e-6)]
        if bv:
            b = min(bv, key=lambda r: r["warm_ms"])
            out(f"L/B = {a:g}: collocation {best['setting']} warm {best['warm_ms']:.3f} ms at error {err:.1e}; "
                f"solve_bvp {b['setting']} warm {b['warm_ms']:.2f} ms: {b['warm_ms'] / best['warm_ms']:.0f}x")
        else:
            out(f"L/B = {a:g}: collocation {best['setting']} warm {best['warm_ms']:.3f} ms at error {err:.1e}; "
                "no solve_bvp setting reached that error")


def fmu_bench(quick=False, out=print, fmu_path=None):
    """One co-simulation step of DielectricTube.fmu through FMPy's FMU2Slave (setReal voltage, doStep, getReal of
    stroke, charge and capacitance) against the same step without FMI (TubeCoSim) and a bare warm solver call, on
    the default tube (VHB-like, L/B = 2, b/B = 3, f = 1) along a voltage ramp to 80% of loss of tension."""
    import tempfile

    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    from .fmu.build import build_fmu
    from .fmu.model import TubeCoSim
    from .params import TubeDesign

    n = 200 if quick else 1000
    d = TubeDesign()
    lot = trace_curve(TubeSolver(d.tube), 1.0).end.voltage * d.voltage_scale
    volts = np.linspace(0.0, 0.8 * lot, n + 1)[1:]
    with tempfile.TemporaryDirectory() as tmp:
        path = fmu_path or build_fmu(tmp, log=lambda *a: None)
        md = read_model_description(str(path))
        vr = {v.name: v.valueReference for v in md.modelVariables}
        unzip = extract(str(path))
        s = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="bench")
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        outs = [vr["stroke"], vr["charge"], vr["capacitance"]]
        ts, last = [], None
        for i, v in enumerate(volts):
            t0 = time.perf_counter()
            s.setReal([vr["voltage"]], [v])
            s.doStep(i * 1e-3, 1e-3)
            last = s.getReal(outs)
            ts.append(time.perf_counter() - t0)
        s.terminate()
        s.freeInstance()
    m = TubeCoSim()
    m.initialize()
    tm, direct = [], None
    for v in volts:
        t0 = time.perf_counter()
        m.inputs["voltage"] = v
        o = m.evaluate()
        m.commit()
        direct = (o["stroke"], o["charge"], o["capacitance"])
        tm.append(time.perf_counter() - t0)
    solver = TubeSolver(d.tube)
    prev, cur, tsol = None, solver.solve(0.0, 1.0), []
    for v in volts:
        t0 = time.perf_counter()
        nxt = solver.solve(v / d.voltage_scale, 1.0, guess=cur, previous=prev)
        tsol.append(time.perf_counter() - t0)
        prev, cur = cur, nxt
    fmu_ms, model_ms, solver_ms = (1e3 * float(np.median(x)) for x in (ts, tm, tsol))
    out(f"default tube, {n}-step voltage ramp to {0.8 * lot:.0f} V (80% of loss of tension at {lot:.0f} V)")
    out(f"{'':<44}{'median ms':>10}{'p95 ms':>9}")
    for label, x in (("FMU step through FMPy (set, doStep, get)", ts), ("same step without FMI (TubeCoSim)", tm),
                     ("bare warm solver call", tsol)):
        out(f"{label:<44}{1e3 * np.median(x):>10.3f}{1e3 * np.percentile(x, 95):>9.3f}")
    agree = max(abs(a / b - 1) for a, b in zip(last, direct))
    out(f"FMU and direct outputs at the last step agree to {agree:.1e} (relative)")
    out("target: one warm FMU step <= 1 ms median")
    out(f"machine: {machine()}")
    return {"fmu_ms": fmu_ms, "model_ms": model_ms, "solver_ms": solver_ms, "agreement": agree}


def run(what, quick=False):
    if what == "solver":
        rows = solver_bench(quick=quick)
        print("\nJSON " + json.dumps(rows))
        return 0
    if what == "fmu":
        print("\nJSON " + json.dumps(fmu_bench(quick=quick)))
        return 0
    raise ValueError(what)
