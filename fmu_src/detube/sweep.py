"""Sweeps of cases on Dask (``detube sweep SWEEP.toml``): designs, loads and circuits, on this machine or a cluster.

A sweep file (TOML, data only: nothing in it runs code) names the kind of case, the parameters and the outputs::

    [sweep]   name, description, case ("curve" or "scenario"), scenario (for case = "scenario": a scenario folder
              or .toml, relative to the sweep file, or a name in scenarios/), outputs (keys of the case's result)
    [fixed]   parameters with one value for every case
    [vary]    parameters that take each of their values: a list, or a range {from, to, n[, log]}; the cases are
              every combination (a product) of these and of the two groups below
    [zip]     lists (or ranges) of one length, taken together: the i-th value of each is one entry of the product
    [sample]  a seeded Latin hypercube: n, seed, and ranges {from, to[, log]}: n points, one entry of the product
    [plot]    output, x[, y]: the figures (map.png of the output over x and y, lines.png of it over x)

A value may carry its unit ("10 mm"); it must fit the parameter (normalised curve parameters are pure numbers,
scenario keys have the units of the scenario file). A case kind (``KINDS``) says what its parameters and outputs are
called and runs one case; adding a kind is one class and one entry.

Results go to ``results.csv`` (the rows of each batch appended and flushed when its results arrive) and
``results.parquet`` (rewritten whole, atomically, every few seconds and at the end): the case's inputs, outputs,
``status`` (ok, failed, lost: its worker died a fourth time running it), ``error``, ``run_s`` and ``cpu_s`` (wall
and CPU time of the case on its worker: their ratio shows how much other processes slowed it) and ``worker``.
Each case is identified by a content hash of its kind, inputs (and scenario and netlist text) and of the detube
version and sources, so a second run into the same folder skips what is done.
"""
import argparse
import copy
import csv
import difflib
import hashlib
import io
import itertools
import json
import logging
import math
import os
import shutil
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from . import __version__, units
from .errors import DetubeError, check_finite, read_toml

SECTIONS = ("sweep", "fixed", "vary", "zip", "sample", "plot")
SWEEP_KEYS = ("name", "description", "case", "scenario", "outputs")
#: the last columns: status (ok, failed, lost), error message, run time and CPU time of the case on its worker
TAIL = {"status": "str", "error": "str", "run_s": "float", "cpu_s": "float", "worker": "str"}
PARQUET_EVERY_S = 5.0
TASK_S = 1.0  # aim for the CPU time of one call of a worker's actor (a batch of cheap cases)
#: the least CPU time of a call towards the end of a sweep: a call costs about 1 ms of CPU (this process and the
#: worker together, measured by ``detube bench sweep`` with calls that do nothing; 1.4 ms through the scheduler),
#: so a call of 50 ms keeps that under 3%, while the
#: last call, the one the other workers may wait for, stays short (25, 50 and 100 ms: the same 2-worker time, within
#: this machine's noise, in an interleaved A/B of ten rounds of the 200-curve bench sweep)
MIN_TASK_S = 0.05
MAX_BATCH = 100
WORKERS_EVERY_S = 1.0  # how often a sweep looks for workers that joined the cluster (after a result)
READMIT_S = 5.0  # a worker lost while the scheduler still lists it is checked again after this
GIVE_UP_S = 10.0  # how long a sweep waits when every worker listed is unable to run its cases


class SweepError(DetubeError, ValueError):
    """A sweep file, results folder or scheduler that cannot be used (bad input: exit status 2); the message names
    the file, key and value."""


class SweepInterrupted(DetubeError):
    """The sweep was stopped (Ctrl-C); the results so far are written and a rerun with the same folder completes it."""


def _nearest(name, known):
    close = difflib.get_close_matches(name, list(known), n=1, cutoff=0.5)
    return f"; did you mean {close[0]!r}?" if close else f"; known: {', '.join(sorted(known))}"


def _one_line(exc):
    msg = str(exc).strip().splitlines()
    text = msg[0] if msg else ""
    if not isinstance(exc, DetubeError):
        text = f"{type(exc).__name__}: {text}"
    return text[:500]


def _pick(d, dotted):
    """The value at a dotted key of a nested dict, None where a level is missing or null."""
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            return None
        d = d[part]
    return d


def _flatten(table, prefix=""):
    """Dotted keys of a TOML table; a table with 'from' or 'to' is a range (a leaf)."""
    out = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and not ({"from", "to"} & set(v)):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


# ---------------------------------------------------------------------------------------------------- case kinds

class CaseKind:
    """One kind of case. A subclass sets ``name`` and implements (``FunctionCase`` does it for a plain function):

    ``parameters()``  names it accepts -> "real", "int", "bool" or "any" (what a range needs: "real")
    ``outputs()``     names of its result (dotted for nested keys) -> column type ("float", "int", "bool", "str",
                      "json": a list or table kept as JSON text)
    ``value(name, v)``  check a value given for ``name``; return what the case gets (SI numbers); raise ValueError
    ``label()``         how errors name it ("a curve case", "scenario PATH")
    ``check(params)``   cheap check of a whole case, in the parent before any case runs; raise DetubeError
    ``run(params)``     run one case on a worker: a dict of results (nested); raise on failure
    ``setup()``         once per worker process (imports, FMU, ngspice); ``prepare()`` once in the parent
    ``identity()``      text that, besides the parameters, makes a case what it is (in its content hash)
    """

    name = None

    def __init__(self, sweep_path, table):
        self.sweep_path = Path(sweep_path)

    def check(self, params):
        pass

    def prepare(self, log):
        pass

    def setup(self):
        pass

    def identity(self):
        return ""

    def label(self):
        return f"{'an' if self.name[0] in 'aeiou' else 'a'} {self.name} case"

    def status(self, result):
        return "ok", None


class FunctionCase(CaseKind):
    """A case that is one call ``function(params) -> dict`` (nested dicts allowed; outputs name dotted keys).

    ``units``: parameter -> a unit of ``detube.units`` ("1" for a pure number, "V", "m", "Hz" ...: a value or range
    with another dimension is refused), "int" (a whole number >= 1), "bool" or "str". ``defaults`` for those not
    ``required``; ``outputs``: name -> column type; ``check(params)``: an optional cheap check run in the parent on
    every case before any runs. A new kind is one entry of ``KINDS``, e.g.::

        KINDS["envelope"] = lambda path, table: FunctionCase(
            "envelope", detube.envelope.sweep_case, units={"aspect": "1", "priming": "V"},
            outputs={"energy_per_cycle_J": "float"}, required=("aspect",), defaults={"priming": 1000.0})

    ``function`` and ``check`` must be importable module-level functions (they travel to the workers by name).
    """

    def __init__(self, name, function, units, outputs, defaults=None, required=(), check=None, sweep_path="."):
        super().__init__(sweep_path, {})
        self.name, self.function, self.units, self._outputs = name, function, dict(units), dict(outputs)
        self.defaults, self.required, self.checker = dict(defaults or {}), tuple(required), check

    def parameters(self):
        return {k: u if u in ("int", "bool", "str") else "real" for k, u in self.units.items()}

    def outputs(self):
        return self._outputs

    def value(self, name, v):
        u = self.units[name]
        if u == "bool":
            if not isinstance(v, bool):
                raise ValueError(f"{v!r} is not true or false")
            return v
        if u == "int":
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{v!r} is not a whole number >= 1")
            return v
        if u == "str":
            if not isinstance(v, str):
                raise ValueError(f"{v!r} is not a string")
            return v
        try:
            return check_finite(name, units.parse(v, u))
        except (units.UnitError, DetubeError) as e:
            raise ValueError(str(e)) from None

    def check(self, params):
        missing = [k for k in self.required if k not in params]
        if missing:
            raise SweepError(f"{self.label()} needs {', '.join(missing)} (in [fixed], [vary], [zip] or [sample])")
        if self.checker is not None:
            self.checker(dict(self.defaults, **params))

    def run(self, params):
        return self.function(dict(self.defaults, **params))


