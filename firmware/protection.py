"""Drive protection shared by every firmware: trips, link error counters, the sample watchdog.

Where it sits: below each drive's `tick` (firmware/srm, firmware/synrm, the fixed-point
twin): `check_inputs` runs before the ISRs of a tick, `apply_trip` after them. Everything
is integer arithmetic on register codes (ADC codes, encoder counts, tick numbers, alive
counters), so the same code serves float32 and fixed-point firmware; the thresholds are
converted once, on the host, from physical `[firmware]` keys (`DEFAULTS`) by
`param_values()`, and live in the firmware's params record (`PARAM_FIELDS`); the
counters live in its state record (`STATE_FIELDS`).

Trips (latched until the firmware is reset; the first cause is kept as the fault code):
- overcurrent: |adc - zero| of any phase above `trip_current` (checked on the sample of
  tick k, so GateCommand(k) is already all-off: the gates open at the next tick);
- DC-bus under- and overvoltage: the vdc code outside [trip_vdc_min, trip_vdc_max];
- overspeed: more encoder counts per tick than `trip_speed` allows;
- link errors: a PlantSample with a bad CRC (`inputs.sample_ok == 0`), a DriveCommand
  with a bad CRC or an alive counter that does not follow the previous one add
  `ERROR_STEP` to a counter that each good frame decreases by 1 (the CAN error-counter
  rule: a single bad frame rides through, a sustained error rate trips);
- watchdog: a gap of more than `watchdog_ticks` ticks between PlantSamples (each
  PlantSample triggers the fast ISR, so a lost one is a missed ISR, seen as a tick gap);
- command timeout: no DriveCommand for `command_timeout` seconds.
The safe state: every switch off (gate mode 0), drive_state TRIPPED, the fault code set.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from firmware.board import (
    DRIVE_TRIPPED, FAULT_ALIVE, FAULT_COMMAND_CRC, FAULT_COMMAND_TIMEOUT, FAULT_OVERCURRENT,
    FAULT_OVERSPEED, FAULT_OVERVOLTAGE, FAULT_SAMPLE_CRC, FAULT_UNDERVOLTAGE, FAULT_WATCHDOG,
)

ERROR_STEP = 8  # error-counter increase per bad frame (good frames decrease it by 1)

# [firmware] keys with their defaults; none of them trips a healthy run of a shipped scenario
DEFAULTS = {
    "protection": True,          # false: no trips (counters still count)
    "trip_current": 0.0,         # [A] phase-current trip; 0: the ADC's full scale (saturated reading)
    "trip_vdc_min": 20.0,        # [V] undervoltage trip
    "trip_vdc_max": 0.0,         # [V] overvoltage trip; 0: the ADC's full scale
    "trip_speed": 1000.0,        # [rad/s] overspeed trip (mechanical)
    "error_trip_level": 64,      # link error counter trip level (8 consecutive bad frames)
    "watchdog_ticks": 5,         # longest tolerated gap between PlantSamples [ticks]
    "command_timeout": 0.02,     # [s] longest tolerated silence of the host's DriveCommand
}

PARAM_FIELDS = [
    ("prot_enable", np.int32),
    ("prot_zero_code", np.int32),     # [code] ADC code of 0 A
    ("prot_oc_codes", np.int32),      # [codes] |adc - zero| above which: overcurrent
    ("prot_uv_code", np.int32),       # [code] vdc below which: undervoltage
    ("prot_ov_code", np.int32),       # [code] vdc above which: overvoltage
    ("prot_os_counts", np.int32),     # [counts/tick] |encoder delta| above which: overspeed
    ("prot_error_level", np.int32),   # link error counter trip level
    ("prot_watchdog_ticks", np.int32),
    ("prot_cmd_timeout_ticks", np.int32),
]

STATE_FIELDS = [
    ("prot_started", np.int32),       # 0 until the first PlantSample
    ("prot_last_tick", np.int64),     # tick of the previous PlantSample
    ("prot_prev_count", np.int32),    # [counts] previous encoder count
    ("prot_fault", np.int32),         # 0, or the first trip's fault code (latched)
    ("prot_trip_tick", np.int64),     # the tick of the trip (-1: none)
    ("prot_sample_errors", np.int32), # weighted PlantSample error counter
    ("prot_command_errors", np.int32),  # weighted DriveCommand error counter
    ("prot_bad_samples", np.int64),   # PlantSamples with a bad CRC (total)
    ("prot_bad_commands", np.int64),  # DriveCommands with a bad CRC (total)
    ("prot_alive_errors", np.int64),  # DriveCommands whose alive counter skipped (total)
    ("prot_missed_samples", np.int64),  # ticks without a PlantSample (total)
    ("prot_longest_gap", np.int64),   # [ticks] the longest run of missed PlantSamples
    ("prot_last_alive", np.int32),    # alive counter of the previous DriveCommand (-1: none)
    ("prot_cmd_age", np.int64),       # [ticks] since the last DriveCommand
]

# what the harness reports of a firmware's protection state at the end of a run
REPORTED_STATE = ("prot_fault", "prot_trip_tick", "prot_bad_samples", "prot_bad_commands",
                  "prot_alive_errors", "prot_missed_samples", "prot_longest_gap")


def _number(cfg: dict, key: str, lo: float = 0.0) -> float:
    value = cfg[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < lo:
        raise ValueError(f"firmware.{key}: must be a finite number >= {lo:g}, got {value!r}")
    return float(value)


def param_values(cfg: dict, board_values: dict, ts: float) -> dict:
    """The PARAM_FIELDS values from a merged [firmware] table, the board constants and the
    fast ISR period `ts` [s]. Raises ValueError naming a bad key."""
    cfg = {**DEFAULTS, **cfg}
    if not isinstance(cfg["protection"], bool):
        raise ValueError(f"firmware.protection: must be true or false, got {cfg['protection']!r}")
    zero = int(round(board_values["adc_zero_code"]))
    full = 2 * zero                      # codes of the ADC: 0 .. full - 1
    amps = float(board_values["adc_amps_per_code"])
    volts = float(board_values["adc_volts_per_code"])
    cpr = int(board_values["enc_counts_per_rev"])
    i_trip = _number(cfg, "trip_current")
    oc = zero - 1 if i_trip == 0.0 else min(int(i_trip / amps), zero - 1)
    v_max = _number(cfg, "trip_vdc_max")
    ov = full - 1 if v_max == 0.0 else min(int(math.ceil(v_max / volts)), full - 1)
    uv = int(_number(cfg, "trip_vdc_min") / volts)
    if v_max and uv >= ov:
        raise ValueError(f"firmware.trip_vdc_min: must be below trip_vdc_max, got {cfg['trip_vdc_min']} "
                         f">= {cfg['trip_vdc_max']}")
    w_trip = _number(cfg, "trip_speed")
    if w_trip <= 0.0:
        raise ValueError(f"firmware.trip_speed: must be > 0, got {cfg['trip_speed']!r}")
    os_counts = int(w_trip * ts * cpr / (2.0 * math.pi))
    if os_counts >= 0x8000:
        raise ValueError(f"firmware.trip_speed: {w_trip} rad/s is beyond what a 16-bit encoder "
                         f"count can tell at one sample per tick")
    for key in ("error_trip_level", "watchdog_ticks"):
        v = cfg[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"firmware.{key}: must be an integer >= 1, got {v!r}")
    timeout = _number(cfg, "command_timeout")
    if timeout <= 0.0:
        raise ValueError(f"firmware.command_timeout: must be > 0, got {cfg['command_timeout']!r}")
    return {
        "prot_enable": int(cfg["protection"]),
        "prot_zero_code": zero,
        "prot_oc_codes": max(oc, 1),
        "prot_uv_code": uv,
        "prot_ov_code": ov,
        "prot_os_counts": max(os_counts, 1),
        "prot_error_level": int(cfg["error_trip_level"]),
        "prot_watchdog_ticks": int(cfg["watchdog_ticks"]),
        "prot_cmd_timeout_ticks": max(int(round(timeout / ts)), 1),
    }


def reset_state(state: np.ndarray) -> None:
    """The protection fields of a fresh state record (no trip, no command seen yet)."""
    s = state[0]
    for name, _ in STATE_FIELDS:
        s[name] = 0
    s["prot_trip_tick"] = -1
    s["prot_last_alive"] = -1


@njit(cache=True, nogil=True)
def _trip(s, code, tick):
    if s.prot_fault == 0:
        s.prot_fault = code
        s.prot_trip_tick = tick


@njit(cache=True, nogil=True)
def _count_error(counter, bad):
    """The CAN rule: +ERROR_STEP for a bad frame, -1 for a good one, floor 0."""
    if bad:
        return counter + ERROR_STEP
    if counter > 0:
        return counter - 1
    return counter


@njit(cache=True, nogil=True, inline="always")   # into each tick: 21 words of arguments a call
def check_inputs(inputs, state, params):
    """Before the ISRs of a tick: count link errors and gaps, check the samples' limits."""
    inp = inputs[0]
    s = state[0]
    p = params[0]
    tick = inp.tick
    since = tick - s.prot_last_tick  # [ticks] since the previous PlantSample (1 normally)
    # watchdog: the tick gap since the previous PlantSample
    if s.prot_started != 0:
        gap = tick - s.prot_last_tick - 1
        if gap > 0:
            s.prot_missed_samples += gap
            if gap > s.prot_longest_gap:
                s.prot_longest_gap = gap
            if gap > p.prot_watchdog_ticks:
                _trip(s, FAULT_WATCHDOG, tick)
            s.prot_cmd_age += gap
    s.prot_last_tick = tick
    # the PlantSample's CRC
    bad_sample = inp.sample_ok == 0
    if bad_sample:
        s.prot_bad_samples += 1
    s.prot_sample_errors = _count_error(s.prot_sample_errors, bad_sample)
    if s.prot_sample_errors >= p.prot_error_level:
        _trip(s, FAULT_SAMPLE_CRC, tick)
    # the DriveCommand latched for this tick: CRC and alive counter
    if inp.cmd_fresh != 0:
        bad_crc = inp.cmd_ok == 0
        skipped = False
        if bad_crc:
            s.prot_bad_commands += 1
        elif s.prot_last_alive >= 0 and inp.cmd_alive != ((s.prot_last_alive + 1) & 0xFF):
            skipped = True
            s.prot_alive_errors += 1
        if not bad_crc:
            s.prot_last_alive = inp.cmd_alive
        s.prot_command_errors = _count_error(s.prot_command_errors, bad_crc or skipped)
        if s.prot_command_errors >= p.prot_error_level:
            _trip(s, FAULT_COMMAND_CRC if bad_crc else FAULT_ALIVE, tick)
        s.prot_cmd_age = 0
    else:
        s.prot_cmd_age += 1
        if s.prot_cmd_age > p.prot_cmd_timeout_ticks:
            _trip(s, FAULT_COMMAND_TIMEOUT, tick)
    if bad_sample:
        return  # codes of a bad frame are not trusted (the node kept the previous ones)
    # limits on the sampled codes
    for ch in range(3):
        d = inp.adc[ch] - p.prot_zero_code
        if d > p.prot_oc_codes or -d > p.prot_oc_codes:
            _trip(s, FAULT_OVERCURRENT, tick)
    vdc = inp.adc[3]
    if vdc < p.prot_uv_code:
        _trip(s, FAULT_UNDERVOLTAGE, tick)
    if vdc > p.prot_ov_code:
        _trip(s, FAULT_OVERVOLTAGE, tick)
    count = inp.enc_count & 0xFFFF
    if s.prot_started != 0:
        delta = (count - s.prot_prev_count) & 0xFFFF
        if delta >= 0x8000:
            delta = 0x10000 - delta
        # per tick of the gap: a missed sample does not look like speed
        if delta > p.prot_os_counts * max(since, 1):
            _trip(s, FAULT_OVERSPEED, tick)
    s.prot_prev_count = count
    s.prot_started = 1


@njit(cache=True, nogil=True)
def apply_trip(inputs, state, params, outputs):
    """After the ISRs of a tick: if tripped (and protection is on), the safe state."""
    s = state[0]
    if s.prot_fault == 0 or params[0].prot_enable == 0:
        return
    o = outputs[0]
    for leg in range(3):
        o.cmp[leg] = 0
    o.gate_mode = 0  # enable bit clear: every switch off, only the diodes conduct
    o.drive_state = DRIVE_TRIPPED
    o.fault_code = s.prot_fault
