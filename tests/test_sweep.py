"""`hil sweep` in this process (the serial engine) and from the command line: a point that
is refused, one that trips, the table and the report, reruns that skip the done points
(counted), Ctrl-C keeping the finished rows, --keep-runs. Points of 0.05 s: ~20 s."""
import csv
import json
import subprocess
import sys

import numpy as np
import pytest

import hil.sweep.engine as engine
from hil.sweep import sweep
from hil.sweep.table import read_table

SHORT = ["scenario.duration=0.05"]
# l1 = 1.0 H >= l0: refused; trip_current 0.5 A: the firmware trips on overcurrent
GRID = ["motor.l1=0.02,1.0", "firmware.trip_current=0.0,0.5"]


@pytest.fixture
def counted(monkeypatch):
    """The points the engine runs, by index (warm-up runs are not points)."""
    ran = []
    real = engine.run_point

    def run_point(task):
        ran.append(task["index"])
        return real(task)

    monkeypatch.setattr(engine, "run_point", run_point)
    return ran


def test_failing_points_are_rows_and_a_rerun_skips_the_done_ones(tmp_path, counted):
    s = sweep("srm-loria", set=SHORT, grid=GRID, out=tmp_path, serial=True)
    assert counted == [0, 1, 2, 3]
    rows = {(r["motor.l1"], r["firmware.trip_current"]): r for r in s.rows}
    ok, tripped = rows[(0.02, 0.0)], rows[(0.02, 0.5)]
    assert ok["outcome"] == "completed" and ok["error"] is None and ok["trip"] == "none"
    assert ok["ticks"] == 500 and 0 < ok["error_rms"] < 1 and ok["isr.srm.current.p99_ns"] > 0
    assert not any(c.startswith("load_step.") for c in ok)  # its load step (1.2 s) is past the end
    assert tripped["outcome"] == "tripped" and tripped["trip"] == "overcurrent"
    assert tripped["trip_time"] == pytest.approx(454 * 100e-6)
    assert tripped["error"] == "protection trip: overcurrent at t = 0.0454 s"
    for tc in (0.0, 0.5):
        refused = rows[(1.0, tc)]
        assert refused["outcome"] == "error" and "motor.l1" in refused["error"] and "l0" in refused["error"]
        assert refused.get("error_rms") is None
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["totals"] == {"points": 4, "done": 4, "ran": 4, "skipped": 0, "interrupted": False, "stopped_by": None,
                                "outcomes": {"completed": 1, "tripped": 1, "error": 2}}
    assert [f["point"] for f in report["failures"]] == [1, 2, 3]
    assert report["settings"]["parameters"] == ["motor.l1", "firmware.trip_current"]
    assert (tmp_path / "summary.png").stat().st_size > 0
    # the CSV and the parquet file hold the same table
    with (tmp_path / "sweep.csv").open() as f:
        table = list(csv.DictReader(f))
    parquet = read_table(tmp_path)
    assert [r["key"] for r in table] == [r["key"] for r in parquet] == [r["key"] for r in s.rows]
    assert float(table[0]["error_rms"]) == parquet[0]["error_rms"] == s.rows[0]["error_rms"]

    counted.clear()
    again = sweep("srm-loria", set=SHORT, grid=GRID, out=tmp_path, serial=True)
    assert counted == [] and again.report["totals"]["skipped"] == 4
    assert again.rows == s.rows
    counted.clear()
    wider = sweep("srm-loria", set=SHORT, grid=["motor.l1=0.02,0.018,1.0", "firmware.trip_current=0.0,0.5"],
                  out=tmp_path, serial=True, plot=False)
    assert counted == [2, 3]  # only the new l1 = 0.018 points
    assert wider.rows[0] == {**s.rows[0], "point": 0}
    counted.clear()
    sweep("srm-loria", set=SHORT, grid=GRID, out=tmp_path, serial=True, rerun=True, plot=False)
    assert counted == [0, 1, 2, 3]


def test_ctrl_c_keeps_the_finished_rows_and_the_rerun_runs_the_rest(tmp_path, monkeypatch):
    real = engine.run_point
    calls = []

    def interrupted_at_the_third(task):
        calls.append(task["index"])
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(task)

    monkeypatch.setattr(engine, "run_point", interrupted_at_the_third)
    grid = ["motor.r=4.5,5,5.5,6"]
    s = sweep("srm-loria", set=SHORT, grid=grid, out=tmp_path, serial=True, plot=False)
    assert s.report["totals"]["interrupted"] and s.report["totals"]["done"] == 2
    assert [r["point"] for r in read_table(tmp_path)] == [0, 1]
    monkeypatch.setattr(engine, "run_point", lambda task: calls.append(task["index"]) or real(task))
    calls.clear()
    s = sweep("srm-loria", set=SHORT, grid=grid, out=tmp_path, serial=True, plot=False)
    assert calls == [2, 3] and [r["outcome"] for r in s.rows] == ["completed"] * 4


def test_keep_runs_keeps_each_points_outputs(tmp_path):
    s = sweep("srm-loria", set=SHORT, grid=["motor.r=5,6"], out=tmp_path, serial=True, keep_runs=True,
              plot=False)
    runs = sorted((tmp_path / "runs").iterdir())
    assert [r.name[:4] for r in runs] == ["0000", "0001"]
    for row, run in zip(s.rows, runs):
        assert run.name.endswith(row["key"][:8])
        report = json.loads((run / "report.json").read_text())
        assert report["metrics"]["error_rms"] == row["error_rms"]
        assert (run / "trace.log").stat().st_size > 0 and (run / "summary.png").is_file()
        assert np.load(run / "signals.npz")["t"].shape == (500,)


