"""The bus nodes' compiled steps and compiled I/O (hil/nodes/compiled_steps.py,
hil/nodes/compiled_io.py, hil/bus/native.py) against the Python code they replace.

The contract is bit-identity: fed the same frames, the firmware node answers with the
same GateCommand and DriveStatus bytes, records the same probe rows and logs the same
sent frames whether its loop runs FirmwareSide in Python, the compiled step with Python
I/O, or the compiled loop that moves the local bus's datagrams itself. The frame
sequence here is adversarial: commands ahead and late (a held sample), a repeated and a
short PlantSample, a skipped tick (a gap), an unknown ID. The plant's steps are checked
the same way against PlantSide, with bad, stale and repeated GateCommands.
"""
from __future__ import annotations

import struct
import threading

import can
import numpy as np

from hil.bus.local import DATAGRAM, LocalBus
from hil.bus.native import frame_of, put_datagram
from hil.nodes import inprocess
from hil.nodes.bus_nodes import SentFrames, firmware_loop, read_sent_frames
from hil.nodes.compiled_io import NativeLink
from hil.nodes.compiled_steps import PlantStep
from hil.nodes.sink import RowSink, read_rows
from hil.scenario import load_scenario
from hil.wire import frames

TICKS = 120


def _frames_of_a_run(name="srm-loria"):
    """(can_id, payload) of an in-process run, by kind: PlantSamples and DriveCommands."""
    result = inprocess.run(load_scenario(name), ticks=TICKS)
    log = result.frames
    samples, commands = {}, {}
    for i in range(log.n):
        can_id, tick = int(log.can_id[i]), int(log.tick[i])
        data = bytes(log.data[i, :log.length[i]])
        if can_id == frames.PLANT_SAMPLE_ID:
            samples[tick] = data
        elif can_id == frames.DRIVE_COMMAND_ID:
            commands[tick // 10] = data
    return samples, commands


def _adversarial_sequence():
    samples, commands = _frames_of_a_run()
    seq = [(frames.DRIVE_COMMAND_ID, commands[0]), (frames.DRIVE_COMMAND_ID, commands[1])]
    for k in range(TICKS):
        if k % 10 == 0 and k // 10 + 2 in commands and k != 50:
            seq.append((frames.DRIVE_COMMAND_ID, commands[k // 10 + 2]))
        if k == 37:
            continue  # a lost PlantSample: the firmware sees a gap
        seq.append((frames.PLANT_SAMPLE_ID, samples[k]))
        if k == 20:
            seq.append((frames.PLANT_SAMPLE_ID, samples[k]))  # a repeated copy: stale
            seq.append((frames.PLANT_SAMPLE_ID, samples[k][:5]))  # a short frame
            seq.append((0x555, b"\x01\x02"))  # not ours
        if k == 70:
            seq.append((frames.DRIVE_COMMAND_ID, commands[7]))  # DriveCommand(7) late: tick 70 was held
    return seq


class _ListBus(can.BusABC):
    """A python-can bus that plays a list of frames and keeps what is sent."""

    def __init__(self, seq):
        self._seq = list(seq)
        self.sent = []
        super().__init__(channel="list")

    def _recv_internal(self, timeout):
        if not self._seq:
            return None, False
        can_id, data = self._seq.pop(0)
        return can.Message(arbitration_id=can_id, data=data, is_fd=True, is_extended_id=False), False

    def send(self, msg, timeout=None):
        self.sent.append((msg.arbitration_id, bytes(msg.data)))


def _firmware_node(tmp_path, name, seq_bus, **kw):
    scenario = load_scenario("srm-loria")
    _plant, side, _host = inprocess.make_sides(scenario)
    sink = RowSink(tmp_path, name, side.firmware.probe_names)
    sent = SentFrames(tmp_path, name)
    stats = firmware_loop(seq_bus, side, TICKS, sink, sent=sent, timeout=2.0, **kw)
    return stats, side, read_rows(tmp_path, name), read_sent_frames(tmp_path, name)


def _assert_same_node(a, b):
    stats_a, side_a, rows_a, sent_a = a
    stats_b, side_b, rows_b, sent_b = b
    assert stats_a.ticks == stats_b.ticks == TICKS - 1  # every tick but the lost one
    assert stats_a.unknown_frames == stats_b.unknown_frames == 1
    assert side_a.stale_samples == side_b.stale_samples == 1
    assert np.array_equal(sent_a, sent_b)
    assert set(rows_a) == set(rows_b)
    for column in rows_a:
        assert np.array_equal(rows_a[column], rows_b[column]), column
    assert len(next(iter(rows_a.values()))) == TICKS
    for field in side_a.state.dtype.names:
        assert np.array_equal(side_a.state[field], side_b.state[field]), field
    assert side_a.last_tick == side_b.last_tick == TICKS - 1
    assert side_a.status_alive == side_b.status_alive


def test_the_compiled_firmware_step_answers_as_firmware_side(tmp_path):
    seq = _adversarial_sequence()
    python_bus, compiled_bus = _ListBus(seq), _ListBus(seq)
    python = _firmware_node(tmp_path, "python", python_bus, compiled=False)
    compiled = _firmware_node(tmp_path, "compiled", compiled_bus)
    _assert_same_node(python, compiled)
    assert python_bus.sent == compiled_bus.sent
    ticks = [int.from_bytes(d[:4], "little") for i, d in compiled_bus.sent if i == frames.GATE_COMMAND_ID]
    assert ticks == [k for k in range(TICKS) if k != 37]
    python_bus.shutdown()
    compiled_bus.shutdown()


def test_the_compiled_io_loop_on_the_local_bus_answers_as_firmware_side(tmp_path):
    """The firmware node on a real local bus (its loop moving the datagrams itself) gets
    the same frames from a player node: the same answers, rows and sent-frame log."""
    seq = _adversarial_sequence()
    python_bus = _ListBus(seq)
    python = _firmware_node(tmp_path, "python", python_bus, compiled=False)
    python_bus.shutdown()

    channel = f"cs-{np.random.randint(1 << 30)}"
    node_bus = LocalBus(channel=channel)
    player = LocalBus(channel=channel)
    heard = []
    try:
        out = {}
        node = threading.Thread(target=lambda: out.update(r=_firmware_node(tmp_path, "native", node_bus)))
        node.start()
        for can_id, data in seq:
            player.send_frame(can_id, data, True, True, timeout=5.0)
            while (frame := player.recv_frame(0.0)) is not None:
                heard.append(frame)
        node.join(10.0)
        while (frame := player.recv_frame(0.05)) is not None:
            heard.append(frame)
    finally:
        node_bus.shutdown()
        player.shutdown()
    _assert_same_node(python, out["r"])
    assert python_bus.sent == heard


def test_a_socket_handed_to_a_compiled_loop_is_read_by_that_loop_alone():
    """A node of the same process blocked sending to a node whose socket a compiled loop
    reads must wait for room, not drain that socket into the backlog behind the loop's
    back (the loop would then meet newer frames before the drained ones)."""
    channel = f"cs-{np.random.randint(1 << 30)}"
    node_bus, player = LocalBus(channel=channel), LocalBus(channel=channel)
    try:
        link = NativeLink(node_bus, (frames.GATE_COMMAND_ID,))
        sent, refused = [], []

        def flood():
            try:
                for i in range(40):  # the socket holds 10 (net.unix.max_dgram_qlen)
                    player.send_frame(0x100, bytes([i]), True, True, timeout=0.3)
                    sent.append(i)
            except can.CanOperationError as error:
                refused.append(str(error))

        sender = threading.Thread(target=flood)
        sender.start()
        sender.join(10.0)
        assert refused and "is not reading" in refused[0]
        assert len(node_bus._backlog) == 0  # nothing moved behind the loop's back
        link.close()
        order = []
        while (frame := node_bus.recv_frame(0.0)) is not None:
            order.append(frame[1][0])
        assert order == sent  # and, handed back, the bus reads them in order
    finally:
        node_bus.shutdown()
        player.shutdown()


def test_the_compiled_plant_step_integrates_and_latches_as_plant_side(tmp_path):
    scenario = load_scenario("synrm-speed-step")
    result = inprocess.run(scenario, ticks=TICKS)
    log = result.frames
    gates = {int(log.tick[i]): bytes(log.data[i, :log.length[i]])
             for i in range(log.n) if log.can_id[i] == frames.GATE_COMMAND_ID}
    reference, _fw, _host = inprocess.make_sides(scenario)
    stepped, _fw, _host = inprocess.make_sides(scenario)
    sink, sent = RowSink(tmp_path, "plant", stepped.signal_names), SentFrames(tmp_path, "plant")
    step = PlantStep(stepped, sink, sent)
    rows, samples, outcomes = [], [], []
    for k in range(TICKS):
        answers = [gates[k]]
        if k == 30:
            answers = [gates[k][:-1] + bytes([gates[k][-1] ^ 0xFF]), gates[k]]  # bad CRC first
        if k == 31:
            answers = [gates[k - 1], gates[k]]  # the last tick's again: a duplicate
        if k == 32:
            answers = [gates[k + 1], gates[k]]  # another tick's: stale
        samples.append(bytes(reference.sample_frames()[0]))
        rows.append(reference.advance().copy())
        got = bytes(step.sample_frames()[0])
        step.advance()
        assert got == samples[-1], f"PlantSample({k})"
        for data in answers:
            outcomes.append((reference.latch(data), step.latch(data)))
    step.sync()
    sink.close()
    sent.close()
    assert all(a == b for a, b in outcomes)
    recorded = np.fromfile(tmp_path / "plant.f64").reshape(-1, len(stepped.signal_names))
    assert np.array_equal(recorded, np.array(rows))  # (the names repeat: i_d is state and output)
    log_sent = read_sent_frames(tmp_path, "plant")
    assert [bytes(r["data"][:r["length"]]) for r in log_sent] == samples
    assert list(log_sent["tick"]) == list(range(TICKS))
    for counter in ("bad_gate_crc", "stale_gates", "duplicate_gates", "k"):
        assert getattr(reference, counter) == getattr(stepped, counter), counter
    assert (stepped.bad_gate_crc, stepped.duplicate_gates, stepped.stale_gates) == (1, 1, 1)


def test_a_compiled_datagram_is_the_local_bus_datagram():
    out = np.zeros(88, dtype=np.uint8)
    payload = np.arange(64, dtype=np.uint8)
    put_datagram(out, 0xA1B2C3D4, 0x020, 0x05, payload, 16)
    fields = DATAGRAM.unpack(out.tobytes())
    assert fields[:4] == (b"HC", 1, 0, 0xA1B2C3D4)
    assert abs(fields[4] - __import__("time").time()) < 5.0  # the send time
    assert fields[5:10] == (0x020, 16, 0x05, 0, 0)
    assert fields[10] == bytes(range(16)) + bytes(48)
    assert frame_of(out, 88) == (0x020, 16, 0x05)
    assert frame_of(out, 87)[0] == -1  # not a whole datagram
    out[2] = 2
    assert frame_of(out, 88)[0] == -1  # another version


def test_a_send_the_compiled_fan_out_hands_back_is_finished_by_the_bus():
    """A peer that does not read fills its queue: the compiled fan-out hands the send
    back (never waiting), and LocalBus.send_rest delivers it the bus's way, in order."""
    from hil.bus.native import fan_out
    from hil.nodes.compiled_io import NativeLink

    channel = f"cs-{np.random.randint(1 << 30)}"
    sender, slow = LocalBus(channel=channel), LocalBus(channel=channel)
    try:
        link = NativeLink(sender, (frames.GATE_COMMAND_ID,))
        io, rx, tx, peer_fds, accepts, generation = link.head
        payload = np.zeros(64, dtype=np.uint8)
        sent = 0
        while True:
            payload[:4] = np.frombuffer(struct.pack("<I", sent), dtype=np.uint8)
            put_datagram(tx, int(io[1]), frames.GATE_COMMAND_ID, 0x05, payload, 12)
            peer = fan_out(tx, 0, peer_fds, accepts, generation, io[2])
            if peer >= 0:
                break
            sent += 1
            assert sent < 100_000
        assert peer == 0 and sent >= 1  # the queue filled: handed back, nothing waited
        sender.send_rest(tx, frames.GATE_COMMAND_ID, int(peer), timeout=2.0)
        link.close()
        got = []
        while (frame := slow.recv_frame(0.0)) is not None:
            got.append(frame)
        assert [f[0] for f in got] == [frames.GATE_COMMAND_ID] * (sent + 1)
        assert [int.from_bytes(f[1][:4], "little") for f in got] == list(range(sent + 1))
    finally:
        sender.shutdown()
        slow.shutdown()


def test_a_real_time_node_asks_for_sched_fifo_and_says_what_it_got():
    """In a process of its own (the test's own scheduling stays as it is)."""
    import os
    import subprocess
    import sys

    code = "from hil.nodes.node_main import realtime_scheduling as r; import os; print(r()); print(os.sched_getscheduler(0))"
    def ask(value):
        env = dict(os.environ, HIL_RT_PRIORITY=value)
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
        return out.stdout.split("\n")[:2]
    got, policy = ask("7")
    if got.startswith("SCHED_FIFO"):
        assert got == "SCHED_FIFO 7" and int(policy) == os.SCHED_FIFO
    else:
        assert got.startswith("SCHED_OTHER (SCHED_FIFO refused: ") and int(policy) == os.SCHED_OTHER
    assert ask("0") == ["SCHED_OTHER", str(os.SCHED_OTHER)]
    message = "HIL_RT_PRIORITY: must be an integer from 0 (do not ask) to 99, got 'high'"
    assert ask("high")[0] == f"SCHED_OTHER ({message})"   # a node started by hand
    # the command refuses it before anything runs, on one line
    cli = subprocess.run([sys.executable, "-m", "hil", "run", "--no-plot"], capture_output=True,
                         text=True, env=dict(os.environ, HIL_RT_PRIORITY="high"))
    assert cli.returncode == 2 and cli.stderr == f"hil: {message}\n"
    assert ask("100")[0].startswith("SCHED_OTHER (HIL_RT_PRIORITY: must be an integer")


def test_a_node_loop_runs_without_gc_pauses_and_restores_the_collector():
    import gc

    from hil.nodes.node_main import no_gc_pauses

    assert gc.isenabled()
    with no_gc_pauses():
        assert not gc.isenabled() and gc.get_freeze_count() > 0
    assert gc.isenabled() and gc.get_freeze_count() == 0
