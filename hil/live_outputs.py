"""A bus run's outputs written while it runs: the trace and the signals' columns.

The nodes stream what they record into the run's parts directory as they go (per-tick
rows, hil.nodes.sink; the frames each sent, hil.nodes.bus_nodes.SentFrames; the host's
own DriveCommands the same way). `LiveOutputs` tails those files from a thread of the
host, every PUMP_PERIOD:

- `trace.log` / `trace.blf`: the frames of every sender merged in canonical order
  (hil.nodes.recorder.TraceMerger, the merge of merge_trace, pass by pass) up to the
  newest tick every sender's log is complete for, handed to the OS at each pass
  (`TraceWriter.sync`): a run killed at any instant, the host included, leaves a log
  that reads up to its last complete line;
- the signals of signals.npz, one file per column in PARTS/signals/, one row per tick
  both nodes have recorded, or one every `every` ticks (`hil run --record-every N`).

A file that cannot be written (a full disk, a file-size limit) does not end the thread:
the failure is kept (`error`, a WriteError naming the file, for the host to end the run
with) and the other outputs go on as far as they can (hil.wire.trace.FrameRecorder drops
the failed trace file; a failed column cuts every column back to the rows all have).

So the host's memory stays flat with the run's length (it holds a window of frames and
rows, never the run), and what is left when the run ends is the last pass's worth:
`finish()` merges and writes the rest and returns a `ColumnStore` of the signals (read
from the column files in chunks: signals.npz is streamed into place from them,
`ColumnStore.write_npz`).
"""
from __future__ import annotations

import json
import os
import threading
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.lib import format as npy_format

from hil.errors import WriteError
from hil.nodes.recorder import TraceMerger
from hil.nodes.sink import Tail

PUMP_PERIOD = 0.2       # [s] between passes over the parts
ROW_HOLD = 32_768       # rows a node's buffer holds before its file is read further
COLUMN_CHUNK = 1 << 18  # values read from a column file at a time
NEVER = 1 << 62         # more rows than any run has


class _Rows:
    """A node's RowSink file (`NAME.json` columns, `NAME.f64` rows) read as it grows."""

    def __init__(self, parts: Path, name: str):
        self.parts, self.name = Path(parts), name
        self.columns = None
        self.tail = None
        self.pending = None

    def ready(self) -> bool:
        if self.columns is None:
            try:
                self.columns = tuple(json.loads((self.parts / f"{self.name}.json").read_text())["columns"])
            except (FileNotFoundError, ValueError, KeyError):  # not written yet, or half
                return False
            self.tail = Tail(self.parts / f"{self.name}.f64", 8 * len(self.columns))
            self.pending = np.zeros((0, len(self.columns)))
        return True

    def read(self) -> bool:
        """Rows up to ROW_HOLD pending; True if the file has nothing more now."""
        if not self.columns:  # a node without columns: no rows to wait for
            return True
        while len(self.pending) < ROW_HOLD:
            raw = self.tail.read()
            if not raw:
                return True
            rows = np.frombuffer(raw, dtype=np.float64).reshape(-1, len(self.columns))
            self.pending = np.concatenate([self.pending, rows])
        return False

    @property
    def available(self) -> int:
        return len(self.pending) if self.columns else NEVER

    def take(self, n: int) -> np.ndarray:
        if not self.columns:
            return np.zeros((n, 0))
        rows, self.pending = self.pending[:n], self.pending[n:]
        return rows


class LiveSignals:
    """signals.npz's columns, appended as both nodes' rows come: t, ref, the plant's
    rows, the firmware's probes (fw_*), as hil.nodes.inprocess.assemble_signals makes
    them, one row per tick both have, or every `every`-th tick."""

    def __init__(self, parts: Path, scenario, host, every: int = 1):
        self.dir = Path(parts) / "signals"
        self.dir.mkdir(exist_ok=True)
        self.tick, self.host, self.every = scenario.tick, host, int(every)
        self.plant, self.fw = _Rows(parts, "plant"), _Rows(parts, "firmware")
        self.names: list[str] | None = None
        self.files: list | None = None
        self.ticks = 0  # ticks both nodes have recorded, taken
        self.rows = 0   # rows written to the columns
        self.failed: WriteError | None = None  # a column could not be written: no more rows

    def _open(self) -> bool:
        if self.names is None:
            if not (self.plant.ready() and self.fw.ready()):
                return False
            self.names = ["t", "ref", *self.plant.columns, *(f"fw_{c}" for c in self.fw.columns)]
            self.files = [open(self.dir / f"{i}.f64", "wb") for i in range(len(self.names))]
        return True

    def pump(self, final: bool = False) -> None:
        if self.failed is not None or not self._open():
            return
        while True:
            ended = self.plant.read() & self.fw.read()
            n = min(self.plant.available, self.fw.available)
            if n == NEVER:  # neither node has columns: nothing to align on
                n = 0
            if n:
                self._write(self.plant.take(n), self.fw.take(n))
            # final: on until one side has nothing more (the other's extra rows, after a
            # failure, are dropped: the signals cover the ticks both have)
            if not final or ended or n == 0:
                break
        for f in self.files:
            self._guarded(f.flush, f.name)

    def _guarded(self, write, path) -> bool:
        """Run a write of the columns; after an OSError every column is cut back to the
        rows they all hold, the files closed, and the WriteError raised (once)."""
        try:
            write()
            return True
        except OSError as exc:
            self.failed = WriteError.of(exc, path)
        for f in self.files:
            try:
                f.close()
            except OSError:
                pass
            try:
                os.truncate(f.name, 8 * self.rows)
            except OSError:
                pass
        raise self.failed

    def _write(self, plant_rows: np.ndarray, probe_rows: np.ndarray) -> None:
        n = len(plant_rows)
        ticks = np.arange(self.ticks, self.ticks + n)
        keep = ticks % self.every == 0
        ticks = ticks[keep]
        self.ticks += n
        if not len(ticks):
            return
        columns = [ticks * self.tick, self.host.reference_at_tick(ticks)]
        columns += [plant_rows[keep, i] for i in range(plant_rows.shape[1])]
        columns += [probe_rows[keep, i] for i in range(probe_rows.shape[1])]
        for f, values in zip(self.files, columns):
            self._guarded(lambda: f.write(np.ascontiguousarray(values, dtype=np.float64).tobytes()), f.name)
        self.rows += len(ticks)

    def store(self) -> "ColumnStore":
        if self.files is not None and self.failed is None:
            for f in self.files:
                self._guarded(f.close, f.name)
        return ColumnStore(self.dir, self.names or [], self.rows)


