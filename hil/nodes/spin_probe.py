"""Compiled probes of the machine itself, for `hil bench`: its scheduling jitter and its
speed at the moment, in code that does not change with hil's.

`stalls(duration_ns, out)` (bench_jitter) spins on CLOCK_MONOTONIC for `duration_ns` and
records each gap between two consecutive reads longer than GAP_NS (20 us) as (offset from
the start, gap) [ns]: the moments the process did not run. Returns how many it recorded
(at most len(out)).

`reference_steps(n)` (bench_reference) takes n fixed RK4 steps of a damped oscillator
(float64 multiply-add chains and a division a stage, as the plant's): its time per step
tells how fast this CPU is running just then. A shared virtual machine has slow spells,
seconds long, in which everything runs up to twice as slowly (measured here: the same
code at 280x and at 180x minutes apart); the reference measured beside the figures shows
whether they were taken in one.
"""
import numpy as np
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


@njit(cache=True, nogil=True)
def _oscillator(x, v, w2, c):
    """(dx/dt, dv/dt) of x'' = -w2 x - c v / (1 + x^2)."""
    return v, -w2 * x - c * v / (1.0 + x * x)


@njit(cache=True, nogil=True)
def reference_steps(n):
    """n RK4 steps of 10 us of `_oscillator` from (1, 0); returns x (keeps the work live)."""
    x, v = 1.0, 0.0
    h = 1e-5
    w2, c = (2.0 * np.pi * 50.0) ** 2, 3.0
    for _ in range(n):
        k1x, k1v = _oscillator(x, v, w2, c)
        k2x, k2v = _oscillator(x + 0.5 * h * k1x, v + 0.5 * h * k1v, w2, c)
        k3x, k3v = _oscillator(x + 0.5 * h * k2x, v + 0.5 * h * k2v, w2, c)
        k4x, k4v = _oscillator(x + h * k3x, v + h * k3v, w2, c)
        x += h / 6.0 * (k1x + 2.0 * (k2x + k3x) + k4x)
        v += h / 6.0 * (k1v + 2.0 * (k2v + k3v) + k4v)
    return x
