"""Tests of the grid Bayes filter (agents/filter.py): Eq. 27-29 and the Eq. 1 entropy."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.filter import (
    BeliefCollapseError,
    GridFilter,
    covariance,
    entropy,
    map_cell,
    mass_in,
    mean,
    normalize,
    predict,
    random_walk_kernel,
    uniform_belief,
    update,
)
from agents.grid import Grid
from world.footprint import footprint_corners, points_in_footprint
from world.target import MotionModel, RandomWalk

Q = 10.0      # the paper's random-walk variance [m^2]
CELL = 5.0    # [m]


# --- oracles -----------------------------------------------------------------------------------

def _bayes_oracle(prior: np.ndarray, likelihoods) -> np.ndarray:
    """filterpy's discrete Bayes: normalize(prior * prod(likelihoods))."""
    post = np.array(prior, dtype=float)
    for lik in likelihoods:
        post = post * lik
    return post / post.sum()


def _reflecting_matrix(n: int, kernel: np.ndarray) -> np.ndarray:
    """T[i, j] = P(next = i | now = j) for a 1-D walk whose border reflects half a cell out
    (a step to -1 lands in 0, to n in n-1), built by explicit folding."""
    r = kernel.size // 2
    t = np.zeros((n, n))
    for j in range(n):
        for o in range(-r, r + 1):
            i = j + o
            while i < 0 or i >= n:
                i = -1 - i if i < 0 else 2 * n - 1 - i
            t[i, j] += kernel[o + r]
    return t


