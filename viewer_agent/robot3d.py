"""Geometry for drawing DyRET in 3-D: legs from joint angles, quaternion conversions (pure numpy).

Body frame as in common.geometry (x right, y forward, z up), metres in the output (rerun's 3-D
views are easier to navigate in SI units). The leg formulas are common.kinematics.leg_fk's, extended
to the intermediate joints so a leg can be drawn as a polyline hip -> femur joint -> knee -> foot;
tests check that the last point equals leg_fk's foot for every leg.
"""

from __future__ import annotations

import math

import numpy as np

from common import geometry as geo

HIPS_M = np.array([geo.HIP_POSITIONS_MM[leg] for leg in geo.LEGS]) / 1000.0  # (4, 3)


def leg_polylines_m(angles, femur_ext_mm, tibia_ext_mm) -> np.ndarray:
    """Polylines (4 legs, 4 points, 3) in metres, body frame: hip, femur joint, knee, foot.

    angles: 12 joint angles in JOINT_NAMES order (or (4, 3)); extensions: scalars or (4,) arrays
    (mm beyond the minimum link length, as in leg_fk).
    """
    a = np.asarray(angles, dtype=float).reshape(4, 3)
    t1, t2, t3 = a[:, 0], a[:, 1], a[:, 2]
    lf = geo.FEMUR_MIN_MM + np.broadcast_to(np.asarray(femur_ext_mm, dtype=float), (4,))
    lt = geo.TIBIA_MIN_MM + np.broadcast_to(np.asarray(tibia_ext_mm, dtype=float), (4,))
    s1, c1 = np.sin(t1), np.cos(t1)
    r1 = np.full(4, geo.COXA_TO_FEMUR_MM)
    r2 = r1 + lf * np.cos(t2)
    y2 = -lf * np.sin(t2)
    r3 = r2 + lt * np.cos(t2 + t3)
    y3 = y2 - lt * np.sin(t2 + t3)
    hip = np.zeros((4, 3))
    femur = np.stack([-r1 * s1, np.zeros(4), -r1 * c1], axis=1)
    knee = np.stack([-r2 * s1, y2, -r2 * c1], axis=1)
    foot = np.stack([-r3 * s1, y3, -r3 * c1], axis=1)
    pts = np.stack([hip, femur, knee, foot], axis=1) / 1000.0  # (4, 4, 3), hip frame
    return pts + HIPS_M[:, None, :]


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
    from common.gait import gait_for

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


def leg_polylines_batch_m(angles, femur_ext_mm, tibia_ext_mm) -> np.ndarray:
    """leg_polylines_m for n samples at once: angles (n, 12), extensions (n, 4) -> (n, 4, 4, 3)."""
    a = np.asarray(angles, dtype=float).reshape(-1, 4, 3)
    n = a.shape[0]
    t1, t2, t3 = a[..., 0], a[..., 1], a[..., 2]
    lf = geo.FEMUR_MIN_MM + np.broadcast_to(np.asarray(femur_ext_mm, dtype=float), (n, 4))
    lt = geo.TIBIA_MIN_MM + np.broadcast_to(np.asarray(tibia_ext_mm, dtype=float), (n, 4))
    s1, c1 = np.sin(t1), np.cos(t1)
    r1 = np.full((n, 4), geo.COXA_TO_FEMUR_MM)
    r2 = r1 + lf * np.cos(t2)
    y2 = -lf * np.sin(t2)
    r3 = r2 + lt * np.cos(t2 + t3)
    y3 = y2 - lt * np.sin(t2 + t3)
    zero = np.zeros((n, 4))
    pts = np.stack([
        np.stack([zero, zero, zero], axis=-1),
        np.stack([-r1 * s1, zero, -r1 * c1], axis=-1),
        np.stack([-r2 * s1, y2, -r2 * c1], axis=-1),
        np.stack([-r3 * s1, y3, -r3 * c1], axis=-1),
    ], axis=2) / 1000.0  # (n, 4 legs, 4 points, 3)
    return pts + HIPS_M[None, :, None, :]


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
