"""The simulated body of the walk procedure (common.walk), with no bus: MuJoCo behind `SimBody`.

common.walk plans the gait (50 Hz goals, rate-limited to the servos' no-load speed, computed up
front), applies the stop rule and scores. `SimBody.advance` only copies a row into `ctrl`, calls
`mj_step(nstep=5)` twice (2 ms steps: 100 Hz samples, 50 Hz ticks) and copies the sensor row into a
preallocated buffer, so Python adds a few percent to the physics. Where that is exact (no
diagnostics, no per-tick telemetry) the walk is rolled out instead: `SimBody.play` steps runs of
ticks in one `mujoco.rollout` call and common.walk applies the stop rule to the recorded rows, with
the tick-by-tick walk's results bit for bit, on every surface (the pile drag of the soft ones is a
MuJoCo plugin in the model: sim_agent.pile_drag). Noise is applied to the whole trace afterwards.
Deterministic for a given seed. Also here: the manual walk (`free_walk`).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping

import mujoco
import numpy as np
from mujoco import rollout

from common import geometry as geo
from common import hardware as hw
from common import walk
from common.fitness import FitnessConfig
from common.gait import Gait, gait_for
from common.kinematics import UnreachableError, legs_ik
from common.messages import EvaluationLimits, Traces
from common.walk import CONTROL_HZ, MAX_GOAL_STEP_RAD, TICK_S, Outcome, Reading, Stop

from . import diagnostics, model, sensors
from .model import MM, N_SENSORS, N_SERVOS, SENSOR_POS, SENSOR_QUAT, TIMESTEP_S, SimModel
from .randomize import Instance, ModelCopy, Randomization, instantiate

STEPS_PER_SAMPLE = int(round(1.0 / (sensors.SAMPLE_HZ * TIMESTEP_S)))  # 5
SAMPLES_PER_TICK = int(round(sensors.SAMPLE_HZ / CONTROL_HZ))  # 2
POS_X, POS_Y = SENSOR_POS.start, SENSOR_POS.start + 1  # planar position columns of a sensor row

TickFn = Callable[[mujoco.MjData, int, float], None]  # data, tick index, walk time s


@dataclass(frozen=True)
class RunConfig:
    """Everything about an evaluation that is not the individual, the surface or the limits."""

    settle_s: float = hw.SETTLE_S  # standing in the start pose before the walk (s of simulated time)
    noise: sensors.SensorNoise = field(default_factory=sensors.SensorNoise)
    fitness: FitnessConfig = field(default_factory=FitnessConfig)
    start_jitter_m: float = 0.02  # seeded placement error of the start position (uniform +-)
    start_yaw_jitter_rad: float = 0.02  # seeded placement error of the heading (uniform +-)
    drop_height_m: float = 0.001  # the robot is placed this far above the floor
    telemetry_every: int = 5  # ticks between on_tick calls (5 = 10 Hz of simulated time)
    stop_when_fallen: bool = True  # end the walk as soon as the body tilts past the fall limit
    start_roll_rad: float = 0.0  # place the robot rolled by this much (tests, what-ifs: tipped over)
    # Leg-length change: "fast" sets the individual's lengths at reset (the simulation default);
    # "slow" starts from the previous lengths and drives the extension actuators at the real
    # actuators' speed (docs/method.md: about 1 mm/s) while standing, then waits until within 1 mm.
    reconfigure: str = "fast"
    extension_speed_mm_s: float = 1.0
    # Per-evaluation randomization (randomize.Randomization; randomize.OFF = the nominal physics).
    randomization: Randomization = field(default_factory=Randomization)
    payload_kg: float = 0.0  # a payload at the body centre
    backlash_deg: float = 0.0  # play of every servo joint (model.py: a free hinge with a dead band); 0 = none
    diagnostics: bool = False  # record contact/actuator diagnostics (Outcome.diagnostics)
    # Walk in MuJoCo rollouts (runs of ticks stepped in C, the stop rule applied afterwards) where
    # that gives the tick-by-tick walk's result bit for bit: without diagnostics (recorded per
    # sample in Python); False = always tick by tick.
    rollout: bool = True

    def __post_init__(self):
        if not (math.isfinite(self.payload_kg) and 0 <= self.payload_kg <= 20):
            raise ValueError(f"payload_kg must be 0..20 kg, got {self.payload_kg!r}")
        if self.settle_s < 0 or self.start_jitter_m < 0 or self.start_yaw_jitter_rad < 0:
            raise ValueError("settle_s and the start jitters must be >= 0")
        if self.reconfigure not in ("fast", "slow"):
            raise ValueError(f"reconfigure must be 'fast' or 'slow', got {self.reconfigure!r}")
        if not self.extension_speed_mm_s > 0:
            raise ValueError(f"extension_speed_mm_s must be > 0, got {self.extension_speed_mm_s}")
        model.check_backlash(self.backlash_deg)
        if self.telemetry_every < 1:
            raise ValueError(f"telemetry_every must be >= 1 tick, got {self.telemetry_every}")


# --- the control plan ------------------------------------------------------------------------
def joint_goals(gait: Gait, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(start pose angles (12,), rate-limited goals (n_ticks, 12)) for a walk of duration_s;
    common.walk.PlanError if the gait is out of reach."""
    p = walk.plan(gait, duration_s, max_step_rad=MAX_GOAL_STEP_RAD)
    return p.start, p.goals


