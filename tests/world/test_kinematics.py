"""Tests of world.kinematics: exact constant-turn-rate arcs (Eq. 24) and roll (Eq. 25)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from world.kinematics import GRAVITY, roll_angle, rollout, step_pose, wrap_angle

V = 20.0
DT = 1.0
UMAX = 0.2


def _arc(pose, u, speed, dt):
    """Closed-form circular arc for u != 0 (independent oracle)."""
    x, y, psi = pose
    r = speed / u
    return np.array([
        x + r * (math.sin(psi + u * dt) - math.sin(psi)),
        y - r * (math.cos(psi + u * dt) - math.cos(psi)),
        psi + u * dt,
    ])


def _assert_pose_close(got, want, atol=1e-9):
    """Positions close and headings equal modulo 2 pi."""
    got = np.asarray(got)
    want = np.asarray(want)
    assert got.shape == want.shape
    assert_allclose(got[..., :2], want[..., :2], rtol=1e-12, atol=atol)
    assert_allclose(wrap_angle(got[..., 2] - want[..., 2]), 0.0, atol=1e-12)


@pytest.mark.parametrize("u", [0.2, -0.2, 0.05, -0.13, 1e-3],
                         ids=["left-max", "right-max", "left-gentle", "right-mid", "tiny-left"])
@pytest.mark.parametrize("psi", [0.0, 1.0, -2.5, 3.0], ids=["east", "psi1", "psi-2.5", "psi3"])
@pytest.mark.parametrize("dt", [1.0, 0.5], ids=["dt1", "dt0.5"])
def test_step_pose_matches_closed_form_arc(u, psi, dt):
    """step_pose equals the closed-form circular arc x + V/u (sin(psi+u dt) - sin psi), ..."""
    pose = np.array([12.0, -7.0, psi])
    got = step_pose(pose, u, V, dt, UMAX)
    _assert_pose_close(got, _arc(pose, u, V, dt), atol=1e-8)


@pytest.mark.parametrize("u", [0.0, 1e-12, -1e-12, 1e-15],
                         ids=["zero", "tiny-pos", "tiny-neg", "tinier"])
@pytest.mark.parametrize("psi", [0.0, 0.7, -2.0], ids=["east", "psi0.7", "psi-2"])
def test_step_pose_straight_line_at_zero_and_tiny_turn_rate(u, psi):
    """At u = 0 or |u| ~ 1e-12 the step is the straight line V dt (cos, sin) psi, no blow-up."""
    pose = np.array([3.0, 4.0, psi])
    got = step_pose(pose, u, V, DT, UMAX)
    want = np.array([3.0 + V * DT * math.cos(psi), 4.0 + V * DT * math.sin(psi), psi + u * DT])
    assert np.all(np.isfinite(got))
    _assert_pose_close(got, want, atol=1e-9)


def test_step_pose_travels_arc_length_v_dt():
    """The chord of one step has the exact arc-chord length 2 (V/u) sin(u dt / 2)."""
    u = np.linspace(-UMAX, UMAX, 41)
    pose = np.zeros((u.size, 3))
    got = step_pose(pose, u, V, DT, UMAX)
    chord = np.hypot(got[:, 0], got[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        want = np.where(u == 0, V * DT, 2.0 * V / u * np.sin(u * DT / 2.0))
    assert_allclose(chord, want, rtol=1e-12)


@pytest.mark.parametrize("u, u_eff", [(5.0, UMAX), (-5.0, -UMAX), (0.2000001, UMAX),
                                      (-0.35, -UMAX), (0.1, 0.1)],
                         ids=["big-left", "big-right", "just-above", "right-over", "in-range"])
def test_step_pose_clips_turn_rate(u, u_eff):
    """Commanded turn rates beyond +-max_turn_rate act as the bound."""
    pose = np.array([0.0, 0.0, 0.4])
    got = step_pose(pose, u, V, DT, UMAX)
    _assert_pose_close(got, step_pose(pose, u_eff, V, DT, UMAX))
    _assert_pose_close(got, _arc(pose, u_eff, V, DT), atol=1e-8)


def test_step_pose_heading_wrapped_across_pi():
    """A left turn through psi = pi gives a heading wrapped into [-pi, pi)."""
    pose = np.array([0.0, 0.0, math.pi - 0.05])
    got = step_pose(pose, UMAX, V, DT, UMAX)
    assert -math.pi <= got[2] < math.pi
    assert_allclose(got[2], -math.pi + 0.15, atol=1e-12)


def test_step_pose_heading_never_equals_plus_pi():
    """A right turn ending one ulp below -pi still yields a heading in [-pi, pi) (not +pi)."""
    psi0 = -2.9415926535897934  # psi0 - 0.2 rounds to nextafter(-pi, -inf)
    got = step_pose(np.array([0.0, 0.0, psi0]), -0.2, V, DT, UMAX)
    assert -math.pi <= got[2] < math.pi, f"heading {got[2]!r} outside [-pi, pi)"


@pytest.mark.parametrize("a", [0.0, math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 7.0, -7.0,
                               1e-17, -1e-17, float(np.nextafter(math.pi, 0.0)),
                               float(np.nextafter(-math.pi, -np.inf))],
                         ids=["zero", "pi", "-pi", "3pi", "-3pi", "7", "-7", "tiny", "-tiny",
                              "below-pi", "ulp-below-minus-pi"])
def test_wrap_angle_half_open_range(a):
    """wrap_angle lands in [-pi, pi) and differs from the input by a multiple of 2 pi."""
    w = float(wrap_angle(a))
    assert -math.pi <= w < math.pi, f"wrap_angle({a!r}) = {w!r}"
    k = (a - w) / (2.0 * math.pi)
    assert abs(k - round(k)) < 1e-12


def test_wrap_angle_vectorised_shape():
    """wrap_angle keeps the shape of its input and matches the scalar result."""
    a = np.random.default_rng(1).uniform(-50.0, 50.0, size=(4, 5, 6))
    w = wrap_angle(a)
    assert w.shape == a.shape
    assert np.all((w >= -math.pi) & (w < math.pi))
    assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    assert_allclose(np.sin(w), np.sin(a), atol=1e-12)


def test_rollout_equals_repeated_step_pose():
    """rollout over N steps equals N repeated step_pose calls (incl. clipping and wrapping)."""
    rng = np.random.default_rng(7)
    pose0 = np.array([100.0, -50.0, 2.9])
    controls = rng.uniform(-0.4, 0.4, size=25)  # some beyond the bound
    got = rollout(pose0, controls, V, DT, UMAX)
    assert got.shape == (25, 3)
    pose = pose0
    for n, u in enumerate(controls):
        pose = step_pose(pose, u, V, DT, UMAX)
        _assert_pose_close(got[n], pose, atol=1e-9)
    assert np.all((got[:, 2] >= -math.pi) & (got[:, 2] < math.pi))


def test_rollout_batch_of_poses_times_candidates_matches_loop():
    """rollout with poses (B,1,3) and controls (1,C,N) gives (B,C,N,3) equal to a loop."""
    rng = np.random.default_rng(11)
    b, c, n = 4, 6, 5
    poses = np.column_stack([rng.uniform(-500, 500, b), rng.uniform(-500, 500, b),
                             rng.uniform(-math.pi, math.pi, b)])
    controls = rng.uniform(-0.3, 0.3, size=(c, n))
    got = rollout(poses[:, None, :], controls[None, :, :], V, DT, UMAX)
    assert got.shape == (b, c, n, 3)
    for i in range(b):
        for j in range(c):
            pose = poses[i]
            for k in range(n):
                pose = step_pose(pose, controls[j, k], V, DT, UMAX)
                _assert_pose_close(got[i, j, k], pose, atol=1e-9)


def test_step_pose_batch_of_poses_times_candidates_matches_loop():
    """step_pose with poses (B,1,3) and turn rates (1,C) gives (B,C,3) equal to a loop."""
    rng = np.random.default_rng(12)
    poses = np.column_stack([rng.normal(0, 100, 3), rng.normal(0, 100, 3),
                             rng.uniform(-math.pi, math.pi, 3)])
    us = np.array([-0.5, -0.2, -0.01, 0.0, 0.07, 0.2, 0.9])
    got = step_pose(poses[:, None, :], us[None, :], V, DT, UMAX)
    assert got.shape == (3, us.size, 3)
    for i in range(3):
        for j in range(us.size):
            _assert_pose_close(got[i, j], step_pose(poses[i], us[j], V, DT, UMAX))


@pytest.mark.parametrize("u", [0.2, 0.05, -0.1, 0.0], ids=["0.2", "0.05", "-0.1", "zero"])
def test_roll_angle_coordinated_turn(u):
    """roll_angle = arctan(V u / g) (Eq. 25)."""
    assert_allclose(roll_angle(u, V), math.atan(V * u / GRAVITY), rtol=1e-14, atol=0.0)
    assert_allclose(roll_angle(u, V, gravity=3.7), math.atan(V * u / 3.7), rtol=1e-14)


def test_roll_angle_sign_and_symmetry():
    """Roll is positive in a left turn (u > 0), odd in u, zero at u = 0, vectorised."""
    u = np.linspace(-0.2, 0.2, 9)
    phi = roll_angle(u, V)
    assert phi.shape == u.shape
    assert np.all(phi[u > 0] > 0)
    assert np.all(phi[u < 0] < 0)
    assert_array_equal(phi[u == 0], 0.0)
    assert_allclose(phi, -phi[::-1], atol=1e-15)
    assert np.all(np.diff(phi) > 0)
    assert_allclose(roll_angle(0.2, 20.0), math.atan(4.0 / 9.81), rtol=1e-14)
