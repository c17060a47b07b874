"""ISR timing (hil/): statistics of a run's timing record, the real-time overrun policy,
and the measurement of one ISR over input vectors that the pytest plugin is built on.

In a run: `isr_statistics` turns the fixed-size record (count, sum, min, max, worst tick,
overruns, cold calls, histogram; firmware.scheduler) of each ISR into the figures of
report.json: calls, min, mean, p50, p99, p99.9, max, the tick of the worst call, the
histogram, the budget, overruns, the load as a share of the period, and target-time
estimates from the scenario's host-to-target scale. The run's first calls of each ISR are
cold (firmware.scheduler.COLD_CALLS): `calls` and the histogram count them, `cold_calls`,
`cold_ns` and `cold_max_ns` give them, and every other figure (min to max, worst tick,
overruns, load, percentiles) is of the calls after them, so an overrun is a call of a
warm ISR that took longer than its budget. `clock_overhead_ns` measures what one measurement itself
costs (the `--realtime` overrun policy is hil.overrun's); `summary_lines` prints the
figures for `hil run`, with each ISR's cycles on the scenario's target (`cycles_line`,
the figures of hil.cycles.run).

In a test (hil.pytest_plugin): `IsrVectors` are the register values an ISR is called
with, synthetic or recorded from a trace or an in-process run (`vectors_from_trace`,
`vectors_from_run`: every call's inputs and the state it found); `measure_isr` times each
call in a numba loop (two firmware.clock.monotonic_ns reads around the call, the
registers written outside the timed window) and gives an `IsrMeasurement` with
percentiles, the input that took longest and `check_budget`; `check_purity` runs
firmware.purity's checks plus one for object-mode calls.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numba
import numpy as np
from numba import njit

from firmware import board
from firmware.clock import calibrate, monotonic_ns
from firmware.scheduler import (COLD_CALLS, N_BINS, T_BUDGET, T_COUNT, T_HIST, T_MAX, T_MIN,
                                T_OVERRUNS, T_SUM, T_WORST_TICK, bin_lower_ns, bin_of,
                                cold_durations, due, new_timing)

PERCENTILES = (50.0, 99.0, 99.9)


def percentile_ns(hist: np.ndarray, q: float) -> float:
    """The q-th percentile [ns] of a timing histogram (lower edge of the bin reaching q)."""
    total = int(hist.sum())
    if total == 0:
        return float("nan")
    rank = max(1, int(np.ceil(q / 100.0 * total)))
    b = int(np.searchsorted(np.cumsum(hist), rank))
    return bin_lower_ns(min(b, N_BINS - 1))


def isr_statistics(timing: np.ndarray, specs, host_to_target: float = 1.0,
                   rechecked: list | None = None) -> list[dict]:
    """One dict per ISR (figures in ns unless named otherwise).

    `rechecked`: hil.overrun_check.recheck's findings, one per ISR (None: not re-run);
    without them `overruns` is every call over budget. A record without columns (a run
    that failed before the firmware saved it) gives each ISR zero calls and NaN figures."""
    if timing.ndim != 2 or timing.shape[1] < T_HIST + N_BINS:
        timing = new_timing([round(s.budget * 1e9) for s in specs])
    out = []
    for i, (row, spec) in enumerate(zip(timing, specs)):
        check = rechecked[i] if rechecked is not None else None
        count = int(row[T_COUNT])
        hist = row[T_HIST:T_HIST + N_BINS]
        cold = cold_durations(row)
        warm = count - len(cold)  # the calls after the cold ones: every figure but the count
        warm_hist = hist.copy()
        for ns in cold:
            warm_hist[bin_of(ns)] -= 1
        mean = row[T_SUM] / warm if warm else float("nan")
        nonzero = np.nonzero(hist)[0]
        stats = {
            "name": spec.name,
            "arithmetic": spec.arithmetic,
            "period_ns": spec.period * 1e9,
            "budget_ns": float(row[T_BUDGET]),
            "calls": count,
            "cold_calls": len(cold),
            "cold_ns": [float(ns) for ns in cold],
            "cold_max_ns": float(cold.max()) if len(cold) else float("nan"),
            "min_ns": float(row[T_MIN]) if warm else float("nan"),
            "mean_ns": float(mean),
            "max_ns": float(row[T_MAX]) if warm else float("nan"),
            "worst_tick": int(row[T_WORST_TICK]) if warm else -1,
            # calls over budget; with `rechecked` (hil.overrun_check), those whose re-run
            # fits the budget are `interrupted` (the host's) and out of `overruns`
            "over_budget": int(row[T_OVERRUNS]),
            "overruns": int(row[T_OVERRUNS]) if check is None else check["overruns"],
            "interrupted": None if check is None else check["interrupted"],
            "reruns": None if check is None else {"ticks": check["rerun_ticks"],
                                                  "fastest_ns": check["rerun_ns"]},
            "load": float(mean / (spec.period * 1e9)) if warm else float("nan"),
            "histogram": {"bin_lower_ns": [bin_lower_ns(int(b)) for b in nonzero],
                          "counts": [int(hist[b]) for b in nonzero]},
        }
        for q in PERCENTILES:
            stats[f"p{q:g}_ns".replace(".", "_")] = percentile_ns(warm_hist, q)
        stats["target"] = {
            "host_to_target": host_to_target,
            "mean_ns": stats["mean_ns"] * host_to_target,
            "p99_9_ns": stats["p99_9_ns"] * host_to_target,
            "max_ns": stats["max_ns"] * host_to_target,
            "load": stats["load"] * host_to_target,
            "fits_period": bool(stats["max_ns"] * host_to_target <= spec.period * 1e9),
        }
        out.append(stats)
    return out


@njit(cache=True)
def _back_to_back(n):
    best = np.int64(1) << 62
    total = np.int64(0)
    for _ in range(n):
        a = monotonic_ns()
        b = monotonic_ns()
        total += b - a
        if b - a < best:
            best = b - a
    return total / n, best


def clock_overhead_ns(n: int = 20000) -> dict:
    """What one measurement adds to a call's figure: two back-to-back clock reads [ns]."""
    calibrate()
    mean, best = _back_to_back(n)
    return {"mean_ns": float(mean), "min_ns": float(best)}


