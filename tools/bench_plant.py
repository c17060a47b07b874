"""Benchmark of the plant kernels: cost per 100 us tick, average and switching models.

Calls each motor's njit `step` in a compiled loop (no Python per tick) under a varying PWM
pattern, and prints the cost per tick in microseconds (best of 5), with the targets
(average <= 0.5 us, switching-resolved <= 2 us). Usage:

    python tools/bench_plant.py [--ticks N]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from numba import njit

from plant import Plant

TARGETS_US = {"average": 0.5, "switching": 2.0}


@njit(_nrt=False)  # as hil.nodes.batch's loop: arrays without reference counting
def _run(step, x, p, gates, ts, y):
    n = gates.shape[0]
    for k in range(n):
        step(x, p, gates[k], k * ts, ts, y)
    return x[0]


def _gates(pattern: str, n: int, counts: int = 5000) -> np.ndarray:
    """PWM gate commands (int32 (n, 4)).

    "wave": a 50 Hz three-phase duty wave 0.5 +- 0.3 on every phase. For the SRM this is
    the worst case: every phase current falls to zero under -Vdc in most periods, so each
    tick has up to three diode events (root finds).
    "srm_drive": what an SRM speed loop does: one phase chopping (duty 0.6 to 0.8) for
    5 ms in turn, the other two switched off at zero current (blocked, no events).
    """
    k = np.arange(n)
    gates = np.zeros((n, 4), np.int32)
    gates[:, 3] = 1
    if pattern == "wave":
        ang = 2 * np.pi * 50.0 * k * 100e-6
        duty = 0.5 + 0.3 * np.cos(ang[:, None] - np.arange(3) * 2 * np.pi / 3)
        gates[:, :3] = np.round(duty * counts)
        return gates
    active = (k // 50) % 3
    duty = 0.7 + 0.1 * np.sin(2 * np.pi * k / 37.0)
    gates[k, active] = np.round(duty * counts)
    return gates


def bench(motor: str, model: str, ticks: int, pattern: str = "wave", repeats: int = 5) -> float:
    """Best-of-`repeats` cost per tick [us]."""
    plant = Plant({"kind": motor}, converter={"model": model})
    gates = _gates(pattern, ticks)
    _run(plant.kernel_step, plant.x.copy(), plant.p, gates[:10], plant.tick, plant.y)  # compile
    best = np.inf
    for _ in range(repeats):
        x = plant.x.copy()
        t0 = time.perf_counter()
        _run(plant.kernel_step, x, plant.p, gates, plant.tick, plant.y)
        best = min(best, time.perf_counter() - t0)
    return best / ticks * 1e6


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=20000)
    args = parser.parse_args(argv)
    ok = True
    print(f"{'motor':6} {'model':10} {'pattern':10} {'us/tick':>8} {'target':>7}")
    cases = [("srm", "srm_drive"), ("srm", "wave"), ("synrm", "wave")]
    for motor, pattern in cases:
        for model in ("average", "switching"):
            us = bench(motor, model, args.ticks, pattern)
            good = us <= TARGETS_US[model]
            ok &= good
            print(f"{motor:6} {model:10} {pattern:10} {us:8.3f} {TARGETS_US[model]:7.1f} "
                  f"{'ok' if good else 'OVER'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
