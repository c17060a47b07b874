"""Unit tests of the SynRM float32 firmware (firmware.synrm): each part against its physics."""
import math

import numpy as np
import pytest

from firmware.board import GATE_ENABLE, GATE_STATE
from firmware.synrm import FIRMWARE
from firmware.synrm.current import legs_voltage_dq, park, slope_method
from firmware.synrm.params import make_params
from firmware.synrm.speed import fractional_power, nonlinear_step, pi_step, signed_cbrt

F32 = np.float32
BOARD = dict(adc_bits=12, adc_current_range=20.0, adc_vdc_range=500.0, encoder_lines=1024, pwm_period_counts=5000)


def memory(**cfg):
    return FIRMWARE.new_memory(cfg, BOARD)


def test_cube_root_is_odd_and_finite_for_negative_errors():
    assert signed_cbrt(F32(-8.0)) == pytest.approx(-2.0, rel=1e-6)
    assert signed_cbrt(F32(27.0)) == pytest.approx(3.0, rel=1e-6)
    assert signed_cbrt(F32(0.0)) == 0.0
    for e in (-100.0, -2.0, -0.3, 0.3, 5.0):
        v = fractional_power(F32(e), F32(0.5))
        assert math.isfinite(v) and np.sign(v) == np.sign(e)
    # the linear region meets the cube root at its edge and is linear inside
    edge = 0.5
    assert fractional_power(F32(edge * 0.999), F32(edge)) == pytest.approx(edge ** (1 / 3), rel=2e-3)
    assert fractional_power(F32(0.1), F32(edge)) == pytest.approx(2 * fractional_power(F32(0.05), F32(edge)), rel=1e-5)


@pytest.mark.parametrize("step", [nonlinear_step, pi_step])
def test_speed_integrators_do_not_wind_up(step):
    inputs, state, params, *_ = memory()
    lim = float(params[0]["i_q_limit"])
    for _ in range(300):                      # 0.3 s at the limit with a 50 rad/s error
        u = step(F32(50.0), state, params)
    assert u == pytest.approx(lim)
    # each integral term stays within the output range
    s = state[0]
    p = params[0]
    assert abs(p["k_ie"] * s["int_e"]) <= lim * 1.0001 or step is pi_step
    # the error reverses slightly: the output must leave saturation within a few samples
    outs = [step(F32(-1.0), state, params) for _ in range(5)]
    assert outs[-1] < lim - 0.5


def test_park_of_balanced_currents_is_constant():
    theta = 0.7
    i_d, i_q = 2.0, 1.5
    for th in (theta, theta + 1.0):
        ia = i_d * math.cos(th) - i_q * math.sin(th)
        ib = i_d * math.cos(th - 2 * math.pi / 3) - i_q * math.sin(th - 2 * math.pi / 3)
        ic = -ia - ib
        d, q = park(F32(ia), F32(ib), F32(ic), F32(th))
        assert d == pytest.approx(i_d, abs=1e-5) and q == pytest.approx(i_q, abs=1e-5)
    # vector V1 (100) at theta_e = 0 is (2/3) V_dc on the d axis
    v_d, v_q = legs_voltage_dq(1, 0, 0, F32(150.0), F32(0.0))
    assert v_d == pytest.approx(100.0, rel=1e-5) and abs(v_q) < 1e-4


def test_slope_method_picks_the_vector_nearest_the_required_voltage():
    inputs, state, params, *_ = memory()
    leg = np.zeros(3, dtype=np.int32)
    # standstill, no current, large +q demand at theta_e = 0.3 rad: required voltage along
    # +q, i.e. at 90 deg + 17 deg in the stationary frame -> V3 at 120 deg = (0, 1, 0)
    k = slope_method(F32(0.0), F32(0.0), F32(0.0), F32(3.0), F32(0.0), F32(0.3), F32(150.0), leg, params, state)
    assert k == 3 and list(leg) == [0, 1, 0]
    # same with a -d demand: 180 deg + 17 deg -> V4 at 180 deg = (0, 1, 1)
    k = slope_method(F32(0.0), F32(0.0), F32(-3.0), F32(0.0), F32(0.0), F32(0.3), F32(150.0), leg, params, state)
    assert k == 4 and list(leg) == [0, 1, 1]
    # a small error needs less than 0.8 (2/3) V_dc: zero vector, 111 from (0, 1, 1) (one transition)
    k = slope_method(F32(1.0), F32(0.0), F32(1.02), F32(0.0), F32(0.0), F32(0.3), F32(150.0), leg, params, state)
    assert k == 0 and list(leg) == [1, 1, 1]
    # required v_d = L_d (i_d* - i_d) / T + r_s i_d (the resistive free-wheeling slope)
    assert state[0]["v_req"] == pytest.approx(0.148 * 0.02 / 1e-4 + 2.0 * 1.0, rel=1e-3)


