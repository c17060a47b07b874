"""Round-trip latency of a bus between two processes (ping-pong), for reports and tests.

Part of the harness's bus layer (`hil/bus/`). The harness exchanges two frames per tick
in lock-step (PlantSample out, GateCommand back), so the ping-pong round trip between two
processes bounds its speed: at 100 us per tick, a real-time factor of 3 leaves 33 us per
tick for the round trip and both nodes' work.

    python -m hil.bus.pingpong [--bus local:NAME|socketcan:vcan0] [--count 20000]

runs an echo process (python-can public API only) and prints the round-trip statistics.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import can
import numpy as np

PING_ID = 0x020  # same IDs and sizes as PlantSample / GateCommand
PONG_ID = 0x010
HELLO_ID = 0x7FF

# The echo side: python-can public API only, so it proves any python-can program works.
ECHO_SCRIPT = """
import ast, sys, can
interface, channel, count = sys.argv[1], sys.argv[2], int(sys.argv[3])
bus = can.Bus(interface=interface, channel=channel, fd=True, **ast.literal_eval(sys.argv[4]))
bus.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
pong = can.Message(arbitration_id=0x010, data=bytes(12), is_fd=True, is_extended_id=False)
for _ in range(count):
    ping = bus.recv(10.0)
    if ping is None:
        sys.exit("echo: no ping for 10 s")
    pong.data = ping.data[:12]
    bus.send(pong)
bus.shutdown()
"""


def round_trip_times(interface: str, channel: str, count: int = 20_000, *, warmup: int = 500,
                     bus_kwargs: dict | None = None) -> np.ndarray:
    """Ping `count` times through an echo process; return the round trips [s].

    `bus_kwargs` (plain literals) go to can.Bus on both sides.
    """
    if count < 1 or warmup < 0:
        raise ValueError(f"pingpong: need count >= 1 and warmup >= 0, got {count}, {warmup}")
    bus_kwargs = dict(bus_kwargs or {})
    bus = can.Bus(interface=interface, channel=channel, fd=True, **bus_kwargs)
    try:
        echo = subprocess.Popen(
            [sys.executable, "-c", ECHO_SCRIPT, interface, channel, str(count + warmup), repr(bus_kwargs)],
            env=dict(os.environ),
        )
        try:
            hello = bus.recv(30.0)
            if hello is None or hello.arbitration_id != HELLO_ID:
                raise RuntimeError(f"pingpong: the echo process did not join channel {channel}")
            times = np.empty(count + warmup)
            ping = can.Message(arbitration_id=PING_ID, data=bytearray(16), is_fd=True, is_extended_id=False)
            for k in range(count + warmup):
                ping.data[0:4] = k.to_bytes(4, "little")
                t0 = time.perf_counter()
                bus.send(ping)
                pong = bus.recv(10.0)
                times[k] = time.perf_counter() - t0
                if pong is None or int.from_bytes(pong.data[0:4], "little") != k:
                    raise RuntimeError(f"pingpong: ping {k} not echoed correctly: {pong}")
            if echo.wait(30.0) != 0:
                raise RuntimeError(f"pingpong: echo process failed with code {echo.returncode}")
        finally:
            if echo.poll() is None:
                echo.kill()
                echo.wait()
    finally:
        bus.shutdown()
    return times[warmup:]


def summary(times: np.ndarray) -> str:
    """One line: median, 99th percentile and max round trip [us]."""
    us = times * 1e6
    return (f"round trip over {len(us)} pings: median {np.median(us):.1f} us, "
            f"p99 {np.percentile(us, 99):.1f} us, max {us.max():.1f} us")


def main(argv: list[str] | None = None) -> int:
    from hil.bus.transport import open_spec_args

    parser = argparse.ArgumentParser(prog="python -m hil.bus.pingpong", description=__doc__.splitlines()[0])
    parser.add_argument("--bus", default="local", help="local[:NAME] or socketcan:IFACE (default: a fresh local channel)")
    parser.add_argument("--count", type=int, default=20_000)
    parser.add_argument("--total-order", action="store_true", help="local bus: serialise senders (total order)")
    args = parser.parse_args(argv)
    try:
        interface, channel = open_spec_args(args.bus)
    except ValueError as error:
        parser.error(str(error))
    if interface == "virtual":
        parser.error("the virtual bus lives inside one process: use local or socketcan")
    kwargs = {"total_order": True} if args.total_order else {}
    if kwargs and interface != "hil_local":
        parser.error("--total-order applies to the local bus only")
    times = round_trip_times(interface, channel, args.count, bus_kwargs=kwargs)
    print(f"{interface}:{channel}{' (total order)' if kwargs else ''}: {summary(times)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
