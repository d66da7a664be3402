"""DyRET's geometry: the kinematic view of common.hardware (legs, links, hips, stance, masses).

The numbers live in common.hardware; this module names them as the kinematics, the gait, the MuJoCo
model generator and the viewer use them, and derives what follows (hip positions, link lengths for
an extension, the ground height, the total mass). Lengths in mm unless a name says otherwise; body
frame x = right, y = forward, z = up.
"""

from __future__ import annotations

import numpy as np

from .hardware import (  # noqa: F401 - the geometry's view of the hardware description
    ACTUATOR_NAMES, CHASSIS_SIZE_MM, COXA_TO_FEMUR_MM, FEMUR_EXTENSION_MM, FEMUR_MIN_MM, FOOT_RADIUS_MM,
    FRAME_LENGTH_MM, FRAME_WIDTH_MM, GROUND_CORRECTION_FACTOR, GROUND_HEIGHT_OFFSET_MM, JOINT_LIMIT_RAD,
    JOINT_NAMES, JOINT_SERVO, JOINTS, LEGS, MASS_BODY_KG, MASS_BRACKET_FR05_KG, MASS_BRACKET_FR08_KG,
    MASS_EXTENSION_MOTOR_KG, MASS_FEMUR_EXTENDER_KG, MASS_FOOT_KG, MASS_TIBIA_EXTENDER_KG,
    REAR_LEG_OFFSET_MM, SERVO_IDS, SPREAD_MM, TIBIA_EXTENSION_MM, TIBIA_MIN_MM,
)

LEG_INDEX = {leg: i for i, leg in enumerate(LEGS)}
FRONT_LEGS = frozenset({"FL", "FR"})
RIGHT_LEGS = frozenset({"FR", "BR"})
FEMUR_EXTENSION_MAX_MM = FEMUR_EXTENSION_MM[1]
TIBIA_EXTENSION_MAX_MM = TIBIA_EXTENSION_MM[1]

HIP_POSITIONS_MM: dict[str, np.ndarray] = {
    "FL": np.array([-FRAME_WIDTH_MM / 2, FRAME_LENGTH_MM / 2, 0.0]),
    "FR": np.array([FRAME_WIDTH_MM / 2, FRAME_LENGTH_MM / 2, 0.0]),
    "BR": np.array([FRAME_WIDTH_MM / 2, -FRAME_LENGTH_MM / 2, 0.0]),
    "BL": np.array([-FRAME_WIDTH_MM / 2, -FRAME_LENGTH_MM / 2, 0.0]),
}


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
        sum(JOINT_SERVO[j].mass_kg for j in JOINTS)
        + MASS_BRACKET_FR05_KG
        + 2 * MASS_BRACKET_FR08_KG
        + 2 * MASS_EXTENSION_MOTOR_KG
        + sum(MASS_FEMUR_EXTENDER_KG)
        + sum(MASS_TIBIA_EXTENDER_KG)
        + MASS_FOOT_KG
    )
    return MASS_BODY_KG + 4 * per_leg
