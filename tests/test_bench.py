"""`hil bench` (hil/bench.py, hil/commands/bench.py): it runs, and reports every figure.

The targets themselves are checked by the benchmark on an idle machine, not here (the
suite runs on a shared machine): these tests check that each piece measures what it
claims, on its shortest meaningful run, and that the table, the checks and the closing
note cover every figure. The end-to-end `hil bench --quick --json` (about 40 s) is the
one test marked slow.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from hil import bench
from hil.cli import main


def test_targets_and_plant_figures_are_consistent():
    targets, plant, isr = bench.bench_targets_and_plant(repeats=1, duration=0.03)
    assert set(targets) == {f"{n}/{m}" for n in bench.TARGET_SCENARIOS for m in bench.MODELS}
    assert set(plant) == {"srm/average", "srm/switching", "synrm/average", "synrm/switching"}
    for key, r in targets.items():
        per_tick = sum(r["per_tick_ns"].values())  # [ns] of a profiled run
        assert r["realtime_factor"] > 1.0, key     # compiled: far above real time
        assert 50.0 < per_tick < 100e3, key        # a tick costs more than nothing, < 1 tick
    # the ISRs of the three firmwares, each with calls and a cost
    assert set(isr) == {"srm-pi2d", "synrm-liu", "synrm-liu-fixed"}
    for fw, isrs in isr.items():
        assert len(isrs) >= 2, fw
        for name, s in isrs.items():
            assert s["calls"] > 0 and 0 < s["mean_ns"] <= s["max_ns"], (fw, name)


def test_recording_cost_is_a_fraction():
    rec = bench.bench_recording(repeats=1, duration=0.03)
    for name, r in rec.items():
        assert 0.0 <= r["cost"] < 1.0
        assert r["recorded"] > 0 and r["bare"] > 0 and r["write_outputs_s"] > 0


def test_recording_cost_is_the_median_of_adjacent_pairs(monkeypatch):
    # a slow spell that takes the second pair must not show as recording cost: each pair's
    # own cost, then the median (the ratio of the two medians would say 4.8 % here)
    import hil.nodes.batch as batch

    recorded, bare = [100.0, 50.0, 100.0], [110.0, 100.0, 105.0]
    calls = {}

    class Frames:
        def write_trace(self, directory, tick):
            pass

    class Result:
        frames, signals = Frames(), {"t": [0.0]}

    def fake_run_batch(scenario, record_frames=True, record_signals=True):
        kind = "recorded" if record_frames else "bare"
        i = calls[scenario.name, kind] = calls.get((scenario.name, kind), -1) + 1
        r = Result()
        r.realtime_factor = (recorded if record_frames else bare)[min(i, 2)]
        return r

    monkeypatch.setattr(batch, "run_batch", fake_run_batch)
    rec = bench.bench_recording(repeats=3, duration=0.03)
    for r in rec.values():
        assert r["cost"] == pytest.approx(1.0 - 100.0 / 110.0)
        assert r["recorded"] == 100.0 and r["bare"] == 105.0


def test_hil_run_wrapper_reports_first_tick_memory_and_realtime():
    r = bench.hil_run("srm-loria", ["scenario.duration=0.01"], realtime=True)
    assert r["ticks"] == 100
    assert 0.0 < r["first_tick_s"] < r["process_s"]
    assert r["host_rss_mb"] > 10 and r["node_rss_mb"] > 10
    assert r["missed_deadlines"] is not None and 0 <= r["missed_deadlines"] <= 100


def test_the_jitter_probe_records_only_gaps_over_its_threshold_in_order():
    import time

    from hil.spin_probe import GAP_NS, stalls

    out = np.zeros((10_000, 2), dtype=np.int64)
    start = time.monotonic_ns() + 5_000_000
    n = stalls(start, 20_000_000, out)  # waits 5 ms, then 20 ms
    assert time.monotonic_ns() >= start + 20_000_000
    assert 0 <= n < len(out)
    assert np.all(out[:n, 1] > GAP_NS)  # (offset, length) [ns], every one a real gap
    assert np.all(out[:n, 0] >= 0)  # offsets from the common start
    assert np.all(np.diff(out[:n, 0]) > 0) and (n == 0 or out[n - 1, 0] < 25_000_000)
    j = bench.bench_jitter(0.05)
    assert j["gap_us"] == GAP_NS / 1000 and 0.0 <= j["stolen_fraction"] < 1.0
    assert j["stalls_per_s"] >= j["over_50us_per_s"] >= j["over_100us_per_s"] >= 0
    assert j["max_us"] >= j["p50_us"] >= 0
    assert 0.0 <= j["floor_one_core"] <= 1.0 and 0.0 <= j["floor_exchange"] <= 1.0
    assert 0.0 <= j["wake_late_fraction"] <= 1.0 and j["wake_p99_us"] >= j["wake_p50_us"] >= 0.0


def _gaps(*per_core):
    """spin_probe's record of hand-made stalls: per core, (start, end) [us] pairs."""
    n = max(len(c) for c in per_core) or 1
    gaps = np.zeros((len(per_core), n, 2), dtype=np.int64)
    for c, stalls in enumerate(per_core):
        for i, (start, end) in enumerate(stalls):
            gaps[c, i] = (start * 1000, (end - start) * 1000)
    return gaps, np.array([len(c) for c in per_core], dtype=np.int64)