# ---------------------------------------------------------------- run-time overrun policy


def summary_lines(isr_timing: dict) -> list[str]:
    """The per-ISR lines of `hil run`'s summary, from report.json's isr_timing."""
    lines = []
    for s in isr_timing["isrs"]:
        if not s["calls"]:
            lines.append(f"  ISR {s['name']:<20} no calls")
            continue
        us = {k: s[k] / 1e3 for k in ("min_ns", "mean_ns", "p50_ns", "p99_ns", "p99_9_ns", "max_ns",
                                      "budget_ns")}
        cold = s.get("cold_ns") or []
        lines.append(
            f"  ISR {s['name']:<20} calls {s['calls']:>7}  min {us['min_ns']:.2f}  mean {us['mean_ns']:.2f}"
            f"  p50 {us['p50_ns']:.2f}  p99 {us['p99_ns']:.2f}  p99.9 {us['p99_9_ns']:.2f}"
            f"  max {us['max_ns']:.1f} us (tick {s['worst_tick']})  budget {us['budget_ns']:.0f} us"
            f"  overruns {s['overruns']}{interrupted_note(s)}  load {100 * s['load']:.2f} %"
            + (f"  target x{s['target']['host_to_target']:g}: p99.9 "
               f"{s['target']['p99_9_ns'] / 1e3:.2f} us" if s["target"]["host_to_target"] != 1 else "")
            + (f"  (first {len(cold)} calls cold: {', '.join(f'{ns / 1e3:.1f}' for ns in cold)} us, "
               f"not in the figures)" if cold else ""))
        if s.get("cycles"):
            lines.append(cycles_line(s["name"], s["cycles"]))
    overhead = isr_timing.get("measurement_overhead")
    if overhead:
        lines.append(f"  (each figure includes the clock's own cost: {overhead['mean_ns']:.0f} ns mean, "
                     f"{overhead['min_ns']:.0f} ns min)")
    return lines


