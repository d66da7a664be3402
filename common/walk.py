"""The one walk procedure of an evaluation (docs/method.md "One evaluation"), for the robot and the
simulation alike: plan, reconfigure, reset to the start pose, walk, stop, score.

The gait is open loop, so the whole control plan (foot targets -> legs_ik -> servo goals, checked
against joint limits and optionally rate-limited to the servos' speed) is computed up front in a
few vectorised numpy calls: a gait the legs cannot follow is refused before anything moves. The
walk then hands one row of goals per tick to a `Body` and applies the stop rule to what the body
senses: an interruption (estop, fault, abort), a sensor the walk cannot go on without, the
distance walked (planar, from the start) or a fall; otherwise it ends after the planned duration.
Fitness comes from common.fitness on the traces the body recorded. Every few ticks the walk also
keeps the goals and the angles the body measured: the outcome's commanded and measured foot paths
(common.foot_paths), for the robot and the simulation alike.

A `Body` is what walks: the robot (robot_agent.body, over its control loop and devices) and the
simulation (sim_agent.runner, over MuJoCo). Pure: no Zenoh, no MuJoCo, no devices here.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable, Mapping, NamedTuple, Protocol, Sequence

import numpy as np

from . import energy
from . import geometry as geo
from . import hardware as hw
from . import messages as m
from . import status
from . import terrain
from .fitness import STABILITY_FLOOR, FitnessConfig, evaluate_fitness, planar_distance
from .foot_paths import FootPathRecorder
from .gait import Gait, gait_for
from .kinematics import UnreachableError, legs_ik

CONTROL_HZ = hw.CONTROL_HZ  # the walk's tick rate
TICK_S = 1.0 / CONTROL_HZ
N_SERVOS = len(geo.JOINT_NAMES)
# Per-tick goal change limit (rad): each servo's no-load speed (common.hardware) for one tick.
MAX_GOAL_STEP_RAD = np.array(hw.NO_LOAD_SPEED_RAD_S) * TICK_S
PROGRESS_PERIOD_S = 0.25  # wall time between progress reports while walking

ProgressFn = Callable[[str, float, float], None]  # phase, elapsed walk time s, distance m
JointLimits = Sequence[tuple[float, float]]  # (lo, hi) rad per servo, JOINT_NAMES order


class PlanError(ValueError):
    """The gait cannot be played: unreachable target or beyond a joint limit (nothing has moved)."""


# --- the plan --------------------------------------------------------------------------------
def foot_plan(gait: Gait, times_s: np.ndarray) -> np.ndarray:
    """Foot targets (n, 4, 3) mm at times_s: gait.foot_targets vectorised over time.

    gait.to_hip_frame is affine per leg, so it is applied through its offset and unit responses,
    computed by calling it; a spot check against gait.foot_targets guards this."""
    n = len(times_s)
    phases = gait.phases(times_s[:, None])  # (n, 4)
    g = gait.foot_gait_coordinates(phases.ravel()).reshape(n, 4, 3)
    offset = gait.to_hip_frame(np.zeros((4, 3)))
    basis = np.stack([gait.to_hip_frame(np.eye(3)[[k] * 4]) - offset for k in range(3)])  # (3, 4, 3)
    feet = offset[None] + np.einsum("nlk,klc->nlc", g, basis)
    feet[:, :, :2] += gait.wags(times_s)[:, None, :]
    for k in (0, n // 2, n - 1):
        if not np.allclose(feet[k], gait.foot_targets(float(times_s[k])), atol=1e-9):
            return np.stack([gait.foot_targets(float(t)) for t in times_s])
    return feet


def angle_plan(feet: np.ndarray, femur_length: float, tibia_length: float) -> np.ndarray:
    """Servo goals (n, 12) rad, JOINT_NAMES order, from foot targets (n, 4, 3); raises
    UnreachableError (naming the leg) for any unreachable target.

    legs_ik is elementwise over its (leg, xyz) array; laid out as (n, xyz, leg) it broadcasts over
    time in one call. A spot check against the per-tick call guards this."""
    try:
        a = legs_ik(feet.transpose(0, 2, 1), femur_length, tibia_length)  # (n, 3, 4)
        angles = a.transpose(0, 2, 1)
        if angles.shape != feet.shape or not np.allclose(angles[-1], legs_ik(feet[-1], femur_length, tibia_length)):
            raise ValueError("batched layout not supported")
    except (UnreachableError, IndexError, ValueError):
        angles = np.stack([legs_ik(f, femur_length, tibia_length) for f in feet])  # raises the real error
    return angles.reshape(len(feet), N_SERVOS)


def rate_limit(goals: np.ndarray, start: np.ndarray, max_step: np.ndarray = MAX_GOAL_STEP_RAD) -> np.ndarray:
    """Goals (n, 12) limited so that no tick moves a servo faster than its no-load speed.

    Sequential only while a servo lags behind its goal; where the limited goals have caught up
    they equal the plan until its next too-fast step, which is found vectorised."""
    n = len(goals)
    too_fast = np.any(np.abs(np.diff(np.vstack([start, goals]), axis=0)) > max_step, axis=1)
    if not too_fast.any():
        return goals
    out = goals.copy()
    k = int(np.argmax(too_fast))
    prev = out[k - 1] if k > 0 else start
    lo, minimum, maximum = -max_step, np.minimum, np.maximum  # np.clip's result, with less overhead
    while k < n:
        prev = prev + minimum(maximum(goals[k] - prev, lo), max_step)
        out[k] = prev
        k += 1
        if (prev == goals[k - 1]).all():  # caught up: skip to the plan's next too-fast step
            rest = too_fast[k:]
            if not rest.any():
                break
            k += int(np.argmax(rest))
            prev = out[k - 1]
    return out


def check_limits(plan: np.ndarray, limits: JointLimits | None) -> None:
    """PlanError for the first angle beyond its (lo, hi) limit; None = no check (the body clamps)."""
    if limits is None:
        return
    lo = np.array([a for a, _ in limits])
    hi = np.array([b for _, b in limits])
    bad = (plan < lo - 1e-9) | (plan > hi + 1e-9)
    if bad.any():
        k, j = np.argwhere(bad)[0]
        raise PlanError(f"IK target beyond the joint limit: {geo.JOINT_NAMES[j]} = {plan[k, j]:.3f} rad outside "
                        f"[{lo[j]:.3f}, {hi[j]:.3f}] (tick {k})")


@dataclass(frozen=True)
class Plan:
    """A walk's servo goals: the start pose (12,) and one row (n, 12) per tick at rate_hz, rad."""

    gait: Gait
    start: np.ndarray
    goals: np.ndarray
    rate_hz: float = CONTROL_HZ