def test_the_real_time_floor_counts_the_ticks_a_stall_makes_late():
    """A zero-cost 10 kHz tick under the plant's policy: late when its core is stalled
    from before its start through its deadline, or (the exchange) when a later stage finds
    its core stalled until after it; reached more than a period late, the schedule starts
    again from then (a resync, not a miss)."""
    from hil.spin_probe import missed_floor

    us = 1000
    one = np.array([0])
    exchange = np.array([0, 1, 0])
    assert tuple(missed_floor(*_gaps([]), 1000 * us, 100 * us, one)) == (0, 10)
    # a stall from 150 to 420 us: the tick due at 200 us ends at 420 (late); the next one,
    # reached 120 us after its start, resyncs (the schedule moves by 120 us: 9 ticks in all)
    assert tuple(missed_floor(*_gaps([(150, 420)]), 1000 * us, 100 * us, one)) == (1, 9)
    # a stall that starts after a tick's start does not make it late (it ran at once)
    assert missed_floor(*_gaps([(210, 290)]), 1000 * us, 100 * us, one)[0] == 0
    # two stalls apart: two late ticks
    assert missed_floor(*_gaps([(150, 320), (550, 720)]), 1000 * us, 100 * us, one)[0] == 2
    # the firmware's core stalled from 190 to 290 us: the GateCommand of the tick due at
    # 200 us still comes back in time; stalled to 320 us, it comes back late
    assert missed_floor(*_gaps([], [(190, 290)]), 1000 * us, 100 * us, exchange)[0] == 0
    assert missed_floor(*_gaps([], [(190, 320)]), 1000 * us, 100 * us, exchange)[0] == 1
    assert missed_floor(*_gaps([], [(190, 320)]), 1000 * us, 100 * us, one)[0] == 0
    # the plant's core free at 200 us, the firmware's until 260 us, by when the plant's is
    # stalled (250-350 us): that tick is late, the next (due at 300 us) ends at 350 us
    gaps = _gaps([(250, 350)], [(200, 260)])
    assert missed_floor(*gaps, 1000 * us, 100 * us, exchange)[0] == 1
    assert missed_floor(*gaps, 1000 * us, 100 * us, one)[0] == 0   # the plant's core alone


def test_the_wake_up_probe_records_how_late_each_timer_woke_the_loop():
    import time

    from hil.spin_probe import wake_lateness

    out = np.full(200, -1, dtype=np.int64)
    wake_lateness(10, 100_000, 40_000, out)   # compile or load
    t0 = time.monotonic()
    wake_lateness(200, 100_000, 40_000, out)   # 20 ms of 10 kHz wake-ups
    assert time.monotonic() - t0 >= 0.0199     # it slept to each tick's time
    assert np.all(out >= 0)            # never before the time asked for
    assert np.median(out) < 10_000_000  # a timer's lateness, not a wait of many periods