def _curve_actions():
    """The options of ``detube curve`` (the curve case's parameters are exactly these), by destination."""
    from .cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return {a.dest: a for a in sub.choices["curve"]._actions if a.dest not in ("help", "json")}


#: the keys of ``detube curve --json`` and their types (tests check these against a real curve)
CURVE_OUTPUTS = {
    "rest_separation": "float", "max_actuation_strain": "float", "end_voltage": "float", "end_reason": "str",
    "end_strain": "float", "field_ratio": "float", "snap_through_voltage": "float", "loss_of_tension": "json",
    "loss_of_tension.voltage": "float", "loss_of_tension.strain": "float",
    "loss_of_tension.wrinkle_boundary_Z": "float", "loss_of_tension.whole_tube": "bool",
    "loss_of_tension.uniaxial_stiffness": "float", "loss_of_tension.jump": "bool",
    "loss_of_tension.jump_strain": "float", "runtime_s": "float", "nodes": "int", "points": "json",
}


def curve_case(params):
    """One curve case: ``detube curve --json`` for the options in ``params`` (all of them, defaults included)."""
    from .cli import curve_json

    return curve_json(SimpleNamespace(**params))


def check_curve(params):
    """The tube, force and breakdown law of a curve case, as the solver checks them (ParameterError)."""
    from .breakdown import BreakdownStrength
    from .tube import Tube, check_force

    Tube(params["aspect"], params["prestretch"], params["jlim"])
    check_force(params["force"])
    if params["breakdown"] is not None:
        BreakdownStrength(params["breakdown"], params["breakdown_exponent"])


class CurveCase(FunctionCase):
    """``detube curve`` for one set of its (normalised) options: aspect, prestretch, force, jlim, breakdown, ...;
    the parameters, their defaults and which are required are read from the command's own options."""

    def __init__(self, sweep_path, table):
        acts = _curve_actions()
        kinds = {d: "bool" if a.nargs == 0 else "int" if a.type.__name__ == "_positive_int" else "1"
                 for d, a in acts.items()}
        super().__init__("curve", curve_case, kinds, CURVE_OUTPUTS, defaults={d: a.default for d, a in acts.items()},
                         required=[d for d, a in acts.items() if a.required], check=check_curve,
                         sweep_path=sweep_path)

    def setup(self):
        from . import continuation  # noqa: F401  (numpy, scipy and the solver imported once per worker)


#: the envelope of allowable states (``detube envelope``, ``detube.envelope``) of a normalised tube: its options
ENVELOPE_UNITS = {"aspect": "1", "prestretch": "1", "force_min": "1", "force_max": "1", "jlim": "1", "breakdown": "1",
                  "breakdown_exponent": "1", "gent_margin": "1", "past_loss_of_tension": "bool", "nodes": "int",
                  "boundary_points": "int"}
ENVELOPE_DEFAULTS = {"force_min": 0.05, "jlim": 120.0, "breakdown": None, "breakdown_exponent": 0.0,
                     "gent_margin": 0.01, "past_loss_of_tension": False, "nodes": None, "boundary_points": 32}
#: the keys of ``Envelope.summary()`` (the envelope part of ``detube envelope --json``)
ENVELOPE_OUTPUTS = {"force_min": "float", "force_max": "float", "area": "float", "area_from_l_f": "float",
                    "quadrature_gap": "float", "limits": "json", "corners": "json", "injective": "bool",
                    "max_dphi_df_at_fixed_charge": "float", "runtime_s": "float", "resolution": "json"}