def plan(gait: Gait, duration_s: float, *, rate_hz: float = CONTROL_HZ, joint_limits: JointLimits | None = None,
         max_step_rad: np.ndarray | None = None) -> Plan:
    """The goals of a walk of duration_s (s) at rate_hz. PlanError (naming the leg or the joint)
    for any unreachable target or angle outside joint_limits, before anything moves. With
    max_step_rad (rad per tick, (12,)) the goals are rate-limited from the start pose."""
    n = int(math.ceil(duration_s * rate_hz - 1e-9))
    try:
        start = legs_ik(gait.start_pose(), gait.femur_length, gait.tibia_length).reshape(N_SERVOS)
        goals = angle_plan(foot_plan(gait, np.arange(n) * (1.0 / rate_hz)), gait.femur_length, gait.tibia_length) \
            if n else np.empty((0, N_SERVOS))
    except UnreachableError as e:
        raise PlanError(f"unreachable gait: {e}") from None
    check_limits(start[None], joint_limits)
    check_limits(goals, joint_limits)
    if max_step_rad is not None:
        goals = rate_limit(goals, start, max_step_rad)
    return Plan(gait, start, goals, rate_hz)


@lru_cache(maxsize=64)
def _cached_plan(gait: Gait, duration_s: float, rate_hz: float, joint_limits: tuple | None,
                 max_step_rad: tuple | None) -> Plan:
    p = plan(gait, duration_s, rate_hz=rate_hz, joint_limits=joint_limits,
             max_step_rad=None if max_step_rad is None else np.array(max_step_rad))
    p.start.flags.writeable = p.goals.flags.writeable = False  # shared by every walk of this plan
    return p


