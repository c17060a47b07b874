"""Running a sweep's points: on Dask (a local cluster, or an existing scheduler), or
one after another in this process; skipping what is done; keeping what finished.

Dask is the engine, not a pool of hil's own: by default a `distributed.LocalCluster` of
worker processes, one per core, one thread each, everything bound to 127.0.0.1 and no
dashboard; `scheduler="tcp://HOST:PORT"` (or DASK_SCHEDULER_ADDRESS) uses an existing
cluster instead. Each worker loads the point's runner once (`warm_up`: numba's disk
cache; on a cold cache one worker compiles it before the others load it), not once a
point. The points go out in tasks of
a few points each, so that scheduling and transfer stay a small part of a point's time.

The table is written as rows come in (every few seconds), on the end, on a failure and on
Ctrl-C, so an interrupted sweep keeps its finished points, and the next run of the same
sweep (same points, same settings, same hil version: `hil.sweep.points.point_key`) skips
them unless told to rerun.
"""
from __future__ import annotations

import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from hil.errors import HilError, ScenarioError
from hil.stop_signals import as_stopped
from hil.sweep.point import LOST, run_point, run_points, warm_up
from hil.sweep.table import load_writer, read_table, write_table

SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"
LOOPBACK = "127.0.0.1"
TASKS_PER_WORKER = 4  # tasks a worker gets over a sweep: balance against per-task overhead
MAX_POINTS_PER_TASK = 16
CHECKPOINT_S = 5.0  # [s] between two writes of the table while points come in
CONNECT_TIMEOUT_S = 30.0  # [s] to reach an existing scheduler


@dataclass
class Engine:
    """Where points run: `serial` (this process), a local cluster of `workers` (None: one
    per core) or the cluster of `scheduler`."""

    serial: bool = False
    workers: int | None = None
    scheduler: str | None = None

    def describe(self) -> dict:
        if self.serial:
            return {"kind": "serial", "workers": 1}
        if self.scheduler:
            return {"kind": "scheduler", "address": self.scheduler}
        return {"kind": "local cluster", "workers": self.workers or os.cpu_count() or 1}


@dataclass
class Outcome:
    rows: list  # every row of the table (done before and now), by point
    ran: int  # points run now
    skipped: int  # points found done in the table
    interrupted: bool = False
    stopped_by: str | None = None  # the stop signal that interrupted it (SIGINT: Ctrl-C)
    startup_s: float = 0.0  # [s] cluster start and warm-up
    points_s: float = 0.0  # [s] from the first point sent to the last row in
    table_s: float = 0.0  # [s] the last write of the table, after the last row
    engine: dict = field(default_factory=dict)


def scheduler_address(option: str | None) -> str | None:
    """The scheduler to use: the option, else $DASK_SCHEDULER_ADDRESS, else None."""
    address = option or os.environ.get(SCHEDULER_ENV) or None
    if address is not None and "://" not in address:
        raise ScenarioError(f"--scheduler: expected tcp://HOST:PORT, got {address!r}")
    return address


def execute(tasks: list[dict], params: list[str], out: Path, engine: Engine, *, rerun: bool = False,
            progress: Callable | None = None, say: Callable = print) -> Outcome:
    """Run the points of `tasks` not yet in `out`'s table (all with `rerun`) and write
    the table of all of them; returns the rows and the counts. `progress(done, total,
    failed, elapsed)` is called as rows come in. Ctrl-C stops, writes the finished rows
    and returns with `interrupted`."""
    done = {} if rerun else {row["key"]: row for row in read_table(out)
                             if row.get("key") and row.get("outcome") != LOST}
    rows, todo = [], []
    for task in tasks:
        old = done.get(task["key"])
        if old is not None:
            rows.append({**old, "point": task["index"]})
        else:
            todo.append(task)
    skipped = len(rows)
    state = {"last_write": time.monotonic(), "t_points": time.perf_counter()}

    def add(new_rows):
        rows.extend(new_rows)
        state["t_last"] = time.perf_counter()
        if progress is not None:
            failed = sum(1 for r in rows if r.get("outcome") != "completed")
            progress(len(rows) - skipped, len(todo), failed, time.perf_counter() - state["t_points"])
        if time.monotonic() - state["last_write"] > CHECKPOINT_S:
            write_table(out, rows, params)
            state["last_write"] = time.monotonic()

    outcome = Outcome(rows=rows, ran=0, skipped=skipped, engine=engine.describe())

    def started(t0):  # the points start going out: what came before is start-up
        outcome.startup_s = time.perf_counter() - t0
        state["t_points"] = time.perf_counter()

    try:
        if todo and engine.serial:
            t0 = time.perf_counter()
            load_writer()
            if todo[0]["bus"] is None:
                warm_up(todo[0])
            started(t0)
            for task in todo:
                add([run_point(task)])
        elif todo:
            _on_dask(todo, engine, outcome, add, started)
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM / SIGHUP under hil.stop_signals
        outcome.interrupted = True
        outcome.stopped_by = as_stopped(exc).name
    finally:
        outcome.points_s = state.get("t_last", state["t_points"]) - state["t_points"]
        outcome.ran = len(rows) - skipped
        rows.sort(key=lambda r: r["point"])
        t_table = time.perf_counter()
        cols = write_table(out, rows, params)
        outcome.table_s = time.perf_counter() - t_table
        rows[:] = [{c: row.get(c) for c in cols} for row in rows]  # every row every column
    return outcome


