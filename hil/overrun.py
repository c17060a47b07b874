"""The `--realtime` overrun policy of the firmware node: what ISR overruns do to a run.

Applied by the firmware node as its loop's `after_tick(k, side)` hook (hil.nodes.node_main);
report.json says what it decided. It depends on the timing record only (firmware.scheduler),
so the nodes use it without importing the reporting built on them (hil.timing).
"""
from __future__ import annotations

import numpy as np

from firmware.scheduler import T_BUDGET, T_MAX, T_OVERRUNS, T_WORST_TICK
from hil.errors import NodeError

OVERRUN_POLICIES = ("count", "grace", "stop")


class OverrunPolicy:
    """The `--realtime` overrun policy, as `after_tick(k, side)` of the firmware loop.

    Every ISR call longer than its budget is counted in the timing record (T_OVERRUNS) in
    any run, after the ISR's cold first calls (firmware.scheduler.COLD_CALLS, never an
    overrun); this decides what the run makes of them (scenario [timing] overrun_policy):
    "count" counts them all; "grace" excuses those of the first `grace_ticks` ticks (later
    start-up costs a drive would not have, such as page faults); "stop" ends the
    run with a NodeError at the first overrun after the grace ticks, as a watchdog would.
    """

    def __init__(self, specs, policy: str = "count", grace_ticks: int = 0):
        if policy not in OVERRUN_POLICIES:
            raise ValueError(f"timing.overrun_policy must be one of {', '.join(OVERRUN_POLICIES)}, "
                             f"got {policy!r}")
        if int(grace_ticks) < 0:
            raise ValueError(f"timing.grace_ticks must be >= 0, got {grace_ticks}")
        self.specs = tuple(specs)
        self.policy = policy
        self.grace_ticks = int(grace_ticks) if policy != "count" else 0
        self._seen = np.zeros(len(self.specs), dtype=np.int64)  # overruns folded so far
        self.in_grace = np.zeros(len(self.specs), dtype=np.int64)
        self.counted = np.zeros(len(self.specs), dtype=np.int64)
        self.stopped_at_tick: int | None = None
        self.first_counted_tick: int | None = None

    def __call__(self, k: int, side) -> None:
        now = side.timing[:, T_OVERRUNS]
        new = now - self._seen
        if not new.any():
            return
        self._seen[:] = now
        if k < self.grace_ticks:
            self.in_grace += new
            return
        self.counted += new
        if self.first_counted_tick is None:
            self.first_counted_tick = int(k)
        if self.policy == "stop":
            self.stopped_at_tick = int(k)
            i = int(np.argmax(new > 0))
            row = side.timing[i]
            raise NodeError(
                f"ISR {self.specs[i].name} overran its budget of {row[T_BUDGET] / 1e3:g} us at "
                f"tick {k} (longest call so far {row[T_MAX] / 1e3:.1f} us, at tick "
                f"{int(row[T_WORST_TICK])}); run stopped by timing.overrun_policy = 'stop'"
                + (f" after a grace of {self.grace_ticks} ticks" if self.grace_ticks else ""))

    def as_dict(self) -> dict:
        """What report.json says of the policy (isr_timing.overrun_policy)."""
        return {
            "policy": self.policy, "grace_ticks": self.grace_ticks,
            "overruns_in_grace": {s.name: int(n) for s, n in zip(self.specs, self.in_grace)},
            "overruns_counted": {s.name: int(n) for s, n in zip(self.specs, self.counted)},
            "first_counted_tick": self.first_counted_tick,
            "stopped_at_tick": self.stopped_at_tick,
        }