def cached_plan(gait: Gait, duration_s: float, *, rate_hz: float = CONTROL_HZ,
                joint_limits: JointLimits | None = None, max_step_rad: np.ndarray | None = None) -> Plan:
    """plan(), kept for the last 64 (gait, duration, ...) asked (an individual walks many seeds and
    surfaces in a calibration or an experiment): read-only arrays."""
    return _cached_plan(gait, float(duration_s), float(rate_hz),
                        None if joint_limits is None else tuple(tuple(map(float, j)) for j in joint_limits),
                        None if max_step_rad is None else tuple(np.asarray(max_step_rad, dtype=float).tolist()))


def check_cycle(gait: Gait, joint_limits: JointLimits | None = None, samples: int = 200) -> None:
    """PlanError if the start pose or any of `samples` points of one gait cycle is unreachable or
    beyond joint_limits: checked before a manual walk starts."""
    period = 1.0 / gait.frequency
    plan(gait, period, rate_hz=samples / period, joint_limits=joint_limits)


# --- the body --------------------------------------------------------------------------------
class Stop(NamedTuple):
    """Why a walk (or its preparation) ended early: status (aborted | invalid | fallen) and reason."""

    status: str
    reason: str


ABORTED = Stop(status.ABORTED, "aborted by request")


class Reading(NamedTuple):
    """What the stop rule needs from the body after a tick."""

    x_m: float  # planar position of the body (the frame the distance is measured in), m
    y_m: float
    cos_tilt: float  # cosine of the body's tilt from vertical (1 = upright; 1 when unknown)
    problem: str = ""  # a sensor or motion the walk cannot go on without (the walk is invalid), or ""


class Recorded(Protocol):
    """The traces the fitness and the energy are computed from (arrays or lists; AHRS, motion
    capture and the servos' power, SI units: common.energy.Powered)."""

    imu_t: Sequence[float]
    imu_acc: Sequence[Sequence[float]]
    imu_quat: Sequence[Sequence[float]]
    pose_t: Sequence[float]
    pose_pos: Sequence[Sequence[float]]
    power_t: Sequence[float]
    power_w: Sequence[float]


class Body(Protocol):
    """What walks: the robot or the simulation. Called from one thread, in this order:
    reconfigure, reset, start_walk, then advance/interrupted/read once per tick, then end_walk."""

    slow_reconfigure: bool  # leg lengths change at the actuators' speed: a `reconfiguring` phase
    mass_kg: float  # the whole robot and what it carries (the cost of transport's m)

    def reconfigure(self, gait: Gait) -> Stop | None:
        """Give the legs the gait's extensions (gait.femur_length, gait.tibia_length, mm), standing
        (in the gait's start footprint where the body stands while they change); why it failed or
        was interrupted, or None."""

    def reset(self, gait: Gait, start: np.ndarray) -> Stop | None:
        """Stand in the gait's start pose (servo angles start, 12 rad) at the start position,
        settled; why not, or None."""

    def start_walk(self, n_ticks: int) -> Stop | None:
        """Start recording traces (walk time 0 = now); why the walk cannot start, or None."""

    def advance(self, t_s: float, goals: np.ndarray) -> None:
        """Hold the servo goals (12 rad) until walk time t_s (one tick)."""

    def interrupted(self) -> Stop | None:
        """Why the walk must end now whatever the sensors say (estop, fault, abort), or None."""

    def read(self) -> Reading:
        """The body's state now, for the stop rule."""

    def measured_angles(self) -> np.ndarray:
        """The joint angles (12 rad, JOINT_NAMES order) as last measured (NaN where unknown)."""

    def end_walk(self, stop: Stop | None) -> tuple[Recorded, m.Traces | None]:
        """Stop recording and hold the pose: the traces to score and the traces to report."""


