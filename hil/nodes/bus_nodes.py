"""The plant and firmware nodes on a python-can bus: lock-step or real-time tick loops.

Each loop owns one side (`PlantSide`, `FirmwareSide`) and one bus, and streams its
per-tick rows to a `RowSink`, so what it recorded survives its own death. They run as
separate OS processes under `hil run` (or standalone as `hil plant` / `hil firmware`,
facing any python-can bus), or as threads for the in-process `virtual` bus.

Lock-step (default): the plant sends PlantSample(k), integrates [t_k, t_k+1], then waits
for GateCommand(k); the firmware waits, on 1 kHz ticks, for DriveCommand(k/10).
Real-time: tick k starts at t0 + k Ts on the wall clock; a GateCommand that is not there
by the end of its tick is not latched (the previous gates stay) and counts as a miss.
"""
from __future__ import annotations

import threading
import time

import can

from hil.errors import NodeError
from hil.nodes.firmware_side import FirmwareSide
from hil.nodes.plant_side import BAD_CRC, LATCHED, PlantSide
from hil.nodes.sink import RowSink
from hil.wire import frames


def _message(can_id: int, data) -> can.Message:
    is_fd = frames.FRAMES[can_id][2]
    return can.Message(arbitration_id=can_id, data=bytes(data), is_extended_id=False,
                       is_fd=is_fd, bitrate_switch=is_fd)


class NodeStats:
    """Counters a node reports at its end."""

    def __init__(self):
        self.ticks = 0
        self.missed_deadlines = 0   # real-time: GateCommands not there in time
        self.unknown_frames = 0     # frames of IDs this node does not use
        self.wall_time = 0.0        # [s]

    def as_dict(self) -> dict:
        return dict(vars(self))


def plant_loop(bus: can.BusABC, side: PlantSide, ticks: int, sink: RowSink, *,
               realtime: bool = False, start_on_command: bool = True, timeout: float = 10.0,
               stop: threading.Event | None = None) -> NodeStats:
    """Run the plant for `ticks` ticks on `bus`. Raises NodeError on a silent firmware."""
    stats = NodeStats()
    if start_on_command:
        _wait_for(bus, frames.DRIVE_COMMAND_ID, timeout, stop, "plant: no DriveCommand from the host")
    wall0 = time.perf_counter()
    ts = side.plant.tick
    for k in range(ticks):
        if stop is not None and stop.is_set():
            break
        if realtime:
            _sleep_until(wall0 + k * ts)
        for data in side.sample_frames():  # after the plan's PlantSample faults
            bus.send(_message(frames.PLANT_SAMPLE_ID, data))
        sink.add(side.advance())
        # the GateCommands that will answer (0 when the sample was dropped, or the
        # firmware's answer is: the lock-step does not wait for what cannot come)
        expected = side.expected_gates
        deadline = wall0 + (k + 1) * ts if realtime else time.perf_counter() + timeout
        while expected > 0:
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                if realtime:
                    stats.missed_deadlines += 1
                    break
                raise NodeError(f"plant: no GateCommand({k}) from the firmware within {timeout:g} s")
            msg = bus.recv(remaining)
            if msg is None:
                continue
            if msg.arbitration_id != frames.GATE_COMMAND_ID:
                continue
            side.latch(msg.data)
            expected -= 1
        stats.ticks = k + 1
    stats.wall_time = time.perf_counter() - wall0
    sink.close()
    return stats


def firmware_loop(bus: can.BusABC, side: FirmwareSide, ticks: int, sink: RowSink, *,
                  realtime: bool = False, timeout: float = 10.0,
                  stop: threading.Event | None = None, after_tick=None) -> NodeStats:
    """Answer PlantSamples with GateCommands until tick `ticks - 1` (0: for ever).

    `after_tick(k, side)`, if given, is called after every tick (the real-time overrun
    policy of hil.timing uses it; it may raise NodeError to stop the run)."""
    stats = NodeStats()
    side.latest_only = realtime
    held = None  # a PlantSample waiting for its DriveCommand (lock-step)
    rows = 0     # probe rows recorded: one per tick, missed ticks included
    wall0 = time.perf_counter()
    last_frame = wall0
    while True:  # until the last tick ran (ticks > 0), or for ever
        if stop is not None and stop.is_set():
            break
        msg = bus.recv(0.1)
        now = time.perf_counter()
        if msg is None:
            if now - last_frame > timeout and ticks > 0:
                raise NodeError(f"firmware: no frame from the plant or the host for {timeout:g} s "
                                f"(at tick {stats.ticks})")
            continue
        last_frame = now
        can_id = msg.arbitration_id
        if can_id == frames.DRIVE_COMMAND_ID:
            side.drive_command(msg.data)
            if held is None:
                continue
            data, held = held, None
        elif can_id == frames.PLANT_SAMPLE_ID:
            data = msg.data
        else:
            if can_id not in frames.FRAMES:
                stats.unknown_frames += 1
            continue
        k = side.next_tick(data)  # the tick this frame would run (-1: none)
        if k < 0:
            side.plant_sample(data)  # counts it (stale or short), runs nothing
            continue
        if not realtime and not side.command_ready(k):
            held = data
            continue
        while rows < k:  # ticks without a PlantSample: the probe holds, as in-process
            sink.add(side.probe[:len(sink.columns)])
            rows += 1
        k, status_sent = side.plant_sample(data)
        for gate in side.out_gates:  # after the plan's GateCommand faults
            bus.send(_message(frames.GATE_COMMAND_ID, gate))
        for status in side.out_status:
            bus.send(_message(frames.DRIVE_STATUS_ID, status))
        sink.add(side.probe[:len(sink.columns)])
        rows += 1
        stats.ticks += 1
        if after_tick is not None:
            after_tick(k, side)
        if ticks > 0 and k >= ticks - 1:
            break  # the last tick (never faulted) ends the run
    stats.wall_time = time.perf_counter() - wall0
    sink.close()
    return stats


def _wait_for(bus, can_id, timeout, stop, what):
    deadline = time.perf_counter() + timeout
    while time.perf_counter() < deadline:
        if stop is not None and stop.is_set():
            return
        msg = bus.recv(0.05)
        if msg is not None and msg.arbitration_id == can_id:
            return
    raise NodeError(f"{what} within {timeout:g} s")


def _sleep_until(t: float) -> None:
    """Sleep to about 200 us before t, then spin: sleep alone is late by 50-100 us."""
    while True:
        remaining = t - time.perf_counter()
        if remaining <= 0:
            return
        if remaining > 300e-6:
            time.sleep(remaining - 200e-6)

