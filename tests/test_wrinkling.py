"""Tension-field theory (the relaxed membrane) and the tube past loss of tension."""
import numpy as np
import pytest

from detube import membranes
from detube.material import (TAUT, WRINKLED_HOOP, GentDielectric, material_stretches, natural_stretch,
                             relaxed_enthalpy, relaxed_stresses, uniaxial_stiffness)

MAT = GentDielectric()
NEO = GentDielectric(jlim=1e12)  # G - 1 ~ 1e-11: neo-Hookean to the tolerance of the closed forms below


def _grid():
    l1, l2 = np.meshgrid(np.linspace(1.1, 4.5, 25), np.linspace(1.0, 4.0, 25))
    return l1.ravel(), l2.ravel()


@pytest.mark.parametrize("phi", [0.0, 0.15, 0.28, 0.33])
def test_relaxed_enthalpy_never_above_the_unrelaxed_and_equal_where_taut(phi):
    l1, l2 = _grid()
    m1, m2, state = material_stretches(MAT, l1, l2, phi)
    ok = np.isfinite(m1)
    w, wr = MAT.enthalpy(l1, l2, phi), relaxed_enthalpy(MAT, l1, l2, phi)
    assert np.all(wr[ok] <= w[ok] + 1e-13)
    taut = state == TAUT
    assert np.array_equal(wr[taut], w[taut])
    if phi >= 0.28:
        assert np.count_nonzero(state == WRINKLED_HOOP) > 10  # the check covers wrinkled states


def test_natural_width_zeroes_the_hoop_stress_and_lies_above_the_envelope():
    l1, l2 = _grid()
    phi = 0.3
    s2 = MAT.stresses(l1, l2, phi)[1]
    neg = s2 < 0
    n2 = natural_stretch(MAT, l1[neg], l2[neg], phi)
    assert np.all(n2 > l2[neg])
    assert np.max(np.abs(MAT.stresses(l1[neg], n2, phi)[1])) < 1e-12


def test_relaxed_stresses_are_the_derivatives_of_the_relaxed_enthalpy():
    rng = np.random.default_rng(1)
    phi = 0.3
    l1 = rng.uniform(2.5, 3.5, 40)
    l2 = natural_stretch(MAT, l1, np.full(40, 0.6), phi) * rng.uniform(0.9, 1.1, 40)  # both sides of the switch
    s1, s2, state = relaxed_stresses(MAT, l1, l2, phi)
    assert np.count_nonzero(state == WRINKLED_HOOP) >= 10 and np.count_nonzero(state == TAUT) >= 5
    h = 1e-6
    d1 = (relaxed_enthalpy(MAT, l1 + h, l2, phi) - relaxed_enthalpy(MAT, l1 - h, l2, phi)) / (2 * h)
    d2 = (relaxed_enthalpy(MAT, l1, l2 + h, phi) - relaxed_enthalpy(MAT, l1, l2 - h, phi)) / (2 * h)
    assert np.max(np.abs(d1 - s1)) < 1e-7
    assert np.max(np.abs(d2 - s2)) < 1e-7
    assert np.all(s2[state == WRINKLED_HOOP] == 0.0)


@pytest.mark.parametrize("b,f", [(3.0, 1.0), (2.0, 0.5), (4.0, 2.0)])
def test_clamped_membrane_past_loss_of_tension_matches_the_closed_form(b, f):
    """Neo-Hookean: loss of tension at l1 = (f + sqrt(f^2 + 4 b^2))/2; past it m2 = sqrt(l1^2 - f l1) and
    phi^2 = (m2 - l1^-2 m2^-3)/(l1^2 m2). The relaxed clamped membrane is solved from the relaxed stresses alone."""
    lot = (f + np.sqrt(f * f + 4 * b * b)) / 2
    assert membranes.clamped_curve(NEO, b, f).l1[-1] == pytest.approx(lot, rel=1e-9)
    assert membranes.clamped_loss_of_tension_stretch(NEO, b, f) == pytest.approx(lot, rel=1e-9)
    for a in lot * np.array([1.0005, 1.05, 1.3, 1.8]):
        phi, m2, state = membranes.relaxed_clamped_voltage(NEO, a, b, f)
        m2x, phix = membranes.neo_hookean_wrinkled_state(a, f)
        assert state == WRINKLED_HOOP
        assert m2 == pytest.approx(m2x, rel=1e-9)
        assert phi == pytest.approx(phix, rel=1e-9)
    # before loss of tension the relaxed membrane is the taut clamped one
    phi, m2, state = membranes.relaxed_clamped_voltage(NEO, 0.98 * lot, b, f)
    assert state == TAUT and m2 == b
    assert phi == pytest.approx(membranes.clamped_voltage(NEO, 0.98 * lot, b, f), rel=1e-12)


def test_gent_clamped_membrane_past_loss_of_tension_is_the_unclamped_state_and_continuous():
    b, f = 3.0, 1.0
    lot = membranes.clamped_loss_of_tension_stretch(MAT, b, f)
    c = membranes.relaxed_clamped_curve(MAT, b, f, points=60)
    k = c.lot_index
    assert c.l1[k] == pytest.approx(lot, rel=1e-10)
    for a in (1.0001 * lot, 1.2 * lot):
        phi, m2, state = membranes.relaxed_clamped_voltage(MAT, a, b, f)
        m2u, phiu = membranes.unclamped_state(MAT, a, f)
        assert state == WRINKLED_HOOP
        assert (m2, phi) == pytest.approx((m2u, phiu), rel=1e-10)
    # continuous at loss of tension, and the voltage has its maximum there (b/B = 3, f = 1): under voltage
    # control the clamped membrane snaps through where it starts to wrinkle
    just_past = membranes.relaxed_clamped_voltage(MAT, lot * (1 + 1e-7), b, f)[0]
    assert just_past == pytest.approx(c.voltage[k], rel=1e-6)
    assert c.voltage[k + 1] < c.voltage[k] and c.voltage[k - 1] < c.voltage[k]
    assert uniaxial_stiffness(MAT, lot, b, c.voltage[k]) < 0
