"""The local bus across processes: the 100,000-frame three-process flood, all nodes
flooding each other at once (no deadlock), total order, stale sockets of SIGKILLed
processes, and the ping-pong round trip.

The child processes use python-can's public API only (can.Bus(interface="hil_local")),
as any python-can program would.
"""
from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time

import can
import numpy as np
import pytest

from hil.bus.pingpong import round_trip_times, summary
from hil.bus.transport import new_channel_name

# One node: joins, says so, waits for "go", sends its frames as fast as it can, then
# reads until it has the frames it expects; saves (sender, sequence) of every frame.
NODE_SCRIPT = r"""
import json, sys, time
import can
import numpy as np
cfg = json.loads(sys.argv[1])
bus = can.Bus(interface="hil_local", channel=cfg["channel"], **cfg["bus"])
print("joined", flush=True)
sys.stdin.readline()
me, n_send, expect = cfg["index"], cfg["send"], cfg["expect"]
msg = can.Message(arbitration_id=0x020 + me, is_fd=True, is_extended_id=False, data=bytearray(16))
got = np.zeros((expect, 2), dtype=np.int64)
t0 = time.perf_counter()
pause_every = cfg.get("pause_every", 0)
for k in range(n_send):
    msg.data[0:4] = k.to_bytes(4, "little")
    bus.send(msg)
    if pause_every and k % pause_every == pause_every - 1:
        time.sleep(0.0002)  # let the other sender in
t_send = time.perf_counter() - t0
n = 0
while n < expect:
    m = bus.recv(20.0)
    if m is None:
        break
    got[n, 0] = m.arbitration_id - 0x020
    got[n, 1] = int.from_bytes(m.data[0:4], "little")
    n += 1
t_total = time.perf_counter() - t0
np.save(cfg["out"], got[:n])
print(json.dumps({"send_s": t_send, "total_s": t_total}), flush=True)
bus.shutdown()
"""


def run_nodes(tmp_path, plans, bus_kwargs=None, timeout=60.0, pause_every=0):
    """Start one process per plan (send, expect), let them all join, then go.

    Returns, per node, the (sender, sequence) array it received and its timing.
    """
    channel = new_channel_name("procs")
    procs = []
    try:
        for index, (n_send, expect) in enumerate(plans):
            cfg = {"channel": channel, "index": index, "send": n_send, "expect": expect,
                   "out": str(tmp_path / f"node{index}.npy"), "bus": bus_kwargs or {},
                   "pause_every": pause_every}
            procs.append(subprocess.Popen([sys.executable, "-c", NODE_SCRIPT, json.dumps(cfg)],
                                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True))
        for proc in procs:
            assert proc.stdout.readline().strip() == "joined"
        for proc in procs:  # everyone has joined before anyone sends
            proc.stdin.write("go\n")
            proc.stdin.flush()
        timings = []
        for proc in procs:
            out, _ = proc.communicate(timeout=timeout)
            assert proc.returncode == 0, f"node failed with code {proc.returncode}"
            timings.append(json.loads(out.strip().splitlines()[-1]))
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    received = [np.load(tmp_path / f"node{i}.npy") for i in range(len(plans))]
    return received, timings


def test_three_processes_100k_frames_all_delivered_in_order(tmp_path):
    """10 s of 10 kHz traffic (100,000 FD frames), unpaced, to two receivers."""
    n = 100_000
    received, timings = run_nodes(tmp_path, [(n, 0), (0, n), (0, n)], timeout=120.0)
    for got in received[1:]:
        assert len(got) == n, f"lost {n - len(got)} frames"
        assert np.all(got[:, 0] == 0)
        assert np.array_equal(got[:, 1], np.arange(n)), "frames reordered or duplicated"
    rate = n / timings[0]["send_s"]
    print(f"\n100k frames to 2 receivers: sent in {timings[0]['send_s']:.2f} s ({rate:,.0f} frames/s, "
          f"{rate / 10_000:.1f}x the 10 kHz rate), receivers done in "
          f"{max(t['total_s'] for t in timings[1:]):.2f} s")
    assert rate > 10_000  # faster than real time even unpaced against blocking queues


def test_three_processes_flooding_each_other_do_not_deadlock(tmp_path):
    """Each sends all of its share before reading: blocked senders must drain their queues."""
    n = 20_000
    received, _ = run_nodes(tmp_path, [(n, 2 * n)] * 3)
    for me, got in enumerate(received):
        assert len(got) == 2 * n
        assert me not in got[:, 0]
        for other in {0, 1, 2} - {me}:
            assert np.array_equal(got[got[:, 0] == other, 1], np.arange(n)), f"node {me}: stream of {other} broken"


def test_total_order_gives_every_receiver_the_same_interleaving(tmp_path):
    # Two senders at once, two observers. A flooding sender that never pauses can keep the
    # channel lock to itself (flock is not fair), so the senders pause now and then.
    n = 5_000
    plans = [(n, n), (n, n), (0, 2 * n), (0, 2 * n)]
    received, _ = run_nodes(tmp_path, plans, bus_kwargs={"total_order": True}, pause_every=50)
    for me, got in enumerate(received):
        assert len(got) == plans[me][1]
    for observer in received[2:]:
        for sender in (0, 1):
            assert np.array_equal(observer[observer[:, 0] == sender, 1], np.arange(n))
    assert np.array_equal(received[2], received[3]), "the observers saw different orders"
    senders_switch = np.count_nonzero(np.diff(received[2][:, 0]))
    assert senders_switch > 10  # the two senders really were interleaved


