"""Deterministic tests of the sensor coupling measures (agents/coupling.py, Eq. 18-23).

The oracles here are written independently of the library: mutual information as
H(z1) + H(z2) - H(z1, z2) from explicit sums on a fine uniform z grid (four mixed blocks),
and the bound by Eq. 23 taken literally.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.coupling import (
    DiscretizedSensor,
    conditional_observation_entropy,
    disjoint_mutual_information,
    expected_conditional_entropy,
    mixed_entropy,
    most_informative_bound,
    mutual_information,
    noise_entropy,
    observation_entropy,
)
from agents.grid import Grid
from world.footprint import footprint_corners
from world.sensors import BearingSensor

# --- the paper's scalar set-up (Fig. 4 / Fig. 5) -----------------------------------------------

N_CELLS = 400
XS = (np.arange(N_CELLS) + 0.5) * 10.0 / N_CELLS     # cell centres on [0, 10]
SIGMA = 0.5
WIDTH = 4.0
UNIFORM = np.full(N_CELLS, 1.0 / N_CELLS)
_G = np.exp(-0.5 * ((XS - 5.0) / 1.5) ** 2)
GAUSS = _G / _G.sum()
PRIORS = {"fig4-uniform": UNIFORM, "fig5-gauss": GAUSS}
# separation of the two interval centres: full overlap (0) .. touching (4) .. apart (5)
SHIFTS = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]


def _interval_sensor(lo: float, hi: float, p_miss: float = 0.0,
                     sigma: float = SIGMA) -> DiscretizedSensor:
    """Scalar position sensor z = x + v detecting (1 - P_miss) inside [lo, hi]."""
    inside = (XS >= lo) & (XS <= hi)
    return DiscretizedSensor(p_detect=(1.0 - p_miss) * inside, mean=XS.copy(), sigma=sigma)


def _pair(shift: float, p_miss: float = 0.0) -> tuple[DiscretizedSensor, DiscretizedSensor]:
    """Two width-4 intervals centred at 5 -+ shift / 2."""
    c1, c2 = 5.0 - 0.5 * shift, 5.0 + 0.5 * shift
    return (_interval_sensor(c1 - WIDTH / 2, c1 + WIDTH / 2, p_miss),
            _interval_sensor(c2 - WIDTH / 2, c2 + WIDTH / 2, p_miss))


Z_STEP = SIGMA / 40.0
Z_GRID = np.arange(-5.0, 15.0 + 0.5 * Z_STEP, Z_STEP)


def _normal(z: np.ndarray, mu: np.ndarray, sigma: float) -> np.ndarray:
    """(m, n) Gaussian densities N(z_k; mu_c, sigma^2)."""
    return np.exp(-0.5 * ((z[:, None] - mu[None, :]) / sigma) ** 2) / (sigma * math.sqrt(
        2.0 * math.pi))


def _wrapped_normal(z: np.ndarray, mu: np.ndarray, sigma: float) -> np.ndarray:
    """(m, n) wrapped-normal densities on the circle, summing 7 windings explicitly."""
    r = z[:, None] - mu[None, :]
    return sum(_normal_r(r + 2.0 * math.pi * k, sigma) for k in range(-3, 4))


def _normal_r(r: np.ndarray, sigma: float) -> np.ndarray:
    return np.exp(-0.5 * (r / sigma) ** 2) / (sigma * math.sqrt(2.0 * math.pi))


def _neg_sum_xlogx(a: np.ndarray) -> float:
    a = np.ravel(a)
    a = a[a > 0]
    return float(-(a * np.log(a)).sum())


def _oracle_mi(w: np.ndarray, s1: DiscretizedSensor, s2: DiscretizedSensor,
               z: np.ndarray, dz: float, kernel) -> float:
    """I = H(z1) + H(z2) - H(z1, z2), mixed entropies by explicit sums on the z grid."""
    d1, d2 = s1.p_detect, s2.p_detect
    k1, k2 = kernel(z, s1.mean, s1.sigma), kernel(z, s2.mean, s2.sigma)
    h1 = _neg_sum_xlogx(np.array([w @ (1 - d1)])) + dz * _neg_sum_xlogx(k1 @ (w * d1))
    h2 = _neg_sum_xlogx(np.array([w @ (1 - d2)])) + dz * _neg_sum_xlogx(k2 @ (w * d2))
    p_nn = np.array([w @ ((1 - d1) * (1 - d2))])
    p_nz = k2 @ (w * (1 - d1) * d2)                 # z1 = ∅, z2 = z
    p_zn = k1 @ (w * d1 * (1 - d2))                 # z1 = z, z2 = ∅
    p_zz = (k1 * (w * d1 * d2)) @ k2.T              # both detect
    h12 = (_neg_sum_xlogx(p_nn) + dz * (_neg_sum_xlogx(p_nz) + _neg_sum_xlogx(p_zn))
           + dz * dz * _neg_sum_xlogx(p_zz))
    return h1 + h2 - h12


def _eq23_literal(w: np.ndarray, region1: np.ndarray, s2: DiscretizedSensor) -> float:
    """Eq. 23: H(z2) - [sum_{c in R1} P(x_c) H(z2 | x_c) + P(x ∉ R1) H(z2 | x ∉ R1)]."""
    z, dz = Z_GRID, Z_STEP
    k2 = _normal(z, s2.mean, s2.sigma)
    d2 = s2.p_detect
    h_z2 = mixed_entropy(w @ (1 - d2), k2 @ (w * d2), dz)
    inner = 0.0
    for c in np.flatnonzero(region1):
        inner += w[c] * mixed_entropy(1 - d2[c], d2[c] * k2[:, c], dz)
    p_out = w[~region1].sum()
    if p_out > 0:
        wo = np.where(region1, 0.0, w) / p_out
        inner += p_out * mixed_entropy(wo @ (1 - d2), k2 @ (wo * d2), dz)
    return float(h_z2 - inner)


def _ids(prefix: str, values) -> list[str]:
    return [f"{prefix}{v:g}" for v in values]


@pytest.mark.parametrize("shift", SHIFTS, ids=_ids("shift", SHIFTS))
@pytest.mark.parametrize("prior_name", list(PRIORS), ids=list(PRIORS))
def test_fig45_mutual_information_matches_brute_force(prior_name, shift):
    """Eq. 18 on the Fig. 4/5 set-ups agrees with a brute-force z-grid oracle (1e-3 nats)."""
    w = PRIORS[prior_name]
    s1, s2 = _pair(shift)
    got = mutual_information(w, s1, s2)
    want = _oracle_mi(w, s1, s2, Z_GRID, Z_STEP, _normal)
    assert want > 0.1
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-3)


@pytest.mark.parametrize("shift", [0.0, 2.0, 4.0], ids=_ids("shift", [0.0, 2.0, 4.0]))
@pytest.mark.parametrize("prior_name", list(PRIORS), ids=list(PRIORS))
def test_fig45_with_misses_matches_brute_force(prior_name, shift):
    """With P_miss = 0.3 the four mixed blocks still match the oracle (1e-3 nats)."""
    w = PRIORS[prior_name]
    s1, s2 = _pair(shift, p_miss=0.3)
    np.testing.assert_allclose(mutual_information(w, s1, s2),
                               _oracle_mi(w, s1, s2, Z_GRID, Z_STEP, _normal), rtol=0, atol=1e-3)


@pytest.mark.parametrize("shift", SHIFTS, ids=_ids("shift", SHIFTS))
@pytest.mark.parametrize("prior_name", list(PRIORS), ids=list(PRIORS))
def test_fig45_quadrature_converged(prior_name, shift):
    """points_per_sigma 4 and 16 give the same I and Î to 1e-6 nats."""
    w = PRIORS[prior_name]
    s1, s2 = _pair(shift)
    np.testing.assert_allclose(mutual_information(w, s1, s2, points_per_sigma=4.0),
                               mutual_information(w, s1, s2, points_per_sigma=16.0),
                               rtol=0, atol=1e-6)
    r1 = s1.p_detect > 0
    np.testing.assert_allclose(most_informative_bound(w, r1, s2, points_per_sigma=4.0),
                               most_informative_bound(w, r1, s2, points_per_sigma=16.0),
                               rtol=0, atol=1e-6)


@pytest.mark.parametrize("p_miss", [0.0, 0.3], ids=["pmiss0", "pmiss0.3"])
@pytest.mark.parametrize("shift", SHIFTS, ids=_ids("shift", SHIFTS))
@pytest.mark.parametrize("prior_name", list(PRIORS), ids=list(PRIORS))
def test_bound_equals_eq23_literal(prior_name, shift, p_miss):
    """most_informative_bound equals Eq. 23 evaluated literally with mixed entropies (1e-6)."""
    w = PRIORS[prior_name]
    s1, s2 = _pair(shift, p_miss)
    r1 = s1.p_detect > 0
    np.testing.assert_allclose(most_informative_bound(w, r1, s2), _eq23_literal(w, r1, s2),
                               rtol=0, atol=1e-6)


@pytest.mark.parametrize("shift", [4.0, 5.0, 6.0], ids=_ids("shift", [4.0, 5.0, 6.0]))
@pytest.mark.parametrize("prior_name", list(PRIORS), ids=list(PRIORS))
def test_disjoint_no_misses_all_three_agree(prior_name, shift):
    """P_miss = 0, disjoint ranges: I == Î == Eq. 20 (1e-6 nats)."""
    w = PRIORS[prior_name]
    s1, s2 = _pair(shift)
    assert not np.any((s1.p_detect > 0) & (s2.p_detect > 0))
    i = mutual_information(w, s1, s2)
    np.testing.assert_allclose(most_informative_bound(w, s1.p_detect > 0, s2), i, rtol=0,
                               atol=1e-6)
    np.testing.assert_allclose(most_informative_bound(w, s2.p_detect > 0, s1), i, rtol=0,
                               atol=1e-6)
    np.testing.assert_allclose(disjoint_mutual_information(w, s1, s2), i, rtol=0, atol=1e-6)


def test_disjoint_eq20_by_hand():
    """Eq. 20 for the touching Fig. 4 intervals equals the formula evaluated by hand."""
    s1, s2 = _pair(4.0)
    p1 = UNIFORM @ (1 - s1.p_detect)
    p2 = UNIFORM @ (1 - s2.p_detect)
    p12 = UNIFORM @ ((1 - s1.p_detect) * (1 - s2.p_detect))
    np.testing.assert_allclose([p1, p2, p12], [0.6, 0.6, 0.2], rtol=1e-12)
    want = (p1 - 1) * math.log(p2) + (p2 - 1) * math.log(p1) + p12 * math.log(p12 / (p1 * p2))
    np.testing.assert_allclose(disjoint_mutual_information(UNIFORM, s1, s2), want, rtol=1e-12)


@pytest.mark.parametrize("shift", [0.0, 1.0, 2.0, 3.0], ids=_ids("shift", [0.0, 1.0, 2.0, 3.0]))
@pytest.mark.parametrize("prior_name", list(PRIORS), ids=list(PRIORS))
def test_overlap_bound_strictly_above(prior_name, shift):
    """With overlapping ranges the perfect-sensor bound is strictly above I."""
    w = PRIORS[prior_name]
    s1, s2 = _pair(shift)
    assert most_informative_bound(w, s1.p_detect > 0, s2) > mutual_information(w, s1, s2) + 0.05


# --- closed forms ------------------------------------------------------------------------------

def test_region_without_probability_gives_zero():
    """A sensor whose region holds no prior mass has I = 0 and Î = 0 (either way round)."""
    s1, s2 = _pair(2.0, p_miss=0.2)
    w = np.where(s1.p_detect > 0, 0.0, GAUSS)
    w /= w.sum()
    r1, r2 = s1.p_detect > 0, s2.p_detect > 0
    assert mutual_information(w, s1, s2) == pytest.approx(0.0, abs=1e-12)
    assert mutual_information(w, s2, s1) == pytest.approx(0.0, abs=1e-12)
    assert most_informative_bound(w, r1, s2) == pytest.approx(0.0, abs=1e-12)
    assert most_informative_bound(w, r2, s1) == pytest.approx(0.0, abs=1e-12)
    assert disjoint_mutual_information(w, s1, s2) == pytest.approx(0.0, abs=1e-12)


def test_sensor_that_never_detects_gives_zero():
    """A sensor that never detects shares no information with any other."""
    silent = DiscretizedSensor(np.zeros(N_CELLS), XS.copy(), SIGMA)
    other = _interval_sensor(2.0, 6.0, p_miss=0.1)
    assert mutual_information(GAUSS, silent, other) == pytest.approx(0.0, abs=1e-12)
    assert most_informative_bound(GAUSS, np.zeros(N_CELLS, bool), other) == pytest.approx(
        0.0, abs=1e-12)


def _binary_mi(table: np.ndarray) -> float:
    """Mutual information of a 2x2 joint probability table."""
    pa, pb = table.sum(axis=1), table.sum(axis=0)
    total = 0.0
    for i in range(2):
        for j in range(2):
            if table[i, j] > 0:
                total += table[i, j] * math.log(table[i, j] / (pa[i] * pb[j]))
    return total


@pytest.mark.parametrize("p_miss", [0.0, 0.25, 0.6], ids=["pmiss0", "pmiss0.25", "pmiss0.6"])
def test_detection_only_sensors_share_only_detection_events(p_miss):
    """Constant-mean (detection-only) sensors: I equals the 2x2 detection-event table's MI."""
    inside = (XS >= 2.0) & (XS <= 7.0)
    s = DiscretizedSensor((1.0 - p_miss) * inside, np.full(N_CELLS, 3.0), SIGMA)
    p_in = GAUSS[inside].sum()
    d = 1.0 - p_miss
    table = np.array([[p_in * d * d, p_in * d * p_miss],
                      [p_in * p_miss * d, p_in * p_miss**2 + (1 - p_in)]])
    want = _binary_mi(table)
    np.testing.assert_allclose(mutual_information(GAUSS, s, s), want, rtol=0, atol=1e-9)
    if p_miss == 0.0:  # identical events: I = binary entropy of P(x in R)
        np.testing.assert_allclose(want, -p_in * math.log(p_in)
                                   - (1 - p_in) * math.log(1 - p_in), rtol=1e-12)


