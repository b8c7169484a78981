"""DielectricTube.fmu through FMPy's low-level API in every state of the FMI 2.0 co-simulation state machine
(standard, section 4.2.4): each allowed call gives a legal status and finite values, each forbidden one fmi2Error
(never fmi2Fatal, never a crash); directional derivatives against finite differences; many instances in one
process leave it healthy."""
import json
import math
import subprocess
import sys

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

from detube.params import TubeDesign

OK, DISCARD, ERROR, FATAL = 0, 2, 3, 4
F0 = TubeDesign().force_scale


class Raw:
    """FMU2Slave by variable name, calls returning their fmi2Status instead of raising."""

    def __init__(self, fmu, unzip, name="raw"):
        self.md = read_model_description(str(fmu))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.messages = []
        self.s = FMU2Slave(guid=self.md.guid, unzipDirectory=unzip, modelIdentifier="DielectricTube",
                           instanceName=name, fmiCallLogger=None)
        self.s.instantiate(loggingOn=False)

    def call(self, fn, *args):
        try:
            out = getattr(self.s, fn)(*args)
            return OK, out
        except FMICallException as e:
            return e.status, None

    def get(self, *names):
        return self.call("getReal", [self.vr[n] for n in names])

    def set(self, **values):
        return self.call("setReal", [self.vr[n] for n in values], list(values.values()))


@pytest.fixture(scope="module")
def unzip(fmu):
    return extract(str(fmu))


def test_every_state_answers_allowed_calls_and_refuses_forbidden_ones_with_error(fmu, unzip):
    t = Raw(fmu, unzip)
    # instantiated: parameters and inputs may be set; no getter, no step, no exit from a mode not entered
    assert t.set(L=0.02, voltage=0.0)[0] == OK
    for call in (("getReal", [t.vr["stroke"]]), ("doStep", 0.0, 1e-3), ("exitInitializationMode",),
                 ("terminate",)):
        assert t.call(*call)[0] == ERROR, call
    assert t.call("setupExperiment", None, 0.0)[0] == OK
    assert t.call("enterInitializationMode")[0] == OK
    # initialization mode: outputs answer from what is set so far (FMI 2.0 allows masters to read them here)
    assert t.set(voltage=2000.0)[0] == OK
    status, (s_init, q_init) = t.get("stroke", "charge")
    assert status == OK and s_init > 1e-4 and q_init > 0
    assert t.call("getReal", [t.vr["elastomer_mass"]])[1][0] == pytest.approx(960 * 2 * math.pi * 0.01 * 0.02 * 5e-4)
    assert t.set(stroke=1.0)[0] == ERROR                 # an output is never set
    assert t.call("doStep", 0.0, 1e-3)[0] == ERROR
    assert t.call("enterInitializationMode")[0] == ERROR
    assert t.call("exitInitializationMode")[0] == OK
    # step mode: the state of initialisation mode is the first committed one
    assert t.get("stroke", "charge") == (OK, [s_init, q_init])
    assert t.set(L=0.03)[0] == ERROR                     # a fixed parameter after initialisation
    assert t.call("setInteger", [t.vr["control"]], [1])[0] == ERROR
    assert t.call("setupExperiment", None, 0.0)[0] == ERROR
    assert t.call("enterInitializationMode")[0] == ERROR
    assert t.call("getReal", [10_000])[0] == ERROR       # no such value reference
    assert t.call("getInteger", [t.vr["stroke"]])[0] == ERROR   # wrong type
    assert t.call("doStep", 0.0, -1e-3)[0] == ERROR
    assert t.set(voltage=3000.0)[0] == OK and t.call("doStep", 0.0, 1e-3)[0] == OK
    status, (s3,) = t.get("stroke")
    assert status == OK and s3 > s_init
    # a load past a limit: Discard, the outputs hold the last valid state, the next valid step works
    assert t.set(voltage=9000.0)[0] == OK and t.call("doStep", 1e-3, 1e-3)[0] == DISCARD
    assert t.get("stroke") == (OK, [s3])
    assert t.set(voltage=3100.0)[0] == OK and t.call("doStep", 1e-3, 1e-3)[0] == OK
    state = t.call("getFMUstate")
    assert state[0] == OK
    assert t.call("freeFMUstate", state[1])[0] == OK
    assert t.call("getRealOutputDerivatives", [t.vr["stroke"]], [1])[0] == ERROR
    # terminated: getters still answer, stepping does not
    assert t.call("terminate")[0] == OK
    assert t.get("stroke")[0] == OK and math.isfinite(t.get("stroke")[1][0])
    assert t.call("doStep", 2e-3, 1e-3)[0] == ERROR
    assert t.call("terminate")[0] == ERROR
    # reset: back to instantiated, with the start values, and the same run gives the same numbers
    assert t.call("reset")[0] == OK
    assert t.call("doStep", 0.0, 1e-3)[0] == ERROR
    assert t.call("setupExperiment", None, 0.0)[0] == OK and t.call("enterInitializationMode")[0] == OK
    assert t.set(voltage=2000.0)[0] == OK and t.call("exitInitializationMode")[0] == OK
    assert t.get("stroke", "charge") == (OK, [s_init, q_init])
    t.call("terminate")
    t.s.freeInstance()


