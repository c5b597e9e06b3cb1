"""Tests of the fast horizon coupling bound (agents/bound.py, Eq. 18-23 over the horizon).

The oracle is the exact full-grid bound :func:`agents.coupling.most_informative_bound` on the
no-observation predicted belief ``commons[t]`` embedded into the full grid; the information it
bounds is :func:`agents.coupling.mutual_information` (Eq. 18) with both sensors' full models.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from agents.bound import coupling_weights, horizon_bound
from agents.coupling import (
    DiscretizedSensor,
    disjoint_mutual_information,
    most_informative_bound,
    mutual_information,
)
from agents.grid import Grid
from agents.horizon import PredictedPrior, SensorTrack
from world.footprint import points_in_footprint
from world.sensors import BearingSensor

SENSOR = BearingSensor()
NORTH = math.pi / 2
STEPS = 3
OWN = np.array([[0.0, 0.0, 0.0], [0.2, 0.2, 0.2], [-0.2, 0.1, 0.0]])


def _full(grid: Grid, pp: PredictedPrior, t: int) -> np.ndarray:
    """``commons[t]`` embedded into the full ``grid``, flattened (n,)."""
    full = np.zeros(grid.shape)
    full[pp.rows, pp.cols] = pp.commons[t]
    return full.ravel()


def _views(grid: Grid, track: SensorTrack, c: int, t: int) -> DiscretizedSensor:
    return DiscretizedSensor.from_sensor(track.sensor, track.poses[c, t], track.corners[c, t],
                                         grid.points)


# other UAV's start x: heavy overlap, partial overlap, touching/disjoint (no common cell)
SETUPS = [(120.0, 110.0), (150.0, 125.0), (190.0, 140.0)]
SETUP_IDS = ["overlap-20m", "overlap-50m", "disjoint-90m"]


@pytest.fixture(scope="module")
def two_uavs(paper_grid, paper_kernel, blob, make_track):
    """``two_uavs(other_x, centre_x)``: (predicted prior, own track, other's track) for a
    belief centred at (centre_x, 110) and the other UAV starting at (other_x, 60)."""

    def setup(other_x: float, centre_x: float):
        prior = blob(centre_x, 110.0, 15.0)
        pp = PredictedPrior.build(paper_grid, prior, paper_kernel, STEPS)
        own = make_track(SENSOR, (100.0, 60.0, NORTH), OWN)
        other = make_track(SENSOR, (other_x, 60.0, NORTH), np.zeros((1, STEPS)))
        return pp, own, other

    return setup


@pytest.mark.parametrize(("other_x", "centre_x"), SETUPS, ids=SETUP_IDS)
def test_horizon_bound_matches_full_grid_bound(other_x, centre_x, two_uavs, paper_grid):
    """horizon_bound equals most_informative_bound on the full grid within 1e-3 relative."""
    grid = paper_grid
    pp, own, other = two_uavs(other_x, centre_x)
    fast = horizon_bound(pp, own, other.corners)
    assert fast.shape == (len(OWN), STEPS)
    exact = np.zeros_like(fast)
    for c in range(len(OWN)):
        for t in range(STEPS):
            region = points_in_footprint(other.corners[0, t], grid.points)
            exact[c, t] = most_informative_bound(_full(grid, pp, t), region,
                                                 _views(grid, own, c, t))
    assert np.all(exact > 0)
    np.testing.assert_allclose(fast, exact, rtol=1e-3, atol=1e-12)


@pytest.mark.parametrize(("other_x", "centre_x"), SETUPS, ids=SETUP_IDS)
def test_horizon_bound_dominates_mutual_information(other_x, centre_x, two_uavs, paper_grid):
    """horizon_bound >= I(z^m; z^q) of Eq. 18 with both sensors' full models."""
    grid = paper_grid
    pp, own, other = two_uavs(other_x, centre_x)
    fast = horizon_bound(pp, own, other.corners)
    for c in range(len(OWN)):
        for t in range(STEPS):
            info = mutual_information(_full(grid, pp, t), _views(grid, other, 0, t),
                                      _views(grid, own, c, t))
            assert info > 0
            assert fast[c, t] >= info - 1e-9, (c, t, fast[c, t], info)


def test_disjoint_region_with_mass_still_bounds(two_uavs, paper_grid):
    """A disjoint region holding mass gives a positive bound >= the Eq. 20 information."""
    grid = paper_grid
    pp, own, other = two_uavs(190.0, 140.0)
    for t in range(STEPS):
        d_own, d_other = _views(grid, own, 0, t), _views(grid, other, 0, t)
        assert not np.any((d_own.p_detect > 0) & (d_other.p_detect > 0))
    fast = horizon_bound(pp, own, other.corners)
    for t in range(STEPS):
        eq20 = disjoint_mutual_information(_full(grid, pp, t), _views(grid, other, 0, t),
                                           _views(grid, own, 0, t))
        assert eq20 > 1e-3
        assert fast[0, t] >= eq20 - 1e-9


def test_horizon_bound_zero_when_region_holds_no_mass(blob, make_track, paper_grid,
                                                       paper_kernel):
    """A perfect sensor whose region holds no belief mass carries no information: Î = 0."""
    grid = paper_grid
    prior = blob(130.0, 150.0, 8.0)
    pp = PredictedPrior.build(grid, prior, paper_kernel, STEPS)
    own = make_track(SENSOR, (130.0, 100.0, NORTH), OWN)
    far = make_track(SENSOR, (20.0, 0.0, NORTH), np.zeros((1, STEPS)))   # > 10 std away
    for t in range(STEPS):
        region = points_in_footprint(far.corners[0, t], grid.points)
        assert _full(grid, pp, t)[region].sum() < 1e-20
        assert np.any(_views(grid, own, 0, t).p_detect[_full(grid, pp, t) > 1e-3] > 0)
    np.testing.assert_allclose(horizon_bound(pp, own, far.corners), 0.0, rtol=0, atol=1e-9)


def test_horizon_bound_broadcasts_regions_over_candidates(two_uavs):
    """One region set (1, T) against C candidates equals the per-candidate results."""
    pp, own, other = two_uavs(150.0, 125.0)
    batch = horizon_bound(pp, own, other.corners)
    for c in range(len(OWN)):
        single = SensorTrack(SENSOR, own.poses[c:c + 1], own.corners[c:c + 1])
        np.testing.assert_allclose(horizon_bound(pp, single, other.corners)[0], batch[c],
                                   rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize(("extension", "expected"),
                         [("cumulative", [4.0, 3.0, 2.0, 1.0]), ("per_step", [1.0] * 4)],
                         ids=["cumulative", "per-step"])
def test_coupling_weights(extension, expected):
    """Cumulative weights are T - t; per-step weights are one."""
    np.testing.assert_array_equal(coupling_weights(4, extension), expected)


def test_coupling_weights_reject_unknown_extension():
    """An unknown extension raises ValueError naming the allowed ones."""
    with pytest.raises(ValueError, match=r"cumulative.*per_step"):
        coupling_weights(4, "joint")


def test_a_product_below_the_normal_range_does_not_make_the_bound_infinite():
    """A case met by Dec-MCTS in tracking (data/bound_underflow.npz: a belief at step 6 of a
    run, an own footprint and a teammate's): the teammate's region holds nearly all the
    mass, so P(x outside it) times the bearing density falls below the normal floats, which
    the compiled kernel flushes to zero; it must still give the NumPy reference's finite
    bound, and the exact full-grid bound, not infinity."""
    from agents.bound import horizon_bound_numpy
    from agents.filter import filter_motion, motion_weights
    from world.scenario import Scenario, with_overrides

    data = np.load(Path(__file__).parent / "data" / "bound_underflow.npz")
    sc = with_overrides(Scenario(), {"grid.width": 600.0, "grid.height": 600.0})
    grid = Grid.from_params(sc.grid)
    kernel, _ = motion_weights(filter_motion(sc), grid)
    pp = PredictedPrior.build(grid, data["belief"], kernel, 4)
    track = SensorTrack(SENSOR, data["poses"], data["corners"], 200.0)
    fast = horizon_bound(pp, track, data["mate"])
    ref = horizon_bound_numpy(pp, track, data["mate"])
    assert np.all(np.isfinite(fast))
    np.testing.assert_allclose(fast, ref, rtol=1e-6, atol=1e-12)
    region = points_in_footprint(data["mate"][0, 0], grid.points)
    exact = most_informative_bound(_full(grid, pp, 0), region, _views(grid, track, 0, 0))
    assert fast[0, 0] == pytest.approx(exact, rel=1e-2)   # 0.3973 vs 0.3958 (quadrature)
