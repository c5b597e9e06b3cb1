"""The expected entropy over the horizon (Eq. 3, 11, 14-15): the stratified estimator's
per-candidate work, compiled. The ∅ branch and the window set-up are here; a
first-detection branch's sample (predict, observe, update on its window) is in
:mod:`agents.kernels.branches`.

Its NumPy twin, the oracle it is tested against to round-off, is
:func:`agents.estimator_numpy.expected_entropy_numpy`. The kernel takes 32 positional
arrays and numbers (what Numba compiles best); callers call :func:`horizon_entropy`,
which takes them as four records and two small tuples.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from agents.kernels.branches import _branch_step
from agents.kernels.filter import _predict_box, _road_step, _scale_box
from agents.kernels.numerics import (
    _HELPER,
    _INLINE,
    _JIT,
    _SHIFT,
    _atan2,
    _flush_off,
    _flush_on,
    _inside4,
    _log,
    _reflect_into,
    _sum,
)
from agents.kernels.prior import _box_sum

__all__ = ["DrawArrays", "PriorArrays", "SensorArrays", "horizon_entropy"]

_BRANCH_FLOOR = 1e-12   # as agents.horizon


class PriorArrays(NamedTuple):
    """A decision's predicted prior on its crop, with the walk and the area it is predicted
    in (:meth:`agents.horizon.PredictedPrior.kernel_inputs`)."""

    commons: NDArray     # (T, sy, sx) the no-observation beliefs, commons[t] predicted t steps
    whole: NDArray       # (T,) sum p log p of each
    tables: NDArray      # (T, sy + 1, sx + 1) their summed-area tables of p log p
    xs: NDArray          # (sx,) the crop's cell centres [m]
    ys: NDArray          # (sy,) [m]
    x0: float            # the crop's south-west corner [m]
    y0: float            # [m]
    cell: float          # the cell side [m]
    log_area: float      # log of the cell area, log [m^2]
    kernel: NDArray      # (2r + 1,) the walk's separable kernel (Eq. 28)
    pre: NDArray         # (sy, sx) the street weights on the crop; (0, 0) for a free walk
    post: NDArray        # (sy, sx), or (0, 0)
    lo_x: float          # the area's south-west corner [m]
    lo_y: float          # [m]
    hi_x: float          # its north-east corner [m]
    hi_y: float          # [m]
    step_std: float      # the walk's std per step [m]


class SensorArrays(NamedTuple):
    """The team's M sensor models (:func:`agents.estimator._sensor_arrays`)."""

    kinds: NDArray       # (M,) int64: 0 bearing, 1 range
    p_miss: NDArray      # (M,) P_miss
    sigma: NDArray       # (M,) the noise std [rad] or [m]
    alt: NDArray         # (M,) the altitude of a range sensor [m] (0 for bearing)
    circular: NDArray    # (M,) bool: an angle (the noise wraps)


class DrawArrays(NamedTuple):
    """A decision's common random numbers for M sensors (:meth:`agents.horizon.Draws.arrays`),
    indexed ``[tau, t, k, ...]``: first-detection step tau, step t, sample k."""

    cell: NDArray        # (T, K) uniforms: the target's cell at the first detection
    det: NDArray         # (T, T, K, M) uniforms: detections
    noise: NDArray       # (T, T, K, M) standard normals: measurement noise
    walk: NDArray        # (T, T, K, 2) standard normals: the target's walk
    jitter: NDArray      # (T, K, 2) uniforms: the target's place inside its cell


def horizon_entropy(prior: PriorArrays, sensors: SensorArrays, poses: NDArray,
                    corners: NDArray, draws: DrawArrays, samples: NDArray,
                    pads: tuple[int, NDArray]) -> NDArray[np.float64]:
    """Expected filtered entropy at each step of the horizon, per candidate (Eq. 3, 14-15)
    [nats], (C, T): :func:`_horizon_entropy` on the records.

    poses (M, C, T, 3) [m, m, rad] and corners (M, C, T, 4, 2) [m]: every sensor's views
    for every candidate; samples (T,) int64: the samples K_t of the branches first detected
    at step t (at most K); pads: the ∅ window's padding [cells] and each first-detection
    step's branch padding (T,) [cells] (:meth:`agents.horizon.PredictedPrior.paddings`).
    Arrays as :func:`agents.kernels.as_input` gives them.
    """
    return _horizon_entropy(*prior, *sensors, poses, corners, *draws, samples, *pads)


