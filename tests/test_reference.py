"""Tests of hil/reference.py: the host's reference profiles at known points, and their raw form."""
from __future__ import annotations

import math

import numpy as np
import pytest

from firmware.board import REF_SCALE
from hil.errors import ScenarioError
from hil.reference import INT32_MAX, INT32_MIN, host_periods, reference_profile, reference_raw


def ref(kind, **keys):
    return {"mode": "speed", "kind": kind, **keys}


def test_one_value_per_host_period_sampled_at_m_times_period():
    assert host_periods(2.0) == 2000
    assert host_periods(0.0005) == 1  # m = 0 only
    assert host_periods(0.0015) == 2
    assert host_periods(0.3) == 300  # 0.3 / 1e-3 is 299.99999999999994 in binary
    assert host_periods(1.0, period=0.25) == 4
    p = reference_profile(ref("constant", value=-12.5), 2.0)
    assert p.dtype == np.float64 and p.shape == (2000,)
    assert np.all(p == -12.5)


def test_step_acts_from_the_first_host_period_at_or_after_its_time_to_1_ns():
    p = reference_profile(ref("step", value=50.0, at=0.3), 1.0)
    assert p[299] == 0.0 and p[300] == 50.0 and np.all(p[:300] == 0) and np.all(p[300:] == 50.0)
    # m * 1e-3 carries binary rounding: a time within 1 ns of a period counts as that period
    assert np.flatnonzero(reference_profile(ref("step", value=1.0, at=0.3 + 5e-10), 1.0))[0] == 300
    assert np.flatnonzero(reference_profile(ref("step", value=1.0, at=0.3 + 2e-9), 1.0))[0] == 301
    at_zero = reference_profile(ref("step", value=7.0, at=0.0), 0.01)
    assert np.all(at_zero == 7.0)


def test_steps_hold_each_value_from_its_time():
    p = reference_profile(ref("steps", times=[0.1, 0.25, 0.7], values=[10.0, -5.0, 0.0]), 1.0)
    assert np.all(p[:100] == 0) and np.all(p[100:250] == 10.0)
    assert np.all(p[250:700] == -5.0) and np.all(p[700:] == 0.0)


def test_smooth_step_is_eq_27_with_its_steepness():
    value, t_rise, gamma = 100.0, 0.5, 10.0  # [rad/s], [s], [1/s]
    p = reference_profile(ref("smooth_step", value=value, t_rise=t_rise, steepness=gamma), 2.0)
    t = np.arange(2000) * 1e-3
    assert p[500] == pytest.approx(value / 2, abs=1e-12)  # half height at T
    # reaches its value: 1 - tanh(15) = 2 e^-30 / (1 + e^-30)
    assert value - p[-1] == pytest.approx(value / 2 * (1 - math.tanh(gamma * (t[-1] - t_rise))), rel=1e-3)
    assert value - p[-1] < 1e-9
    assert p[0] == pytest.approx(value / 2 * (1 - math.tanh(gamma * t_rise)), rel=1e-12)  # 4.5e-3
    assert np.all(np.diff(p) > 0)
    # odd symmetry about (T, value/2)
    d = np.arange(1, 500)
    np.testing.assert_allclose(p[500 + d] + p[500 - d], value, rtol=0, atol=1e-12)
    # slope at T is value * gamma / 2 = 500 rad/s^2
    slope = (p[501] - p[499]) / 2e-3
    assert slope == pytest.approx(value * gamma / 2, rel=1e-4)


def test_smooth_step_from_an_initial_value_down():
    p = reference_profile(ref("smooth_step", value=-20.0, t_rise=1.0, steepness=50.0, initial=30.0), 2.0)
    assert p[0] == pytest.approx(30.0, abs=1e-12) and p[-1] == pytest.approx(-20.0, abs=1e-12)
    assert p[1000] == pytest.approx(5.0, abs=1e-12)
    assert np.all(np.diff(p) <= 0)


