"""Expected entropy over a receding horizon (Eq. 3, 11, 14-15), estimated by sampling.

The cost of a plan is ``J = sum_{t=0}^{N} E[H(P(x_{k+t} | z_k .. z_{k+t}))]``: the expected
differential entropy [nats] of the filtered belief after each of the N + 1 observations the
plan makes, from the current step k to the horizon k + N. A plan is N + 1 turn rates
``u_k .. u_{k+N}``: the observation at step k + t is taken from the pose reached by
``u_k .. u_{k+t-1}`` with the roll set by ``u_{k+t}`` (Eq. 25), so every term depends on the
controls. (For N = 3 that is four summed entropies, the paper's Fig. 7-8 cost.) The sum
starts from the predicted belief ``P(x_k | z_{1:k-1})``.

With a moving target the expectation has no closed form (Eq. 14-15). The estimators share
one contract, :class:`HorizonEstimator` — ``estimator(prior, tracks, draws) -> (C, T)`` —
so that the planner, the tests and the benchmarks can swap them:

- :class:`MonteCarloEstimator` (:func:`expected_entropy_reference`): the definition, a plain
  loop over sampled target trajectories and observation sequences, each filtered on the full
  grid.
- :class:`StratifiedEstimator` (:func:`expected_entropy`, the planner's): the same
  expectation, stratified on the *first detection*, compiled
  (:func:`agents.kernels.horizon_entropy`); its NumPy twin
  (:mod:`agents.estimator_numpy`) is the oracle it is tested against to round-off.
  Without false alarms, every history that is all-∅ up to step t leaves one and the same
  belief, so that branch is computed exactly (no sampling), with its probability
  ``alpha_t = prod_s P(∅_s | ∅ before)``. A history whose first detection is at step tau has
  probability ``alpha_{tau-1} (1 - Z_tau)``, and its belief lives inside the detecting
  footprint: those branches are sampled (K samples per tau: target cell by inverse CDF,
  which sensors detect, their noise, the walk after tau) and filtered on small windows
  around that footprint, padded by the kernel radius per remaining step so that no mass can
  leave them. Common random numbers (:class:`Draws`) are shared by all candidates, so cost
  differences between candidates have low variance. Work is also cropped to the bounding box
  of the cells holding mass (relative mass below 1e-15 is dropped), padded for the diffusion
  over the horizon.

The stratified estimator computes each candidate on its own (its windows are sized for its
own footprints), so a candidate's cost is a pure function of the predicted prior, its views
and the draws, whatever else shares its batch: the planner may evaluate candidates in any
grouping, or ahead of time, and get the same numbers.

All return the per-step expected entropies ``(C, N + 1)``; ``J`` is their sum. In all the
true target moves continuously; the stratified estimator draws its cell at the first
detection from the grid belief and its place in the cell uniformly (detection is decided at
the cell centre, where the grid's p_detect is defined).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from agents import kernels
from agents.filter import entropy, predict, update
from agents.grid import Grid
from world.sensors import BearingSensor, RangeSensor, Sensor
from world.target import reflect_into

__all__ = ["Draws", "HorizonEstimator", "MonteCarloEstimator", "PredictedPrior", "SensorTrack",
           "StratifiedEstimator", "diffusion_pad", "expected_entropy",
           "expected_entropy_reference", "kernel_std", "support_box"]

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

    def arrays(self, sensors: int) -> tuple:
        """(cell, det, noise, walk, jitter) as contiguous arrays for ``sensors`` sensors, as
        :func:`agents.kernels.horizon_entropy` takes them."""
        c = kernels.as_input
        m = self.det.shape[-1]
        det, noise = (self.det, self.noise) if sensors == m else (self.det[..., :sensors],
                                                                   self.noise[..., :sensors])
        return c(self.cell), c(det), c(noise), c(self.walk), c(self.jitter)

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
    (ny, nx) it was cropped from.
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
    _box_mass: dict = field(default_factory=dict, repr=False)   # cached derived values

    @classmethod
    def build(cls, grid: Grid, prior: NDArray, kernel: NDArray, steps: int) -> PredictedPrior:
        """Crop ``prior`` (ny, nx) to its support padded by the diffusion over ``steps``, and
        predict it over the horizon (Eq. 28; :func:`agents.kernels.build_prior`)."""
        prior = np.asarray(prior, dtype=float)
        rows, cols = support_box(prior, diffusion_pad(kernel, steps + 1))
        crop = prior[rows, cols]
        crop = kernels.as_input(crop / crop.sum())
        commons, whole, tables, mass = kernels.build_prior(crop, kernels.as_input(kernel), steps)
        return cls(grid=grid, kernel=kernel, rows=rows, cols=cols, commons=commons,
                   whole=whole, tables=tables, mass_tables=mass, belief=prior)

    def max_box_mass(self, t: int, by: int, bx: int) -> float:
        """The most probability any (by, bx)-cell box holds at step t (no observation): an
        upper bound on a footprint's detection probability, the same for every candidate."""
        key = (t, by, bx)
        if key not in self._box_mass:
            self._box_mass[key] = float(kernels.max_box_sum(self.mass_tables[t], by, bx))
        return self._box_mass[key]

    def kernel_inputs(self) -> tuple:
        """The crop's arrays and constants as :func:`agents.kernels.horizon_entropy` takes
        them (computed once)."""
        if "inputs" not in self._box_mass:
            g, c = self.grid, kernels.as_input
            x0c, y0c = self.origin
            self._box_mass["inputs"] = (
                self.commons, self.whole, self.tables, c(self.xs), c(self.ys), x0c, y0c, g.cell,
                math.log(g.cell_area), c(self.kernel), g.x0, g.y0,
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


# --- the estimators ---------------------------------------------------------------------------

class HorizonEstimator(Protocol):
    """The estimator contract: the horizon's expected entropies for C candidates.

    ``estimator(prior, tracks, draws)``: ``prior`` the decision's :class:`PredictedPrior`,
    ``tracks`` M :class:`SensorTrack` with poses (C | 1, T, 3) and corners (C | 1, T, 4, 2),
    ``draws`` the decision's common random numbers (T steps, M sensors). Returns (C, T)
    expected entropies [nats]; the cost J (Eq. 3) is their sum over the last axis.
    """

    name: str

    def __call__(self, prior: PredictedPrior, tracks: list[SensorTrack],
                 draws: Draws) -> NDArray[np.float64]: ...


class StratifiedEstimator:
    """The planner's estimator: stratified on the first detection, compiled
    (:func:`expected_entropy`)."""

    name = "stratified"

    def __call__(self, prior: PredictedPrior, tracks: list[SensorTrack],
                 draws: Draws) -> NDArray[np.float64]:
        return expected_entropy(prior, tracks, draws)


class MonteCarloEstimator:
    """The definition (:func:`expected_entropy_reference`) behind the contract: ``samples``
    histories per candidate, drawn from its own generator ``rng`` (the draws only give T)."""

    name = "monte-carlo"

    def __init__(self, rng: np.random.Generator, samples: int) -> None:
        self.rng = rng
        self.samples = samples

    def __call__(self, prior: PredictedPrior, tracks: list[SensorTrack],
                 draws: Draws) -> NDArray[np.float64]:
        return expected_entropy_reference(prior.grid, prior.belief, prior.kernel, tracks,
                                          self.rng, self.samples)


_SENSOR_ARRAYS: dict[tuple, tuple] = {}


def _sensor_arrays(tracks: list[SensorTrack]) -> tuple:
    """Per-sensor parameters (M,) for the kernel: kind (0 bearing, 1 range), P_miss, sigma,
    altitude, circular (cached per team of sensor models)."""
    key = tuple(tr.sensor for tr in tracks)
    if key not in _SENSOR_ARRAYS:
        kinds, alt = [], []
        for s in key:
            if isinstance(s, BearingSensor):
                kinds.append(0)
                alt.append(0.0)
            elif isinstance(s, RangeSensor):
                kinds.append(1)
                alt.append(s.altitude)
            else:
                raise TypeError(f"the compiled estimator has no model of {type(s).__name__}")
        _SENSOR_ARRAYS[key] = (np.array(kinds, dtype=np.int64),
                               np.array([s.p_miss for s in key]),
                               np.array([s.sigma for s in key]), np.array(alt),
                               np.array([s.circular for s in key]))
    return _SENSOR_ARRAYS[key]


def expected_entropy(prior: PredictedPrior, tracks: list[SensorTrack],
                     draws: Draws) -> NDArray[np.float64]:
    """Expected filtered entropy at each step of the horizon, for C candidates (Eq. 3, 14-15).

    The ∅ branch is kept as ``common + delta``: ``common_t`` is the prior predicted t steps
    with no observation (one array for all candidates), and ``delta`` the probability that
    the footprints carved out, diffused since; ``delta`` is non-zero only in a window around
    each candidate's footprints over the horizon (padded by the kernel radius per step), so
    per candidate only that window is touched. The ∅ branch's entropy is
    ``-(1/m) [S_t - S_t(window) + sum_window q log q] + log m + log A`` with ``S_t`` the
    whole-crop ``sum p log p`` of ``common_t`` and ``S_t(window)`` read from a summed-area
    table; its mass m is ``P(∅ through t)``. Histories after a first detection are sampled
    and filtered on windows around the detecting footprint
    (:func:`agents.kernels.horizon_entropy`).

    Parameters
    ----------
    prior : the predicted prior of this decision (:meth:`PredictedPrior.build`).
    tracks : M sensor tracks, each with poses (C | 1, T, 3) and corners (C | 1, T, 4, 2).
    draws : common random numbers with T steps and M sensors.

    Returns
    -------
    (C, T) expected entropies [nats]; the cost J (Eq. 3) is their sum over the last axis.
    """
    t_steps = tracks[0].steps
    if t_steps != prior.steps:
        raise ValueError(f"tracks have {t_steps} steps, the predicted prior {prior.steps}")
    m = len(tracks)
    if draws.det.shape[-1] < m or draws.cell.shape[0] != t_steps:
        raise ValueError(f"draws for {draws.det.shape[-1]} sensors and "
                         f"{draws.cell.shape[0]} steps, tracks {m} and {t_steps}")
    n_cand = max(tr.poses.shape[0] for tr in tracks)
    if m == 1 and tracks[0].poses.shape[0] == n_cand:
        poses = kernels.as_input(tracks[0].poses)[None]
        corners = kernels.as_input(tracks[0].corners)[None]
    else:
        poses = np.empty((m, n_cand, t_steps, 3))
        corners = np.empty((m, n_cand, t_steps, 4, 2))
        for j, tr in enumerate(tracks):
            poses[j] = tr.poses
            corners[j] = tr.corners
    spans = [tr.span for tr in tracks]
    span = max(spans) if all(sp is not None for sp in spans) else None
    return kernels.horizon_entropy(*prior.kernel_inputs(), *_sensor_arrays(tracks), poses,
                                   corners, *draws.arrays(m),
                                   prior.samples_per_step(draws, span), *prior.paddings())


# --- the reference -----------------------------------------------------------------------------

def expected_entropy_reference(grid: Grid, prior: NDArray, kernel: NDArray,
                               tracks: list[SensorTrack], rng: np.random.Generator,
                               samples: int) -> NDArray[np.float64]:
    """The plain Monte-Carlo definition of the horizon's expected entropies (slow oracle).

    For each of ``samples`` draws: a target cell from the prior (uniform inside it), then for
    each step: every sensor samples its observation of the true position, the full-grid
    belief is updated with all likelihoods (Eq. 27, 29), its entropy recorded, then
    predicted (Eq. 28) while the target walks. Loops over candidates and samples.

    Returns (C, T) mean entropies [nats].
    """
    t_steps = tracks[0].steps
    n_cand = max(tr.poses.shape[0] for tr in tracks)
    std = kernel_std(kernel) * grid.cell
    out = np.zeros((n_cand, t_steps))
    flat_prior = prior.ravel() / prior.sum()
    for c in range(n_cand):
        for _ in range(samples):
            cell = rng.choice(flat_prior.size, p=flat_prior)
            x = grid.points[cell] + (rng.random(2) - 0.5) * grid.cell   # anywhere in the cell
            b = prior / prior.sum()
            for t in range(t_steps):
                if t > 0:
                    b = predict(b, kernel)
                    x = reflect_into(x + std * rng.standard_normal(2), grid.lo, grid.hi)
                liks = []
                for tr in tracks:
                    pose = tr.poses[min(c, tr.poses.shape[0] - 1), t]
                    corners = tr.corners[min(c, tr.corners.shape[0] - 1), t]
                    z = tr.sensor.sample(pose, corners, x, rng)
                    liks.append(tr.sensor.likelihood(z, pose, corners,
                                                     grid.points).reshape(grid.shape))
                b, _ = update(b, liks)
                out[c, t] += float(entropy(b, grid.cell_area))
    return out / samples
