"""A run's over-budget calls re-run: a slow ISR told from a host that interrupted it.

A run's timing record (firmware.scheduler) counts each warm call longer than its budget
as an overrun, in host time, and keeps the ticks of the first MAX_OVERRUN_TICKS. On a
time-shared machine most of them are not the firmware's doing: the OS ran another
process on the core, an interrupt came, the hypervisor took the virtual CPU, for tens or
hundreds of microseconds in the middle of a call of well under one. `recheck` tells the
two apart after the run: it replays the firmware over the run's own frames
(hil.timing.vectors_from_frames: each call's input registers and the state it found),
re-runs each recorded over-budget call RERUNS times, warm, in the measuring loop of the
pytest plugin (hil.timing.measure_isr), and keeps the fastest. A call whose own work fits
its budget re-runs within it: it was interrupted (a fact of the host). One whose work
does not re-runs over it again: an overrun (a fact of the firmware: a slow path, a
regression). Overruns past the recorded ones are not re-run, and stay overruns.

Why a re-run rather than the OS's counters read around each call: the interruptions of a
virtual machine (steal time, the host's own interrupts) show in no counter of the guest,
and a counter read (a system call) around every call would cost more than the call.
"""
from __future__ import annotations

import numpy as np

from firmware.scheduler import T_BUDGET, T_OVERRUNS, overrun_ticks

RERUNS = 5  # re-runs of each over-budget call; the fastest is its own cost


def recheck(scenario, timing: np.ndarray, specs, frames_in_order) -> list[dict | None]:
    """For each ISR of the record, None if it had no overrun, else what its re-run found:
    `rerun_ticks`, `rerun_ns` (the fastest re-run of each recorded over-budget call),
    `interrupted` (re-ran within budget), `overruns` (re-ran over it, or not re-run).

    `frames_in_order`: the run's (can_id, payload) pairs as its trace holds them."""
    from hil.drives import firmware_for
    from hil.timing import measure_isr, vectors_from_frames

    wanted = {spec.name: overrun_ticks(row).tolist() for row, spec in zip(timing, specs)
              if row[T_OVERRUNS] > 0}
    if not wanted:
        return [None] * len(specs)
    cfg = scenario.section("firmware")
    vectors = vectors_from_frames(scenario, frames_in_order, "the run's own frames", wanted)
    _inputs, state, params, outputs, *_ = firmware_for(cfg["name"]).new_memory(cfg, scenario.board_config)
    out = []
    for row, spec in zip(timing, specs):
        if spec.name not in wanted:
            out.append(None)
            continue
        calls = vectors.get(spec.name)
        if calls is None or not len(calls):  # the frames did not reach those ticks
            out.append({"rerun_ticks": [], "rerun_ns": [], "interrupted": 0,
                        "overruns": int(row[T_OVERRUNS])})
            continue
        measured = measure_isr(spec, calls, state, params, outputs, repeats=RERUNS)
        fastest = measured.durations_ns.min(axis=0)
        interrupted = int((fastest <= row[T_BUDGET]).sum())
        out.append({"rerun_ticks": [int(k) for k in calls.ticks],
                    "rerun_ns": [float(ns) for ns in fastest],
                    "interrupted": interrupted,
                    "overruns": int(row[T_OVERRUNS]) - interrupted})
    return out