def interrupted_note(s: dict) -> str:
    """' (and 3 calls over budget that the host interrupted: ...)' for a summary line."""
    n = s.get("interrupted")
    if not n:
        return ""
    slowest = max(ns for ns in s["reruns"]["fastest_ns"] if ns <= s["budget_ns"])
    calls = "call" if n == 1 else "calls"
    return (f" (and {n} {calls} over budget that the host interrupted: re-run, "
            f"{'it takes' if n == 1 else 'each takes'} at most {slowest / 1e3:.2f} us)")


def cycles_line(name: str, c: dict) -> str:
    """One line of `hil run`'s summary for an ISR's cycles on the target."""
    if c.get("error"):
        return f"  ISR {name:<20} on {c['target']}: {c['error']}"
    ns = c["cycle_ns"]
    if c["bound"] is not None and not c["bound_unavailable"]:
        bound = f"bound {c['bound']:.0f} ({c['bound_ns'] / 1e3:.2f} us)"
        loads = f"load mean {100 * c['load']:.2f} %, bound {100 * c['bound_load']:.1f} %"
    else:
        bound = f"no bound ({c['bound_unavailable']})"
        loads = f"load mean {100 * c['load']:.2f} %"
    return (f"  ISR {name:<20} on {c['target']} ({ns:g} ns): cycles min {c['min']:.0f}  mean {c['mean']:.1f}  "
            f"max {c['max']:.0f} ({c['max_ns'] / 1e3:.2f} us), {bound}; {loads}")


# ---------------------------------------------------------------- measuring one ISR


@njit(nogil=True)  # not cache=True: a dispatcher-typed argument never hits numba's disk cache
def _time_calls(isr, vectors, states, outs, inputs, state, params, outputs, durations):
    """Call `isr` once per input vector, timing each call with two clock reads [ns].

    Before each call (outside the timed window) the vector is written into the input
    registers and, when `states` holds one row per vector, the recorded state and outputs
    too (a call replayed exactly as it happened in a run); with empty `states` the state
    evolves from call to call (a synthetic sequence)."""
    restore = states.shape[0] == vectors.shape[0]
    for j in range(vectors.shape[0]):
        inputs[0] = vectors[j]
        if restore:
            state[0] = states[j]
            outputs[0] = outs[j]
        t0 = monotonic_ns()
        isr(inputs, state, params, outputs)
        t1 = monotonic_ns()
        durations[j] = t1 - t0


# ---------------------------------------------------------------- input vectors


@dataclass
class IsrVectors:
    """The register values one ISR is called with, one row per call, in order.

    `inputs` are INPUTS_DTYPE records (firmware.board); `states` and `outputs` the
    firmware's state and output records just before each call (empty for a synthetic
    sequence, whose state evolves from call to call); `ticks` the tick of each call."""

    inputs: np.ndarray
    ticks: np.ndarray
    states: np.ndarray | None = None
    outputs: np.ndarray | None = None
    source: str = "synthetic"

    def __post_init__(self):
        if not isinstance(self.inputs, np.ndarray) or self.inputs.dtype != board.INPUTS_DTYPE:
            raise ValueError("ISR input vectors must be a numpy array of firmware.board.INPUTS_DTYPE "
                             f"records, got {getattr(self.inputs, 'dtype', type(self.inputs).__name__)}")
        if self.inputs.ndim != 1 or len(self.inputs) == 0:
            raise ValueError(f"ISR input vectors: need a non-empty 1-d array, got shape {self.inputs.shape}")
        self.ticks = np.asarray(self.ticks, dtype=np.int64)
        if self.ticks.shape != self.inputs.shape:
            raise ValueError(f"ISR input vectors: {len(self.ticks)} ticks for {len(self.inputs)} vectors")
        for what in ("states", "outputs"):
            rows = getattr(self, what)
            if rows is not None and len(rows) != len(self.inputs):
                raise ValueError(f"ISR input vectors: {len(rows)} {what} for {len(self.inputs)} vectors")

    def __len__(self) -> int:
        return len(self.inputs)

    @classmethod
    def synthetic(cls, inputs) -> "IsrVectors":
        """Vectors a test made up: records, or a dict of INPUTS_DTYPE field -> array."""
        if isinstance(inputs, dict):
            n = max(len(np.atleast_1d(v)) for v in inputs.values())
            records = np.zeros(n, dtype=board.INPUTS_DTYPE)
            for name, values in inputs.items():
                if name not in board.INPUTS_DTYPE.names:
                    raise ValueError(f"ISR input vectors: unknown input register {name!r} "
                                     f"(known: {', '.join(board.INPUTS_DTYPE.names)})")
                records[name] = values
            if "tick" not in inputs:
                records["tick"] = np.arange(n)
            inputs = records
        inputs = np.atleast_1d(inputs)
        ticks = inputs["tick"] if isinstance(inputs, np.ndarray) and inputs.dtype.names else []
        return cls(inputs=inputs, ticks=ticks)

    def between(self, first_tick: int, last_tick: int) -> "IsrVectors":
        """The calls of ticks first_tick..last_tick (say, around a commutation)."""
        sel = (self.ticks >= first_tick) & (self.ticks <= last_tick)
        if not sel.any():
            raise ValueError(f"ISR input vectors: no call between ticks {first_tick} and {last_tick} "
                             f"(recorded: {self.ticks[0]}..{self.ticks[-1]})")
        pick = (lambda a: None if a is None else a[sel])
        return IsrVectors(self.inputs[sel], self.ticks[sel], pick(self.states), pick(self.outputs),
                          f"{self.source}, ticks {first_tick}..{last_tick}")

    def describe(self, i: int) -> str:
        """One call's input registers, readable: 'tick 123: adc=[2048 ...] enc_count=17 ...'."""
        rec = self.inputs[i]
        fields = " ".join(f"{name}={rec[name]}" for name in board.INPUTS_DTYPE.names if name != "tick")
        return f"tick {int(self.ticks[i])}: {' '.join(fields.split())}"


