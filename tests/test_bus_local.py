"""The local bus (hil.bus.local) within one process: delivery, frame fidelity, filters,
backpressure, join/leave, directory safety, channel isolation.

Cross-process behaviour is in test_bus_local_procs.py.
"""
from __future__ import annotations

import os
import pathlib
import random
import shutil
import signal
import tempfile
import stat
import time

import can
import pytest

from hil.bus.local import LocalBus, check_private_dir
from hil.bus.transport import new_channel_name
from hil.stop_signals import Stopped, stop_on_signals


@pytest.fixture
def tmp_path(tmp_path_factory):
    """A short private directory (a socket path must fit in 107 bytes)."""
    path = tempfile.mkdtemp(prefix="hb", dir="/tmp")
    yield pathlib.Path(path)
    shutil.rmtree(path, ignore_errors=True)


@pytest.fixture
def channel():
    return new_channel_name("test")


@pytest.fixture
def nodes(channel):
    """Open nodes on one channel; shut them all down afterwards."""
    opened = []

    def open_node(**kwargs):
        bus = can.Bus(interface="hil_local", channel=kwargs.pop("channel", channel), **kwargs)
        opened.append(bus)
        return bus

    yield open_node
    for bus in opened:
        bus.shutdown()


def drain(bus, timeout=0.05):
    out = []
    while (msg := bus.recv(timeout)) is not None:
        out.append(msg)
    return out


def frame(k, sender=0, **kwargs):
    return can.Message(arbitration_id=0x100 + sender, data=k.to_bytes(4, "little") + bytes([sender]) * 4,
                       is_extended_id=False, **kwargs)


def test_python_can_entry_point_opens_a_local_bus(nodes):
    bus = nodes()
    assert isinstance(bus, LocalBus)
    assert os.path.exists(bus.socket_path)
    assert os.path.basename(bus.socket_path).startswith(f"{os.getpid()}-")  # pid in the name


def pump(buses, inboxes):
    """Read whatever is waiting (one thread plays every node, so it must read as it goes)."""
    for bus, inbox in zip(buses, inboxes):
        while (msg := bus.recv(0)) is not None:
            inbox.append(msg)


def seq(msg):
    return int.from_bytes(msg.data[:4], "little")


def test_three_nodes_every_frame_to_both_others_in_order_not_to_self(nodes):
    buses = [nodes(), nodes(), nodes()]
    inboxes = [[], [], []]
    counts = [0, 0, 0]
    rng = random.Random(1)
    for _ in range(900):
        who = rng.randrange(3)  # interleave the senders
        buses[who].send(frame(counts[who], who), timeout=1.0)
        counts[who] += 1
        pump(buses, inboxes)
    for bus, inbox in zip(buses, inboxes):
        inbox.extend(drain(bus))
    for me, inbox in enumerate(inboxes):
        senders = [m.arbitration_id - 0x100 for m in inbox]
        assert me not in senders, f"node {me} received its own frame"
        for other in {0, 1, 2} - {me}:
            seqs = [seq(m) for m in inbox if m.arbitration_id - 0x100 == other]
            assert seqs == list(range(counts[other])), f"node {me} lost or reordered frames of node {other}"
    assert min(counts) > 200


def test_interleaved_senders_keep_send_order_at_a_single_receiver(nodes):
    # From one thread, the send order is a global order: a receiver must see exactly it.
    a, b, r = nodes(), nodes(), nodes()
    got = []
    for k in range(500):
        (a if k % 3 else b).send(frame(k, k % 3 == 0), timeout=1.0)
        pump([a, b, r], [[], [], got])
    got.extend(drain(r))
    assert [seq(m) for m in got] == list(range(500))


def test_receive_own_messages_echoes_with_is_rx_false(nodes):
    a, b = nodes(receive_own_messages=True), nodes()
    a.send(frame(1))
    b.send(frame(2, 1))
    own, other = a.recv(1.0), a.recv(1.0)
    assert int.from_bytes(own.data[:4], "little") == 1 and own.is_rx is False
    assert int.from_bytes(other.data[:4], "little") == 2 and other.is_rx is True
    assert b.recv(1.0).is_rx is True
    assert a.recv(0) is None and b.recv(0) is None


