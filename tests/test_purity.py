"""Tests of firmware/purity.py: the compiled-code checks catch what they must, and only that.

ISR-shaped functions (fn(inputs, state, params, outputs) on (1,) record arrays, the
board's INPUTS/OUTPUTS dtypes) are defined here: a float32 PI current controller with
saturation, sin/cos and sqrt that must pass; variants that promote to float64, allocate,
or run in object mode that must fail with a message naming the ISR and quoting the code;
a fixed-point controller on firmware/fixed.py that must be integer-only, and a variant
with one float that must not. The specs are built directly (not with @isr) so that these
deliberately bad ISRs never enter the firmware's registry.
"""
import math

import numba
import numpy as np
import pytest
from numba import njit

from firmware import fixed as fx
from firmware import purity
from firmware.board import new_inputs, new_outputs
from firmware.isr import IsrSpec

JIT = dict(cache=True, nogil=True, error_model="numpy")

STATE32 = np.dtype([("integ", np.float32), ("e_prev", np.float32), ("theta", np.float32),
                    ("i_d", np.float32), ("i_q", np.float32), ("mag", np.float32)])
PARAMS32 = np.dtype([("amps_per_code", np.float32), ("zero_code", np.float32), ("kp", np.float32),
                     ("ki_ts", np.float32), ("u_max", np.float32), ("inv_vdc", np.float32)])
PARAMS64 = np.dtype([(name, np.float64) for name in PARAMS32.names])  # a float64 calibration

STATE_Q = np.dtype([("integ", np.int32), ("theta", np.int16), ("mag", np.int16), ("ovf", np.int64, (6,))])
PARAMS_Q = np.dtype([("zero_code", np.int16), ("kp", np.int16), ("ki", np.int16), ("u_max", np.int32)])


def memory32(params_dtype=PARAMS32):
    params = np.zeros(1, params_dtype)
    params[0] = (0.01, 2048.0, 2.5, 0.05, 0.95, 1.0 / 300.0)
    return new_inputs(), np.zeros(1, STATE32), params, new_outputs()


def memory_q():
    params = np.zeros(1, PARAMS_Q)
    params[0] = (2048, fx.to_q(0.7, 15), fx.to_q(0.05, 15), fx.to_q(0.9, 30, bits=32))  # u: Q15 x Q15 = Q30
    return new_inputs(), np.zeros(1, STATE_Q), params, new_outputs()


# ---------------------------------------------------------------- float32 ISRs


@njit(**JIT)
def pi_current_isr(inputs, state, params, outputs):
    """A float32 current loop: Clarke/Park, PI with clamping anti-windup, duty out."""
    s, p = state[0], params[0]
    i_a = (np.float32(inputs[0].adc[0]) - p.zero_code) * p.amps_per_code
    i_b = (np.float32(inputs[0].adc[1]) - p.zero_code) * p.amps_per_code
    i_alpha = i_a
    i_beta = (i_a + np.float32(2.0) * i_b) * np.float32(1.0 / math.sqrt(3.0))
    s.theta = s.theta + np.float32(0.0314)
    if s.theta > np.float32(math.pi):
        s.theta -= np.float32(2.0 * math.pi)
    c, sn = np.cos(s.theta), np.sin(s.theta)
    s.i_d = c * i_alpha + sn * i_beta
    s.i_q = c * i_beta - sn * i_alpha
    s.mag = np.sqrt(s.i_d * s.i_d + s.i_q * s.i_q)
    e = np.float32(inputs[0].cmd_ref) * np.float32(1e-4) - s.i_q
    integ = s.integ + p.ki_ts * np.float32(0.5) * (e + s.e_prev)  # trapezoid
    u = p.kp * e + integ
    if u > p.u_max:
        u = p.u_max
    elif u < -p.u_max:
        u = -p.u_max
    else:
        s.integ = integ  # integrate only while unsaturated
    s.e_prev = e
    duty = np.float32(0.5) + np.float32(0.5) * u
    outputs[0].cmp[0] = np.int32(duty * np.float32(5000.0))
    outputs[0].status_torque = s.i_q


@njit(**JIT)
def pi_with_double_literal(inputs, state, params, outputs):
    """The same PI, but `* 0.5` is a float64 literal: numba computes the term in double."""
    s, p = state[0], params[0]
    e = np.float32(inputs[0].cmd_ref) * np.float32(1e-4) - s.i_q
    s.integ = s.integ + p.ki_ts * 0.5 * (e + s.e_prev)
    s.e_prev = e
    outputs[0].status_torque = p.kp * e + s.integ


@njit(**JIT)
def uses_math_sin(inputs, state, params, outputs):
    """math.sin on a float32: numba types it float32 (llvm.sin.f32)."""
    state[0].theta = state[0].theta + np.float32(0.001)
    outputs[0].status_torque = math.sin(state[0].theta) * params[0].kp


