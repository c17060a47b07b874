"""The bus nodes' per-tick work as compiled calls: one numba call per frame instead of ten
Python ones.

A lock-step tick's speed is the round trip PlantSample -> GateCommand, and in Python each
side spent about 8 us a tick in calls (frame to registers, command latch, tick, packing,
row and frame recording), more than the bus itself. `FirmwareStep` and `PlantStep` run
a side's work through hil.nodes.node_loops bound to the drive (hil.nodes.binding), on
the side's own records (its link record, command queue, gate latch), so the Python side
and the step are one state:

    FirmwareStep.step(can_id, data)  a DriveCommand kept, or a PlantSample run (its held
                                     DriveCommand latched, the ISRs, GateCommand and
                                     DriveStatus packed, the probe row and the sent
                                     frames recorded); returns what to send
    PlantStep.sample_frames()        sensors at t_k, PlantSample(k) packed
    PlantStep.advance()              [t_k, t_k+1] integrated; PlantSample(k) and the
                                     tick's row recorded
    PlantStep.latch(data)            GateCommand(k) checked and latched

(the same calls as PlantSide's, so plant_loop runs either), and each hands its bound
`run` (the loop with the local bus's I/O compiled too) to hil.nodes.compiled_io.

Rows go straight into the node's RowSink buffer, sent frames into its SentFrames
records. They cover a run without fault injection (`FirmwareStep.unsupported`,
`PlantStep.unsupported` say why not otherwise): the fault plan acts on frames in Python.

`firmware_loops` and `step_records` are what a FirmwareStep binds and allocates; the
re-run of a run's over-budget calls (hil.overrun_check) drives node_loops'
firmware_replay with them.
"""
from __future__ import annotations

import numpy as np

from hil.nodes import node_loops
from hil.nodes.binding import NotBindable, bind, importable
from hil.nodes.firmware_side import (
    F_ROW_N, F_ROWS, F_GAP_TO, F_SENT_N, F_WAIT_COMMAND, F_WIDTH, FirmwareSide,
)
from hil.nodes.node_loops import GAP, IO_INJECT, IO_SIZE, P_ROW_N, P_SENT_N, PLANT_LINK, R_DONE, R_INJECTED, STATUS
from hil.nodes.plant_side import PlantSide
from hil.bus.local import DATAGRAM_SIZE
from hil.wire import frames


def idle_head() -> tuple:
    """The I/O arguments of a bound `run` with no socket and no peer (warm-up calls)."""
    return (np.zeros(IO_SIZE, dtype=np.int64), np.zeros(DATAGRAM_SIZE + 1, dtype=np.uint8),
            np.zeros(DATAGRAM_SIZE, dtype=np.uint8), np.zeros(0, dtype=np.int64),
            np.zeros((0, 2), dtype=np.int64), np.zeros(1, dtype=np.uint64))


def answer(step, can_id: int, data, send, handle=None) -> int:
    """One frame through a FirmwareStep (`handle`, default its `step`: a profiled loop
    passes a timed one), its answers sent with `send(can_id, data)`: the Python-driven
    loop's body. Frames the step logged but could not send are taken back."""
    out = (handle or step.step)(can_id, data)
    if out > 0:
        unsent = 2 if out & STATUS else 1
        try:
            send(frames.GATE_COMMAND_ID, step.side.gate_buf)
            unsent -= 1
            if out & STATUS:
                send(frames.DRIVE_STATUS_ID, step.side.status_buf)
                unsent -= 1
        finally:
            if unsent:
                step.unlog(unsent)
    return out


class _Recording:
    """The RowSink and SentFrames a compiled step writes into, and their fill levels in
    its link record (at `row_at`, `sent_at`)."""

    def __init__(self, sink, sent, link, row_at: int, sent_at: int):
        self.sink, self.sent = sink, sent
        self.link, self._row_at, self._sent_at = link, row_at, sent_at
        self.begin_block()

    def begin_block(self) -> None:
        """Take the sinks' fill levels (after a flush or a Python-side write)."""
        self.link[self._row_at] = self.sink.filled
        self.link[self._sent_at] = self.sent.filled

    def end_block(self) -> None:
        """Give the sinks the rows and frames written since begin_block."""
        self.sink.filled = int(self.link[self._row_at])
        self.sent.filled = int(self.link[self._sent_at])

    def flush(self, room: int = 2) -> None:
        """Write each sink that has no room left (at most `room` free sent-frame
        records) to its file, as its own add() would: rows every flush_rows rows."""
        self.end_block()
        if self.sink.filled == len(self.sink.buffer):
            self.sink.flush()
        if self.sent.filled >= len(self.sent.ticks) - room:
            self.sent.flush()
        self.begin_block()

    def sync(self) -> None:
        """The sinks' fill levels from the step's, at the end of a run (also a failed one)."""
        self.end_block()


