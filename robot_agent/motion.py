"""What the control loop does with the servo goals each tick: the motions.

A motion is asked once per tick for the next 12 goals (rad, servo-id order) and may finish. The loop
then clamps the goals to the joint limits and to the servos' per-tick speed, so no motion can send
a jump or an out-of-range goal. Motions are created on any thread and run on the loop's thread.
"""

from __future__ import annotations

import threading

import numpy as np

from common import geometry as geo
from common.kinematics import UnreachableError, legs_fk, legs_ik

class Motion:
    """Base: finished() once the motion ended; `outcome` says why ("done", "stopped: ...")."""

    name = "hold"

    def __init__(self) -> None:
        self.done = threading.Event()
        self.outcome = ""

    def finish(self, outcome: str) -> None:
        if not self.done.is_set():
            self.outcome = outcome
            self.done.set()

    def next_goals(self, now: float, goals: np.ndarray, ctx) -> np.ndarray:
        return goals


class Hold(Motion):
    """Keep the last goals (the pose is held by the servos)."""


class Slew(Motion):
    """Move every joint to `target` (12 rad) at most `speed_rad_s`, then finish ("done")."""

    name = "slew"

    def __init__(self, target: np.ndarray, speed_rad_s: float, dt_s: float) -> None:
        super().__init__()
        self.target = np.asarray(target, dtype=float)
        self.step = speed_rad_s * dt_s

    def next_goals(self, now, goals, ctx):
        out = goals + np.clip(self.target - goals, -self.step, self.step)
        if np.allclose(out, self.target, atol=1e-9):
            self.finish("done")
        return out


class Script(Motion):
    """Play precomputed goals (n, 12), one row per tick, then finish ("done")."""

    def __init__(self, plan: np.ndarray, name: str = "script") -> None:
        super().__init__()
        self.plan = np.asarray(plan, dtype=float)
        self.name = name
        self.index = 0

    def next_goals(self, now, goals, ctx):
        if self.index >= len(self.plan):
            self.finish("done")
            return goals
        row = self.plan[self.index]
        self.index += 1
        return row


class Fed(Motion):
    """Goals handed over one tick at a time by another thread (the walk procedure, through
    robot_agent.body): each tick takes the goals fed since the last one, or keeps the last goals
    if none came (a late feeder holds the pose; it never makes the servos jump). Never finishes
    by itself; the loop finishes it when it stops a motion (estop, fault, cooling...)."""

    name = "walk"  # the loop lets a walk finish while cooling down

    def __init__(self) -> None:
        super().__init__()
        self._cond = threading.Condition()
        self._pending: np.ndarray | None = None
        self.ticks = 0
        self.tick_time = -np.inf  # monotonic start of the last tick that took goals

    def feed(self, goals: np.ndarray | None, wait_s: float) -> bool:
        """Hand goals (12 rad; None = keep the last) to the next tick and wait up to wait_s for
        that tick to take them. True once taken; False if the motion ended or no tick came in time."""
        with self._cond:
            self._pending = goals
            n = self.ticks
            self._cond.wait_for(lambda: self.ticks > n or self.done.is_set(), wait_s)
            return self.ticks > n and not self.done.is_set()

    def finish(self, outcome: str) -> None:
        super().finish(outcome)
        with self._cond:
            self._cond.notify_all()

    def next_goals(self, now, goals, ctx):
        with self._cond:
            row, self._pending = self._pending, None
            self.ticks += 1
            self.tick_time = now
            self._cond.notify_all()
        return goals if row is None else row


class LiveGait(Motion):
    """A manual gait: IK of gait.foot_targets(t) each tick until the watchdog expires (renew())."""

    name = "gait"

    def __init__(self, gait, watchdog_s: float, now: float) -> None:
        super().__init__()
        self.gait = gait
        self.watchdog_s = watchdog_s
        self.deadline = now + watchdog_s
        self.started_at = now
        self._lock = threading.Lock()

    def renew(self, now: float, watchdog_s: float) -> None:
        with self._lock:
            self.watchdog_s = watchdog_s
            self.deadline = now + watchdog_s

    def next_goals(self, now, goals, ctx):
        with self._lock:
            expired = now > self.deadline
        if expired:
            self.finish(f"stopped: manual gait watchdog of {self.watchdog_s:g} s expired")
            return goals
        try:
            feet = self.gait.foot_targets(now - self.started_at)
            return legs_ik(feet, self.gait.femur_length, self.gait.tibia_length).reshape(12)
        except UnreachableError as e:  # checked over a whole cycle before starting; belt and braces
            self.finish(f"stopped: {e}")
            return goals


class Standing(Motion):
    """Stand on `feet` (4, 3 mm, hip frames) with the foot height following the leg lengths the
    actuators report (IK with the measured lengths, as the original during a length change)."""

    name = "standing"

    def __init__(self, feet: np.ndarray) -> None:
        super().__init__()
        self.feet = np.asarray(feet, dtype=float).copy()

    def next_goals(self, now, goals, ctx):
        ef, et = ctx.mean_lengths()
        feet = self.feet.copy()
        feet[:, 2] = geo.ground_height_mm(ef, et)
        try:
            return legs_ik(feet, ef, et).reshape(12)
        except UnreachableError:
            return goals


def feet_from_angles(angles12: np.ndarray, femur_length: float, tibia_length: float) -> np.ndarray:
    """Foot positions (4, 3) mm from 12 joint angles (servo-id order) and extensions (mm)."""
    return legs_fk(np.asarray(angles12, dtype=float).reshape(4, 3), femur_length, tibia_length)