class _RecordingTick:
    """A firmware tick that also records (inputs, state, outputs) just before each ISR call.

    It replays the tick's ISRs in order on copies (the fast one every call, the slow ones
    when their down-counters fire, firmware.scheduler.due, at their divisors of the run's
    `tick` [s]), snapshotting before each, then runs the real tick on the real memory, so
    the run itself is unchanged."""

    def __init__(self, firmware, real_tick, tick: float):
        self.firmware = firmware
        self.real_tick = real_tick
        self.divisors = firmware.divisors_for(tick)
        self.counters = np.zeros(len(firmware.isrs), dtype=np.int64)
        self.rows = [([], [], [], []) for _ in firmware.isrs]  # inputs, states, outputs, ticks

    def __call__(self, inputs, state, params, outputs, counters, timing, probe):
        k = int(inputs[0]["tick"])
        shadow_in, shadow_state, shadow_out = inputs.copy(), state.copy(), outputs.copy()
        for i, (spec, divisor) in enumerate(zip(self.firmware.isrs, self.divisors)):
            if not due(self.counters, i, divisor):  # every call in order (down-counters)
                continue
            ins, sts, outs, ticks = self.rows[i]
            ins.append(shadow_in[0].copy())
            sts.append(shadow_state[0].copy())
            outs.append(shadow_out[0].copy())
            ticks.append(k)
            spec.dispatcher(shadow_in, shadow_state, params, shadow_out)
        self.real_tick(inputs, state, params, outputs, counters, timing, probe)

    def vectors(self, source: str) -> dict[str, IsrVectors]:
        fw = self.firmware
        out = {}
        for spec, (ins, sts, outs, ticks) in zip(fw.isrs, self.rows):
            if not ticks:
                continue
            out[spec.name] = IsrVectors(np.array(ins, dtype=board.INPUTS_DTYPE), np.array(ticks),
                                        np.array(sts, dtype=fw.state_dtype),
                                        np.array(outs, dtype=board.OUTPUTS_DTYPE), source)
        return out


