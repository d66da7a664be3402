"""Control tables of the MX-64(2.0) and MX-106(2.0) as data, and the unit conversions of one servo.

A register is (name, address, size, signed, access, eeprom); models differ only in a few defaults.
The position conversion (2048 ticks = 0 rad, 4096 ticks per revolution) lives here and only here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntFlag

from common import hardware as hw


@dataclass(frozen=True)
class Register:
    """One control-table item. Sizes in bytes; `signed` items are two's complement little-endian."""

    name: str
    address: int
    size: int
    signed: bool = False
    writable: bool = True
    eeprom: bool = False


def _r(name, address, size, signed=False, writable=True, eeprom=False) -> Register:
    return Register(name, address, size, signed, writable, eeprom)


# Protocol 2.0 firmware of the MX-64 and MX-106 (e-Manual mx-64-2 / mx-106-2).
MX2_REGISTERS: tuple[Register, ...] = (
    _r("model_number", 0, 2, writable=False, eeprom=True),
    _r("model_information", 2, 4, writable=False, eeprom=True),
    _r("firmware_version", 6, 1, writable=False, eeprom=True),
    _r("id", 7, 1, eeprom=True),
    _r("baud_rate", 8, 1, eeprom=True),
    _r("return_delay_time", 9, 1, eeprom=True),
    _r("drive_mode", 10, 1, eeprom=True),
    _r("operating_mode", 11, 1, eeprom=True),
    _r("secondary_id", 12, 1, eeprom=True),
    _r("protocol_type", 13, 1, eeprom=True),
    _r("homing_offset", 20, 4, signed=True, eeprom=True),
    _r("moving_threshold", 24, 4, eeprom=True),
    _r("temperature_limit", 31, 1, eeprom=True),
    _r("max_voltage_limit", 32, 2, eeprom=True),
    _r("min_voltage_limit", 34, 2, eeprom=True),
    _r("pwm_limit", 36, 2, eeprom=True),
    _r("current_limit", 38, 2, eeprom=True),
    _r("acceleration_limit", 40, 4, eeprom=True),
    _r("velocity_limit", 44, 4, eeprom=True),
    _r("max_position_limit", 48, 4, eeprom=True),
    _r("min_position_limit", 52, 4, eeprom=True),
    _r("shutdown", 63, 1, eeprom=True),
    _r("torque_enable", 64, 1),
    _r("led", 65, 1),
    _r("status_return_level", 68, 1),
    _r("registered_instruction", 69, 1, writable=False),
    _r("hardware_error_status", 70, 1, writable=False),
    _r("velocity_i_gain", 76, 2),
    _r("velocity_p_gain", 78, 2),
    _r("position_d_gain", 80, 2),
    _r("position_i_gain", 82, 2),
    _r("position_p_gain", 84, 2),
    _r("feedforward_2nd_gain", 88, 2),
    _r("feedforward_1st_gain", 90, 2),
    _r("bus_watchdog", 98, 1),
    _r("goal_pwm", 100, 2, signed=True),
    _r("goal_current", 102, 2, signed=True),
    _r("goal_velocity", 104, 4, signed=True),
    _r("profile_acceleration", 108, 4),
    _r("profile_velocity", 112, 4),
    _r("goal_position", 116, 4, signed=True),
    _r("realtime_tick", 120, 2, writable=False),
    _r("moving", 122, 1, writable=False),
    _r("moving_status", 123, 1, writable=False),
    _r("present_pwm", 124, 2, signed=True, writable=False),
    _r("present_current", 126, 2, signed=True, writable=False),
    _r("present_velocity", 128, 4, signed=True, writable=False),
    _r("present_position", 132, 4, signed=True, writable=False),
    _r("velocity_trajectory", 136, 4, signed=True, writable=False),
    _r("position_trajectory", 140, 4, signed=True, writable=False),
    _r("present_input_voltage", 144, 2, writable=False),
    _r("present_temperature", 146, 1, writable=False),
)


@dataclass(frozen=True, eq=False)
class ServoModel:
    """One Dynamixel model: its number, name, register table, defaults and 12 V limits."""

    number: int
    name: str
    registers: tuple[Register, ...]
    defaults: dict[str, int]
    no_load_speed_rad_s: float
    stall_torque_nm: float
    stall_current_a: float
    by_name: dict[str, Register] = field(init=False, repr=False, compare=False, hash=False)
    by_address: dict[int, Register] = field(init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "by_name", {r.name: r for r in self.registers})
        object.__setattr__(self, "by_address", {r.address: r for r in self.registers})

    def __repr__(self) -> str:
        return f"ServoModel({self.number}, {self.name!r})"

    def register(self, name: str) -> Register:
        """The register called `name`; KeyError names the model and the unknown name."""
        try:
            return self.by_name[name]
        except KeyError:
            raise KeyError(f"{self.name} has no register {name!r}") from None

    def register_at(self, address: int) -> Register | None:
        return self.by_address.get(address)


_MX2_DEFAULTS = {
    "model_information": 0, "firmware_version": 45, "id": 1, "baud_rate": 1, "return_delay_time": 250,
    "drive_mode": 0, "operating_mode": 3, "secondary_id": 255, "protocol_type": 2, "moving_threshold": 10,
    "temperature_limit": 80, "max_voltage_limit": 160, "min_voltage_limit": 95, "pwm_limit": 885,
    "acceleration_limit": 32767, "max_position_limit": 4095, "min_position_limit": 0, "shutdown": 0x34,
    "status_return_level": 2, "velocity_i_gain": 1920, "velocity_p_gain": 100, "position_p_gain": 850,
}


