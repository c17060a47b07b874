"""Tests of firmware/fixed.py: bit-exact against a plain-Python integer reference.

Each primitive runs inside an njit loop over 100,000+ random operands (full range, small
magnitudes, and shift amounts beyond the width); the reference computes the exact result
with Python ints, rounds half up, saturates, and flags the clipped cases, which must be
exactly the ones the overflow counter counted (one counter per element). Edge cases,
rounding ties, the Python-side conversions and the accuracy of sin/cos/atan2 follow.
"""
import math

import numpy as np
import pytest
from numba import njit

from firmware import fixed as fx

N = 100_000
LIMITS = {16: (-(1 << 15), (1 << 15) - 1), 32: (-(1 << 31), (1 << 31) - 1)}


# ---------------------------------------------------------------- Python reference


def ref_round_shift(p: int, s: int) -> int:
    """floor(p / 2**s + 1/2): the textbook add-half-then-shift, exact on Python ints."""
    if s <= 0:
        return p
    return (p + (1 << (s - 1))) >> s


def ref_sat(v: int, bits: int) -> tuple[int, int]:
    lo, hi = LIMITS[bits]
    if v > hi:
        return hi, 1
    if v < lo:
        return lo, 1
    return v, 0


def ref_div(num: int, den: int, frac: int, bits: int) -> tuple[int, int]:
    lo, hi = LIMITS[bits]
    if den == 0:
        return (hi if num > 0 else lo if num < 0 else 0), 1
    n, d = num << frac, den
    if d < 0:
        n, d = -n, -d
    return ref_sat((2 * n + d) // (2 * d), bits)  # floor(n/d + 1/2)


def ref_sqrt(x: int, shift: int, bits: int) -> tuple[int, int]:
    if x < 0:
        return 0, 1
    n = x << shift
    return ref_sat((math.isqrt(4 * n) + 1) // 2, bits)  # floor(sqrt(n) + 1/2)


def reference(fn, *columns, bits):
    """Apply a reference op elementwise over numpy columns -> (values, clipped flags)."""
    vals, flags = [], []
    for args in zip(*(c.tolist() for c in columns)):
        v, f = fn(*args)
        vals.append(v)
        flags.append(f)
    return np.array(vals, dtype=np.int64), np.array(flags, dtype=np.int64)


# ---------------------------------------------------------------- njit drivers


@njit(cache=True)
def run_binary(op_id, a, b, out, ovf):
    for i in range(a.shape[0]):
        if op_id == 0:
            out[i] = fx.add16(a[i], b[i], ovf, i)
        elif op_id == 1:
            out[i] = fx.sub16(a[i], b[i], ovf, i)
        elif op_id == 2:
            out[i] = fx.add32(a[i], b[i], ovf, i)
        else:
            out[i] = fx.sub32(a[i], b[i], ovf, i)


@njit(cache=True)
def run_shifted(op_id, a, b, s, out, ovf):
    for i in range(a.shape[0]):
        if op_id == 0:
            out[i] = fx.mul16(a[i], b[i], s[i], ovf, i)
        elif op_id == 1:
            out[i] = fx.mul32(a[i], b[i], s[i], ovf, i)
        elif op_id == 2:
            out[i] = fx.div16(a[i], b[i], s[i], ovf, i)
        else:
            out[i] = fx.div32(a[i], b[i], s[i], ovf, i)


@njit(cache=True)
def run_shift(op_id, a, n, out, ovf):
    for i in range(a.shape[0]):
        if op_id == 0:
            out[i] = fx.shl16(a[i], n[i], ovf, i)
        elif op_id == 1:
            out[i] = fx.shl32(a[i], n[i], ovf, i)
        elif op_id == 2:
            out[i] = fx.shr16(a[i], n[i])
        elif op_id == 3:
            out[i] = fx.shr32(a[i], n[i])
        elif op_id == 4:
            out[i] = fx.sqrt16(a[i], n[i], ovf, i)
        else:
            out[i] = fx.sqrt32(a[i], n[i], ovf, i)


@njit(cache=True)
def run_unary(op_id, a, out, ovf):
    for i in range(a.shape[0]):
        if op_id == 0:
            out[i] = fx.neg16(a[i], ovf, i)
        elif op_id == 1:
            out[i] = fx.neg32(a[i], ovf, i)
        elif op_id == 2:
            out[i] = fx.abs16(a[i], ovf, i)
        elif op_id == 3:
            out[i] = fx.abs32(a[i], ovf, i)
        elif op_id == 4:
            out[i] = fx.sat16(a[i], ovf, i)
        else:
            out[i] = fx.sat32(a[i], ovf, i)


@njit(cache=True)
def run_rescale(bits, a, frac_from, frac_to, out, ovf):
    for i in range(a.shape[0]):
        if bits == 16:
            out[i] = fx.rescale16(a[i], frac_from[i], frac_to[i], ovf, i)
        else:
            out[i] = fx.rescale32(a[i], frac_from[i], frac_to[i], ovf, i)


@njit(cache=True)
def run_angles(a, s, c, cs_s, cs_c):
    for i in range(a.shape[0]):
        s[i] = fx.sin16(a[i])
        c[i] = fx.cos16(a[i])
        cs_s[i], cs_c[i] = fx.sincos16(a[i])


@njit(cache=True)
def run_atan2(y, x, out):
    for i in range(y.shape[0]):
        out[i] = fx.atan2_16(y[i], x[i])


# ---------------------------------------------------------------- operands


def operands(rng, bits, n=N, dtype=None):
    """Half full-range, half of random magnitude (so small values and ties occur)."""
    lo, hi = LIMITS[bits]
    v = rng.integers(lo, hi + 1, n, dtype=np.int64)
    small = rng.integers(0, bits, n)
    v[n // 2:] >>= small[n // 2:]
    v[:8] = [lo, hi, 0, -1, 1, lo + 1, hi - 1, lo]
    return v.astype(dtype or (np.int16 if bits == 16 else np.int32))


def check(out, ovf, ref_vals, ref_flags):
    bad = np.flatnonzero(out.astype(np.int64) != ref_vals)
    assert bad.size == 0, f"{bad.size} mismatches, first at {bad[0]}: got {out[bad[0]]}, want {ref_vals[bad[0]]}"
    wrong = np.flatnonzero(ovf != ref_flags)
    assert wrong.size == 0, f"overflow counter wrong at {wrong.size} elements, first {wrong[0]}"


# ---------------------------------------------------------------- bit-exact, random


@pytest.mark.parametrize("op_id,bits,ref", [
    (0, 16, lambda a, b: ref_sat(a + b, 16)),
    (1, 16, lambda a, b: ref_sat(a - b, 16)),
    (2, 32, lambda a, b: ref_sat(a + b, 32)),
    (3, 32, lambda a, b: ref_sat(a - b, 32)),
], ids=["add16", "sub16", "add32", "sub32"])
def test_add_sub_bit_exact(op_id, bits, ref):
    rng = np.random.default_rng(10 + op_id)
    a, b = operands(rng, bits), operands(rng, bits)
    out, ovf = np.zeros(N, np.int64), np.zeros(N, np.int64)
    run_binary(op_id, a, b, out, ovf)
    vals, flags = reference(ref, a, b, bits=bits)
    check(out, ovf, vals, flags)
    assert 0.1 * N < flags.sum() < 0.5 * N  # both clipping and exact cases were exercised


@pytest.mark.parametrize("op_id,bits,max_shift", [(0, 16, 40), (1, 32, 70)], ids=["mul16", "mul32"])
def test_mul_bit_exact(op_id, bits, max_shift):
    rng = np.random.default_rng(20 + op_id)
    a, b = operands(rng, bits), operands(rng, bits)
    s = rng.integers(0, max_shift + 1, N).astype(np.int64)
    s[: N // 2] = bits - 1  # the common Q15 x Q15 -> Q15 / Q31 x Q31 -> Q31 case
    out, ovf = np.zeros(N, np.int64), np.zeros(N, np.int64)
    run_shifted(op_id, a, b, s, out, ovf)
    vals, flags = reference(lambda x, y, k: ref_sat(ref_round_shift(x * y, k), bits), a, b, s, bits=bits)
    check(out, ovf, vals, flags)
    assert flags.sum() > 1000


@pytest.mark.parametrize("op_id,bits", [(2, 16), (3, 32)], ids=["div16", "div32"])
def test_div_bit_exact(op_id, bits):
    rng = np.random.default_rng(30 + op_id)
    num, den = operands(rng, bits), operands(rng, bits)
    den[::97] = 0  # division by zero saturates and counts
    frac = rng.integers(0, 32, N).astype(np.int64)
    out, ovf = np.zeros(N, np.int64), np.zeros(N, np.int64)
    run_shifted(op_id, num, den, frac, out, ovf)
    vals, flags = reference(lambda n, d, f: ref_div(n, d, f, bits), num, den, frac, bits=bits)
    check(out, ovf, vals, flags)


@pytest.mark.parametrize("op_id,bits,max_n", [(0, 16, 20), (1, 32, 40)], ids=["shl16", "shl32"])
def test_shift_left_bit_exact(op_id, bits, max_n):
    rng = np.random.default_rng(40 + op_id)
    a = operands(rng, bits)
    n = rng.integers(0, max_n + 1, N).astype(np.int64)
    out, ovf = np.zeros(N, np.int64), np.zeros(N, np.int64)
    run_shift(op_id, a, n, out, ovf)
    vals, flags = reference(lambda x, k: ref_sat(x << k, bits), a, n, bits=bits)
    check(out, ovf, vals, flags)


@pytest.mark.parametrize("op_id,bits,max_n", [(2, 16, 20), (3, 32, 40)], ids=["shr16", "shr32"])
def test_shift_right_bit_exact(op_id, bits, max_n):
    rng = np.random.default_rng(50 + op_id)
    a = operands(rng, bits)
    n = rng.integers(0, max_n + 1, N).astype(np.int64)
    out, ovf = np.zeros(N, np.int64), np.zeros(N, np.int64)
    run_shift(op_id, a, n, out, ovf)
    vals, flags = reference(lambda x, k: (ref_round_shift(x, k), 0), a, n, bits=bits)
    check(out, ovf, vals, flags)


@pytest.mark.parametrize("op_id,bits", [(4, 16), (5, 32)], ids=["sqrt16", "sqrt32"])
def test_sqrt_bit_exact(op_id, bits):
    rng = np.random.default_rng(60 + op_id)
    x = rng.integers(0, 1 << 62, N, dtype=np.int64) >> rng.integers(0, 62, N)
    x[::101] *= -1  # negative: 0, counted
    shift = rng.integers(0, 63, N).astype(np.int64)
    shift[: N // 2] = rng.integers(0, 2 * bits, N // 2)
    x[: N // 2] >>= shift[: N // 2]  # keep half of the cases below saturation
    out, ovf = np.zeros(N, np.int64), np.zeros(N, np.int64)
    run_shift(op_id, x, shift, out, ovf)
    vals, flags = reference(lambda v, k: ref_sqrt(v, k, bits), x, shift, bits=bits)
    check(out, ovf, vals, flags)
    assert 0.2 * N < (flags == 0).sum()


@pytest.mark.parametrize("op_id,bits,ref", [
    (0, 16, lambda a: ref_sat(-a, 16)),
    (1, 32, lambda a: ref_sat(-a, 32)),
    (2, 16, lambda a: ref_sat(abs(a), 16)),
    (3, 32, lambda a: ref_sat(abs(a), 32)),
], ids=["neg16", "neg32", "abs16", "abs32"])
def test_neg_abs_bit_exact(op_id, bits, ref):
    rng = np.random.default_rng(70 + op_id)
    a = operands(rng, bits)
    a[::1000] = LIMITS[bits][0]  # the one input that clips
    out, ovf = np.zeros(N, np.int64), np.zeros(N, np.int64)
    run_unary(op_id, a, out, ovf)
    vals, flags = reference(ref, a, bits=bits)
    check(out, ovf, vals, flags)
    assert flags.sum() == np.count_nonzero(a == LIMITS[bits][0])


@pytest.mark.parametrize("op_id,bits", [(4, 16), (5, 32)], ids=["sat16", "sat32"])
def test_sat_bit_exact(op_id, bits):
    rng = np.random.default_rng(80 + op_id)
    a = rng.integers(-(1 << 62), 1 << 62, N, dtype=np.int64) >> rng.integers(0, 63, N)
    out, ovf = np.zeros(N, np.int64), np.zeros(N, np.int64)
    run_unary(op_id, a, out, ovf)
    vals, flags = reference(lambda v: ref_sat(v, bits), a, bits=bits)
    check(out, ovf, vals, flags)


@pytest.mark.parametrize("bits", [16, 32])
def test_rescale_bit_exact(bits):
    rng = np.random.default_rng(90 + bits)
    a = rng.integers(-(1 << 62), 1 << 62, N, dtype=np.int64) >> rng.integers(0, 63, N)
    frac_from = rng.integers(0, 40, N).astype(np.int64)
    frac_to = rng.integers(0, 40, N).astype(np.int64)

    def ref(v, f_from, f_to):
        d = f_to - f_from
        return ref_sat(v << d if d >= 0 else ref_round_shift(v, -d), bits)

    out, ovf = np.zeros(N, np.int64), np.zeros(N, np.int64)
    run_rescale(bits, a, frac_from, frac_to, out, ovf)
    vals, flags = reference(ref, a, frac_from, frac_to, bits=bits)
    check(out, ovf, vals, flags)
    assert 0.1 * N < flags.sum() < 0.9 * N


# ---------------------------------------------------------------- edge cases


def test_most_negative_times_most_negative_saturates_and_counts():
    ovf = np.zeros(2, np.int64)
    assert fx.mul16(-32768, -32768, 15, ovf, 0) == 32767
    assert fx.mul32(-(1 << 31), -(1 << 31), 31, ovf, 1) == (1 << 31) - 1
    assert ovf.tolist() == [1, 1]
    # the exact product 2**62 at the largest shifts: 1, then the tie 0.5 -> 1, then 0.25 -> 0
    assert [fx.mul32(-(1 << 31), -(1 << 31), s, ovf, 1) for s in (62, 63, 64, 200)] == [1, 1, 0, 0]
    assert fx.mul16(-32768, -32768, 30, ovf, 0) == 1
    assert ovf.tolist() == [1, 1]


def test_overflow_both_ways_is_clipped_and_counted():
    ovf = np.zeros(1, np.int64)
    assert fx.add16(32767, 1, ovf, 0) == 32767
    assert fx.add16(-32768, -1, ovf, 0) == -32768
    assert fx.sub16(-32768, 1, ovf, 0) == -32768
    assert fx.sub16(32767, -1, ovf, 0) == 32767
    assert fx.add32((1 << 31) - 1, 1, ovf, 0) == (1 << 31) - 1
    assert fx.sub32(-(1 << 31), 1, ovf, 0) == -(1 << 31)
    assert fx.mul16(32767, -32768, 14, ovf, 0) == -32768
    assert ovf[0] == 7
    assert fx.add16(32766, 1, ovf, 0) == 32767 and fx.sub16(-32767, 1, ovf, 0) == -32768
    assert ovf[0] == 7  # reaching the limit exactly is no overflow


def test_negation_and_abs_of_most_negative():
    ovf = np.zeros(1, np.int64)
    assert fx.neg16(-32768, ovf, 0) == 32767 and fx.abs16(-32768, ovf, 0) == 32767
    assert fx.neg32(-(1 << 31), ovf, 0) == (1 << 31) - 1 and fx.abs32(-(1 << 31), ovf, 0) == (1 << 31) - 1
    assert ovf[0] == 4
    assert fx.neg16(32767, ovf, 0) == -32767 and fx.abs16(-32767, ovf, 0) == 32767
    assert ovf[0] == 4


def test_rounding_ties_go_up_for_both_signs():
    # right shifts: 0.5 -> 1, -0.5 -> 0, 1.5 -> 2, -1.5 -> -1, -2.5 -> -2
    assert [int(fx.shr16(v, 1)) for v in (1, -1, 3, -3, -5)] == [1, 0, 2, -1, -2]
    assert [int(fx.shr32(v, 2)) for v in (2, -2, 6, -6)] == [1, 0, 2, -1]
    ovf = np.zeros(1, np.int64)
    # products: 1*1/2 = 0.5 -> 1; -1*1/2 -> 0; Q15 0.5 * 2**-15 = 2**-16 -> 1 LSB
    assert fx.mul16(1, 1, 1, ovf, 0) == 1 and fx.mul16(-1, 1, 1, ovf, 0) == 0
    assert fx.mul16(16384, 1, 15, ovf, 0) == 1 and fx.mul16(-16384, 1, 15, ovf, 0) == 0
    assert fx.mul32(3, -1, 1, ovf, 0) == -1
    # quotients: 1/2 -> 1, -1/2 -> 0, 3/-2 = -1.5 -> -1
    assert fx.div16(1, 2, 0, ovf, 0) == 1 and fx.div16(-1, 2, 0, ovf, 0) == 0
    assert fx.div32(3, -2, 0, ovf, 0) == -1
    # rescale Q15 -> Q14 of 1 LSB: 0.5 -> 1, of -1: -0.5 -> 0
    assert fx.rescale16(1, 15, 14, ovf, 0) == 1 and fx.rescale16(-1, 15, 14, ovf, 0) == 0
    assert ovf[0] == 0


def test_shifts_by_zero_and_by_the_maximum():
    ovf = np.zeros(1, np.int64)
    for v in (-32768, -1, 0, 1, 32767):
        assert fx.shl16(v, 0, ovf, 0) == v and fx.shr16(v, 0) == v
        assert fx.mul16(v, 1, 0, ovf, 0) == v
    assert ovf[0] == 0
    assert fx.shl16(1, 14, ovf, 0) == 16384 and fx.shl16(-1, 15, ovf, 0) == -32768
    assert ovf[0] == 0
    assert fx.shl16(1, 15, ovf, 0) == 32767 and fx.shl16(-1, 16, ovf, 0) == -32768
    assert fx.shl32(1, 31, ovf, 0) == (1 << 31) - 1 and fx.shl32(-1, 200, ovf, 0) == -(1 << 31)
    assert ovf[0] == 4
    assert fx.shl16(0, 200, ovf, 0) == 0 and ovf[0] == 4  # zero never overflows
    assert fx.shr16(-32768, 15) == -1 and fx.shr16(-32768, 16) == 0 and fx.shr16(16384, 15) == 1
    assert fx.shr32(-(1 << 31), 31) == -1 and fx.shr32(1 << 30, 31) == 1 and fx.shr32(-(1 << 31), 32) == 0
    assert fx.shr32((1 << 31) - 1, 500) == 0
    assert fx.shr16(5, -3) == 5  # a negative amount is taken as 0


def test_division_by_zero_and_square_root_of_negative_saturate_and_count():
    ovf = np.zeros(1, np.int64)
    assert fx.div16(5, 0, 15, ovf, 0) == 32767 and fx.div16(-5, 0, 15, ovf, 0) == -32768
    assert fx.div16(0, 0, 15, ovf, 0) == 0
    assert fx.sqrt16(-1, 0, ovf, 0) == 0
    assert ovf[0] == 4
    assert fx.div16(-32768, 32767, 15, ovf, 0) == -32768 and ovf[0] == 5  # -1.00003 clips
    assert fx.div16(16384, 32767, 15, ovf, 0) == 16385 and fx.div16(8192, 16384, 15, ovf, 0) == 16384
    assert fx.sqrt16(1 << 28, 2, ovf, 0) == 32767 and ovf[0] == 6  # sqrt(2**30) = 32768 clips
    assert fx.sqrt32(1 << 61, 0, ovf, 0) == 1518500250  # round(sqrt(2) * 2**30)
    assert fx.sqrt16(8192, 15, ovf, 0) == 16384  # sqrt(0.25) = 0.5 in Q15


def test_counter_index_selects_the_counter():
    ovf = np.zeros(3, np.int64)
    fx.add16(32767, 5, ovf, 2)
    fx.add16(32767, 5, ovf, 2)
    fx.neg32(-(1 << 31), ovf, 0)
    assert ovf.tolist() == [1, 0, 2]


# ---------------------------------------------------------------- sin, cos, atan2 accuracy

LSB_Q15 = 2.0 ** -15
LSB_ANGLE = math.pi / 32768.0


def test_sin_cos_within_one_lsb_over_every_angle():
    a = np.arange(-32768, 32768, dtype=np.int64)
    s, c = np.zeros(a.size, np.int16), np.zeros(a.size, np.int16)
    cs_s, cs_c = np.zeros(a.size, np.int16), np.zeros(a.size, np.int16)
    run_angles(a, s, c, cs_s, cs_c)
    theta = a * LSB_ANGLE
    err_s = np.abs(s * LSB_Q15 - np.sin(theta)) / LSB_Q15
    err_c = np.abs(c * LSB_Q15 - np.cos(theta)) / LSB_Q15
    assert err_s.max() <= 1.0 + 1e-9 and err_c.max() <= 1.0 + 1e-9
    # the 1-LSB error is only where Q15 cannot hold +1; elsewhere interpolation + rounding
    near_one = np.abs(np.sin(theta)) > 1 - 2 * LSB_Q15
    assert err_s[~near_one].max() < 0.7
    assert np.array_equal(cs_s, s) and np.array_equal(cs_c, c)
    assert fx.sin16(16384) == 32767 and fx.sin16(-16384) == -32768 and fx.sin16(0) == 0
    assert fx.cos16(0) == 32767 and fx.cos16(-32768) == -32768
    # any integer angle is taken modulo 2**16 (a wrapping uint16 or int32 counter)
    assert fx.sin16(8192 + 65536 * 7) == fx.sin16(8192) == 23170
    assert fx.sin16(-8192 - 65536) == -23170


def angle_error_lsb(got, y, x):
    d = got * LSB_ANGLE - np.arctan2(y.astype(np.float64), x.astype(np.float64))
    d = (d + np.pi) % (2 * np.pi) - np.pi  # -pi and +pi are the same angle
    return np.abs(d) / LSB_ANGLE


@pytest.mark.parametrize("bits", [16, 32])
def test_atan2_within_stated_accuracy(bits):
    rng = np.random.default_rng(100 + bits)
    y = operands(rng, bits, dtype=np.int64)
    x = operands(rng, bits, dtype=np.int64)
    out = np.zeros(N, np.int16)
    run_atan2(y, x, out)
    err = angle_error_lsb(out, y, x)
    assert err.max() <= 0.52, f"max atan2 error {err.max():.3f} LSB"
    # axes and diagonals exactly
    y_e = np.array([0, 1, 0, -1, 1, -1, 1, -1, 0, 0], np.int64)
    x_e = np.array([1, 0, -1, 0, 1, 1, -1, -1, 0, 5], np.int64)
    out_e = np.zeros(y_e.size, np.int16)
    run_atan2(y_e, x_e, out_e)
    assert out_e.tolist() == [0, 16384, -32768, -16384, 8192, -8192, 24576, -24576, 0, 0]


def test_atan2_of_small_vectors_and_of_sincos():
    # the angle of tiny integer vectors is exact to the same bound (no precision lost)
    y, x = np.meshgrid(np.arange(-20, 21, dtype=np.int64), np.arange(-20, 21, dtype=np.int64))
    y, x = y.ravel(), x.ravel()
    out = np.zeros(y.size, np.int16)
    run_atan2(y, x, out)
    keep = (x != 0) | (y != 0)
    assert angle_error_lsb(out[keep], y[keep], x[keep]).max() <= 0.52
    # atan2(sin, cos) returns the angle within 2 LSB (the Q15 sin/cos round by 1 LSB)
    a = np.arange(-32768, 32768, 7, dtype=np.int64)
    s, c = np.zeros(a.size, np.int16), np.zeros(a.size, np.int16)
    run_angles(a, s, c, s.copy(), c.copy())
    back = np.zeros(a.size, np.int16)
    run_atan2(s.astype(np.int64), c.astype(np.int64), back)
    diff = ((back.astype(np.int64) - a + 32768) & 0xFFFF) - 32768
    assert np.abs(diff).max() <= 2


# ---------------------------------------------------------------- Python-side conversions


def test_to_q_rounds_half_up_and_checks_range():
    assert fx.to_q(0.5, 15) == 16384 and fx.to_q(-1.0, 15) == -32768
    assert fx.to_q(2.0 ** -16, 15) == 1 and fx.to_q(-(2.0 ** -16), 15) == 0  # ties
    assert fx.to_q(1.0, 15, saturate=True) == 32767
    assert fx.to_q(-3.5, 12).dtype == np.int16 and fx.to_q(-3.5, 12) == -14336
    arr = fx.to_q([0.25, -0.75, 1000.5], 16, bits=32)
    assert arr.dtype == np.int32 and arr.tolist() == [16384, -49152, 65568768]
    with pytest.raises(ValueError, match=r"1\.0 does not fit 16-bit Q with 15 fraction bits"):
        fx.to_q(1.0, 15)
    with pytest.raises(ValueError, match="does not fit"):
        fx.to_q([0.1, 9.0], 12)
    with pytest.raises(ValueError, match="not finite"):
        fx.to_q(float("nan"), 15)
    with pytest.raises(ValueError, match="bits must be 16 or 32"):
        fx.to_q(0.1, 7, bits=8)
    with pytest.raises(ValueError, match="frac_bits must be an integer in"):
        fx.to_q(0.1, 16)


def test_round_trip_and_ranges():
    rng = np.random.default_rng(7)
    x = rng.uniform(-8, 8 - 2 ** -12, 10_000)
    assert np.abs(fx.from_q(fx.to_q(x, 12), 12) - x).max() <= 2.0 ** -13
    assert fx.q_range(15) == (-1.0, 1 - 2 ** -15)
    assert fx.q_range(15, 32) == (-65536.0, 65536 - 2 ** -15)
    assert fx.from_q(np.int16(-32768), 15) == -1.0
    with pytest.raises(ValueError, match="expected integers"):
        fx.from_q(0.5, 15)
    assert fx.to_angle16(math.pi) == -32768 and fx.to_angle16(-math.pi / 2) == -16384
    assert fx.to_angle16(2 * math.pi + 0.5) == fx.to_angle16(0.5)
    assert abs(fx.from_angle16(fx.to_angle16(1.0)) - 1.0) <= LSB_ANGLE / 2
