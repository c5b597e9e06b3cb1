"""The grid filter's kernels (Eq. 27-29): the separable prediction (Eq. 28) on whole
beliefs and on boxes, the street-constrained prediction and walk, the fused filter step
(predict, update, entropy), and the cell-averaged likelihood of a footprint's box (Eq. 29).

Their NumPy references are the pure functions of :mod:`agents.filter` (``predict``,
``update``, ``entropy``, ``cell_likelihood``) and :func:`agents.estimator.road_step`; the
box passes (``_row_pass``, ``_col_row``, ``_col_pass``, ``_predict_box``, ``_scale_box``)
are also the estimator's and the predicted prior's (:mod:`agents.kernels.estimator`,
:mod:`agents.kernels.prior`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from agents.kernels.numerics import (
    _HELPER,
    _INLINE,
    _INV_SQRT_2,
    _JIT,
    _SHIFT,
    _TINY,
    _U,
    _density,
    _flush_off,
    _flush_on,
    _h,
    _inside,
    _log,
    _refl,
    _sum,
)

__all__ = ["cell_likelihood_box", "entropy", "plogp_sum", "predict", "predict_road",
           "predict_update_entropy"]


@njit(**_HELPER)
def _row_pass(src, r0, r1, c0, c1, nx, ny, w, out, ext, C0, C1, scale):
    """Correlate rows ``r0 .. r1`` of ``scale * src`` (zero outside columns [c0, c1),
    reflected at 0 and nx) with the symmetric kernel ``w`` (radius r >= 1); write columns
    [C0, C1) of those rows into ``out``, and zeros into the same columns of the rows within
    2r of them (the band :func:`_col_row` reads). Summed in scipy's order."""
    r = w.size // 2
    n = C1 - C0
    width = n + 2 * r
    base = C0 - r                             # ext[e] holds column base + e
    lo_c = max(c0, base)
    hi_c = min(c1, base + width)
    e_lo = min(max(-base, 0), width)          # ext[:e_lo] and ext[e_hi:] reflect
    e_hi = max(min(nx - base, width), e_lo)
    sf = src.reshape(-1)
    of = out.reshape(-1)
    s_stride = src.shape[1]
    o_stride = out.shape[1]
    un = _U(n)
    wc = w[r]
    w1 = w[r + 1]
    w2 = w[r + 2] if r >= 2 else 0.0
    w3 = w[r + 3] if r >= 3 else 0.0
    m = ext[r:]
    l1, h1 = ext[r - 1:], ext[r + 1:]
    l2, h2 = (ext[r - 2:], ext[r + 2:]) if r >= 2 else (m, m)
    l3, h3 = (ext[r - 3:], ext[r + 3:]) if r >= 3 else (m, m)
    cnt = _U(max(hi_c - lo_c, 0))
    dbase = _U(max(lo_c - base, 0))
    for i in range(max(r0 - 2 * r, 0), min(r1 + 2 * r, ny)):
        ob = _U(i * o_stride + C0)
        if i < r0 or i >= r1:
            for e in range(un):
                of[ob + e] = 0.0
            continue
        for e in range(width):
            ext[e] = 0.0
        sb = _U(i * s_stride + lo_c)
        for e in range(cnt):
            ext[dbase + e] = sf[sb + e] * scale
        for e in range(e_lo):
            s = _refl(base + e, nx)
            ext[e] = src[i, s] * scale if c0 <= s < c1 else 0.0
        for e in range(e_hi, width):
            s = _refl(base + e, nx)
            ext[e] = src[i, s] * scale if c0 <= s < c1 else 0.0
        if r == 1:
            for e in range(un):
                of[ob + e] = wc * m[e] + (l1[e] + h1[e]) * w1
        elif r == 2:
            for e in range(un):
                of[ob + e] = (wc * m[e] + (l2[e] + h2[e]) * w2) + (l1[e] + h1[e]) * w1
        elif r == 3:
            for e in range(un):
                of[ob + e] = (((wc * m[e] + (l3[e] + h3[e]) * w3) + (l2[e] + h2[e]) * w2)
                              + (l1[e] + h1[e]) * w1)
        else:
            for e in range(un):
                of[ob + e] = wc * m[e]
            for k in range(r, 0, -1):       # the outermost taps first
                wk = w[r + k]
                lo = ext[r - k:]
                hi = ext[r + k:]
                for e in range(un):
                    of[ob + e] += (lo[e] + hi[e]) * wk


