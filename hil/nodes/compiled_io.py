"""The bus nodes' loops with their I/O compiled too: lock-step with no Python per tick.

On the local bus a node can hand its socket to compiled code (LocalBus.native_view): the
generated `run` of hil.nodes.compiled_steps receives datagrams (polling `busy_poll`
first, as LocalBus.recv does), handles them with the same compiled step a Python-driven
loop calls, builds and fans out the answers itself (hil.bus.native), and records rows
and sent frames into the node's sinks. It returns to the drivers here only when Python
is needed:

    R_DONE      the run's last tick ran
    R_IDLE      no datagram for IO_IDLE_MS (the silence timeout, the stop event)
    R_FLUSH     the sinks are full
    R_SEND      a send could not be finished without waiting (a full queue, a dead peer,
                a membership change): LocalBus.send_rest finishes it the Python way
    R_SLEEP     real time: the next tick starts in more than SPIN_LIMIT_NS
    R_GAP       ticks without a PlantSample to record before this one (firmware)
    R_TICK      a tick ran, and the caller wants to see every tick (the overrun policy)
    R_INJECTED  a datagram Python injected from the bus's backlog was handled
    R_FOREIGN   a datagram not of the local bus's version (LocalBus's error for it)
    R_ERROR     the socket failed (IO_ERRNO)

so the frames, rows and recordings are those of the Python-driven loops, bit for bit
(tests/test_compiled_io.py, and every bus test against the in-process runner).
"""
from __future__ import annotations

import os
import time

import numpy as np
from can import CanOperationError

from hil.bus.local import DATA_OFFSET, DATAGRAM_SIZE
from hil.errors import NodeError
from hil.wire import frames

# the io record (int64) both loops share; see the generated `run` functions
(IO_RX_FD, IO_TOKEN, IO_SEEN, IO_SPIN_NS, IO_IDLE_MS, IO_ERRNO, IO_LENGTH, IO_CAN_ID,
 IO_PEER, IO_UNKNOWN, IO_SAMPLED, IO_TICKS, IO_TICKED, IO_STATUS, IO_LAST, IO_EVERY_TICK,
 IO_K, IO_K_END, IO_PHASE, IO_REALTIME, IO_T0_NS, IO_TS_NS, IO_SLIP_NS, IO_RESYNCS,
 IO_MISSED, IO_DEADLINE_NS, IO_WAIT_NS, IO_WAKE_NS, IO_INJECT,
 # the stage profile (IO_PROFILE set): [ns] per stage since IO_P_FIRST_NS, see `lap`
 IO_PROFILE, IO_P_FIRST_NS, IO_P_LAST_NS, IO_P_RECEIVE, IO_P_WAITING, IO_P_DECODE, IO_P_SEND,
 IO_P_PLANT,
 IO_NEXT_NS) = range(38)  # [ns] real-time firmware: when the next PlantSample is due (0: unknown)
IO_SIZE = 38

(R_DONE, R_IDLE, R_FLUSH, R_SEND, R_SLEEP, R_GAP, R_TICK, R_INJECTED, R_FOREIGN,
 R_ERROR) = range(10)
PHASE_SAMPLE, PHASE_ADVANCE, PHASE_WAIT = range(3)
SPIN_LIMIT_NS = 300_000  # [ns] real time: longer than this to the next tick, sleep in Python
SLEEP_MARGIN_NS = 40_000  # [ns] real time: a timer wakes the plant this early, it spins the rest
IDLE_MS = 100            # [ms] silence after which the loop gives Python a turn


