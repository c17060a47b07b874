"""The benchmark of the whole emulator (`hil bench`): every speed figure and its target.

Sits at the top of the harness, next to `hil.run`: it runs the compiled batch loop
(`hil.nodes.batch`), `hil run` itself in subprocesses (lock-step and real time over the
local bus, over SocketCAN where the kernel has it; warm and cold numba caches), and a
`hil run` whose node loops profile their own stages, and gathers in one dict (`run_bench`):

    isr            per-ISR cost per call [ns], per firmware (from the firmware's own timing)
    clock          the clock those timings read (firmware.clock: tsc or clock_gettime) and
                   what one read costs [ns] (each ISR call's figure includes one)
    plant          plant cost per tick [ns] per motor and converter model (closed loop)
    batch          in-process real-time factor of each shipped scenario (median of repeats)
    targets_batch  srm-loria and synrm-speed-step, average and switching converter
    recording      batch real-time factor with and without frame/signal recording (the
                   cost: the median of adjacent pairs' costs)
    bus            lock-step real-time factor over the local bus (plant node loop time)
    socketcan      the same over SocketCAN, or why not
    realtime       missed-deadline rate of a --realtime run
    jitter         how often the machine stalls a running loop on each core (gaps > 20 us
                   between two clock reads, per second), and the floor that sets under the
                   real-time figure: the deadlines a 10 kHz loop whose work cost nothing
                   would miss here, on one core and across the bus run's two
    first_tick     `hil run` start -> first tick [s], warm and cold numba cache
    whole_run      `hil run --set scenario.duration=10` as a user runs it (summary.png and
                   every output): the process's time beyond its ticks, before the first tick
                   and after the last (`hil bench --only whole_run`: this row alone)
    memory         peak resident memory [MB] of the host and of the largest node, short
                   and long run (growth with run length)
    breakdown      per tick of a bus run [us], per node: receive, decode, ISR, encode, send,
                   plant, record, waiting (hil.nodes.bus_nodes.StageProfile), other, total
    sweep          `hil sweep` of 40 srm-loria points (2 s each) on the local Dask cluster
                   and on one worker: points per second, speed-up, per-point overhead
    checks         every target: value, limit, met

`format_table(results)` prints it for people; `hil bench --json` prints the dict. The
closing note (`closing_note`) says, for each missed target, where the time goes.
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# the speed targets, on the 2-core machine
TARGET_BATCH_AVERAGE = 300.0     # [x real time] in-process, average converter
TARGET_BATCH_SWITCHING = 100.0   # [x real time] in-process, switching converter
TARGET_BUS_LOCKSTEP = 3.0        # [x real time] separate processes, local bus, 10 kHz
TARGET_MISSED = 0.001            # missed-deadline fraction of a 1.0x --realtime run
TARGET_FIRST_TICK = 3.0          # [s] `hil run` to the first tick, warm numba cache
TARGET_WHOLE_RUN_BEYOND = 2.5    # [s] a 10 s `hil run`'s process beyond its ticks: start and end
WHOLE_RUN_DURATION = 10.0        # [s] simulated
TARGET_RECORDING_COST = 0.20     # fraction of the batch real-time factor

TARGET_SCENARIOS = ("srm-loria", "synrm-speed-step")
TARGET_ROUNDS = 15       # batch target runs per case (medians), ...
TARGET_SPACING_S = 2.0   # [s] ... this far apart: spread over half a minute
MODELS = ("average", "switching")
RECORDING_PAIRS = 11     # recorded / bare run pairs per scenario (the cost: their median)
TARGET_SWEEP_SPEEDUP = 1.8       # [x] sweep points/s, local cluster against one worker (2 cores)
TARGET_SWEEP_OVERHEAD = 0.05     # fraction of a point's run time: scheduling, transfer, the row
SWEEP_GRID = ("motor.r=4.2,4.4,4.6,4.8,5.0,5.2,5.4,5.6", "firmware.k_p=6e3,8e3,1e4,1.2e4,1.4e4")  # 40 points
SWEEP_ROUNDS = 5  # alternated rounds of the sweep row (cluster, one worker, ...): the best of each
QUICK_SWEEP_GRID = ("motor.r=4.5,5.5", "firmware.k_p=8e3,1.2e4")  # --quick: 4 points of 0.05 s


def _model_override(model: str) -> list[str]:
    return [f'converter.model="{model}"']


# ---------------------------------------------------------------------------------------
# in-process: the compiled batch loop


def bench_batch(names, repeats: int, max_duration: float | None) -> dict:
    """In-process (compiled) real-time factor of each scenario in `names`."""
    from hil.nodes.batch import batch_supported, run_batch
    from hil.scenario import load_scenario

    out = {}
    for name in names:
        overrides = [f"scenario.duration={max_duration}"] if max_duration else []
        try:
            scenario = load_scenario(name, overrides)
        except Exception:  # a duration cap finer than the scenario allows: run it whole
            scenario = load_scenario(name)
        factors = [run_batch(scenario).realtime_factor for _ in range(repeats)]
        median = statistics.median(factors)
        out[name] = {"realtime_factor": median, "runs": factors,
                     "simulated_s": scenario.duration,
                     "engine": "python (fallback)" if batch_supported(scenario) else "compiled"}
    return out


def bench_targets_and_plant(repeats: int, duration: float, spacing: float = 0.0) -> tuple[dict, dict, dict]:
    """(batch factors of the target scenarios per model, plant ns/tick, ISR ns/call).

    `repeats` rounds over the four cases, `spacing` [s] apart: a round takes a few tens
    of milliseconds, and this shared machine has slow spells of seconds to minutes, so
    rounds spread over half a minute give the medians of the machine as it usually is
    rather than of one moment of it."""
    from hil.nodes.batch import run_batch
    from hil.scenario import load_scenario
    from hil.timing import isr_statistics

    targets, plant, isr = {}, {}, {}
    cases = {(name, model): load_scenario(name, _model_override(model) + [f"scenario.duration={duration}"])
             for name in TARGET_SCENARIOS for model in MODELS}
    for scenario in cases.values():
        run_batch(scenario, ticks=1)   # loads the compiled loop
    # the repeats go round the cases, so that a slow spell of the machine (a shared virtual
    # machine has them, lasting seconds) lands on every case alike instead of on one
    factors_of = {case: [] for case in cases}
    for r in range(repeats):
        if r and spacing > 0.0:
            time.sleep(spacing)
        for case, scenario in cases.items():
            factors_of[case].append(run_batch(scenario).realtime_factor)
    for (name, model), scenario in cases.items():
        factors = factors_of[(name, model)]
        profile = {}
        result = run_batch(scenario, profile=profile)
        per_tick = {stage: ns / result.ticks for stage, ns in profile.items()}
        stats = isr_statistics(result.timing, result.isr_specs)
        calls = sum(int(s["calls"]) for s in stats)
        targets[f"{name}/{model}"] = {"realtime_factor": statistics.median(factors),
                                      "runs": factors, "per_tick_ns": per_tick,
                                      "isr_calls_per_tick": calls / result.ticks}
        motor = scenario.section("motor")["kind"]
        plant[f"{motor}/{model}"] = {"ns_per_tick": per_tick["plant"],
                                     "sample_ns_per_tick": per_tick["sample"],
                                     "scenario": name}
        if model == "average":
            fw = scenario.section("firmware")["name"]
            isr[fw] = _isr_figures(stats)
    # the fixed-point SynRM firmware's ISRs
    scenario = load_scenario("synrm-speed-step", ['firmware.name="synrm-liu-fixed"',
                                                  f"scenario.duration={duration}"])
    result = run_batch(scenario)
    isr["synrm-liu-fixed"] = _isr_figures(isr_statistics(result.timing, result.isr_specs))
    return targets, plant, isr


def _isr_figures(stats) -> dict:
    """hil bench's figures of each ISR, from hil.timing.isr_statistics."""
    return {s["name"]: {"mean_ns": s["mean_ns"], "p99_9_ns": s["p99_9_ns"],
                        "max_ns": s["max_ns"], "calls": s["calls"]} for s in stats}


