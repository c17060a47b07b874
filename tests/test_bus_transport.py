"""Transport selection (hil.bus.transport): --bus specs, auto's choice and its reason,
opening each transport through python-can, per-run channel names."""
from __future__ import annotations

import os
import re

import can
import pytest

from hil.bus import transport
from hil.bus.local import LocalBus
from hil.bus.transport import (BusSpec, has_socketcan, new_channel_name, open_bus, parse_bus_spec,
                               resolve_bus_spec, vcan_available)


@pytest.mark.parametrize("spec, expected", [
    ("auto", BusSpec("auto", None)),
    ("socketcan:vcan0", BusSpec("socketcan", "vcan0")),
    ("socketcan:can1", BusSpec("socketcan", "can1")),
    ("local:run-7", BusSpec("local", "run-7")),
    ("LOCAL:run-7", BusSpec("local", "run-7")),
    ("virtual:unit", BusSpec("virtual", "unit")),
])
def test_parse_good_specs(spec, expected):
    assert parse_bus_spec(spec) == expected
    assert str(parse_bus_spec(spec)) == str(expected)


def test_bare_local_and_virtual_get_fresh_channels():
    a, b = parse_bus_spec("local"), parse_bus_spec("local")
    assert a.transport == "local" and a.channel != b.channel
    assert parse_bus_spec("virtual").channel.startswith(f"hil-{os.getpid()}-")


@pytest.mark.parametrize("spec, message", [
    ("foo", "--bus: unknown transport 'foo' (use auto, socketcan:IFACE, local:NAME or virtual)"),
    ("", "--bus: empty transport"),
    ("udp_multicast:239.0.0.1", "udp_multicast is not allowed"),
    ("socketcan", "socketcan needs an interface"),
    ("socketcan:", "needs a name after the colon"),
    ("socketcan:much-too-long-name0", "bad SocketCAN interface name"),
    ("local:a/b", "bad local channel name 'a/b'"),
    ("auto:x", "'auto' takes no channel"),
])
def test_bad_specs_give_one_line_errors(spec, message):
    with pytest.raises(ValueError) as error:
        parse_bus_spec(spec)
    text = str(error.value)
    assert message in text and "\n" not in text


def test_new_channel_names_are_unique_and_carry_the_pid():
    names = {new_channel_name() for _ in range(2000)}
    assert len(names) == 2000
    assert all(re.fullmatch(rf"hil-{os.getpid()}-[0-9a-f]{{8}}", n) for n in names)


def test_auto_falls_back_to_local_without_af_can(monkeypatch):
    monkeypatch.setattr(transport, "has_socketcan", lambda: False)
    spec, description = resolve_bus_spec("auto")
    assert spec.transport == "local" and spec.channel.startswith("hil-")
    assert description == f"local:{spec.channel} (no AF_CAN in this kernel)"


def test_auto_picks_vcan0_when_it_is_up(monkeypatch):
    monkeypatch.setattr(transport, "has_socketcan", lambda: True)
    monkeypatch.setattr(transport, "vcan_available", lambda iface="vcan0": iface == "vcan0")
    spec, description = resolve_bus_spec("auto")
    assert spec == BusSpec("socketcan", "vcan0")
    assert description.startswith("socketcan:vcan0 (") and "is up" in description


def test_auto_says_why_when_vcan0_cannot_be_created(monkeypatch):
    monkeypatch.setattr(transport, "has_socketcan", lambda: True)
    monkeypatch.setattr(transport, "vcan_available", lambda iface="vcan0": False)
    monkeypatch.setattr(transport, "create_vcan", lambda iface="vcan0": (False, "cannot be set up (no permission)"))
    spec, description = resolve_bus_spec("auto")
    assert spec.transport == "local"
    assert description == (f"local:{spec.channel} (AF_CAN present but no vcan could be set up "
                           "(cannot be set up (no permission)))")


