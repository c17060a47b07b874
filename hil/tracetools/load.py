"""Reading a trace file into numpy arrays, damage included (hil/tracetools).

`load_trace(path)` reads any file python-can's `LogReader` reads (.log candump, .blf,
.asc, ...) and returns a `Trace`: one row per frame in file order (timestamps, IDs,
lengths, payloads, FD and BRS flags) plus the problems met while reading, each with its position
(the frame's 1-based number in the file). A damaged file is not a traceback:

- .log: a last line without its newline is a cut frame (dropped, reported);
- .asc: a last line without its newline that python-can cannot read, or that holds
  fewer data bytes than its frame's length, is a cut frame (dropped, reported); a file
  without "End TriggerBlock" is whole otherwise (can-utils' log2asc writes none);
- .blf: fewer objects than the header announces (python-can stops at a cut container);
- any reader error in the middle of a file ends the reading there, reported.

Frame ticks (`Trace.ticks`): PlantSample and GateCommand carry theirs (payload bytes 0-3);
the 1 kHz frames get the tick of their timestamp, mapped through the 10 kHz frames
(trace time is T0 + k Ts in the harness's traces; candump and ASC traces have other
origins, hence the mapping rather than a fixed T0).
"""
from __future__ import annotations

import io
import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import can
import numpy as np

from hil.errors import TraceError
from hil.nodes.rules import frame_ticks
from hil.wire import frames
from hil.wire.trace_formats import require_package

MAX_DATA = 64  # [bytes] CAN FD payload
TICK_IDS = (frames.PLANT_SAMPLE_ID, frames.GATE_COMMAND_ID)  # frames that carry their tick


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a trace, at a position: `frame` is 1-based in file order."""

    kind: str          # truncated | unreadable | length | crc | gap | order | duplicate | time
    frame: int | None  # 1-based frame number in the file (None: the file as a whole)
    message: str       # one line, naming the position
    tick: int | None = None

    def __str__(self) -> str:
        return self.message


@dataclass
class Trace:
    """The frames of one trace file, in file order."""

    path: Path
    t: np.ndarray        # float64 [s] timestamps as the file has them
    can_id: np.ndarray   # int64
    length: np.ndarray   # int64 [bytes]
    data: np.ndarray     # uint8 [n, 64]
    is_fd: np.ndarray    # bool: CAN FD frame
    brs: np.ndarray      # bool: bit rate switch (CAN FD frames only; False for classic)
    problems: list = field(default_factory=list)  # Problems met while reading

    def __len__(self) -> int:
        return len(self.t)

    def payload(self, i: int) -> bytes:
        return self.data[i, :self.length[i]].tobytes()

    @property
    def truncated(self) -> bool:
        return any(p.kind in ("truncated", "unreadable") for p in self.problems)

    @cached_property
    def tick_in_payload(self) -> np.ndarray:
        """The u32 tick of PlantSample/GateCommand frames long enough to hold one, else -1."""
        ticks = np.full(len(self), -1, dtype=np.int64)
        sel = np.isin(self.can_id, TICK_IDS) & (self.length >= 4)
        ticks[sel] = frame_ticks(np.ascontiguousarray(self.data[sel]))
        return ticks

    @cached_property
    def tick_period(self) -> float | None:
        """[s] trace time per tick, from the 10 kHz frames (None without two distinct ticks)."""
        k = self.tick_in_payload
        sel = np.nonzero(k >= 0)[0]
        if len(sel) < 2 or k[sel[-1]] == k[sel[0]]:
            return None
        span = (self.t[sel[-1]] - self.t[sel[0]]) / (k[sel[-1]] - k[sel[0]])
        return float(span) if span > 0 else None

    @cached_property
    def ticks(self) -> np.ndarray:
        """Tick of every frame: its own for 10 kHz frames, its timestamp's for the others
        (-1 when the trace has no 10 kHz frames to map time to ticks)."""
        ticks = self.tick_in_payload.copy()
        ts = self.tick_period
        known = np.nonzero(ticks >= 0)[0]
        if ts is None or len(known) == 0:
            return ticks
        t_ref, k_ref = self.t[known[0]], ticks[known[0]]
        rest = ticks < 0
        ticks[rest] = np.rint(k_ref + (self.t[rest] - t_ref) / ts).astype(np.int64)
        return ticks

    def select(self, keep: np.ndarray) -> "Trace":
        """A new Trace of the frames where `keep` (bool mask) is true; problems kept."""
        return Trace(self.path, self.t[keep], self.can_id[keep], self.length[keep],
                     self.data[keep], self.is_fd[keep], self.brs[keep], list(self.problems))


def _messages(path: Path, problems: list) -> list:
    """python-can's messages of the file, stopping (reported) at a reader error."""
    try:
        require_package(path)
        reader = can.LogReader(path)
    except ValueError as err:
        raise TraceError(f"trace file {path}: {err}") from None
    except Exception as err:  # a header python-can cannot parse
        raise TraceError(f"trace file {path}: unreadable ({type(err).__name__}: {err})") from None
    out = []
    with reader:
        try:
            for msg in reader:
                out.append(msg)
        except Exception as err:  # zlib error in a cut BLF container, a garbled line...
            problems.append(Problem("unreadable", len(out) + 1,
                                    f"{path.name}: unreadable from frame {len(out) + 1} on "
                                    f"({type(err).__name__}: {err}); {len(out)} frames read"))
    return out


