import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "fmu_src"))


@pytest.fixture(scope="session")
def root():
    return ROOT


@pytest.fixture(scope="session")
def fmu(tmp_path_factory):
    """DielectricTube.fmu, built for real once per test session."""
    from detube.fmu.build import build_fmu
    return build_fmu(tmp_path_factory.mktemp("fmu"), log=lambda *a: None)
