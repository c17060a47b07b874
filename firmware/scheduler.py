"""Multirate scheduling and per-call ISR timing, as numba helpers for a firmware's tick.

The fast ISR runs every tick; a slower ISR runs when its down-counter reaches zero (every
`divisor`-th tick, starting at tick 0), after the fast ISR of the same tick, so the fast ISR
reads its results from the next tick on: the latch. Deterministic by construction.

Periods: the tick (the fast ISR's period, the PWM period) is the scenario's; the slow
loops keep `SLOW_LOOP_PERIOD` whatever the tick, so their divisor is `ticks_per(
SLOW_LOOP_PERIOD, tick)`, computed on the host when the firmware's params are built and
read from the params record by the compiled tick (not a compile-time constant).
`DECLARED_TICK` is the period the shipped fast ISRs are declared (registered,
budget-tested) with, and the tick of a scenario that does not set one.

Timing: each call's duration is measured with `firmware.clock.monotonic_ns` and folded
into a fixed-size record per ISR (count, sum, min, max, worst tick, histogram), so memory
does not grow with the run. Histogram bins: 1 ns wide below 4096 ns, then 64 bins per
octave up to about 68 s: percentiles are exact to 1 ns under 4 us and to 1.1 % above.

Cold calls: the first `COLD_CALLS` calls of each ISR in a run find cold instruction and
data caches, untouched pages and untrained branch predictors, and take several times a
warm call (25-40 us against the 20 us budget of the shipped fast ISRs on this machine,
where a warm call takes well under 1 us). They are a fact of the host, not of the
firmware, so they are counted and kept apart: `record_call` counts them (the count stays
one per tick, and the histogram holds every call counted) and writes each one's duration
to its own slot (T_COLD_NS), but not into the sum, min, max, worst tick or overruns, which
describe the calls after them (hil.timing takes them out of the percentiles too). The
record says how many first calls are cold (T_COLD, set by `new_timing`;
`Firmware.new_memory` gives a run's record `COLD_CALLS`, a record built by hand has none
unless asked), so the rule lives here and every runner (the compiled and the Python loops,
in-process and on the bus) follows it through the firmware's own `record_call`: nothing in
a runner changes, and the run's signals and frames are those of a record without cold
calls, bit for bit. Labelling rather than a warm-up run before tick 0: a warm-up would
have to be run by each runner, inside each compiled loop (the loop holds its own copy of
the ISR's machine code), on a scratch copy of the firmware's state and the plant's first
sample, and would still leave the run's own state's pages cold; the label needs none of
that and stays true whatever made the first calls slow. A later slow call (a preemption by
the host's OS, hundreds of us at a random tick, or a real slow path) is an overrun of
the record, and the record keeps the ticks of the first MAX_OVERRUN_TICKS of them
(T_OVERRUN_TICKS), so that a report can re-run those calls and tell the two apart
(hil.overrun_check).
"""
import math

import numpy as np
from numba import njit

from firmware.clock import calibrate, monotonic_ns  # noqa: F401  (monotonic_ns re-exported for tick functions)

SLOW_LOOP_PERIOD = 1e-3  # [s] the slow loops (speed, position) and the host's DriveCommand: 1 kHz
DECLARED_TICK = 100e-6   # [s] the fast ISRs' declared period (10 kHz PWM)
TICK_TOLERANCE = 1e-9    # how far period / tick may be from a whole number of ticks

LINEAR_NS = 4096
BINS_PER_OCTAVE = 64
N_OCTAVES = 24
N_BINS = LINEAR_NS + BINS_PER_OCTAVE * N_OCTAVES

COLD_CALLS = 2      # the first calls of each ISR in a run that are cold (not in min, max, overruns)
MAX_COLD_CALLS = 4  # slots of the record for the cold calls' durations
MAX_OVERRUN_TICKS = 16  # slots of the record for the ticks of the first overruns

# timing record layout, int64[n_isr, TIMING_WIDTH]. T_COUNT and the histogram hold every
# call; T_SUM, T_MIN, T_MAX, T_WORST_TICK and T_OVERRUNS the calls after the cold ones;
# T_COLD the number of first calls that are cold, T_COLD_NS.. their durations in call
# order; T_OVERRUN_TICKS.. the ticks of the first overruns, in call order
T_COUNT, T_SUM, T_MIN, T_MAX, T_WORST_TICK, T_OVERRUNS, T_BUDGET, T_COLD = range(8)
T_COLD_NS = 8
T_OVERRUN_TICKS = T_COLD_NS + MAX_COLD_CALLS
T_HIST = T_OVERRUN_TICKS + MAX_OVERRUN_TICKS
TIMING_WIDTH = T_HIST + N_BINS