def bench_clock() -> dict:
    """firmware.clock's source and the cost of one read [ns] (two back-to-back reads)."""
    from firmware.clock import clock_source
    from hil.timing import clock_overhead_ns

    overhead = clock_overhead_ns(200_000)
    return {"source": clock_source(), "read_ns": overhead["mean_ns"], "read_min_ns": overhead["min_ns"]}


def bench_recording(repeats: int, duration: float) -> dict:
    """Batch real-time factor with every frame and signal recorded, and with none."""
    from hil.nodes.batch import run_batch
    from hil.scenario import load_scenario
    from hil.wire.trace import warm_up

    out = {}
    for name in TARGET_SCENARIOS:
        scenario = load_scenario(name, [f"scenario.duration={duration}"])
        full, bare = [], []
        for _ in range(repeats):  # in pairs a few ms apart, so machine load hits both alike
            full.append(run_batch(scenario).realtime_factor)
            bare.append(run_batch(scenario, record_frames=False, record_signals=False).realtime_factor)
        f, b = statistics.median(full), statistics.median(bare)
        # the cost from each pair, then their median: a slow spell (seconds long) that takes
        # one run of a pair takes the other too, where medians taken apart mix spells
        pair_cost = statistics.median(1.0 - fi / bi for fi, bi in zip(full, bare))
        result = run_batch(scenario)
        warm_up()   # the formatters' compile (on a cold cache) is not the writing
        with tempfile.TemporaryDirectory() as tmp:  # writing them out, for the record
            t0 = time.perf_counter()
            result.frames.write_trace(tmp, scenario.tick)
            np.savez(Path(tmp) / "signals.npz", **result.signals)
            write_s = time.perf_counter() - t0
        out[name] = {"recorded": f, "bare": b, "cost": max(0.0, pair_cost),
                     "write_outputs_s": write_s, "simulated_s": scenario.duration}
    return out


# ---------------------------------------------------------------------------------------
# `hil run` in a subprocess: bus runs, first tick, memory

# Runs `hil run` in this very process as the `hil` command does (hil.cli.command_line:
# its exit included), and prints the peak resident memory of this process (the host; each
# node reports its own in run.nodes.ROLE.peak_rss_mb) as it exits.
_WRAPPER = r"""
import atexit, json, sys
from hil.cli import command_line

def facts():
    from hil.nodes.node_main import peak_rss_mb
    print("BENCH " + json.dumps({"host_rss_mb": peak_rss_mb()}), flush=True)

atexit.register(facts)
sys.argv[0] = "hil"
command_line()
"""


def hil_run(scenario: str, overrides, *, bus: str = "local", realtime: bool = False,
            env: dict | None = None, timeout: float = 600.0, plot: bool = False) -> dict:
    """Run `hil run` in a fresh process; its report's run facts plus the wrapper's."""
    with tempfile.TemporaryDirectory(prefix="hil-bench-") as out:
        cmd = [sys.executable, "-c", _WRAPPER, "run", scenario, "--bus", bus, "--out", out,
               "--no-progress"] + ([] if plot else ["--no-plot"])
        for o in overrides:
            cmd += ["--set", o]
        if realtime:
            cmd.append("--realtime")
        started = time.time()
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                              env={**os.environ, **(env or {})})
        elapsed = time.time() - started
        facts = {}
        for line in proc.stdout.splitlines():
            if line.startswith("BENCH "):
                facts = json.loads(line[6:])
        if proc.returncode != 0 or not facts:
            tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
            raise RuntimeError(f"hil run {scenario} failed: {tail}")
        report = json.loads((Path(out) / "report.json").read_text())
    run = report["run"]
    plant = run.get("nodes", {}).get("plant", {})
    first = run.get("first_tick_time")  # [s] Unix time of the first PlantSample
    return {
        "ticks": run["ticks"], "simulated_s": run["simulated_time"],
        "host_wall_s": run["wall_time"], "plant_wall_s": plant.get("wall_time"),
        "realtime_factor": run["simulated_time"] / plant["wall_time"] if plant.get("wall_time") else None,
        "missed_deadlines": plant.get("missed_deadlines"),
        "first_tick_s": None if first is None else first - started,
        "process_s": elapsed,
        "host_rss_mb": facts.get("host_rss_mb") or 0.0,
        "node_rss_mb": max((n.get("peak_rss_mb") or 0.0 for n in run.get("nodes", {}).values()),
                           default=0.0),
    }