def _fields(m):
    return (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_error_frame, m.is_fd,
            m.bitrate_switch, m.error_state_indicator, m.dlc, bytes(m.data))


def test_frames_round_trip_bit_exact(nodes):
    a, b = nodes(), nodes()
    rng = random.Random(7)
    sent = []
    for length in (0, 1, 8, 12, 16, 20, 24, 32, 48, 64):
        for brs in (False, True):
            for esi in (False, True):
                data = bytes(rng.randrange(256) for _ in range(length))
                sent.append(can.Message(arbitration_id=rng.randrange(1 << 29), is_extended_id=True, is_fd=True,
                                        bitrate_switch=brs, error_state_indicator=esi, data=data))
    sent.append(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b"\xff" * 8))
    sent.append(can.Message(arbitration_id=0x000, is_extended_id=False, data=b""))
    sent.append(can.Message(arbitration_id=0x1FFFFFFF, is_extended_id=True, data=bytes(range(8))))
    sent.append(can.Message(arbitration_id=0x123, is_extended_id=False, is_remote_frame=True, dlc=6))
    sent.append(can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, is_remote_frame=True, dlc=0))
    sent.append(can.Message(arbitration_id=0x004, is_extended_id=False, is_error_frame=True, data=bytes(8)))
    before = time.time()
    got = []
    for m in sent:
        a.send(m, timeout=1.0)
        got.append(b.recv(1.0))
    assert b.recv(0) is None
    assert [_fields(m) for m in got] == [_fields(m) for m in sent]
    assert all(before <= m.timestamp <= time.time() and m.channel == a.channel for m in got)
    assert all(m.dlc == len(m.data) for m in got if not m.is_remote_frame)


def test_can_filters_select_ids(nodes):
    a = nodes()
    only_0x2x = nodes(can_filters=[{"can_id": 0x020, "can_mask": 0x7F0, "extended": False}])
    only_ext = nodes(can_filters=[{"can_id": 0x18DAF100, "can_mask": 0x1FFFFF00, "extended": True}])
    ids = [(0x010, False), (0x020, False), (0x02F, False), (0x120, False), (0x18DAF1AB, True), (0x18DAF2AB, True)]
    for arb, ext in ids:
        a.send(can.Message(arbitration_id=arb, is_extended_id=ext, data=b"\x01"))
    assert [m.arbitration_id for m in drain(only_0x2x)] == [0x020, 0x02F]
    assert [m.arbitration_id for m in drain(only_ext)] == [0x18DAF1AB]


def test_one_thread_may_play_several_nodes_without_reading_between_sends(nodes):
    a, b, c = nodes(), nodes(), nodes()
    n = 2_000  # far more than a kernel queue holds (net.unix.max_dgram_qlen)
    for k in range(n):
        a.send(frame(k), timeout=None)  # must not block for ever on b and c
    for bus in (b, c):
        assert [seq(m) for m in drain(bus)] == list(range(n))


def test_send_blocks_then_times_out_when_a_receiver_does_not_read(nodes):
    # max_backlog=0: the sleeper's frames stay in its small kernel queue (in one process a
    # blocked sender would otherwise move them to the sleeper's memory backlog).
    sender, reader, sleeper = nodes(), nodes(), nodes(max_backlog=0)
    timeout = 0.2
    sent = 0
    start = time.monotonic()
    with pytest.raises(can.CanOperationError, match="not reading"):
        for k in range(100_000):
            sender.send(frame(k), timeout=timeout)
            sent += 1
            assert reader.recv(1.0) is not None  # one node keeps up, the other never reads
    waited = time.monotonic() - start
    assert 1 <= sent < 10_000  # the kernel queue is small (net.unix.max_dgram_qlen)
    assert waited >= timeout * 0.9
    # Backpressure, not loss: the sleeper gets exactly what send() accepted, in order.
    got = [int.from_bytes(m.data[:4], "little") for m in drain(sleeper)]
    assert got == list(range(sent))
    # After draining, sending works again.
    sender.send(frame(sent + 1), timeout=timeout)
    assert int.from_bytes(sleeper.recv(1.0).data[:4], "little") == sent + 1


