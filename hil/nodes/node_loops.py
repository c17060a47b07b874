"""The bus nodes' compiled loops: one frame, one tick, and the local bus's datagram I/O.

Plain Python functions that hil.nodes.compiled_steps binds to a drive's firmware `tick`
or motor kernels (hil.nodes.binding) and numba compiles; `firmware_tick`,
`plant_measure` and `plant_step` stand for the drive's.

    firmware_step   one received frame, as firmware_loop handles it through FirmwareSide
    firmware_run    firmware_loop with its datagram I/O compiled too
    firmware_replay firmware_step over recorded frames (a re-run of a run's firmware)
    plant_sample    PlantSide's sampling without faults: sensors at t_k, PlantSample(k)
    plant_advance   PlantSide's integration without faults, the tick's row
    plant_run       plant_loop with its datagram I/O compiled too

The `run` loops receive datagrams (polling `busy_poll` first, as LocalBus.recv does),
handle them with the same step, build and fan out the answers themselves
(hil.bus.native), and record rows and sent frames into the node's sinks. They return to
their drivers (hil.nodes.compiled_io) only when Python is needed, with one of the R_*
answers below. The io record (int64[IO_SIZE]) carries their state across returns.
"""
import numpy as np
from numba import njit

from hil.bus.native import (
    DATA_OFFSET, EAGAIN, clock_ns, fan_out, frame_of, poll_in, put_datagram, receive,
    recv_nowait, sleep_until_ns,
)
from hil.nodes import rules
from hil.nodes.binding import firmware_tick, plant_measure, plant_step
from hil.nodes.firmware_side import (
    F_GAP_TO, F_HELD_LEN, F_LAST_TICK, F_ROW_N, F_ROWS, F_SENT_N, F_SLOW, F_WAIT_COMMAND,
    F_WIDTH, begin_tick, end_tick, sample_tick,
)
from hil.wire.frames import (
    DRIVE_COMMAND_ID, DRIVE_STATUS_ID, DRIVE_STATUS_LEN, GATE_COMMAND_ID, GATE_COMMAND_LEN,
    PLANT_SAMPLE_ID, PLANT_SAMPLE_LEN, pack_plant_sample,
)
from plant.sensors import sample as sensor_sample

# the io record (int64) both loops share
(IO_RX_FD, IO_TOKEN, IO_SEEN, IO_SPIN_NS, IO_IDLE_MS, IO_ERRNO, IO_LENGTH, IO_CAN_ID,
 IO_PEER, IO_UNKNOWN, IO_SAMPLED, IO_TICKS, IO_TICKED, IO_STATUS, IO_LAST, IO_EVERY_TICK,
 IO_K, IO_K_END, IO_PHASE, IO_REALTIME, IO_T0_NS, IO_TS_NS,
 IO_MISSED, IO_DEADLINE_NS, IO_WAIT_NS, IO_WAKE_NS, IO_INJECT,
 # the stage profile (IO_PROFILE set): [ns] per stage since IO_P_FIRST_NS, see `lap`
 IO_PROFILE, IO_P_FIRST_NS, IO_P_LAST_NS, IO_P_RECEIVE, IO_P_WAITING, IO_P_DECODE, IO_P_SEND,
 IO_P_PLANT,
 IO_NEXT_NS) = range(36)  # [ns] real-time firmware: when the next PlantSample is due (0: unknown)
IO_SIZE = 36

# why a `run` returned
R_DONE = 0      # the run's last tick ran
R_IDLE = 1      # no datagram for IO_IDLE_MS (the silence timeout, the stop event)
R_FLUSH = 2     # the sinks are full
R_SEND = 3      # a send could not be finished without waiting (a full queue, a dead peer,
#                 a membership change): LocalBus.send_rest finishes it the Python way
R_SLEEP = 4     # real time: the next tick starts in more than SPIN_LIMIT_NS
R_GAP = 5       # ticks without a PlantSample to record before this one (firmware)
R_TICK = 6      # a tick ran, and the caller wants to see every tick (the overrun policy)
R_INJECTED = 7  # a datagram Python injected from the bus's backlog was handled
R_FOREIGN = 8   # a datagram not of the local bus's version (LocalBus's error for it)
R_ERROR = 9     # the socket failed (IO_ERRNO)

PHASE_SAMPLE, PHASE_ADVANCE, PHASE_WAIT = range(3)
SPIN_LIMIT_NS = 300_000  # [ns] real time: longer than this to the next tick, sleep in Python
IDLE_MS = 100            # [ms] silence after which the loop gives Python a turn

# firmware_step's answer: what the caller sends (RAN, RAN | STATUS), or why nothing
NOTHING = 0   # a DriveCommand kept, a sample held for its DriveCommand, a stale/short sample
RAN = 1       # a tick ran: gate_buf holds GateCommand(k)
STATUS = 2    # ... and status_buf DriveStatus(k / slow)
GAP = -1      # the sample's tick is ahead of the rows recorded: record the gap, call again
OTHER = -2    # not a PlantSample or a DriveCommand

