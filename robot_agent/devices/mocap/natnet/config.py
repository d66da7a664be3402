"""The [mocap] checks for source = "natnet": the server's address, and a local address that reaches it."""

from __future__ import annotations

import ipaddress

from robot_agent.devices.mocap.natnet.source import bind_address, parse_natnet_endpoint


def check(m) -> None:
    """ValueError naming the key of a [mocap] table (source = "natnet") that cannot work."""
    try:
        host, _ = parse_natnet_endpoint(m.server)
    except ValueError:
        raise ValueError(f"mocap.server {m.server!r} is not a NatNet address: for source = 'natnet' set "
                         'server = "udp/HOST:1510" (the Motive computer, its command port)') from None
    if not m.local_address:
        return
    try:
        ipaddress.ip_address(host)
    except ValueError:  # a host name, resolved at start: check the local address on its own here
        host = "::" if ":" in m.local_address else "0.0.0.0"
    bind_address(host, m.local_address)
