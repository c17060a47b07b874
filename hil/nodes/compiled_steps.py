"""The bus nodes' per-tick work as compiled steps: one numba call per frame instead of ten
Python ones.

A lock-step tick's speed is the round trip PlantSample -> GateCommand, and in Python each
side spent about 8 us a tick in calls (frame to registers, command latch, tick, packing,
row and frame recording), more than the bus itself. Here each side's work per frame is
one compiled call into the same njit functions `FirmwareSide` and `PlantSide` use:

    FirmwareStep.step(can_id, data)  a DriveCommand kept, or a PlantSample run (its held
                                     DriveCommand latched, the ISRs, GateCommand and
                                     DriveStatus packed, the probe row and the sent
                                     frames recorded); returns what to send
    PlantStep.sample_frames()        sensors at t_k, PlantSample(k) packed
    PlantStep.advance()              [t_k, t_k+1] integrated; PlantSample(k) and the
                                     tick's row recorded
    PlantStep.latch(data)            GateCommand(k) checked and latched

(the same calls as PlantSide's, so plant_loop runs either).

Rows go straight into the node's RowSink buffer, sent frames into its SentFrames
records; the Python loop (hil.nodes.compiled_io) only receives, sends and flushes.
They do exactly what the sides do, in the same order, so a run is bit-identical with and
without them (tests/test_compiled_steps.py, and every bus test against the in-process
runner). They cover a run without fault injection (`FirmwareStep.unsupported`,
`PlantStep.unsupported` say why not otherwise): the fault plan acts on frames in Python.

The firmware's `tick` and the motor's kernels are called by name from a module generated
per firmware or motor (hil.nodes.codegen, from hil.nodes.node_templates), as the batch
loop does, so numba caches them.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from hil.bus.native import (
    EAGAIN, FD_BRS, clock_ns, fan_out, frame_of, put_datagram, receive, recv_nowait,
)
from hil.nodes.codegen import NotGeneratable, function_name, generated_module
from hil.nodes.compiled_io import (
    IO_CAN_ID, IO_ERRNO, IO_INJECT, IO_LENGTH, IO_P_FIRST_NS, IO_P_LAST_NS, IO_P_RECEIVE,
    IO_P_SEND, IO_P_WAITING, IO_PEER, IO_PROFILE, IO_RX_FD, IO_SEEN, IO_TOKEN, R_ERROR,
    R_FOREIGN,
)
from hil.nodes.firmware_side import MAX_PENDING, SLOW_DIVISOR, FirmwareSide, _load_command
from hil.nodes.node_templates import FIRMWARE_TEMPLATE, PLANT_TEMPLATE
from hil.nodes.plant_side import BAD_CRC, LATCHED, STALE, PlantSide
from hil.wire import frames

# FirmwareStep.step's answer: what the caller sends (RAN, RAN | STATUS), or why nothing
NOTHING = 0   # a DriveCommand kept, a sample held for its DriveCommand, a stale/short sample
RAN = 1       # a tick ran: gate_buf holds GateCommand(k)
STATUS = 2    # ... and status_buf DriveStatus(k / 10)
GAP = -1      # the sample's tick is ahead of the rows recorded: record the gap, call again
OTHER = -2    # not a PlantSample or a DriveCommand

# the firmware step's int64 link record
(F_LAST_TICK, F_STALE, F_STATUS_ALIVE, F_SEQ, F_PENDING, F_HELD_LEN, F_ROWS, F_ROW_N,
 F_SENT_N, F_WAIT_COMMAND, F_LATEST_ONLY, F_WIDTH, F_GAP_TO) = range(13)
FIRMWARE_LINK = 13
# the plant step's int64 link record (F_ROW_N and F_SENT_N in the same places)
P_LAST_LATCHED, P_BAD_CRC, P_STALE, P_DUPLICATE = 0, 1, 2, 3
P_ROW_N, P_SENT_N = F_ROW_N, F_SENT_N
PLANT_LINK = FIRMWARE_LINK


@njit(cache=True, nogil=True)
def log_frame(ticks, can_ids, lengths, data, link, tick, can_id, buf, length):
    """One sent frame into the SentFrames records at link[F_SENT_N] (padding zeroed)."""
    i = link[F_SENT_N]
    ticks[i] = tick
    can_ids[i] = can_id
    lengths[i] = length
    for b in range(data.shape[1]):
        data[i, b] = buf[b] if b < length else 0
    link[F_SENT_N] = i + 1


@njit(cache=True, nogil=True)
def keep_command(data, n, link, pend_data, pend_seq):
    """FirmwareSide.drive_command: keep DriveCommand bytes until their 1 kHz tick, under
    their alive counter; beyond MAX_PENDING the oldest kept one goes (a dict's order:
    an alive counter already kept keeps its place)."""
    alive = data[6] if n > 6 else 0
    if pend_seq[alive] == 0:
        link[F_SEQ] += 1
        pend_seq[alive] = link[F_SEQ]
        link[F_PENDING] += 1
    for b in range(frames.DRIVE_COMMAND_LEN):
        pend_data[alive, b] = data[b] if b < n else 0
    if link[F_PENDING] > MAX_PENDING:
        oldest = -1
        for a in range(256):
            if pend_seq[a] != 0 and (oldest < 0 or pend_seq[a] < pend_seq[oldest]):
                oldest = a
        pend_seq[oldest] = 0
        link[F_PENDING] -= 1


@njit(cache=True, nogil=True)
def latch_command(k, inputs, link, pend_data, pend_seq):
    """FirmwareSide._latch_command: DriveCommand(k / 10) into the input registers (in real
    time, if it is not there, the newest one kept)."""
    alive = (k // SLOW_DIVISOR) & 0xFF
    if pend_seq[alive] == 0:
        if not link[F_LATEST_ONLY] or link[F_PENDING] == 0:
            return
        for a in range(256):
            if pend_seq[a] > pend_seq[alive]:
                alive = a
    pend_seq[alive] = 0
    link[F_PENDING] -= 1
    _load_command(pend_data[alive], inputs)


@njit(cache=True, nogil=True)
def sample_tick(buf, n, last_tick, codes):
    """FirmwareSide.next_tick: the tick a PlantSample would run, -1 for none."""
    if n < frames.PLANT_SAMPLE_LEN:
        return np.int64(-1)
    tick, ok = frames.unpack_plant_sample(buf, codes)
    if not ok:
        return last_tick + 1
    return tick if tick > last_tick else np.int64(-1)


@njit(cache=True, nogil=True)
def tick_of(data):
    """The tick of a GateCommand or PlantSample payload (its first 4 bytes, little-endian)."""
    return (np.int64(data[0]) | (np.int64(data[1]) << 8) | (np.int64(data[2]) << 16)
            | (np.int64(data[3]) << 24))


@njit(cache=True, nogil=True)
def latch_gate(data, n, k, gate, next_gate, link):
    """PlantSide.latch: GateCommand(k - 1) for the next tick, or BAD_CRC / STALE (counted)."""
    if n < frames.GATE_COMMAND_LEN:
        link[P_BAD_CRC] += 1  # unpack_gate_command's short-frame answer: CRC not ok
        return BAD_CRC
    tick, ok = frames.unpack_gate_command(data, next_gate)
    if not ok:
        link[P_BAD_CRC] += 1
        return BAD_CRC
    if tick == link[P_LAST_LATCHED]:
        link[P_DUPLICATE] += 1
        return STALE
    if tick != (k - 1) & 0xFFFFFFFF:
        link[P_STALE] += 1
        return STALE
    for i in range(4):
        gate[i] = next_gate[i]
    link[P_LAST_LATCHED] = tick
    return LATCHED


@njit(cache=True, nogil=True)
def lap(io, stage):
    """Profile (io[IO_PROFILE] set): the time since the last lap goes to `stage` (an io
    index), from the first lap after io[IO_P_FIRST_NS] is set on. Free when not profiling."""
    if io[IO_PROFILE]:
        now = clock_ns()
        if io[IO_P_FIRST_NS]:
            io[stage] += now - io[IO_P_LAST_NS]
        io[IO_P_LAST_NS] = now


@njit(cache=True, nogil=True)
def receive_lap(io, rxbuf, spin_ns):
    """native.receive, its time profiled as receive (a datagram was queued) or waiting."""
    n = recv_nowait(io[IO_RX_FD], rxbuf)
    if n != -EAGAIN:
        lap(io, IO_P_RECEIVE)
        return n
    n = receive(io[IO_RX_FD], rxbuf, spin_ns)
    lap(io, IO_P_WAITING)
    return n


@njit(cache=True, nogil=True)
def injected(io):
    """A datagram Python put in rxbuf from the bus's backlog (hil.nodes.compiled_io): its
    length; -1 when the one before was handled (the loop then returns R_INJECTED, so
    that Python injects the next one and the order holds); 0 when there is none."""
    n = io[IO_INJECT]
    if n > 0:
        io[IO_INJECT] = -1
        return n
    if n < 0:
        io[IO_INJECT] = 0
    return n


@njit(cache=True, nogil=True)
def read_frame(io, rxbuf, n):
    """(answer, can_id, data length) of a received datagram: answer -1 for a frame to
    handle, R_ERROR for a failed receive (io[IO_ERRNO]), R_FOREIGN for a datagram that is
    not the local bus's (io[IO_LENGTH])."""
    if n < 0:
        io[IO_ERRNO] = -n
        return R_ERROR, np.int64(0), np.int64(0)
    can_id, length, _flags = frame_of(rxbuf, n)
    if can_id < 0:
        io[IO_LENGTH] = n
        return R_FOREIGN, can_id, length
    return np.int64(-1), can_id, length