@njit(**JIT)
def uses_cbrt(inputs, state, params, outputs):
    """np.cbrt on a float32: numba computes it through pow in double."""
    outputs[0].status_torque = np.cbrt(state[0].i_q - params[0].kp)


@njit(**JIT)
def divides_by_int_literal(inputs, state, params, outputs):
    """float32 / 3 (an int64 literal) is a float64 division in numba.

    A lone `x / 3` is narrowed back to float32 by LLVM (one double op on float operands
    rounds the same as the float op), so the check rightly passes it; a chain keeps the
    double intermediate, as here.
    """
    s, p = state[0], params[0]
    outputs[0].status_torque = (s.i_q - p.kp) / 3 + s.i_d * p.ki_ts


@njit(**JIT)
def allocates_float64_array(inputs, state, params, outputs):
    """A scratch array made in the ISR: a heap allocation (and float64 by default)."""
    buf = np.zeros(3)
    buf[0] = state[0].i_q
    outputs[0].status_torque = np.float32(buf[0] + buf[1]) * params[0].kp


def float32_spec(dispatcher, name):
    return IsrSpec(name, 100e-6, 20e-6, "float32", dispatcher)


def test_float32_pi_controller_is_pure_and_does_not_allocate():
    args = memory32()
    purity.check_isr(float32_spec(pi_current_isr, "test.pi_current"), *args)
    assert purity.float64_operations(pi_current_isr) == []
    assert purity.allocations(pi_current_isr) == []
    assert purity.object_mode_signatures(pi_current_isr) == []
    # it does the work it claims: float32 sin/cos/sqrt in its own function's IR
    ops = purity.float_operations(pi_current_isr)
    for needle in ("llvm.sin.f32", "llvm.cos.f32", "llvm.sqrt.f32", "fmul float"):
        assert any(needle in line for line in ops), needle
    # and it runs: a 0.3 A step at zero current integrates until the output saturates at
    # u_max = 0.95, then holds the integrator at u_max - kp*e = 0.95 - 2.5*0.3 = 0.2
    args[0]["adc"][0] = (2048, 2048, 2048, 2048)
    args[0]["cmd_ref"] = 3000
    for _ in range(50):
        pi_current_isr(*args)
    assert abs(args[3]["cmp"][0, 0] - 5000 * (0.5 + 0.5 * 0.95)) <= 1
    assert 0.2 - 0.05 * 0.3 < args[1]["integ"][0] <= 0.2 + 1e-6


@pytest.mark.parametrize("fn,needle", [
    (pi_with_double_literal, "fmul double"),
    (uses_cbrt, "llvm.pow.f64"),
    (divides_by_int_literal, "fdiv double"),
], ids=["float32*0.5", "np.cbrt", "float32/3"])
def test_float64_promotion_is_caught_with_a_clear_message(fn, needle):
    name = f"test.{fn.__name__}"
    with pytest.raises(AssertionError) as info:
        purity.check_isr(float32_spec(fn, name), *memory32())
    msg = str(info.value)
    assert msg.startswith(f"ISR {name!r}: ") and "double-precision operation(s)" in msg
    assert "np.float32 constants" in msg
    assert needle in msg  # the offending IR line is quoted
    found = purity.float64_operations(fn)
    assert any(needle in line for line in found)
    assert any(line.split(": ", 1)[0].endswith(f"test_purity.{fn.__name__}") for line in found)
    assert any(" asm " in line and "sd" in line for line in found)  # the x86 view agrees


def test_math_sin_on_float32_stays_float32():
    purity.check_isr(float32_spec(uses_math_sin, "test.math_sin"), *memory32())
    assert any("llvm.sin.f32" in line for line in purity.float_operations(uses_math_sin))


def test_float64_params_are_caught():
    sig = tuple(numba.typeof(a) for a in memory32(PARAMS64))
    found = purity.float64_operations(uses_math_sin, signature=sig)
    assert any("load double" in line for line in found)
    with pytest.raises(AssertionError, match="double-precision"):
        purity.assert_float32_pure(uses_math_sin, signature=sig)
    purity.assert_float32_pure(uses_math_sin, signature=tuple(numba.typeof(a) for a in memory32()))


def test_allocation_is_caught():
    args = memory32()
    allocates_float64_array.compile(tuple(numba.typeof(a) for a in args))
    found = purity.allocations(allocates_float64_array)
    assert found and all("NRT_MemInfo_alloc" in line for line in found)
    with pytest.raises(AssertionError) as info:
        purity.assert_no_allocation(allocates_float64_array)
    msg = str(info.value)
    assert "'allocates_float64_array': 1 heap allocation(s)" in msg and "NRT_MemInfo_alloc" in msg
    with pytest.raises(AssertionError, match="heap allocation"):
        purity.check_isr(float32_spec(allocates_float64_array, "test.alloc"), *args)
    assert purity.float64_operations(allocates_float64_array)  # and the buffer is float64


