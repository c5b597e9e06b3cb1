"""A first-detection branch of the estimator (:mod:`agents.kernels.estimator`): one sampled
target's step on its branch window, the prediction (Eq. 28), every sensor's observation of
it and the posterior (Eq. 27-29) fused row by row, and the rare log-space path of
:func:`agents.filter.update` when the product underflows.

The NumPy reference is the branch of
:func:`agents.estimator_numpy.expected_entropy_numpy`, through the estimator kernel.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from agents.kernels.filter import (
    _col_pass,
    _col_row,
    _dilate,
    _row_pass,
    _scale_box,
    _whole_vectors,
)
from agents.kernels.numerics import (
    _HELPER,
    _INLINE,
    _INV_SQRT_2PI,
    _PI,
    _SHIFT,
    _TINY,
    _TWO_PI,
    _U,
    _density,
    _exp,
    _h,
    _inside4,
    _log,
    _sum,
)


@njit(**_HELPER)
def _branch_step(b, k, t, t0, first, bel, bscale, pred, btmp, ext, zero, sup, bpos, bdet,
                 binfo, w, road, pre, post, oy, ox, pdw, muw, fbox, kinds, p_miss, sigma, alt,
                 circular, poses, corners, c, d_det, d_noise, zlist, dlist, row, log_area,
                 bweight, qm):
    """One sample of branch b at step t: the predicted belief (its window copy of the ∅
    branch at the first detection), every sensor's observation of the sampled target, the
    posterior (Eq. 27-29); returns ``weight * H / K`` for ``out[c, t]``.

    The posterior is stored unnormalised with its ``1 / total`` (applied by the next
    prediction), and its entropy is ``-sum q log q / Z + log Z + log A``: the same numbers
    as normalising first, up to round-off, in one pass less. The prediction, the
    likelihoods and the sums are fused row by row over the cells that can be non-zero:
    the predicted support, cut to every detecting sensor's footprint. On streets (``road``)
    the belief is weighted by ``pre`` before the prediction (in place: it is overwritten by
    the posterior) and each predicted row by ``post``, on the branch window at crop cell
    (oy + by0, ox + bx0)."""
    n_sens = pdw.shape[1]
    by0, bx0, by_n, bx_n = binfo[b, 2], binfo[b, 3], binfo[b, 4], binfo[b, 5]
    kb = binfo[b, 1]
    belief = bel[b, k]
    r = w.size // 2
    s0, s1, s2, s3 = sup[b, k, 0], sup[b, k, 1], sup[b, k, 2], sup[b, k, 3]
    # --- where the predicted belief may be non-zero ----------------------------------------
    if first:
        # the detecting sensor's likelihood is zero outside its footprint: start there
        f = 0
        for j in range(n_sens):
            if bdet[b, k, j]:
                f = j
                break
        r0 = max(fbox[t, f, 0] - by0, 0)
        r1 = min(fbox[t, f, 1] - by0, by_n)
        c0 = max(fbox[t, f, 2] - bx0, 0)
        c1 = min(fbox[t, f, 3] - bx0, bx_n)
    else:
        r0, r1, c0, c1 = _dilate(s0, s1, s2, s3, r, by_n, bx_n)
    q0, q1, q2, q3 = r0, r1, c0, c1
    # --- observations of the sampled target ------------------------------------------------
    tx, ty = bpos[b, k, 0], bpos[b, k, 1]
    for j in range(n_sens):
        if first:
            dj = bdet[b, k, j]
        else:
            dj = (_inside4(corners[j, c, t, 0, 0], corners[j, c, t, 0, 1],
                           corners[j, c, t, 1, 0], corners[j, c, t, 1, 1],
                           corners[j, c, t, 2, 0], corners[j, c, t, 2, 1],
                           corners[j, c, t, 3, 0], corners[j, c, t, 3, 1], tx, ty)
                  and d_det[t0, t, k, j] >= p_miss[j])
        dlist[j] = dj
        zlist[j] = (_h(kinds[j], alt[j], poses[j, c, t, 0], poses[j, c, t, 1], tx, ty)
                    + sigma[j] * d_noise[t0, t, k, j])
        if dj:   # the posterior is zero outside the detecting footprint
            r0 = max(r0, fbox[t, j, 0] - by0)
            r1 = min(r1, fbox[t, j, 1] - by0)
            c0 = max(c0, fbox[t, j, 2] - bx0)
            c1 = min(c1, fbox[t, j, 3] - bx0)
    if c0 < c1:
        c0, c1 = _whole_vectors(c0, c1, bx_n)
    nc = c1 - c0
    unc = _U(max(nc, 0))
    total = 0.0
    acc = 0.0
    pf = pred.reshape(-1)
    p_stride = pred.shape[1]
    gy, gx = oy + by0, ox + bx0      # the branch window's first crop cell
    if road and not first:
        _scale_box(belief, pre, gy, gx, s0, s1, s2, s3)
    if r0 < r1 and c0 < c1:
        if not first:   # the prediction along x of the rows the support holds
            if r == 0:
                for i in range(s0, s1):
                    for e in range(c0, c1):
                        btmp[i, e] = belief[i, e] * bscale[b, k] * w[0]
            else:
                _row_pass(belief, s0, s1, s2, s3, bx_n, by_n, w, btmp, ext, c0, c1,
                          bscale[b, k])
        qf = qm.reshape(-1)
        q_stride = qm.shape[1]
        fd = pdw.reshape(-1)
        fm = muw.reshape(-1)
        wy_m, wx_m = pdw.shape[2], pdw.shape[3]
        for i in range(r0, r1):
            wi = by0 + i
            pb = _U(i * p_stride + c0)
            if first:
                qb = _U(wi * q_stride + bx0 + c0)
                for e in range(unc):
                    pf[pb + e] = qf[qb + e]
            elif r == 0:
                for e in range(c0, c1):
                    pred[i, e] = btmp[i, e] if s0 <= i < s1 else 0.0
            else:
                _col_row(btmp, i, c0, c1, by_n, w, pf, i * p_stride + c0)
                if road:
                    prow = post[gy + i]
                    for e in range(unc):
                        pf[pb + e] = pf[pb + e] * prow[gx + c0 + e]
            for j in range(n_sens):
                fb = _U(((t * n_sens + j) * wy_m + wi) * wx_m + bx0 + c0)
                if dlist[j]:
                    zj = zlist[j]
                    sg = sigma[j]
                    inv = 1.0 / sg
                    if circular[j] and sg < 0.5:   # |resid| < 3 pi: one fold suffices
                        norm = inv * _INV_SQRT_2PI
                        for e in range(unc):
                            res = zj - fm[fb + e]
                            res = res - _TWO_PI if res > _PI else res
                            res = res + _TWO_PI if res < -_PI else res
                            res = res * inv
                            pf[pb + e] *= _exp(-0.5 * (res * res)) * (fd[fb + e] * norm)
                    else:
                        for e in range(unc):
                            pf[pb + e] *= fd[fb + e] * _density(zj - fm[fb + e], sg,
                                                                  circular[j])
                else:
                    for e in range(unc):
                        pf[pb + e] *= 1.0 - fd[fb + e]
            for e in range(unc):
                v = pf[pb + e]
                zero[e] = v
                row[e] = v * _log(v + _SHIFT)
            total += _sum(zero, nc)
            acc += _sum(row, nc)
    if total > _TINY:
        bf = belief.reshape(-1)
        b_stride = belief.shape[1]
        for i in range(r0, r1):
            pb = _U(i * p_stride + c0)
            bb = _U(i * b_stride + c0)
            for e in range(unc):
                bf[bb + e] = pf[pb + e]
        h = -acc / total + math.log(total) + log_area
        bscale[b, k] = 1.0 / total
    else:
        # the rare path: the predicted belief on its whole box, then log space
        if first:
            for i in range(q0, q1):
                for e in range(q2, q3):
                    pred[i, e] = qm[by0 + i, bx0 + e]
        elif r == 0:
            for i in range(q0, q1):
                for e in range(q2, q3):
                    pred[i, e] = belief[i, e] * bscale[b, k] * w[0]
        else:
            _row_pass(belief, s0, s1, s2, s3, bx_n, by_n, w, btmp, ext, q2, q3, bscale[b, k])
            _col_pass(btmp, q0, q1, q2, q3, by_n, w, pred)
            if road:
                _scale_box(pred, post, gy, gx, q0, q1, q2, q3)
        r0, r1, c0, c1, h = _branch_log_space(t, belief, pred, by0, bx0, by_n, bx_n, pdw,
                                              muw, sigma, circular, zlist, dlist, log_area,
                                              q0, q1, q2, q3)
        bscale[b, k] = 1.0
    sup[b, k, 0], sup[b, k, 1], sup[b, k, 2], sup[b, k, 3] = r0, r1, c0, c1
    return bweight[b] * h / kb


@njit(**_INLINE)
def _lik(j, t, wi, we, dj, zj, pdw, muw, sigma, circular):
    pd = pdw[t, j, wi, we]
    if dj:
        return pd * _density(zj - muw[t, j, wi, we], sigma[j], circular[j])
    return 1.0 - pd


@njit(**_HELPER)
def _branch_log_space(t, belief, pred, by0, bx0, by_n, bx_n, pdw, muw, sigma, circular, zlist,
                      dlist, log_area, q0, q1, q2, q3):
    """The rare path of :func:`agents.filter.update`: the product underflowed, so it is
    redone in log space; if nothing is left (a collapse) the belief restarts from the
    uniform prior times the likelihoods on the branch window. ``pred`` holds the predicted
    belief on [q0, q1) x [q2, q3) (zero elsewhere). Returns the new support (the whole
    window) and the posterior's entropy."""
    n_sens = pdw.shape[1]
    logs = np.full((by_n, bx_n), -np.inf)
    for attempt in range(2):           # 0: prior times likelihoods; 1: uniform times them
        top = -np.inf
        for i in range(by_n):
            for e in range(bx_n):
                if attempt == 0:
                    v = pred[i, e] if (q0 <= i < q1 and q2 <= e < q3) else 0.0
                    lv = math.log(v) if v > 0.0 else -np.inf
                else:
                    lv = 0.0
                for j in range(n_sens):
                    lk = _lik(j, t, by0 + i, bx0 + e, dlist[j], zlist[j], pdw, muw, sigma,
                              circular)
                    lv += math.log(lk) if lk > 0.0 else -np.inf
                logs[i, e] = lv
                top = max(top, lv)
        z = 0.0
        if math.isfinite(top):
            for i in range(by_n):
                for e in range(bx_n):
                    lv = logs[i, e]
                    v = math.exp(lv - top) if lv > -np.inf else 0.0
                    belief[i, e] = v
                    z += v
        if z > 0.0:
            break
    if not z > 0.0:
        for i in range(by_n):
            for e in range(bx_n):
                belief[i, e] = 1.0
        z = float(by_n * bx_n)
    acc = 0.0
    for i in range(by_n):
        for e in range(bx_n):
            v = belief[i, e] / z
            belief[i, e] = v
            acc += v * math.log(v + _SHIFT)
    return 0, by_n, 0, bx_n, -acc + log_area
