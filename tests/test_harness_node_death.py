"""`hil run` on the local bus when something dies: a node killed with SIGKILL (early or
late in a run), a node that fails with a Python exception, the host itself killed with
SIGKILL, and the stop signals (Ctrl-C, SIGTERM, SIGHUP).

A dead node ends the run within 2 s with exit code 1 and one line naming the node and
how it died; report.json says which node, how, at which tick and which ticks each output
covers, and keeps the surviving node's records (the firmware's ISR timing, with as many
calls as it ran ticks; the plant's counters). A killed host leaves no process running
and a trace.log that python-can reads. Nothing of a run is left behind: no process, no
socket. Each test runs `hil run` as a process in its own bus directory.
"""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from hil.wire.trace import read_trace

TESTS = Path(__file__).resolve().parent
LONG = "30.0"  # [s] simulated: long enough to be killed late (7-9 s of wall time here)
LATE = 30_000  # [ticks] recorded before a late kill


def run_command(duration=LONG, *extra):
    return [sys.executable, "-m", "hil", "run", "srm-loria", "--bus", "local", "--no-plot",
            "--no-progress", "--set", f"scenario.duration={duration}", *extra]


def children(pid: int) -> dict[int, str]:
    """pid -> name of the processes whose parent is `pid` (a node names itself `hil firmware`
    or `hil plant`, /proc/PID/comm)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            if ppid == pid:
                out[int(d.name)] = (d / "comm").read_text().strip()
        except (OSError, IndexError, ValueError):
            continue
    return out


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def plant_rows(out: Path) -> int:
    """Rows the plant has streamed to disk so far."""
    try:
        width = len(json.loads((out / ".parts" / "plant.json").read_text())["columns"])
        return (out / ".parts" / "plant.f64").stat().st_size // (8 * width)
    except (OSError, ValueError):
        return 0


def start_run(tmp_path, *, after: float = 0.0, rows: int = 1, cmd=None, env_extra=None):
    """`hil run` started, both nodes up, `rows` rows recorded and trace.log written (the
    outputs grow while it runs), then `after` seconds more."""
    env = dict(os.environ, HIL_CAN_DIR=str(tmp_path / "can"), **(env_extra or {}))
    out = tmp_path / "out"
    proc = subprocess.Popen((cmd or run_command()) + ["--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env, text=True)
    deadline = time.monotonic() + 180
    nodes = {}
    while time.monotonic() < deadline:
        nodes = children(proc.pid)
        log = out / "trace.log"
        if len(nodes) == 2 and plant_rows(out) >= rows and log.exists() and log.stat().st_size > 0:
            break
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    else:
        proc.kill()
        pytest.fail(f"the run did not get going within 180 s ({plant_rows(out)} rows)")
    time.sleep(after)
    assert proc.poll() is None, "the run ended before the test could act"
    return proc, out, nodes


def wait(proc, timeout=60):
    try:
        _, stderr = proc.communicate(timeout=timeout)
    finally:
        proc.kill()
    return stderr


def check_outputs(out: Path, tmp_path, nodes, stderr: str, expect: str) -> dict:
    lines = [line for line in stderr.strip().splitlines() if line.strip()]
    assert expect in lines[-1], stderr
    report = json.loads((out / "report.json").read_text())
    assert report["run"]["outcome"] == "failed" and expect in report["run"]["error"]
    signals = np.load(out / "signals.npz")
    n = len(signals["t"])
    assert n >= 1000 and report["run"]["ticks"] == n
    assert np.array_equal(signals["t"], np.arange(n) * 1e-4)
    assert np.all(np.isfinite(signals["w_M"]))
    coverage = report["run"]["coverage"]
    assert coverage["signals"] == {"rows": n, "record_every": 1, "ticks": n, "last_tick": n - 1}
    frames = read_trace(out / "trace.log")
    assert len(frames) > 2 * n * 0.9 and len(frames) == coverage["trace"]["frames"]
    assert coverage["trace"]["last_tick"] >= n - 1
    with can.BLFReader(str(out / "trace.blf")) as blf:
        assert sum(1 for _ in blf) == len(frames)
    assert not (out / ".parts").exists()
    assert {p.name for p in out.iterdir()} <= {"report.json", "trace.log", "trace.blf", "signals.npz",
                                              "summary.png"}
    for pid in nodes:
        assert not alive(pid), f"node {pid} left running"
    left = [p for p in (tmp_path / "can").rglob("*")] if (tmp_path / "can").exists() else []
    assert not left, f"left behind in the bus directory: {left}"
    return report


def isr_calls(report) -> dict:
    return {isr["name"]: isr["calls"] for isr in report["isr_timing"]["isrs"]}


@pytest.mark.parametrize("when", ["early", "late"])
@pytest.mark.parametrize("role", ["plant", "firmware"])
def test_a_killed_node_ends_the_run_within_2_s_and_the_survivor_keeps_its_records(tmp_path, role, when):
    proc, out, nodes = start_run(tmp_path, rows=1 if when == "early" else LATE)
    victim = next(pid for pid, name in nodes.items() if name == f"hil {role}")
    t0 = time.monotonic()
    os.kill(victim, signal.SIGKILL)
    stderr = wait(proc)
    ended = time.monotonic() - t0
    assert proc.returncode == 1
    assert ended < 2.0 + 1.5, f"took {ended:.2f} s"  # 2 s, plus writing the outputs on a loaded CI host
    report = check_outputs(out, tmp_path, nodes, stderr, f"the {role} node died: killed by SIGKILL")
    run = report["run"]
    failure = run["failure"]
    assert failure["node"] == role and failure["signal"] == "SIGKILL" and failure["exit_code"] is None
    assert failure["tick"] == run["coverage"]["trace"]["last_tick"] >= run["ticks"] - 1
    if when == "late":
        assert failure["tick"] >= LATE
    survivor = "firmware" if role == "plant" else "plant"
    stats = run["nodes"][survivor]
    assert stats["ended_by"] == "stopped by SIGTERM"  # told to stop, it left its records
    assert stats["ticks"] >= failure["tick"] - 1 and stats["ticks"] >= run["ticks"]
    assert run["coverage"]["counters"][survivor] == stats["ticks"]
    assert role not in run["nodes"]  # a node killed with SIGKILL writes nothing at its end
    if survivor == "firmware":
        calls = isr_calls(report)
        assert calls["srm.current"] == stats["ticks"] > 0
        assert calls["srm.speed"] == pytest.approx(stats["ticks"] / 10, abs=1)
        assert run["coverage"]["isr_timing"] == {"ticks": stats["ticks"], "recorded": True}
        assert "prot_fault" in report["counters"]
    else:
        assert run["coverage"]["isr_timing"]["recorded"] is False
        assert report["counters"]["gate_crc_errors"] == 0 and "stale_gates" in report["counters"]


def test_a_python_exception_in_a_node_ends_the_run_with_its_last_error_line(tmp_path):
    from failing_firmware import FAIL_TICK, MESSAGE

    env = {"PYTHONPATH": os.pathsep.join(p for p in (str(TESTS), os.environ.get("PYTHONPATH")) if p)}
    cmd = [c for c in run_command(LONG, "--set", 'firmware.name="failing_firmware:FIRMWARE"')
           if c != "--no-plot"]  # a failed run's plot, drawn without a warning
    out = tmp_path / "out"
    t0 = time.monotonic()
    proc = subprocess.run(cmd + ["--out", str(out)], capture_output=True, text=True, timeout=300,
                          env=dict(os.environ, HIL_CAN_DIR=str(tmp_path / "can"), **env))
    assert proc.returncode == 1, proc.stderr
    assert time.monotonic() - t0 < 60
    expect = f"the firmware node died: ValueError: {MESSAGE} (exit code 1)"
    report = check_outputs(out, tmp_path, {}, proc.stderr, expect)
    assert "warn" not in proc.stderr.lower() and (out / "summary.png").stat().st_size > 0
    failure = report["run"]["failure"]
    assert failure["node"] == "firmware" and failure["exit_code"] == 1 and failure["signal"] is None
    assert failure["error"] == f"ValueError: {MESSAGE}"
    assert failure["tick"] == FAIL_TICK  # the plant sent PlantSample(FAIL_TICK), no answer came
    plant = report["run"]["nodes"]["plant"]
    assert plant["ended_by"] == "stopped by SIGTERM" and plant["ticks"] == FAIL_TICK


def test_a_host_killed_with_sigkill_leaves_no_process_and_a_readable_trace(tmp_path):
    proc, out, nodes = start_run(tmp_path, after=1.0)
    proc.kill()
    proc.wait()
    t0 = time.monotonic()
    while any(alive(pid) for pid in nodes) and time.monotonic() - t0 < 5.0:
        time.sleep(0.02)
    gone = time.monotonic() - t0
    assert not any(alive(pid) for pid in nodes), "a node outlived its host by 5 s"
    assert gone < 2.0, f"the nodes ended {gone:.2f} s after the host"
    # the last node out removed the channel (the host's socket with it)
    deadline = time.monotonic() + 2.0
    while list((tmp_path / "can").iterdir()) and time.monotonic() < deadline:
        time.sleep(0.02)
    left = sorted(str(p.relative_to(tmp_path)) for p in (tmp_path / "can").rglob("*"))
    assert not left, f"the channel outlived its nodes by 2 s: {left}"
    log = out / "trace.log"
    raw = log.read_bytes()
    assert raw.endswith(b"\n") and raw.count(b"\n") > 5_000
    frames = list(can.LogReader(str(log)))
    assert len(frames) == raw.count(b"\n")
    info = subprocess.run([sys.executable, "-m", "hil", "trace", "info", str(log)],
                          capture_output=True, text=True, timeout=120)
    assert info.returncode == 0, info.stderr
    assert "truncated" not in info.stdout


def test_the_next_run_removes_a_channel_every_process_of_which_died(tmp_path):
    """A channel whose every process was killed at once stays behind: the next `hil run`
    on the local bus removes it."""
    env = dict(os.environ, HIL_CAN_DIR=str(tmp_path / "can"))
    holder = subprocess.Popen([sys.executable, "-c", "import can, sys, time; "
                               "bus = can.Bus(interface='hil_local', channel='stale1'); "
                               "print('ready', flush=True); time.sleep(60)"],
                              stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert holder.stdout.readline().strip() == "ready"
    finally:
        holder.kill()
        holder.wait()
    stale = tmp_path / "can" / "stale1"
    assert any(p.suffix == ".sock" for p in stale.iterdir())
    done = subprocess.run(run_command("0.05") + ["--out", str(tmp_path / "next")], capture_output=True,
                          text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr
    assert not stale.exists() and not list((tmp_path / "can").iterdir())


@pytest.mark.parametrize("sig, code, expect", [
    (signal.SIGINT, 130, "interrupted (Ctrl-C)"),
    (signal.SIGTERM, 143, "stopped by SIGTERM"),
    (signal.SIGHUP, 129, "stopped by SIGHUP"),
])
def test_a_stop_signal_ends_the_run_keeping_what_was_recorded(tmp_path, sig, code, expect):
    proc, out, nodes = start_run(tmp_path, after=0.5)
    t0 = time.monotonic()
    proc.send_signal(sig)
    stderr = wait(proc)
    assert time.monotonic() - t0 < 2.0 + 1.5
    assert proc.returncode == code
    assert len([line for line in stderr.splitlines() if line.strip()]) == 1, stderr
    report = check_outputs(out, tmp_path, nodes, stderr, expect)
    failure = report["run"]["failure"]
    assert failure["node"] is None and failure["signal"] == signal.Signals(sig).name
    for role in ("plant", "firmware"):  # both stopped by the host, both left their records
        assert report["run"]["nodes"][role]["ended_by"] == "stopped by SIGTERM"
    assert isr_calls(report)["srm.current"] == report["run"]["nodes"]["firmware"]["ticks"]