class NativeLink:
    """A LocalBus's I/O handed to a compiled loop: the io record, the datagram buffers
    and the peers' view (refreshed after every send Python had to finish)."""

    def __init__(self, bus, can_ids):
        self.bus, self.can_ids = bus, tuple(can_ids)
        self.io = np.zeros(IO_SIZE, dtype=np.int64)
        self.rxbuf = np.zeros(DATAGRAM_SIZE + 1, dtype=np.uint8)  # + 1: a longer one shows
        self.txbuf = np.zeros(DATAGRAM_SIZE, dtype=np.uint8)
        self.io[IO_SPIN_NS] = int(bus.busy_poll * 1e9)
        self.io[IO_IDLE_MS] = IDLE_MS
        self.view = None
        self.refresh()

    @staticmethod
    def available(bus) -> bool:
        """True if `bus` can hand its I/O to a compiled loop."""
        return hasattr(bus, "native_view") and bus.native_view(()) is not None

    def refresh(self) -> None:
        view = self.bus.native_view(self.can_ids)
        if view is None:
            raise NodeError("local bus: this node's I/O can no longer be handed to compiled code")
        self.view = view
        self.io[IO_RX_FD] = view["rx_fd"]
        self.io[IO_TOKEN] = view["token"]
        self.io[IO_SEEN] = view["seen"]

    @property
    def head(self) -> tuple:
        """The first arguments of a generated `run`."""
        v = self.view
        return (self.io, self.rxbuf, self.txbuf, v["peer_fds"], v["accepts"], v["generation"])

    def inject_backlog(self) -> bool:
        """The bus's oldest backlog datagram (frames it drained while a send waited) into
        rxbuf for the loop to handle first; False if there is none."""
        backlog = self.bus._backlog
        if not backlog:
            return False
        datagram = backlog.popleft()
        n = min(len(datagram), len(self.rxbuf))
        self.rxbuf[:n] = np.frombuffer(datagram[:n], dtype=np.uint8)
        self.io[IO_INJECT] = n
        return True

    def finish_send(self, timeout: float) -> None:
        """R_SEND: the datagram in txbuf to the peers the loop did not serve."""
        self.bus.send_rest(self.txbuf, int(self.io[IO_CAN_ID]), int(self.io[IO_PEER]), timeout)
        self.refresh()

    def fail(self, code: int) -> None:
        """R_FOREIGN / R_ERROR: LocalBus's own error for what the loop met."""
        if code == R_FOREIGN:
            self.bus._unpack(bytes(self.rxbuf[:int(self.io[IO_LENGTH])]))  # raises its one-line error
            raise CanOperationError("hil_local: a datagram the compiled loop cannot read")
        raise CanOperationError(f"hil_local: receive failed on channel {self.bus.channel}: "
                                f"{os.strerror(int(self.io[IO_ERRNO]))}")

    def close(self) -> None:
        """Drop the view of the channel's shared map (the bus can then close it)."""
        self.view = None


def idle_head() -> tuple:
    """The I/O arguments of a generated `run` with no socket and no peer (warm-up calls)."""
    return (np.zeros(IO_SIZE, dtype=np.int64), np.zeros(DATAGRAM_SIZE + 1, dtype=np.uint8),
            np.zeros(DATAGRAM_SIZE, dtype=np.uint8), np.zeros(0, dtype=np.int64),
            np.zeros((0, 2), dtype=np.int64), np.zeros(1, dtype=np.uint64))


def _profiled(io, profile) -> None:
    io[IO_PROFILE] = int(profile is not None)


def _report_profile(io, profile, isr_ns: int = 0) -> None:
    """The compiled loop's stage times into a StageProfile (hil.nodes.bus_nodes)."""
    from hil.nodes.bus_nodes import DECODE, ISR, PLANT, RECEIVE, SEND, WAITING

    for stage, at in ((RECEIVE, IO_P_RECEIVE), (WAITING, IO_P_WAITING), (DECODE, IO_P_DECODE),
                      (SEND, IO_P_SEND), (PLANT, IO_P_PLANT)):
        profile.add(stage, io[at] * 1e-9)
    profile.add(DECODE, -isr_ns * 1e-9)  # the step's time less the ISRs' own
    profile.add(ISR, isr_ns * 1e-9)
    profile.isr_ns += isr_ns


