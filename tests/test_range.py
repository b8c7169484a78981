"""The corners of the validated range where a weak force meets a large hoop pre-stretch: the meridian folds from
radial to axial in a thin layer (at the middle of a short tube, at a knee some radii from the ring of a long one).
Each is resolved to 1e-6 by a grid with a layer map (``TubeSolver.refined(state=...)``), checked by refinement
(the same state on a finer grid) and against an independent solution where one exists (shooting for the short
tube; for the long one an unmapped 401-interval grid, where shooting is ill-conditioned and solve_bvp exceeds its
mesh). The full grid of the range runs in ``detube bench range`` territory, not here (CPU)."""
import numpy as np
import pytest

from detube import shooting
from detube.chebyshev import HalfGrid, LayerMap
from detube.continuation import trace_curve
from detube.tube import Tube, TubeSolver, find_layer


def finer(solver):
    """The same grid family (same layer map) with 1.5 times the intervals: the refinement check."""
    return TubeSolver(solver.tube, nodes=int(solver.grid.n * 1.5) | 1, layer=solver.layer,
                      max_resolution_error=None)


def test_layer_map_keeps_the_operators_spectral():
    # a smooth even/odd pair that is not a polynomial: derivatives, integral, interpolation to near round-off
    g = HalfGrid(101, map=LayerMap([(0.6, 0.1)], 0.5))
    x = g.x
    assert np.all(np.diff(x) < 0) and x[0] == 1.0 and x[-1] > 0          # ring first, no point at the middle
    assert LayerMap([(0.6, 0.03)]).s(LayerMap([(0.6, 0.03)]).x(np.array([0.3, 0.9]))) == pytest.approx([0.3, 0.9])
    even, odd = np.cos(3 * x), np.sin(2 * x)
    assert g.D_even @ even == pytest.approx(-3 * np.sin(3 * x), abs=1e-9)
    assert g.D_odd @ odd == pytest.approx(2 * np.cos(2 * x), abs=1e-9)
    assert g.w @ even == pytest.approx(np.sin(3.0) / 3, abs=1e-12)
    assert g.at_centre(even) == pytest.approx(1.0, abs=1e-12)
    xi = np.linspace(-1, 1, 9)
    assert g.interpolate(odd, xi, -1) == pytest.approx(np.sin(2 * xi), abs=1e-11)
    # points crowd at a narrow layer: within 0.03 of x = 0.6 twice as many as on the plain grid (a share 0.5)
    narrow, plain = HalfGrid(101, map=LayerMap([(0.6, 0.03)], 0.5)).x, HalfGrid(101).x
    assert np.sum(abs(narrow - 0.6) < 0.03) >= 2 * np.sum(abs(plain - 0.6) < 0.03)


def test_the_middle_layer_of_a_short_tube_is_resolved():
    # L/B = 0.5, b/B = 6, f = 0.05: refused before ("too thin to resolve with 401 Chebyshev intervals")
    tube = Tube(0.5, 6.0)
    st, solver = TubeSolver(tube).solve_resolved(0.0, 0.05)
    assert solver.layer is not None and solver.grid.n <= 201
    assert st.resolution_error <= 1e-6
    assert find_layer(st)[0] == pytest.approx(0.0, abs=0.01)             # the fold is at the middle
    fine = finer(solver).solve(0.0, 0.05, guess=finer(solver).transfer(st))
    assert st.separation == pytest.approx(fine.separation, rel=1e-6)
    assert st.charge == pytest.approx(fine.charge, abs=1e-12)            # zero voltage: no charge
    assert st.capacitance == pytest.approx(fine.capacitance, rel=1e-6)
    sh = shooting.shoot(tube, 0.0, 0.05)
    assert st.separation == pytest.approx(sh.separation, rel=1e-8)
    assert st.capacitance == pytest.approx(sh.capacitance, rel=1e-8)


def test_the_knee_layer_of_a_long_tube_is_resolved():
    # L/B = 20, b/B = 3, f = 0.05 at rest: the film is an annulus from the ring to a knee ~1.5 B inside
    tube = Tube(20.0, 3.0)
    st, solver = TubeSolver(tube).solve_resolved(0.0, 0.05)
    assert solver.layer is not None and solver.grid.n <= 201
    assert st.resolution_error <= 1e-6
    assert 0.8 < find_layer(st)[0] < 0.9
    fine = finer(solver).solve(0.0, 0.05, guess=finer(solver).transfer(st))
    assert st.separation == pytest.approx(fine.separation, rel=1e-6)
    assert st.capacitance == pytest.approx(fine.capacitance, rel=1e-6)
    plain = TubeSolver(tube, nodes=401, max_resolution_error=None)
    ref = plain.solve(0.0, 0.05, guess=plain.transfer(st))
    assert ref.resolution_error < 1e-8
    assert st.separation == pytest.approx(ref.separation, rel=1e-8)
    assert st.capacitance == pytest.approx(ref.capacitance, rel=1e-7)


def test_a_curve_through_the_middle_layer_is_resolved_to_its_end():
    tube = Tube(0.5, 6.0)
    c = trace_curve(TubeSolver(tube), 0.05)
    assert c.end_reason == "loss_of_tension"
    assert max(s.resolution_error for s in c.states) <= 1e-6
    end = c.end
    fs = finer(end.solver)
    fine = fs.solve(end.voltage, 0.05, guess=fs.transfer(end))
    assert end.separation == pytest.approx(fine.separation, rel=1e-6)
    assert end.charge == pytest.approx(fine.charge, rel=1e-6)
    sh = shooting.shoot(tube, end.voltage, 0.05)
    assert end.charge == pytest.approx(sh.charge, rel=1e-6)


def test_the_shortest_tube_finds_its_rest_state_at_a_large_prestretch():
    # the aspect-ratio homotopy used to step to L/B = 0.04999... (out of range) on the shortest tube
    st, _ = TubeSolver(Tube(0.05, 3.4, 10.0)).solve_resolved(0.0, 0.05)
    assert st.resolution_error <= 1e-6 and st.separation > 0
