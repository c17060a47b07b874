"""The harness's error types: one-line messages a user can act on, and the CLI's exit codes.

Everything the harness refuses or loses on purpose raises one of these, so that the `hil`
command (hil/cli.py) can print the message on one line and exit with a code that tells a
usage error (2: fix the command or the scenario) from a failure during a run (1).
Nothing below `hil` (firmware/, plant/) imports this module: they raise ValueError, and the
harness converts it where it calls them.
"""
from __future__ import annotations


class HilError(Exception):
    """Base of the harness's errors: `str(err)` is one line naming what is wrong."""

    exit_code = 1

    def __init__(self, message: str):
        # one line, whatever the caller passed: the CLI prints it as is
        message = " ".join(str(message).split())
        super().__init__(message)

    @property
    def message(self) -> str:
        return self.args[0]


class ScenarioError(HilError):
    """A scenario (file, --set override, name) is unusable: a usage error, exit 2."""

    exit_code = 2


class TraceError(HilError):
    """A trace file cannot be read or does not match what is expected of it."""


class BusError(HilError):
    """The CAN transport cannot be opened or failed during a run."""


class NodeError(HilError):
    """A node (plant, firmware, host) died or stopped answering during a run: exit 1."""


class OutDirError(HilError):
    """An output directory that cannot be used: it cannot be made or written, or another
    run holds it (hil.out_dir). Refused before anything starts: exit 2."""

    exit_code = 2


class WriteError(HilError):
    """A file of a run could not be written (a full disk, a file-size limit, an I/O
    error): `str(err)` names the file and the system's reason. The run ends with what it
    recorded up to the failure: exit 1."""

    def __init__(self, path, reason: str | None = None):
        self.path, self.reason = str(path), reason
        super().__init__(str(path) if reason is None else f"{path}: {reason}")

    @classmethod
    def of(cls, exc: OSError, path) -> "WriteError":
        return exc if isinstance(exc, WriteError) else cls(path, exc.strerror or str(exc))
