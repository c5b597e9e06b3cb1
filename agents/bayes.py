"""The contract of a Bayes filter of the target, met by every filter of that role.

Two filters meet it: the agents' grid filter (:class:`agents.filter.GridFilter`, Eq. 27-29
on the cells) and the particle filter of the true street vehicle
(:class:`agents.particles.StreetParticles`, the same recursion by Monte Carlo). Whatever
scores, fuses or wraps a filter (the street-filter comparison, a test that every filter
must pass) talks to this contract only.

One step of a filter is: :meth:`BayesFilter.fuse` the step's measurements (every UAV's,
in agent order; Eq. 27 with the likelihood of Eq. 26 / Eq. 19, averaged over a cell on the
grid, Eq. 29), read the posterior, then :meth:`BayesFilter.predict` to the next step
(Eq. 28).

The belief is always offered as cell probabilities on :attr:`BayesFilter.grid`, so that
filters of different kinds are scored by the same code; a filter may hold it in another
form (weighted particles) and bin it on demand.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.grid import Grid
from world.sensors import Sensor

__all__ = ["BayesFilter", "Measurement", "measurements"]


@dataclass(frozen=True, eq=False)
class Measurement:
    """One UAV's observation of a step, as a filter fuses it.

    sensor : the UAV's :class:`world.sensors.Sensor` (its ``likelihood``, Eq. 26 / Eq. 19).
    z : the observation, NaN for no detection (∅) [rad for a bearing, m for a range].
    pose : (3,) the UAV's pose when it observed [m, m, rad].
    corners : (4, 2) its camera footprint then [m].
    """

    sensor: Sensor
    z: float
    pose: NDArray[np.float64]
    corners: NDArray[np.float64]


def measurements(sensors: Sequence[Sensor], z: ArrayLike, poses: ArrayLike,
                 corners: ArrayLike) -> list[Measurement]:
    """The M measurements of a step in agent order: ``sensors`` (M,), ``z`` (M,) (NaN = ∅),
    ``poses`` (M, 3) [m, m, rad], ``corners`` (M, 4, 2) [m]."""
    z = np.asarray(z, dtype=float).reshape(-1)
    poses = np.asarray(poses, dtype=float).reshape(len(z), 3)
    corners = np.asarray(corners, dtype=float).reshape(len(z), 4, 2)
    if len(sensors) != len(z):
        raise ValueError(f"{len(sensors)} sensors for {len(z)} observations")
    return [Measurement(sensors[j], float(z[j]), poses[j], corners[j]) for j in range(len(z))]


@runtime_checkable
class BayesFilter(Protocol):
    """A recursive Bayes filter of the target's position.

    Attributes
    ----------
    grid : agents.grid.Grid
        The cells :attr:`belief` is given on.
    belief : (ny, nx) float64
        The current posterior as cell probabilities, non-negative, summing to 1 (a grid
        filter's own array; a particle filter's weights binned on the cells).
    """

    grid: Grid

    @property
    def belief(self) -> NDArray[np.float64]: ...

    def predict(self) -> object:
        """Advance the belief one time step by the filter's motion model (Eq. 28). The
        return value is not part of the contract."""
        ...

    def fuse(self, measurements: Sequence[Measurement]) -> bool:
        """Multiply the belief by every measurement's likelihood and renormalise (Eq. 27);
        returns whether the product left no probability anywhere (a collapse, which the
        filter recovers from in its own way)."""
        ...

    def entropy(self) -> float:
        """Differential entropy of :attr:`belief` [nats], the density uniform inside each
        cell (Eq. 1 on the grid; can be negative)."""
        ...

    def mean(self) -> NDArray[np.float64]:
        """(2,) mean position [m]."""
        ...

    def covariance(self) -> NDArray[np.float64]:
        """(2, 2) position covariance [m^2]."""
        ...
