"""Curves and their events: located to solver precision, through a snap-through, ending for the right reason."""
import numpy as np
import pytest

from detube.continuation import trace_curve
from detube.errors import ParameterError
from detube.tube import RingHoopStress, Tube, TubeSolver


def test_loss_of_tension_is_located_to_solver_precision():
    s = TubeSolver(Tube(6.0, 3.0))
    c = trace_curve(s, 1.0)
    assert c.end_reason == "loss_of_tension"
    assert abs(c.end.ring_hoop_stress) < 1e-10
    # independent location: Newton on the bordered system {equilibrium, sigma2(ring) = 0} for (state, voltage)
    y, phi, _, _ = s.newton(c.states[-2].y, c.states[-2].voltage, 1.0, extra=RingHoopStress())
    assert c.end.voltage == pytest.approx(phi, rel=1e-10)
    # taut all along the curve before the end
    assert all(np.min(st.sigma2) > 0 for st in c.states[:-1])


def test_short_tube_loses_tension_where_the_clamped_membrane_does():
    # For a short tube the whole membrane loses hoop tension at once: the state at loss of tension is the uniform
    # cylinder with s2 = 0, an exact solution for any L/B, whose voltage is the clamped membrane's.
    from detube import membranes
    from detube.material import GentDielectric

    cl = membranes.clamped_curve(GentDielectric(120.0), 3.0, 1.0)
    c = trace_curve(TubeSolver(Tube(0.5, 3.0)), 1.0)
    assert c.end_reason == "loss_of_tension"
    assert c.end.voltage == pytest.approx(cl.voltage[-1], rel=1e-9)
    assert np.ptp(c.end.r) < 1e-6 and c.end.field_ratio == pytest.approx(1.0, abs=1e-6)


def test_large_prestretch_loses_tension_inside_the_tube_first():
    c = trace_curve(TubeSolver(Tube(2.0, 6.0)), 1.0)
    assert c.end_reason == "loss_of_tension" and abs(c.end.min_hoop_stress) < 1e-10
    k = int(np.argmin(c.end.sigma2))
    assert k > 0 and c.end.ring_hoop_stress > 1.0          # the minimum is inside, the ring still taut
    assert all(st.min_hoop_stress > 0 for st in c.states[:-1])


# No taut curve of the validated range was found to pass a voltage maximum before loss of tension (README). The
# fold-passing numerics are exercised on the taut equations followed past loss of tension (ignore=...), where a
# voltage maximum exists: a mathematical check of the continuation, not a physical result.
def test_curve_passes_a_snap_through_and_marks_it():
    s = TubeSolver(Tube(2.0, 6.0))
    c = trace_curve(s, 1.0, ignore=("loss_of_tension",))
    v = c.snap_through_voltage
    assert v is not None and c.end_reason == "gent_limit"
    volts = np.array([st.voltage for st in c.states])
    e = [ev for ev in c.events if ev.kind == "snap_through"][0].state
    i = next(i for i, st in enumerate(c.states) if st is e)
    assert volts[i - 1] < v and volts[i + 1] < v                   # a local voltage maximum
    assert e.voltage == pytest.approx(v)
    assert c.end.separation > e.separation                          # and the curve went on past it
    # at the fold the voltage derivative of the state blows up: d separation / d phi is huge
    assert abs(e.sensitivities()["dsep_dphi"]) > 1e3
    # charge control passes it: a charge beyond the fold gives a voltage below the maximum
    q = e.solver.solve_charge(1.05 * e.charge, 1.0, guess=e)
    assert q.voltage < v and q.separation > e.separation


def test_stop_at_snap_through():
    c = trace_curve(TubeSolver(Tube(2.0, 6.0)), 1.0, stop_at_snap_through=True, ignore=("loss_of_tension",))
    assert c.end_reason == "snap_through" and c.end.voltage == pytest.approx(c.snap_through_voltage)


def test_breakdown_ends_the_curve_at_the_given_field():
    c = trace_curve(TubeSolver(Tube(6.0, 3.0)), 1.0, breakdown_field=2.0)
    assert c.end_reason == "breakdown"
    assert c.end.max_field == pytest.approx(2.0, rel=1e-10)
    assert all(st.max_field < 2.0 for st in c.states[:-1])


def test_gent_limit_ends_the_curve_at_the_margin():
    c = trace_curve(TubeSolver(Tube(0.5, 3.0, jlim=10.0)), 1.0)
    assert c.end_reason == "gent_limit"
    assert c.end.gent_fraction == pytest.approx(0.99, rel=1e-10)


def test_points_request_and_strain_definition():
    c = trace_curve(TubeSolver(Tube(2.0, 3.0)), 1.0, points=80)
    arr = c.arrays()
    assert len(arr["voltage"]) >= 80
    assert arr["strain"][0] == 0.0 and arr["voltage"][0] == 0.0
    assert np.all(np.diff(arr["strain"]) > 0)
    assert arr["strain"] == pytest.approx(arr["separation"] / c.rest_separation - 1)
    assert np.all(np.isfinite(arr["charge"]))


def test_bad_breakdown_field_is_refused():
    with pytest.raises(ParameterError, match="breakdown field = -1"):
        trace_curve(TubeSolver(Tube(2.0, 3.0)), 1.0, breakdown_field=-1.0)


def test_stretch_dependent_breakdown_is_checked_at_every_point():
    """With E_b = E0 A^n and n > 1 the ratio E/E_b = phi A^(1-n)/E0 is largest where the film is least thinned,
    the middle, although the field itself is largest at the ring: a check of the largest field alone would miss it."""
    from detube.breakdown import BreakdownStrength

    bd = BreakdownStrength(0.05, 1.5)
    c = trace_curve(TubeSolver(Tube(6.0, 3.0)), 1.0, breakdown_field=bd)
    assert c.end_reason == "breakdown"
    st = c.end
    Z, E, Eb = st.weakest_point(bd)
    assert Z == 0.0 and abs(Eb - E) < 1e-9 * bd.reference   # the middle, Z = 0 (not a point of the grid)
    gap = bd.at(st.lambda1, st.lambda2) - st.field
    assert np.all(gap > 0) and np.argmin(gap) == gap.size - 1  # at the points the nearest to it is weakest
    assert np.argmax(st.field) == 0                 # where the field is largest, the ring, holds
    assert gap[0] > 0.1 * bd.reference


def test_zero_exponent_is_the_constant_strength():
    from detube.breakdown import BreakdownStrength

    a = trace_curve(TubeSolver(Tube(6.0, 3.0)), 1.0, breakdown_field=2.0)
    b = trace_curve(TubeSolver(Tube(6.0, 3.0)), 1.0, breakdown_field=BreakdownStrength(2.0, 0.0))
    assert b.end_reason == a.end_reason == "breakdown"
    assert abs(a.end.voltage - b.end.voltage) < 1e-12


def test_cited_breakdown_law_gives_the_papers_strength_for_a_heavily_stretched_film():
    from detube.breakdown import KOH_2011

    assert 180e6 < float(KOH_2011.at(5.0, 5.0)) < 200e6   # area stretch 25: 189 MV/m vs the paper's 200 MV/m
    assert float(KOH_2011.at(1.0, 1.0)) == 30.6e6
