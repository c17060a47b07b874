"""The outputs of a run: report.json, signals.npz and summary.png.

report.json (schema in the README): `settings` (the scenario, every default filled),
`run` (transport, ticks, simulated and wall time, real-time factor, mode, outcome),
`metrics` (tracking errors of the plant's true speed or angle against the reference),
`isr_timing` (per ISR, see hil.timing; with a `[timing] target`, each ISR's `cycles` on
it, hil.cycles.run), `bus` (frames per ID, bus load at the configured
bitrates), `faults` (every injected fault: its settings, the tick it started and ended),
`counters` (CRC errors, stale or missed GateCommands, unknown frames, the firmware's
protection counters), and `units`: the unit of every number in it, as dotted-path
patterns (`UNITS`: the first pattern that matches a number's path gives its unit; the bus
loads are percentages of the bus's time, 365 % meaning the traffic would need 3.65 buses).
"""
from __future__ import annotations

import fnmatch
import json
import math
from pathlib import Path

import numpy as np

from firmware.scheduler import T_OVERRUNS
from hil.timing import clock_overhead_ns, isr_statistics
from hil.wire import frames

SCHEMA_VERSION = 2  # 2: bus loads in percent (`*_percent`), the `units` table

# The unit of each number of report.json: (fnmatch pattern of its dotted path, list items
# as `[]`, unit); the first match wins. Keys ending in _s, _ns, _percent, _tick or _mb
# carry their unit in their name.
UNITS = (
    ("schema", "version number"),
    ("settings.*", "the scenario's units (docs/scenario-schema.md)"),
    ("faults[].*", "the fault's own units (docs/faults.md); *_tick: tick numbers"),
    ("*_percent", "% of the bus's time (100 % = a bus kept busy)"),
    ("*_percent.*", "% of the bus's time (100 % = a bus kept busy)"),
    ("*_ns", "ns"), ("*_ns[]", "ns"), ("*_s", "s"), ("*_mb", "MiB"),
    ("*_tick", "tick number (-1 or null: none)"), ("*_ticks", "ticks"),
    ("run.tick", "s (the tick period)"),
    ("run.simulated_time", "s"), ("run.wall_time", "s"), ("run.nodes.*.wall_time", "s"),
    ("run.first_tick_time", "s since the Unix epoch (the host's first PlantSample)"),
    ("run.realtime_factor", "simulated s per wall-clock s"),
    ("run.ticks", "ticks"), ("run.ticks_planned", "ticks"), ("run.nodes.*.ticks", "ticks"),
    ("run.nodes.*", "count"),
    ("run.record_every", "ticks (signals.npz holds one row every N ticks)"),
    ("run.coverage.*.record_every", "ticks (one row every N ticks)"),
    ("run.coverage.trace.frames", "frames"), ("run.coverage.signals.rows", "rows of signals.npz"),
    ("run.coverage.*.ticks", "ticks"), ("run.coverage.counters.*", "ticks the node's counters cover"),
    ("run.failure.exit_code", "process exit code"), ("run.failure.signal", "signal number"),
    ("metrics.*", "metrics.unit (rad/s or rad)"),
    ("isr_timing.isrs[].load", "share of the ISR's period (1 = 100 %)"),
    ("isr_timing.isrs[].target.load", "share of the ISR's period (1 = 100 %)"),
    ("isr_timing.isrs[].target.host_to_target", "target s per host s"),
    ("isr_timing.isrs[].histogram.counts[]", "calls"),
    ("isr_timing.isrs[].cycles.calls", "calls"),
    ("isr_timing.isrs[].cycles.loop_bound", "runs of a loop's header per entry into the loop"),
    ("isr_timing.isrs[].cycles.*load", "share of the ISR's period on the target (1 = 100 %)"),
    ("isr_timing.isrs[].cycles.*", "target cycles (hil.cycles)"),
    ("isr_timing.isrs[].calls", "calls"),
    ("isr_timing.isrs[].overruns", "calls over budget after the cold ones, less those "
     "whose re-run fits the budget (interrupted)"),
    ("isr_timing.isrs[].over_budget", "calls over budget after the cold ones"),
    ("isr_timing.isrs[].interrupted", "calls over budget whose re-run fits it (hil.overrun_check)"),
    ("isr_timing.isrs[].reruns.ticks[]", "ticks"),
    ("isr_timing.isrs[].reruns.fastest_ns[]", "ns (host)"),
    ("isr_timing.isrs[].cold_calls", "calls (the run's first ones: firmware.scheduler.COLD_CALLS)"),
    ("isr_timing.overrun_policy.*", "calls"),
    ("isr_timing.missed_gate_commands", "count"),
    ("bus.frames.*", "frames"), ("bus.load.bitrate", "bit/s"), ("bus.load.data_bitrate", "bit/s"),
    ("counters.prot_longest_gap", "ticks"),
    ("counters.*", "count"),
)