def test_a_bad_parameter_is_an_error_at_initialisation_and_the_instance_can_still_be_freed(fmu, unzip):
    t = Raw(fmu, unzip)
    t.s.setupExperiment(startTime=0.0)
    t.s.enterInitializationMode()
    assert t.set(L=0.0)[0] == OK
    # the getters in initialization mode say so too, and solver_message says why
    assert t.get("stroke")[0] == ERROR
    msg = t.s.getString([t.vr["solver_message"]])[0].decode()
    assert "L [m] = 0 is out of range: it must be > 0" in msg
    status, _ = t.call("exitInitializationMode")
    assert status == ERROR
    assert t.call("doStep", 0.0, 1e-3)[0] == ERROR       # not initialised
    assert t.call("terminate")[0] == OK
    t.s.freeInstance()


def test_a_start_voltage_past_a_limit_is_an_error_at_initialisation(fmu, unzip):
    t = Raw(fmu, unzip)
    t.s.setupExperiment(startTime=0.0)
    t.s.enterInitializationMode()
    t.set(voltage=9000.0)
    assert t.call("exitInitializationMode")[0] == ERROR
    assert t.s.getInteger([t.vr["solver_status"]])[0] == 1
    assert "past loss of tension" in t.s.getString([t.vr["solver_message"]])[0].decode()
    t.s.terminate()
    t.s.freeInstance()


def _fd(t, out, inp, x0, h):
    """Central difference, Richardson-extrapolated (h, h/2): truncation O(h^4)."""
    def d(hh):
        t.set(**{inp: x0 + hh})
        a = t.get(out)[1][0]
        t.set(**{inp: x0 - hh})
        b = t.get(out)[1][0]
        return (a - b) / (2 * hh)
    r = (4 * d(h / 2) - d(h)) / 3
    t.set(**{inp: x0})
    return r