def test_auto_creates_a_vcan_of_the_runs_own_and_release_deletes_it(monkeypatch):
    created, commands = [], []
    monkeypatch.setattr(transport, "has_socketcan", lambda: True)
    monkeypatch.setattr(transport, "create_vcan", lambda iface: (created.append(iface) or True, "created and brought up"))
    monkeypatch.setattr(transport.subprocess, "run", lambda cmd, **kw: commands.append(cmd))
    a, description = resolve_bus_spec("auto")
    b, _ = resolve_bus_spec("auto")
    assert a.transport == b.transport == "socketcan" and a.channel != b.channel  # runs never share
    assert created == [a.channel, b.channel] and "this run's own vcan" in description
    transport.release_bus_spec(a)
    transport.release_bus_spec(BusSpec("socketcan", "vcan0"))  # never deletes an interface it did not make
    assert [c[1:] for c in commands] == [["link", "delete", "dev", a.channel]]


def test_auto_falls_back_to_a_shared_vcan0_when_it_cannot_create_one(monkeypatch):
    monkeypatch.setattr(transport, "has_socketcan", lambda: True)
    monkeypatch.setattr(transport, "create_vcan", lambda iface: (False, "cannot be set up (no permission)"))
    monkeypatch.setattr(transport, "vcan_available", lambda iface="vcan0": iface == "vcan0")
    spec, description = resolve_bus_spec("auto")
    assert spec == BusSpec("socketcan", "vcan0") and "would hear each other" in description


def test_auto_matches_this_machine():
    spec, description = resolve_bus_spec("auto")
    transport.release_bus_spec(spec)
    if has_socketcan():
        assert spec.transport in ("socketcan", "local")
    else:
        assert spec.transport == "local" and "no AF_CAN" in description
    assert "\n" not in description


def test_has_socketcan_agrees_with_the_kernel():
    import socket

    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
        works = True
    except (AttributeError, OSError):
        works = False
    assert has_socketcan() is works
    assert vcan_available("no/such") is False


@pytest.mark.parametrize("fd", [True, False])
def test_open_local_bus_round_trip(fd):
    name = new_channel_name()
    a, description = open_bus(f"local:{name}", fd=fd)
    b, _ = open_bus(f"local:{name}", receive_own_messages=True, fd=fd)
    try:
        assert isinstance(a, LocalBus) and description == f"local:{name} (as requested)"
        assert a.protocol == (can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20)
        msg = can.Message(arbitration_id=0x10, is_extended_id=False, is_fd=fd, data=bytes(range(12 if fd else 8)))
        a.send(msg)
        assert bytes(b.recv(1.0).data) == bytes(msg.data)
        b.send(msg)
        assert b.recv(1.0).is_rx is False  # own echo
        assert a.recv(1.0).is_rx is True
    finally:
        a.shutdown()
        b.shutdown()


def test_open_virtual_bus_round_trip():
    a, description = open_bus("virtual:unit-a")
    b, _ = open_bus("virtual:unit-a")
    c, _ = open_bus("virtual:unit-b")
    try:
        assert description == "virtual:unit-a (as requested)"
        a.send(can.Message(arbitration_id=0x20, is_extended_id=False, is_fd=True, data=bytes(16)))
        assert b.recv(1.0).arbitration_id == 0x20
        assert c.recv(0.05) is None and a.recv(0.05) is None
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_open_auto_opens_a_working_bus():
    bus, description = open_bus("auto")
    try:
        assert description.split(" ")[0] in (f"local:{bus.channel}", "socketcan:vcan0")
    finally:
        bus.shutdown()


@pytest.mark.skipif(has_socketcan(), reason="this kernel has AF_CAN")
def test_socketcan_without_af_can_fails_clearly():
    with pytest.raises(can.CanInitializationError, match="no AF_CAN in this kernel"):
        open_bus("socketcan:vcan0")


@pytest.mark.vcan
@pytest.mark.skipif(not vcan_available("vcan0"), reason="needs SocketCAN vcan0 up")
def test_socketcan_vcan0_round_trip():
    a, _ = open_bus("socketcan:vcan0")
    b, _ = open_bus("socketcan:vcan0")
    try:
        msg = can.Message(arbitration_id=0x123, is_extended_id=False, is_fd=True, data=bytes(range(64)))
        a.send(msg)
        got = b.recv(1.0)
        assert got is not None and bytes(got.data) == bytes(range(64)) and got.is_fd
    finally:
        a.shutdown()
        b.shutdown()