def test_slope_method_compensates_back_emf():
    # at w_e = 200 rad/s with i_d = 3 A the free-wheeling q slope is -w_e L_d i_d / L_q:
    # holding i_q at its reference needs +q voltage (about 89 V) -> an active vector
    inputs, state, params, *_ = memory()
    leg = np.zeros(3, dtype=np.int32)
    k = slope_method(F32(3.0), F32(0.0), F32(3.0), F32(0.0), F32(200.0), F32(0.0), F32(150.0), leg, params, state)
    # v_q = w_e L_d i_d = 88.8 V, v_d = r_s i_d = 6 V
    assert state[0]["v_req"] == pytest.approx(math.hypot(200 * 0.148 * 3.0, 2.0 * 3.0), rel=1e-3)
    assert k != 0


def run_encoder(counts, **cfg):
    inputs, state, params, outputs, counters, timing, probe = memory(**cfg)
    inputs[0]["sample_ok"] = 1
    inputs[0]["adc"][:] = [2048, 2048, 2048, 1229]
    for k, c in enumerate(counts):
        inputs[0]["tick"] = k
        inputs[0]["enc_count"] = int(c) & 0xFFFF
        FIRMWARE.tick(inputs, state, params, outputs, counters, timing, probe)
    return state, probe


@pytest.mark.parametrize("speed", [50.0, -80.0])
def test_speed_is_estimated_from_wrapping_counts(speed):
    ts = 1e-4
    t = np.arange(2000) * ts  # 0.2 s; at -80 rad/s the count goes below 0 and wraps the uint16
    counts = np.floor((1.0 + speed * t) * 4096 / (2 * math.pi)).astype(np.int64)
    state, probe = run_encoder(counts)
    names = FIRMWARE.probe_names
    assert probe[names.index("w_M_est")] == pytest.approx(speed, rel=5e-3)
    theta = 1.0 + speed * t[-1]
    assert probe[names.index("theta_M_est")] == pytest.approx(theta, abs=2 * 2 * math.pi / 4096)
    # electrical angle: pole pairs times the mechanical angle, wrapped
    assert probe[names.index("theta_e")] == pytest.approx((2 * theta) % (2 * math.pi), abs=5e-3)


def test_gates_off_until_enabled_then_state_kind():
    inputs, state, params, outputs, counters, timing, probe = memory()
    inputs[0]["sample_ok"] = 1
    inputs[0]["adc"][:] = [2048, 2048, 2048, 1229]
    FIRMWARE.tick(inputs, state, params, outputs, counters, timing, probe)
    assert outputs[0]["gate_mode"] == 0
    inputs[0]["cmd_enable"] = 1
    inputs[0]["cmd_ref"] = round(50.0 / 1e-4)
    inputs[0]["tick"] = 1
    FIRMWARE.tick(inputs, state, params, outputs, counters, timing, probe)
    assert outputs[0]["gate_mode"] == GATE_ENABLE | GATE_STATE
    assert set(outputs[0]["cmp"]) <= {0, 1}
    assert timing[0, 0] == 2 and timing[1, 0] == 1  # fast ISR twice, slow once (tick 0)


@pytest.mark.parametrize("cfg, words", [
    ({"current_method": "pwm"}, "current_method"),
    ({"poles": 3}, "poles"),
    ({"k_pe": -1.0}, "k_pe"),
    ({"speed_observer_bw": 1e5}, "speed_observer_bw"),
    ({"i_d_ref": 0.0}, "i_d_ref"),
    ({"bogus": 1.0}, "bogus"),
])
def test_bad_settings_are_refused_by_name(cfg, words):
    with pytest.raises(ValueError, match=words):
        make_params(cfg, {"adc_amps_per_code": 0.01, "adc_zero_code": 2048, "adc_volts_per_code": 0.12,
                          "enc_counts_per_rev": 4096, "pwm_period_counts": 5000})
