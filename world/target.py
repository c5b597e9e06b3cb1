"""Target motion models.

A motion model moves true target positions (for the world) and describes the transition
density (for the agents' predict step, Eq. 28): here the Gaussian random walk. A vehicle on a
street map, which carries state of its own (its street, direction, speed, stops), is
:class:`world.streets.StreetTarget`; the agents' model of it is
:class:`agents.filter.RoadWalk`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["MotionModel", "RandomWalk", "draw_from_prior", "initial_belief", "prior_belief",
           "reflect_into"]


def reflect_into(xy: NDArray[np.float64], lo: ArrayLike, hi: ArrayLike) -> NDArray[np.float64]:
    """Mirror positions back into the box ``[lo, hi]`` (per axis), any number of reflections.

    xy : (..., 2) [m]; lo, hi : (2,) [m]. Matches the grid filter's reflecting border.
    """
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    span = hi - lo
    t = np.mod(xy - lo, 2.0 * span)
    return lo + np.where(t > span, 2.0 * span - t, t)


class MotionModel(ABC):
    """Interface of a target motion model."""

    @abstractmethod
    def sample(self, xy: ArrayLike, rng: np.random.Generator, lo: ArrayLike | None = None,
               hi: ArrayLike | None = None) -> NDArray[np.float64]:
        """Draw the next positions, (..., 2) [m] -> (..., 2) [m], reflected into [lo, hi]."""


@dataclass(frozen=True)
class RandomWalk(MotionModel):
    """Gaussian random walk: ``x_{k+1} = x_k + w``, ``w ~ N(0, q I_2)`` per step.

    q : variance per step per axis [m^2] (the paper: 10 m^2).
    """

    q: float = 10.0

    @property
    def std(self) -> float:
        """Standard deviation of one step per axis [m]."""
        return math.sqrt(self.q)

    def sample(self, xy: ArrayLike, rng: np.random.Generator, lo: ArrayLike | None = None,
               hi: ArrayLike | None = None) -> NDArray[np.float64]:
        xy = np.asarray(xy, dtype=float)
        out = xy + self.std * rng.standard_normal(xy.shape)
        if lo is not None and hi is not None:
            out = reflect_into(out, lo, hi)
        return out


def initial_belief(target, xs: ArrayLike, ys: ArrayLike) -> NDArray[np.float64]:
    """The agents' belief P(x_0) (ny, nx) before any observation: exactly ``1 / (nx ny)`` in
    every cell for a ``uniform`` prior (a search), else :func:`prior_belief` (tracking a
    known start, ``target.prior = "gaussian"`` with ``target.start = "fixed"``, or a search
    prior around a last known position)."""
    if target.prior == "uniform":
        nx, ny = len(np.asarray(xs)), len(np.asarray(ys))
        return np.full((ny, nx), 1.0 / (nx * ny))
    return prior_belief(target, xs, ys)


def prior_belief(target, xs: ArrayLike, ys: ArrayLike, true_start=None) -> NDArray[np.float64]:
    """The agents' initial belief P(x_0) (ny, nx) on cells with centres ``xs`` (nx,), ``ys``
    (ny,) [m], normalised, for a scenario's ``[target]`` section:

    - ``uniform``: every cell alike (a search with nothing known);
    - ``gaussian``: N(true start, prior_std^2 I) (tracking a just-detected target; needs
      ``true_start`` (2,));
    - ``lkp``: N(last known position, prior_std^2 I), a last known position the target has
      drifted from;
    - ``hypotheses``: three equal Gaussians of std prior_std whose centres lie prior_spread
      from the last known position at 90, 210 and 330 degrees.
    """
    gx, gy = np.meshgrid(np.asarray(xs, dtype=float), np.asarray(ys, dtype=float))
    if target.prior == "uniform":
        b = np.ones(gx.shape)
    elif target.prior == "gaussian":
        cx, cy = (target.start_x, target.start_y) if true_start is None else true_start
        b = np.exp(-0.5 * ((gx - cx) ** 2 + (gy - cy) ** 2) / target.prior_std**2)
    elif target.prior == "lkp":
        b = np.exp(-0.5 * ((gx - target.prior_x) ** 2 + (gy - target.prior_y) ** 2)
                   / target.prior_std**2)
    elif target.prior == "hypotheses":
        b = np.zeros(gx.shape)
        for deg in (90.0, 210.0, 330.0):
            a = math.radians(deg)
            cx = target.prior_x + target.prior_spread * math.cos(a)
            cy = target.prior_y + target.prior_spread * math.sin(a)
            b += np.exp(-0.5 * ((gx - cx) ** 2 + (gy - cy) ** 2) / target.prior_std**2)
    else:
        raise ValueError(f"unknown target.prior {target.prior!r}")
    total = b.sum()
    if not total > 0:
        raise ValueError(f"target.prior = {target.prior!r} puts no probability in the area")
    return b / total


def draw_from_prior(belief: ArrayLike, x0: float, y0: float, cell: float,
                    rng: np.random.Generator) -> NDArray[np.float64]:
    """A position (2,) [m] distributed as the gridded belief (ny, nx) on cells of side
    ``cell`` [m] from (x0, y0): a cell by its probability, then uniformly inside it — so the
    truth is drawn from exactly the prior the agents hold."""
    p = np.asarray(belief, dtype=float)
    flat = p.ravel() / p.sum()
    idx = int(np.searchsorted(np.cumsum(flat), rng.random(), side="right"))
    iy, ix = divmod(min(idx, flat.size - 1), p.shape[1])
    u = rng.random(2)
    return np.array([x0 + (ix + u[0]) * cell, y0 + (iy + u[1]) * cell])
