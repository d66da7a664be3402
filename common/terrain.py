"""The terrain descriptor: what a walk tells about the surface, from the agent's own sensors.

Computed once, here, from the traces a walk recorded (the AHRS and the motion-capture body pose)
and the gait that was commanded, the same way on the robot and in simulation (never from the
simulator's ground truth):

- sinkage_mm: how much lower the body walks than the leg kinematics put it on a hard floor
  (the gait's ground height in the hip frame, common.geometry), mean over the walk;
- bounce_mm: the standard deviation of the body height (soft or uneven ground bounces);
- speed_ratio: the achieved planar speed over the gait's commanded one (the stance feet sweep the
  stance length in 1 - lift_duration of a period); slip = max(0, 1 - speed_ratio) lost ground;
- tilt_deg: the RMS roll and pitch of the AHRS orientation about their means;
- acc_bands, gyro_bands: the vibration of the AHRS acceleration (m/s^2) and rate of turn (rad/s)
  by frequency band (BANDS_HZ), RMS over the three axes of each band's part of the signal.

`features` maps a descriptor to a dimensionless vector (each feature over its own scale, the
band energies on a log scale) and `distance` is the Euclidean distance between two of them: how
the archive ranks surfaces by similarity. Pure: numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np

from . import bounds
from . import messages as m
from .gait import Gait
from .parameters import mid_parameters

BANDS_HZ = bounds.TERRAIN_BANDS_HZ
PROBE = mid_parameters()  # the fixed probe gait of `dyret probe-terrain` and `dyret adapt`: every gene 0.5
MIN_IMU_SAMPLES = 32  # a shorter walk says nothing about the surface
MIN_POSE_SAMPLES = 2
# Feature scales: a difference of one scale is one unit of distance.
SCALE_SINKAGE_MM = 5.0
SCALE_BOUNCE_MM = 2.0
SCALE_SPEED_RATIO = 0.1
SCALE_TILT_DEG = 1.0
SCALE_LOG_BAND = 0.5  # natural log of the band RMS
BAND_FLOOR = 1e-4  # band RMS below this counts as this (log of 0)


class Traced(Protocol):
    """The traces a descriptor needs (arrays or lists, SI units): common.walk.Recorded with the gyro."""

    imu_t: Sequence[float]
    imu_acc: Sequence[Sequence[float]]
    imu_gyro: Sequence[Sequence[float]]
    imu_quat: Sequence[Sequence[float]]
    pose_t: Sequence[float]
    pose_pos: Sequence[Sequence[float]]


@dataclass(frozen=True)
class Commanded:
    """What the gait asked for: the planar speed (m/s) and the floor height in the hip frame (mm,
    negative: the body stands -ground_height_mm above a hard floor)."""

    speed_m_s: float
    ground_height_mm: float


def commanded(gait: Gait) -> Commanded:
    stance_fraction = 1.0 - gait.lift_duration
    speed = gait.stance_length_mm * gait.frequency / stance_fraction / 1000.0 if stance_fraction > 0 else 0.0
    return Commanded(float(speed), float(gait.ground_height_mm))


def band_rms(signal: np.ndarray, rate_hz: float, bands: Sequence[tuple[float, float]] = BANDS_HZ,
             groups: Sequence[slice] | None = None) -> list[float] | list[list[float]]:
    """RMS of each band's part of signal (n, k), summed over the k axes (Parseval on the real FFT
    of the mean-removed signal). With groups (slices of the k axes): a list per group, summed over
    its axes, from one FFT of all of them."""
    x = np.asarray(signal, dtype=float)
    x = x.reshape(len(x), -1) - x.reshape(len(x), -1).mean(axis=0)
    n = len(x)
    spec = np.abs(np.fft.rfft(x, axis=0)) ** 2
    freqs = np.fft.rfftfreq(n, 1.0 / rate_hz)
    weight = np.full(len(freqs), 2.0)  # one-sided spectrum: every bin but DC and Nyquist counts twice
    weight[0] = 1.0
    if n % 2 == 0:
        weight[-1] = 1.0
    weighted = spec * weight[:, None]
    sels = [(freqs >= lo) & (freqs < hi) if hi < rate_hz / 2 else (freqs >= lo) for lo, hi in bands]
    out = []
    for g in [slice(None)] if groups is None else groups:
        power = weighted[:, g].sum(axis=1) / (n * n)  # mean square per bin, summed over the axes
        out.append([float(math.sqrt(max(0.0, power[sel].sum()))) for sel in sels])
    return out[0] if groups is None else out


def _tilts_deg(quat: np.ndarray) -> np.ndarray:
    """Roll and pitch (n, 2) in degrees of unit quaternions (n, 4), w first."""
    w, x, y, z = quat.T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    return np.degrees(np.stack([roll, pitch], axis=1))


def _clip(v: float, lo: float, hi: float) -> float:
    return float(min(hi, max(lo, v)))


def describe(traces: Traced, command: Commanded) -> m.TerrainDescriptor | None:
    """The descriptor of the surface a walk with these traces was on, or None if the traces are too
    short (fewer than MIN_IMU_SAMPLES AHRS or MIN_POSE_SAMPLES pose samples). Every value lies in
    the descriptor's bounds (common.bounds), whatever the traces hold."""
    imu_t = np.asarray(traces.imu_t, dtype=float)
    pose_t = np.asarray(traces.pose_t, dtype=float)
    if len(imu_t) < MIN_IMU_SAMPLES or len(pose_t) < MIN_POSE_SAMPLES:
        return None
    span = float(imu_t[-1] - imu_t[0])
    if not span > 0:
        return None
    rate = (len(imu_t) - 1) / span
    pos = np.asarray(traces.pose_pos, dtype=float).reshape(-1, 3)
    height_mm = pos[:, 2] * 1000.0
    sinkage = -command.ground_height_mm - float(height_mm.mean())
    duration = float(pose_t[-1] - pose_t[0])
    achieved = float(np.hypot(*(pos[-1, :2] - pos[0, :2]))) / duration if duration > 0 else 0.0
    ratio = achieved / command.speed_m_s if command.speed_m_s > 0 else 0.0
    tilt = _tilts_deg(np.asarray(traces.imu_quat, dtype=float).reshape(-1, 4))
    tilt_rms = float(np.sqrt(((tilt - tilt.mean(axis=0)) ** 2).sum(axis=1).mean()))
    imu_acc, imu_gyro = np.asarray(traces.imu_acc, dtype=float), np.asarray(traces.imu_gyro, dtype=float)
    if imu_acc.shape == imu_gyro.shape == (len(imu_acc), 3):  # one FFT for both
        acc, gyro = band_rms(np.hstack([imu_acc, imu_gyro]), rate, groups=(slice(0, 3), slice(3, 6)))
    else:
        acc, gyro = band_rms(imu_acc, rate), band_rms(imu_gyro, rate)
    values = [sinkage, float(height_mm.std()), ratio, tilt_rms, *acc, *gyro]
    if not all(math.isfinite(v) for v in values):
        return None
    return m.TerrainDescriptor(
        sinkage_mm=_clip(sinkage, -bounds.SINKAGE_MAX_MM, bounds.SINKAGE_MAX_MM),
        bounce_mm=_clip(float(height_mm.std()), 0.0, bounds.SINKAGE_MAX_MM),
        speed_ratio=_clip(ratio, 0.0, bounds.SPEED_RATIO_MAX),
        tilt_deg=_clip(tilt_rms, 0.0, bounds.TILT_MAX_DEG),
        acc_bands=[_clip(v, 0.0, bounds.ACCELERATION_MAX_M_S2) for v in acc],
        gyro_bands=[_clip(v, 0.0, bounds.ANGULAR_RATE_MAX_RAD_S) for v in gyro])


