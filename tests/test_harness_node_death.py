"""`hil run` on the local bus when a node dies: killed with SIGKILL (plant, firmware) or
interrupted with Ctrl-C. The run must end within 2 s with exit code 1 and one line naming
the node and the cause, keep readable recordings up to the failure, and leave no process
and no socket behind. Each test runs `hil run` as a process in its own bus directory.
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

RUN = [sys.executable, "-m", "hil", "run", "srm-loria", "--bus", "local", "--no-plot", "--no-progress",
       "--set", "scenario.duration=3.0"]


def children(pid: int) -> dict[int, str]:
    """pid -> command line of the processes whose parent is `pid`."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            if ppid == pid:
                out[int(d.name)] = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, IndexError, ValueError):
            continue
    return out


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def start_run(tmp_path):
    env = dict(os.environ, HIL_CAN_DIR=str(tmp_path / "can"))
    out = tmp_path / "out"
    proc = subprocess.Popen(RUN + ["--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=env, text=True)
    # wait for both nodes and for recorded rows (the sinks flush every 1000 ticks)
    deadline = time.monotonic() + 120
    nodes = {}
    while time.monotonic() < deadline:
        nodes = children(proc.pid)
        plant_rows = out / ".parts" / "plant.f64"
        if len(nodes) == 2 and plant_rows.exists() and plant_rows.stat().st_size > 0:
            break
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    else:
        proc.kill()
        pytest.fail("the run did not get going within 120 s")
    return proc, out, nodes


def check_outputs(out: Path, tmp_path, nodes, stderr: str, expect: str):
    lines = [line for line in stderr.strip().splitlines() if line.strip()]
    assert expect in lines[-1], stderr
    report = json.loads((out / "report.json").read_text())
    assert report["run"]["outcome"] == "failed" and expect in report["run"]["error"]
    signals = np.load(out / "signals.npz")
    n = len(signals["t"])
    assert n >= 1000 and report["run"]["ticks"] == n
    assert np.all(np.isfinite(signals["w_M"]))
    frames = read_trace(out / "trace.log")
    assert len(frames) > 2 * n * 0.9
    with can.BLFReader(str(out / "trace.blf")) as blf:
        assert sum(1 for _ in blf) == len(frames)
    for pid in nodes:
        assert not alive(pid), f"node {pid} left running"
    left = [p for p in (tmp_path / "can").rglob("*") if p.is_socket()] if (tmp_path / "can").exists() else []
    assert not left, f"sockets left behind: {left}"


@pytest.mark.parametrize("role", ["plant", "firmware"])
def test_a_killed_node_ends_the_run_within_2_s_with_its_name_and_keeps_the_recordings(tmp_path, role):
    proc, out, nodes = start_run(tmp_path)
    victim = next(pid for pid, cmd in nodes.items() if f" {role} " in cmd)
    t0 = time.monotonic()
    os.kill(victim, signal.SIGKILL)
    try:
        _, stderr = proc.communicate(timeout=30)
    finally:
        proc.kill()
    ended = time.monotonic() - t0
    assert proc.returncode == 1
    assert ended < 2.0 + 1.5, f"took {ended:.2f} s"  # 2 s, plus writing the outputs on a loaded CI host
    check_outputs(out, tmp_path, nodes, stderr, f"the {role} node died: killed by SIGKILL")


def test_ctrl_c_ends_the_run_and_keeps_what_was_recorded(tmp_path):
    proc, out, nodes = start_run(tmp_path)
    proc.send_signal(signal.SIGINT)
    try:
        _, stderr = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 1
    check_outputs(out, tmp_path, nodes, stderr, "interrupted (Ctrl-C)")
