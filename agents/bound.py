"""The most informative upper bound over a planning horizon, fast, on the belief grid.

For agent q planning its footprints ``R^q_t`` and another agent m that announced only its
footprints ``R^m_t``, the coupling of step t is bounded by Eq. 21-23,
``Î_t = Î(z^m_t; z^q_t)`` with m taken as the perfect, limited-range sensor, evaluated on the
belief predicted to step t with no new observation (the ``P(x_i)`` of the decomposition's
term C). :func:`horizon_bound` returns ``Î_t`` for every candidate and step.

Only the cells of q's own footprint are treated one by one; the rest enter through three
totals (mass in R^m outside R^q, mass outside both, mass of R^q outside R^m), which is exact:
cells where sensor q never detects contribute identically. The continuous parts use the
Eq. 23 KL form of :func:`agents.coupling.most_informative_bound`, with the density of z^q
built on a uniform node set over the circle by depositing each cell's mass at its bearing
(linear interpolation) and convolving with the noise density (FFT); the deposit widens each
component's variance by ``h^2 / 6`` (h = sigma / 4: 1 %), the only approximation.
``tests/agents/test_bound.py`` checks it against the exact function. For bearing sensors
the same computation is compiled (:func:`agents.kernels.horizon_bound`, the noise convolution
taken directly on the nodes, each candidate's windows sized for its own footprints; tested
against :func:`horizon_bound_numpy` to round-off); range sensors take the exact bound on the
footprint's cells (:func:`_bound_exact`), compiled as well
(:func:`agents.kernels.horizon_bound_range`, tested against it to round-off).

Extension over the horizon (tested against the ``joint`` estimate): the coupling term of
Eq. 5 sums, over the horizon's steps i, the redundancy of the observation *sequences* up to
i. Two extensions of the per-step bounds ``Î_t`` (each on the no-observation belief at t):
``"per_step"`` (default), ``J_c ≈ sum_t Î_t``, and ``"cumulative"``, ``sum_t (T - t) Î_t``,
which assumes a redundancy at t stays in every later step's belief. Measured on two UAVs
30 m apart flying straight over a target (N = 3, tests/agents/test_bound.py): the true
redundancy ``joint - individual`` is 7.7 nats; per_step gives 8.3 and cumulative 19.3 —
once the first redundant views have localised the target, later views are less informative
and so less redundant than the no-observation belief says. Cross-time terms (q at t, m at
s != t) are ignored, so when one UAV's footprint covers ground the other saw a step earlier
the bound can fall below the truth.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from agents import kernels
from agents.coupling import (
    _PAD_SIGMAS,
    DiscretizedSensor,
    most_informative_bound,
    noise_entropy,
)
from agents.horizon import PredictedPrior, SensorTrack
from world.footprint import inside_footprint
from world.sensors import gaussian_density

__all__ = ["coupling_weights", "horizon_bound", "horizon_bound_numpy", "reachable_bound"]

# corners of the square [-1, 1]^2, counter-clockwise (footprint order)
_UNIT_SQUARE = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])


def coupling_weights(steps: int, extension: str = "per_step") -> NDArray[np.float64]:
    """Weights (T,) of the per-step bounds in the horizon's coupling term (module docstring)."""
    if extension == "cumulative":
        return np.arange(steps, 0, -1, dtype=float)
    if extension == "per_step":
        return np.ones(steps)
    raise ValueError(f"coupling extension must be 'cumulative' or 'per_step', got {extension!r}")


def _window(prior: PredictedPrior, corners: NDArray) -> tuple[NDArray, NDArray, int]:
    """Per-footprint windows on the crop: row and column index arrays (B, f) and f."""
    cell = prior.grid.cell
    sy, sx = prior.commons[0].shape
    x0, y0 = prior.origin
    span = max(float(np.ptp(corners[..., 0], axis=-1).max()),
               float(np.ptp(corners[..., 1], axis=-1).max()))
    f = min(math.ceil(span / cell) + 2, max(sy, sx))
    fy, fx = min(f, sy), min(f, sx)
    oy = np.clip(np.floor((corners[..., 1].min(-1) - y0) / cell).astype(np.intp), 0, sy - fy)
    ox = np.clip(np.floor((corners[..., 0].min(-1) - x0) / cell).astype(np.intp), 0, sx - fx)
    return oy[:, None] + np.arange(fy), ox[:, None] + np.arange(fx), f


