"""Hypothesis properties of the coupling measures (agents/coupling.py, Eq. 18-23).

Random priors (uniform, Gaussian mixtures, Dirichlet vectors), random regions (1-D intervals
of a scalar position sensor; 2-D camera footprints of a circular BearingSensor or a
RangeSensor on a small grid, and pairs of the two kinds: a team of different sensors),
random noise, altitudes and miss probabilities.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from agents.coupling import (
    DiscretizedSensor,
    disjoint_mutual_information,
    expected_conditional_entropy,
    most_informative_bound,
    mutual_information,
    observation_entropy,
)
from agents.grid import Grid
from world.footprint import footprint_corners
from world.sensors import BearingSensor, RangeSensor

FOV = math.pi / 4
CELL = 5.0
PRIOR_KINDS = ["uniform", "mixture", "dirichlet", "sparse-dirichlet"]


@dataclass
class Case:
    """A prior and two sensor views on the same cells."""

    prior: np.ndarray
    s1: DiscretizedSensor
    s2: DiscretizedSensor


def _prior(kind: str, points: np.ndarray, lo: np.ndarray, hi: np.ndarray,
           rng: np.random.Generator) -> np.ndarray:
    """A random probability vector over the n cell centres ``points`` (n, dim)."""
    n = points.shape[0]
    if kind == "uniform":
        w = np.ones(n)
    elif kind == "mixture":
        w = np.zeros(n)
        for _ in range(int(rng.integers(1, 4))):
            centre = rng.uniform(lo, hi)
            std = rng.uniform(0.05, 0.4) * float(np.max(hi - lo))
            d2 = ((points - centre) ** 2).sum(axis=1)
            w += rng.uniform(0.2, 1.0) * np.exp(-0.5 * d2 / std**2)
        w += 1e-12
    elif kind == "dirichlet":
        w = rng.dirichlet(np.ones(n))
    else:  # many exact zeros
        w = rng.dirichlet(np.full(n, 0.3)) * (rng.random(n) < 0.5)
        w[int(rng.integers(n))] += 0.1
    return w / w.sum()


# --- 1-D: scalar position sensors with interval regions ----------------------------------------

def _interval(draw, n: int, lo: int = 0, hi: int | None = None) -> np.ndarray:
    """A boolean interval of cells inside [lo, hi)."""
    hi = n if hi is None else hi
    a = draw(st.integers(lo, hi - 1))
    b = draw(st.integers(a + 1, hi))
    mask = np.zeros(n, dtype=bool)
    mask[a:b] = True
    return mask


def _scalar_sensor(draw, region: np.ndarray, xs: np.ndarray) -> DiscretizedSensor:
    p_miss = draw(st.floats(0.0, 0.9))
    sigma = draw(st.floats(0.2, 2.0))
    return DiscretizedSensor(p_detect=(1.0 - p_miss) * region, mean=xs.copy(), sigma=sigma)


@st.composite
def scalar_cases(draw, disjoint: bool = False) -> Case:
    """Two scalar sensors z = x + v on n cells of [0, 10] with interval regions."""
    n = draw(st.integers(30, 150))
    xs = (np.arange(n) + 0.5) * 10.0 / n
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    prior = _prior(draw(st.sampled_from(PRIOR_KINDS)), xs[:, None], np.zeros(1),
                   np.full(1, 10.0), rng)
    if disjoint:
        split = draw(st.integers(1, n - 1))
        r1, r2 = _interval(draw, n, 0, split), _interval(draw, n, split, n)
        if draw(st.booleans()):
            r1, r2 = r2, r1
    else:
        r1, r2 = _interval(draw, n), _interval(draw, n)
    return Case(prior, _scalar_sensor(draw, r1, xs), _scalar_sensor(draw, r2, xs))


# --- 2-D: bearing sensors on a small grid ------------------------------------------------------

def _uav_pose(draw, grid: Grid, near: np.ndarray | None) -> np.ndarray:
    """A random UAV pose (3,) over the grid (or up to 10 m off it); within 15 m of ``near``
    if given."""
    w, h = grid.nx * grid.cell, grid.ny * grid.cell
    if near is None:
        xy = [draw(st.floats(-10.0, w + 10.0)), draw(st.floats(-10.0, h + 10.0))]
    else:
        xy = [near[0] + draw(st.floats(-15.0, 15.0)), near[1] + draw(st.floats(-15.0, 15.0))]
    return np.array([*xy, draw(st.floats(-math.pi, math.pi))])


def _bearing_view(draw, grid: Grid, near: np.ndarray | None = None) -> DiscretizedSensor:
    """A circular BearingSensor's view of a random camera footprint."""
    pose = _uav_pose(draw, grid, near)
    corners = footprint_corners(pose, draw(st.floats(-0.35, 0.35)),
                                draw(st.floats(12.0, 45.0)), FOV)
    sensor = BearingSensor(p_miss=draw(st.floats(0.0, 0.9)), sigma=draw(st.floats(0.05, 0.8)),
                           circular=True)
    return DiscretizedSensor.from_sensor(sensor, pose, corners, grid.points)