# the plant step's int64 link record: the sinks' fill levels
P_ROW_N, P_SENT_N = 0, 1
PLANT_LINK = 2


# ---------------------------------------------------------------------------------------
# drive-independent pieces (compiled once, called by the bound loops)

@njit(cache=True, nogil=True)
def log_frame(ticks, can_ids, lengths, data, fill, at, tick, can_id, buf, length):
    """One sent frame into the SentFrames records at fill[at] (padding zeroed)."""
    i = fill[at]
    ticks[i] = tick
    can_ids[i] = can_id
    lengths[i] = length
    for b in range(data.shape[1]):
        data[i, b] = buf[b] if b < length else 0
    fill[at] = i + 1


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
    """A frame's datagram, with the DBC's flags, to the peers that listen to kind `kind`
    (native.fan_out); True when a peer's queue or the membership needs Python
    (io[IO_CAN_ID], io[IO_PEER] say which frame and from which peer on: LocalBus.send_rest
    finishes it)."""
    put_datagram(txbuf, io[IO_TOKEN], can_id, rules.send_flags(can_id), payload, length)
    p = fan_out(txbuf, kind, peer_fds, accepts, generation, io[IO_SEEN])
    lap(io, IO_P_SEND)
    if p < 0:
        return False
    io[IO_CAN_ID] = can_id
    io[IO_PEER] = p
    return True


# ---------------------------------------------------------------------------------------
# the firmware node (bound to a firmware's tick)

def firmware_step(can_id, data, n, inputs, state, params, outputs, counters, timing, probe,
                  link, queue, pend_data, pend_seq, held, rx, codes, gate, gate_buf,
                  status_buf, rows, sent_ticks, sent_ids, sent_lengths, sent_data):
    """One frame, as firmware_loop handles it through FirmwareSide: a DriveCommand kept
    (and a sample held for it run), a PlantSample run; NOTHING, RAN[|STATUS], GAP, OTHER.
    `link` is the FirmwareSide's link record, the queue its command queue."""
    slow = link[F_SLOW]
    if can_id == DRIVE_COMMAND_ID:
        rules.keep_command(data, n, queue, pend_data, pend_seq)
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
    k = sample_tick(sample, n, link[F_LAST_TICK], codes)
    if k < 0:  # stale (counted) or short: runs nothing
        begin_tick(sample, inputs, codes, link, queue, pend_data, pend_seq, False)
        return NOTHING
    if link[F_WAIT_COMMAND] and rules.is_slow_tick(k, slow) and not rules.command_kept(k, slow, pend_seq):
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
    k = begin_tick(sample, inputs, codes, link, queue, pend_data, pend_seq, False)
    firmware_tick(inputs, state, params, outputs, counters, timing, probe)
    sent = end_tick(inputs, outputs, gate, gate_buf, status_buf, link)
    log_frame(sent_ticks, sent_ids, sent_lengths, sent_data, link, F_SENT_N, k, GATE_COMMAND_ID,
              gate_buf, GATE_COMMAND_LEN)
    if sent:
        log_frame(sent_ticks, sent_ids, sent_lengths, sent_data, link, F_SENT_N,
                  rules.status_tick(k, slow), DRIVE_STATUS_ID, status_buf, DRIVE_STATUS_LEN)
    r = link[F_ROW_N]
    for i in range(link[F_WIDTH]):
        rows[r, i] = probe[i]
    link[F_ROW_N] = r + 1
    link[F_ROWS] += 1
    return RAN | (STATUS if sent else 0)


def firmware_run(io, rxbuf, txbuf, peer_fds, accepts, generation,
                 inputs, state, params, outputs, counters, timing, probe,
                 link, queue, pend_data, pend_seq, held, rx, codes, gate, gate_buf, status_buf,
                 rows, sent_ticks, sent_ids, sent_lengths, sent_data):
    """firmware_loop with its I/O compiled too: datagrams in, steps, GateCommand and
    DriveStatus datagrams out, until something needs Python (an R_* answer)."""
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
                    wake = io[IO_NEXT_NS] - rules.SLEEP_MARGIN_NS
                    if wake > clock_ns():
                        sleep_until_ns(wake)
                    spin += rules.SLEEP_MARGIN_NS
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
        out = firmware_step(can_id, rxbuf[DATA_OFFSET:DATA_OFFSET + length], length,
                            inputs, state, params, outputs, counters, timing, probe,
                            link, queue, pend_data, pend_seq, held, rx, codes, gate, gate_buf,
                            status_buf, rows, sent_ticks, sent_ids, sent_lengths, sent_data)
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


