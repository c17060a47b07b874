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
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from firmware import board
from firmware.isr import IsrSpec
from firmware.scheduler import new_timing


@dataclass(frozen=True)
class Firmware:
    name: str
    isrs: tuple[IsrSpec, ...]        # fast ISR first
    divisors: tuple[int, ...]        # ticks between calls; 1 for the fast ISR
    state_dtype: np.dtype
    params_dtype: np.dtype
    make_params: Callable[[dict, dict], np.ndarray]  # (firmware table, board values) -> params
    make_state: Callable[[np.ndarray], np.ndarray]   # params -> initial state
    tick: Callable
    defaults: dict = field(default_factory=dict)  # the [firmware] keys it accepts, with defaults
    probe_names: tuple[str, ...] = field(default=())
    description: str = ""
    motor_kind: str = ""  # the plant it drives: "srm" | "synrm"

    def new_memory(self, firmware_cfg: dict, board_cfg: dict):
        """Fresh (inputs, state, params, outputs, counters, timing, probe) for one run."""
        cfg = {**self.defaults, **{k: v for k, v in firmware_cfg.items() if k != "name"}}
        params = self.make_params(cfg, board.board_values(board_cfg))
        state = self.make_state(params)
        counters = np.zeros(len(self.isrs), dtype=np.int64)
        timing = new_timing([round(s.budget * 1e9) for s in self.isrs])
        probe = np.zeros(max(len(self.probe_names), 1), dtype=np.float64)
        return board.new_inputs(), state, params, board.new_outputs(), counters, timing, probe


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