def _check_log_end(path: Path, messages: list, problems: list) -> None:
    raw = path.read_bytes()
    if raw and not raw.endswith(b"\n"):
        last_line = raw.rsplit(b"\n", 1)[-1]
        n_lines = sum(1 for line in raw.split(b"\n") if line.startswith(b"("))
        if last_line.startswith(b"(") and len(messages) == n_lines:
            messages.pop()  # python-can parsed the cut line into a short frame
        line_no = raw.count(b"\n") + 1
        problems.append(Problem("truncated", len(messages) + 1,
                                f"{path.name}: truncated: line {line_no} "
                                f"(frame {len(messages) + 1}) is cut short and was dropped"))


def _check_asc_end(path: Path, messages: list, problems: list) -> None:
    """A cut .asc ends in an open line (no newline) that python-can could not read or
    read short of its frame's length: that frame is dropped and the cut reported. Without
    an open last line the file is whole, with "End TriggerBlock" (Vector's tools,
    python-can) or without it (can-utils' log2asc writes none)."""
    with open(path, "rb") as f:
        f.seek(0, 2)
        size = f.tell()
        f.seek(max(0, size - _ASC_TAIL))
        tail = f.read()
        f.seek(0)
        head = f.read(_ASC_TAIL)
    if not tail or tail.endswith(b"\n") or b"\n" not in tail:
        return
    last_line = tail.rsplit(b"\n", 1)[1].decode("ascii", "replace").strip()
    if last_line.lower().startswith("end trig") or not last_line:
        return  # cut inside the closing line: every frame is whole
    cut_at = len(messages) + 1
    if problems and problems[-1].kind == "unreadable":
        # python-can stopped: on the open last line (a cut) or on an earlier, garbled one
        if _asc_frame_of_line(head, last_line) is _UNREADABLE:
            problems.pop()
            problems.append(Problem("truncated", cut_at,
                                    f"{path.name}: truncated: the last line (frame {cut_at}) "
                                    f"is cut short and was dropped"))
        return
    msg = _asc_frame_of_line(head, last_line)
    if msg is None:
        if not _ASC_FRAME_START.match(last_line):
            return  # the last line is no frame (a comment, an event): nothing is cut
    elif msg is _UNREADABLE or not messages \
            or _asc_line_whole(last_line, msg, b"base dec" not in head.lower()):
        return
    else:
        messages.pop()
    problems.append(Problem("truncated", len(messages) + 1,
                            f"{path.name}: truncated: the last line (frame {len(messages) + 1}) "
                            f"is cut short and was dropped"))


# an open line python-can reads nothing from is a cut frame when it holds no more than
# the start of one: a timestamp, then nothing, a channel number or (part of) "CANFD"
_ASC_FRAME_START = re.compile(r"^\d+(\.\d*)?(\s+(\d+(\s.*)?|C(A(N(F(D(\s.*)?)?)?)?)?))?$",
                              re.IGNORECASE)