class Played(NamedTuple):
    """What a body that plays many ticks at once (a `PlayingBody`) measured after each of them."""

    x_m: np.ndarray  # (n,) planar position of the body after each tick, m (as Reading)
    y_m: np.ndarray
    cos_tilt: np.ndarray  # (n,) cosine of the body's tilt after each tick
    angles: np.ndarray  # (n, 12) the joint angles measured after each tick, rad


class PlayingBody(Body, Protocol):
    """A body that can play a run of ticks ahead and be cut back to a tick afterwards (the
    simulation: one MuJoCo rollout per run). With `plays` true, walk() hands it runs of goals and
    applies the stop rule to what it measured after each tick: the results of ticking, exactly."""

    plays: bool

    def play(self, k0: int, goals: np.ndarray) -> Played:
        """Play goals (n, 12), ticks k0 .. k0 + n - 1, and record what was measured after each."""

    def keep(self, k: int) -> None:
        """Cut the walk back to its end after tick k of the last run played (state and traces)."""


# --- the stop rule and the outcome ------------------------------------------------------------
@dataclass(frozen=True)
class StopRule:
    """When a walk ends early: at distance_m (planar, from the start) or a tilt past
    fall_tilt_deg (if stop_on_fall); otherwise after the planned duration."""

    distance_m: float
    fall_tilt_deg: float = FitnessConfig.fall_tilt_deg
    stop_on_fall: bool = True


@dataclass
class Outcome:
    """The result of one evaluation (fields as in messages.EvaluationResult)."""

    status: str  # ok | fallen | invalid | aborted
    speed_m_per_min: float = 0.0
    stability: float = STABILITY_FLOOR
    distance_m: float = 0.0
    duration_s: float = 0.0
    reason: str = ""
    traces: m.Traces | None = None
    surface_parameters: dict = field(default_factory=dict)
    stop: str = ""  # distance | duration | fallen | aborted | invalid ("" = never walked)
    sim_steps: int = 0  # physics steps simulated (0 on the robot)
    wall_s: float = 0.0
    diagnostics: dict = field(default_factory=dict)  # the simulation's contact/actuator diagnostics, if asked
    foot_paths: m.FootPaths | None = None  # commanded and measured (common.foot_paths), if it walked
    terrain: m.TerrainDescriptor | None = None  # common.terrain, of a walk that was scored
    energy_j: float | None = None  # common.energy, of a walk that was scored; None = not measured
    cost_of_transport: float | None = None

    def summary(self) -> dict:
        return {
            "status": self.status, "speed_m_per_min": self.speed_m_per_min, "stability": self.stability,
            "duration_s": self.duration_s, "distance_m": self.distance_m, "reason": self.reason,
            "stop": self.stop, "sim_steps": self.sim_steps, "wall_s": self.wall_s,
            "energy_j": self.energy_j, "cost_of_transport": self.cost_of_transport,
        }


