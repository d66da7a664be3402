"""The [ahrs] table of robot.toml: the Xsens AHRS's port, baudrate and output rate."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class AhrsConfig:
    port: str = "/dev/dyretImu"
    baudrate: int = 115200
    rate_hz: int = 100


def check(a: AhrsConfig) -> None:
    """ValueError naming the key of an [ahrs] table that cannot work."""
    if a.rate_hz <= 0 or 400 % a.rate_hz:
        raise ValueError(f"ahrs.rate_hz {a.rate_hz} must divide 400")
    if a.baudrate <= 0:
        raise ValueError("ahrs.baudrate must be positive")
