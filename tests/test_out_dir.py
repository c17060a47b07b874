"""`hil run`'s output directory and its disk.

An output directory that cannot be written (under a file, a file itself, immutable,
on a read-only file system) is refused before anything starts: exit 2, one line naming
the directory and why, no node started, nothing created. A second run into a directory
another run holds is refused the same way, naming the holder's pid, and the first run
goes on undisturbed; a killed holder's lock goes with it. A disk that fills during a
run (a file-size limit: RLIMIT_FSIZE with SIGXFSZ ignored, so a write fails with EFBIG;
a full 2 MB tmpfs: ENOSPC) ends it with exit 1 and one line naming the file and the
error, report.json saying the run failed, trace.log readable up to its last complete
frame, the other outputs whole. Each `hil run` is a process with a bus directory of its
own, and none of its processes is left after it.
"""
import json
import os
import re
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hil.errors import OutDirError
from hil.out_dir import hold
from hil.wire.trace import read_trace
from run_processes import left_by

# [bytes] the file-size limit, crossed within the first 0.5 s simulated. Just under 4000
# firmware rows (16 float64, flushed 1000 at a time): the firmware's rows cross it at tick
# 4000, well before trace.log (some 112 bytes a tick) would at tick 4588
LIMIT = 4 * 128_000 - 1
# [bytes] a limit no file of a node's can reach within a 3 s run (its largest, the
# firmware's rows, 16 float64 a tick: 3.84 MB), and trace.asc (some 390 bytes a tick) does
# at about tick 10,700: the host's writer, whatever its lag behind the nodes
TRACE_LIMIT = 4 * 1024 * 1024
OUTPUTS = ["report.json", "signals.npz", "trace.blf", "trace.log"]  # of a --no-plot run


def hil_run(tmp_path, *args, limit=None, timeout=180):
    """`hil run ARGS` as a process (its bus directory in tmp_path), under a file-size
    limit if given; the CompletedProcess, its wall time and the processes it left."""
    env = dict(os.environ, HIL_CAN_DIR=str(tmp_path / "can"))

    def limited():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails: EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "hil", "run", "--no-progress", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=limited if limit else None)
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    done = subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)
    return done, time.monotonic() - t0, left_by(proc.pid)


@pytest.fixture(scope="module")
def warm():
    """numba's cache written for what the runs compile (the nodes' kernels and loops, the
    trace's formatters, the in-process runner) before any run under a file-size limit,
    where a cache file cannot be (some are larger)."""
    from hil.nodes.batch import run_batch
    from hil.nodes.node_main import warm_up
    from hil.scenario import load_scenario
    from hil.wire.trace import warm_up as trace_warm_up

    scenario = load_scenario("srm-loria", ["scenario.duration=0.001"])
    warm_up(scenario)
    trace_warm_up()
    run_batch(scenario, record_frames=True)


def one_line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    return lines[0]


def mount(*args) -> None:
    try:
        subprocess.run(["mount", *args], check=True, capture_output=True, timeout=10)
    except (OSError, subprocess.SubprocessError) as exc:
        pytest.skip(f"cannot mount a tmpfs here: {exc}")