@njit(**_HELPER)
def _col_row(tmp, i, C0, C1, ny, w, dst, db):
    """Row i of the correlation along columns of ``tmp`` (reflected at 0 and ny), on columns
    [C0, C1), into the flat ``dst`` from offset ``db``. Reads the rows within r of i, which
    :func:`_row_pass` filled (data or zeros)."""
    r = w.size // 2
    tf = tmp.reshape(-1)
    stride = tmp.shape[1]
    un = _U(C1 - C0)
    udb = _U(db)
    b0 = _U(_refl(i, ny) * stride + C0)
    wc = w[r]
    bl1 = _U(_refl(i - 1, ny) * stride + C0)
    bh1 = _U(_refl(i + 1, ny) * stride + C0)
    w1 = w[r + 1]
    if r == 1:
        for e in range(un):
            dst[udb + e] = wc * tf[b0 + e] + (tf[bl1 + e] + tf[bh1 + e]) * w1
        return
    bl2 = _U(_refl(i - 2, ny) * stride + C0)
    bh2 = _U(_refl(i + 2, ny) * stride + C0)
    w2 = w[r + 2]
    if r == 2:
        for e in range(un):
            dst[udb + e] = ((wc * tf[b0 + e] + (tf[bl2 + e] + tf[bh2 + e]) * w2)
                            + (tf[bl1 + e] + tf[bh1 + e]) * w1)
        return
    if r == 3:
        bl3 = _U(_refl(i - 3, ny) * stride + C0)
        bh3 = _U(_refl(i + 3, ny) * stride + C0)
        w3 = w[r + 3]
        for e in range(un):
            dst[udb + e] = (((wc * tf[b0 + e] + (tf[bl3 + e] + tf[bh3 + e]) * w3)
                             + (tf[bl2 + e] + tf[bh2 + e]) * w2)
                            + (tf[bl1 + e] + tf[bh1 + e]) * w1)
        return
    for e in range(un):
        dst[udb + e] = wc * tf[b0 + e]
    for k in range(r, 0, -1):
        bl = _U(_refl(i - k, ny) * stride + C0)
        bh = _U(_refl(i + k, ny) * stride + C0)
        wk = w[r + k]
        for e in range(un):
            dst[udb + e] += (tf[bl + e] + tf[bh + e]) * wk


@njit(**_HELPER)
def _col_pass(tmp, R0, R1, C0, C1, ny, w, out):
    """Correlate along columns: ``out[R0:R1, C0:C1]`` from ``tmp`` (:func:`_col_row`)."""
    of = out.reshape(-1)
    stride = out.shape[1]
    for i in range(R0, R1):
        _col_row(tmp, i, C0, C1, ny, w, of, i * stride + C0)


@njit(**_INLINE)
def _whole_vectors(c0, c1, n):
    """Columns [c0, c1) widened within [0, n) to a multiple of 4 cells: the vectorised loops
    then have no scalar remainder (the extra cells are computed exactly like the others)."""
    extra = (-(c1 - c0)) % 4
    hi = min(c1 + extra, n)
    lo = max(c0 - (extra - (hi - c1)), 0)
    return lo, hi


@njit(**_INLINE)
def _dilate(r0, r1, c0, c1, r, ny, nx):
    """The box [r0, r1) x [c0, c1) grown by r cells, clipped to (ny, nx): every cell whose
    taps (reflected or not) reach the box."""
    return max(r0 - r, 0), min(r1 + r, ny), max(c0 - r, 0), min(c1 + r, nx)


@njit(**_HELPER)
def _predict_box(src, dst, tmp, ext, r0, r1, c0, c1, ny, nx, w):
    """Eq. 28 on the box [r0, r1) x [c0, c1) of ``src`` (zero outside it), the array being
    the ``(ny, nx)`` top-left corner of the buffers, with reflecting edges at its borders;
    writes the dilated box into ``dst`` (through ``tmp``) and returns that box."""
    r = w.size // 2
    if r0 >= r1 or c0 >= c1:
        return 0, 0, 0, 0
    if r == 0:
        for i in range(r0, r1):
            for e in range(c0, c1):
                dst[i, e] = src[i, e] * w[0]
        return r0, r1, c0, c1
    R0, R1, C0, C1 = _dilate(r0, r1, c0, c1, r, ny, nx)
    _row_pass(src, r0, r1, c0, c1, nx, ny, w, tmp, ext, C0, C1, 1.0)
    _col_pass(tmp, R0, R1, C0, C1, ny, w, dst)
    return R0, R1, C0, C1


