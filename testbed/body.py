"""The "body" pseudo-device of the emulator host (`--body`), for tests and rehearsal: it sits
between the device emulators and the physical state and answers on the fault channel
  {"device": "body", "fault": "inspect"}   -> servo goals (rad, None = torque off) as the physical
                                              state last received them, how often they changed,
                                              and the monotonic time torque last went off everywhere
  {"device": "body", "fault": "tilt", "roll_deg": 80}   the AHRS reports the body rolled (a fall)
  {"device": "body", "fault": "drift", "speed_m_s": 0.5}  the mocap body moves forward
  {"device": "body", "fault": "reset"}     teleport back to the start (physics: the model)
  {"device": "body", "fault": "clear"}
CLOCK_MONOTONIC is system-wide on Linux, so times compare with the agent's time.monotonic().
"""

from __future__ import annotations

import math
import threading
import time

from testbed.physical_state import BodyPose, ImuSample

GRAVITY = 9.81


class BodyDevice:
    """Wraps a PhysicalState: records the goals the servo emulator pushes and torque-off times, and
    tilts or drifts the body on command (the "body" pseudo-device's faults)."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self._lock = threading.Lock()
        self.goals: list = [None] * 12
        self.goal_changes = 0
        self.torque_off_at: float | None = None  # when the last servo went limp
        self.roll_rad = 0.0
        self.drift_m_s = 0.0
        self._drift_t0: float | None = None

    # PhysicalState
    def command_joints(self, now, goals_rad, max_speed_rad_s):
        with self._lock:
            goals = list(goals_rad)
            if goals != self.goals:
                self.goal_changes += 1
                if all(g is None for g in goals) and not all(g is None for g in self.goals):
                    self.torque_off_at = time.monotonic()
                self.goals = goals
        self.inner.command_joints(now, goals_rad, max_speed_rad_s)

    def joints(self, now):
        return self.inner.joints(now)

    def command_leg_lengths(self, now, goals_mm):
        self.inner.command_leg_lengths(now, goals_mm)

    def leg_lengths(self, now):
        return self.inner.leg_lengths(now)

    def imu(self, now):
        s = self.inner.imu(now)
        if not self.roll_rad:
            return s
        r = self.roll_rad
        return ImuSample((math.cos(r / 2), math.sin(r / 2), 0.0, 0.0),
                         (0.0, GRAVITY * math.sin(r), GRAVITY * math.cos(r)), (0.0, 0.0, 0.0))

    def body_pose(self, now):
        p = self.inner.body_pose(now)
        if not self.drift_m_s:
            return p
        if self._drift_t0 is None:
            self._drift_t0 = now
        x, y, z = p.position_m
        return BodyPose((x, y + self.drift_m_s * (now - self._drift_t0), z), p.quaternion)

    def inject(self, fault: str, **kw) -> dict:
        if fault == "inspect":
            with self._lock:
                return {"goals": self.goals, "goal_changes": self.goal_changes, "torque_off_at": self.torque_off_at,
                        "now": time.monotonic(), "lengths": self.inner.leg_lengths(time.monotonic())}
        if fault == "tilt":
            self.roll_rad = math.radians(float(kw.get("roll_deg", 80.0)))
        elif fault == "drift":
            self.drift_m_s, self._drift_t0 = float(kw.get("speed_m_s", 0.5)), None
        elif fault == "clear":
            self.roll_rad, self.drift_m_s, self._drift_t0 = 0.0, 0.0, None
        elif fault == "reset":
            if hasattr(self.inner, "reset_to_start"):
                self.inner.reset_to_start()
            self._drift_t0 = None
        else:
            raise ValueError(f"unknown body fault {fault!r}; one of inspect, tilt, drift, reset, clear")
        return {"fault": fault}
