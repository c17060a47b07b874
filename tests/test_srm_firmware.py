"""Unit tests of the SRM PI2D firmware (firmware/srm): torque sharing, reference currents,
hysteresis, the dirty-derivative discretisation, integer angles over a long run, input
saturation, bad configuration, float32 purity and the host cost per ISR call.

These drive the ISRs directly with register values, without a plant; the closed-loop
behaviour is in tests/test_srm_closed_loop.py.
"""
import math

import numpy as np
import pytest
from numba import njit

from firmware import purity
from firmware.clock import monotonic_ns
from firmware.srm import FIRMWARE, current_isr, speed_isr
from firmware.srm.memory import DEFAULTS, make_params
from firmware.srm.sharing import inductance, phase_angle, share

BOARD = dict(adc_bits=12, adc_current_range=20.0, adc_vdc_range=1000.0,
             encoder_lines=4096, pwm_period_counts=5000)
CPR = 4 * BOARD["encoder_lines"]
N_R, L0, L1, J = 8, 0.030, 0.020, 0.001
VDC_CODE = 2458  # 600 V with 1000 V full scale on 4096 codes
ZERO_CURRENT_CODE = 2048


def memory(**cfg):
    return FIRMWARE.new_memory(cfg, BOARD)


def k_phase(theta, j):
    """K_j(theta) [H/rad] of the plant's linear model (3), float64."""
    return N_R * L1 * math.sin(N_R * theta - j * 2.0 * math.pi / 3.0)


# --- torque sharing -------------------------------------------------------------------

def test_sharing_functions_sum_to_one_and_follow_the_sign_of_K():
    for sign in (1, -1):
        for phi in np.linspace(0.0, 2.0 * np.pi, 3001, endpoint=False, dtype=np.float32):
            total = 0.0
            for j in range(3):
                q = phase_angle(phi, j)
                m, _ = share(q, sign)
                _, k, _ = inductance(q, np.float32(L0), np.float32(L1), np.float32(N_R))
                assert 0.0 <= m <= 1.0
                if m > 0.0:
                    assert k * sign >= 0.0, f"phase {j} shares torque where K has the wrong sign"
                total += m
            assert total == pytest.approx(1.0, abs=1e-5), (sign, phi)


def test_sharing_derivative_matches_finite_difference():
    h = 1e-3
    for sign in (1, -1):
        for q in np.linspace(0.01, 2 * np.pi - 0.01, 400):
            m_hi, _ = share(np.float32(q + h), sign)
            m_lo, _ = share(np.float32(q - h), sign)
            _, dm = share(np.float32(q), sign)
            assert dm == pytest.approx((m_hi - m_lo) / (2 * h), abs=2e-2)


def run_current_isr_at(count, t_d, td_sign=1, adc_currents=(ZERO_CURRENT_CODE,) * 3, **cfg):
    inputs, state, params, outputs, *_ = memory(**cfg)
    inputs[0]["enc_count"] = count
    inputs[0]["adc"] = list(adc_currents) + [VDC_CODE]
    inputs[0]["sample_ok"] = 1
    inputs[0]["cmd_enable"] = 1
    state[0]["enabled"] = 1
    state[0]["t_d"] = t_d
    state[0]["td_sign"] = td_sign
    current_isr(inputs, state, params, outputs)
    return state, outputs