# --- reset -----------------------------------------------------------------------------------
def standing_angles(gait: Gait, femur_length: float, tibia_length: float) -> np.ndarray:
    """Servo angles (12,) of the gait's start pose for other leg lengths (mm), feet on their ground."""
    feet = gait.start_pose()
    feet[:, 2] = geo.ground_height_mm(femur_length, tibia_length)
    return legs_ik(feet, femur_length, tibia_length).reshape(N_SERVOS)


def reset(sim: SimModel, data: mujoco.MjData, gait: Gait, start_angles: np.ndarray,
          rng: np.random.Generator, config: RunConfig = RunConfig(),
          lengths_mm: tuple[float, float] | None = None, pose_error_rad: np.ndarray | None = None) -> None:
    """Place the robot standing in the start pose, feet just above the floor, with the individual's
    leg lengths (fast reconfiguration: set directly, and held by the extension actuators), or
    with lengths_mm = (femur, tibia) and start_angles to match (before a slow reconfiguration).
    pose_error_rad (12,): the joints are placed that far off the start pose (the servos then pull
    them onto it while settling)."""
    mujoco.mj_resetData(sim.model, data)
    ef, et = lengths_mm if lengths_mm is not None else (gait.femur_length, gait.tibia_length)
    ext = np.array([ef * MM, et * MM] * 4)
    data.qpos[sim.ext_qpos] = ext
    data.qpos[sim.servo_qpos] = start_angles if pose_error_rad is None else start_angles + pose_error_rad
    data.ctrl[:N_SERVOS] = start_angles
    data.ctrl[N_SERVOS:] = ext
    jx, jy = rng.uniform(-config.start_jitter_m, config.start_jitter_m, 2) if config.start_jitter_m else (0.0, 0.0)
    yaw = rng.uniform(-config.start_yaw_jitter_rad, config.start_yaw_jitter_rad) if config.start_yaw_jitter_rad else 0.0
    # Foot centres are at the gait's ground height below the hips; the floor is a foot radius lower.
    height = -geo.ground_height_mm(ef, et) * MM + geo.FOOT_RADIUS_MM * MM + config.drop_height_m
    data.qpos[0:3] = (jx, jy, height + _texture_clearance(sim))
    quat = np.empty(4)
    mujoco.mju_euler2Quat(quat, np.array([config.start_roll_rad, 0.0, yaw]), "xyz")
    data.qpos[3:7] = quat
    if config.start_roll_rad:  # tipped over: start high enough that nothing starts in the floor
        data.qpos[2] += 0.5
    mujoco.mj_forward(sim.model, data)


def _texture_clearance(sim: SimModel) -> float:
    """How far to lift the start so no foot starts inside a knot (m)."""
    return float(sim.surface.knot_height_max) if sim.surface.knot_spacing > 0 else 0.0


