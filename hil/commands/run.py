"""`hil run`: the emulated drive on a bus (or in-process), with all its outputs."""
from __future__ import annotations

import sys
import time
from pathlib import Path

from hil.commands import checked_bus, output_dir, positive_seconds, scenario_args
from hil.wire.trace_formats import DEFAULT_RUN_FORMATS, RUN_FORMATS


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="run the emulated drive: firmware and plant nodes on a CAN bus")
    scenario_args(p, required=False)
    p.add_argument("--bus", default=None, help="auto | socketcan:IFACE | local:NAME | virtual (default auto)")
    p.add_argument("--out", default=None, help="output directory (default out/SCENARIO)")
    p.add_argument("--realtime", action="store_true", help="pace ticks to the wall clock")
    p.add_argument("--in-process", action="store_true", help="no bus: the in-process runner (same frames)")
    p.add_argument("--no-progress", action="store_true", help="no progress line")
    p.add_argument("--no-plot", action="store_true", help="skip summary.png")
    p.add_argument("--fault", action="append", default=[], metavar="'KIND key=value ...'",
                   help="inject a fault (docs/faults.md), e.g. 'bus.drop frame=PlantSample at=0.5'; repeatable")
    p.add_argument("--timeout", type=positive_seconds, default=10.0,
                   help="seconds of silence before a node counts as hung (default 10)")
    p.add_argument("--record-every", type=_positive_int, default=1, metavar="N",
                   help="signals.npz: one row every N ticks (default 1; the trace keeps every frame)")
    p.add_argument("--trace-format", default=",".join(DEFAULT_RUN_FORMATS), metavar="FORMATS",
                   help=f"trace files to write, comma-separated from {','.join(RUN_FORMATS)} "
                        f"(default {','.join(DEFAULT_RUN_FORMATS)}; mf4: the hil[mf4] extra)")
    p.add_argument("--trace-epoch", default=None, metavar="ISO-DATE",
                   help="the date of tick 0 in the traces (UTC unless given; default "
                        "1970-01-01T00:00:01, trace time 1.0 s)")
    p.set_defaults(func=handle)


def _positive_int(text: str) -> int:
    import argparse

    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got {text!r}")
    return value


def progress_printer(enabled: bool, tick: float):
    """A `(done, total, wall, final=False)` callback drawing one progress line on stderr,
    or None. Calls come at most every 0.2 s, but the last one (`final`, or done == total)
    is always drawn: a complete run's bar ends at 100 %."""
    if not enabled:
        return None
    last = [0.0]

    def show(done, total, wall, final=False):
        now = time.monotonic()
        if now - last[0] < 0.2 and done < total and not final:
            return
        last[0] = now
        sim = done * tick
        rtf = sim / wall if wall > 0 else 0.0
        width = 30
        share = done / total if total else 1.0
        filled = int(width * share)
        sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {100 * share:5.1f} % "
                         f"{sim:7.3f} / {total * tick:.3f} s  {rtf:6.2f}x real time ")
        sys.stderr.flush()
    return show


def trace_options(args) -> dict:
    """TraceWriter's options from --trace-format and --trace-epoch, checked before the run."""
    from hil.errors import ScenarioError
    from hil.wire.trace import epoch_ns, run_formats

    try:
        options = {"formats": run_formats(args.trace_format)}
    except ValueError as exc:
        raise ScenarioError(f"--trace-format: {exc}") from None
    if args.trace_epoch is not None:
        try:
            options["epoch_ns"] = epoch_ns(args.trace_epoch)
        except ValueError as exc:
            raise ScenarioError(f"--trace-epoch: {exc}") from None
        if options["epoch_ns"] < 1_000_000_000:
            raise ScenarioError(f"--trace-epoch: {args.trace_epoch!r} is before "
                                f"1970-01-01T00:00:01 (can-utils' log2asc takes no earlier time)")
    return options


def print_summary(scenario, report: dict, out: Path, plot: bool, traces=DEFAULT_RUN_FORMATS) -> None:
    from hil.timing import summary_lines  # numba and the firmware clock: not at parse time

    run = report["run"]
    metrics = report.get("metrics", {})
    print(f"{scenario.name}: {run['ticks']} ticks, {run['simulated_time']:.3f} s simulated in "
          f"{run['wall_time']:.2f} s ({run['realtime_factor'] or 0:.2f}x real time) on {run['transport']}")
    if metrics:
        print(f"  {metrics['quantity']} error: rms {metrics['error_rms']:.4g} {metrics['unit']}, "
              f"max {metrics['error_max_abs']:.4g} {metrics['unit']}")
    for line in summary_lines(report["isr_timing"]):
        print(line)
    files = " ".join(f"trace.{name}" for name in traces)
    print(f"  outputs in {out}/: report.json {files} signals.npz{' summary.png' if plot else ''}")


