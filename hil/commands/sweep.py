"""`hil sweep`: one scenario over a grid, random samples or a table of points, on Dask."""
from __future__ import annotations

import signal
import sys
import time

from hil.commands import checked_bus, scenario_args
from hil.stop_signals import Stopped


def add_parser(sub) -> None:
    p = sub.add_parser("sweep", help="run a scenario over many points (a grid, samples, a table) on Dask")
    scenario_args(p)
    p.add_argument("--grid", action="append", default=[], metavar="SECTION.KEY=V1,V2,...",
                   help="a dimension of the grid (TOML values); repeatable: the product")
    p.add_argument("--sample", action="append", default=[], metavar="SECTION.KEY=DIST",
                   help="a random parameter: uniform:LO:HI, normal:MEAN:SD or +-P%% (of the scenario's "
                        "value); repeatable")
    p.add_argument("--samples", type=int, default=0, help="number of random points (with --sample)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random points (default 0)")
    p.add_argument("--points", default=None, metavar="FILE.csv",
                   help="a table of points: a header of section.key names (and 'fault'), one row a point")
    p.add_argument("--fault", action="append", default=[], metavar="'KIND key=value ...'",
                   help="a fault in every point, as in hil run; 'key={a,b}' makes a grid of its values")
    p.add_argument("--bus", default=None, metavar="local",
                   help="run each point's nodes over this bus (e.g. local) instead of in-process")
    p.add_argument("--out", default=None, help="output directory (default out/sweep-SCENARIO)")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes of the local Dask cluster (default: one per core)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="an existing Dask scheduler (default $DASK_SCHEDULER_ADDRESS, else a local cluster)")
    p.add_argument("--serial", action="store_true", help="no Dask: the points one after another here")
    p.add_argument("--rerun", action="store_true", help="run every point again, even those already in the table")
    p.add_argument("--keep-runs", action="store_true", help="keep each point's outputs in OUT/runs/")
    p.add_argument("--no-plot", action="store_true", help="skip summary.png")
    p.add_argument("--no-progress", action="store_true", help="no progress line")
    p.set_defaults(func=handle)


def progress_bar(enabled: bool):
    """A `(done, total, failed, elapsed)` callback drawing one line on stderr, or None."""
    if not enabled:
        return None
    last = [0.0]

    def show(done, total, failed, elapsed):
        now = time.monotonic()
        if now - last[0] < 0.2 and done < total:
            return
        last[0] = now
        rate = done / elapsed if elapsed > 0 else 0.0
        left = (total - done) / rate if rate > 0 else float("nan")
        width = 30
        filled = int(width * done / total) if total else width
        sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} points, "
                         f"{failed} not completed, {rate:.2f} points/s, {left:.0f} s left ")
        sys.stderr.flush()
    return show


def handle(args) -> int:
    from pathlib import Path

    from hil.sweep import sweep

    if args.bus is not None:
        checked_bus(args.bus)  # before any point runs (each would fail on it)
    out = Path(args.out or Path("out") / f"sweep-{Path(args.scenario).stem}")
    progress = progress_bar(not args.no_progress and sys.stderr.isatty())
    # a stop signal (hil.cli: Ctrl-C, SIGTERM, SIGHUP) ends it with the table of what finished
    result = sweep(args.scenario, set=args.overrides, faults=args.fault, grid=args.grid,
                   sample=args.sample, samples=args.samples, seed=args.seed, points=args.points,
                   bus=args.bus, out=out, workers=args.workers, scheduler=args.scheduler,
                   serial=args.serial, rerun=args.rerun, keep_runs=args.keep_runs,
                   plot=not args.no_plot, progress=progress)
    if progress:
        sys.stderr.write("\n")
    totals, timing = result.report["totals"], result.report["timing"]
    outcomes = ", ".join(f"{n} {k}" for k, n in sorted(totals["outcomes"].items()))
    rate = f", {timing['points_per_s']:.2f} points/s" if timing["points_per_s"] else ""
    print(f"{result.report['settings']['scenario']}: {totals['done']} of {totals['points']} points "
          f"({outcomes}); ran {totals['ran']}, skipped {totals['skipped']} already done{rate}")
    for failure in result.report["failures"][:5]:
        print(f"  point {failure['point']}: {failure['outcome']}: {failure['error']}")
    if len(result.report["failures"]) > 5:
        print(f"  ... and {len(result.report['failures']) - 5} more (report.json: failures)")
    plot = "" if args.no_plot else " summary.png"
    print(f"  outputs in {out}/: sweep.parquet sweep.csv report.json{plot}")
    if totals["interrupted"]:
        stopped = Stopped(getattr(signal, totals["stopped_by"] or "SIGINT"))
        print(f"hil sweep: {stopped.reason} after {totals['ran']} points; the table keeps them",
              file=sys.stderr)
        return stopped.exit_code
    return 0