def foot_sinkage_m(sim: SimModel, data: mujoco.MjData) -> np.ndarray:
    """Deepest penetration (m, > 0) of each foot into the floor or a knot, LEGS order (0 = no contact)."""
    out = np.zeros(len(sim.foot_geoms))
    for c in data.contact[: data.ncon] if data.ncon else ():
        for i, g in enumerate(sim.foot_geoms):
            if g in (c.geom1, c.geom2):
                out[i] = max(out[i], -c.dist)
    return out


def stand(sim: SimModel, parameters: Mapping[str, float] | Gait, seconds: float, seed: int = 0,
          config: RunConfig = RunConfig()) -> mujoco.MjData:
    """Reset into the start pose and hold it for `seconds` (no gait); returns the data."""
    gait = parameters if isinstance(parameters, Gait) else gait_for(parameters)
    data = mujoco.MjData(sim.model)
    start = legs_ik(gait.start_pose(), gait.femur_length, gait.tibia_length).reshape(N_SERVOS)
    reset(sim, data, gait, start, np.random.default_rng(seed), config)
    mujoco.mj_step(sim.model, data, nstep=int(round(seconds / TIMESTEP_S)))
    return data


def reconfigure_slowly(sim: SimModel, data: mujoco.MjData, gait: Gait, from_mm: tuple[float, float],
                       config: RunConfig, should_abort: Callable[[], bool] | None = None) -> int:
    """Drive the extensions from from_mm to the gait's lengths at config.extension_speed_mm_s while
    standing (servo goals follow the start pose for the current lengths each tick), then wait until
    every extension is within 1 mm. Returns the number of steps; stops early if should_abort()."""
    m = sim.model
    f0, t0 = from_mm
    f1, t1 = gait.femur_length, gait.tibia_length
    n = int(math.ceil(max(abs(f1 - f0), abs(t1 - t0)) / config.extension_speed_mm_s * CONTROL_HZ))
    per_tick = STEPS_PER_SAMPLE * SAMPLES_PER_TICK
    steps = 0
    target = np.tile([f1 * MM, t1 * MM], 4)
    for k in range(1, n + 1):
        s = k / n
        ef, et = f0 + (f1 - f0) * s, t0 + (t1 - t0) * s
        data.ctrl[:N_SERVOS] = standing_angles(gait, ef, et)
        data.ctrl[N_SERVOS:] = np.tile([ef * MM, et * MM], 4)
        mujoco.mj_step(m, data, nstep=per_tick)
        steps += per_tick
        if should_abort is not None and k % 10 == 0 and should_abort():
            return steps
    for _ in range(250):  # at most 5 s more
        if np.all(np.abs(data.qpos[sim.ext_qpos] - target) < 1.0 * MM):
            break
        mujoco.mj_step(m, data, nstep=per_tick)
        steps += per_tick
    return steps


def place(sim: SimModel, data: mujoco.MjData, gait: Gait, start: np.ndarray, rng: np.random.Generator,
          config: RunConfig, from_lengths_mm: tuple[float, float] | None = None,
          should_abort: Callable[[], bool] | None = None) -> int:
    """Reset into the start pose `start` with the gait's leg lengths, as config.reconfigure says:
    "fast" sets them at reset; "slow" resets at from_lengths_mm (default 0, 0), stands
    config.settle_s and drives them there (reconfigure_slowly). Returns the steps simulated
    (before the final settle, which is the caller's)."""
    if config.reconfigure != "slow":
        reset(sim, data, gait, start, rng, config)
        return 0
    from_mm = from_lengths_mm if from_lengths_mm is not None else (0.0, 0.0)
    settle_steps = int(round(config.settle_s / TIMESTEP_S))
    reset(sim, data, gait, standing_angles(gait, *from_mm), rng, config, lengths_mm=from_mm)
    mujoco.mj_step(sim.model, data, nstep=settle_steps)
    steps = settle_steps + reconfigure_slowly(sim, data, gait, from_mm, config, should_abort)
    data.ctrl[:N_SERVOS] = start
    return steps