def test_well_separated_noiseless_sensors_reveal_the_cell():
    """Two full-range sensors with means 20 sigma apart: I = Î = H(w) (discrete entropy)."""
    w = np.array([0.1, 0.2, 0.3, 0.15, 0.25])
    s = DiscretizedSensor(np.ones(5), 10.0 * np.arange(5), SIGMA)
    h_w = -float(w @ np.log(w))
    np.testing.assert_allclose(mutual_information(w, s, s), h_w, rtol=0, atol=1e-9)
    np.testing.assert_allclose(most_informative_bound(w, np.ones(5, bool), s), h_w, rtol=0,
                               atol=1e-9)
    np.testing.assert_allclose(observation_entropy(w, s) - expected_conditional_entropy(w, s),
                               h_w, rtol=0, atol=1e-9)


@pytest.mark.parametrize("p_detect", [0.0, 0.3, 0.9, 1.0], ids=["pd0", "pd0.3", "pd0.9", "pd1"])
@pytest.mark.parametrize(("sigma", "circular"), [(0.5, False), (2.0, False), (0.05, True),
                                                 (0.7, True), (2.5, True)],
                         ids=["lin0.5", "lin2", "circ0.05", "circ0.7", "circ2.5"])
def test_single_cell_observation_entropy(p_detect, sigma, circular):
    """observation_entropy of a one-cell prior equals conditional_observation_entropy there."""
    n = 6
    s = DiscretizedSensor(np.full(n, p_detect), np.linspace(-2.5, 2.5, n), sigma, circular)
    h_cond = conditional_observation_entropy(s)
    for c in (0, 3):
        w = np.zeros(n)
        w[c] = 1.0
        np.testing.assert_allclose(observation_entropy(w, s), h_cond[c], rtol=0, atol=1e-9)
        np.testing.assert_allclose(expected_conditional_entropy(w, s), h_cond[c], rtol=1e-12)
    d = p_detect
    binary = -sum(v * math.log(v) for v in (d, 1 - d) if v > 0)
    np.testing.assert_allclose(h_cond, binary + d * noise_entropy(sigma, circular), rtol=1e-12)


