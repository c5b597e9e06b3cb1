"""The compiled kernels (agents/kernels/, a module per role) against their NumPy references,
a section per role module (the reach kernel's is tests/agents/test_terminal.py).

Each kernel is checked on the same inputs as the code it replaces: bit for bit where the
kernel keeps NumPy's order of operations (the prediction, the tracks, the predicted prior's
beliefs), to round-off (1e-10 relative or tighter) elsewhere. The estimator kernel is checked
per candidate against the NumPy stratified estimator, which it reproduces draw for draw, on
tracking and search beliefs, one and two sensors, bearing and range, short and long
horizons, near the area's edge and where the product underflows; the Monte-Carlo definition
is checked against both in tests/agents/test_estimator.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents import kernels
from agents.bound import horizon_bound, horizon_bound_numpy
from agents.estimator import expected_entropy
from agents.estimator_numpy import build_prior_numpy, expected_entropy_numpy
from agents.filter import (
    GridFilter,
    cell_likelihood,
    cell_likelihood_box,
    entropy,
    predict,
    random_walk_kernel,
    update,
)
from agents.grid import Grid
from agents.horizon import Draws, PredictedPrior, SensorTrack
from world.footprint import footprint_corners
from world.kinematics import roll_angle, rollout
from world.sensors import BearingSensor, RangeSensor
from world.target import RandomWalk

NORTH = math.pi / 2
BEARING = BearingSensor()
RANGE = RangeSensor(p_miss=0.1, sigma=5.0, altitude=100.0)


# --- elementary functions (numerics.py) ---------------------------------------------------------

def _ulps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(a - b) / np.spacing(np.maximum(np.abs(b), np.finfo(float).tiny))


def test_log_and_exp_within_one_ulp_of_numpy():
    """_log on (1e-300, 1e300) and _exp on [-708, 0] are within 1 ulp of NumPy's; _exp is 0
    where the result would be subnormal."""
    rng = np.random.default_rng(0)
    x = np.exp(rng.uniform(-690.0, 690.0, 20000))
    assert _ulps(np.array([kernels._log(v) for v in x]), np.log(x)).max() <= 1.0
    y = rng.uniform(-708.0, 0.0, 20000)
    assert _ulps(np.array([kernels._exp(v) for v in y]), np.exp(y)).max() <= 1.0
    assert kernels._exp(-709.0) == 0.0 and kernels._exp(0.0) == 1.0


def test_atan2_within_two_ulp_of_numpy():
    """_atan2 agrees with np.arctan2 to 2 ulp of pi in every quadrant and on the axes."""
    rng = np.random.default_rng(1)
    ys, xs = rng.normal(0.0, 100.0, (2, 20000))
    ys[:10] = 0.0
    xs[10:20] = 0.0
    got = np.array([kernels._atan2(a, b) for a, b in zip(ys, xs, strict=True)])
    np.testing.assert_allclose(got, np.arctan2(ys, xs), rtol=0, atol=2 * np.spacing(math.pi))


# --- the filter (filter.py) ---------------------------------------------------------------------

@pytest.mark.parametrize(("shape", "q"), [((40, 40), 10.0), ((7, 5), 80.0), ((1, 9), 10.0),
                                          ((30, 20), 0.0)],
                         ids=["paper", "kernel-wider-than-grid", "one-row", "static"])
def test_predict_is_scipy_bit_for_bit(shape, q):
    """The compiled prediction (Eq. 28) equals scipy's reflecting convolution exactly."""
    rng = np.random.default_rng(2)
    p = rng.random(shape)
    p /= p.sum()
    w = random_walk_kernel(q, 5.0)
    np.testing.assert_array_equal(kernels.predict(p, np.ascontiguousarray(w)), predict(p, w))


