"""A compiled probe of the machine's scheduling jitter, for `hil bench` (bench_jitter).

`stalls(duration_ns, out)` spins on CLOCK_MONOTONIC for `duration_ns` and records each gap
between two consecutive reads longer than `out`'s caller's threshold (JITTER_GAP_NS of
hil.bench, 20 us) as (offset from the start, gap) [ns]: the moments the process did not
run. Returns how many it recorded (at most len(out)).
"""
from numba import njit

from hil.bus.native import clock_ns

GAP_NS = 20_000  # [ns] what counts as a stall (hil.bench.JITTER_GAP_NS)


@njit(cache=True, nogil=True)
def stalls(duration_ns, out):
    t0 = clock_ns()
    last = t0
    n = 0
    while True:
        now = clock_ns()
        if now - last > GAP_NS and n < out.shape[0]:
            out[n, 0] = last - t0
            out[n, 1] = now - last
            n += 1
        last = now
        if now - t0 > duration_ns:
            return n