# --- the evaluation --------------------------------------------------------------------------
def tick_schedule(latency_steps: int) -> tuple[tuple[bool, int, bool], ...]:
    """One 50 Hz tick as (set the new goal first?, physics steps, sample after?) segments: samples
    every STEPS_PER_SAMPLE steps, the new goal acting latency_steps into the tick."""
    n = STEPS_PER_SAMPLE * SAMPLES_PER_TICK
    if not 0 <= latency_steps < n:
        raise ValueError(f"servo latency must be 0..{n - 1} physics steps, got {latency_steps}")
    cuts = sorted({latency_steps, *range(STEPS_PER_SAMPLE, n + 1, STEPS_PER_SAMPLE)} - {0})
    out, prev = [], 0
    for c in cuts:
        out.append((prev == latency_steps, c - prev, c % STEPS_PER_SAMPLE == 0))
        prev = c
    return tuple(out)


FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
CTRL = mujoco.mjtState.mjSTATE_CTRL.value
STATE_QPOS = 1  # a full-physics state is (time, qpos, qvel, act, ...)


def tilt_cosine(quat: np.ndarray) -> float:
    """The trunk's xmat z-z (the cosine of its tilt) from its free-joint quaternion (4,), exactly as
    mj_kinematics computes it (mju_normalize4, then mju_quat2Mat)."""
    q, mat = np.array(quat, dtype=float), np.empty(9)
    mujoco.mju_normalize4(q)
    mujoco.mju_quat2Mat(mat, q)
    return float(mat[8])


def tilt_cosines(quat: np.ndarray, exact_below: float) -> np.ndarray:
    """tilt_cosine of unit quaternions (n, 4) (normalized by MuJoCo: the framequat sensor's): in
    numpy as 1 - 2 (x^2 + y^2) (a few ulp off MuJoCo's compiled arithmetic), and exactly where the
    value is below exact_below (where a stop rule may decide on it). Few numpy calls: right after
    a rollout each of them starts with cold caches."""
    x, y = quat[:, 1], quat[:, 2]
    out = 1.0 - 2.0 * (x * x + y * y)
    if out.min(initial=np.inf) < exact_below:  # (an empty run has none)
        for j in np.flatnonzero(out < exact_below):
            out[j] = tilt_cosine(quat[j])
    return out


