"""The camera footprint: the rolled square view pyramid intersected with the ground.

The camera looks straight down along the body's down axis, with a square field of view of
full angle ``fov``. Rolling the aircraft by ``phi`` about its forward axis (Eq. 25, positive in
a left turn, left wing down) tilts the down axis towards the right wing tip, so the footprint
slides *outward* from the turn centre and becomes a trapezoid, wider on the outer side.

Derivation, with f = (cos psi, sin psi) forward, r = (sin psi, -cos psi) to the right on the
ground and t_f, t_r = +-tan(fov/2) the corner slopes: the corner ray in world axes is
``t_f f + (sin phi + t_r cos phi) r - (cos phi - t_r sin phi) z_up``; from height h it meets
the ground at the horizontal offset
``h / (cos phi - t_r sin phi) * (t_f f + (sin phi + t_r cos phi) r)``.
At phi = 0 that is a square of side 2 h tan(fov/2) centred under the UAV.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from world.kinematics import roll_angle

__all__ = ["footprint_corners", "inside_footprint", "max_reach", "points_in_footprint",
           "view_footprints"]

# Corner slopes (t_f, t_r) in the order front-right, front-left, back-left, back-right:
# counter-clockwise on the ground.
_CORNER_SIGNS = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]])


def footprint_corners(pose: ArrayLike, roll: ArrayLike, altitude: float,
                      fov: float) -> NDArray[np.float64]:
    """Ground corners of the camera footprint.

    Parameters
    ----------
    pose : (..., 3) UAV poses ``[x, y, psi]`` [m, m, rad].
    roll : roll angle phi [rad], broadcastable with ``pose[..., 0]``; must satisfy
        ``|phi| + fov/2 < pi/2`` (otherwise the pyramid reaches the horizon).
    altitude : h [m]. fov : full field-of-view angle [rad].

    Returns
    -------
    (..., 4, 2) array of ground corners [m], counter-clockwise: front-right, front-left,
    back-left, back-right.
    """
    pose = np.asarray(pose, dtype=float)
    phi = np.asarray(roll, dtype=float)[..., None]             # (..., 1)
    psi = pose[..., 2:3]
    t = np.tan(0.5 * fov)
    t_f, t_r = t * _CORNER_SIGNS[:, 0], t * _CORNER_SIGNS[:, 1]  # (4,)
    cphi, sphi = np.cos(phi), np.sin(phi)
    denom = cphi - t_r * sphi                                  # (..., 4)
    if np.any(denom <= 1e-9):
        raise ValueError("footprint unbounded: |roll| + fov/2 must be below pi/2")
    a_f = altitude * t_f / denom                               # forward offset [m]
    a_r = altitude * (sphi + t_r * cphi) / denom               # rightward offset [m]
    c, s = np.cos(psi), np.sin(psi)
    gx = pose[..., 0:1] + a_f * c + a_r * s
    gy = pose[..., 1:2] + a_f * s - a_r * c
    return np.stack([gx, gy], axis=-1)


def view_footprints(poses: ArrayLike, controls: ArrayLike, uav,
                    gravity: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The roll (Eq. 25) and the camera footprint of UAVs flying ``controls`` at ``poses``:
    the one place the two are computed from a scenario's platform.

    ``poses`` (..., 3) [m, m, rad]; ``controls`` turn rates [rad/s], broadcastable with
    ``poses[..., 0]``; ``uav`` the platform (``speed`` [m/s], ``altitude`` [m], ``fov``
    [rad], e.g. :class:`world.scenario.UAVParams`); ``gravity`` [m/s^2]. Returns the roll
    angles (...) [rad] and the corners (..., 4, 2) [m].
    """
    roll = roll_angle(np.asarray(controls, dtype=float), uav.speed, gravity)
    return roll, footprint_corners(poses, roll, uav.altitude, uav.fov)


def max_reach(uav, gravity: float) -> float:
    """The farthest a footprint corner can lie from its UAV's ground position [m]: at the
    largest roll, ``uav.max_turn_rate`` [rad/s] (Eq. 25), or level."""
    _, c = view_footprints(np.zeros(3), np.array([0.0, uav.max_turn_rate]), uav, gravity)
    return float(np.sqrt((c**2).sum(axis=-1)).max())


def inside_footprint(corners: ArrayLike, x: ArrayLike, y: ArrayLike) -> NDArray[np.bool_]:
    """Elementwise: is point ``(x, y)`` inside (or on the edge of) the quadrilateral?

    corners : (..., 4, 2) counter-clockwise corners [m]; x, y : arrays broadcastable with
    ``corners.shape[:-2]`` [m]. Returns a bool array of the broadcast shape.
    """
    corners = np.asarray(corners, dtype=float)
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    inside = np.ones(np.broadcast_shapes(corners.shape[:-2], x.shape, y.shape), dtype=bool)
    for i in range(4):
        ax, ay = corners[..., i, 0], corners[..., i, 1]
        bx, by = corners[..., (i + 1) % 4, 0], corners[..., (i + 1) % 4, 1]
        # cross(b - a, p - a) >= 0: the point is left of (inside) a counter-clockwise edge
        inside &= (bx - ax) * (y - ay) - (by - ay) * (x - ax) >= -1e-9
    return inside


def points_in_footprint(corners: ArrayLike, points: ArrayLike) -> NDArray[np.bool_]:
    """Which of ``n`` points lie inside each footprint.

    corners : (..., 4, 2) counter-clockwise corners [m]; points : (n, 2) [m].
    Returns (..., n) bool.
    """
    corners = np.asarray(corners, dtype=float)
    points = np.asarray(points, dtype=float)
    return inside_footprint(corners[..., None, :, :], points[:, 0], points[:, 1])
