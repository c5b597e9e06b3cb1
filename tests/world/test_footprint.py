"""Tests of world.footprint: the rolled camera's ground quadrilateral and point membership."""

from __future__ import annotations

import math

import numpy as np
import pytest
from matplotlib.path import Path as MplPath
from numpy.testing import assert_allclose, assert_array_equal

from world.footprint import footprint_corners, inside_footprint, points_in_footprint
from world.kinematics import roll_angle

H = 100.0
FOV = math.pi / 4
V = 20.0

HEADINGS = [0.0, 0.3, math.pi / 2, 2.5, -math.pi, -1.2]
HEADING_IDS = ["east", "psi0.3", "north", "psi2.5", "west", "psi-1.2"]


def _signed_area(c):
    """Shoelace signed area of a polygon (n, 2); positive when counter-clockwise."""
    x, y = c[:, 0], c[:, 1]
    return 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)


def _centroid(c):
    """Area centroid of a simple polygon (n, 2)."""
    x, y = c[:, 0], c[:, 1]
    cross = x * np.roll(y, -1) - np.roll(x, -1) * y
    a = 0.5 * np.sum(cross)
    cx = np.sum((x + np.roll(x, -1)) * cross) / (6.0 * a)
    cy = np.sum((y + np.roll(y, -1)) * cross) / (6.0 * a)
    return np.array([cx, cy])


def _frame(psi):
    """Forward and right unit vectors on the ground."""
    return np.array([math.cos(psi), math.sin(psi)]), np.array([math.sin(psi), -math.cos(psi)])


def _in_triangle(p, a, b, c):
    """Barycentric point-in-triangle test (independent oracle), p (n, 2)."""
    v0, v1, v2 = c - a, b - a, p - a
    d00, d01, d11 = v0 @ v0, v0 @ v1, v1 @ v1
    d20, d21 = v2 @ v0, v2 @ v1
    den = d00 * d11 - d01 * d01
    s = (d11 * d20 - d01 * d21) / den
    t = (d00 * d21 - d01 * d20) / den
    return (s >= 0) & (t >= 0) & (s + t <= 1)


def _edge_distance(corners, p):
    """Distance of each point (n, 2) to the nearest edge of the quadrilateral."""
    d = np.full(len(p), np.inf)
    for i in range(4):
        a, b = corners[i], corners[(i + 1) % 4]
        ab = b - a
        t = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
        d = np.minimum(d, np.linalg.norm(p - (a + t[:, None] * ab), axis=1))
    return d


@pytest.mark.parametrize("psi", HEADINGS, ids=HEADING_IDS)
def test_zero_roll_is_centred_square(psi):
    """At zero roll the footprint is a square of side 2 h tan(fov/2) centred under the UAV."""
    pose = np.array([40.0, -25.0, psi])
    c = footprint_corners(pose, 0.0, H, FOV)
    assert c.shape == (4, 2)
    side = 2.0 * H * math.tan(FOV / 2)
    edges = np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1)
    assert_allclose(edges, side, rtol=1e-12)
    assert_allclose(np.linalg.norm(c[0] - c[2]), side * math.sqrt(2), rtol=1e-12)
    assert_allclose(np.linalg.norm(c[1] - c[3]), side * math.sqrt(2), rtol=1e-12)
    assert_allclose(c.mean(axis=0), pose[:2], atol=1e-9)
    assert_allclose(_signed_area(c), side**2, rtol=1e-12)
    f, r = _frame(psi)
    half = side / 2
    want = pose[:2] + half * np.array([f + r, f - r, -f - r, -f + r])
    assert_allclose(c, want, atol=1e-9)  # front-right, front-left, back-left, back-right


@pytest.mark.parametrize("roll", [0.0, 0.3, -0.3, 0.7, -1.0],
                         ids=["level", "left-bank", "right-bank", "steep-left", "steep-right"])
