"""`hil sweep`: a campaign of runs of one scenario over many points, on Dask.

    from hil.sweep import sweep
    s = sweep("srm-loria", grid=["firmware.k_p=5e3,1e4"], sample=["motor.r=+-20%"], samples=20,
              out="out/sweep")
    s.rows, s.report            # the table (one dict a point) and report.json

Each point is a run as `hil run` makes it (hil.sweep.point): the compiled in-process
runner by default (`bus="local"`: each point's nodes on its own local-bus channel). The
points (hil.sweep.points), the engine (hil.sweep.engine: Dask, or serial), the table
(hil.sweep.table) and the figure (hil.sweep.plot) each have their module; this one puts
them together and writes `report.json`: the sweep's settings, its totals by outcome, its
failures, the engine and its timings.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from hil.errors import ScenarioError

REPORT = "report.json"
RUNS = "runs"  # --keep-runs: each point's outputs in RUNS/NNNN-KEY/


@dataclass
class Sweep:
    rows: list  # the table, one dict a point, by point index
    columns: list  # the swept parameters
    report: dict
    out: Path


def plan(scenario, *, set=None, faults=(), grid=(), sample=(), samples=0, seed=0, points=None,
         bus=None, keep_runs_in=None):
    """(the sweep's base scenario, its tasks, its swept columns): one task a point, with
    the point's key (its full settings, the runner, hil's version)."""
    from hil.faults import fault_override
    from hil.scenario import load_scenario, override_texts
    from hil.sweep.points import plan_points, point_key

    if samples and not sample:
        raise ScenarioError("--samples: needs at least one --sample section.key=DIST")
    if not (grid or sample or points is not None or any("{" in f for f in faults)):
        raise ScenarioError("sweep: no points (give --grid, --sample with --samples, --points "
                            "or a --fault with key={a,b})")
    base_overrides = override_texts(set)
    base = load_scenario(scenario, base_overrides)
    fixed_faults = [f for f in faults if "{" not in f]
    pts, columns = plan_points(load_scenario(scenario, base_overrides + fault_override(fixed_faults)),
                               grids=grid, samples=sample, n_samples=samples, seed=seed,
                               points_file=points, faults=faults)
    source_path = base.path
    source = Path(source_path).read_text() if source_path and Path(source_path).is_file() else ""
    runner = "in-process" if bus is None else f"bus:{bus}"
    where = str(scenario) if not hasattr(scenario, "path") else (scenario.path or scenario.name)
    tasks = []
    for p in pts:
        overrides = base_overrides + p.overrides
        try:
            settings = load_scenario(where, overrides + fault_override(p.faults)).to_dict()
        except ScenarioError:
            settings = None  # refused: the point's row says why
        p.key = point_key(settings, runner, scenario=where, source=source,
                          overrides=overrides + p.faults)
        keep = None
        if keep_runs_in is not None:
            keep = str(Path(keep_runs_in) / f"{p.index:04d}-{p.key[:8]}")
        tasks.append({"index": p.index, "key": p.key, "params": p.params, "scenario": where,
                      "overrides": overrides, "faults": p.faults, "bus": bus, "keep": keep})
    return base, tasks, columns


def sweep(scenario, *, set=None, faults=(), grid=(), sample=(), samples=0, seed=0, points=None,
          bus=None, out="out/sweep", workers=None, scheduler=None, serial=False, rerun=False,
          keep_runs=False, plot=True, progress=None, say=print) -> Sweep:
    """Run a sweep and write its outputs in `out`: sweep.parquet, sweep.csv, report.json,
    summary.png (with `plot`), and with `keep_runs` each point's outputs in out/runs/.
    Options as `hil sweep`'s (`hil sweep --help`); bad options raise ScenarioError."""
    from hil.sweep.engine import Engine, execute, scheduler_address
    from hil.sweep.points import hil_version

    if isinstance(faults, str) or isinstance(grid, str) or isinstance(sample, str):
        raise ScenarioError("sweep: faults, grid and sample are lists of texts, got one string")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ScenarioError(f"--workers: must be an integer >= 1, got {workers!r}")
    address = None if serial else scheduler_address(scheduler)
    if address and workers:
        raise ScenarioError("--workers: sizes the local cluster; an existing scheduler has its own workers")
    out = Path(out)
    base, tasks, columns = plan(scenario, set=set, faults=faults, grid=grid, sample=sample,
                                samples=samples, seed=seed, points=points, bus=bus,
                                keep_runs_in=out / RUNS if keep_runs else None)
    out.mkdir(parents=True, exist_ok=True)  # once the points are good: a refused sweep leaves nothing
    engine = Engine(serial=serial, workers=workers, scheduler=address)
    outcome = execute(tasks, columns, out, engine, rerun=rerun, progress=progress, say=say)
    by_outcome = {}
    for row in outcome.rows:
        by_outcome[row["outcome"]] = by_outcome.get(row["outcome"], 0) + 1
    report = {
        "schema": 1,
        "hil_version": hil_version(),
        "settings": {"scenario": base.name, "path": base.path, "set": list(base.overrides),
                     "faults": list(faults), "grid": list(grid), "sample": list(sample),
                     "samples": samples, "seed": seed, "points_file": None if points is None else str(points),
                     "runner": "in-process" if bus is None else f"bus:{bus}", "keep_runs": keep_runs,
                     "parameters": columns},
        "engine": outcome.engine,
        "totals": {"points": len(tasks), "done": len(outcome.rows), "ran": outcome.ran,
                   "skipped": outcome.skipped, "interrupted": outcome.interrupted,
                   "stopped_by": outcome.stopped_by,
                   "outcomes": by_outcome},
        "failures": [{"point": r["point"], **{c: r.get(c) for c in columns},
                      "outcome": r["outcome"], "error": r.get("error")}
                     for r in outcome.rows if r["outcome"] != "completed"],
        "timing": {"startup_s": outcome.startup_s, "points_s": outcome.points_s,
                   "table_s": outcome.table_s,
                   "points_per_s": outcome.ran / outcome.points_s if outcome.ran and outcome.points_s > 0 else None,
                   "point_wall_s_sum": sum(r.get("wall_s") or 0.0 for r in outcome.rows
                                           if r.get("wall_s") is not None)},
    }
    from hil.report import _clean

    (out / REPORT).write_text(json.dumps(_clean(report), indent=2) + "\n")
    if plot and outcome.rows:
        from hil.sweep.plot import summary_plot

        summary_plot(outcome.rows, columns, out / "summary.png", grid=len(grid) == 2 and not sample
                     and points is None and not any("{" in f for f in faults))
    return Sweep(rows=outcome.rows, columns=columns, report=report, out=out)
