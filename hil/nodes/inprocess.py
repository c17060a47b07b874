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
from hil.nodes.firmware_side import SLOW_DIVISOR, FirmwareSide
from hil.nodes.host import HostSide
from hil.nodes.plant_side import PlantSide
from hil.nodes.result import FrameLog, RunResult
from hil.wire import frames


def board_config(scenario) -> dict:
    """The board constants' inputs (see firmware.board.board_values) from a scenario."""
    sensors = scenario.section("sensors")
    return {
        "adc_bits": sensors["adc_bits"],
        "adc_current_range": sensors["adc_current_range"],
        "adc_vdc_range": sensors["adc_vdc_range"],
        "encoder_lines": sensors["encoder_lines"],
        "pwm_period_counts": scenario.section("converter")["pwm_period_counts"],
    }


def make_sides(scenario):
    """(PlantSide, FirmwareSide, HostSide) of a scenario."""
    fw_cfg = scenario.section("firmware")
    firmware = firmware_for(fw_cfg["name"])
    plant = PlantSide(scenario)
    fw = FirmwareSide(firmware, fw_cfg, board_config(scenario))
    host = HostSide(scenario.section("reference"), scenario.duration, SLOW_DIVISOR)
    return plant, fw, host


def assemble_signals(scenario, host, plant_names, plant_rows, probe_names, probe_rows) -> dict:
    """signals.npz's arrays: t, ref, the plant's rows and the firmware's probes (fw_*).

    Rows are per tick from 0; the two row sets may differ in length after a failure: the
    signals then cover the ticks both have."""
    n = min(len(plant_rows), len(probe_rows))
    ticks = np.arange(n)
    signals = {"t": ticks * scenario.tick, "ref": host.reference_at_tick(ticks)}
    for i, name in enumerate(plant_names):
        signals[name] = np.array(plant_rows[:n, i])
    for i, name in enumerate(probe_names):
        signals[f"fw_{name}"] = np.array(probe_rows[:n, i])
    return signals


def run(scenario, *, ticks: int | None = None, record_frames: bool = True,
        progress: Callable[[int, int], None] | None = None) -> RunResult:
    """Run `scenario` for its duration (or `ticks` ticks) and return the result."""
    plant, fw, host = make_sides(scenario)
    n = scenario.ticks if ticks is None else int(ticks)
    log = FrameLog(n) if record_frames else None
    rows = np.zeros((n, len(plant.signal_names)), dtype=np.float64)
    probe = np.zeros((n, len(fw.firmware.probe_names)), dtype=np.float64)
    wall0 = time.perf_counter()

    def send_command(m):
        command = host.command(m)
        fw.drive_command(command)
        if log is not None:
            log.add(m * SLOW_DIVISOR, frames.DRIVE_COMMAND_ID, command)

    for m in host.initial_commands(n):
        send_command(m)
    for k in range(n):
        sample = plant.sample()
        if log is not None:
            log.add(k, frames.PLANT_SAMPLE_ID, sample)
        m = host.command_due_after_sample(k, n)
        if m >= 0:
            send_command(m)
        _, status_sent = fw.plant_sample(sample)
        if log is not None:
            log.add(k, frames.GATE_COMMAND_ID, fw.gate_buf)
            if status_sent:
                log.add(k, frames.DRIVE_STATUS_ID, fw.status_buf)
        probe[k] = fw.probe[:probe.shape[1]]
        rows[k] = plant.advance()
        plant.latch(fw.gate_buf)
        if progress is not None and (k & 1023) == 0:
            progress(k, n)
    wall = time.perf_counter() - wall0
    if log is not None:
        log.sort_canonical()

    signals = assemble_signals(scenario, host, plant.signal_names, rows,
                               fw.firmware.probe_names, probe)
    return RunResult(
        scenario=scenario, transport="in-process", ticks=n, wall_time=wall,
        signals=signals, frames=log, timing=fw.timing.copy(),
        isr_specs=fw.firmware.isrs, counters={
            "gate_crc_errors": plant.bad_gate_crc, "stale_gates": plant.stale_gates})