def vectors_from_frames(scenario, frames_in_order, source: str = "frames") -> dict[str, IsrVectors]:
    """Every ISR call of `scenario`'s firmware fed with these frames, recorded per ISR.

    `frames_in_order`: (can_id, payload) pairs in canonical order (a trace, a FrameLog).
    DriveCommands and PlantSamples go through the same FirmwareSide as in a run, so each
    call sees what it saw then: its input registers and the state the earlier calls left."""
    from hil.drives import firmware_for
    from hil.nodes.firmware_side import FirmwareSide
    from hil.wire import frames

    cfg = scenario.section("firmware")
    firmware = firmware_for(cfg["name"])
    side = FirmwareSide(firmware, cfg, scenario.board_config)
    recorder = _RecordingTick(firmware, side._tick, scenario.tick)
    side._tick = recorder
    samples = 0
    for can_id, payload in frames_in_order:
        if can_id == frames.DRIVE_COMMAND_ID:
            side.drive_command(payload)
        elif can_id == frames.PLANT_SAMPLE_ID:
            side.plant_sample(payload)
            samples += 1
    if samples == 0:
        raise ValueError(f"{source}: no PlantSample frame (ID 0x{frames.PLANT_SAMPLE_ID:03X}) to take ISR inputs from")
    return recorder.vectors(source)


def vectors_from_trace(path, scenario) -> dict[str, IsrVectors]:
    """ISR input vectors from a recorded trace (.log, .blf, ...) of a run of `scenario`."""
    from hil.wire.trace import read_trace

    messages = read_trace(path)
    return vectors_from_frames(scenario, ((m.arbitration_id, bytes(m.data)) for m in messages),
                               source=f"trace {path}")


def vectors_from_run(scenario, ticks: int | None = None) -> dict[str, IsrVectors]:
    """ISR input vectors from a fresh in-process run of `scenario` (its first `ticks` ticks)."""
    from hil.nodes.inprocess import run

    result = run(scenario, ticks=ticks)
    pairs = ((can_id, payload) for _, can_id, payload in result.frames.rows())
    return vectors_from_frames(scenario, pairs, source=f"run of {scenario.name}, {result.ticks} ticks")


# ---------------------------------------------------------------- measurement and budget


@dataclass
class IsrMeasurement:
    """Per-call host execution times of one ISR over input vectors, repeated."""

    name: str
    period_ns: float
    budget_ns: float            # the declared (host) budget
    durations_ns: np.ndarray    # int64[repeats, n_vectors]
    vectors: IsrVectors
    host_to_target: float = 1.0
    clock_overhead_ns: float = 0.0
    method: str = ("numba loop, firmware.clock.monotonic_ns read before and after each call; "
                   "the figures include one clock read (clock_overhead_ns), not subtracted")

    @property
    def calls(self) -> int:
        return int(self.durations_ns.size)

    def percentile_ns(self, q: float) -> float:
        """The q-th percentile of every timed call [ns, host]."""
        return float(np.percentile(self.durations_ns, q, method="higher"))

    @property
    def worst_index(self) -> int:
        """The vector whose median over the repeats is longest: the input that takes longest
        (a median, so that one preemption of the test process does not pick it)."""
        return int(np.argmax(np.median(self.durations_ns, axis=0)))

    def statistics(self) -> dict:
        d = self.durations_ns
        worst = self.worst_index
        stats = {
            "name": self.name, "source": self.vectors.source, "vectors": len(self.vectors),
            "calls": self.calls, "repeats": int(d.shape[0]),
            "min_ns": float(d.min()), "mean_ns": float(d.mean()),
            "p50_ns": self.percentile_ns(50), "p99_ns": self.percentile_ns(99),
            "p99_9_ns": self.percentile_ns(99.9), "max_ns": float(d.max()),
            "period_ns": self.period_ns, "budget_ns": self.budget_ns,
            "load": float(d.mean() / self.period_ns),
            "worst_tick": int(self.vectors.ticks[worst]),
            "worst_median_ns": float(np.median(d[:, worst])),
            "host_to_target": self.host_to_target,
            "clock_overhead_ns": self.clock_overhead_ns, "method": self.method,
        }
        return stats

    def report(self) -> str:
        """Several lines: the figures and the input that took longest."""
        s = self.statistics()
        us = lambda v: f"{v / 1e3:.3f}"  # noqa: E731
        lines = [
            f"ISR {self.name}: {s['calls']} calls ({s['vectors']} vectors x {s['repeats']} repeats) "
            f"from {s['source']}",
            f"  host time [us]: min {us(s['min_ns'])}  mean {us(s['mean_ns'])}  p50 {us(s['p50_ns'])}"
            f"  p99 {us(s['p99_ns'])}  p99.9 {us(s['p99_9_ns'])}  max {us(s['max_ns'])}",
            f"  period {us(self.period_ns)} us, declared budget {us(self.budget_ns)} us, "
            f"load {100 * s['load']:.3f} % of the period",
        ]
        if self.host_to_target != 1.0:
            lines.append(f"  target time (host x {self.host_to_target:g}): p99 "
                         f"{us(s['p99_ns'] * self.host_to_target)} us, max {us(s['max_ns'] * self.host_to_target)} us")
        lines.append(f"  longest input (median {us(s['worst_median_ns'])} us): "
                     f"{self.vectors.describe(self.worst_index)}")
        lines.append(f"  measured by {self.method}; clock read {self.clock_overhead_ns:.0f} ns")
        return "\n".join(lines)

    def check_budget(self, budget: float | None = None, percentile: float = 99.0,
                     in_target_time: bool = False) -> float:
        """AssertionError with the figures unless the `percentile` fits `budget` [s].

        `budget` defaults to the declared one; with in_target_time=True it is a budget on
        the target (host time x host_to_target). Returns the percentile's figure [ns]."""
        if not 0.0 < percentile <= 100.0:
            raise ValueError(f"budget percentile must be in (0, 100], got {percentile}")
        budget_ns = self.budget_ns if budget is None else float(budget) * 1e9
        if not budget_ns > 0:
            raise ValueError(f"ISR {self.name}: budget must be > 0 s, got {budget_ns / 1e9}")
        scale = self.host_to_target if in_target_time else 1.0
        value = self.percentile_ns(percentile) * scale
        if value > budget_ns:
            where = f"target time (host x {scale:g})" if in_target_time else "host time"
            raise AssertionError(
                f"ISR {self.name} over budget: p{percentile:g} {value / 1e3:.3f} us > budget "
                f"{budget_ns / 1e3:.3f} us ({where})\n{self.report()}")
        return value


