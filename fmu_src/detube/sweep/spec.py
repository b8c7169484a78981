"""The sweep file (TOML, data only: nothing in it runs code): read, checked and turned into its cases.

    [sweep]   name, description, case ("curve", "envelope" or "scenario"), scenario (for case = "scenario": a
              scenario folder or .toml, relative to the sweep file, or a name in scenarios/), outputs
    [fixed]   parameters with one value for every case
    [vary]    parameters that take each of their values: a list, or a range {from, to, n[, log]}; the cases are
              every combination (a product) of these and of the two groups below
    [zip]     lists (or ranges) of one length, taken together: the i-th value of each is one entry of the product
    [sample]  a seeded Latin hypercube: n, seed, and ranges {from, to[, log]}: n points, one entry of the product
    [plot]    output, x[, y]: the figures (map.png of the output over x and y, lines.png of it over x)

A value may carry its unit ("10 mm"); it must fit the parameter (normalised curve parameters are pure numbers,
scenario keys have the units of the scenario file).
"""
import hashlib
import itertools
import json
import math
from pathlib import Path

from .. import __version__
from ..errors import DetubeError, read_toml
from .base import SweepError, describe, flatten, nearest, numeric, one_line
from .kinds import KINDS

SECTIONS = ("sweep", "fixed", "vary", "zip", "sample", "plot")
SWEEP_KEYS = ("name", "description", "case", "scenario", "outputs")
#: the most cases a sweep file may hold unless the caller allows more (``detube sweep --max-cases``): a grid that
#: grew by mistake (one n too many) is refused before its cases are built and checked, with its size
MAX_CASES = 10_000


class Sweep:
    """A checked sweep file: ``kind`` (a CaseKind), ``cases`` (list of parameter dicts), ``outputs``, ``plot``."""

    def __init__(self, path, name, description, kind, cases, varied, outputs, plot, sampled=()):
        self.path, self.name, self.description, self.kind = path, name, description, kind
        self.cases, self.varied, self.outputs, self.plot = cases, varied, outputs, plot
        self.sampled = tuple(sampled)  # the parameters of [sample]: continuous, not on a grid
        self._digest = None

    def case_hash(self, params):
        """The content hash of a case: detube's version and sources (``fmu.cache.source_hash``), the kind, its
        identity (a scenario's and netlist's text) and the parameters."""
        from ..fmu.cache import source_hash

        if self._digest is None:
            self._digest = hashlib.sha256((source_hash() + self.kind.identity()).encode()).hexdigest()
        blob = json.dumps([__version__, self.kind.name, self._digest, sorted(params.items())], default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:20]

    def estimate_s(self):
        """The CPU time of all the cases, roughly (the kind's estimate for the first case, times their number), or
        None where the kind gives no estimate."""
        one = self.kind.estimate_s(self.cases[0])
        return None if one is None else one * len(self.cases)


def _range(fail, kind, where, name, spec, need_n=True):
    allowed = {"from", "to", "n", "log"} if need_n else {"from", "to", "log"}
    for k in spec:
        if k not in allowed:
            fail(where, f"{name}: unknown key {k!r} in a range{nearest(k, allowed)}")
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
    import numpy as np

    n = _count(fail, where, f"{name}.n", spec["n"])
    vals = np.geomspace(*ends, n) if log else np.linspace(*ends, n)
    return [float(x) for x in vals]


def _count(fail, where, name, n):
    if isinstance(n, bool) or not isinstance(n, int):
        fail(where, f"{name} = {n!r} is not a whole number")
    if n < 1:
        fail(where, f"{name} = {n}: the grid is empty (n must be >= 1)")
    return n


def _length(spec):
    """How many values an axis of [vary] or [zip] gives, without making them (a range's n, a list's length)."""
    if isinstance(spec, dict):
        n = spec.get("n")
        return n if isinstance(n, int) and not isinstance(n, bool) and n > 0 else 1
    return len(spec) if isinstance(spec, list) else 1


def _size(data):
    """The number of cases of a sweep file, from its axes' lengths alone (zipped lists count once, by the longest)."""
    size = math.prod(_length(s) for s in flatten(data.get("vary", {})).values())
    if data.get("zip"):
        size *= max(_length(s) for s in flatten(data["zip"]).values())
    n = data.get("sample", {}).get("n")
    if isinstance(n, int) and not isinstance(n, bool) and n > 0:
        size *= n
    return size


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
    _count(fail, "sample", "n", n)
    if isinstance(seed, bool) or not isinstance(seed, int):
        fail("sample", f"seed = {seed!r} is not a whole number")
    ranges = flatten({k: v for k, v in table.items() if k not in ("n", "seed")})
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


