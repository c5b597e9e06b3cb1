"""Compiled kernels (Numba) for the hot paths of the filter and the planner.

Every function here takes and returns plain NumPy arrays and numbers; nothing here knows a
scenario, a message or a class. Each kernel has a NumPy reference elsewhere that it is
tested against (``tests/agents/test_kernels.py``): the filter's pure functions in
:mod:`agents.filter`, the stratified estimator and its Monte-Carlo definition in
:mod:`agents.estimator`, the horizon bound in :mod:`agents.bound`, the kinematics and
footprints in :mod:`world`.

Numerics
--------
- ``_log`` and ``_exp`` are the fdlibm algorithms (error below 1 ulp), written so that LLVM
  vectorises the loops that call them (the C library's scalar ``log``/``exp`` are not);
  they differ from NumPy's by at most 1 ulp on a small fraction of inputs.
- Sums that must vectorise are taken in two passes (values into a scratch row, then a sum
  compiled with re-association allowed), so their round-off differs from NumPy's
  pairwise sums at the 1e-16 relative level. Everything else keeps NumPy's order of
  operations.
- ``cache=True``: each machine compiles a kernel once (``__pycache__`` beside this file);
  ``error_model="numpy"`` (a float division by zero gives inf, not an exception, and lets
  divisions vectorise); ``nogil=True``, so agents that share a process (the in-memory
  transport) really run their kernels in parallel.
"""

from __future__ import annotations

import math
import platform

import numpy as np
from llvmlite import ir
from numba import njit
from numba.core import cgutils, types
from numba.extending import intrinsic

__all__ = [
    "as_input",
    "build_prior",
    "cell_likelihood_box",
    "entropy",
    "horizon_bound",
    "horizon_bound_range",
    "horizon_entropy",
    "horizon_reach",
    "max_box_sum",
    "nearest_max_cell",
    "plogp_sum",
    "predict",
    "predict_road",
    "predict_update_entropy",
    "reach_weights",
    "track",
    "warm_up",
]

_JIT = {"cache": True, "error_model": "numpy", "nogil": True}
_INLINE = {"inline": "always", "error_model": "numpy"}
_HELPER = {"cache": True, "error_model": "numpy", "nogil": True}
_SUM = {"cache": True, "error_model": "numpy", "nogil": True, "fastmath": {"reassoc"}}

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
_INV_SQRT_2 = 1.0 / math.sqrt(2.0)
_TINY = 1e-280          # as agents.filter: below this total the product is redone in log space
_SHIFT = 1e-300         # p log(p + 1e-300): 0 log 0 = 0
_BRANCH_FLOOR = 1e-12   # as agents.horizon


# --- elementary functions --------------------------------------------------------------------