def chunks(todo: list, workers: int, bus: bool) -> list[list]:
    """The points in tasks: one a task over a bus (each takes seconds), else about
    TASKS_PER_WORKER tasks a worker, at most MAX_POINTS_PER_TASK points each."""
    if bus:
        size = 1
    else:
        size = max(1, min(MAX_POINTS_PER_TASK, math.ceil(len(todo) / (TASKS_PER_WORKER * max(1, workers)))))
    return [todo[i:i + size] for i in range(0, len(todo), size)]


def _lost(part: list[dict], exc: BaseException) -> list[dict]:
    """The rows of points whose task never came back (its worker died)."""
    error = " ".join(f"the task was lost: {type(exc).__name__}: {exc}".split())
    return [{"point": t["index"], "key": t["key"], **t["params"], "outcome": LOST,
             "error": error} for t in part]


def _on_dask(todo, engine: Engine, outcome: Outcome, add, started) -> None:
    from distributed import Client, LocalCluster, as_completed

    t0 = time.perf_counter()
    cluster = client = None
    try:
        if engine.scheduler:
            try:
                client = Client(engine.scheduler, timeout=CONNECT_TIMEOUT_S)
            except OSError as exc:
                raise HilError(f"cannot reach the Dask scheduler at {engine.scheduler}: {exc}") from None
        else:
            import dask

            n = engine.workers or os.cpu_count() or 1
            # every task goes to a worker at once (no queue at the scheduler): a worker
            # starts its next point without waiting a round trip for it; and no sampling
            # profiler in the workers (a thread that takes every task's stack every 10 ms);
            # and glibc's own malloc thresholds in the workers, not the trim threshold the
            # nanny sets by default: that one fixes the mmap threshold too, so every array
            # of a point is mapped, faulted in and given back afresh (about 490 page faults
            # a point, 1.5x its time on this project's VM: `hil bench --only sweep`)
            with dask.config.set({"distributed.scheduler.worker-saturation": float("inf"),
                                  "distributed.worker.profile.enabled": False,
                                  "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
                try:
                    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host=LOOPBACK,
                                           dashboard_address=None, worker_dashboard_address=None,
                                           scheduler_port=0, silence_logs=logging.ERROR,
                                           # the scheduler's HTTP routes (health, metrics) on a
                                           # free loopback port, no dashboard
                                           scheduler_kwargs={"dashboard": False,
                                                             "dashboard_address": f"{LOOPBACK}:0"})
                except RuntimeError as exc:  # a worker process did not start
                    raise HilError(f"the local Dask cluster's workers did not start ({exc}); a script "
                                   "that calls hil.sweep.sweep must call it under "
                                   "`if __name__ == '__main__':` (its workers import the script)") from None
            client = Client(cluster)
        try:
            client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
        except TimeoutError:
            raise HilError(f"the Dask cluster at {client.scheduler.address} has no workers "
                           f"(waited {CONNECT_TIMEOUT_S:g} s)") from None
        workers = list(client.scheduler_info(n_workers=-1)["workers"])
        outcome.engine["workers"] = len(workers)
        if todo[0]["bus"] is None:  # each worker loads the runner once, before the first point:
            # one worker first (on a cold numba cache it compiles, once, into the disk cache),
            # then the others (they load what it compiled)
            for group in (workers[:1], workers[1:]):
                loading = [client.submit(warm_up, todo[0], workers=[w], pure=False,
                                         allow_other_workers=False) for w in group]
                load_writer()  # while the workers load
                client.gather(loading)
        else:
            load_writer()
        started(t0)
        parts = chunks(todo, len(workers), todo[0]["bus"] is not None)
        futures = client.map(run_points, parts, pure=False)
        part_of = {f.key: part for f, part in zip(futures, parts)}
        try:
            for future in as_completed(futures):
                try:
                    add(future.result())
                except Exception as exc:  # the worker died under it: its points are rows
                    add(_lost(part_of[future.key], exc))
        except BaseException:
            client.cancel(futures)
            raise
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
