"""Frames go onto the bus with the DBC's flags: a python-can listener opened with `fd=False`
next to `hil run --bus local:NAME` receives every classic frame of the DBC (DriveCommand,
DriveStatus) as classic CAN, and an FD listener sees each frame with the FD and BRS flags
the DBC gives it, as many of each as the run's trace.log holds. Both node loops are
covered: the compiled local-bus loops (no faults) and the Python ones (a fault forces them).
"""
import subprocess
import sys
import threading
from collections import Counter

import can
import pytest

from hil.wire import frames

CHANNEL = "flags"


class Listener:
    """A python-can node on the run's channel that drains it in a thread until stopped."""

    def __init__(self, fd: bool):
        self.bus = can.Bus(interface="hil_local", channel=CHANNEL, fd=fd)
        self.messages: list[can.Message] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._drain, daemon=True)
        self._thread.start()

    def _drain(self):
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is not None:
                self.messages.append(msg)

    def close(self):
        self._stop.set()
        self._thread.join(5)
        self.bus.shutdown()


@pytest.mark.parametrize("extra", [[], ["--fault", "sensor.adc_noise channel=ia rms=1 tick=5 duration=0.002"]],
                         ids=["compiled-loops", "python-loops"])
def test_listeners_receive_each_frame_with_the_dbc_flags(tmp_path, monkeypatch, extra):
    monkeypatch.setenv("HIL_CAN_DIR", str(tmp_path / "can"))
    classic, fd = Listener(fd=False), Listener(fd=True)
    try:
        cmd = [sys.executable, "-m", "hil", "run", "srm-loria", "--bus", f"local:{CHANNEL}",
               "--set", "scenario.duration=0.05", "--no-plot", "--no-progress",
               "--out", str(tmp_path / "out"), *extra]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
    finally:
        classic.close()
        fd.close()

    recorded = Counter(m.arbitration_id for m in can.LogReader(tmp_path / "out" / "trace.log"))
    classic_ids = {can_id for can_id, spec in frames.FRAMES.items() if not spec[2]}
    assert classic_ids == {frames.DRIVE_COMMAND_ID, frames.DRIVE_STATUS_ID}
    assert recorded[frames.DRIVE_COMMAND_ID] == recorded[frames.DRIVE_STATUS_ID] == 50

    got_classic = Counter(m.arbitration_id for m in classic.messages)
    assert all(not m.is_fd and not m.bitrate_switch for m in classic.messages)
    assert got_classic == Counter({i: recorded[i] for i in classic_ids})

    assert Counter(m.arbitration_id for m in fd.messages) == recorded
    for msg in fd.messages:
        name, length, is_fd, brs = frames.FRAMES[msg.arbitration_id]
        assert (msg.is_fd, msg.bitrate_switch, len(msg.data)) == (is_fd, brs, length), name


def test_a_listener_hears_every_frame_of_a_fast_lock_step_run_in_order(tmp_path, monkeypatch):
    """The lock-step does not outrun a python-can program on its channel: a listener that
    joins before the run receives every frame trace.log holds, each sender's in its order."""
    monkeypatch.setenv("HIL_CAN_DIR", str(tmp_path / "can"))
    listener = Listener(fd=True)
    try:
        cmd = [sys.executable, "-m", "hil", "run", "srm-loria", "--bus", f"local:{CHANNEL}",
               "--set", "scenario.duration=0.5", "--no-plot", "--no-progress",
               "--out", str(tmp_path / "out")]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
    finally:
        listener.close()

    def by_sender(messages):
        out: dict[int, list[bytes]] = {}
        for m in messages:
            out.setdefault(m.arbitration_id, []).append(bytes(m.data))
        return out

    recorded = by_sender(can.LogReader(tmp_path / "out" / "trace.log"))
    # 5,000 ticks: a PlantSample and a GateCommand each, 500 DriveCommands and DriveStatus
    assert {can_id: len(sent) for can_id, sent in recorded.items()} == {
        frames.PLANT_SAMPLE_ID: 5000, frames.GATE_COMMAND_ID: 5000,
        frames.DRIVE_COMMAND_ID: 500, frames.DRIVE_STATUS_ID: 500}
    heard = by_sender(listener.messages)
    for can_id, sent in recorded.items():
        got = heard.get(can_id, [])
        first_off = next((i for i, (a, b) in enumerate(zip(got, sent)) if a != b), min(len(got), len(sent)))
        assert got == sent, (f"{frames.FRAMES[can_id][0]}: heard {len(got)} of {len(sent)}, "
                             f"the same up to frame {first_off}")
