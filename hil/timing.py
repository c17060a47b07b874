"""ISR timing statistics from the firmware's timing record (see firmware.scheduler).

`isr_statistics` turns the fixed-size record (count, sum, min, max, worst tick, overruns,
histogram) of each ISR into the figures of report.json: calls, min, mean, p50, p99,
p99.9, max, the tick of the worst call, the histogram, the budget, overruns, the load as
a share of the period, and target-time estimates from the scenario's host-to-target
scale. `clock_overhead_ns` measures what one measurement itself costs.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from firmware.clock import monotonic_ns
from firmware.scheduler import (N_BINS, T_BUDGET, T_COUNT, T_HIST, T_MAX, T_MIN,
                                T_OVERRUNS, T_SUM, T_WORST_TICK, bin_lower_ns)

PERCENTILES = (50.0, 99.0, 99.9)


def percentile_ns(hist: np.ndarray, q: float) -> float:
    """The q-th percentile [ns] of a timing histogram (lower edge of the bin reaching q)."""
    total = int(hist.sum())
    if total == 0:
        return float("nan")
    rank = max(1, int(np.ceil(q / 100.0 * total)))
    b = int(np.searchsorted(np.cumsum(hist), rank))
    return bin_lower_ns(min(b, N_BINS - 1))


def isr_statistics(timing: np.ndarray, specs, host_to_target: float = 1.0) -> list[dict]:
    """One dict per ISR (figures in ns unless named otherwise)."""
    out = []
    for row, spec in zip(timing, specs):
        count = int(row[T_COUNT])
        hist = row[T_HIST:T_HIST + N_BINS]
        mean = row[T_SUM] / count if count else float("nan")
        nonzero = np.nonzero(hist)[0]
        stats = {
            "name": spec.name,
            "arithmetic": spec.arithmetic,
            "period_ns": spec.period * 1e9,
            "budget_ns": float(row[T_BUDGET]),
            "calls": count,
            "min_ns": float(row[T_MIN]) if count else float("nan"),
            "mean_ns": float(mean),
            "max_ns": float(row[T_MAX]) if count else float("nan"),
            "worst_tick": int(row[T_WORST_TICK]),
            "overruns": int(row[T_OVERRUNS]),
            "load": float(mean / (spec.period * 1e9)) if count else float("nan"),
            "histogram": {"bin_lower_ns": [bin_lower_ns(int(b)) for b in nonzero],
                          "counts": [int(hist[b]) for b in nonzero]},
        }
        for q in PERCENTILES:
            stats[f"p{q:g}_ns".replace(".", "_")] = percentile_ns(hist, q)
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
    mean, best = _back_to_back(n)
    return {"mean_ns": float(mean), "min_ns": float(best)}
