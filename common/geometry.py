"""DyRET's geometry, in one place: legs, link lengths, hip positions, masses, stance constants.

Used by the kinematics, the gait, the MuJoCo model generator and the viewer. Lengths in mm unless a
name says otherwise; body frame x = right, y = forward, z = up.
"""

from __future__ import annotations

import numpy as np

LEGS: tuple[str, ...] = ("FL", "FR", "BR", "BL")
LEG_INDEX = {leg: i for i, leg in enumerate(LEGS)}
FRONT_LEGS = frozenset({"FL", "FR"})
RIGHT_LEGS = frozenset({"FR", "BR"})
JOINTS: tuple[str, ...] = ("coxa", "femur", "tibia")
JOINT_NAMES: tuple[str, ...] = tuple(f"{leg}_{j}" for leg in LEGS for j in JOINTS)

# Servo id = 3 * leg + joint; actuator index = 2 * leg + (0 femur, 1 tibia).
SERVO_IDS: tuple[int, ...] = tuple(range(12))
ACTUATOR_NAMES: tuple[str, ...] = tuple(f"{leg}_{p}" for leg in LEGS for p in ("femur", "tibia"))

# Links (dimensions.h of the original controller).
COXA_TO_FEMUR_MM = 72.0  # L01
FEMUR_MIN_MM = 185.0  # femur joint to tibia joint at no extension
TIBIA_MIN_MM = 255.0  # tibia joint to foot at no extension
FEMUR_EXTENSION_MAX_MM = 50.0
TIBIA_EXTENSION_MAX_MM = 100.0
FOOT_RADIUS_MM = 14.0

# Hip (coxa axis) spacing: 430 mm long x 230 mm wide, between servo centres.
FRAME_LENGTH_MM = 430.0
FRAME_WIDTH_MM = 230.0
HIP_POSITIONS_MM: dict[str, np.ndarray] = {
    "FL": np.array([-FRAME_WIDTH_MM / 2, FRAME_LENGTH_MM / 2, 0.0]),
    "FR": np.array([FRAME_WIDTH_MM / 2, FRAME_LENGTH_MM / 2, 0.0]),
    "BR": np.array([FRAME_WIDTH_MM / 2, -FRAME_LENGTH_MM / 2, 0.0]),
    "BL": np.array([-FRAME_WIDTH_MM / 2, -FRAME_LENGTH_MM / 2, 0.0]),
}

# Stance (gaitController.cpp): feet spread outward, rear legs shifted back, ground below the hip.
SPREAD_MM = 80.0
REAR_LEG_OFFSET_MM = -30.0
GROUND_HEIGHT_OFFSET_MM = -430.0
GROUND_CORRECTION_FACTOR = 0.8

# Masses (kg) from the original URDF; about 5.2 kg in all.
MASS_BODY_KG = 0.700  # chassis, USB hub, actuator board, IMU
MASS_MX64_KG = 0.1295
MASS_MX106_KG = 0.158
MASS_BRACKET_FR05_KG = 0.016
MASS_BRACKET_FR08_KG = 0.018
MASS_EXTENSION_MOTOR_KG = 0.185
MASS_FEMUR_EXTENDER_KG = (0.078, 0.020)  # inner, outer
MASS_TIBIA_EXTENDER_KG = (0.099, 0.037)
MASS_FOOT_KG = 0.007 + 0.018
CHASSIS_SIZE_MM = (259.0, 475.0, 13.5)

# Servo limits of the MX series at 12 V.
MX64_STALL_TORQUE_NM = 6.0
MX106_STALL_TORQUE_NM = 8.4
MX64_NO_LOAD_SPEED_RAD_S = 63.0 * 2 * np.pi / 60
MX106_NO_LOAD_SPEED_RAD_S = 45.0 * 2 * np.pi / 60

JOINT_LIMIT_RAD = np.pi / 2  # default goal clamp, every joint


def is_front(leg: str) -> bool:
    return leg in FRONT_LEGS


def is_right(leg: str) -> bool:
    return leg in RIGHT_LEGS


def femur_mm(femur_length: float) -> float:
    """Femur joint to tibia joint, for an extension of femur_length mm."""
    return FEMUR_MIN_MM + femur_length


def tibia_mm(tibia_length: float) -> float:
    """Tibia joint to foot centre, for an extension of tibia_length mm."""
    return TIBIA_MIN_MM + tibia_length


def ground_height_mm(femur_length: float, tibia_length: float) -> float:
    """Height of the ground in the hip frame (negative, mm) for the given extensions."""
    return GROUND_HEIGHT_OFFSET_MM - GROUND_CORRECTION_FACTOR * (femur_length + tibia_length)


def total_mass_kg() -> float:
    per_leg = (
        MASS_MX64_KG
        + 2 * MASS_MX106_KG
        + MASS_BRACKET_FR05_KG
        + 2 * MASS_BRACKET_FR08_KG
        + 2 * MASS_EXTENSION_MOTOR_KG
        + sum(MASS_FEMUR_EXTENDER_KG)
        + sum(MASS_TIBIA_EXTENDER_KG)
        + MASS_FOOT_KG
    )
    return MASS_BODY_KG + 4 * per_leg
