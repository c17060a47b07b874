"""The host node of `hil run`: it sends DriveCommand, watches the run, and makes the trace.

The host sends DriveCommand(0 .. LEAD-1) to start and DriveCommand(m + LEAD) on seeing
PlantSample(m * slow) or DriveStatus(m) (see hil.nodes.host). The trace (`trace.log`/`trace.blf`) holds every
frame of the run in the canonical lock-step order of each tick (DriveCommand,
PlantSample, GateCommand, DriveStatus), so the trace of a lock-step run is byte-identical
from run to run and to the in-process runner's. Two ways to make it:

- `record="bus"`: the host records every frame it receives, its own included (for nodes
  that keep no log of their own, e.g. standalone ones on another machine's bus);
- `record="own"` (what `hil run` does): the nodes log the frames they send into the parts
  directory (hil.nodes.bus_nodes.SentFrames) and the host records only its own
  DriveCommands; `TraceMerger` puts the three logs together, as they grow (hil run's
  outputs, hil.live_outputs) or at once (`merge_trace`). Each (tick, kind
  of frame) has one sender and every sender's log is in sending order, which is the order
  any receiver sees its frames in: the merge is the trace the host would have recorded.

Either way the host is off the critical path and mostly off the CPU: it drains the bus in
batches with raw receives (no can.Message), sleeps in between, and, recording its own
frames only, does a few integer operations per frame.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import can
import numpy as np

from hil.errors import NodeError
from hil.faults import MAX_DELAY_TICKS, FrameFaults
from hil.nodes.bus_nodes import SENT_DTYPE, FrameIO, SentFrames
from hil.nodes.sink import Tail
from hil.nodes import rules
from hil.nodes.host import HostSide
from hil.nodes.inprocess import HostSender
from hil.nodes.result import RANK as _RANK
from hil.wire import frames

# [s] between batches when the bus is empty: the queue of a Unix datagram socket holds
# net.unix.max_dgram_qlen (often 10) frames, about 5 ticks; a longer nap would make the
# nodes' sends block on the host's full queue
IDLE_SLEEP = 100e-6
IDLE_SLEEP_SLOW = 300e-6  # [s] the same, hearing the 1 kHz frames only (11 frames: 3 ms at 3x)
FLUSH_LAG = 2 * MAX_DELAY_TICKS  # [ticks] kept open behind the newest GateCommand
RECORD_MODES = ("bus", "own")
PACE_MODES = ("sample", "status")


class HostStats:
    def __init__(self):
        self.frames = {name: 0 for name in ("DriveCommand", "PlantSample", "GateCommand", "DriveStatus")}
        self.unknown_frames = 0
        self.last_tick = -1      # the last tick whose GateCommand (or PlantSample, own) was seen
        self.wall_time = 0.0     # [s]
        self.first_tick_wall = None  # [s] from the host's start to the first PlantSample


def host_loop(bus: can.BusABC, host: HostSide, ticks: int, trace, *,
              watch: Callable[[], None], progress: Callable[[int, float], None] | None = None,
              timeout: float = 10.0, plan=None, record: str = "bus", pace: str = "sample",
              finished: Callable[[], bool] | None = None) -> HostStats:
    """Drive (and record) a run of `ticks` ticks. `watch()` raises NodeError if a node died.

    `trace` has `record(tick, can_id, data)`: it gets every frame received
    (`record="bus"`), in canonical order, or only the host's own DriveCommands as they are
    sent (`record="own"`: merge_trace orders them); on any exit, the frames received so far are written. `pace`: what the host
    answers with DriveCommand(m + LEAD): PlantSample(m * slow) ("sample"), or DriveStatus(m)
    ("status": the 1 kHz frames only, for a host that filters the 10 kHz ones out; it
    needs every 1 kHz tick to run, i.e. no PlantSample or DriveStatus faults, see
    `pace_for`). The loop ends when `finished()` is true, else on the last tick's
    GateCommand (PlantSample with "own", DriveStatus of the last 1 kHz tick with "status")."""
    if record not in RECORD_MODES:
        raise ValueError(f"host_loop: record must be one of {', '.join(RECORD_MODES)}, got {record!r}")
    if pace not in PACE_MODES:
        raise ValueError(f"host_loop: pace must be one of {', '.join(PACE_MODES)}, got {pace!r}")
    everything = record == "bus"
    by_status = pace == "status" and not everything
    stats = HostStats()
    io = FrameIO(bus)
    recv = io.recv
    names = {i: frames.FRAMES[i][0] for i in _RANK}
    pending: dict[int, list] = {}
    wall0 = time.perf_counter()
    last_frame = wall0
    next_watch = wall0
    sample_id, gate_id = frames.PLANT_SAMPLE_ID, frames.GATE_COMMAND_ID
    status_id, command_id = frames.DRIVE_STATUS_ID, frames.DRIVE_COMMAND_ID

    def keep(tick, can_id, data):
        stats.frames[names[can_id]] += 1
        if not everything:  # own frames only: the merge puts them in order, keep nothing here
            trace.record(tick, can_id, data)
            return
        pending.setdefault(tick, []).append((_RANK[can_id], can_id, bytes(data)))

    def flush(below: int):
        for tick in sorted(t for t in pending if t < below):
            for _, can_id, data in sorted(pending.pop(tick), key=lambda f: f[0]):
                trace.record(tick, can_id, data)

    sender = HostSender(host, ticks, plan)
    slow = host.slow_divisor
    gate_max = -1  # the newest GateCommand tick seen (places DriveStatus: rules.status_tick)
    statuses = 0   # DriveStatus frames seen: DriveStatus(m) is the (m+1)-th (pace "status")
    last_tick = ticks - 1
    if by_status:
        last_tick = int(rules.status_tick(ticks - 1, slow))

    def done() -> bool:
        return finished() if finished is not None else stats.last_tick >= last_tick

    def send_commands(commands):
        for m, command in commands:
            io.send(command_id, command)
            keep(m * slow, command_id, command)

    nap = IDLE_SLEEP_SLOW if by_status else IDLE_SLEEP
    try:
        send_commands(sender.start())
        while not done():
            now = time.perf_counter()
            if now >= next_watch:
                watch()
                next_watch = now + 0.1
                if progress is not None:
                    progress(stats.last_tick + 1, now - wall0)
            frame = recv(0.0)
            if frame is None:
                if now - last_frame > timeout:
                    raise NodeError(f"host: no frame on the bus for {timeout:g} s "
                                    f"(last complete tick {stats.last_tick})")
                time.sleep(nap)
                continue
            while frame is not None:  # the batch: everything queued
                can_id, data = frame
                if can_id == sample_id and len(data) >= 4:
                    k = rules.tick_of(data)
                    if stats.first_tick_wall is None:
                        stats.first_tick_wall = time.perf_counter() - wall0
                    if everything:
                        keep(k, can_id, data)
                    else:
                        stats.last_tick = max(stats.last_tick, k)
                    send_commands(sender.seen(k))
                elif can_id == gate_id and len(data) >= 4:
                    k = rules.tick_of(data)
                    gate_max = max(gate_max, k)
                    if everything:
                        keep(k, can_id, data)
                        stats.last_tick = gate_max
                        flush(gate_max - FLUSH_LAG)  # late (delayed) frames still find their tick
                    send_commands(sender.seen(k))
                elif can_id == status_id and len(data) >= 4:
                    if everything:
                        keep(int(rules.status_tick(gate_max, slow)), can_id, data)
                    if by_status:
                        k = statuses * slow
                        statuses += 1
                        if stats.first_tick_wall is None:
                            stats.first_tick_wall = time.perf_counter() - wall0
                        stats.last_tick = max(stats.last_tick, k)
                        send_commands(sender.seen(k))
                else:  # a DriveCommand of another host, a frame not of this run
                    stats.unknown_frames += 1
                frame = recv(0.0)
            last_frame = time.perf_counter()
    finally:
        flush(1 << 62)
        stats.wall_time = time.perf_counter() - wall0
    return stats


class HostFrames(SentFrames):
    """The host's own frames (DriveCommands), streamed to PARTS/host.frames like the
    nodes' (host_loop records through `record`): the host's memory stays flat."""

    def record(self, tick, can_id, data) -> None:
        self.add(tick, can_id, data)


def pace_for(plan) -> str:
    """The host's pacing for a run with fault plan `plan` (see host_loop): "status" unless
    a fault on PlantSample or DriveStatus frames can take a 1 kHz DriveStatus away."""
    for frame in ("PlantSample", "DriveStatus"):
        if FrameFaults(plan, frame).idx:
            return "sample"
    return "status"


def host_filters(pace: str) -> list[dict]:
    """The python-can filters of a host that records its own frames only: the frames it
    paces on (the local bus applies them at the senders: the rest never reach it)."""
    ids = [frames.DRIVE_STATUS_ID] + ([frames.PLANT_SAMPLE_ID] if pace == "sample" else [])
    return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]


MERGE_LAG = 2 * MAX_DELAY_TICKS  # [ticks] a log's frame may file under a tick this far
                                 # before an earlier-logged frame's (delay faults)
FRAME_HOLD = 65_536  # records of a log held at most while merging
_NEVER = 1 << 62     # a tick beyond every run


class TraceMerger:
    """The trace of the senders' frame logs `ROLE.frames` (hil.nodes.bus_nodes.SentFrames),
    merged as they grow (`pump()`, a pass at a time: hil.live_outputs) or at once
    (`pump(final=True)`: merge_trace).

    A log's records are in sending order, and a frame files under a tick at most
    MERGE_LAG before an earlier-logged frame's: once a log has shown tick M, its frames of
    ticks below M - MERGE_LAG are all there. A pass merges the ticks below that bound for
    every log, by tick, then RANK, then the order of `roles` and of sending; a log is read
    FRAME_HOLD records ahead at most, so the memory stays flat however long the run."""

    def __init__(self, parts: Path, trace, roles=("host", "plant", "firmware")):
        self.trace = trace
        self.tails = [Tail(Path(parts) / f"{role}.frames", SENT_DTYPE.itemsize) for role in roles]
        self.bufs = [np.zeros(0, dtype=SENT_DTYPE) for _ in roles]
        self.max_tick = [-_NEVER] * len(roles)
        self.counts = {name: 0 for name in ("DriveCommand", "PlantSample", "GateCommand", "DriveStatus")}
        self.last_tick = -1  # the newest tick of a PlantSample or GateCommand in the trace
        self._names = {can_id: frames.FRAMES[can_id][0] for can_id in _RANK}

    def _read(self, hold: int) -> list[bool]:
        """Read each log up to `hold` buffered records; per log, whether it is at its end."""
        ended = []
        for i, tail in enumerate(self.tails):
            end = False
            while len(self.bufs[i]) < hold:
                raw = tail.read()
                if not raw:
                    end = True
                    break
                chunk = np.frombuffer(raw, dtype=SENT_DTYPE)
                self.bufs[i] = np.concatenate([self.bufs[i], chunk])
                self.max_tick[i] = max(self.max_tick[i], int(chunk["tick"].max()))
            ended.append(end)
        return ended

    def _merge_below(self, bound: int) -> int:
        """Merge every buffered frame below tick `bound`; how many were taken."""
        taken = []
        for i, buf in enumerate(self.bufs):
            below = buf["tick"] < bound
            taken.append(buf[below])
            self.bufs[i] = buf[~below]
        every = np.concatenate(taken)
        if not len(every):
            return 0
        n = len(every)
        rank = np.full(len(every), len(_RANK), dtype=np.int64)
        for can_id, r in _RANK.items():
            hit = every["can_id"] == can_id
            rank[hit] = r
            self.counts[self._names[can_id]] += int(np.count_nonzero(hit))
        known = rank < len(_RANK)
        every, rank = every[known], rank[known]
        if not len(every):
            return n
        order = np.lexsort((np.arange(len(every)), rank, every["tick"]))  # stable in (tick, rank)
        every = every[order]
        self.trace.record_ticks(every["tick"], every["can_id"], every["length"], every["data"])
        per_tick = every["tick"][(every["can_id"] == frames.PLANT_SAMPLE_ID)
                                 | (every["can_id"] == frames.GATE_COMMAND_ID)]
        if len(per_tick):
            self.last_tick = max(self.last_tick, int(per_tick.max()))
        return n

    def pump(self, final: bool = False) -> None:
        """One pass: merge what every log is complete for. `final`: the logs are
        complete (their writers have ended): merge everything."""
        hold = FRAME_HOLD
        while True:
            ended = self._read(hold)
            if final:
                bounds = [_NEVER if end else m - MERGE_LAG for m, end in zip(self.max_tick, ended)]
            else:
                bounds = [m - MERGE_LAG for m in self.max_tick]
            merged = self._merge_below(min(bounds))
            if not final or (all(ended) and not any(len(b) for b in self.bufs)):
                break
            # a log whose held records all lie within MERGE_LAG of its newest: read further
            hold = FRAME_HOLD if merged else 2 * hold
        if hasattr(self.trace, "sync"):
            self.trace.sync()

    def close(self) -> None:
        for tail in self.tails:
            tail.close()


def merge_trace(parts, trace, roles=("host", "plant", "firmware")) -> dict:
    """Write the run's trace from the frame logs `ROLE.frames` in `parts` (each sender's,
    the host's own included) in canonical order: by tick, then RANK, then the order of
    `roles` and of sending, FRAME_HOLD records of a log at a time, so a long run's merge
    needs no more memory than a short one's. Returns the frame count per frame name (the
    frames of IDs not in the wire format are left out)."""
    merger = TraceMerger(parts, trace, roles)
    merger.pump(final=True)
    merger.close()
    return merger.counts


def firmware_input_frames(parts):
    """The frames the firmware of a bus run heard (the host's DriveCommands and the
    plant's PlantSamples) in canonical order, merged from their frame logs in `parts`
    into a FrameLog (numpy, not a trace reader: a second or more less at the end of a
    run); None when a log is missing (a failed run frees their room)."""
    from hil.nodes.result import FrameLog

    roles = ("host", "plant")
    if not all((Path(parts) / f"{role}.frames").exists() for role in roles):
        return None
    log = FrameLog(0, 1)
    merge_trace(parts, log, roles)
    return log
