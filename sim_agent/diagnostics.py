"""Contact and actuator diagnostics of one simulated walk (`dyret sim --evaluate ... --diagnostics`).

Recorded at the sensor rate (100 Hz) while walking, only when asked for (it costs a few percent):
- swing_contact_fraction: share of swing-phase foot-samples (gait phase >= 1 - lift_duration) in
  which the foot touches the ground;
- stance_slip_m: summed horizontal travel of the feet between consecutive samples in contact;
- sinkage_mm: median over stances (each foot's contiguous stance phases) of the deepest penetration;
- torque_saturation_fraction: share of servo-samples with the drive at its stall-torque limit (on the
  torque-speed envelope);
- foot paths at 50 Hz, each foot in its hip frame (mm): commanded (the servo goals through the
  forward kinematics) against measured (the link angles through the same kinematics), and their
  RMS difference per leg (common.foot_paths, which also gives every result's 25 Hz foot paths).
"""

from __future__ import annotations

import mujoco
import numpy as np

from common import foot_paths
from common import hardware as hw
from common.gait import Gait

from .model import MM, N_SERVOS, SimModel

SATURATED = 0.999  # of the stall torque


class Recorder:
    """Collects per-sample contact and actuator state of one walk (n_samples rows at most)."""

    def __init__(self, sim: SimModel, n_samples: int, n_ticks: int):
        self.sim = sim
        self.foot_of_geom = np.full(sim.model.ngeom, -1)
        self.foot_of_geom[sim.foot_geoms] = np.arange(len(sim.foot_geoms))
        self.pen = np.zeros((n_samples, 4))
        self.touch = np.zeros((n_samples, 4), dtype=bool)
        self.xy = np.zeros((n_samples, 4, 2))
        self.saturated = np.zeros((n_samples, N_SERVOS), dtype=bool)
        self.paths = foot_paths.FootPathRecorder(n_ticks, every=1)
        self.limit = np.array(hw.STALL_TORQUE_NM) * SATURATED
        self.n = 0

    def sample(self, d: mujoco.MjData) -> None:
        i = self.n
        if d.ncon:
            g = d.contact.geom  # a pair's contact may list the ground first
            feet = np.maximum(self.foot_of_geom[g[:, 0]], self.foot_of_geom[g[:, 1]])
            mine = feet >= 0
            if mine.any():
                np.maximum.at(self.pen[i], feet[mine], -d.contact.dist[mine])
                self.touch[i, feet[mine]] = True
        self.xy[i] = d.site_xpos[self.sim.foot_sites, :2]
        self.saturated[i] = np.abs(d.actuator_force[:N_SERVOS]) >= self.limit
        self.n += 1

    def tick(self, d: mujoco.MjData, goals: np.ndarray) -> None:
        if self.paths.wants(self.paths.n):
            self.paths.add(0.0, goals, self.sim.link_angles(d))

    def summary(self, gait: Gait, sample_hz: float, tick_hz: float) -> dict:
        n = self.n
        t = np.arange(1, n + 1) / sample_hz
        swing = gait.phases(t[:, None]) >= 1.0 - gait.lift_duration  # (n, 4)
        touch, pen = self.touch[:n], self.pen[:n]
        both = touch[1:] & touch[:-1]
        step = np.linalg.norm(np.diff(self.xy[:n], axis=0), axis=2)
        stance = ~swing
        deepest = []
        for leg in range(4):  # contiguous stances of each foot
            s = stance[:, leg].astype(int)
            edges = np.flatnonzero(np.diff(np.concatenate([[0], s, [0]])))
            for a, b in zip(edges[::2], edges[1::2]):
                if b - a >= 3:
                    deepest.append(pen[a:b, leg].max())
        paths = self.paths.paths(gait.femur_length, gait.tibia_length)
        k = len(paths.t)
        return {
            "swing_contact_fraction": float(touch[swing].mean()) if swing.any() else 0.0,
            "stance_slip_m": float(step[both].sum()),
            "sinkage_mm": float(np.median(deepest)) / MM if deepest else 0.0,
            "torque_saturation_fraction": float(self.saturated[:n].mean()) if n else 0.0,
            "foot_path_error_mm": foot_paths.error_mm(paths),
            "foot_paths": {"t": (np.arange(k) / tick_hz).round(3).tolist(),
                           "commanded_mm": np.reshape(paths.commanded, (k, 4, 3)).tolist(),
                           "measured_mm": np.reshape(paths.measured, (k, 4, 3)).tolist()},
        }
