"""Closed-loop regression replay of a recorded trace (hil/): `hil replay --check`.

A trace holds both directions of the link, so either end can be run again on the
recorded inputs and its answers compared, frame by frame, with the recorded ones:

- `check_firmware(trace, scenario)`: the recorded DriveCommands and PlantSamples are fed,
  in tick order and virtual time, to a `FirmwareSide` (the very code of every firmware
  node); each GateCommand(k) and DriveStatus(m) it packs is compared with the recorded
  one. Run it with another `--set firmware.name=...` to compare a variant (the
  fixed-point firmware against a float32 recording), with per-signal tolerances.
- `check_plant(trace, scenario)`: a `PlantSide` from tick 0 samples PlantSample(k) and is
  driven by the recorded GateCommand(k) (latched for the next tick, as on the bus); the
  seeded sensor noise makes PlantSample(k) bit-exact.
- `check_firmware_node(trace, scenario, bus)`: the same as check_firmware against a
  separate `hil firmware` process on a bus, in lock-step: the next recorded PlantSample
  goes out only once the node has answered the previous one.

Inputs go in the order a lock-step firmware node takes them (`firmware_inputs`): file
order, except that DriveCommand(m) is sent before PlantSample(10 m) when the trace has
it a little later (the firmware latches DriveCommand(m) at tick 10 m and waits for it).

`scenario_for_trace` finds the scenario of a trace: `--scenario` (plus `--set`), else the
report.json that `hil run` wrote next to the trace.
"""
from __future__ import annotations

import json
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from hil.drives import firmware_for
from hil.errors import NodeError, ScenarioError, TraceError
from hil.nodes import rules
from hil.nodes.firmware_side import FirmwareSide
from hil.nodes.plant_side import PlantSide
from hil.tracetools.compare import Comparison, Tolerances
from hil.tracetools.load import Problem, Trace
from hil.wire import frames

GATE, SAMPLE = frames.GATE_COMMAND_ID, frames.PLANT_SAMPLE_ID
COMMAND, STATUS = frames.DRIVE_COMMAND_ID, frames.DRIVE_STATUS_ID


# --- which scenario --------------------------------------------------------------------

def _plain(value):
    """JSON-comparable form (tuples -> lists, NaN -> None), as report.json holds it."""
    from hil.report import _clean
    return json.loads(json.dumps(_clean(value)))


def _first_change(then: dict, now: dict) -> str | None:
    """The first recorded section.key whose value differs now (keys added since, with
    their defaults, do not count: the recording predates them)."""
    for name, values in then.items():
        if name in ("path", "name", "overrides", "ticks") or not isinstance(values, dict):
            continue
        current = now.get(name, {})
        for key, value in values.items():
            if current.get(key) != value:
                return f"{name}.{key}: {value!r} then, {current.get(key)!r} now"
    return None


def scenario_for_trace(trace_path, scenario: str | None = None, overrides=()):
    """The Scenario of a trace: `scenario` (name or file) with `overrides`, else the one
    in report.json next to the trace (its file and --set values, then `overrides`)."""
    from hil.scenario import load_scenario

    if scenario:
        return load_scenario(scenario, overrides)
    report_path = Path(trace_path).with_name("report.json")
    if not report_path.is_file():
        raise ScenarioError(f"which scenario is {Path(trace_path).name}? no report.json next to it: "
                            f"give --scenario NAME|FILE")
    try:
        settings = json.loads(report_path.read_text())["settings"]
        recorded_overrides = list(settings.get("overrides", []))
        sources = [s for s in (settings.get("path"), settings.get("name")) if s]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ScenarioError(f"{report_path}: no usable settings ({type(exc).__name__}: {exc}); "
                            f"give --scenario") from None
    last_error = None
    for source in sources:
        if source == settings.get("path") and not Path(source).is_file():
            continue
        try:
            base = load_scenario(source, recorded_overrides)
        except ScenarioError as exc:
            last_error = exc
            continue
        changed = _first_change(settings, _plain(base.to_dict()))
        if changed:
            raise ScenarioError(f"scenario {source} has changed since the trace was recorded "
                                f"({changed}): give --scenario")
        return load_scenario(source, recorded_overrides + list(overrides))
    raise ScenarioError(f"{report_path}: cannot load its scenario {sources} "
                        f"({last_error or 'file not found'}): give --scenario")


# --- the result -----------------------------------------------------------------------