SLEEPER_SCRIPT = r"""
import sys, time, can
bus = can.Bus(interface="hil_local", channel=sys.argv[1])
print(bus.socket_path, flush=True)
time.sleep(60)
"""


def start_sleeper(channel):
    proc = subprocess.Popen([sys.executable, "-c", SLEEPER_SCRIPT, channel], stdout=subprocess.PIPE, text=True)
    path = proc.stdout.readline().strip()
    assert os.path.exists(path) and os.path.basename(path).startswith(f"{proc.pid}-")
    return proc, path


def kill(proc):
    proc.send_signal(signal.SIGKILL)
    proc.wait()


@contextlib.contextmanager
def a_peer_killed():
    """(sender, receiver, the socket path of a third node): the sender has sent frame 0 to
    all three, then the third node's process was killed with SIGKILL."""
    channel = new_channel_name("stale")
    with can.Bus(interface="hil_local", channel=channel) as sender, \
            can.Bus(interface="hil_local", channel=channel) as receiver:
        proc, path = start_sleeper(channel)
        sender.send(can.Message(arbitration_id=1, data=b"\x00"))  # picks up the sleeper
        kill(proc)
        yield sender, receiver, path


def test_stale_socket_of_killed_process_is_removed_by_a_sender():
    with a_peer_killed() as (sender, receiver, path):
        assert os.path.exists(path)  # SIGKILL leaves the socket file behind
        for k in range(3):
            sender.send(can.Message(arbitration_id=1, data=bytes([k + 1])), timeout=1.0)
        assert not os.path.exists(path)
        assert [receiver.recv(1.0).data[0] for _ in range(4)] == [0, 1, 2, 3]  # nobody else lost anything


def test_a_dead_peer_refused_once_elsewhere_is_dropped_by_the_next_send():
    """A compiled loop's send to a killed peer is refused (ECONNREFUSED) and finished in
    Python (LocalBus.send_rest): the kernel has disconnected that socket from the dead
    peer, and the bus's send on it meets ENOTCONN, which is the same dead peer."""
    with a_peer_killed() as (sender, receiver, path):
        [sock] = [s for name, s in sender._peers if name in os.path.basename(path)]
        datagram = sender._pack(can.Message(arbitration_id=1, data=b"\x01"))
        with pytest.raises(ConnectionRefusedError):
            sock.send(datagram)  # the compiled loop's send
        sender.send_rest(datagram, 1, 0, timeout=1.0)  # its end, in Python
        sender.send(can.Message(arbitration_id=1, data=b"\x02"), timeout=1.0)
        assert not os.path.exists(path)
        assert [receiver.recv(1.0).data[0] for _ in range(3)] == [0, 1, 2]


def test_stale_socket_of_killed_process_is_removed_when_a_node_joins():
    channel = new_channel_name("stale")
    proc, path = start_sleeper(channel)
    kill(proc)
    assert os.path.exists(path)
    with can.Bus(interface="hil_local", channel=channel) as a:
        assert not os.path.exists(path)
        with can.Bus(interface="hil_local", channel=channel) as b:
            a.send(can.Message(arbitration_id=2, data=b"\x2a"), timeout=1.0)
            assert b.recv(1.0).data == b"\x2a"
        directory = a.channel_path
    assert not os.path.exists(directory)  # the last one out removes the channel


def test_send_times_out_on_a_process_that_does_not_read():
    channel = new_channel_name("slow")
    with can.Bus(interface="hil_local", channel=channel) as sender:
        proc, _path = start_sleeper(channel)
        try:
            sent = 0
            start = time.monotonic()
            with pytest.raises(can.CanOperationError, match=r"timed out after 0.3 s .* is not reading"):
                for k in range(100_000):
                    sender.send(can.Message(arbitration_id=3, data=k.to_bytes(4, "little")), timeout=0.3)
                    sent += 1
            assert time.monotonic() - start >= 0.27
            assert 1 <= sent < 10_000  # blocked by the sleeper's small queue, nothing dropped
        finally:
            kill(proc)


def test_ping_pong_round_trip_between_two_processes():
    times = round_trip_times("hil_local", new_channel_name("ping"), count=3_000, warmup=200)
    print("\n" + summary(times))
    assert len(times) == 3_000
    # Generous: the machine is shared. The typical figure on an idle core is ~20 us.
    assert np.median(times) < 1e-3


def test_channels_left_by_killed_processes_are_removed_when_a_new_channel_opens():
    dead, live, fresh = (new_channel_name("sweep") for _ in range(3))
    with can.Bus(interface="hil_local", channel=live) as live_node:
        proc, path = start_sleeper(dead)
        proc2, _ = start_sleeper(live)  # a live process in the live channel too
        try:
            kill(proc)
            dead_dir = os.path.dirname(path)
            assert os.path.isdir(dead_dir)  # SIGKILL left the channel behind
            listed = {c["channel"] for c in can.detect_available_configs(interfaces=["hil_local"])}
            assert live in listed and dead not in listed
            with can.Bus(interface="hil_local", channel=fresh):
                assert not os.path.exists(dead_dir)  # swept
                assert len([n for n in os.listdir(live_node.channel_path) if n.endswith(".sock")]) == 2  # untouched
        finally:
            kill(proc2)
