"""Geometry for drawing DyRET in 3-D: legs from joint angles, quaternion conversions (pure numpy).

Body frame as in common.geometry (x right, y forward, z up), metres in the output (rerun's 3-D
views are easier to navigate in SI units). The legs are common.kinematics.leg_points (the one
forward kinematics), drawn as polylines hip -> femur joint -> knee -> foot.
"""

from __future__ import annotations

import math

import numpy as np

from common import foot_paths as fp
from common import geometry as geo
from common.gait import gait_for
from common.kinematics import leg_points

HIPS_M = np.array([geo.HIP_POSITIONS_MM[leg] for leg in geo.LEGS]) / 1000.0  # (4, 3)


def leg_polylines_m(angles, femur_ext_mm, tibia_ext_mm) -> np.ndarray:
    """Polylines (4 legs, 4 points, 3) in metres, body frame: hip, femur joint, knee, foot.

    angles: 12 joint angles in JOINT_NAMES order (or (4, 3)); extensions: scalars or (4,) arrays
    (mm beyond the minimum link length, as in leg_fk).
    """
    a = np.asarray(angles, dtype=float).reshape(4, 3)
    fe = np.broadcast_to(np.asarray(femur_ext_mm, dtype=float), (4,))
    te = np.broadcast_to(np.asarray(tibia_ext_mm, dtype=float), (4,))
    return leg_points(a, fe, te) / 1000.0 + HIPS_M[:, None, :]


def feet_m(angles, femur_ext_mm, tibia_ext_mm) -> np.ndarray:
    """Foot positions (4, 3) in metres, body frame."""
    return leg_polylines_m(angles, femur_ext_mm, tibia_ext_mm)[:, 3, :]


def wxyz_to_xyzw(q) -> list[float]:
    """Xsens/MuJoCo/bus quaternions are w-first; rerun's are x, y, z, w."""
    return [float(q[1]), float(q[2]), float(q[3]), float(q[0])]


def euler_deg(q) -> tuple[float, float, float]:
    """Roll, pitch, yaw in degrees (ZYX convention) of a w-first quaternion."""
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return math.degrees(roll), math.degrees(pitch), math.degrees(yaw)


def standing_height_m(femur_ext_mm: float = 0.0, tibia_ext_mm: float = 0.0) -> float:
    """Height of the hips above the ground for the given extensions (used when only the AHRS
    orientation is known, so the drawn robot stands on the ground plane)."""
    return -geo.ground_height_mm(femur_ext_mm, tibia_ext_mm) / 1000.0


def foot_paths_m(parameters) -> list[np.ndarray]:
    """The gait's foot loop for each leg (4 arrays (n, 3), metres, body frame), without the wag."""
    g = gait_for(parameters)
    loop = g.trajectory(100)  # (n, 3) gait coordinates
    paths = []
    for i in range(4):
        pts = np.empty((len(loop), 3))
        for k, p in enumerate(loop):
            pts[k] = g.to_hip_frame(np.tile(p, (4, 1)))[i]
        pts = np.vstack([pts, pts[:1]]) / 1000.0 + HIPS_M[i]
        paths.append(pts)
    return paths


def result_foot_paths_m(paths) -> tuple[np.ndarray, np.ndarray]:
    """A result's foot paths (messages.FootPaths, hip frames, mm) as (commanded, measured), each
    (4 legs, n, 3) in metres, body frame."""
    _, commanded, measured = fp.as_arrays(paths)
    to_body = lambda a: a.transpose(1, 0, 2) / 1000.0 + HIPS_M[:, None, :]  # noqa: E731
    return to_body(commanded), to_body(measured)


def leg_polylines_batch_m(angles, femur_ext_mm, tibia_ext_mm) -> np.ndarray:
    """leg_polylines_m for n samples at once: angles (n, 12), extensions (n, 4) -> (n, 4, 4, 3)."""
    a = np.asarray(angles, dtype=float).reshape(-1, 4, 3)
    n = a.shape[0]
    fe = np.broadcast_to(np.asarray(femur_ext_mm, dtype=float), (n, 4))
    te = np.broadcast_to(np.asarray(tibia_ext_mm, dtype=float), (n, 4))
    return leg_points(a, fe, te) / 1000.0 + HIPS_M[None, :, None, :]


def euler_deg_batch(q_wxyz) -> np.ndarray:
    """Roll, pitch, yaw (deg, ZYX) of n w-first quaternions (n, 4) -> (n, 3)."""
    q = np.asarray(q_wxyz, dtype=float)
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    q = q / np.where(norm > 0, norm, 1.0)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.degrees(np.stack([roll, pitch, yaw], axis=1))
