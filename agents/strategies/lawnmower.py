"""The parallel sweep ("lawnmower", the standard search pattern of the IAMSAR manual), as a
baseline: each UAV sweeps its own strip of the area with straight legs one footprint width
apart, flown with the turns it can actually make; no optimisation, no plans shared.

Agent j of M takes the j-th of M equal east-west strips. Its legs run north-south, spaced
``s = strip width / ceil(strip width / W) <= W`` (W the footprint's width at zero roll,
``2 h tan(fov / 2)``), from ``W / 2`` inside the south edge to ``W / 2`` inside the north edge,
so that the footprint reaches both. A U-turn of the fixed-wing UAV needs ``2 R = 2 V /
psi_dot_max`` (200 m by default), more than the spacing, so consecutive legs are at least
``ceil(2 R / s)`` legs apart (the legs are ordered by a search for such a sequence that
starts at the leg nearest the UAV), and each turn is flown outside the area, ``R`` beyond
the edge. The UAV follows the resulting path by pure pursuit of a point a fixed distance
ahead on it (proportional heading-rate control, Eq. 24 within the turn-rate bound). After
the last leg the path starts again.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from agents.strategies.base import Baseline
from world.kinematics import rollout, wrap_angle

__all__ = ["Lawnmower", "sweep_legs", "sweep_path"]

_LOOKAHEAD = 40.0   # pure pursuit: the point followed lies this far ahead on the path [m]
_GAIN = 1.0         # heading-rate gain toward that point [1/s]
_STEP = 5.0         # spacing of the path's points [m]


def sweep_legs(x_lo: float, x_hi: float, width: float, min_gap: float,
               start_x: float | None = None) -> tuple[NDArray, list]:
    """The legs' x positions (n,) [m] covering [x_lo, x_hi] with footprints of ``width``, and
    an order of them in which consecutive legs are at least ``min_gap`` [m] apart where such
    an order exists (else the largest gap that allows one), starting at the leg nearest
    ``start_x`` (default: the first)."""
    n = max(1, math.ceil((x_hi - x_lo) / width - 1e-9))
    s = (x_hi - x_lo) / n
    xs = x_lo + s * (np.arange(n) + 0.5)
    first = 0 if start_x is None else int(np.argmin(np.abs(xs - start_x)))
    k = min(math.ceil(min_gap / s - 1e-9), n)
    while k > 1:
        order = _order(n, k, first)
        if order is not None:
            return xs, order
        k -= 1
    return xs, list(range(first, n)) + list(range(first - 1, -1, -1))


def _order(n: int, k: int, first: int) -> list | None:
    """A sequence of 0 .. n-1 from ``first`` whose consecutive terms differ by at least k
    (depth-first search, nearest first), or None."""
    path, used = [first], [False] * n
    used[first] = True

    def extend() -> bool:
        if len(path) == n:
            return True
        last = path[-1]
        for nxt in sorted(range(n), key=lambda j: abs(j - last)):
            if not used[nxt] and abs(nxt - last) >= k:
                used[nxt] = True
                path.append(nxt)
                if extend():
                    return True
                path.pop()
                used[nxt] = False
        return False

    return path if extend() else None


def sweep_path(legs: NDArray, order: list, y_lo: float, y_hi: float, radius: float,
               north_first: bool = True) -> NDArray:
    """The sweep as points (P, 2) [m] every few metres: each leg from one end of [y_lo, y_hi]
    to the other, alternating north and south, joined outside that span ``radius`` beyond
    the end (where the UAV turns)."""
    pts = []
    north = north_first
    for i, leg in enumerate(order):
        x = float(legs[leg])
        a, b = (y_lo, y_hi) if north else (y_hi, y_lo)
        pts.append(_segment((x, a), (x, b)))
        if i + 1 < len(order):
            nx = float(legs[order[i + 1]])
            out = b + (radius if north else -radius)
            pts.append(_segment((x, b), (x, out)))
            pts.append(_segment((x, out), (nx, out)))
            pts.append(_segment((nx, out), (nx, b)))
        north = not north
    return np.concatenate(pts)


def _segment(a, b) -> NDArray:
    n = max(1, math.ceil(math.dist(a, b) / _STEP))
    f = np.arange(n)[:, None] / n
    return np.asarray(a, float) + f * (np.asarray(b, float) - np.asarray(a, float))


class Lawnmower(Baseline):
    """Baseline: every agent flies the parallel sweep of its own strip (module docstring)."""

    name = "lawnmower"

    def __init__(self, coupling: str = "individual", max_rounds: int = 1,
                 change_tol: float = 1e-3) -> None:
        super().__init__(coupling, max_rounds, change_tol)
        self.path: NDArray | None = None
        self.progress = 0           # index of the path point the UAV has reached

    def _build(self, view) -> None:
        sc = view.scenario
        g, u, m = sc.grid, sc.platform(view.id), sc.team.agents
        width = 2.0 * u.altitude * math.tan(0.5 * u.fov)
        radius = u.speed / u.max_turn_rate
        strip = g.width / m
        lo = g.x0 + view.id * strip
        # start at the leg nearest the UAV, heading the way it heads
        legs, order = sweep_legs(lo, lo + strip, width, 2.0 * radius, float(view.pose[0]))
        north = math.sin(view.pose[2]) >= 0.0
        self.path = sweep_path(legs, order, g.y0 + width / 2, g.y0 + g.height - width / 2,
                               radius, north_first=north)
        self.progress = 0

    def policy(self, view) -> NDArray:
        """Turn rates (T,) that follow the sweep from the UAV's pose over the horizon."""
        if self.path is None:
            self._build(view)
        sc = view.scenario
        u, dt = sc.platform(view.id), sc.world.dt
        pose = np.asarray(view.pose, dtype=float).copy()
        self.progress = self._advance(pose, self.progress)
        idx = self.progress
        out = np.zeros(view.planner.steps)
        for t in range(out.size):
            idx = self._advance(pose, idx)
            target = self.path[(idx + round(_LOOKAHEAD / _STEP)) % len(self.path)]
            err = wrap_angle(math.atan2(target[1] - pose[1], target[0] - pose[0]) - pose[2])
            out[t] = float(np.clip(_GAIN * err, -u.max_turn_rate, u.max_turn_rate))
            pose = rollout(pose, out[t:t + 1], u.speed, dt, u.max_turn_rate)[0]
        return out

    def _advance(self, pose: NDArray, idx: int) -> int:
        """The index of the path point nearest ``pose`` within the next 40 points from
        ``idx`` (the path runs on; after its end it starts again)."""
        n = len(self.path)
        window = (idx + np.arange(40)) % n
        d = ((self.path[window] - pose[:2]) ** 2).sum(axis=1)
        return int(window[int(np.argmin(d))])