def ticks_per(period: float, tick: float) -> int:
    """The whole number of ticks of `tick` [s] in `period` [s]; ValueError naming
    `scenario.tick` if `period` is not a whole number (>= 1) of ticks."""
    n = period / tick
    whole = round(n) if math.isfinite(n) else 0
    if whole < 1 or abs(n - whole) > TICK_TOLERANCE:
        raise ValueError(f"scenario.tick: the {period!r} s loop period is not a whole number "
                         f"of ticks of {tick!r} s")
    return int(whole)


def new_timing(budgets_ns, cold_calls: int = 0) -> np.ndarray:
    """A zeroed timing record for ISRs with the given budgets [ns], whose first
    `cold_calls` calls each are cold (a run's record: COLD_CALLS)."""
    if not 0 <= cold_calls <= MAX_COLD_CALLS:
        raise ValueError(f"cold_calls must be 0 to {MAX_COLD_CALLS}, got {cold_calls!r}")
    calibrate()  # the clock that will fill the record
    timing = np.zeros((len(budgets_ns), TIMING_WIDTH), dtype=np.int64)
    timing[:, T_MIN] = np.iinfo(np.int64).max
    timing[:, T_BUDGET] = np.asarray(budgets_ns, dtype=np.int64)
    timing[:, T_COLD] = cold_calls
    return timing


def cold_durations(row: np.ndarray) -> np.ndarray:
    """The durations [ns] of the cold calls one ISR's record row holds (int64, call order)."""
    return row[T_COLD_NS:T_COLD_NS + min(int(row[T_COLD]), int(row[T_COUNT]))]


def overrun_ticks(row: np.ndarray) -> np.ndarray:
    """The ticks of the first overruns (up to MAX_OVERRUN_TICKS) one ISR's row holds."""
    return row[T_OVERRUN_TICKS:T_OVERRUN_TICKS + min(int(row[T_OVERRUNS]), MAX_OVERRUN_TICKS)]


@njit(cache=True, nogil=True)
def bin_of(ns):
    """Histogram bin of a duration [ns]."""
    if ns < LINEAR_NS:
        return max(ns, 0)
    octave = 0
    v = ns >> 12
    while v > 1:
        v >>= 1
        octave += 1
    if octave >= N_OCTAVES:
        return N_BINS - 1
    base = np.int64(LINEAR_NS) << octave
    frac = ((ns - base) * BINS_PER_OCTAVE) // base
    return LINEAR_NS + octave * BINS_PER_OCTAVE + frac


def bin_lower_ns(b: int) -> float:
    """Lower edge [ns] of histogram bin b (inverse of bin_of)."""
    if b < LINEAR_NS:
        return float(b)
    octave, frac = divmod(b - LINEAR_NS, BINS_PER_OCTAVE)
    base = LINEAR_NS << octave
    return base + frac * base / BINS_PER_OCTAVE


@njit(cache=True, nogil=True)
def record_call(timing, index, ns, tick):
    """Fold one call of ISR `index` that took `ns` at `tick` into the timing record; one of
    its first T_COLD calls goes to its own slot, not into min, max, worst tick, overruns;
    an overrun's tick goes to the next free T_OVERRUN_TICKS slot."""
    row = timing[index]
    row[T_COUNT] += 1
    row[T_HIST + bin_of(ns)] += 1
    if row[T_COUNT] <= row[T_COLD]:
        row[T_COLD_NS + row[T_COUNT] - 1] = ns
        return
    row[T_SUM] += ns
    if ns < row[T_MIN]:
        row[T_MIN] = ns
    if ns > row[T_MAX]:
        row[T_MAX] = ns
        row[T_WORST_TICK] = tick
    if ns > row[T_BUDGET]:
        n = row[T_OVERRUNS]
        if n < MAX_OVERRUN_TICKS:
            row[T_OVERRUN_TICKS + n] = tick
        row[T_OVERRUNS] = n + 1


@njit(cache=True, nogil=True)
def due(counters, index, divisor):
    """Down-counter of slow ISR `index`: True on the ticks it must run (0, divisor, ...)."""
    c = counters[index]
    if c <= 0:
        counters[index] = divisor - 1
        return True
    counters[index] = c - 1
    return False


@njit(cache=True, nogil=True)
def resync(counters, index, divisor, tick):
    """Reload down-counter `index` from the tick number, before `due`: a tick the firmware
    never ran (a lost PlantSample) does not shift the slow ISR off the ticks 0, divisor,
    2 divisor, ... where the host's command is fresh."""
    counters[index] = (divisor - tick % divisor) % divisor
