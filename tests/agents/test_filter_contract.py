"""The Bayes-filter contract (agents.bayes.BayesFilter), checked on every filter of the
role: the grid filter (free walk and street walk) and the street particle filter. A new
filter must pass these as they stand."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from agents.bayes import BayesFilter, Measurement, measurements
from agents.filter import GridFilter, RoadWalk
from agents.grid import Grid
from agents.particles import StreetParticles
from world.core import WorldCore
from world.footprint import inside_footprint
from world.scenario import load_scenario, with_overrides
from world.streets import street_mask, street_target
from world.target import RandomWalk

SC = with_overrides(load_scenario("scenarios/streets.toml"),
                    {"grid.width": 300.0, "grid.height": 300.0,
                     "target.street_spacing": 100.0, "sensor.p_miss": 0.3})
GRID = Grid.from_params(SC.grid)
SENSOR = WorldCore(SC).sensors[0]
POSE = np.array([150.0, 20.0, math.pi / 2])
# a square footprint on cell borders around the crossing at (150, 150), counter-clockwise
SQUARE = np.array([[100.0, 100.0], [200.0, 100.0], [200.0, 200.0], [100.0, 200.0]])
KINDS = ("grid_free", "grid_streets", "particles")


def _filter(kind: str):
    prior = np.ones(GRID.shape)
    if kind == "grid_free":
        return GridFilter(GRID, RandomWalk(SC.target.q), prior)
    if kind == "grid_streets":
        return GridFilter(GRID, RoadWalk(SC.target.q, street_mask(SC)), prior)
    pf = StreetParticles(street_target(SC), 20000, np.random.default_rng(3))
    pf.reset(prior, GRID)
    return pf


@pytest.fixture(params=KINDS)
def filt(request):
    return _filter(request.param)


def _assert_belief(f) -> None:
    b = f.belief
    assert b.shape == GRID.shape and np.all(b >= 0.0)
    assert float(b.sum()) == pytest.approx(1.0, abs=1e-12)


def test_every_filter_meets_the_contract(filt):
    assert isinstance(filt, BayesFilter)
    assert not isinstance(object(), BayesFilter)
    assert filt.grid is GRID
    _assert_belief(filt)


def test_predict_keeps_a_normalised_belief(filt):
    for _ in range(5):
        filt.predict()
        _assert_belief(filt)


def test_mean_and_covariance_shapes_and_values(filt):
    m, c = filt.mean(), filt.covariance()
    assert m.shape == (2,) and c.shape == (2, 2)
    assert np.all((m > 0.0) & (m < 300.0))
    assert_allclose(c, c.T, rtol=0, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(c) > 0.0)
    # a uniform belief over the symmetric map: the mean is the centre, within the noise
    assert_allclose(m, [150.0, 150.0], atol=3.0)


def test_an_all_miss_update_multiplies_the_footprint_by_p_miss(filt):
    """Fusing ∅ over the square: the probability inside it is scaled by P_miss and the whole
    renormalised (Eq. 27): ``b' = b L / sum(b L)`` with L = P_miss inside, 1 outside, so the
    mass inside goes from m to ``P_miss m / (P_miss m + 1 - m)``."""
    p = SC.sensor.p_miss
    if isinstance(filt, StreetParticles):            # its belief is its weights at points
        before = filt.w.copy()
        inside = inside_footprint(SQUARE, filt.xy[:, 0], filt.xy[:, 1])
    else:                                            # the square's cells, exactly
        before = filt.belief.copy()
        gx, gy = np.meshgrid(GRID.xs, GRID.ys)
        inside = inside_footprint(SQUARE, gx, gy)
    m = float(before[inside].sum())
    assert 0.01 < m < 0.99
    h0 = filt.entropy()
    assert filt.fuse([Measurement(SENSOR, math.nan, POSE, SQUARE)]) is False
    after = filt.w if isinstance(filt, StreetParticles) else filt.belief
    lik = np.where(inside, p, 1.0)
    assert_allclose(after, before * lik / (before * lik).sum(), rtol=1e-12, atol=1e-18)
    assert float(after[inside].sum()) == pytest.approx(p * m / (p * m + 1 - m), rel=1e-12)
    _assert_belief(filt)
    assert filt.entropy() != h0


def test_a_detection_lowers_the_entropy_and_pulls_the_mean(filt):
    """A bearing to a point on a street inside the footprint: less entropy, and the mean
    within the footprint."""
    truth = np.array([[150.0, 180.0]])
    z = float(SENSOR.measurement(POSE, truth)[0])
    h0 = float(filt.entropy())
    ms = measurements([SENSOR], [z], POSE[None], SQUARE[None])
    assert filt.fuse(ms) is False
    _assert_belief(filt)
    assert float(filt.entropy()) < h0 - 1.0
    m = filt.mean()
    assert inside_footprint(SQUARE, m[0], m[1])
    assert abs(m[0] - 150.0) < 10.0              # the bearing points due north along x = 150


def test_a_detection_nowhere_is_a_collapse_and_leaves_a_belief(filt):
    """A detection from a footprint off the area has zero likelihood everywhere: fuse says
    so, and the filter still holds a normalised belief."""
    far = SQUARE + 5000.0
    assert filt.fuse([Measurement(SENSOR, 0.1, POSE + np.array([5e3, 5e3, 0.0]), far)]) is True
    _assert_belief(filt)


def test_measurements_checks_its_lengths():
    with pytest.raises(ValueError, match="2 sensors for 1"):
        measurements([SENSOR, SENSOR], [math.nan], POSE[None], SQUARE[None])
