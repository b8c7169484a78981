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
        prev_guess = shooting.bvp(tube, ramp[-2], 1.0, tol=1e-10)["sol"]
        for tol in BVP_TOLS:
            try:
                r = shooting.bvp(tube, phi, 1.0, tol=tol)
                cold = _median_time(lambda: shooting.bvp(tube, phi, 1.0, tol=tol), repeat)
                g = (prev_guess.x, prev_guess.y)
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


def run(what, quick=False):
    if what == "solver":
        rows = solver_bench(quick=quick)
        print("\nJSON " + json.dumps(rows))
        return 0
    raise ValueError(what)
