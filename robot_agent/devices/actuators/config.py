"""The [actuators] table of robot.toml: the leg-length actuator board's port and baudrate."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class ActuatorConfig:
    port: str = "/dev/dyretActuatorBoard"
    baudrate: int = 57600


def check(a: ActuatorConfig) -> None:
    """ValueError naming the key of an [actuators] table that cannot work."""
    if a.baudrate <= 0:
        raise ValueError("actuators.baudrate must be positive")