def test_noise_entropy_linear_values():
    """noise_entropy is 0.5 log(2 pi e sigma^2) on the line and for small circular sigma."""
    np.testing.assert_allclose(noise_entropy(0.5), 0.5 * math.log(2 * math.pi * math.e * 0.25),
                               rtol=1e-14)
    np.testing.assert_allclose(noise_entropy(0.05, circular=True), noise_entropy(0.05),
                               rtol=1e-14)
    np.testing.assert_allclose(noise_entropy(0.45, circular=True), noise_entropy(0.45),
                               rtol=1e-12)


_WRAP_SIGMAS = [0.5, 1.0, 1.5, 2.0, 3.0, math.pi]


@pytest.mark.parametrize("sigma", _WRAP_SIGMAS, ids=_ids("sigma", _WRAP_SIGMAS))
def test_noise_entropy_wrapped_normal(sigma):
    """Circular noise_entropy equals the wrapped normal's entropy (13 windings, 1e-8 nats)."""
    z = np.linspace(-math.pi, math.pi, 20001)[:-1]
    r = z[:, None] + 2.0 * math.pi * np.arange(-6, 7)[None, :]
    f = _normal_r(r, sigma).sum(axis=1)
    want = -(2 * math.pi / z.size) * float((f * np.log(f)).sum())
    got = noise_entropy(sigma, circular=True)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-8)
    assert got <= noise_entropy(sigma) + 1e-12
    assert got < math.log(2 * math.pi)


