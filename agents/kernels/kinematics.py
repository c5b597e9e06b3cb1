"""Kinematics and footprints (Eq. 24, 25): the poses and rolled footprints of a batch of
candidate plans, and the steering target of the search's return (the nearest cell of
highest probability).

The NumPy references are :func:`world.kinematics.rollout`,
:func:`world.kinematics.roll_angle` and :func:`world.footprint.footprint_corners`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from agents.kernels.numerics import _JIT, _PI, _TWO_PI, _wrap

__all__ = ["nearest_max_cell", "track"]


@njit(**_JIT)
def track(pose, controls, speed, dt, umax, gravity, altitude, fov):
    """Views of C candidate plans: observation t from the pose after ``u_0 .. u_{t-1}`` (Eq. 24,
    exact arcs) with the roll of ``u_t`` (Eq. 25) and the rolled camera's footprint.

    pose (3,) [m, m, rad]; controls (C, T) [rad/s], clipped to ``umax``. Returns poses
    (C, T, 3) and corners (C, T, 4, 2) [m] (as ``RecedingHorizonPlanner.track`` with
    :func:`world.kinematics.rollout` and :func:`world.footprint.footprint_corners`).
    """
    n, t_steps = controls.shape
    poses = np.empty((n, t_steps, 3))
    corners = np.empty((n, t_steps, 4, 2))
    tf = math.tan(0.5 * fov)
    step = speed * dt
    for c in range(n):
        # cumulative sums as NumPy's rollout takes them: x0 + (dx_0 + dx_1 + ...)
        cum_psi = 0.0
        cum_x = 0.0
        cum_y = 0.0
        for t in range(t_steps):
            if t > 0:
                u = min(max(controls[c, t - 1], -umax), umax)
                dpsi = u * dt
                cum_psi += dpsi
                psi_end = pose[2] + cum_psi
                psi_start = psi_end - dpsi
                tt = dpsi / _TWO_PI
                yy = _PI * (tt if tt != 0.0 else 1e-20)
                length = step * (math.sin(yy) / yy)
                mid = psi_start + 0.5 * dpsi
                cum_x += length * math.cos(mid)
                cum_y += length * math.sin(mid)
                poses[c, t, 0] = pose[0] + cum_x
                poses[c, t, 1] = pose[1] + cum_y
                poses[c, t, 2] = _wrap(psi_end)
            else:
                poses[c, t, 0] = pose[0]
                poses[c, t, 1] = pose[1]
                poses[c, t, 2] = pose[2]
            x = poses[c, t, 0]
            y = poses[c, t, 1]
            u_t = min(max(controls[c, t], -umax), umax)
            phi = math.atan(speed * u_t / gravity)
            cphi = math.cos(phi)
            sphi = math.sin(phi)
            hc = math.cos(poses[c, t, 2])
            hs = math.sin(poses[c, t, 2])
            for q in range(4):
                sf = 1.0 if q < 2 else -1.0
                sr = 1.0 if (q == 0 or q == 3) else -1.0
                t_f = tf * sf
                t_r = tf * sr
                denom = cphi - t_r * sphi
                if denom <= 1e-9:
                    raise ValueError("footprint unbounded: |roll| + fov/2 must be below pi/2")
                a_f = altitude * t_f / denom
                a_r = altitude * (sphi + t_r * cphi) / denom
                corners[c, t, q, 0] = x + a_f * hc + a_r * hs
                corners[c, t, q, 1] = y + a_f * hs - a_r * hc
    return poses, corners


@njit(**_JIT)
def nearest_max_cell(field, px, py, xs, ys, rel):
    """The cell centre (x, y) [m] nearest to (px, py) among the cells where ``field``
    (ny, nx) is within a factor ``1 - rel`` of its maximum (first among equals)."""
    ny, nx = field.shape
    top = -np.inf
    for i in range(ny):
        for e in range(nx):
            if field[i, e] > top:
                top = field[i, e]
    floor = top * (1.0 - rel)
    best = np.inf
    bx, by = xs[0], ys[0]
    for i in range(ny):
        dy = ys[i] - py
        for e in range(nx):
            if field[i, e] >= floor:
                dx = xs[e] - px
                d2 = dx * dx + dy * dy
                if d2 < best:
                    best = d2
                    bx, by = xs[e], ys[i]
    return bx, by
