"""Trace recording and reading (hil/wire): every frame of a run, in candump, BLF and the
other formats of hil/wire/trace_formats.py.

`TraceWriter(out_dir)` writes `trace.log` (can-utils `candump -L` format) and `trace.blf`
(Vector BLF through python-can's `BLFWriter`), or the formats chosen (`formats=("log",
"blf", "asc", "mf4")`). Timestamps are virtual time, `t0 + k * ts` for a frame of tick `k`
(t0 = 1.0 s by default, so can-utils' log2asc takes them: 1970-01-01 00:00:01 UTC; an
epoch, `epoch_ns(ISO-DATE)`, places tick 0 at a chosen date instead), kept as integer
nanoseconds, so two identical runs give byte-identical files: no header holds the wall
clock. The BLF header's start and stop times are the first and last frame's (to the
millisecond SYSTEMTIME holds, start rounded down, stop up); its objects carry their time
from that start, as Vector's tools and python-can read them.

Speed: `record()` copies the frame into preallocated numpy arrays; every `capacity`
frames (and on `flush()`, `close()` and on leaving a `with` block, exception or not) the
block is formatted in bulk by numba (text lines, BLF objects) and written out, and both
files are flushed to the OS. A run that dies keeps every block flushed before: the log
holds whole lines only, the BLF whole compressed containers (python-can's reader reads
up to the end of the file; its header is rewritten at every flush with the objects and
times written so far).

`read_trace(path)` reads .log, .blf, .asc (any python-can format) back as messages;
`convert_trace(src, dst)` converts between them, refusing a format that cannot carry
the frames (CAN FD into .trc or .csv) before writing anything.
"""
import os
from datetime import datetime, timezone
from pathlib import Path

import can
import numpy as np
from can.io.blf import FILE_HEADER_SIZE, FILE_HEADER_STRUCT, BLFWriter
from numba import njit

from hil.errors import WriteError
from hil.wire import trace_formats
from hil.wire.frames import FRAMES

T0 = 1.0     # [s] virtual time of tick 0 in traces
TS = 100e-6  # [s] default tick period

# per-frame flag bits in the record arrays
_FD = 1
_BRS = 2

_FD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))
_DLC_OF_LENGTH = np.array([next(d for d, n in enumerate(
    (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)) if n >= length)
    for length in range(65)], dtype=np.uint8)  # FD data length [bytes] -> DLC code

_HEX = np.frombuffer(b"0123456789ABCDEF", dtype=np.uint8)
_MAX_LINE = 48 + 128  # [bytes] a log line without the channel name: time, id, flags, 64 B

# BLF object layout (python-can's blf.py structs): base header "<4sHHLL", v1 header
# "<LHHQ", then CAN_MSG "<HBBL8s" (type 1) or CAN_FD_MSG "<HBBLLBBB5x64s" (type 100).
_BLF_HEADER = 32           # [bytes] base + v1 object header
_BLF_CLASSIC_SIZE = 32 + 16
_BLF_FD_SIZE = 32 + 84
_BLF_CAN_MESSAGE = 1
_BLF_CAN_FD_MESSAGE = 100
_BLF_TIME_ONE_NANS = 2
_BLF_EXT = 0x80000000


@njit(cache=True, nogil=True)
def _put_le(out, at, value, nbytes):
    for i in range(nbytes):
        out[at + i] = (value >> (8 * i)) & 0xFF