def _range_view(draw, grid: Grid, near: np.ndarray | None = None) -> DiscretizedSensor:
    """A RangeSensor's view of a random camera footprint (slant range from its altitude)."""
    pose = _uav_pose(draw, grid, near)
    altitude = draw(st.floats(12.0, 45.0))
    corners = footprint_corners(pose, draw(st.floats(-0.35, 0.35)), altitude, FOV)
    sensor = RangeSensor(p_miss=draw(st.floats(0.0, 0.9)), sigma=draw(st.floats(0.5, 10.0)),
                         altitude=altitude)
    return DiscretizedSensor.from_sensor(sensor, pose, corners, grid.points)


@st.composite
def mixed_cases(draw, kinds: tuple[str, str] = ("bearing", "range")) -> Case:
    """Two views of sensors of the given kinds (in a random order) of random camera
    footprints on a grid of <= 16 x 16 cells, the second UAV often close to the first
    (overlapping footprints)."""
    grid = Grid(nx=draw(st.integers(6, 16)), ny=draw(st.integers(6, 16)), cell=CELL)
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    prior = _prior(draw(st.sampled_from(PRIOR_KINDS)), grid.points, grid.lo, grid.hi, rng)
    centre = np.array([draw(st.floats(0.0, grid.nx * CELL)), draw(st.floats(0.0, grid.ny * CELL))])
    view = {"bearing": _bearing_view, "range": _range_view}
    first, second = kinds if draw(st.booleans()) else kinds[::-1]
    s1 = view[first](draw, grid, centre)
    s2 = view[second](draw, grid, centre if draw(st.booleans()) else None)
    return Case(prior, s1, s2)


bearing_cases = functools.partial(mixed_cases, ("bearing", "bearing"))
any_case = st.one_of(scalar_cases(), bearing_cases(), mixed_cases(),
                     mixed_cases(("range", "range")))


def _info_x(prior: np.ndarray, s: DiscretizedSensor) -> float:
    """I(x; z) = H(z) - H(z | x)."""
    return observation_entropy(prior, s) - expected_conditional_entropy(prior, s)


def _without_mass_on(prior: np.ndarray, cells: np.ndarray) -> np.ndarray | None:
    """The prior with no mass on ``cells``, renormalised (None if nothing would remain)."""
    w = np.where(cells, 0.0, prior)
    total = w.sum()
    return None if total < 1e-9 else w / total


# --- properties --------------------------------------------------------------------------------

@settings(max_examples=80, deadline=None)
@given(case=any_case)
def test_information_non_negative_and_symmetric(case):
    """I(z1; z2) >= 0 and I(z1; z2) == I(z2; z1)."""
    i12 = mutual_information(case.prior, case.s1, case.s2)
    i21 = mutual_information(case.prior, case.s2, case.s1)
    assert i12 >= -1e-9
    np.testing.assert_allclose(i12, i21, rtol=0, atol=1e-9)


@settings(max_examples=80, deadline=None)
@given(case=any_case)
def test_bound_dominates_information(case):
    """Î >= I with either sensor replaced by the perfect sensor on its own region."""
    i = mutual_information(case.prior, case.s1, case.s2)
    b12 = most_informative_bound(case.prior, case.s1.p_detect > 0, case.s2)
    b21 = most_informative_bound(case.prior, case.s2.p_detect > 0, case.s1)
    assert b12 >= i - 1e-7
    assert b21 >= i - 1e-7