def firmware_replay(can_ids, lengths, data, first, until_tick,
                    inputs, state, params, outputs, counters, timing, probe,
                    link, queue, pend_data, pend_seq, held, rx, codes, gate, gate_buf, status_buf,
                    rows, sent_ticks, sent_ids, sent_lengths, sent_data):
    """firmware_step over recorded frames (`can_ids`, `lengths`, `data[n, :]`) from index
    `first`, up to the first PlantSample that would run tick `until_tick` or later: its
    index (or the number of frames, if none). A replay of what a firmware heard: its
    answers are not sent, its rows and sent frames not kept (`rows` needs one row,
    the sent-frame records two)."""
    n_frames = can_ids.shape[0]
    for j in range(first, n_frames):
        can_id = can_ids[j]
        if can_id == PLANT_SAMPLE_ID and link[F_LAST_TICK] + 1 >= until_tick:
            return j
        n = lengths[j]
        link[F_ROW_N] = 0
        link[F_SENT_N] = 0
        out = firmware_step(can_id, data[j, :n], n, inputs, state, params, outputs, counters,
                            timing, probe, link, queue, pend_data, pend_seq, held, rx, codes,
                            gate, gate_buf, status_buf, rows, sent_ticks, sent_ids,
                            sent_lengths, sent_data)
        if out == GAP:  # ticks that ran elsewhere (the caller's Python path): no rows to fill
            link[F_ROWS] = link[F_GAP_TO]
            link[F_ROW_N] = 0
            firmware_step(can_id, data[j, :n], n, inputs, state, params, outputs, counters,
                          timing, probe, link, queue, pend_data, pend_seq, held, rx, codes,
                          gate, gate_buf, status_buf, rows, sent_ticks, sent_ids,
                          sent_lengths, sent_data)
    return n_frames


FIRMWARE_FUNCTIONS = ("firmware_step", "firmware_run", "firmware_replay")

# ---------------------------------------------------------------------------------------
# the plant node (bound to a motor's kernels)


def plant_sample(k, x, p, m, sp, rng, codes, sample_buf, row):
    """PlantSide.sample_frames without faults: the sensors at t_k, PlantSample(k)."""
    plant_measure(x, p, m)
    sensor_sample(m, sp, rng, codes)
    pack_plant_sample(k, codes, sample_buf)
    for i in range(x.shape[0]):
        row[i] = x[i]


def plant_advance(k, x, p, gate, ts, y, row, rows, link, sample_buf,
                  sent_ticks, sent_ids, sent_lengths, sent_data):
    """PlantSide.advance without faults: [t_k, t_k+1] under the latched gates, the row;
    PlantSample(k) logged as sent (advance runs after its send succeeded)."""
    log_frame(sent_ticks, sent_ids, sent_lengths, sent_data, link, P_SENT_N, k, PLANT_SAMPLE_ID,
              sample_buf, PLANT_SAMPLE_LEN)
    plant_step(x, p, gate, k * ts, ts, y)
    nx = x.shape[0]
    ny = y.shape[0]
    for i in range(ny):
        row[nx + i] = y[i]
    for i in range(4):
        row[nx + ny + i] = gate[i]
    r = link[P_ROW_N]
    for i in range(row.shape[0]):
        rows[r, i] = row[i]
    link[P_ROW_N] = r + 1


def plant_run(io, rxbuf, txbuf, peer_fds, accepts, generation,
              x, p, m, sp, rng, codes, y, gate, next_gate, latch, schedule, ts, sample_buf,
              row, rows, link, sent_ticks, sent_ids, sent_lengths, sent_data):
    """plant_loop with its I/O compiled too, tick io[IO_K] on, phase by phase, until
    something needs Python (an R_* answer). `latch`: the PlantSide's gate latch record,
    `schedule`: the real-time schedule record (hil.nodes.rules)."""
    rows_full = rows.shape[0]
    sent_full = sent_ticks.shape[0]
    ts_ns = io[IO_TS_NS]
    while io[IO_K] < io[IO_K_END]:
        k = io[IO_K]
        if io[IO_PHASE] == PHASE_SAMPLE:
            if link[P_ROW_N] >= rows_full or link[P_SENT_N] >= sent_full:
                return R_FLUSH
            if io[IO_REALTIME]:
                start = rules.tick_start(k, io[IO_T0_NS], ts_ns, clock_ns(), schedule)
                if start - clock_ns() > SPIN_LIMIT_NS:
                    io[IO_WAKE_NS] = start
                    return R_SLEEP
                rules.wait_until(start)
                io[IO_DEADLINE_NS] = start + ts_ns
                lap(io, IO_P_WAITING)
            plant_sample(k, x, p, m, sp, rng, codes, sample_buf, row)
            lap(io, IO_P_PLANT)
            io[IO_PHASE] = PHASE_ADVANCE
            if send_datagram(io, txbuf, PLANT_SAMPLE_ID, 0, sample_buf, PLANT_SAMPLE_LEN,
                             peer_fds, accepts, generation):
                return R_SEND
        if io[IO_PHASE] == PHASE_ADVANCE:
            plant_advance(k, x, p, gate, ts, y, row, rows, link, sample_buf,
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
        outcome = rules.latch_gate(data, length, k + 1, gate, next_gate, latch, False)
        lap(io, IO_P_DECODE)
        if io[IO_REALTIME] and outcome != rules.LATCHED and rules.frame_tick(data) != k:
            continue  # a late answer to an earlier tick: not this tick's
        io[IO_K] = k + 1
        io[IO_PHASE] = PHASE_SAMPLE
    return R_DONE


PLANT_FUNCTIONS = ("plant_sample", "plant_advance", "plant_run")