@njit(**_INLINE)
def _scale_box(a, wgt, oy, ox, r0, r1, c0, c1):
    """``a[i, e] *= wgt[oy + i, ox + e]`` on the box [r0, r1) x [c0, c1): the street weights
    of Eq. 28 on streets (:class:`agents.filter.RoadWeights`) on a window at (oy, ox) of
    the array ``wgt`` holds them for."""
    for i in range(r0, r1):
        a_row = a[i]
        g_row = wgt[oy + i]
        for e in range(c0, c1):
            a_row[e] = a_row[e] * g_row[ox + e]


@njit(**_HELPER)
def _road_step(x, y, z0, z1, post, w, x0, y0, cell):
    """One step of the street-constrained walk (Eq. 28 on streets) of a sampled target at
    (x, y) [m] on the cells of ``post`` (sy, sx) (the street fraction m; south-west corner
    x0, y0 [m]): from its cell s to the cell d with probability ``w[dy] w[dx] m_d / sum``
    over the kernel's (2r + 1)^2 offsets (reflected at the borders, as the prediction),
    then uniformly inside d. The two uniforms are ``Phi(z0)``, ``Phi(z1)`` of standard
    normals z0, z1: the first picks d by inverse CDF, and what is left of it inside d's share
    places x; the second places y. A target with no street within reach stays. Returns the
    new (x, y) [m] (:func:`agents.estimator.road_step`, the same to round-off)."""
    sy, sx = post.shape
    r = w.size // 2
    ix = min(max(math.floor((x - x0) / cell), 0), sx - 1)
    iy = min(max(math.floor((y - y0) / cell), 0), sy - 1)
    total = 0.0
    for a in range(2 * r + 1):
        ry = _refl(iy + a - r, sy)
        for b in range(2 * r + 1):
            total += (w[a] * w[b]) * post[ry, _refl(ix + b - r, sx)]
    if not total > 0.0:
        return x, y
    u = 0.5 * math.erfc(-z0 * _INV_SQRT_2) * total
    acc = 0.0
    cy, cx, frac = iy, ix, 0.5
    for a in range(2 * r + 1):
        ry = _refl(iy + a - r, sy)
        for b in range(2 * r + 1):
            rx = _refl(ix + b - r, sx)
            v = (w[a] * w[b]) * post[ry, rx]
            if v > 0.0:
                cy, cx = ry, rx
                frac = min(max((u - acc) / v, 0.0), 1.0)
                if acc + v > u:
                    return (x0 + (cx + frac) * cell,
                            y0 + (cy + 0.5 * math.erfc(-z1 * _INV_SQRT_2)) * cell)
                acc += v
    return x0 + (cx + frac) * cell, y0 + (cy + 0.5 * math.erfc(-z1 * _INV_SQRT_2)) * cell


@njit(**_JIT)
def predict_road(p, w, pre, post):
    """Eq. 28 on streets for one belief ``p`` (ny, nx): ``post ⊙ K * (p ⊙ pre)`` with the
    street weights pre, post (ny, nx) (:class:`agents.filter.RoadWeights`), as
    :func:`agents.filter.predict` with a road. Returns a new (ny, nx) array."""
    old = _flush_on()   # subnormals flushed to zero inside (see _flush_on)
    ny, nx = p.shape
    r = w.size // 2
    src = p * pre
    out = np.empty((ny, nx))
    tmp = np.empty((ny, nx))
    ext = np.empty(nx + 2 * r + 1)
    lo = np.int64(0)   # not a literal: one compiled specialisation of the helper
    _predict_box(src, out, tmp, ext, lo, ny, lo, nx, ny, nx, w)
    _scale_box(out, post, lo, lo, lo, ny, lo, nx)
    _flush_off(old)
    return out


@njit(**_JIT)
def predict(p, w):
    """Chapman-Kolmogorov prediction (Eq. 28) of one belief ``p`` (ny, nx) with the separable,
    symmetric kernel ``w`` (2r + 1,): along x, then y, reflecting at the borders (as
    :func:`agents.filter.predict`). Returns a new (ny, nx) array."""
    old = _flush_on()   # subnormals flushed to zero inside (see _flush_on)
    ny, nx = p.shape
    r = w.size // 2
    out = np.empty((ny, nx))
    tmp = np.empty((ny, nx))
    ext = np.empty(nx + 2 * r + 1)
    lo = np.int64(0)   # not a literal: one compiled specialisation of the helper
    _predict_box(p, out, tmp, ext, lo, ny, lo, nx, ny, nx, w)
    _flush_off(old)
    return out


