"""Decoding a trace's frames into signals through the DBC (hil/tracetools): `hil trace decode`.

`decode_trace(trace, names)` returns, per frame kind, columns of physical values (the
DBC's scaling, cantools decoding) plus `frame` (1-based position in the file), `t` [s]
from the first frame, `tick` and `crc_ok`. Frames not in the DBC are counted and skipped;
frames of the wrong length are skipped and counted too (they cannot be decoded).

`write_npz(columns, path)`: one array per `Frame.signal`; `write_csv(columns, path)`: one
row per frame in file order, a column per `Frame.signal`, empty where the row's frame has
no such signal.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hil.errors import ScenarioError
from hil.tracetools.inspect import crc_ok
from hil.tracetools.load import Trace
from hil.wire import frames
from hil.wire.dbc import database

META = ("frame", "t", "tick", "crc_ok")


@dataclass
class Decoded:
    columns: dict = field(default_factory=dict)  # frame name -> {column: np.ndarray}
    unknown: int = 0       # frames of IDs not in the DBC (skipped)
    wrong_length: int = 0  # DBC frames of the wrong length (skipped)


def frame_names(names) -> list[str]:
    """Check frame names against the DBC (all of them when `names` is empty)."""
    known = [m.name for m in database().messages]
    if not names:
        return known
    bad = [n for n in names if n not in known]
    if bad:
        raise ScenarioError(f"unknown frame {bad[0]!r} (the DBC has: {', '.join(known)})")
    return list(names)


def decode_trace(trace: Trace, names=()) -> Decoded:
    """Physical signal columns of the chosen frames (every DBC frame by default)."""
    chosen = frame_names(names)
    out = Decoded()
    good = crc_ok(trace)
    rel = trace.t - trace.t[0] if len(trace) else trace.t
    ticks = trace.ticks
    out.unknown = int(np.count_nonzero(~np.isin(trace.can_id, list(frames.FRAMES))))
    for message in database().messages:
        if message.name not in chosen:
            continue
        sel = np.nonzero(trace.can_id == message.frame_id)[0]
        right = sel[trace.length[sel] == message.length]
        out.wrong_length += len(sel) - len(right)
        rows = [message.decode(trace.data[i, :message.length].tobytes(), decode_choices=False)
                for i in right]
        cols = {"frame": right + 1, "t": rel[right], "tick": ticks[right], "crc_ok": good[right]}
        for signal in message.signals:
            cols[signal.name] = np.array([r[signal.name] for r in rows],
                                         dtype=np.float64 if (signal.scale != 1 or signal.offset)
                                         else np.int64)
        out.columns[message.name] = cols
    return out


def write_npz(decoded: Decoded, path) -> int:
    """Arrays `Frame.column` into an .npz file; returns the number of frames written."""
    arrays = {f"{name}.{col}": values for name, cols in decoded.columns.items()
              for col, values in cols.items()}
    np.savez(Path(path), **arrays)
    return sum(len(cols["frame"]) for cols in decoded.columns.values())


def write_csv(decoded: Decoded, path) -> int:
    """One row per frame in file order; returns the number of rows."""
    header = ["frame", "t", "tick", "name", "crc_ok"]
    signal_cols = [(name, col) for name, cols in decoded.columns.items()
                   for col in cols if col not in META]
    header += [f"{name}.{col}" for name, col in signal_cols]
    index = {key: 5 + j for j, key in enumerate(signal_cols)}
    rows = []
    for name, cols in decoded.columns.items():
        signals = [c for c in cols if c not in META]
        for r in range(len(cols["frame"])):
            row = [""] * len(header)
            row[0] = int(cols["frame"][r])
            row[1] = f"{cols['t'][r]:.9f}"
            row[2] = int(cols["tick"][r])
            row[3] = name
            row[4] = int(cols["crc_ok"][r])
            for col in signals:
                value = cols[col][r]
                row[index[(name, col)]] = repr(float(value)) if isinstance(value, np.floating) else int(value)
            rows.append(row)
    rows.sort(key=lambda row: row[0])
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(rows)
    return len(rows)