def unit_of(path: str) -> str | None:
    """The unit of the number at a dotted report.json path (list items as `[]`), or None.
    `[]` is literal in the patterns (not fnmatch's character set)."""
    def plain(text):
        return text.replace("[]", "\x00")
    return next((unit for pattern, unit in UNITS
                 if fnmatch.fnmatchcase(plain(path), plain(pattern))), None)


def frame_bits(length: int, fd: bool) -> tuple[float, float]:
    """Worst-case bits of one frame with an 11-bit ID: (at the nominal rate, at the data rate).

    Classic: 44 + 8 n bits of fields, stuffing of up to (34 + 8 n - 1) / 4 bits, 3 bits of
    interframe space. CAN FD with bit-rate switch: arbitration and end at the nominal rate
    (29 bits + 3 interframe), control, data and CRC (17 bits, 21 above 16 bytes, plus the
    fixed stuff bits) at the data rate, with stuffing of up to a fifth."""
    if not fd:
        return 44 + 8 * length + math.floor((34 + 8 * length - 1) / 4) + 3, 0.0
    crc = 17 if length <= 16 else 21
    data_phase = 5 + 8 * length + crc + math.ceil(crc / 4)
    return 29 + 3 + 4, data_phase * 1.2


def bus_load(frame_counts: dict[int, int], simulated_time: float, bitrate: float,
             data_bitrate: float) -> dict:
    """The bus load the traffic would cause on a real CAN (FD) bus [% of the bus's time]."""
    per_id = {}
    total = 0.0
    for can_id, count in frame_counts.items():
        name, length, fd, _ = frames.FRAMES[can_id]
        nominal, data = frame_bits(length, fd)
        seconds = count * (nominal / bitrate + data / data_bitrate)
        per_id[name] = 100 * seconds / simulated_time if simulated_time > 0 else float("nan")
        total += seconds
    load = 100 * total / simulated_time if simulated_time > 0 else float("nan")
    app = sum(v for k, v in per_id.items() if k in ("DriveCommand", "DriveStatus"))
    return {"bitrate": bitrate, "data_bitrate": data_bitrate, "load_percent": load,
            "per_frame_percent": per_id, "over_100_percent": bool(load > 100.0),
            "application_frames_load_percent": app}


METRICS_CHUNK = 1 << 18  # [rows] read at a time: the host's memory stays flat however long the run


def tracking_metrics(signals, mode: str) -> dict:
    """Errors of the plant's true speed (or angle) against the reference in force.

    `signals`: arrays, or a bus run's columns (hil.live_outputs.ColumnStore), read a
    chunk of METRICS_CHUNK rows at a time."""
    if "t" not in signals or len(signals["t"]) == 0:
        return {}
    t = signals["t"]
    name = "w_M" if mode == "speed" else "theta_M"
    true, ref = signals[name], signals["ref"]
    n = len(t)
    half_from = float(t[-1]) / 2
    sq = sq_half = 0.0
    worst = worst_half = 0.0
    n_half = 0
    for a in range(0, n, METRICS_CHUNK):
        b = min(n, a + METRICS_CHUNK)
        err = np.asarray(true[a:b], dtype=np.float64) - np.asarray(ref[a:b], dtype=np.float64)
        half = np.asarray(t[a:b]) >= half_from
        # sums of squares, not np.dot: BLAS's dot spreads a long vector over threads that
        # then spin, taking the core of the run next to it (two sweep points at once ran
        # at a third of their speed)
        sq += float(np.square(err).sum())
        worst = max(worst, float(np.max(np.abs(err))))
        tail = err[half]
        if len(tail):
            sq_half += float(np.square(tail).sum())
            worst_half = max(worst_half, float(np.max(np.abs(tail))))
            n_half += len(tail)
    unit = "rad/s" if mode == "speed" else "rad"
    return {
        "quantity": name, "unit": unit,
        "error_rms": math.sqrt(sq / n),
        "error_max_abs": worst,
        "second_half_error_rms": math.sqrt(sq_half / n_half) if n_half else float("nan"),
        "second_half_error_max_abs": worst_half if n_half else float("nan"),
        "final_value": float(true[-1]), "final_reference": float(ref[-1]),
    }


