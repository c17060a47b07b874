"""Which source firmware.clock reads (HIL_CLOCK), checked without numba: the `hil` command
refuses a bad value before anything starts, and the check costs no compiler start-up."""
import os

SOURCES = ("clock_gettime", "tsc")


def setting_error() -> str | None:
    """One line naming what is wrong with the HIL_CLOCK environment value, or None.

    A bad value does not stop the import of firmware.clock (the `hil` command checks this
    first and exits 2 with the line; a library user gets it as a RuntimeWarning): the
    clock then chooses its source as if HIL_CLOCK were unset."""
    wanted = os.environ.get("HIL_CLOCK", "")
    if wanted and wanted not in SOURCES:
        return f"HIL_CLOCK: must be one of {', '.join(SOURCES)} (or unset), got {wanted!r}"
    return None
