"""The SynRM ISRs compile to the arithmetic they declare (firmware/purity.py).

float32 firmware `synrm-liu`: no double-precision operation (LLVM IR and x86 assembly) and
no allocation in any ISR, every branch included (slope method, bang-bang, delay
compensation, nonlinear/PI/P controllers are branches of the same compiled code).
Fixed-point firmware `synrm-liu-fixed`: no floating-point operation at all
(tests/test_synrm_fixed.py runs the same check through `check_isr`).
"""
import numba
import pytest

from firmware import purity
from firmware.synrm import FIRMWARE as FLOAT_FIRMWARE
from firmware.synrm.fixed_firmware import FIRMWARE as FIXED_FIRMWARE

BOARD = dict(adc_bits=12, adc_current_range=20.0, adc_vdc_range=500.0, encoder_lines=1024, pwm_period_counts=5000)


def signature(firmware):
    inputs, state, params, outputs, *_ = firmware.new_memory({}, BOARD)
    return tuple(numba.typeof(a) for a in (inputs, state, params, outputs))


@pytest.mark.parametrize("spec", FLOAT_FIRMWARE.isrs, ids=lambda s: s.name)
def test_float32_isrs_have_no_double_precision_operations(spec):
    sig = signature(FLOAT_FIRMWARE)
    assert spec.arithmetic == "float32"
    purity.assert_float32_pure(spec.dispatcher, sig)
    purity.assert_no_allocation(spec.dispatcher, sig)
    # the check looked at real single-precision code, not at an empty function
    assert len(purity.float_operations(spec.dispatcher, sig)) > 10


@pytest.mark.parametrize("spec", FIXED_FIRMWARE.isrs, ids=lambda s: s.name)
def test_fixed_point_isrs_have_no_floating_point_operation(spec):
    sig = signature(FIXED_FIRMWARE)
    assert spec.arithmetic == "fixed"
    purity.assert_integer_only(spec.dispatcher, sig)
    purity.assert_no_allocation(spec.dispatcher, sig)
