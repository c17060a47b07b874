"""A run's over-budget calls re-run: a slow ISR told from a host that interrupted it.

A run's timing record (firmware.scheduler) counts each warm call longer than its budget
as an overrun, in host time, and keeps the ticks of the first MAX_OVERRUN_TICKS. On a
time-shared machine most of them are not the firmware's doing: the OS ran another
process on the core, an interrupt came, the hypervisor took the virtual CPU, for tens or
hundreds of microseconds in the middle of a call of well under one. `recheck` tells the
two apart after the run: it replays the firmware over the run's own frames, through the
same FirmwareSide as in a run, and at each tick with a recorded over-budget call, once
the tick's input registers are loaded, runs the firmware's own tick RERUNS times on
copies of its memory, each time into a scratch timing record, and keeps each ISR's
fastest call; then it runs the tick on the real memory and the replay goes on unchanged.
A call whose own work fits its budget re-runs within it: it was interrupted (a fact of
the host). One whose work does not re-runs over it again: an overrun (a fact of the
firmware: a slow path, a regression). Overruns past the recorded ones are not re-run,
and stay overruns.

Why the tick rather than the ISR alone: the figure is then the run's own timed window
(the tick's firmware.clock.monotonic_ns reads around the ISR call, folded by
firmware.scheduler.record_call), with the same work before the call (the protection's
`check_inputs`), and the tick is the compiled, disk-cached function the run's Python
path loads anyway; a loop timing an ISR passed to it as an argument is compiled afresh in
every process (numba caches no function of a dispatcher argument), about 0.6 s.

The frames in between run in one compiled call a stretch (hil.nodes.node_loops'
firmware_replay, bound to the drive like the bus node's loops, on the same FirmwareSide
records); from the PlantSample of a tick to re-run until that tick has run, through the
Python path (FirmwareSide.plant_sample, drive_command). A firmware the loops cannot be
bound to is replayed in Python throughout. The replay stops after the last tick to
re-run: about 0.1 s for 16 calls spread over a 10 s run here.

Why a re-run rather than the OS's counters read around each call: the interruptions of a
virtual machine (steal time, the host's own interrupts) show in no counter of the guest,
and a counter read (a system call) around every call would cost more than the call.
"""
from __future__ import annotations

import numpy as np

from firmware.scheduler import T_BUDGET, T_COUNT, T_OVERRUNS, T_SUM, new_timing, overrun_ticks

RERUNS = 5  # re-runs of each over-budget call; the fastest is its own cost


def recheck(scenario, timing: np.ndarray, specs, log) -> list[dict | None]:
    """For each ISR of the record, None if it had no overrun, else what its re-run found:
    `rerun_ticks`, `rerun_ns` (the fastest re-run of each recorded over-budget call),
    `interrupted` (re-ran within budget), `overruns` (re-ran over it, or not re-run).

    `log`: the run's frames in canonical order (a FrameLog: the firmware's inputs, or
    every frame of the run)."""
    wanted = [set(overrun_ticks(row).tolist()) if row[T_OVERRUNS] > 0 else set() for row in timing]
    if not any(wanted):
        return [None] * len(specs)
    fastest = replay_reruns(scenario, log, wanted, timing[:, T_BUDGET])
    out = []
    for row, ticks, found in zip(timing, wanted, fastest):
        if not ticks:
            out.append(None)
            continue
        rerun_ticks = sorted(found)  # call order; empty if the frames did not reach them
        rerun_ns = [float(found[k]) for k in rerun_ticks]
        interrupted = sum(int(ns <= row[T_BUDGET]) for ns in rerun_ns)
        out.append({"rerun_ticks": rerun_ticks, "rerun_ns": rerun_ns,
                    "interrupted": interrupted,
                    "overruns": int(row[T_OVERRUNS]) - interrupted})
    return out


