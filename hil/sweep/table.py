"""The table of a sweep: one row a point, written as sweep.parquet and sweep.csv.

Rows are ordered by point index and columns by a fixed rule (the point and its key, the
swept parameters in the order given, the outcome columns, the other computed columns in
the order the first rows bring them, then the measured times), so the same sweep gives
the same table whatever the number of workers and the order they finish in. Floats are
written in the CSV as Python's repr (they read back to the same value); an empty cell is
a missing value. sweep.parquet (pyarrow) is the table a rerun reads to skip done points.
"""
from __future__ import annotations

import csv
import importlib
import math
from pathlib import Path

from hil.sweep.point import is_measured

PARQUET = "sweep.parquet"
CSV = "sweep.csv"
LEAD = ("point", "key")
OUTCOME_COLUMNS = ("outcome", "error", "trip", "trip_time", "ticks")


def columns(rows: list[dict], params: list[str]) -> list[str]:
    """The table's column order for `rows` (sorted by point) swept over `params`."""
    fixed = list(LEAD) + list(params) + list(OUTCOME_COLUMNS)
    seen = set(fixed)
    computed, measured = [], []
    for row in rows:
        for c in row:
            if c not in seen:
                seen.add(c)
                (measured if is_measured(c) else computed).append(c)
    return fixed + computed + measured


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def write_table(out: Path, rows: list[dict], params: list[str]) -> list[str]:
    """sweep.parquet and sweep.csv of `rows` in `out` (each replaced atomically); the
    columns written."""
    rows = sorted(rows, key=lambda r: r["point"])
    cols = columns(rows, params)
    tmp = out / (CSV + ".tmp")
    with tmp.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(cols)
        for row in rows:
            writer.writerow([_cell(row.get(c)) for c in cols])
    tmp.replace(out / CSV)
    _write_parquet(out / PARQUET, rows, cols)
    return cols


def load_writer() -> None:
    """Import the parquet writer (pyarrow: about 0.2 s) now, at a sweep's start, rather
    than at the first write of the table, after its last point."""
    importlib.import_module("pyarrow.parquet")


def _write_parquet(path: Path, rows: list[dict], cols: list[str]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrays = []
    for c in cols:
        values = [row.get(c) for row in rows]
        try:
            arrays.append(pa.array(values))
        except (pa.ArrowInvalid, pa.ArrowTypeError):  # mixed kinds: the table keeps text
            arrays.append(pa.array([None if v is None else _cell(v) for v in values]))
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(pa.table(arrays, names=cols), tmp)
    tmp.replace(path)


def read_table(out: Path) -> list[dict]:
    """The rows of an existing table in `out` (sweep.parquet, else sweep.csv), or []."""
    path = out / PARQUET
    if path.is_file():
        import pyarrow.parquet as pq

        try:
            return pq.read_table(path).to_pylist()
        except Exception:  # unreadable (a sweep killed while writing it): the CSV, if any
            pass
    path = out / CSV
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return [{k: _parse(v) for k, v in row.items()} for row in csv.DictReader(f)]


def _parse(text: str):
    if text == "":
        return None
    if text in ("true", "false"):
        return text == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def same_values(a, b) -> bool:
    """Cell equality with NaN equal to NaN (a diverged point's metrics)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b
