"""The two flat limiting cases satisfy their defining equations along their curves."""
import numpy as np
import pytest

from detube import membranes
from detube.material import GentDielectric

MAT = GentDielectric(120.0)


def test_clamped_curve_keeps_axial_balance_and_ends_at_zero_hoop_stress():
    c = membranes.clamped_curve(MAT, 3.0, 1.0)
    s1, s2 = MAT.stresses(c.l1, c.l2, c.voltage)
    assert s1 == pytest.approx(np.ones_like(s1), rel=1e-10)
    assert np.all(s2[:-1] > 0) and abs(s2[-1]) < 1e-9
    assert c.end_reason == "loss_of_tension" and c.strain[0] == 0.0


def test_unclamped_curve_is_uniaxial():
    c = membranes.unclamped_curve(MAT, 1.0)
    s1, s2 = MAT.stresses(c.l1, c.l2, c.voltage)
    assert s1 == pytest.approx(np.ones_like(s1), rel=1e-9)
    assert np.max(np.abs(s2)) < 1e-9


def test_neo_hookean_uniaxial_rest_stretch_closed_form():
    l1 = membranes.unclamped_rest_stretch(GentDielectric(1e12), 1.0)
    assert l1 - l1 ** -2 == pytest.approx(1.0, rel=1e-9)