class _RerunningTick:
    """A firmware tick that, at the ticks of `wanted` (per ISR, a set of ticks), first
    runs itself RERUNS times on copies of the memory, each time with a scratch timing
    record of `budgets` [ns], and keeps in `fastest` (per ISR, tick -> ns) each wanted
    call's fastest duration; then it runs on the real memory, so the replay is unchanged."""

    def __init__(self, real_tick, wanted: list[set], budgets):
        self.real_tick = real_tick
        self.wanted = wanted
        self.ticks = set().union(*wanted)
        self.budgets = np.asarray(budgets, dtype=np.int64)
        self.fastest: list[dict] = [{} for _ in wanted]

    def __call__(self, inputs, state, params, outputs, counters, timing, probe):
        k = int(inputs[0]["tick"])
        if k in self.ticks:
            self.rerun(k, inputs, state, params, outputs, counters, probe)
        self.real_tick(inputs, state, params, outputs, counters, timing, probe)

    def rerun(self, k: int, inputs, state, params, outputs, counters, probe) -> None:
        """Tick k RERUNS times on copies; each wanted ISR's fastest call into `fastest`."""
        for _ in range(RERUNS):
            scratch = new_timing(self.budgets)  # no cold calls: the first call is a figure
            self.real_tick(inputs.copy(), state.copy(), params, outputs.copy(), counters.copy(),
                           scratch, probe.copy())
            for i, ticks in enumerate(self.wanted):
                if k in ticks and scratch[i, T_COUNT] == 1:  # the ISR ran at tick k
                    ns = int(scratch[i, T_SUM])
                    self.fastest[i][k] = min(ns, self.fastest[i].get(k, ns))


def replay_reruns(scenario, log, wanted: list[set], budgets) -> list[dict]:
    """The firmware of `scenario` fed with the frames of `log` (a FrameLog) up to the
    last tick of `wanted` (per ISR, the ticks of the calls to re-run), re-running those
    ticks (_RerunningTick); per ISR, {tick: fastest re-run [ns]} of the calls reached.

    The stretches between them run in one compiled call each (node_loops'
    firmware_replay, bound to the drive); from the PlantSample of a tick to re-run until
    that tick has run, the frames go through the Python path. A sample that jumps onto
    a tick to re-run over lost ones runs compiled, and that call, not re-run, stays an
    overrun."""
    from hil.drives import firmware_for
    from hil.nodes.firmware_side import FirmwareSide
    from hil.wire import frames

    cfg = scenario.section("firmware")
    side = FirmwareSide(firmware_for(cfg["name"]), cfg, scenario.board_config)
    rerunning = side._tick = _RerunningTick(side._tick, wanted, budgets)
    replay = _compiled_replay(side)
    n = log.n
    ids, lengths, data = log.can_id[:n], log.length[:n], log.data[:n]
    j = 0
    for due in sorted(rerunning.ticks):
        if side.last_tick >= due:  # passed over
            continue
        if replay is not None:
            j = replay(ids, lengths, data, j, due)
        while j < n and side.last_tick < due:
            can_id = int(ids[j])
            if can_id == frames.DRIVE_COMMAND_ID:  # kept in the queue both paths read
                side.drive_command(data[j, :lengths[j]])
            elif can_id == frames.PLANT_SAMPLE_ID:
                side.plant_sample(data[j, :lengths[j]])
            j += 1
        if j == n:
            break
    return rerunning.fastest


def _compiled_replay(side):
    """`replay(ids, lengths, data, first, until_tick) -> next index`: node_loops'
    firmware_replay over recorded frames (a FrameLog's arrays) on `side`'s own records,
    so that it and the Python path are one state; its rows and sent frames are not
    kept. None if the firmware cannot run through a step (FirmwareStep.unsupported).
    The frames are the ones the firmware heard, in order: none waited for, none
    superseded."""
    from hil.nodes.bus_nodes import SENT_DTYPE
    from hil.nodes.compiled_steps import FirmwareStep, firmware_loops, step_records

    if FirmwareStep.unsupported(side) is not None:
        return None
    width = len(side.firmware.probe_names)
    loops = firmware_loops(side, width, wait_command=False, latest_only=False)
    sent = np.zeros(2, dtype=SENT_DTYPE)  # room for a tick's two sent frames
    tail = (*step_records(), side.gate_buf, side.status_buf, np.zeros((1, width)),  # one row
            sent["tick"], sent["can_id"], sent["length"], sent["data"])

    def replay(ids, lengths, data, first, until_tick) -> int:
        return int(loops.firmware_replay(
            ids, lengths, data, first, until_tick, side.inputs, side.state, side.params,
            side.outputs, side.counters, side.timing, side.probe, side.link, side.queue,
            side.pend_data, side.pend_seq, *tail))

    return replay