def run_firmware(bus, step, ticks: int, *, timeout: float, stop, after_tick, stats, send,
                 profile=None, tick_period: float | None = None) -> None:
    """firmware_loop's run through the generated `run` (see the module docstring);
    `profile` (a StageProfile) gets its stages from the first PlantSample on.
    `tick_period` [s], in real time: the loop sleeps until SLEEP_MARGIN_NS before the
    next PlantSample is due and spins from there (a sleeping virtual CPU takes tens of
    microseconds to wake for a datagram, a timer set early absorbs it)."""
    from firmware.scheduler import T_SUM
    from hil.nodes.bus_nodes import check_silence
    from hil.nodes.compiled_steps import answer

    link = NativeLink(bus, (frames.GATE_COMMAND_ID, frames.DRIVE_STATUS_ID))
    side, io = step.side, link.io
    io[IO_LAST] = ticks - 1 if ticks > 0 else -1
    io[IO_EVERY_TICK] = int(after_tick is not None)
    if tick_period:
        io[IO_REALTIME] = 1
        io[IO_TS_NS] = int(round(tick_period * 1e9))
    _profiled(io, profile)
    isr_before = int(side.timing[:, T_SUM].sum())
    tail = step.native_tail()
    clock = time.perf_counter
    last_frame = clock()
    try:
        while True:
            if stop is not None and stop.is_set():
                break
            link.inject_backlog()
            code = step.native_run(*link.head, *tail)
            if code == R_IDLE:
                check_silence(bool(io[IO_SAMPLED]), last_frame, timeout, ticks,
                              stats.ticks + int(io[IO_TICKS]))
                continue
            last_frame = clock()
            if code == R_FLUSH:
                step.flush()
            elif code == R_SEND:
                status_too = io[IO_CAN_ID] == frames.GATE_COMMAND_ID and io[IO_STATUS]
                unsent = 2 if status_too else 1
                try:
                    link.finish_send(timeout)
                    unsent -= 1
                    if status_too:
                        send(frames.DRIVE_STATUS_ID, side.status_buf)
                        unsent -= 1
                finally:
                    if unsent:
                        step.unlog(unsent)
            elif code == R_GAP:
                n, can_id = int(io[IO_LENGTH]), int(io[IO_CAN_ID])
                data = link.rxbuf[DATA_OFFSET:DATA_OFFSET + n].copy()
                if answer(step, can_id, data, send) > 0:
                    stats.ticks += 1
                    io[IO_TICKED] = 1
            elif code in (R_FOREIGN, R_ERROR):
                link.fail(code)
            if io[IO_TICKED] and after_tick is not None:
                after_tick(step.last_tick, side)
            if code == R_DONE or (ticks > 0 and step.last_tick >= ticks - 1):
                break
    finally:
        stats.ticks += int(io[IO_TICKS])
        stats.unknown_frames += int(io[IO_UNKNOWN])
        link.close()
        if profile is not None and io[IO_P_FIRST_NS]:
            profile.begin(io[IO_P_FIRST_NS] * 1e-9)
            _report_profile(io, profile, int(side.timing[:, T_SUM].sum()) - isr_before)


def run_plant(bus, step, ticks: int, *, realtime: bool, timeout: float, stop, stats,
              wall0: float, sleep_until, profile=None) -> None:
    """plant_loop's run through the generated `run` (see the module docstring);
    `profile` (a StageProfile, begun at wall0) gets its stages."""
    link = NativeLink(bus, (frames.PLANT_SAMPLE_ID,))
    io = link.io
    plant = step.side.plant
    io[IO_K] = step.k
    io[IO_K_END] = ticks
    io[IO_PHASE] = PHASE_SAMPLE
    io[IO_REALTIME] = int(realtime)
    io[IO_T0_NS] = int(round(wall0 * 1e9))  # perf_counter and monotonic_ns: CLOCK_MONOTONIC
    io[IO_TS_NS] = int(round(plant.tick * 1e9))
    _profiled(io, profile)
    io[IO_P_FIRST_NS] = io[IO_P_LAST_NS] = io[IO_T0_NS]
    tail = step.native_tail()
    try:
        while True:
            if stop is not None and stop.is_set():
                break
            link.inject_backlog()
            code = step.native_run(*link.head, *tail)
            if code == R_DONE:
                break
            if code == R_IDLE:
                waited = time.perf_counter() - io[IO_WAIT_NS] * 1e-9
                if waited > timeout:
                    raise NodeError(f"plant: no GateCommand({int(io[IO_K])}) from the firmware "
                                    f"within {timeout:g} s")
            elif code == R_FLUSH:
                step.flush(room=1)
            elif code == R_SLEEP:
                sleep_until(io[IO_WAKE_NS] * 1e-9)
            elif code == R_SEND:
                link.finish_send(timeout)
            elif code in (R_FOREIGN, R_ERROR):
                link.fail(code)
    finally:
        step.k = int(io[IO_K]) + (1 if io[IO_PHASE] == PHASE_WAIT else 0)
        stats.ticks = int(io[IO_K])
        stats.missed_deadlines += int(io[IO_MISSED])
        stats.resyncs += int(io[IO_RESYNCS])
        stats.slip_s += io[IO_SLIP_NS] * 1e-9
        link.close()
        if profile is not None:
            _report_profile(io, profile)