def test_mixed_entropy_of_a_gaussian():
    """mixed_entropy of a detection-weighted Gaussian gives the binary plus noise entropy."""
    z = np.arange(-10.0, 10.0, 0.01)
    d = 0.7
    f = d * _normal(z, np.zeros(1), 1.0)[:, 0]
    want = -d * math.log(d) - (1 - d) * math.log(1 - d) + d * noise_entropy(1.0)
    np.testing.assert_allclose(mixed_entropy(1 - d, f, 0.01), want, rtol=0, atol=1e-9)
    np.testing.assert_allclose(mixed_entropy(1.0, np.zeros(5), 0.1), 0.0, atol=0)


# --- 2-D: bearing sensors on a grid ------------------------------------------------------------

GRID2 = Grid(24, 24, 5.0)
ALT = 30.0
FOV = math.pi / 4
POSES = {
    "a": np.array([50.0, 60.0, 0.0]),
    "b-overlap": np.array([55.0, 64.0, math.pi / 3]),
    "c-disjoint": np.array([95.0, 60.0, math.pi / 2]),
    "d-disjoint-rolled": np.array([45.0, 18.0, -0.4]),
}
ROLLS = {"a": 0.0, "b-overlap": 0.15, "c-disjoint": 0.0, "d-disjoint-rolled": -0.2}