def score(stop: str, early: Stop | None, recorded: Recorded, traces: m.Traces | None, distance_m: float,
          duration_s: float, fitness: FitnessConfig) -> Outcome:
    """The outcome of a walk that ended on `stop`: scored with common.fitness when it walked to
    its end (distance, duration) or fell (a fall the traces do not show is still a fall); an
    aborted or invalid walk scores nothing, with the distance and duration it got to."""
    if stop in (status.ABORTED, status.INVALID):
        return Outcome(early.status, 0.0, STABILITY_FLOOR, distance_m, duration_s, early.reason, traces, stop=stop)
    fit = evaluate_fitness(recorded.imu_t, recorded.imu_acc, recorded.imu_quat, recorded.pose_t,
                           recorded.pose_pos, fitness)
    if stop == status.FALLEN and fit.status != status.FALLEN:
        return Outcome(status.FALLEN, 0.0, STABILITY_FLOOR, float(fit.distance_m), float(fit.duration_s),
                       early.reason, traces, stop=stop)
    return Outcome(fit.status, float(fit.speed_m_per_min), float(fit.stability), float(fit.distance_m),
                   float(fit.duration_s), fit.reason, traces, stop=stop)


# --- the procedure ---------------------------------------------------------------------------
def fallen(cos_tilt: float, rule: StopRule) -> Stop:
    """The stop of a walk whose body tilted past rule.fall_tilt_deg (cos_tilt: the cosine of its tilt)."""
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, cos_tilt))))
    return Stop(status.FALLEN, f"body tilted {tilt:.0f} deg (limit {rule.fall_tilt_deg:g})")


def walk(body: Body, goals: np.ndarray, rule: StopRule, fitness: FitnessConfig, *, rate_hz: float = CONTROL_HZ,
         progress: ProgressFn | None = None, on_tick: Callable[[int, float], None] | None = None,
         tick_every: int = 1, lengths_mm: tuple[float, float] | None = None,
         command: terrain.Commanded | None = None) -> Outcome:
    """Play goals (n, 12) on a body standing in the start pose, one row per tick at rate_hz, until
    the stop rule ends it, and score it (and describe the terrain, given the gait's command).
    on_tick(k, t) every tick_every ticks (telemetry); progress("walking", t, distance) about every
    PROGRESS_PERIOD_S of wall time. With lengths_mm (femur, tibia extensions) the outcome carries
    the foot paths (common.foot_paths)."""
    paths = FootPathRecorder(len(goals)) if lengths_mm is not None else None
    early = body.start_walk(len(goals))
    if early is not None:
        return Outcome(early.status, reason=early.reason, stop=early.status)
    x0, y0, _, _ = body.read()
    dist2 = rule.distance_m ** 2
    cos_fall = math.cos(math.radians(rule.fall_tilt_deg)) if rule.stop_on_fall else -math.inf
    next_progress = time.perf_counter() + PROGRESS_PERIOD_S
    stop, t, px, py = "duration", 0.0, 0.0, 0.0
    played = on_tick is None and getattr(body, "plays", False)  # a PlayingBody: runs of ticks at once
    if played:
        stop, early, t, px, py = _play(body, goals, x0, y0, dist2, cos_fall, rule, rate_hz, progress, paths)
    for k in range(0 if played else len(goals)):
        t = (k + 1) / rate_hz
        body.advance(t, goals[k])
        if paths is not None and paths.wants(k):
            paths.add(t, goals[k], body.measured_angles())
        early = body.interrupted()
        if early is not None:
            stop = early.status
            break
        x, y, cos_tilt, problem = body.read()
        if problem:
            early, stop = Stop(status.INVALID, problem), status.INVALID
            break
        px, py = x - x0, y - y0
        if px * px + py * py >= dist2:  # walked distance_m; compared squared, as the recorded results were
            stop = "distance"
            break
        if cos_tilt < cos_fall:
            early, stop = fallen(cos_tilt, rule), status.FALLEN
            break
        if on_tick is not None and k % tick_every == 0:
            on_tick(k, t)
        if progress is not None and time.perf_counter() > next_progress:
            next_progress += PROGRESS_PERIOD_S
            progress(status.WALKING, t, planar_distance(px, py))
    if stop in (status.ABORTED, status.INVALID):
        x, y, _, _ = body.read()
        px, py = x - x0, y - y0
    recorded, traces = body.end_walk(early)
    # math.hypot, not planar_distance (np.hypot): the two differ in the last bit for about 0.6% of
    # inputs, and this is the distance of aborted and invalid results, which stay bit-identical.
    out = score(stop, early, recorded, traces, math.hypot(px, py), t, fitness)
    if paths is not None:
        out.foot_paths = paths.paths(*lengths_mm)
    if stop not in (status.ABORTED, status.INVALID):
        out.energy_j, out.cost_of_transport = energy.of_walk(recorded, body.mass_kg, out.distance_m)
        if command is not None:
            out.terrain = terrain.describe(recorded, command)
    return out