def load_sweep(path, max_cases=MAX_CASES):
    """Read and check a sweep file: every name, unit and value, and every case (``kind.check``), before anything
    runs. ``max_cases``: the most cases allowed (None: no limit); a larger grid is refused, with its size, before
    its cases are made. Returns a Sweep. Raises SweepError (or the kind's DetubeError, e.g. a ScenarioError) naming
    the file, section and key."""

    path = Path(path)
    data = read_toml(path, "sweep", SweepError)

    def fail(where, msg):
        raise SweepError(f"{path}: [{where}] {msg}")

    for sec in data:
        if sec not in SECTIONS:
            raise SweepError(f"{path}: unknown section [{sec}]{nearest(sec, SECTIONS)}")
        if not isinstance(data[sec], dict):
            raise SweepError(f"{path}: {sec} must be a section [{sec}]")
    head = data.get("sweep")
    if head is None:
        raise SweepError(f"{path}: missing section [sweep]")
    for k in head:
        if k not in SWEEP_KEYS:
            fail("sweep", f"unknown key {k!r}{nearest(k, SWEEP_KEYS)}")
    kname = head.get("case")
    if kname not in KINDS:
        fail("sweep", f"case = {kname!r} is not a kind of case{nearest(str(kname), KINDS)}")
    if max_cases is not None and _size(data) > max_cases:
        raise SweepError(f"{path}: {_size(data)} cases, more than the limit of {max_cases}: give a smaller grid, or "
                         f"allow them with --max-cases {_size(data)}")
    kind = KINDS[kname](path, head)
    known = kind.parameters()

    def known_name(where, name):
        if name not in known:
            fail(where, f"{name!r} is not a parameter of {kind.label()}{nearest(name, known)}")

    fixed = {}
    for name, v in flatten(data.get("fixed", {})).items():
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

    for name, spec in flatten(data.get("vary", {})).items():
        claim("vary", name)
        axes.append([{name: v} for v in _axis_values(fail, kind, "vary", name, spec)])
    if data.get("zip"):
        cols = {}
        for name, spec in flatten(data["zip"]).items():
            claim("zip", name)
            cols[name] = _axis_values(fail, kind, "zip", name, spec)
        lens = {len(v) for v in cols.values()}
        if len(lens) > 1:
            fail("zip", "the lists have different lengths: " + ", ".join(f"{k} {len(v)}" for k, v in cols.items()))
        axes.append([dict(zip(cols, vals)) for vals in zip(*cols.values())])
    if "sample" in data:
        for name in flatten({k: v for k, v in data["sample"].items() if k not in ("n", "seed")}):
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
            raise SweepError(f"{path}: case {i} ({describe(p, varied)}): {one_line(e)}") from None

    outs = kind.outputs()
    wanted = head.get("outputs", [k for k, t in outs.items() if t != "json"])
    if not isinstance(wanted, list) or not wanted:
        fail("sweep", f"outputs = {wanted!r}: give a list of output names")
    for o in wanted:
        if o not in outs:
            fail("sweep", f"output {o!r} is not an output of {kind.label()}{nearest(str(o), outs)}")
    plot = _plot_spec(fail, data.get("plot", {}), wanted, outs, varied, cases)
    return Sweep(path, head.get("name", path.stem), head.get("description", ""), kind, cases, varied, wanted, plot,
                 sampled=[k for k, w in seen.items() if w == "sample"])


def _plot_spec(fail, table, wanted, outs, varied, cases):
    for k in table:
        if k not in ("output", "x", "y"):
            fail("plot", f"unknown key {k!r}{nearest(k, ('output', 'x', 'y'))}")
    numeric_out = [o for o in wanted if outs[o] in ("float", "int")]
    numeric_par = [v for v in varied if numeric(cases, v)]
    spec = {"output": table.get("output", numeric_out[0] if numeric_out else None),
            "x": table.get("x", numeric_par[0] if numeric_par else None),
            "y": table.get("y", numeric_par[1] if len(numeric_par) > 1 and "x" not in table else None)}
    if spec["output"] is not None and spec["output"] not in numeric_out:
        fail("plot", f"output = {spec['output']!r} is not a numeric output of this sweep"
                     f"{nearest(spec['output'], numeric_out)}")
    for k in ("x", "y"):
        if spec[k] is not None and spec[k] not in numeric_par:
            fail("plot", f"{k} = {spec[k]!r} is not a varied numeric parameter{nearest(spec[k], numeric_par)}")
    return spec