def slip(d: m.TerrainDescriptor) -> float:
    """The share of the commanded ground the feet lost (0 = none)."""
    return max(0.0, 1.0 - d.speed_ratio)


def features(d: m.TerrainDescriptor) -> np.ndarray:
    """The dimensionless feature vector of a descriptor (see the module's docstring)."""
    bands = np.log(np.maximum(np.array([*d.acc_bands, *d.gyro_bands]), BAND_FLOOR)) / SCALE_LOG_BAND
    return np.concatenate([[d.sinkage_mm / SCALE_SINKAGE_MM, d.bounce_mm / SCALE_BOUNCE_MM,
                            d.speed_ratio / SCALE_SPEED_RATIO, d.tilt_deg / SCALE_TILT_DEG], bands])


def distance(a: m.TerrainDescriptor, b: m.TerrainDescriptor) -> float:
    return float(np.linalg.norm(features(a) - features(b)))


def mean(descriptors: Sequence[m.TerrainDescriptor]) -> m.TerrainDescriptor | None:
    """The component-wise median of descriptors (robust to a fallen walk's outliers), or None."""
    if not descriptors:
        return None
    med = lambda xs: float(np.median(xs))  # noqa: E731
    k = len(BANDS_HZ)
    return m.TerrainDescriptor(
        sinkage_mm=med([d.sinkage_mm for d in descriptors]), bounce_mm=med([d.bounce_mm for d in descriptors]),
        speed_ratio=med([d.speed_ratio for d in descriptors]), tilt_deg=med([d.tilt_deg for d in descriptors]),
        acc_bands=[med([d.acc_bands[i] for d in descriptors]) for i in range(k)],
        gyro_bands=[med([d.gyro_bands[i] for d in descriptors]) for i in range(k)])
