"""The body of `hil plant` and `hil firmware`: one node on one bus, standalone.

Each builds its side from the scenario, compiles (a warm-up tick on throwaway state, so
numba compiles before the first real frame, not during it), opens the bus, says `ready`
when asked, runs its loop and leaves its recordings in the parts directory: per-tick rows
(streamed, see hil.nodes.sink), the frames it sent (`ROLE.frames`, see
hil.nodes.bus_nodes.SentFrames: `hil run`'s trace is merged from them), `ROLE.stats.json`,
for the firmware its ISR timing record `firmware.timing.npy`, and, when asked
(`profile=True`, `hil bench`'s breakdown), the loop's stage profile `ROLE.profile.json`
(hil.nodes.bus_nodes.StageProfile).
"""
from __future__ import annotations

import contextlib
import gc
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from hil.bus.transport import open_bus
from hil.drives import firmware_for
from hil.environment import rt_priority_setting
from hil.errors import WriteError
from hil.faults import FaultPlan
from hil.nodes.bus_nodes import NodeStats, SentFrames, firmware_loop, plant_loop
from hil.nodes.compiled_steps import FirmwareStep, PlantStep
from hil.nodes.firmware_side import FirmwareSide
from hil.nodes.plant_side import PlantSide
from hil.nodes.profile import StageProfile
from hil.nodes.sink import RowSink
from hil.out_dir import written
from hil.overrun import OverrunPolicy
from hil.stop_signals import Stopped
from hil.wire import frames


def _firmware_side(scenario) -> FirmwareSide:
    cfg = scenario.section("firmware")
    return FirmwareSide(firmware_for(cfg["name"]), cfg, scenario.board_config,
                        FaultPlan.of_scenario(scenario))


def warm_up(scenario) -> None:
    """One tick through both sides on throwaway state, in Python and through the compiled
    steps and loops (hil.nodes.compiled_steps) where the run can use them: compiles (or
    loads) every kernel before the first real frame, not during it."""
    plant = PlantSide(scenario)
    fw = _firmware_side(scenario)
    fw.plant_sample(plant.sample())
    plant.advance()
    plant.latch(fw.gate_buf)
    with tempfile.TemporaryDirectory(prefix="hil-warm-up-") as tmp:
        if FirmwareStep.unsupported(fw) is None:
            step = FirmwareStep(fw, RowSink(tmp, "fw", fw.firmware.probe_names), SentFrames(tmp, "fw"),
                                wait_command=False, latest_only=True)
            # a frame after bus faults is bytes, else the sample's array: a copy of either
            step.step(frames.PLANT_SAMPLE_ID, np.frombuffer(bytes(plant.sample_frames()[0]),
                                                            dtype=np.uint8).copy())
            step.warm_up()
        if PlantStep.unsupported(plant) is None:
            PlantStep(plant, RowSink(tmp, "plant", plant.signal_names),
                      SentFrames(tmp, "plant")).warm_up(fw.gate_buf.copy())


def realtime_scheduling() -> str:
    """Ask for SCHED_FIFO for this node's process (a real-time run): a woken node then
    preempts whatever else runs on its core (the host, other jobs) instead of waiting
    for its turn. Granted to root or CAP_SYS_NICE; else the run goes on as it is. The
    kernel's RT throttling (sched_rt_runtime_us) still leaves the others their share.
    Returns what the node got, for its stats."""
    priority, error = rt_priority_setting()
    if error:
        return f"SCHED_OTHER ({error})"
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        return "SCHED_OTHER"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        return f"SCHED_OTHER (SCHED_FIFO refused: {exc.strerror})"
    return f"SCHED_FIFO {priority}"


@contextlib.contextmanager
def no_gc_pauses():
    """The cyclic garbage collector off for a node's loop (what it allocates per tick is
    freed by reference counting; a collection would stall a tick for tens of
    microseconds), and what was built before it frozen out of later collections. For a
    node that is a process of its own: the switch is process-wide."""
    gc.collect()
    gc.freeze()
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()
        gc.unfreeze()


def _ready(say_ready: bool, on_ready=None) -> None:
    """Tell the parent the node listens: a 'ready' line (process) or a callback (thread)."""
    if say_ready:
        sys.stdout.write("ready\n")
        sys.stdout.flush()
    if on_ready is not None:
        on_ready()