@pytest.mark.parametrize("t_d", [800.0, -800.0])
def test_reference_currents_produce_the_demanded_torque(t_d):
    """sum 0.5 K_j i*_j^2 = J T_d (eqs 6, 7, 9) at every count of a rotor pole pitch."""
    worst = 0.0
    for count in range(0, CPR // N_R, 3):
        state, _ = run_current_isr_at(count, t_d, td_sign=1 if t_d > 0 else -1)
        theta = count * 2.0 * math.pi / CPR
        i_ref = state[0]["i_ref"].astype(np.float64)
        assert np.all(i_ref >= 0.0), "i* is the positive root"
        torque = sum(0.5 * k_phase(theta, j) * i_ref[j] ** 2 for j in range(3))
        worst = max(worst, abs(torque - J * t_d))
    assert worst < 1e-4 * abs(J * t_d)


def test_sign_hysteresis_keeps_the_phase_set_inside_the_band():
    count = 100  # a position where both half periods have conducting phases
    h = DEFAULTS["td_hysteresis"]
    state, _ = run_current_isr_at(count, -0.5 * h, td_sign=1)
    assert state[0]["td_sign"] == 1 and np.all(state[0]["i_ref"] == 0.0)
    state, _ = run_current_isr_at(count, -1.5 * h, td_sign=1)
    assert state[0]["td_sign"] == -1 and np.any(state[0]["i_ref"] > 0.0)
    state, _ = run_current_isr_at(count, 0.5 * h, td_sign=-1)
    assert state[0]["td_sign"] == -1 and np.all(state[0]["i_ref"] == 0.0)


def test_input_saturation_at_delta():
    """A large demand is clipped at +-delta: compare values stay within d = 1/2 +- delta/(2 Vdc)."""
    code_5a = ZERO_CURRENT_CODE + round(5.0 / (40.0 / 4096))
    state, outputs = run_current_isr_at(100, 3000.0, adc_currents=(code_5a, code_5a, code_5a),
                                        delta=100.0, predict_current=0)
    vdc = VDC_CODE * 1000.0 / 4096
    lo = 5000 * (0.5 - 100.0 / (2 * vdc))
    hi = 5000 * (0.5 + 100.0 / (2 * vdc))
    u_ref = state[0]["u_ref"]
    assert np.max(np.abs(u_ref)) > 300.0, "the test needs a demand well beyond delta"
    assert np.all(np.abs(state[0]["u_out"]) <= 100.0 + 1e-3)
    assert np.all(outputs[0]["cmp"] >= math.floor(lo)) and np.all(outputs[0]["cmp"] <= math.ceil(hi))
    # without delta, the same demand reaches the bus voltage
    state, outputs = run_current_isr_at(100, 3000.0, adc_currents=(code_5a, code_5a, code_5a),
                                        predict_current=0)
    assert np.max(np.abs(state[0]["u_out"])) > 300.0


# --- speed ISR: dirty derivative and integer angles -----------------------------------

@njit  # not cached: a cached driver would keep stale copies of the ISRs it inlines
def _spin(inputs, state, params, outputs, w_rotor, ref_raw, n_ms, out_vartheta, out_e):
    """Rotor at w_rotor [rad/s] (exact encoder counts), reference ref_raw: run both ISRs."""
    inp = inputs[0]
    inp.sample_ok = 1
    inp.cmd_enable = 1
    inp.adc[3] = 0  # no bus voltage: the bridge stays off, the ISRs still track angles
    for m in range(n_ms):
        for sub in range(10):
            k = m * 10 + sub
            theta = w_rotor * k * 1e-4
            inp.enc_count = np.int64(math.floor(theta * 16384.0 / (2.0 * math.pi))) & 0xFFFF
            inp.tick = k
            inp.cmd_fresh = 1 if sub == 0 else 0
            inp.cmd_ref = ref_raw
            current_isr(inputs, state, params, outputs)
            if sub == 0:
                speed_isr(inputs, state, params, outputs)
        out_vartheta[m] = state[0].vartheta
        out_e[m] = state[0].e_theta


def spin(w_rotor, w_ref, n_ms, **cfg):
    inputs, state, params, outputs, *_ = memory(**cfg)
    vt = np.zeros(n_ms, dtype=np.float64)
    e = np.zeros(n_ms, dtype=np.float64)
    _spin(inputs, state, params, outputs, float(w_rotor), round(w_ref / 1e-4), n_ms, vt, e)
    return vt, e


def test_dirty_derivative_has_the_continuous_gain_b_over_a_and_is_stable():
    """A rotor 50 rad/s faster than the reference: vartheta -> (b/a) * 50 rad/s.

    At a Ts = 2.58 forward Euler would diverge (|1 - a Ts| > 1) and a zero-order hold
    would settle at a Ts/(1 - exp(-a Ts)) = 2.79 times this value.
    """
    vt, e = spin(150.0, 100.0, 400)
    expected = DEFAULTS["b"] / DEFAULTS["a"] * 50.0
    assert np.mean(vt[200:]) == pytest.approx(expected, rel=2e-3)
    assert np.max(np.abs(vt)) < 1.05 * expected  # first-order response, no overshoot
    assert e[-1] == pytest.approx(50.0 * 0.399, rel=1e-3)  # e_theta ramps at 50 rad/s


def test_integer_angles_do_not_drift_over_a_long_run():
    """30 s at 100 rad/s (3000 rad, 119 wraps of the uint16 count): a rotor that follows
    theta* exactly keeps e_theta within the encoder's quantisation. A float32 theta*
    would have a resolution of 2.4e-4 rad at 3000 rad and lose whole counts per second."""
    vt, e = spin(100.0, 100.0, 30000)
    quantum = 2.0 * math.pi / 16384
    assert np.max(np.abs(e)) < 1.01 * quantum
    assert abs(np.mean(e[-1000:]) - np.mean(e[1000:2000])) < 0.1 * quantum


# --- configuration --------------------------------------------------------------------

@pytest.mark.parametrize("cfg, board, message", [
    ({"l1": 0.04}, {}, "firmware.l1"),
    ({"k_p": -1.0}, {}, "firmware.k_p"),
    ({"gate_kind": "bang"}, {}, "firmware.gate_kind"),
    ({"encoder_sign": 0}, {}, "firmware.encoder_sign"),
    ({"k_px": 0.0, "k_px_fraction": 0.0}, {}, "firmware.k_px"),
    ({"no_such_gain": 1.0}, {}, "no_such_gain"),
    ({}, {"enc_counts_per_rev": 3000}, "encoder_lines"),
])
def test_bad_configuration_is_refused_with_the_key_named(cfg, board, message):
    from firmware.board import board_values
    values = {**board_values(BOARD), **board}
    with pytest.raises(ValueError, match=message):
        make_params({**DEFAULTS, **cfg}, values)


# --- compiled code --------------------------------------------------------------------

def test_isrs_are_float32_pure_and_do_not_allocate():
    inputs, state, params, outputs, *_ = memory()
    for spec in FIRMWARE.isrs:
        assert spec.arithmetic == "float32"
        purity.check_isr(spec, inputs, state, params, outputs)


@njit  # not cached: a cached driver would keep stale copies of the ISRs it inlines
def _cost(inputs, state, params, outputs, n):
    """Mean host time [ns] per call of each ISR over n calls, inputs varying per call."""
    inp = inputs[0]
    inp.sample_ok = 1
    inp.cmd_enable = 1
    inp.cmd_ref = 1000000
    inp.adc[3] = 2458
    total_current = 0
    total_speed = 0
    for k in range(n):
        inp.enc_count = (k * 7) & 0xFFFF
        inp.adc[0] = 2048 + (k & 255)
        inp.adc[1] = 2048 + ((k >> 2) & 255)
        inp.adc[2] = 2048 + ((k >> 4) & 255)
        inp.tick = k
        inp.cmd_fresh = 1
        t0 = monotonic_ns()
        current_isr(inputs, state, params, outputs)
        t1 = monotonic_ns()
        speed_isr(inputs, state, params, outputs)
        t2 = monotonic_ns()
        total_current += t1 - t0
        total_speed += t2 - t1
    return total_current / n, total_speed / n


def test_host_cost_per_isr_call(capsys):
    """Benchmark: the mean host cost per call, reported; the assertion is loose (shared
    machine), the targets are 0.5 us (current ISR) and 0.2 us (speed ISR)."""
    inputs, state, params, outputs, *_ = memory()
    _cost(inputs, state, params, outputs, 1000)  # compile and warm up
    state[0]["enabled"] = 1
    best = (math.inf, math.inf)
    for _ in range(3):
        c, s = _cost(inputs, state, params, outputs, 200_000)
        best = (min(best[0], c), min(best[1], s))
    with capsys.disabled():
        print(f"\nSRM ISR host cost per call (incl. ~20 ns clock read): current {best[0]:.0f} ns, "
              f"speed {best[1]:.0f} ns")
    assert best[0] < 5000 and best[1] < 2000


def test_disabled_drive_switches_the_bridge_off_and_forgets_the_loop():
    inputs, state, params, outputs, *_ = memory()
    inputs[0]["adc"] = [ZERO_CURRENT_CODE] * 3 + [VDC_CODE]
    inputs[0]["sample_ok"] = 1
    inputs[0]["cmd_enable"] = 1
    inputs[0]["cmd_fresh"] = 1
    inputs[0]["cmd_ref"] = 500000  # 50 rad/s
    current_isr(inputs, state, params, outputs)
    speed_isr(inputs, state, params, outputs)
    inputs[0]["enc_count"] = 40  # the rotor lags theta*: a torque demand builds up
    for _ in range(5):
        current_isr(inputs, state, params, outputs)
        speed_isr(inputs, state, params, outputs)
    assert state[0]["t_d"] != 0.0 and outputs[0]["gate_mode"] & 1 == 1
    inputs[0]["cmd_enable"] = 0
    speed_isr(inputs, state, params, outputs)
    current_isr(inputs, state, params, outputs)
    assert outputs[0]["gate_mode"] == 0 and np.all(outputs[0]["cmp"] == 0)
    assert state[0]["t_d"] == 0.0 and state[0]["e_acc"] == 0 and state[0]["nu"] == 0.0
