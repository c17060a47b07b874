"""`hil run`: the emulated drive as separate plant and firmware nodes on a CAN bus.

The run process is the host: it resolves the bus, starts the firmware node and the plant
node (OS processes; threads on python-can's in-process `virtual` bus), sends the
reference as DriveCommand at 1 kHz, watches the nodes, and writes report.json, trace.log,
trace.blf, signals.npz and summary.png. The nodes stream what they record into
OUT/.parts as they go; a thread of the host merges the frames into trace.log / trace.blf
and the rows into the signals' columns while the run goes on (hil.live_outputs), so the
host need not handle the 10 kHz frames one by one, its memory stays flat, and the end of
a run only writes the last moments and the files made from the columns.

A node that dies is noticed within 0.1 s (`watch`); the other node is stopped with
SIGTERM, which it answers by leaving its recordings (its frames, ISR timing and counters
up to its last tick, hil.stop_signals) and the bus; the run ends with a NodeError naming
the node and how it died, and `run.failure` in the facts says which node, how (signal,
exit code, the last line of its error) and at which tick. The node processes are forked
from one launcher process that has loaded the drive's kernels (hil.node_launcher) and
then are the host's children; if the host itself is killed they get SIGTERM from the
kernel and end the same way.
"""
from __future__ import annotations

import importlib
import json
import os
import shutil
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hil.bus.transport import open_bus, release_bus_spec, resolve_bus_spec
from hil.errors import NodeError, WriteError
from hil.faults import FaultPlan
from hil.node_launcher import NodeLauncher
from hil.node_launcher import launcher as node_launcher
from hil.out_dir import write_failure
from hil.stop_signals import as_stopped, signal_name

PARTS = ".parts"  # the nodes' own recordings inside the output directory
READY_TIMEOUT = 600.0  # [s] a node's start-up, numba compilation included: on a cold cache and a
# loaded 2-core machine a node compiled for more than 120 s


@dataclass
class RunOptions:
    bus: str = "auto"
    realtime: bool = False
    timeout: float = 10.0  # [s] silence after which a node counts as hung
    progress: object = None  # callable(ticks_done, ticks, wall) or None
    say: object = print      # one-line messages to the user
    plot: bool = True
    extra_node_args: list = field(default_factory=list)
    profile: bool = False    # nodes write their loop's stage profile (PARTS/ROLE.profile.json)
    record_every: int = 1    # signals.npz: one row every N ticks (the trace keeps every frame)
    trace: dict = field(default_factory=dict)  # TraceWriter options: formats, epoch_ns