@pytest.mark.parametrize("psi", HEADINGS, ids=HEADING_IDS)
def test_corners_counter_clockwise_and_convex(roll, psi):
    """Corners are counter-clockwise (positive signed area) and form a convex quadrilateral."""
    c = footprint_corners(np.array([0.0, 0.0, psi]), roll, H, FOV)
    assert _signed_area(c) > 0
    e = np.roll(c, -1, axis=0) - c
    turn = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
    assert np.all(turn > 0), "every corner must turn left (strictly convex, CCW)"


@pytest.mark.parametrize("u", [0.2, 0.05, -0.05, -0.2],
                         ids=["left-max", "left-gentle", "right-gentle", "right-max"])
@pytest.mark.parametrize("psi", HEADINGS, ids=HEADING_IDS)
def test_turn_slides_footprint_outward(u, psi):
    """In a left turn the footprint centroid moves right of the heading (away from the turn
    centre), in a right turn to the left."""
    pose = np.array([10.0, 20.0, psi])
    phi = float(roll_angle(u, V))
    c = footprint_corners(pose, phi, H, FOV)
    f, r = _frame(psi)
    cen = _centroid(c) - pose[:2]
    lateral = cen @ r
    assert np.sign(lateral) == np.sign(u)
    assert abs(lateral) > 0.5 * H * abs(math.tan(phi))
    assert abs(cen @ f) < 1e-9  # symmetric fore-aft
    radius = V / abs(u)
    centre = pose[:2] - np.sign(u) * radius * r  # turn centre on the inside of the turn
    assert np.linalg.norm(_centroid(c) - centre) > radius


@pytest.mark.parametrize("roll", [0.05, 0.2, 0.4, -0.3], ids=["0.05", "0.2", "0.4", "-0.3"])
def test_centroid_shift_is_h_tan_roll_at_small_fov(roll):
    """At a small field of view the footprint centre is displaced sideways by h tan(phi)."""
    psi = 0.8
    c = footprint_corners(np.array([0.0, 0.0, psi]), roll, H, 0.02)
    _, r = _frame(psi)
    assert_allclose(_centroid(c) @ r, H * math.tan(roll), rtol=1e-3)


@pytest.mark.parametrize("roll", [0.2, -0.2, 0.6], ids=["left", "right", "steep-left"])
def test_banked_footprint_wider_on_outer_side(roll):
    """A banked footprint is a trapezoid, its outer (low-wing-away) edge longer than the inner."""
    c = footprint_corners(np.array([0.0, 0.0, 0.0]), roll, H, FOV)
    right_edge = np.linalg.norm(c[0] - c[3])  # front-right to back-right
    left_edge = np.linalg.norm(c[1] - c[2])   # front-left to back-left
    if roll > 0:
        assert right_edge > left_edge
    else:
        assert left_edge > right_edge
    # the two parallel sides of the trapezoid run along the heading (here the x axis)
    assert_allclose(c[0, 1], c[3, 1], atol=1e-9)
    assert_allclose(c[1, 1], c[2, 1], atol=1e-9)


def test_opposite_roll_is_mirror_image():
    """Rolling by -phi mirrors the footprint about the flight line."""
    a = footprint_corners(np.array([0.0, 0.0, 0.0]), 0.35, H, FOV)
    b = footprint_corners(np.array([0.0, 0.0, 0.0]), -0.35, H, FOV)
    mirrored = a[[1, 0, 3, 2]] * np.array([1.0, -1.0])  # reflect y, restore CCW order
    assert_allclose(b, mirrored, atol=1e-9)


def test_footprint_vectorised_matches_loop():
    """footprint_corners over (B,3) poses and (B,) rolls equals per-pose calls."""
    rng = np.random.default_rng(3)
    poses = np.column_stack([rng.uniform(-300, 300, 8), rng.uniform(-300, 300, 8),
                             rng.uniform(-math.pi, math.pi, 8)])
    rolls = rng.uniform(-0.5, 0.5, 8)
    got = footprint_corners(poses, rolls, H, FOV)
    assert got.shape == (8, 4, 2)
    for i in range(8):
        assert_allclose(got[i], footprint_corners(poses[i], rolls[i], H, FOV), atol=1e-12)
    grid = footprint_corners(poses[:, None, :], rolls[None, :], H, FOV)
    assert grid.shape == (8, 8, 4, 2)
    assert_allclose(grid[2, 5], footprint_corners(poses[2], rolls[5], H, FOV), atol=1e-12)