@pytest.mark.parametrize("control", [0, 1])
def test_directional_derivatives_match_finite_differences(fmu, unzip, control):
    t = Raw(fmu, unzip)
    t.s.setupExperiment(startTime=0.0)
    t.s.setInteger([t.vr["control"]], [control])
    t.s.enterInitializationMode()
    t.s.exitInitializationMode()
    if control:
        t.set(charge_in=1.0e-5)
        load = {"charge_in": 1.0e-5, "force": F0}
    else:
        t.set(voltage=3500.0)
        load = {"voltage": 3500.0, "force": F0}
    t.s.doStep(0.0, 1e-3)
    outs = ["stroke", "separation", "actuation_strain", "charge", "capacitance", "terminal_voltage"]
    for inp, x0 in load.items():
        dd = t.s.getDirectionalDerivative([t.vr[o] for o in outs], [t.vr[inp]], [1.0])
        for o, v in zip(outs, dd):
            fd = _fd(t, o, inp, x0, 1e-3 * x0)
            assert v == pytest.approx(fd, rel=1e-6, abs=1e-12 * abs(t.get(o)[1][0] / x0)), (inp, o)
    # the input that does not act (charge_in under voltage control, voltage under charge control): zero
    other = "voltage" if control else "charge_in"
    assert t.s.getDirectionalDerivative([t.vr["stroke"]], [t.vr[other]], [1.0]) == [0.0]
    # a seed combining both inputs is the sum of the columns
    a, b = (t.s.getDirectionalDerivative([t.vr["stroke"]], [t.vr[k]], [1.0])[0] for k in load)
    both = t.s.getDirectionalDerivative([t.vr["stroke"]], [t.vr[k] for k in load], [2.0, -3.0])[0]
    assert both == pytest.approx(2 * a - 3 * b, rel=1e-12)
    # derivatives of a quantity that has none, or against a parameter: Error
    assert t.call("getDirectionalDerivative", [t.vr["max_field"]], [t.vr["force"]], [1.0])[0] == ERROR
    assert t.call("getDirectionalDerivative", [t.vr["stroke"]], [t.vr["L"]], [1.0])[0] == ERROR
    t.s.terminate()
    t.s.freeInstance()


_CYCLES = r'''
import json, math, sys
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

path = sys.argv[1]
md = read_model_description(path)
vr = {v.name: v.valueReference for v in md.modelVariables}
unzip = extract(path)


def run(name, params=(), inputs=((1000.0, None), (3000.0, None), (4500.0, 2.0), (3000.0, None))):
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier="DielectricTube", instanceName=name)
    s.instantiate()
    out, statuses = [], []
    try:
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        for k, v in params:
            s.setReal([vr[k]], [v])
        s.exitInitializationMode()
        for i, (v, f) in enumerate(inputs):
            s.setReal([vr["voltage"]], [v])
            if f is not None:
                s.setReal([vr["force"]], [f])
            try:
                s.doStep(i * 1e-3, 1e-3)
                statuses.append(0)
            except FMICallException as e:
                statuses.append(e.status)
            out.append(s.getReal([vr["stroke"], vr["charge"], vr["capacitance"]]))
        s.terminate()
    except FMICallException as e:
        statuses.append(e.status)
        try:
            s.terminate()
        except FMICallException:
            pass
    s.freeInstance()
    return out, statuses


clean = run("clean")
seen = set()
bad = [dict(params=[("L", 0.0)]), dict(params=[("b", 0.001)]), dict(params=[("Jlim", 1.0)]),
       dict(params=[("mu", float("nan"))]), dict(inputs=[(float("nan"), None), (9000.0, None), (2e4, -1.0)]),
       dict(inputs=[(1000.0, 1e3), (6000.0, None)]), dict(params=[("breakdown_field", -1.0)])]
for i in range(50):
    out, st = run(f"i{i}", **bad[i % len(bad)]) if i % 2 else run(f"i{i}")
    seen.update(st)
    if i % 2 == 0:
        assert (out, st) == clean, (i, out, st, clean)
again = run("again")
print(json.dumps({"clean": clean, "again": again, "statuses": sorted(seen)}))
'''


