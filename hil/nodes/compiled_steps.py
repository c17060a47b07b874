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
per firmware or motor (hil.nodes.codegen), as the batch loop does, so numba caches them.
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


_FIRMWARE_TEMPLATE = '''"""Generated by hil.nodes.compiled_steps: the firmware node step of {fw_module}.{fw_name}.

Do not edit: regenerated whenever a source it depends on changes (hash {digest}).
"""
from numba import njit

from hil.nodes.compiled_io import (
    IO_P_DECODE, IO_P_FIRST_NS, IO_P_LAST_NS, IO_P_RECEIVE, IO_P_WAITING, IO_PROFILE,
)
from hil.nodes.compiled_steps import (
    F_GAP_TO, F_HELD_LEN, F_LAST_TICK, F_ROWS, F_ROW_N, F_SENT_N, F_STALE, F_STATUS_ALIVE,
    F_WAIT_COMMAND, F_WIDTH, GAP, NOTHING, OTHER, RAN, STATUS, keep_command, latch_command,
    injected, lap, log_frame, read_frame, receive_lap, sample_tick, send_datagram,
)
from hil.bus.native import (
    DATA_OFFSET, EAGAIN, clock_ns, poll_in,
    recv_nowait, sleep_until_ns,
)
from hil.nodes.compiled_io import (
    IO_CAN_ID, IO_EVERY_TICK, IO_IDLE_MS, IO_LAST, IO_LENGTH,
    IO_RX_FD, IO_SAMPLED, IO_SPIN_NS, IO_STATUS, IO_TICKED, IO_TICKS,
    IO_UNKNOWN, IO_NEXT_NS, IO_REALTIME, IO_TS_NS, R_DONE, R_FLUSH, R_GAP,
    R_IDLE, R_INJECTED, R_SEND, R_TICK, SLEEP_MARGIN_NS,
)
from hil.nodes.firmware_side import _emit, _load_sample
from hil.wire.frames import (
    DRIVE_COMMAND_ID, DRIVE_STATUS_ID, DRIVE_STATUS_LEN, GATE_COMMAND_ID, GATE_COMMAND_LEN,
    PLANT_SAMPLE_ID,
)
from {fw_module} import {fw_name} as firmware_tick

SLOW = {slow}


@njit(cache=True, nogil=True)
def step(can_id, data, n, inputs, state, params, outputs, counters, timing, probe,
         link, pend_data, pend_seq, held, rx, codes, gate, gate_buf, status_buf,
         rows, sent_ticks, sent_ids, sent_lengths, sent_data):
    """One frame, as firmware_loop handles it through FirmwareSide (see compiled_steps)."""
    if can_id == DRIVE_COMMAND_ID:
        keep_command(data, n, link, pend_data, pend_seq)
        n = link[F_HELD_LEN]
        if n == 0:
            return NOTHING
        link[F_HELD_LEN] = 0
        for i in range(n):
            rx[i] = held[i]
    elif can_id == PLANT_SAMPLE_ID:
        n = min(n, rx.shape[0])
        for i in range(n):
            rx[i] = data[i]
    else:
        return OTHER
    sample = rx[:n]
    last = link[F_LAST_TICK]
    k = sample_tick(sample, n, last, codes)
    if k < 0:
        if _load_sample(sample, inputs, codes, last) == -2:
            link[F_STALE] += 1
        return NOTHING
    if link[F_WAIT_COMMAND] and k % SLOW == 0 and pend_seq[(k // SLOW) & 0xFF] == 0:
        for i in range(n):
            held[i] = rx[i]
        link[F_HELD_LEN] = n
        return NOTHING
    if link[F_ROWS] < k:  # nothing changed but the command kept: the caller calls again
        if can_id == DRIVE_COMMAND_ID:  # the held sample, held again
            for i in range(n):
                held[i] = rx[i]
            link[F_HELD_LEN] = n
        link[F_GAP_TO] = k
        return GAP
    k = _load_sample(sample, inputs, codes, last)
    link[F_LAST_TICK] = k
    inputs[0].cmd_fresh = 0
    if k % SLOW == 0:
        latch_command(k, inputs, link, pend_data, pend_seq)
    firmware_tick(inputs, state, params, outputs, counters, timing, probe)
    sent = _emit(inputs, outputs, gate, gate_buf, status_buf, link[F_STATUS_ALIVE])
    log_frame(sent_ticks, sent_ids, sent_lengths, sent_data, link, k, GATE_COMMAND_ID,
              gate_buf, GATE_COMMAND_LEN)
    if sent:
        link[F_STATUS_ALIVE] = (link[F_STATUS_ALIVE] + 1) & 0xFF
        log_frame(sent_ticks, sent_ids, sent_lengths, sent_data, link, k // SLOW * SLOW,
                  DRIVE_STATUS_ID, status_buf, DRIVE_STATUS_LEN)
    r = link[F_ROW_N]
    for i in range(link[F_WIDTH]):
        rows[r, i] = probe[i]
    link[F_ROW_N] = r + 1
    link[F_ROWS] += 1
    return RAN | (STATUS if sent else 0)


@njit(cache=True, nogil=True)
def run(io, rxbuf, txbuf, peer_fds, accepts, generation,
        inputs, state, params, outputs, counters, timing, probe,
        link, pend_data, pend_seq, held, rx, codes, gate, gate_buf, status_buf,
        rows, sent_ticks, sent_ids, sent_lengths, sent_data):
    """firmware_loop with its I/O compiled too (hil.nodes.compiled_io drives it):
    datagrams in, steps, GateCommand/DriveStatus datagrams out, until something needs
    Python (see compiled_io for the io record and the answers)."""
    io[IO_TICKED] = 0
    rows_full = rows.shape[0]
    sent_full = sent_ticks.shape[0] - 2
    while True:
        if link[F_ROW_N] >= rows_full or link[F_SENT_N] >= sent_full:
            return R_FLUSH
        n = injected(io)  # a datagram from the bus's backlog first
        if n < 0:
            return R_INJECTED
        if n == 0:
            n = recv_nowait(io[IO_RX_FD], rxbuf)
            if n != -EAGAIN:  # one was queued
                lap(io, IO_P_RECEIVE)
            else:
                spin = io[IO_SPIN_NS]
                if io[IO_NEXT_NS]:  # real time: sleep to just before the next PlantSample is due
                    wake = io[IO_NEXT_NS] - SLEEP_MARGIN_NS
                    if wake > clock_ns():
                        sleep_until_ns(wake)
                    spin += SLEEP_MARGIN_NS
                n = receive_lap(io, rxbuf, spin)
        if n == 0:
            n = poll_in(io[IO_RX_FD], io[IO_IDLE_MS])
            lap(io, IO_P_WAITING)
            if n == 0:
                return R_IDLE
            if n > 0:
                continue
            return R_IDLE  # poll interrupted (a signal): Python runs its handlers
        answer, can_id, length = read_frame(io, rxbuf, n)
        if answer >= 0:
            return answer
        if can_id != PLANT_SAMPLE_ID and can_id != DRIVE_COMMAND_ID:
            if can_id != GATE_COMMAND_ID and can_id != DRIVE_STATUS_ID:
                io[IO_UNKNOWN] += 1
            continue
        if can_id == PLANT_SAMPLE_ID:
            io[IO_SAMPLED] = 1
            if io[IO_REALTIME]:  # a timer wakes a sleeping core sooner than a datagram does
                io[IO_NEXT_NS] = clock_ns() + io[IO_TS_NS]
            if io[IO_PROFILE] and io[IO_P_FIRST_NS] == 0:  # the profile starts with the first sample
                io[IO_P_FIRST_NS] = io[IO_P_LAST_NS]
        out = step(can_id, rxbuf[DATA_OFFSET:DATA_OFFSET + length], length,
                   inputs, state, params, outputs, counters, timing, probe,
                   link, pend_data, pend_seq, held, rx, codes, gate, gate_buf, status_buf,
                   rows, sent_ticks, sent_ids, sent_lengths, sent_data)
        lap(io, IO_P_DECODE)
        if out == GAP:
            io[IO_CAN_ID] = can_id
            io[IO_LENGTH] = length
            return R_GAP
        if out <= 0:
            continue
        io[IO_TICKS] += 1
        io[IO_TICKED] = 1
        io[IO_STATUS] = 1 if out & STATUS else 0
        if send_datagram(io, txbuf, GATE_COMMAND_ID, 0, gate_buf, GATE_COMMAND_LEN,
                         peer_fds, accepts, generation):
            return R_SEND
        if out & STATUS:
            io[IO_STATUS] = 0
            if send_datagram(io, txbuf, DRIVE_STATUS_ID, 1, status_buf, DRIVE_STATUS_LEN,
                             peer_fds, accepts, generation):
                return R_SEND
        if io[IO_LAST] >= 0 and link[F_LAST_TICK] >= io[IO_LAST]:
            return R_DONE
        if io[IO_EVERY_TICK]:
            return R_TICK
'''

