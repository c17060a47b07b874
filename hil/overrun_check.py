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

The PlantSamples in between go through the compiled step of the bus node
(hil.nodes.compiled_steps.FirmwareStep, one call per frame, on the same FirmwareSide
records), into a throwaway RowSink and SentFrames; those of the ticks re-run, and the
DriveCommands, through the Python path (FirmwareSide.plant_sample, drive_command). A
firmware the step cannot be bound to is replayed in Python throughout. The replay stops
after the last tick to re-run.

Why a re-run rather than the OS's counters read around each call: the interruptions of a
virtual machine (steal time, the host's own interrupts) show in no counter of the guest,
and a counter read (a system call) around every call would cost more than the call.
"""
from __future__ import annotations

import contextlib
import tempfile

import numpy as np

from firmware.scheduler import T_BUDGET, T_COUNT, T_OVERRUNS, T_SUM, new_timing, overrun_ticks

RERUNS = 5  # re-runs of each over-budget call; the fastest is its own cost


def recheck(scenario, timing: np.ndarray, specs, frames_in_order) -> list[dict | None]:
    """For each ISR of the record, None if it had no overrun, else what its re-run found:
    `rerun_ticks`, `rerun_ns` (the fastest re-run of each recorded over-budget call),
    `interrupted` (re-ran within budget), `overruns` (re-ran over it, or not re-run).

    `frames_in_order`: the run's (can_id, payload) pairs as its trace holds them."""
    wanted = [set(overrun_ticks(row).tolist()) if row[T_OVERRUNS] > 0 else set() for row in timing]
    if not any(wanted):
        return [None] * len(specs)
    fastest = replay_reruns(scenario, frames_in_order, wanted, timing[:, T_BUDGET])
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


def replay_reruns(scenario, frames_in_order, wanted: list[set], budgets) -> list[dict]:
    """The firmware of `scenario` fed with the run's frames up to the last tick of
    `wanted` (per ISR, the ticks of the calls to re-run), re-running those ticks
    (_RerunningTick); per ISR, {tick: fastest re-run [ns]} of the calls reached."""
    from hil.drives import firmware_for
    from hil.nodes.firmware_side import FirmwareSide
    from hil.wire import frames

    cfg = scenario.section("firmware")
    side = FirmwareSide(firmware_for(cfg["name"]), cfg, scenario.board_config)
    rerunning = side._tick = _RerunningTick(side._tick, wanted, budgets)
    ahead = iter(sorted(rerunning.ticks))
    due = next(ahead)  # the next tick to re-run
    with _compiled_step(side) as step:
        for can_id, payload in frames_in_order:
            if can_id == frames.DRIVE_COMMAND_ID:  # kept in the queue both paths read
                side.drive_command(payload)
            elif can_id == frames.PLANT_SAMPLE_ID:
                # the Python path once the next sample may run the tick to re-run: not
                # side.next_tick of every sample, which costs half a step; a sample that
                # jumps onto it over lost ones runs in the step, and the call, not
                # re-run, stays an overrun
                if step is None or side.last_tick + 1 >= due:
                    side.plant_sample(payload)
                else:
                    step.step(can_id, payload)
                while side.last_tick >= due:
                    due = next(ahead, None)
                    if due is None:
                        return rerunning.fastest
    return rerunning.fastest


@contextlib.contextmanager
def _compiled_step(side):
    """A FirmwareStep on `side` recording into a temporary directory (removed after),
    or None if the side's firmware cannot run through one (FirmwareStep.unsupported)."""
    from hil.nodes.bus_nodes import SentFrames
    from hil.nodes.compiled_steps import FirmwareStep
    from hil.nodes.sink import RowSink

    if FirmwareStep.unsupported(side) is not None:
        yield None
        return
    with tempfile.TemporaryDirectory(prefix="hil-recheck-") as tmp:
        sink, sent = RowSink(tmp, "firmware", side.firmware.probe_names), SentFrames(tmp, "firmware")
        try:
            # the replay's frames are the ones the firmware heard, in order: none is
            # waited for, none superseded (the Python path's plant_sample runs each)
            yield FirmwareStep(side, sink, sent, wait_command=False, latest_only=False)
        finally:
            sink.close()
            sent.close()
