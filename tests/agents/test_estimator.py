"""Tests of the horizon expected-entropy estimators (agents/estimator.py, Eq. 3, 11, 14-15).

The fast, stratified estimator is checked against the plain Monte-Carlo reference within the
reference's own sampling error, against closed forms where the expectation is exact (no mass
in any footprint; a point mass inside every footprint with a static target), and for the
common-random-number properties the planner relies on.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.estimator import expected_entropy, expected_entropy_reference
from agents.filter import entropy, predict, random_walk_kernel, update
from agents.horizon import Draws, PredictedPrior, SensorTrack
from world.footprint import points_in_footprint
from world.sensors import BearingSensor

SENSOR = BearingSensor()
NORTH = math.pi / 2


# --- helpers -----------------------------------------------------------------------------------

def _reference_samples(grid, kernel, prior, tracks, seed: int, samples: int) -> np.ndarray:
    """Single-sample reference estimates (samples, C, T), for a mean and its standard error."""
    rng = np.random.default_rng(seed)
    return np.array([expected_entropy_reference(grid, prior, kernel, tracks, rng, 1)
                     for _ in range(samples)])


def _null_filter_entropies(grid, kernel, prior, tracks) -> np.ndarray:
    """Entropies (T,) of the deterministic all-∅ filter on the full ``grid`` (one candidate)."""
    b = prior / prior.sum()
    out = []
    for t in range(tracks[0].steps):
        if t > 0:
            b = predict(b, kernel)
        liks = [tr.sensor.likelihood(np.nan, tr.poses[0, t], tr.corners[0, t],
                                     grid.points).reshape(grid.shape) for tr in tracks]
        b, _ = update(b, liks)
        out.append(float(entropy(b, grid.cell_area)))
    return np.array(out)


CANDIDATES = np.array([[0.0, 0.0, 0.0], [0.2, 0.2, 0.2], [-0.2, 0.0, 0.1]])


# --- agreement with the reference ----------------------------------------------------------------

@pytest.mark.parametrize(
    ("second", "centre"),
    [(None, (100.0, 110.0)), ((130.0, 70.0, NORTH), (115.0, 110.0))],
    ids=["one-sensor", "two-sensors"],
)
@pytest.mark.slow
def test_fast_estimator_agrees_with_reference(second, centre, blob, make_track, paper_grid,
                                              paper_kernel):
    """The stratified estimator equals the plain Monte-Carlo definition within 4 SE + 0.02."""
    prior = blob(*centre, 15.0)
    steps = CANDIDATES.shape[1]
    tracks = [make_track(SENSOR, (100.0, 60.0, NORTH), CANDIDATES)]
    if second is not None:
        tracks.append(make_track(SENSOR, second, np.zeros((1, steps))))
    pp = PredictedPrior.build(paper_grid, prior, paper_kernel, steps)
    fast = expected_entropy(pp, tracks, Draws.draw(np.random.default_rng(11), steps, 400,
                                                   len(tracks)))
    ref = _reference_samples(paper_grid, paper_kernel, prior, tracks, seed=12, samples=500)
    mean = ref.mean(axis=0)
    se = ref.std(axis=0, ddof=1) / math.sqrt(ref.shape[0])
    assert fast.shape == (len(CANDIDATES), steps)
    assert np.all(np.isfinite(fast))
    np.testing.assert_array_less(np.abs(fast - mean), 4.0 * se + 0.02)


# --- exact branches ------------------------------------------------------------------------------

def test_no_mass_in_footprints_gives_no_observation_entropies(blob, make_track, paper_grid,
                                                              paper_kernel):
    """With no belief mass in any footprint the result is prior.entropies() (the ∅ filter)."""
    prior = blob(30.0, 170.0, 6.0)                  # > 12 std from every footprint
    steps = 4
    controls = np.array([[0.0] * steps, [0.2] * steps, [-0.1, 0.1, -0.1, 0.1]])
    track = make_track(SENSOR, (150.0, 40.0, NORTH), controls)
    pp = PredictedPrior.build(paper_grid, prior, paper_kernel, steps)
    out = expected_entropy(pp, [track], Draws.draw(np.random.default_rng(0), steps, 16, 1))
    np.testing.assert_allclose(out, np.broadcast_to(pp.entropies(), out.shape), rtol=0,
                               atol=1e-9)
    for c in range(len(controls)):
        single = SensorTrack(SENSOR, track.poses[c:c + 1], track.corners[c:c + 1])
        null = _null_filter_entropies(paper_grid, paper_kernel, prior, [single])
        np.testing.assert_allclose(out[c], null, rtol=0, atol=1e-9)


def test_certain_miss_gives_deterministic_null_filter(blob, make_track, paper_grid,
                                                      paper_kernel):
    """With P_miss = 1 - 1e-13 over the mass the estimate is the ∅-filtered entropy (1e-9)."""
    sensor = BearingSensor(p_miss=1.0 - 1e-13)
    prior = blob(100.0, 100.0, 12.0)
    steps = 4
    for controls in ([0.0] * steps, [0.2, -0.2, 0.2, 0.0]):
        track = make_track(sensor, (100.0, 60.0, NORTH), [controls])
        pp = PredictedPrior.build(paper_grid, prior, paper_kernel, steps)
        out = expected_entropy(pp, [track], Draws.draw(np.random.default_rng(1), steps, 8, 1))
        null = _null_filter_entropies(paper_grid, paper_kernel, prior, [track])
        np.testing.assert_allclose(out[0], null, rtol=0, atol=1e-9)


@pytest.mark.parametrize("p_miss", [0.999, 0.5, 0.1], ids=["pmiss-0.999", "pmiss-0.5",
                                                          "pmiss-0.1"])
@pytest.mark.parametrize("n_sensors", [1, 2], ids=["one-sensor", "two-sensors"])
def test_point_mass_in_footprint_is_exact(p_miss, n_sensors, make_track, paper_grid):
    """Static target, mass 0.3 on one cell seen at every step and 0.7 far away: the expected
    entropy is alpha_t H(∅ belief) + (1 - alpha_t) log A exactly, alpha_t = P(∅ through t)."""
    grid = paper_grid
    sensor = BearingSensor(p_miss=p_miss)
    kernel = random_walk_kernel(0.0, grid.cell)
    steps = 3
    poses = [(100.0, 40.0, NORTH), (110.0, 40.0, NORTH)][:n_sensors]
    tracks = [make_track(sensor, p, np.zeros((1, steps))) for p in poses]
    prior = np.zeros(grid.shape)
    iy, ix = grid.cell_of(np.array([102.5, 62.5]))
    prior[iy, ix] = 0.3
    prior[30:40, 0:8] = 0.7 / 80.0                    # x < 40 m, y > 150 m
    for tr in tracks:                                  # the set-up the closed form assumes
        for t in range(steps):
            inside = points_in_footprint(tr.corners[0, t], grid.points).reshape(grid.shape)
            assert inside[iy, ix]
            assert not np.any(inside[30:40, 0:8])
    pp = PredictedPrior.build(grid, prior, kernel, steps)
    out = expected_entropy(pp, tracks, Draws.draw(np.random.default_rng(2), steps, 8,
                                                  n_sensors))
    expected = []
    for t in range(steps):
        a_null = 0.3 * p_miss ** (n_sensors * (t + 1))
        alpha = a_null + 0.7
        belief = np.array([a_null, *np.full(80, 0.7 / 80.0)]) / alpha
        h_null = float(-(belief * np.log(belief)).sum() + math.log(grid.cell_area))
        expected.append(alpha * h_null + (1.0 - alpha) * math.log(grid.cell_area))
    np.testing.assert_allclose(out[0], expected, rtol=0, atol=1e-9)


# --- common random numbers ---------------------------------------------------------------------

def test_same_draws_give_identical_output(blob, make_track, paper_grid, paper_kernel):
    """The same Draws (or Draws from the same seed) give bit-identical estimates."""
    prior = blob(100.0, 110.0, 15.0)
    tracks = [make_track(SENSOR, (100.0, 60.0, NORTH), CANDIDATES),
              make_track(SENSOR, (130.0, 70.0, NORTH), np.zeros((1, 3)))]
    pp = PredictedPrior.build(paper_grid, prior, paper_kernel, 3)
    draws = Draws.draw(np.random.default_rng(5), 3, 32, 2)
    first = expected_entropy(pp, tracks, draws)
    np.testing.assert_array_equal(expected_entropy(pp, tracks, draws), first)
    again = Draws.draw(np.random.default_rng(5), 3, 32, 2)
    np.testing.assert_array_equal(expected_entropy(pp, tracks, again), first)
    other = expected_entropy(pp, tracks, Draws.draw(np.random.default_rng(6), 3, 32, 2))
    assert not np.array_equal(other, first)


def test_common_random_numbers_reduce_difference_variance(blob, make_track, paper_grid,
                                                          paper_kernel):
    """J(c1) - J(c2) under shared draws varies far less over seeds than J(c1) alone and than
    the difference under independent draws."""
    prior = blob(100.0, 110.0, 15.0)
    pp = PredictedPrior.build(paper_grid, prior, paper_kernel, 3)
    track = make_track(SENSOR, (100.0, 60.0, NORTH), [[0.0, 0.0, 0.0], [0.01, 0.01, 0.01]])
    seeds = 10
    costs = np.array([expected_entropy(pp, [track], Draws.draw(np.random.default_rng(s), 3,
                                                                16, 1)).sum(axis=1)
                      for s in range(2 * seeds)])                        # (2 seeds, 2)
    shared = costs[:seeds, 0] - costs[:seeds, 1]
    independent = costs[:seeds, 0] - costs[seeds:, 1]
    alone = costs[:seeds, 0]
    assert alone.std() > 0
    assert shared.std() < 0.5 * alone.std()
    assert shared.std() < 0.5 * independent.std()


@pytest.mark.parametrize("n_sensors", [1, 2], ids=["one-sensor", "two-sensors"])
def test_candidate_result_independent_of_batch(n_sensors, blob, make_track, paper_grid,
                                                paper_kernel):
    """A candidate's estimate does not depend on which other candidates share its batch."""
    prior = blob(100.0, 110.0, 15.0)
    pp = PredictedPrior.build(paper_grid, prior, paper_kernel, 3)
    batch = np.array([[0.0, 0.0, 0.0], [0.2, 0.2, 0.2], [-0.2, 0.0, 0.1], [0.2, -0.2, 0.2]])
    draws = Draws.draw(np.random.default_rng(3), 3, 32, n_sensors)
    other = [make_track(SENSOR, (130.0, 70.0, NORTH), np.zeros((1, 3)))][:n_sensors - 1]

    def run(controls):
        return expected_entropy(pp, [make_track(SENSOR, (100.0, 60.0, NORTH), controls), *other],
                                draws)

    full = run(batch)
    for i in range(len(batch)):
        np.testing.assert_allclose(run(batch[i:i + 1])[0], full[i], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(run(batch[::-1])[::-1], full, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(run(batch[[2, 0]]), full[[2, 0]], rtol=1e-9, atol=1e-9)


def test_steps_mismatch_is_rejected(blob, make_track, paper_grid, paper_kernel):
    """Tracks with a different number of steps than the predicted prior raise ValueError."""
    pp = PredictedPrior.build(paper_grid, blob(100.0, 110.0, 15.0), paper_kernel, 3)
    track = make_track(SENSOR, (100.0, 60.0, NORTH), np.zeros((1, 4)))
    with pytest.raises(ValueError, match="steps"):
        expected_entropy(pp, [track], Draws.draw(np.random.default_rng(0), 4, 4, 1))


# --- the estimator contract ------------------------------------------------------------------

def test_estimators_are_interchangeable_behind_the_contract(blob, make_track, paper_grid,
                                                            paper_kernel):
    """The three estimators take (prior, tracks, draws) and return (C, T): the stratified one
    equals its NumPy twin to round-off, and the Monte-Carlo definition agrees with both
    within its sampling error."""
    from agents.estimator import MonteCarloEstimator, StratifiedEstimator
    from agents.estimator_numpy import StratifiedNumpyEstimator

    prior = blob(100.0, 110.0, 15.0)
    pp = PredictedPrior.build(paper_grid, prior, paper_kernel, 3)
    track = make_track(SENSOR, (100.0, 60.0, NORTH), CANDIDATES[:1])
    draws = Draws.draw(np.random.default_rng(13), 3, 400, 1)
    fast = StratifiedEstimator()(pp, [track], draws)
    twin = StratifiedNumpyEstimator()(pp, [track], draws)
    np.testing.assert_allclose(fast, twin, rtol=1e-10)
    mc = np.array([MonteCarloEstimator(np.random.default_rng(s), 1)(pp, [track], draws)
                   for s in range(300)])
    se = mc.std(axis=0, ddof=1) / math.sqrt(len(mc))
    assert mc.shape[1:] == fast.shape
    np.testing.assert_array_less(np.abs(fast - mc.mean(axis=0)), 4.0 * se + 0.02)


def test_planner_takes_its_estimator_as_a_component(blob, paper_grid, paper_kernel, paper_uav,
                                                     paper_world):
    """A planner given the NumPy twin makes the decision the compiled one makes."""
    from agents.estimator_numpy import StratifiedNumpyEstimator
    from agents.planner import RecedingHorizonPlanner
    from world.scenario import PlannerParams

    params = PlannerParams(budget=12, samples=8)

    def make(estimator):
        return RecedingHorizonPlanner(paper_grid, paper_kernel, SENSOR, None, paper_uav,
                                      paper_world, params, estimator=estimator)

    belief = blob(100.0, 110.0, 15.0)
    pose = np.array([100.0, 60.0, NORTH])
    fast = make(None).plan(belief, pose, 0, "individual", [], np.random.default_rng(4))
    twin = make(StratifiedNumpyEstimator()).plan(belief, pose, 0, "individual", [],
                                                 np.random.default_rng(4))
    np.testing.assert_array_equal(fast.controls, twin.controls)
    assert fast.objective == pytest.approx(twin.objective, rel=1e-10)