class _Node:
    """A node process (or thread) and how to tell whether it died."""

    def __init__(self, name):
        self.name = name
        self.proc = None  # its process (hil.node_launcher.AdoptedProcess: Popen's interface)
        self.thread: threading.Thread | None = None
        self.error: str | None = None
        self.stderr_head = b""  # what the node wrote to stderr while the host waited for it

    def died(self) -> str | None:
        """How the node died (one phrase), or None while it runs or once it ended well."""
        failure = self.failure()
        return None if failure is None else failure["how"]

    def failure(self) -> dict | None:
        """{node, how, signal, exit_code, error} of a node that died, else None."""
        if self.proc is not None:
            rc = self.proc.poll()
            if rc is None or rc == 0:
                return None
            if not hasattr(self, "_failure"):
                line = self._stderr_line()
                own = f"hil {self.name}: "  # the node's own one-line error (hil.cli)
                line = line[len(own):] if line.startswith(own) else line
                sig = signal_name(-rc) if rc < 0 else None
                if sig:
                    how = f"killed by {sig}"
                else:
                    how = f"{line} (exit code {rc})" if line else f"exited with code {rc}"
                self._failure = {"node": self.name, "how": how, "signal": sig,
                                 "exit_code": rc if rc > 0 else None, "error": line or None}
            return self._failure
        if self.error:
            return {"node": self.name, "how": self.error, "signal": None, "exit_code": None,
                    "error": self.error}
        return None

    def _stderr_line(self) -> str:
        """The last line the node wrote to stderr (its error), read without blocking."""
        chunks = [self.stderr_head]
        try:
            fd = self.proc.stderr.fileno()
            os.set_blocking(fd, False)
            while True:
                chunk = os.read(fd, 65536)
                if not chunk:
                    break
                chunks.append(chunk)
        except (BlockingIOError, OSError, ValueError):
            pass
        self.stderr_head = b"".join(chunks)[-65536:]
        err = self.stderr_head.decode(errors="replace").strip().splitlines()
        return err[-1].strip() if err else ""

    def recorded(self, parts: Path) -> bool:
        """True once the node has written its last recording (ROLE.stats.json)."""
        return (parts / f"{self.name}.stats.json").exists()

    def finished(self) -> bool:
        """True once the node's process (or thread) has ended."""
        if self.proc is not None:
            return self.proc.poll() is not None
        return self.thread is not None and not self.thread.is_alive()

    def ask_to_stop(self) -> None:
        """SIGTERM: the node leaves its recordings and the bus, and ends (hil.stop_signals)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()

    def stop(self, grace: float = 2.0) -> None:
        """Asked to stop, given `grace` seconds to end, then killed."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(grace)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                try:  # SIGKILL cannot be refused; a loaded machine can take seconds to reap it
                    self.proc.wait(10.0)
                except subprocess.TimeoutExpired:
                    pass


def node_args(role: str, scenario, bus_spec: str, parts: Path, ticks: int,
              realtime: bool, profile: bool = False) -> list[str]:
    """The `hil ROLE ...` arguments of a node process of `scenario`."""
    args = [role, str(scenario.path or scenario.name), "--bus", bus_spec, "--parts", str(parts),
            "--ticks", str(ticks), "--ready-line"]
    for o in scenario.overrides:
        args += ["--set", o]
    if realtime:
        args.append("--realtime")
    if profile:
        args.append("--profile")
    return args


def launch_processes(scenario, nodes: dict) -> NodeLauncher:
    """Ask the node launcher (hil.node_launcher: the prestarted one, if any) for one
    process per node, `_Node -> its hil arguments`; `adopt_processes` takes them."""
    launch = node_launcher()
    try:
        launch.launch(scenario, {node.name: args for node, args in nodes.items()})
    except BaseException:
        launch.close()
        raise
    return launch


def adopt_processes(launch: NodeLauncher, nodes, timeout: float = READY_TIMEOUT) -> None:
    """Each node's process (`_Node.proc`), once the launcher has forked them."""
    procs = launch.adopt(timeout)
    for node in nodes:
        node.proc = procs[node.name]