@given(st.integers(0, 2**32 - 1), st.integers(1, 30), st.integers(1, 30))
@settings(max_examples=40, deadline=None)
def test_predict_box_equals_full_prediction(seed, ny, nx):
    """Predicting only the box that holds the mass gives the full prediction on the dilated
    box and nothing elsewhere (the support tracking of the branch beliefs)."""
    rng = np.random.default_rng(seed)
    r0, r1 = sorted(rng.integers(0, ny + 1, 2))
    c0, c1 = sorted(rng.integers(0, nx + 1, 2))
    src = np.zeros((ny, nx))
    src[r0:r1, c0:c1] = rng.random((r1 - r0, c1 - c0))
    w = np.ascontiguousarray(random_walk_kernel(40.0, 5.0))
    full = predict(src, w)
    dst, tmp = np.full((ny, nx), np.nan), np.zeros((ny, nx))
    box = kernels._predict_box(src, dst, tmp, np.zeros(nx + w.size + 2), r0, r1, c0, c1, ny,
                               nx, w)
    R0, R1, C0, C1 = box
    np.testing.assert_allclose(dst[R0:R1, C0:C1], full[R0:R1, C0:C1], rtol=1e-13, atol=1e-300)
    outside = np.ones((ny, nx), bool)
    outside[R0:R1, C0:C1] = False
    assert np.all(full[outside] == 0.0)


def test_entropy_matches_numpy():
    """entropy (Eq. 1) agrees with the NumPy function."""
    rng = np.random.default_rng(3)
    p = rng.random((50, 60))
    p /= p.sum()
    assert kernels.entropy(p, math.log(25.0)) == pytest.approx(float(entropy(p, 25.0)),
                                                               rel=1e-13)


@pytest.mark.parametrize("q", [10.0, 200.0, 0.0], ids=["paper", "wide", "static"])
def test_fused_filter_step_matches_numpy(q):
    """GridFilter.step (predict, update, entropy in one compiled pass) equals the NumPy
    predict + update + entropy to round-off; an underflowing product falls back to them."""
    grid = Grid(nx=45, ny=38, cell=5.0)
    rng = np.random.default_rng(6)
    prior = rng.random(grid.shape) ** 4
    lik = rng.random(grid.shape)
    a = GridFilter(grid, RandomWalk(q), prior)
    h = a.step(lik)
    post, _ = update(predict(prior / prior.sum(), a.kernel), [lik])
    np.testing.assert_allclose(a.belief, post, rtol=1e-12, atol=1e-300)
    assert h == pytest.approx(float(entropy(post, grid.cell_area)), rel=1e-12)
    tiny = GridFilter(grid, RandomWalk(q), prior)
    h = tiny.step(np.full(grid.shape, 1e-300) * lik)      # the product underflows
    post, _ = update(predict(prior / prior.sum(), a.kernel), [np.full(grid.shape, 1e-300) * lik])
    np.testing.assert_allclose(tiny.belief, post, rtol=1e-12)
    assert h == pytest.approx(float(entropy(post, grid.cell_area)), rel=1e-12)


@pytest.mark.parametrize("sensor", [BEARING, RANGE], ids=["bearing", "range"])
@pytest.mark.parametrize("z", [math.nan, "detect"], ids=["null", "detection"])
def test_cell_likelihood_box_matches_numpy(sensor, z, blob):
    """The compiled cell-averaged likelihood (Eq. 29) equals cell_likelihood on its box and
    the constant outside it; the grid filter fuses it to the same posterior."""
    grid = Grid(nx=60, ny=60, cell=5.0)
    pose = np.array([151.3, 148.7, 0.4])
    corners = footprint_corners(pose, 0.1, 100.0, math.pi / 4)
    if z == "detect":
        z = float(sensor.measurement(pose, np.array([[160.0, 150.0]]))[0]) + 0.01
    box = cell_likelihood_box(sensor, z, pose, corners, grid)
    ref = cell_likelihood(sensor, z, pose, corners, grid)
    np.testing.assert_allclose(box.dense(grid), ref, rtol=1e-12, atol=1e-300)
    prior = blob(150.0, 150.0, 30.0, grid)
    a = GridFilter(grid, RandomWalk(10.0), prior)
    b = GridFilter(grid, RandomWalk(10.0), prior)
    a.update_boxes([box])
    b.update(ref)
    np.testing.assert_allclose(a.belief, b.belief, rtol=1e-11, atol=1e-300)


