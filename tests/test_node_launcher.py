"""The node processes of a bus run, forked from one launcher (hil.node_launcher).

A launched node is this process's own child once the launcher has exited (it reaps it
and reads its exit code), named `hil ROLE`, in a session of its own, and behaves as the
`hil ROLE` command: it says ready on its own stdout, answers SIGTERM by leaving its
recordings, and prints a bad scenario's one-line error with exit code 2. A launch that
is abandoned before its nodes are taken (Ctrl-C during the start) leaves no process,
and the process stops being the child subreaper once no launcher of it runs. `hil run`
interrupted while its launcher starts ends with exit code 130 and leaves nothing.
"""
import ctypes
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.bus.transport import release_bus_spec, resolve_bus_spec
from hil.errors import NodeError
from hil.node_launcher import NodeLauncher
from hil.run import READY_TIMEOUT, _await_ready, _Node, adopt_processes, launch_processes, node_args
from hil.scenario import load_scenario
from run_processes import left_by

PR_GET_CHILD_SUBREAPER = 37  # linux/prctl.h


def subreaper() -> bool:
    flag = ctypes.c_int(-1)
    assert ctypes.CDLL(None).prctl(PR_GET_CHILD_SUBREAPER, ctypes.byref(flag), 0, 0, 0) == 0
    return bool(flag.value)


def ppid_of(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])


@pytest.fixture
def bus(tmp_path, monkeypatch):
    monkeypatch.setenv("HIL_CAN_DIR", str(tmp_path / "can"))
    concrete, _ = resolve_bus_spec("local")
    yield str(concrete)
    release_bus_spec(concrete)


def test_a_launched_node_is_a_child_of_ours_that_behaves_as_the_command(tmp_path, bus):
    scenario = load_scenario("srm-loria", ["scenario.duration=0.5"])
    node = _Node("firmware")
    parts = tmp_path / "parts"
    parts.mkdir()
    launch = launch_processes(scenario, {node: node_args("firmware", scenario, bus, parts, 5000, False)})
    adopt_processes(launch, [node])
    try:
        assert not subreaper()  # the launcher is gone, and with it the need
        pid = node.proc.pid
        assert ppid_of(pid) == os.getpid()
        assert Path(f"/proc/{pid}/comm").read_text().strip() == "hil firmware"
        assert os.getsid(pid) == pid  # a session of its own (the scheduler's autogroup)
        _await_ready(node, READY_TIMEOUT)  # its "ready" line, on its own stdout
        assert node.proc.poll() is None
        node.proc.terminate()  # a node waiting for its first frame, stopped: recordings left
        assert node.proc.wait(30) == 128 + signal.SIGTERM
    finally:
        node.stop()
    stats = json.loads((parts / "firmware.stats.json").read_text())
    assert stats["ended_by"] == "stopped by SIGTERM" and stats["ticks"] == 0
    assert left_by(os.getpid()) == []


def test_a_node_meets_a_bad_scenario_as_the_command_does(tmp_path, bus):
    scenario = load_scenario("srm-loria")
    node = _Node("plant")
    bad = node_args("plant", scenario, bus, tmp_path, 10, False) + ["--set", "firmware.no_such_key=1"]
    launch = launch_processes(scenario, {node: bad})
    adopt_processes(launch, [node])
    assert node.proc.wait(120) == 2
    with pytest.raises(NodeError) as error:
        _await_ready(node, 1.0)
    assert "no_such_key" in str(error.value) and "(exit code 2)" in str(error.value)
    assert str(error.value).count("\n") == 0


def test_an_abandoned_launch_leaves_no_process():
    scenario = load_scenario("srm-loria")
    for wait in (0.0, 1.5):  # the launcher starting, or loading the kernels (or forked)
        launcher = NodeLauncher()
        launcher.launch(scenario, {"firmware": node_args("firmware", scenario, "local:nobody",
                                                          Path("/nonexistent"), 10, False)})
        time.sleep(wait)
        procs = launcher.abandon()  # none, or the ones it forked and named, to be stopped
        for proc in procs.values():
            proc.kill()
            assert proc.wait(10) == -signal.SIGKILL
        assert not subreaper()
        assert left_by(os.getpid(), grace=10.0) == []
        if procs:
            assert launcher.adopt(1.0) is procs
        else:
            with pytest.raises(NodeError, match="stopped before the run took them"):
                launcher.adopt(1.0)


def test_hil_run_interrupted_while_its_nodes_start(tmp_path):
    env = dict(os.environ, HIL_CAN_DIR=str(tmp_path / "can"))
    proc = subprocess.Popen([sys.executable, "-m", "hil", "run", "--bus", "local", "--no-plot",
                             "--no-progress", "--out", str(tmp_path / "out")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    time.sleep(0.6)  # the launcher is importing, the host loading the scenario
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert stderr.strip().splitlines()[-1] == "hil run: interrupted (Ctrl-C)"
    assert left_by(proc.pid, grace=5.0) == []
