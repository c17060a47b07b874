"""The HIL_* environment settings the harness reads (besides HIL_CLOCK, which the firmware
runtime reads: `firmware.clock.setting_error`), parsed in one place with their one-line
errors. Light on purpose: the `hil` command checks them before every subcommand.
"""
from __future__ import annotations

import os

RT_PRIORITY = 50  # SCHED_FIFO priority of a real-time node (HIL_RT_PRIORITY; 0: do not ask)


def rt_priority_setting() -> tuple[int, str | None]:
    """(the SCHED_FIFO priority HIL_RT_PRIORITY asks for, or RT_PRIORITY; one line naming
    what is wrong with its value, or None). The `hil` command refuses a bad value (exit
    2) before anything runs."""
    raw = os.environ.get("HIL_RT_PRIORITY", "").strip()
    if not raw:
        return RT_PRIORITY, None
    try:
        priority = int(raw)
    except ValueError:
        priority = -1
    if not 0 <= priority <= 99:
        return 0, f"HIL_RT_PRIORITY: must be an integer from 0 (do not ask) to 99, got {raw!r}"
    return priority, None
