"""The predicted prior of a decision: the no-observation beliefs over the horizon on a
crop (Eq. 28, step by step) with their ``sum p log p`` and summed-area tables, and the
largest box sum of a table.

The NumPy reference is :func:`agents.estimator_numpy.build_prior_numpy`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from agents.kernels.filter import _predict_box, _scale_box
from agents.kernels.numerics import _INLINE, _JIT, _SHIFT, _flush_off, _flush_on, _log, _sum

__all__ = ["build_prior", "max_box_sum"]


@njit(**_JIT)
def build_prior(crop, w, pre, post, steps):
    """The no-observation beliefs over the horizon on a crop, and their tables.

    crop (sy, sx) sums to one; pre, post (sy, sx) the street weights on the crop (Eq. 28 on
    streets; (0, 0) arrays for a free walk). Returns commons (T, sy, sx) (``commons[t]``
    predicted t steps, Eq. 28), whole (T,) ``sum p log p``, and summed-area tables
    (T, sy + 1, sx + 1) of ``p log p`` and of ``p`` (cumulative sums along rows, then
    columns, as ``a.cumsum(0).cumsum(1)``).
    """
    old = _flush_on()   # subnormals flushed to zero inside (see _flush_on)
    sy, sx = crop.shape
    r = w.size // 2
    road = pre.shape[0] > 0 and r > 0
    commons = np.empty((steps, sy, sx))
    commons[0] = crop
    tmp = np.empty((sy, sx))
    src = np.empty((sy, sx))
    ext = np.empty(sx + 2 * r + 1)
    lo = np.int64(0)   # not a literal: one compiled specialisation of the helper
    for t in range(1, steps):
        if road:
            for i in range(sy):
                for e in range(sx):
                    src[i, e] = commons[t - 1, i, e] * pre[i, e]
            _predict_box(src, commons[t], tmp, ext, lo, sy, lo, sx, sy, sx, w)
            _scale_box(commons[t], post, lo, lo, lo, sy, lo, sx)
        else:
            _predict_box(commons[t - 1], commons[t], tmp, ext, lo, sy, lo, sx, sy, sx, w)
    whole = np.empty(steps)
    tables = np.zeros((steps, sy + 1, sx + 1))
    mass = np.zeros((steps, sy + 1, sx + 1))
    buf = np.empty(sx)
    for t in range(steps):
        acc = 0.0
        c = commons[t]
        tab = tables[t]
        mt = mass[t]
        for i in range(sy):
            for e in range(sx):
                v = c[i, e] * _log(c[i, e] + _SHIFT)
                buf[e] = v
                tab[i + 1, e + 1] = tab[i, e + 1] + v       # cumulative down the rows
                mt[i + 1, e + 1] = mt[i, e + 1] + c[i, e]
            acc += _sum(buf, sx)
        whole[t] = acc
        for i in range(1, sy + 1):                           # then along each row
            for e in range(1, sx + 1):
                tab[i, e] += tab[i, e - 1]
                mt[i, e] += mt[i, e - 1]
    _flush_off(old)
    return commons, whole, tables, mass


@njit(**_JIT)
def max_box_sum(table, by, bx):
    """The largest sum over any (by, bx) box of the array whose summed-area table (sy + 1,
    sx + 1) is ``table``."""
    sy = table.shape[0] - 1
    sx = table.shape[1] - 1
    by = min(by, sy)
    bx = min(bx, sx)
    best = -np.inf
    for i in range(sy - by + 1):
        for e in range(sx - bx + 1):
            s = (table[i + by, e + bx] - table[i, e + bx] - table[i + by, e]) + table[i, e]
            if s > best:
                best = s
    return best


@njit(**_INLINE)
def _box_sum(table, oy, ox, wy, wx):
    return (table[oy + wy, ox + wx] - table[oy, ox + wx] - table[oy + wy, ox]) + table[oy, ox]