class SimBody:
    """common.walk.Body over MuJoCo: one evaluation's placement, walk and raw sensor rows.

    Reconfiguration as config.reconfigure says: "fast" sets the lengths at reset; "slow" resets
    at from_lengths_mm, stands config.settle_s and drives them (reconfigure_slowly). `steps`
    counts the physics steps simulated."""

    def __init__(self, sim: SimModel, data: mujoco.MjData, rng: np.random.Generator, config: RunConfig,
                 from_lengths_mm: tuple[float, float] | None = None,
                 should_abort: Callable[[], bool] | None = None, with_traces: bool = True,
                 instance: Instance | None = None):
        """instance: this evaluation's physics (randomize.instantiate); None = sim as compiled."""
        self.instance = instance
        sim = instance.sim if instance is not None else sim
        self.sim, self.data, self.rng, self.config = sim, data, rng, config
        self.noise = instance.noise if instance is not None else config.noise
        self.pose_error = instance.start_offset_rad if instance is not None else None
        self.schedule = tick_schedule(instance.latency_steps if instance is not None else 0)
        self.recorder: diagnostics.Recorder | None = None
        self.diagnostics: dict = {}
        self.gait: Gait | None = None
        self.with_traces = with_traces
        self.from_lengths_mm = from_lengths_mm
        self.should_abort = should_abort
        self.slow_reconfigure = config.reconfigure == "slow"
        self.mass_kg = geo.total_mass_kg() + config.payload_kg
        self.settle_steps = int(round(config.settle_s / TIMESTEP_S))
        self.steps = 0
        self.raw = np.empty((0, N_SENSORS))
        self.i = 0  # sensor rows recorded after row 0
        self._trunk_zz = sim.trunk_body * 9 + 8  # xmat[trunk] z-z: cos(tilt)
        self._xmat = data.xmat.reshape(-1)
        # common.walk.PlayingBody: runs of ticks as rollouts where they are exact (RunConfig.rollout)
        self.plays = config.rollout and not config.diagnostics
        self.drag = 0.0  # a single floor's pile drag is in its model (sim_agent.pile_drag); see pile_drag()
        self._latency = instance.latency_steps if instance is not None else 0
        # the tilts computed exactly: near the fall limit and beyond (1e-6: far more than the ulps)
        self._exact_below = math.cos(math.radians(config.fitness.fall_tilt_deg)) + 1e-6
        self._nstate = mujoco.mj_stateSize(sim.model, FULL)
        self._state0 = np.empty((1, self._nstate))  # a run's start state (kept: a warning replays the run)
        # the columns of a full-physics state that hold the links' angles (servo hinge, then its play)
        self._angle_cols = STATE_QPOS + np.asarray(sim.servo_qpos)
        self._play_cols = STATE_QPOS + np.asarray(sim.play_qpos, dtype=int)
        self._state = self._ctrl = np.empty((0, 0))
        self._warnings = data.warning.number  # a view: a warning stops a rollout early
        self._roller = rollout.Rollout(nthread=0)  # on the calling thread (batch threads run several bodies)

    def reconfigure(self, gait: Gait) -> Stop | None:
        if not self.slow_reconfigure:
            return None  # set at reset
        from_mm = self.from_lengths_mm if self.from_lengths_mm is not None else (0.0, 0.0)
        sim, d = self.sim, self.data
        reset(sim, d, gait, standing_angles(gait, *from_mm), self.rng, self.config, lengths_mm=from_mm,
              pose_error_rad=self.pose_error)
        mujoco.mj_step(sim.model, d, nstep=self.settle_steps)
        self.steps += self.settle_steps + reconfigure_slowly(sim, d, gait, from_mm, self.config, self.should_abort)
        if self.should_abort is not None and self.should_abort():
            return walk.ABORTED
        return None

    def reset(self, gait: Gait, start: np.ndarray) -> Stop | None:
        self.gait = gait
        if self.slow_reconfigure:
            self.data.ctrl[:N_SERVOS] = start  # placed by reconfigure, with the old lengths' pose
        else:
            reset(self.sim, self.data, gait, start, self.rng, self.config, pose_error_rad=self.pose_error)
        if self.settle_steps:
            mujoco.mj_step(self.sim.model, self.data, nstep=self.settle_steps)
            self.steps += self.settle_steps
        return None

    def start_walk(self, n_ticks: int) -> Stop | None:
        self.raw = np.empty((n_ticks * SAMPLES_PER_TICK + 1, N_SENSORS))
        mujoco.mj_forward(self.sim.model, self.data)  # sensors of the settled state = sample 0
        self.raw[0] = self.data.sensordata
        self.i = 0
        if self.config.diagnostics:
            self.recorder = diagnostics.Recorder(self.sim, n_ticks * SAMPLES_PER_TICK, n_ticks)
        if self.drag:
            self.pile_drag()
        return None

    def advance(self, t_s: float, goals: np.ndarray) -> None:
        m, d, raw = self.sim.model, self.data, self.raw
        i = self.i
        for set_goal, nstep, sample in self.schedule:
            if set_goal:
                d.ctrl[:N_SERVOS] = goals
            mujoco.mj_step(m, d, nstep=nstep)
            if sample:
                i += 1
                raw[i] = d.sensordata
                if self.drag:
                    self.pile_drag()
                if self.recorder is not None:
                    self.recorder.sample(d)
        self.i = i
        if self.recorder is not None:
            self.recorder.tick(d, goals)

    def play(self, k0: int, goals: np.ndarray) -> walk.Played:
        """Ticks k0.. with goals (n, 12) as one rollout: the controls the tick schedule sets, step
        by step; the sensor rows every STEPS_PER_SAMPLE steps; after each tick the planar position
        and the tilt of its last sample (the framequat sensor is the trunk's orientation, normalized
        as mj_kinematics does: the tilt xmat holds after mj_step) and the joint angles of its end
        state."""
        m, d = self.sim.model, self.data
        n, per = len(goals), PER_TICK_STEPS
        nstep = n * per
        ctrl0 = d.ctrl.copy()
        ctrl, self._state, sens = _run_buffers(m, nstep, self._nstate)
        self._ctrl = ctrl
        c = ctrl.reshape(n, per, m.nu)
        c[:, :, N_SERVOS:] = ctrl0[N_SERVOS:]
        lat = self._latency
        c[:, lat:, :N_SERVOS] = goals[:, None, :]
        if lat:
            c[0, :lat, :N_SERVOS] = ctrl0[:N_SERVOS]
            c[1:, :lat, :N_SERVOS] = goals[:-1, None, :]
        state0 = self._state0
        mujoco.mj_getState(m, d, state0[0], FULL)
        warm0 = d.qacc_warmstart[None].copy()
        # the shapes are right by construction: skip the wrapper's checks and copies
        self._roller.rollout([m], [d], state0, ctrl[None], control_spec=CTRL, skip_checks=True, nstep=nstep,
                             initial_warmstart=warm0, state=self._state, sensordata=sens)
        if self._warnings.any():  # the rollout stopped stepping: this run tick by tick
            return self._tick_run(state0[0].copy(), warm0[0], ctrl0, goals)
        i = self.i
        self.raw[i + 1:i + 1 + 2 * n] = sens[0, STEPS_PER_SAMPLE - 1::STEPS_PER_SAMPLE]
        self.i = i + 2 * n
        ends = self.raw[i + 2:i + 2 + 2 * n:2]
        end_states = self._state[0, per - 1::per]
        angles = end_states[:, self._angle_cols]
        if len(self._play_cols):
            angles += end_states[:, self._play_cols]
        self._i0, self._n = i, n
        return walk.Played(ends[:, POS_X], ends[:, POS_Y], tilt_cosines(ends[:, SENSOR_QUAT], self._exact_below),
                           angles)

    def _tick_run(self, state0: np.ndarray, warm0: np.ndarray, ctrl0: np.ndarray, goals: np.ndarray) -> walk.Played:
        """A run tick by tick (advance) from its start state: where a rollout cannot follow mj_step."""
        m, d = self.sim.model, self.data
        mujoco.mj_setState(m, d, state0, FULL)
        d.qacc_warmstart[:] = warm0
        d.ctrl[:] = ctrl0
        n = len(goals)
        xs, ys, cos, angles = np.empty(n), np.empty(n), np.empty(n), np.empty((n, N_SERVOS))
        self._i0, self._n = self.i, n
        self._state = np.empty((1, n * PER_TICK_STEPS, mujoco.mj_stateSize(m, FULL)))
        for k in range(n):
            self.advance(0.0, goals[k])
            xs[k], ys[k], cos[k], _ = self.read()
            angles[k] = self.measured_angles()
            mujoco.mj_getState(m, d, self._state[0, (k + 1) * PER_TICK_STEPS - 1], FULL)
        return walk.Played(xs, ys, cos, angles)

    def keep(self, k: int) -> None:
        """Back to the end of tick k of the last run (0-based): its sensor rows and its state."""
        m, d = self.sim.model, self.data
        self.i = self._i0 + 2 * (k + 1)
        if k + 1 < self._n:
            end = (k + 1) * PER_TICK_STEPS - 1
            mujoco.mj_setState(m, d, self._state[0, end], FULL)
            d.ctrl[:] = self._ctrl[end]  # the controls of that tick (the run left its last ones)
            mujoco.mj_forward(m, d)

    def pile_drag(self) -> None:
        """The per-sample forces of a body whose floors its model does not hold (drag > 0: a
        course's segments, sim_agent.course.CourseBody); a single floor's are in its model."""
        raise NotImplementedError

    def measured_angles(self) -> np.ndarray:
        return self.sim.link_angles(self.data)

    def interrupted(self) -> Stop | None:
        return walk.ABORTED if self.should_abort is not None and self.should_abort() else None

    def read(self) -> Reading:
        row = self.raw[self.i]
        return Reading(row[POS_X], row[POS_Y], self._xmat[self._trunk_zz])

    def end_walk(self, stop: Stop | None) -> tuple[sensors.SensorTraces, Traces | None]:
        self.raw = self.raw[: self.i + 1]
        self.steps += self.i * STEPS_PER_SAMPLE
        if self.recorder is not None and self.gait is not None:
            self.diagnostics = self.recorder.summary(self.gait, sensors.SAMPLE_HZ, CONTROL_HZ)
        tr = sensors.make_traces(self.raw, self.noise, self.rng)
        if not self.with_traces:
            return tr, None
        return tr, Traces(imu_t=tr.imu_t.tolist(), imu_quat=tr.imu_quat.tolist(), imu_acc=tr.imu_acc.tolist(),
                          imu_gyro=tr.imu_gyro.tolist(), pose_t=tr.pose_t.tolist(), pose_pos=tr.pose_pos.tolist(),
                          pose_quat=tr.pose_quat.tolist())


