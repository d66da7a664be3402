"""One evaluation on the robot (method.md "One evaluation"), run on the edge's worker thread.

reconfiguring: command the individual's leg lengths, stand with IK on the measured lengths until
every actuator is within length_tolerance_mm (stuck/error or a timeout: invalid + fault);
posing: the one-leg-at-a-time move to the start pose, then settle; ready_wait: the operator's
`ready` (or the emulated robot resets itself); walking: the precomputed 50 Hz plan until the
motion capture says limits.distance_m (planar, from the start) or limits.duration_s passed, with
stale motion capture / AHRS (invalid), a fall (fallen), faults (invalid) and aborts checked every
tick on the loop thread. Fitness from common.fitness on the recorded traces.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from common.fitness import STABILITY_FLOOR, FitnessConfig, evaluate_fitness
from common.gait import Gait
from common.kinematics import UnreachableError, legs_ik

from . import start_pose
from .control_loop import ControlLoop, Recorder
from .motion import Script, Standing, feet_from_angles


class PlanError(ValueError):
    """The gait cannot be played: unreachable target or beyond a joint limit (nothing has moved)."""


@dataclass
class Outcome:
    status: str  # ok | fallen | invalid | aborted
    reason: str = ""
    recorder: Recorder | None = None
    stop: str = ""


def walk_plan(gait: Gait, duration_s: float, rate_hz: float, limits: list[tuple[float, float]]) -> np.ndarray:
    """Servo goals (n, 12) rad at rate_hz for duration_s; PlanError for any unreachable target or
    angle outside the joint limits (so a bad gait is refused before anything moves)."""
    n = int(math.ceil(duration_s * rate_hz - 1e-9))
    rows = []
    try:
        start = legs_ik(gait.start_pose(), gait.femur_length, gait.tibia_length).reshape(12)
        for k in range(n):
            rows.append(legs_ik(gait.foot_targets(k / rate_hz), gait.femur_length, gait.tibia_length).reshape(12))
    except UnreachableError as e:
        raise PlanError(f"IK target unreachable: {e}") from None
    plan = np.vstack([start[None]] + rows) if rows else start[None]
    check_limits(plan, limits)
    return plan[1:] if rows else plan


def check_limits(plan: np.ndarray, limits: list[tuple[float, float]] | None) -> None:
    """PlanError for the first angle beyond its (lo, hi) limit; None = no check (the loop clamps)."""
    from common.geometry import JOINT_NAMES

    if limits is None:
        return
    lo = np.array([a for a, _ in limits])
    hi = np.array([b for _, b in limits])
    bad = (plan < lo - 1e-9) | (plan > hi + 1e-9)
    if bad.any():
        k, j = np.argwhere(bad)[0]
        raise PlanError(f"IK target beyond the joint limit: {JOINT_NAMES[j]} = {plan[k, j]:.3f} rad outside "
                        f"[{lo[j]:.3f}, {hi[j]:.3f}] (tick {k})")


def gait_cycle_check(gait: Gait, limits, samples: int = 200) -> None:
    """PlanError if any point of one gait cycle (at `samples` points) is unreachable or beyond limits."""
    period = 1.0 / gait.frequency if getattr(gait, "frequency", 0) else 4.0
    walk_plan(gait, period, samples / period, limits)


class Evaluation:
    """The phases of one evaluation against a ControlLoop. `phase(name)` reports progress."""

    def __init__(self, loop: ControlLoop, gait: Gait, plan: np.ndarray, *, distance_m: float,
                 phase: Callable[[str, float, float], None], should_abort: Callable[[], bool],
                 wait_ready: Callable[[Callable[[], bool]], bool], self_reset: Callable[[], None] | None) -> None:
        self.loop = loop
        self.cfg = loop.cfg
        self.gait = gait
        self.plan = plan
        self.distance_m = distance_m
        self.phase = phase
        self.should_abort = should_abort
        self.wait_ready = wait_ready
        self.self_reset = self_reset
        self.fitness = FitnessConfig(fall_tilt_deg=self.cfg.safety.fall_tilt_deg)

    # --- helpers --------------------------------------------------------------------------------
    def _interrupt(self, walking: bool = False) -> Outcome | None:
        sev = self.loop.sup.severity()
        if sev and sev[0] == "estopped":
            return Outcome("aborted", "emergency stop")
        if sev and sev[0] == "fault":
            return Outcome("invalid", f"fault: {sev[1]}")
        if sev and sev[0] == "cooldown" and not walking:  # torque goes off; only a walk is let finish
            return Outcome("aborted", f"cooling down: {sev[1]}")
        if self.should_abort():
            return Outcome("aborted", "aborted by request")
        return None

    def _run_motion(self, motion) -> Outcome | None:
        self.loop.set_motion(motion, "evaluation")
        while not motion.done.wait(0.02):
            why = self._interrupt()
            if why:
                self.loop.hold(why.reason)
                return why
        if motion.outcome != "done":
            return self._interrupt() or Outcome("invalid", motion.outcome)
        return None

    # --- phases ---------------------------------------------------------------------------------
    def run(self) -> Outcome:
        for step in (self._reconfigure, self._pose, self._ready, self._walk):
            out = step()
            if out is not None:
                self.loop.hold("evaluation over")
                return out
        raise AssertionError("unreachable")  # _walk always returns an Outcome

    def _reconfigure(self) -> Outcome | None:
        loop, g = self.loop, self.gait
        self.phase("reconfiguring", 0.0, 0.0)
        ef, et = loop.mean_lengths()
        loop.set_motion(Standing(feet_from_angles(loop.goals, ef, et)), "reconfiguring")
        loop.command_lengths(g.femur_length, g.tibia_length)
        target = np.array([g.femur_length, g.tibia_length] * 4)
        t0 = time.monotonic()
        timeout = self.cfg.control.reconfigure_timeout_s
        time.sleep(0.15)  # let a state after the command arrive (the board reports at 10 Hz)
        while True:
            now = time.monotonic()
            why = self._interrupt()
            if why:
                return why
            problem = loop.actuator_problem(now)
            if problem:
                loop.sup.on_actuator_fault(problem)
                return Outcome("invalid", problem)
            err = np.abs(np.array(loop.lengths) - target)
            if np.all(err <= self.cfg.control.length_tolerance_mm):
                return None
            if now - t0 > timeout:
                worst = int(np.argmax(err))
                reason = (f"leg length change timed out after {timeout:g} s (actuator {worst} at "
                          f"{loop.lengths[worst]:.1f} mm, target {target[worst]:.1f} mm)")
                loop.sup.on_actuator_fault(reason)
                return Outcome("invalid", reason)
            time.sleep(0.02)

    def _pose(self) -> Outcome | None:
        loop, g = self.loop, self.gait
        self.phase("posing", 0.0, 0.0)
        ef, et = loop.mean_lengths()
        current = feet_from_angles(loop.goals, ef, et)
        try:
            plan = start_pose.joint_plan(current, g.start_pose(), g.femur_length, g.tibia_length,
                                         self.cfg.control.start_pose_speed_scale)
            check_limits(plan, self.cfg.plan_limits()) if len(plan) else None
        except (UnreachableError, PlanError) as e:
            return Outcome("invalid", f"start pose not reachable from the current pose: {e}")
        out = self._run_motion(Script(plan, "posing")) if len(plan) else None
        if out:
            return out
        end = time.monotonic() + self.cfg.control.settle_s
        while time.monotonic() < end:
            why = self._interrupt()
            if why:
                return why
            time.sleep(0.02)
        return None

    def _ready(self) -> Outcome | None:
        if self.self_reset is not None:
            self.self_reset()  # the emulated robot is put back at the start by itself
            time.sleep(self.cfg.control.settle_s)
            return self._interrupt()
        self.phase("ready_wait", 0.0, 0.0)
        if not self.wait_ready(lambda: self._interrupt() is not None):
            return self._interrupt() or Outcome("aborted", "no `ready` from the operator in time")
        return self._interrupt()

    def _walk(self) -> Outcome:
        loop, cfg = self.loop, self.cfg
        now = time.monotonic()
        pose0 = loop.dev.mocap.latest()
        if pose0 is None or loop.dev.mocap.age_s(now) > cfg.safety.mocap_stale_s:
            return Outcome("invalid", f"motion capture stale before the walk (age {loop.dev.mocap.age_s(now):.2f} s)")
        rec = Recorder()
        x0, y0 = pose0.position_m[0], pose0.position_m[1]
        dist2 = self.distance_m ** 2
        stale = cfg.safety.mocap_stale_s

        def until(t: float) -> str | None:
            if loop.dev.mocap.age_s(t) > stale:
                return f"invalid: motion capture stale for {loop.dev.mocap.age_s(t):.2f} s (> {stale:g} s)"
            if t - loop.imu_time > cfg.safety.ahrs_stale_s:
                return f"invalid: no AHRS sample for {t - loop.imu_time:.2f} s"
            tilt = loop.tilt_deg()
            if tilt is not None and tilt > cfg.safety.fall_tilt_deg:
                return f"fallen: body tilted {tilt:.0f} deg (limit {cfg.safety.fall_tilt_deg:g})"
            p = loop.dev.mocap.latest()
            if p is not None and (p.position_m[0] - x0) ** 2 + (p.position_m[1] - y0) ** 2 >= dist2:
                return "distance"
            return None

        self.phase("walking", 0.0, 0.0)
        rec.t0 = time.monotonic()
        loop.recorder = rec
        walk = Script(self.plan, "walk", until)
        loop.set_motion(walk, "walk")
        next_progress = time.monotonic() + 0.25
        interrupted = None
        while not walk.done.wait(0.01):
            interrupted = self._interrupt(walking=True)
            if interrupted:
                loop.hold(interrupted.reason)
                break
            if time.monotonic() > next_progress:
                next_progress += 0.25
                p = loop.dev.mocap.latest()
                d = math.hypot(p.position_m[0] - x0, p.position_m[1] - y0) if p else 0.0
                self.phase("walking", time.monotonic() - rec.t0, d)
        loop.recorder = None
        loop.hold("walk over")
        if interrupted:
            interrupted.recorder = rec
            return interrupted
        why = walk.outcome
        if why.startswith("stopped:"):
            return self._interrupt(walking=True) or Outcome("invalid", why, rec)
        if why.startswith("fallen"):
            return Outcome("fallen", why[len("fallen: "):], rec, "fallen")
        if why.startswith("invalid"):
            return Outcome("invalid", why[len("invalid: "):], rec, "invalid")
        return Outcome("ok", "", rec, "distance" if why == "distance" else "duration")

    def score(self, out: Outcome):
        """(status, speed m/min, stability, distance m, duration s, reason) of an outcome."""
        if out.recorder is None:
            return out.status, 0.0, STABILITY_FLOOR, 0.0, 0.0, out.reason
        r = out.recorder
        dist = 0.0
        if len(r.pose_pos) >= 2:
            dist = math.hypot(r.pose_pos[-1][0] - r.pose_pos[0][0], r.pose_pos[-1][1] - r.pose_pos[0][1])
        dur = (r.pose_t[-1] - r.pose_t[0]) if len(r.pose_t) >= 2 else 0.0
        if out.status != "ok":
            return out.status, 0.0, STABILITY_FLOOR, dist, dur, out.reason
        fit = evaluate_fitness(r.imu_t, r.imu_acc, r.imu_quat, r.pose_t, r.pose_pos, self.fitness)
        return fit.status, float(fit.speed_m_per_min), float(fit.stability), float(fit.distance_m), \
            float(fit.duration_s), fit.reason