@pytest.fixture
def unwritable(request, tmp_path):
    """(--out, the reason `hil run` must give, the directory to find unchanged)."""
    kind = request.param
    if kind == "under a file":
        (tmp_path / "f").write_text("x")
        yield tmp_path / "f" / "out", "cannot make the directory: Not a directory", tmp_path
    elif kind == "a file":
        (tmp_path / "f").write_text("x")
        yield tmp_path / "f", "is a file", tmp_path
    elif kind == "immutable":
        d = tmp_path / "imm"
        d.mkdir()
        if subprocess.run(["chattr", "+i", str(d)], capture_output=True).returncode != 0:
            pytest.skip("chattr +i is not supported here (file system or privileges)")
        try:
            yield d, "cannot write there: Operation not permitted", d
        finally:
            subprocess.run(["chattr", "-i", str(d)], capture_output=True)
    else:  # a read-only file system
        d = tmp_path / "ro"
        d.mkdir()
        mount("-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(d))
        try:
            yield d, "cannot write there: Read-only file system", d
        finally:
            subprocess.run(["umount", str(d)], capture_output=True)


@pytest.mark.parametrize("unwritable", ["under a file", "a file", "immutable", "read-only"],
                         indirect=True)
def test_unwritable_out_is_refused_before_anything_starts(tmp_path, unwritable):
    out, reason, where = unwritable
    before = sorted(p.name for p in where.iterdir())
    done, wall, left = hil_run(tmp_path, "--bus", "local", "--set", "scenario.duration=0.5",
                               "--out", str(out), timeout=60)
    assert done.returncode == 2, done.stderr
    assert one_line(done.stderr) == f"hil run: --out {out}: {reason}"
    assert "bus:" not in done.stdout  # no bus opened, no node started
    assert sorted(p.name for p in where.iterdir()) == before  # nothing created
    assert not (tmp_path / "can").exists() or not any((tmp_path / "can").iterdir())
    assert left == []


def test_second_run_into_the_same_out_is_refused(tmp_path, warm):
    out = tmp_path / "out"
    env = dict(os.environ, HIL_CAN_DIR=str(tmp_path / "can-a"))
    first = subprocess.Popen([sys.executable, "-m", "hil", "run", "--bus", "local", "--no-plot",
                              "--no-progress", "--set", "scenario.duration=5", "--out", str(out)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 120
        while not (out / ".parts").exists() and first.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)  # the first run holds the directory before it makes .parts
        assert first.poll() is None, first.communicate()
        second, wall, left = hil_run(tmp_path, "--bus", "local", "--no-plot",
                                     "--set", "scenario.duration=0.5", "--out", str(out), timeout=60)
        assert first.poll() is None, "the first run ended before the second was refused"
        assert second.returncode == 2, second.stderr
        assert one_line(second.stderr) == (f"hil run: --out {out}: another hil run (pid {first.pid}) "
                                           f"is writing there; one run at a time into a directory")
        assert "bus:" not in second.stdout and left == []
        stdout, stderr = first.communicate(timeout=120)
    finally:
        if first.poll() is None:
            first.kill()
            first.communicate()
    assert first.returncode == 0, stderr
    report = json.loads((out / "report.json").read_text())
    assert report["run"]["outcome"] == "completed" and report["run"]["ticks"] == 50_000
    assert sorted(p.name for p in out.iterdir()) == OUTPUTS  # no .parts, no lock file
    assert left_by(first.pid) == []
    # one after the other into the same directory, as before
    again, _, left = hil_run(tmp_path, "--in-process", "--no-plot", "--set", "scenario.duration=0.01",
                             "--out", str(out))
    assert again.returncode == 0, again.stderr
    assert json.loads((out / "report.json").read_text())["run"]["ticks"] == 100


def test_a_killed_holder_leaves_no_lock(tmp_path):
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom hil.out_dir import hold\n"
         f"with hold({str(tmp_path)!r}):\n    print('held', flush=True)\n    time.sleep(60)"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(OutDirError, match=rf"another hil run \(pid {holder.pid}\)"):
            with hold(tmp_path):
                pass
        holder.kill()
        holder.wait(10)
        with hold(tmp_path):  # the lock died with its process
            pass
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait(10)
    assert list(tmp_path.iterdir()) == []


def readable_log(path: Path, may_be_empty: bool = False) -> list:
    """trace.log's frames, which python-can reads to the last: whole lines only (none,
    if `may_be_empty`, where the disk may fill before the trace's first write)."""
    text = path.read_bytes()
    frames = read_trace(path)
    if may_be_empty and not text:
        assert frames == []
        return frames
    assert text.endswith(b"\n")
    assert len(frames) == text.count(b"\n") > 0
    stamps = [m.timestamp for m in frames]
    assert stamps == sorted(stamps)
    return frames


def failed_report(out: Path, line: str) -> dict:
    report = json.loads((out / "report.json").read_text())
    run = report["run"]
    assert run["outcome"] == "failed"
    assert line == f"hil run: {run['error']}"
    return report


def test_in_process_run_past_a_file_size_limit(tmp_path, warm):
    """trace.log hits the limit: it is cut after its last whole line, the BLF and the
    signals (one row every 8 ticks: under the limit) are whole."""
    out = tmp_path / "out"
    done, wall, left = hil_run(tmp_path, "--in-process", "--no-plot", "--record-every", "8",
                               "--set", "scenario.duration=1", "--out", str(out), limit=LIMIT)
    assert done.returncode == 1, done.stderr
    line = one_line(done.stderr)
    assert line == f"hil run: {out}/trace.log: File too large"
    report = failed_report(out, line)
    assert report["run"]["failure"]["file"] == str(out / "trace.log")
    log = readable_log(out / "trace.log")
    assert (out / "trace.log").stat().st_size <= LIMIT
    blf = read_trace(out / "trace.blf")  # every frame of the run
    assert len(blf) == sum(report["bus"]["frames"].values()) > len(log)
    assert [(m.arbitration_id, bytes(m.data)) for m in blf[:len(log)]] == \
        [(m.arbitration_id, bytes(m.data)) for m in log]
    signals = np.load(out / "signals.npz")
    assert len(signals["t"]) == 10_000 // 8 and np.isfinite(signals["w_M"]).all()


def test_bus_run_node_past_a_file_size_limit(tmp_path, warm):
    """The nodes' rows reach the limit first (the firmware's 16 float64 a tick): the node
    fails with the file's error, the host ends the run in one line naming it."""
    out = tmp_path / "out"
    done, wall, left = hil_run(tmp_path, "--bus", "local", "--no-plot", "--record-every", "4",
                               "--set", "scenario.duration=3", "--out", str(out), limit=LIMIT)
    assert done.returncode == 1, done.stderr
    line = one_line(done.stderr)
    m = re.fullmatch(r"hil run: the (plant|firmware) node died: (\S+): File too large "
                     r"\(exit code 1\)", line)
    assert m, line
    assert Path(m.group(2)).parent == out / ".parts"
    report = failed_report(out, line)
    assert report["run"]["failure"]["node"] == m.group(1)
    frames = readable_log(out / "trace.log")
    coverage = report["run"]["coverage"]
    assert len(frames) == coverage["trace"]["frames"] and coverage["unwritten"] == []
    assert 0 < report["run"]["ticks"] < 30_000  # it ended at the failure, not at its end
    assert len(np.load(out / "signals.npz")["t"]) == coverage["signals"]["rows"] > 0
    assert sorted(p.name for p in out.iterdir()) == OUTPUTS
    assert wall < 60 and left == []


def test_bus_run_trace_past_a_file_size_limit(tmp_path, warm):
    """trace.asc reaches the limit, in the host's writer (no node's file can: TRACE_LIMIT):
    the run ends with its line, trace.log holds every frame up to the end of the run."""
    out = tmp_path / "out"
    done, wall, left = hil_run(tmp_path, "--bus", "local", "--no-plot", "--record-every", "4",
                               "--trace-format", "log,asc", "--set", "scenario.duration=3",
                               "--out", str(out), limit=TRACE_LIMIT)
    assert done.returncode == 1, done.stderr
    line = one_line(done.stderr)
    assert line == f"hil run: {out}/trace.asc: File too large"
    report = failed_report(out, line)
    assert report["run"]["failure"]["file"] == str(out / "trace.asc")
    frames = readable_log(out / "trace.log")
    coverage = report["run"]["coverage"]
    assert len(frames) == coverage["trace"]["frames"] > 0
    assert coverage["unwritten"] == [line[len("hil run: "):]]
    assert 0 < report["run"]["ticks"] < 30_000
    assert len(np.load(out / "signals.npz")["t"]) == coverage["signals"]["rows"] > 0
    assert wall < 60 and left == []


def test_bus_run_on_a_full_disk(tmp_path, warm):
    """A 2 MB tmpfs fills: ENOSPC, in whichever file meets it first (the nodes' own
    recordings may fill it before the host's first write of trace.log); report.json,
    written first, says so."""
    disk = tmp_path / "disk"
    disk.mkdir()
    mount("-t", "tmpfs", "-o", "size=2m", "tmpfs", str(disk))
    try:
        out = disk / "out"
        done, wall, left = hil_run(tmp_path, "--bus", "local", "--no-plot", "--record-every", "4",
                                   "--set", "scenario.duration=3", "--out", str(out))
        assert done.returncode == 1, done.stderr
        line = one_line(done.stderr)
        m = re.search(r"(\S+): No space left on device", line)
        assert m and m.group(1).startswith(str(out)), line
        report = failed_report(out, line)
        frames = readable_log(out / "trace.log", may_be_empty=True)
        coverage = report["run"]["coverage"]
        if not any(u.startswith(f"{out}/trace.log: ") for u in coverage["unwritten"]):
            assert len(frames) == coverage["trace"]["frames"]  # not cut short: all of them
        assert wall < 60 and left == []
    finally:
        subprocess.run(["umount", str(disk)], capture_output=True)