def test_update_boxes_is_dense_update_bit_for_bit(blob):
    """Box likelihoods multiply in the same order as the dense ones: the same posterior, bit
    for bit, for several ∅ and detections; a collapse goes to the dense path."""
    grid = Grid(nx=60, ny=60, cell=5.0)
    prior = blob(150.0, 150.0, 40.0, grid)
    boxes = []
    for x, z in ((140.0, math.nan), (170.0, 0.3), (150.0, math.nan)):
        pose = np.array([x, 140.0, 1.0])
        boxes.append(cell_likelihood_box(BEARING, z, pose,
                                         footprint_corners(pose, 0.0, 100.0, math.pi / 4), grid))
    a = GridFilter(grid, RandomWalk(10.0), prior)
    b = GridFilter(grid, RandomWalk(10.0), prior)
    assert not a.update_boxes(boxes)
    b.update(*[bx.dense(grid) for bx in boxes])
    np.testing.assert_array_equal(a.belief, b.belief)
    far = np.array([20.0, 20.0, 0.0])          # a detection where the belief has no mass
    gone = cell_likelihood_box(BEARING, 0.1, far, footprint_corners(far, 0.0, 30.0, 0.5), grid)
    tight = GridFilter(grid, RandomWalk(10.0), blob(250.0, 250.0, 3.0, grid))
    assert tight.update_boxes([gone])
    np.testing.assert_allclose(tight.belief.sum(), 1.0)


# --- kinematics (kinematics.py) -----------------------------------------------------------------

def test_track_is_numpy_rollout_bit_for_bit(paper_uav, paper_world):
    """Poses (Eq. 24) and rolled footprints (Eq. 25) equal the NumPy rollout exactly."""
    uav, world = paper_uav, paper_world
    rng = np.random.default_rng(5)
    pose = np.array([123.4, 567.8, 3.1])
    controls = rng.uniform(-0.3, 0.3, (40, 9))
    poses, corners = kernels.track(pose, controls, uav.speed, world.dt, uav.max_turn_rate,
                                   world.gravity, uav.altitude, uav.fov)
    u = np.clip(controls, -uav.max_turn_rate, uav.max_turn_rate)
    later = rollout(pose, u[:, :-1], uav.speed, world.dt, uav.max_turn_rate)
    ref = np.concatenate([np.broadcast_to(pose, (40, 1, 3)), later], axis=1)
    np.testing.assert_array_equal(poses, ref)
    np.testing.assert_array_equal(corners, footprint_corners(
        ref, roll_angle(u, uav.speed, world.gravity), uav.altitude, uav.fov))


def test_nearest_max_cell_matches_numpy_selection():
    """Among the cells within 1e-9 of the maximum, the nearest (first among equals)."""
    grid = Grid(nx=30, ny=20, cell=5.0)
    field = np.full(grid.shape, 1.0)
    field[5, 7] = field[15, 25] = 2.0
    for px, py in ((0.0, 0.0), (140.0, 90.0), (80.0, 60.0)):
        flat = field.ravel()
        top = np.flatnonzero(flat >= flat.max() * (1 - 1e-9))
        d2 = ((grid.points[top] - [px, py]) ** 2).sum(axis=1)
        ref = grid.points[top[int(np.argmin(d2))]]
        got = kernels.nearest_max_cell(field, px, py, grid.xs, grid.ys, 1e-9)
        np.testing.assert_array_equal(got, ref)


# --- the predicted prior and the estimator (prior.py, estimator.py, branches.py) ----------------

