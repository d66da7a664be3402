"""Commanded against measured foot paths of a walk (the paper's future-work analysis), as data.

Recorded by the one walk procedure (common.walk) for the robot and the simulation alike, at a
reduced rate (every TICKS_PER_SAMPLE control ticks: 25 Hz at 50 Hz; a swing lasts 0.13-0.8 s, so even
the fastest gait's swing gets three samples or more): each sample keeps the tick's
servo goals and the joint angles the body measured, and only when the walk is over are both
turned into foot positions with the one forward kinematics (common.kinematics.legs_fk), each foot
in its leg's hip frame, in mm rounded to 0.1 mm (common.messages.FootPaths). Pure: no I/O.
"""

from __future__ import annotations

import numpy as np

from . import geometry as geo
from . import hardware as hw
from . import messages as m
from .gait import gait_for
from .kinematics import legs_fk

SAMPLE_HZ = 25.0  # foot-path samples per second of walk (bounds.FOOT_PATH_MAX_SAMPLES allows up to 25)
TICKS_PER_SAMPLE = max(1, int(round(hw.CONTROL_HZ / SAMPLE_HZ)))
N_JOINTS = len(geo.JOINT_NAMES)
# The commanded path drawn from the gait itself: 200 Hz gives the fastest swing (0.13 s) 26 points,
# where the 25 Hz samples give it three and draw a polygon.
COMMANDED_DRAW_HZ = 200.0


class FootPathRecorder:
    """Goals and measured angles (12 rad each) of every TICKS_PER_SAMPLE-th tick of one walk."""

    def __init__(self, n_ticks: int, every: int = TICKS_PER_SAMPLE):
        n = (max(0, n_ticks) + every - 1) // every
        self.every = every
        self.t = np.empty(n)
        self.goals = np.empty((n, N_JOINTS))
        self.angles = np.empty((n, N_JOINTS))
        self.n = 0

    def wants(self, k: int) -> bool:
        """Whether tick k (0-based) is sampled."""
        return k % self.every == 0 and self.n < len(self.t)

    def add(self, t_s: float, goals, angles) -> None:
        """Keep a sample at walk time t_s (s): the tick's goals and the measured angles (rad)."""
        i = self.n
        self.t[i] = t_s
        self.goals[i] = goals
        self.angles[i] = angles
        self.n = i + 1

    def add_many(self, t_s: np.ndarray, goals: np.ndarray, angles: np.ndarray) -> None:
        """add() for rows of samples (n,), (n, 12), (n, 12), as many as there is room for."""
        i = self.n
        n = min(len(t_s), len(self.t) - i)
        self.t[i:i + n] = t_s[:n]
        self.goals[i:i + n] = goals[:n]
        self.angles[i:i + n] = angles[:n]
        self.n = i + n

    def paths(self, femur_length_mm: float, tibia_length_mm: float) -> m.FootPaths:
        """The samples as foot paths for these leg extensions (mm); non-finite angles (a sensor
        that failed) drop their sample rather than the whole record."""
        n = self.n
        goals, angles = self.goals[:n], self.angles[:n]
        keep = np.isfinite(goals).all(axis=1) & np.isfinite(angles).all(axis=1)
        goals, angles, t = goals[keep], angles[keep], self.t[:n][keep]
        k = len(t)
        commanded = legs_fk(goals.reshape(k, 4, 3), femur_length_mm, tibia_length_mm).reshape(k, N_JOINTS)
        measured = legs_fk(angles.reshape(k, 4, 3), femur_length_mm, tibia_length_mm).reshape(k, N_JOINTS)
        return m.FootPaths(t=t.round(3).tolist(), commanded=commanded.round(1).tolist(),
                           measured=measured.round(1).tolist())


def as_arrays(paths) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t (n,), commanded (n, 4, 3), measured (n, 4, 3)) from a FootPaths or its plain-data form
    (a stored result's traces["foot_paths"]); mm, LEGS order."""
    get = (lambda k: paths[k]) if isinstance(paths, dict) else (lambda k: getattr(paths, k))
    t = np.asarray(get("t"), dtype=float)
    shape = (len(t), 4, 3)
    return (t, np.asarray(get("commanded"), dtype=float).reshape(shape),
            np.asarray(get("measured"), dtype=float).reshape(shape))


def commanded_from_gait(parameters, duration_s: float, hz: float = COMMANDED_DRAW_HZ) -> np.ndarray:
    """The gait's foot targets (n, 4, 3) over walk times 0..duration_s at hz: mm, each leg's hip
    frame, LEGS order, wag included (what the recorded commanded samples are taken from, exactly)."""
    gait = gait_for(parameters)
    times = np.arange(int(max(0.0, duration_s) * hz) + 1) / hz
    return np.stack([gait.foot_targets(float(t)) for t in times])


def error_mm(paths) -> dict[str, float]:
    """RMS distance (mm) between the commanded and measured foot of each leg (LEGS order keys)."""
    _, c, meas = as_arrays(paths)
    if not len(c):
        return {leg: 0.0 for leg in geo.LEGS}
    err = np.sqrt(np.mean(np.sum((c - meas) ** 2, axis=2), axis=0))
    return {leg: float(e) for leg, e in zip(geo.LEGS, err)}