@settings(max_examples=120, deadline=None)
@given(case=mixed_cases())
def test_bound_dominates_information_for_a_bearing_and_a_range_sensor(case):
    """A team of different sensors: Î >= I for a bearing-only camera and a range sensor,
    whichever of the two is replaced by the perfect sensor on its footprint (the bound needs
    only that footprint, not the teammate's sensor model)."""
    i = mutual_information(case.prior, case.s1, case.s2)
    assume(i > 1e-6)                           # the footprints share probability mass
    b12 = most_informative_bound(case.prior, case.s1.p_detect > 0, case.s2)
    b21 = most_informative_bound(case.prior, case.s2.p_detect > 0, case.s1)
    assert b12 >= i - 1e-7
    assert b21 >= i - 1e-7


@settings(max_examples=60, deadline=None)
@given(case=scalar_cases(disjoint=True))
def test_eq20_equals_information_for_disjoint_intervals(case):
    """For disjoint 1-D ranges, Eq. 20 equals the numerical Eq. 18 information."""
    assert not np.any((case.s1.p_detect > 0) & (case.s2.p_detect > 0))
    np.testing.assert_allclose(disjoint_mutual_information(case.prior, case.s1, case.s2),
                               mutual_information(case.prior, case.s1, case.s2),
                               rtol=0, atol=1e-7)


@settings(max_examples=60, deadline=None)
@given(case=bearing_cases())
def test_eq20_equals_information_when_no_mass_is_seen_twice(case):
    """2-D footprints: with no prior mass where both see (disjoint in effect), Eq. 20 == I."""
    prior = _without_mass_on(case.prior, (case.s1.p_detect > 0) & (case.s2.p_detect > 0))
    assume(prior is not None)
    np.testing.assert_allclose(disjoint_mutual_information(prior, case.s1, case.s2),
                               mutual_information(prior, case.s1, case.s2), rtol=0, atol=1e-7)


@settings(max_examples=60, deadline=None)
@given(case=any_case)
def test_region_without_mass_gives_zero(case):
    """When sensor 1's region holds no probability, I = 0 and both bounds are 0."""
    r1 = case.s1.p_detect > 0
    prior = _without_mass_on(case.prior, r1)
    assume(prior is not None)
    assert abs(mutual_information(prior, case.s1, case.s2)) <= 1e-9
    assert abs(most_informative_bound(prior, r1, case.s2)) <= 1e-9
    assert abs(most_informative_bound(prior, case.s2.p_detect > 0, case.s1)) <= 1e-9


@settings(max_examples=80, deadline=None)
@given(case=any_case)
def test_data_processing_inequalities(case):
    """I(z1; z2) <= min(I(x; z1), I(x; z2)) and Î(z1; z2) <= I(x; z2), with I(x; z) >= 0."""
    ix1, ix2 = _info_x(case.prior, case.s1), _info_x(case.prior, case.s2)
    assert ix1 >= -1e-9 and ix2 >= -1e-9
    i = mutual_information(case.prior, case.s1, case.s2)
    assert i <= min(ix1, ix2) + 1e-7
    assert most_informative_bound(case.prior, case.s1.p_detect > 0, case.s2) <= ix2 + 1e-7
    assert most_informative_bound(case.prior, case.s2.p_detect > 0, case.s1) <= ix1 + 1e-7


@settings(max_examples=50, deadline=None)
@given(case=any_case)
def test_bound_with_everywhere_perfect_sensor_is_state_information(case):
    """A perfect sensor seeing every cell reveals x: Î(all cells; z2) = I(x; z2)."""
    everywhere = np.ones(case.s2.n, dtype=bool)
    np.testing.assert_allclose(most_informative_bound(case.prior, everywhere, case.s2),
                               _info_x(case.prior, case.s2), rtol=0, atol=1e-7)


@settings(max_examples=40, deadline=None)
@given(case=any_case)
def test_information_converged_in_quadrature(case):
    """I and Î change by < 1e-7 nats from 4 to 12 points per sigma."""
    r1 = case.s1.p_detect > 0
    np.testing.assert_allclose(mutual_information(case.prior, case.s1, case.s2, 4.0),
                               mutual_information(case.prior, case.s1, case.s2, 12.0),
                               rtol=0, atol=1e-7)
    np.testing.assert_allclose(most_informative_bound(case.prior, r1, case.s2, 4.0),
                               most_informative_bound(case.prior, r1, case.s2, 12.0),
                               rtol=0, atol=1e-7)