@njit(cache=True, nogil=True)
def _format_log(t_ns, ids, flags, lengths, data, n, channel, out):
    """candump -L lines of frames [0, n) into `out` (uint8); returns the byte count.

    `(SSSS.UUUUUU) CHANNEL III#HEX` classic, `III##FHEX` FD with the flags nibble F
    (bit 0 BRS, as python-can and candump write it), 8 hex digits for extended IDs.
    """
    pos = 0
    digits = np.zeros(20, dtype=np.uint8)
    for k in range(n):
        us = (t_ns[k] + 500) // 1000  # [us] candump resolution, rounded
        seconds = us // 1000000
        micros = us % 1000000
        out[pos] = 40  # (
        pos += 1
        nd = 0
        while True:
            digits[nd] = 48 + seconds % 10
            nd += 1
            seconds //= 10
            if seconds == 0:
                break
        for i in range(nd):
            out[pos + i] = digits[nd - 1 - i]
        pos += nd
        out[pos] = 46  # .
        pos += 1
        for i in range(6):
            out[pos + 5 - i] = 48 + micros % 10
            micros //= 10
        pos += 6
        out[pos] = 41  # )
        out[pos + 1] = 32
        pos += 2
        for i in range(channel.shape[0]):
            out[pos + i] = channel[i]
        pos += channel.shape[0]
        out[pos] = 32
        pos += 1
        frame_id = ids[k]
        nhex = 3 if frame_id <= 0x7FF else 8
        for i in range(nhex):
            out[pos + nhex - 1 - i] = _HEX[(frame_id >> (4 * i)) & 0xF]
        pos += nhex
        out[pos] = 35  # #
        pos += 1
        if flags[k] & _FD:
            out[pos] = 35
            out[pos + 1] = _HEX[1 if flags[k] & _BRS else 0]
            pos += 2
        for i in range(lengths[k]):
            byte = data[k, i]
            out[pos] = _HEX[byte >> 4]
            out[pos + 1] = _HEX[byte & 0xF]
            pos += 2
        out[pos] = 10  # \n
        pos += 1
    return pos


@njit(cache=True, nogil=True)
def _format_blf(t_ns, ids, flags, lengths, data, n, channel, origin_ns, out):
    """BLF CAN_MESSAGE / CAN_FD_MESSAGE objects of frames [0, n) into `out`; returns bytes.

    Object timestamps are ns from `origin_ns` (the header's start time; TIME_ONE_NANS),
    received frames (no DIR flag), BLF channel numbering from 1.
    """
    pos = 0
    for k in range(n):
        fd = flags[k] & _FD
        size = _BLF_FD_SIZE if fd else _BLF_CLASSIC_SIZE
        for i in range(size):
            out[pos + i] = 0
        out[pos] = 76      # L
        out[pos + 1] = 79  # O
        out[pos + 2] = 66  # B
        out[pos + 3] = 74  # J
        _put_le(out, pos + 4, _BLF_HEADER, 2)
        _put_le(out, pos + 6, 1, 2)  # header version 1
        _put_le(out, pos + 8, size, 4)
        _put_le(out, pos + 12, _BLF_CAN_FD_MESSAGE if fd else _BLF_CAN_MESSAGE, 4)
        _put_le(out, pos + 16, _BLF_TIME_ONE_NANS, 4)
        _put_le(out, pos + 24, t_ns[k] - origin_ns, 8)
        body = pos + _BLF_HEADER
        arb_id = np.int64(ids[k])
        if arb_id > 0x7FF:
            arb_id |= _BLF_EXT
        length = lengths[k]
        _put_le(out, body, channel, 2)
        if fd:
            out[body + 3] = _DLC_OF_LENGTH[length]
            _put_le(out, body + 4, arb_id, 4)
            out[body + 13] = 1 | (2 if flags[k] & _BRS else 0)  # EDL | BRS
            out[body + 14] = length  # valid data bytes
            for i in range(length):
                out[body + 20 + i] = data[k, i]
        else:
            out[body + 3] = length
            _put_le(out, body + 4, arb_id, 4)
            for i in range(length):
                out[body + 8 + i] = data[k, i]
        pos += size
    return pos


def _frame_error(t_ns: int, frame_id: int, length: int, is_fd: bool) -> str | None:
    """One line naming what makes a frame unrecordable, or None."""
    if length > 8 and not is_fd:
        return f"trace: classic CAN frame 0x{frame_id:03X} has {length} bytes (at most 8)"
    if is_fd and length not in _FD_LENGTHS:
        return (f"trace: CAN FD frame 0x{frame_id:03X} has {length} bytes, "
                f"not a CAN FD length {sorted(_FD_LENGTHS)}")
    if not 0 <= frame_id <= 0x1FFFFFFF:
        return f"trace: frame id {frame_id:#x} out of the 29-bit range"
    if t_ns < 0:
        return f"trace: negative timestamp {t_ns} ns"
    return None