_scratch = threading.local()
KEPT_MODELS = 4  # the models a thread keeps memory for (a calibration's evaluations go round the surfaces)


def _kept(sim: SimModel) -> tuple[mujoco.MjData, ModelCopy]:
    """An MjData of sim's model and a ModelCopy of sim kept for this thread's next evaluation of
    sim (an evaluation resets the data from scratch, mj_resetData, and its instantiation restores
    the copy), so a walk neither allocates the data's arena nor copies the model each time."""
    kept = getattr(_scratch, "kept", None)
    if kept is None:
        _scratch.kept = kept = {}
    entry = kept.get(id(sim))
    if entry is None or entry[0] is not sim:
        if len(kept) >= KEPT_MODELS:
            del kept[next(iter(kept))]  # the first kept
        entry = kept[id(sim)] = (sim, mujoco.MjData(sim.model), ModelCopy(sim))
    return entry[1], entry[2]


def _run_buffers(m: mujoco.MjModel, nstep: int, nstate: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """This thread's controls (nstep, nu), states (1, nstep, nstate) and sensor rows (1, nstep,
    nsensordata) of a run, contiguous: one buffer kept run after run and evaluation after evaluation
    (a body reads its run before the thread's next run), so the rollout writes to mapped memory,
    not to fresh pages."""
    a, b = nstep * m.nu, nstep * (m.nu + nstate)
    size = b + nstep * m.nsensordata
    buf = getattr(_scratch, "runs", None)
    if buf is None or len(buf) < size:
        _scratch.runs = buf = np.empty(size)
    return buf[:a].reshape(nstep, m.nu), buf[a:b].reshape(1, nstep, nstate), buf[b:size].reshape(1, nstep, -1)


def evaluate(
    sim: SimModel,
    parameters: Mapping[str, float] | Gait,
    *,
    limits: EvaluationLimits | None = None,
    seed: int = 0,
    config: RunConfig = RunConfig(),
    data: mujoco.MjData | None = None,
    on_tick: TickFn | None = None,
    should_abort: Callable[[], bool] | None = None,
    progress: Callable[[str, float, float], None] | None = None,
    with_traces: bool = True,
    from_lengths_mm: tuple[float, float] | None = None,
) -> Outcome:
    """Evaluate one individual on sim's surface with common.walk: reset into the start pose,
    settle config.settle_s, walk until limits.distance_m planar (m) or limits.duration_s (s), then
    score with common.fitness. Raises common.parameters.ParameterError for invalid parameters; an
    unreachable gait is an `invalid` Outcome. progress(phase, elapsed_s, distance_m) is called at
    phase changes and about 4 times a second of wall time; should_abort() is polled every tick.
    With config.reconfigure == "slow", the legs start at from_lengths_mm (femur, tibia; default 0, 0).
    sim is taken with config.backlash_deg (model.with_backlash); data, if given, must be of that model."""
    wall0 = time.perf_counter()
    sim = model.with_backlash(sim, config.backlash_deg)
    if data is not None and data.qpos.shape[0] != sim.model.nq:
        raise ValueError(f"data was made for another model ({data.qpos.shape[0]} qpos, the model with "
                         f"{config.backlash_deg:g} deg of backlash has {sim.model.nq}): make it with "
                         f"mujoco.MjData(model.build(surface, backlash_deg).model)")
    kept_data, copy_ = _kept(sim)
    d = data if data is not None else kept_data
    inst = instantiate(sim, seed, config.randomization, config.noise, config.payload_kg, scratch=d, into=copy_)
    body = SimBody(sim, d, np.random.default_rng(seed), config, from_lengths_mm, should_abort, with_traces, inst)
    tick = None if on_tick is None else (lambda k, t: on_tick(d, k, t))
    out = walk.evaluate(body, parameters, limits or EvaluationLimits(), config.fitness,
                        stop_on_fall=config.stop_when_fallen, max_step_rad=MAX_GOAL_STEP_RAD, progress=progress,
                        on_tick=tick, tick_every=config.telemetry_every)
    out.surface_parameters = sim.surface.parameters() | inst.drawn
    if config.backlash_deg:
        out.surface_parameters["backlash_deg"] = config.backlash_deg
    out.diagnostics = body.diagnostics
    out.sim_steps = body.steps
    out.wall_s = time.perf_counter() - wall0
    return out


# --- a manual walk ---------------------------------------------------------------------------
PER_TICK_STEPS = STEPS_PER_SAMPLE * SAMPLES_PER_TICK  # 10 steps of 2 ms = one 50 Hz tick


def check_gait(gait: Gait, samples: int = 200) -> None:
    """common.walk.PlanError (naming the leg) if the start pose or any of `samples` points of one
    gait cycle is out of the legs' reach: checked before a manual walk starts, as the robot does."""
    walk.check_cycle(gait, samples=samples)


def free_walk(
    sim: SimModel,
    data: mujoco.MjData,
    gait: Callable[[], Gait],
    *,
    wait: Callable[[float], bool],
    until: Callable[[], str | None] = lambda: None,
    config: RunConfig = RunConfig(),
    seed: int = 0,
    from_lengths_mm: tuple[float, float] | None = None,
    on_tick: TickFn | None = None,
    on_lengths: Callable[[tuple[float, float]], None] | None = None,
) -> str:
    """Walk with no end of its own (a manual gait): place the robot as an evaluation does (leg
    lengths from from_lengths_mm as config.reconfigure says), settle config.settle_s, then tick
    the gait gait() returns at 50 Hz of simulated time, paced by wait(seconds), which sleeps and
    returns True to stop. gait() is asked every tick: a new gait takes over at the next tick, its
    goals rate-limited to the servos' speed (smooth); new leg lengths place the robot again.
    on_lengths(lengths) is called once the legs have the gait's lengths; on_tick every
    config.telemetry_every ticks, settle included. Returns why it ended: "" (wait() said stop),
    until()'s reason (polled every tick), "fallen: ..." or "unreachable gait: ...".
    """
    m = sim.model
    d = data
    rng = np.random.default_rng(seed)
    settle_ticks = int(round(config.settle_s / TICK_S))
    trunk_zz = sim.trunk_body * 9 + 8
    cos_fall = math.cos(math.radians(config.fitness.fall_tilt_deg))
    xmat = d.xmat.reshape(-1)
    every = config.telemetry_every
    lengths = from_lengths_mm
    g = gait()
    while True:  # once per placement (at the start and whenever the leg lengths change)
        start = legs_ik(g.start_pose(), g.femur_length, g.tibia_length).reshape(N_SERVOS)
        place(sim, d, g, start, rng, config, lengths, should_abort=lambda: wait(0.0))
        if wait(0.0):
            return ""
        lengths = (g.femur_length, g.tibia_length)
        if on_lengths is not None:
            on_lengths(lengths)
        goal = start.copy()
        wall_next = time.monotonic()
        tick = 0
        walk_tick = 0
        while True:
            if tick >= settle_ticks:
                g = gait()
                if (g.femur_length, g.tibia_length) != lengths:
                    break  # place again with the new lengths
                try:
                    target = legs_ik(g.foot_targets(walk_tick * TICK_S), g.femur_length,
                                     g.tibia_length).reshape(N_SERVOS)
                except UnreachableError as e:  # checked over a whole cycle before; belt and braces
                    return f"unreachable gait: {e}"
                goal = goal + np.clip(target - goal, -MAX_GOAL_STEP_RAD, MAX_GOAL_STEP_RAD)
                d.ctrl[:N_SERVOS] = goal
                walk_tick += 1
            mujoco.mj_step(m, d, nstep=PER_TICK_STEPS)
            tick += 1
            if xmat[trunk_zz] < cos_fall:
                return f"fallen: the body tilted more than {config.fitness.fall_tilt_deg:g} deg"
            if on_tick is not None and tick % every == 0:
                on_tick(d, tick, tick * TICK_S)
            why = until()
            if why:
                return why
            wall_next += TICK_S
            now = time.monotonic()
            if now - wall_next > 0.25:  # far behind (a loaded machine): do not race to catch up
                wall_next = now
            if wait(max(0.0, wall_next - now)):
                return ""