def test_recv_timeout(nodes):
    a = nodes()
    nodes()
    for timeout in (0.0, 0.05, 0.2):
        start = time.monotonic()
        assert a.recv(timeout) is None
        elapsed = time.monotonic() - start
        assert timeout * 0.9 <= elapsed < timeout + 0.1


def test_join_receives_only_frames_sent_after_joining_and_leave_is_clean(nodes, channel):
    a = nodes()
    early = nodes()
    a.send(frame(0))
    late = nodes()
    a.send(frame(1))
    assert [int.from_bytes(m.data[:4], "little") for m in drain(early)] == [0, 1]
    assert [int.from_bytes(m.data[:4], "little") for m in drain(late)] == [1]
    path = late.socket_path
    late.shutdown()
    assert not os.path.exists(path)
    a.send(frame(2))  # the leaver is no longer addressed, nothing breaks
    assert int.from_bytes(early.recv(1.0).data[:4], "little") == 2
    with pytest.raises(can.CanOperationError, match="shut down"):
        late.send(frame(3))


def test_last_node_leaving_removes_the_channel_directory(channel):
    a = can.Bus(interface="hil_local", channel=channel)
    b = can.Bus(interface="hil_local", channel=channel)
    directory = a.channel_path
    a.shutdown()
    assert os.path.isdir(directory)
    b.shutdown()
    assert not os.path.exists(directory)
    c = can.Bus(interface="hil_local", channel=channel)  # and the channel can be reopened
    c.shutdown()


def test_a_stop_signal_while_the_last_node_leaves_is_answered_after_it(channel, monkeypatch):
    """SIGTERM in the middle of shutdown (a `hil run` node when its host dies): the node
    leaves the channel whole (the last one out removes it), then the signal stops it."""
    a = can.Bus(interface="hil_local", channel=channel)
    directory = a.channel_path
    remove_stale = LocalBus._remove_stale

    def signalled_midway(self, name):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)  # the handler has had its chance to run here
        remove_stale(self, name)

    monkeypatch.setattr(LocalBus, "_remove_stale", signalled_midway)
    with pytest.raises(Stopped) as stopped:
        with stop_on_signals():
            a.shutdown()
    assert stopped.value.signum == signal.SIGTERM
    assert not os.path.exists(directory)


def test_two_channels_are_isolated(nodes):
    one, two = new_channel_name("iso"), new_channel_name("iso")
    a1, b1 = nodes(channel=one), nodes(channel=one)
    a2, b2 = nodes(channel=two), nodes(channel=two)
    a1.send(frame(1))
    a2.send(frame(2))
    assert [int.from_bytes(m.data[:4], "little") for m in drain(b1)] == [1]
    assert [int.from_bytes(m.data[:4], "little") for m in drain(b2)] == [2]
    assert drain(a1) == [] and drain(a2) == []


def test_directories_are_private_mode_0700(nodes):
    bus = nodes()
    for path in (bus.channel_path, os.path.dirname(bus.channel_path)):
        st = os.lstat(path)
        assert stat.S_ISDIR(st.st_mode) and stat.S_IMODE(st.st_mode) == 0o700 and st.st_uid == os.getuid()


def test_base_dir_is_created_private(tmp_path, channel):
    base = tmp_path / "hil-can"
    with can.Bus(interface="hil_local", channel=channel, base_dir=str(base)) as bus:
        assert stat.S_IMODE(os.stat(base).st_mode) == 0o700
        assert bus.channel_path == str(base / channel)


def test_refuses_a_directory_open_to_others(tmp_path, channel):
    base = tmp_path / "shared"
    base.mkdir()
    os.chmod(base, 0o755)
    with pytest.raises(can.CanInitializationError, match="lets other users in"):
        can.Bus(interface="hil_local", channel=channel, base_dir=str(base))


