"""The stratified horizon estimator in NumPy: the oracle of the compiled one.

This is the estimator the planner ran before its kernels were compiled
(:func:`agents.kernels.horizon_entropy`), kept as it was, vectorised over candidates with
NumPy: the same stratification on the first detection, the same windows, the same common
random numbers (:mod:`agents.estimator` describes the method). The kernel must agree with it
to round-off (``tests/agents/test_kernels.py``). Two differences are by design: the kernel
sizes every candidate's windows for that candidate alone (here a batch shares the largest),
and it skips a candidate's first-detection branch below 1e-12 probability (here a branch is
kept for the whole batch if any candidate needs it); both change a candidate's cost only
where it depends on its batch, far below round-off of the planner's decisions for the
paper's horizons, and never for a batch of one.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from agents.estimator import road_step
from agents.filter import RoadWeights, entropy, predict, update
from agents.grid import Grid
from agents.horizon import (
    _BRANCH_FLOOR,
    _FULL_SAMPLES_AT,
    Draws,
    PredictedPrior,
    SensorTrack,
    diffusion_pad,
    kernel_std,
)
from world.footprint import inside_footprint
from world.sensors import gaussian_density
from world.target import reflect_into

__all__ = ["StratifiedNumpyEstimator", "build_prior_numpy", "expected_entropy_numpy"]


class StratifiedNumpyEstimator:
    """:func:`expected_entropy_numpy` behind the estimator contract."""

    name = "stratified-numpy"

    def __call__(self, prior: PredictedPrior, tracks: list[SensorTrack],
                 draws: Draws) -> NDArray[np.float64]:
        return expected_entropy_numpy(prior, tracks, draws)


def build_prior_numpy(grid: Grid, prior: NDArray, kernel: NDArray,
                      steps: int, road: RoadWeights | None = None) -> PredictedPrior:
    """:meth:`PredictedPrior.build` in NumPy (scipy's convolution, cumulative sums)."""
    from agents.horizon import support_box

    rows, cols = support_box(prior, diffusion_pad(kernel, steps + 1))
    crop = prior[rows, cols] / prior[rows, cols].sum()
    road = road if kernel.size > 1 else None
    on_crop = None if road is None else road.crop(rows, cols)
    commons = [crop]
    for _ in range(1, steps):
        commons.append(predict(commons[-1], kernel, on_crop))
    plogp = [_plogp(c) for c in commons]
    return PredictedPrior(grid=grid, kernel=kernel, rows=rows, cols=cols,
                          commons=np.array(commons), whole=np.array([v.sum() for v in plogp]),
                          tables=np.array([_summed_area(v) for v in plogp]),
                          mass_tables=np.array([_summed_area(c) for c in commons]),
                          belief=np.asarray(prior, dtype=float), road=road)


def _plogp(p: NDArray) -> NDArray:
    """``p log p`` with 0 log 0 = 0 (the shift by 1e-300 changes no term by more than 1e-297)."""
    return p * np.log(p + 1e-300)


def _box_sums(table: NDArray, oy: NDArray, ox: NDArray, wy: int, wx: int) -> NDArray:
    """Sums over boxes ``[oy, oy + wy) x [ox, ox + wx)`` from a summed-area table (ny+1, nx+1)."""
    return (table[oy + wy, ox + wx] - table[oy, ox + wx] - table[oy + wy, ox]
            + table[oy, ox])


def _summed_area(a: NDArray) -> NDArray:
    table = np.zeros((a.shape[0] + 1, a.shape[1] + 1))
    table[1:, 1:] = a.cumsum(axis=0).cumsum(axis=1)
    return table


def _origin(lo: NDArray, start: float, cell: float, pad: int, size: int, limit: int) -> NDArray:
    """First cell index of windows of ``size`` cells holding coordinates from ``lo`` [m] on,
    padded by ``pad`` cells, clamped into ``[0, limit - size]``."""
    i = np.floor((lo - start) / cell).astype(np.intp) - pad
    return np.clip(i, 0, max(limit - size, 0))


def expected_entropy_numpy(prior: PredictedPrior, tracks: list[SensorTrack],
                     draws: Draws) -> NDArray[np.float64]:
    """Expected filtered entropy at each step of the horizon, for C candidates (NumPy).

    The ∅ branch is kept as ``common + delta``: ``common_t`` is the prior predicted t steps
    with no observation (one array for all candidates), and ``delta`` the probability that
    the footprints carved out, diffused since; ``delta`` is non-zero only in a window around
    each candidate's footprints over the horizon (padded by the kernel radius per step), so
    per candidate only that window is touched. The ∅ branch's entropy is
    ``-(1/m) [S_t - S_t(window) + sum_window q log q] + log m + log A`` with ``S_t`` the
    whole-crop ``sum p log p`` of ``common_t`` and ``S_t(window)`` read from a summed-area
    table; its mass m is ``P(∅ through t)``.

    Parameters
    ----------
    prior : the predicted prior of this decision (:meth:`PredictedPrior.build`).
    tracks : M sensor tracks, each with poses (C | 1, T, 3) and corners (C | 1, T, 4, 2).
    draws : common random numbers with T steps and M sensors.

    Returns
    -------
    (C, T) expected entropies [nats]; the cost J (Eq. 3) is their sum over the last axis.
    """
    grid, kernel = prior.grid, prior.kernel
    t_steps = tracks[0].steps
    if t_steps != prior.steps:
        raise ValueError(f"tracks have {t_steps} steps, the predicted prior {prior.steps}")
    n_cand = max(tr.poses.shape[0] for tr in tracks)
    cell = grid.cell
    log_area = math.log(grid.cell_area)
    commons, whole, tables = prior.commons, prior.whole, prior.tables
    sy, sx = commons[0].shape
    cx0, cy0 = prior.origin
    xs, ys = prior.xs, prior.ys

    # --- one window per candidate holding all its footprints over the horizon ----------------
    corners = [np.broadcast_to(tr.corners, (n_cand, t_steps, 4, 2)) for tr in tracks]
    poses = [np.broadcast_to(tr.poses, (n_cand, t_steps, 3)) for tr in tracks]
    allc = np.concatenate([c.reshape(n_cand, -1, 2) for c in corners], axis=1)
    lo, hi = allc.min(axis=1), allc.max(axis=1)                 # (C, 2)
    pad = diffusion_pad(kernel, t_steps)
    wy = min(int(np.ceil((hi[:, 1] - lo[:, 1]).max() / cell)) + 1 + 2 * pad, sy)
    wx = min(int(np.ceil((hi[:, 0] - lo[:, 0]).max() / cell)) + 1 + 2 * pad, sx)
    oy = _origin(lo[:, 1], cy0, cell, pad, wy, sy)
    ox = _origin(lo[:, 0], cx0, cell, pad, wx, sx)
    iy = oy[:, None] + np.arange(wy)                            # (C, wy)
    ix = ox[:, None] + np.arange(wx)                            # (C, wx)
    frame = {"cx": xs[ix][:, None, :], "cy": ys[iy][:, :, None],  # (C,1,wx), (C,wy,1)
             "x0": cx0 + ox * cell, "y0": cy0 + oy * cell, "size": (wy, wx)}
    on_crop = prior.road_crop
    if on_crop is not None:    # the street weights on each candidate's window (C, wy, wx)
        win_road = RoadWeights(post=on_crop.post[iy[:, :, None], ix[:, None, :]],
                               pre=on_crop.pre[iy[:, :, None], ix[:, None, :]])
    else:
        win_road = None

    out = np.zeros((n_cand, t_steps))
    spans = [tr.span for tr in tracks]
    if all(sp is not None for sp in spans):
        box = math.ceil(max(spans) / cell) + 2
        max_mass = [prior.max_box_mass(t, box, box) for t in range(t_steps)]
    else:  # without a known footprint size every branch gets all its samples
        max_mass = [1.0] * t_steps
    delta = np.zeros((n_cand, wy, wx))
    mass = np.ones(n_cand)                                      # P(∅ through t - 1)
    branches: list[dict] = []
    for t in range(t_steps):
        common = commons[t][iy[:, :, None], ix[:, None, :]]    # (C, wy, wx)
        if t > 0:
            delta = predict(delta, kernel, win_road)
        q_minus = common + delta                                # P(x_t, ∅ before t)
        fields = []
        null_lik = np.ones_like(q_minus)
        for j, tr in enumerate(tracks):
            inside = inside_footprint(corners[j][:, t, None, None], frame["cx"], frame["cy"])
            p_d = (1.0 - tr.sensor.p_miss) * inside
            pose = poses[j][:, t]
            mu = tr.sensor._h(pose[:, 0, None, None], pose[:, 1, None, None],
                              frame["cx"], frame["cy"])
            fields.append((p_d, mu))
            null_lik = null_lik * (1.0 - p_d)
        q = q_minus * null_lik                                  # P(x_t, ∅ through t)
        det_mass = q_minus - q                                  # P(x_t, ∅ before, det at t)
        p_branch = np.maximum(det_mass.sum(axis=(-2, -1)), 0.0)
        mass = np.maximum(mass - p_branch, 0.0)
        s_all = (whole[t] - _box_sums(tables[t], oy, ox, wy, wx)
                 + _plogp(q).sum(axis=(-2, -1)))                # sum q log q over the crop
        # m H(q / m) = -S + m log m + m log A
        out[:, t] += -s_all + np.where(mass > 0, mass * np.log(np.where(mass > 0, mass, 1.0)),
                                       0.0) + mass * log_area
        delta = q - common

        for br in branches:                                     # first detection before t
            bd = br["draws"]
            if on_crop is None:
                br["pos"] = reflect_into(br["pos"] + br["step_std"] * bd.walk[br["t0"], t][None],
                                         grid.lo, grid.hi)
                br["belief"] = predict(br["belief"], kernel)
            else:
                walk = bd.walk[br["t0"], t]
                pos = br["pos"]
                for c in range(pos.shape[0]):
                    for k in range(pos.shape[1]):
                        pos[c, k] = road_step(pos[c, k, 0], pos[c, k, 1], walk[k, 0],
                                              walk[k, 1], on_crop.post, kernel, cx0, cy0,
                                              cell)
                gather = br["gather"]
                br_road = RoadWeights(post=gather(win_road.post)[:, None],
                                      pre=gather(win_road.pre)[:, None])
                br["belief"] = predict(br["belief"], kernel, br_road)
            _branch_observe(br, t, tracks, corners, poses, fields, bd, grid, out)
        # first detection at t, stratified by the first sensor f that detects (in index
        # order): P(x, ∅ before t, sensors < f miss, f detects); one window per candidate
        bpad = diffusion_pad(kernel, t_steps - 1 - t)
        miss_before = q_minus
        for f in range(len(tracks)):
            stratum = miss_before * fields[f][0]
            miss_before = miss_before * (1.0 - fields[f][0])
            weight = stratum.sum(axis=(-2, -1))
            if float(weight.max()) > _BRANCH_FLOOR:
                # a rare branch gets fewer samples: its share of J is its weight times its
                # entropy, so its sampling error is scaled down by the weight. The weight is
                # bounded by the most mass any footprint-sized box holds, which does not
                # depend on the candidates (a candidate's cost is the same in any batch)
                top = max_mass[t]
                k_use = max(1, math.ceil(draws.samples * min(1.0, top / _FULL_SAMPLES_AT)))
                bd = draws.head(k_use)
                br = _branch_start(t, f, q_minus, stratum, weight, corners, fields, bd,
                                   frame, cell, bpad)
                br["step_std"] = kernel_std(kernel) * cell
                br["draws"] = bd
                _branch_observe(br, t, tracks, corners, poses, fields, bd, grid, out)
                branches.append(br)
    return out


class _Blocks:
    """Cut one (by, bx) block per candidate, at its own offset, out of (C, wy, wx) arrays."""

    def __init__(self, oy: NDArray, ox: NDArray, by: int, bx: int) -> None:
        self.c = np.arange(oy.shape[0])
        self.oy, self.ox, self.shape = oy, ox, (by, bx)

    def __call__(self, a: NDArray) -> NDArray:
        view = np.lib.stride_tricks.sliding_window_view(a, self.shape, axis=(1, 2))
        return view[self.c, self.oy, self.ox]


def _branch_start(t: int, f: int, q_minus: NDArray, stratum: NDArray, weight: NDArray,
                  corners, fields, draws: Draws, frame: dict, cell: float, bpad: int) -> dict:
    """Sample the histories whose first detection is at step t by sensor f: the target cell
    ∝ ``stratum`` (inverse CDF with the shared uniforms), sensors before f miss, f detects,
    those after f detect independently; cut the window around f's footprint."""
    n_cand, wy, wx = stratum.shape
    flat = stratum.reshape(n_cand, -1)
    cdf = np.cumsum(flat, axis=1)
    tot = np.where(cdf[:, -1:] > 0, cdf[:, -1:], 1.0)
    offset = np.arange(n_cand)[:, None]
    cdf = cdf / tot + offset                                    # rows stacked on one axis
    u = draws.cell[t][None, :] + offset                         # (C, K)
    idx = np.searchsorted(cdf.ravel(), u.ravel(), side="right").reshape(u.shape)
    idx = np.clip(idx - offset * flat.shape[1], 0, flat.shape[1] - 1)
    jy, jx = np.divmod(idx, wx)
    # which sensors detect is decided at the cell's centre (where p_detect is defined); the
    # target itself lies anywhere in the cell, as the world's does
    centre = np.stack([frame["cx"][offset, 0, jx], frame["cy"][offset, jy, 0]], axis=-1)
    pos = centre + (draws.jitter[t][None] - 0.5) * cell
    m_sensors = len(fields)
    order = np.arange(m_sensors)
    p_det = np.stack([fl[0][offset, jy, jx] for fl in fields], axis=-1)     # (C, K, M)
    detected = (order == f) | ((order > f) & (draws.det[t, t][None] < p_det))
    # the window: f's footprint at t, padded by the diffusion over the remaining steps
    fc = corners[f][:, t]                                                   # (C, 4, 2)
    f_cells = int(np.ceil(max(np.ptp(fc[..., 0], axis=-1).max(),
                              np.ptp(fc[..., 1], axis=-1).max()) / cell)) + 2
    by_n, bx_n = min(f_cells + 2 * bpad, wy), min(f_cells + 2 * bpad, wx)
    by0 = _origin(fc[..., 1].min(axis=-1), frame["y0"], cell, bpad, by_n, wy)
    bx0 = _origin(fc[..., 0].min(axis=-1), frame["x0"], cell, bpad, bx_n, wx)
    gather = _Blocks(by0, bx0, by_n, bx_n)
    belief = np.broadcast_to(gather(q_minus)[:, None], (n_cand, draws.samples, by_n, bx_n))
    return {"t0": t, "weight": weight, "pos": pos, "detected": detected, "gather": gather,
            "belief": belief}


def _branch_observe(br: dict, t: int, tracks, corners, poses, fields, draws: Draws,
                    grid: Grid, out: NDArray) -> None:
    """Update a branch's window beliefs (C, K, by, bx) with every sensor's observation at step
    t and add the branch's probability times its mean entropy to ``out[:, t]``."""
    t0 = br["t0"]
    pos = br["pos"]
    gather = br["gather"]
    liks = []
    for j, tr in enumerate(tracks):
        s = tr.sensor
        if t == t0:
            det = br["detected"][..., j]
        else:
            inside = inside_footprint(corners[j][:, t, None], pos[..., 0], pos[..., 1])
            det = inside & (draws.det[t0, t, :, j][None] >= s.p_miss)
        pose = poses[j][:, t, None]                                        # (C, 1, 3)
        z = s._h(pose[..., 0], pose[..., 1], pos[..., 0], pos[..., 1]) \
            + s.sigma * draws.noise[t0, t, :, j][None]
        p_d = gather(fields[j][0])[:, None]                               # (C, 1, by, bx)
        resid = z[..., None, None] - gather(fields[j][1])[:, None]        # (C, K, by, bx)
        if s.circular and s.sigma < 0.5:  # |resid| < 3 pi: one fold of 2 pi suffices
            np.subtract(resid, 2 * np.pi, out=resid, where=resid > np.pi)
            np.add(resid, 2 * np.pi, out=resid, where=resid < -np.pi)
            # N(resid; 0, sigma^2) in place: exp(-(resid / sigma)^2 / 2) / (sigma sqrt(2 pi))
            np.multiply(resid, 1.0 / s.sigma, out=resid)
            np.square(resid, out=resid)
            np.multiply(resid, -0.5, out=resid)
            np.exp(resid, out=resid)
            np.multiply(resid, p_d * (1.0 / (s.sigma * math.sqrt(2.0 * math.pi))), out=resid)
            dens = resid
        else:
            dens = p_d * gaussian_density(resid, s.sigma, s.circular)
        liks.append(np.where(det[..., None, None], dens, 1.0 - p_d))
    post, _ = update(br["belief"], liks)
    br["belief"] = post
    out[:, t] += br["weight"] * entropy(post, grid.cell_area).mean(axis=1)


