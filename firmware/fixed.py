"""Fixed-point (Q-format) primitives for fixed-point ISRs: saturating, rounding, counted.

This is the firmware's integer math library, the one a fixed-point ISR (arithmetic="fixed",
see firmware/isr.py) builds on, as a DSP firmware builds on its intrinsics. Every hot-path
function is `numba.njit(cache=True, nogil=True)`, integer arithmetic only (no float
instruction is compiled into them: tests/test_purity.py proves it), no allocation, no
exception. The Python-side helpers at the end (`to_q`, `from_q`, ...) build parameters.

Formats
-------
A Qm.n value is a signed integer q standing for q * 2**-n, held in 16 bits (`int16`,
m + n = 15) or 32 bits (`int32`, m + n = 31). Examples: Q15 = Q0.15 (int16, [-1, 1)),
Q31 = Q0.31, Q3.12 (int16, [-8, 8)), Q16.15 (int32). The `...16` functions return int16
and expect operands in int16 range; the `...32` functions return int32 and expect operands
in int32 range (operands may be of any numba integer type: they are widened to int64, so
no intermediate ever wraps). `sat16`, `sat32`, `rescale16`, `rescale32` and the square
roots accept any int64 (e.g. a 64-bit accumulator).

Angles are binary angles ("angle16"): an integer a stands for a * pi / 32768 rad, so a
full turn is 2**16 and angles wrap by masking (`a & 0xFFFF`); as int16 they lie in
[-pi, pi). An encoder count with 2**k counts per turn becomes one by a shift.

Conventions
-----------
- Rounding: round half up, i.e. towards +infinity on ties: a right shift by s >= 1 gives
  floor(x / 2**s + 1/2), which is `(x + (1 << (s - 1))) >> s` with an arithmetic shift.
  So 0.5 -> 1, -0.5 -> 0, -1.5 -> -1. It is the cheap rounding of DSP multiply-round
  instructions, unbiased except on exact ties. The same rule rounds products
  (`mul16`, `mul32`), right shifts (`shr16`, `shr32`, `rescale*`), quotients (`div*`),
  and the Python-side `to_q`. Square roots round to nearest (they never tie).
- Saturation: a result beyond the format's range is clipped to its min or max
  (-32768 / 32767, or -2**31 / 2**31 - 1); -(-32768) is 32767, |-32768| is 32767.
- Overflow counting: every function that can clip takes `ovf, k` (an `int64[:]` array and
  an index) and adds 1 to `ovf[k]` each time it clips, so an ISR keeps per-site or
  per-loop overflow counts in its state and reports them (k must be a valid index: the
  hot path does no bounds check). Division by zero and the square
  root of a negative number count as overflows too. Functions that cannot clip (`shr16`,
  `shr32`, the angle functions) take no counter.
- Shift amounts: every amount >= 0 is exact (large amounts are clamped internally to a
  value that gives the same result: e.g. shr16 by 40 is 0 or -1 rounded, i.e. 0); a
  negative amount is taken as 0. ISRs pass constants, so this costs nothing.

Accuracy of the non-exact functions (measured in tests/test_fixed.py):
- `sin16`, `cos16`, `sincos16`: 1024-segment table (Q30) with linear interpolation,
  |error| <= 1 LSB of Q15 (2**-15) against the exact value, for every one of the 65536
  angles (the 1 LSB is at +-1, which Q15 cannot hold: sin(pi/2) = 32767).
- `atan2_16`: CORDIC vectoring, 24 iterations on 64-bit integers, |error| <= 0.52 LSB of
  angle16 (pi/32768 = 9.6e-5 rad) for any int32 inputs; atan2(0, 0) = 0.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

INT16_MIN = -(1 << 15)
INT16_MAX = (1 << 15) - 1
INT32_MIN = -(1 << 31)
INT32_MAX = (1 << 31) - 1

_JIT = dict(cache=True, nogil=True, error_model="numpy")

# sin over one full turn, Q30, 1024 segments; entry 1024 repeats entry 0 so the
# interpolation needs no wrap. Frozen into the compiled code as a constant.
_SIN_SEGMENT_BITS = 10
_SIN_FRAC_BITS = 16 - _SIN_SEGMENT_BITS  # angle16 bits below the table index
SIN_TABLE_Q30 = np.round(
    np.sin(np.arange((1 << _SIN_SEGMENT_BITS) + 1) * (2.0 * np.pi / (1 << _SIN_SEGMENT_BITS)))
    * float(1 << 30)
).astype(np.int64)

# CORDIC angles atan(2**-i) in Q31 of pi (2**31 stands for pi, so it rounds to angle16
# by a shift of 16).
CORDIC_ITERATIONS = 24
ATAN_TABLE_Q31 = np.array(
    [round(math.atan(2.0 ** -i) / math.pi * float(1 << 31)) for i in range(CORDIC_ITERATIONS)],
    dtype=np.int64,
)
_PI_Q31 = np.int64(1) << np.int64(31)
_CORDIC_PRESCALE = 29  # [bits] |x|, |y| <= 2**31 -> 2**60; x gain 1.647*sqrt(2) stays < 2**62


# ---------------------------------------------------------------- internal helpers


@njit(**_JIT)
def _shift_right_round(x, s):
    """floor(x / 2**s + 1/2) for int64 x and s >= 0, without any intermediate overflow."""
    x = np.int64(x)
    if s <= 0:
        return x
    if s > 64:
        s = 64  # |x| < 2**63: shifting by 64 or more rounds every x to 0
    q = x >> np.int64(s - 1)  # floor(x / 2**(s-1))
    return (q >> np.int64(1)) + (q & np.int64(1))  # floor((q + 1) / 2)


@njit(**_JIT)
def _saturate(x, lo, hi, ovf, k):
    """Clip int64 x into [lo, hi], counting a clip in ovf[k]."""
    if x > hi:
        ovf[k] += 1
        return np.int64(hi)
    if x < lo:
        ovf[k] += 1
        return np.int64(lo)
    return np.int64(x)


@njit(**_JIT)
def _shift_left_saturate(x, n, lo, hi, ovf, k):
    """Saturate(x * 2**n) into [lo, hi] (lo = -2**b, hi = 2**b - 1) for int64 x, n >= 0."""
    x = np.int64(x)
    if n <= 0:
        return _saturate(x, lo, hi, ovf, k)
    if n > 63:
        n = 63  # any nonzero x times 2**63 saturates, as it does times 2**n, n > 63
    nn = np.int64(n)
    # x << n > hi  <=>  x > hi >> n;  x << n < lo  <=>  x < -((-lo) >> n): no overflow
    if x > (np.int64(hi) >> nn):
        ovf[k] += 1
        return np.int64(hi)
    if x < -((-np.int64(lo)) >> nn):
        ovf[k] += 1
        return np.int64(lo)
    return x << nn


@njit(**_JIT)
def _divide_round(num, den, frac, lo, hi, ovf, k):
    """Saturate(round_half_up(num * 2**frac / den)); den == 0 saturates and counts."""
    if frac < 0:
        frac = 0
    if frac > 31:
        frac = 31  # |num| <= 2**31: num * 2**31 fits in int64
    n = np.int64(num) << np.int64(frac)
    d = np.int64(den)
    if d == 0:
        ovf[k] += 1
        if n > 0:
            return np.int64(hi)
        if n < 0:
            return np.int64(lo)
        return np.int64(0)
    if d < 0:
        n = -n
        d = -d
    q = n // d  # floor
    r = n - q * d  # 0 <= r < d
    if 2 * r >= d:  # fraction >= 1/2: round up
        q += 1
    return _saturate(q, lo, hi, ovf, k)


@njit(**_JIT)
def _isqrt(n):
    """floor(sqrt(n)) and the remainder n - floor(sqrt(n))**2, for 0 <= n < 2**62."""
    rem = np.int64(n)
    root = np.int64(0)
    bit = np.int64(1) << np.int64(60)
    while bit > rem:
        bit >>= np.int64(2)
    while bit != 0:
        if rem >= root + bit:
            rem -= root + bit
            root = (root >> np.int64(1)) + bit
        else:
            root >>= np.int64(1)
        bit >>= np.int64(2)
    return root, rem


@njit(**_JIT)
def _sqrt_round(x, shift, hi, ovf, k):
    """Saturate(round(sqrt(x * 2**shift))) into [0, hi]; x < 0 gives 0 and counts."""
    x = np.int64(x)
    if x < 0:
        ovf[k] += 1
        return np.int64(0)
    if shift < 0:
        shift = 0
    if shift > 62:
        shift = 62
    s = np.int64(shift)
    limit = (np.int64(1) << np.int64(62)) - np.int64(1)
    if x > (limit >> s):  # x * 2**shift >= 2**62: the root is >= 2**31, beyond any format
        ovf[k] += 1
        return np.int64(hi)
    root, rem = _isqrt(x << s)
    if rem > root:  # n > r**2 + r  <=>  sqrt(n) > r + 1/2 (n is an integer: no ties)
        root += 1
    return _saturate(root, 0, hi, ovf, k)


@njit(**_JIT)
def _wrap16(x):
    """x modulo 2**16, as a signed value in [-32768, 32767]."""
    return ((np.int64(x) + np.int64(32768)) & np.int64(0xFFFF)) - np.int64(32768)


# ---------------------------------------------------------------- saturation


@njit(**_JIT)
def sat16(x, ovf, k):
    """Any integer -> int16, saturated (counts a clip in ovf[k])."""
    return np.int16(_saturate(np.int64(x), INT16_MIN, INT16_MAX, ovf, k))


@njit(**_JIT)
def sat32(x, ovf, k):
    """Any integer -> int32, saturated (counts a clip in ovf[k])."""
    return np.int32(_saturate(np.int64(x), INT32_MIN, INT32_MAX, ovf, k))


# ---------------------------------------------------------------- add, subtract


@njit(**_JIT)
def add16(a, b, ovf, k):
    """a + b, saturated to int16 (same Q format in and out)."""
    return np.int16(_saturate(np.int64(a) + np.int64(b), INT16_MIN, INT16_MAX, ovf, k))


@njit(**_JIT)
def add32(a, b, ovf, k):
    """a + b, saturated to int32 (same Q format in and out)."""
    return np.int32(_saturate(np.int64(a) + np.int64(b), INT32_MIN, INT32_MAX, ovf, k))


@njit(**_JIT)
def sub16(a, b, ovf, k):
    """a - b, saturated to int16."""
    return np.int16(_saturate(np.int64(a) - np.int64(b), INT16_MIN, INT16_MAX, ovf, k))


@njit(**_JIT)
def sub32(a, b, ovf, k):
    """a - b, saturated to int32."""
    return np.int32(_saturate(np.int64(a) - np.int64(b), INT32_MIN, INT32_MAX, ovf, k))


# ---------------------------------------------------------------- multiply


@njit(**_JIT)
def mul16(a, b, shift, ovf, k):
    """round(a * b / 2**shift), saturated to int16.

    Qa.b x Qc.d is exact in Q(b+d); `shift` drops bits to the result format, e.g.
    Q15 x Q15 -> Q15 with shift=15 (then -32768 * -32768 saturates to 32767).
    """
    p = np.int64(a) * np.int64(b)
    return np.int16(_saturate(_shift_right_round(p, shift), INT16_MIN, INT16_MAX, ovf, k))


@njit(**_JIT)
def mul32(a, b, shift, ovf, k):
    """round(a * b / 2**shift), saturated to int32 (the product is exact in int64).

    E.g. Q31 x Q31 -> Q31 with shift=31, Q16.15 x Q15 -> Q16.15 with shift=15.
    """
    p = np.int64(a) * np.int64(b)
    return np.int32(_saturate(_shift_right_round(p, shift), INT32_MIN, INT32_MAX, ovf, k))


# ---------------------------------------------------------------- shifts, rescaling


@njit(**_JIT)
def shl16(a, n, ovf, k):
    """a * 2**n, saturated to int16."""
    return np.int16(_shift_left_saturate(a, n, INT16_MIN, INT16_MAX, ovf, k))


@njit(**_JIT)
def shl32(a, n, ovf, k):
    """a * 2**n, saturated to int32."""
    return np.int32(_shift_left_saturate(a, n, INT32_MIN, INT32_MAX, ovf, k))


@njit(**_JIT)
def shr16(a, n):
    """round(a / 2**n) for an int16-range a (cannot clip: no counter)."""
    return np.int16(_shift_right_round(a, n))


@njit(**_JIT)
def shr32(a, n):
    """round(a / 2**n) for an int32-range a (cannot clip: no counter)."""
    return np.int32(_shift_right_round(a, n))


@njit(**_JIT)
def rescale16(a, frac_from, frac_to, ovf, k):
    """A value with `frac_from` fraction bits (any integer) -> int16 with `frac_to`.

    Left shift (saturated) when gaining fraction bits, rounded right shift when losing
    them, saturated to int16 either way: e.g. Q16.15 (int32) -> Q3.12 is
    rescale16(a, 15, 12).
    """
    d = frac_to - frac_from
    if d >= 0:
        return np.int16(_shift_left_saturate(a, d, INT16_MIN, INT16_MAX, ovf, k))
    return np.int16(_saturate(_shift_right_round(a, -d), INT16_MIN, INT16_MAX, ovf, k))


@njit(**_JIT)
def rescale32(a, frac_from, frac_to, ovf, k):
    """A value with `frac_from` fraction bits (any integer) -> int32 with `frac_to`."""
    d = frac_to - frac_from
    if d >= 0:
        return np.int32(_shift_left_saturate(a, d, INT32_MIN, INT32_MAX, ovf, k))
    return np.int32(_saturate(_shift_right_round(a, -d), INT32_MIN, INT32_MAX, ovf, k))


# ---------------------------------------------------------------- negate, abs


@njit(**_JIT)
def neg16(a, ovf, k):
    """-a, saturated: -(-32768) = 32767."""
    return np.int16(_saturate(-np.int64(a), INT16_MIN, INT16_MAX, ovf, k))


@njit(**_JIT)
def neg32(a, ovf, k):
    """-a, saturated: -(-2**31) = 2**31 - 1."""
    return np.int32(_saturate(-np.int64(a), INT32_MIN, INT32_MAX, ovf, k))


@njit(**_JIT)
def abs16(a, ovf, k):
    """|a|, saturated: |-32768| = 32767."""
    x = np.int64(a)
    if x < 0:
        x = -x
    return np.int16(_saturate(x, INT16_MIN, INT16_MAX, ovf, k))


@njit(**_JIT)
def abs32(a, ovf, k):
    """|a|, saturated: |-2**31| = 2**31 - 1."""
    x = np.int64(a)
    if x < 0:
        x = -x
    return np.int32(_saturate(x, INT32_MIN, INT32_MAX, ovf, k))


# ---------------------------------------------------------------- divide, square root


@njit(**_JIT)
def div16(num, den, frac, ovf, k):
    """round(num * 2**frac / den), saturated to int16; den == 0 saturates and counts.

    Qx.n / Qy.m gives Q(n - m + frac): Q15 / Q15 -> Q15 with frac=15. frac in [0, 31].
    0 / 0 gives 0 (counted).
    """
    return np.int16(_divide_round(num, den, frac, INT16_MIN, INT16_MAX, ovf, k))


@njit(**_JIT)
def div32(num, den, frac, ovf, k):
    """round(num * 2**frac / den), saturated to int32; den == 0 saturates and counts."""
    return np.int32(_divide_round(num, den, frac, INT32_MIN, INT32_MAX, ovf, k))


@njit(**_JIT)
def sqrt16(x, shift, ovf, k):
    """round(sqrt(x * 2**shift)), saturated to int16; x < 0 gives 0 and counts.

    sqrt of a Q(fi) value into Q(fo) uses shift = 2*fo - fi: a Q15 -> Q15 root is
    sqrt16(x, 15); the magnitude of a Q15 vector, from the Q30 sum of squares, is
    sqrt16(x*x + y*y, 0). x may be any int64.
    """
    return np.int16(_sqrt_round(x, shift, INT16_MAX, ovf, k))


@njit(**_JIT)
def sqrt32(x, shift, ovf, k):
    """round(sqrt(x * 2**shift)), saturated to int32; x < 0 gives 0 and counts."""
    return np.int32(_sqrt_round(x, shift, INT32_MAX, ovf, k))


# ---------------------------------------------------------------- angles


@njit(**_JIT)
def sin16(angle):
    """sin of an angle16 (any integer, taken modulo 2**16) in Q15, |error| <= 1 LSB."""
    u = np.int64(angle) & np.int64(0xFFFF)
    i = u >> np.int64(_SIN_FRAC_BITS)
    f = u & np.int64((1 << _SIN_FRAC_BITS) - 1)
    lo = SIN_TABLE_Q30[i]
    v = (lo << np.int64(_SIN_FRAC_BITS)) + (SIN_TABLE_Q30[i + 1] - lo) * f  # Q(30 + 6)
    q = _shift_right_round(v, 30 + _SIN_FRAC_BITS - 15)
    if q > INT16_MAX:  # sin = 1 is not representable in Q15
        q = np.int64(INT16_MAX)
    if q < INT16_MIN:
        q = np.int64(INT16_MIN)
    return np.int16(q)


@njit(**_JIT)
def cos16(angle):
    """cos of an angle16 in Q15: sin16(angle + pi/2), |error| <= 1 LSB."""
    return sin16(np.int64(angle) + np.int64(16384))


@njit(**_JIT)
def sincos16(angle):
    """(sin, cos) of an angle16 in Q15, for Park transforms."""
    return sin16(angle), cos16(angle)


@njit(**_JIT)
def atan2_16(y, x):
    """atan2(y, x) as an angle16 (int16, pi/32768 rad per LSB, in [-pi, pi)).

    y, x: any integers in int32 range, same scale (e.g. Q15 currents). CORDIC vectoring,
    |error| <= 0.52 LSB; atan2(0, 0) = 0; the angle pi is returned as -32768 (= -pi).
    """
    xx = np.int64(x)
    yy = np.int64(y)
    if xx == 0 and yy == 0:
        return np.int16(0)
    z = np.int64(0)  # [pi / 2**31]
    if xx < 0:  # rotate by pi into the right half plane, where CORDIC converges
        if yy >= 0:
            z = _PI_Q31
        else:
            z = -_PI_Q31
        xx = -xx
        yy = -yy
    xx <<= np.int64(_CORDIC_PRESCALE)
    yy <<= np.int64(_CORDIC_PRESCALE)
    for i in range(CORDIC_ITERATIONS):
        ii = np.int64(i)
        if yy > 0:  # rotate by -atan(2**-i)
            xx, yy = xx + (yy >> ii), yy - (xx >> ii)
            z += ATAN_TABLE_Q31[i]
        else:  # rotate by +atan(2**-i)
            xx, yy = xx - (yy >> ii), yy + (xx >> ii)
            z -= ATAN_TABLE_Q31[i]
    return np.int16(_wrap16(_shift_right_round(z, 16)))


# ---------------------------------------------------------------- Python side (params)


def q_range(frac_bits: int, bits: int = 16) -> tuple[float, float]:
    """The (min, max) real values of the format with `frac_bits` fraction bits in `bits`."""
    _check_format(frac_bits, bits)
    return -(2.0 ** (bits - 1 - frac_bits)), ((1 << (bits - 1)) - 1) / 2.0 ** frac_bits


def to_q(x, frac_bits: int, bits: int = 16, saturate: bool = False):
    """Real value(s) -> Q format: round half up of x * 2**frac_bits, as int16 or int32.

    A scalar gives a numpy scalar, an array an array. Out of range raises ValueError
    unless `saturate=True` (then it clips, e.g. to_q(1.0, 15, saturate=True) = 32767).
    """
    _check_format(frac_bits, bits)
    dtype = np.int16 if bits == 16 else np.int32
    arr = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"to_q: value {x!r} is not finite")
    scaled = np.floor(arr * 2.0 ** frac_bits + 0.5)
    lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    if not saturate and (np.any(scaled > hi) or np.any(scaled < lo)):
        bad = arr[(scaled > hi) | (scaled < lo)].flat[0] if arr.ndim else float(arr)
        qmin, qmax = q_range(frac_bits, bits)
        raise ValueError(
            f"to_q: {bad!r} does not fit {bits}-bit Q with {frac_bits} fraction bits "
            f"(range [{qmin}, {qmax}]); pass saturate=True to clip"
        )
    out = np.clip(scaled, lo, hi).astype(dtype)
    return out[()] if out.ndim == 0 else out


def from_q(q, frac_bits: int):
    """Q-format integer(s) -> real value(s) (float64): q * 2**-frac_bits."""
    if not isinstance(frac_bits, (int, np.integer)) or not 0 <= frac_bits <= 62:
        raise ValueError(f"from_q: frac_bits must be an integer in [0, 62], got {frac_bits!r}")
    arr = np.asarray(q)
    if arr.dtype.kind not in "iu":
        raise ValueError(f"from_q: expected integers, got dtype {arr.dtype}")
    out = arr.astype(np.float64) / 2.0 ** frac_bits
    return float(out) if out.ndim == 0 else out


def to_angle16(rad):
    """Angle(s) [rad] -> angle16 (int16, pi/32768 rad per LSB), wrapped into [-pi, pi)."""
    arr = np.asarray(rad, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"to_angle16: angle {rad!r} is not finite")
    counts = np.floor(arr * (32768.0 / np.pi) + 0.5).astype(np.int64)
    out = (((counts + 32768) & 0xFFFF) - 32768).astype(np.int16)
    return out[()] if out.ndim == 0 else out


def from_angle16(a):
    """angle16 integer(s) -> angle(s) [rad], in [-pi, pi)."""
    arr = np.asarray(a)
    if arr.dtype.kind not in "iu":
        raise ValueError(f"from_angle16: expected integers, got dtype {arr.dtype}")
    wrapped = ((arr.astype(np.int64) + 32768) & 0xFFFF) - 32768
    out = wrapped * (np.pi / 32768.0)
    return float(out) if out.ndim == 0 else out


def _check_format(frac_bits, bits) -> None:
    if bits not in (16, 32):
        raise ValueError(f"Q format: bits must be 16 or 32, got {bits!r}")
    if not isinstance(frac_bits, (int, np.integer)) or not 0 <= frac_bits <= bits - 1:
        raise ValueError(f"Q format: frac_bits must be an integer in [0, {bits - 1}], got {frac_bits!r}")