def _await_ready(node: _Node, timeout: float) -> None:
    """Wait for the node's 'ready' line (printed once its bus is open and code compiled)."""
    import selectors

    sel = selectors.DefaultSelector()
    sel.register(node.proc.stdout, selectors.EVENT_READ)
    sel.register(node.proc.stderr, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for key, _events in sel.select(0.2):
            if key.fileobj is node.proc.stderr:  # drained, or a long traceback would block the node
                chunk = os.read(node.proc.stderr.fileno(), 65536)
                node.stderr_head = (node.stderr_head + chunk)[-65536:]
                if not chunk:
                    sel.unregister(node.proc.stderr)
                continue
            line = node.proc.stdout.readline()
            if line.strip() == b"ready":
                return
            if not line:
                break
        if node.proc.poll() is not None:
            break
    cause = node.died() or f"not ready within {timeout:g} s"
    raise NodeError(f"{node.name} node failed to start: {cause}")


def run_on_bus(scenario, out_dir, options: RunOptions) -> tuple:
    """Run `scenario` on a bus; returns (result, facts). The result is also returned on
    failure (with `.error` set, `facts["run"]["failure"]` saying what failed, how and
    when) holding everything recorded up to it."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    parts = out / PARTS
    if parts.exists():
        shutil.rmtree(parts)
    parts.mkdir()
    concrete, description = resolve_bus_spec(options.bus)
    options.say(f"bus: {description}")
    spec = str(concrete)
    ticks = scenario.ticks
    fw_node, plant_node = _Node("firmware"), _Node("plant")
    nodes = (fw_node, plant_node)
    launch = None
    if concrete.transport != "virtual":
        # the node processes first, then the host's own machinery: the launcher loads the
        # kernels and forks the nodes while the host loads its own; neither node sends
        # before the host's first DriveCommand, which comes only once both listen
        launch = launch_processes(scenario, {
            node: node_args(node.name, scenario, spec, parts, ticks, options.realtime, options.profile)
            for node in nodes})
    try:
        from hil.live_outputs import LiveOutputs
        from hil.nodes.host import HostSide
        from hil.nodes.recorder import HostFrames, host_filters, host_loop, pace_for
        from hil.wire.trace import TraceWriter
        from hil.wire.trace import warm_up as trace_warm_up

        host = HostSide(scenario.section("reference"), scenario.duration, scenario.slow_divisor)
        own = HostFrames(parts, "host")  # the host's DriveCommands, for the trace
        trace = TraceWriter(out, ts=scenario.tick, **options.trace)
        live = LiveOutputs(parts, trace, scenario, host, every=options.record_every)
    except BaseException:
        take_processes(launch, nodes)
        for node in nodes:
            node.stop()
        release_bus_spec(concrete)
        raise
    bus = None
    error = failure = None
    stats = None
    wall = None  # [s] the run's wall time
    wall0, started_at = time.perf_counter(), time.time()
    try:
        # the host is off the lock-step's critical path: it sleeps instead of spinning,
        # leaving both cores to the plant and firmware nodes, and hears only the frames it
        # paces its DriveCommands on (the local bus filters at the senders)
        plan = FaultPlan.of_scenario(scenario)
        pace = pace_for(plan)
        bus, _ = open_bus(spec, local_options={"busy_poll": 0.0, "can_filters": host_filters(pace)})
        if concrete.transport == "virtual":
            _start_threads(scenario, bus_spec=spec, parts=parts, ticks=ticks, options=options,
                           fw_node=fw_node, plant_node=plant_node)
        else:
            # what the host compiles (on a cold cache: seconds), while the nodes start,
            # not in the run's wall time: the trace's formatters, the DriveCommand packer;
            # and what it imports only to end the run (matplotlib: 0.75 s after the last
            # tick otherwise)
            trace_warm_up()
            host.command(0)
            if options.plot:
                importlib.import_module("hil.plots")
            adopt_processes(launch, nodes)
            _await_ready(fw_node, READY_TIMEOUT)
            _await_ready(plant_node, READY_TIMEOUT)

        def watch():
            nonlocal failure
            own.flush()  # the host's own frames, for the trace written as the run goes
            if isinstance(live.error, WriteError):  # an output cannot be written: the run ends
                raise live.error
            for node in nodes:
                died = node.failure()
                if died:
                    failure = dict(died)
                    raise NodeError(f"the {node.name} node died: {died['how']}")

        def progress(done, wall):
            options.progress(done, ticks, wall)

        live.start()
        wall0, started_at = time.perf_counter(), time.time()
        # done once every node has left its complete recordings (ROLE.stats.json comes
        # last): the wall time counts the run, not the interpreters' exit
        stats = host_loop(bus, host, ticks, own, watch=watch,
                          progress=progress if options.progress is not None else None,
                          timeout=options.timeout, plan=plan, record="own", pace=pace,
                          finished=lambda: all(node.finished() or node.recorded(parts) for node in nodes))
        wall = time.perf_counter() - wall0
        for node in nodes:
            _join(node, 5.0)
        watch()
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM / SIGHUP (hil.stop_signals)
        stopped = as_stopped(exc)
        error = stopped.reason
        failure = {"node": None, "how": stopped.reason, "signal": stopped.name,
                   "exit_code": stopped.exit_code, "error": None}
    except WriteError as exc:  # a full disk, a file-size limit: the file and the reason
        error = str(exc)
        failure = write_failure(exc)
    except NodeError as exc:
        error = str(exc)
        if failure is None:  # a silence, a node that did not end: no node died
            failure = {"node": None, "how": error, "signal": None, "exit_code": None, "error": None}
    finally:
        finish0 = time.perf_counter()
        try:
            take_processes(launch, nodes)  # a run that failed before it took them
            for node in nodes:  # SIGTERM: a node leaves its recordings, then the bus
                node.ask_to_stop()
            for node in nodes:
                node.stop()
            if bus is not None:
                bus.shutdown()
            release_bus_spec(concrete)
        finally:  # the outputs of whatever ran, even after a failure or a stop signal
            if wall is None:
                wall = time.perf_counter() - wall0
            try:
                own.close()
            except WriteError as exc:
                live.failed(exc)
            signals = live.finish()
            try:
                trace.close()
            except WriteError as exc:
                live.failed(exc)
    if isinstance(live.error, WriteError) and error is None:  # it came with the last pass
        error, failure = str(live.error), write_failure(live.error)
    if error is not None:  # a failed run (a full disk?): the files merged, their room back
        for name in ("host.frames", "plant.frames", "firmware.frames", "plant.f64", "firmware.f64"):
            (parts / name).unlink(missing_ok=True)
    facts_end = {"finish_s": time.perf_counter() - finish0}
    if stats is not None:
        stats.frames = dict(live.trace.counts)
    if failure is not None:
        failure["tick"] = live.trace.last_tick if live.trace.last_tick >= 0 else None
    result, facts = collect(scenario, parts, signals, live, error, wall, spec, stats,
                            options.realtime, failure)
    facts["run"].update(facts_end)
    if stats is not None and stats.first_tick_wall is not None:  # [s] Unix time
        facts["run"]["first_tick_time"] = started_at + stats.first_tick_wall
    return result, facts


def exit_code(facts: dict) -> int:
    """`hil run`'s exit code: 0, 1 for a failed run, 128 + the signal's number for a run
    a stop signal ended (130 Ctrl-C, 143 SIGTERM, 129 SIGHUP)."""
    failure = facts.get("run", {}).get("failure")
    if failure is None:
        return 0
    if failure.get("node") is None and failure.get("signal") and failure.get("exit_code"):
        return int(failure["exit_code"])
    return 1


def remove_parts(out_dir) -> None:
    """Remove the nodes' raw recordings (OUT/.parts) once the outputs are written: a run
    leaves its documented outputs only."""
    shutil.rmtree(Path(out_dir) / PARTS, ignore_errors=True)


def take_processes(launch: NodeLauncher | None, nodes) -> None:
    """The node processes of a run (or replay) that ends, taken (to be stopped) if it had
    not yet; the launcher stopped if it had not forked them (NodeLauncher.abandon)."""
    if launch is not None:
        procs = launch.abandon()
        for node in nodes:
            node.proc = procs.get(node.name, node.proc)


def _join(node: _Node, timeout: float) -> None:
    if node.proc is not None:
        try:
            node.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            raise NodeError(f"the {node.name} node did not end within {timeout:g} s after the last tick")
    elif node.thread is not None:
        node.thread.join(timeout)


def _start_threads(scenario, *, bus_spec, parts, ticks, options, fw_node, plant_node):
    """The nodes as threads (python-can's virtual bus lives in one process); returns once
    both have their bus open, or raises NodeError."""
    from hil.nodes.node_main import firmware_node, plant_node as run_plant

    for node, fn in ((fw_node, firmware_node), (plant_node, run_plant)):
        ready = threading.Event()

        def target(node=node, fn=fn, ready=ready):
            try:
                fn(scenario, bus_spec, parts, ticks, realtime=options.realtime,
                   timeout=options.timeout, on_ready=ready.set, profile=options.profile)
            except Exception as exc:  # reported through _Node.died
                node.error = f"{type(exc).__name__}: {exc}"
                ready.set()

        node.thread = threading.Thread(target=target, daemon=True, name=node.name)
        node.thread.start()
        if not ready.wait(READY_TIMEOUT) or node.error:
            raise NodeError(f"{node.name} node failed to start: {node.error or 'not ready in time'}")


def collect(scenario, parts: Path, signals, live, error, wall, spec, stats, realtime,
            failure=None):
    """Put the nodes' recordings together into a RunResult (whatever exists of them):
    `signals` the ColumnStore the live outputs wrote; the facts say which ticks each
    output covers (`run.coverage`) and, for a failed run, `run.failure`."""
    from hil.drives import firmware_for
    from hil.nodes.result import RunResult

    firmware = firmware_for(scenario.section("firmware")["name"])
    timing_path = parts / "firmware.timing.npy"
    timing, recorded = np.zeros((len(firmware.isrs), 0), np.int64), False
    try:
        timing, recorded = np.load(timing_path), True
    except (OSError, ValueError, EOFError):  # not written, or not whole (a full disk)
        pass
    node_stats = {}
    for role in ("plant", "firmware"):
        p = parts / f"{role}.stats.json"
        if p.exists():
            node_stats[role] = json.loads(p.read_text())
    counters = {}
    fault_record = FaultPlan.of_scenario(scenario).record()  # the plant's own has the fired triggers
    if "plant" in node_stats:
        fault_record = node_stats["plant"].get("faults", fault_record)
        counters.update({k: v for k, v in node_stats["plant"].items()
                         if k not in ("ticks", "wall_time", "faults", "ended_by")})
    if "firmware" in node_stats:
        fw = node_stats["firmware"]
        counters.update({k: v for k, v in fw.items() if k.startswith("prot_") or k == "stale_samples"})
        counters["firmware_unknown_frames"] = fw.get("unknown_frames", 0)
    if stats is not None:
        counters["host_unknown_frames"] = stats.unknown_frames
    every = live.signals.every
    covered = live.signals.ticks  # ticks both nodes recorded rows of
    result = RunResult(scenario=scenario, transport=spec, ticks=covered, wall_time=wall,
                       signals=signals, frames=None, timing=timing, isr_specs=firmware.isrs_for(scenario.tick),
                       counters=counters, error=error)
    result.fault_record = fault_record
    coverage = {
        "trace": {"frames": sum(live.trace.counts.values()),
                  "last_tick": live.trace.last_tick if live.trace.last_tick >= 0 else None},
        # the trace files cut short by a failed write (a full disk): their file and error
        "unwritten": [str(e) for e in getattr(live.trace.trace, "failures", [])],
        "signals": {"rows": signals.n, "record_every": every, "ticks": covered,
                    "last_tick": (signals.n - 1) * every if signals.n else None},
        # the ISR timing record and the counters are the nodes' own, up to their last tick
        "isr_timing": {"ticks": node_stats.get("firmware", {}).get("ticks"),
                       "recorded": recorded},
        "counters": {role: node_stats[role].get("ticks") if role in node_stats else None
                     for role in ("plant", "firmware")},
    }
    facts = {"run": {"mode": "realtime" if realtime else "lock-step", "faults": fault_record,
                     "first_tick_after_s": None if stats is None else stats.first_tick_wall,
                     "nodes": node_stats, "record_every": every, "coverage": coverage}}
    if failure is not None:
        facts["run"]["failure"] = failure
    if stats is not None:
        from hil.wire import frames as fr
        by_name = {v[0]: k for k, v in fr.FRAMES.items()}
        facts["frames"] = {by_name[n]: c for n, c in stats.frames.items()}
    return result, facts