def test_sine_at_quarter_periods():
    amplitude, period, offset = 40.0, 0.2, 10.0
    p = reference_profile(ref("sine", amplitude=amplitude, period=period, offset=offset), 1.0)
    quarter = 50  # 0.05 s in host periods
    for k in range(0, 20):
        expected = offset + amplitude * [0.0, 1.0, 0.0, -1.0][k % 4]
        assert p[k * quarter] == pytest.approx(expected, abs=1e-9)
    assert p.mean() == pytest.approx(offset, abs=1e-9)  # whole periods


def test_triangle_starts_at_offset_going_up():
    amplitude, period, offset = 3.0, 0.08, -1.0  # [rad], [s], [rad]
    p = reference_profile(ref("triangle", amplitude=amplitude, period=period, offset=offset), 0.8)
    # quarter period = 20 ms
    for k in range(0, 40):
        expected = offset + amplitude * [0.0, 1.0, 0.0, -1.0][k % 4]
        assert p[k * 20] == pytest.approx(expected, abs=1e-9)
    assert p[1] > p[0]  # going up first
    # straight lines between the corners, slope 4 A / P
    slope = 4 * amplitude / period
    np.testing.assert_allclose(p[1:20] - p[0], slope * np.arange(1, 20) * 1e-3, atol=1e-9)
    np.testing.assert_allclose(p[21:40] - p[20], -slope * np.arange(1, 20) * 1e-3, atol=1e-9)
    assert p.max() == pytest.approx(offset + amplitude) and p.min() == pytest.approx(offset - amplitude)


def test_reference_raw_scales_rounds_and_saturates():
    raw = reference_raw(np.array([1.2345, -3.00004, 104.72, 1e6, -1e6, np.inf, -np.inf]))
    assert raw.dtype == np.int32
    assert raw.tolist() == [12345, -30000, 1047200, INT32_MAX, INT32_MIN, INT32_MAX, INT32_MIN]
    # rounding half to even
    assert reference_raw(2.5 * REF_SCALE) == 2 and reference_raw(3.5 * REF_SCALE) == 4
    assert reference_raw(0.0).shape == ()
    np.testing.assert_allclose(reference_raw(np.linspace(-100, 100, 101)) * REF_SCALE,
                               np.linspace(-100, 100, 101), atol=REF_SCALE / 2)
    with pytest.raises(ValueError, match="NaN"):
        reference_raw([0.0, float("nan")])


@pytest.mark.parametrize("cfg, message", [
    (ref("ramp", value=1.0), 'reference.kind: must be one of "constant", "step", "steps", '
                             '"smooth_step", "sine", "triangle", got \'ramp\''),
    (ref("sine", amplitude=1.0), 'reference.period: missing (required for reference.kind "sine")'),
    (ref("sine", amplitude=1.0, period=0.0), "reference.period: must be > 0, got 0.0"),
    (ref("steps", times=[0.2, 0.1], values=[1.0, 2.0]), "reference.times: must be increasing, got 0.1 after 0.2"),
    (ref("steps", times=[0.1], values=[1.0, 2.0]),
     "reference.values: must have the same length as reference.times (1), got 2"),
    (ref("smooth_step", value=1.0, t_rise=0.5, steepness=-1.0), "reference.steepness: must be > 0, got -1.0"),
    (ref("step", value=1.0, at=-1.0), "reference.at: must be >= 0, got -1.0"),
])
def test_bad_reference_is_refused(cfg, message):
    with pytest.raises(ScenarioError) as info:
        reference_profile(cfg, 1.0)
    assert str(info.value) == message


def test_bad_duration_or_period_is_refused():
    with pytest.raises(ScenarioError, match="duration must be a positive number"):
        reference_profile(ref("constant", value=1.0), 0.0)
    with pytest.raises(ScenarioError, match="period must be a positive number"):
        reference_profile(ref("constant", value=1.0), 1.0, period=float("nan"))