class Column:
    """One signal of a ColumnStore: `len()`, indexing and slicing (read from its file,
    so the host holds what it reads, not the run), `np.asarray` (the whole column)."""

    def __init__(self, path: Path, n: int):
        self.path, self.n = Path(path), int(n)

    def __len__(self) -> int:
        return self.n

    def _read(self, start: int, count: int) -> np.ndarray:
        if count <= 0:
            return np.zeros(0)
        with open(self.path, "rb") as f:
            return np.fromfile(f, dtype=np.float64, count=count, offset=8 * start)

    def __getitem__(self, key):
        if isinstance(key, slice):
            start, stop, step = key.indices(self.n)
            if step == 1:
                return self._read(start, stop - start)
            if step < 0:
                return np.asarray(self)[key]
            if step >= COLUMN_CHUNK:
                return np.array([self._read(i, 1)[0] for i in range(start, stop, step)])
            size = COLUMN_CHUNK - COLUMN_CHUNK % step  # a whole number of steps a chunk
            picked = [self._read(a, min(size, stop - a))[::step] for a in range(start, stop, size)]
            return np.concatenate(picked) if picked else np.zeros(0)
        i = int(key)
        if i < 0:
            i += self.n
        if not 0 <= i < self.n:
            raise IndexError(f"signal index {key} out of range ({self.n} rows)")
        return self._read(i, 1)[0]

    def chunks(self, size: int = COLUMN_CHUNK):
        for a in range(0, self.n, size):
            yield self._read(a, min(size, self.n - a))

    def __array__(self, dtype=None, copy=None):
        a = self._read(0, self.n)
        return a if dtype is None else a.astype(dtype)


class ColumnStore(Mapping):
    """The signals of a bus run as column files: name -> Column. A name that two columns
    share (the SynRM's i_d, i_q: the state at the tick's start, then the output at its
    end) is its last column, as in the in-process runs' dict of signals."""

    def __init__(self, directory: Path, names, n: int):
        self.dir, self.names, self.n = Path(directory), list(names), int(n)
        self._file = {name: i for i, name in enumerate(self.names)}  # the last column of a name

    def __getitem__(self, name) -> Column:
        try:
            i = self._file[name]
        except KeyError:
            raise KeyError(name) from None
        return Column(self.dir / f"{i}.f64", self.n)

    def __iter__(self):
        return iter(self._file)

    def __len__(self) -> int:
        return len(self._file)

    def write_npz(self, path) -> None:
        """signals.npz (np.savez's layout: one .npy per column, stored) streamed from the
        column files, a chunk at a time."""
        with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
            for name, i in self._file.items():
                with zf.open(f"{name}.npy", "w", force_zip64=True) as dst:
                    npy_format.write_array_header_1_0(
                        dst, {"descr": npy_format.dtype_to_descr(np.dtype(np.float64)),
                              "fortran_order": False, "shape": (self.n,)})
                    with open(self.dir / f"{i}.f64", "rb") as src:
                        left = 8 * self.n  # the rows every column holds
                        while left:
                            chunk = src.read(min(left, 1 << 20))
                            if not chunk:
                                break
                            dst.write(chunk)
                            left -= len(chunk)


class LiveOutputs:
    """The trace and the signals of a bus run, written by a thread while it runs."""

    def __init__(self, parts: Path, trace, scenario, host, every: int = 1, before_pass=None):
        self.trace = TraceMerger(parts, trace)
        self.signals = LiveSignals(parts, scenario, host, every)
        self.before_pass = before_pass  # called first in each pass (the host's own log)
        self.error: BaseException | None = None  # the first failure (a WriteError: a file)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, daemon=True, name="hil-outputs")
        self._thread.start()

    def _pass(self, final: bool) -> None:
        with self._lock:
            for pump in (self.trace.pump, self.signals.pump):
                while True:  # a failed file raises once, then is dropped: the pass goes on
                    try:
                        pump(final)
                        break
                    except WriteError as exc:
                        self.failed(exc)

    def _run(self) -> None:
        try:
            while not self._stop.wait(PUMP_PERIOD):
                self._pass(False)
        except BaseException as exc:  # reported by finish(); the final pass tries again
            self.error = exc

    def failed(self, exc: WriteError) -> None:
        if self.error is None:
            self.error = exc

    def finish(self) -> "ColumnStore":
        """Stop the thread, merge and write everything left (the logs are complete now),
        close the trace; the signals' ColumnStore."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self._pass(True)
        self.trace.close()
        try:
            return self.signals.store()
        except WriteError as exc:
            self.failed(exc)
            return self.signals.store()
