"""The [mocap] checks for source = "qualisys": QTM's address, and the body given by one of name or index."""

from __future__ import annotations

from robot_agent.devices.mocap.qualisys.protocol import parse_qtm_endpoint


def check_body_index(value: int) -> None:
    if value < 0:
        raise ValueError(f"mocap.body_index {value} must be >= 0")


def check(m) -> None:
    """ValueError naming the key of a [mocap] table (source = "qualisys") that cannot work."""
    if m.body_name and m.body_index:
        raise ValueError("mocap.body_name and mocap.body_index both set: give the body by one of them")
    try:
        parse_qtm_endpoint(m.server)
    except ValueError:
        raise ValueError(f"mocap.server {m.server!r} is not a QTM address: for source = 'qualisys' set "
                         'server = "tcp/HOST:22223" (the QTM computer, its RT port)') from None