_ASC_TAIL = 4096  # [bytes] read at each end of an .asc: the header lines, the last line
_UNREADABLE = object()


def _asc_frame_of_line(head: bytes, line: str):
    """The frame python-can reads from one .asc line under the file's own "base" header
    line (hex or dec numbers), None for a line that holds none, _UNREADABLE when the
    line makes python-can fail."""
    base = next((ln for ln in head.decode("ascii", "replace").splitlines()
                 if ln.strip().lower().startswith("base ")), "base hex  timestamps absolute")
    try:
        # the events line ends python-can's header (it drops the first line after one)
        found = list(can.ASCReader(io.StringIO(f"{base}\nno internal events logged\n{line}\n")))
    except Exception:
        return _UNREADABLE
    return found[-1] if found else None


def _asc_line_whole(line: str, msg, hex_base: bool) -> bool:
    """True when an .asc frame line holds every data byte of its frame, each whole.

    The data bytes sit at fixed fields: `T CH ID DIR d DLC B0 ...` (classic),
    `T CANFD CH DIR ID [NAME] BRS ESI DLC LEN B0 ...` (FD); fields after the data
    (durations, bit timing) may be cut without loss. A last byte cut to one hex digit
    still parses, so the byte that ends the line must have both."""
    if msg.is_remote_frame or msg.is_error_frame:
        return True
    if len(msg.data) < _declared_length(msg):
        return False
    tokens = line.split()
    if len(tokens) > 1 and tokens[1].upper() == "CANFD":
        start = 9 if tokens[5].isdigit() else 10
    else:
        start = 6
    end = start + len(msg.data)
    return not (hex_base and len(tokens) == end and len(tokens[-1]) < 2)


def _declared_length(msg) -> int:
    """[bytes] the data length a message declares: python-can's `dlc` is already a byte
    count for CAN FD (ASC's data-length field, BLF's valid-bytes field), at most 8 classic."""
    return msg.dlc if msg.is_fd else min(msg.dlc, 8)


def _check_blf_end(path: Path, messages: list, problems: list) -> None:
    try:
        header = can.BLFReader(path)
    except Exception:
        return
    announced = int(getattr(header, "object_count", 0) or 0)
    file_size = int(getattr(header, "file_size", 0) or 0)
    header.stop()
    actual_size = path.stat().st_size
    if announced and len(messages) < announced:
        problems.append(Problem("truncated", len(messages) + 1,
                                f"{path.name}: truncated: the header announces {announced} "
                                f"frames, {len(messages)} are readable (cut after frame "
                                f"{len(messages)})"))
    elif file_size and actual_size < file_size:
        problems.append(Problem("truncated", len(messages) + 1,
                                f"{path.name}: truncated: {actual_size} of {file_size} bytes "
                                f"(cut after frame {len(messages)})"))


def load_trace(path) -> Trace:
    """Every frame of a trace file as numpy arrays, with the reading problems found."""
    path = Path(path)
    if not path.is_file():
        raise TraceError(f"trace file {path} does not exist")
    problems: list = []
    messages = _messages(path, problems)
    suffix = path.suffix.lower()
    if suffix == ".log":
        _check_log_end(path, messages, problems)
    elif suffix == ".asc":
        _check_asc_end(path, messages, problems)
    elif suffix == ".blf" and not problems:
        _check_blf_end(path, messages, problems)
    messages = [m for m in messages if not m.is_error_frame and not m.is_remote_frame]
    n = len(messages)
    t = np.fromiter((m.timestamp for m in messages), dtype=np.float64, count=n)
    can_id = np.fromiter((m.arbitration_id for m in messages), dtype=np.int64, count=n)
    length = np.fromiter((len(m.data) for m in messages), dtype=np.int64, count=n)
    is_fd = np.fromiter((m.is_fd for m in messages), dtype=bool, count=n)
    brs = np.fromiter((m.is_fd and m.bitrate_switch for m in messages), dtype=bool, count=n)
    data = np.zeros((n, MAX_DATA), dtype=np.uint8)
    for i, m in enumerate(messages):
        data[i, :len(m.data)] = np.frombuffer(bytes(m.data), dtype=np.uint8)
    return Trace(path, t, can_id, length, data, is_fd, brs, problems)