class _BulkBLFWriter(BLFWriter):
    """python-can's BLFWriter fed with objects formatted in bulk.

    It keeps BLFWriter's header, container compression and `stop()`; only the objects
    come from `_format_blf` instead of one `struct.pack` per message. Relies on
    BLFWriter's `_buffer`, `_buffer_size`, `object_count` and `_flush()` (python-can 4.x,
    pinned < 5 in pyproject).
    """

    start_ns = None  # [ns] the header's start time (the first frame's, to the ms below)
    stop_ns = None   # [ns] the last frame's time

    def _write_header(self, filesize: int) -> None:
        """BLFWriter's header (python-can's layout), with SYSTEMTIMEs of any date: python-can
        writes zeros before 1990, and a run's trace starts at 1970-01-01 00:00:01."""
        header = [b"LOGG", FILE_HEADER_SIZE, self.application_id, 0, 0, 0, 2, 6, 8, 1]
        header.extend([filesize, self.uncompressed_size, self.object_count, 0])
        header.extend(_systemtime(self.start_ns))
        header.extend(_systemtime(self.stop_ns, round_up=True))
        self.file.write(FILE_HEADER_STRUCT.pack(*header))
        self.file.write(b"\x00" * (FILE_HEADER_SIZE - FILE_HEADER_STRUCT.size))

    def add_objects(self, blob: bytes, count: int) -> None:
        self._buffer.append(blob)
        self._buffer_size += len(blob)
        self.object_count += count
        while self._buffer_size >= self.max_container_size:
            self._flush()

    def flush_containers(self) -> None:
        """Write everything buffered as complete containers, the header up to date with
        them (a run that dies leaves a consistent file), and hand it to the OS."""
        while self._buffer_size > 0:
            self._flush()
        end = self.file.tell()
        self.file.seek(0)
        self._write_header(end)
        self.file.seek(end)
        self.file.flush()


