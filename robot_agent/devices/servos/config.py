"""The [servos] table of robot.toml: port, baudrate, the SDK's reply allowance and the servo ids."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class ServoConfig:
    port: str = "/dev/dyretDynamixel"
    baudrate: int = 1_000_000
    latency_timer_ms: float = 16.0  # the SDK's reply allowance: 2x this + 2 ms
    ids: list = field(default_factory=lambda: list(range(12)))  # servo-id order: 3 * leg + joint


def check(s: ServoConfig) -> None:
    """ValueError naming the key of a [servos] table that cannot work."""
    if s.baudrate <= 0:
        raise ValueError("servos.baudrate must be positive")
    ids = s.ids
    if sorted(ids) != sorted(set(ids)) or len(ids) != 12 or not all(isinstance(i, int) and 0 <= i <= 252 for i in ids):
        raise ValueError(f"servos.ids must be 12 distinct ids 0..252 (servo-id order), got {ids!r}")