@dataclass
class ReplayResult:
    """What a replay check fed, compared and found."""

    target: str                   # "firmware", "plant", "firmware node"
    comparison: Comparison
    ticks: int = 0                # ticks run
    input_problems: list = field(default_factory=list)  # inputs the replay lacked (Problems)
    not_compared: int = 0         # frames produced after the recording's end
    wall_time: float = 0.0        # [s]

    @property
    def passed(self) -> bool:
        return self.comparison.identical and not self.input_problems

    def lines(self, labels=("recorded", "produced")) -> list[str]:
        c = self.comparison
        out = [f"replay --check {self.target}: {self.ticks} ticks in {self.wall_time:.2f} s, "
               f"tolerances: {c.tolerances.describe()}"]
        out += c.summary_lines(labels)
        if self.not_compared:
            out.append(f"  {self.not_compared} produced frame(s) after the end of the recording "
                       f"(not compared)")
        for p in self.input_problems:
            out.append(f"  input: {p.message}")
        if c.first is not None:
            out.append(f"first divergence: {c.first.describe(labels)}")
            out.append(f"{c.diverging} frame(s) differ")
        elif self.input_problems:
            out.append("replay incomplete: the trace lacks inputs (above)")
        else:
            out.append("identical" if not any(n.tolerated for n in c.counts.values())
                       else "identical within tolerances")
        return out


# --- feeding a firmware ---------------------------------------------------------------

def _right_length(trace: Trace) -> np.ndarray:
    expected = np.array([frames.FRAMES.get(int(i), ("", -1))[1] for i in trace.can_id], np.int64)
    return trace.length == expected


def firmware_inputs(trace: Trace, slow: int) -> tuple[list, list]:
    """([(can_id, index)] in feeding order, [Problem]) of the firmware's input frames, at
    `slow` ticks a host period (`Scenario.slow_divisor`).

    File order, except a DriveCommand(m) recorded after PlantSample(slow m) is moved
    before it (searching the next rules.MAX_PENDING commands), as a lock-step firmware waits for
    it. A 1 kHz sample without its command ends the sequence (the firmware would wait for
    ever); frames of the wrong length are left out and reported."""
    ok = _right_length(trace)
    problems = []
    commands = [i for i in range(len(trace)) if trace.can_id[i] == COMMAND and ok[i]]
    place = {i: q for q, i in enumerate(commands)}  # frame index -> position among commands
    sent = np.zeros(len(trace), dtype=bool)
    pending: set[int] = set()
    j = 0  # next command not sent
    order = []
    ticks = trace.tick_in_payload
    for i in range(len(trace)):
        can_id = int(trace.can_id[i])
        if can_id not in (COMMAND, SAMPLE):
            continue
        if not ok[i]:
            problems.append(Problem("length", i + 1, f"frame {i + 1}: {frames.FRAMES[can_id][0]} has "
                                                     f"{trace.length[i]} bytes: not fed"))
            continue
        if can_id == COMMAND:
            if not sent[i]:
                order.append((COMMAND, i))
                sent[i] = True
                pending.add(int(trace.data[i, 6]))
                j = max(j, place[i] + 1)
            continue
        k = int(ticks[i])
        if rules.is_slow_tick(k, slow):
            alive = rules.command_alive(k, slow)
            if alive not in pending:
                ahead = [c for c in commands[j:j + rules.MAX_PENDING] if not sent[c]]
                hit = next((q for q, c in enumerate(ahead) if trace.data[c, 6] == alive), None)
                if hit is None:
                    problems.append(Problem("gap", i + 1, f"frame {i + 1}: no DriveCommand for "
                                                          f"millisecond {k // slow} before "
                                                          f"PlantSample({k}): replay stops", tick=k))
                    break
                for c in ahead[:hit + 1]:
                    order.append((COMMAND, c))
                    sent[c] = True
                    pending.add(int(trace.data[c, 6]))
                j = place[ahead[hit]] + 1
            pending.discard(alive)
        order.append((SAMPLE, i))
    return order, problems