@lru_cache(maxsize=16)
def _noise_nodes(sigma: float, points_per_sigma: float) -> tuple[NDArray, int, float] | None:
    """The bearing noise density on the node offsets 0 .. D of the uniform node set over the
    circle (taps beyond D are below 1e-20 of the peak), the node count and the noise entropy;
    None when the density does not decay within half the circle (very wide noise)."""
    k_nodes = _fast_length(math.ceil(2.0 * math.pi * points_per_sigma / sigma))
    h = 2.0 * math.pi / k_nodes
    dens = gaussian_density(np.arange(k_nodes // 2) * h, sigma, True)
    big = np.flatnonzero(dens >= 1e-20 * dens[0])
    if big[-1] >= k_nodes // 2 - 1:
        return None
    return np.ascontiguousarray(dens[:big[-1] + 1]), k_nodes, noise_entropy(sigma, True)


def horizon_bound(prior: PredictedPrior, track: SensorTrack, regions: NDArray,
                  points_per_sigma: float = 4.0) -> NDArray[np.float64]:
    """Per-step most informative bounds ``Î(z^perfect_t; z^track_t)`` (Eq. 21-23) [nats].

    Compiled for bearing sensors (:func:`agents.kernels.horizon_bound`: each candidate's
    windows sized for its own footprints, the noise convolution taken directly on the nodes
    instead of by FFT) and range sensors (:func:`agents.kernels.horizon_bound_range`, the
    exact bound of the NumPy path), both the same numbers as :func:`horizon_bound_numpy` to
    round-off; the NumPy path for other sensors. Shapes as :func:`horizon_bound_numpy`.
    """
    s = track.sensor
    kind = getattr(s, "kind", "")       # world.catalogue.SENSOR_KINDS, or another model
    nodes = _noise_nodes(float(s.sigma), float(points_per_sigma)) \
        if kind == "bearing" else None
    if nodes is None and kind != "range":
        return horizon_bound_numpy(prior, track, regions, points_per_sigma)
    t_steps = track.steps
    regions = np.asarray(regions, dtype=float)
    n_cand = max(track.poses.shape[0], regions.shape[0])
    c = kernels.as_input
    poses = c(np.broadcast_to(track.poses, (n_cand, t_steps, 3)))
    corners = c(np.broadcast_to(track.corners, (n_cand, t_steps, 4, 2)))
    if regions.shape[0] != 1:
        regions = np.broadcast_to(regions, (n_cand, t_steps, 4, 2))
    x0, y0 = prior.origin
    if kind == "range":    # the exact bound of _bound_exact, compiled
        return kernels.horizon_bound_range(prior.commons, c(prior.xs), c(prior.ys), x0, y0,
                                           prior.grid.cell, poses, corners, c(regions),
                                           float(s.p_miss), float(s.sigma),
                                           float(s.altitude), float(points_per_sigma),
                                           _PAD_SIGMAS)
    kern, k_nodes, h_noise = nodes
    return kernels.horizon_bound(prior.commons, c(prior.xs), c(prior.ys), x0, y0,
                                 prior.grid.cell, poses, corners, c(regions), 0,
                                 float(s.p_miss), float(s.sigma), 0.0, kern, k_nodes, h_noise)


def reachable_bound(prior: PredictedPrior, track: SensorTrack, centre: NDArray,
                    half_sides: NDArray, weights: NDArray) -> float:
    """The bound ``sum_t w_t Î_t`` [nats] on the coupling of ``track`` (one plan, (1, T))
    with *any* plan of a teammate that can see at most the square of half-side
    ``half_sides[t]`` (T,) [m] around ``centre`` (2,) [m] at step t (Eq. 21-23 with the
    teammate taken as the perfect sensor on the whole square). A perfect sensor on a larger
    region is more informative (its report on a smaller region is a function of its report
    on the larger), so this bounds the coupling whatever the teammate plans inside it;
    ``weights`` (T,): :func:`coupling_weights`. Used by adaptive cooperation to decide whom
    to coordinate with."""
    regions = np.asarray(centre, dtype=float) + half_sides[:, None, None] * _UNIT_SQUARE
    return float(horizon_bound(prior, track, regions[None])[0] @ weights)


def horizon_bound_numpy(prior: PredictedPrior, track: SensorTrack, regions: NDArray,
                        points_per_sigma: float = 4.0) -> NDArray[np.float64]:
    """Per-step most informative bounds ``Î(z^perfect_t; z^track_t)`` (Eq. 23) [nats], in
    NumPy (the compiled kernel's oracle, and the path for non-bearing sensors).

    Parameters
    ----------
    prior : the decision's predicted prior (``commons[t]`` is the belief at step t).
    track : the real sensor's views, poses (C | 1, T, 3), corners (C | 1, T, 4, 2).
    regions : (C | 1, T, 4, 2) footprints of the perfect sensor (only its region is used).

    Returns
    -------
    (C, T) bounds.
    """
    s = track.sensor
    t_steps = track.steps
    regions = np.asarray(regions, dtype=float)
    n_cand = max(track.poses.shape[0], regions.shape[0])
    poses = np.broadcast_to(track.poses, (n_cand, t_steps, 3))
    corners = np.broadcast_to(track.corners, (n_cand, t_steps, 4, 2))
    regions = np.broadcast_to(regions, (n_cand, t_steps, 4, 2))
    xs, ys = prior.xs, prior.ys
    out = np.zeros((n_cand, t_steps))
    for t in range(t_steps):
        common = prior.commons[t]
        # mass of the perfect sensor's region over the whole crop (its own windows)
        ry, rx, _ = _window(prior, regions[:, t])
        in_r = inside_footprint(regions[:, t, None, None], xs[rx][:, None, :],
                                ys[ry][:, :, None])
        w1 = np.where(in_r, common[ry[:, :, None], rx[:, None, :]], 0.0).sum(axis=(-2, -1))
        # the real sensor's footprint cells
        iy, ix, _ = _window(prior, corners[:, t])
        cx, cy = xs[ix][:, None, :], ys[iy][:, :, None]
        w = common[iy[:, :, None], ix[:, None, :]]                       # (C, fy, fx)
        inside = inside_footprint(corners[:, t, None, None], cx, cy)
        p_d = (1.0 - s.p_miss) * inside
        mu = s._h(poses[:, t, 0, None, None], poses[:, t, 1, None, None], cx, cy)
        in1 = inside_footprint(regions[:, t, None, None], cx, cy)
        if s.circular:
            out[:, t] = _bound_circular(w, p_d, mu, in1, w1, s.sigma, s.p_miss,
                                        points_per_sigma)
        else:
            out[:, t] = _bound_exact(w, p_d, mu, in1, w1, s.sigma, points_per_sigma)
    return out


def _bound_exact(w, p_d, mu, in1, w1, sigma, pps) -> NDArray:
    """Fallback for non-circular sensors: the exact bound on the footprint cells plus three
    aggregate cells (R1 outside the footprint, neither, and nothing else)."""
    n_cand = w.shape[0]
    res = np.zeros(n_cand)
    for c in range(n_cand):
        wc, pc, mc, rc = (a[c].ravel() for a in (w, p_d, mu, in1))
        in_fp = pc > 0
        rest_r = max(float(w1[c]) - float(wc[rc & in_fp].sum()), 0.0)
        rest_out = max(1.0 - float(wc[in_fp].sum()) - rest_r, 0.0)
        weights = np.concatenate([wc[in_fp], [rest_r, rest_out]])
        weights = weights / weights.sum()
        sensor = DiscretizedSensor(np.concatenate([pc[in_fp], [0.0, 0.0]]),
                                   np.concatenate([mc[in_fp], [0.0, 0.0]]), sigma)
        region = np.concatenate([rc[in_fp], [True, False]])
        res[c] = most_informative_bound(weights, region, sensor, pps)
    return res


def _fast_length(n: int) -> int:
    """The smallest 2^a 3^b 5^c >= n (a fast FFT length)."""
    best = 1 << max(n - 1, 1).bit_length()
    p5 = 1
    while p5 < 2 * n:
        p35 = p5
        while p35 < 2 * n:
            m = p35
            while m < n:
                m *= 2
            best = min(best, m)
            p35 *= 3
        p5 *= 5
    return best


def _bound_circular(w, p_d, mu, in1, w1, sigma, p_miss, pps) -> NDArray:
    """Eq. 23 in KL form for bearings, on a node set over the circle (module docstring)."""
    from scipy.special import rel_entr  # here: an agent process that never calls it skips it

    n_cand = w.shape[0]
    k_nodes = _fast_length(math.ceil(2.0 * math.pi * pps / sigma))
    h = 2.0 * math.pi / k_nodes
    dist = np.minimum(np.arange(k_nodes), k_nodes - np.arange(k_nodes)) * h
    kern_f = np.fft.rfft(gaussian_density(dist, sigma, True))          # noise on the nodes

    def conv(a: NDArray) -> NDArray:
        return np.fft.irfft(np.fft.rfft(a, axis=-1) * kern_f, n=k_nodes, axis=-1)

    a = (w * p_d).reshape(n_cand, -1)                                   # P(x_c) p_d(c)
    u = (mu.reshape(n_cand, -1) + math.pi) / h
    i0 = np.floor(u).astype(np.intp)
    frac = u - i0
    i0 %= k_nodes
    i1 = (i0 + 1) % k_nodes
    base = (np.arange(n_cand) * k_nodes)[:, None]

    def deposit(mass: NDArray) -> NDArray:
        hist = np.bincount((base + i0).ravel(), (mass * (1.0 - frac)).ravel(),
                           minlength=n_cand * k_nodes)
        hist += np.bincount((base + i1).ravel(), (mass * frac).ravel(),
                            minlength=n_cand * k_nodes)
        return hist.reshape(n_cand, k_nodes)

    g2 = np.maximum(conv(deposit(a)), 0.0)                              # density of z (C, K)
    p_null = np.maximum(1.0 - a.sum(axis=1), 0.0)                       # P(∅)
    smooth = h * conv(np.log(np.maximum(g2, 1e-300)))                   # ∫ N(z; node) log g
    e_log = np.take_along_axis(smooth, i0, 1) * (1.0 - frac) \
        + np.take_along_axis(smooth, i1, 1) * frac                      # at each cell's mean
    h_noise = noise_entropy(sigma, True)

    cells_a = (in1 & (p_d > 0)).reshape(n_cand, -1)
    wf = w.reshape(n_cand, -1)
    pd_ = 1.0 - p_miss
    kl_a = rel_entr(p_miss, p_null)[:, None] + pd_ * (math.log(pd_) - h_noise - e_log)
    term_a = np.where(cells_a, wf * kl_a, 0.0).sum(axis=1)
    w_a = np.where(cells_a, wf, 0.0).sum(axis=1)
    w_b = np.maximum(w1 - w_a, 0.0)
    with np.errstate(divide="ignore"):
        term_b = np.where(w_b > 0, -w_b * np.log(np.where(p_null > 0, p_null, 1.0)), 0.0)
    # P(x outside R1): at least the mass of the window's cells outside it (when R1 holds
    # nearly everything, 1 - w1 rounds to 0 while those cells may still carry ~1e-20)
    p_out = np.maximum(1.0 - w1, np.where(~in1.reshape(n_cand, -1), wf, 0.0).sum(axis=1))
    out_cells = (~in1 & (p_d > 0)).reshape(n_cand, -1)
    fo = np.maximum(conv(deposit(np.where(out_cells, a, 0.0))), 0.0)
    null_out = np.maximum(p_out - np.where(out_cells, a, 0.0).sum(axis=1), 0.0)
    # FFT round-off leaves ~1e-17 of the peak where a density is really zero: ignore it
    keep = (fo > 1e-12 * fo.max(axis=1, keepdims=True)) & (g2 > 0)
    term_out = rel_entr(null_out, p_out * p_null) + h * np.where(
        keep, rel_entr(fo, p_out[:, None] * np.where(keep, g2, 1.0)), 0.0).sum(axis=1)
    return term_a + term_b + term_out