def _bearing_view(name: str, sensor: BearingSensor) -> DiscretizedSensor:
    corners = footprint_corners(POSES[name], ROLLS[name], ALT, FOV)
    return DiscretizedSensor.from_sensor(sensor, POSES[name], corners, GRID2.points)


def _blob_prior() -> np.ndarray:
    d = GRID2.points - np.array([65.0, 55.0])
    w = np.exp(-0.5 * (d**2).sum(axis=1) / 25.0**2) + 0.05
    return w / w.sum()


PRIORS2 = {"uniform": np.full(GRID2.nx * GRID2.ny, 1.0 / (GRID2.nx * GRID2.ny)),
           "blob": _blob_prior()}
PAIRS2 = {"overlap": ("a", "b-overlap"), "disjoint": ("a", "c-disjoint"),
          "disjoint-rolled": ("b-overlap", "d-disjoint-rolled")}


def test_2d_footprints_overlap_as_intended():
    """The 2-D set-up: 'overlap' pairs share cells, 'disjoint' pairs share none."""
    s = BearingSensor()
    for name, (a, b) in PAIRS2.items():
        va, vb = _bearing_view(a, s), _bearing_view(b, s)
        assert (va.p_detect > 0).sum() > 10 and (vb.p_detect > 0).sum() > 10
        shared = np.sum((va.p_detect > 0) & (vb.p_detect > 0))
        assert (shared > 5) if name == "overlap" else (shared == 0)