def test_checks_and_table_cover_every_target(monkeypatch):
    """A results dict of the bench's shape: every target is checked and printed."""
    per_tick = dict.fromkeys(("sample", "firmware", "plant", "record"), 100.0)
    res = {
        "quick": True, "machine": {"cpus": 2, "python": "3"}, "bench_wall_s": 1.0,
        "isr": {"fw": {"a": {"mean_ns": 100.0, "p99_9_ns": 200.0, "max_ns": 300.0, "calls": 5}}},
        "plant": {"srm/average": {"ns_per_tick": 400.0, "sample_ns_per_tick": 100.0, "scenario": "s"}},
        "targets_batch": {f"{n}/{m}": {"realtime_factor": 350.0 if m == "average" else 90.0,
                                       "per_tick_ns": per_tick, "isr_calls_per_tick": 1.1}
                          for n in bench.TARGET_SCENARIOS for m in bench.MODELS},
        "clock": {"source": "tsc", "read_ns": 12.5, "read_min_ns": 8.0},
        "batch": {"s": {"realtime_factor": 100.0, "engine": "compiled"}},
        "recording": {"s": {"recorded": 90.0, "bare": 100.0, "cost": 0.1, "write_outputs_s": 0.1,
                            "simulated_s": 1.0}},
        "bus": {"s": {"realtime_factor": 3.5, "plant_us_per_tick": 28.0}},
        "socketcan": {"available": False, "why": "no AF_CAN"},
        "breakdown": {"scenario": "s", "ticks": 10, "realtime_factor": 1.0,
                      **{role: {s: 1.0 for s in bench.BREAKDOWN_STAGES + ("other", "total")}
                         for role in ("plant", "firmware")}},
        "realtime": {"simulated_s": 10.0, "ticks": 100000, "missed_deadlines": 200,
                     "missed_fraction": 0.002},
        "first_tick": {"warm_s": 2.0, "cold_s": 30.0},
        "whole_run": {"scenario": "srm-loria", "duration_s": 10.0, "beyond_s": 3.1, "start_s": 2.0,
                      "end_s": 1.1, "runs": [{"process_s": 5.6, "ticks_s": 2.5, "beyond_s": 3.1,
                                              "start_s": 2.0, "end_s": 1.1}]},
        "jitter": {"seconds": 2.0, "cores": 2, "gap_us": 20.0, "stalls_per_s": 400.0,
                   "stolen_fraction": 0.025, "over_50us_per_s": 150.0, "over_100us_per_s": 90.0,
                   "p50_us": 30.0, "max_us": 500.0, "floor_one_core": 0.002,
                   "floor_exchange": 0.004, "wake_scheduling": "SCHED_FIFO 80", "wake_margin_us": 40.0,
                   "wake_p50_us": 30.0, "wake_p99_us": 400.0, "wake_late_fraction": 0.02},
        "memory": {"short_s": 1, "long_s": 4, "node_mb": [100, 100], "host_mb": [200, 210],
                   "node_growth_mb": 0.0, "signals_mb_long": 9.0},
    }
    res["checks"] = bench.checks(res)
    verdict = {c["target"]: c["met"] for c in res["checks"]}
    assert verdict["batch srm-loria average [x]"] is True
    assert verdict["batch srm-loria switching [x]"] is False
    assert verdict["lock-step local bus s [x]"] is True
    assert verdict["--realtime missed deadlines [fraction]"] is False   # 0.2 % > 0.1 %
    assert verdict["hil run to first tick, warm [s]"] is True
    assert verdict["hil run start and end, beyond its ticks [s]"] is False  # 3.1 s > 2.5 s
    assert verdict["recording cost s [fraction]"] is True
    table = bench.format_table(res)
    for c in res["checks"]:
        assert c["target"] in table
    assert "MISSED" in table and "not measured (no AF_CAN)" in table
    note = bench.closing_note(res)
    assert "switching" in note and "missed" in note  # the missed ones, with where time goes
    assert "per call; here 2.2 clock reads a tick at 12 ns: 28 ns)" in note
    assert "150 times a second for more than 50 us (90 for more than 100 us), 2.5 % of its time" in note   # the ISR timing's own share
    assert "hil run to first tick" not in note          # a met target gets no note
    assert "3.10 s (median of 1): 2.00 s before the first tick, 1.10 s after the last" in note
    assert ("hil run srm-loria --set scenario.duration=10, summary.png included: 3.10 s beyond its "
            "ticks (median: start 2.00 s, end 1.10 s); runs: 5.60 s for 2.50 s of ticks") in table
    # `hil bench --only whole_run`: the row and its target alone
    only = {"quick": False, "only": "whole_run", "machine": {"cpus": 2, "python": "3.x"},
            "bench_wall_s": 30.0, "whole_run": res["whole_run"],
            "checks": bench.whole_run_checks(res["whole_run"])}
    alone = bench.format_table(only)
    assert alone.startswith("hil bench --only whole_run (full; 2 CPUs") and alone.count("MISSED") == 1
    assert "3.10 s beyond its ticks" in alone


def test_hil_bench_command_is_registered_and_refuses_bad_arguments(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "--no-such-option"])
    assert exc.value.code == 2
    assert "unrecognized arguments" in capsys.readouterr().err