@pytest.mark.parametrize("roll", [math.pi / 2 - FOV / 2, -(math.pi / 2 - FOV / 2), 1.3, -1.5],
                         ids=["at-limit-left", "at-limit-right", "beyond-left", "beyond-right"])
def test_unbounded_footprint_raises(roll):
    """A roll with |phi| + fov/2 >= pi/2 (the pyramid reaches the horizon) raises ValueError."""
    with pytest.raises(ValueError, match="unbounded"):
        footprint_corners(np.array([0.0, 0.0, 0.0]), roll, H, FOV)


def test_unbounded_raises_in_a_batch():
    """One unbounded footprint in a batch raises ValueError."""
    poses = np.zeros((3, 3))
    with pytest.raises(ValueError):
        footprint_corners(poses, np.array([0.0, 0.2, 1.2]), H, FOV)


@pytest.mark.parametrize("roll, psi", [(0.0, 0.0), (0.38, 1.0), (-0.6, -2.2), (0.9, 3.0)],
                         ids=["level", "left-bank", "right-bank", "steep"])
def test_points_in_footprint_matches_oracles(roll, psi):
    """points_in_footprint agrees with matplotlib's Path and a barycentric triangle test."""
    rng = np.random.default_rng(21)
    pose = np.array([50.0, -30.0, psi])
    c = footprint_corners(pose, roll, H, FOV)
    lo, hi = c.min(axis=0), c.max(axis=0)
    pad = 0.3 * (hi - lo)
    pts = rng.uniform(lo - pad, hi + pad, size=(4000, 2))
    got = points_in_footprint(c, pts)
    assert got.shape == (4000,)
    assert got.dtype == bool
    clear = _edge_distance(c, pts) > 1e-6
    mpl = MplPath(np.vstack([c, c[:1]]), closed=True).contains_points(pts, radius=0.0)
    tri = _in_triangle(pts, c[0], c[1], c[2]) | _in_triangle(pts, c[0], c[2], c[3])
    assert_array_equal(got[clear], mpl[clear])
    assert_array_equal(got[clear], tri[clear])
    assert 0.1 < got.mean() < 0.9  # both classes are exercised


def test_points_in_footprint_batch_and_edges():
    """Batched corners (B,4,2) give (B,n); corners, edge midpoints and the centre are inside."""
    poses = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 1.0], [-50.0, 80.0, -2.0]])
    rolls = np.array([0.0, 0.3, -0.4])
    c = footprint_corners(poses, rolls, H, FOV)
    probe = np.vstack([c[1], 0.5 * (c[1] + np.roll(c[1], -1, axis=0)), c[1].mean(axis=0)])
    got = points_in_footprint(c, probe)
    assert got.shape == (3, 9)
    assert np.all(got[1])
    for b in range(3):
        assert_array_equal(got[b], inside_footprint(c[b], probe[:, 0], probe[:, 1]))
    far = np.array([[1e4, 1e4]])
    assert not np.any(points_in_footprint(c, far))


def test_inside_footprint_broadcasts_scalar_points():
    """inside_footprint with one corner set and grid arrays x, y returns the grid shape."""
    c = footprint_corners(np.array([0.0, 0.0, 0.0]), 0.0, H, FOV)
    half = H * math.tan(FOV / 2)
    xs, ys = np.meshgrid(np.linspace(-2 * half, 2 * half, 41), np.linspace(-2 * half, 2 * half, 41))
    got = inside_footprint(c, xs, ys)
    assert got.shape == xs.shape
    want = (np.abs(xs) <= half + 1e-9) & (np.abs(ys) <= half + 1e-9)
    assert_array_equal(got, want)
