"""The numerics every kernel shares: elementary functions, the subnormal switch, the compile
options, and the small geometry and measurement helpers.

- ``_log`` and ``_exp`` are the fdlibm algorithms (error below 1 ulp), written so that LLVM
  vectorises the loops that call them (the C library's scalar ``log``/``exp`` are not);
  they differ from NumPy's by at most 1 ulp on a small fraction of inputs. ``_atan2`` is
  Cephes' ``atan`` on a branch-free reduction (a few ulp, vectorisable).
- ``_flush_on`` / ``_flush_off`` switch the x86 SSE control register (MXCSR) to flush
  subnormals to zero inside a kernel, through the intrinsic ``_mxcsr_swap``.
- Sums that must vectorise are taken in two passes (values into a scratch row, then
  ``_sum``, compiled with re-association allowed), so their round-off differs from NumPy's
  pairwise sums at the 1e-16 relative level. Everything else keeps NumPy's order of
  operations.
- The options: ``_JIT`` for the kernels callers call, ``_HELPER`` for compiled helpers
  that are not inlined, ``_INLINE`` for helpers inlined into their callers (Numba IR
  inlining, so a role module imports each helper it calls), ``_SUM`` for ``_sum``.
  ``cache=True``: each machine compiles a kernel once (``__pycache__`` beside its source);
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

# Hot loops index 1-D row views from 0 (``row[e]``, e in range(n)): Numba wraps negative
# indices, and only an index LLVM can prove non-negative gives contiguous vector loads.

# The hot loops index flattened arrays with unsigned offsets (``flat[base + e]``, base and e
# uint64): Numba wraps negative signed indices, and only an index LLVM can prove
# non-negative gives contiguous vector loads (a signed one gives gathers, 3x slower).
_U = np.uint64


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
