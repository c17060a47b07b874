"""A firmware: its ISRs, their rates, its memory layout and its tick function.

`Firmware` is what the harness needs to run a drive's firmware without knowing what it
does: the ISRs (fast first), each one's tick divisor, the dtypes of `state` and `params`,
constructors from a scenario's `[firmware]` table, `defaults` (the keys of a
scenario's `[firmware]` table it accepts, with their default values: the scenario loader
checks keys and types against it), the names of the internal signals it exposes for
recording, and its `tick` function:

    tick(inputs, state, params, outputs, counters, timing, probe) -> None

compiled with numba, which runs the ISRs due at `inputs[0].tick` (fast ISR first, then
the slow ones whose down-counters fire, see `firmware.scheduler`), records each call's
duration in `timing`, and writes the firmware's internal signals into `probe`
(`float64[len(probe_names)]`) for the harness to record.

The tick: a firmware with a `tick_range` follows the scenario's tick, as a drive's
firmware is rebuilt for a new PWM frequency. Its fast ISR's period is the tick, its slow
ISRs keep their declared periods (`firmware.scheduler.SLOW_LOOP_PERIOD`), so their divisors
are `ticks_per(period, tick)`; `new_memory` hands the tick to `make_params` (the board
values' "tick"), which derives every constant of the tick from it (sample times in gains,
filter poles, the divisors the compiled `tick` reads from `params`), and `isrs_for(tick)`
gives the ISR specs of that tick (budgets at the declared share of the period). A tick
outside `tick_range` is refused (`check_tick`, which the scenario loader calls). Without a
`tick_range` (a user's firmware written for its declared periods) the specs and divisors
are the declared ones whatever the tick, and `make_params` still receives the tick.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from firmware import board
from firmware.isr import IsrSpec
from firmware.scheduler import COLD_CALLS, new_timing, ticks_per


@dataclass(frozen=True)
class Firmware:
    name: str
    isrs: tuple[IsrSpec, ...]        # fast ISR first, as declared
    divisors: tuple[int, ...]        # ticks between calls at the declared tick; 1 for the fast ISR
    state_dtype: np.dtype
    params_dtype: np.dtype
    make_params: Callable[[dict, dict], np.ndarray]  # (firmware table, board values) -> params
    make_state: Callable[[np.ndarray], np.ndarray]   # params -> initial state
    tick: Callable
    defaults: dict = field(default_factory=dict)  # the [firmware] keys it accepts, with defaults
    probe_names: tuple[str, ...] = field(default=())
    description: str = ""
    motor_kind: str = ""  # the plant it drives: "srm" | "synrm"
    tick_range: tuple[float, float] | None = None  # [s] the ticks it follows (see above)

    def check_tick(self, tick: float) -> None:
        """ValueError, one line naming `scenario.tick`, if this firmware cannot run at `tick` [s]."""
        if self.tick_range is None:
            return
        low, high = self.tick_range
        if not low <= tick <= high:
            raise ValueError(f"scenario.tick: {tick!r} s is outside the ticks firmware {self.name!r} "
                             f"is built for ({low!r} to {high!r} s)")
        self.divisors_for(tick)

    def divisors_for(self, tick: float) -> tuple[int, ...]:
        """Each ISR's divisor at `tick` [s]: 1 for the fast ISR, the slow ones at their periods."""
        if self.tick_range is None:
            return self.divisors
        return (1,) + tuple(ticks_per(spec.period, tick) for spec in self.isrs[1:])

    def isrs_for(self, tick: float) -> tuple[IsrSpec, ...]:
        """The ISR specs of a run at `tick` [s]: the fast ISR's period is the tick, its budget
        the declared share of it; the slow ISRs as declared."""
        if self.tick_range is None or tick == self.isrs[0].period:
            return self.isrs
        self.check_tick(tick)
        fast = self.isrs[0]
        return (replace(fast, period=float(tick), budget=fast.budget * (tick / fast.period)),) + self.isrs[1:]

    def new_memory(self, firmware_cfg: dict, board_cfg: dict):
        """Fresh (inputs, state, params, outputs, counters, timing, probe) for one run.

        `board_cfg`: the board's settings (`firmware.board.board_values`) and "tick" [s],
        the scenario's tick (`firmware.board.tick_of`)."""
        tick = board.tick_of(board_cfg)
        self.check_tick(tick)
        cfg = {**self.defaults, **{k: v for k, v in firmware_cfg.items() if k != "name"}}
        params = self.make_params(cfg, {**board.board_values(board_cfg), "tick": tick})
        state = self.make_state(params)
        counters = np.zeros(len(self.isrs), dtype=np.int64)
        timing = new_timing([round(s.budget * 1e9) for s in self.isrs_for(tick)], COLD_CALLS)
        probe = np.zeros(max(len(self.probe_names), 1), dtype=np.float64)
        return board.new_inputs(), state, params, board.new_outputs(), counters, timing, probe


def declared_divisors(isrs: tuple[IsrSpec, ...]) -> tuple[int, ...]:
    """Each ISR's divisor at the fast ISR's declared period (its `Firmware.divisors`)."""
    return (1,) + tuple(ticks_per(spec.period, isrs[0].period) for spec in isrs[1:])


def record_from_dict(dtype: np.dtype, values: dict, what: str) -> np.ndarray:
    """A (1,) record of `dtype` filled from `values`; every field must be given, no extra.

    Raises ValueError naming the missing or unknown key, for the scenario loader to report.
    """
    names = set(dtype.names)
    unknown = sorted(set(values) - names)
    missing = sorted(names - set(values))
    if unknown:
        raise ValueError(f"{what}: unknown key {unknown[0]!r}")
    if missing:
        raise ValueError(f"{what}: missing key {missing[0]!r}")
    rec = np.zeros(1, dtype=dtype)
    for k, v in values.items():
        rec[0][k] = v
    return rec
