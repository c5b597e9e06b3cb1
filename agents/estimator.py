"""Expected entropy over a receding horizon (Eq. 3, 11, 14-15), estimated by sampling.

The cost of a plan is ``J = sum_{t=0}^{N} E[H(P(x_{k+t} | z_k .. z_{k+t}))]``: the expected
differential entropy [nats] of the filtered belief after each of the N + 1 observations the
plan makes, from the current step k to the horizon k + N. A plan is N + 1 turn rates
``u_k .. u_{k+N}``: the observation at step k + t is taken from the pose reached by
``u_k .. u_{k+t-1}`` with the roll set by ``u_{k+t}`` (Eq. 25), so every term depends on the
controls. (For N = 3 that is four summed entropies, the paper's Fig. 7-8 cost.) The sum
starts from the predicted belief ``P(x_k | z_{1:k-1})``.

With a moving target the expectation has no closed form (Eq. 14-15). Two estimators:

- :func:`expected_entropy_reference`: the definition, a plain loop over sampled target
  trajectories and observation sequences, each filtered on the full grid.
- :func:`expected_entropy`: the same expectation, stratified on the *first detection*.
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

Both return the per-step expected entropies ``(C, N + 1)``; ``J`` is their sum. In both the
true target moves continuously; the fast estimator draws its cell at the first detection from
the grid belief and its place in the cell uniformly (detection is decided at the cell centre,
where the grid's p_detect is defined).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agents.filter import entropy, predict, update
from agents.grid import Grid
from world.footprint import inside_footprint
from world.sensors import Sensor, gaussian_density
from world.target import reflect_into

__all__ = ["Draws", "PredictedPrior", "SensorTrack", "expected_entropy",
           "expected_entropy_reference", "support_box"]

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
    spread = math.ceil(4.0 * _kernel_std(kernel) * math.sqrt(max(steps, 0))) + r
    return min(r * steps, spread) + 1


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


@dataclass(frozen=True, eq=False)
class PredictedPrior:
    """The belief predicted over the horizon with no new observation, cropped to its support.

    Computed once per plan decision and shared by every cost evaluation: ``commons[t]`` is
    ``P(x_{k+t} | z_{1:k-1})`` (sy, sx) on the crop, with its ``sum p log p`` (``whole``) and
    summed-area tables of ``p log p`` (``tables``) for window sums.
    """

    grid: Grid
    kernel: NDArray
    rows: slice
    cols: slice
    commons: list
    whole: list
    tables: list
    mass_tables: list

    @classmethod
    def build(cls, grid: Grid, prior: NDArray, kernel: NDArray, steps: int) -> PredictedPrior:
        """Crop ``prior`` (ny, nx) to its support padded by the diffusion over ``steps``."""
        rows, cols = support_box(prior, diffusion_pad(kernel, steps + 1))
        crop = prior[rows, cols] / prior[rows, cols].sum()
        commons = [crop]
        for _ in range(1, steps):
            commons.append(predict(commons[-1], kernel))
        plogp = [_plogp(c) for c in commons]
        return cls(grid=grid, kernel=kernel, rows=rows, cols=cols, commons=commons,
                   whole=[float(v.sum()) for v in plogp],
                   tables=[_summed_area(v) for v in plogp],
                   mass_tables=[_summed_area(c) for c in commons])

    def max_box_mass(self, t: int, by: int, bx: int) -> float:
        """The most probability any (by, bx)-cell box holds at step t (no observation): an
        upper bound on a footprint's detection probability, the same for every candidate."""
        table = self.mass_tables[t]
        sy, sx = self.commons[t].shape
        by, bx = min(by, sy), min(bx, sx)
        s = (table[by:, bx:] - table[:-by, bx:] - table[by:, :-bx] + table[:-by, :-bx])
        return float(s.max())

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


def expected_entropy(prior: PredictedPrior, tracks: list[SensorTrack],
                     draws: Draws) -> NDArray[np.float64]:
    """Expected filtered entropy at each step of the horizon, for C candidates (fast).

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
            delta = predict(delta, kernel)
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
            br["pos"] = reflect_into(br["pos"] + br["step_std"] * bd.walk[br["t0"], t][None],
                                     grid.lo, grid.hi)
            br["belief"] = predict(br["belief"], kernel)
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
                br["step_std"] = _kernel_std(kernel) * cell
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


def _kernel_std(kernel: NDArray) -> float:
    r = kernel.size // 2
    off = np.arange(-r, r + 1)
    return math.sqrt(float(kernel @ off**2))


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
    std = _kernel_std(kernel) * grid.cell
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
