"""Scenario files (TOML): what to couple, with which parameters, for how long. Each scenario names only the parts it
needs: a scenario without ``[circuit]`` starts no ngspice, one without ``[load]`` has a prescribed ``[force]``.

    [scenario]  name, description, duration, step, coupling ("implicit" or "explicit"), tolerance,
                kind ("transient", "frequency_sweep" or "generator")
    [tube]      FMU parameters with units (B, L, H, b in m; mu in Pa; eps_r; Jlim; breakdown_field in V/m;
                density in kg/m3)
    [drive]     voltage = a waveform in V (only without a circuit)
    [force]     a waveform in N (only without a load)
    [circuit]   netlist (path relative to the scenario file), node, capacitor_nodes, [circuit.params] (SPICE
                .param values, with units), [circuit.sources.NAME] (waveforms of the external sources, in V),
                [circuit.initial] (node voltages at t = 0)
    [load]      mass, stiffness, damping, tension (at rest), [load.excitation] (a waveform in N)
    [sweep]     frequencies, source (the circuit source whose sine frequency is swept), cycles (at least this many
                per frequency), settle (then on until the last two cycles' mean stroke and amplitude differ by
                at most this fraction of the amplitude; default 0.01), max_cycles (default 200)
    [generator] cycles (number of force cycles; energy per cycle is taken from the last one)

A waveform is a table with ``shape`` (constant, step, ramp, sine, cosine_cycle) and its values
(``detube.cosim.loads.Waveform``). Every value may carry its unit: ``"4 kV"``, ``"20 ms"``. A missing or unknown
key, a value with the wrong unit, or a missing netlist is an error that names the file, the key and the value.
"""
import difflib
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .cosim.loads import SHAPES, MassSpring, Waveform
from .errors import DetubeError
from .paths import data_dir
from . import units
from .params import UNITS as PARAMETER_UNITS

#: the scenarios folder and the folder that holds it with circuits/ (one definition for the CLI, the checks and
#: the benchmarks)
SCENARIOS = data_dir("scenarios")   # the checkout's scenarios/, or the installed package's copy
REPO_ROOT = SCENARIOS.parent

TUBE_UNITS = PARAMETER_UNITS   # the [tube] keys and their units: the parameters of detube.params
WAVE_KEYS = {"shape": None, "value": "Y", "start": "Y", "end": "Y", "t0": "s", "t1": "s", "rise": "s",
             "offset": "Y", "amplitude": "Y", "frequency": "Hz", "phase": "1", "mean": "Y"}
SECTIONS = {"scenario", "tube", "drive", "force", "circuit", "load", "sweep", "generator"}


class ScenarioError(DetubeError):
    pass


@dataclass
class Scenario:
    path: Path
    name: str
    description: str
    duration: float
    step: float
    coupling: str = "implicit"
    tolerance: float = 1e-9
    kind: str = "transient"
    tube: dict = field(default_factory=dict)
    drive: Waveform = None
    force: Waveform = None
    circuit: dict = None
    load: MassSpring = None
    sweep: dict = None
    generator: dict = None

    @property
    def folder(self):
        return self.path.parent


def _fail(path, where, msg):
    raise ScenarioError(f"{path}: [{where}] {msg}")