@pytest.mark.parametrize("pair", list(PAIRS2), ids=list(PAIRS2))
@pytest.mark.parametrize("prior_name", list(PRIORS2), ids=list(PRIORS2))
def test_2d_bearing_matches_brute_force(prior_name, pair):
    """Eq. 18 for BearingSensor views equals a wrapped-normal z-grid oracle (1e-7 nats)."""
    sensor = BearingSensor(p_miss=0.2, sigma=0.2)
    w = PRIORS2[prior_name]
    s1, s2 = (_bearing_view(k, sensor) for k in PAIRS2[pair])
    z = np.linspace(-math.pi, math.pi, 1601)[:-1]
    want = _oracle_mi(w, s1, s2, z, z[1] - z[0], _wrapped_normal)
    got = mutual_information(w, s1, s2)
    assert got > 1e-4
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-7)


@pytest.mark.parametrize("pair", list(PAIRS2), ids=list(PAIRS2))
@pytest.mark.parametrize("prior_name", list(PRIORS2), ids=list(PRIORS2))
def test_2d_bearing_bound_and_symmetry(prior_name, pair):
    """2-D bearings, paper noise: I > 0, symmetric, Î >= I; Eq. 20 if disjoint, Î > I if not."""
    sensor = BearingSensor()  # P_miss = 0.1, sigma = 0.05 rad
    w = PRIORS2[prior_name]
    s1, s2 = (_bearing_view(k, sensor) for k in PAIRS2[pair])
    i12 = mutual_information(w, s1, s2)
    assert i12 > 0
    np.testing.assert_allclose(mutual_information(w, s2, s1), i12, rtol=0, atol=1e-9)
    b12 = most_informative_bound(w, s1.p_detect > 0, s2)
    b21 = most_informative_bound(w, s2.p_detect > 0, s1)
    assert b12 >= i12 - 1e-9 and b21 >= i12 - 1e-9
    if pair == "overlap":
        assert min(b12, b21) > i12 + 1e-3
    else:
        np.testing.assert_allclose(disjoint_mutual_information(w, s1, s2), i12, rtol=0,
                                   atol=1e-7)


def test_2d_quadrature_converged():
    """2-D bearing I (full-circle and arc quadrature) is converged at 4 points per sigma."""
    w = PRIORS2["blob"]
    for sigma in (0.05, 0.3):
        sensor = BearingSensor(sigma=sigma)
        s1, s2 = _bearing_view("a", sensor), _bearing_view("b-overlap", sensor)
        np.testing.assert_allclose(mutual_information(w, s1, s2, points_per_sigma=4.0),
                                   mutual_information(w, s1, s2, points_per_sigma=16.0),
                                   rtol=0, atol=1e-7)


