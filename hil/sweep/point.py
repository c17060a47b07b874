"""One point of a sweep, where it runs (a Dask worker, or the sweep's own process): the
run `hil run` makes (hil.commands.run.execute), reduced to one row of the table.

A point that raises, diverges or trips is a row like the others, with its `outcome` and a
one-line `error`:

- `completed`: ran to the end, every signal finite, no protection trip;
- `tripped`: the firmware's protection tripped (the fault and its time in `trip`,
  `trip_time`);
- `diverged`: a signal became NaN or infinite (the first one and its time in `error`);
- `failed`: the run started and failed (a bus run's node died);
- `error`: the point was refused (a bad value: the scenario's one-line error) or raised;
- `lost`: its Dask task never came back (the worker died under it): a rerun runs it again.

Columns: `point`, `key`, the swept parameters, `outcome`, `error`, `trip`, `trip_time`
[s], `ticks`, the run's metrics (report.json's `metrics`; for a speed run with a load
step, `load_step.*`: hil.drive_metrics), then what is measured rather
than computed (`MEASURED`, and `isr.NAME.max_ns`, `isr.NAME.p99_ns` per ISR), which
varies from run to run while the rest is the same whatever ran the point.
"""
from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

LOST = "lost"
OUTCOMES = ("completed", "tripped", "diverged", "failed", "error", LOST)
MEASURED = ("wall_s", "run_wall_s")  # [s] the point's time on its worker, the run loop's
ISR_PREFIX = "isr."


def is_measured(column: str) -> bool:
    """True for the columns of measured times (they differ from run to run)."""
    return column in MEASURED or column.startswith(ISR_PREFIX)


def run_points(tasks: list[dict]) -> list[dict]:
    """The rows of several points, run one after the other (one Dask task)."""
    return [run_point(task) for task in tasks]


def warm_up(task: dict) -> None:
    """Load (or compile, on a cold numba cache) everything a point runs, once per
    process, so that no row carries it: the point is run once and its row dropped."""
    run_point(dict(task, keep=None))


def run_point(task: dict) -> dict:
    """The row of one point. `task`: index, key, params, scenario (a shipped name or a
    path), overrides (--set texts), faults (--fault texts), bus (None: in-process),
    keep (a directory for the point's outputs, or None)."""
    from hil.commands.run import execute
    from hil.errors import HilError
    from hil.faults import fault_override
    from hil.scenario import load_scenario
    from hil.stop_signals import Stopped

    t0 = time.perf_counter()
    row = {"point": task["index"], "key": task["key"], **task["params"],
           "outcome": "error", "error": None}
    keep = Path(task["keep"]) if task.get("keep") else None
    scratch = None
    try:
        scenario = load_scenario(task["scenario"], list(task["overrides"]) + fault_override(task["faults"]))
        if keep is not None:
            keep.mkdir(parents=True, exist_ok=True)
        elif task["bus"] is not None:  # the nodes record into a directory
            scratch = Path(tempfile.mkdtemp(prefix="hil-point-"))
        result, report = execute(scenario, keep or scratch, in_process=task["bus"] is None,
                                 bus=task["bus"] or "auto", say=lambda line: None,
                                 plot=keep is not None, record_frames=keep is not None)
        failure = report["run"].get("failure") or {}
        if failure.get("node") is None and failure.get("signal"):
            # a stop signal (Ctrl-C) stopped a bus point's run: it stops the sweep, the
            # point is not done
            raise Stopped(failure["exit_code"] - 128)
        row.update(row_of(result, report))
        del result, report  # freeing the run's arrays is the point's own time, not the sweep's
    except HilError as exc:
        row["error"] = str(exc)
    except Exception as exc:  # a point that raises is a row, never a failed sweep
        row["error"] = " ".join(f"{type(exc).__name__}: {exc}".split())
    finally:
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)
    row["wall_s"] = time.perf_counter() - t0
    return row


def row_of(result, report: dict) -> dict:
    """The table's columns of a finished run (outcome, error, metrics, trips, ISR times)."""
    tick = result.scenario.tick
    counters = result.counters
    trip_tick = int(counters.get("prot_trip_tick", -1))
    tripped = int(counters.get("prot_fault", 0)) != 0
    row = {"outcome": "completed", "error": None,
           "trip": counters.get("prot_fault_name", "none") if tripped else "none",
           "trip_time": trip_tick * tick if tripped and trip_tick >= 0 else None,
           "ticks": int(report["run"]["ticks"])}
    for name, value in report.get("metrics", {}).items():
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            row[name] = float(value)
    row.update(load_step_columns(result.scenario, result.signals))
    diverged = _first_non_finite(result.signals)
    if result.error:
        row["outcome"], row["error"] = "failed", result.error
    elif diverged is not None:
        name, k = diverged
        row["outcome"], row["error"] = "diverged", f"{name} is not finite from t = {k * tick:.6g} s (tick {k})"
    elif tripped:
        row["outcome"] = "tripped"
        row["error"] = f"protection trip: {row['trip']} at t = {row['trip_time']:.6g} s"
    row["run_wall_s"] = float(result.wall_time)
    for isr in report["isr_timing"]["isrs"]:
        row[f"{ISR_PREFIX}{isr['name']}.max_ns"] = float(isr["max_ns"])
        row[f"{ISR_PREFIX}{isr['name']}.p99_ns"] = float(isr["p99_ns"])
    return row


def load_step_columns(scenario, signals: dict) -> dict:
    """`load_step.no_load_rms`, `.largest`, `.recovery`, `.dip` (hil.drive_metrics) of a
    speed-controlled run with a load step inside it (the first one), else none. The
    no-load window starts at 0.5 s, or half-way to an earlier step."""
    from hil.drive_metrics import SETTLE_FROM, load_step_figures

    steps = scenario.section("load").get("step_times") or []
    t = signals.get("t")
    if scenario.section("reference")["mode"] != "speed" or not steps or t is None or len(t) < 2:
        return {}
    step = float(steps[0])
    if not t[0] < step < t[-1]:
        return {}
    with np.errstate(invalid="ignore"):  # a diverged run: NaN figures
        figures = load_step_figures(signals, step, settle_from=min(SETTLE_FROM, step / 2))
    return {f"load_step.{k}": v for k, v in figures.items()}


def _first_non_finite(signals: dict) -> tuple[str, int] | None:
    """(signal, tick) of the earliest NaN or infinite value of any signal, or None."""
    first = None
    for name, values in signals.items():
        values = np.asarray(values)
        if values.dtype.kind != "f":
            continue
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size and (first is None or bad[0] < first[1]):
            first = (name, int(bad[0]))
    return first
