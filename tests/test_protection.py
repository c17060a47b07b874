"""firmware/protection.py on its own: thresholds in codes, the error-counter rule, the
watchdog, the safe state, and the [firmware] keys' checks. No plant: registers by hand."""
import numpy as np
import pytest

from firmware import protection as prot
from firmware.board import (DRIVE_TRIPPED, FAULT_ALIVE, FAULT_OVERCURRENT, FAULT_OVERSPEED, FAULT_SAMPLE_CRC,
                            FAULT_WATCHDOG, new_inputs, new_outputs)
from firmware.board import board_values

BOARD = board_values({"adc_bits": 12, "adc_current_range": 20.0, "adc_vdc_range": 1000.0,
                      "encoder_lines": 1024, "pwm_period_counts": 5000})
PARAMS = np.dtype(prot.PARAM_FIELDS)
STATE = np.dtype(prot.STATE_FIELDS)


def make(**cfg):
    cfg = {"command_timeout": 1.0, **cfg}  # no host in these tests
    p = np.zeros(1, PARAMS)
    for k, v in prot.param_values(cfg, BOARD, 100e-6).items():
        p[0][k] = v
    s = np.zeros(1, STATE)
    prot.reset_state(s)
    return p, s


def feed(p, s, tick, adc=(2048, 2048, 2048, 600), count=0, ok=1, cmd_fresh=0, alive=0, cmd_ok=1):
    i = new_inputs()
    i[0]["tick"], i[0]["adc"], i[0]["enc_count"], i[0]["sample_ok"] = tick, adc, count, ok
    i[0]["cmd_fresh"], i[0]["cmd_alive"], i[0]["cmd_ok"] = cmd_fresh, alive, cmd_ok
    prot.check_inputs(i, s, p)
    o = new_outputs()
    o[0]["gate_mode"], o[0]["cmp"], o[0]["drive_state"] = 1, (100, 200, 300), 1
    prot.apply_trip(i, s, p, o)
    return o[0]


def test_thresholds_are_codes():
    v = prot.param_values({"trip_current": 10.0, "trip_vdc_min": 100.0, "trip_speed": 500.0}, BOARD, 1e-4)
    assert v["prot_oc_codes"] == 1024            # 10 A at 20/2048 A per code
    assert v["prot_uv_code"] == 409              # 100 V at 1000/4096 V per code
    assert v["prot_os_counts"] == 32             # 500 rad/s * 1e-4 s * 4096 / 2 pi = 32.6
    assert prot.param_values({}, BOARD, 1e-4)["prot_ov_code"] == 4095


def test_overcurrent_opens_every_gate_on_the_same_tick_with_its_code():
    p, s = make(trip_current=10.0)
    assert feed(p, s, 0, adc=(2048 + 1024, 2048, 2048, 600))["gate_mode"] == 1  # at the limit: no trip
    o = feed(p, s, 1, adc=(2048, 2048 - 1025, 2048, 600))
    assert o["gate_mode"] == 0 and list(o["cmp"]) == [0, 0, 0]
    assert o["drive_state"] == DRIVE_TRIPPED and o["fault_code"] == FAULT_OVERCURRENT
    o = feed(p, s, 2)  # latched
    assert o["fault_code"] == FAULT_OVERCURRENT and s[0]["prot_trip_tick"] == 1


def test_error_counter_rides_through_single_errors_and_trips_on_a_sustained_rate():
    p, s = make()
    for k in range(400):  # one bad frame in 9: +8 -8 per cycle, never reaches 64
        assert feed(p, s, k, ok=0 if k % 9 == 0 else 1)["fault_code"] == 0
    for k in range(400, 408):
        o = feed(p, s, k, ok=0)
    assert o["fault_code"] == FAULT_SAMPLE_CRC and s[0]["prot_bad_samples"] == 45 + 8


def test_watchdog_counts_gaps_and_trips_beyond_its_limit():
    p, s = make(watchdog_ticks=5)
    feed(p, s, 0)
    assert feed(p, s, 6)["fault_code"] == 0      # 5 missed: tolerated
    assert feed(p, s, 13)["fault_code"] == FAULT_WATCHDOG
    assert s[0]["prot_missed_samples"] == 11 and s[0]["prot_longest_gap"] == 6
    p, s = make(command_timeout=0.001)  # 10 ticks
    for k in range(12):
        o = feed(p, s, k)
    assert o["fault_code"] == 9 and s[0]["prot_trip_tick"] == 10


def test_overspeed_uses_counts_per_tick_and_tolerates_gaps():
    p, s = make(trip_speed=500.0)  # 32 counts per tick
    feed(p, s, 0, count=65530)
    assert feed(p, s, 1, count=(65530 + 32) & 0xFFFF)["fault_code"] == 0  # wraps
    assert feed(p, s, 3, count=(65530 + 32 + 64) & 0xFFFF)["fault_code"] == 0  # 2 ticks, 64 counts
    assert feed(p, s, 4, count=(65530 + 96 - 33) & 0xFFFF)["fault_code"] == FAULT_OVERSPEED


def test_alive_counter_skips_are_errors():
    p, s = make(error_trip_level=16, watchdog_ticks=100)
    feed(p, s, 0, cmd_fresh=1, alive=0)
    feed(p, s, 10, cmd_fresh=1, alive=1)
    feed(p, s, 20, cmd_fresh=1, alive=3)
    assert s[0]["prot_alive_errors"] == 1 and s[0]["prot_fault"] == 0
    feed(p, s, 30, cmd_fresh=1, alive=5)
    assert s[0]["prot_fault"] == FAULT_ALIVE


def test_protection_off_counts_but_does_not_trip_the_outputs():
    p, s = make(protection=False, trip_current=1.0)
    o = feed(p, s, 0, adc=(4000, 2048, 2048, 600))
    assert o["gate_mode"] == 1 and s[0]["prot_fault"] == FAULT_OVERCURRENT


@pytest.mark.parametrize("cfg, message", [
    ({"trip_current": -1.0}, "trip_current"), ({"trip_speed": 0.0}, "trip_speed"),
    ({"watchdog_ticks": 0}, "watchdog_ticks"), ({"protection": 1}, "true or false"),
    ({"trip_vdc_min": 900.0, "trip_vdc_max": 800.0}, "below trip_vdc_max"),
    ({"trip_speed": 1e7}, "16-bit encoder")])
def test_bad_keys_are_one_line_value_errors(cfg, message):
    with pytest.raises(ValueError, match=message):
        prot.param_values(cfg, BOARD, 1e-4)


def test_every_drive_carries_the_protection_records():
    from hil.drives import firmware_for
    for name in ("srm-pi2d", "synrm-liu", "synrm-liu-fixed"):
        fw = firmware_for(name)
        assert set(n for n, _ in prot.PARAM_FIELDS) <= set(fw.params_dtype.names)
        assert set(n for n, _ in prot.STATE_FIELDS) <= set(fw.state_dtype.names)
        assert set(prot.DEFAULTS) <= set(fw.defaults)