def test_object_mode_is_caught():
    def python_isr(inputs, state, params, outputs):
        outputs["status_torque"][0] = state["i_q"][0]

    objmode = numba.jit(forceobj=True)(python_isr)
    args = memory32()
    objmode(*args)
    assert purity.object_mode_signatures(objmode)
    with pytest.raises(AssertionError, match="object mode"):
        purity.assert_float32_pure(objmode)
    with pytest.raises(AssertionError, match="object mode"):
        purity.assert_no_allocation(objmode)


def test_code_loaded_from_the_disk_cache_is_inspected():
    args = memory32()
    sig = tuple(numba.typeof(a) for a in args)
    pi_with_double_literal.compile(sig)  # writes the cache entry if it is not there yet
    reloaded = njit(**JIT)(pi_with_double_literal.py_func)
    reloaded.compile(sig)
    assert reloaded.overloads[sig].library._disable_inspection  # really came from the cache
    assert any("fmul double" in line for line in purity.float64_operations(reloaded))


# ---------------------------------------------------------------- fixed-point ISRs


@njit(**JIT)
def fixed_pi_isr(inputs, state, params, outputs):
    """A Q15 current loop on firmware.fixed: PI with saturation, angle, sin/cos, magnitude."""
    s, p = state[0], params[0]
    i_a = fx.shl16(fx.sub16(inputs[0].adc[0], p.zero_code, s.ovf, 0), 4, s.ovf, 0)  # 12 -> 16 bit
    i_b = fx.shl16(fx.sub16(inputs[0].adc[1], p.zero_code, s.ovf, 0), 4, s.ovf, 0)
    s.theta = fx.atan2_16(i_b, i_a)
    sn, cs = fx.sincos16(s.theta)
    i_d = fx.add16(fx.mul16(cs, i_a, 15, s.ovf, 1), fx.mul16(sn, i_b, 15, s.ovf, 1), s.ovf, 1)
    s.mag = fx.sqrt16(np.int64(i_a) * i_a + np.int64(i_b) * i_b, 0, s.ovf, 2)
    e = fx.sub16(fx.sat16(inputs[0].cmd_ref, s.ovf, 3), i_d, s.ovf, 3)
    integ = fx.add32(s.integ, fx.mul32(p.ki, e, 0, s.ovf, 4), s.ovf, 4)
    u = fx.add32(fx.mul32(p.kp, e, 0, s.ovf, 5), integ, s.ovf, 5)
    if u > p.u_max:
        u = p.u_max
    elif u < -p.u_max:
        u = -p.u_max
    else:
        s.integ = integ
    outputs[0].cmp[0] = fx.shr32(u, 15)


@njit(**JIT)
def fixed_with_a_float(inputs, state, params, outputs):
    """The fixed-point loop with one float32 gain multiply slipped in."""
    s, p = state[0], params[0]
    e = fx.sub16(inputs[0].adc[0], p.zero_code, s.ovf, 0)
    outputs[0].cmp[0] = np.int32(np.float32(e) * np.float32(0.7))


def fixed_spec(dispatcher, name):
    return IsrSpec(name, 100e-6, 20e-6, "fixed", dispatcher)


def test_fixed_point_isr_is_integer_only():
    args = memory_q()
    purity.check_isr(fixed_spec(fixed_pi_isr, "test.fixed_pi"), *args)
    assert purity.float_operations(fixed_pi_isr) == []
    # it runs and counts: a huge command saturates the reference (counter 3)
    args[0]["adc"][0] = (2048 + 100, 2048 - 50, 2048, 2048)
    args[0]["cmd_ref"] = 100_000
    for _ in range(20):
        fixed_pi_isr(*args)
    st = args[1][0]  # a record view: st["ovf"] is the counter array
    assert st["ovf"][3] == 20 and st["ovf"][0] == 0
    assert st["theta"] == fx.atan2_16(-800, 1600) and abs(st["mag"] - round(math.hypot(1600, 800))) <= 1
    assert args[3]["cmp"][0, 0] == round(0.9 * 32768)  # output clamped at u_max, in Q15
    held = int(st["integ"])
    assert held > 0
    fixed_pi_isr(*args)
    assert st["integ"] == held  # anti-windup: no integration while saturated


