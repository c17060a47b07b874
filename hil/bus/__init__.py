"""The harness's CAN bus layer: transport choice and this project's python-can interface.

- `hil.bus.transport`: ``--bus`` specs (auto, socketcan:IFACE, local:NAME, virtual),
  `open_bus`, `resolve_bus_spec`, `new_channel_name`, `has_socketcan`, `vcan_available`.
- `hil.bus.local`: `LocalBus`, python-can's ``hil_local`` interface, a vcan-like
  broadcast domain over Unix-domain datagram sockets for hosts without SocketCAN.
- `hil.bus.pingpong`: the round-trip latency between two processes.

Everything above the bus (nodes, runs) talks python-can only.
"""
from hil.bus.transport import (BusSpec, has_socketcan, new_channel_name, open_bus, parse_bus_spec,
                               resolve_bus_spec, vcan_available)

__all__ = ["BusSpec", "has_socketcan", "new_channel_name", "open_bus", "parse_bus_spec",
           "resolve_bus_spec", "vcan_available"]
