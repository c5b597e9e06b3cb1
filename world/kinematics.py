"""Fixed-wing UAV kinematics (Eq. 24) and the coordinated-turn roll (Eq. 25).

A pose is an array of shape ``(..., 3)``: ``[x, y, psi]`` with x east and y north in metres
and the heading psi in radians, counter-clockwise from the x axis. A positive turn rate turns
left (counter-clockwise).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["GRAVITY", "roll_angle", "rollout", "step_pose", "wrap_angle"]

GRAVITY = 9.81  # [m/s^2]


def wrap_angle(a: ArrayLike) -> NDArray[np.float64]:
    """Angles wrapped to ``[-pi, pi)`` [rad], any shape."""
    a = np.asarray(a, dtype=float)
    w = (a + np.pi) % (2.0 * np.pi) - np.pi
    # a hair below -pi rounds to +pi after the modulo: fold it back into the half-open range
    return np.where(w >= np.pi, -np.pi, w)


def _chord(psi: NDArray, dpsi: NDArray, step: NDArray | float) -> tuple[NDArray, NDArray]:
    """Displacement along a circular arc of length ``step`` turning by ``dpsi``.

    The exact chord of the arc is ``step * sinc(dpsi/2) * (cos, sin)(psi + dpsi/2)``, which is
    well conditioned as ``dpsi -> 0`` (the straight line), unlike ``V/u (sin(psi+u dt) - sin psi)``.
    """
    # np.sinc(t) = sin(pi t) / (pi t), so sinc(dpsi / (2 pi)) = sin(dpsi/2) / (dpsi/2).
    length = step * np.sinc(dpsi / (2.0 * np.pi))
    mid = psi + 0.5 * dpsi
    return length * np.cos(mid), length * np.sin(mid)


def step_pose(pose: ArrayLike, u: ArrayLike, speed: float, dt: float,
              max_turn_rate: float) -> NDArray[np.float64]:
    """Advance poses by one step of constant turn rate, integrated exactly (Eq. 24).

    ``x' = V cos psi, y' = V sin psi, psi' = u`` with ``|u| <= max_turn_rate``: over ``dt`` the
    UAV flies an arc of length ``V dt`` turning by ``u dt``.

    Parameters
    ----------
    pose : (..., 3) array, ``[x, y, psi]`` in [m, m, rad].
    u : array broadcastable with ``pose[..., 0]``, commanded turn rate [rad/s]; clipped to
        ``[-max_turn_rate, max_turn_rate]``.
    speed : V [m/s]. dt : step [s]. max_turn_rate : bound [rad/s].

    Returns
    -------
    (broadcast shape, 3) array: the poses after ``dt``; the heading is wrapped to [-pi, pi).
    """
    pose = np.asarray(pose, dtype=float)
    u = np.clip(np.asarray(u, dtype=float), -max_turn_rate, max_turn_rate)
    x, y, psi = pose[..., 0], pose[..., 1], pose[..., 2]
    dpsi = u * dt
    dx, dy = _chord(psi, dpsi, speed * dt)
    return np.stack(np.broadcast_arrays(x + dx, y + dy, wrap_angle(psi + dpsi)), axis=-1)


def rollout(pose: ArrayLike, controls: ArrayLike, speed: float, dt: float,
            max_turn_rate: float) -> NDArray[np.float64]:
    """Poses after each of N steps of a control sequence (Eq. 24, exact per step).

    Vectorised over any leading shape without a Python loop over steps: headings are a
    cumulative sum of ``u dt``, positions a cumulative sum of exact chords.

    Parameters
    ----------
    pose : (..., 3) start poses [m, m, rad].
    controls : (..., N) turn rates [rad/s], clipped to the bound; leading shapes broadcast.

    Returns
    -------
    (..., N, 3) array: pose after step 1 .. N.
    """
    pose = np.asarray(pose, dtype=float)
    u = np.clip(np.asarray(controls, dtype=float), -max_turn_rate, max_turn_rate)
    dpsi = u * dt                                               # (..., N)
    psi0 = pose[..., 2:3]                                       # (..., 1)
    psi_end = psi0 + np.cumsum(dpsi, axis=-1)                   # heading after each step
    psi_start = psi_end - dpsi
    dx, dy = _chord(psi_start, dpsi, speed * dt)
    x = pose[..., 0:1] + np.cumsum(dx, axis=-1)
    y = pose[..., 1:2] + np.cumsum(dy, axis=-1)
    return np.stack(np.broadcast_arrays(x, y, wrap_angle(psi_end)), axis=-1)


def roll_angle(u: ArrayLike, speed: float, gravity: float = GRAVITY) -> NDArray[np.float64]:
    """Coordinated-turn roll angle (Eq. 25): ``tan phi = V psi_dot / g``.

    Parameters
    ----------
    u : turn rate [rad/s], any shape (positive = left turn = left wing down, phi > 0).

    Returns
    -------
    phi [rad], same shape.
    """
    return np.arctan(speed * np.asarray(u, dtype=float) / gravity)
