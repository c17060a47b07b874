"""The pieces that write a bus run's outputs while it runs (hil/live_outputs.py,
hil/wire/trace.py): the signals' column files and their reading in chunks, signals.npz
streamed from them, the metrics computed a chunk at a time, a trace synced to the OS
without changing its bytes, and the cut of a torn log line.
"""
import numpy as np
import pytest

import hil.live_outputs as live
from hil.live_outputs import ColumnStore
from hil.report import tracking_metrics
from hil.wire.trace import TraceWriter, cut_torn_line


def column_store(tmp_path, columns: dict) -> ColumnStore:
    names = list(columns)
    n = len(next(iter(columns.values())))
    for i, name in enumerate(names):
        np.asarray(columns[name], dtype=np.float64).tofile(tmp_path / f"{i}.f64")
    return ColumnStore(tmp_path, names, n)


@pytest.fixture
def small_chunks(monkeypatch):
    monkeypatch.setattr(live, "COLUMN_CHUNK", 64)  # every read crosses chunk boundaries


def test_a_column_reads_like_the_array_it_holds(tmp_path, small_chunks):
    rng = np.random.default_rng(3)
    values = rng.normal(size=1001)
    col = column_store(tmp_path, {"x": values})["x"]
    assert len(col) == 1001 and col[-1] == values[-1] and col[0] == values[0]
    for key in (slice(None, None, 7), slice(3, 500, 13), slice(10, 20), slice(None, None, 100),
                slice(None, None, -3), slice(990, None), slice(5, 5)):
        assert np.array_equal(col[key], values[key]), key
    assert np.array_equal(np.asarray(col), values)
    assert np.array_equal(np.concatenate(list(col.chunks(50))), values)
    with pytest.raises(IndexError):
        col[1001]


def test_signals_npz_streamed_from_the_columns_is_what_np_savez_writes(tmp_path):
    columns = {"t": np.arange(5000) * 1e-4, "w_M": np.sin(np.arange(5000)), "empty_name_ok": np.ones(5000)}
    store = column_store(tmp_path, columns)
    store.write_npz(tmp_path / "a.npz")
    np.savez(tmp_path / "b.npz", **columns)
    a, b = np.load(tmp_path / "a.npz"), np.load(tmp_path / "b.npz")
    assert a.files == b.files == list(columns)
    for name in a.files:
        assert a[name].dtype == b[name].dtype and np.array_equal(a[name], b[name])
    ColumnStore(tmp_path, [], 0).write_npz(tmp_path / "none.npz")
    assert np.load(tmp_path / "none.npz").files == []


def test_a_name_two_columns_share_is_its_last_column_as_in_process(tmp_path, recwarn):
    """The SynRM's rows hold i_d twice (the tick's start state, then its end output): the
    bus run's signals, like the in-process runs' dict, keep the last, once."""
    names = ["t", "i_d", "w_M", "i_d"]
    for i, values in enumerate(([0.0, 1.0], [1.0, 2.0], [5.0, 6.0], [1.5, 2.5])):
        np.asarray(values).tofile(tmp_path / f"{i}.f64")
    store = ColumnStore(tmp_path, names, 2)
    in_process = {name: np.asarray(v) for name, v in zip(names, ([0.0, 1.0], [1.0, 2.0], [5.0, 6.0], [1.5, 2.5]))}
    assert list(store) == list(in_process) == ["t", "i_d", "w_M"] and len(store) == 3
    assert np.array_equal(np.asarray(store["i_d"]), [1.5, 2.5])
    store.write_npz(tmp_path / "signals.npz")
    npz = np.load(tmp_path / "signals.npz")
    assert npz.files == ["t", "i_d", "w_M"] and np.array_equal(npz["i_d"], [1.5, 2.5])
    assert not [w for w in recwarn if "Duplicate name" in str(w.message)]


def test_metrics_from_columns_in_chunks_equal_those_of_the_arrays(tmp_path, monkeypatch):
    monkeypatch.setattr("hil.report.METRICS_CHUNK", 97)
    n = 10_001
    t = np.arange(n) * 1e-4
    ref = np.where(t < 0.3, 50.0, 100.0)
    w = ref - 5.0 * np.exp(-t / 0.05) + 0.01 * np.sin(2000 * t)
    arrays = {"t": t, "ref": ref, "w_M": w}
    a = tracking_metrics(column_store(tmp_path, arrays), "speed")
    b = tracking_metrics(arrays, "speed")
    err = w - ref
    assert a.keys() == b.keys()
    for key in a:
        assert a[key] == (b[key] if isinstance(b[key], str) else pytest.approx(b[key], rel=1e-12)), key
    assert a["error_rms"] == pytest.approx(np.sqrt(np.mean(err ** 2)), rel=1e-12)
    assert a["second_half_error_max_abs"] == pytest.approx(np.max(np.abs(err[t >= t[-1] / 2])))
    assert tracking_metrics({"t": np.zeros(0)}, "speed") == {}


def test_a_synced_trace_has_every_frame_in_its_log_and_the_same_blf(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    ticks = np.arange(5000) // 2
    ids = np.where(np.arange(5000) % 2 == 0, 0x20, 0x10)
    lengths = np.where(ids == 0x20, 16, 12)
    data = (np.arange(5000 * 16) % 251).astype(np.uint8).reshape(5000, 16)
    with TraceWriter(tmp_path / "a", capacity=256) as plain:
        plain.record_ticks(ticks, ids, lengths, data)
    with TraceWriter(tmp_path / "b", capacity=256) as synced:
        for a in range(0, 5000, 333):  # uneven pieces, a sync after each
            synced.record_ticks(ticks[a:a + 333], ids[a:a + 333], lengths[a:a + 333], data[a:a + 333])
            synced.sync()
            log = (tmp_path / "b" / "trace.log").read_bytes()
            assert log.count(b"\n") == min(a + 333, 5000) and log.endswith(b"\n")
    for name in ("trace.log", "trace.blf"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


def test_a_torn_last_line_is_cut(tmp_path):
    log = tmp_path / "trace.log"
    whole = b"(1.000000) vcan0 020##1AABB\n(1.000100) vcan0 010##1CCDD\n"
    log.write_bytes(whole + b"(1.000200) vcan0 02")
    assert cut_torn_line(log) and log.read_bytes() == whole
    assert not cut_torn_line(log) and log.read_bytes() == whole
    log.write_bytes(b"(1.0000")
    assert cut_torn_line(log) and log.read_bytes() == b""


def test_a_long_run_is_plotted_as_the_envelope_of_its_spans(tmp_path, monkeypatch):
    import hil.plots as plots

    monkeypatch.setattr(plots, "BUCKETS", 100)
    monkeypatch.setattr(plots, "_CHUNK_BUCKETS", 7)
    n = 100_003
    t = np.arange(n) * 1e-4
    x = np.sin(t)
    x[54_321] = 9.0  # one tick's spike survives the decimation
    store = column_store(tmp_path, {"t": t, "x": x})
    view = plots.plot_view(store)
    assert len(view["x"]) == len(view["t"]) <= 2 * 101
    assert view["x"].max() == 9.0 and view["x"].min() == x.min()
    assert view["t"][0] == 0.0 and view["t"][-1] == t[-1] and np.all(np.diff(view["t"]) >= 0)
    short = plots.plot_view({"t": t[:150], "x": x[:150]})
    assert np.array_equal(short["x"], x[:150])