class _Expected:
    """The recorded outputs of a firmware, matched to the produced ones as they come."""

    def __init__(self, trace: Trace, comparison: Comparison):
        self.trace = trace
        self.comparison = comparison
        ok = _right_length(trace)
        ticks = trace.tick_in_payload
        self.gates: dict[int, int] = {}
        for i in np.nonzero((trace.can_id == GATE) & ok)[0]:
            self.gates.setdefault(int(ticks[i]), int(i))
        self.gate_ticks = sorted(self.gates)
        self.next_gate = 0  # index into gate_ticks of the first one not yet matched
        self.used: set[int] = set()
        self.statuses = [int(i) for i in np.nonzero((trace.can_id == STATUS) & ok)[0]]
        self.status_seq = 0
        self.last_tick = max(self.gate_ticks) if self.gate_ticks else -1
        self.not_compared = 0

    def _pass_missing(self, k: int) -> None:
        while self.next_gate < len(self.gate_ticks) and self.gate_ticks[self.next_gate] < k:
            tick = self.gate_ticks[self.next_gate]
            if tick not in self.used:
                self.comparison.add_missing(tick, GATE, self.gates[tick] + 1,
                                            f"recorded, not produced (no PlantSample({tick}) fed)")
                self.used.add(tick)
            self.next_gate += 1

    def gate(self, k: int, produced: bytes) -> None:
        self._pass_missing(k)
        i = self.gates.get(k)
        if i is None or k in self.used:
            if k > self.last_tick:
                self.not_compared += 1
            else:
                self.comparison.add_missing(k, GATE, None, "produced, not in the trace")
            return
        self.used.add(k)
        self.comparison.add(k, GATE, i + 1, self.trace.payload(i), produced)

    def status(self, k: int, produced: bytes) -> None:
        s = self.status_seq
        self.status_seq += 1
        if s >= len(self.statuses):
            if k >= self.last_tick:
                self.not_compared += 1
            else:
                self.comparison.add_missing(k, STATUS, None, "produced, not in the trace")
            return
        i = self.statuses[s]
        self.comparison.add(k, STATUS, i + 1, self.trace.payload(i), produced)

    def finish(self) -> None:
        self._pass_missing(1 << 62)
        for s in range(self.status_seq, len(self.statuses)):
            i = self.statuses[s]
            self.comparison.add_missing(int(self.trace.ticks[i]), STATUS, i + 1, "recorded, not produced")


def _feed(trace: Trace, target, tolerances: Tolerances | None, name: str) -> ReplayResult:
    """Feed the firmware inputs to `target` and compare its answers with the recording.

    `target.command(data)` takes a DriveCommand, `target.sample(k, data)` runs tick k and
    returns (GateCommand bytes, DriveStatus bytes or None); `target.slow` is its ticks a
    host period."""
    comparison = Comparison(tolerances or Tolerances())
    order, problems = firmware_inputs(trace, target.slow)
    expected = _Expected(trace, comparison)
    ticks = trace.tick_in_payload
    wall0 = time.perf_counter()
    n = 0
    for can_id, i in order:
        data = trace.payload(i)
        if can_id == COMMAND:
            target.command(data)
            continue
        k = int(ticks[i])
        gate, status = target.sample(k, data)
        n += 1
        expected.gate(k, gate)
        if status is not None:
            expected.status(k, status)
    if not problems:
        expected.finish()
    return ReplayResult(name, comparison, n, problems, expected.not_compared,
                        time.perf_counter() - wall0)


class _SideTarget:
    """A FirmwareSide in this process as a replay target."""

    def __init__(self, side: FirmwareSide):
        self.side = side
        self.slow = side.slow

    def command(self, data: bytes) -> None:
        self.side.drive_command(data)

    def sample(self, k: int, data: bytes):
        _, status_sent = self.side.plant_sample(np.frombuffer(data, dtype=np.uint8))
        return self.side.gate_buf.tobytes(), self.side.status_buf.tobytes() if status_sent else None


def firmware_side(scenario) -> FirmwareSide:
    cfg = scenario.section("firmware")
    try:
        firmware = firmware_for(cfg["name"])
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    return FirmwareSide(firmware, cfg, scenario.board_config)


def check_firmware(trace: Trace, scenario, tolerances: Tolerances | None = None) -> ReplayResult:
    """Replay the recorded inputs through the scenario's firmware; compare its outputs."""
    return _feed(trace, _SideTarget(firmware_side(scenario)), tolerances, "firmware")


# --- the plant ------------------------------------------------------------------------

