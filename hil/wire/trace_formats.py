"""Trace file formats (hil/wire): which suffix is which format, what each can carry, the
channel number a trace's channel name becomes, and the python-can writers behind the
formats hil does not format itself.

hil formats .log (can-utils' candump -L) and .blf (Vector BLF) in bulk
(hil/wire/trace.py). .asc (Vector ASC), .mf4 (ASAM MDF 4, through asammdf: the `hil[mf4]`
extra), .csv and .trc go through python-can's writers, with their header times taken from
the trace's first frame instead of the wall clock, so two identical runs give identical
files (ASC's "date" line; MF4's start time).

What a format cannot carry is refused, never dropped frame by frame: python-can's CSV has
no CAN FD flag and its TRC writer writes classic CAN only, so a trace with CAN FD frames
(every run's: PlantSample, GateCommand) cannot go there.

Channel: a trace has one channel name (`vcan0` unless chosen). .log writes the name;
BLF, ASC and MF4 number their channels, and get the name's number as python-can's
`channel2int` reads it (`vcan0` -> 0, `can3` -> 3; 0 for a name without one), stored
from 1 in BLF and ASC as Vector numbers them. python-can reads every format back with
the same number (`msg.channel` is the name for .log, the number for the others).
"""
from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

from hil.python_can import mf4_support

# suffix -> (format name, carries CAN FD frames)
FORMATS = {
    ".log": ("candump -L", True),
    ".blf": ("Vector BLF", True),
    ".asc": ("Vector ASC", True),
    ".mf4": ("ASAM MDF 4", True),
    ".csv": ("python-can CSV", False),
    ".trc": ("PEAK TRC", False),
}
RUN_FORMATS = ("log", "blf", "asc", "mf4")  # what `hil run --trace-format` writes
DEFAULT_RUN_FORMATS = ("log", "blf")
MF4_EXTRA = "pip install 'hil[mf4]'"


def suffix_of(path) -> str:
    """The format suffix of a trace path (lower case); ValueError naming the path when
    it is none of FORMATS."""
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        known = ", ".join(FORMATS)
        raise ValueError(f"trace file {path}: unknown format "
                         f"{suffix or '(no suffix)'!r}, expected one of {known}")
    return suffix


def fd_refusal(path, example_id: int, fd_frames: int | None = None,
               frames: int | None = None) -> str | None:
    """One line refusing to write CAN FD frames (`fd_frames` of `frames`, when known;
    `example_id` one of them) into `path` when its format cannot carry them, else None."""
    name, carries_fd = FORMATS[suffix_of(path)]
    if carries_fd:
        return None
    fd_ones = ", ".join(s for s, (_, fd) in FORMATS.items() if fd)
    many = f", and {fd_frames} of the {frames} frames are" if fd_frames is not None else \
        "; this trace has"
    return (f"trace file {path}: {name} cannot carry CAN FD frames{many} CAN FD "
            f"(0x{example_id:03X} is one); write {fd_ones} instead")


def check_channel(channel) -> None:
    """ValueError unless `channel` can name a trace's channel (candump's field: ASCII, no
    spaces, no '#')."""
    if not isinstance(channel, str) or not channel or not channel.isascii() \
            or any(c.isspace() for c in channel) or "#" in channel:
        raise ValueError(f"trace channel must be a non-empty ASCII name without spaces "
                         f"or '#', got {channel!r}")


def channel_number(channel: str) -> int:
    """python-can's 0-based channel number of a channel name (0 without digits)."""
    from can.util import channel2int

    number = channel2int(channel)
    return number if number is not None else 0


def require_package(path) -> None:
    """ValueError naming what is missing when `path`'s format needs a package that is
    not installed (.mf4: asammdf, made known to python-can: hil.python_can), before it
    is read or written."""
    if suffix_of(path) == ".mf4":
        try:
            mf4_support()
        except ImportError:
            raise ValueError(f"trace file {path}: .mf4 needs asammdf ({MF4_EXTRA})") from None


def _asc_writer(path, channel: int):
    """python-can's ASCWriter with its "date" line at the first frame's time (local
    time, as python-can reads and writes ASC dates), not the wall clock's. Relies on
    ASCWriter's `header_written`, `last_timestamp`, `started` and
    `_format_header_datetime` (python-can 4.x, pinned < 5 in pyproject). python-can is
    imported here, not with the module: `hil run`'s arguments (RUN_FORMATS) come from it."""
    import can
    from can.io.generic import TextIOMessageWriter

    class ASCWriter(can.ASCWriter):
        def __init__(self, path, channel: int):
            TextIOMessageWriter.__init__(self, path, mode="w")
            self.channel = channel
            self.header_written = False
            self.last_timestamp = 0.0
            self.started = 0.0

        def _date(self, timestamp: float) -> None:
            date = self._format_header_datetime(datetime.fromtimestamp(timestamp))
            self.file.write(f"date {date}\nbase hex  timestamps absolute\ninternal events logged\n")

        def log_event(self, message: str, timestamp: float | None = None) -> None:
            if not self.header_written:
                self._date(timestamp or 0.0)
            super().log_event(message, timestamp)

        def stop(self) -> None:
            if not self.header_written and not self.file.closed:
                self._date(0.0)  # an empty trace: a header without frames
                self.log_event("Start of measurement", 0.0)
            super().stop()

    return ASCWriter(path, channel)


def _mf4_writer(path, start: float):
    """python-can's MF4Writer with its start time at `start` [s] instead of the wall
    clock (relies on MF4Writer's `_mdf`, `_start_time`, `last_timestamp`)."""
    from can.io.mf4 import MF4Writer

    writer = MF4Writer(path)
    writer._mdf.header.start_time = datetime.fromtimestamp(start, timezone.utc)
    writer.last_timestamp = writer._start_time = start
    return writer


def open_writer(path, channel: str, start: float):
    """A python-can writer for a .asc, .mf4, .csv or .trc `path`, its header at
    `start` [s] (the first frame's time)."""
    import can

    suffix = suffix_of(path)
    require_package(path)
    if suffix == ".asc":
        return _asc_writer(path, channel_number(channel) + 1)
    if suffix == ".mf4":
        return _mf4_writer(path, start)
    if suffix == ".csv":
        return can.CSVWriter(path)
    if suffix == ".trc":
        return can.TRCWriter(path, channel=channel_number(channel) + 1)
    raise ValueError(f"trace file {path}: {FORMATS[suffix][0]} is written by hil/wire/trace.py")