def hil_sweep(*args):
    return subprocess.run([sys.executable, "-m", "hil", "sweep", *args], capture_output=True, text=True,
                          timeout=300)


def test_the_command_runs_a_sweep_over_the_bus(tmp_path):
    proc = hil_sweep("srm-loria", "--set", "scenario.duration=0.02", "--grid", "motor.r=5,6", "--bus", "local",
                     "--serial", "--out", str(tmp_path), "--no-plot")
    assert proc.returncode == 0, proc.stderr
    assert "2 of 2 points (2 completed); ran 2, skipped 0" in proc.stdout
    in_process = sweep("srm-loria", set=["scenario.duration=0.02"], grid=["motor.r=5,6"], serial=True,
                       out=tmp_path / "in-process", plot=False)
    bus = read_table(tmp_path)
    assert [r["error_rms"] for r in bus] == [r["error_rms"] for r in in_process.rows]  # bit-identical runs
    assert bus[0]["key"] != in_process.rows[0]["key"]  # another runner: another key


@pytest.mark.parametrize("args, message", [
    (["--grid", "motor.r"], "hil sweep: --grid: expected section.key=VALUES, got 'motor.r'"),
    (["--grid", "motor.r=4", "--workers", "0"], "hil sweep: --workers: must be an integer >= 1, got 0"),
    (["--grid", "motor.r=4", "--scheduler", "127.0.0.1:1"], "hil sweep: --scheduler: expected tcp://HOST:PORT"),
    (["--samples", "3"], "hil sweep: --samples: needs at least one --sample section.key=DIST"),
])
def test_bad_options_exit_2_with_one_line(tmp_path, args, message):
    proc = hil_sweep("srm-loria", *args, "--out", str(tmp_path / "out"))
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith(message) and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()  # a refused sweep leaves nothing behind


def test_a_diverged_run_is_its_own_outcome_with_the_first_bad_signal():
    import hil
    from hil.sweep.point import row_of

    run = hil.run("srm-loria", set={"scenario.duration": 0.05})
    run.result.signals["w_M"] = run.result.signals["w_M"].copy()
    run.result.signals["w_M"][321:] = np.nan
    run.result.signals["i_a"] = run.result.signals["i_a"].copy()
    run.result.signals["i_a"][400] = np.inf
    row = row_of(run.result, run.report)
    assert row["outcome"] == "diverged"
    assert row["error"] == "w_M is not finite from t = 0.0321 s (tick 321)"
    assert row_of(hil.run("srm-loria", set={"scenario.duration": 0.05}).result, run.report)["outcome"] == "completed"


def test_progress_counts_the_points_and_those_not_completed(tmp_path):
    seen = []
    sweep("srm-loria", set=SHORT, grid=GRID, out=tmp_path, serial=True, plot=False,
          progress=lambda done, total, failed, elapsed: seen.append((done, total, failed)))
    assert seen == [(1, 4, 0), (2, 4, 1), (3, 4, 2), (4, 4, 3)]


def test_a_load_step_runs_row_has_its_figures_and_a_stiffer_loop_dips_less(tmp_path):
    """synrm-load-step (2 N m at 0.3 s, 500 r/min): the row's load_step.* columns are
    hil.drive_metrics' figures of the point's own run, and the linear gain k_pe x4 cuts
    the speed dip."""
    import hil
    from hil.drive_metrics import load_step_figures

    s = sweep("synrm-load-step", grid=["firmware.k_pe=0.3,1.2"], out=tmp_path, serial=True, plot=False)
    soft, stiff = s.rows
    assert soft["outcome"] == stiff["outcome"] == "completed"
    run = hil.run("synrm-load-step", set={"firmware.k_pe": 0.3})
    figures = load_step_figures(run.signals, 0.3, settle_from=0.15)  # half-way to the step
    assert {k: soft[f"load_step.{k}"] for k in figures} == figures
    t, deficit = run.signals["t"], run.signals["ref"] - run.signals["w_M"]
    assert soft["load_step.dip"] == deficit[t >= 0.3].max()
    assert 1.0 < stiff["load_step.dip"] < 0.8 * soft["load_step.dip"] < 10.0  # [rad/s]
    for row in (soft, stiff):  # back within 1 rad/s in well under 0.1 s, no offset before
        assert 0 < row["load_step.recovery"] < 0.1 and row["load_step.no_load_rms"] < 0.05


def test_a_stop_signal_during_a_bus_point_stops_the_sweep_and_the_point_is_not_done(tmp_path):
    """SIGTERM to `hil sweep --bus local` while a point's nodes run: the run stops, the
    sweep stops with it (143), and the stopped point is no row: a rerun runs it."""
    import os
    import signal
    import time

    can_dir = tmp_path / "can"
    env = dict(os.environ, HIL_CAN_DIR=str(can_dir))
    proc = subprocess.Popen([sys.executable, "-m", "hil", "sweep", "srm-loria", "--set", "scenario.duration=5",
                             "--grid", "motor.r=5,5.5,6", "--bus", "local", "--serial", "--no-plot",
                             "--no-progress", "--out", str(tmp_path / "out")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 240
        while not any(can_dir.rglob("*.sock")) and time.monotonic() < deadline:  # the nodes are up
            time.sleep(0.1)
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 143, err
    assert err.strip().splitlines()[-1] == "hil sweep: stopped by SIGTERM after 0 points; the table keeps them"
    assert read_table(tmp_path / "out") == []
    assert json.loads((tmp_path / "out" / "report.json").read_text())["totals"]["stopped_by"] == "SIGTERM"
