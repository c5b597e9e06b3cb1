"""The cell-averaged likelihood of one observation on the grid (agents/filter.py,
cell_likelihood): what the filter fuses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.filter import cell_likelihood, update
from agents.grid import Grid
from world.footprint import footprint_corners
from world.sensors import BearingSensor

GRID = Grid(nx=60, ny=60, cell=5.0)
SENSOR = BearingSensor(p_miss=0.1, sigma=0.05)


def test_no_detection_removes_the_footprint_area_times_p_detect():
    """For z = ∅ the likelihood is 1 far from the footprint and 0.1 deep inside it, and the
    probability it removes adds up to (1 - P_miss) x the footprint's area in cells."""
    pose = np.array([151.3, 148.7, 0.4])
    corners = footprint_corners(pose, 0.1, 100.0, math.pi / 4)
    lik = cell_likelihood(SENSOR, math.nan, pose, corners, GRID, sub=8)
    assert lik[0, 0] == 1.0 and lik[-1, -1] == 1.0
    iy, ix = GRID.cell_of(pose[:2])
    assert lik[iy, ix] == pytest.approx(0.1)
    x, y = corners[:, 0], corners[:, 1]
    area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    removed = (1.0 - lik).sum() * GRID.cell_area
    assert removed == pytest.approx(0.9 * area, rel=0.01)


@pytest.mark.slow
def test_a_detection_is_zero_away_from_the_footprint_and_averages_over_the_cell():
    """A detection has likelihood 0 on cells the footprint does not touch. On a cell the
    footprint's edge cuts (its centre outside, 28 % of it inside) the centre value is 0 but
    the cell average is not; the average converges as the sub-sampling grows, and the
    default (4 x 4) is within 15 % of it."""
    pose = np.array([150.0, 150.0, 0.0])
    corners = footprint_corners(pose, 0.0, 100.0, math.pi / 4)
    z = 0.3
    lik = {sub: cell_likelihood(SENSOR, z, pose, corners, GRID, sub=sub) for sub in
           (1, 4, 32, 128)}
    assert lik[4][0, 0] == 0.0
    iy, ix = 31, 38                      # x from 190 to 195 m; the footprint ends at 191.4 m
    assert lik[1][iy, ix] == 0.0
    exact = lik[128][iy, ix]
    assert exact > 0.1
    assert lik[32][iy, ix] == pytest.approx(exact, rel=0.01)
    assert lik[4][iy, ix] == pytest.approx(exact, rel=0.15)


def test_two_detections_in_a_sliver_without_cell_centres_keep_the_target():
    """Two footprints that overlap in a strip narrower than a cell and holding no cell centre
    both detect a target in the strip: centre-decided likelihoods leave the belief no mass
    anywhere (a collapse), the cell-averaged ones keep it on the strip's cells."""
    pose1 = np.array([100.0, 150.0, 0.0])
    pose2 = np.array([180.5, 150.0, 0.0])
    c1 = footprint_corners(pose1, 0.0, 100.0, math.pi / 4)
    c2 = footprint_corners(pose2, 0.0, 100.0, math.pi / 4)
    strip = (c2[:, 0].min(), c1[:, 0].max())           # the x-extent both footprints share
    assert 0 < strip[1] - strip[0] < GRID.cell
    assert not np.any((GRID.xs > strip[0]) & (GRID.xs < strip[1]))
    target = np.array([0.5 * sum(strip), 150.0])
    z1 = math.atan2(target[1] - pose1[1], target[0] - pose1[0])
    z2 = math.atan2(target[1] - pose2[1], target[0] - pose2[0])
    prior = np.full(GRID.shape, 1.0 / GRID.nx / GRID.ny)
    centre = [SENSOR.likelihood(z, p, c, GRID.points).reshape(GRID.shape)
              for z, p, c in ((z1, pose1, c1), (z2, pose2, c2))]
    _, collapsed = update(prior, centre, on_collapse="reset")
    assert collapsed
    averaged = [cell_likelihood(SENSOR, z, p, c, GRID)
                for z, p, c in ((z1, pose1, c1), (z2, pose2, c2))]
    post, collapsed = update(prior, averaged, on_collapse="reset")
    assert not collapsed
    iy, ix = GRID.cell_of(target)
    assert post[iy, ix] >= post.max() * (1.0 - 1e-9)
