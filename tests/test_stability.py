"""The stiff and extreme cases of ``detube check``, one test each, through ``run_checks`` as the command runs them:
each must reach the outcome its docstring in ``detube/check.py`` states (finite results and the right flags, or the
specific limit named at the voltage an independent computation gives); the iterated coupling stable where the
explicit one fails. Each case runs once."""
import pytest

from detube.check import CASES, run_checks


@pytest.mark.parametrize("name", [c[0] for c in CASES])
def test_case_reaches_its_expected_outcome(fmu, name):
    rows = run_checks(fmu, names={name})
    assert [r["case"] for r in rows] == [name]          # the row of ``detube check --json``
    row = rows[0]
    assert set(row) == {"case", "passed", "detail"}
    assert row["passed"], row["detail"]
    assert "nan" not in row["detail"].lower()


def test_random_input_sequences_give_results_or_named_limits_never_failures():
    """Seeded random sequences of voltages (through loss of tension, NaN, far past the Gent limit), forces (jumps,
    negative) and open-circuit switches, in both control modes and with weak and strong films: every evaluation
    returns (no exception), OK states have finite outputs, and nothing ends as a solver failure (status 3)."""
    import math

    import numpy as np

    from detube.fmu.model import TubeCoSim
    from detube.params import TubeDesign

    rng = np.random.default_rng(7)
    F0 = TubeDesign().force_scale
    seen = set()
    for trial, (bd, control) in enumerate([(2e8, 0), (1e10, 0), (1e10, 1)]):
        m = TubeCoSim()
        m.params["breakdown_field"], m.params["control"] = bd, control
        m.initialize()
        for k in range(45):
            if control:
                m.inputs["charge_in"] = float(rng.choice([rng.uniform(0, 2e-5), rng.uniform(5e-5, 3e-3), math.nan]))
            else:
                m.inputs["voltage"] = float(rng.choice([rng.uniform(0, 5000), rng.uniform(5000, 9000),
                                                        rng.uniform(3000, 6000), math.nan, 3e4]))
            if rng.random() < 0.3:
                m.inputs["force"] = float(rng.choice([F0, F0 * rng.uniform(0.5, 2.0), -1.0]))
            m.inputs["open_circuit"] = bool(rng.random() < 0.15)
            out = m.evaluate()
            m.commit()
            seen.add(m.status)
            assert m.status in (0, 1, 2), (trial, k, m.inputs, m.message)
            if m.status == 0:
                assert all(math.isfinite(v) for v in out.values() if isinstance(v, float)), out
            else:
                assert m.message
    assert seen == {0, 1, 2}