_PLANT_TEMPLATE = '''"""Generated by hil.nodes.compiled_steps: the plant node steps of {plant_module}.

Do not edit: regenerated whenever a source it depends on changes (hash {digest}).
"""
from numba import njit

from hil.bus.native import (
    DATA_OFFSET, clock_ns, poll_in, sleep_until_ns,
)
from hil.nodes.compiled_io import (
    IO_DEADLINE_NS, IO_IDLE_MS, IO_K, IO_K_END,
    IO_MISSED, IO_PHASE, IO_REALTIME, IO_RESYNCS, IO_RX_FD, IO_SLIP_NS,
    IO_SPIN_NS, IO_T0_NS, IO_TS_NS, IO_WAIT_NS, IO_WAKE_NS, PHASE_ADVANCE,
    PHASE_SAMPLE, PHASE_WAIT, R_DONE, R_FLUSH, R_IDLE, R_INJECTED, R_SEND,
    R_SLEEP, SLEEP_MARGIN_NS, SPIN_LIMIT_NS,
)
from hil.nodes.compiled_io import IO_P_DECODE, IO_P_PLANT, IO_P_WAITING
from hil.nodes.compiled_steps import (
    F_ROW_N, F_SENT_N, LATCHED, injected, lap, latch_gate, log_frame, read_frame, receive_lap,
    send_datagram, tick_of,
)
from hil.wire.frames import (
    GATE_COMMAND_ID, PLANT_SAMPLE_ID, PLANT_SAMPLE_LEN, pack_plant_sample,
)
from plant.sensors import sample as sensor_sample
from {plant_module} import measure as plant_measure, step as plant_step


@njit(cache=True, nogil=True)
def sample(k, x, p, m, sp, rng, codes, sample_buf, row):
    """PlantSide.sample_frames without faults: the sensors at t_k, PlantSample(k)."""
    plant_measure(x, p, m)
    sensor_sample(m, sp, rng, codes)
    pack_plant_sample(k, codes, sample_buf)
    for i in range(x.shape[0]):
        row[i] = x[i]


@njit(cache=True, nogil=True)
def advance(k, x, p, gate, ts, y, row, rows, link, sample_buf,
            sent_ticks, sent_ids, sent_lengths, sent_data):
    """PlantSide.advance without faults: [t_k, t_k+1] under the latched gates, the row;
    PlantSample(k) logged as sent (advance runs after its send succeeded)."""
    log_frame(sent_ticks, sent_ids, sent_lengths, sent_data, link, k, PLANT_SAMPLE_ID,
              sample_buf, PLANT_SAMPLE_LEN)
    plant_step(x, p, gate, k * ts, ts, y)
    nx = x.shape[0]
    ny = y.shape[0]
    for i in range(ny):
        row[nx + i] = y[i]
    for i in range(4):
        row[nx + ny + i] = gate[i]
    r = link[F_ROW_N]
    for i in range(row.shape[0]):
        rows[r, i] = row[i]
    link[F_ROW_N] = r + 1


@njit(cache=True, nogil=True)
def run(io, rxbuf, txbuf, peer_fds, accepts, generation,
        x, p, m, sp, rng, codes, y, gate, next_gate, ts, sample_buf, row, rows, link,
        sent_ticks, sent_ids, sent_lengths, sent_data):
    """plant_loop with its I/O compiled too (hil.nodes.compiled_io drives it), tick
    io[IO_K] on, phase by phase, until something needs Python."""
    rows_full = rows.shape[0]
    sent_full = sent_ticks.shape[0]
    ts_ns = io[IO_TS_NS]
    while io[IO_K] < io[IO_K_END]:
        k = io[IO_K]
        if io[IO_PHASE] == PHASE_SAMPLE:
            if link[F_ROW_N] >= rows_full or link[F_SENT_N] >= sent_full:
                return R_FLUSH
            if io[IO_REALTIME]:
                start = io[IO_T0_NS] + k * ts_ns + io[IO_SLIP_NS]
                late = clock_ns() - start
                if late > ts_ns:  # a period or more behind: the schedule starts again from now
                    io[IO_RESYNCS] += 1
                    io[IO_SLIP_NS] += late
                    start += late
                elif start - clock_ns() > SPIN_LIMIT_NS:
                    io[IO_WAKE_NS] = start
                    return R_SLEEP
                else:  # sleep to SLEEP_MARGIN_NS before the tick (a timer's wake-up is late), spin the rest
                    if start - clock_ns() > SLEEP_MARGIN_NS:
                        sleep_until_ns(start - SLEEP_MARGIN_NS)
                    while clock_ns() < start:
                        pass
                io[IO_DEADLINE_NS] = start + ts_ns
                lap(io, IO_P_WAITING)
            sample(k, x, p, m, sp, rng, codes, sample_buf, row)
            lap(io, IO_P_PLANT)
            io[IO_PHASE] = PHASE_ADVANCE
            if send_datagram(io, txbuf, PLANT_SAMPLE_ID, 0, sample_buf, PLANT_SAMPLE_LEN,
                             peer_fds, accepts, generation):
                return R_SEND
        if io[IO_PHASE] == PHASE_ADVANCE:
            advance(k, x, p, gate, ts, y, row, rows, link, sample_buf,
                    sent_ticks, sent_ids, sent_lengths, sent_data)
            lap(io, IO_P_PLANT)
            io[IO_PHASE] = PHASE_WAIT
            io[IO_WAIT_NS] = clock_ns()
        # wait for GateCommand(k); in real time until the tick's deadline only
        spin = io[IO_SPIN_NS]
        if io[IO_REALTIME]:
            left = io[IO_DEADLINE_NS] - clock_ns()
            if left <= 0:
                io[IO_MISSED] += 1
                io[IO_K] = k + 1
                io[IO_PHASE] = PHASE_SAMPLE
                continue
            spin = min(spin, left)
        n = injected(io)  # a datagram from the bus's backlog first
        if n < 0:
            return R_INJECTED
        if n == 0:
            n = receive_lap(io, rxbuf, spin)
        if n == 0:
            if io[IO_REALTIME]:
                left = io[IO_DEADLINE_NS] - clock_ns()
                if left > 2000000:  # [ns] more than 2 ms to go: sleep in poll (a slow tick)
                    poll_in(io[IO_RX_FD], left // 1000000 - 1)
                continue
            n = poll_in(io[IO_RX_FD], io[IO_IDLE_MS])
            lap(io, IO_P_WAITING)
            if n <= 0:
                return R_IDLE  # silence (Python checks the timeout), or a signal
            continue
        answer, can_id, length = read_frame(io, rxbuf, n)
        if answer >= 0:
            return answer
        if can_id != GATE_COMMAND_ID:
            continue
        data = rxbuf[DATA_OFFSET:DATA_OFFSET + length]
        outcome = latch_gate(data, length, k + 1, gate, next_gate, link)
        lap(io, IO_P_DECODE)
        if io[IO_REALTIME] and outcome != LATCHED and tick_of(data) != k:
            continue  # a late answer to an earlier tick: not this tick's
        io[IO_K] = k + 1
        io[IO_PHASE] = PHASE_SAMPLE
    return R_DONE
'''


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
        source = _FIRMWARE_TEMPLATE.format(fw_module=fw_module, fw_name=fw_name, slow=SLOW_DIVISOR,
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
        source = _PLANT_TEMPLATE.format(plant_module=plant_module, digest="{digest}")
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