def plant_node(scenario, bus_spec: str, parts, ticks: int, *, realtime: bool = False,
               timeout: float = 10.0, ready_line: bool = False, start_on_command: bool = True,
               stop=None, on_ready=None, profile: bool = False) -> dict:
    warm_up(scenario)
    side = PlantSide(scenario)
    parts = Path(parts)
    sink = RowSink(parts, "plant", side.signal_names)
    sent = SentFrames(parts, "plant")
    stages = StageProfile() if profile else None
    scheduling = realtime_scheduling() if realtime else None
    stats = NodeStats()  # kept when a stop signal or an error ends the loop
    bus, _ = open_bus(bus_spec)
    try:
        _ready(ready_line, on_ready)
        with no_gc_pauses() if ready_line else contextlib.nullcontext():  # a process of its own
            plant_loop(bus, side, ticks, sink, realtime=realtime, timeout=timeout,
                       start_on_command=start_on_command, stop=stop, sent=sent,
                       profile=stages, stats=stats)
    finally:
        unwritten = _close(sink, sent)
        bus.shutdown()
        _write_profile(parts, "plant", stages)
        facts = {"gate_crc_errors": side.bad_gate_crc, "stale_gates": side.stale_gates,
                 "duplicate_gates": side.duplicate_gates, "faults": side.plan.record()}
        if scheduling:
            facts["scheduling"] = scheduling
        _write_stats(parts, "plant", facts, stats, process=ready_line)
        if unwritten is not None:
            raise unwritten
    return facts


def firmware_node(scenario, bus_spec: str, parts, ticks: int, *, realtime: bool = False,
                  timeout: float = 10.0, ready_line: bool = False, stop=None,
                  on_ready=None, profile: bool = False) -> dict:
    warm_up(scenario)
    side = _firmware_side(scenario)
    parts = Path(parts)
    sink = RowSink(parts, "firmware", side.firmware.probe_names)
    sent = SentFrames(parts, "firmware")
    stages = StageProfile() if profile else None
    policy = None  # real time: what overruns do to the run (hil.overrun.OverrunPolicy)
    if realtime:
        timing_cfg = scenario.section("timing")
        policy = OverrunPolicy(side.firmware.isrs_for(scenario.tick), timing_cfg["overrun_policy"],
                               timing_cfg["grace_ticks"])
    scheduling = realtime_scheduling() if realtime else None
    stats = NodeStats()  # kept when a stop signal or an error ends the loop
    bus, _ = open_bus(bus_spec)
    try:
        _ready(ready_line, on_ready)
        with no_gc_pauses() if ready_line else contextlib.nullcontext():  # a process of its own
            firmware_loop(bus, side, ticks, sink, realtime=realtime, timeout=timeout,
                          stop=stop, after_tick=policy, sent=sent, profile=stages,
                          tick_period=scenario.tick, stats=stats)
    finally:
        unwritten = _close(sink, sent)
        bus.shutdown()
        with written(parts / "firmware.timing.npy"):
            np.save(parts / "firmware.timing.npy", side.timing)
        _write_profile(parts, "firmware", stages)
        facts = {"overrun_policy": policy.as_dict()} if policy else {}
        if scheduling:
            facts["scheduling"] = scheduling
        facts.update(side.protection_counters())
        _write_stats(parts, "firmware", facts, stats, process=ready_line)
        if unwritten is not None:
            raise unwritten
    return {}


def _close(*streams):
    """Close each of a node's streams (hil.nodes.sink.Streamed); the WriteError of the
    first whose last write failed, or None (the node's other records are left first)."""
    failure = None
    for stream in streams:
        try:
            stream.close()
        except WriteError as exc:
            failure = failure or exc
    return failure


def _write_profile(parts: Path, role: str, stages) -> None:
    """ROLE.profile.json: the loop's stage profile (before ROLE.stats.json, which the
    host takes for the node's last recording)."""
    if stages is not None:
        (parts / f"{role}.profile.json").write_text(json.dumps(stages.as_dict()))


def peak_rss_mb() -> float | None:
    """[MB] this process's peak resident memory since it started its program (VmHWM of
    /proc/self/status), or None where there is no /proc. Not getrusage's ru_maxrss: Linux
    carries that across exec from the parent's memory (a child of a 500 MB process
    reports at least 500 MB)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return None


def _write_stats(parts: Path, role: str, facts: dict, stats, process: bool) -> None:
    """ROLE.stats.json, the node's last recording (the host waits for it), whole or not
    at all (written aside and renamed). Called from a `finally`: what ended the loop, if
    not its last tick, is `ended_by` (a stop signal, or the error's one line)."""
    data = dict(facts)
    if stats is not None:
        data.update(stats.as_dict())
    if process:  # a node in a thread shares the host's memory: no figure of its own
        data["peak_rss_mb"] = peak_rss_mb()
    exc = sys.exc_info()[1]
    if isinstance(exc, Stopped):
        data["ended_by"] = exc.reason
    elif exc is not None:
        data["ended_by"] = " ".join(f"{type(exc).__name__}: {exc}".split())
    path = parts / f"{role}.stats.json"
    aside = parts / f".{role}.stats.json.tmp"
    with written(aside):
        aside.write_text(json.dumps(data))
    os.replace(aside, path)
