"""The host node of `hil run`: it sends DriveCommand, records every frame, watches the run.

The host sends DriveCommand(0 .. LEAD-1) to start and DriveCommand(m + LEAD) on seeing
PlantSample(10 m) (see hil.nodes.host), and records every frame of the bus, its own included, into
`trace.log`/`trace.blf` in the canonical lock-step order of each tick (DriveCommand,
PlantSample, GateCommand, DriveStatus): frames of different senders may reach it in
either order, the tick numbers put them back, so the trace of a lock-step run is
byte-identical from run to run and to the in-process runner's. It drains the bus in
batches and sleeps in between: the commands' lead lets it stay off the critical path.
"""
from __future__ import annotations

import time
from typing import Callable

import can

from hil.errors import NodeError
from hil.nodes.bus_nodes import _message
from hil.faults import MAX_DELAY_TICKS
from hil.nodes.firmware_side import SLOW_DIVISOR
from hil.nodes.inprocess import HostSender, status_tick
from hil.nodes.host import HostSide
from hil.nodes.result import RANK as _RANK
from hil.wire import frames

IDLE_SLEEP = 200e-6  # [s] between batches when the bus is empty
FLUSH_LAG = 2 * MAX_DELAY_TICKS  # [ticks] kept open behind the newest GateCommand


class HostStats:
    def __init__(self):
        self.frames = {name: 0 for name in ("DriveCommand", "PlantSample", "GateCommand", "DriveStatus")}
        self.unknown_frames = 0
        self.last_tick = -1      # the last tick whose GateCommand was seen
        self.wall_time = 0.0     # [s]
        self.first_tick_wall = None  # [s] from the host's start to the first PlantSample


def host_loop(bus: can.BusABC, host: HostSide, ticks: int, trace, *,
              watch: Callable[[], None], progress: Callable[[int, float], None] | None = None,
              timeout: float = 10.0, plan=None) -> HostStats:
    """Drive and record a run of `ticks` ticks. `watch()` raises NodeError if a node died.

    `trace` has `record(tick, can_id, data)`. On any exit, the frames received so far are
    written in canonical order."""
    stats = HostStats()
    names = {i: frames.FRAMES[i][0] for i in _RANK}
    pending: dict[int, list] = {}
    status_count = 0
    wall0 = time.perf_counter()
    last_frame = wall0
    next_watch = wall0

    def keep(tick, can_id, data):
        pending.setdefault(tick, []).append((_RANK[can_id], can_id, bytes(data)))
        stats.frames[names[can_id]] += 1

    def flush(below: int):
        for tick in sorted(t for t in pending if t < below):
            for _, can_id, data in sorted(pending.pop(tick), key=lambda f: f[0]):
                trace.record(tick, can_id, data)

    sender = HostSender(host, ticks, plan)
    gate_max = -1  # the newest GateCommand tick seen (places DriveStatus, see status_tick)

    def send_commands(commands):
        for m, command in commands:
            bus.send(_message(frames.DRIVE_COMMAND_ID, command))
            keep(m * SLOW_DIVISOR, frames.DRIVE_COMMAND_ID, command)

    try:
        send_commands(sender.start())
        while stats.last_tick < ticks - 1:
            msg = bus.recv(0.0)
            if msg is None:
                time.sleep(IDLE_SLEEP)
            now = time.perf_counter()
            if now >= next_watch:
                watch()
                next_watch = now + 0.1
                if progress is not None:
                    progress(stats.last_tick + 1, now - wall0)
            if msg is None:
                if now - last_frame > timeout:
                    raise NodeError(f"host: no frame on the bus for {timeout:g} s "
                                    f"(last complete tick {stats.last_tick})")
                continue
            last_frame = now
            can_id = msg.arbitration_id
            if can_id not in _RANK or len(msg.data) < 4:
                stats.unknown_frames += 1
                continue
            if can_id == frames.PLANT_SAMPLE_ID:
                k = int.from_bytes(msg.data[0:4], "little")
                if stats.first_tick_wall is None:
                    stats.first_tick_wall = now - wall0
                keep(k, can_id, msg.data)
                send_commands(sender.seen(k))
            elif can_id == frames.GATE_COMMAND_ID:
                k = int.from_bytes(msg.data[0:4], "little")
                keep(k, can_id, msg.data)
                gate_max = max(gate_max, k)
                stats.last_tick = gate_max
                send_commands(sender.seen(k))
                flush(gate_max - FLUSH_LAG)  # late (delayed) frames still find their tick
            elif can_id == frames.DRIVE_STATUS_ID:
                keep(status_tick(gate_max), can_id, msg.data)
                status_count += 1
            else:  # a DriveCommand of another host
                stats.unknown_frames += 1
    finally:
        flush(1 << 62)
        stats.wall_time = time.perf_counter() - wall0
    return stats