@njit(**_JIT)
def plogp_sum(p):
    """``sum p log(p + 1e-300)`` over a belief of any shape (0 log 0 = 0)."""
    old = _flush_on()   # subnormals flushed to zero inside (see _flush_on)
    flat = p.ravel()
    n = flat.size
    buf = np.empty(n)
    for i in range(n):
        x = flat[i]
        buf[i] = x * _log(x + _SHIFT)
    _flush_off(old)
    return _sum(buf, n)


@njit(**_JIT)
def entropy(p, log_area):
    """Differential entropy [nats] of a belief that sums to one (Eq. 1):
    ``-sum p log p + log A``."""
    return -plogp_sum(p) + log_area


@njit(**_JIT)
def predict_update_entropy(p, w, pre, post, lik, log_area):
    """One filter step of a belief ``p`` (ny, nx): the prediction (Eq. 28, as
    :func:`predict`), the Bayes update by the likelihood ``lik`` (ny, nx) (Eq. 27) and the
    posterior's entropy (Eq. 1), fused: after the pass along x, each output row is predicted
    along y, multiplied and summed in one pass. Returns (posterior, entropy [nats], total).
    The entropy is ``-sum q log q / Z + log Z + log A`` of the unnormalised product q (the
    same, to round-off, as normalising first). A total below 1e-280 returns the unnormalised
    product and NaN: the caller redoes the update in log space (:func:`agents.filter.update`).
    On streets, pre and post (ny, nx) are the street weights (:class:`agents.filter.RoadWeights`;
    (0, 0) arrays for a free walk)."""
    old = _flush_on()   # subnormals flushed to zero inside (see _flush_on)
    ny, nx = p.shape
    r = w.size // 2
    road = pre.shape[0] > 0 and r > 0
    out = np.empty((ny, nx))
    tmp = np.empty((ny, nx))
    ext = np.empty(nx + 2 * r + 1)
    buf = np.empty(nx)
    buf2 = np.empty(nx)
    if r > 0:
        src = p * pre if road else p
        _row_pass(src, 0, ny, 0, nx, nx, ny, w, tmp, ext, 0, nx, 1.0)
    pf = out.reshape(-1)
    lf = lik.reshape(-1)
    un = _U(nx)
    z = 0.0
    acc = 0.0
    for i in range(ny):
        b = _U(i * nx)
        if r > 0:
            _col_row(tmp, i, 0, nx, ny, w, pf, i * nx)
            if road:
                prow = post[i]
                for e in range(nx):
                    out[i, e] = out[i, e] * prow[e]
        else:
            for e in range(nx):
                out[i, e] = p[i, e] * w[0]
        for e in range(un):
            v = pf[b + e] * lf[b + e]
            pf[b + e] = v
            buf[e] = v
            buf2[e] = v * _log(v + _SHIFT)
        z += _sum(buf, nx)
        acc += _sum(buf2, nx)
    if not z > _TINY:
        _flush_off(old)
        return out, math.nan, z
    inv = 1.0 / z
    for e in range(_U(ny * nx)):
        pf[e] = pf[e] * inv
    _flush_off(old)
    return out, -acc / z + math.log(z) + log_area, z


@njit(**_JIT)
def cell_likelihood_box(kind, p_miss, sigma, alt, circular, z, pose, corners, xs, ys, cell,
                        sub):
    """``P(z | x)`` averaged over ``sub x sub`` points of each cell of a box (Eq. 29), as
    :func:`agents.filter.cell_likelihood` on its footprint box.

    kind 0 bearing / 1 range; z NaN = ∅. pose (3,), corners (4, 2) [m]; xs (wx,), ys (wy,)
    the box's cell centres [m]. Returns (wy, wx): probabilities for ∅, densities otherwise.
    """
    old = _flush_on()   # subnormals flushed to zero inside (see _flush_on)
    wy, wx = ys.size, xs.size
    out = np.empty((wy, wx))
    null = math.isnan(z)
    p_d = 1.0 - p_miss
    offs = np.empty(sub)
    for a in range(sub):
        offs[a] = ((a + 0.5) / sub - 0.5) * cell
    inv = 1.0 / (sub * sub)
    for i in range(wy):
        for e in range(wx):
            acc = 0.0
            for b in range(sub):
                py = ys[i] + offs[b]
                for a in range(sub):
                    px = xs[e] + offs[a]
                    det = p_d if _inside(corners, px, py) else 0.0
                    if null:
                        acc += 1.0 - det
                    elif det > 0.0:
                        mu = _h(kind, alt, pose[0], pose[1], px, py)
                        acc += det * _density(z - mu, sigma, circular)
            out[i, e] = acc * inv
    _flush_off(old)
    return out
