"""The firmware runtime: ISR declaration and registry, the multirate down-counter
and its latch, the timing record and its percentiles, and the board's code conversions
against the plant's sensor models (the two sides of one ADC must agree).
"""
import numpy as np
import pytest
from numba import njit

from firmware import board
from firmware.isr import REGISTRY, isr
from firmware.scheduler import (MAX_COLD_CALLS, MAX_OVERRUN_TICKS, T_COUNT, T_HIST, T_MAX, T_MIN,
                                T_OVERRUNS, T_SUM, T_WORST_TICK, bin_lower_ns, bin_of, cold_durations,
                                due, new_timing, overrun_ticks, record_call, resync)
from hil.timing import percentile_ns
from plant.sensors import SensorParams, new_rng, sample


def test_isr_declaration_registers_and_compiles():
    @isr("test.runtime.gain", period=100e-6, budget=20e-6, arithmetic="float32")
    def gain(inputs, state, params, outputs):
        outputs[0].status_speed = np.float32(2.0) * np.float32(inputs[0].adc[0])

    spec = REGISTRY.pop("test.runtime.gain")  # a test ISR: not left among the shipped ones
    assert spec.dispatcher is gain and gain.isr_spec is spec
    assert spec.budget_share == pytest.approx(0.2)
    inputs, outputs = board.new_inputs(), board.new_outputs()
    inputs[0]["adc"][0] = 21
    gain(inputs, np.zeros(1), np.zeros(1), outputs)
    assert outputs[0]["status_speed"] == 42.0


@pytest.mark.parametrize("kw, message", [
    (dict(period=100e-6, budget=200e-6), "budget <= period"),
    (dict(period=0.0, budget=1e-6), "budget <= period"),
    (dict(period=1e-3, budget=1e-4, arithmetic="float64"), "arithmetic must be one of"),
])
def test_isr_declaration_refuses_bad_settings(kw, message):
    with pytest.raises(ValueError, match=message):
        isr("test.runtime.bad", **kw)


@njit(cache=True)
def _run_schedule(ticks, divisor, fast_log, slow_log):
    """A fast ISR reads the slow ISR's latched output; the slow one writes it after it."""
    counters = np.zeros(2, dtype=np.int64)
    latched = -1
    for k in range(ticks):
        fast_log[k] = latched           # fast ISR of tick k sees what the slow one wrote before
        if due(counters, 1, divisor):
            latched = k                 # the slow ISR of tick k runs after the fast one
            slow_log[k] = 1


def test_down_counter_runs_the_slow_isr_every_tenth_tick_and_latches_for_the_next():
    fast, slow = np.zeros(35, np.int64), np.zeros(35, np.int64)
    _run_schedule(35, 10, fast, slow)
    assert np.nonzero(slow)[0].tolist() == [0, 10, 20, 30]
    assert fast[0] == -1 and fast[1] == 0 and fast[10] == 0 and fast[11] == 10 and fast[34] == 30


@njit(cache=True)
def _run_with_gaps(ticks_run, divisor, slow_log):
    counters = np.zeros(2, dtype=np.int64)
    for k in ticks_run:
        resync(counters, 1, divisor, k)
        if due(counters, 1, divisor):
            slow_log[k] = 1


def test_resync_keeps_the_slow_isr_on_its_ticks_when_a_tick_is_lost():
    ticks = np.array([k for k in range(35) if k not in (5, 20)])  # two lost PlantSamples
    slow = np.zeros(35, np.int64)
    _run_with_gaps(ticks, 10, slow)
    # tick 20 never ran: its slow call is lost, but 30 is on time (not 31, as a bare
    # down-counter would make it)
    assert np.nonzero(slow)[0].tolist() == [0, 10, 30]


def test_timing_record_counts_extremes_overruns_and_percentiles():
    timing = new_timing([1000])
    durations = list(range(100, 1100, 10)) + [5000, 250_000]
    for k, ns in enumerate(durations):
        record_call(timing, 0, ns, k)
    row = timing[0]
    assert row[T_COUNT] == len(durations) and row[T_MIN] == 100 and row[T_MAX] == 250_000
    assert row[T_WORST_TICK] == len(durations) - 1
    assert row[T_OVERRUNS] == sum(d > 1000 for d in durations)
    assert overrun_ticks(row).tolist() == [k for k, d in enumerate(durations) if d > 1000]
    hist = row[T_HIST:]
    assert percentile_ns(hist, 50) == float(np.percentile(durations, 50, method="inverted_cdf"))
    # above 4096 ns bins are 1/64 octave wide: the percentile is within 1.1 %
    assert percentile_ns(hist, 100) == pytest.approx(250_000, rel=0.011)