def bench_bus(names, repeats: int, duration: float, bus: str = "local") -> dict:
    out = {}
    for name in names:
        runs = [hil_run(name, [f"scenario.duration={duration}"], bus=bus) for _ in range(repeats)]
        factors = [r["realtime_factor"] for r in runs]
        out[name] = {"realtime_factor": statistics.median(factors), "runs": factors,
                     "plant_us_per_tick": statistics.median(
                         r["plant_wall_s"] / r["ticks"] * 1e6 for r in runs),
                     "simulated_s": duration}
    return out


def bench_socketcan(duration: float) -> dict:
    from hil.bus.transport import DEFAULT_VCAN, has_socketcan, vcan_available

    if not has_socketcan():
        return {"available": False, "why": "no AF_CAN in this kernel"}
    if not vcan_available(DEFAULT_VCAN):
        return {"available": False, "why": f"AF_CAN present but no {DEFAULT_VCAN} up"}
    result = bench_bus(TARGET_SCENARIOS[:1], 1, duration, bus=f"socketcan:{DEFAULT_VCAN}")
    return {"available": True, **result}


def bench_realtime(duration: float) -> dict:
    r = hil_run("srm-loria", [f"scenario.duration={duration}"], realtime=True)
    missed = r["missed_deadlines"] or 0
    return {"scenario": "srm-loria", "simulated_s": duration, "ticks": r["ticks"],
            "missed_deadlines": missed, "missed_fraction": missed / max(r["ticks"], 1),
            "plant_wall_s": r["plant_wall_s"]}


def bench_jitter(seconds: float) -> dict:
    """How often this machine takes the CPU away from a running process, and the floor
    that sets under --realtime. A compiled loop that only reads CLOCK_MONOTONIC records
    every gap longer than spin_probe.GAP_NS (20 us) between two reads (interrupts, the
    hypervisor, other processes), `seconds` on each core in turn (pinned; the other core
    left free, as the real-time nodes leave it most of a period: two spinning probes at
    once would take the CPU from every other task and measure themselves). Replayed under a
    paced 10 kHz loop whose work costs nothing (`spin_probe.missed_floor`), the stalls give
    the deadlines any program misses here: on one core, and for the bus run's exchange
    (PlantSample from the plant's core to the firmware's, GateCommand back), the two cores'
    records laid on one time base (as if their stalls were independent; if they come
    together the exchange's floor is the one core's). Stall figures are per core, averaged."""
    from hil.spin_probe import GAP_NS, missed_floor, stalls

    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    cores = min(2, len(cpus)) if cpus else 1
    gaps = np.zeros((cores, 200_000, 2), dtype=np.int64)
    counts = np.zeros(cores, dtype=np.int64)
    duration = int(seconds * 1e9)
    stalls(0, 1_000_000, gaps[0])  # compile or load
    try:
        for c in range(cores):
            if cpus:
                os.sched_setaffinity(0, {cpus[c]})
            counts[c] = stalls(time.monotonic_ns(), duration, gaps[c])
    finally:
        if cpus:
            os.sched_setaffinity(0, cpus)
    g = np.concatenate([gaps[c, :counts[c], 1] for c in range(cores)]) / 1000.0  # [us]
    per_core = seconds * cores
    period = 100_000  # [ns] the drives' tick
    one = [missed_floor(gaps[c:c + 1], counts[c:c + 1], duration, period, np.array([0]))
           for c in range(cores)]
    chain = np.array([0, 1, 0]) if cores == 2 else np.array([0, 0, 0])
    exchange, exchange_ticks = missed_floor(gaps, counts, duration, period, chain)
    wake = _wake_lateness(seconds, period)
    return {"seconds": seconds, "cores": cores, "gap_us": GAP_NS / 1000,
            "stalls_per_s": len(g) / per_core,
            "stolen_fraction": float(g.sum() * 1e-6 / per_core),
            "over_50us_per_s": float((g > 50).sum() / per_core),
            "over_100us_per_s": float((g > 100).sum() / per_core),
            "p50_us": float(np.median(g)) if len(g) else 0.0,
            "max_us": float(g.max()) if len(g) else 0.0,
            "floor_one_core": float(np.mean([int(m) / max(int(k), 1) for m, k in one])),
            "floor_exchange": int(exchange) / max(int(exchange_ticks), 1), **wake}


def _wake_lateness(seconds: float, period_ns: int) -> dict:
    """How late a timer wakes a sleeping loop here, as the real-time nodes sleep: to
    SLEEP_MARGIN_NS before each 10 kHz tick, with the scheduling they ask for
    (node_main.realtime_scheduling, for the bench's own thread, put back after). The share
    of wake-ups later than the margin plus a period is the share of ticks in which a
    firmware woken that late answers after the plant's deadline."""
    from hil.nodes.rules import SLEEP_MARGIN_NS
    from hil.nodes.node_main import realtime_scheduling
    from hil.spin_probe import wake_lateness

    n = max(int(seconds * 1e9 / period_ns), 10)
    late = np.zeros(n, dtype=np.int64)
    wake_lateness(10, period_ns, SLEEP_MARGIN_NS, late)  # compile or load
    can_restore = hasattr(os, "sched_getscheduler")
    if can_restore:
        before, before_param = os.sched_getscheduler(0), os.sched_getparam(0)
    scheduling = realtime_scheduling()
    try:
        wake_lateness(n, period_ns, SLEEP_MARGIN_NS, late)
    finally:
        if can_restore:
            os.sched_setscheduler(0, before, before_param)
    us = late / 1000.0
    return {"wake_scheduling": scheduling, "wake_margin_us": SLEEP_MARGIN_NS / 1000,
            "wake_p50_us": float(np.median(us)), "wake_p99_us": float(np.percentile(us, 99)),
            "wake_late_fraction": float(np.mean(late > SLEEP_MARGIN_NS + period_ns))}


def bench_first_tick(cold: bool, repeats: int = 3) -> dict:
    """`hil run` to its first tick: warm (the caches as they are, after one warming run;
    the median of `repeats` runs) and cold (empty numba and hil caches: everything
    compiles)."""
    args = ("srm-loria", ["scenario.duration=0.01"])
    warm_runs = []
    hil_run(*args)  # fill the caches
    for _ in range(repeats):
        warm_runs.append(hil_run(*args)["first_tick_s"])
    out = {"warm_s": statistics.median(warm_runs), "warm_runs": warm_runs, "cold_s": None}
    if cold:
        with tempfile.TemporaryDirectory(prefix="hil-bench-cache-") as cache:
            env = {"NUMBA_CACHE_DIR": cache, "HIL_CACHE_DIR": cache}
            out["cold_s"] = hil_run(*args, env=env)["first_tick_s"]
    return out