def _model(spec: hw.ServoSpec, **defaults: int) -> ServoModel:
    """The control table of one of common.hardware's servo models."""
    return ServoModel(spec.model_number, spec.name, MX2_REGISTERS,
                      {**_MX2_DEFAULTS, "model_number": spec.model_number, **defaults},
                      no_load_speed_rad_s=spec.no_load_speed_rad_s, stall_torque_nm=spec.stall_torque_nm,
                      stall_current_a=spec.stall_current_a)


MX64_2 = _model(hw.MX64, current_limit=1941, velocity_limit=435)
MX106_2 = _model(hw.MX106, current_limit=2047, velocity_limit=360)
MODELS: dict[int, ServoModel] = {m.number: m for m in (MX64_2, MX106_2)}


def expected_model(servo_id: int) -> ServoModel:
    """DyRET's layout (common.hardware.JOINT_SERVO): coxa an MX-64, femur and tibia MX-106."""
    if servo_id not in hw.SERVO_IDS:
        raise ValueError(f"servo id {servo_id} is not one of DyRET's 0..{len(hw.SERVO_IDS) - 1}")
    return MODELS[hw.servo_at(servo_id).model_number]


# --- units --------------------------------------------------------------------------------------
TICKS_PER_REV = 4096
CENTER_TICKS = 2048
RAD_PER_TICK = 2 * math.pi / TICKS_PER_REV
RAD_S_PER_VELOCITY_UNIT = 0.229 * 2 * math.pi / 60  # 0.229 rpm per unit
AMPS_PER_CURRENT_UNIT = 0.00336
PWM_FRACTION_PER_UNIT = 1 / 885  # PWM limit 885 = 100 %
VOLTS_PER_UNIT = 0.1


def rad_to_ticks(angle_rad: float) -> int:
    """Goal/present position ticks for a joint angle in rad (2048 = 0 rad, rounded)."""
    if not math.isfinite(angle_rad):
        raise ValueError(f"joint angle {angle_rad!r} rad is not finite")
    return CENTER_TICKS + int(round(angle_rad / RAD_PER_TICK))


def ticks_to_rad(ticks: int) -> float:
    """Joint angle in rad of a (signed) position in ticks."""
    return (ticks - CENTER_TICKS) * RAD_PER_TICK


def rad_s_to_velocity_units(speed_rad_s: float) -> int:
    """Profile/goal velocity units (0.229 rpm) for a speed in rad/s, rounded."""
    return int(round(speed_rad_s / RAD_S_PER_VELOCITY_UNIT))


def to_signed(value: int, size: int) -> int:
    """Two's complement of an unsigned `size`-byte value (the SDK returns everything unsigned)."""
    bits = 8 * size
    value &= (1 << bits) - 1
    return value - (1 << bits) if value >= 1 << (bits - 1) else value


def encode_value(register: Register, value: int) -> bytes:
    """Little-endian bytes of `value` for `register`; ValueError if it does not fit."""
    lo, hi = (-(1 << (8 * register.size - 1)), (1 << (8 * register.size - 1)) - 1) if register.signed \
        else (0, (1 << (8 * register.size)) - 1)
    if not lo <= value <= hi:
        raise ValueError(f"{register.name}: {value} does not fit {register.size} byte(s) ({lo}..{hi})")
    return int(value).to_bytes(register.size, "little", signed=register.signed)


def decode_value(register: Register, data: bytes) -> int:
    if len(data) != register.size:
        raise ValueError(f"{register.name}: {len(data)} bytes, expected {register.size}")
    return int.from_bytes(data, "little", signed=register.signed)


# --- the per-tick sync-read block 124..146 ------------------------------------------------------
STATE_BLOCK_ADDRESS = 124
STATE_BLOCK_SIZE = 23  # 124..146 inclusive


@dataclass(frozen=True)
class ServoState:
    """One servo's state from the 124..146 block, in SI units (servo frame, signs kept)."""

    pwm: float  # fraction of full PWM, -1..1
    current_a: float
    velocity_rad_s: float
    position_rad: float
    velocity_trajectory_rad_s: float
    position_trajectory_rad: float
    voltage_v: float
    temperature_c: float


def decode_state_block(block: bytes) -> ServoState:
    """Decode the 23 bytes read from address 124 (Present PWM .. Present Temperature)."""
    if len(block) != STATE_BLOCK_SIZE:
        raise ValueError(f"state block is {len(block)} bytes, expected {STATE_BLOCK_SIZE} (124..146)")

    def field(address: int, size: int, signed: bool) -> int:
        o = address - STATE_BLOCK_ADDRESS
        return int.from_bytes(block[o:o + size], "little", signed=signed)

    return ServoState(
        pwm=field(124, 2, True) * PWM_FRACTION_PER_UNIT,
        current_a=field(126, 2, True) * AMPS_PER_CURRENT_UNIT,
        velocity_rad_s=field(128, 4, True) * RAD_S_PER_VELOCITY_UNIT,
        position_rad=ticks_to_rad(field(132, 4, True)),
        velocity_trajectory_rad_s=field(136, 4, True) * RAD_S_PER_VELOCITY_UNIT,
        position_trajectory_rad=ticks_to_rad(field(140, 4, True)),
        voltage_v=field(144, 2, False) * VOLTS_PER_UNIT,
        temperature_c=float(block[22]),
    )


class HardwareError(IntFlag):
    """Hardware Error Status (70) bits."""

    NONE = 0
    INPUT_VOLTAGE = 0x01
    OVERHEATING = 0x04
    MOTOR_ENCODER = 0x08
    ELECTRICAL_SHOCK = 0x10
    OVERLOAD = 0x20

    def describe(self) -> str:
        return ", ".join(f.name.lower().replace("_", " ") for f in HardwareError if f and f in self) or "none"