def _predict_oracle(p: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    ny, nx = p.shape
    return _reflecting_matrix(ny, kernel) @ p @ _reflecting_matrix(nx, kernel).T


def _moments_oracle(p: np.ndarray, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance by an explicit loop over cells."""
    m = np.zeros(2)
    for iy in range(grid.ny):
        for ix in range(grid.nx):
            m += p[iy, ix] * np.array([grid.xs[ix], grid.ys[iy]])
    c = np.zeros((2, 2))
    for iy in range(grid.ny):
        for ix in range(grid.nx):
            d = np.array([grid.xs[ix], grid.ys[iy]]) - m
            c += p[iy, ix] * np.outer(d, d)
    return m, c


def _entropy_oracle(p: np.ndarray, area: float) -> float:
    total = 0.0
    for v in np.ravel(p):
        if v > 0:
            total -= v * math.log(v / area)
    return total


def _gaussian_belief(grid: Grid, mu, cov) -> np.ndarray:
    d = grid.points - np.asarray(mu, dtype=float)
    q = np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d)
    return normalize(np.exp(-0.5 * q).reshape(grid.shape))


def _random_belief(rng: np.random.Generator, shape) -> np.ndarray:
    return normalize(rng.random(shape) ** 3)


# --- random-walk kernel ------------------------------------------------------------------------

@pytest.mark.parametrize(("q", "cell"), [(10.0, 5.0), (10.0, 1.0), (100.0, 5.0), (250.0, 3.0),
                                         (10.0, 10.0), (1.0, 5.0), (0.5, 2.0), (5.0, 5.0)],
                         ids=["paper-q10-c5", "q10-c1", "q100-c5", "q250-c3",
                              "q10-c10", "q1-c5", "q0.5-c2", "q5-c5"])
def test_kernel_variance_is_exact(q, cell):
    """random_walk_kernel sums to 1, is symmetric and its variance is q / cell^2 exactly."""
    k = random_walk_kernel(q, cell)
    r = k.size // 2
    assert k.size == 2 * r + 1 and r >= 1
    offsets = np.arange(-r, r + 1)
    np.testing.assert_allclose(k.sum(), 1.0, rtol=0, atol=1e-14)
    np.testing.assert_allclose(k, k[::-1], rtol=0, atol=1e-16)
    assert np.all(k > 0)
    np.testing.assert_allclose(k @ offsets, 0.0, rtol=0, atol=1e-14)
    np.testing.assert_allclose(k @ offsets**2, q / cell**2, rtol=1e-12)
    # radius at least three standard deviations, and the shape is Gaussian (log-quadratic)
    assert r >= 3.0 * math.sqrt(q) / cell
    logk = np.log(k)
    curvature = logk[: -2] - 2 * logk[1:-1] + logk[2:]
    np.testing.assert_allclose(curvature, curvature[0], rtol=1e-9)


def test_kernel_zero_q_is_identity_and_negative_rejected():
    """q = 0 gives the one-point kernel and predict is then the identity; q < 0 is refused."""
    k = random_walk_kernel(0.0, CELL)
    np.testing.assert_array_equal(k, [1.0])
    p = _random_belief(np.random.default_rng(0), (7, 9))
    np.testing.assert_array_equal(predict(p, k), p)
    with pytest.raises(ValueError):
        random_walk_kernel(-1.0, CELL)


# --- predict (Eq. 28) --------------------------------------------------------------------------

def test_predict_point_mass_moments():
    """A point mass in the middle predicts to mean = that cell and covariance q I."""
    grid = Grid(41, 41, CELL)
    p = np.zeros(grid.shape)
    p[20, 20] = 1.0
    out = predict(p, random_walk_kernel(Q, CELL))
    np.testing.assert_allclose(out.sum(), 1.0, rtol=0, atol=1e-14)
    np.testing.assert_allclose(mean(out, grid), [grid.xs[20], grid.ys[20]], rtol=1e-12)
    np.testing.assert_allclose(covariance(out, grid), Q * np.eye(2), rtol=1e-6, atol=1e-6 * Q)
    _, c = _moments_oracle(out, grid)
    np.testing.assert_allclose(c, Q * np.eye(2), rtol=1e-6, atol=1e-6 * Q)


def test_predict_point_mass_is_gaussian():
    """A predicted point mass is the separable, isotropic sampled Gaussian N(x0, q I)."""
    grid = Grid(41, 41, CELL)
    p = np.zeros(grid.shape)
    p[20, 20] = 1.0
    k = random_walk_kernel(Q, CELL)
    out = predict(p, k)
    r = k.size // 2
    np.testing.assert_allclose(out[20 - r:21 + r, 20 - r:21 + r], np.outer(k, k), rtol=1e-12)
    support = out > 0
    assert support.sum() == (2 * r + 1) ** 2
    # log P = a + b d^2 exactly (isotropic Gaussian shape), with width close to sqrt(q)
    d2 = ((grid.points - grid.points[20 * 41 + 20]) ** 2).sum(axis=1).reshape(grid.shape)
    a_mat = np.stack([np.ones(support.sum()), d2[support]], axis=1)
    coef, *_ = np.linalg.lstsq(a_mat, np.log(out[support]), rcond=None)
    np.testing.assert_allclose(a_mat @ coef, np.log(out[support]), rtol=0, atol=1e-9)
    np.testing.assert_allclose(-0.5 / coef[1], Q, rtol=0.03)
    # and close to a plainly sampled Gaussian in total variation
    gauss = _gaussian_belief(grid, grid.points[20 * 41 + 20], Q * np.eye(2))
    assert 0.5 * np.abs(out - gauss).sum() < 0.01


def test_predict_wide_walk_matches_sampled_gaussian():
    """With q spanning several cells, a predicted point mass is the sampled Gaussian N(x0, qI)."""
    grid = Grid(41, 41, CELL)
    q = 400.0  # std 4 cells
    p = np.zeros(grid.shape)
    p[20, 20] = 1.0
    out = predict(p, random_walk_kernel(q, CELL))
    gauss = _gaussian_belief(grid, grid.points[20 * 41 + 20], q * np.eye(2))
    # the kernel stops at 3 std (radius_sigmas), which alone moves ~0.5 % of the mass
    assert 0.5 * np.abs(out - gauss).sum() < 0.02
    np.testing.assert_allclose(out.sum(), 1.0, rtol=0, atol=1e-13)
    np.testing.assert_allclose(covariance(out, grid), q * np.eye(2), rtol=1e-6, atol=1e-6 * q)


def test_predict_variance_adds_over_steps():
    """n predictions of a point mass far from the border give covariance n q I."""
    grid = Grid(61, 61, CELL)
    p = np.zeros(grid.shape)
    p[30, 30] = 1.0
    k = random_walk_kernel(Q, CELL)
    for step in range(1, 6):
        p = predict(p, k)
        np.testing.assert_allclose(covariance(p, grid), step * Q * np.eye(2), rtol=1e-6,
                                   atol=1e-6 * Q)


_BORDER_CASES = {
    "corner-sw": (0, 0),
    "corner-ne": (-1, -1),
    "edge-west": (5, 0),
    "edge-north": (-1, 4),
    "one-in": (1, 1),
}


@pytest.mark.parametrize("cell_idx", list(_BORDER_CASES.values()), ids=list(_BORDER_CASES))
@pytest.mark.parametrize("q", [10.0, 60.0], ids=["q10", "q60"])
def test_predict_reflects_at_border(cell_idx, q):
    """Near the border predict conserves mass and equals the explicit reflecting walk."""
    grid = Grid(9, 11, CELL)
    k = random_walk_kernel(q, CELL)
    p = np.zeros(grid.shape)
    p[cell_idx] = 1.0
    out = predict(p, k)
    np.testing.assert_allclose(out.sum(), 1.0, rtol=0, atol=1e-14)
    assert np.all(out >= 0)
    np.testing.assert_allclose(out, _predict_oracle(p, k), rtol=0, atol=1e-15)


def test_predict_keeps_uniform_and_conserves_random_mass():
    """The reflecting walk leaves the uniform belief invariant and conserves mass exactly."""
    rng = np.random.default_rng(1)
    grid = Grid(13, 10, CELL)
    k = random_walk_kernel(40.0, CELL)
    u = uniform_belief(grid)
    np.testing.assert_allclose(predict(u, k), u, rtol=1e-12)
    p = _random_belief(rng, grid.shape)
    for _ in range(10):
        p = predict(p, k)
        np.testing.assert_allclose(p.sum(), 1.0, rtol=0, atol=1e-13)


@settings(max_examples=40, deadline=None)
@given(ny=st.integers(7, 20), nx=st.integers(7, 20), q=st.floats(0.5, 60.0),
       seed=st.integers(0, 2**32 - 1))
def test_predict_matches_reflecting_oracle(ny, nx, q, seed):
    """For random grids, q and beliefs, predict conserves mass and equals the folded walk."""
    k = random_walk_kernel(q, CELL)
    p = _random_belief(np.random.default_rng(seed), (ny, nx))
    out = predict(p, k)
    np.testing.assert_allclose(out.sum(), p.sum(), rtol=0, atol=1e-13)
    np.testing.assert_allclose(out, _predict_oracle(p, k), rtol=1e-10, atol=1e-15)


# --- entropy (Eq. 1) ---------------------------------------------------------------------------

@pytest.mark.parametrize("cov", [np.diag([20.0**2, 15.0**2]),
                                 np.array([[400.0, 150.0], [150.0, 225.0]]),
                                 np.array([[900.0, -300.0], [-300.0, 300.0]])],
                         ids=["diag-4x3-cells", "correlated", "anti-correlated"])
def test_entropy_of_gridded_gaussian(cov):
    """A Gaussian of std several cells has entropy 0.5 log((2 pi e)^2 det Sigma)."""
    grid = Grid(80, 70, CELL)
    p = _gaussian_belief(grid, [200.0, 175.0], cov)
    expected = 0.5 * math.log((2 * math.pi * math.e) ** 2 * np.linalg.det(cov))
    np.testing.assert_allclose(entropy(p, grid.cell_area), expected, rtol=0, atol=1e-4)
    np.testing.assert_allclose(covariance(p, grid), cov, rtol=1e-4, atol=1e-4 * cov[0, 0])


@pytest.mark.parametrize("shape,cell", [((10, 10), 5.0), ((7, 13), 1.0), ((4, 3), 0.1)],
                         ids=["10x10-5m", "7x13-1m", "4x3-0.1m"])
def test_entropy_uniform_and_point_mass(shape, cell):
    """Uniform belief has entropy log(area); a point mass has log(cell area), maybe < 0."""
    grid = Grid(shape[1], shape[0], cell)
    area = shape[0] * shape[1] * cell**2
    np.testing.assert_allclose(entropy(uniform_belief(grid), grid.cell_area), math.log(area),
                               rtol=1e-12)
    point = np.zeros(grid.shape)
    point[shape[0] // 2, shape[1] // 2] = 1.0
    np.testing.assert_allclose(entropy(point, grid.cell_area), math.log(cell**2), rtol=0,
                               atol=1e-12)


def test_entropy_matches_loop_oracle():
    """entropy equals -sum p log(p / A) by a loop, with zero cells contributing nothing."""
    rng = np.random.default_rng(2)
    p = rng.random((6, 8))
    p[rng.random(p.shape) < 0.4] = 0.0
    p = normalize(p)
    np.testing.assert_allclose(entropy(p, 25.0), _entropy_oracle(p, 25.0), rtol=1e-12)


# --- update (Eq. 27, 29) -----------------------------------------------------------------------

def _liks(rng: np.random.Generator, m: int, shape) -> list[np.ndarray]:
    return [rng.uniform(0.01, 3.0, shape) for _ in range(m)]


def test_update_equals_discrete_bayes():
    """update with several likelihoods equals normalize(prior * product), no collapse."""
    rng = np.random.default_rng(3)
    prior = _random_belief(rng, (9, 12))
    liks = _liks(rng, 3, prior.shape)
    liks[1][2:5, 3:7] = 0.0  # a ∅ likelihood that rules cells out
    post, collapsed = update(prior, liks)
    np.testing.assert_allclose(post, _bayes_oracle(prior, liks), rtol=1e-12)
    assert collapsed.shape == () and not collapsed
    np.testing.assert_allclose(post.sum(), 1.0, rtol=0, atol=1e-14)


def test_update_likelihood_order_and_container_irrelevant():
    """Every order of the likelihoods, a stacked array and a generator give the same posterior."""
    rng = np.random.default_rng(4)
    prior = _random_belief(rng, (8, 6))
    liks = _liks(rng, 3, prior.shape)
    ref, _ = update(prior, liks)
    for perm in itertools.permutations(liks):
        post, _ = update(prior, list(perm))
        np.testing.assert_allclose(post, ref, rtol=1e-13)
    np.testing.assert_allclose(update(prior, np.stack(liks))[0], ref, rtol=1e-13)
    np.testing.assert_allclose(update(prior, (lik for lik in liks))[0], ref, rtol=1e-13)


def test_update_without_likelihoods_returns_normalized_prior():
    """No likelihoods: the posterior is the (normalised) prior and no collapse."""
    rng = np.random.default_rng(5)
    prior = 3.0 * _random_belief(rng, (5, 5))
    post, collapsed = update(prior, [])
    np.testing.assert_allclose(post, prior / 3.0, rtol=1e-13)
    assert not collapsed


@pytest.mark.parametrize("m,scale", [(2, 1e-150), (3, 1e-200), (5, 1e-200), (4, 1e-100)],
                         ids=["2x1e-150", "3x1e-200", "5x1e-200", "4x1e-100"])
def test_update_tiny_likelihoods_log_space(m, scale):
    """Likelihoods whose product underflows are fused in log space, exactly."""
    rng = np.random.default_rng(6)
    prior = _random_belief(rng, (10, 7))
    prior[0, :] = 0.0
    prior = normalize(prior)
    shapes = [rng.uniform(0.5, 2.0, prior.shape) for _ in range(m)]
    shapes[0][3, 3] = 0.0  # exact zeros must stay exact zeros
    post, collapsed = update(prior, [scale * s for s in shapes])
    assert not collapsed
    assert np.all(np.isfinite(post))
    expected = _bayes_oracle(prior, shapes)  # the common scale cancels
    np.testing.assert_allclose(post, expected, rtol=1e-10, atol=1e-300)
    assert post[3, 3] == 0.0 and np.all(post[0] == 0.0)


def test_update_tiny_likelihoods_spread_over_scales():
    """A likelihood spanning 1e-300 .. 1 with a tiny prior elsewhere is normalised exactly."""
    rng = np.random.default_rng(7)
    prior = _random_belief(rng, (6, 6))
    lik1 = np.full(prior.shape, 1e-200)
    lik2 = np.full(prior.shape, 1e-150)
    lik2[2, 2] = 1e-120
    post, collapsed = update(prior, [lik1, lik2])
    assert not collapsed
    log_expected = np.log(prior) + np.log(lik1) + np.log(lik2)
    expected = np.exp(log_expected - log_expected.max())
    np.testing.assert_allclose(post, expected / expected.sum(), rtol=1e-10)


def test_collapse_all_zero_likelihood_resets_to_uniform():
    """An all-zero likelihood collapses the belief: flag set, no NaN, uniform after reset."""
    rng = np.random.default_rng(8)
    prior = _random_belief(rng, (6, 9))
    post, collapsed = update(prior, [np.ones(prior.shape), np.zeros(prior.shape)])
    assert collapsed
    assert np.all(np.isfinite(post))
    np.testing.assert_allclose(post, np.full(prior.shape, 1.0 / prior.size), rtol=1e-13)


def test_collapse_disjoint_support_resets_to_normalized_likelihood():
    """Zero likelihood wherever the prior has mass: reset gives the normalised likelihood."""
    rng = np.random.default_rng(9)
    prior = np.zeros((8, 10))
    prior[:, :5] = rng.random((8, 5))
    prior = normalize(prior)
    lik = np.zeros(prior.shape)
    lik[:, 5:] = rng.uniform(0.1, 2.0, (8, 5))
    post, collapsed = update(prior, [lik])
    assert collapsed and np.all(np.isfinite(post))
    np.testing.assert_allclose(post, lik / lik.sum(), rtol=1e-13)
    # with two likelihoods the reset is the normalised product
    lik2 = rng.uniform(0.1, 2.0, prior.shape)
    post2, collapsed2 = update(prior, [lik, lik2])
    assert collapsed2
    np.testing.assert_allclose(post2, _bayes_oracle(np.ones(prior.shape), [lik, lik2]),
                               rtol=1e-13)


def test_collapse_of_disjoint_likelihoods_resets_to_uniform():
    """Two likelihoods with disjoint supports leave nothing even from uniform: uniform."""
    a = np.zeros((5, 6))
    b = np.zeros((5, 6))
    a[:, :3] = 1.0
    b[:, 3:] = 1.0
    post, collapsed = update(uniform_belief(Grid(6, 5, 1.0)), [a, b])
    assert collapsed
    np.testing.assert_allclose(post, np.full((5, 6), 1.0 / 30), rtol=1e-13)


def test_collapse_with_tiny_likelihoods_resets_in_log_space():
    """A collapse with underflowing likelihoods resets to their exact normalised product."""
    rng = np.random.default_rng(10)
    prior = np.zeros((6, 6))
    prior[:3] = 1.0 / 18
    shapes = [np.zeros(prior.shape) for _ in range(3)]
    for s in shapes:
        s[3:] = rng.uniform(0.5, 2.0, (3, 6))
    post, collapsed = update(prior, [1e-200 * s for s in shapes])
    assert collapsed and np.all(np.isfinite(post))
    np.testing.assert_allclose(post, _bayes_oracle(np.ones(prior.shape), shapes), rtol=1e-10)


def test_collapse_raise_and_bad_mode():
    """on_collapse='raise' raises BeliefCollapseError on collapse only; unknown modes fail."""
    prior = uniform_belief(Grid(4, 4, 1.0))
    with pytest.raises(BeliefCollapseError):
        update(prior, [np.zeros((4, 4))], on_collapse="raise")
    _, collapsed = update(prior, [np.ones((4, 4))], on_collapse="raise")
    assert not collapsed
    with pytest.raises(ValueError):
        update(prior, [np.ones((4, 4))], on_collapse="ignore")


# --- batches -----------------------------------------------------------------------------------

BATCH_GRID = Grid(nx=11, ny=8, cell=CELL, x0=-20.0, y0=30.0)


def test_batch_predict_update_match_loop():
    """predict and update on a (batch, ny, nx) stack equal a loop over single beliefs."""
    rng = np.random.default_rng(11)
    prior = _random_belief(rng, (4, *BATCH_GRID.shape))
    k = random_walk_kernel(30.0, CELL)
    pred = predict(prior, k)
    for b in range(4):
        np.testing.assert_allclose(pred[b], predict(prior[b], k), rtol=1e-13, atol=1e-16)
    per_item = rng.uniform(0.01, 2.0, (4, *BATCH_GRID.shape))
    shared = rng.uniform(0.01, 2.0, BATCH_GRID.shape)
    per_item[2] = 0.0       # belief 2 collapses
    per_item[3] *= 1e-200   # belief 3 needs the log-space product
    shared_tiny = shared * 1e-200
    post, collapsed = update(pred, [per_item, shared_tiny])
    assert collapsed.shape == (4,)
    np.testing.assert_array_equal(collapsed, [False, False, True, False])
    for b in range(4):
        single, flag = update(pred[b], [per_item[b], shared_tiny])
        assert bool(flag) == bool(collapsed[b])
        np.testing.assert_allclose(post[b], single, rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(post[2], np.full(BATCH_GRID.shape, 1.0 / BATCH_GRID.nx
                                                / BATCH_GRID.ny), rtol=1e-12)


def test_batch_summaries_match_loop():
    """entropy, mean, covariance, map_cell and mass_in on a batch equal per-belief calls."""
    rng = np.random.default_rng(12)
    g = BATCH_GRID
    p = _random_belief(rng, (2, 3, *g.shape))
    mask = rng.random(g.shape) < 0.3
    ent = entropy(p, g.cell_area)
    mu = mean(p, g)
    cov = covariance(p, g)
    idx, centre = map_cell(p, g)
    mass = mass_in(p, mask)
    assert ent.shape == (2, 3) and mu.shape == (2, 3, 2) and cov.shape == (2, 3, 2, 2)
    assert idx.shape == (2, 3, 2) and centre.shape == (2, 3, 2) and mass.shape == (2, 3)
    for a in range(2):
        for b in range(3):
            single = p[a, b]
            np.testing.assert_allclose(ent[a, b], entropy(single, g.cell_area), rtol=1e-13)
            np.testing.assert_allclose(mu[a, b], mean(single, g), rtol=1e-13)
            np.testing.assert_allclose(cov[a, b], covariance(single, g), rtol=1e-10,
                                       atol=1e-10)
            i1, c1 = map_cell(single, g)
            np.testing.assert_array_equal(idx[a, b], i1)
            np.testing.assert_array_equal(centre[a, b], c1)
            np.testing.assert_allclose(mass[a, b], mass_in(single, mask), rtol=1e-13)


# --- summaries against oracles -----------------------------------------------------------------

@pytest.mark.parametrize("seed", [13, 14, 15], ids=["seed13", "seed14", "seed15"])
def test_mean_covariance_match_loop_oracle(seed):
    """mean and covariance equal explicit-loop cell-centre moments on a non-square grid."""
    g = BATCH_GRID
    p = _random_belief(np.random.default_rng(seed), g.shape)
    m, c = _moments_oracle(p, g)
    np.testing.assert_allclose(mean(p, g), m, rtol=1e-12)
    np.testing.assert_allclose(covariance(p, g), c, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(covariance(p, g), covariance(p, g).swapaxes(-1, -2), atol=1e-12)


def test_map_cell_matches_argmax_loop():
    """map_cell returns the [iy, ix] of the most likely cell and that cell's centre."""
    g = BATCH_GRID
    rng = np.random.default_rng(16)
    for _ in range(5):
        p = _random_belief(rng, g.shape)
        best, where = -1.0, None
        for iy in range(g.ny):
            for ix in range(g.nx):
                if p[iy, ix] > best:
                    best, where = p[iy, ix], (iy, ix)
        idx, centre = map_cell(p, g)
        np.testing.assert_array_equal(idx, where)
        np.testing.assert_array_equal(centre, [g.xs[where[1]], g.ys[where[0]]])


def test_mass_in_footprint():
    """mass_in of a footprint mask equals the summed belief over the cells whose centre is in."""
    g = Grid(24, 24, CELL)
    p = _random_belief(np.random.default_rng(17), g.shape)
    corners = footprint_corners(np.array([50.0, 60.0, 0.4]), 0.2, 30.0, math.pi / 4)
    mask = g.footprint_mask(corners)
    inside = points_in_footprint(corners, g.points)
    assert 0 < inside.sum() < inside.size
    np.testing.assert_allclose(mass_in(p, mask), p.ravel()[inside].sum(), rtol=1e-13)
    np.testing.assert_allclose(mass_in(p, np.ones(g.shape, bool)), 1.0, rtol=1e-13)
    assert mass_in(p, np.zeros(g.shape, bool)) == 0.0


# --- the stateful class ------------------------------------------------------------------------

class _Still(MotionModel):
    def sample(self, xy, rng, lo=None, hi=None):
        return np.asarray(xy, dtype=float)


def test_grid_filter_agrees_with_pure_functions():
    """GridFilter over predict/update steps tracks the pure functions and their summaries."""
    g = BATCH_GRID
    rng = np.random.default_rng(18)
    start = 7.0 * _random_belief(rng, g.shape)  # not normalised on purpose
    f = GridFilter(g, RandomWalk(q=Q), belief=start)
    k = random_walk_kernel(Q, CELL)
    np.testing.assert_array_equal(f.kernel, k)
    ref = normalize(start)
    np.testing.assert_allclose(f.belief, ref, rtol=1e-14)
    for _ in range(4):
        ref = predict(ref, k)
        np.testing.assert_allclose(f.predict(), ref, rtol=1e-13)
        liks = _liks(rng, 2, g.shape)
        ref, flag = update(ref, liks)
        np.testing.assert_array_equal(f.update(*liks), flag)
        np.testing.assert_allclose(f.belief, ref, rtol=1e-13)
    mask = rng.random(g.shape) < 0.5
    np.testing.assert_allclose(f.entropy(), entropy(ref, g.cell_area), rtol=1e-13)
    np.testing.assert_allclose(f.mean(), mean(ref, g), rtol=1e-13)
    np.testing.assert_allclose(f.covariance(), covariance(ref, g), rtol=1e-12)
    np.testing.assert_array_equal(f.map_cell()[0], map_cell(ref, g)[0])
    np.testing.assert_allclose(f.mass_in(mask), mass_in(ref, mask), rtol=1e-13)
    assert f.collapses == 0


def test_grid_filter_defaults_collapses_and_errors():
    """GridFilter starts uniform, counts collapses, honours 'raise' and validates its inputs."""
    g = Grid(6, 5, CELL)
    f = GridFilter(g, RandomWalk(q=Q))
    np.testing.assert_allclose(f.belief, uniform_belief(g), rtol=1e-15)
    assert f.update(np.zeros(g.shape))
    assert f.collapses == 1 and np.all(np.isfinite(f.belief))
    np.testing.assert_allclose(f.belief, uniform_belief(g), rtol=1e-13)
    batch = GridFilter(g, RandomWalk(q=Q), belief=np.ones((3, *g.shape)))
    lik = np.ones((3, *g.shape))
    lik[0] = 0.0
    lik[2] = 0.0
    np.testing.assert_array_equal(batch.update(lik), [True, False, True])
    assert batch.collapses == 2
    strict = GridFilter(g, RandomWalk(q=Q), on_collapse="raise")
    with pytest.raises(BeliefCollapseError):
        strict.update(np.zeros(g.shape))
    with pytest.raises(TypeError):
        GridFilter(g, _Still())
    with pytest.raises(ValueError):
        GridFilter(g, RandomWalk(q=Q), belief=np.ones((5, 5)))