# --- the kernel ------------------------------------------------------------------------------

@njit(**_INLINE)
def _origin(lo, start, cell, pad, size, limit):
    i = math.floor((lo - start) / cell) - pad
    return min(max(i, 0), max(limit - size, 0))


@njit(**_JIT)
def _horizon_entropy(commons, whole, tables, xs_c, ys_c, x0c, y0c, cell, log_area, w, pre,
                     post, lo_x, lo_y, hi_x, hi_y, step_std, kinds, p_miss, sigma, alt,
                     circular, poses, corners, d_cell, d_det, d_noise, d_walk, d_jitter, k_use,
                     pad, bpad):
    """Expected filtered entropy at each step of the horizon, per candidate (Eq. 3, 14-15;
    the fast estimator of :mod:`agents.estimator`, whose NumPy twin is
    ``expected_entropy_numpy``): the positional kernel behind :func:`horizon_entropy`, its
    arguments the records' fields in order.

    The ∅ branch is ``common + delta`` on a window around the candidate's footprints, with
    the rest of its entropy sum read from the summed-area tables; histories are sampled from
    their first detection on (stratified by step and by first detecting sensor) and filtered
    on windows around the detecting footprint. Each candidate is computed on its own
    (windows sized for its own footprints), so its estimate does not depend on the batch.
    Work is confined to the boxes where a belief can be non-zero (the ∅ branch's carved
    region, a branch's support), which changes only the order of the sums.

    commons (T, sy, sx), whole (T,), tables (T, sy + 1, sx + 1): the decision's predicted
    prior on its crop (cell centres xs_c (sx,), ys_c (sy,), south-west corner x0c, y0c [m]).
    w (2r + 1,) the walk's kernel; pre, post (sy, sx) its street weights on the crop (Eq. 28
    on streets, the sampled targets walking on the streets too,
    :func:`agents.kernels.filter._road_step`; (0, 0) arrays for a free walk); lo/hi the
    area's corners [m]; step_std the walk's std per step [m]. Per sensor j (M,): kinds
    (0 bearing, 1 range), p_miss, sigma, alt, circular.
    poses (M, C, T, 3), corners (M, C, T, 4, 2). Draws: d_cell (T, K), d_det and d_noise
    (T, T, K, M), d_walk (T, T, K, 2), d_jitter (T, K, 2); k_use (T,) samples per
    first-detection step; pad the ∅ window's and bpad (T,) the branches' diffusion paddings
    [cells]. Returns (C, T) [nats].
    """
    old = _flush_on()   # subnormals flushed to zero inside (see _flush_on)
    n_sens = poses.shape[0]
    n_cand = poses.shape[1]
    t_steps = poses.shape[2]
    sy, sx = commons.shape[1], commons.shape[2]
    r = w.size // 2
    road = pre.shape[0] > 0 and r > 0
    k_max = d_cell.shape[1]
    out = np.zeros((n_cand, t_steps))
    # --- window sizes of every candidate (scratch is sized once for the largest) -------------
    wys = np.empty(n_cand, np.int64)
    wxs = np.empty(n_cand, np.int64)
    oys = np.empty(n_cand, np.int64)
    oxs = np.empty(n_cand, np.int64)
    fcell = np.empty((n_cand, t_steps, n_sens), np.int64)
    for c in range(n_cand):
        lx, ly, hx, hy = np.inf, np.inf, -np.inf, -np.inf
        for j in range(n_sens):
            for t in range(t_steps):
                fx0, fy0, fx1, fy1 = np.inf, np.inf, -np.inf, -np.inf
                for q in range(4):
                    vx = corners[j, c, t, q, 0]
                    vy = corners[j, c, t, q, 1]
                    fx0, fx1 = min(fx0, vx), max(fx1, vx)
                    fy0, fy1 = min(fy0, vy), max(fy1, vy)
                lx, hx = min(lx, fx0), max(hx, fx1)
                ly, hy = min(ly, fy0), max(hy, fy1)
                fcell[c, t, j] = math.ceil(max(fx1 - fx0, fy1 - fy0) / cell) + 2
        wy = min(math.ceil((hy - ly) / cell) + 1 + 2 * pad, sy)
        wx = min(math.ceil((hx - lx) / cell) + 1 + 2 * pad, sx)
        wys[c], wxs[c] = wy, wx
        oys[c] = _origin(ly, y0c, cell, pad, wy, sy)
        oxs[c] = _origin(lx, x0c, cell, pad, wx, sx)
    wy_m = max(wys.max(), 1)
    wx_m = max(wxs.max(), 1)
    n_br = t_steps * n_sens
    # per (t, j): detection probability and noise-free measurement on the window, and the
    # box of the footprint's cells
    pdw = np.zeros((t_steps, n_sens, wy_m, wx_m))
    muw = np.zeros((t_steps, n_sens, wy_m, wx_m))
    fbox = np.zeros((t_steps, n_sens, 4), np.int64)
    delta = np.zeros((wy_m, wx_m))
    qm = np.zeros((wy_m, wx_m))
    mb = np.zeros((wy_m, wx_m))
    dtmp = np.zeros((wy_m, wx_m))
    dnew = np.zeros((wy_m, wx_m))
    ext = np.zeros(max(wy_m, wx_m) + 2 * r + 2)
    row = np.zeros(max(wy_m, wx_m) + 2)
    row2 = np.zeros(max(wy_m, wx_m) + 2)
    zero = np.zeros(max(wy_m, wx_m) + 2)
    cdf = np.zeros(wy_m * wx_m)
    cdf_cell = np.zeros(wy_m * wx_m, np.int64)
    # branches: beliefs (n_br, K, wy, wx) on their windows, support boxes, state
    bel = np.zeros((n_br, k_max, wy_m, wx_m))
    bscale = np.ones((n_br, k_max))
    pred = np.zeros((wy_m, wx_m))
    btmp = np.zeros((wy_m, wx_m))
    sup = np.zeros((n_br, k_max, 4), np.int64)
    bpos = np.zeros((n_br, k_max, 2))
    bdet = np.zeros((n_br, k_max, n_sens), np.bool_)
    binfo = np.zeros((n_br, 7), np.int64)       # t0, k, by0, bx0, by_n, bx_n, alive
    bweight = np.zeros(n_br)
    zlist = np.zeros(n_sens)
    dlist = np.zeros(n_sens, np.bool_)

    for c in range(n_cand):
        wy, wx, oy, ox = wys[c], wxs[c], oys[c], oxs[c]
        x0w = x0c + ox * cell
        y0w = y0c + oy * cell
        # --- footprint fields on this window ------------------------------------------------
        for t in range(t_steps):
            for j in range(n_sens):
                _footprint_field(pdw, muw, fbox, t, j, corners, poses, c, kinds[j], alt[j],
                                 1.0 - p_miss[j], xs_c, ys_c, ox, oy, wx, wy, x0w, y0w, cell,
                                 row)
        # --- the ∅ branch, and the branches of the first detections -------------------------
        # the box where delta may be non-zero (int64, not literals: one compiled
        # specialisation of _predict_box and _row_pass, shared with the filter's)
        i0 = np.int64(0)
        d0, d1, d2, d3 = i0, i0, i0, i0
        mass = 1.0
        for b in range(n_br):
            binfo[b, 6] = 0
        for t in range(t_steps):
            if t > 0 and d0 < d1 and d2 < d3:
                if road:
                    _scale_box(delta, pre, oy, ox, d0, d1, d2, d3)
                d0, d1, d2, d3 = _predict_box(delta, dnew, dtmp, ext, d0, d1, d2, d3, wy, wx,
                                              w)
                if road:
                    _scale_box(dnew, post, oy, ox, d0, d1, d2, d3)
                for i in range(d0, d1):
                    for e in range(d2, d3):
                        delta[i, e] = dnew[i, e]
            a0, a1, a2, a3 = d0, d1, d2, d3
            for j in range(n_sens):
                f0, f1, f2, f3 = fbox[t, j, 0], fbox[t, j, 1], fbox[t, j, 2], fbox[t, j, 3]
                if f0 < f1:
                    if a0 < a1:
                        a0, a1, a2, a3 = min(a0, f0), max(a1, f1), min(a2, f2), max(a3, f3)
                    else:
                        a0, a1, a2, a3 = f0, f1, f2, f3
            s_box = 0.0
            det_sum = 0.0
            na = a3 - a2
            for i in range(a0, a1):
                crow = commons[t, oy + i, ox + a2:ox + a3]
                qrow = qm[i, a2:a3]
                mrow = mb[i, a2:a3]
                for e in range(na):
                    qrow[e] = crow[e]
                if d0 <= i < d1 and d2 < d3:
                    drow = delta[i, d2:d3]
                    qd = qm[i, d2:d3]
                    for e in range(d3 - d2):
                        qd[e] = qd[e] + drow[e]
                for e in range(na):
                    mrow[e] = 1.0
                for j in range(n_sens):
                    prow = pdw[t, j, i, a2:a3]
                    for e in range(na):
                        mrow[e] = mrow[e] * (1.0 - prow[e])
                for e in range(na):
                    v = qrow[e]
                    q = v * mrow[e]
                    mrow[e] = q
                    row[e] = v - q
                    row2[e] = q * _log(q + _SHIFT)
                det_sum += _sum(row, na)
                s_box += _sum(row2, na)
            p_branch = max(det_sum, 0.0)
            mass = max(mass - p_branch, 0.0)
            s_all = whole[t] + s_box
            if a0 < a1:
                s_all -= _box_sum(tables[t], oy + a0, ox + a2, a1 - a0, a3 - a2)
            out[c, t] += -s_all + (mass * math.log(mass) if mass > 0 else 0.0) + mass * log_area
            for i in range(a0, a1):                        # delta = q - common
                crow = commons[t, oy + i, ox + a2:ox + a3]
                mrow = mb[i, a2:a3]
                drow = delta[i, a2:a3]
                for e in range(na):
                    drow[e] = mrow[e] - crow[e]
            d0, d1, d2, d3 = a0, a1, a2, a3

            # --- branches whose first detection came before t: walk, predict, observe ------
            for b in range(n_br):
                if binfo[b, 6] == 0:
                    continue
                t0 = binfo[b, 0]
                for k in range(binfo[b, 1]):
                    if road:
                        bpos[b, k, 0], bpos[b, k, 1] = _road_step(
                            bpos[b, k, 0], bpos[b, k, 1], d_walk[t0, t, k, 0],
                            d_walk[t0, t, k, 1], post, w, x0c, y0c, cell)
                    else:
                        bpos[b, k, 0] = _reflect_into(
                            bpos[b, k, 0] + step_std * d_walk[t0, t, k, 0], lo_x, hi_x)
                        bpos[b, k, 1] = _reflect_into(
                            bpos[b, k, 1] + step_std * d_walk[t0, t, k, 1], lo_y, hi_y)
                    out[c, t] += _branch_step(b, k, t, t0, t0 == t, bel, bscale, pred, btmp,
                                              ext, zero, sup, bpos, bdet, binfo, w, road, pre,
                                              post, oy, ox, pdw, muw,
                                              fbox, kinds, p_miss, sigma, alt, circular, poses,
                                              corners, c,
                                              d_det, d_noise, zlist, dlist, row, log_area,
                                              bweight, qm)
            # --- first detection at t, by sensor f (the first to detect, in index order) ----
            for i in range(a0, a1):
                for e in range(a2, a3):
                    mb[i, e] = qm[i, e]
            for f in range(n_sens):
                f0, f1, f2, f3 = fbox[t, f, 0], fbox[t, f, 1], fbox[t, f, 2], fbox[t, f, 3]
                n = 0
                acc = 0.0
                for i in range(f0, f1):
                    for e in range(f2, f3):
                        s = mb[i, e] * pdw[t, f, i, e]
                        mb[i, e] = mb[i, e] * (1.0 - pdw[t, f, i, e])
                        if s > 0.0:
                            acc += s
                            cdf[n] = acc
                            cdf_cell[n] = i * wx + e
                            n += 1
                weight = acc
                if not weight > _BRANCH_FLOOR:
                    continue
                b = t * n_sens + f
                kb = k_use[t]
                binfo[b, 0], binfo[b, 1], binfo[b, 6] = t, kb, 1
                bweight[b] = weight
                bp = bpad[t]
                fx0, fy0 = np.inf, np.inf
                for q in range(4):
                    fx0 = min(fx0, corners[f, c, t, q, 0])
                    fy0 = min(fy0, corners[f, c, t, q, 1])
                by_n = min(fcell[c, t, f] + 2 * bp, wy)
                bx_n = min(fcell[c, t, f] + 2 * bp, wx)
                binfo[b, 2] = _origin(fy0, y0w, cell, bp, by_n, wy)
                binfo[b, 3] = _origin(fx0, x0w, cell, bp, bx_n, wx)
                binfo[b, 4], binfo[b, 5] = by_n, bx_n
                for k in range(kb):
                    u = d_cell[t, k]
                    # inverse CDF: the first cell whose cumulative share exceeds u
                    lo_i, hi_i = 0, n
                    while lo_i < hi_i:
                        mid = (lo_i + hi_i) >> 1
                        if cdf[mid] / weight <= u:
                            lo_i = mid + 1
                        else:
                            hi_i = mid
                    idx = cdf_cell[min(lo_i, n - 1)]
                    jy, jx = idx // wx, idx % wx
                    bpos[b, k, 0] = xs_c[ox + jx] + (d_jitter[t, k, 0] - 0.5) * cell
                    bpos[b, k, 1] = ys_c[oy + jy] + (d_jitter[t, k, 1] - 0.5) * cell
                    for j in range(n_sens):
                        if j == f:
                            bdet[b, k, j] = True
                        elif j > f:
                            bdet[b, k, j] = d_det[t, t, k, j] < pdw[t, j, jy, jx]
                        else:
                            bdet[b, k, j] = False
                    out[c, t] += _branch_step(b, k, t, t, t == t, bel, bscale, pred, btmp, ext,
                                              zero, sup, bpos, bdet, binfo, w, road, pre, post,
                                              oy, ox, pdw, muw, fbox, kinds,
                                              p_miss, sigma, alt, circular, poses, corners, c,
                                              d_det, d_noise, zlist, dlist, row, log_area,
                                              bweight, qm)
    _flush_off(old)
    return out



