"""Tests of :class:`agents.grid.Grid`: geometry, cell lookup and footprint masks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.grid import Grid
from world.footprint import footprint_corners, points_in_footprint
from world.scenario import GridParams

FOV = math.pi / 4

# A non-square grid with a non-zero origin, so that x/y and origin mix-ups show.
GRID = Grid(nx=24, ny=20, cell=5.0, x0=-30.0, y0=10.0)


def _square(cx: float, cy: float, half: float) -> np.ndarray:
    """An axis-aligned counter-clockwise square footprint."""
    return np.array([[cx + half, cy - half], [cx + half, cy + half],
                     [cx - half, cy + half], [cx - half, cy - half]])


def _oracle_mask(grid: Grid, corners: np.ndarray) -> np.ndarray:
    """points_in_footprint over every cell centre, reshaped to (..., ny, nx)."""
    inside = points_in_footprint(corners, grid.points)
    return inside.reshape((*np.shape(corners)[:-2], grid.ny, grid.nx))


def test_rejects_empty_axes_and_bad_cell():
    """Grid refuses zero cells on an axis and a non-positive or NaN cell size."""
    for kwargs in ({"nx": 0, "ny": 3, "cell": 1.0}, {"nx": 3, "ny": 0, "cell": 1.0},
                   {"nx": 3, "ny": 3, "cell": 0.0}, {"nx": 3, "ny": 3, "cell": -2.0},
                   {"nx": 3, "ny": 3, "cell": math.nan}):
        with pytest.raises(ValueError):
            Grid(**kwargs)


def test_geometry_properties():
    """shape, cell area, corners and cell-centre coordinates follow the module convention."""
    g = GRID
    assert g.shape == (20, 24)
    assert g.cell_area == 25.0
    np.testing.assert_array_equal(g.lo, [-30.0, 10.0])
    np.testing.assert_array_equal(g.hi, [-30.0 + 24 * 5.0, 10.0 + 20 * 5.0])
    np.testing.assert_allclose(g.xs, -30.0 + (np.arange(24) + 0.5) * 5.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(g.ys, 10.0 + (np.arange(20) + 0.5) * 5.0, rtol=0, atol=1e-12)


def test_points_are_row_major_cell_centres():
    """points[iy * nx + ix] is the centre (xs[ix], ys[iy]) of cell [iy, ix]."""
    g = GRID
    assert g.points.shape == (g.nx * g.ny, 2)
    for iy in range(g.ny):
        for ix in range(g.nx):
            np.testing.assert_array_equal(g.points[iy * g.nx + ix], [g.xs[ix], g.ys[iy]])


def test_from_params_matches_section():
    """Grid.from_params reads nx, ny, cell and origin from a GridParams section."""
    params = GridParams(x0=5.0, y0=-10.0, width=60.0, height=40.0, cell=2.0)
    g = Grid.from_params(params)
    assert (g.nx, g.ny, g.cell, g.x0, g.y0) == (30, 20, 2.0, 5.0, -10.0)


def test_cell_of_centres_and_clipping():
    """cell_of maps each centre to its own [iy, ix], cell edges to the upper cell, and clips."""
    g = GRID
    idx = g.cell_of(g.points)
    iy, ix = np.divmod(np.arange(g.nx * g.ny), g.nx)
    np.testing.assert_array_equal(idx, np.stack([iy, ix], -1))
    # the south-west corner of cell [3, 7] belongs to that cell
    np.testing.assert_array_equal(g.cell_of([g.x0 + 7 * g.cell, g.y0 + 3 * g.cell]), [3, 7])
    far = np.array([[-1e6, -1e6], [1e6, 1e6], [-1e6, 1e6], [1e6, -1e6]])
    np.testing.assert_array_equal(
        g.cell_of(far), [[0, 0], [g.ny - 1, g.nx - 1], [g.ny - 1, 0], [0, g.nx - 1]])


_FOOTPRINTS = {
    # camera footprints from the world model
    "level-inside": footprint_corners(np.array([20.0, 60.0, 0.0]), 0.0, 30.0, FOV),
    "rolled-rotated": footprint_corners(np.array([15.0, 55.0, 0.7]), 0.3, 40.0, FOV),
    "rolled-left": footprint_corners(np.array([40.0, 70.0, -2.0]), -0.35, 25.0, FOV),
    "partly-west": footprint_corners(np.array([-32.0, 50.0, 0.4]), 0.1, 30.0, FOV),
    "partly-north-east": footprint_corners(np.array([88.0, 118.0, 1.0]), 0.2, 40.0, FOV),
    "partly-south": footprint_corners(np.array([30.0, 8.0, 2.5]), 0.0, 30.0, FOV),
    "covers-grid": footprint_corners(np.array([30.0, 60.0, 0.0]), 0.0, 400.0, FOV),
    "outside-east": footprint_corners(np.array([140.0, 60.0, 0.0]), 0.0, 30.0, FOV),
    "outside-south-west": footprint_corners(np.array([-80.0, -40.0, 0.9]), 0.2, 30.0, FOV),
    # hand-made squares: edges through cell centres, and a square inside one cell
    "edges-on-centres": _square(-30.0 + 6.5 * 5.0, 10.0 + 8.5 * 5.0, 2 * 5.0),
    "within-one-cell": _square(-30.0 + 4.5 * 5.0, 10.0 + 4.5 * 5.0, 1.0),
    "between-centres": _square(-30.0 + 5.0 * 5.0, 10.0 + 5.0 * 5.0, 1.0),
}


@pytest.mark.parametrize("corners", list(_FOOTPRINTS.values()), ids=list(_FOOTPRINTS))
def test_footprint_mask_matches_oracle(corners):
    """footprint_mask equals points_in_footprint over all cell centres."""
    mask = GRID.footprint_mask(corners)
    assert mask.shape == GRID.shape and mask.dtype == bool
    np.testing.assert_array_equal(mask, _oracle_mask(GRID, corners))


def test_footprint_mask_expected_counts():
    """Sanity of the oracle cases: full cover, nothing outside, a 5x5 block on centres."""
    assert GRID.footprint_mask(_FOOTPRINTS["covers-grid"]).all()
    assert not GRID.footprint_mask(_FOOTPRINTS["outside-east"]).any()
    assert not GRID.footprint_mask(_FOOTPRINTS["outside-south-west"]).any()
    assert not GRID.footprint_mask(_FOOTPRINTS["between-centres"]).any()
    one = GRID.footprint_mask(_FOOTPRINTS["within-one-cell"])
    assert one.sum() == 1 and one[4, 4]
    block = GRID.footprint_mask(_FOOTPRINTS["edges-on-centres"])
    assert block.sum() == 25 and block[6:11, 4:9].all()
    partly = GRID.footprint_mask(_FOOTPRINTS["partly-west"])
    assert 0 < partly.sum() < GRID.footprint_mask(_FOOTPRINTS["level-inside"]).sum()


def test_footprint_mask_batch_matches_oracle():
    """A (2, 3, 4, 2) batch of footprints, mixing inside/partly/outside, gives per-item masks."""
    names = ["level-inside", "partly-west", "outside-east",
             "rolled-rotated", "outside-south-west", "partly-north-east"]
    corners = np.stack([_FOOTPRINTS[k] for k in names]).reshape(2, 3, 4, 2)
    mask = GRID.footprint_mask(corners)
    assert mask.shape == (2, 3, *GRID.shape)
    np.testing.assert_array_equal(mask, _oracle_mask(GRID, corners))
    for i, name in enumerate(names):
        np.testing.assert_array_equal(mask.reshape(6, *GRID.shape)[i],
                                      GRID.footprint_mask(_FOOTPRINTS[name]))


def test_footprint_mask_all_outside_batch_is_empty():
    """A batch whose footprints all miss the grid gives an all-False mask of the right shape."""
    corners = np.stack([_FOOTPRINTS["outside-east"], _FOOTPRINTS["outside-south-west"]])
    mask = GRID.footprint_mask(corners)
    assert mask.shape == (2, *GRID.shape)
    assert not mask.any()


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-60.0, 130.0), y=st.floats(-20.0, 150.0), psi=st.floats(-math.pi, math.pi),
       roll=st.floats(-0.5, 0.5), altitude=st.floats(5.0, 80.0),
       nx=st.integers(1, 16), ny=st.integers(1, 16), cell=st.sampled_from([2.5, 5.0, 7.0]))
def test_footprint_mask_property(x, y, psi, roll, altitude, nx, ny, cell):
    """footprint_mask equals the all-centres oracle for random camera footprints and grids."""
    grid = Grid(nx=nx, ny=ny, cell=cell, x0=-10.0, y0=5.0)
    corners = footprint_corners(np.array([x, y, psi]), roll, altitude, FOV)
    np.testing.assert_array_equal(grid.footprint_mask(corners), _oracle_mask(grid, corners))