class FirmwareStep(_Recording):
    """A FirmwareSide's frame handling as one compiled call (`step`), recording into a
    node's RowSink (probe rows) and SentFrames, on the side's own records."""

    @staticmethod
    def unsupported(side: FirmwareSide, newest_only: bool = False) -> str | None:
        """None if `side` can run through a FirmwareStep, else why not (one line)."""
        if side.gate_faults.idx or side.status_faults.idx or side.command_faults.idx:
            return "the scenario injects bus faults (they act on frames in Python)"
        if newest_only:
            return "newest_only (the sample queue is drained in Python)"
        try:
            importable(side.firmware.tick)
        except NotBindable as exc:
            return str(exc)
        return None

    def __init__(self, side: FirmwareSide, sink, sent, *, wait_command: bool, latest_only: bool):
        loops = firmware_loops(side, len(sink.columns), wait_command=wait_command,
                                latest_only=latest_only)
        self._compiled, self.native_run = loops.firmware_step, loops.firmware_run
        self.side = side
        self.held, self.rx, self._codes, self._gate = step_records()
        super().__init__(sink, sent, side.link, F_ROW_N, F_SENT_N)

    def step(self, can_id: int, data) -> int:
        """Handle one received frame (see node_loops.firmware_step); NOTHING, RAN[|STATUS], OTHER.

        A GAP (ticks without a PlantSample before this one: the probe rows hold, as
        firmware_loop records them) is filled here and the frame handled again (keeping
        a DriveCommand twice is keeping it once). The frames packed are logged as sent:
        `unlog` them if their send fails."""
        buf = data if isinstance(data, np.ndarray) else np.frombuffer(data, dtype=np.uint8)
        link = self.link
        if link[F_ROW_N] == len(self.sink.buffer) or link[F_SENT_N] >= len(self.sent.ticks) - 2:
            self.flush()  # before, not after: the frames this call logs stay unlogable
        while True:
            out = self._compiled(can_id, buf, len(buf), *self._tail())
            if out != GAP:
                break
            self.end_block()
            width = len(self.sink.columns)
            while link[F_ROWS] < link[F_GAP_TO]:
                self.sink.add(self.side.probe[:width])
                link[F_ROWS] += 1
            self.begin_block()
        return int(out)

    def _tail(self) -> tuple:
        s, sent = self.side, self.sent
        return (s.inputs, s.state, s.params, s.outputs, s.counters, s.timing, s.probe,
                self.link, s.queue, s.pend_data, s.pend_seq, self.held, self.rx, self._codes,
                self._gate, s.gate_buf, s.status_buf, self.sink.buffer, sent.ticks,
                sent.can_ids, sent.lengths, sent.data)

    def warm_up(self) -> None:
        """Compile (or load) the bound `run` (and the step it calls): it is called with
        nothing to do and returns at once."""
        head = idle_head()
        head[0][IO_INJECT] = -1  # "an injected datagram was handled": it returns at once
        if self.native_run(*head, *self.native_tail()) != R_INJECTED:
            raise RuntimeError("FirmwareStep.warm_up: the compiled loop did not return at once")

    def native_tail(self) -> tuple:
        """The arguments of the bound `run` after the I/O ones (hil.nodes.compiled_io)."""
        return self._tail()

    def unlog(self, n: int) -> None:
        """Take back the last `n` frames this step logged as sent (their send failed)."""
        self.link[F_SENT_N] -= n

    @property
    def last_tick(self) -> int:
        return self.side.last_tick


