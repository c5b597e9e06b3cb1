"""Limited-footprint sensors: the bearing sensor (Eq. 26) and the range sensor (Eq. 19).

An observation is a float: the measured value, or ``NaN`` for z = ∅ ("no observation";
:data:`NO_DETECTION`, test with :func:`is_null`). The observation space is {∅} ∪ R: for a
target at x the sensor detects with probability ``p_detect(x) = (1 - P_miss) 1[x in R]`` and
then reports ``z = h(s, x) + v``, ``v ~ N(0, sigma^2)``; there are no false detections, so
``P(∅ | x) = 1 - p_detect(x)``. For a bearing, residuals are wrapped and the density is the
wrapped normal, so every likelihood normalises on the circle.

Each sensor can (a) sample an observation for true target positions with an explicit
``numpy.random.Generator`` and (b) evaluate ``P(z | x)`` on an array of candidate positions,
and (c) give its discretised view ``(p_detect, mean)`` on a set of cells, from which
:class:`agents.coupling.DiscretizedSensor` is built.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from world.catalogue import SENSOR_KINDS
from world.footprint import inside_footprint, points_in_footprint
from world.kinematics import wrap_angle

__all__ = [
    "NO_DETECTION",
    "BearingSensor",
    "RangeSensor",
    "Sensor",
    "gaussian_density",
    "is_null",
    "sensor_class",
    "sensor_from_spec",
]

NO_DETECTION = math.nan  #: the observation z = ∅
_CLASSES: dict[str, type] = {}   # kind -> its Sensor class, filled as the classes are defined
_SQRT_2PI = math.sqrt(2.0 * math.pi)


def is_null(z: ArrayLike) -> NDArray[np.bool_]:
    """True where an observation is ∅ (``NaN``)."""
    return np.isnan(np.asarray(z, dtype=float))


def gaussian_density(residual: ArrayLike, sigma: float, circular: bool = False) -> NDArray:
    """Density of the measurement noise at ``residual`` = z - h(x), any shape.

    Non-circular: ``N(r; 0, sigma^2)`` [1/unit]. Circular: the wrapped normal on [-pi, pi)
    [1/rad], ``sum_k N(r + 2 pi k; 0, sigma^2)``. After wrapping r to [-pi, pi), the terms
    with ``(2 |k| - 1) pi > 8.6 sigma`` are below 1e-16 relative and dropped: for sigma < 0.5
    rad only k = 0 remains (the next term is below exp(-pi^2 / (2 sigma^2)) < 3e-9).
    """
    r = np.asarray(residual, dtype=float)
    inv = 1.0 / sigma
    norm = inv / _SQRT_2PI
    if not circular:
        return norm * np.exp(-0.5 * (r * inv) ** 2)
    r = wrap_angle(r)
    out = norm * np.exp(-0.5 * (r * inv) ** 2)
    if sigma >= 0.5:
        two_pi = 2.0 * math.pi
        for k in range(1, math.ceil((8.6 * sigma / math.pi + 1.0) / 2.0) + 1):
            out = out + norm * (np.exp(-0.5 * ((r + k * two_pi) * inv) ** 2)
                                + np.exp(-0.5 * ((r - k * two_pi) * inv) ** 2))
    return out


@dataclass(frozen=True)
class Sensor(ABC):
    """A limited-footprint sensor with Gaussian measurement noise and no false alarms.

    The footprint R is a counter-clockwise ground quadrilateral ``corners`` (4, 2) [m]
    (:func:`world.footprint.footprint_corners`). ``pose`` is the UAV pose ``[x, y, psi]``.
    Leading batch shapes of ``pose``/``corners``/``z`` broadcast; positions are ``(n, 2)``.
    """

    p_miss: float = 0.1
    sigma: float = 0.05
    circular: bool = False
    #: the kind's name in a scenario and on the wire, one of world.catalogue.SENSOR_KINDS
    kind: ClassVar[str] = ""

    def __init_subclass__(cls, **kw) -> None:
        super().__init_subclass__(**kw)
        if cls.kind:
            if cls.kind not in SENSOR_KINDS:
                raise ValueError(f"sensor kind {cls.kind!r} of {cls.__name__} is not in "
                                 f"world.catalogue.SENSOR_KINDS {tuple(SENSOR_KINDS)}")
            _CLASSES[cls.kind] = cls

    @classmethod
    def from_spec(cls, spec) -> Sensor:
        """This kind's model from a sensor description (``p_miss``, ``sigma``, ...)."""
        return cls(p_miss=spec.p_miss, sigma=spec.sigma)

    @property
    def code(self) -> int:
        """The integer the compiled kernels know this kind by (-1: no compiled model)."""
        return SENSOR_KINDS.get(self.kind, -1)

    def kernel_params(self) -> tuple[int, float, float, float, bool]:
        """What the compiled kernels take of the model: (code, P_miss, sigma [rad | m],
        altitude [m] (0 where the measurement does not depend on it), circular)."""
        return (self.code, float(self.p_miss), float(self.sigma),
                float(getattr(self, "altitude", 0.0)), bool(self.circular))

    @abstractmethod
    def _h(self, sx: NDArray, sy: NDArray, tx: NDArray, ty: NDArray) -> NDArray[np.float64]:
        """Noise-free measurement h(s, x), elementwise over broadcast arrays [m] -> [rad | m]."""

    def measurement(self, pose: ArrayLike, points: ArrayLike) -> NDArray[np.float64]:
        """Noise-free measurement h(s, x): ``(..., 3)`` poses, ``(n, 2)`` points -> ``(..., n)``."""
        pose = np.asarray(pose, dtype=float)
        points = np.asarray(points, dtype=float)
        return self._h(pose[..., 0:1], pose[..., 1:2], points[:, 0], points[:, 1])

    def detection_probability(self, corners: ArrayLike, points: ArrayLike) -> NDArray:
        """``P(z != ∅ | x) = (1 - P_miss) 1[x in R]``.

        corners : (..., 4, 2) [m]; points : (n, 2) [m]. Returns (..., n).
        """
        return (1.0 - self.p_miss) * points_in_footprint(corners, points)

    def discretize(self, pose: ArrayLike, corners: ArrayLike,
                   points: ArrayLike) -> tuple[NDArray, NDArray]:
        """The sensor's view of cells at ``points``: ``(p_detect, mean)``, each ``(..., n)``."""
        return self.detection_probability(corners, points), self.measurement(pose, points)

    def likelihood(self, z: ArrayLike, pose: ArrayLike, corners: ArrayLike,
                   points: ArrayLike) -> NDArray[np.float64]:
        """``P(z | x)`` for each candidate position (Eq. 26 / Eq. 19).

        For z = ∅ this is the probability ``1 - p_detect(x)``; otherwise the density
        ``p_detect(x) N(z; h(s, x), sigma^2)`` [1/rad or 1/m].

        Parameters
        ----------
        z : (...) observations (NaN = ∅). pose : (..., 3). corners : (..., 4, 2).
        points : (n, 2) candidate target positions [m].

        Returns
        -------
        (..., n) array.
        """
        z = np.asarray(z, dtype=float)[..., None]
        p_det = self.detection_probability(corners, points)
        null = np.isnan(z)
        residual = np.where(null, 0.0, z) - self.measurement(pose, points)
        dens = p_det * gaussian_density(residual, self.sigma, self.circular)
        return np.where(null, 1.0 - p_det, dens)

    def sample(self, pose: ArrayLike, corners: ArrayLike, target: ArrayLike,
               rng: np.random.Generator) -> NDArray[np.float64]:
        """Draw observations of true targets; NaN where z = ∅.

        pose : (..., 3), corners : (..., 4, 2), target : (..., 2) [m] -> (...) observations.
        Always draws one uniform and one normal per observation (whatever the outcome), so
        streams stay aligned across candidates (common random numbers).
        """
        pose = np.asarray(pose, dtype=float)
        target = np.asarray(target, dtype=float)
        corners = np.asarray(corners, dtype=float)
        shape = np.broadcast_shapes(pose.shape[:-1], target.shape[:-1], corners.shape[:-2])
        u = rng.random(shape)
        v = rng.standard_normal(shape)
        tx, ty = target[..., 0], target[..., 1]
        inside = inside_footprint(corners, tx, ty)
        z = self._h(pose[..., 0], pose[..., 1], tx, ty) + self.sigma * v
        if self.circular:
            z = wrap_angle(z)
        return np.where(inside & (u >= self.p_miss), z, np.nan)


