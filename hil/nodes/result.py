"""What a run produces, whatever ran it: frames, signals, ISR timing, counters, facts.

`FrameLog` keeps every frame of a run in preallocated arrays, in the canonical order of a
lock-step tick (DriveCommand(m), PlantSample(k), GateCommand(k), DriveStatus(m)), so two
runs can be compared frame by frame and written to trace files without Python objects
per frame. `RunResult` is what the in-process runner and `hil run` return and what
`hil.report` writes out.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hil import resident
from hil.wire import frames

MAX_FRAME = 16  # [bytes] longest frame of the wire format

# order of the frames of one tick in a trace: the lock-step order
RANK = {frames.DRIVE_COMMAND_ID: 0, frames.PLANT_SAMPLE_ID: 1,
        frames.GATE_COMMAND_ID: 2, frames.DRIVE_STATUS_ID: 3}


class FrameLog:
    """Frames of a run: tick, CAN ID, length and payload per row."""

    def __init__(self, ticks: int, slow: int):
        """Room for `ticks` ticks at `slow` ticks a host period (Scenario.slow_divisor): a
        PlantSample and a GateCommand a tick, a DriveCommand and a DriveStatus a period."""
        capacity = max(16, int(ticks) * 2 + 2 * (int(ticks) // int(slow) + 1) + 8)
        # resident now: the compiled loops write them tick by tick (hil.resident)
        self.tick = resident.zeros(capacity, dtype=np.int64)
        self.can_id = resident.zeros(capacity, dtype=np.int32)
        self.length = resident.zeros(capacity, dtype=np.int8)
        self.data = resident.zeros((capacity, MAX_FRAME), dtype=np.uint8)
        self.n = 0

    def add(self, tick: int, can_id: int, payload) -> None:
        if self.n == len(self.tick):
            self._grow()
        i = self.n
        length = len(payload)
        self.tick[i] = tick
        self.can_id[i] = can_id
        self.length[i] = length
        self.data[i, :length] = payload
        self.n = i + 1

    def _grow(self) -> None:
        for name in ("tick", "can_id", "length", "data"):
            a = getattr(self, name)
            b = np.zeros((2 * a.shape[0],) + a.shape[1:], dtype=a.dtype)
            b[:a.shape[0]] = a
            setattr(self, name, b)

    def sort_canonical(self) -> None:
        """Put the frames in canonical order: by tick, then RANK within a tick (stable)."""
        n = self.n
        ids = self.can_id[:n]
        rank = np.full(n, len(RANK), dtype=np.int64)  # an ID not in RANK: after the others
        for can_id, r in RANK.items():
            rank[ids == can_id] = r
        order = np.lexsort((np.arange(n), rank, self.tick[:n]))
        for name in ("tick", "can_id", "length", "data"):
            a = getattr(self, name)
            a[:n] = a[:n][order]

    def __len__(self) -> int:
        return self.n

    def rows(self):
        """(tick, can_id, payload bytes) per frame, in order."""
        for i in range(self.n):
            yield int(self.tick[i]), int(self.can_id[i]), bytes(self.data[i, :self.length[i]])

    def record_ticks(self, ticks, can_ids, lengths, data) -> None:
        """Append frames given as arrays (a TraceMerger's sink: hil.nodes.recorder)."""
        m = len(ticks)
        while self.n + m > len(self.tick):
            self._grow()
        i, width = self.n, min(data.shape[1], MAX_FRAME)
        self.tick[i:i + m] = ticks
        self.can_id[i:i + m] = can_ids
        self.length[i:i + m] = lengths
        self.data[i:i + m, :width] = data[:, :width]
        self.n = i + m

    def pairs_of(self, can_ids) -> list[tuple[int, bytes]]:
        """(can_id, payload bytes) of the frames with these CAN IDs, in order (the numpy
        selection first: a replay of the firmware's input frames skips the rest unread)."""
        sel = np.nonzero(np.isin(self.can_id[:self.n], list(can_ids)))[0]
        data, lengths = self.data[sel], self.length[sel].tolist()
        return [(c, data[j, :lengths[j]].tobytes()) for j, c in enumerate(self.can_id[sel].tolist())]

    def of_id(self, can_id: int):
        """(ticks, payloads[n, length]) of the frames with one CAN ID."""
        sel = np.nonzero(self.can_id[:self.n] == can_id)[0]
        length = int(self.length[sel[0]]) if len(sel) else 0
        return self.tick[sel].copy(), self.data[sel, :length].copy()

    def equals(self, other: "FrameLog") -> bool:
        n = self.n
        return (n == other.n and np.array_equal(self.tick[:n], other.tick[:n])
                and np.array_equal(self.can_id[:n], other.can_id[:n])
                and np.array_equal(self.length[:n], other.length[:n])
                and np.array_equal(self.data[:n], other.data[:n]))

    def write_trace(self, out_dir, ts: float, **options) -> None:
        """The trace files of these frames in out_dir (virtual timestamps; `options`:
        TraceWriter's, by default trace.log and trace.blf)."""
        from hil.wire.trace import TraceWriter

        n = self.n
        with TraceWriter(out_dir, ts=ts, **options) as writer:
            writer.record_ticks(self.tick[:n], self.can_id[:n], self.length[:n], self.data[:n])


@dataclass
class RunResult:
    scenario: object
    transport: str
    ticks: int
    wall_time: float  # [s]
    signals: dict
    frames: FrameLog | None
    timing: np.ndarray  # firmware.scheduler timing record, one row per ISR
    isr_specs: tuple
    counters: dict = field(default_factory=dict)
    error: str | None = None  # set when the run failed; the rest holds what was recorded

    @property
    def simulated_time(self) -> float:
        return self.ticks * self.scenario.tick  # [s]

    @property
    def realtime_factor(self) -> float:
        return self.simulated_time / self.wall_time if self.wall_time > 0 else float("inf")