# name: prior on the grid, from the ``blob`` fixture and the grid (``paper_grid``)
PRIORS = {"tracking": lambda blob, grid: blob(100.0, 110.0, 15.0),
          "search": lambda blob, grid: np.full(grid.shape, 1.0 / (grid.nx * grid.ny)),
          "edge": lambda blob, grid: blob(10.0, 190.0, 12.0)}


@pytest.mark.parametrize("name", sorted(PRIORS))
def test_build_prior_matches_numpy(name, blob, paper_grid, paper_kernel):
    """The compiled predicted prior: beliefs bit for bit, tables and sums to round-off."""
    prior = PRIORS[name](blob, paper_grid)
    fast = PredictedPrior.build(paper_grid, prior, paper_kernel, 5)
    ref = build_prior_numpy(paper_grid, prior, paper_kernel, 5)
    assert (fast.rows, fast.cols) == (ref.rows, ref.cols)
    np.testing.assert_array_equal(fast.commons, ref.commons)
    np.testing.assert_allclose(fast.whole, ref.whole, rtol=1e-13)
    np.testing.assert_allclose(fast.tables, ref.tables, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(fast.mass_tables, ref.mass_tables, rtol=1e-12, atol=1e-15)
    assert fast.max_box_mass(2, 9, 9) == pytest.approx(ref.max_box_mass(2, 9, 9), rel=1e-12)


def _candidates(steps: int, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    c = rng.uniform(-0.2, 0.2, (n, steps))
    c[0] = 0.0
    return c


ESTIMATOR_CASES = {
    # name: (prior, own pose, teammates' poses, sensor, horizon N)
    "track-1-bearing-N3": ("tracking", (100.0, 60.0, NORTH), [], BEARING, 3),
    "track-2-bearing-N3": ("tracking", (100.0, 60.0, NORTH), [(130.0, 70.0, NORTH)], BEARING, 3),
    "track-3-bearing-N2": ("tracking", (100.0, 60.0, NORTH),
                           [(130.0, 70.0, NORTH), (80.0, 80.0, 0.0)], BEARING, 2),
    "search-1-bearing-N1": ("search", (100.0, 60.0, NORTH), [], BEARING, 1),
    "edge-1-bearing-N4": ("edge", (30.0, 150.0, NORTH), [], BEARING, 4),
    "track-1-range-N3": ("tracking", (100.0, 60.0, NORTH), [], RANGE, 3),
    "track-2-mixed-N3": ("tracking", (100.0, 60.0, NORTH), [(130.0, 70.0, NORTH)], "mixed", 3),
    "track-1-bearing-N8": ("tracking", (100.0, 40.0, NORTH), [], BEARING, 8),
}


@pytest.mark.parametrize("case", sorted(ESTIMATOR_CASES))
def test_estimator_kernel_matches_numpy_per_candidate(case, blob, make_track, paper_grid,
                                                        paper_kernel):
    """Each candidate's expected entropies (Eq. 3, 14-15) equal the NumPy stratified
    estimator's on the same draws to 1e-10 relative."""
    prior_name, pose, mates, sensor, horizon = ESTIMATOR_CASES[case]
    steps = horizon + 1
    own_sensor = BEARING if sensor == "mixed" else sensor
    mate_sensor = RANGE if sensor == "mixed" else sensor
    pp = PredictedPrior.build(paper_grid, PRIORS[prior_name](blob, paper_grid), paper_kernel,
                              steps)
    cands = _candidates(steps, 6, seed=len(case))
    own = make_track(own_sensor, pose, cands)
    others = [make_track(mate_sensor, p, np.zeros((1, steps))) for p in mates]
    draws = Draws.draw(np.random.default_rng(7), steps, 6, 1 + len(others))
    fast = expected_entropy(pp, [own, *others], draws)
    assert fast.shape == (len(cands), steps)
    for c in range(len(cands)):
        one = SensorTrack(own_sensor, own.poses[c:c + 1], own.corners[c:c + 1])
        ref = expected_entropy_numpy(pp, [one, *others], draws)[0]
        np.testing.assert_allclose(fast[c], ref, rtol=1e-10, atol=1e-10)


def test_estimator_kernel_candidate_is_independent_of_its_batch(blob, make_track, paper_grid,
                                                                 paper_kernel):
    """A candidate's estimate is the same bit for bit whatever batch it is evaluated in (the
    planner evaluates ahead of time and memoises on this)."""
    pp = PredictedPrior.build(paper_grid, blob(100.0, 110.0, 15.0), paper_kernel, 4)
    cands = _candidates(4, 8, seed=3)
    draws = Draws.draw(np.random.default_rng(8), 4, 4, 1)
    full = expected_entropy(pp, [make_track(BEARING, (100.0, 60.0, NORTH), cands)], draws)
    for idx in ([3], [5, 1], list(range(7, -1, -1))):
        part = expected_entropy(pp, [make_track(BEARING, (100.0, 60.0, NORTH), cands[idx])],
                                draws)
        np.testing.assert_array_equal(part, full[idx])


@pytest.mark.parametrize("offset", [8.0, 40.0], ids=["underflow", "collapse"])
def test_estimator_kernel_log_space_path_matches_numpy(offset, make_track, paper_grid):
    """A point-mass belief observed with every bearing ``offset`` noise std off: at 8 sigma
    the products are tiny but representable; at 40 sigma the likelihood of the only cell
    with mass underflows to zero, so the update goes to log space and, with nothing left,
    restarts from the uniform prior times the likelihoods (agents.filter.update) — the
    kernel takes the same paths."""
    prior = np.zeros(paper_grid.shape)
    prior[20, 20] = 1.0
    pp = PredictedPrior.build(paper_grid, prior, random_walk_kernel(0.0, paper_grid.cell), 3)
    track = make_track(BearingSensor(p_miss=0.0, sigma=0.01), (102.0, 60.0, NORTH),
                       np.zeros((1, 3)))
    base = Draws.draw(np.random.default_rng(9), 3, 4, 1)
    draws = Draws(cell=base.cell, first=base.first, det=base.det,
                  noise=np.full_like(base.noise, offset), walk=base.walk, jitter=base.jitter)
    fast = expected_entropy(pp, [track], draws)
    ref = expected_entropy_numpy(pp, [track], draws)
    assert np.all(np.isfinite(fast))
    np.testing.assert_allclose(fast, ref, rtol=1e-10, atol=1e-10)


# --- the horizon bound (bound.py) ---------------------------------------------------------------

@pytest.mark.parametrize(("other_x", "prior_name"),
                         [(120.0, "tracking"), (150.0, "tracking"), (190.0, "tracking"),
                          (110.0, "search"), (60.0, "edge")],
                         ids=["overlap-20m", "overlap-50m", "disjoint", "search", "edge"])
def test_horizon_bound_kernel_matches_numpy(other_x, prior_name, blob, make_track, paper_grid,
                                            paper_kernel):
    """The compiled bound (Eq. 21-23) equals the NumPy one (FFT on the nodes) to 1e-10,
    against one region for all candidates and against one region per candidate."""
    pp = PredictedPrior.build(paper_grid, PRIORS[prior_name](blob, paper_grid), paper_kernel, 4)
    own = make_track(BEARING, (100.0, 60.0, NORTH), _candidates(4, 5, seed=1))
    other = make_track(BEARING, (other_x, 70.0, NORTH), np.zeros((1, 4)))
    np.testing.assert_allclose(horizon_bound(pp, own, other.corners),
                               horizon_bound_numpy(pp, own, other.corners),
                               rtol=1e-10, atol=1e-12)
    per_cand = own.corners + np.array([other_x - 100.0, 10.0])
    np.testing.assert_allclose(horizon_bound(pp, own, per_cand),
                               horizon_bound_numpy(pp, own, per_cand), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize(("other_x", "prior_name"),
                         [(120.0, "tracking"), (190.0, "tracking"), (110.0, "search"),
                          (60.0, "edge")],
                         ids=["overlap-20m", "disjoint", "search", "edge"])
def test_horizon_bound_range_kernel_matches_numpy(other_x, prior_name, blob, make_track,
                                                  paper_grid, paper_kernel):
    """A range sensor's compiled bound (the exact bound on its footprint's cells,
    kernels.horizon_bound_range) equals the NumPy path's (_bound_exact) to 1e-10, against
    one region for all candidates and one per candidate, with a bearing or a range teammate
    (only its footprint enters)."""
    pp = PredictedPrior.build(paper_grid, PRIORS[prior_name](blob, paper_grid), paper_kernel, 4)
    own = make_track(RANGE, (100.0, 60.0, NORTH), _candidates(4, 4, seed=2))
    for mate in (BEARING, RANGE):
        other = make_track(mate, (other_x, 70.0, NORTH), np.zeros((1, 4)))
        fast = horizon_bound(pp, own, other.corners)
        assert np.all(np.isfinite(fast)) and np.all(fast >= 0)
        np.testing.assert_allclose(fast, horizon_bound_numpy(pp, own, other.corners),
                                   rtol=1e-10, atol=1e-12)
    per_cand = own.corners + np.array([other_x - 100.0, 10.0])
    np.testing.assert_allclose(horizon_bound(pp, own, per_cand),
                               horizon_bound_numpy(pp, own, per_cand), rtol=1e-10, atol=1e-12)


# --- compilation (compile.py) -------------------------------------------------------------------

def test_warm_up_groups_name_each_compiled_kernel_once():
    """The compilation groups share the kernels out without overlap and name every compiled
    kernel the agents call, but the filter step (compiled on its first use) and plogp_sum
    (compiled inside entropy)."""
    from agents.kernels.compile import _GROUPS

    names = [n for g in _GROUPS for n in g]
    assert len(names) == len(set(names))
    jitted = {n for n in kernels.__all__ if hasattr(getattr(kernels, n), "py_func")}
    assert set(names) == (jitted | {"horizon_entropy"}) - {"predict_update_entropy", "plogp_sum"}


def test_stale_kernel_caches_are_removed_when_the_sources_change(tmp_path):
    """The package's cached kernels are removed when the digest of its sources changes
    (Numba checks a kernel against its own file only, not the helpers it inlines from
    another), and kept while it does not; other files are left alone."""
    kept = ["world.f-1.py311.nbi", "filter.cpython-311.pyc"]
    cached = ["filter.predict-9.py311.nbi", "numerics._sum-1.py311.1.nbc"]
    for name in kept + cached:
        (tmp_path / name).write_text("x")
    assert kernels.clear_stale_caches(str(tmp_path), "one")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([*kept,
                                                                 "kernels-sources.sha256"])
    (tmp_path / cached[0]).write_text("x")
    assert not kernels.clear_stale_caches(str(tmp_path), "one")
    assert (tmp_path / cached[0]).exists()
    assert kernels.clear_stale_caches(str(tmp_path), "two")
    assert not (tmp_path / cached[0]).exists()


def test_a_warm_stamp_holds_only_for_todays_sources_and_numba(tmp_path, monkeypatch):
    """A group's stamp (which lets a team's processes load the group without the lock) is
    valid only for the sources' digest and the Numba version it was written with; a missing
    stamp is not valid."""
    from agents.kernels import compile as kc

    stamp = str(tmp_path / "kernels-warm-0")
    assert not kc._stamped(stamp)
    kc._stamp(stamp)
    assert kc._stamped(stamp)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kernels-warm-0"]   # no temp left
    monkeypatch.setattr(kc, "_DIGEST", ["other sources"])
    assert not kc._stamped(stamp)