def test_refuses_a_symlinked_directory(tmp_path, channel):
    real = tmp_path / "real"
    real.mkdir(mode=0o700)
    link = tmp_path / "link"
    link.symlink_to(real)
    with pytest.raises(can.CanInitializationError, match="symbolic link"):
        can.Bus(interface="hil_local", channel=channel, base_dir=str(link))


@pytest.mark.skipif(os.getuid() != 0, reason="needs root to give a directory to another user")
def test_refuses_a_directory_owned_by_another_user(tmp_path, channel):
    base = tmp_path / "theirs"
    base.mkdir(mode=0o700)
    os.chown(base, 65534, 65534)
    with pytest.raises(can.CanInitializationError, match="owned by uid 65534"):
        can.Bus(interface="hil_local", channel=channel, base_dir=str(base))
    with pytest.raises(can.CanInitializationError, match="owned by uid 65534"):
        check_private_dir(str(base))


@pytest.mark.parametrize("bad", ["", "a/b", "..", ".hidden", "-x", "x" * 49, "sp ace"])
def test_bad_channel_names_are_refused(bad):
    with pytest.raises(ValueError, match="channel"):
        can.Bus(interface="hil_local", channel=bad)


def test_too_long_socket_path_is_refused_clearly(channel):
    deep = "/tmp/" + "d" * 90
    with pytest.raises(ValueError, match="longer than 107 bytes"):
        can.Bus(interface="hil_local", channel=channel, base_dir=deep)
    assert not os.path.exists(deep)


def test_bad_frames_are_refused_with_clear_errors(nodes):
    a = nodes()
    classic = nodes(fd=False)
    with pytest.raises(ValueError, match="too long for a classic CAN frame"):
        a.send(can.Message(arbitration_id=1, is_extended_id=False, data=bytes(9), check=False))
    with pytest.raises(ValueError, match="standard ID 0x800 out of range"):
        a.send(can.Message(arbitration_id=0x800, is_extended_id=False, data=b"", check=False))
    with pytest.raises(ValueError, match="extended ID 0x20000000 out of range"):
        a.send(can.Message(arbitration_id=1 << 29, is_extended_id=True, data=b"", check=False))
    with pytest.raises(ValueError, match="classic bus"):
        classic.send(can.Message(arbitration_id=1, is_fd=True, data=bytes(12)))


def test_classic_node_does_not_see_fd_frames(nodes):
    fd_node, classic = nodes(), nodes(fd=False)
    fd_node.send(can.Message(arbitration_id=0x20, is_extended_id=False, is_fd=True, data=bytes(16)))
    fd_node.send(can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(8)))
    assert [m.arbitration_id for m in drain(classic)] == [0x100]
    assert classic.protocol == can.CanProtocol.CAN_20 and fd_node.protocol == can.CanProtocol.CAN_FD


def test_fileno_signals_a_waiting_frame(nodes):
    import select

    a, b = nodes(), nodes()
    assert select.select([b.fileno()], [], [], 0)[0] == []
    a.send(frame(5))
    assert select.select([b.fileno()], [], [], 1.0)[0] == [b.fileno()]
    assert int.from_bytes(b.recv(0).data[:4], "little") == 5


def test_total_order_nodes_deliver_in_order(nodes):
    a, b, c = (nodes(total_order=True) for _ in range(3))
    got = []
    for k in range(200):
        (a if k % 2 else b).send(frame(k, k % 2), timeout=1.0)
        pump([a, b, c], [[], [], got])
    got.extend(drain(c))
    assert [seq(m) for m in got] == list(range(200))


def test_notifier_thread_receives_while_another_thread_sends(nodes):
    a, b = nodes(), nodes()
    reader = can.BufferedReader()
    notifier = can.Notifier(b, [reader], timeout=0.05)
    try:
        n = 3_000
        for k in range(n):
            a.send(frame(k), timeout=5.0)
        got = []
        deadline = time.monotonic() + 10.0
        while len(got) < n and time.monotonic() < deadline:
            if (msg := reader.get_message(0.5)) is not None:
                got.append(seq(msg))
    finally:
        notifier.stop()
    assert got == list(range(n))
