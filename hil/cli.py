"""The `hil` command: run the emulated drive, run one node, list scenarios.

    hil run [SCENARIO] [--bus auto|socketcan:IFACE|local:NAME|virtual] [--out DIR]
            [--set section.key=value ...] [--realtime] [--no-progress] [--in-process]
    hil plant SCENARIO --bus SPEC [--parts DIR] [--ticks N] [--realtime]
    hil firmware SCENARIO --bus SPEC [--parts DIR] [--ticks N] [--realtime]
    hil scenarios

Usage errors (bad arguments, a wrong scenario or --set value) print one line and exit 2;
a run that fails (a node died, Ctrl-C) prints one line, keeps its outputs, exits 1.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from hil.errors import HilError, ScenarioError

DEFAULT_SCENARIO = "srm-loria"


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, no usage dump
        self.exit(2, f"{self.prog}: error: {message}\n")


def _scenario_args(p, required=True):
    if required:
        p.add_argument("scenario", help="a shipped scenario name (see `hil scenarios`) or a TOML file")
    else:
        p.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                       help=f"a shipped scenario name or a TOML file (default {DEFAULT_SCENARIO})")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a scenario value (TOML syntax), repeatable")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="hil", description="Fixed-step emulator of embedded motor-drive firmware.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("run", help="run the emulated drive: firmware and plant nodes on a CAN bus")
    _scenario_args(p, required=False)
    p.add_argument("--bus", default="auto", help="auto | socketcan:IFACE | local:NAME | virtual (default auto)")
    p.add_argument("--out", default=None, help="output directory (default out/SCENARIO)")
    p.add_argument("--realtime", action="store_true", help="pace ticks to the wall clock")
    p.add_argument("--in-process", action="store_true", help="no bus: the in-process runner (same frames)")
    p.add_argument("--no-progress", action="store_true", help="no progress line")
    p.add_argument("--no-plot", action="store_true", help="skip summary.png")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds of silence before a node counts as hung")

    for role in ("plant", "firmware"):
        p = sub.add_parser(role, help=f"run the {role} node alone on a python-can bus")
        _scenario_args(p)
        p.add_argument("--bus", required=True, help="socketcan:IFACE | local:NAME | virtual:NAME")
        p.add_argument("--parts", default=f"hil-{role}", help="directory for this node's recordings")
        p.add_argument("--ticks", type=int, default=None, help="ticks to run (default: the scenario's; 0: for ever)")
        p.add_argument("--realtime", action="store_true")
        p.add_argument("--timeout", type=float, default=10.0)
        p.add_argument("--ready-line", action="store_true", help=argparse.SUPPRESS)
        if role == "plant":
            p.add_argument("--no-wait", action="store_true",
                           help="start at once instead of waiting for the host's first DriveCommand")

    sub.add_parser("scenarios", help="list the shipped scenarios")
    return parser


def _progress_printer(enabled: bool, tick: float):
    if not enabled:
        return None
    last = [0.0]

    def show(done, total, wall):
        now = time.monotonic()
        if now - last[0] < 0.2 and done < total:
            return
        last[0] = now
        sim = done * tick
        rtf = sim / wall if wall > 0 else 0.0
        width = 30
        filled = int(width * done / total) if total else width
        sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {sim:7.3f} / {total * tick:.3f} s"
                         f"  {rtf:6.2f}x real time ")
        sys.stderr.flush()
    return show


def cmd_run(args) -> int:
    from hil.scenario import load_scenario

    scenario = load_scenario(args.scenario, args.overrides)
    out = Path(args.out or Path("out") / scenario.name)
    out.mkdir(parents=True, exist_ok=True)
    progress = _progress_printer(not args.no_progress and sys.stderr.isatty(), scenario.tick)
    if args.in_process:
        from hil.nodes.inprocess import run
        from hil.report import write_outputs

        def bar(k, n):
            if progress:
                progress(k, n, time.perf_counter() - t0)
        t0 = time.perf_counter()
        result = run(scenario, progress=bar)
        result.frames.write_trace(out, scenario.tick)
        facts = {"run": {"mode": "lock-step (in-process)"}}
    else:
        from hil.report import write_outputs
        from hil.run import RunOptions, run_on_bus

        opts = RunOptions(bus=args.bus, realtime=args.realtime, timeout=args.timeout, progress=progress,
                          say=lambda line: print(line, flush=True), plot=not args.no_plot)
        result, facts = run_on_bus(scenario, out, opts)
    if progress:
        sys.stderr.write("\n")
    report = write_outputs(result, out, facts, plot=not args.no_plot)
    run = report["run"]
    metrics = report.get("metrics", {})
    print(f"{scenario.name}: {run['ticks']} ticks, {run['simulated_time']:.3f} s simulated in "
          f"{run['wall_time']:.2f} s ({run['realtime_factor'] or 0:.2f}x real time) on {run['transport']}")
    if metrics:
        print(f"  {metrics['quantity']} error: rms {metrics['error_rms']:.4g} {metrics['unit']}, "
              f"max {metrics['error_max_abs']:.4g} {metrics['unit']}")
    for isr in report["isr_timing"]["isrs"]:
        print(f"  ISR {isr['name']:<18} calls {isr['calls']:>7}  mean {isr['mean_ns'] / 1e3:6.2f} us"
              f"  p99.9 {isr['p99_9_ns'] / 1e3:6.2f} us  max {isr['max_ns'] / 1e3:7.2f} us"
              f"  budget {isr['budget_ns'] / 1e3:.0f} us  overruns {isr['overruns']}")
    print(f"  outputs in {out}/: report.json trace.log trace.blf signals.npz"
          f"{'' if args.no_plot else ' summary.png'}")
    if result.error:
        print(f"hil run: {result.error}", file=sys.stderr)
        return 1
    return 0


def cmd_node(args) -> int:
    from hil.nodes.node_main import firmware_node, plant_node
    from hil.scenario import load_scenario

    scenario = load_scenario(args.scenario, args.overrides)
    ticks = scenario.ticks if args.ticks is None else args.ticks
    parts = Path(args.parts)
    parts.mkdir(parents=True, exist_ok=True)
    kw = dict(realtime=args.realtime, timeout=args.timeout, ready_line=args.ready_line)
    try:
        if args.command == "plant":
            plant_node(scenario, args.bus, parts, ticks, start_on_command=not args.no_wait, **kw)
        else:
            firmware_node(scenario, args.bus, parts, ticks, **kw)
    except KeyboardInterrupt:
        print(f"hil {args.command}: interrupted", file=sys.stderr)
        return 1
    return 0


def cmd_scenarios(args) -> int:
    from hil.scenario import list_scenarios

    rows = list_scenarios()
    width = max(len(n) for n, _ in rows)
    for name, description in rows:
        print(f"{name:<{width}}  {description}")
    return 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    handlers = {"run": cmd_run, "plant": cmd_node, "firmware": cmd_node, "scenarios": cmd_scenarios}
    try:
        return handlers[args.command](args)
    except ScenarioError as exc:
        print(f"hil {args.command}: {exc}", file=sys.stderr)
        return 2
    except HilError as exc:
        print(f"hil {args.command}: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"hil {args.command}: interrupted", file=sys.stderr)
        return 1
    except BrokenPipeError:
        return 1
