"""Tests of world.sensors: the bearing (Eq. 26) and range (Eq. 19) footprint sensors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from scipy import stats

from world.footprint import footprint_corners, points_in_footprint
from world.kinematics import wrap_angle
from world.sensors import (
    NO_DETECTION,
    BearingSensor,
    RangeSensor,
    gaussian_density,
    is_null,
)

H = 100.0
FOV = math.pi / 4
POSE = np.array([30.0, -20.0, math.pi - 0.1])  # heading almost west
ROLL = 0.2
CORNERS = footprint_corners(POSE, ROLL, H, FOV)
CENTRE = CORNERS.mean(axis=0)

SENSORS = [
    BearingSensor(),
    BearingSensor(p_miss=0.3, sigma=0.3),
    BearingSensor(p_miss=0.0, sigma=0.5),
    BearingSensor(p_miss=0.1, sigma=0.8),
    RangeSensor(),
    RangeSensor(p_miss=0.25, sigma=20.0, altitude=150.0),
]
SENSOR_IDS = ["bearing-table1", "bearing-0.3", "bearing-0.5-nomiss", "bearing-wrapped-0.8",
              "range-5m", "range-20m"]


def _targets_inside():
    """A few targets inside the footprint, including one whose bearing is close to +-pi."""
    pts = np.array([
        CENTRE,
        0.7 * CORNERS[0] + 0.3 * CENTRE,
        0.6 * CORNERS[2] + 0.4 * CENTRE,
        POSE[:2] + np.array([-25.0, 0.3]),   # due west: bearing ~ pi - 0.01
        POSE[:2] + np.array([-25.0, -0.3]),  # bearing ~ -pi + 0.01
    ])
    assert np.all(points_in_footprint(CORNERS, pts))
    return pts


def _targets_outside():
    """Targets outside the footprint: far away, and just beyond the middle of each edge."""
    mids = 0.5 * (CORNERS + np.roll(CORNERS, -1, axis=0))
    pts = np.vstack([POSE[:2] + np.array([500.0, 0.0]), POSE[:2] + np.array([0.0, -300.0]),
                     CENTRE + 1.02 * (mids - CENTRE)])
    assert not np.any(points_in_footprint(CORNERS, pts))
    return pts


def _truth(sensor, pts):
    """Independent noise-free measurement of targets pts (n, 2)."""
    d = pts - POSE[:2]
    if isinstance(sensor, BearingSensor):
        return np.arctan2(d[:, 1], d[:, 0])
    return np.sqrt(np.sum(d**2, axis=1) + sensor.altitude**2)


def _residual(sensor, z, truth):
    """Measurement residual, wrapped for a bearing."""
    r = z - truth
    return wrap_angle(r) if isinstance(sensor, BearingSensor) else r


def _z_grid(sensor):
    """A fine uniform grid over the observation space and its spacing."""
    if isinstance(sensor, BearingSensor):
        n = 2**15
        return -math.pi + 2.0 * math.pi * np.arange(n) / n, 2.0 * math.pi / n
    dz = 0.02
    return np.arange(-1000.0, 3000.0, dz), dz


def test_no_detection_is_nan_and_is_null():
    """NO_DETECTION is NaN and is_null flags exactly the NaNs, elementwise."""
    assert math.isnan(NO_DETECTION)
    assert bool(is_null(NO_DETECTION))
    assert_array_equal(is_null([0.0, NO_DETECTION, -3.0, np.inf]), [False, True, False, False])
    assert is_null(np.zeros((2, 3))).shape == (2, 3)


@pytest.mark.parametrize("sigma", [0.05, 0.3, 0.49, 0.5, 0.8, 1.0],
                         ids=["0.05", "0.3", "0.49", "0.5", "0.8", "1.0"])
def test_wrapped_normal_density_matches_brute_force_sum(sigma):
    """The circular density equals sum_k N(r + 2 pi k; 0, sigma^2) and integrates to 1."""
    r = np.linspace(-3 * math.pi, 3 * math.pi, 2001)
    want = sum(stats.norm.pdf(wrap_angle(r) + 2 * math.pi * k, scale=sigma)
               for k in range(-6, 7))
    got = gaussian_density(r, sigma, circular=True)
    assert_allclose(got, want, rtol=0.0, atol=1e-8 * want.max())
    grid = -math.pi + 2 * math.pi * np.arange(4096) / 4096
    assert_allclose(gaussian_density(grid, sigma, circular=True).sum() * 2 * math.pi / 4096,
                    1.0, atol=1e-8)


def test_linear_density_is_normal_pdf():
    """The non-circular density is the normal pdf N(r; 0, sigma^2)."""
    r = np.linspace(-40.0, 40.0, 401)
    assert_allclose(gaussian_density(r, 5.0), stats.norm.pdf(r, scale=5.0), rtol=1e-12)


@pytest.mark.parametrize("sensor", SENSORS, ids=SENSOR_IDS)
def test_likelihood_normalises(sensor):
    """P(∅|x) + ∫ p(z|x) dz = 1 for targets inside and outside the footprint."""
    pts = np.vstack([_targets_inside(), _targets_outside()])
    z, dz = _z_grid(sensor)
    dens = sensor.likelihood(z, POSE, CORNERS, pts)        # (K, n)
    assert dens.shape == (z.size, len(pts))
    assert np.all(dens >= 0)
    p_null = sensor.likelihood(NO_DETECTION, POSE, CORNERS, pts)
    assert p_null.shape == (len(pts),)
    detect = dens.sum(axis=0) * dz
    assert_allclose(p_null + detect, 1.0, atol=1e-6)
    n_in = len(_targets_inside())
    assert_allclose(detect[:n_in], 1.0 - sensor.p_miss, atol=1e-6)
    assert_allclose(p_null[n_in:], 1.0, atol=0.0)
    assert_array_equal(detect[n_in:], 0.0)


@pytest.mark.parametrize("sensor", SENSORS, ids=SENSOR_IDS)
def test_null_likelihood_is_one_minus_detection(sensor):
    """P(∅|x) = 1 - (1 - P_miss) 1[x in R] on random candidate positions."""
    rng = np.random.default_rng(5)
    pts = CENTRE + rng.uniform(-150.0, 150.0, size=(3000, 2))
    inside = points_in_footprint(CORNERS, pts)
    got = sensor.likelihood(np.nan, POSE, CORNERS, pts)
    assert_allclose(got, 1.0 - (1.0 - sensor.p_miss) * inside, atol=1e-15)
    assert 0.05 < inside.mean() < 0.95


@pytest.mark.parametrize("sensor", SENSORS, ids=SENSOR_IDS)
def test_detection_likelihood_value(sensor):
    """For z != ∅, P(z|x) = (1 - P_miss) 1[x in R] N(z - h(s, x); 0, sigma^2) (wrapped)."""
    rng = np.random.default_rng(6)
    pts = CENTRE + rng.uniform(-150.0, 150.0, size=(500, 2))
    inside = points_in_footprint(CORNERS, pts)
    truth = _truth(sensor, pts)
    circular = isinstance(sensor, BearingSensor)
    z0 = float(truth[inside][0] + 0.5 * sensor.sigma)
    if circular:
        z0 = float(wrap_angle(z0))
    r = _residual(sensor, z0, truth)
    if circular:
        pdf = sum(stats.norm.pdf(r + 2 * math.pi * k, scale=sensor.sigma) for k in (-1, 0, 1))
    else:
        pdf = stats.norm.pdf(r, scale=sensor.sigma)
    want = (1.0 - sensor.p_miss) * inside * pdf
    got = sensor.likelihood(z0, POSE, CORNERS, pts)
    assert_allclose(got, want, rtol=1e-9, atol=1e-12 * want.max())


def test_bearing_likelihood_wraps_across_pi():
    """A bearing z just above -pi is close to a true azimuth just below +pi."""
    sensor = BearingSensor(p_miss=0.0, sigma=0.05)
    target = POSE[:2] + np.array([[-25.0, 0.3]])  # azimuth ~ pi - 0.012
    theta = math.atan2(0.3, -25.0)
    z = wrap_angle(theta + 0.03)                  # ~ -pi + 0.018
    assert z < 0
    got = sensor.likelihood(z, POSE, CORNERS, target)
    assert_allclose(got, stats.norm.pdf(0.03, scale=0.05), rtol=1e-9)


def test_likelihood_vectorised_over_batch():
    """likelihood with z (B,), pose (B,3), corners (B,4,2) gives (B,n) equal to a loop."""
    rng = np.random.default_rng(9)
    b = 5
    poses = np.column_stack([rng.uniform(-50, 50, b), rng.uniform(-50, 50, b),
                             rng.uniform(-math.pi, math.pi, b)])
    corners = footprint_corners(poses, rng.uniform(-0.3, 0.3, b), H, FOV)
    pts = rng.uniform(-120, 120, size=(400, 2))
    z = rng.uniform(-math.pi, math.pi, b)
    z[1] = np.nan
    for sensor in (BearingSensor(sigma=0.6), RangeSensor()):
        zz = z if isinstance(sensor, BearingSensor) else np.abs(z) * 40 + 100
        zz[1] = np.nan
        got = sensor.likelihood(zz, poses, corners, pts)
        assert got.shape == (b, 400)
        for i in range(b):
            assert_allclose(got[i], sensor.likelihood(zz[i], poses[i], corners[i], pts),
                            rtol=1e-14, atol=0.0)


SAMPLE_SENSORS = [BearingSensor(), BearingSensor(p_miss=0.2, sigma=0.8), RangeSensor(),
                  RangeSensor(p_miss=0.4, sigma=15.0, altitude=80.0)]
SAMPLE_IDS = ["bearing-table1", "bearing-wrapped-0.8", "range-5m", "range-15m"]
TARGET_IDS = ["centre", "near-front-right", "near-back-left", "west-above-pi", "west-below-pi"]


@pytest.mark.parametrize("k", range(5), ids=TARGET_IDS)
@pytest.mark.parametrize("sensor", SAMPLE_SENSORS, ids=SAMPLE_IDS)
def test_sampling_matches_likelihood(sensor, k):
    """Samples for a target inside: ∅ fraction ≈ P_miss (binomial 5 sigma), residual mean ≈ 0
    and std ≈ sigma (5 standard errors), and the KS test against the likelihood's CDF."""
    n = 20000
    target = _targets_inside()[k]
    rng = np.random.default_rng(1000 + k)
    z = sensor.sample(POSE, CORNERS, np.tile(target, (n, 1)), rng)
    assert z.shape == (n,)
    null = is_null(z)
    p = sensor.p_miss
    assert abs(null.mean() - p) <= 5.0 * math.sqrt(p * (1 - p) / n)
    zd = z[~null]
    m = zd.size
    truth = float(_truth(sensor, target[None])[0])
    r = _residual(sensor, zd, truth)
    if isinstance(sensor, BearingSensor):
        assert np.all((zd >= -math.pi) & (zd < math.pi))
    s = sensor.sigma
    assert abs(r.mean()) <= 5.0 * s / math.sqrt(m)
    assert abs(r.std(ddof=1) - s) <= 5.0 * s / math.sqrt(2 * (m - 1))
    # KS test of the residuals against the CDF obtained from the library's own likelihood
    if isinstance(sensor, BearingSensor):
        grid = np.linspace(-math.pi, math.pi, 20001)
        zg = wrap_angle(truth + grid)
    else:
        grid = np.linspace(-12 * s, 12 * s, 20001)
        zg = truth + grid
    dens = sensor.likelihood(zg, POSE, CORNERS, target[None])[:, 0] / (1.0 - p)
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (dens[1:] + dens[:-1]) * np.diff(grid))])
    assert_allclose(cdf[-1], 1.0, atol=1e-6)
    res = stats.kstest(r, lambda x: np.interp(x, grid, cdf))
    assert res.pvalue > 1e-4, f"KS statistic {res.statistic:.4f}, p = {res.pvalue:.2e}"


