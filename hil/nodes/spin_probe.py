"""A compiled probe of the machine's scheduling jitter, and the real-time floor it sets,
for `hil bench` (bench_jitter).

`stalls(start_ns, duration_ns, out)` waits for CLOCK_MONOTONIC to reach `start_ns`, spins
on it for `duration_ns` and records each gap between two consecutive reads longer than
GAP_NS (20 us) as (offset from start_ns, gap) [ns]: the moments the process did not run.
Returns how many it recorded (at most len(out)). Two threads given the same start, one
pinned to each core, record the two cores' stalls on one time base.

`missed_floor(gaps, counts, duration_ns, period_ns, chain)` replays those stalls under a
paced loop whose work costs nothing: tick k becomes due at k period and runs the stages
of `chain` (the core of each, in order: (0, 1, 0) is a PlantSample from the plant's core
to the firmware's and the GateCommand back), each as soon as its core runs; a tick misses
when its last stage ends after (k + 1) period. No program with that structure can miss
fewer deadlines on this machine in that window: it is the floor under `--realtime`.
"""
import numpy as np
from numba import njit

from hil.bus.native import clock_ns

GAP_NS = 20_000  # [ns] what counts as a stall (hil.bench.JITTER_GAP_NS)


@njit(cache=True, nogil=True)
def stalls(start_ns, duration_ns, out):
    while clock_ns() < start_ns:
        pass
    last = clock_ns()
    n = 0
    while True:
        now = clock_ns()
        if now - last > GAP_NS and n < out.shape[0]:
            out[n, 0] = last - start_ns
            out[n, 1] = now - last
            n += 1
        last = now
        if now - start_ns > duration_ns:
            return n


@njit(cache=True, nogil=True)
def _runs_at(gaps, first, n, t):
    """The first moment >= t [ns] outside every gap of one core (gaps[first:n] sorted)."""
    for i in range(first, n):
        start = gaps[i, 0]
        if start > t:
            break
        end = start + gaps[i, 1]
        if end > t:
            t = end
    return t


@njit(cache=True, nogil=True)
def missed_floor(gaps, counts, duration_ns, period_ns, chain):
    """Deadlines of a zero-cost paced loop missed in [0, duration_ns): (missed, ticks).

    gaps int64 (cores, n, 2) from `stalls`, counts int64 (cores,); chain: the core of each
    stage of a tick, in order."""
    cores = gaps.shape[0]
    first = np.zeros(cores, dtype=np.int64)  # per core: the first gap that may still matter
    ticks = duration_ns // period_ns
    missed = 0
    for k in range(ticks):
        due = k * period_ns
        for c in range(cores):
            while first[c] < counts[c] and gaps[c, first[c], 0] + gaps[c, first[c], 1] <= due:
                first[c] += 1
        t = due
        for c in chain:
            t = _runs_at(gaps[c], first[c], counts[c], t)
        if t > due + period_ns:
            missed += 1
    return missed, ticks
