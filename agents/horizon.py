"""What an expected-entropy estimate over a receding horizon is computed from.

- :class:`SensorTrack`: one sensor's views over the horizon, the poses (C | 1, T, 3) [m, m,
  rad] and footprints (C | 1, T, 4, 2) [m] of C candidate plans of T turn rates;
- :class:`Draws`: a decision's common random numbers, shared by all its candidates;
- :class:`PredictedPrior`: the belief predicted over the horizon by the motion model
  (Eq. 28), cropped to the cells that hold mass (:func:`support_box`, padded by
  :func:`diffusion_pad` for the diffusion over the horizon).

The estimators (:mod:`agents.estimator`), the coupling bound (:mod:`agents.bound`) and the
planner (:mod:`agents.planner`) all take these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from agents import kernels
from agents.filter import RoadWeights, road_arrays
from agents.grid import Grid
from world.sensors import Sensor

__all__ = ["Draws", "PredictedPrior", "SensorTrack", "diffusion_pad", "kernel_std",
           "support_box"]

_MASS_FLOOR = 1e-15   # cells below this probability are outside the support
_BRANCH_FLOOR = 1e-12  # branches less likely than this are not sampled
_FULL_SAMPLES_AT = 0.05  # branches at least this likely get all their samples


@dataclass(frozen=True)
class SensorTrack:
    """One sensor's planned views over the horizon, for C candidates (or 1, broadcast).

    sensor : the measurement model. poses : (C | 1, T, 3) UAV poses [m, m, rad] at which the
    T = N + 1 observations are taken. corners : (C | 1, T, 4, 2) footprints [m].
    """

    sensor: Sensor
    poses: NDArray[np.float64]
    corners: NDArray[np.float64]
    span: float | None = None   # largest footprint extent this sensor can have [m], if known

    @property
    def steps(self) -> int:
        """T, the number of observations."""
        return self.poses.shape[-2]


@dataclass(frozen=True)
class Draws:
    """Common random numbers of one plan decision (shared by every candidate).

    Indexed ``[tau, t, k, ...]``: first-detection step tau, current step t, sample k.
    """

    cell: NDArray        # (T, K) uniforms: the target cell at the first detection
    first: NDArray       # (T, K) uniforms: which sensor detects first
    det: NDArray         # (T, T, K, M) uniforms: detections
    noise: NDArray       # (T, T, K, M) standard normals: measurement noise
    walk: NDArray        # (T, T, K, 2) standard normals: target random walk
    jitter: NDArray      # (T, K, 2) uniforms: the target's place inside its cell

    @classmethod
    def draw(cls, rng: np.random.Generator, steps: int, samples: int, sensors: int) -> Draws:
        """Draw the numbers for ``steps`` T, ``samples`` K per branch and M ``sensors``."""
        t, k, m = steps, samples, sensors
        # stratified uniforms for the detection cell: one per 1/K slice, shuffled per tau
        strata = (np.arange(k) + rng.random((t, k))) / k
        return cls(cell=rng.permuted(strata, axis=1), first=rng.random((t, k)),
                   det=rng.random((t, t, k, m)), noise=rng.standard_normal((t, t, k, m)),
                   walk=rng.standard_normal((t, t, k, 2)), jitter=rng.random((t, k, 2)))

    @property
    def samples(self) -> int:
        """K."""
        return self.cell.shape[1]

    def arrays(self, sensors: int) -> kernels.DrawArrays:
        """(cell, det, noise, walk, jitter) as contiguous arrays for ``sensors`` sensors, as
        :func:`agents.kernels.horizon_entropy` takes them."""
        c = kernels.as_input
        m = self.det.shape[-1]
        det, noise = (self.det, self.noise) if sensors == m else (self.det[..., :sensors],
                                                                   self.noise[..., :sensors])
        return kernels.DrawArrays(c(self.cell), c(det), c(noise), c(self.walk), c(self.jitter))

    def head(self, k: int) -> Draws:
        """The first ``k`` samples of every branch (the same numbers, fewer of them)."""
        if k >= self.samples:
            return self
        return Draws(cell=self.cell[:, :k], first=self.first[:, :k], det=self.det[:, :, :k],
                     noise=self.noise[:, :, :k], walk=self.walk[:, :, :k],
                     jitter=self.jitter[:, :k])


def support_box(p: NDArray, pad: int) -> tuple[slice, slice]:
    """Row and column slices of the bounding box of cells with probability above 1e-15,
    padded by ``pad`` cells and clipped to the grid. p : (ny, nx)."""
    rows = np.flatnonzero(p.max(axis=1) > _MASS_FLOOR)
    cols = np.flatnonzero(p.max(axis=0) > _MASS_FLOOR)
    ny, nx = p.shape
    if rows.size == 0:
        return slice(0, ny), slice(0, nx)
    return (slice(max(rows[0] - pad, 0), min(rows[-1] + pad + 1, ny)),
            slice(max(cols[0] - pad, 0), min(cols[-1] + pad + 1, nx)))


def diffusion_pad(kernel: NDArray, steps: int) -> int:
    """Cells of padding that hold the walk's spread over ``steps`` predictions.

    The kernel's radius per step (``r * steps``, no mass can get further), capped at four
    standard deviations of the walk over those steps plus one radius: beyond that lies less
    than 1e-4 of the mass, which the window's reflecting edge folds back in rather than
    losing. Plus one cell for the footprint's edge.
    """
    r = kernel.size // 2
    spread = math.ceil(4.0 * kernel_std(kernel) * math.sqrt(max(steps, 0))) + r
    return min(r * steps, spread) + 1


def kernel_std(kernel: NDArray) -> float:
    """Standard deviation of a 1-D transition kernel (2r + 1,) [cells]."""
    r = kernel.size // 2
    off = np.arange(-r, r + 1)
    return math.sqrt(float(kernel @ off**2))


@dataclass(frozen=True, eq=False)
class PredictedPrior:
    """The belief predicted over the horizon with no new observation, cropped to its support.

    Computed once per plan decision and shared by every cost evaluation: ``commons[t]`` is
    ``P(x_{k+t} | z_{1:k-1})`` (sy, sx) on the crop (commons (T, sy, sx)), with its
    ``sum p log p`` (``whole`` (T,)) and summed-area tables (T, sy + 1, sx + 1) of ``p log p``
    (``tables``) and of ``p`` (``mass_tables``) for window sums; ``belief`` is the full prior
    (ny, nx) it was cropped from. ``road``: the street weights of the walk on the full grid
    (:class:`agents.filter.RoadWeights`), or None for a free walk; ``road_crop`` the same on
    the crop.
    """

    grid: Grid
    kernel: NDArray
    rows: slice
    cols: slice
    commons: NDArray
    whole: NDArray
    tables: NDArray
    mass_tables: NDArray
    belief: NDArray
    road: RoadWeights | None = None
    _box_mass: dict = field(default_factory=dict, repr=False)   # cached derived values

    @classmethod
    def build(cls, grid: Grid, prior: NDArray, kernel: NDArray, steps: int,
              road: RoadWeights | None = None) -> PredictedPrior:
        """Crop ``prior`` (ny, nx) to its support padded by the diffusion over ``steps``, and
        predict it over the horizon (Eq. 28, on the streets with ``road``;
        :func:`agents.kernels.build_prior`)."""
        prior = np.asarray(prior, dtype=float)
        rows, cols = support_box(prior, diffusion_pad(kernel, steps + 1))
        crop = prior[rows, cols]
        crop = kernels.as_input(crop / crop.sum())
        road = road if kernel.size > 1 else None
        weights = road_arrays(None if road is None else road.crop(rows, cols))
        commons, whole, tables, mass = kernels.build_prior(crop, kernels.as_input(kernel),
                                                           *weights, steps)
        out = cls(grid=grid, kernel=kernel, rows=rows, cols=cols, commons=commons,
                  whole=whole, tables=tables, mass_tables=mass, belief=prior, road=road)
        out._box_mass["road"] = weights
        return out

    @property
    def road_crop(self) -> RoadWeights | None:
        """The street weights on the crop (None for a free walk)."""
        if self.road is None:
            return None
        pre, post = self.road_weights()
        return RoadWeights(post=post, pre=pre)

    def road_weights(self) -> tuple[NDArray, NDArray]:
        """(pre, post) on the crop as the kernels take them ((0, 0) arrays for a free walk)."""
        if "road" not in self._box_mass:
            self._box_mass["road"] = road_arrays(
                None if self.road is None else self.road.crop(self.rows, self.cols))
        return self._box_mass["road"]

    def max_box_mass(self, t: int, by: int, bx: int) -> float:
        """The most probability any (by, bx)-cell box holds at step t (no observation): an
        upper bound on a footprint's detection probability, the same for every candidate."""
        key = (t, by, bx)
        if key not in self._box_mass:
            self._box_mass[key] = float(kernels.max_box_sum(self.mass_tables[t], by, bx))
        return self._box_mass[key]

    def kernel_inputs(self) -> kernels.PriorArrays:
        """The crop's arrays and constants as :func:`agents.kernels.horizon_entropy` takes
        them (computed once)."""
        if "inputs" not in self._box_mass:
            g, c = self.grid, kernels.as_input
            x0c, y0c = self.origin
            self._box_mass["inputs"] = kernels.PriorArrays(
                self.commons, self.whole, self.tables, c(self.xs), c(self.ys), x0c, y0c, g.cell,
                math.log(g.cell_area), c(self.kernel), *self.road_weights(), g.x0, g.y0,
                g.x0 + g.nx * g.cell, g.y0 + g.ny * g.cell, kernel_std(self.kernel) * g.cell)
        return self._box_mass["inputs"]

    def paddings(self) -> tuple[int, NDArray[np.int64]]:
        """The ∅ window's padding and each first-detection step's branch padding (T,) [cells]
        (:func:`diffusion_pad`)."""
        if "pads" not in self._box_mass:
            t = self.steps
            self._box_mass["pads"] = (diffusion_pad(self.kernel, t), np.array(
                [diffusion_pad(self.kernel, t - 1 - s) for s in range(t)], dtype=np.int64))
        return self._box_mass["pads"]

    def coarse_last(self, factor: int) -> tuple[NDArray, NDArray, NDArray, float]:
        """The belief at the horizon's last step summed over blocks of ``factor`` x
        ``factor`` crop cells (ny, nx), the blocks' centres xs (nx,), ys (ny,) [m] and their
        side [m] (computed once)."""
        key = ("coarse", factor)
        if key not in self._box_mass:
            last = self.commons[-1]
            sy, sx = last.shape
            ny, nx = -(-sy // factor), -(-sx // factor)
            pad = np.zeros((ny * factor, nx * factor))
            pad[:sy, :sx] = last
            blocks = pad.reshape(ny, factor, nx, factor).sum(axis=(1, 3))
            x0, y0 = self.origin
            side = factor * self.grid.cell
            self._box_mass[key] = (np.ascontiguousarray(blocks),
                                   x0 + side * (np.arange(nx) + 0.5),
                                   y0 + side * (np.arange(ny) + 0.5), side)
        return self._box_mass[key]

    def samples_per_step(self, draws: Draws, span: float | None) -> NDArray[np.int64]:
        """Samples K_t (T,) of the first-detection branches of each step: all K, but fewer
        for a step where no footprint-sized box (side ``span`` [m]) holds 5 % of the mass
        (a rare branch's share of J is its weight times its entropy, so its sampling error
        is scaled down by the weight). The same for every candidate."""
        k = draws.samples
        key = ("k", k, span)
        if key not in self._box_mass:
            if span is None:   # without a known footprint size every branch gets all samples
                self._box_mass[key] = np.full(self.steps, k, dtype=np.int64)
            else:
                box = math.ceil(span / self.grid.cell) + 2
                self._box_mass[key] = np.array(
                    [max(1, math.ceil(k * min(1.0, self.max_box_mass(t, box, box)
                                          / _FULL_SAMPLES_AT))) for t in range(self.steps)],
                    dtype=np.int64)
        return self._box_mass[key]

    @property
    def steps(self) -> int:
        """T."""
        return len(self.commons)

    @property
    def origin(self) -> tuple[float, float]:
        """South-west corner (x, y) of the crop [m]."""
        return (self.grid.x0 + self.cols.start * self.grid.cell,
                self.grid.y0 + self.rows.start * self.grid.cell)

    @property
    def xs(self) -> NDArray:
        """Cell-centre x of the crop's columns [m]."""
        return self.grid.xs[self.cols]

    @property
    def ys(self) -> NDArray:
        """Cell-centre y of the crop's rows [m]."""
        return self.grid.ys[self.rows]

    def entropies(self) -> NDArray:
        """``H(P(x_{k+t}))`` for each t (T,) [nats]: the no-observation entropies of term C."""
        return -np.array(self.whole) + math.log(self.grid.cell_area)