def isr_cycles_of_run(result, run_frames=None) -> list[dict] | None:
    """Each ISR's cycles on the scenario's `timing.target` (hil.cycles.run), or None when the
    scenario names no target. `run_frames`: the run's frames in canonical order (a
    FrameLog: bus_run_frames), when `result` carries no FrameLog (a bus run)."""
    sc = result.scenario
    if not sc.section("timing").get("target"):
        return None
    from hil.cycles.run import run_cycles

    log = run_frame_log(result, run_frames)
    if log is None:
        return [{"target": sc.section("timing")["target"], "calls": 0, "error": "no frames recorded"}
                for _ in result.isr_specs]
    try:
        return run_cycles(sc, log.pairs_of(FIRMWARE_INPUTS), result.isr_specs)
    except (ValueError, RuntimeError) as exc:  # nothing to replay, or an ISR it cannot count
        return [{"target": sc.section("timing")["target"], "calls": 0, "error": str(exc)}
                for _ in result.isr_specs]


FIRMWARE_INPUTS = (frames.DRIVE_COMMAND_ID, frames.PLANT_SAMPLE_ID)  # the frames a firmware hears


def run_frame_log(result, run_frames=None):
    """The run's frames in canonical order, for a replay of its firmware (a FrameLog):
    `run_frames` (a bus run's, read from its frame logs or trace), or its own frame log
    (in-process), or None."""
    return run_frames if run_frames is not None else result.frames


def bus_run_frames(out: Path):
    """A bus run's DriveCommands and PlantSamples in canonical order (a FrameLog), for a
    replay of its firmware: from the senders' frame logs in OUT/.parts, else from
    trace.log, else None."""
    from hil.nodes.recorder import firmware_input_frames
    from hil.nodes.result import FrameLog
    from hil.run import PARTS

    log = firmware_input_frames(out / PARTS)
    if log is None and (out / "trace.log").exists():
        from hil.wire.trace import read_trace

        log = FrameLog(0, 1)
        for m in read_trace(out / "trace.log"):
            if m.arbitration_id in FIRMWARE_INPUTS:
                log.add(0, m.arbitration_id, np.frombuffer(bytes(m.data), dtype=np.uint8))
    return log


def has_overruns(timing: np.ndarray) -> bool:
    """Whether a run's timing record counts a call over budget."""
    return timing.ndim == 2 and timing.shape[1] > T_OVERRUNS and bool(timing[:, T_OVERRUNS].any())


def rechecked(result) -> bool:
    """Whether a run's over-budget calls are re-run (rechecked_overruns): it had some, and
    it did not fail."""
    return not result.error and has_overruns(result.timing)


def rechecked_overruns(result, run_frames=None) -> list | None:
    """hil.overrun_check.recheck of a run's over-budget calls, if it had any and its
    frames are at hand (None otherwise: every call over budget then counts). Not for a
    failed run: it ends as soon as its outputs are written (the re-run's replay takes
    about 0.1 s, but seconds on a cold numba cache, where its loop compiles)."""
    if not rechecked(result):
        return None
    timing = result.timing
    log = run_frame_log(result, run_frames)
    if log is None:
        return None
    from hil.overrun_check import recheck

    return recheck(result.scenario, timing, result.isr_specs, log)


