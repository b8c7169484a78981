"""Command line: the subcommands of ``detube`` (``build_parser``; ``detube --help`` lists them with a line each).

Bad arguments give a one-line error on stderr and exit status 2; a solver failure gives a one-line error and
exit status 1.
"""
import argparse
import json
import sys
import time

from .errors import DetubeError, ParameterError, SolverError


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, status 2 (argparse prints the usage as well by default)
        self.exit(2, f"detube: error: {message}\n")


def _finite(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if v != v or v in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"{text!r} is not finite")
    return v


def _positive_int(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{v} must be at least 1")
    return v


def curve_summary(curve):
    """The JSON object of ``detube curve --json`` (the command-line contract)."""
    pts = curve.arrays()
    taut = [st for st in curve.states if not getattr(st, "wrinkled", False)]
    lot = None
    if curve.onset is not None:
        o = curve.onset
        lot = {"voltage": o.voltage, "strain": curve.strain_at_loss_of_tension,
               # the taut/wrinkled boundary: wrinkled where |Z| >= this (L/2: at the ring; 0: the whole tube)
               "wrinkle_boundary_Z": 0.0 if o.cylinder else o.Z, "whole_tube": o.cylinder,
               "uniaxial_stiffness": o.uniaxial_stiffness, "jump": curve.jump,
               "jump_strain": None if curve.jump_target is None else curve.strain(curve.jump_target)}
    elif curve.end_reason == "loss_of_tension":
        lot = {"voltage": curve.end.voltage, "strain": curve.strain(curve.end)}
    return {
        "rest_separation": curve.rest_separation,
        "max_actuation_strain": curve.max_actuation_strain,
        "end_voltage": curve.end.voltage,
        "end_reason": curve.end_reason,
        "end_strain": curve.strain(curve.end),
        "field_ratio": curve.end.field_ratio,
        "snap_through_voltage": curve.snap_through_voltage,
        "loss_of_tension": lot,
        "runtime_s": curve.runtime_s,
        "nodes": taut[-1].solver.grid.n,
        "points": [
            {"voltage": float(v), "strain": float(s), "charge": float(q), "separation": float(l),
             "state": "wrinkled" if getattr(st, "wrinkled", False) else "taut"}
            for v, s, q, l, st in zip(pts["voltage"], pts["strain"], pts["charge"], pts["separation"], curve.states)
        ],
    }


def curve_json(args):
    """What ``detube curve`` computes for its parsed arguments (any object with their attributes): the JSON object
    of ``--json``. Also the ``curve`` case of ``detube sweep``."""
    from .breakdown import BreakdownStrength
    from .continuation import trace_curve
    from .tube import Tube, TubeSolver

    solver = TubeSolver(Tube(args.aspect, args.prestretch, args.jlim), nodes=args.nodes)
    bd = None if args.breakdown is None else BreakdownStrength(args.breakdown, args.breakdown_exponent)
    curve = trace_curve(solver, args.force, breakdown_field=bd, gent_margin=args.gent_margin,
                        stop_at_snap_through=args.stop_at_snap_through, points=args.points,
                        past_loss_of_tension=args.past_loss_of_tension)
    return curve_summary(curve)


def cmd_curve(args):
    out = curve_json(args)
    if args.json:
        print(json.dumps(out))
    else:
        snap = out["snap_through_voltage"]
        print(f"L/B = {args.aspect:g}, b/B = {args.prestretch:g}, P/(2 pi mu B H) = {args.force:g}, "
              f"Jlim = {args.jlim:g}")
        print(f"rest separation L_pre/B      {out['rest_separation']:.8g}")
        print(f"max actuation strain         {out['max_actuation_strain']:.8g}")
        print(f"end voltage Phi/(H sqrt(mu/eps))  {out['end_voltage']:.10g}  ({out['end_reason']})")
        print(f"field ratio ring/middle      {out['field_ratio']:.6g}")
        print(f"snap-through voltage         {'none' if snap is None else f'{snap:.10g}'}")
        lot = out["loss_of_tension"]
        if lot is not None and "whole_tube" in lot:
            where = "the whole tube at once" if lot["whole_tube"] else f"at Z/B = {lot['wrinkle_boundary_Z']:.6g}"
            how = (f"jumps at that voltage to strain {lot['jump_strain']:.6g}" if lot["jump"] else
                   "has no wrinkled equilibrium to go to" if out["end_reason"] == "no_relaxed_equilibrium" else
                   "continues into the wrinkled cylinder")
            print(f"loss of tension              strain {lot['strain']:.8g}, wrinkles {where}; the curve {how}")
            print(f"end strain                   {out['end_strain']:.8g} ({out['end_reason']})")
        print(f"{len(out['points'])} points in {out['runtime_s'] * 1e3:.1f} ms")
    return 0


def cmd_figures(args):
    from .paper import figures

    t0 = time.perf_counter()
    figures(args.outdir, log=lambda m: print(m, flush=True))
    print(f"figures and claims written to {args.outdir} in {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_build_fmu(args):
    from .fmu.build import build_fmu

    build_fmu(args.outdir)
    return 0


def _scenario_path(name):
    from pathlib import Path

    p = Path(name)
    if p.is_dir():
        p = p / "scenario.toml"
    if not p.exists():
        from .scenario import SCENARIOS

        here = SCENARIOS / name / "scenario.toml"
        if here.exists():
            p = here
    return p


def cmd_run(args):
    import os

    from .cosim.runner import run_scenario
    from .fmu.build import cached_fmu
    from .report import write
    from .scenario import load_scenario

    sc = load_scenario(_scenario_path(args.scenario))
    out = args.out or os.path.join("out", sc.name)
    fmu = args.fmu or cached_fmu(log=lambda m: print(m, flush=True))

    def progress(i, n):
        print(f"  {sc.name}: {i}/{n}", flush=True)

    print(f"{sc.name}: {sc.description}", flush=True)
    try:
        results, summary = run_scenario(sc, fmu, step=args.step, coupling=args.coupling, progress=progress)
    except DetubeError as e:  # the run could not start or go on (a limit reached is not an error: see summary)
        write(out, None, {"scenario": sc.name, "error": str(e)})
        raise
    write(out, results, summary)
    if args.reference:
        import shutil

        for src, dst in (("timeseries.csv", "reference.csv"), ("timeseries.png", "reference.png"),
                         ("summary.json", "reference-summary.json"), ("response.csv", "reference-response.csv"),
                         ("loop.png", "reference-loop.png")):
            if os.path.exists(os.path.join(out, src)):
                shutil.copy(os.path.join(out, src), sc.folder / dst)
        print(f"reference result written to {sc.folder}")
    keys = ("steps", "runtime_s", "peak_stroke_m", "max_coupling_residual", "energy_per_cycle_J",
            "energy_per_cycle_J_per_g", "energy_balance_error")
    for k in keys:
        if summary.get(k) is not None:
            v = summary[k]
            print(f"  {k:<28}{v:.6g}" if isinstance(v, float) else f"  {k:<28}{v}")
    for fl in summary["flags"]:
        print(f"  flag {fl['flag']} at t = {fl['time_s']:.6g} s")
    if summary.get("stopped"):
        print(f"  {summary['stopped']}")
    print(f"results in {out}")
    return 1 if summary.get("failed") else 0


def cmd_check(args):
    from .check import run_checks
    from .fmu.build import cached_fmu

    fmu = args.fmu or cached_fmu(log=lambda m: print(m, flush=True, file=sys.stderr))

    def log(row):
        if not args.json:
            print(f"{'PASS' if row['passed'] else 'FAIL'}  {row['case']:<46} {row['detail']}", flush=True)

    rows = run_checks(fmu, log=log)
    if args.json:
        print(json.dumps(rows))
    else:
        print(f"{sum(r['passed'] for r in rows)} passed, {sum(not r['passed'] for r in rows)} failed")
    return 0 if all(r["passed"] for r in rows) else 1


def cmd_sweep(args):
    import os

    from .sweep import SweepError, SweepInterrupted, load_sweep, run_sweep

    if args.scheduler and args.workers:
        print("detube: error: --workers sets the size of the LocalCluster; with --scheduler the cluster has its own "
              "workers", file=sys.stderr)
        return 2
    try:
        sw = load_sweep(args.sweep)
        out = args.out or os.path.join("out", f"sweep-{sw.name}")
        print(f"{sw.name}: {len(sw.cases)} {sw.kind.name} cases -> {out}", flush=True)
        s = run_sweep(sw, out, scheduler=args.scheduler, workers=args.workers, timeout=args.timeout,
                      retry_failed=args.retry_failed)
    except SweepError as e:
        print(f"detube: error: {e}", file=sys.stderr)
        return 2
    except SweepInterrupted as e:
        print(f"detube: {e}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:  # before the first case or while the tables were being closed: nothing half done
        print("detube: interrupted; run the same command again to go on", file=sys.stderr)
        return 130
    print(f"{s['ran']} cases run in {s['seconds']:.1f} s ({s['failed']} failed or lost: see the status and error "
          f"columns), {s['done_before']} done before; results in {out}")
    if args.reference:
        from .sweep import write_reference

        print(f"reference table written to {write_reference(sw, out)}")
    return 0


def cmd_bench(args):
    from . import bench

    return bench.run(args.what, quick=args.quick)


def build_parser():
    p = _Parser(prog="detube", description="Ring-clamped dielectric elastomer tube: solver, FMU and scenarios.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    c = sub.add_parser("curve", help="trace the voltage-strain curve of a tube (normalised)")
    c.add_argument("--aspect", type=_finite, required=True, help="L/B")
    c.add_argument("--prestretch", type=_finite, required=True, help="b/B")
    c.add_argument("--force", type=_finite, required=True, help="P/(2 pi mu B H)")
    c.add_argument("--jlim", type=_finite, default=120.0, help="Gent constant (default 120)")
    c.add_argument("--points", type=_positive_int, default=None, help="at least this many points")
    c.add_argument("--breakdown", type=_finite, default=None,
                   help="normalised breakdown field E_b/sqrt(mu/eps) (default: none); with --breakdown-exponent "
                        "the strength of the unstretched film")
    c.add_argument("--breakdown-exponent", type=_finite, default=0.0,
                   help="E_b = breakdown * (lambda1 lambda2)^n, checked at every point (default 0: constant; "
                        "Koh et al. 2011: 0.565)")
    c.add_argument("--gent-margin", type=_finite, default=0.01,
                   help="end the curve where (I-3)/Jlim reaches 1 - margin (default 0.01)")
    c.add_argument("--stop-at-snap-through", action="store_true",
                   help="end at the first voltage maximum (voltage control) instead of passing it")
    c.add_argument("--past-loss-of-tension", action="store_true",
                   help="continue through loss of tension with the wrinkled (tension-field) membrane to the next "
                        "limit, which end_reason names")
    c.add_argument("--nodes", type=_positive_int, default=None, help="Chebyshev intervals (odd; default by L/B)")
    c.add_argument("--json", action="store_true", help="print one JSON object")
    c.set_defaults(func=cmd_curve)

    f = sub.add_parser("figures", help="reproduce the paper's Figs. 2-7 (PNG, CSV) and check its statements")
    f.add_argument("outdir")
    f.set_defaults(func=cmd_figures)

    u = sub.add_parser("build-fmu", help="write DielectricTube.fmu (FMI 2.0 co-simulation)")
    u.add_argument("outdir", nargs="?", default=".")
    u.set_defaults(func=cmd_build_fmu)

    r = sub.add_parser("run", help="run a coupled scenario (a name in scenarios/ or a path to a .toml)")
    r.add_argument("scenario")
    r.add_argument("--out", default=None, help="results folder (default out/NAME)")
    r.add_argument("--step", type=_finite, default=None, help="macro step in s (overrides the scenario)")
    r.add_argument("--coupling", choices=["implicit", "explicit"], default=None)
    r.add_argument("--fmu", default=None, help="use this FMU instead of building one")
    r.add_argument("--reference", action="store_true",
                   help="also store the result as the scenario's reference (scenarios/NAME/reference.*)")
    r.set_defaults(func=cmd_run)

    k = sub.add_parser("check", help="numerical stability on stiff and extreme cases (a table of what held)")
    k.add_argument("--json", action="store_true", help="print a list of {case, passed, detail}")
    k.add_argument("--fmu", default=None, help="use this FMU instead of building one")
    k.set_defaults(func=cmd_check)

    w = sub.add_parser("sweep", help="run a sweep file's cases on Dask (a LocalCluster, or --scheduler)")
    w.add_argument("sweep", help="the sweep file (.toml)")
    w.add_argument("--out", default=None, help="results folder (default out/sweep-NAME); a rerun skips what is done")
    w.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler (tcp://HOST:8786)")
    w.add_argument("--workers", type=_positive_int, default=None,
                   help="worker processes of the LocalCluster (default: one per core)")
    w.add_argument("--timeout", type=_finite, default=10.0, help="seconds to wait for --scheduler (default 10)")
    w.add_argument("--retry-failed", action="store_true", help="run failed and lost cases again")
    w.add_argument("--reference", action="store_true",
                   help="also store the table as the sweep's reference (reference.csv beside the sweep file)")
    w.set_defaults(func=cmd_sweep)

    b = sub.add_parser("bench", help="print benchmark figures")
    b.add_argument("what", choices=["solver", "fmu", "cosim", "wrinkling", "sweep"])
    b.add_argument("--quick", action="store_true", help="fewer repetitions (for a smoke run)")
    b.set_defaults(func=cmd_bench)
    return p


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ParameterError as e:
        print(f"detube: error: {e}", file=sys.stderr)
        return 2
    except DetubeError as e:
        from .scenario import ScenarioError

        if isinstance(e, ScenarioError):
            print(f"detube: error: {e}", file=sys.stderr)
            return 2
        print(f"detube: {e}", file=sys.stderr)
        return 1



if __name__ == "__main__":
    sys.exit(main())
