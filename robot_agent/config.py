"""The device part of robot.toml, loaded with tomllib; unknown or bad keys are refused by name.

    [servos]      port = "/dev/dyretDynamixel", baudrate = 1000000, latency_timer_ms = 16, ids = [0, ..., 11]
    [actuators]   port = "/dev/dyretActuatorBoard", baudrate = 57600
    [ahrs]        port = "/dev/dyretImu", baudrate = 115200, rate_hz = 100
    [mocap]       source = "natnet" | "qualisys" | "zenoh" | "none",
                  server = "udp/HOST:PORT" (natnet) | "tcp/HOST:PORT" (qualisys: QTM's RT port, 22223),
                  rigid_body_id = 1 and local_address = "" (natnet: this machine's address on Motive's
                  network; "" = the wildcard), body_name = "" | body_index = 0 (qualisys),
                  zenoh_key = "one/plain/key" (zenoh: no wildcards)
Other top-level tables (agent, safety, gait, ...) belong to the robot agent and are left alone here.
"""

from __future__ import annotations

import ipaddress
import tomllib
from dataclasses import dataclass, field, fields

from common.keys import check_plain_key
from robot_agent.devices.mocap.sources import bind_address, parse_natnet_endpoint, parse_qtm_endpoint


class ConfigError(ValueError):
    """A bad robot.toml; the text names the key."""


@dataclass
class ServoConfig:
    port: str = "/dev/dyretDynamixel"
    baudrate: int = 1_000_000
    latency_timer_ms: float = 16.0  # the SDK's reply allowance: 2x this + 2 ms
    ids: list = field(default_factory=lambda: list(range(12)))  # servo-id order: 3 * leg + joint


@dataclass
class ActuatorConfig:
    port: str = "/dev/dyretActuatorBoard"
    baudrate: int = 57600


@dataclass
class AhrsConfig:
    port: str = "/dev/dyretImu"
    baudrate: int = 115200
    rate_hz: int = 100


@dataclass
class MocapConfig:
    source: str = "natnet"
    server: str = "udp/127.0.0.1:1510"
    rigid_body_id: int = 1  # natnet
    local_address: str = ""  # natnet: the local IP to bind ("" = the wildcard; never loopback for a remote server)
    body_name: str = ""  # qualisys: the 6DOF body's name in QTM ("" = by body_index)
    body_index: int = 0  # qualisys: 0-based, in the order of QTM's 6DOF bodies
    zenoh_key: str = ""  # zenoh: one plain key, no wildcards


@dataclass
class DeviceConfig:
    servos: ServoConfig = field(default_factory=ServoConfig)
    actuators: ActuatorConfig = field(default_factory=ActuatorConfig)
    ahrs: AhrsConfig = field(default_factory=AhrsConfig)
    mocap: MocapConfig = field(default_factory=MocapConfig)


DEVICE_TABLES = {"servos": ServoConfig, "actuators": ActuatorConfig, "ahrs": AhrsConfig, "mocap": MocapConfig}
MOCAP_SOURCES = ("natnet", "qualisys", "zenoh", "none")


def _section(name: str, cls, table) -> object:
    if not isinstance(table, dict):
        raise ConfigError(f"[{name}] must be a table")
    known = {f.name: f for f in fields(cls)}
    for key, value in table.items():
        if key not in known:
            raise ConfigError(f"unknown key {name}.{key}; known: {', '.join(known)}")
        expected = type(getattr(cls(), key))
        if expected is float and isinstance(value, int) and not isinstance(value, bool):
            value = table[key] = float(value)
        if not isinstance(value, expected) or isinstance(value, bool) != (expected is bool):
            raise ConfigError(f"{name}.{key} must be {expected.__name__}, got {value!r}")
    return cls(**table)


def read_toml(path: str) -> dict:
    """The TOML file at path, or ConfigError saying why it cannot be read."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as e:
        raise ConfigError(f"cannot read {path}: {e}") from e
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path} is not valid TOML: {e}") from e


def load_device_config(path: str) -> DeviceConfig:
    return device_config_from_dict(read_toml(path))


def device_config_from_dict(data: dict) -> DeviceConfig:
    cfg = DeviceConfig(**{name: _section(name, cls, data[name]) for name, cls in DEVICE_TABLES.items() if name in data})
    if cfg.mocap.source not in MOCAP_SOURCES:
        raise ConfigError(f"mocap.source {cfg.mocap.source!r} is not one of {', '.join(MOCAP_SOURCES)}")
    _check_mocap(cfg.mocap)
    if cfg.ahrs.rate_hz <= 0 or 400 % cfg.ahrs.rate_hz:
        raise ConfigError(f"ahrs.rate_hz {cfg.ahrs.rate_hz} must divide 400")
    for name in ("servos", "actuators", "ahrs"):
        if getattr(cfg, name).baudrate <= 0:
            raise ConfigError(f"{name}.baudrate must be positive")
    return cfg


def _check_mocap(m: MocapConfig) -> None:
    if m.body_index < 0:
        raise ConfigError(f"mocap.body_index {m.body_index} must be >= 0")
    if m.source != "qualisys" and (m.body_name or m.body_index):
        key = "body_name" if m.body_name else "body_index"
        raise ConfigError(f"mocap.{key} is for source = 'qualisys'; "
                          + ("NatNet selects the body with mocap.rigid_body_id" if m.source == "natnet"
                             else f"remove it for source = {m.source!r}"))
    if m.source != "natnet" and m.local_address:
        raise ConfigError(f"mocap.local_address is for source = 'natnet'; remove it for source = {m.source!r}")
    if m.source == "zenoh" or m.zenoh_key:
        try:
            check_plain_key(m.zenoh_key, "mocap.zenoh_key")
        except ValueError as e:
            raise ConfigError(f"{e}: give the one key the pose bridge publishes on, e.g. zenoh_key = "
                              '"lab/vrpn/dyret/pose" (a wildcard would take poses from any publisher)') from None
    if m.source == "natnet":
        _check_natnet(m)
    if m.source == "qualisys":
        if m.body_name and m.body_index:
            raise ConfigError("mocap.body_name and mocap.body_index both set: give the body by one of them")
        try:
            parse_qtm_endpoint(m.server)
        except ValueError as e:
            raise ConfigError(f"mocap.server {m.server!r} is not a QTM address: for source = 'qualisys' set "
                              'server = "tcp/HOST:22223" (the QTM computer, its RT port)') from e


def _check_natnet(m: MocapConfig) -> None:
    try:
        host, _ = parse_natnet_endpoint(m.server)
    except ValueError as e:
        raise ConfigError(f"mocap.server {m.server!r} is not a NatNet address: for source = 'natnet' set "
                          'server = "udp/HOST:1510" (the Motive computer, its command port)') from e
    if not m.local_address:
        return
    try:
        ipaddress.ip_address(host)
    except ValueError:  # a host name, resolved at start: check the local address on its own here
        host = "::" if ":" in m.local_address else "0.0.0.0"
    try:
        bind_address(host, m.local_address)
    except ValueError as e:
        raise ConfigError(str(e)) from None
