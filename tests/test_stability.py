"""The stiff and extreme cases of ``detube check``, one test each: finite results and the right flags, or a clear
error; the iterated coupling stable where the explicit one fails."""
import json
import subprocess
import sys

import pytest

from detube.check import CASES


@pytest.mark.parametrize("name,fn", CASES, ids=[c[0] for c in CASES])
def test_case_holds(fmu, name, fn):
    passed, detail = fn(fmu)
    assert passed, detail
    assert "nan" not in detail.lower()


def test_check_command_prints_the_table_as_json(fmu):
    p = subprocess.run([sys.executable, "-m", "detube", "check", "--json", "--fmu", str(fmu)], capture_output=True,
                       text=True, timeout=900)
    rows = json.loads(p.stdout.strip().splitlines()[-1])
    assert [r["case"] for r in rows] == [c[0] for c in CASES]
    assert all(set(r) == {"case", "passed", "detail"} for r in rows)
    assert p.returncode == (0 if all(r["passed"] for r in rows) else 1)