def bench_whole_run(repeats: int = 3, duration: float = WHOLE_RUN_DURATION) -> dict:
    """`hil run srm-loria --set scenario.duration=D` with all its outputs, summary.png
    included, from its process's start to its end, after one warming run (a first run
    whose over-budget calls are re-run compiles the re-run's replay): its time beyond its
    ticks (`beyond_s`, the median of `repeats` runs), split into before the first tick
    (`start_s`) and after the last (`end_s`)."""
    overrides = [f"scenario.duration={duration}"]
    hil_run("srm-loria", overrides, plot=True)
    runs = []
    for _ in range(repeats):
        r = hil_run("srm-loria", overrides, plot=True)
        beyond = r["process_s"] - r["host_wall_s"]
        runs.append({"process_s": r["process_s"], "ticks_s": r["host_wall_s"], "beyond_s": beyond,
                     "start_s": r["first_tick_s"], "end_s": beyond - r["first_tick_s"]})
    middle = sorted(runs, key=lambda r: r["beyond_s"])[len(runs) // 2]
    return {"scenario": "srm-loria", "duration_s": duration, "beyond_s": middle["beyond_s"],
            "start_s": middle["start_s"], "end_s": middle["end_s"], "runs": runs}


def bench_memory(short: float, long: float) -> dict:
    a = hil_run("srm-loria", [f"scenario.duration={short}"])
    b = hil_run("srm-loria", [f"scenario.duration={long}"])
    return {"short_s": short, "long_s": long,
            "host_mb": [a["host_rss_mb"], b["host_rss_mb"]],
            "node_mb": [a["node_rss_mb"], b["node_rss_mb"]],
            "node_growth_mb": b["node_rss_mb"] - a["node_rss_mb"],
            "host_growth_mb": b["host_rss_mb"] - a["host_rss_mb"],
            "signals_mb_long": _signal_bytes("srm-loria", long) / 2**20}


def _signal_bytes(name: str, duration: float) -> int:
    """What the host must hold anyway at the end: signals.npz's float64 rows."""
    from hil.nodes.inprocess import make_sides
    from hil.scenario import load_scenario

    scenario = load_scenario(name, [f"scenario.duration={duration}"])
    plant, fw, _ = make_sides(scenario)
    columns = len(plant.signal_names) + len(fw.firmware.probe_names) + 2
    return scenario.ticks * columns * 8


# ---------------------------------------------------------------------------------------
# the per-tick breakdown of a bus run: `hil run`'s own node loops, profiled by themselves
# (hil.nodes.bus_nodes.StageProfile; each node writes PARTS/ROLE.profile.json)

# the stages of hil.nodes.bus_nodes.PROFILE_STAGES (tests/test_bench_breakdown.py holds them equal)
BREAKDOWN_STAGES = ("receive", "decode", "isr", "encode", "send", "plant", "record", "waiting")


def bench_breakdown(name: str, duration: float, out_dir=None) -> dict:
    """Per-tick breakdown [us] of a lock-step `hil run` of `name` over the local bus, per
    node: its loop's stages (hil.nodes.bus_nodes.StageProfile), "other" (what they leave
    of the loop's wall time: bookkeeping) and "total" (the loop's wall time per tick).

    A normal run_on_bus with RunOptions(profile=True); `out_dir`, if given, keeps its
    outputs (trace.log, the parts) there, else a temporary directory."""
    from hil.errors import HilError
    from hil.run import PARTS, RunOptions, run_on_bus
    from hil.scenario import load_scenario

    scenario = load_scenario(name, [f"scenario.duration={duration}"])
    with tempfile.TemporaryDirectory(prefix="hil-bench-breakdown-") as tmp:
        out = Path(out_dir) if out_dir is not None else Path(tmp)
        options = RunOptions(bus="local", profile=True, plot=False, say=lambda line: None)
        try:
            result, facts = run_on_bus(scenario, out, options)
        except HilError as exc:
            raise RuntimeError(f"bus breakdown run of {name}: {exc}") from None
        if result.error:
            raise RuntimeError(f"bus breakdown run of {name}: {result.error}")
        profiles = {}
        for role in ("plant", "firmware"):
            path = out / PARTS / f"{role}.profile.json"
            if not path.exists():
                raise RuntimeError(f"bus breakdown run of {name}: the {role} node wrote no {path.name}")
            profiles[role] = json.loads(path.read_text())
    ticks = result.ticks
    res = {"scenario": name, "ticks": ticks}
    for role, prof in profiles.items():
        per_tick = {stage: prof["stages"][stage] / ticks * 1e6 for stage in BREAKDOWN_STAGES}
        total = prof["wall_time"] / ticks * 1e6
        per_tick["other"] = total - sum(per_tick.values())
        per_tick["total"] = total
        res[role] = per_tick
    res["isr_ns"] = profiles["firmware"]["isr_ns"]  # [ns] all ISRs, as the timing record sums them
    res["loop_wall_s"] = {role: prof["wall_time"] for role, prof in profiles.items()}
    res["realtime_factor"] = scenario.duration / profiles["plant"]["wall_time"]
    return res


# ---------------------------------------------------------------------------------------
# hil sweep: points per second on the local Dask cluster against one worker

def bench_sweep(grid=SWEEP_GRID, overrides=(), scenario: str = "srm-loria",
                rounds: int = SWEEP_ROUNDS) -> dict:
    """The same sweep (srm-loria over `grid`, in-process points) on a local cluster of one
    worker per core and on one of a single worker, `rounds` times each, alternated (a
    slow spell of the machine lands on either alike): points per second of each (from the
    first point sent to the table written after the last row: the cluster's start and the
    workers' warm-up apart; the best round, the others in `points_per_s_runs`), the
    speed-up, and the per-point overhead of that round: the time a point costs the sweep
    beyond its own run on its worker (`wall_s`: load the scenario, run it, reduce it to a
    row), i.e. scheduling, transfer and writing the table, as a fraction of that run time.
    `point_loop_s`: the run loop alone (`run_wall_s`), for reference."""
    from hil.sweep import sweep

    out = {"scenario": scenario, "grid": list(grid), "overrides": list(overrides), "rounds": rounds}
    for _ in range(rounds):
        for label, workers in (("cluster", os.cpu_count() or 1), ("one_worker", 1)):
            with tempfile.TemporaryDirectory(prefix="hil-bench-sweep-") as tmp:
                s = sweep(scenario, set=list(overrides), grid=list(grid), out=tmp, workers=workers,
                          plot=False, say=lambda line: None)
            timing, rows = s.report["timing"], s.rows
            sweep_s = timing["points_s"] + timing["table_s"]  # [s] first point out to table written
            run_s = statistics.fmean(r["wall_s"] for r in rows)  # [s] a point on its worker
            per_point = sweep_s * workers / len(rows)  # [s] of a worker per point
            this = {"workers": workers, "points": len(rows), "points_per_s": len(rows) / sweep_s,
                    "points_s": timing["points_s"], "table_s": timing["table_s"],
                    "startup_s": timing["startup_s"], "point_run_s": run_s,
                    "point_loop_s": statistics.fmean(r["run_wall_s"] for r in rows),
                    "overhead_s": per_point - run_s, "overhead": (per_point - run_s) / run_s,
                    "outcomes": s.report["totals"]["outcomes"]}
            runs = out.get(label, {}).get("points_per_s_runs", []) + [this["points_per_s"]]
            if label not in out or this["points_per_s"] > out[label]["points_per_s"]:
                out[label] = this
            out[label]["points_per_s_runs"] = runs
    out["speedup"] = out["cluster"]["points_per_s"] / out["one_worker"]["points_per_s"]
    out["ceiling"] = sweep_ceiling(grid, overrides, scenario, rounds=min(rounds, 2))
    return out


def sweep_ceiling(grid=SWEEP_GRID, overrides=(), scenario: str = "srm-loria", rounds: int = 2) -> dict:
    """What this machine's cores give two sweeps' worth of points with no Dask at all: the
    same points run one after the other by one plain process, then by two at once (each
    all the points, from the same instant), `rounds` times, the best of each. `speedup`:
    the points per second of the two (the sum of each one's rate) against the one's. Two
    virtual CPUs need not be two whole cores: the sweep's speed-up is read against this."""
    import multiprocessing

    from hil.sweep import plan
    from hil.sweep.point import warm_up

    _, tasks, _ = plan(scenario, set=list(overrides), grid=list(grid))
    ctx = multiprocessing.get_context("spawn")
    best = {1: 0.0, 2: 0.0}
    with ctx.Pool(2) as pool:
        pool.map(warm_up, [tasks[0]] * 2, chunksize=1)
        for _ in range(rounds):
            for n in (1, 2):
                start_at = time.time() + 0.5  # [s] wall clock: the same instant for both
                runs = pool.starmap(_serial_points, [(tasks, start_at)] * n, chunksize=1)
                best[n] = max(best[n], sum(len(tasks) / s for s in runs))
    return {"points": len(tasks), "rounds": rounds, "one_process_points_per_s": best[1],
            "two_processes_points_per_s": best[2], "speedup": best[2] / best[1]}


def _serial_points(tasks: list, start_at: float) -> float:
    """[s] to run `tasks` one after the other from wall-clock time `start_at` (a pool's worker)."""
    from hil.sweep.point import run_point

    time.sleep(max(0.0, start_at - time.time()))
    t0 = time.perf_counter()
    for task in tasks:
        run_point(task)
    return time.perf_counter() - t0


# ---------------------------------------------------------------------------------------
# all of it


def run_bench(*, quick: bool = False, cold: bool = True, say=lambda line: None) -> dict:
    """Every figure of the benchmark. quick: short runs, one repeat (for tests), no cold start."""
    from hil.scenario import list_scenarios

    dur = 0.05 if quick else 1.0
    t_start = time.perf_counter()
    res: dict = {"quick": quick, "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0]}}
    say("batch: target scenarios, ISR and plant costs")
    res["targets_batch"], res["plant"], res["isr"] = bench_targets_and_plant(
        1 if quick else TARGET_ROUNDS, dur, 0.0 if quick else TARGET_SPACING_S)
    res["clock"] = bench_clock()
    say("batch: every shipped scenario")
    res["batch"] = bench_batch([n for n, _ in list_scenarios()], 1 if quick else 3,
                               0.05 if quick else None)
    say("batch: recording cost")
    res["recording"] = bench_recording(1 if quick else RECORDING_PAIRS, dur)
    say("bus: lock-step over the local bus")
    res["bus"] = bench_bus(TARGET_SCENARIOS, 1 if quick else 3, 0.05 if quick else 1.0)
    res["socketcan"] = bench_socketcan(0.05 if quick else 1.0)
    say("bus: per-tick breakdown")
    res["breakdown"] = bench_breakdown("srm-loria", 0.05 if quick else 0.5)
    say("bus: --realtime run")
    res["realtime"] = bench_realtime(0.05 if quick else 10.0)
    res["jitter"] = bench_jitter(0.05 if quick else 10.0)  # a core: as long as the --realtime run
    say("start-up: first tick (warm" + (", cold" if cold else "") + ")")
    res["first_tick"] = bench_first_tick(cold, 1 if quick else 3)
    say("start to end: a whole hil run")
    res["whole_run"] = _whole_run_row(quick)
    say("memory")
    res["memory"] = bench_memory(0.05 if quick else 1.0, 0.2 if quick else 4.0)
    say("sweep: local Dask cluster against one worker")
    res["sweep"] = _sweep_row(quick)
    res["checks"] = checks(res)
    res["bench_wall_s"] = time.perf_counter() - t_start
    return res


def _sweep_row(quick: bool) -> dict:
    return bench_sweep(QUICK_SWEEP_GRID if quick else SWEEP_GRID,
                       ["scenario.duration=0.05"] if quick else [], rounds=1 if quick else SWEEP_ROUNDS)


def _whole_run_row(quick: bool) -> dict:
    return bench_whole_run(1, 0.05) if quick else bench_whole_run()


def run_only(row: str, *, quick: bool = False, say=lambda line: None) -> dict:
    """One row of the benchmark alone, "sweep" or "whole_run" (`hil bench --only ROW`),
    with its targets, as run_bench gives it."""
    t_start = time.perf_counter()
    res: dict = {"quick": quick, "only": row,
                 "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0]}}
    if row == "sweep":
        say("sweep: local Dask cluster against one worker")
        res["sweep"] = _sweep_row(quick)
        res["checks"] = sweep_checks(res["sweep"])
    else:
        say("start to end: a whole hil run")
        res["whole_run"] = _whole_run_row(quick)
        res["checks"] = whole_run_checks(res["whole_run"])
    res["bench_wall_s"] = time.perf_counter() - t_start
    return res


def checks(res: dict) -> list[dict]:
    """Each speed target: what was measured, the limit, met or not."""
    out = []

    def check(what, value, limit, higher_is_better):
        met = None if value is None else (value >= limit if higher_is_better else value <= limit)
        out.append({"target": what, "value": value, "limit": limit,
                    "direction": ">=" if higher_is_better else "<=", "met": met})

    for name in TARGET_SCENARIOS:
        for model in MODELS:
            limit = TARGET_BATCH_AVERAGE if model == "average" else TARGET_BATCH_SWITCHING
            check(f"batch {name} {model} [x]", res["targets_batch"][f"{name}/{model}"]["realtime_factor"],
                  limit, True)
    for name, r in res["bus"].items():
        check(f"lock-step local bus {name} [x]", r["realtime_factor"], TARGET_BUS_LOCKSTEP, True)
    check("--realtime missed deadlines [fraction]", res["realtime"]["missed_fraction"], TARGET_MISSED, False)
    check("hil run to first tick, warm [s]", res["first_tick"]["warm_s"], TARGET_FIRST_TICK, False)
    out.extend(whole_run_checks(res["whole_run"]))
    check("node memory growth, long vs short run [MB]", res["memory"]["node_growth_mb"], 5.0, False)
    for name, r in res["recording"].items():
        check(f"recording cost {name} [fraction]", r["cost"], TARGET_RECORDING_COST, False)
    if "sweep" in res:
        out.extend(sweep_checks(res["sweep"]))
    return out


def sweep_checks(sweep: dict) -> list[dict]:
    """The sweep row's targets (bench_sweep's figures): speed-up and per-point overhead."""
    return [{"target": what, "value": value, "limit": limit, "direction": ">=" if higher else "<=",
             "met": value >= limit if higher else value <= limit}
            for what, value, limit, higher in (
                ("sweep speed-up, local cluster vs one worker [x]", sweep["speedup"],
                 TARGET_SWEEP_SPEEDUP, True),
                ("sweep per-point overhead, one worker [fraction]", sweep["one_worker"]["overhead"],
                 TARGET_SWEEP_OVERHEAD, False))]


def whole_run_checks(whole: dict) -> list[dict]:
    """The whole run's target: the process's time beyond its ticks."""
    value = whole["beyond_s"]
    return [{"target": "hil run start and end, beyond its ticks [s]", "value": value,
             "limit": TARGET_WHOLE_RUN_BEYOND, "direction": "<=", "met": value <= TARGET_WHOLE_RUN_BEYOND}]


def format_whole_run(w: dict) -> list[str]:
    """The whole run's row of the table, line by line."""
    runs = "; ".join(f"{r['process_s']:.2f} s for {r['ticks_s']:.2f} s of ticks" for r in w["runs"])
    return [f"hil run {w['scenario']} --set scenario.duration={w['duration_s']:g}, summary.png included: "
            f"{w['beyond_s']:.2f} s beyond its ticks (median: start {w['start_s']:.2f} s, "
            f"end {w['end_s']:.2f} s); runs: {runs}"]


def format_sweep(w: dict) -> list[str]:
    """The sweep row of the table (bench_sweep's figures), line by line."""
    lines = [f"hil sweep, {w['cluster']['points']} points of {w['scenario']} (points/s; a point's run "
             "on its worker, its run loop; overhead a point beyond it)"]
    for label in ("cluster", "one_worker"):
        r = w[label]
        lines.append(f"  {r['workers']} worker{'s' if r['workers'] > 1 else ' '} {r['points_per_s']:8.2f} /s   "
                     f"run {1e3 * r['point_run_s']:6.1f} ms (loop {1e3 * r['point_loop_s']:5.1f})  "
                     f"overhead {1e3 * r['overhead_s']:6.2f} ms "
                     f"({100 * r['overhead']:.1f} %)  start-up {r['startup_s']:.1f} s")
    runs = "; ".join(f"{label.replace('_', ' ')} " + ", ".join(f"{v:.2f}" for v in w[label].get("points_per_s_runs", []))
                     for label in ("cluster", "one_worker"))
    lines.append(f"  speed-up {w['speedup']:.2f}x (best of {w.get('rounds', 1)} alternated rounds each; "
                 f"points/s of the rounds: {runs})")
    c = w.get("ceiling")
    if c:
        lines.append(f"  the machine's ceiling: {c['speedup']:.2f}x (the points in two plain processes at once, "
                     f"no Dask, {c['two_processes_points_per_s']:.2f} /s, against one, "
                     f"{c['one_process_points_per_s']:.2f} /s; best of {c['rounds']})")
    return lines


def format_table(res: dict) -> str:
    lines = []
    add = lines.append
    if res.get("only"):
        add(f"hil bench --only {res['only']} ({'quick' if res['quick'] else 'full'}; {res['machine']['cpus']} "
            f"CPUs, Python {res['machine']['python']}; {res['bench_wall_s']:.0f} s)")
        add("")
        lines.extend(format_sweep(res["sweep"]) if res["only"] == "sweep" else format_whole_run(res["whole_run"]))
        _format_checks(res, add)
        return "\n".join(lines)
    add(f"hil bench ({'quick' if res['quick'] else 'full'}; {res['machine']['cpus']} CPUs, "
        f"Python {res['machine']['python']}; {res['bench_wall_s']:.0f} s)")
    add("")
    add("ISR cost per call (mean / p99.9 / max, ns)")
    for fw, isrs in res["isr"].items():
        for isr, s in isrs.items():
            add(f"  {fw:16} {isr:18} {s['mean_ns']:8.0f} {s['p99_9_ns']:8.0f} {s['max_ns']:8.0f}")
    if "clock" in res:
        c = res["clock"]
        add(f"  (timed with firmware.clock {c['source']}: {c['read_ns']:.1f} ns per read, "
            f"min {c['read_min_ns']:.0f}; each figure includes one read)")
    add("plant cost per tick, closed loop (integration / sensors, ns)")
    for key, p in res["plant"].items():
        add(f"  {key:18} {p['ns_per_tick']:8.0f} {p['sample_ns_per_tick']:8.0f}   ({p['scenario']})")
    add("in-process batch, target scenarios (median x real time, range of the runs; per tick "
        "ns: sample firmware plant record)")
    for key, r in res["targets_batch"].items():
        t = r["per_tick_ns"]
        runs = r.get("runs") or [r["realtime_factor"]]
        add(f"  {key:28} {r['realtime_factor']:8.1f}x {min(runs):6.0f}-{max(runs):.0f}x   "
            f"{t['sample']:5.0f} {t['firmware']:5.0f} {t['plant']:5.0f} {t['record']:5.0f}")
    add("in-process batch, every shipped scenario (x real time)")
    for name, r in res["batch"].items():
        add(f"  {name:32} {r['realtime_factor']:8.1f}x  {r['engine']}")
    add("recording (batch x real time: recorded / bare, cost; trace+npz write)")
    for name, r in res["recording"].items():
        add(f"  {name:20} {r['recorded']:7.1f} / {r['bare']:7.1f}  {100 * r['cost']:5.1f} %   "
            f"write {r['write_outputs_s']:.2f} s for {r['simulated_s']:g} s")
    add("lock-step over the local bus (plant node loop)")
    for name, r in res["bus"].items():
        add(f"  {name:20} {r['realtime_factor']:6.2f}x   {r['plant_us_per_tick']:6.1f} us/tick")
    sc = res["socketcan"]
    add("lock-step over SocketCAN: " + (
        ", ".join(f"{n} {r['realtime_factor']:.2f}x" for n, r in sc.items() if isinstance(r, dict))
        if sc.get("available") else f"not measured ({sc['why']})"))
    b = res["breakdown"]
    add(f"bus run per tick [us] ({b['scenario']}, {b['ticks']} ticks, profiled {b['realtime_factor']:.2f}x)")
    add("  node      " + " ".join(f"{s:>8}" for s in BREAKDOWN_STAGES + ("other", "total")))
    for role in ("plant", "firmware"):
        add(f"  {role:9} " + " ".join(f"{b[role][s]:8.1f}" for s in BREAKDOWN_STAGES + ("other", "total")))
    r = res["realtime"]
    add(f"--realtime 1.0x, {r['simulated_s']:g} s: {r['missed_deadlines']} of {r['ticks']} deadlines "
        f"missed ({100 * r['missed_fraction']:.3f} %)")
    j = res.get("jitter")
    if j:
        add(f"machine jitter (a bare compiled loop, {j['seconds']:g} s on each of {j['cores']} cores): "
            f"{j['stalls_per_s']:.0f} stalls > {j['gap_us']:.0f} us per second a core, "
            f"{j['over_50us_per_s']:.0f} > 50 us, {j['over_100us_per_s']:.0f} > 100 us, "
            f"longest {j['max_us']:.0f} us, {100 * j['stolen_fraction']:.1f} % of the time")
        add(f"  real-time floor: a 10 kHz loop whose work cost nothing would miss "
            f"{100 * j['floor_one_core']:.3f} % of its deadlines on one core, "
            f"{100 * j['floor_exchange']:.3f} % with the bus run's exchange across the cores")
        add(f"  a sleeping loop's timer wake-up ({j['wake_scheduling']}, {j['wake_margin_us']:.0f} us "
            f"before each tick): p50 {j['wake_p50_us']:.0f} us late, p99 {j['wake_p99_us']:.0f} us; "
            f"{100 * j['wake_late_fraction']:.2f} % more than {j['wake_margin_us'] + 100:.0f} us late "
            "(a firmware woken that late misses the tick)")
    f = res["first_tick"]
    cold = "not measured" if f["cold_s"] is None else f"{f['cold_s']:.2f} s"
    add(f"hil run -> first tick: warm {f['warm_s']:.2f} s, cold numba cache {cold}")
    lines.extend(format_whole_run(res["whole_run"]))
    m = res["memory"]
    add(f"peak resident memory [MB], {m['short_s']:g} s / {m['long_s']:g} s run: node "
        f"{m['node_mb'][0]:.0f} / {m['node_mb'][1]:.0f}, host {m['host_mb'][0]:.0f} / {m['host_mb'][1]:.0f} "
        f"(the host holds the signals: {m['signals_mb_long']:.1f} MB at {m['long_s']:g} s)")
    if "sweep" in res:
        lines.extend(format_sweep(res["sweep"]))
    _format_checks(res, add)
    return "\n".join(lines)


def _format_checks(res: dict, add) -> None:
    add("")
    add("targets")
    for c in res["checks"]:
        v = "n/a" if c["value"] is None else f"{c['value']:.4g}"
        verdict = {True: "met", False: "MISSED", None: "n/a"}[c["met"]]
        add(f"  {c['target']:48} {v:>10} {c['direction']} {c['limit']:<8g} {verdict}")


def closing_note(res: dict) -> str:
    """For every missed target: where the time goes (from the measured breakdowns)."""
    notes = []
    missed = [c for c in res["checks"] if c["met"] is False]
    if not missed:
        return "Every target met."
    for c in missed:
        t = c["target"]
        if t.startswith("batch"):
            key = "/".join(t.split()[1:3])
            per = res["targets_batch"][key]["per_tick_ns"]
            total = sum(per.values())
            need = 1e9 * 100e-6 / c["limit"]  # [ns per tick] the target allows
            shares = ", ".join(f"{s} {v:.0f} ns ({100 * v / total:.0f} %)" for s, v in per.items())
            runs = res["targets_batch"][key].get("runs") or [c["value"]]
            spread = ("; a spread this wide is the machine: a shared one has spells, seconds "
                      "to minutes long, in which the same loop runs up to 40 % slower"
                      if max(runs) > 1.2 * min(runs) else "")
            reads = 2.0 * res["targets_batch"][key].get("isr_calls_per_tick", 0.0)
            clock = res.get("clock") or {}
            timing = (f"; here {reads:.1f} clock reads a tick at {clock['read_ns']:.0f} ns: "
                      f"{reads * clock['read_ns']:.0f} ns"
                      if reads and clock.get("read_ns") else "")
            notes.append(f"{t}: {c['value']:.0f}x (median; runs {min(runs):.0f}-{max(runs):.0f}x"
                         f"{spread}); a tick costs {total:.0f} ns against the "
                         f"{need:.0f} ns the target allows: {shares}. 'firmware' is the ISRs (the "
                         "drive's own maths, most of it) plus the frame decode/encode and the "
                         f"ISR timing record (two clock reads and a histogram update per call{timing}); "
                         "'plant' the integration (one exponential RK4 step a tick for the SRM "
                         "average model, 50 us RK4 sub-steps between PWM edges for the "
                         "switching one, root finds at diode events). Closing it needs the "
                         "firmware and the plant each cheaper again without giving up the "
                         "timing of every ISR call or the accuracy bounds (docs/performance.md).")
        elif t.startswith("lock-step"):
            b = res["breakdown"]
            pl, fw = b["plant"], b["firmware"]
            top = sorted(((v, s) for s, v in pl.items() if s not in ("total",)), reverse=True)[:3]
            # the critical path of a lock-step tick: the plant's work but its wait for the
            # GateCommand, then the firmware's work but its wait for the PlantSample
            own = (sum(pl[s] for s in BREAKDOWN_STAGES if s != "waiting")
                   + sum(fw[s] for s in BREAKDOWN_STAGES if s != "waiting"))
            notes.append(f"{t}: {c['value']:.2f}x; ({b['scenario']} profiled) the plant node spends "
                         f"{pl['total']:.0f} us per tick: "
                         + ", ".join(f"{s} {v:.0f} us" for v, s in top)
                         + f"; the firmware node {fw['isr']:.1f} us in its ISRs, {fw['decode']:.0f} us "
                         f"in its frame handling, {fw['send']:.0f} us sending, {fw['waiting']:.0f} us "
                         f"waiting. The two nodes' own work adds up to {own:.0f} us on the critical "
                         f"path; the remaining {max(0.0, pl['total'] - own):.0f} us are wake-ups "
                         "(the datagram's way from one process to the other, a sleeping virtual "
                         "CPU's wake-up) and other processes competing for 2 cores: each node's "
                         "loop is compiled and moves its datagrams itself, so what is left is "
                         "the scheduler's, not the code's (two spinning nodes on two cores "
                         "answer within microseconds; a third busy process puts one of them "
                         "behind it).")
        elif t.startswith("hil run start and end"):
            w = res["whole_run"]
            notes.append(f"{t}: {c['value']:.2f} s (median of {len(w['runs'])}): {w['start_s']:.2f} s "
                         f"before the first tick, {w['end_s']:.2f} s after the last. Before: the "
                         "host and the nodes' launcher each import numpy, python-can, numba and the "
                         "drive and start numba (its first compiled call; with scipy installed, "
                         "numba imports scipy.linalg then), then the launcher loads the kernels and "
                         "forks the nodes. After: the nodes' last records, the trace's last merge, "
                         "the re-run of over-budget calls, summary.png (most of it) and report.json.")
        elif t.startswith("--realtime"):
            per_tick = res["breakdown"]["plant"]["total"]
            why = (f"the lock-step exchange itself takes {per_tick:.0f} us per tick, more than "
                   "the 100 us period, so nearly every GateCommand is late: real time at 1.0x "
                   "needs the lock-step run at >= ~1.5x first" if per_tick > 100.0 else
                   "the exchange takes about 10 us of a tick's 100 (nodes compiled, SCHED_FIFO "
                   "where allowed, the plant and the firmware woken by timers 40 us early): "
                   "the misses are ticks on which a node was held up for most of a period "
                   "(a timer that woke late, the virtual CPU not running, other processes on "
                   "2 cores)")
            j = res.get("jitter")
            if j:
                why += (f"; a bare compiled loop loses its core {j['over_50us_per_s']:.0f} "
                        f"times a second for more than 50 us ({j['over_100us_per_s']:.0f} for more "
                        f"than 100 us), {100 * j['stolen_fraction']:.1f} % of its time, and each "
                        "node stalled that long at the wrong moment is a miss (the stalls stay at "
                        "SCHED_FIFO without the kernel's RT throttling: they are the hypervisor's). "
                        "Replayed under a 10 kHz loop whose work costs nothing (and which "
                        "resyncs, as the plant does, when a period behind), the same stalls "
                        f"miss {100 * j['floor_one_core']:.3f} % of the deadlines on one core and "
                        f"{100 * j['floor_exchange']:.3f} % for the plant -> firmware -> plant "
                        "exchange across the two cores"
                        + ("; the target is below this machine's floor, whatever the code does"
                           if j["floor_exchange"] >= c["limit"] else ""))
                if "wake_late_fraction" in j:
                    why += (f". The nodes sleep between ticks (SCHED_FIFO spinning through "
                            "every period is stopped by the kernel's RT throttling, 50 ms a "
                            "second), and a timer here wakes a sleeping loop "
                            f"{j['wake_p50_us']:.0f} us late at the median, more than "
                            f"{j['wake_margin_us'] + 100:.0f} us late {100 * j['wake_late_fraction']:.2f} % "
                            "of the time: each such firmware wake-up is a tick answered after "
                            "the plant's deadline (the virtual CPU halts when idle and is "
                            "slow to come back; a guest that polls before halting, cpuidle "
                            "haltpoll's guest_halt_poll_ns, here 0, or cores kept for the "
                            "nodes would close most of this part)")
            notes.append(f"{t}: {100 * c['value']:.3f} % missed: {why}.")
        elif t.startswith("hil run"):
            notes.append(f"{t}: {c['value']:.2f} s: interpreter start, imports and numba cache "
                         "loading in three processes, the nodes started one after the other.")
        elif t.startswith("sweep"):
            w = res["sweep"]
            notes.append(f"{t}: {c['value']:.3g}; a point runs {1e3 * w['one_worker']['point_run_s']:.1f} ms "
                         f"on its worker and costs the sweep {1e3 * w['one_worker']['overhead_s']:.2f} ms "
                         f"more on one worker, {1e3 * w['cluster']['overhead_s']:.2f} ms a worker on "
                         f"{w['cluster']['workers']}: the scheduler and this process share the "
                         "machine's cores with the workers"
                         + (f"; two plain processes running the points side by side, no Dask, got "
                            f"{w['ceiling']['speedup']:.2f}x one in the same minutes"
                            if w.get("ceiling") else "") + ".")
        elif t.startswith("recording"):
            notes.append(f"{t}: {100 * c['value']:.0f} %: the frame log copies 36 bytes and the "
                         "signal rows ~30 float64 per tick.")
        else:
            notes.append(f"{t}: {c['value']}")
    return "\n".join(notes)