@dataclass(frozen=True)
class BearingSensor(Sensor):
    """Downward camera used as a bearing-only sensor (Eq. 26).

    ``h(s, x) = atan2(x_y - s_y, x_x - s_x)``: the azimuth [rad] from the UAV's ground point
    to the target, in world axes; sigma in rad; residuals wrapped.
    """

    kind: ClassVar[str] = "bearing"

    p_miss: float = 0.1
    sigma: float = 0.05
    circular: bool = True

    def _h(self, sx: NDArray, sy: NDArray, tx: NDArray, ty: NDArray) -> NDArray[np.float64]:
        return np.arctan2(ty - sy, tx - sx)


@dataclass(frozen=True)
class RangeSensor(Sensor):
    """Range sensor (Eq. 19): ``h(s, x) = ||s - x||``, the slant range [m] from the UAV at
    ``altitude`` to the ground point x; sigma in m."""

    kind: ClassVar[str] = "range"

    p_miss: float = 0.1
    sigma: float = 5.0
    circular: bool = False
    altitude: float = 100.0

    def _h(self, sx: NDArray, sy: NDArray, tx: NDArray, ty: NDArray) -> NDArray[np.float64]:
        dx, dy = tx - sx, ty - sy
        return np.sqrt(dx * dx + dy * dy + self.altitude**2)

    @classmethod
    def from_spec(cls, spec) -> RangeSensor:
        return cls(p_miss=spec.p_miss, sigma=spec.sigma, altitude=spec.altitude)


def sensor_class(kind: str) -> type[Sensor]:
    """The class of sensor kind ``kind``; ValueError naming the kinds."""
    cls = _CLASSES.get(kind)
    if cls is None:
        raise ValueError(f"unknown sensor kind {kind!r}: must be one of "
                         f"{', '.join(map(repr, _CLASSES))}")
    return cls


def sensor_from_spec(spec) -> Sensor:
    """The measurement model a sensor description names: the one builder of a sensor.

    ``spec`` carries ``kind`` (a name of :data:`world.catalogue.SENSOR_KINDS`), ``p_miss``,
    ``sigma`` [rad for a bearing, m for a range] and ``altitude`` [m], e.g.
    :class:`comms.messages.SensorSpec` (an agent's own, or a teammate's announced with its
    plan or likelihood)."""
    return sensor_class(spec.kind).from_spec(spec)