@njit(cache=True, nogil=True)
def send_datagram(io, txbuf, can_id, kind, payload, length, peer_fds, accepts, generation):
    """A frame's datagram to the peers that listen to kind `kind` (native.fan_out); True
    when a peer's queue or the membership needs Python (io[IO_CAN_ID], io[IO_PEER] say
    which frame and from which peer on: LocalBus.send_rest finishes it)."""
    put_datagram(txbuf, io[IO_TOKEN], can_id, FD_BRS, payload, length)
    p = fan_out(txbuf, kind, peer_fds, accepts, generation, io[IO_SEEN])
    lap(io, IO_P_SEND)
    if p < 0:
        return False
    io[IO_CAN_ID] = can_id
    io[IO_PEER] = p
    return True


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
    its link record."""

    def __init__(self, sink, sent):
        self.sink, self.sent = sink, sent

    def begin_block(self) -> None:
        """Take the sinks' fill levels (after a flush or a Python-side write)."""
        self.link[F_ROW_N] = self.sink.filled
        self.link[F_SENT_N] = self.sent.filled

    def end_block(self) -> None:
        """Give the sinks the rows and frames written since begin_block."""
        self.sink.filled = int(self.link[F_ROW_N])
        self.sent.filled = int(self.link[F_SENT_N])

    def flush(self, room: int = 2) -> None:
        """Write each sink that has no room left (at most `room` free sent-frame
        records) to its file, as its own add() would: rows every flush_rows rows."""
        self.end_block()
        if self.sink.filled == len(self.sink.buffer):
            self.sink.flush()
        if self.sent.filled >= len(self.sent.ticks) - room:
            self.sent.flush()
        self.begin_block()