def _check_keys(path, where, table, allowed, required=()):
    if not isinstance(table, dict):
        _fail(path, where, f"must be a table, not {table!r}")
    for k in table:
        if k not in allowed:
            close = difflib.get_close_matches(k, list(allowed), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else f"; known keys: {sorted(allowed)}"
            _fail(path, where, f"unknown key {k!r}{hint}")
    for k in required:
        if k not in table:
            _fail(path, where, f"missing key {k!r}")


def _quantity(path, where, key, value, unit):
    try:
        return units.parse(value, unit)
    except units.UnitError as e:
        _fail(path, where, f"{key} = {value!r}: {e}")


def _waveform(path, where, table, unit):
    _check_keys(path, where, table, WAVE_KEYS, required=("shape",))
    shape = table["shape"]
    if shape not in SHAPES:
        _fail(path, where, f"shape = {shape!r} is not one of {sorted(SHAPES)}")
    p = {}
    for k, v in table.items():
        if k == "shape":
            continue
        u = WAVE_KEYS[k]
        p[k] = _quantity(path, where, k, v, unit if u == "Y" else u)
    for k in SHAPES[shape]:
        if k not in p:
            _fail(path, where, f"a {shape} waveform needs {k!r}")
    if shape == "ramp" and not p["t1"] > p["t0"]:
        _fail(path, where, f"t1 = {p['t1']:g} s must be after t0 = {p['t0']:g} s")
    return Waveform(shape, p)


def _positive(path, where, key, v):
    if not v > 0:
        _fail(path, where, f"{key} = {v:g} must be > 0")
    return v


def read_toml(path, error, what):
    """The parsed TOML file at ``path``; ``error`` (an exception class) naming the file if it is missing or not TOML
    (``what``: the kind of file, for the message)."""
    if not path.is_file():
        raise error(f"{path}: no such {what} file")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise error(f"{path}: not valid TOML: {e}") from None


def load_scenario(path, edit=None):
    """Read and check a scenario file; return a Scenario. ``edit``, if given, maps the file's parsed TOML to the
    data to check and use instead (``detube sweep`` overrides values this way)."""
    path = Path(path)
    data = read_toml(path, ScenarioError, "scenario")
    if edit is not None:
        data = edit(data)
    for sec in data:
        if sec not in SECTIONS:
            close = difflib.get_close_matches(sec, list(SECTIONS), n=1)
            raise ScenarioError(f"{path}: unknown section [{sec}]" + (f"; did you mean [{close[0]}]?" if close else ""))
    if "scenario" not in data:
        raise ScenarioError(f"{path}: missing section [scenario]")
    sc = data["scenario"]
    _check_keys(path, "scenario", sc, {"name", "description", "duration", "step", "coupling", "tolerance", "kind"},
                required=("name", "description", "duration", "step"))
    s = Scenario(path=path, name=str(sc["name"]), description=str(sc["description"]),
                 duration=_positive(path, "scenario", "duration", _quantity(path, "scenario", "duration", sc["duration"], "s")),
                 step=_positive(path, "scenario", "step", _quantity(path, "scenario", "step", sc["step"], "s")))
    s.coupling = sc.get("coupling", "implicit")
    if s.coupling not in ("implicit", "explicit"):
        _fail(path, "scenario", f"coupling = {s.coupling!r} must be 'implicit' or 'explicit'")
    s.tolerance = _positive(path, "scenario", "tolerance", _quantity(path, "scenario", "tolerance", sc.get("tolerance", 1e-9), "1"))
    s.kind = sc.get("kind", "transient")
    if s.kind not in ("transient", "frequency_sweep", "generator"):
        _fail(path, "scenario", f"kind = {s.kind!r} must be 'transient', 'frequency_sweep' or 'generator'")
    if s.step > s.duration:
        _fail(path, "scenario", f"step = {s.step:g} s is longer than duration = {s.duration:g} s")

    if "tube" in data:
        _check_keys(path, "tube", data["tube"], TUBE_UNITS)
        s.tube = {k: _quantity(path, "tube", k, v, TUBE_UNITS[k]) for k, v in data["tube"].items()}
    if "drive" in data:
        _check_keys(path, "drive", data["drive"], {"voltage"}, required=("voltage",))
        s.drive = _waveform(path, "drive.voltage", data["drive"]["voltage"], "V")
    if "force" in data:
        s.force = _waveform(path, "force", data["force"], "N")
    if "circuit" in data:
        c = data["circuit"]
        _check_keys(path, "circuit", c, {"netlist", "node", "capacitor_nodes", "params", "sources", "initial"},
                    required=("netlist",))
        netlist = (path.parent / c["netlist"]).resolve()
        if not netlist.is_file():
            _fail(path, "circuit", f"netlist = {c['netlist']!r}: no such file ({netlist})")
        params = {}
        for k, v in c.get("params", {}).items():
            try:
                params[k] = units.parse_any(v)
            except units.UnitError as e:
                _fail(path, "circuit.params", f"{k} = {v!r}: {e}")
        sources = {k: _waveform(path, f"circuit.sources.{k}", v, "V") for k, v in c.get("sources", {}).items()}
        initial = {k: _quantity(path, "circuit.initial", k, v, "V") for k, v in c.get("initial", {}).items()}
        node = c.get("node", "t")
        s.circuit = dict(netlist=netlist, node=node, capacitor_nodes=list(c.get("capacitor_nodes", [node])),
                         params=params, sources=sources, initial=initial)
    if "load" in data:
        ld = data["load"]
        _check_keys(path, "load", ld, {"mass", "stiffness", "damping", "tension", "excitation"},
                    required=("mass", "stiffness", "damping", "tension"))
        q = {k: _quantity(path, "load", k, ld[k], u) for k, u in
             (("mass", "g"), ("stiffness", "N/m"), ("damping", "N s/m"), ("tension", "N"))}
        _positive(path, "load", "mass", q["mass"])
        _positive(path, "load", "tension", q["tension"])
        for k in ("stiffness", "damping"):
            if q[k] < 0:
                _fail(path, "load", f"{k} = {q[k]:g} must be >= 0")
        exc = _waveform(path, "load.excitation", ld["excitation"], "N") if "excitation" in ld else None
        s.load = MassSpring(q["mass"], q["stiffness"], q["damping"], q["tension"], exc)
    if "sweep" in data:
        sw = data["sweep"]
        _check_keys(path, "sweep", sw, {"frequencies", "cycles", "max_cycles", "settle", "source"},
                    required=("frequencies", "source"))
        freqs = [_positive(path, "sweep", "frequencies", _quantity(path, "sweep", "frequencies", f, "Hz"))
                 for f in sw["frequencies"]]
        for k in ("cycles", "max_cycles"):
            v = sw.get(k, 1)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                _fail(path, "sweep", f"{k} = {v!r} must be a whole number >= 1")
        s.sweep = dict(frequencies=freqs, cycles=sw.get("cycles", 4), source=sw["source"],
                       max_cycles=sw.get("max_cycles", 200),
                       settle=_positive(path, "sweep", "settle", _quantity(path, "sweep", "settle",
                                                                           sw.get("settle", 0.01), "1")))
        if s.sweep["max_cycles"] < s.sweep["cycles"]:
            _fail(path, "sweep", f"max_cycles = {s.sweep['max_cycles']} must be >= cycles = {s.sweep['cycles']}")
    if "generator" in data:
        _check_keys(path, "generator", data["generator"], {"cycles"}, required=("cycles",))
        s.generator = dict(cycles=int(data["generator"]["cycles"]))

    # what the parts need from each other
    if s.circuit is None and s.drive is None:
        raise ScenarioError(f"{path}: a scenario without [circuit] needs [drive] voltage")
    if s.circuit is not None and s.drive is not None:
        raise ScenarioError(f"{path}: [drive] and [circuit] both set the voltage; keep one")
    if s.load is None and s.force is None:
        raise ScenarioError(f"{path}: a scenario without [load] needs a prescribed [force]")
    if s.load is not None and s.force is not None:
        raise ScenarioError(f"{path}: [load] and [force] both set the force; keep one")
    if s.kind == "frequency_sweep":
        if s.sweep is None or s.circuit is None:
            raise ScenarioError(f"{path}: kind = 'frequency_sweep' needs [sweep] and [circuit]")
        src = s.circuit["sources"].get(s.sweep["source"])
        if src is None or src.shape != "sine":
            _fail(path, "sweep", f"source = {s.sweep['source']!r} must name a sine source of [circuit.sources]")
    if s.kind == "generator" and (s.generator is None or s.circuit is None):
        raise ScenarioError(f"{path}: kind = 'generator' needs [generator] and [circuit]")
    return s
