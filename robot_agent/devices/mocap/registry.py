"""The motion-capture protocols the robot agent reads, by the name robot.toml gives them in
`[mocap] source`: each one's [mocap] keys and checks, how the agent opens it and how the probe reads it.

Every protocol reads `source` and may read `server` (its address, as robot.toml spells it); the keys a
protocol declares are refused under another source when `exclusive` and set (not their default), and
otherwise ignored there; a key's own `check` runs whenever its protocol is chosen or it is set.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from robot_agent.devices.mocap.natnet import config as natnet_config
from robot_agent.devices.mocap.natnet import source as natnet_source
from robot_agent.devices.mocap.pose import NoPose
from robot_agent.devices.mocap.qualisys import config as qualisys_config
from robot_agent.devices.mocap.qualisys import source as qualisys_source
from robot_agent.devices.mocap.zenoh import config as zenoh_config
from robot_agent.devices.mocap.zenoh import source as zenoh_source


@dataclass(frozen=True)
class Field:
    """One key of the [mocap] table; its type is its default's."""

    name: str
    default: object
    help: str
    check: Callable[[object], None] | None = None  # ValueError naming mocap.NAME
    exclusive: bool = False  # refused when set under another source


@dataclass(frozen=True)
class MocapProtocol:
    name: str
    fields: tuple[Field, ...]  # the keys it reads besides source and server
    check: Callable[[object], None]  # ValueError naming the key of a table that cannot work
    open: Callable[..., object]  # (mocap config, zenoh session or None) -> a Recording pose source, not started
    probe: Callable[[object], dict]  # mocap config -> the probe's report {"ok": bool, "source": ..., ...}
    hints: dict[str, str] = field(default_factory=dict)  # another protocol's key set here -> what to do instead


COMMON_FIELDS = (
    Field("source", "natnet", "the protocol, one of the registry's names"),
    Field("server", "udp/127.0.0.1:1510", "the motion-capture server's address (natnet: udp/HOST:1510, qualisys: tcp/HOST:22223)"),
)

_BODY_BY_ID = "NatNet selects the body with mocap.rigid_body_id"

PROTOCOLS: dict[str, MocapProtocol] = {p.name: p for p in (
    MocapProtocol(
        "natnet",
        (Field("rigid_body_id", 1, "the robot's rigid body id in Motive"),
         Field("local_address", "", "this machine's address on Motive's network (\"\" = the wildcard; never "
                                    "loopback for a remote server)", exclusive=True)),
        natnet_config.check, natnet_source.open_recording, natnet_source.probe,
        hints={"body_name": _BODY_BY_ID, "body_index": _BODY_BY_ID}),
    MocapProtocol(
        "qualisys",
        (Field("body_name", "", "the 6DOF body's name in QTM (\"\" = by body_index)", exclusive=True),
         Field("body_index", 0, "0-based, in the order of QTM's 6DOF bodies", qualisys_config.check_body_index,
               exclusive=True)),
        qualisys_config.check, qualisys_source.open_recording, qualisys_source.probe),
    MocapProtocol(
        "zenoh",
        (Field("zenoh_key", "", "the one plain key a pose bridge publishes PoseTelemetry on", zenoh_config.check_key),),
        zenoh_config.check, zenoh_source.open_recording, zenoh_source.probe),
    MocapProtocol(
        "none", (), lambda m: None, lambda m, session=None: NoPose(),
        lambda m: {"ok": True, "source": "none"}),
)}


def all_fields() -> list[tuple[MocapProtocol | None, Field]]:
    """Every [mocap] key with the protocol that declares it (None: every protocol's), in table order."""
    return [(None, f) for f in COMMON_FIELDS] + [(p, f) for p in PROTOCOLS.values() for f in p.fields]


def protocol(name: str) -> MocapProtocol:
    """The registry's entry for `[mocap] source = name`; ValueError naming the known ones."""
    try:
        return PROTOCOLS[name]
    except KeyError:
        raise ValueError(f"mocap.source {name!r} is not one of {', '.join(PROTOCOLS)}") from None