def firmware_loops(side: FirmwareSide, width: int, *, wait_command: bool, latest_only: bool):
    """node_loops' firmware functions bound to `side`'s firmware, its link record set for
    them: whether a 1 kHz sample waits for its DriveCommand, whether only the newest
    command kept is latched, and the probe row's `width`."""
    side.latest_only = latest_only
    side.link[F_WAIT_COMMAND] = int(wait_command)
    side.link[F_WIDTH] = width
    return bind(node_loops, node_loops.FIRMWARE_FUNCTIONS, {"firmware_tick": side.firmware.tick})


def step_records() -> tuple:
    """A firmware step's own records: the held sample, the received frame, the CRC codes,
    the gate command."""
    return (np.zeros(64, dtype=np.uint8), np.zeros(64, dtype=np.uint8),
            np.zeros(6, dtype=np.int32), np.zeros(4, dtype=np.int32))


class PlantStep(_Recording):
    """A PlantSide's per-tick work without faults as compiled calls, recording into a
    node's RowSink and SentFrames. `sync()` writes the side's tick back."""

    @staticmethod
    def unsupported(side: PlantSide) -> str | None:
        """None if `side` can run through a PlantStep, else why not (one line)."""
        if side.plan:
            return "the scenario injects faults (they act on frames and sensors in Python)"
        try:
            for kernel in (side.plant.kernel_step, side.plant.kernel_measure):
                importable(kernel)
        except NotBindable as exc:
            return str(exc)
        return None

    def __init__(self, side: PlantSide, sink, sent):
        plant = side.plant
        loops = bind(node_loops, node_loops.PLANT_FUNCTIONS,
                     {"plant_measure": plant.kernel_measure, "plant_step": plant.kernel_step})
        self._sample, self._advance, self.native_run = (loops.plant_sample, loops.plant_advance,
                                                        loops.plant_run)
        self.side = side
        self._next_gate = np.zeros(4, dtype=np.int32)
        self.k = side.k  # the tick being worked on
        super().__init__(sink, sent, np.zeros(PLANT_LINK, dtype=np.int64), P_ROW_N, P_SENT_N)

    def warm_up(self, gate_command) -> None:
        """Compile (or load) every function of the step: one tick of this side (call it on
        a throwaway side) and `run` with no tick to run."""
        self.sample_frames()
        self.advance()
        self.latch(gate_command)
        if self.native_run(*idle_head(), *self.native_tail()) != R_DONE:  # K = K_END = 0
            raise RuntimeError("PlantStep.warm_up: the compiled loop did not return at once")

    def native_tail(self, schedule=None) -> tuple:
        """The arguments of the bound `run` after the I/O ones (hil.nodes.compiled_io)."""
        from hil.nodes.rules import new_schedule

        s, p, sent = self.side, self.side.plant, self.sent
        return (p.x, p.p, p.m, p.sp, p.rng, p.codes, p.y, s.gate, self._next_gate,
                s.latch_record, new_schedule() if schedule is None else schedule, p.tick,
                s.sample_buf, s.row, self.sink.buffer, self.link, sent.ticks, sent.can_ids,
                sent.lengths, sent.data)

    def sample_frames(self) -> tuple:
        """PlantSample(k) at t_k (in the side's sample_buf), as PlantSide.sample_frames."""
        s, p = self.side, self.side.plant
        self._sample(self.k, p.x, p.p, p.m, p.sp, p.rng, p.codes, s.sample_buf, s.row)
        return (s.sample_buf,)

    def advance(self) -> None:
        """Integrate [t_k, t_k+1] and record the tick (PlantSample(k) as sent, the row)."""
        s, p, sent = self.side, self.side.plant, self.sent
        self._advance(self.k, p.x, p.p, s.gate, p.tick, p.y, s.row, self.sink.buffer, self.link,
                      s.sample_buf, sent.ticks, sent.can_ids, sent.lengths, sent.data)
        self.k += 1
        if self.link[P_ROW_N] == len(self.sink.buffer) or self.link[P_SENT_N] == len(sent.ticks):
            self.flush(room=1)

    def latch(self, data) -> int:
        """GateCommand(k - 1) for tick k: LATCHED, BAD_CRC or STALE, as PlantSide.latch."""
        self.side.k = self.k
        return self.side.latch(data)

    def sync(self) -> None:
        """The side's tick from the step's."""
        self.end_block()
        s = self.side
        s.k = s.plant.k = self.k
        s._fw_last = self.k - 1
