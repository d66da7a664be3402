"""The simulated AHRS and motion capture: raw MuJoCo sensor samples at 100 Hz plus seeded noise.

MuJoCo's sensor `noise` attribute is metadata only (protocols-and-apis.md D.3), so noise is added
here, after the walk, vectorised over the whole trace. AHRS: quaternion w-first (world frame),
rate of turn rad/s and acceleration m/s^2 with gravity (sensor frame). Motion capture: position m
and orientation; dropouts remove samples (never the first or last, which define the fitness window).
The servos' electrical power (common.energy) comes from each sample's actuator forces and hinge
velocities through the motor model, at the nominal supply, noise-free.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common import energy
from common import hardware as hw

from .model import SENSOR_ACC, SENSOR_DRIVE, SENSOR_GYRO, SENSOR_POS, SENSOR_QUAT, SENSOR_SERVO_VEL

SAMPLE_HZ = 100.0


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of white Gaussian noise (0 = exact). Defaults: an Xsens-class AHRS
    (0.1 deg orientation) and a Vicon-class motion capture (0.2 mm)."""

    acc_std: float = 0.02  # m/s^2
    gyro_std: float = 0.002  # rad/s
    orientation_std: float = 0.0017  # rad, per axis, small-angle rotation
    mocap_pos_std: float = 0.0002  # m
    mocap_orientation_std: float = 0.001  # rad
    mocap_dropout: float = 0.0  # probability that a motion-capture sample is missing

    def __post_init__(self):
        for name in ("acc_std", "gyro_std", "orientation_std", "mocap_pos_std", "mocap_orientation_std"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"sensor noise {name} must be >= 0, got {v!r}")
        if not 0.0 <= self.mocap_dropout < 1.0:
            raise ValueError(f"sensor noise mocap_dropout must be in [0, 1), got {self.mocap_dropout!r}")


EXACT = SensorNoise(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions (n, 4), w first."""
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[:, 0] = aw * bw - ax * bx - ay * by - az * bz
    out[:, 1] = aw * bx + ax * bw + ay * bz - az * by
    out[:, 2] = aw * by - ax * bz + ay * bw + az * bx
    out[:, 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def _norms(v: np.ndarray) -> np.ndarray:
    """np.linalg.norm(v, axis=1, keepdims=True) of rows (n, k), without its dispatch."""
    return np.sqrt(np.add.reduce(v * v, axis=1, keepdims=True))


def _perturb(q: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    if std == 0.0:
        return q.copy()
    half = rng.normal(0.0, std, (len(q), 3)) / 2  # rotation vector / 2
    angle = _norms(half)
    dq = np.empty((len(q), 4))
    dq[:, :1] = np.cos(angle)  # computed contiguous, as a SIMD loop may round otherwise than a strided one
    np.multiply(np.sinc(angle / np.pi), half, out=dq[:, 1:])
    out = quat_multiply(q, dq)
    out /= _norms(out)
    out[out[:, 0] < 0] *= -1.0  # one hemisphere, w >= 0
    return out


@dataclass
class SensorTraces:
    """Noisy traces of one walk, numpy arrays (SI units)."""

    imu_t: np.ndarray
    imu_quat: np.ndarray
    imu_acc: np.ndarray
    imu_gyro: np.ndarray
    pose_t: np.ndarray
    pose_pos: np.ndarray
    pose_quat: np.ndarray
    power_t: np.ndarray  # s
    power_w: np.ndarray  # W, the twelve servos together (common.energy)


def servo_power_w(raw: np.ndarray) -> np.ndarray:
    """The twelve servos' electrical power (W, (n,)) of raw sensordata rows (n, N_SENSORS)."""
    pwm, current = energy.drive(raw[:, SENSOR_DRIVE], raw[:, SENSOR_SERVO_VEL])
    return energy.servo_power_w(hw.SUPPLY_V, current, pwm).sum(axis=1)


def make_traces(raw: np.ndarray, noise: SensorNoise, rng: np.random.Generator) -> SensorTraces:
    """Traces from raw sensordata rows (n, N_SENSORS) sampled at SAMPLE_HZ from t = 0."""
    n = len(raw)
    t = np.arange(n) / SAMPLE_HZ
    quat = raw[:, SENSOR_QUAT]
    acc = raw[:, SENSOR_ACC] + (rng.normal(0.0, noise.acc_std, (n, 3)) if noise.acc_std else 0.0)
    gyro = raw[:, SENSOR_GYRO] + (rng.normal(0.0, noise.gyro_std, (n, 3)) if noise.gyro_std else 0.0)
    imu_quat = _perturb(quat, noise.orientation_std, rng)
    pos = raw[:, SENSOR_POS] + (rng.normal(0.0, noise.mocap_pos_std, (n, 3)) if noise.mocap_pos_std else 0.0)
    pose_quat = _perturb(quat, noise.mocap_orientation_std, rng)
    pose_t = t
    if noise.mocap_dropout > 0 and n > 2:
        keep = np.ones(n, dtype=bool)
        keep[1:-1] = rng.random(n - 2) >= noise.mocap_dropout
        pose_t, pos, pose_quat = t[keep], pos[keep], pose_quat[keep]
    return SensorTraces(t, imu_quat, acc, gyro, pose_t, pos, pose_quat, t, servo_power_w(raw))