@pytest.mark.parametrize("sensor", [BearingSensor(p_miss=0.0), BearingSensor(),
                                    RangeSensor(p_miss=0.0)],
                         ids=["bearing-nomiss", "bearing", "range-nomiss"])
def test_no_detection_outside_footprint(sensor):
    """A target outside the footprint is never detected (no false alarms)."""
    rng = np.random.default_rng(77)
    out = _targets_outside()
    targets = np.repeat(out, 2000, axis=0)
    z = sensor.sample(POSE, CORNERS, targets, rng)
    assert z.shape == (targets.shape[0],)
    assert np.all(is_null(z))


def test_sampling_deterministic_with_seed():
    """Same seed gives identical samples; a different seed gives different ones."""
    targets = np.vstack([_targets_inside(), _targets_outside()])
    targets = np.tile(targets, (200, 1))
    for sensor in (BearingSensor(), RangeSensor()):
        a = sensor.sample(POSE, CORNERS, targets, np.random.default_rng(42))
        b = sensor.sample(POSE, CORNERS, targets, np.random.default_rng(42))
        c = sensor.sample(POSE, CORNERS, targets, np.random.default_rng(43))
        assert_array_equal(a, b)
        assert not np.array_equal(a, c, equal_nan=True)


def test_sampling_vectorised_over_batch():
    """sample with pose (B,3), corners (B,4,2), target (B,2) gives (B,): exact when noiseless,
    ∅ outside each footprint, and the right detection rate per element."""
    rng = np.random.default_rng(31)
    b = 400
    poses = np.column_stack([rng.uniform(-200, 200, b), rng.uniform(-200, 200, b),
                             rng.uniform(-math.pi, math.pi, b)])
    rolls = rng.uniform(-0.35, 0.35, b)
    corners = footprint_corners(poses, rolls, H, FOV)
    targets = corners.mean(axis=1) + rng.uniform(-60, 60, size=(b, 2))
    inside = np.array([points_in_footprint(corners[i], targets[i:i + 1])[0] for i in range(b)])
    assert 0.2 < inside.mean() < 0.95
    theta = np.arctan2(targets[:, 1] - poses[:, 1], targets[:, 0] - poses[:, 0])
    exact = BearingSensor(p_miss=0.0, sigma=1e-12)
    z = exact.sample(poses, corners, targets, rng)
    assert z.shape == (b,)
    assert_array_equal(is_null(z), ~inside)
    assert_allclose(wrap_angle(z[inside] - theta[inside]), 0.0, atol=1e-9)
    rng2 = np.random.default_rng(32)
    rep = 200
    zs = BearingSensor(p_miss=0.3).sample(poses[None], corners[None], np.tile(targets, (rep, 1, 1)),
                                          rng2)
    assert zs.shape == (rep, b)
    assert np.all(is_null(zs[:, ~inside]))
    frac = (~is_null(zs[:, inside])).mean()
    assert abs(frac - 0.7) <= 5.0 * math.sqrt(0.21 / (rep * inside.sum()))
    never = BearingSensor(p_miss=1.0).sample(poses, corners, targets, rng2)
    assert np.all(is_null(never))