class FirmwareStep(_Recording):
    """A FirmwareSide's frame handling as one compiled call (`step`), recording into a
    node's RowSink (probe rows) and SentFrames. `sync()` writes the side's Python state
    (last tick, stale samples, status alive counter, pending commands) back at the end."""

    @staticmethod
    def unsupported(side: FirmwareSide, newest_only: bool = False) -> str | None:
        """None if `side` can run through a FirmwareStep, else why not (one line)."""
        if side.gate_faults.idx or side.status_faults.idx or side.command_faults.idx:
            return "the scenario injects bus faults (they act on frames in Python)"
        if newest_only:
            return "newest_only (the sample queue is drained in Python)"
        try:
            function_name(side.firmware.tick)
        except NotGeneratable as exc:
            return str(exc)
        return None

    def __init__(self, side: FirmwareSide, sink, sent, *, wait_command: bool, latest_only: bool):
        fw_module, fw_name = function_name(side.firmware.tick)
        source = FIRMWARE_TEMPLATE.format(fw_module=fw_module, fw_name=fw_name, slow=SLOW_DIVISOR,
                                           digest="{digest}")
        stem = f"{fw_module}_{fw_name}".replace(".", "_")
        module = generated_module("node", f"firmware_{stem}", source, (fw_module,))
        self._compiled, self.native_run = module.step, module.run
        super().__init__(sink, sent)
        self.side = side
        self.link = np.zeros(FIRMWARE_LINK, dtype=np.int64)
        self.link[F_LAST_TICK] = side.last_tick
        self.link[F_STALE] = side.stale_samples
        self.link[F_STATUS_ALIVE] = side.status_alive
        self.link[F_WAIT_COMMAND] = int(wait_command)
        self.link[F_LATEST_ONLY] = int(latest_only)
        self.link[F_WIDTH] = len(sink.columns)
        self.pend_data = np.zeros((256, frames.DRIVE_COMMAND_LEN), dtype=np.uint8)
        self.pend_seq = np.zeros(256, dtype=np.int64)
        for data in side._pending.values():  # commands kept before (none in a node's run)
            keep_command(data, len(data), self.link, self.pend_data, self.pend_seq)
        self.held = np.zeros(64, dtype=np.uint8)
        self.rx = np.zeros(64, dtype=np.uint8)
        self._codes = np.zeros(6, dtype=np.int32)
        self._gate = np.zeros(4, dtype=np.int32)
        self.begin_block()

    def step(self, can_id: int, data) -> int:
        """Handle one received frame (see the module docstring); NOTHING, RAN[|STATUS], OTHER.

        A GAP (ticks without a PlantSample before this one: the probe rows hold, as
        firmware_loop records them) is filled here and the frame handled again (keeping
        a DriveCommand twice is keeping it once). The frames packed are logged as sent:
        `unlog` them if their send fails."""
        s = self.side
        buf = data if isinstance(data, np.ndarray) else np.frombuffer(data, dtype=np.uint8)
        if self.link[F_ROW_N] == len(self.sink.buffer) or self.link[F_SENT_N] >= len(self.sent.ticks) - 2:
            self.flush()  # before, not after: the frames this call logs stay unlogable
        while True:
            out = self._compiled(can_id, buf, len(buf), s.inputs, s.state, s.params, s.outputs,
                                 s.counters, s.timing, s.probe, self.link, self.pend_data,
                                 self.pend_seq, self.held, self.rx, self._codes, self._gate,
                                 s.gate_buf, s.status_buf, self.sink.buffer, self.sent.ticks,
                                 self.sent.can_ids, self.sent.lengths, self.sent.data)
            if out != GAP:
                break
            self.end_block()
            width = len(self.sink.columns)
            while self.link[F_ROWS] < self.link[F_GAP_TO]:
                self.sink.add(s.probe[:width])
                self.link[F_ROWS] += 1
            self.begin_block()
        return int(out)

    def warm_up(self) -> None:
        """Compile (or load) every function of the step: runs this side's next PlantSample
        through it, so call it on a throwaway side. `run` is called with nothing to do."""
        from hil.nodes.compiled_io import IO_INJECT, R_INJECTED, idle_head

        head = idle_head()
        head[0][IO_INJECT] = -1  # "an injected datagram was handled": it returns at once
        if self.native_run(*head, *self.native_tail()) != R_INJECTED:
            raise RuntimeError("FirmwareStep.warm_up: the compiled loop did not return at once")

    def native_tail(self) -> tuple:
        """The arguments of the generated `run` after the I/O ones (hil.nodes.compiled_io)."""
        s, sent = self.side, self.sent
        return (s.inputs, s.state, s.params, s.outputs, s.counters, s.timing, s.probe,
                self.link, self.pend_data, self.pend_seq, self.held, self.rx, self._codes,
                self._gate, s.gate_buf, s.status_buf, self.sink.buffer, sent.ticks,
                sent.can_ids, sent.lengths, sent.data)

    def unlog(self, n: int) -> None:
        """Take back the last `n` frames this step logged as sent (their send failed)."""
        self.link[F_SENT_N] -= n

    @property
    def last_tick(self) -> int:
        return int(self.link[F_LAST_TICK])

    def sync(self) -> None:
        """The side's Python state from the step's (for its counters and a later run)."""
        self.end_block()
        s = self.side
        s.last_tick = int(self.link[F_LAST_TICK])
        s.stale_samples = int(self.link[F_STALE])
        s.status_alive = int(self.link[F_STATUS_ALIVE])
        kept = sorted((int(self.pend_seq[a]), a) for a in range(256) if self.pend_seq[a])
        s._pending = {a: self.pend_data[a].copy() for _, a in kept}


