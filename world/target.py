"""Target motion models.

A motion model moves true target positions (for the world) and describes the transition
density (for the agents' predict step, Eq. 28). Only the Gaussian random walk exists now; a
structured model (a street grid) implements the same interface.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["MotionModel", "RandomWalk", "reflect_into"]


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
