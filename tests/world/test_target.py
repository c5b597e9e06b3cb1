"""Tests of world.target: the Gaussian random walk and the reflecting border."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from world.target import MotionModel, RandomWalk, reflect_into

LO = np.array([0.0, -100.0])
HI = np.array([1000.0, 400.0])


@pytest.mark.parametrize("q", [10.0, 0.5, 250.0], ids=["table1", "small", "large"])
def test_random_walk_step_variance(q):
    """One step has mean 0, variance q per axis and uncorrelated axes (5 standard errors)."""
    n = 20000
    walk = RandomWalk(q=q)
    assert isinstance(walk, MotionModel)
    assert_allclose(walk.std, math.sqrt(q))
    start = np.tile([500.0, 150.0], (n, 1))
    nxt = walk.sample(start, np.random.default_rng(int(q * 10)))
    assert nxt.shape == (n, 2)
    step = nxt - start
    se_var = q * math.sqrt(2.0 / (n - 1))
    assert np.all(np.abs(step.var(axis=0, ddof=1) - q) <= 5.0 * se_var)
    assert np.all(np.abs(step.mean(axis=0)) <= 5.0 * math.sqrt(q / n))
    corr = np.corrcoef(step.T)[0, 1]
    assert abs(corr) <= 5.0 / math.sqrt(n)


def test_random_walk_default_is_table1():
    """The default random walk has q = 10 m^2 per step per axis."""
    assert RandomWalk().q == 10.0


def test_random_walk_zero_variance_stays_put():
    """With q = 0 the target does not move."""
    xy = np.array([[1.0, 2.0], [3.0, 4.0]])
    assert_array_equal(RandomWalk(q=0.0).sample(xy, np.random.default_rng(0)), xy)


def test_random_walk_preserves_shape():
    """sample maps (..., 2) to (..., 2)."""
    xy = np.zeros((3, 4, 2))
    assert RandomWalk().sample(xy, np.random.default_rng(0)).shape == (3, 4, 2)
    assert RandomWalk().sample(np.zeros(2), np.random.default_rng(0)).shape == (2,)


def test_random_walk_deterministic_with_seed():
    """Same seed -> identical trajectories; different seed -> different ones."""
    def run(seed):
        rng = np.random.default_rng(seed)
        walk = RandomWalk(q=10.0)
        xy = np.array([[500.0, 150.0], [10.0, 390.0]])
        out = []
        for _ in range(50):
            xy = walk.sample(xy, rng, LO, HI)
            out.append(xy)
        return np.array(out)

    assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_random_walk_with_box_stays_inside():
    """With lo/hi the sampled positions stay inside the box, even near its walls."""
    rng = np.random.default_rng(8)
    walk = RandomWalk(q=400.0)
    xy = np.column_stack([rng.uniform(LO[0], LO[0] + 5, 5000), rng.uniform(HI[1] - 5, HI[1], 5000)])
    for _ in range(20):
        xy = walk.sample(xy, rng, LO, HI)
        assert np.all((xy >= LO) & (xy <= HI))


def test_random_walk_with_box_is_unchanged_away_from_walls():
    """Far from the walls the bounded walk equals the unbounded one (same seed)."""
    xy = np.tile([500.0, 150.0], (100, 1))
    a = RandomWalk().sample(xy, np.random.default_rng(1), LO, HI)
    b = RandomWalk().sample(xy, np.random.default_rng(1))
    assert_allclose(a, b, rtol=0, atol=1e-9)


def test_reflect_into_identity_inside():
    """reflect_into is the identity for points inside the box (including its edges)."""
    rng = np.random.default_rng(2)
    pts = rng.uniform(LO, HI, size=(1000, 2))
    pts = np.vstack([pts, LO, HI, [LO[0], HI[1]], [HI[0], LO[1]]])
    assert_allclose(reflect_into(pts, LO, HI), pts, rtol=0, atol=1e-9)


def test_reflect_into_keeps_points_inside():
    """Points far outside (many reflections) are mapped into [lo, hi]."""
    rng = np.random.default_rng(4)
    pts = rng.uniform(-20000.0, 20000.0, size=(20000, 2))
    out = reflect_into(pts, LO, HI)
    assert out.shape == pts.shape
    assert np.all((out >= LO) & (out <= HI))


@pytest.mark.parametrize("x, want", [(12.0, 8.0), (-3.0, 3.0), (23.0, 3.0), (25.0, 5.0),
                                     (-17.0, 3.0), (30.0, 10.0), (-10.0, 10.0), (40.0, 0.0)],
                         ids=["above", "below", "twice-above", "double-bounce", "twice-below",
                              "onto-hi", "onto-hi-from-below", "full-period"])
def test_reflect_into_mirror_values(x, want):
    """Reflection mirrors at the walls, repeatedly: [0, 10] examples."""
    got = reflect_into(np.array([[x, 5.0]]), [0.0, 0.0], [10.0, 10.0])
    assert_allclose(got, [[want, 5.0]], atol=1e-12)


def test_reflect_into_is_mirror_at_the_wall():
    """A point d outside a wall lands d inside it (for d smaller than the box)."""
    d = np.linspace(0.0, 50.0, 11)
    pts = np.column_stack([HI[0] + d, LO[1] - d])
    want = np.column_stack([HI[0] - d, LO[1] + d])
    assert_allclose(reflect_into(pts, LO, HI), want, atol=1e-9)


# --- search priors and the truth drawn from them -------------------------------------------------

def _target(**kw):
    from world.scenario import TargetParams

    return TargetParams(**kw)


def test_prior_beliefs_are_normalised_and_centred():
    """Every prior sums to one; lkp peaks at the last known position; the three hypotheses
    hold a third of the mass each around their centres."""
    from world.target import prior_belief

    xs = (np.arange(200) + 0.5) * 5.0
    ys = (np.arange(200) + 0.5) * 5.0
    for name in ("uniform", "lkp", "hypotheses"):
        b = prior_belief(_target(prior=name, prior_std=60.0, prior_x=400.0, prior_y=550.0),
                         xs, ys)
        assert b.shape == (200, 200) and np.isclose(b.sum(), 1.0) and np.all(b >= 0)
    lkp = prior_belief(_target(prior="lkp", prior_std=60.0, prior_x=400.0, prior_y=550.0),
                       xs, ys)
    iy, ix = np.unravel_index(np.argmax(lkp), lkp.shape)
    assert abs(xs[ix] - 400.0) <= 5.0 and abs(ys[iy] - 550.0) <= 5.0
    hyp = prior_belief(_target(prior="hypotheses", prior_std=50.0, prior_x=500.0,
                               prior_y=500.0, prior_spread=300.0), xs, ys)
    gx, gy = np.meshgrid(xs, ys)
    for deg in (90.0, 210.0, 330.0):
        cx = 500.0 + 300.0 * np.cos(np.radians(deg))
        cy = 500.0 + 300.0 * np.sin(np.radians(deg))
        near = (gx - cx) ** 2 + (gy - cy) ** 2 < 200.0**2     # 4 std
        assert hyp[near].sum() == pytest.approx(1 / 3, abs=1e-3)


def test_truth_drawn_from_the_prior_is_distributed_as_the_prior():
    """draw_from_prior: the cells of 20 000 draws match the belief (chi-square on 8 x 8
    blocks, p > 0.001), and every draw lies in its cell."""
    from scipy import stats

    from world.target import draw_from_prior, prior_belief

    xs = ys = (np.arange(40) + 0.5) * 25.0
    b = prior_belief(_target(prior="hypotheses", prior_std=80.0, prior_x=500.0,
                             prior_y=500.0, prior_spread=300.0), xs, ys)
    rng = np.random.default_rng(0)
    pts = np.array([draw_from_prior(b, 0.0, 0.0, 25.0, rng) for _ in range(20000)])
    assert np.all((pts >= 0) & (pts <= 1000))
    counts, _, _ = np.histogram2d(pts[:, 1], pts[:, 0], bins=8, range=[[0, 1000], [0, 1000]])
    expected = b.reshape(8, 5, 8, 5).sum(axis=(1, 3)) * len(pts)
    keep = expected > 5
    chi2 = ((counts[keep] - expected[keep]) ** 2 / expected[keep]).sum()
    assert stats.chi2.sf(chi2, keep.sum() - 1) > 1e-3


def test_world_starts_the_target_from_the_prior_and_the_agents_hold_it():
    """target.start = prior: the world's start is drawn (reproducibly) from the prior that
    the agents' initial belief is."""
    from analysis.launch.run import build_agent
    from world.core import WorldCore
    from world.scenario import Scenario, with_overrides

    sc = with_overrides(Scenario(), {"target.start": "prior", "target.prior": "lkp",
                                     "target.prior_x": 300.0, "target.prior_y": 700.0,
                                     "target.prior_std": 40.0})
    starts = []
    for seed in range(40):
        w = WorldCore(sc)
        w.reset(seed)
        starts.append(w.target.copy())
    starts = np.array(starts)
    assert np.linalg.norm(starts.mean(axis=0) - [300.0, 700.0]) < 25.0
    assert 25.0 < starts.std(axis=0).mean() < 55.0
    w = WorldCore(sc)
    w.reset(3)
    again = WorldCore(sc)
    again.reset(3)
    np.testing.assert_array_equal(w.target, again.target)
    core = build_agent(sc, 0)
    assert core.filter.belief.max() == pytest.approx(core.filter.belief[140, 60], rel=1e-6)


def test_last_known_position_outside_the_area_is_rejected():
    """A last known position outside the area names the fields and the area."""
    from world.scenario import ConfigError, Scenario, with_overrides

    with pytest.raises(ConfigError, match=r"target\.prior_x"):
        with_overrides(Scenario(), {"target.prior": "lkp", "target.prior_x": 1500.0})