def _systemtime(t_ns, round_up: bool = False) -> tuple:
    """A Windows SYSTEMTIME (UTC, ms) of `t_ns` [ns since the Unix epoch]; zeros for None."""
    if t_ns is None:
        return (0,) * 8
    ms = -(-t_ns // 1_000_000) if round_up else t_ns // 1_000_000
    t = datetime.fromtimestamp(ms // 1000, timezone.utc)
    return (t.year, t.month, t.isoweekday() % 7, t.day, t.hour, t.minute, t.second, ms % 1000)


def epoch_ns(text: str) -> int:
    """[ns since the Unix epoch] of an ISO 8601 date or date and time (UTC unless it
    names its offset); ValueError naming the text otherwise."""
    try:
        when = datetime.fromisoformat(text)
    except (TypeError, ValueError):
        raise ValueError(f"not an ISO 8601 date or date-time: {text!r} "
                         f"(e.g. 2026-01-31 or 2026-01-31T08:00:00+01:00)") from None
    if when.tzinfo is None:
        when = when.replace(tzinfo=timezone.utc)
    delta = when - datetime(1970, 1, 1, tzinfo=timezone.utc)
    ns = (delta.days * 86400 + delta.seconds) * 1_000_000_000 + delta.microseconds * 1000
    if ns < 0:
        raise ValueError(f"{text!r} is before 1970-01-01 (trace times start there)")
    return ns


class FrameRecorder:
    """Record frames with integer-nanosecond timestamps to trace files, one of each
    format of hil/wire/trace_formats.py (.log, .blf, .asc, .mf4, .csv, .trc).

    The general recorder behind `TraceWriter` (which adds the tick -> time mapping) and
    `convert_trace`. `paths`: the files to write, their format by suffix. `start_ns`: the
    BLF header's start time and its objects' origin [ns] (default: the first frame's
    time; frames before it are refused). A CAN FD frame for a format that cannot carry
    it is refused with one line naming the file.

    A file that cannot be written (a full disk, a file-size limit) is dropped at its
    first failed write, left as far as it was written (the log cut after its last whole
    line, the BLF at its last complete container and header), and the others go on: the
    call that met the failure raises it once, a WriteError naming the file, after it has
    done its work on the other files; `failures` lists them.
    """

    def __init__(self, paths, *, channel: str = "vcan0", capacity: int = 2048,
                 compression_level: int = 1, start_ns: int | None = None):
        trace_formats.check_channel(channel)
        if int(capacity) < 1:
            raise ValueError(f"trace capacity must be >= 1 frame, got {capacity}")
        self.channel = channel
        self.capacity = int(capacity)
        self._channel_bytes = np.frombuffer(channel.encode("ascii"), dtype=np.uint8)
        self._t_ns = np.zeros(self.capacity, dtype=np.int64)
        self._ids = np.zeros(self.capacity, dtype=np.int64)
        self._flags = np.zeros(self.capacity, dtype=np.uint8)
        self._lengths = np.zeros(self.capacity, dtype=np.int64)
        self._data = np.zeros((self.capacity, 64), dtype=np.uint8)
        self._n = 0
        self._logged = 0  # of the buffered frames, those already in the log (sync)
        self.frames_written = 0
        self._log = None
        self._blf = None
        self._text = None
        self._objects = None
        self._start_ns = None if start_ns is None else int(start_ns)
        self._others = {}         # suffix -> path, written through python-can's writers
        self._writers = None      # their writers, opened at the first frame (header times)
        self._classic_only = []   # the paths whose format cannot carry CAN FD frames
        self._log_path = self._blf_path = None
        self._blf_good = 0        # [bytes] the BLF's size at its last complete flush
        self.failures: list[WriteError] = []  # the files dropped, in order
        self._unraised: list[WriteError] = []
        self.closed = False
        paths = [Path(p) for p in paths]
        suffixes = [trace_formats.suffix_of(p) for p in paths]
        for path, suffix in zip(paths, suffixes):
            if suffixes.count(suffix) > 1:
                raise ValueError(f"trace file {path}: the recorder writes one file of each "
                                 f"format, and {suffixes.count(suffix)} are {suffix}")
            trace_formats.require_package(path)
        for path, suffix in zip(paths, suffixes):
            if suffix == ".log":
                self._log_path = path
                self._log = open(path, "wb")
                self._text = np.zeros(self.capacity * (_MAX_LINE + len(channel)), np.uint8)
            elif suffix == ".blf":
                self._blf_path = path
                self._blf = _BulkBLFWriter(path, compression_level=compression_level)
                self._blf_good = self._blf.file.tell()
                self._objects = np.zeros(self.capacity * _BLF_FD_SIZE, np.uint8)
            else:
                self._others[suffix] = path
                if not trace_formats.FORMATS[suffix][1]:
                    self._classic_only.append(path)

    def record_ns(self, t_ns: int, frame_id: int, data, is_fd: bool | None = None,
                  bitrate_switch: bool | None = None) -> None:
        """Record one frame at virtual time `t_ns` [ns].

        `data`: bytes-like or uint8 array. `is_fd`/`bitrate_switch` default to the frame
        table of `hil.wire.frames` for known IDs, else FD iff longer than 8 bytes (BRS on).
        """
        if self.closed:
            raise ValueError("trace: record on a closed recorder")
        length = len(data)
        if is_fd is None or bitrate_switch is None:
            spec = FRAMES.get(frame_id)
            if is_fd is None:
                is_fd = spec[2] if spec is not None else length > 8
            if bitrate_switch is None:
                bitrate_switch = spec[3] if spec is not None else is_fd
        error = _frame_error(t_ns, frame_id, length, is_fd) or self._format_error(
            t_ns, frame_id, is_fd)
        if error:
            raise ValueError(error)
        k = self._n
        self._t_ns[k] = t_ns
        self._ids[k] = frame_id
        self._flags[k] = (_FD if is_fd else 0) | (_BRS if is_fd and bitrate_switch else 0)
        self._lengths[k] = length
        if isinstance(data, np.ndarray):
            self._data[k, :length] = data
        else:
            self._data[k, :length] = np.frombuffer(bytes(data), dtype=np.uint8)
        self._n = k + 1
        if self._n == self.capacity:
            self.flush()

    def record_many_ns(self, t_ns, ids, lengths, data) -> None:
        """Record n frames at once, in order: t_ns int[n] [ns], ids int[n], lengths int[n],
        data uint8[n, >= the longest]; the FD and BRS flags as `record_ns` gives them by
        default. Checked as `record_ns` checks each frame, all before any is recorded:
        one bad frame records none of them. A trace of a run is a few frames a tick, so
        this is the path that writes it (numpy copies instead of a Python call a frame)."""
        if self.closed:
            raise ValueError("trace: record on a closed recorder")
        t_ns = np.asarray(t_ns, dtype=np.int64)
        ids = np.asarray(ids, dtype=np.int64)
        lengths = np.asarray(lengths, dtype=np.int64)
        data = np.asarray(data, dtype=np.uint8)
        n = len(t_ns)
        if len(ids) != n or len(lengths) != n or data.ndim != 2 or data.shape[0] != n:
            raise ValueError(f"trace: {n} timestamps, {len(ids)} ids, {len(lengths)} lengths "
                             f"and data of shape {data.shape}: one row per frame")
        if n == 0:
            return
        is_fd = lengths > 8
        brs = is_fd.copy()
        for frame_id, spec in FRAMES.items():
            hit = ids == frame_id
            is_fd[hit] = spec[2]
            brs[hit] = spec[3]
        bad = ((lengths > 8) & ~is_fd) | (is_fd & ~np.isin(lengths, list(_FD_LENGTHS))) \
            | (ids < 0) | (ids > 0x1FFFFFFF) | (t_ns < 0) | (lengths < 0) | (lengths > data.shape[1])
        if bad.any():
            i = int(np.argmax(bad))
            if lengths[i] > data.shape[1] or lengths[i] < 0:
                raise ValueError(f"trace: frame {i} has length {lengths[i]}, its data row "
                                 f"{data.shape[1]} bytes")
            raise ValueError(_frame_error(int(t_ns[i]), int(ids[i]), int(lengths[i]), bool(is_fd[i])))
        first_fd = int(np.argmax(is_fd))
        error = self._format_error(int(t_ns.min()), int(ids[first_fd]), bool(is_fd[first_fd]))
        if error:
            raise ValueError(error)
        flags = np.where(is_fd, _FD, 0) | np.where(is_fd & brs, _BRS, 0)
        width = min(data.shape[1], self._data.shape[1])
        at = 0
        while at < n:
            k = self._n
            m = min(n - at, self.capacity - k)
            self._t_ns[k:k + m] = t_ns[at:at + m]
            self._ids[k:k + m] = ids[at:at + m]
            self._flags[k:k + m] = flags[at:at + m]
            self._lengths[k:k + m] = lengths[at:at + m]
            self._data[k:k + m, :width] = data[at:at + m, :width]
            self._n = k + m
            at += m
            if self._n == self.capacity:
                self._flush()
        self._raise_failures()

    def _write_log(self) -> None:
        """The buffered frames not in the log yet, as lines, to the log file."""
        a, n = self._logged, self._n
        if self._log is not None and n > a:
            size = _format_log(self._t_ns[a:], self._ids[a:], self._flags[a:], self._lengths[a:],
                               self._data[a:], n - a, self._channel_bytes, self._text)
            self._guard(self._log_path, lambda: self._log.write(self._text[:size].tobytes()))
        self._logged = n

    def _guard(self, path, write) -> None:
        """One file's part of a write; an OSError drops that file (`_drop`)."""
        try:
            write()
        except OSError as exc:
            self._drop(path, exc)

    def _drop(self, path, exc: OSError) -> None:
        """Stop writing `path` after a failed write: close it, leave what it holds
        readable, keep the failure to raise once the current call is done."""
        error = WriteError.of(exc, path)
        self.failures.append(error)
        self._unraised.append(error)
        if path == self._log_path and self._log is not None:
            log, self._log = self._log, None
            _close_quietly(log)
            cut_torn_line(path)
        elif path == self._blf_path and self._blf is not None:
            blf, self._blf = self._blf, None
            _close_quietly(blf.file)
            try:  # back to its last complete container (and the header written with it)
                os.truncate(path, self._blf_good)
            except OSError:
                pass
        else:
            for suffix, other in list(self._others.items()):
                if other == path:
                    del self._others[suffix]
                    writer = (self._writers or {}).pop(suffix, None)
                    if writer is not None:
                        _close_quietly(getattr(writer, "file", None))

    def _raise_failures(self) -> None:
        if self._unraised:
            error = self._unraised[0]
            self._unraised.clear()
            raise error

    def _format_error(self, t_ns: int, frame_id: int, is_fd: bool) -> str | None:
        """One line naming what a file being written cannot take of a frame, or None."""
        if is_fd and self._classic_only:
            return trace_formats.fd_refusal(self._classic_only[0], frame_id)
        if self._start_ns is not None and t_ns < self._start_ns and self._blf is not None:
            return (f"trace: frame 0x{frame_id:03X} at {t_ns} ns is before the trace's "
                    f"start ({self._start_ns} ns, the BLF header's start time)")
        return None

    def _open_writers(self, first_ns: int) -> None:
        self._writers = {}
        for suffix, path in list(self._others.items()):
            def open_it(suffix=suffix, path=path):
                self._writers[suffix] = trace_formats.open_writer(path, self.channel, first_ns / 1e9)
            self._guard(path, open_it)

    def _write_messages(self, n: int) -> None:
        """Frames [0, n) of the buffer through the python-can writers."""
        number = trace_formats.channel_number(self.channel)
        messages = []
        for k in range(n):
            flags = int(self._flags[k])
            messages.append(can.Message(
                timestamp=int(self._t_ns[k]) / 1e9, channel=number,
                arbitration_id=int(self._ids[k]), is_extended_id=bool(self._ids[k] > 0x7FF),
                is_fd=bool(flags & _FD), bitrate_switch=bool(flags & _BRS),
                data=self._data[k, :self._lengths[k]].tobytes()))
        for suffix, writer in list(self._writers.items()):
            def write(writer=writer):
                for msg in messages:
                    writer.on_message_received(msg)
            self._guard(self._others[suffix], write)

    def _blf_checkpoint(self) -> None:
        self._blf.flush_containers()
        self._blf_good = self._blf.file.tell()

    def flush(self) -> None:
        """Format the buffered frames, write them and flush the files to the OS."""
        self._flush()
        self._raise_failures()

    def _flush(self) -> None:
        n = self._n
        if n:
            if self._start_ns is None:  # the first frames' time, to the BLF header's ms
                self._start_ns = int(self._t_ns[:n].min()) // 1_000_000 * 1_000_000
            self._write_log()
            args = (self._t_ns, self._ids, self._flags, self._lengths, self._data, n)
            if self._blf is not None:
                size = _format_blf(*args, trace_formats.channel_number(self.channel) + 1,
                                   self._start_ns, self._objects)
                blf = self._blf
                blf.start_ns = self._start_ns
                blf.stop_ns = max(int(self._t_ns[:n].max()), blf.stop_ns or 0)
                self._guard(self._blf_path, lambda: blf.add_objects(self._objects[:size].tobytes(), n))
            if self._others:
                if self._writers is None:
                    self._open_writers(int(self._t_ns[0]))
                self._write_messages(n)
            self.frames_written += n
            self._n = self._logged = 0
        if self._log is not None:
            self._guard(self._log_path, self._log.flush)
        if self._blf is not None:
            self._guard(self._blf_path, self._blf_checkpoint)
        for suffix, writer in list((self._writers or {}).items()):
            if hasattr(writer, "file") and hasattr(writer.file, "flush") and not writer.file.closed:
                self._guard(self._others[suffix], writer.file.flush)

    def sync(self) -> None:
        """Hand every frame recorded so far to the OS in the log (whole lines), and the
        BLF's complete containers, without cutting a container short: the BLF's
        containers stay those of one `flush()` every `capacity` frames, so the file does
        not depend on when `sync` was called (a run's trace.blf stays byte-identical).
        What a reader of the files finds if the writer dies after it: every frame in the
        log, all but the last < `capacity` frames in the BLF."""
        if self.closed:
            return
        self._write_log()
        if self._log is not None:
            self._guard(self._log_path, self._log.flush)
        if self._blf is not None:
            self._guard(self._blf_path, self._blf.file.flush)
        self._raise_failures()

    def close(self) -> None:
        """Flush and close the files (the BLF header gets its sizes and object count)."""
        if self.closed:
            return
        try:
            self._flush()
        finally:
            self.closed = True
            if self._log is not None:
                self._guard(self._log_path, self._log.close)
            if self._blf is not None:
                self._guard(self._blf_path, self._blf.stop)
            if self._others and self._writers is None:  # no frame came: empty files
                self._open_writers(self._start_ns or 0)
            for suffix, writer in list((self._writers or {}).items()):
                self._guard(self._others[suffix], writer.stop)
        self._raise_failures()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close()
        return False


def _close_quietly(file) -> None:
    """Close a file whose writes failed (what its buffer still holds may fail again)."""
    if file is not None:
        try:
            file.close()
        except OSError:
            pass


def warm_up() -> None:
    """Compile (or load from numba's cache) the frame formatters, with the argument types
    `FrameRecorder.flush` gives them, formatting nothing: about 4 s on a cold cache, which
    a caller that times its run (`hil run`) does before its clock starts."""
    r = FrameRecorder([])
    args = (r._t_ns, r._ids, r._flags, r._lengths, r._data, 0)
    _format_log(*args, r._channel_bytes, np.zeros(1, np.uint8))
    _format_blf(*args, 1, 0, np.zeros(1, np.uint8))


class TraceWriter(FrameRecorder):
    """`trace.FORMAT` of a run in `out_dir` for each of `formats` (trace_formats.RUN_FORMATS;
    default log and blf), frames stamped `t0 + tick * ts`, or `epoch_ns + tick * ts`
    when an epoch [ns since 1970, `epoch_ns(ISO-DATE)`] places tick 0 at a date.

    Use as a context manager (or call `close()`); `record(tick, frame_id, data)` per frame,
    `record_ticks(ticks, ids, lengths, data)` for many.
    """

    def __init__(self, out_dir, *, channel: str = "vcan0", ts: float = TS, t0: float = T0,
                 epoch_ns: int | None = None, capacity: int = 2048,
                 formats=trace_formats.DEFAULT_RUN_FORMATS):
        out_dir = Path(out_dir)
        if not out_dir.is_dir():
            raise ValueError(f"trace output directory {out_dir} does not exist")
        if not ts > 0.0:
            raise ValueError(f"trace tick period ts must be > 0 s, got {ts}")
        if not t0 >= 1.0:
            raise ValueError(f"trace t0 must be >= 1 s (can-utils' log2asc), got {t0}")
        if epoch_ns is not None and not epoch_ns >= 1_000_000_000:
            raise ValueError(f"trace epoch must be >= 1 s after 1970-01-01 (can-utils' "
                             f"log2asc), got {epoch_ns} ns")
        self.ts_ns = int(round(ts * 1e9))  # [ns]
        self.t0_ns = int(round(t0 * 1e9)) if epoch_ns is None else int(epoch_ns)  # [ns]
        if abs(self.ts_ns - ts * 1e9) > 1e-3 * max(1.0, ts * 1e9) or self.ts_ns == 0:
            raise ValueError(f"trace tick period ts = {ts} s is not a whole number of ns")
        self.paths = {name: out_dir / f"trace.{name}" for name in run_formats(formats)}
        super().__init__(list(self.paths.values()), channel=channel, capacity=capacity,
                         start_ns=self.t0_ns // 1_000_000 * 1_000_000)

    def record(self, tick: int, frame_id: int, data, is_fd: bool | None = None,
               bitrate_switch: bool | None = None) -> None:
        """Record one frame of tick `tick` (timestamp t0 + tick * ts)."""
        if tick < 0:
            raise ValueError(f"trace: negative tick {tick}")
        self.record_ns(self.t0_ns + int(tick) * self.ts_ns, frame_id, data, is_fd,
                       bitrate_switch)

    def record_ticks(self, ticks, ids, lengths, data) -> None:
        """`record_many_ns` with ticks (int[n], >= 0) for timestamps."""
        ticks = np.asarray(ticks, dtype=np.int64)
        if len(ticks) and ticks.min() < 0:
            raise ValueError(f"trace: negative tick {int(ticks.min())}")
        self.record_many_ns(self.t0_ns + ticks * self.ts_ns, ids, lengths, data)


def cut_torn_line(path) -> bool:
    """Cut a candump log after its last complete line (a writer killed in the middle of
    a write can leave a partial one, which python-can's reader would parse into a wrong
    frame or an error). True if it was cut."""
    path = Path(path)
    try:
        with open(path, "r+b") as f:
            size = f.seek(0, 2)
            if size == 0:
                return False
            back = min(size, 4096)
            f.seek(size - back)
            tail = f.read(back)
            if tail.endswith(b"\n"):
                return False
            cut = tail.rfind(b"\n")
            f.truncate(size - back + cut + 1 if cut >= 0 else (0 if back == size else size))
            return True
    except OSError:
        return False


def run_formats(formats) -> tuple:
    """The trace formats a run writes, checked: names of trace_formats.RUN_FORMATS, as a
    sequence or one comma-separated text ("log,blf,asc"); ValueError naming a bad one."""
    names = formats.split(",") if isinstance(formats, str) else list(formats)
    names = [str(n).strip().lower().lstrip(".") for n in names]
    allowed = ", ".join(trace_formats.RUN_FORMATS)
    for name in names:
        if name not in trace_formats.RUN_FORMATS:
            why = (f"{trace_formats.FORMATS['.' + name][0]} cannot carry the run's CAN FD frames"
                   if "." + name in trace_formats.FORMATS else "unknown format")
            raise ValueError(f"trace format {name!r}: {why} (choose from {allowed})")
    if not names:
        raise ValueError(f"trace formats: none given (choose from {allowed})")
    if len(set(names)) != len(names):
        raise ValueError(f"trace formats: {','.join(names)} names one twice")
    for name in names:
        trace_formats.require_package(f"trace.{name}")
    return tuple(names)


def read_trace(path) -> list:
    """Every frame of a trace file (.log, .blf, .asc, ... by suffix) as can.Message."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"trace file {path} does not exist")
    trace_formats.require_package(path)
    try:
        reader = can.LogReader(path)
    except ValueError as err:
        raise ValueError(f"trace file {path}: {err}") from None
    with reader:
        return list(reader)


def write_frames(dst, frames, *, channel: str = "vcan0") -> int:
    """Write `frames`, a sequence of (t_ns, can_id, data, is_fd, brs), to the trace file
    `dst` in the format of its suffix (trace_formats.FORMATS); returns the number of
    frames in the written file, read back from it.

    A format that cannot carry the frames (CAN FD into .trc or .csv) is refused before
    anything is written; so is a file that would come out with another frame count.
    """
    dst = Path(dst)
    trace_formats.suffix_of(dst)
    trace_formats.require_package(dst)
    fd = [f for f in frames if f[3]]
    if fd:
        refusal = trace_formats.fd_refusal(dst, int(fd[0][1]), len(fd), len(frames))
        if refusal:
            raise ValueError(refusal)
    start = min(int(f[0]) for f in frames) // 1_000_000 * 1_000_000 if len(frames) else None
    recorder = FrameRecorder([dst], channel=channel, start_ns=start)  # opens dst
    try:
        with recorder:
            for t_ns, can_id, data, is_fd, brs in frames:
                recorder.record_ns(int(t_ns), int(can_id), data, bool(is_fd), bool(brs))
    except ValueError:
        dst.unlink(missing_ok=True)  # not a partial file
        raise
    written = len(read_trace(dst))
    if written != len(frames):
        raise ValueError(f"trace file {dst}: {written} frames read back of the {len(frames)} "
                         f"written ({trace_formats.FORMATS[dst.suffix.lower()][0]})")
    return written


def convert_trace(src, dst, *, channel: str = "vcan0") -> int:
    """Convert a trace between formats by suffix (`write_frames`); returns the number of
    frames in the written file. Timestamps are kept to the ns (.log: to the us) or as
    python-can's writers keep them; error and remote frames are not converted."""
    src, dst = Path(src), Path(dst)
    if dst.exists() and src.exists() and dst.resolve() == src.resolve():
        raise ValueError(f"trace file {dst}: the source itself (choose another name)")
    messages = [m for m in read_trace(src) if not (m.is_error_frame or m.is_remote_frame)]
    return write_frames(dst, [(int(round(m.timestamp * 1e9)), m.arbitration_id, m.data, m.is_fd,
                               m.is_fd and m.bitrate_switch) for m in messages], channel=channel)
