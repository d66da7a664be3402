"""The [mocap] table of robot.toml: its keys are the registry's (source, server and each protocol's
own), so a new protocol adds its keys in its registry entry only.

    [mocap]  source = "natnet" | "qualisys" | "zenoh" | "none",
             server = "udp/HOST:PORT" (natnet) | "tcp/HOST:PORT" (qualisys: QTM's RT port, 22223),
             rigid_body_id = 1 and local_address = "" (natnet: this machine's address on Motive's
             network; "" = the wildcard), body_name = "" | body_index = 0 (qualisys),
             zenoh_key = "one/plain/key" (zenoh: no wildcards)
"""

from __future__ import annotations

from dataclasses import field, make_dataclass

from robot_agent.devices.mocap.registry import all_fields, protocol

MocapConfig = make_dataclass("MocapConfig", [(f.name, type(f.default), field(default=f.default))
                                             for _, f in all_fields()])
MocapConfig.__module__ = __name__
MocapConfig.__doc__ = "The [mocap] table: " + "; ".join(f"{f.name} ({p.name if p else 'all'}): {f.help}"
                                                       for p, f in all_fields())


def check(m) -> None:
    """ValueError naming the first key of the [mocap] table `m` that is wrong, and what to do."""
    chosen = protocol(m.source)
    for owner, f in all_fields():
        if f.check is not None and (owner in (None, chosen) or getattr(m, f.name) != f.default):
            f.check(getattr(m, f.name))
    for owner, f in all_fields():
        if f.exclusive and owner is not chosen and getattr(m, f.name) != f.default:
            raise ValueError(f"mocap.{f.name} is for source = {owner.name!r}; "
                             + chosen.hints.get(f.name, f"remove it for source = {m.source!r}"))
    chosen.check(m)