def isr_spec_of(isr, period: float | None = None, budget: float | None = None,
                arithmetic: str | None = None):
    """An IsrSpec from a declared ISR (@isr dispatcher or IsrSpec) or a plain @njit function."""
    from firmware.isr import IsrSpec

    spec = getattr(isr, "isr_spec", isr)
    if isinstance(spec, IsrSpec):
        if period is None and budget is None and arithmetic is None:
            return spec
        return IsrSpec(spec.name, float(period or spec.period), float(budget or spec.budget),
                       arithmetic or spec.arithmetic, spec.dispatcher, spec.doc, spec.loop_bound)
    if not (hasattr(isr, "py_func") and hasattr(isr, "overloads")):
        raise ValueError(f"not an ISR: {isr!r} (declare it with firmware.isr.isr, or pass an @njit function "
                         "with period= and budget=)")
    if period is None or budget is None:
        raise ValueError(f"ISR {isr.py_func.__name__!r} is not declared with @isr: pass period= and budget=")
    return IsrSpec(isr.py_func.__qualname__, float(period), float(budget), arithmetic or "float32", isr)


def checked_records(context: str, vectors, state, params, outputs):
    """(vectors as IsrVectors, outputs or fresh ones) for a call of an ISR on `state`,
    `params`, `outputs`; ValueError starting with `context` unless each is a (1,) record."""
    if not isinstance(vectors, IsrVectors):
        vectors = IsrVectors.synthetic(vectors)
    if outputs is None:
        outputs = board.new_outputs()
    for what, arr in (("state", state), ("params", params), ("outputs", outputs)):
        if not isinstance(arr, np.ndarray) or arr.dtype.names is None or arr.shape != (1,):
            raise ValueError(f"{context}: {what} must be a (1,) numpy record array")
    return vectors, outputs