def check_plant(trace: Trace, scenario, tolerances: Tolerances | None = None) -> ReplayResult:
    """Run the scenario's plant under the recorded GateCommands; compare its PlantSamples."""
    comparison = Comparison(tolerances or Tolerances())
    ok = _right_length(trace)
    ticks = trace.tick_in_payload
    samples: dict[int, int] = {}
    gates: dict[int, int] = {}
    for i in np.nonzero(ok & (trace.can_id == SAMPLE))[0]:
        samples.setdefault(int(ticks[i]), int(i))
    for i in np.nonzero(ok & (trace.can_id == GATE))[0]:
        gates.setdefault(int(ticks[i]), int(i))
    if not samples:
        raise TraceError(f"{trace.path.name}: no PlantSample frame to compare the plant with")
    first, last = min(samples), max(samples)
    if first != 0:
        raise TraceError(f"{trace.path.name}: --check plant needs the trace from tick 0 (the "
                         f"plant's state), it starts at tick {first}")
    plant = PlantSide(scenario)
    problems = []
    wall0 = time.perf_counter()
    for k in range(last + 1):
        produced = plant.sample().tobytes()
        i = samples.get(k)
        if i is None:
            comparison.add_missing(k, SAMPLE, None, "produced, not in the trace")
        else:
            comparison.add(k, SAMPLE, i + 1, trace.payload(i), produced)
        if k == last:
            break
        plant.advance()
        g = gates.get(k)
        if g is None:
            problems.append(Problem("gap", None, f"GateCommand({k}) missing from the trace: the plant "
                                                 f"kept the gates of tick {k - 1}", tick=k))
            continue
        plant.latch(trace.payload(g))
    return ReplayResult("plant", comparison, last + 1, problems, 0, time.perf_counter() - wall0)


# --- a firmware node on a bus ---------------------------------------------------------

class _BusTarget:
    """A firmware node on a bus as a replay target, lock-step: one tick at a time."""

    def __init__(self, bus: can.BusABC, node, timeout: float, slow: int):
        self.bus = bus
        self.node = node
        self.timeout = timeout
        self.slow = slow

    def command(self, data: bytes) -> None:
        self.bus.send(frames.message(COMMAND, data))

    def sample(self, k: int, data: bytes):
        self.bus.send(frames.message(SAMPLE, data))
        gate = status = None
        want_status = rules.is_slow_tick(k, self.slow)
        deadline = time.perf_counter() + self.timeout
        while gate is None or (want_status and status is None):
            msg = self.bus.recv(0.2)
            if msg is None:
                cause = self.node.died()
                if cause:
                    raise NodeError(f"the firmware node died at tick {k}: {cause}")
                if time.perf_counter() > deadline:
                    raise NodeError(f"the firmware node did not answer PlantSample({k}) within "
                                    f"{self.timeout:g} s")
                continue
            if msg.arbitration_id == GATE and rules.tick_of(msg.data) == k:
                gate = bytes(msg.data)
            elif msg.arbitration_id == STATUS and gate is not None:
                status = bytes(msg.data)
        return gate, status


def check_firmware_node(trace: Trace, scenario, tolerances: Tolerances | None = None, *,
                        bus: str = "local", timeout: float = 10.0) -> ReplayResult:
    """check_firmware against a separate `hil firmware` process on `bus` (lock-step)."""
    from hil.bus.transport import open_bus, resolve_bus_spec
    from hil.run import (READY_TIMEOUT, _await_ready, _Node, adopt_processes, launch_processes,
                         node_args, take_processes)

    if scenario.path is None:
        raise ScenarioError("closed-loop replay needs a scenario file or name for the node: give --scenario")
    concrete, _ = resolve_bus_spec(bus)
    if concrete.transport == "virtual":
        raise ScenarioError("--bus virtual is in-process only: the firmware node is another process "
                            "(use local:NAME or socketcan:IFACE)")
    spec = str(concrete)
    order, _ = firmware_inputs(trace, scenario.slow_divisor)
    n_ticks = sum(1 for can_id, _ in order if can_id == SAMPLE)
    node = _Node("firmware")
    with tempfile.TemporaryDirectory(prefix="hil-replay-") as parts:
        the_bus, _ = open_bus(spec)
        launch = None
        try:
            launch = launch_processes(scenario, {node: node_args("firmware", scenario, spec, Path(parts),
                                                                 n_ticks, False)})
            adopt_processes(launch, [node])
            _await_ready(node, READY_TIMEOUT)
            result = _feed(trace, _BusTarget(the_bus, node, timeout, scenario.slow_divisor), tolerances, "firmware node")
            try:
                node.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                pass
        finally:
            take_processes(launch, [node])
            node.stop()
            the_bus.shutdown()
    return result