# Ticks per run a PlayingBody plays: the first run, then runs that end short of the tick where the
# distance is predicted to be reached (the walk so far is slower than its steady pace: it starts
# from standing, so the prediction runs late), a tenth of the way and AIM_SHORT_TICKS more, and,
# within NEAR_TICKS of it, runs to the predicted tick. A tick played past the stop is wasted physics;
# a run costs a round trip of about a tick or two (Python, and caches the rollout leaves cold): on
# 48 walks of random genomes on A-D this plays 0.8 ticks past the stop per walk in 5.8 runs, where
# runs to just past the predicted tick played 3.8 in 5.1. Within these bounds and no longer than
# the walk so far (a fall wastes at most the rest of its run, and falls come early; a run is also
# when an interruption is noticed and progress reported).
FIRST_RUN_TICKS = 50
MIN_RUN_TICKS, MAX_RUN_TICKS = 1, 150
AIM_SHORT, AIM_SHORT_TICKS, NEAR_TICKS = 0.1, 1, 6


def _play(body: PlayingBody, goals: np.ndarray, x0: float, y0: float, dist2: float, cos_fall: float,
          rule: StopRule, rate_hz: float, progress: ProgressFn | None,
          paths: FootPathRecorder | None) -> tuple[str, Stop | None, float, float, float]:
    """walk()'s loop for a PlayingBody: runs of ticks played ahead, the stop rule applied afterwards
    to each run's readings in walk()'s float operations (the same stop, at the same tick).
    Returns (stop, early, walk time s, planar x, y from the start m)."""
    next_progress = time.perf_counter() + PROGRESS_PERIOD_S
    n = len(goals)
    k0, run, qx, qy = 0, FIRST_RUN_TICKS, 0.0, 0.0
    while k0 < n:
        k1 = min(n, k0 + run)
        p = body.play(k0, goals[k0:k1])
        px, py = p.x_m - x0, p.y_m - y0
        gone = np.flatnonzero(px * px + py * py >= dist2)
        fell = np.flatnonzero(p.cos_tilt < cos_fall)
        j_gone = int(gone[0]) if len(gone) else k1 - k0
        j_fell = int(fell[0]) if len(fell) else k1 - k0
        j = min(j_gone, j_fell)
        early = body.interrupted() if j == k1 - k0 else None  # polled once per run
        last = min(j, k1 - k0 - 1)
        if paths is not None:  # the ticks walk() samples, at once
            ks = np.arange(-(-k0 // paths.every) * paths.every, k0 + last + 1, paths.every)
            paths.add_many((ks + 1) / rate_hz, goals[ks], p.angles[ks - k0])
        t, qx, qy = (k0 + last + 1) / rate_hz, float(px[last]), float(py[last])
        if j < k1 - k0:  # distance first: the tick path checks it before the tilt
            body.keep(j)
            if j_gone <= j_fell:
                return "distance", None, t, qx, qy
            return status.FALLEN, fallen(float(p.cos_tilt[j]), rule), t, qx, qy
        if early is not None:
            return early.status, early, t, qx, qy
        if progress is not None and time.perf_counter() > next_progress:
            next_progress += PROGRESS_PERIOD_S
            progress(status.WALKING, t, planar_distance(qx, qy))
        walked = math.hypot(qx, qy)
        if walked > 0:
            ahead = (rule.distance_m - walked) / (walked / k1)
            aim = math.floor(ahead * (1.0 - AIM_SHORT)) - AIM_SHORT_TICKS if ahead > NEAR_TICKS else math.ceil(ahead)
            run = int(min(MAX_RUN_TICKS, max(FIRST_RUN_TICKS, k1), max(MIN_RUN_TICKS, aim)))
        k0 = k1
    return "duration", None, n / rate_hz, qx, qy


def evaluate(body: Body, parameters: Mapping[str, float] | Gait | Plan, limits: m.EvaluationLimits,
             fitness: FitnessConfig = FitnessConfig(), *, stop_on_fall: bool = True,
             joint_limits: JointLimits | None = None, max_step_rad: np.ndarray | None = None,
             rate_hz: float = CONTROL_HZ, progress: ProgressFn | None = None,
             on_tick: Callable[[int, float], None] | None = None, tick_every: int = 1) -> Outcome:
    """One evaluation on a body: plan (or the Plan given), reconfigure to the individual's leg
    lengths, reset to the start pose, walk until limits.distance_m or limits.duration_s, score.
    Raises common.parameters.ParameterError for invalid parameters; a gait the legs cannot follow
    is an `invalid` Outcome (stop "invalid") before anything moves. progress(phase, t, distance)
    at phase changes and while walking."""
    wall0 = time.perf_counter()
    if isinstance(parameters, Plan):
        p = parameters
    else:
        gait = parameters if isinstance(parameters, Gait) else gait_for(parameters)
        try:
            p = cached_plan(gait, limits.duration_s, rate_hz=rate_hz, joint_limits=joint_limits,
                            max_step_rad=max_step_rad)
        except PlanError as e:
            return Outcome(status.INVALID, reason=str(e), stop=status.INVALID, wall_s=time.perf_counter() - wall0)
    gait = p.gait
    out = None
    if body.slow_reconfigure and progress:
        progress(status.RECONFIGURING, 0.0, 0.0)
    early = body.reconfigure(gait)
    if early is None:
        if progress:
            progress(status.POSING, 0.0, 0.0)
        early = body.reset(gait, p.start)
    if early is not None:
        out = Outcome(early.status, reason=early.reason, stop=early.status)
    else:
        if progress:
            progress(status.WALKING, 0.0, 0.0)
        out = walk(body, p.goals, StopRule(limits.distance_m, fitness.fall_tilt_deg, stop_on_fall), fitness,
                   rate_hz=p.rate_hz, progress=progress, on_tick=on_tick, tick_every=tick_every,
                   lengths_mm=(gait.femur_length, gait.tibia_length), command=terrain.commanded(gait))
    out.wall_s = time.perf_counter() - wall0
    return out


def result_for(request: m.EvaluationRequest, outcome: Outcome, *, agent_id: str, agent_kind: str,
               surface: str | None, started_at: float) -> m.EvaluationResult:
    """The EvaluationResult of a request from its outcome (started_at: wall time s, time.time())."""
    return m.EvaluationResult(
        sender=agent_id, eval_id=request.eval_id, run_id=request.run_id, individual_id=request.individual_id,
        agent_id=agent_id, agent_kind=agent_kind, surface=surface, status=outcome.status,
        speed_m_per_min=outcome.speed_m_per_min, stability=outcome.stability, duration_s=outcome.duration_s,
        distance_m=outcome.distance_m, reason=outcome.reason, started_at=started_at,
        compute_s=time.time() - started_at, parameters=dict(request.parameters),
        surface_parameters=outcome.surface_parameters, traces=outcome.traces, foot_paths=outcome.foot_paths,
        terrain=outcome.terrain, energy_j=outcome.energy_j, cost_of_transport=outcome.cost_of_transport)