def test_a_float_in_a_fixed_point_isr_is_caught():
    with pytest.raises(AssertionError) as info:
        purity.check_isr(fixed_spec(fixed_with_a_float, "test.fixed_float"), *memory_q())
    msg = str(info.value)
    assert msg.startswith("ISR 'test.fixed_float': ") and "floating-point operation(s)" in msg
    assert "sitofp" in msg and "integer arithmetic only" in msg
    assert purity.float64_operations(fixed_with_a_float) == []  # float32, yet not integer-only


def test_fixed_primitives_compile_to_integer_code():
    """Each primitive of firmware.fixed on its own: no float instruction, no allocation."""
    i16, i32, i64 = numba.int16, numba.int32, numba.int64
    arr = numba.int64[::1]
    binary16, binary32 = (i16, i16, arr, i64), (i32, i32, arr, i64)
    cases = [
        (fx.add16, binary16), (fx.sub16, binary16), (fx.add32, binary32), (fx.sub32, binary32),
        (fx.mul16, (i16, i16, i64, arr, i64)), (fx.mul32, (i32, i32, i64, arr, i64)),
        (fx.div16, (i16, i16, i64, arr, i64)), (fx.div32, (i32, i32, i64, arr, i64)),
        (fx.sqrt16, (i64, i64, arr, i64)), (fx.sqrt32, (i64, i64, arr, i64)),
        (fx.shl16, (i16, i64, arr, i64)), (fx.shl32, (i32, i64, arr, i64)),
        (fx.shr16, (i16, i64)), (fx.shr32, (i32, i64)),
        (fx.rescale16, (i32, i64, i64, arr, i64)), (fx.rescale32, (i64, i64, i64, arr, i64)),
        (fx.neg16, (i16, arr, i64)), (fx.neg32, (i32, arr, i64)),
        (fx.abs16, (i16, arr, i64)), (fx.abs32, (i32, arr, i64)),
        (fx.sat16, (i64, arr, i64)), (fx.sat32, (i64, arr, i64)),
        (fx.sin16, (i64,)), (fx.cos16, (i16,)), (fx.sincos16, (i16,)), (fx.atan2_16, (i32, i32)),
    ]
    for fn, sig in cases:
        purity.assert_integer_only(fn, signature=sig)
        purity.assert_no_allocation(fn, signature=sig)


# ---------------------------------------------------------------- the checker itself


def test_call_graph_follows_callees_and_skips_boilerplate():
    ir = "\n".join([
        "define i32 @_ZN5tests3isrB2v1E(ptr %a) {",
        "entry:",
        "  %r = call i32 @_ZN5tests6helperB2v1E(ptr %a)",
        "  call void @NRT_decref(ptr %a)",
        "  ret i32 0",
        "}",
        "define i32 @_ZN5tests6helperB2v1E(ptr %a) {",
        "  %x = load float, ptr %a",
        "  %y = fpext float %x to double   ; the promotion",
        "  %m = call ptr @NRT_MemInfo_alloc_aligned(i64 24, i32 32)",
        "  ret i32 0",
        "}",
        "define ptr @_ZN7cpython5tests3isrB2v1E(ptr %a) {",
        "  %z = fadd double 1.0, 2.0",
        "  %q = call i32 @_ZN5tests3isrB2v1E(ptr %a)",
        "  ret ptr null",
        "}",
        "define i32 @_ZN5tests6unusedB2v1E(ptr %a) {",
        "  %z = fmul double 1.0, 2.0",
        "  ret i32 0",
        "}",
    ])
    c = purity._Compiled((), "_ZN5tests3isrB2v1E", ir, None, False)
    assert purity._ir_matches(c, purity._IR_FLOAT64) == ["tests.helper: %y = fpext float %x to double"]
    assert purity._ir_matches(c, purity._IR_ALLOC) == [
        "tests.helper: %m = call ptr @NRT_MemInfo_alloc_aligned(i64 24, i32 32)"]
    assert len(purity._ir_matches(c, purity._IR_FLOAT_ANY)) == 2


def test_bad_arguments_give_clear_errors():
    with pytest.raises(ValueError, match="is not a numba dispatcher"):
        purity.float64_operations(lambda x: x)

    @njit
    def never_called(x):
        return x

    with pytest.raises(ValueError, match="nothing compiled yet"):
        purity.assert_float32_pure(never_called)
    spec = float32_spec(pi_current_isr, "test.pi_current")
    inputs, state, params, outputs = memory32()
    with pytest.raises(ValueError, match=r"'test.pi_current': state must be a \(1,\) numpy record array"):
        purity.check_isr(spec, inputs, np.zeros(2, STATE32), params, outputs)
    with pytest.raises(ValueError, match="params must be"):
        purity.check_isr(spec, inputs, state, np.zeros(1, np.float32), outputs)
    with pytest.raises(ValueError, match="expected an IsrSpec"):
        purity.check_isr(pi_current_isr, inputs, state, params, outputs)