def measure_isr(isr, vectors, state, params, outputs=None, *, repeats: int = 5, warmup: int = 1,
                host_to_target: float = 1.0, period: float | None = None,
                budget: float | None = None) -> IsrMeasurement:
    """Time every call of `isr` over `vectors`, `warmup` unrecorded passes then `repeats`.

    The warm-up passes (unless warmup=0) make at least firmware.scheduler.COLD_CALLS calls,
    so a cold first call is never a figure of the measurement, as in a run's record.

    `isr`: a declared ISR (or IsrSpec; a plain @njit function with period= and budget=).
    `vectors`: IsrVectors, INPUTS_DTYPE records or a dict of input register -> values.
    `state`, `params`, `outputs`: the (1,) records it runs on (outputs default to fresh
    ones); a recorded sequence restores its own state before each call, a synthetic one
    restarts from `state` at each pass. Nothing is allocated per call."""
    calibrate()
    spec = isr_spec_of(isr, period, budget)
    vectors, outputs = checked_records(f"measure {spec.name}", vectors, state, params, outputs)
    if repeats < 1 or warmup < 0:
        raise ValueError(f"measure {spec.name}: need repeats >= 1 and warmup >= 0, got {repeats}, {warmup}")
    if not host_to_target > 0:
        raise ValueError(f"measure {spec.name}: host_to_target must be > 0, got {host_to_target}")
    if warmup:
        warmup = max(warmup, -(-COLD_CALLS // max(len(vectors), 1)))
    inputs = board.new_inputs()
    state_now, outputs_now = state.copy(), outputs.copy()
    if vectors.states is not None:
        if vectors.states.dtype != state.dtype:
            raise ValueError(f"measure {spec.name}: the recorded states are not of this state's dtype")
        states, outs = vectors.states, vectors.outputs
    else:
        states, outs = np.zeros(0, dtype=state.dtype), np.zeros(0, dtype=outputs.dtype)
    durations = np.zeros((repeats + warmup, len(vectors)), dtype=np.int64)
    for r in range(repeats + warmup):
        state_now[:] = state
        outputs_now[:] = outputs
        _time_calls(spec.dispatcher, vectors.inputs, states, outs, inputs, state_now, params,
                    outputs_now, durations[r])
    overhead = clock_overhead_ns(2000)["mean_ns"]
    return IsrMeasurement(spec.name, spec.period * 1e9, spec.budget * 1e9, durations[warmup:].copy(),
                          vectors, float(host_to_target), overhead)


_GIL_CALL = re.compile(r"\b(?:call|invoke)\b.*@(?:numba_gil_ensure|PyGILState_Ensure)\(")


def object_mode_calls(spec, inputs, state, params, outputs) -> list[str]:
    """Calls into the Python interpreter (numba.objmode blocks) in the ISR's compiled code.

    firmware.purity sees an ISR compiled in object mode, but not an `objmode` block inside
    nopython code, which takes the GIL on every call (about 0.7 us here and unbounded under
    load): the block shows as calls to numba_gil_ensure in the IR."""
    from firmware import purity

    signature = tuple(numba.typeof(a) for a in (inputs, state, params, outputs))
    found = []
    for compiled in purity._compiled(spec.dispatcher, signature):
        functions = purity._functions(compiled.ir)
        # the ISR and what it calls, not numba's cpython wrapper (which, for nogil=True,
        # itself releases and retakes the GIL around the call)
        for name in purity._reachable(functions, compiled.root):
            for line in functions[name]:
                if _GIL_CALL.search(line):
                    found.append(f"{purity.short_name(name)}: {line.strip()}")
    return found


def check_purity(spec, state, params, outputs=None) -> None:
    """AssertionError naming the ISR unless it is nopython, allocation-free, pure in its
    arithmetic (firmware.purity.check_isr) and free of object-mode calls.

    `spec`: an IsrSpec (see isr_spec_of) or a declared ISR."""
    from firmware import purity

    spec = isr_spec_of(spec)
    if outputs is None:
        outputs = board.new_outputs()
    inputs = board.new_inputs()
    purity.check_isr(spec, inputs, state, params, outputs)
    calls = object_mode_calls(spec, inputs, state, params, outputs)
    if calls:
        raise AssertionError(
            f"ISR {spec.name!r}: {len(calls)} call(s) into the Python interpreter (numba.objmode) in its "
            f"compiled code; an ISR must not take the GIL\n  first: {calls[0]}")