def test_the_record_keeps_the_ticks_of_the_first_overruns():
    timing = new_timing([1000])
    slow = list(range(5, 5 + 3 * (MAX_OVERRUN_TICKS + 4), 3))  # more than it has slots for
    for k in range(slow[-1] + 1):
        record_call(timing, 0, 5000 if k in slow else 100, k)
    assert timing[0, T_OVERRUNS] == len(slow)
    assert overrun_ticks(timing[0]).tolist() == slow[:MAX_OVERRUN_TICKS]


def test_cold_first_calls_are_counted_apart_from_the_runs_figures():
    """The first calls of a run's record are cold: counted and kept, but not its min, max,
    worst tick or overruns; a slow call after them is an overrun."""
    timing = new_timing([20_000], cold_calls=2)
    durations = [38_000, 31_000] + [300 + k for k in range(20)] + [250_000] + [400] * 5
    for k, ns in enumerate(durations):
        record_call(timing, 0, ns, k)
    row = timing[0]
    assert row[T_COUNT] == len(durations) and row[T_HIST:].sum() == len(durations)
    assert cold_durations(row).tolist() == [38_000, 31_000]
    warm = durations[2:]
    assert row[T_SUM] == sum(warm) and row[T_MIN] == 300 and row[T_MAX] == 250_000
    assert row[T_OVERRUNS] == 1 and row[T_WORST_TICK] == 22
    # fewer calls than cold ones: only those made are given
    short = new_timing([20_000], cold_calls=2)
    record_call(short, 0, 50_000, 0)
    assert cold_durations(short[0]).tolist() == [50_000] and short[0, T_OVERRUNS] == 0
    with pytest.raises(ValueError, match=f"cold_calls must be 0 to {MAX_COLD_CALLS}"):
        new_timing([20_000], cold_calls=MAX_COLD_CALLS + 1)


def test_histogram_bins_are_monotonic_and_invert():
    values = np.unique(np.logspace(0, 9, 2000).astype(np.int64))
    bins = np.array([bin_of(v) for v in values])
    assert np.all(np.diff(bins) >= 0)
    for v, b in zip(values, bins):
        assert bin_lower_ns(int(b)) <= v < bin_lower_ns(int(b) + 1)


def test_board_reads_back_what_the_plant_adc_wrote():
    cfg = {"adc_bits": 12, "adc_current_range": 20.0, "adc_vdc_range": 500.0,
           "encoder_lines": 1024, "pwm_period_counts": 5000}
    values = board.board_values(cfg)
    params = np.zeros(1, dtype=np.dtype(board.BOARD_FIELDS))
    for k, v in values.items():
        params[0][k] = v
    sp = SensorParams.from_dict({"adc_bits": 12, "adc_current_range": 20.0, "adc_vdc_range": 500.0}).pack()
    rng, codes = new_rng(1), np.zeros(6, np.int32)
    lsb_i, lsb_v = 40.0 / 4096, 500.0 / 4096
    for i_a, v_dc in ((0.0, 300.0), (3.7, 150.0), (-12.3, 42.0), (19.99, 499.0)):
        sample(np.array([i_a, -i_a / 2, -i_a / 2, v_dc, 0.0]), sp, rng, codes)
        assert abs(float(board.adc_to_amps(codes[0], params)) - i_a) <= lsb_i / 2 + 1e-6
        assert abs(float(board.adc_to_volts(codes[3], params)) - v_dc) <= lsb_v / 2 + 1e-6


def test_encoder_count_difference_wraps_and_duty_saturates():
    assert board.count_delta(5, 65530) == 11 and board.count_delta(65530, 5) == -11
    params = np.zeros(1, dtype=np.dtype(board.BOARD_FIELDS))
    params[0]["pwm_period_counts"] = 5000
    assert board.duty_to_compare(np.float32(0.5), params) == 2500
    assert board.duty_to_compare(np.float32(1.5), params) == 5000
    assert board.duty_to_compare(np.float32(-0.1), params) == 0
