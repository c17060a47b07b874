"""The HIL_* environment settings the harness reads (besides HIL_CLOCK, which the firmware
runtime reads: `firmware.clock_choice.setting_error`), and numba's NUMBA_DISABLE_JIT, which hil
cannot run under, parsed in one place with their one-line errors. Light on purpose: the
`hil` command checks them before every subcommand.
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


def jit_setting_error() -> str | None:
    """One line if NUMBA_DISABLE_JIT turns numba's compiler off (as numba reads it: an
    integer, non-zero to disable), else None. hil's firmware clock and ISR timing are
    compiled intrinsics, and its loops are compiled code: without the JIT there is
    nothing to run."""
    raw = os.environ.get("NUMBA_DISABLE_JIT", "").strip()
    try:
        disabled = int(raw) != 0 if raw else False
    except ValueError:
        disabled = False   # numba ignores a value it cannot read (with a warning)
    if disabled:
        return (f"NUMBA_DISABLE_JIT={raw}: hil needs numba's compiler (its firmware clock, "
                "ISR timing and loops are compiled code); unset it or set it to 0")
    return None