def test_fifty_instances_with_bad_inputs_interleaved_leave_the_process_healthy(fmu, tmp_path):
    script = tmp_path / "cycles.py"
    script.write_text(_CYCLES)
    p = subprocess.run([sys.executable, str(script), str(fmu)], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    r = json.loads(p.stdout.strip().splitlines()[-1])
    assert r["again"] == r["clean"]                      # to the last bit, after 50 instances
    assert FATAL not in r["statuses"] and {DISCARD, ERROR} <= set(r["statuses"])
    assert all(math.isfinite(x) for row in r["clean"][0] for x in row)


def _stepping(fmu, unzip, params=None):
    t = Raw(fmu, unzip)
    t.s.setupExperiment(startTime=0.0)
    t.s.enterInitializationMode()
    for k, v in (params or {}).items():
        t.set(**{k: v})
    t.s.exitInitializationMode()
    return t


def test_fmu_state_calls_in_every_state_and_with_bad_bytes(fmu, unzip):
    t = Raw(fmu, unzip)
    t.s.setupExperiment(startTime=0.0)
    t.s.enterInitializationMode()
    status, init_state = t.call("getFMUstate")          # allowed in Initialization Mode too
    assert status == OK
    t.s.exitInitializationMode()
    assert t.set(voltage=9000.0)[0] == OK and t.call("doStep", 0.0, 1e-3)[0] == DISCARD
    status, st = t.call("getFMUstate")                   # after a refused step: OK, not the step's Discard
    assert status == OK
    assert t.call("setDebugLogging", False, [])[0] == OK
    # a state saved in Initialization Mode brings the instance back there: no step until it is left again
    assert t.call("setFMUstate", init_state)[0] == OK
    assert t.call("doStep", 0.0, 1e-3)[0] == ERROR
    assert t.call("exitInitializationMode")[0] == OK
    assert t.set(voltage=2000.0)[0] == OK and t.call("doStep", 0.0, 1e-3)[0] == OK
    good = t.get("stroke")[1][0]
    # bytes that are not a state of this FMU: Error on restoring, never a crash, the instance goes on
    for junk in (b"not json", b"{}", b'{"model": 1}', b"\xff\xfe", b"[1, 2]"):
        status, bad = t.call("deSerializeFMUstate", junk)
        assert status == OK
        assert t.call("setFMUstate", bad)[0] == ERROR
        t.s.freeFMUstate(bad)
    assert t.get("stroke") == (OK, [good])
    assert t.set(voltage=2500.0)[0] == OK and t.call("doStep", 1e-3, 1e-3)[0] == OK
    # freeing twice is harmless (the first free sets the handle to NULL)
    t.s.freeFMUstate(st)
    t.s.freeFMUstate(st)
    t.s.freeFMUstate(init_state)
    t.s.terminate()
    t.s.freeInstance()


def test_a_masters_trial_evaluation_leaves_no_trace(fmu, unzip):
    """Reading outputs at a trial input (a master iterating a loop) neither moves the tube to another branch nor
    changes what the next evaluation gives: the committed state decides both."""
    t = _stepping(fmu, unzip, {"breakdown_field": 1e10})
    for v in (2000.0, 4000.0, 4800.0):
        assert t.set(voltage=v)[0] == OK and t.call("doStep", 0.0, 1e-3)[0] == OK
    t.set(voltage=4800.5)
    direct = t.get("stroke", "charge", "compliance")
    t.set(voltage=5200.0)                                # past loss of tension: wrinkled if it were stepped
    assert t.s.getBoolean([t.vr["wrinkled"]]) == [True]
    t.set(voltage=4800.5)
    assert t.get("stroke", "charge", "compliance") == direct   # taut, and to the last bit
    assert t.s.getBoolean([t.vr["wrinkled"]]) == [False]
    # a rollback after trial evaluations repeats the sequence bit for bit
    state = t.call("getFMUstate")[1]
    t.set(voltage=4900.0)
    first = t.get("stroke", "charge", "max_field", "compliance")
    t.call("setFMUstate", state)
    t.set(voltage=4900.0)
    assert t.get("stroke", "charge", "max_field", "compliance") == first
    t.s.freeFMUstate(state)
    t.s.terminate()
    t.s.freeInstance()
