"""The in-process runner: plant, firmware and host in one process, the same frames.

No sockets: it passes the very frames the bus nodes would exchange, in lock-step order,
through the same `PlantSide`, `FirmwareSide` and `HostSide` code, so its signals and its
trace are bit-identical to a lock-step bus run of the same scenario. For batch work
(sweeps, tuning) and for the test suite.

    from hil.scenario import load_scenario
    from hil.nodes.inprocess import run
    result = run(load_scenario("srm-loria"))
    result.signals["w_M"], result.signals["ref"], result.frames
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from hil.drives import firmware_for
from hil.faults import FaultPlan, FrameFaults
from hil.nodes import rules
from hil.nodes.firmware_side import FirmwareSide, as_u8
from hil.nodes.host import LEAD, HostSide
from hil.nodes.plant_side import PlantSide
from hil.nodes.result import FrameLog, RunResult
from hil.wire import frames


def make_sides(scenario):
    """(PlantSide, FirmwareSide, HostSide) of a scenario, sharing one fault plan."""
    fw_cfg = scenario.section("firmware")
    firmware = firmware_for(fw_cfg["name"])
    plan = FaultPlan.of_scenario(scenario)
    plant = PlantSide(scenario, plan)
    fw = FirmwareSide(firmware, fw_cfg, scenario.board_config, plan)
    host = HostSide(scenario.section("reference"), scenario.duration, scenario.slow_divisor)
    return plant, fw, host


class HostSender:
    """The host's sending rule, shared by the in-process runner and `hil run`'s host:
    DriveCommand(0..LEAD) to start, then, on seeing a frame of tick k, every command up
    to millisecond k / slow + LEAD not sent yet (those of milliseconds already past, after a
    silence, are skipped: no tick of theirs is left to run), through the plan's
    DriveCommand faults."""

    def __init__(self, host: HostSide, ticks: int, plan):
        self.host = host
        self.ticks = ticks
        self.faults = FrameFaults(plan, "DriveCommand")
        self.slow = host.slow_divisor
        self.next_m = 0
        self.last_m = (ticks - 1) // self.slow

    def _send(self, upto: int, first: int):
        out = []
        m = max(self.next_m, first)
        while m <= min(upto, self.last_m):
            for data in self.faults.send(m * self.slow, self.host.command(m)):
                out.append((m, data))
            m += 1
        self.next_m = max(self.next_m, m)
        return out

    def start(self) -> list:
        """[(millisecond, bytes)] to send before the first tick."""
        return self._send(LEAD, 0)

    def seen(self, k: int) -> list:
        """[(millisecond, bytes)] to send on seeing a frame of tick k."""
        m = k // self.slow
        if m + LEAD < self.next_m:
            return []
        return self._send(m + LEAD, m)


def assemble_signals(scenario, host, plant_names, plant_rows, probe_names, probe_rows) -> dict:
    """signals.npz's arrays: t, ref, the plant's rows and the firmware's probes (fw_*).

    Rows are per tick from 0; the two row sets may differ in length after a failure: the
    signals then cover the ticks both have."""
    n = min(len(plant_rows), len(probe_rows))
    ticks = np.arange(n)
    signals = {"t": ticks * scenario.tick, "ref": host.reference_at_tick(ticks)}
    # the signals are columns of the row sets, not copies: a copy of every column would
    # fault in fresh pages for all of them (some 3 ms a 2 s run), for arrays that are
    # mostly written to signals.npz or reduced to a few figures
    for i, name in enumerate(plant_names):
        signals[name] = plant_rows[:n, i]
    for i, name in enumerate(probe_names):
        signals[f"fw_{name}"] = probe_rows[:n, i]
    return signals


def run(scenario, *, ticks: int | None = None, record_frames: bool = True,
        progress: Callable[[int, int], None] | None = None) -> RunResult:
    """Run `scenario` for its duration (or `ticks` ticks) and return the result."""
    plant, fw, host = make_sides(scenario)
    n = scenario.ticks if ticks is None else int(ticks)
    log = FrameLog(n, scenario.slow_divisor) if record_frames else None
    rows = np.zeros((n, len(plant.signal_names)), dtype=np.float64)
    probe = np.zeros((n, len(fw.firmware.probe_names)), dtype=np.float64)
    wall0 = time.perf_counter()

    sender = HostSender(host, n, plant.plan)
    slow = host.slow_divisor
    gate_max = -1  # the newest GateCommand tick the firmware sent (places DriveStatus)

    def send_commands(commands):
        for m, data in commands:
            fw.drive_command(data)
            if log is not None:
                log.add(m * slow, frames.DRIVE_COMMAND_ID, as_u8(data))

    send_commands(sender.start())
    for k in range(n):
        sent = plant.sample_frames()
        if log is not None:
            for data in sent:
                log.add(rules.tick_of(data), frames.PLANT_SAMPLE_ID, as_u8(data))
        if sent:
            send_commands(sender.seen(max(rules.tick_of(d) for d in sent)))
        gates = []
        for data in sent:
            fw_k, _ = fw.plant_sample(data)
            if fw_k < 0:
                continue
            for g in fw.out_gates:
                gates.append(bytes(g))
                gate_max = max(gate_max, rules.tick_of(g))
                if log is not None:
                    log.add(rules.tick_of(g), frames.GATE_COMMAND_ID, as_u8(g))
            if log is not None:
                for st in fw.out_status:
                    log.add(int(rules.status_tick(gate_max, slow)), frames.DRIVE_STATUS_ID, as_u8(st))
        if gates:
            send_commands(sender.seen(gate_max))
        probe[k] = fw.probe[:probe.shape[1]]
        rows[k] = plant.advance()
        for g in gates:
            plant.latch(g)
        if progress is not None and (k & 1023) == 0:
            progress(k, n)
    wall = time.perf_counter() - wall0
    if log is not None:
        log.sort_canonical()

    signals = assemble_signals(scenario, host, plant.signal_names, rows,
                               fw.firmware.probe_names, probe)
    result = RunResult(
        scenario=scenario, transport="in-process", ticks=n, wall_time=wall,
        signals=signals, frames=log, timing=fw.timing.copy(),
        isr_specs=fw.firmware.isrs_for(scenario.tick), counters={
            "gate_crc_errors": plant.bad_gate_crc, "stale_gates": plant.stale_gates,
            "duplicate_gates": plant.duplicate_gates, **fw.protection_counters()})
    result.fault_record = plant.plan.record()  # report.json's run.faults
    return result
