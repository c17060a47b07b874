"""Open-loop runs of a plant: a sequence of gate commands or phase voltages in, arrays out.

    from plant import Plant
    from plant.openloop import run_gates, run_voltages
    plant = Plant({"kind": "srm"}, converter={"model": "switching"})
    res = run_gates(plant, gates)          # gates: int (n, 4) [cmp_a, cmp_b, cmp_c, mode]
    res = run_voltages(plant, u_abc)       # u_abc: float (n, 3) [V], held per tick
    res.t        # (n+1,) [s] tick boundaries, res.t[0] = plant.t at the start
    res.x        # (n+1, n_states) states at the boundaries (STATE_NAMES of the motor)
    res.y        # (n, n_outputs) per-tick outputs (OUTPUT_NAMES)
    res.m        # (n+1, 5) [i_a, i_b, i_c, v_dc, theta_M] at the boundaries
    res.state("w_M"), res.output("T_e")   # columns by name

The plant advances in place (run twice to continue). For tests, studies and the figures;
the harness's plant node calls `Plant.step` itself. Sits on top of `plant.system`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class OpenLoopResult:
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    m: np.ndarray
    state_names: tuple
    output_names: tuple

    def state(self, name: str) -> np.ndarray:
        if name not in self.state_names:
            raise ValueError(f"state {name!r}: not one of {', '.join(self.state_names)}")
        return self.x[:, self.state_names.index(name)]

    def output(self, name: str) -> np.ndarray:
        if name not in self.output_names:
            raise ValueError(f"output {name!r}: not one of {', '.join(self.output_names)}")
        return self.y[:, self.output_names.index(name)]


def _run(plant, commands, advance) -> OpenLoopResult:
    n = len(commands)
    t = np.empty(n + 1)
    x = np.empty((n + 1, len(plant.x)))
    y = np.empty((n, len(plant.y)))
    m = np.empty((n + 1, 5))
    t[0] = plant.t
    x[0] = plant.x
    m[0] = plant.measure()
    for k in range(n):
        advance(commands[k])
        t[k + 1] = plant.t
        x[k + 1] = plant.x
        y[k] = plant.y
        m[k + 1] = plant.measure()
    return OpenLoopResult(t, x, y, m, tuple(plant.state_names), tuple(plant.output_names))


def run_gates(plant, gates) -> OpenLoopResult:
    """Run `plant` for one tick per row of gates (int (n, 4)); returns the trajectories."""
    g = np.ascontiguousarray(gates, dtype=np.int32)
    if g.ndim != 2 or g.shape[1] != 4:
        raise ValueError(f"gates: need shape (n, 4) [cmp_a, cmp_b, cmp_c, mode], got {g.shape}")
    return _run(plant, g, plant.step)


def run_voltages(plant, u_abc) -> OpenLoopResult:
    """Run `plant` with phase voltages u_abc (float (n, 3) [V]), one row per tick."""
    u = np.ascontiguousarray(u_abc, dtype=np.float64)
    if u.ndim != 2 or u.shape[1] != 3:
        raise ValueError(f"u_abc: need shape (n, 3) [V], got {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ValueError("u_abc: must be finite")
    return _run(plant, u, plant.step_voltages)


def constant_gates(n: int, cmp_a: int, cmp_b: int, cmp_c: int, mode: int) -> np.ndarray:
    """n identical gate commands, int32 (n, 4)."""
    return np.tile(np.array([cmp_a, cmp_b, cmp_c, mode], dtype=np.int32), (n, 1))