@njit(**_HELPER)
def _footprint_field(pdw, muw, fbox, t, j, corners, poses, c, kind, alt, pd_j, xs_c, ys_c, ox,
                     oy, wx, wy, x0w, y0w, cell, row):
    """Sensor j's detection probability and noise-free measurement at step t on the cells
    of the window (pdw[t, j], muw[t, j]; zero detection outside the footprint), and the box
    of the footprint's cells (fbox[t, j])."""
    for i in range(wy):
        for e in range(wx):
            pdw[t, j, i, e] = 0.0
    fx0, fy0, fx1, fy1 = np.inf, np.inf, -np.inf, -np.inf
    for q in range(4):
        fx0, fx1 = min(fx0, corners[j, c, t, q, 0]), max(fx1, corners[j, c, t, q, 0])
        fy0, fy1 = min(fy0, corners[j, c, t, q, 1]), max(fy1, corners[j, c, t, q, 1])
    ix0 = max(math.floor((fx0 - x0w) / cell - 0.5), 0)
    ix1 = min(math.ceil((fx1 - x0w) / cell - 0.5) + 1, wx)
    iy0 = max(math.floor((fy0 - y0w) / cell - 0.5), 0)
    iy1 = min(math.ceil((fy1 - y0w) / cell - 0.5) + 1, wy)
    ax0, ay0 = corners[j, c, t, 0, 0], corners[j, c, t, 0, 1]
    ax1, ay1 = corners[j, c, t, 1, 0], corners[j, c, t, 1, 1]
    ax2, ay2 = corners[j, c, t, 2, 0], corners[j, c, t, 2, 1]
    ax3, ay3 = corners[j, c, t, 3, 0], corners[j, c, t, 3, 1]
    px, py = poses[j, c, t, 0], poses[j, c, t, 1]
    b0, b1, b2, b3 = wy, 0, wx, 0
    for i in range(iy0, iy1):
        yc = ys_c[oy + i]
        lo_e, hi_e = wx, 0
        for e in range(ix0, ix1):
            xc = xs_c[ox + e]
            ins = _inside4(ax0, ay0, ax1, ay1, ax2, ay2, ax3, ay3, xc, yc)
            pdw[t, j, i, e] = pd_j if ins else 0.0
            if kind == 0:
                muw[t, j, i, e] = _atan2(yc - py, xc - px)
            else:
                dx = xc - px
                dy = yc - py
                muw[t, j, i, e] = math.sqrt(dx * dx + dy * dy + alt * alt)
            if ins:
                lo_e = min(lo_e, e)
                hi_e = max(hi_e, e + 1)
        if lo_e < hi_e:
            b0, b1 = min(b0, i), max(b1, i + 1)
            b2, b3 = min(b2, lo_e), max(b3, hi_e)
    if b0 >= b1:
        b0, b1, b2, b3 = 0, 0, 0, 0
    fbox[t, j, 0], fbox[t, j, 1], fbox[t, j, 2], fbox[t, j, 3] = b0, b1, b2, b3

