"""Per-tick signal rows streamed to disk, so a node that dies keeps what it recorded.

A node writes `NAME.json` (the column names) and appends float64 rows to `NAME.f64`,
flushing every `flush_rows` rows: memory stays flat however long the run, and a node
killed with SIGKILL loses at most the last unflushed rows. `read_rows` reads whole rows
back (a torn last row is dropped); `Tail` reads such a file while it grows.

A compiled loop (hil.nodes.compiled_steps) writes rows straight into `buffer` from row
`filled` on, advances `filled`, and calls `flush()` when the buffer is full.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hil import resident
from hil.errors import WriteError


class Streamed:
    """A buffer of records a node appends to and a file it streams them to: `filled`
    records are waiting; `flush()` writes them (`_take` gives their bytes and resets
    what needs resetting), `close()` flushes and closes. RowSink and
    hil.nodes.bus_nodes.SentFrames are the two."""

    _file = None
    filled = 0
    failed = None  # the WriteError of a write that failed: nothing more is written

    def _take(self, n: int) -> bytes:
        raise NotImplementedError

    def flush(self) -> None:
        """Write the waiting records. A failed write (a full disk) raises a WriteError
        naming the file, once; the file then stays as it was (whole records are read
        from it, hil.nodes.sink.Tail) and later records are dropped."""
        data = self._take(self.filled) if self.filled else b""
        self.filled = 0
        if self.failed is not None:
            return
        try:
            self._file.write(data)
            self._file.flush()
        except OSError as exc:
            self.failed = WriteError.of(exc, self._file.name)
            raise self.failed from None

    def close(self) -> None:
        if not self._file.closed:
            try:
                self.flush()
            finally:
                try:
                    self._file.close()
                except OSError:  # a failed write's bytes, still in the buffer
                    pass


class RowSink(Streamed):
    def __init__(self, directory, name: str, columns, flush_rows: int = 1000):
        self.path = Path(directory) / f"{name}.f64"
        self.columns = tuple(columns)
        (Path(directory) / f"{name}.json").write_text(json.dumps({"columns": list(self.columns)}))
        self._file = open(self.path, "wb")
        # resident now: a compiled (real-time) loop writes it tick by tick (hil.resident)
        self.buffer = resident.zeros((flush_rows, max(len(self.columns), 1)), dtype=np.float64)
        self.filled = 0  # rows of `buffer` not written to the file yet
        self.rows = 0    # rows written to the file

    def add(self, row) -> None:
        self.buffer[self.filled, :len(self.columns)] = row
        self.filled += 1
        if self.filled == self.buffer.shape[0]:
            self.flush()

    def _take(self, n: int) -> bytes:
        self.rows += n
        return self.buffer[:n, :len(self.columns)].tobytes()


class Tail:
    """A file another process appends fixed-size records to, read as it grows (whole
    records only: a record being written is read at the next call)."""

    def __init__(self, path: Path, itemsize: int):
        self.path, self.itemsize = Path(path), int(itemsize)
        self._file = None
        self._rest = b""

    def read(self, records: int = 16_384) -> bytes:
        if self._file is None:
            try:
                self._file = open(self.path, "rb")
            except FileNotFoundError:
                return b""
        raw = self._rest + self._file.read(records * self.itemsize)
        whole = len(raw) // self.itemsize * self.itemsize
        self._rest = raw[whole:]
        return raw[:whole]

    def close(self) -> None:
        if self._file is not None:
            self._file.close()


def read_rows(directory, name: str) -> dict[str, np.ndarray]:
    """The columns a RowSink wrote, as arrays of whole rows ({} if nothing was written)."""
    meta = Path(directory) / f"{name}.json"
    data = Path(directory) / f"{name}.f64"
    if not meta.exists() or not data.exists():
        return {}
    columns = json.loads(meta.read_text())["columns"]
    raw = np.fromfile(data, dtype=np.float64)
    width = max(len(columns), 1)
    rows = raw[: (raw.size // width) * width].reshape(-1, width)
    return {c: rows[:, i].copy() for i, c in enumerate(columns)}