class PlantStep(_Recording):
    """A PlantSide's per-tick work without faults as compiled calls, recording into a
    node's RowSink and SentFrames. `sync()` writes the side's counters and tick back."""

    @staticmethod
    def unsupported(side: PlantSide) -> str | None:
        """None if `side` can run through a PlantStep, else why not (one line)."""
        if side.plan:
            return "the scenario injects faults (they act on frames and sensors in Python)"
        try:
            for kernel in (side.plant.kernel_step, side.plant.kernel_measure):
                function_name(kernel)
        except NotGeneratable as exc:
            return str(exc)
        return None

    def __init__(self, side: PlantSide, sink, sent):
        plant_module = side.plant.module.__name__
        source = PLANT_TEMPLATE.format(plant_module=plant_module, digest="{digest}")
        module = generated_module("node", f"plant_{plant_module.replace('.', '_')}", source,
                                  (plant_module, "plant.sensors"))
        self._sample, self._advance, self.native_run = module.sample, module.advance, module.run
        super().__init__(sink, sent)
        self.side = side
        self.link = np.zeros(PLANT_LINK, dtype=np.int64)
        self.link[P_LAST_LATCHED] = side._last_latched
        self.link[P_BAD_CRC] = side.bad_gate_crc
        self.link[P_STALE] = side.stale_gates
        self.link[P_DUPLICATE] = side.duplicate_gates
        self._next_gate = np.zeros(4, dtype=np.int32)
        self.k = side.k  # the tick being worked on
        self.begin_block()

    def warm_up(self, gate_command) -> None:
        """Compile (or load) every function of the step: one tick of this side (call it on
        a throwaway side) and `run` with no tick to run."""
        from hil.nodes.compiled_io import R_DONE, idle_head

        self.sample_frames()
        self.advance()
        self.latch(gate_command)
        if self.native_run(*idle_head(), *self.native_tail()) != R_DONE:  # K = K_END = 0
            raise RuntimeError("PlantStep.warm_up: the compiled loop did not return at once")

    def native_tail(self) -> tuple:
        """The arguments of the generated `run` after the I/O ones (hil.nodes.compiled_io)."""
        s, p, sent = self.side, self.side.plant, self.sent
        return (p.x, p.p, p.m, p.sp, p.rng, p.codes, p.y, s.gate, self._next_gate, p.tick,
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
        buf = data if isinstance(data, np.ndarray) else np.frombuffer(data, dtype=np.uint8)
        return int(latch_gate(buf, len(buf), self.k, self.side.gate, self._next_gate, self.link))

    def sync(self) -> None:
        """The side's counters and tick from the step's."""
        self.end_block()
        s = self.side
        s._last_latched = int(self.link[P_LAST_LATCHED])
        s.bad_gate_crc = int(self.link[P_BAD_CRC])
        s.stale_gates = int(self.link[P_STALE])
        s.duplicate_gates = int(self.link[P_DUPLICATE])
        s.k = s.plant.k = self.k
        s._fw_last = self.k - 1
