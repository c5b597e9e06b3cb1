"""The most informative bound over the horizon (Eq. 21-23), compiled for bearing sensors
(the noise convolution on a uniform node set of the circle, taken directly instead of by
FFT) and for range sensors (the exact bound on the footprint's cells and two aggregates).

The NumPy reference is :func:`agents.bound.horizon_bound_numpy`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from agents.kernels.numerics import (
    _HELPER,
    _INLINE,
    _INV_SQRT_2PI,
    _JIT,
    _PI,
    _TWO_PI,
    _atan2,
    _exp,
    _flush_off,
    _flush_on,
    _inside,
    _inside4,
    _log,
    _sum,
)

__all__ = ["horizon_bound", "horizon_bound_range"]


@njit(**_INLINE)
def _rel_entr(x, y):
    """``x log(x / y)`` with 0 log 0 = 0 (as scipy.special.rel_entr for x, y >= 0)."""
    if x > 0.0 and y > 0.0:
        return x * math.log(x / y)
    if x == 0.0 and y >= 0.0:
        return 0.0
    return np.inf


@njit(**_HELPER)
def _circ_conv(a, kern, out, ext):
    """Circular convolution of ``a`` (K,) with the symmetric kernel ``kern`` (D + 1,) given on
    offsets 0 .. D (taps beyond D are below 1e-20 of the peak), D < K."""
    n = a.size
    d = kern.size - 1
    for i in range(d):                 # ext = a[-d:], a, a[:d]
        ext[i] = a[n - d + i]
        ext[n + d + i] = a[i]
    body = ext[d:]
    for i in range(n):
        body[i] = a[i]
    k0 = kern[0]
    for i in range(n):
        out[i] = k0 * body[i]
    for m in range(1, d + 1):
        km = kern[m]
        lo = ext[d - m:]
        hi = ext[d + m:]
        for i in range(n):
            out[i] += km * (lo[i] + hi[i])


@njit(**_JIT)
def horizon_bound(commons, xs_c, ys_c, x0c, y0c, cell, poses, corners, regions, kind, p_miss,
                  sigma, alt, kern, k_nodes, h_noise):
    """Per-step most informative bounds ``Î(z^perfect_t; z^track_t)`` (Eq. 21-23) [nats] for a
    bearing sensor (the circular case of :func:`agents.bound.horizon_bound`).

    commons (T, sy, sx) the predicted prior on its crop; poses (C, T, 3) and corners
    (C, T, 4, 2) the real sensor's views; regions (R, T, 4, 2), R = 1 or C, the perfect
    sensor's footprints. kern (D + 1,): the noise density on the node offsets 0 .. D of a
    uniform node set of ``k_nodes`` over the circle; h_noise the noise entropy. Each candidate's
    windows are sized for its own footprints. Returns (C, T).
    """
    old = _flush_on()   # subnormals flushed to zero inside (see _flush_on)
    n_cand, t_steps = poses.shape[0], poses.shape[1]
    n_reg = regions.shape[0]
    sy, sx = commons.shape[1], commons.shape[2]
    h = _TWO_PI / k_nodes
    d = kern.size - 1
    out = np.zeros((n_cand, t_steps))
    hist = np.zeros(k_nodes)
    hist_o = np.zeros(k_nodes)
    g2 = np.zeros(k_nodes)
    fo = np.zeros(k_nodes)
    lg = np.zeros(k_nodes)
    ext = np.zeros(k_nodes + 2 * d)
    smooth = np.zeros(k_nodes)
    fmax = max(sy, sx)
    cap = fmax * fmax
    c_w = np.zeros(cap)
    c_in1 = np.zeros(cap, np.bool_)
    c_i0 = np.zeros(cap, np.int64)
    c_fr = np.zeros(cap)
    r_own = np.zeros(sx, np.bool_)
    r_reg = np.zeros(sx, np.bool_)
    r_mu = np.zeros(sx)
    r_nw = np.zeros(sx)
    pd_ = 1.0 - p_miss
    log_pd = math.log(pd_) if pd_ > 0 else -np.inf
    for t in range(t_steps):
        com = commons[t]
        w1_shared = -1.0
        for c in range(n_cand):
            reg = regions[c if n_reg > 1 else 0, t]
            if n_reg > 1 or w1_shared < 0.0:
                w1 = _region_mass(com, xs_c, ys_c, x0c, y0c, cell, reg)
                if n_reg == 1:
                    w1_shared = w1
            else:
                w1 = w1_shared
            cn = corners[c, t]
            oy, ox, fy, fx = _quad_window(cn, x0c, y0c, cell, sy, sx)
            px, py = poses[c, t, 0], poses[c, t, 1]
            for i in range(k_nodes):
                hist[i] = 0.0
                hist_o[i] = 0.0
            n = 0
            a_sum = 0.0
            a_out = 0.0
            w_notin = 0.0
            any_in = False
            any_out = False
            ax0, ay0, ax1, ay1 = cn[0, 0], cn[0, 1], cn[1, 0], cn[1, 1]
            ax2, ay2, ax3, ay3 = cn[2, 0], cn[2, 1], cn[3, 0], cn[3, 1]
            bx0, by0, bx1, by1 = reg[0, 0], reg[0, 1], reg[1, 0], reg[1, 1]
            bx2, by2, bx3, by3 = reg[2, 0], reg[2, 1], reg[3, 0], reg[3, 1]
            xr = xs_c[ox:ox + fx]
            for i in range(oy, oy + fy):
                yc = ys_c[i]
                wr = com[i, ox:ox + fx]
                for e in range(fx):             # vectorised: the masks and the bearings
                    xc = xr[e]
                    r_own[e] = _inside4(ax0, ay0, ax1, ay1, ax2, ay2, ax3, ay3, xc, yc)
                    ir = _inside4(bx0, by0, bx1, by1, bx2, by2, bx3, by3, xc, yc)
                    r_reg[e] = ir
                    r_nw[e] = 0.0 if ir else wr[e]
                    r_mu[e] = _atan2(yc - py, xc - px)
                w_notin += _sum(r_nw, fx)
                if pd_ <= 0.0:
                    continue
                for e in range(fx):             # the deposits of the footprint's cells
                    if not r_own[e]:
                        continue
                    wv = wr[e]
                    in1 = r_reg[e]
                    a = wv * pd_
                    u = (r_mu[e] + _PI) / h
                    i0 = math.floor(u)
                    fr = u - i0
                    if i0 >= k_nodes:
                        i0 -= k_nodes
                    i1 = i0 + 1 if i0 + 1 < k_nodes else 0
                    hist[i0] += a * (1.0 - fr)
                    hist[i1] += a * fr
                    a_sum += a
                    if not in1:
                        hist_o[i0] += a * (1.0 - fr)
                        hist_o[i1] += a * fr
                        a_out += a
                        any_out = True
                    else:
                        any_in = True
                    c_w[n] = wv
                    c_in1[n] = in1
                    c_i0[n] = i0
                    c_fr[n] = fr
                    n += 1
            _circ_conv(hist, kern, g2, ext)
            for i in range(k_nodes):
                g2[i] = max(g2[i], 0.0)
            p_null = max(1.0 - a_sum, 0.0)
            # term A: the cells both sensors cover, by the KL form of Eq. 23
            term_a = 0.0
            w_a = 0.0
            if any_in:
                for i in range(k_nodes):
                    lg[i] = _log(max(g2[i], 1e-300))
                _circ_conv(lg, kern, smooth, ext)      # the noise-smoothed log density
                for i in range(k_nodes):
                    smooth[i] *= h
                rel_pm = _rel_entr(p_miss, p_null)
                for m in range(n):
                    if c_in1[m]:
                        i0 = c_i0[m]
                        fr = c_fr[m]
                        i1 = i0 + 1 if i0 + 1 < k_nodes else 0
                        e_log = smooth[i0] * (1.0 - fr) + smooth[i1] * fr
                        kl = rel_pm + pd_ * (log_pd - h_noise - e_log)
                        term_a += c_w[m] * kl
                        w_a += c_w[m]
            w_b = max(w1 - w_a, 0.0)
            term_b = 0.0
            if w_b > 0.0:
                term_b = -w_b * math.log(p_null if p_null > 0.0 else 1.0)
            p_out = max(1.0 - w1, w_notin)
            null_out = max(p_out - a_out, 0.0)
            term_out = _rel_entr(null_out, p_out * p_null)
            if any_out:
                if any_in:
                    _circ_conv(hist_o, kern, fo, ext)
                else:
                    for i in range(k_nodes):
                        fo[i] = g2[i]
                top = 0.0
                for i in range(k_nodes):
                    fo[i] = max(fo[i], 0.0)
                    top = max(top, fo[i])
                floor = 1e-12 * top
                for i in range(k_nodes):   # rel_entr(fo, p_out g2) where fo is kept
                    x = fo[i]
                    y = p_out * g2[i]
                    keep = x > floor and g2[i] > 0.0
                    if y > 0.0:
                        v = x * _log(x / y)
                    elif p_out > 0.0 and g2[i] > 0.0:
                        # the product is below the normal range, flushed to zero here (not
                        # in the NumPy reference): the same ratio, in logs
                        v = x * (_log(x) - _log(g2[i]) - _log(p_out))
                    else:
                        v = np.inf
                    lg[i] = v if keep else 0.0
                term_out += h * _sum(lg, k_nodes)
            out[c, t] = term_a + term_b + term_out
    _flush_off(old)
    return out


@njit(**_JIT)
def horizon_bound_range(commons, xs_c, ys_c, x0c, y0c, cell, poses, corners, regions, p_miss,
                        sigma, alt, pps, pad_sigmas):
    """Per-step most informative bounds ``Î(z^perfect_t; z^track_t)`` (Eq. 21-23) [nats] for
    a range sensor at altitude ``alt`` [m] (the slant range, noise ``sigma`` [m]): the exact
    bound of :func:`agents.coupling.most_informative_bound` on the footprint's cells plus the
    two aggregate cells (the perfect sensor's region outside the footprint, and neither), as
    :func:`agents.bound.horizon_bound_numpy` computes it for non-circular sensors: the same
    quadrature (nodes ``sigma / pps`` apart from the smallest mean range minus
    ``pad_sigmas`` sigma to the largest plus as many), the same numbers to round-off.

    commons (T, sy, sx) the predicted prior on its crop; poses (C, T, 3), corners
    (C, T, 4, 2) the range sensor's views; regions (R, T, 4, 2), R = 1 or C, the perfect
    sensor's footprints. Each candidate's windows are sized for its own footprints. Returns
    (C, T).
    """
    old = _flush_on()   # subnormals flushed to zero inside (see _flush_on)
    n_cand, t_steps = poses.shape[0], poses.shape[1]
    n_reg = regions.shape[0]
    sy, sx = commons.shape[1], commons.shape[2]
    p_det = 1.0 - p_miss
    inv = 1.0 / sigma
    norm = inv * _INV_SQRT_2PI
    h_step = sigma / pps
    out = np.zeros((n_cand, t_steps))
    cap = 2                     # the most footprint-window cells of any view, + 2 aggregates
    for c in range(n_cand):
        for t in range(t_steps):
            _, _, fy, fx = _quad_window(corners[c, t], x0c, y0c, cell, sy, sx)
            cap = max(cap, fy * fx + 2)
    w1s = np.full(t_steps, -1.0)  # one region for all candidates: its mass once per step
    if n_reg == 1:
        for t in range(t_steps):
            w1s[t] = _region_mass(commons[t], xs_c, ys_c, x0c, y0c, cell, regions[0, t])
    cw = np.zeros(cap)          # the cells' weights: footprint cells, then the two aggregates
    cpd = np.zeros(cap)
    cmu = np.zeros(cap)
    creg = np.zeros(cap, np.bool_)
    dens = np.zeros((cap, 1))    # (cells, nodes): each cell's noise density, grown as needed
    g = np.zeros(1)
    lg = np.zeros(1)
    fo = np.zeros(1)
    for c in range(n_cand):
        for t in range(t_steps):
            com = commons[t]
            reg = regions[c if n_reg > 1 else 0, t]
            w1 = w1s[t] if n_reg == 1 else _region_mass(com, xs_c, ys_c, x0c, y0c, cell, reg)
            cn = corners[c, t]
            oy, ox, fy, fx = _quad_window(cn, x0c, y0c, cell, sy, sx)
            px, py = poses[c, t, 0], poses[c, t, 1]
            n = 0
            in_fp = 0.0
            in_both = 0.0
            for i in range(oy, oy + fy):
                for e in range(ox, ox + fx):
                    x, y = xs_c[e], ys_c[i]
                    if not _inside(cn, x, y):
                        continue
                    v = com[i, e]
                    r1 = _inside(reg, x, y)
                    in_fp += v
                    if r1:
                        in_both += v
                    cw[n] = v
                    cpd[n] = p_det
                    dx, dy = x - px, y - py
                    cmu[n] = math.sqrt(dx * dx + dy * dy + alt * alt)
                    creg[n] = r1
                    n += 1
            cw[n], cpd[n], cmu[n], creg[n] = max(w1 - in_both, 0.0), 0.0, 0.0, True
            cw[n + 1] = max(1.0 - in_fp - cw[n], 0.0)
            cpd[n + 1], cmu[n + 1], creg[n + 1] = 0.0, 0.0, False
            m = n + 2
            total = 0.0
            for k in range(m):
                total += cw[k]
            for k in range(m):
                cw[k] = cw[k] / total
            # the marginal of z: P(∅) and the detection density on the nodes
            p_null = 0.0
            lo, hi = np.inf, -np.inf
            for k in range(m):
                p_null += cw[k] * (1.0 - cpd[k])
                if cw[k] * cpd[k] > 0.0:
                    lo, hi = min(lo, cmu[k]), max(hi, cmu[k])
            res = 0.0
            k_nodes = 0
            dz = 0.0
            if lo <= hi:
                lo -= pad_sigmas * sigma
                hi += pad_sigmas * sigma
                k_nodes = max(2, math.ceil((hi - lo) / h_step) + 1)
                dz = (hi - lo) / (k_nodes - 1)
            if k_nodes > dens.shape[1]:
                dens = np.zeros((cap, k_nodes))
                g = np.zeros(k_nodes)
                lg = np.zeros(k_nodes)
                fo = np.zeros(k_nodes)
            # each cell's noise density on the nodes (computed once), and the marginal g
            for j in range(k_nodes):
                g[j] = 0.0
                fo[j] = 0.0
            for k in range(m):
                if cpd[k] > 0.0:
                    a = cw[k] * cpd[k]
                    row = dens[k]
                    for j in range(k_nodes):
                        r = (lo + j * dz - cmu[k]) * inv
                        v = norm * _exp(-0.5 * (r * r))
                        row[j] = v
                        g[j] += v * a
            for j in range(k_nodes):
                lg[j] = _log(g[j]) if g[j] > 0.0 else 0.0
            # the cells of the perfect sensor's region: w KL(P(z | x_c) || P(z)), the
            # detection part sum f (log f - log g) with log f = log(norm p_d) - r^2 / 2
            p_out = 0.0
            null_out = 0.0
            for k in range(m):
                if not creg[k]:
                    p_out += cw[k]
                    continue
                if not cw[k] > 0.0:
                    continue
                kl = _rel_entr(1.0 - cpd[k], p_null)
                if cpd[k] > 0.0:
                    acc = 0.0
                    row = dens[k]
                    base = math.log(norm * cpd[k])
                    for j in range(k_nodes):
                        fv = row[j] * cpd[k]
                        if fv > 1e-300:
                            r = (lo + j * dz - cmu[k]) * inv
                            acc += fv * ((base - 0.5 * (r * r)) - lg[j])
                    kl += dz * acc
                res += cw[k] * kl
            # outside it: P(x ∉ R1) KL(P(z | x ∉ R1) || P(z))
            if p_out > 0.0:
                for k in range(m):
                    if not creg[k]:
                        wo = cw[k] / p_out
                        null_out += wo * (1.0 - cpd[k])
                        a = wo * cpd[k]
                        if a > 0.0:
                            row = dens[k]
                            for j in range(k_nodes):
                                fo[j] += row[j] * a
                res += p_out * _rel_entr(null_out, p_null)
                acc = 0.0
                for j in range(k_nodes):
                    if fo[j] > 1e-300:
                        acc += _rel_entr(fo[j], g[j])
                res += p_out * dz * acc
            out[c, t] = res
    _flush_off(old)
    return out


@njit(**_INLINE)
def _quad_window(quad, x0c, y0c, cell, sy, sx):
    """The window (oy, ox, fy, fx) of crop cells that holds the quadrilateral ``quad``
    (4, 2) [m]: its bounding square's side in cells plus 2, from the cell of its south-west
    corner, clipped into the (sy, sx) crop (south-west corner x0c, y0c [m])."""
    fx0, fy0, fx1, fy1 = np.inf, np.inf, -np.inf, -np.inf
    for q in range(4):
        fx0, fx1 = min(fx0, quad[q, 0]), max(fx1, quad[q, 0])
        fy0, fy1 = min(fy0, quad[q, 1]), max(fy1, quad[q, 1])
    f = min(math.ceil(max(fx1 - fx0, fy1 - fy0) / cell) + 2, max(sy, sx))
    fy, fx = min(f, sy), min(f, sx)
    oy = min(max(math.floor((fy0 - y0c) / cell), 0), sy - fy)
    ox = min(max(math.floor((fx0 - x0c) / cell), 0), sx - fx)
    return oy, ox, fy, fx


@njit(**_HELPER)
def _region_mass(com, xs_c, ys_c, x0c, y0c, cell, reg):
    """Probability of ``com`` inside the quadrilateral ``reg`` (cell centres)."""
    sy, sx = com.shape
    oy, ox, fy, fx = _quad_window(reg, x0c, y0c, cell, sy, sx)
    s = 0.0
    for i in range(oy, oy + fy):
        for e in range(ox, ox + fx):
            if _inside(reg, xs_c[e], ys_c[i]):
                s += com[i, e]
    return s
