"""`hil sweep` on Dask: a real `dask scheduler` and two `dask worker` processes on
127.0.0.1 (started and stopped here, bounded in time), a 6-point sweep through
--scheduler, and the same table value for value from the default local cluster and
from a serial run (every column but the measured times), points that trip or are
refused included. ~40 s."""
import csv
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from hil.sweep.point import is_measured

# 6 points: two that complete, two whose firmware trips (0.5 A overcurrent limit), two
# refused (l1 >= l0)
ARGS = ["srm-loria", "--set", "scenario.duration=0.05", "--grid", "motor.l1=0.018,0.02,1.0",
        "--grid", "firmware.trip_current=0.0,0.5", "--no-plot", "--no-progress"]
START_TIMEOUT = 60.0  # [s] for the scheduler and the workers to be up
LOOPBACK = "127.0.0.1"


def _start(cmd, log):
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)


def _stop(procs):
    """The workers first, then the scheduler (a worker whose scheduler went first tries
    to reconnect until killed): SIGTERM, and SIGKILL for one that does not end in 10 s."""
    for p in reversed(procs):
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(10)


@pytest.fixture
def dask_cluster(tmp_path):
    """(address, worker count) of a scheduler with two single-threaded workers on 127.0.0.1."""
    from distributed import Client

    file = tmp_path / "scheduler.json"
    log = (tmp_path / "dask.log").open("w")
    dask = [sys.executable, "-m", "dask"]
    procs = [_start(dask + ["scheduler", "--host", LOOPBACK, "--port", "0", "--no-dashboard",
                            "--dashboard-address", f"{LOOPBACK}:0", "--scheduler-file", str(file)], log)]
    try:
        deadline = time.monotonic() + START_TIMEOUT
        while not file.exists():
            assert procs[0].poll() is None, (tmp_path / "dask.log").read_text()
            assert time.monotonic() < deadline, "the scheduler did not start"
            time.sleep(0.2)
        time.sleep(0.2)  # the file is written whole before the scheduler listens
        address = json.loads(file.read_text())["address"]
        assert address.startswith(f"tcp://{LOOPBACK}:")
        for _ in range(2):
            procs.append(_start(dask + ["worker", address, "--host", LOOPBACK, "--nthreads", "1",
                                        "--no-nanny", "--no-dashboard", "--dashboard-address",
                                        f"{LOOPBACK}:0", "--death-timeout", "60"], log))
        with Client(address, timeout=START_TIMEOUT) as client:
            client.wait_for_workers(2, timeout=START_TIMEOUT)
        yield address
    finally:
        _stop(procs)
        log.close()


def hil_sweep(out, *args, env=None):
    proc = subprocess.run([sys.executable, "-m", "hil", "sweep", *ARGS, "--out", str(out), *args],
                          capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr
    with (out / "sweep.csv").open() as f:
        rows = list(csv.DictReader(f))
    return rows, json.loads((out / "report.json").read_text())


def computed(rows):
    return [{k: v for k, v in row.items() if not is_measured(k)} for row in rows]


def test_the_same_table_on_a_scheduler_a_local_cluster_and_serially(tmp_path, dask_cluster):
    remote, remote_report = hil_sweep(tmp_path / "remote", "--scheduler", dask_cluster)
    assert remote_report["engine"] == {"kind": "scheduler", "address": dask_cluster, "workers": 2}
    env = dict(os.environ, DASK_SCHEDULER_ADDRESS=dask_cluster)
    by_env, env_report = hil_sweep(tmp_path / "env", env=env)  # the address from the environment
    assert env_report["engine"]["kind"] == "scheduler"
    local, local_report = hil_sweep(tmp_path / "local")
    assert local_report["engine"] == {"kind": "local cluster", "workers": os.cpu_count()}
    serial, _ = hil_sweep(tmp_path / "serial", "--serial")
    assert [r["outcome"] for r in serial] == ["completed", "tripped"] * 2 + ["error"] * 2
    assert all(r["trip"] == "overcurrent" and float(r["trip_time"]) > 0 for r in serial[1:4:2])
    assert all(float(r["error_rms"]) > 0 for r in serial[:4]) and serial[4]["error_rms"] == ""
    assert remote_report["totals"]["outcomes"] == {"completed": 2, "tripped": 2, "error": 2}
    assert computed(remote) == computed(local) == computed(serial) == computed(by_env)
    assert list(remote[0]) == list(serial[0])  # the same columns in the same order
    assert all(float(r["wall_s"]) > 0 for r in remote + local)
