"""The value beyond the horizon: what each candidate can still sweep after it (a flight of
legs, arcs and U-turns over the coarse belief, discounted in time), and the sweep weights
of teammates flying straight on.

``horizon_reach`` is tested against its definition written as plain loops
(``_reach_oracle`` in ``tests/agents/test_terminal.py``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from agents.kernels.numerics import (
    _HELPER,
    _INLINE,
    _JIT,
    _PI,
    _atan2,
    _exp,
    _flush_off,
    _flush_on,
    _inside,
)

__all__ = ["horizon_reach", "reach_weights"]


@njit(**_INLINE)
def _bilinear(field, x0, y0, side, x, y):
    """``field`` (ny, nx) of coarse cells of ``side`` from (x0, y0), interpolated bilinearly
    between cell centres at (x, y) (held constant beyond the outer centres); 0 outside."""
    ny, nx = field.shape
    u = (x - x0) / side - 0.5
    v = (y - y0) / side - 0.5
    if u < -0.5 or v < -0.5 or u > nx - 0.5 or v > ny - 0.5:
        return 0.0
    u = min(max(u, 0.0), nx - 1.0)
    v = min(max(v, 0.0), ny - 1.0)
    i0 = min(int(v), ny - 1)
    j0 = min(int(u), nx - 1)
    i1 = min(i0 + 1, ny - 1)
    j1 = min(j0 + 1, nx - 1)
    fv = v - i0
    fu = u - j0
    return ((field[i0, j0] * (1.0 - fu) + field[i0, j1] * fu) * (1.0 - fv)
            + (field[i1, j0] * (1.0 - fu) + field[i1, j1] * fu) * fv)


@njit(**_INLINE)
def _swept(density, claim, x0, y0, side, lo_x, lo_y, hi_x, hi_y, corners, c, p_miss, x, y,
           box):
    """What a sweep at (x, y) finds [probability per m^2]: the density no teammate claims,
    less what candidate c's own footprints over the horizon take (P_miss a footprint; they
    lie inside ``box`` (4,), their bounding box); 0 outside the area."""
    if x < lo_x or x > hi_x or y < lo_y or y > hi_y:
        return 0.0
    v = _bilinear(density, x0, y0, side, x, y) * _bilinear(claim, x0, y0, side, x, y)
    if v > 0.0 and box[0] <= x <= box[2] and box[1] <= y <= box[3]:
        for q in range(corners.shape[1]):
            if _inside(corners[c, q], x, y):
                v *= p_miss
    return v


# _leg and _arc are compiled once each and called (not inlined into horizon_reach's four call
# sites): its compile 11 s to 6 s cold, its calls about 10 % slower (about 1 % of a run's
# CPU, estimated from their share of it)
@njit(**_HELPER)
def _leg(density, claim, x0, y0, side, lo_x, lo_y, hi_x, hi_y, corners, c, box, p_miss,
         speed, tau, step, x, y, ch, sh, t0, t_end, radius):
    """A straight leg from (x, y) along (ch, sh), from time t0 [s], to where it leaves the
    area (or the time runs out): the discounted density it sweeps (per metre of width) and
    where and when it ends, (value, x, y, t); and the same at its last point from which a
    turn of ``radius`` stays inside the area (value, x, y, t; t = -1 if there is none)."""
    acc = 0.0
    t = t0
    entered = False
    acc_in, x_in, y_in, t_in = 0.0, x, y, -1.0
    while t < t_end:
        x += step * ch
        y += step * sh
        t += step / speed
        if x < lo_x or x > hi_x or y < lo_y or y > hi_y:
            if entered:
                break
            continue
        entered = True
        acc += _swept(density, claim, x0, y0, side, lo_x, lo_y, hi_x, hi_y, corners, c,
                      p_miss, x, y, box) * _exp(-t / tau)
        fx, fy = x + radius * ch, y + radius * sh
        if lo_x <= fx <= hi_x and lo_y <= fy <= hi_y:
            acc_in, x_in, y_in, t_in = acc, x, y, t
    return acc, x, y, t, acc_in, x_in, y_in, t_in


@njit(**_HELPER)
def _arc(density, claim, x0, y0, side, lo_x, lo_y, hi_x, hi_y, corners, c, box, p_miss,
         speed, tau, step, cx, cy, a0, sign, radius, sweep, t0):
    """An arc about (cx, cy) of ``radius`` from the angle a0, turning ``sweep`` [rad] left
    (sign = 1) or right (-1), from time t0: the discounted density it sweeps."""
    acc = 0.0
    n = int(sweep * radius / step)
    for i in range(1, n + 1):
        a = a0 + sign * i * step / radius
        acc += _swept(density, claim, x0, y0, side, lo_x, lo_y, hi_x, hi_y, corners, c,
                      p_miss, cx + radius * math.cos(a), cy + radius * math.sin(a),
                      box) * _exp(-(t0 + i * step / speed) / tau)
    return acc


@njit(**_INLINE)
def _aim_turn(px, py, psi, ax, ay, radius, sign):
    """The signed turn [rad] that brings a UAV at (px, py) heading psi, turning left
    (sign = 1) or right (-1) on its circle of ``radius``, onto the straight line through
    (ax, ay): in (0, 2 pi) to the left, (-2 pi, 0) to the right; NaN if the point lies inside
    that circle."""
    cx = px - sign * radius * math.sin(psi)
    cy = py + sign * radius * math.cos(psi)
    dist = math.hypot(ax - cx, ay - cy)
    if dist <= radius:
        return math.nan
    phi = _atan2(ay - cy, ax - cx)
    a = phi - sign * math.acos(radius / dist)   # the tangent point's angle about the centre
    head = a + sign * 0.5 * _PI
    turn = (sign * (head - psi)) % (2.0 * _PI)
    return sign * turn


@njit(**_JIT)
def horizon_reach(density, claim, x0, y0, side, lo_x, lo_y, hi_x, hi_y, poses, corners,
                  p_miss, speed, turn_rate, width, tau, step, aims):
    """The probability each candidate can sweep after the horizon (C,): from its last pose,
    the best of its departures — straight on, turned by 45, 90, 135 or 180 degrees, or
    turned toward one of the points ``aims`` (A, 2) [m] (where the most probability lies) —
    each flown as the UAV flies it: an arc of radius R = V / turn_rate (toward an aim, turning
    left or right onto the tangent from the turn circle to it), a straight leg to the area's
    edge (from outside, the time to come back in passes first), then a U-turn (a half
    circle, pi R / V) onto a leg back max(2R, width) to the left or the right (the next strip
    of a sweep), the U-turn either at the edge or where its half circle stays inside the
    area; over ``3 tau`` of flight, sampled every ``step`` [m] along legs and arcs, each
    sample collecting ``density * claim * width * step`` (nothing outside the area),
    discounted by ``exp(-time / tau)``.

    density (ny, nx): the belief at the horizon's last step [probability per m^2] on coarse
    cells of ``side`` from (x0, y0), interpolated between cell centres; claim (ny, nx): the
    share no teammate sweeps sooner; the area [lo, hi]; poses (C, T, 3), corners (C, T, 4, 2)
    of the candidates' views: ground that the candidate's own footprints cover over the
    horizon keeps ``P_miss^n`` of its density (n footprints). [m], [m/s], [rad/s], [s].
    """
    old = _flush_on()
    n_cand, t_steps = poses.shape[0], poses.shape[1]
    out = np.zeros(n_cand)
    t_end = 3.0 * tau
    u_turn = _PI / turn_rate
    radius = speed / turn_rate
    aside = max(2.0 * radius, width)
    box = np.empty(4)
    for c in range(n_cand):
        px, py, psi = poses[c, t_steps - 1, 0], poses[c, t_steps - 1, 1], poses[c, t_steps - 1, 2]
        box[0], box[1] = corners[c, 0, 0, 0], corners[c, 0, 0, 1]
        box[2], box[3] = box[0], box[1]
        for q in range(corners.shape[1]):
            for v in range(corners.shape[2]):
                box[0] = min(box[0], corners[c, q, v, 0])
                box[1] = min(box[1], corners[c, q, v, 1])
                box[2] = max(box[2], corners[c, q, v, 0])
                box[3] = max(box[3], corners[c, q, v, 1])
        best = 0.0
        for d in range(8 + 2 * aims.shape[0]):
            if d < 8:
                turn = (d + 1) // 2 * (0.25 * _PI)
                delta = turn if d % 2 == 1 else -turn
            else:    # turning left (right) onto the tangent from the turn circle to the aim
                delta = _aim_turn(px, py, psi, aims[(d - 8) // 2, 0], aims[(d - 8) // 2, 1],
                                  radius, 1.0 if d % 2 == 0 else -1.0)
                if math.isnan(delta):
                    continue
                turn = abs(delta)
            head = psi + delta
            sign = 1.0 if delta >= 0.0 else -1.0      # left (counter-clockwise) or right
            cx = px - sign * radius * math.sin(psi)    # the turn's centre
            cy = py + sign * radius * math.cos(psi)
            v0 = _arc(density, claim, x0, y0, side, lo_x, lo_y, hi_x, hi_y, corners, c, box,
                      p_miss, speed, tau, step, cx, cy, psi - sign * 0.5 * _PI, sign, radius,
                      turn, 0.0)
            ch = math.cos(head)
            sh = math.sin(head)
            v1, x, y, t, v1_in, x_in, y_in, t_in = _leg(
                density, claim, x0, y0, side, lo_x, lo_y, hi_x, hi_y, corners, c, box, p_miss,
                speed, tau, step, cx + sign * radius * math.sin(head),
                cy - sign * radius * math.cos(head), ch, sh, turn / turn_rate, t_end, radius)
            v2 = v1
            for inside in (0, 1):       # the U-turn at the edge, or where it stays inside
                if inside == 1 and t_in < 0.0:
                    continue
                ux, uy, ut, uv = (x_in, y_in, t_in, v1_in) if inside == 1 else (
                    x - step * ch, y - step * sh, t, v1)
                if ut + u_turn >= t_end:
                    continue
                for lr in (-1.0, 1.0):   # back along the next strip, left or right
                    va = _arc(density, claim, x0, y0, side, lo_x, lo_y, hi_x, hi_y, corners,
                              c, box, p_miss, speed, tau, step, ux - lr * radius * sh,
                              uy + lr * radius * ch, head - lr * 0.5 * _PI, lr, radius, _PI,
                              ut)
                    vb = _leg(density, claim, x0, y0, side, lo_x, lo_y, hi_x, hi_y, corners,
                              c, box, p_miss, speed, tau, step, ux - lr * aside * sh,
                              uy + lr * aside * ch, -ch, -sh, ut + u_turn, t_end, radius)[0]
                    v2 = max(v2, uv + va + vb)
            best = max(best, v0 + v2)
        out[c] = best * width * step
    _flush_off(old)
    return out


@njit(**_JIT)
def reach_weights(poses, cxs, cys, speed, width, tau):
    """``e_k`` (P, K) of coarse cells (K = len(cys) * len(cxs)) for UAVs at poses (P, 3): how
    much of each cell the UAV sweeps if it flies straight on, ``exp(-time / tau)`` on the
    strip ahead of it (a Gaussian profile across it of std width / 2), 0 behind it."""
    n = poses.shape[0]
    ny, nx = cys.size, cxs.size
    out = np.zeros((n, ny * nx))
    for p in range(n):
        ch = math.cos(poses[p, 2])
        sh = math.sin(poses[p, 2])
        for i in range(ny):
            for e in range(nx):
                dx = cxs[e] - poses[p, 0]
                dy = cys[i] - poses[p, 1]
                along = dx * ch + dy * sh
                across = -dx * sh + dy * ch
                if along < -0.5 * width:
                    continue
                lat = across / (0.5 * width)
                out[p, i * nx + e] = (_exp(-0.5 * lat * lat)
                                      * _exp(-max(along, 0.0) / speed / tau))
    return out