def execute(scenario, out: Path | None, *, in_process: bool = False, bus: str = "auto",
            realtime: bool = False, timeout: float = 10.0, progress=None, say=print,
            plot: bool = True, record_frames: bool = True, trace: dict | None = None,
            record_every: int = 1):
    """One run of `scenario` as `hil run` makes it; returns (RunResult, report dict).

    `in_process`: the compiled in-process runner (it falls back to the Python loop where
    the scenario needs it), else the nodes on `bus` (`out` is then required: the nodes
    record into it). `out`: the directory of report.json, signals.npz, the trace files
    (`trace`: TraceWriter's options, formats and epoch_ns; by default trace.log and
    trace.blf) and summary.png with `plot`; None writes nothing. `progress`: a
    `(done, total, wall, final=False)` callback or None. The report is report.json's
    content before its NaNs become nulls. hil.api.run and hil sweep run through here too.

    The run holds `out` for its whole length (hil.out_dir.hold: a second run into it
    meanwhile is refused); a file that cannot be written (a full disk) ends it as a
    failed run, the outputs kept as far as they go."""
    import numpy as np

    from hil.errors import WriteError
    from hil.out_dir import hold, write_failure
    from hil.run import remove_parts
    from hil.stop_signals import answered

    with hold(out):  # None: no directory, nothing to hold
        trace = dict(trace or {})
        if in_process:
            from hil.nodes.batch import run_batch as run  # compiled; falls back to the Python loop

            t0 = time.perf_counter()
            result = run(scenario, record_frames=record_frames or out is not None,
                         progress=(lambda k, n: progress(k, n, time.perf_counter() - t0)) if progress else None)
            facts = {"run": {"mode": "lock-step (in-process)", "faults": result.fault_record,
                             "record_every": record_every}}
            if out is not None:
                try:
                    result.frames.write_trace(out, scenario.tick, **trace)
                except WriteError as exc:  # the other trace files are written
                    result.error, facts["run"]["failure"] = str(exc), write_failure(exc)
            result.signals = {k: v[::record_every] for k, v in result.signals.items()}
        else:
            from hil.run import RunOptions, run_on_bus

            opts = RunOptions(bus=bus, realtime=realtime, timeout=timeout, progress=progress, say=say,
                              plot=plot and out is not None, trace=trace, record_every=record_every)
            result, facts = run_on_bus(scenario, out, opts)
        from hil.live_outputs import ColumnStore
        from hil.report import build_report, write_outputs  # after the run: a bus run's
        # nodes start first (hil.run.run_on_bus)

        if progress:  # the bar as the run ended: 100 % for a complete run
            progress(result.ticks, scenario.ticks, result.wall_time, final=True)
            sys.stderr.write("\n")
        if out is None:
            return result, build_report(result, facts)
        try:
            try:
                report = write_outputs(result, out, facts, plot=plot)
            except WriteError:  # report.json: nothing left to keep in .parts
                remove_parts(out)
                raise
            if isinstance(result.signals, ColumnStore):  # its columns are in .parts: read them
                npz = out / "signals.npz"  # from signals.npz from now on (none if it failed)
                result.signals = np.load(npz) if npz.exists() else {}
            remove_parts(out)  # the nodes' raw recordings: everything in them is in the outputs
        finally:
            answered()  # a stop signal from here on stops what comes next (hil sweep's points)
        return result, report


def handle(args) -> int:
    if not args.in_process and not (args.bus or "").startswith("virtual"):
        from hil.node_launcher import prestart

        prestart()  # the nodes' launcher gets ready while this process loads numba and the scenario
    from hil.errors import ScenarioError
    from hil.run import exit_code
    from hil.faults import fault_override
    from hil.scenario import load_scenario

    scenario = load_scenario(args.scenario, list(args.overrides or []) + fault_override(args.fault))
    traces = trace_options(args)
    if args.in_process and (args.bus is not None or args.realtime):
        raise ScenarioError("--in-process runs without a bus, as fast as it can: it does not "
                            "go with --bus or --realtime")
    bus = "auto" if args.bus is None else args.bus
    if not args.in_process:
        checked_bus(bus)
    out = output_dir(args.out or Path("out") / scenario.name)
    progress = progress_printer(not args.no_progress and sys.stderr.isatty(), scenario.tick)
    result, report = execute(scenario, out, in_process=args.in_process, bus=bus,
                             realtime=args.realtime, timeout=args.timeout, progress=progress,
                             say=lambda line: print(line, flush=True), plot=not args.no_plot,
                             trace=traces, record_every=args.record_every)
    print_summary(scenario, report, out, not args.no_plot, traces["formats"])
    if result.error:
        print(f"hil run: {result.error}", file=sys.stderr)
    return exit_code(report) or (1 if result.error else 0)
