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

    from detube.check import random_input_sequences
    from detube.fmu.model import TubeCoSim
    from detube.params import TubeDesign

    seen = set()
    for trial, (params, steps) in enumerate(random_input_sequences(TubeDesign().force_scale)):
        m = TubeCoSim()
        m.params.update(params)
        m.initialize()
        for k, inp in enumerate(steps):
            m.inputs.update(inp)
            out = m.evaluate()
            m.commit()
            seen.add(m.status)
            assert m.status in (0, 1, 2), (trial, k, m.inputs, m.message)
            if m.status == 0:
                assert all(math.isfinite(v) for v in out.values() if isinstance(v, float)), out
            else:
                assert m.message
    assert seen == {0, 1, 2}