def test_hil_bench_json_has_every_figure(monkeypatch, capsys):
    """`hil bench --json` prints the dict run_bench returns, closing note included
    (run_bench itself stubbed to its pieces' shortest runs: the pieces are tested above)."""
    calls = {}

    def fake_run_bench(*, quick, cold, say):
        calls.update(quick=quick, cold=cold)
        say("stub")
        return {"checks": [], "quick": quick}

    monkeypatch.setattr(bench, "run_bench", fake_run_bench)
    assert main(["bench", "--json", "--quick", "--no-cold"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert calls == {"quick": True, "cold": False}
    assert out["closing_note"] == "Every target met."


@pytest.mark.slow
def test_quick_bench_end_to_end_has_every_figure(capsys):
    assert main(["bench", "--quick", "--no-cold", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("isr", "plant", "batch", "targets_batch", "recording", "bus", "socketcan",
                "breakdown", "realtime", "jitter", "first_tick", "whole_run", "memory", "sweep",
                "checks", "closing_note"):
        assert key in out, key
    sweep = out["sweep"]
    assert sweep["cluster"]["points"] == sweep["one_worker"]["points"] == 4
    assert sweep["cluster"]["outcomes"] == {"completed": 4} and sweep["speedup"] > 0
    ceiling = sweep["ceiling"]  # two plain processes side by side against one (a rate, not bounded
    # here: 4 points are timed, and a spell of the machine in one round moves it past 2)
    assert ceiling["points"] == 4 and ceiling["one_process_points_per_s"] > 0
    assert ceiling["speedup"] == pytest.approx(
        ceiling["two_processes_points_per_s"] / ceiling["one_process_points_per_s"])
    assert {c["target"] for c in out["checks"]} >= {
        "--realtime missed deadlines [fraction]", "hil run to first tick, warm [s]",
        "hil run start and end, beyond its ticks [s]"}
    whole = out["whole_run"]["runs"][0]  # a whole run: its process outlasts its ticks and first tick
    assert 0.0 < whole["start_s"] < whole["process_s"] and whole["end_s"] > 0.0
    assert whole["ticks_s"] + whole["start_s"] + whole["end_s"] == pytest.approx(whole["process_s"])
    assert all(set(out["breakdown"][r]) >= set(bench.BREAKDOWN_STAGES) for r in ("plant", "firmware"))


def test_the_sweep_row_is_checked_printed_and_explained():
    row = {"workers": 2, "points": 40, "points_per_s": 50.0, "points_s": 0.8, "startup_s": 2.0,
           "point_run_s": 0.02, "point_loop_s": 0.01, "overhead_s": 0.002, "overhead": 0.1, "outcomes": {"completed": 40}}
    res = {"sweep": {"scenario": "srm-loria", "cluster": row,
                     "one_worker": dict(row, workers=1, points_per_s=30.0), "speedup": 50.0 / 30.0,
                     "ceiling": {"points": 40, "rounds": 2, "one_process_points_per_s": 40.0,
                                 "two_processes_points_per_s": 64.0, "speedup": 1.6}},
           "targets_batch": {f"{n}/{m}": {"realtime_factor": 1e3} for n in bench.TARGET_SCENARIOS
                             for m in bench.MODELS},
           "bus": {}, "realtime": {"missed_fraction": 0.0},
           "first_tick": {"warm_s": 1.0}, "memory": {"node_growth_mb": 0.0}, "recording": {},
           "whole_run": {"beyond_s": 2.0}}
    verdict = {c["target"]: c for c in bench.checks(res)}
    assert verdict["sweep speed-up, local cluster vs one worker [x]"]["met"] is False  # 1.67 < 1.8
    assert verdict["sweep per-point overhead, one worker [fraction]"]["met"] is False  # 10 % > 5 %
    res["checks"] = list(verdict.values())
    note = bench.closing_note(res)
    assert "a point runs 20.0 ms on its worker and costs the sweep 2.00 ms more on one worker" in note
    assert "two plain processes running the points side by side, no Dask, got 1.60x one" in note
    # `hil bench --only sweep`: the row and its two targets alone
    only = {"quick": False, "only": "sweep", "machine": {"cpus": 2, "python": "3.x"}, "bench_wall_s": 30.0,
            "sweep": res["sweep"], "checks": bench.sweep_checks(res["sweep"])}
    table = bench.format_table(only)
    assert "2 workers    50.00 /s   run   20.0 ms (loop  10.0)  overhead   2.00 ms (10.0 %)" in table
    assert "speed-up 1.67x" in table and table.count("MISSED") == 2
    assert "the machine's ceiling: 1.60x (the points in two plain processes at once, no Dask, 64.00 /s" in table
    assert [c["met"] for c in bench.sweep_checks(dict(res["sweep"], speedup=1.9))] == [True, False]