def build_report(result, facts: dict | None = None, run_frames=None) -> dict:
    sc = result.scenario
    counts = {}
    if result.frames is not None:
        ids, n = np.unique(result.frames.can_id[:result.frames.n], return_counts=True)
        counts = {int(i): int(c) for i, c in zip(ids, n) if int(i) in frames.FRAMES}
    elif "frames" in (facts or {}):
        counts = facts["frames"]
    bus_cfg = sc.section("bus")
    timing_cfg = sc.section("timing")
    simulated = result.ticks * sc.tick  # the ticks run (signals.npz may keep one in N)
    run_facts = dict((facts or {}).get("run", {}))
    faults = run_facts.pop("faults", None) or []
    isrs = isr_statistics(result.timing, result.isr_specs, timing_cfg["host_to_target"],
                          rechecked_overruns(result, run_frames))
    cycles = isr_cycles_of_run(result, run_frames)
    for stats, c in zip(isrs, cycles or []):
        stats["cycles"] = c
    report = {
        "schema": SCHEMA_VERSION,
        "settings": sc.to_dict(),
        "run": {
            "transport": result.transport,
            "ticks": int(result.ticks),
            "ticks_planned": sc.ticks,
            "tick": sc.tick,
            "simulated_time": simulated,
            "wall_time": result.wall_time,
            "realtime_factor": simulated / result.wall_time if result.wall_time > 0 else None,
            "outcome": "failed" if result.error else "completed",
            "error": result.error,
            **run_facts,
        },
        "faults": faults,
        "metrics": tracking_metrics(result.signals, sc.section("reference")["mode"]),
        "isr_timing": {
            "isrs": isrs,
            "measurement_overhead": clock_overhead_ns(),
            "assumption": (f"target time = host time x {timing_cfg['host_to_target']:g} "
                           "(scenario timing.host_to_target): a uniform slowdown, no caches "
                           "or wait states modelled"),
            # real-time runs only (hil.overrun.OverrunPolicy, from the firmware node)
            "overrun_policy": (facts or {}).get("run", {}).get("nodes", {}).get("firmware", {})
            .get("overrun_policy"),
            "missed_gate_commands": result.counters.get("missed_deadlines"),
        },
        "bus": {
            "frames": {frames.FRAMES[i][0]: c for i, c in counts.items()},
            "load": bus_load(counts, simulated, bus_cfg["bitrate"], bus_cfg["data_bitrate"]),
        },
        "counters": dict(result.counters),
        "units": [list(pair) for pair in UNITS],
    }
    return report


def _clean(value):
    """JSON-safe: NaN and inf become None."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.generic):
        return _clean(value.item())
    return value


def write_outputs(result, out_dir, facts: dict | None = None, plot: bool = True) -> dict:
    """report.json, signals.npz and summary.png of `result` in out_dir; returns the report.

    report.json is written first (on a full disk the few kilobytes that say what happened
    matter most), and again whenever a file after it fails. A file that cannot be written
    is removed (a torn archive or image is of no use, and its room goes to the others),
    and the run counts as failed, if nothing failed before, with that file's error:
    report.json says so. A report.json that cannot be written raises its WriteError
    (it is written whole or not at all)."""
    from hil.errors import WriteError
    from hil.out_dir import write_failure, write_whole, written

    out = Path(out_dir)
    facts = facts if facts is not None else {}
    run_frames = None
    if result.frames is None and (result.scenario.section("timing").get("target")
                                  or rechecked(result)):
        run_frames = bus_run_frames(out)

    def write_report() -> dict:
        report = build_report(result, facts, run_frames)
        write_whole(out / "report.json", json.dumps(_clean(report), indent=2) + "\n")
        return report

    def failed(exc: WriteError, path: Path) -> dict:
        path.unlink(missing_ok=True)
        if not result.error:
            result.error = str(exc)
            facts.setdefault("run", {})["failure"] = write_failure(exc)
        return write_report()  # it says why the run failed

    report = write_report()
    npz = out / "signals.npz"
    try:
        with written(npz):
            if hasattr(result.signals, "write_npz"):  # a bus run's columns, streamed into place
                result.signals.write_npz(npz)
            else:
                np.savez(npz, **result.signals)
    except WriteError as exc:
        report = failed(exc, npz)
    if plot:
        from hil.plots import summary_plot

        png = out / "summary.png"
        try:
            with written(png):
                summary_plot(result, report, png)
        except WriteError as exc:
            report = failed(exc, png)
    return report