@intrinsic
def _bits(typingctx, x):
    """The IEEE-754 bits of a float64 as an int64 (a bit cast, no conversion)."""
    sig = types.int64(types.float64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return sig, codegen


@intrinsic
def _from_bits(typingctx, x):
    """The float64 whose IEEE-754 bits are the int64 ``x``."""
    sig = types.float64(types.int64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return sig, codegen


_X86 = platform.machine().lower() in ("x86_64", "amd64")


@intrinsic
def _mxcsr_swap(typingctx, bits):
    """Set the x86 SSE control register to ``bits`` (int64), returning its old value; a no-op
    returning 0 elsewhere."""
    sig = types.int64(types.int64)

    def codegen(context, builder, signature, args):
        if not _X86:
            return ir.Constant(ir.IntType(64), 0)
        i32 = ir.IntType(32)
        ptr = cgutils.alloca_once(builder, i32)
        fnty = ir.FunctionType(ir.VoidType(), [ptr.type])
        st = cgutils.get_or_insert_function(builder.module, fnty, "llvm.x86.sse.stmxcsr")
        ld = cgutils.get_or_insert_function(builder.module, fnty, "llvm.x86.sse.ldmxcsr")
        builder.call(st, [ptr])
        old = builder.load(ptr)
        builder.store(builder.trunc(args[0], i32), ptr)
        builder.call(ld, [ptr])
        return builder.zext(old, ir.IntType(64))

    return sig, codegen


_FTZ_DAZ = 0x8040   # flush subnormal results to zero, read subnormal inputs as zero


@njit(**_INLINE)
def _flush_on():
    """Flush subnormals to zero in this thread (until :func:`_flush_off`); returns the old
    control word. Subnormal arithmetic costs about a hundred cycles an operation, and the
    tails of Gaussian likelihoods are full of it; no result here depends on values below
    2.2e-308."""
    old = _mxcsr_swap(0x1F80)
    _mxcsr_swap(old | _FTZ_DAZ)
    return old


@njit(**_INLINE)
def _flush_off(old):
    _mxcsr_swap(old)


_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_LG1, _LG2 = 6.666666666666735130e-01, 3.999999999940941908e-01
_LG3, _LG4 = 2.857142874366239149e-01, 2.222219843214978396e-01
_LG5, _LG6 = 1.818357216161805012e-01, 1.531383769920937332e-01
_LG7 = 1.479819860511658591e-01


@njit(**_INLINE)
def _log(x):
    """Natural log of a positive, finite, normal float64 (fdlibm's ``__ieee754_log``, < 1 ulp)."""
    b = _bits(x) + (0x3FF0000000000000 - 0x3FE6A09E00000000)
    k = (b >> 52) - 1023
    m = _from_bits((b & 0x000FFFFFFFFFFFFF) + 0x3FE6A09E00000000)   # in [sqrt(2)/2, sqrt(2))
    f = m - 1.0
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    t1 = w * (_LG2 + w * (_LG4 + w * _LG6))
    t2 = z * (_LG1 + w * (_LG3 + w * (_LG5 + w * _LG7)))
    hfsq = 0.5 * f * f
    dk = float(k)
    return dk * _LN2_HI - ((hfsq - (s * (hfsq + (t2 + t1)) + dk * _LN2_LO)) - f)


_P1, _P2 = 1.66666666666666019037e-01, -2.77777777770155933842e-03
_P3, _P4 = 6.61375632143793436117e-05, -1.65339022054652515390e-06
_P5 = 4.13813679705723846039e-08
_INV_LN2 = 1.44269504088896338700e00


_EXP_MIN = -708.3964185322641   # log of the smallest normal float64


@njit(**_INLINE)
def _exp(x):
    """``exp(x)`` for x <= 709 (fdlibm's ``__ieee754_exp``, < 1 ulp), 0 where the result would
    be subnormal (x < -708.4): subnormal arithmetic costs a hundred cycles an operation, and
    no result here depends on values below 2.2e-308."""
    small = x < _EXP_MIN
    x = min(max(x, _EXP_MIN), 709.0)
    k = math.floor(x * _INV_LN2 + 0.5)
    dk = float(k)
    hi = x - dk * _LN2_HI
    lo = dk * _LN2_LO
    r = hi - lo
    rr = r * r
    c = r - rr * (_P1 + rr * (_P2 + rr * (_P3 + rr * (_P4 + rr * _P5))))
    y = 1.0 - ((lo - (r * c) / (2.0 - c)) - hi)
    k1 = k >> 1                       # 2^k as two normal factors
    k2 = k - k1
    v = y * _from_bits((k1 + 1023) << 52) * _from_bits((k2 + 1023) << 52)
    return 0.0 if small else v


@njit(**_SUM)
def _sum(v, n):
    """``sum(v[:n])`` (re-associated, so that it vectorises)."""
    s = 0.0
    for i in range(n):
        s += v[i]
    return s


@njit(**_INLINE)
def _wrap(a):
    """Angle wrapped to [-pi, pi) (as :func:`world.kinematics.wrap_angle`)."""
    w = (a + _PI) % _TWO_PI - _PI
    if w >= _PI:
        w = -_PI
    return w


@njit(**_INLINE)
def _refl(i, n):
    """Index ``i`` folded into [0, n) by half-sample reflection (scipy.ndimage ``reflect``)."""
    if 0 <= i < n:
        return i
    if n == 1:
        return 0
    m = 2 * n
    i = i % m
    if i >= n:
        i = m - 1 - i
    return i


@njit(**_INLINE)
def _density(resid, sigma, circular):
    """Measurement-noise density at ``resid`` (as :func:`world.sensors.gaussian_density`)."""
    inv = 1.0 / sigma
    norm = inv * _INV_SQRT_2PI
    if not circular:
        return norm * math.exp(-0.5 * (resid * inv) ** 2)
    r = _wrap(resid)
    out = norm * math.exp(-0.5 * (r * inv) ** 2)
    if sigma >= 0.5:
        n = math.ceil((8.6 * sigma / _PI + 1.0) / 2.0)
        for k in range(1, n + 1):
            out = out + norm * (math.exp(-0.5 * ((r + k * _TWO_PI) * inv) ** 2)
                                + math.exp(-0.5 * ((r - k * _TWO_PI) * inv) ** 2))
    return out


@njit(**_INLINE)
def _inside4(ax0, ay0, ax1, ay1, ax2, ay2, ax3, ay3, x, y):
    """Is (x, y) inside (or on) the counter-clockwise quadrilateral of corners 0 .. 3?
    (as :func:`world.footprint.inside_footprint`, tolerance 1e-9; branch-free)."""
    e0 = (ax1 - ax0) * (y - ay0) - (ay1 - ay0) * (x - ax0)
    e1 = (ax2 - ax1) * (y - ay1) - (ay2 - ay1) * (x - ax1)
    e2 = (ax3 - ax2) * (y - ay2) - (ay3 - ay2) * (x - ax2)
    e3 = (ax0 - ax3) * (y - ay3) - (ay0 - ay3) * (x - ax3)
    return min(min(e0, e1), min(e2, e3)) >= -1e-9


@njit(**_INLINE)
def _inside(cn, x, y):
    """:func:`_inside4` for corners ``cn`` (4, 2)."""
    return _inside4(cn[0, 0], cn[0, 1], cn[1, 0], cn[1, 1], cn[2, 0], cn[2, 1], cn[3, 0],
                    cn[3, 1], x, y)


# Cephes atan: a rational approximation on |x| <= 0.66 (< 1 ulp there)
_AP0, _AP1 = -8.750608600031904122785e-01, -1.615753718733365076637e01
_AP2, _AP3 = -7.500855792314704667340e01, -1.228866684490136173410e02
_AP4 = -6.485021904942025371773e01
_AQ0, _AQ1 = 2.485846490142306297962e01, 1.650270098316988542046e02
_AQ2, _AQ3 = 4.328810604912902668951e02, 4.853903996359136964868e02
_AQ4 = 1.945506571482613964425e02
_MOREBITS = 6.123233995736765886130e-17


@njit(**_INLINE)
def _atan2(y, x):
    """``atan2(y, x)`` [rad] for finite (x, y) (Cephes' ``atan`` on a branch-free reduction;
    within a few ulp of the C library's, and vectorisable). atan2(0, 0) = 0."""
    ax = abs(x)
    ay = abs(y)
    big = max(ax, ay)
    t = min(ax, ay) / (big if big > 0.0 else 1.0)       # in [0, 1]
    hi = t > 0.66
    s = (t - 1.0) / (t + 1.0) if hi else t
    z = s * s
    p = (((_AP0 * z + _AP1) * z + _AP2) * z + _AP3) * z + _AP4
    q = ((((z + _AQ0) * z + _AQ1) * z + _AQ2) * z + _AQ3) * z + _AQ4
    a = s * (z * p / q) + s
    a = (0.25 * _PI + (a + 0.5 * _MOREBITS)) if hi else a
    a = (0.5 * _PI - a) + _MOREBITS if ay > ax else a
    a = (_PI - a) + 2.0 * _MOREBITS if x < 0.0 else a
    return -a if y < 0.0 else a


@njit(**_INLINE)
def _h(kind, alt, sx, sy, tx, ty):
    """Noise-free measurement: kind 0 bearing ``atan2`` [rad], 1 slant range [m]."""
    if kind == 0:
        return _atan2(ty - sy, tx - sx)
    dx = tx - sx
    dy = ty - sy
    return math.sqrt(dx * dx + dy * dy + alt * alt)


@njit(**_INLINE)
def _reflect_into(v, lo, hi):
    """``v`` mirrored into [lo, hi] (as :func:`world.target.reflect_into`, one axis)."""
    span = hi - lo
    t = (v - lo) % (2.0 * span)
    if t > span:
        return lo + (2.0 * span - t)
    return lo + t


# --- the grid filter (Eq. 27-29) ----------------------------------------------------------------

# Hot loops index 1-D row views from 0 (``row[e]``, e in range(n)): Numba wraps negative
# indices, and only an index LLVM can prove non-negative gives contiguous vector loads.

# The hot loops index flattened arrays with unsigned offsets (``flat[base + e]``, base and e
# uint64): Numba wraps negative signed indices, and only an index LLVM can prove
# non-negative gives contiguous vector loads (a signed one gives gathers, 3x slower).
_U = np.uint64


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


# --- kinematics and footprints (Eq. 24, 25) ----------------------------------------------------

@njit(**_JIT)
def track(pose, controls, speed, dt, umax, gravity, altitude, fov):
    """Views of C candidate plans: observation t from the pose after ``u_0 .. u_{t-1}`` (Eq. 24,
    exact arcs) with the roll of ``u_t`` (Eq. 25) and the rolled camera's footprint.

    pose (3,) [m, m, rad]; controls (C, T) [rad/s], clipped to ``umax``. Returns poses
    (C, T, 3) and corners (C, T, 4, 2) [m] (as ``RecedingHorizonPlanner.track`` with
    :func:`world.kinematics.rollout` and :func:`world.footprint.footprint_corners`).
    """
    n, t_steps = controls.shape
    poses = np.empty((n, t_steps, 3))
    corners = np.empty((n, t_steps, 4, 2))
    tf = math.tan(0.5 * fov)
    step = speed * dt
    for c in range(n):
        # cumulative sums as NumPy's rollout takes them: x0 + (dx_0 + dx_1 + ...)
        cum_psi = 0.0
        cum_x = 0.0
        cum_y = 0.0
        for t in range(t_steps):
            if t > 0:
                u = min(max(controls[c, t - 1], -umax), umax)
                dpsi = u * dt
                cum_psi += dpsi
                psi_end = pose[2] + cum_psi
                psi_start = psi_end - dpsi
                tt = dpsi / _TWO_PI
                yy = _PI * (tt if tt != 0.0 else 1e-20)
                length = step * (math.sin(yy) / yy)
                mid = psi_start + 0.5 * dpsi
                cum_x += length * math.cos(mid)
                cum_y += length * math.sin(mid)
                poses[c, t, 0] = pose[0] + cum_x
                poses[c, t, 1] = pose[1] + cum_y
                poses[c, t, 2] = _wrap(psi_end)
            else:
                poses[c, t, 0] = pose[0]
                poses[c, t, 1] = pose[1]
                poses[c, t, 2] = pose[2]
            x = poses[c, t, 0]
            y = poses[c, t, 1]
            u_t = min(max(controls[c, t], -umax), umax)
            phi = math.atan(speed * u_t / gravity)
            cphi = math.cos(phi)
            sphi = math.sin(phi)
            hc = math.cos(poses[c, t, 2])
            hs = math.sin(poses[c, t, 2])
            for q in range(4):
                sf = 1.0 if q < 2 else -1.0
                sr = 1.0 if (q == 0 or q == 3) else -1.0
                t_f = tf * sf
                t_r = tf * sr
                denom = cphi - t_r * sphi
                if denom <= 1e-9:
                    raise ValueError("footprint unbounded: |roll| + fov/2 must be below pi/2")
                a_f = altitude * t_f / denom
                a_r = altitude * (sphi + t_r * cphi) / denom
                corners[c, t, q, 0] = x + a_f * hc + a_r * hs
                corners[c, t, q, 1] = y + a_f * hs - a_r * hc
    return poses, corners


@njit(**_JIT)
def nearest_max_cell(field, px, py, xs, ys, rel):
    """The cell centre (x, y) [m] nearest to (px, py) among the cells where ``field``
    (ny, nx) is within a factor ``1 - rel`` of its maximum (first among equals)."""
    ny, nx = field.shape
    top = -np.inf
    for i in range(ny):
        for e in range(nx):
            if field[i, e] > top:
                top = field[i, e]
    floor = top * (1.0 - rel)
    best = np.inf
    bx, by = xs[0], ys[0]
    for i in range(ny):
        dy = ys[i] - py
        for e in range(nx):
            if field[i, e] >= floor:
                dx = xs[e] - px
                d2 = dx * dx + dy * dy
                if d2 < best:
                    best = d2
                    bx, by = xs[e], ys[i]
    return bx, by


# --- the predicted prior of a decision ---------------------------------------------------------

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


# --- the expected entropy over the horizon (Eq. 3, 11, 14-15) ----------------------------------

@njit(**_INLINE)
def _origin(lo, start, cell, pad, size, limit):
    i = math.floor((lo - start) / cell) - pad
    return min(max(i, 0), max(limit - size, 0))


@njit(**_JIT)
def horizon_entropy(commons, whole, tables, xs_c, ys_c, x0c, y0c, cell, log_area, w, pre,
                    post, lo_x, lo_y, hi_x, hi_y, step_std, kinds, p_miss, sigma, alt, circular,
                    poses, corners, d_cell, d_det, d_noise, d_walk, d_jitter, k_use, pad,
                    bpad):
    """Expected filtered entropy at each step of the horizon, per candidate (Eq. 3, 14-15;
    the fast estimator of :mod:`agents.estimator`, whose NumPy twin is
    ``expected_entropy_numpy``).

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
    on streets, the sampled targets walking on the streets too, :func:`_road_step`; (0, 0)
    arrays for a free walk); lo/hi the area's corners [m]; step_std the walk's std per
    step [m]. Per sensor j (M,): kinds (0 bearing, 1 range), p_miss, sigma, alt, circular.
    poses (M, C, T, 3), corners (M, C, T, 4, 2). Draws: d_cell (T, K), d_det and d_noise
    (T, T, K, M), d_walk (T, T, K, 2), d_jitter (T, K, 2); k_use (T,) samples per
    first-detection step; pad, bpad (T,) the diffusion paddings. Returns (C, T) [nats].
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
        d0, d1, d2, d3 = 0, 0, 0, 0           # the box where delta may be non-zero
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


# --- the value beyond the horizon -------------------------------------------------------------

@njit(**_INLINE)
def _bilinear(field, x0, y0, side, x, y):
    """``field`` (ny, nx) of coarse cells of ``side`` from (x0, y0), interpolated bilinearly
    between cell centres at (x, y) (held constant beyond the outer centres); 0 outside."""
    ny, nx = field.shape
    u = (x - x0) / side - 0.5
    v = (y - y0) / side - 0.5
    if u < -0.5 or v < -0.5 or u > nx - 0.5 or v > ny - 0.5:
        return 0.0
    u = min(max(u, 0.0), nx - 1.0)
    v = min(max(v, 0.0), ny - 1.0)
    i0 = min(int(v), ny - 1)
    j0 = min(int(u), nx - 1)
    i1 = min(i0 + 1, ny - 1)
    j1 = min(j0 + 1, nx - 1)
    fv = v - i0
    fu = u - j0
    return ((field[i0, j0] * (1.0 - fu) + field[i0, j1] * fu) * (1.0 - fv)
            + (field[i1, j0] * (1.0 - fu) + field[i1, j1] * fu) * fv)


@njit(**_INLINE)
def _swept(density, claim, x0, y0, side, lo_x, lo_y, hi_x, hi_y, corners, c, p_miss, x, y,
           box):
    """What a sweep at (x, y) finds [probability per m^2]: the density no teammate claims,
    less what candidate c's own footprints over the horizon take (P_miss a footprint; they
    lie inside ``box`` (4,), their bounding box); 0 outside the area."""
    if x < lo_x or x > hi_x or y < lo_y or y > hi_y:
        return 0.0
    v = _bilinear(density, x0, y0, side, x, y) * _bilinear(claim, x0, y0, side, x, y)
    if v > 0.0 and box[0] <= x <= box[2] and box[1] <= y <= box[3]:
        for q in range(corners.shape[1]):
            if _inside(corners[c, q], x, y):
                v *= p_miss
    return v


@njit(**_INLINE)
def _leg(density, claim, x0, y0, side, lo_x, lo_y, hi_x, hi_y, corners, c, box, p_miss,
         speed, tau, step, x, y, ch, sh, t0, t_end, radius):
    """A straight leg from (x, y) along (ch, sh), from time t0 [s], to where it leaves the
    area (or the time runs out): the discounted density it sweeps (per metre of width) and
    where and when it ends, (value, x, y, t); and the same at its last point from which a
    turn of ``radius`` stays inside the area (value, x, y, t; t = -1 if there is none)."""
    acc = 0.0
    t = t0
    entered = False
    acc_in, x_in, y_in, t_in = 0.0, x, y, -1.0
    while t < t_end:
        x += step * ch
        y += step * sh
        t += step / speed
        if x < lo_x or x > hi_x or y < lo_y or y > hi_y:
            if entered:
                break
            continue
        entered = True
        acc += _swept(density, claim, x0, y0, side, lo_x, lo_y, hi_x, hi_y, corners, c,
                      p_miss, x, y, box) * _exp(-t / tau)
        fx, fy = x + radius * ch, y + radius * sh
        if lo_x <= fx <= hi_x and lo_y <= fy <= hi_y:
            acc_in, x_in, y_in, t_in = acc, x, y, t
    return acc, x, y, t, acc_in, x_in, y_in, t_in


@njit(**_INLINE)
def _arc(density, claim, x0, y0, side, lo_x, lo_y, hi_x, hi_y, corners, c, box, p_miss,
         speed, tau, step, cx, cy, a0, sign, radius, sweep, t0):
    """An arc about (cx, cy) of ``radius`` from the angle a0, turning ``sweep`` [rad] left
    (sign = 1) or right (-1), from time t0: the discounted density it sweeps."""
    acc = 0.0
    n = int(sweep * radius / step)
    for i in range(1, n + 1):
        a = a0 + sign * i * step / radius
        acc += _swept(density, claim, x0, y0, side, lo_x, lo_y, hi_x, hi_y, corners, c,
                      p_miss, cx + radius * math.cos(a), cy + radius * math.sin(a),
                      box) * _exp(-(t0 + i * step / speed) / tau)
    return acc


@njit(**_INLINE)
def _aim_turn(px, py, psi, ax, ay, radius, sign):
    """The signed turn [rad] that brings a UAV at (px, py) heading psi, turning left
    (sign = 1) or right (-1) on its circle of ``radius``, onto the straight line through
    (ax, ay): in (0, 2 pi) to the left, (-2 pi, 0) to the right; NaN if the point lies inside
    that circle."""
    cx = px - sign * radius * math.sin(psi)
    cy = py + sign * radius * math.cos(psi)
    dist = math.hypot(ax - cx, ay - cy)
    if dist <= radius:
        return math.nan
    phi = _atan2(ay - cy, ax - cx)
    a = phi - sign * math.acos(radius / dist)   # the tangent point's angle about the centre
    head = a + sign * 0.5 * _PI
    turn = (sign * (head - psi)) % (2.0 * _PI)
    return sign * turn


@njit(**_JIT)
def horizon_reach(density, claim, x0, y0, side, lo_x, lo_y, hi_x, hi_y, poses, corners,
                  p_miss, speed, turn_rate, width, tau, step, aims):
    """The probability each candidate can sweep after the horizon (C,): from its last pose,
    the best of its departures — straight on, turned by 45, 90, 135 or 180 degrees, or
    turned toward one of the points ``aims`` (A, 2) [m] (where the most probability lies) —
    each flown as the UAV flies it: an arc of radius R = V / turn_rate (toward an aim, turning
    left or right onto the tangent from the turn circle to it), a straight leg to the area's
    edge (from outside, the time to come back in passes first), then a U-turn (a half
    circle, pi R / V) onto a leg back max(2R, width) to the left or the right (the next strip
    of a sweep), the U-turn either at the edge or where its half circle stays inside the
    area; over ``3 tau`` of flight, sampled every ``step`` [m] along legs and arcs, each
    sample collecting ``density * claim * width * step`` (nothing outside the area),
    discounted by ``exp(-time / tau)``.

    density (ny, nx): the belief at the horizon's last step [probability per m^2] on coarse
    cells of ``side`` from (x0, y0), interpolated between cell centres; claim (ny, nx): the
    share no teammate sweeps sooner; the area [lo, hi]; poses (C, T, 3), corners (C, T, 4, 2)
    of the candidates' views: ground that the candidate's own footprints cover over the
    horizon keeps ``P_miss^n`` of its density (n footprints). [m], [m/s], [rad/s], [s].
    """
    old = _flush_on()
    n_cand, t_steps = poses.shape[0], poses.shape[1]
    out = np.zeros(n_cand)
    t_end = 3.0 * tau
    u_turn = _PI / turn_rate
    radius = speed / turn_rate
    aside = max(2.0 * radius, width)
    box = np.empty(4)
    for c in range(n_cand):
        px, py, psi = poses[c, t_steps - 1, 0], poses[c, t_steps - 1, 1], poses[c, t_steps - 1, 2]
        box[0], box[1] = corners[c, 0, 0, 0], corners[c, 0, 0, 1]
        box[2], box[3] = box[0], box[1]
        for q in range(corners.shape[1]):
            for v in range(corners.shape[2]):
                box[0] = min(box[0], corners[c, q, v, 0])
                box[1] = min(box[1], corners[c, q, v, 1])
                box[2] = max(box[2], corners[c, q, v, 0])
                box[3] = max(box[3], corners[c, q, v, 1])
        best = 0.0
        for d in range(8 + 2 * aims.shape[0]):
            if d < 8:
                turn = (d + 1) // 2 * (0.25 * _PI)
                delta = turn if d % 2 == 1 else -turn
            else:    # turning left (right) onto the tangent from the turn circle to the aim
                delta = _aim_turn(px, py, psi, aims[(d - 8) // 2, 0], aims[(d - 8) // 2, 1],
                                  radius, 1.0 if d % 2 == 0 else -1.0)
                if math.isnan(delta):
                    continue
                turn = abs(delta)
            head = psi + delta
            sign = 1.0 if delta >= 0.0 else -1.0      # left (counter-clockwise) or right
            cx = px - sign * radius * math.sin(psi)    # the turn's centre
            cy = py + sign * radius * math.cos(psi)
            v0 = _arc(density, claim, x0, y0, side, lo_x, lo_y, hi_x, hi_y, corners, c, box,
                      p_miss, speed, tau, step, cx, cy, psi - sign * 0.5 * _PI, sign, radius,
                      turn, 0.0)
            ch = math.cos(head)
            sh = math.sin(head)
            v1, x, y, t, v1_in, x_in, y_in, t_in = _leg(
                density, claim, x0, y0, side, lo_x, lo_y, hi_x, hi_y, corners, c, box, p_miss,
                speed, tau, step, cx + sign * radius * math.sin(head),
                cy - sign * radius * math.cos(head), ch, sh, turn / turn_rate, t_end, radius)
            v2 = v1
            for inside in (0, 1):       # the U-turn at the edge, or where it stays inside
                if inside == 1 and t_in < 0.0:
                    continue
                ux, uy, ut, uv = (x_in, y_in, t_in, v1_in) if inside == 1 else (
                    x - step * ch, y - step * sh, t, v1)
                if ut + u_turn >= t_end:
                    continue
                for lr in (-1.0, 1.0):   # back along the next strip, left or right
                    va = _arc(density, claim, x0, y0, side, lo_x, lo_y, hi_x, hi_y, corners,
                              c, box, p_miss, speed, tau, step, ux - lr * radius * sh,
                              uy + lr * radius * ch, head - lr * 0.5 * _PI, lr, radius, _PI,
                              ut)
                    vb = _leg(density, claim, x0, y0, side, lo_x, lo_y, hi_x, hi_y, corners,
                              c, box, p_miss, speed, tau, step, ux - lr * aside * sh,
                              uy + lr * aside * ch, -ch, -sh, ut + u_turn, t_end, radius)[0]
                    v2 = max(v2, uv + va + vb)
            best = max(best, v0 + v2)
        out[c] = best * width * step
    _flush_off(old)
    return out


@njit(**_JIT)
def reach_weights(poses, cxs, cys, speed, width, tau):
    """``e_k`` (P, K) of coarse cells (K = len(cys) * len(cxs)) for UAVs at poses (P, 3): how
    much of each cell the UAV sweeps if it flies straight on, ``exp(-time / tau)`` on the
    strip ahead of it (a Gaussian profile across it of std width / 2), 0 behind it."""
    n = poses.shape[0]
    ny, nx = cys.size, cxs.size
    out = np.zeros((n, ny * nx))
    for p in range(n):
        ch = math.cos(poses[p, 2])
        sh = math.sin(poses[p, 2])
        for i in range(ny):
            for e in range(nx):
                dx = cxs[e] - poses[p, 0]
                dy = cys[i] - poses[p, 1]
                along = dx * ch + dy * sh
                across = -dx * sh + dy * ch
                if along < -0.5 * width:
                    continue
                lat = across / (0.5 * width)
                out[p, i * nx + e] = (_exp(-0.5 * lat * lat)
                                      * _exp(-max(along, 0.0) / speed / tau))
    return out


# --- the most informative bound over the horizon (Eq. 21-23) -----------------------------------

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
                    ratio = x / y if y > 0.0 else 1.0
                    v = x * _log(ratio) if y > 0.0 else np.inf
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


# --- calling the kernels ------------------------------------------------------------------------

def as_input(a) -> np.ndarray:
    """``a`` as the kernels take arrays: float64, C-contiguous and writeable (a read-only
    or strided array would compile, and run, a specialisation of its own)."""
    a = np.asarray(a)
    if a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable:
        return a
    return np.array(a, dtype=np.float64, order="C")


# --- compilation ---------------------------------------------------------------------------------

# Compilation groups of about equal cost (about 10 s each on the development machine,
# cold), of the kernels an agent uses: processes that start together compile different
# groups and wait for each other's. (predict_update_entropy, for GridFilter.step, compiles
# on first use.)
_GROUPS = (("horizon_entropy",),
           ("predict", "entropy", "cell_likelihood_box", "track", "nearest_max_cell",
            "build_prior", "max_box_sum", "horizon_bound", "horizon_bound_range", "horizon_reach",
            "reach_weights"))


def _lock_path(group: int) -> str:
    import hashlib
    import os
    import tempfile

    tag = hashlib.sha1(os.path.abspath(__file__).encode()).hexdigest()[:12]
    return os.path.join(tempfile.gettempdir(), f"searchtrack-kernels-{tag}-{group}.lock")


def warm_up(first: int = 0) -> None:
    """Compile (or load from the cache) every kernel with the argument types the project
    uses, on tiny inputs, group by group from group ``first``. Each group is compiled under a
    file lock, so processes that start together (a team's agents) with different ``first``
    compile different groups in parallel and load the others' from the cache instead of
    compiling everything twice."""
    try:
        import fcntl
    except ImportError:      # no POSIX locks: compile in this process
        fcntl = None
    n = len(_GROUPS)
    for g in [(first + i) % n for i in range(n)]:
        try:
            fh = open(_lock_path(g), "a") if fcntl is not None else None
        except OSError:          # e.g. another user's lock file: compile without the lock
            fh = None
        if fh is None:
            _warm_group(g)
            continue
        with fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                _warm_group(g)
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)


def _warm_group(group: int) -> None:
    """Call the kernels of one group with the argument types of real use (inputs built with
    NumPy, so that a group compiles only its own kernels)."""
    names = _GROUPS[group]
    p = np.full((6, 6), 1.0 / 36.0)
    w = np.array([0.25, 0.5, 0.25])
    xs = np.arange(6) + 0.5
    sq = np.array([[4.0, 4.0], [1.0, 4.0], [1.0, 1.0], [4.0, 1.0]])
    poses = np.zeros((2, 2, 3)) + 3.0
    corners = np.broadcast_to(sq, (2, 2, 4, 2)).copy()
    commons = np.stack([p, p])
    whole = np.array([(p * np.log(p)).sum()] * 2)
    tables = np.zeros((2, 7, 7))
    tables[:, 1:, 1:] = (p * np.log(p)).cumsum(0).cumsum(1)
    mass = np.zeros((2, 7, 7))
    mass[:, 1:, 1:] = p.cumsum(0).cumsum(1)
    if "predict" in names:
        predict(p, w)
        predict_road(p, w, p, p)
        entropy(p, 0.0)
        cell_likelihood_box(0, 0.1, 0.05, 100.0, True, 0.3, np.array([2.0, 2.0, 0.0]), sq,
                            xs, xs, 1.0, 2)
        track(np.array([3.0, 3.0, 0.0]), np.zeros((2, 2)), 1.0, 1.0, 0.2, 9.81, 2.0, 0.7)
        nearest_max_cell(p, 1.0, 1.0, xs, xs, 1e-9)
        build_prior(p, w, np.zeros((0, 0)), np.zeros((0, 0)), 2)
        max_box_sum(mass[0], 2, 2)
        horizon_bound(commons, xs, xs, 0.0, 0.0, 1.0, poses, corners, corners[:1], 0, 0.1,
                      0.05, 100.0, np.array([1.0, 0.5]), 16, 0.1)
        horizon_bound_range(commons, xs, xs, 0.0, 0.0, 1.0, poses, corners, corners[:1], 0.1,
                            5.0, 100.0, 4.0, 9.0)
        horizon_reach(p, p, 0.0, 0.0, 1.0, 0.0, 0.0, 6.0, 6.0, poses, corners, 0.1, 20.0, 0.2,
                      2.0, 30.0, 1.0, np.zeros((1, 2)))
        reach_weights(np.ascontiguousarray(poses[:, -1]), xs, xs, 20.0, 2.0, 30.0)
    if "horizon_entropy" in names:
        one = np.ones(1)
        horizon_entropy(commons, whole, tables, xs, xs, 0.0, 0.0, 1.0, 0.0, w, np.zeros((0, 0)),
                        np.zeros((0, 0)), 0.0, 0.0, 6.0,
                        6.0, 0.5, np.zeros(1, np.int64), one * 0.1, one * 0.05, one * 100.0,
                        np.ones(1, np.bool_), poses[None], corners[None], np.full((2, 1), 0.5),
                        np.full((2, 2, 1, 1), 0.5), np.zeros((2, 2, 1, 1)),
                        np.zeros((2, 2, 1, 2)), np.full((2, 1, 2), 0.5), np.ones(2, np.int64),
                        1, np.ones(2, np.int64))
