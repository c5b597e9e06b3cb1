"""The street-constrained transition (Eq. 28 on streets): the filter's prediction against its
transition matrix, the compiled kernels against NumPy, the planner's estimator against its
NumPy oracle (to round-off) and against the Monte-Carlo definition (statistically), and the
sampled walk against the transition it samples."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents import kernels
from agents.estimator import expected_entropy, expected_entropy_reference, road_step
from agents.estimator_numpy import build_prior_numpy, expected_entropy_numpy
from agents.filter import (
    GridFilter,
    RoadWalk,
    RoadWeights,
    entropy,
    predict,
    random_walk_kernel,
    update,
)
from agents.grid import Grid
from agents.horizon import Draws, PredictedPrior, SensorTrack
from world.sensors import BearingSensor, RangeSensor

NORTH = math.pi / 2
BEARING = BearingSensor()
RANGE = RangeSensor()


def _streets(grid: Grid, xs_streets=(100.0,), ys_streets=(110.0,), half=6.0) -> np.ndarray:
    """Street fraction (ny, nx) of crossing streets (x = const and y = const lines, half-width
    ``half`` [m]), on 4 x 4 points per cell (fractions at the edges)."""
    offs = ((np.arange(4) + 0.5) / 4 - 0.5) * grid.cell
    px = (grid.xs[:, None] + offs).ravel()
    py = (grid.ys[:, None] + offs).ravel()
    on = np.zeros((py.size, px.size), bool)
    for x in xs_streets:
        on |= np.abs(px[None, :] - x) <= half
    for y in ys_streets:
        on |= np.abs(py[:, None] - y) <= half
    return on.reshape(grid.ny, 4, grid.nx, 4).mean(axis=(1, 3))


def _transition_matrix(mask: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """T[s, d] = m_d w[dy] w[dx] / sum over the kernel's offsets (reflected at the borders),
    written out cell by cell: the definition the prediction must equal."""
    ny, nx = mask.shape
    r = kernel.size // 2

    def refl(i, n):
        i %= 2 * n
        return 2 * n - 1 - i if i >= n else i

    out = np.zeros((ny * nx, ny * nx))
    for sy in range(ny):
        for sx in range(nx):
            row = np.zeros(ny * nx)
            for a in range(-r, r + 1):
                for b in range(-r, r + 1):
                    d = refl(sy + a, ny) * nx + refl(sx + b, nx)
                    row[d] += kernel[a + r] * kernel[b + r] * mask.flat[d]
            if row.sum() > 0:
                out[sy * nx + sx] = row / row.sum()
    return out


def test_road_prediction_is_the_street_transition_matrix():
    """predict with RoadWeights equals sum_s b_s T(d | s) with T the walk's step conditioned
    on landing on a street, and conserves the mass of a belief on the streets."""
    grid = Grid(nx=11, ny=9, cell=5.0)
    mask = _streets(grid, (27.0,), (20.0,), half=4.0)
    kernel = random_walk_kernel(30.0, grid.cell)
    road = RoadWeights.build(mask, kernel)
    rng = np.random.default_rng(1)
    b = rng.random(grid.shape) * (mask > 0)
    b /= b.sum()
    want = (b.ravel() @ _transition_matrix(mask, kernel)).reshape(grid.shape)
    got = predict(b, kernel, road)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-17)
    assert got.sum() == pytest.approx(1.0, abs=1e-13)
    assert np.all(got[mask == 0] == 0.0)


def test_compiled_road_prediction_is_numpy_bit_for_bit(paper_grid, paper_kernel):
    """kernels.predict_road equals the NumPy prediction with the same weights exactly."""
    mask = _streets(paper_grid)
    road = RoadWeights.build(mask, paper_kernel)
    rng = np.random.default_rng(2)
    b = rng.random(paper_grid.shape) * mask
    b /= b.sum()
    np.testing.assert_array_equal(
        kernels.predict_road(b, np.ascontiguousarray(paper_kernel), *road.arrays()),
        predict(b, paper_kernel, road))


@pytest.mark.parametrize("q", [10.0, 200.0], ids=["paper", "wide"])
def test_road_filter_step_matches_numpy(q, paper_grid):
    """GridFilter with a RoadWalk: the fused compiled step equals NumPy predict + update +
    entropy to round-off, and the belief stays on the streets."""
    mask = _streets(paper_grid)
    rng = np.random.default_rng(6)
    prior = rng.random(paper_grid.shape) ** 4
    lik = rng.random(paper_grid.shape)
    a = GridFilter(paper_grid, RoadWalk(q, mask), prior)
    start = (prior * mask) / (prior * mask).sum()
    np.testing.assert_allclose(a.belief, start, rtol=1e-14)
    h = a.step(lik)
    post, _ = update(predict(start, a.kernel, a.road), [lik])
    np.testing.assert_allclose(a.belief, post, rtol=1e-12, atol=1e-300)
    assert h == pytest.approx(float(entropy(post, paper_grid.cell_area)), rel=1e-12)
    assert np.all(a.belief[mask == 0] == 0.0)
    a.predict()
    assert a.belief.sum() == pytest.approx(1.0, abs=1e-12)
    assert np.all(a.belief[mask == 0] == 0.0)


def test_road_walk_rejects_a_mask_without_streets(paper_grid):
    with pytest.raises(ValueError, match="no street"):
        GridFilter(paper_grid, RoadWalk(10.0, np.zeros(paper_grid.shape)))
    with pytest.raises(ValueError, match="not the grid's"):
        GridFilter(paper_grid, RoadWalk(10.0, np.ones((3, 3))))


PRIORS = {"tracking": lambda blob: blob(100.0, 110.0, 15.0),
          "search": lambda blob: np.ones((40, 40)),
          "edge": lambda blob: blob(100.0, 190.0, 12.0)}


def _on_streets(prior: np.ndarray, mask: np.ndarray) -> np.ndarray:
    b = prior * mask
    return b / b.sum()


@pytest.mark.parametrize("name", sorted(PRIORS))
def test_road_build_prior_matches_numpy(name, blob, paper_grid, paper_kernel):
    """The compiled predicted prior on streets: beliefs bit for bit, tables to round-off."""
    mask = _streets(paper_grid)
    road = RoadWeights.build(mask, paper_kernel)
    prior = _on_streets(PRIORS[name](blob), mask)
    fast = PredictedPrior.build(paper_grid, prior, paper_kernel, 5, road=road)
    ref = build_prior_numpy(paper_grid, prior, paper_kernel, 5, road=road)
    assert (fast.rows, fast.cols) == (ref.rows, ref.cols)
    np.testing.assert_array_equal(fast.commons, ref.commons)
    np.testing.assert_allclose(fast.tables, ref.tables, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(fast.commons.sum(axis=(1, 2)), 1.0, atol=1e-12)
    off = fast.commons[:, fast.road_crop.post == 0]
    assert np.all(off == 0.0)


CASES = {
    # name: (prior, own pose, teammates' poses, sensor, horizon N)
    "track-1-bearing-N3": ("tracking", (100.0, 60.0, NORTH), [], BEARING, 3),
    "track-2-bearing-N3": ("tracking", (100.0, 60.0, NORTH), [(130.0, 70.0, NORTH)], BEARING, 3),
    "search-1-bearing-N2": ("search", (100.0, 60.0, NORTH), [], BEARING, 2),
    "edge-1-range-N4": ("edge", (90.0, 150.0, NORTH), [], RANGE, 4),
    "track-1-bearing-N8": ("tracking", (100.0, 40.0, NORTH), [], BEARING, 8),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_road_estimator_kernel_matches_numpy(case, blob, make_track, paper_grid,
                                             paper_kernel):
    """On streets, each candidate's expected entropies (Eq. 3, 14-15) from the compiled
    estimator equal the NumPy oracle's on the same draws to 1e-10 (the sampled targets walk
    the street transition in both)."""
    prior_name, pose, mates, sensor, horizon = CASES[case]
    steps = horizon + 1
    mask = _streets(paper_grid)
    road = RoadWeights.build(mask, paper_kernel)
    pp = PredictedPrior.build(paper_grid, _on_streets(PRIORS[prior_name](blob), mask),
                              paper_kernel, steps, road=road)
    rng = np.random.default_rng(len(case))
    cands = rng.uniform(-0.2, 0.2, (5, steps))
    cands[0] = 0.0
    own = make_track(sensor, pose, cands)
    others = [make_track(sensor, p, np.zeros((1, steps))) for p in mates]
    draws = Draws.draw(np.random.default_rng(7), steps, 6, 1 + len(others))
    fast = expected_entropy(pp, [own, *others], draws)
    free = expected_entropy(PredictedPrior.build(paper_grid, pp.belief, paper_kernel, steps),
                            [own, *others], draws)
    assert not np.allclose(fast[:, 1:], free[:, 1:], rtol=1e-6)   # the streets matter
    for c in range(len(cands)):
        one = SensorTrack(sensor, own.poses[c:c + 1], own.corners[c:c + 1])
        ref = expected_entropy_numpy(pp, [one, *others], draws)[0]
        np.testing.assert_allclose(fast[c], ref, rtol=1e-10, atol=1e-10)


@pytest.mark.slow
def test_road_estimator_agrees_with_reference(blob, make_track, paper_grid, paper_kernel):
    """On streets, the stratified estimator equals the plain Monte-Carlo definition (the
    belief predicted on the streets, the target walking them) within 4 SE + 0.02."""
    mask = _streets(paper_grid)
    kernel = random_walk_kernel(40.0, paper_grid.cell)
    road = RoadWeights.build(mask, kernel)
    prior = _on_streets(blob(100.0, 105.0, 15.0), mask)
    controls = np.array([[0.0, 0.0, 0.0], [0.2, 0.2, 0.2], [-0.2, 0.0, 0.1]])
    steps = controls.shape[1]
    tracks = [make_track(BEARING, (100.0, 60.0, NORTH), controls)]
    pp = PredictedPrior.build(paper_grid, prior, kernel, steps, road=road)
    fast = expected_entropy(pp, tracks, Draws.draw(np.random.default_rng(11), steps, 400, 1))
    rng = np.random.default_rng(12)
    ref = np.array([expected_entropy_reference(paper_grid, prior, kernel, tracks, rng, 1,
                                               road=road) for _ in range(400)])
    mean = ref.mean(axis=0)
    se = ref.std(axis=0, ddof=1) / math.sqrt(ref.shape[0])
    assert np.all(np.isfinite(fast))
    np.testing.assert_array_less(np.abs(fast - mean), 4.0 * se + 0.02)


@pytest.mark.slow
def test_road_step_samples_the_street_transition():
    """The sampled walk's cell-to-cell frequencies match T(d | s) within 4 sigma, the
    targets land inside their cells uniformly, and the compiled step is the Python one."""
    grid = Grid(nx=9, ny=9, cell=5.0)
    mask = _streets(grid, (22.5,), (12.0,), half=4.0)
    kernel = random_walk_kernel(30.0, grid.cell)
    post = np.ascontiguousarray(mask)
    rng = np.random.default_rng(5)
    src = (21.3, 11.1)                          # cell (2, 4)
    s = 2 * grid.nx + 4
    want = _transition_matrix(mask, kernel)[s]
    n = 20000
    z = rng.standard_normal((n, 2))
    counts = np.zeros(grid.nx * grid.ny)
    within = []
    for k in range(n):
        x, y = road_step(src[0], src[1], z[k, 0], z[k, 1], post, kernel, 0.0, 0.0, grid.cell)
        if k < 200:
            kx, ky = kernels._road_step(src[0], src[1], z[k, 0], z[k, 1], post, kernel, 0.0,
                                        0.0, grid.cell)
            assert (kx, ky) == pytest.approx((x, y), abs=1e-12)
        ix, iy = int(x // grid.cell), int(y // grid.cell)
        counts[iy * grid.nx + ix] += 1
        within.append((x / grid.cell - ix, y / grid.cell - iy))
    sd = np.sqrt(n * want * (1 - want))
    assert np.all(np.abs(counts - n * want) <= 4 * sd + 1e-9)
    assert np.all(counts[want == 0] == 0)
    within = np.array(within)
    assert np.abs(within.mean(axis=0) - 0.5).max() < 0.01