def envelope_case(params):
    """One envelope case: ``detube envelope``'s area and limits for a normalised tube and force range (the
    boundary resolution as the command's: ``boundary_points`` along the force curves, half along the others)."""
    from .breakdown import BreakdownStrength
    from .envelope import tube_envelope
    from .tube import Tube

    p = params
    bd = None if p["breakdown"] is None else BreakdownStrength(p["breakdown"], p["breakdown_exponent"])
    n = p["boundary_points"]
    env = tube_envelope(Tube(p["aspect"], p["prestretch"], p["jlim"]), p["force_min"], p["force_max"], breakdown=bd,
                        gent_margin=p["gent_margin"], relaxed=p["past_loss_of_tension"], nodes=p["nodes"],
                        n_curve=n, n_limit=max(4, n // 2), n_rest=max(4, n // 2))
    return env.summary()


def check_envelope(params):
    """The tube, both forces (f_min < f_max) and the breakdown law of an envelope case (ParameterError)."""
    from .errors import ParameterError
    from .tube import check_force

    check_curve(dict(params, force=params["force_max"]))
    check_force(params["force_min"])
    if not params["force_min"] < params["force_max"]:
        raise ParameterError(f"force_min = {params['force_min']:g} must be below force_max = "
                             f"{params['force_max']:g}")


class EnvelopeCase(FunctionCase):
    """``detube envelope`` for a normalised tube: parameters ``ENVELOPE_UNITS``, outputs ``ENVELOPE_OUTPUTS``."""

    def __init__(self, sweep_path, table):
        super().__init__("envelope", envelope_case, ENVELOPE_UNITS, ENVELOPE_OUTPUTS, defaults=ENVELOPE_DEFAULTS,
                         required=("aspect", "prestretch", "force_max"), check=check_envelope, sweep_path=sweep_path)


#: summary.json keys of a scenario run (detube.cosim.runner.summarise), and those of generator and frequency sweeps
SCENARIO_OUTPUTS = {
    "scenario": "str", "description": "str", "coupling": "str", "step_s": "float", "duration_s": "float",
    "steps": "int", "peak_stroke_m": "float", "final_stroke_m": "float", "max_coupling_residual": "float",
    "mean_iterations": "float", "flags": "json", "wrinkling": "json", "stopped": "str", "failed": "bool",
    "runtime_s": "float",
}
GENERATOR_OUTPUTS = {
    "energy_per_cycle_J": "float", "energy_per_cycle_J_per_g": "float", "mechanical_work_per_cycle_J": "float",
    "free_energy_change_per_cycle_J": "float", "energy_balance_error": "float", "cycles_completed": "int",
    "energy_by_cycle_J": "json", "elastomer_mass_g": "float",
}
_WORKER = {}  # per worker process: the FMU path and whatever else is loaded once


def _override(data, params):
    """A copy of a scenario's parsed TOML with the dotted keys of ``params`` set."""
    data = copy.deepcopy(data)
    for key, v in params.items():
        *head, leaf = key.split(".")
        t = data
        for part in head:
            t = t.setdefault(part, {})
        t[leaf] = v
    return data


def _dimension(v):
    """The dimension of a quantity string ('10 mm' -> that of m), None for a bare number."""
    if not isinstance(v, str):
        return None
    m = units._NUMBER.match(v)
    return units._unit(m.group(2) or "1")[1] if m else None


def _locked_fmu(log=lambda m: None):
    """``cached_fmu`` under a file lock in the cache folder: workers that share it (a cluster's home on a network
    file system) build the FMU one at a time, and the later ones find it built."""
    import fcntl

    from .fmu.build import cached_fmu
    from .kernel import cache_root

    root = cache_root()
    root.mkdir(parents=True, exist_ok=True)
    with open(root / "build.lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        return str(cached_fmu(log=log))


class ScenarioCase(CaseKind):
    """A scenario file run by ``detube run``'s runner; parameters are its dotted keys (``tube.L``, ``load.mass``,
    ``circuit.params.Rout``, ``circuit.sources.Vsrc.end``...) whose values replace the file's."""

    name = "scenario"

    def __init__(self, sweep_path, table):
        from .cli import _scenario_path
        from .scenario import MAX_BYTES, TUBE_UNITS, load_scenario

        super().__init__(sweep_path, table)
        if "scenario" not in table:
            raise SweepError(f"{sweep_path}: [sweep] case = 'scenario' needs scenario = 'FOLDER or FILE.toml'")
        p = self.sweep_path.parent / table["scenario"]
        p = p / "scenario.toml" if p.is_dir() else p
        self.path = p if p.is_file() else _scenario_path(table["scenario"])
        self.base = load_scenario(self.path)  # a bad scenario is a ScenarioError (exit 2) here
        self.path = self.path.resolve()
        self.data = read_toml(self.path, "scenario", SweepError, MAX_BYTES)
        self.names = {k: "any" for k in _flatten(self.data)}
        self.names.update({f"tube.{k}": "any" for k in TUBE_UNITS})
        self.fmu = None

    def parameters(self):
        return self.names

    def label(self):
        return f"scenario {self.path}"

    def outputs(self):
        out = dict(SCENARIO_OUTPUTS)
        if self.base.kind == "generator":
            out.update(GENERATOR_OUTPUTS)
        if self.base.kind == "frequency_sweep":
            out.update({"sweep": "json", "peak_frequency_Hz": "float"})
        return out

    def load(self, params):
        from .scenario import load_scenario

        return load_scenario(self.path, edit=lambda d: _override(d, params))

    def value(self, name, v):
        from .scenario import ScenarioError

        try:
            self.load({name: v})
        except ScenarioError as e:
            raise ValueError(str(e)) from None
        if _dimension(v) is not None:
            return units.parse_any(v)
        return v

    def same_dimension(self, a, b):
        return _dimension(a) is None or _dimension(b) is None or _dimension(a) == _dimension(b)

    def check(self, params):
        self.load(params)

    def identity(self):
        text = self.path.read_text()
        if self.base.circuit is not None:
            text += Path(self.base.circuit["netlist"]).read_text()
        return text

    def prepare(self, log):
        if self.fmu is None:
            self.fmu = _locked_fmu(log)  # built here once, not by every worker at the same time

    def setup(self):
        if "fmu" not in _WORKER:
            _WORKER["fmu"] = self.fmu if self.fmu and os.path.exists(self.fmu) else _locked_fmu()
        if self.base.circuit is not None and "ngspice" not in _WORKER:
            from .cosim.ngspice import engine

            _WORKER["ngspice"] = engine()  # PySpice's ngspice is one per process: loaded once, kept

    def run(self, params):
        from .cosim.runner import run_scenario
        from .report import _clean

        self.setup()
        _, summary = run_scenario(self.load(params), _WORKER["fmu"])
        return _clean(summary)

    def status(self, result):
        if result.get("failed"):
            return "failed", result.get("stopped") or "the run failed"
        return "ok", None


#: case kinds by name: ``case = NAME`` in a sweep file; a new kind is one more entry (``FunctionCase``)
KINDS = {"curve": CurveCase, "scenario": ScenarioCase, "envelope": EnvelopeCase}


# ---------------------------------------------------------------------------------------------------- sweep file

class Sweep:
    """A checked sweep file: ``kind`` (a CaseKind), ``cases`` (list of parameter dicts), ``outputs``, ``plot``."""

    def __init__(self, path, name, description, kind, cases, varied, outputs, plot, sampled=()):
        self.path, self.name, self.description, self.kind = path, name, description, kind
        self.cases, self.varied, self.outputs, self.plot = cases, varied, outputs, plot
        self.sampled = tuple(sampled)  # the parameters of [sample]: continuous, not on a grid

    def case_hash(self, params):
        return _case_hash(self.kind, params)


def _case_hash(kind, params):
    """The content hash of a case: detube's version and sources (``fmu.build.source_hash``), the kind, its
    identity (a scenario's and netlist's text) and the parameters."""
    from .fmu.build import source_hash

    if getattr(kind, "_digest", None) is None:
        kind._digest = hashlib.sha256((source_hash() + kind.identity()).encode()).hexdigest()
    blob = json.dumps([__version__, kind.name, kind._digest, sorted(params.items())], default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def _range(fail, kind, where, name, spec, need_n=True):
    allowed = {"from", "to", "n", "log"} if need_n else {"from", "to", "log"}
    for k in spec:
        if k not in allowed:
            fail(where, f"{name}: unknown key {k!r} in a range{_nearest(k, allowed)}")
    for k in ("from", "to") + (("n",) if need_n else ()):
        if k not in spec:
            fail(where, f"{name}: a range needs {k!r}")
    if kind.parameters()[name] not in ("real", "any"):
        fail(where, f"{name}: a range needs a real-valued parameter; give a list")
    ends = []
    for k in ("from", "to"):
        try:
            ends.append(kind.value(name, spec[k]))
        except ValueError as e:
            fail(where, f"{name}.{k} = {spec[k]!r}: {e}")
        if isinstance(ends[-1], bool) or not isinstance(ends[-1], (int, float)):
            fail(where, f"{name}.{k} = {spec[k]!r} is not a number")
    if hasattr(kind, "same_dimension") and not kind.same_dimension(spec["from"], spec["to"]):
        fail(where, f"{name}: from = {spec['from']!r} and to = {spec['to']!r} have units of different kinds")
    log = spec.get("log", False)
    if not isinstance(log, bool):
        fail(where, f"{name}.log = {log!r} must be true or false")
    if log and not (ends[0] > 0 and ends[1] > 0):
        fail(where, f"{name}: a log range needs from and to > 0 (from = {ends[0]:g}, to = {ends[1]:g})")
    if not need_n:
        return ends[0], ends[1], log
    n = spec["n"]
    if isinstance(n, bool) or not isinstance(n, int):
        fail(where, f"{name}.n = {n!r} is not a whole number")
    if n < 1:
        fail(where, f"{name}.n = {n}: the grid is empty (n must be >= 1)")
    vals = np.geomspace(*ends, n) if log else np.linspace(*ends, n)
    return [float(x) for x in vals]


def _axis_values(fail, kind, where, name, spec):
    if isinstance(spec, dict):
        return _range(fail, kind, where, name, spec)
    vals = spec if isinstance(spec, list) else [spec]
    if not vals:
        fail(where, f"{name} = []: the grid is empty")
    out = []
    for v in vals:
        try:
            out.append(kind.value(name, v))
        except ValueError as e:
            fail(where, f"{name} = {v!r}: {e}")
    return out


def _lhs(fail, kind, table):
    """The [sample] group: a Latin hypercube (scipy.stats.qmc, seeded): each range is cut into n equal strata
    (in log for log = true) and each stratum holds exactly one of the n points."""
    from scipy.stats import qmc

    n, seed = table.get("n"), table.get("seed", 0)
    if isinstance(n, bool) or not isinstance(n, int):
        fail("sample", f"n = {n!r}: give the number of points, a whole number")
    if n < 1:
        fail("sample", f"n = {n}: the grid is empty (n must be >= 1)")
    if isinstance(seed, bool) or not isinstance(seed, int):
        fail("sample", f"seed = {seed!r} is not a whole number")
    ranges = {k: v for k, v in _flatten({k: v for k, v in table.items() if k not in ("n", "seed")}).items()}
    if not ranges:
        fail("sample", "no ranges to sample: the grid is empty")
    bounds = {}
    for name, spec in ranges.items():
        if not isinstance(spec, dict):
            fail("sample", f"{name} = {spec!r}: give a range {{from = ..., to = ...}}")
        bounds[name] = _range(fail, kind, "sample", name, spec, need_n=False)
    u = qmc.LatinHypercube(d=len(bounds), seed=seed).random(n)
    pts = []
    for row in u:
        pt = {}
        for x, (name, (lo, hi, log)) in zip(row, bounds.items()):
            pt[name] = float(math.exp(math.log(lo) + x * (math.log(hi) - math.log(lo))) if log
                             else lo + x * (hi - lo))
        pts.append(pt)
    return pts


def load_sweep(path):
    """Read and check a sweep file: every name, unit and value, and every case (``kind.check``), before anything
    runs. Raises SweepError (or the kind's DetubeError, e.g. a ScenarioError) naming the file, section and key."""

    path = Path(path)
    data = read_toml(path, "sweep", SweepError)

    def fail(where, msg):
        raise SweepError(f"{path}: [{where}] {msg}")

    for sec in data:
        if sec not in SECTIONS:
            raise SweepError(f"{path}: unknown section [{sec}]{_nearest(sec, SECTIONS)}")
        if not isinstance(data[sec], dict):
            raise SweepError(f"{path}: {sec} must be a section [{sec}]")
    head = data.get("sweep")
    if head is None:
        raise SweepError(f"{path}: missing section [sweep]")
    for k in head:
        if k not in SWEEP_KEYS:
            fail("sweep", f"unknown key {k!r}{_nearest(k, SWEEP_KEYS)}")
    kname = head.get("case")
    if kname not in KINDS:
        fail("sweep", f"case = {kname!r} is not a kind of case{_nearest(str(kname), KINDS)}")
    kind = KINDS[kname](path, head)
    known = kind.parameters()

    def known_name(where, name):
        if name not in known:
            fail(where, f"{name!r} is not a parameter of {kind.label()}{_nearest(name, known)}")

    fixed = {}
    for name, v in _flatten(data.get("fixed", {})).items():
        known_name("fixed", name)
        try:
            fixed[name] = kind.value(name, v)
        except ValueError as e:
            fail("fixed", f"{name} = {v!r}: {e}")
    axes, seen = [], dict.fromkeys(fixed, "fixed")
    varied = []

    def claim(where, name):
        known_name(where, name)
        if name in seen:
            fail(where, f"{name} is given in [{seen[name]}] too")
        seen[name] = where
        varied.append(name)

    for name, spec in _flatten(data.get("vary", {})).items():
        claim("vary", name)
        axes.append([{name: v} for v in _axis_values(fail, kind, "vary", name, spec)])
    if data.get("zip"):
        cols = {}
        for name, spec in _flatten(data["zip"]).items():
            claim("zip", name)
            cols[name] = _axis_values(fail, kind, "zip", name, spec)
        lens = {len(v) for v in cols.values()}
        if len(lens) > 1:
            fail("zip", "the lists have different lengths: " + ", ".join(f"{k} {len(v)}" for k, v in cols.items()))
        axes.append([dict(zip(cols, vals)) for vals in zip(*cols.values())])
    if "sample" in data:
        for name in _flatten({k: v for k, v in data["sample"].items() if k not in ("n", "seed")}):
            claim("sample", name)
        axes.append(_lhs(fail, kind, data["sample"]))

    cases = []
    for combo in itertools.product(*axes):
        p = dict(fixed)
        for part in combo:
            p.update(part)
        cases.append(p)
    if not varied:
        fail("vary", "nothing varies: give [vary], [zip] or [sample]")
    for i, p in enumerate(cases):
        try:
            kind.check(p)
        except DetubeError as e:
            raise SweepError(f"{path}: case {i} ({_describe(p, varied)}): {_one_line(e)}") from None

    outs = kind.outputs()
    wanted = head.get("outputs", [k for k, t in outs.items() if t != "json"])
    if not isinstance(wanted, list) or not wanted:
        fail("sweep", f"outputs = {wanted!r}: give a list of output names")
    for o in wanted:
        if o not in outs:
            fail("sweep", f"output {o!r} is not an output of {kind.label()}{_nearest(str(o), outs)}")
    plot = _plot_spec(fail, data.get("plot", {}), wanted, outs, varied, cases)
    return Sweep(path, head.get("name", path.stem), head.get("description", ""), kind, cases, varied, wanted, plot,
                 sampled=[k for k, w in seen.items() if w == "sample"])


def _describe(p, names):
    return ", ".join(f"{k} = {p[k]:.6g}" if isinstance(p[k], float) else f"{k} = {p[k]}" for k in names if k in p)


def _numeric(cases, name):
    return all(isinstance(c.get(name), (int, float)) and not isinstance(c.get(name), bool) for c in cases)


def _plot_spec(fail, table, wanted, outs, varied, cases):
    for k in table:
        if k not in ("output", "x", "y"):
            fail("plot", f"unknown key {k!r}{_nearest(k, ('output', 'x', 'y'))}")
    numeric_out = [o for o in wanted if outs[o] in ("float", "int")]
    numeric_par = [v for v in varied if _numeric(cases, v)]
    spec = {"output": table.get("output", numeric_out[0] if numeric_out else None),
            "x": table.get("x", numeric_par[0] if numeric_par else None),
            "y": table.get("y", numeric_par[1] if len(numeric_par) > 1 and "x" not in table else None)}
    if spec["output"] is not None and spec["output"] not in numeric_out:
        fail("plot", f"output = {spec['output']!r} is not a numeric output of this sweep"
                     f"{_nearest(spec['output'], numeric_out)}")
    for k in ("x", "y"):
        if spec[k] is not None and spec[k] not in numeric_par:
            fail("plot", f"{k} = {spec[k]!r} is not a varied numeric parameter{_nearest(spec[k], numeric_par)}")
    return spec


# ---------------------------------------------------------------------------------------------------- the table

_ARROW = {"float": "float64", "int": "int64", "bool": "bool_", "str": "string", "json": "string"}


def _column_types(sweep):
    """Column name -> type. Inputs by their values; outputs by the kind (prefixed ``out.`` when a parameter of the
    kind has the same name, e.g. the curve's ``nodes``)."""
    types = {"case": "int", "hash": "str"}
    params = sorted({k for c in sweep.cases for k in c}, key=lambda k: (k not in sweep.varied, k))
    for k in params:
        vals = [c[k] for c in sweep.cases if k in c]
        types[k] = ("bool" if all(isinstance(v, bool) for v in vals) else
                    "int" if all(isinstance(v, int) and not isinstance(v, bool) for v in vals) else
                    "float" if _numeric(sweep.cases, k) else "str")
    outs = sweep.kind.outputs()
    for o in sweep.outputs:
        types[f"out.{o}" if o in types or o in sweep.kind.parameters() else o] = outs[o]
    types.update(TAIL)
    return types


def _cell(v, t):
    if v is None:
        return ""
    if t == "json":
        return json.dumps(v)
    if t == "bool":
        return "true" if v else "false"
    if t == "float":
        return repr(float(v))
    return str(v)


def _uncell(s, t):
    if s == "":
        return None
    if t == "float":
        return float(s)
    if t == "int":
        return int(s)
    if t == "bool":
        return s == "true"
    return s


class ResultTable:
    """``results.csv`` (appended, a line a case, flushed a batch at a time: the journal a rerun reads) and
    ``results.parquet`` (rewritten from all rows, through a temporary file and a rename, so a reader never sees
    half a file)."""

    def __init__(self, folder, types):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.types = types
        self.csv = self.folder / "results.csv"
        self.parquet = self.folder / "results.parquet"
        self.rows = {}
        cols = list(types)
        if self.csv.exists() and self.csv.stat().st_size:
            raw = self.csv.read_bytes()
            if not raw.endswith(b"\n"):  # the parent was killed in the middle of a line: drop that line
                raw = raw[: raw.rfind(b"\n") + 1]
                self.csv.write_bytes(raw)
            reader = csv.reader(io.StringIO(raw.decode()))
            head = next(reader, None)
            if head != cols:
                raise SweepError(f"{self.csv} holds the results of another sweep (columns {head}); "
                                 "use another --out")
            for rec in reader:
                if len(rec) == len(cols):
                    row = {k: _uncell(s, t) for (k, t), s in zip(types.items(), rec)}
                    self.rows[row["hash"]] = row
            self.fh = open(self.csv, "a", newline="")
        else:
            self.fh = open(self.csv, "w", newline="")
            csv.writer(self.fh).writerow(cols)
            self.fh.flush()
        self.writer = csv.writer(self.fh)
        self._last_parquet, self._parquet_s = time.monotonic(), 0.0  # the first snapshot after PARQUET_EVERY_S

    def add(self, row):
        """Append ``row``; it reaches the file at the next ``flush()`` (the rows of one batch in one system call)."""
        self.writer.writerow([_cell(row.get(k), t) for k, t in self.types.items()])
        self.rows[row["hash"]] = row
        if time.monotonic() - self._last_parquet > max(PARQUET_EVERY_S, 20 * self._parquet_s):
            self.write_parquet()  # at most 5% of the time goes to snapshots, however long the table

    def flush(self):
        self.fh.flush()

    def sorted_rows(self):
        return sorted(self.rows.values(), key=lambda r: (r["case"] is None, r["case"]))

    def write_parquet(self):
        import pyarrow as pa
        import pyarrow.parquet as pq

        t0 = time.monotonic()
        schema = pa.schema([(k, getattr(pa, _ARROW[t])()) for k, t in self.types.items()])
        rows = [{k: (_cell(r.get(k), t) if t == "json" and r.get(k) is not None else r.get(k))
                 for k, t in self.types.items()} for r in self.sorted_rows()]
        tmp = self.parquet.with_suffix(".parquet.part")
        pq.write_table(pa.Table.from_pylist(rows, schema=schema), tmp)
        os.replace(tmp, self.parquet)
        self._last_parquet = time.monotonic()
        self._parquet_s = self._last_parquet - t0

    def close(self):
        """Write the final Parquet and a compacted CSV (one line per case, in case order)."""
        self.fh.close()
        self.write_parquet()
        tmp = self.csv.with_suffix(".csv.part")
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(list(self.types))
            for r in self.sorted_rows():
                w.writerow([_cell(r.get(k), t) for k, t in self.types.items()])
        os.replace(tmp, self.csv)


def write_reference(sweep, folder):
    """``reference.csv`` beside the sweep file: the inputs, outputs and status of every case of ``folder``'s table
    (not the hash, run time or worker, which change from run to run), for the tests to compare against; and the
    figures as ``reference-map.png``, ``reference-lines.png``."""
    types = {k: t for k, t in _column_types(sweep).items() if k not in ("hash", "run_s", "cpu_s", "worker")}
    rows = sorted(read_results(folder), key=lambda r: r["case"])
    path = sweep.path.parent / "reference.csv"
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(types))
        for r in rows:
            w.writerow([r[k] if t == "json" and r[k] is not None else _cell(r.get(k), t) for k, t in types.items()])
    for fig in ("map.png", "lines.png"):
        if (Path(folder) / fig).exists():
            shutil.copy(Path(folder) / fig, sweep.path.parent / f"reference-{fig}")
    return path


def read_csv_table(path, types):
    """Rows of a CSV written by this module, typed by ``types`` (column -> type)."""
    with open(path, newline="") as fh:
        rd = csv.reader(fh)
        head = next(rd)
        return [{k: _uncell(s, types.get(k, "str")) for k, s in zip(head, rec)} for rec in rd]


def read_results(folder):
    """The rows of a sweep's ``results.parquet`` as a list of dicts (JSON columns stay text)."""
    import pyarrow.parquet as pq

    return pq.read_table(Path(folder) / "results.parquet").to_pylist()


# ---------------------------------------------------------------------------------------------------- running

def execute(kind, params, outputs, worker=None):
    """Run one case where this is called (a Dask worker, or this process): a dict with ``outputs`` (the chosen
    ones, dotted), ``status``, ``error``, ``run_s`` (wall), ``cpu_s`` (CPU time of this thread) and ``worker``
    (the address given, else this process's id). A failure of the case is recorded, not raised."""
    t0, c0 = time.perf_counter(), time.thread_time()
    try:
        kind.setup()
        res = kind.run(params)
        status, error = kind.status(res)
    except Exception as e:  # the case's failure is its result; the sweep goes on
        res, status, error = {}, "failed", _one_line(e)
    return {"outputs": {o: _pick(res, o) for o in outputs}, "status": status, "error": error,
            "run_s": time.perf_counter() - t0, "cpu_s": time.thread_time() - c0,
            "worker": worker or f"pid {os.getpid()}"}


def worker_code():
    """The detube that runs cases here: its version and a digest of its sources."""
    from .fmu.build import package_digest

    return f"detube {__version__}, sources {package_digest()}"


def worker_check(kind_blob):
    """Run on each worker before the sweep sends it cases, through ``client.run`` (which answers an exception and
    leaves the worker as it was, where the arguments of a task or actor that do not unpickle on the worker break its
    connection to the scheduler, and the nanny's restart of it breaks again): the case kind unpickled (a kind's
    function from a module the worker lacks fails here) and ``worker_code()``, which must be the sweep's own."""
    import pickle

    pickle.loads(kind_blob)
    return worker_code()


def start_runner(client, kind_blob, address):
    """The future of a ``Runner`` actor made on the worker at ``address`` (and nowhere else) for the pickled kind."""
    import uuid

    return client.submit(Runner, kind_blob, actor=True, workers=[address], allow_other_workers=False, pure=False,
                         key=f"detube-sweep-runner-{uuid.uuid4().hex}")


class Runner:
    """The sweep's Dask actor, one on each worker: it holds the case kind (sent once, not with every batch), sets
    it up when it is made (the FMU loaded, ngspice started: once a worker, also on one restarted after a crash,
    and not inside a case's time; an exception there is left to the first case, which records it; a setup that
    kills its worker stops the sweep after four in a row, see ``_run``) and runs a batch
    of cases on the worker's own threads when called.

    Why an actor and not a Dask task a batch: a call goes from this process to the worker and back (straight on
    the LocalCluster, through the scheduler by Dask's default on a cluster of one's own), while a task goes through
    the scheduler (submit, compute, finished, gather from the worker, release); ``detube bench sweep`` measures
    both with calls that do nothing: about 1 ms of CPU against 6-8 here, which against 4-5 ms curves was 14% of a
    case. What the scheduler gave with tasks, the sweep does itself (``_run``): which worker gets which case, and a
    case whose worker dies is sent again."""

    def __init__(self, kind_blob):
        import pickle

        from distributed import get_worker

        self.kind, self.address = pickle.loads(kind_blob), get_worker().address
        try:
            self.kind.setup()
        except Exception:  # the first case runs setup again and records what it raises
            pass

    async def run(self, cases, outputs):
        """``execute`` each of ``cases`` in turn, in a thread of the worker's pool (a worker of n threads runs n
        calls at once; the worker's event loop stays free to answer the scheduler meanwhile)."""
        import asyncio

        from distributed import get_worker

        pool = get_worker().executors["default"]
        return await asyncio.get_running_loop().run_in_executor(
            pool, lambda: [execute(self.kind, p, outputs, self.address) for p in cases])


class Progress:
    """One line on stderr: done/total, failed, rate and time left (rewritten in place on a terminal, printed every
    few seconds otherwise)."""

    def __init__(self, total, skipped, stream=sys.stderr):
        self.total, self.skipped, self.stream = total, skipped, stream
        self.done = self.failed = 0
        self.t0 = time.monotonic()
        self.last = 0.0
        self.tty = getattr(stream, "isatty", lambda: False)()

    def update(self, status, final=False):
        if status is not None:
            self.done += 1
            self.failed += status != "ok"
        now = time.monotonic()
        if not final and now - self.last < (0.2 if self.tty else 5.0):
            return
        self.last = now
        el = now - self.t0
        left = (self.total - self.done) * el / self.done if self.done else float("nan")
        width = 24
        fill = int(width * self.done / self.total) if self.total else width
        line = (f"[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} done, {self.failed} failed, "
                f"{el:.0f} s, {'?' if left != left else f'{left:.0f}'} s left")
        if self.skipped:
            line += f" ({self.skipped} done before)"
        self.stream.write(("\r" + line + ("\n" if final else "")) if self.tty else line + "\n")
        self.stream.flush()


def connect(scheduler=None, workers=None, timeout=10.0):
    """A Dask client: on the scheduler at ``scheduler`` (an existing cluster; SweepError if it does not answer within
    ``timeout`` s), or on a new LocalCluster of ``workers`` single-threaded worker processes (default: one per core;
    processes, because PySpice's ngspice is one per process). Returns (client, cluster or None)."""
    from distributed import Client, LocalCluster

    logging.getLogger("distributed").setLevel(logging.ERROR)
    if scheduler:
        try:
            return Client(scheduler, timeout=timeout), None
        except Exception as e:  # distributed raises OSError/TimeoutError/ValueError depending on the address
            raise SweepError(f"scheduler {scheduler!r} did not answer within {timeout:g} s: {_one_line(e)}") from None
    import warnings

    import dask

    # This cluster shares its cores with its own cases: Dask's statistical profiler (it samples each task's stack
    # every 10 ms, holding the GIL) is off, and the event-loop health check (every 20 ms), the system monitor
    # (500 ms) and the memory monitor (100 ms) run less often. Idle, scheduler and two workers then take 2% of a
    # core instead of 11% (measured here); the nannies pass the settings to the workers.
    dask.config.set({"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "1s",
                     "distributed.admin.system-monitor.interval": "5s",
                     "distributed.worker.memory.monitor-interval": "1s"})
    # no dashboard; the scheduler's small HTTP server moves to a free port when 8787 is taken: not worth a warning
    warnings.filterwarnings("ignore", message="Port 8787 is already in use")
    # the workers log only what is critical: at shutdown a worker's heartbeat may find the scheduler gone and log
    # it as an error with a traceback (seen once in nine bench runs), while what a case raises is in its row
    cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.CRITICAL, preload=[__name__])
    # the client calls the workers' actors straight (not through the scheduler: 0.5 ms of CPU a call here instead
    # of 0.85, measured); on a cluster of its own (--scheduler) it keeps Dask's default, which works wherever
    # the scheduler is reachable
    return Client(cluster, direct_to_workers=True), cluster


def dask_setup(worker):
    """Preload of the LocalCluster's workers (also of one restarted after a crash): Ctrl-C in the terminal reaches
    the whole process group; the workers leave it to this process, which writes the tables and stops them."""
    import signal

    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread of the worker process: nothing to do
        pass


def run_sweep(sweep, out, scheduler=None, workers=None, timeout=10.0, retry_failed=False, client=None,
              on_result=None, progress=True, log=None, plot=True):
    """Run the cases of ``sweep`` not yet in ``out`` (by content hash; with ``retry_failed`` also those that failed
    or were lost) on Dask, writing each result as it arrives; then the Parquet table and the figures.

    A worker that dies in a case has it run again on another worker (up to
    ``distributed.scheduler.allowed-failures`` times, then the case is ``lost``). Ctrl-C (KeyboardInterrupt) writes
    the tables and raises SweepInterrupted; a rerun completes them. ``on_result(row, client, running)`` is called
    after each row is added (the CSV is flushed after a call's last row); ``running()`` gives the case hashes in
    flight on each worker, by address (the tests kill a worker with it).
    Returns a dict: total, done_before, ran, failed, resent (cases sent again after their worker was lost),
    seconds (from the first case sent to the last result), out.
    """
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    types = _column_types(sweep)
    table = ResultTable(out, types)
    renames = {o: (f"out.{o}" if f"out.{o}" in types else o) for o in sweep.outputs}
    todo, seen = [], set()
    for i, p in enumerate(sweep.cases):
        h = sweep.case_hash(p)
        if h in seen:
            continue
        seen.add(h)
        old = table.rows.get(h)
        if old is not None:
            old["case"] = i  # its number in this sweep file (an edited file may number the cases anew)
            if old["status"] == "ok" or not retry_failed:
                continue
        todo.append((i, h, p))
    skipped = len(seen) - len(todo)
    summary = {"total": len(seen), "done_before": skipped, "ran": 0, "failed": 0, "resent": 0, "seconds": 0.0,
               "out": str(out)}
    own = cluster = None
    try:
        if todo:
            if client is None:
                client, cluster = own = connect(scheduler, workers, timeout)
            sweep.kind.prepare(log)  # e.g. the FMU, built here; a worker on another machine builds its own
            summary.update(_run(sweep, table, todo, skipped, client, renames, on_result, progress))
    finally:
        table.close()
        if own:
            client.close()
            if cluster is not None:
                cluster.close()
    if plot:
        plot_results(sweep, [r for r in table.sorted_rows() if r["hash"] in seen], out, types)
    return summary


def _worker_lost(e):
    """Whether an actor call's exception says its worker is gone (killed, restarted, retired) rather than that
    the call failed there: the connection broke (OSError), the actor's worker was lost, or its pool shut down."""
    return isinstance(e, OSError) or (isinstance(e, RuntimeError) and ("lost" in str(e) or "shutdown" in str(e)))


def _run(sweep, table, todo, skipped, client, renames, on_result, progress):
    """Run ``todo`` through a ``Runner`` actor on each worker, keeping two calls a thread in flight on each, so
    that a worker always has its next batch when it finishes one: a worker is sent its next batch when one of
    its own ends (Dask's scheduler, given tasks, had given the next one to a worker still busy with a long task
    while the other idled: 6% of the sweep's worker time, seen in its task stream). A call is a batch of cases
    sized from the mean CPU time of a case so far to take about TASK_S (at most MAX_BATCH), but to hold at most
    half the worker's share of the cases not yet done (queued or in flight) less what it holds already, so that the
    batches shrink towards the end and no worker holds the last long one, and not below MIN_TASK_S, where the cost
    of a call would begin to count; the first two calls a thread are single cases (nothing is known of the cost
    yet). Simulated with the curves' measured costs scattered by +-50% (2 workers, 200 curves): 4.1% over the ideal
    time in 17 calls, against 6.1% in 12 with two thirds of the share and 7.8% without counting what a worker
    holds. CPU time rather than wall time, because other processes on the machine stretch the wall time.

    The cluster is looked at (``client.nthreads()``, one call to the scheduler) after a result at most every
    WORKERS_EVERY_S, and every WORKERS_EVERY_S while no result comes. A worker that joined is checked
    (``worker_check``) and gets an actor and its calls; one the scheduler no longer lists, or whose call's
    connection broke, is lost: the cases of its calls in flight are taken back at once (a reply that still comes
    is dropped, so no case is recorded twice) and become suspects. A suspect is sent alone to a worker with nothing
    else in flight, which gets nothing more until it returns: if that worker dies, the suspect is what killed it
    (or was running when it went), and it is charged; a case charged more than
    ``distributed.scheduler.allowed-failures`` times (3) is ``lost``, the others go on. While suspects wait, the
    other workers get no new batch (each drains, then takes a suspect alone: on a worker of several threads the
    others idle meanwhile). A worker lost while the scheduler still lists it (a broken connection, a restart at
    the same address) is checked again after READMIT_S. When every worker the scheduler lists has been found unable
    to run the cases for GIVE_UP_S, or more than allowed-failures workers in a row die while their actor is being
    made (the kind's setup kills them), the sweep raises SweepError with the reason (what ran is in the table)."""
    import asyncio
    import queue as queues
    from collections import deque

    import cloudpickle
    import dask

    allowed = int(dask.config.get("distributed.scheduler.allowed-failures", 3))
    bar = Progress(len(todo), skipped) if progress else None
    # filled from the client's event loop: ("actor", address, future) when an actor is made or failed,
    # ("done", key, results or the exception) when a call returns
    events = queues.Queue()
    loop = client.loop.asyncio_loop
    # address: threads, the actor's future, the actor (None until made), keys of its calls in flight (in the order
    # sent), the key of the suspect it runs alone (or None)
    workers = {}
    gone = {}  # address lost or unable: when (checked again READMIT_S later if not broken, as new once dropped)
    broken = {}  # address of a worker that cannot run the cases (its check failed): why
    calls = {}  # key: (address, [(case number, hash, parameters)])
    abandoned = set()  # keys of calls taken back from a lost worker: a reply that still comes is dropped
    queue, suspects, deaths = deque(todo), deque(), {}
    stats = {"n": 0, "s": 0.0, "ran": 0, "failed": 0, "resent": 0, "t0": None, "looked": 0.0, "unable": None,
             "unmade": 0}  # workers lost in a row while their actor was being made (a setup that kills them)
    keys = itertools.count()
    blob, mine = cloudpickle.dumps(sweep.kind), worker_code()

    def threads():
        return sum(w["threads"] for w in workers.values()) or 1

    def batch_size(where):
        if not stats["n"]:
            return 1
        mean = max(stats["s"] / stats["n"], 1e-6)
        # the worker's share of the cases not yet done (queued or in flight), less what it holds already
        left = len(queue) + len(suspects) + sum(len(b) for _, b in calls.values())
        held = sum(len(calls[k][1]) for k in workers[where]["calls"])
        share = left * workers[where]["threads"] / (2 * threads()) - held
        b = min(int(TASK_S / mean), MAX_BATCH, int(share))
        return max(1, b, min(int(MIN_TASK_S / mean), MAX_BATCH))

    async def call(key, actor, cases):
        try:
            out = await actor.run(cases, sweep.outputs)
        except BaseException as e:  # every call ends in an event, or the sweep would wait for it forever
            out = e
        events.put(("done", key, out))

    def submit(where):
        w = workers[where]
        if w["actor"] is None or w["alone"] is not None or len(w["calls"]) >= 2 * w["threads"]:
            return False
        if w["future"].status != "finished":  # its actor is gone (its worker died): nothing to send it
            lose(where, f"its actor is {w['future'].status}")
            return False
        if suspects:
            if w["calls"]:
                return False  # it takes a suspect alone once its calls are done
            key = w["alone"] = next(keys)
            batch = [suspects.popleft()]
        elif queue:
            key, batch = next(keys), [queue.popleft() for _ in range(min(batch_size(where), len(queue)))]
        else:
            return False
        calls[key] = (where, batch)
        w["calls"].append(key)
        if stats["t0"] is None:
            stats["t0"] = time.perf_counter()
        asyncio.run_coroutine_threadsafe(call(key, w["actor"], [p for _, _, p in batch]), loop)
        return True

    def record(batch, results):
        for (i, h, p), r in zip(batch, results):
            row = {"case": i, "hash": h, **p, **{renames[o]: v for o, v in r["outputs"].items()},
                   **{k: r.get(k) for k in TAIL}}
            table.add(row)
            stats["ran"] += 1
            stats["failed"] += r["status"] != "ok"
            if r.get("cpu_s") is not None:
                stats["n"] += 1
                stats["s"] += r["cpu_s"]
            if bar:
                bar.update(r["status"])
            if on_result:
                on_result(row, client, running)
        table.flush()

    def lose(where, why):
        """The worker at ``where`` is gone (or unable): its calls' cases back, the one it ran alone charged."""
        w = workers.pop(where, None)
        gone[where] = time.perf_counter()
        if w is None:
            return
        w["future"].release()
        if w["actor"] is None and where not in broken:
            stats["unmade"] += 1
            if stats["unmade"] > allowed:
                raise SweepError(f"{stats['unmade']} workers in a row were lost while the case kind was being set up "
                                 f"on them, more than distributed.scheduler.allowed-failures = {allowed} (the last: "
                                 f"{why}); the setup kills its worker")
        for k in w["calls"]:
            _, batch = calls.pop(k)
            abandoned.add(k)
            stats["resent"] += len(batch)
            if k == w["alone"]:
                h = batch[0][1]
                deaths[h] += 1
                if deaths[h] > allowed:
                    record(batch, [{"outputs": {}, "status": "lost", "worker": where, "error": f"its worker died "
                                    f"{deaths[h]} times while running it alone (the last: {why})"}])
                    continue
            for c in batch:
                deaths.setdefault(c[1], 0)  # a suspect from now on: it runs alone
                suspects.append(c)

    def look_at_workers():
        now = dict(client.nthreads())
        stats["looked"] = time.perf_counter()
        for addr in [a for a in workers if a not in now or workers[a]["future"].status in ("error", "lost",
                                                                                              "cancelled")]:
            # dropped by the scheduler, or its actor gone: its calls may never answer, so they are taken back now
            lose(addr, "its worker left the cluster" if addr not in now else "its actor was lost")
        for addr in [a for a in gone if a not in now]:
            del gone[addr]  # an address the scheduler dropped may come back (a fixed port): a new worker then
            broken.pop(addr, None)
        # a worker lost while still listed (a broken connection, a restart at the same address) is checked again
        new = {a: n for a, n in now.items() if a not in workers and (a not in gone or (
            a not in broken and stats["looked"] - gone[a] > READMIT_S))}
        answers = client.run(worker_check, blob, workers=list(new), on_error="return") if new else {}
        for addr, n in new.items():
            code = answers.get(addr)
            if code is None or isinstance(code, OSError):
                continue  # gone while asked: the scheduler will drop it, or it answers at the next look
            gone.pop(addr, None)
            if code != mine:
                broken[addr] = (f"worker {addr} runs {code}, this sweep {mine}: install the same detube on every "
                                "worker" if isinstance(code, str) else f"worker {addr}: {_one_line(code)}")
                gone[addr] = stats["looked"]
                continue
            f = start_runner(client, blob, addr)
            workers[addr] = {"threads": n, "future": f, "actor": None, "calls": [], "alone": None}
            f.add_done_callback(lambda f, addr=addr: events.put(("actor", addr, f)))
        # no worker that can run the cases, though the scheduler lists some: give up after GIVE_UP_S
        unable = bool(now) and not workers and all(a in broken for a in now)
        stats["unable"] = (stats["unable"] or stats["looked"]) if unable else None

    def running():
        """The case hashes of each worker's calls in flight, in the order sent (the first ``threads`` run)."""
        return {a: [h for k in w["calls"] for _, h, _ in calls[k][1]] for a, w in workers.items()}

    def made(where, f):
        w = workers.get(where)
        if w is None or w["future"] is not f:
            return
        if f.status == "finished":
            try:
                with client.as_current():  # the actor calls through this client (it binds the current one)
                    w["actor"] = f.result()
                stats["unmade"] = 0
                return
            except Exception as e:  # its worker went in the meantime
                lose(where, _one_line(e))
                return
        e = f.exception() if f.status == "error" else None
        if e is not None and not _worker_lost(e) and where in client.nthreads():
            broken[where] = f"worker {where}, making the sweep's actor: {_one_line(e)}"
        lose(where, f.status if e is None else _one_line(e))

    def finish(key, out):
        if key in abandoned:  # taken back from a lost worker: its cases are sent again
            abandoned.discard(key)
            return
        where, batch = calls[key]
        if isinstance(out, BaseException) and _worker_lost(out):
            lose(where, _one_line(out))
            abandoned.discard(key)
            return
        del calls[key]
        w = workers.get(where)
        if w is not None:
            w["calls"].remove(key)
            if w["alone"] == key:
                w["alone"] = None
        if isinstance(out, BaseException):
            out = [{"outputs": {}, "status": "failed", "error": _one_line(out), "worker": where}] * len(batch)
        record(batch, out)
        if time.perf_counter() - stats["looked"] > WORKERS_EVERY_S:
            look_at_workers()

    try:
        look_at_workers()
        while queue or suspects or calls:
            if stats["unable"] is not None and time.perf_counter() - stats["unable"] > GIVE_UP_S:
                why = next(reversed(broken.values()))
                raise SweepError(f"no worker of the cluster can run the cases: {why} (every worker listed, for "
                                 f"{GIVE_UP_S:g} s; {stats['ran']} of {len(todo)} cases run; the table is written)")
            try:
                ev = events.get(timeout=WORKERS_EVERY_S)
            except queues.Empty:
                look_at_workers()
                continue
            if ev[0] == "actor":
                made(ev[1], ev[2])
            else:
                finish(ev[1], ev[2])
            for where in list(workers):
                while where in workers and submit(where):
                    pass
    except KeyboardInterrupt:
        if bar:
            bar.update(None, final=True)
        raise SweepInterrupted(f"interrupted: {stats['ran']} of {len(todo)} cases run, {skipped} done before; the "
                               f"table is written; run the same command again to finish") from None
    finally:
        for w in workers.values():  # the actors go with their futures and handles (a call running finishes)
            w["future"].release()
        workers.clear()
    if bar:
        bar.update(None, final=True)
    return {"ran": stats["ran"], "failed": stats["failed"], "resent": stats["resent"],
            "seconds": time.perf_counter() - (stats["t0"] or time.perf_counter())}


# ---------------------------------------------------------------------------------------------------- figures

def plot_results(sweep, rows, out, types=None):
    """``map.png``: the plot output over parameters x and y (a mesh when the cases fill a grid, else coloured
    points); ``lines.png``: the output over x, one line per value of y (points coloured by y when y takes more
    than 12 values). With more varied parameters on a grid, the cases where the others take their first value;
    sampled parameters are not fixed. Failed cases are gaps. Returns the paths written."""
    spec = sweep.plot
    if spec["output"] is None or spec["x"] is None:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    types = types or _column_types(sweep)
    ocol = f"out.{spec['output']}" if f"out.{spec['output']}" in types else spec["output"]
    x, y = spec["x"], spec["y"]
    first = {k: sweep.cases[0][k] for k in sweep.varied if k not in (x, y) and k not in sweep.sampled}
    sel = [r for r in rows if all(r.get(k) == v for k, v in first.items()) and r.get(x) is not None]
    where = f" ({_describe(first, list(first))})" if first else ""
    val = np.array([np.nan if r.get(ocol) is None else float(r[ocol]) for r in sel])
    xs = np.array([r[x] for r in sel], dtype=float)
    written = []
    title = f"{sweep.name}: {spec['output']}{where}"
    if y is not None and sel:
        ys = np.array([r[y] for r in sel], dtype=float)
        ux, uy = np.unique(xs), np.unique(ys)
        fig, ax = plt.subplots(figsize=(6.5, 5))
        grid = len(ux) * len(uy) == len(sel) and len(ux) > 1 and len(uy) > 1
        if grid and x not in sweep.sampled and y not in sweep.sampled:
            grid = np.full((len(uy), len(ux)), np.nan)
            grid[np.searchsorted(uy, ys), np.searchsorted(ux, xs)] = val
            m = ax.pcolormesh(ux, uy, np.ma.masked_invalid(grid), shading="nearest")
        else:
            m = ax.scatter(xs, ys, c=val, s=30)
        fig.colorbar(m, ax=ax, label=spec["output"])
        ax.set_xlabel(x)
        ax.set_ylabel(y)
        ax.set_title(title, fontsize=9)
        fig.tight_layout()
        written.append(Path(out) / "map.png")
        fig.savefig(written[-1], dpi=90)
        plt.close(fig)
    if sel:
        fig, ax = plt.subplots(figsize=(6.5, 4.5))
        groups = sorted({r[y] for r in sel}) if y is not None else [None]
        if len(groups) > 12:  # scattered (sampled) y: points coloured by y rather than a line per value
            m = ax.scatter(xs, val, c=[r[y] for r in sel], s=12)
            fig.colorbar(m, ax=ax, label=y)
        else:
            for g in groups:
                idx = [k for k, r in enumerate(sel) if y is None or r[y] == g]
                o = np.argsort(xs[idx])
                ax.plot(xs[idx][o], val[idx][o], "o-", ms=3, label=None if g is None else f"{y} = {g:.4g}")
            if y is not None:
                ax.legend(fontsize=8)
        ax.set_xlabel(x)
        ax.set_ylabel(spec["output"])
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        written.append(Path(out) / "lines.png")
        fig.savefig(written[-1], dpi=90)
        plt.close(fig)
    return written