def test_circular_bearings_near_the_seam():
    """Bearings straddling ±pi (target west of the UAV) match the wrapped oracle."""
    sensor = BearingSensor(p_miss=0.1, sigma=0.1)
    pose = np.array([100.0, 60.0, math.pi])
    corners = footprint_corners(pose, 0.0, 60.0, FOV)
    s1 = DiscretizedSensor.from_sensor(sensor, pose, corners, GRID2.points)
    s2 = _bearing_view("b-overlap", sensor)
    assert np.any(s1.mean[s1.p_detect > 0] > 3.0) and np.any(s1.mean[s1.p_detect > 0] < -3.0)
    w = PRIORS2["blob"]
    z = np.linspace(-math.pi, math.pi, 3201)[:-1]
    np.testing.assert_allclose(mutual_information(w, s1, s2),
                               _oracle_mi(w, s1, s2, z, z[1] - z[0], _wrapped_normal),
                               rtol=0, atol=1e-4)


# --- input validation --------------------------------------------------------------------------

def _small(n: int = 5, **kw) -> DiscretizedSensor:
    args = {"p_detect": np.full(n, 0.5), "mean": np.arange(n, dtype=float), "sigma": 1.0}
    args.update(kw)
    return DiscretizedSensor(**args)


_BAD_SENSORS = {
    "p_detect-above-1": {"p_detect": np.array([0.5, 1.2, 0.1])},
    "p_detect-negative": {"p_detect": np.array([0.5, -0.1, 0.1])},
    "p_detect-nan": {"p_detect": np.array([0.5, np.nan, 0.1])},
    "sigma-zero": {"sigma": 0.0},
    "sigma-negative": {"sigma": -0.5},
    "sigma-nan": {"sigma": math.nan},
    "sigma-inf": {"sigma": math.inf},
    "circular-sigma-above-pi": {"sigma": 3.5, "circular": True},
    "mean-shape": {"mean": np.zeros(4)},
    "mean-nan": {"mean": np.array([0.0, np.nan, 1.0])},
    "p_detect-2d": {"p_detect": np.full((3, 1), 0.5), "mean": np.zeros((3, 1))},
}


@pytest.mark.parametrize("kw", list(_BAD_SENSORS.values()), ids=list(_BAD_SENSORS))
def test_sensor_validation(kw):
    """DiscretizedSensor rejects p_detect outside [0, 1], sigma <= 0 and bad shapes."""
    with pytest.raises(ValueError):
        _small(3, **kw)


_BAD_PRIORS = {
    "wrong-length": np.full(4, 0.25),
    "2d": np.full((5, 1), 0.2),
    "sums-to-2": np.full(5, 0.4),
    "sums-to-0.9": np.full(5, 0.18),
    "negative": np.array([0.5, 0.5, 0.2, -0.2, 0.0]),
    "nan": np.array([0.5, 0.5, np.nan, 0.0, 0.0]),
}


@pytest.mark.parametrize("prior", list(_BAD_PRIORS.values()), ids=list(_BAD_PRIORS))
def test_prior_validation(prior):
    """Every measure rejects a prior of the wrong shape, not summing to 1, or negative."""
    s = _small()
    calls = [
        lambda: mutual_information(prior, s, s),
        lambda: most_informative_bound(prior, np.ones(5, bool), s),
        lambda: disjoint_mutual_information(prior, s, s),
        lambda: observation_entropy(prior, s),
        lambda: expected_conditional_entropy(prior, s),
    ]
    for call in calls:
        with pytest.raises(ValueError):
            call()


def test_mismatched_sensors_and_region_rejected():
    """Sensors on different cell sets, and a region of the wrong shape, raise ValueError."""
    w = np.full(5, 0.2)
    a, b = _small(5), _small(6)
    with pytest.raises(ValueError):
        mutual_information(w, a, b)
    with pytest.raises(ValueError):
        disjoint_mutual_information(w, a, b)
    with pytest.raises(ValueError):
        most_informative_bound(w, np.ones(6, bool), a)
