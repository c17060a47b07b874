"""The plant's side of the link: sample -> PlantSample, GateCommand -> latched gates.

Shared by the `hil plant` bus node, the in-process runner and replay, so that they are
bit-identical by construction. Per tick k: `sample()` samples the sensors at t_k and
packs PlantSample(k); `advance()` integrates [t_k, t_k+1] under the gates latched at t_k
(GateCommand(k-1); all off for k = 0) and returns the tick's row of signals (the caller
keeps it: in memory, or streamed to disk by a node); `latch()` takes GateCommand(k) for
the next tick.

One row per tick (`signal_names`): the plant's true state at t_k (`STATE_NAMES` of the
motor), the tick's outputs (`OUTPUT_NAMES`: mean applied phase voltages, torques...) and
the gate command applied during the tick.
"""
from __future__ import annotations

import numpy as np

from hil.nodes.firmware_side import as_u8
from hil.wire import frames
from plant import Plant

GATE_NAMES = ("gate_a", "gate_b", "gate_c", "gate_mode")
LATCHED, BAD_CRC, STALE = 0, 1, 2  # outcomes of PlantSide.latch


def plant_from_scenario(scenario) -> Plant:
    s = scenario.section
    return Plant(s("motor"), s("mechanics"), s("load"), s("converter"), s("sensors"),
                 seed=int(s("scenario")["seed"]), tick=scenario.tick)


class PlantSide:
    """One plant, its latched gate command and its per-tick signal record."""

    def __init__(self, scenario):
        self.plant = plant_from_scenario(scenario)
        self.gate = np.zeros(4, dtype=np.int32)        # applied during the current tick
        self._next_gate = np.zeros(4, dtype=np.int32)
        self.sample_buf = np.zeros(frames.PLANT_SAMPLE_LEN, dtype=np.uint8)
        p = self.plant
        self.signal_names = tuple(p.state_names) + tuple(p.output_names) + GATE_NAMES
        self._nx, self._ny = len(p.state_names), len(p.output_names)
        self.row = np.zeros(len(self.signal_names), dtype=np.float64)
        self.k = 0              # the tick being worked on
        self.bad_gate_crc = 0   # GateCommands refused for a bad CRC
        self.stale_gates = 0    # GateCommands for another tick than the current one

    def sample(self) -> np.ndarray:
        """PlantSample(k) bytes at t_k (buffer reused: copy to keep)."""
        codes = self.plant.sample()
        frames.pack_plant_sample(self.k, codes, self.sample_buf)
        self.row[:self._nx] = self.plant.x
        return self.sample_buf

    def advance(self) -> np.ndarray:
        """Integrate [t_k, t_k+1] under the latched gates; the tick's row (a view)."""
        self.plant.step(self.gate)
        self.row[self._nx:self._nx + self._ny] = self.plant.y
        self.row[self._nx + self._ny:] = self.gate
        self.k += 1
        return self.row

    def latch(self, data) -> int:
        """Take GateCommand(k-1) (the tick just integrated) for the next tick.

        Returns LATCHED, or BAD_CRC / STALE (latching nothing, counted) for a frame with a
        bad CRC or a command of another tick."""
        tick, ok = frames.unpack_gate_command(as_u8(data), self._next_gate)
        if not ok:
            self.bad_gate_crc += 1
            return BAD_CRC
        if tick != (self.k - 1) & 0xFFFFFFFF:
            self.stale_gates += 1
            return STALE
        self.gate[:] = self._next_gate
        return LATCHED
