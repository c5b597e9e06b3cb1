"""Expected entropy over a receding horizon (Eq. 3, 11, 14-15), estimated by sampling.

The cost of a plan is ``J = sum_{t=0}^{N} E[H(P(x_{k+t} | z_k .. z_{k+t}))]``: the expected
differential entropy [nats] of the filtered belief after each of the N + 1 observations the
plan makes, from the current step k to the horizon k + N. A plan is N + 1 turn rates
``u_k .. u_{k+N}``: the observation at step k + t is taken from the pose reached by
``u_k .. u_{k+t-1}`` with the roll set by ``u_{k+t}`` (Eq. 25), so every term depends on the
controls. (For N = 3 that is four summed entropies, the paper's Fig. 7-8 cost.) The sum
starts from the predicted belief ``P(x_k | z_{1:k-1})``.

With a moving target the expectation has no closed form (Eq. 14-15). The estimators share
one contract, :class:`HorizonEstimator` — ``estimator(prior, tracks, draws) -> (C, T)``, on
the types of :mod:`agents.horizon` —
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
  leave them. Common random numbers (:class:`agents.horizon.Draws`) are shared by all
  candidates, so cost differences between candidates have low variance. Work is also cropped
  to the bounding box of the cells holding mass (relative mass below 1e-15 is dropped),
  padded for the diffusion over the horizon.

The stratified estimator computes each candidate on its own (its windows are sized for its
own footprints), so a candidate's cost is a pure function of the predicted prior, its views
and the draws, whatever else shares its batch: the planner may evaluate candidates in any
grouping, or ahead of time, and get the same numbers.

On streets (``prior.road``, :class:`agents.filter.RoadWeights`) every prediction is the
street-constrained one (Eq. 28 on streets) and the sampled targets walk the same transition
from cell to cell (:func:`road_step`), in the estimators and the reference alike.

All return the per-step expected entropies ``(C, N + 1)``; ``J`` is their sum. In all the
true target moves continuously (on streets: from cell to cell, uniformly inside each); the
stratified estimator draws its cell at the first detection from the grid belief and its
place in the cell uniformly (detection is decided at the cell centre, where the grid's
p_detect is defined).
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from agents import kernels
from agents.filter import RoadWeights, entropy, predict, update
from agents.grid import Grid
from agents.horizon import (
    Draws,
    PredictedPrior,
    SensorTrack,
    kernel_std,
)
from world.target import reflect_into

__all__ = ["HorizonEstimator", "MonteCarloEstimator", "StratifiedEstimator", "expected_entropy",
           "expected_entropy_reference", "road_step"]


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
                                          self.rng, self.samples, road=prior.road)


_SENSOR_ARRAYS: dict[tuple, tuple] = {}


def _sensor_arrays(tracks: list[SensorTrack]) -> kernels.SensorArrays:
    """Per-sensor parameters (M,) for the kernel: kind code (world.catalogue.SENSOR_KINDS),
    P_miss, sigma, altitude, circular (each model's ``kernel_params``; cached per team of
    sensor models)."""
    key = tuple(tr.sensor for tr in tracks)
    if key not in _SENSOR_ARRAYS:
        params = []
        for s in key:
            if getattr(s, "code", -1) < 0:
                raise TypeError(f"the compiled estimator has no model of {type(s).__name__}")
            params.append(s.kernel_params())
        code, p_miss, sigma, alt, circular = zip(*params, strict=True)
        _SENSOR_ARRAYS[key] = kernels.SensorArrays(np.array(code, dtype=np.int64),
                                                   np.array(p_miss), np.array(sigma),
                                                   np.array(alt), np.array(circular))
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
    return kernels.horizon_entropy(prior.kernel_inputs(), _sensor_arrays(tracks), poses,
                                   corners, draws.arrays(m),
                                   prior.samples_per_step(draws, span), prior.paddings())


# --- the reference -----------------------------------------------------------------------------

def road_step(x: float, y: float, z0: float, z1: float, post: NDArray, kernel: NDArray,
              x0: float, y0: float, cell: float) -> tuple[float, float]:
    """One step of the street-constrained walk (Eq. 28 on streets) of a target at (x, y) [m]
    on the cells of ``post`` (sy, sx), the street fraction m (south-west corner x0, y0 [m],
    cells of side ``cell`` [m]); ``kernel`` (2r + 1,) the walk's 1-D kernel.

    From the target's cell s it moves to cell d with the filter's transition probability
    ``w[dy] w[dx] m_d / sum`` over the kernel's offsets (reflected at the borders, as
    :func:`agents.filter.predict`), then lands uniformly inside d. The uniforms are
    ``Phi(z0)``, ``Phi(z1)`` of two standard normals: the first picks d by inverse CDF and
    what is left of it inside d's share places x, the second places y. A target with no
    street within reach stays. The loop is :func:`agents.kernels._road_step`'s, operation for
    operation.
    """
    sy, sx = post.shape
    r = kernel.size // 2
    inv_sqrt2 = 1.0 / math.sqrt(2.0)

    def refl(i: int, n: int) -> int:
        if 0 <= i < n:
            return i
        if n == 1:
            return 0
        i %= 2 * n
        return 2 * n - 1 - i if i >= n else i

    ix = min(max(math.floor((x - x0) / cell), 0), sx - 1)
    iy = min(max(math.floor((y - y0) / cell), 0), sy - 1)
    w = [float(v) for v in kernel]
    taps = [(refl(iy + a - r, sy), refl(ix + b - r, sx), w[a] * w[b])
            for a in range(2 * r + 1) for b in range(2 * r + 1)]
    total = 0.0
    for ry, rx, wab in taps:
        total += wab * float(post[ry, rx])
    if not total > 0.0:
        return x, y
    u = 0.5 * math.erfc(-z0 * inv_sqrt2) * total
    acc, cy, cx, frac = 0.0, iy, ix, 0.5
    for ry, rx, wab in taps:
        v = wab * float(post[ry, rx])
        if v > 0.0:
            cy, cx = ry, rx
            frac = min(max((u - acc) / v, 0.0), 1.0)
            if acc + v > u:
                break
            acc += v
    return x0 + (cx + frac) * cell, y0 + (cy + 0.5 * math.erfc(-z1 * inv_sqrt2)) * cell


def expected_entropy_reference(grid: Grid, prior: NDArray, kernel: NDArray,
                               tracks: list[SensorTrack], rng: np.random.Generator,
                               samples: int, road: RoadWeights | None = None
                               ) -> NDArray[np.float64]:
    """The plain Monte-Carlo definition of the horizon's expected entropies (slow oracle).

    For each of ``samples`` draws: a target cell from the prior (uniform inside it), then for
    each step: every sensor samples its observation of the true position, the full-grid
    belief is updated with all likelihoods (Eq. 27, 29), its entropy recorded, then
    predicted (Eq. 28) while the target walks. Loops over candidates and samples. With
    ``road`` (:class:`agents.filter.RoadWeights` on the grid) the belief is predicted on the
    streets and the target walks the same street-constrained transition
    (:func:`road_step`).

    Returns (C, T) mean entropies [nats].
    """
    road = road if kernel.size > 1 else None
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
                    b = predict(b, kernel, road)
                    if road is None:
                        x = reflect_into(x + std * rng.standard_normal(2), grid.lo, grid.hi)
                    else:
                        z = rng.standard_normal(2)
                        x = np.array(road_step(x[0], x[1], z[0], z[1], road.post, kernel,
                                               grid.x0, grid.y0, grid.cell))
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
