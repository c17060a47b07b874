"""The drivers of the bus nodes' compiled loops: lock-step with no Python per tick.

On the local bus a node can hand its socket to compiled code (LocalBus.native_view):
the bound `run` of hil.nodes.node_loops receives, steps, sends and records by itself and
returns here only when Python is needed (the R_* answers of node_loops: the last tick,
silence, full sinks, a send that must wait, a real-time sleep, a gap, a tick the
overrun policy wants to see, the bus's backlog, a foreign datagram, a socket error). The
frames, rows and recordings are those of the Python-driven loops, bit for bit
(tests/test_compiled_steps.py, and every bus test against the in-process runner).
"""
from __future__ import annotations

import os
import time

import numpy as np
from can import CanOperationError

from firmware.scheduler import T_SUM
from hil.bus.local import DATA_OFFSET, DATAGRAM_SIZE
from hil.errors import NodeError
from hil.nodes.compiled_steps import answer
from hil.nodes.firmware_side import check_silence
from hil.nodes.node_loops import (
    IDLE_MS, IO_CAN_ID, IO_ERRNO, IO_EVERY_TICK, IO_IDLE_MS, IO_INJECT, IO_K, IO_K_END, IO_LAST,
    IO_LENGTH, IO_MISSED, IO_P_DECODE, IO_P_FIRST_NS, IO_P_LAST_NS, IO_P_PLANT, IO_P_RECEIVE,
    IO_P_SEND, IO_P_WAITING, IO_PEER, IO_PHASE, IO_PROFILE, IO_REALTIME, IO_RX_FD, IO_SAMPLED,
    IO_SEEN, IO_SIZE, IO_SPIN_NS, IO_STATUS, IO_T0_NS, IO_TICKED, IO_TICKS, IO_TOKEN, IO_TS_NS,
    IO_UNKNOWN, IO_WAIT_NS, IO_WAKE_NS, PHASE_SAMPLE, PHASE_WAIT, R_DONE, R_ERROR, R_FLUSH,
    R_FOREIGN, R_GAP, R_IDLE, R_SEND, R_SLEEP,
)
from hil.nodes.profile import DECODE, ISR, PLANT, RECEIVE, SEND, WAITING
from hil.nodes import rules
from hil.wire import frames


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
        bus.hand_reading_over()  # back in close()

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
        """The first arguments of a bound `run`."""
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
        """Drop the view of the channel's shared map (the bus can then close it), and
        hand the socket's reading back to the bus."""
        if self.view is not None:
            self.view = None
            self.bus.hand_reading_back()


def _profiled(io, profile) -> None:
    io[IO_PROFILE] = int(profile is not None)


def _report_profile(io, profile, isr_ns: int = 0) -> None:
    """The compiled loop's stage times into a StageProfile (hil.nodes.profile)."""
    for stage, at in ((RECEIVE, IO_P_RECEIVE), (WAITING, IO_P_WAITING), (DECODE, IO_P_DECODE),
                      (SEND, IO_P_SEND), (PLANT, IO_P_PLANT)):
        profile.add(stage, io[at] * 1e-9)
    profile.add(DECODE, -isr_ns * 1e-9)  # the step's time less the ISRs' own
    profile.add(ISR, isr_ns * 1e-9)
    profile.isr_ns += isr_ns


def run_firmware(bus, step, ticks: int, *, timeout: float, stop, after_tick, stats, send,
                 profile=None, tick_period: float | None = None) -> None:
    """firmware_loop's run through the bound `run` (see the module docstring);
    `profile` (a StageProfile) gets its stages from the first PlantSample on.
    `tick_period` [s], in real time: the loop sleeps until SLEEP_MARGIN_NS before the
    next PlantSample is due and spins from there (a sleeping virtual CPU takes tens of
    microseconds to wake for a datagram, a timer set early absorbs it)."""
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
              wall0_ns: int, schedule, profile=None) -> None:
    """plant_loop's run through the bound `run` (see the module docstring) from
    wall0_ns [ns, CLOCK_MONOTONIC] on, on the real-time `schedule` record
    (hil.nodes.rules); `profile` (a StageProfile, begun at wall0_ns) gets its stages."""
    link = NativeLink(bus, (frames.PLANT_SAMPLE_ID,))
    io = link.io
    plant = step.side.plant
    io[IO_K] = step.k
    io[IO_K_END] = ticks
    io[IO_PHASE] = PHASE_SAMPLE
    io[IO_REALTIME] = int(realtime)
    io[IO_T0_NS] = wall0_ns
    io[IO_TS_NS] = int(round(plant.tick * 1e9))
    _profiled(io, profile)
    io[IO_P_FIRST_NS] = io[IO_P_LAST_NS] = io[IO_T0_NS]
    tail = step.native_tail(schedule)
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
                rules.wait_until(io[IO_WAKE_NS])
            elif code == R_SEND:
                link.finish_send(timeout)
            elif code in (R_FOREIGN, R_ERROR):
                link.fail(code)
    finally:
        step.k = int(io[IO_K]) + (1 if io[IO_PHASE] == PHASE_WAIT else 0)
        stats.ticks = int(io[IO_K])
        stats.missed_deadlines += int(io[IO_MISSED])
        link.close()
        if profile is not None:
            _report_profile(io, profile)
