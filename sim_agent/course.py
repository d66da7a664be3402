"""A course in simulation: one MuJoCo world with the floor segments laid one after another along
the walking direction (+y), and the walk across it without stopping, switching gaits as told.

The world (`build_course`) is the robot's model (sim_agent.model.spec) with another floor: per
segment a slab whose top is the floor (z = 0) over the segment's stretch of y, with the feet's
contact pairs of that segment's surface, and for textured surfaces a height field of knots drawn
from (the surface's texture_seed, the course seed) over the same stretch. Pile drag acts on a foot
by the surface of the segment it is over.

The walk (`walk_course`) settles in the first individual's start pose, then ticks at 50 Hz with
the runner's tick (`CourseBody`: runner.SimBody.advance, its physics steps, sensor rows and pile
drag, the drag of the segment under each foot). At every period boundary of the gait walking it
hands decide() the last window: whole periods as near window_s as they come (a descriptor of part
of a period would depend on its phase), as noisy traces made from that window's own sensor rows
as the robot records them (sim_agent.sensors). The windows overlap, so a boundary under the robot
is seen a period later, not a window; after a switch the next window is all the new walker's.
decide() may name the individual to walk next: its gait takes over at once (the window ended at
a period boundary); new leg lengths are driven at the actuators' speed while walking (the gait's
feet follow the lengths the legs have), so a change of legs takes its real time. The true
position and the segment under the robot go to the log only, never to decide().
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import mujoco
import numpy as np

from common import geometry as geo
from common import terrain
from common.course import Segment, WalkFigures, course_length, segment_at, timeline_row
from common.fitness import evaluate_fitness
from common.gait import Gait, gait_for
from common.kinematics import UnreachableError, legs_ik
from common.status import FALLEN
from common.walk import MAX_GOAL_STEP_RAD, TICK_S

from . import model, sensors
from .model import MM, N_SERVOS, SimModel
from .runner import RunConfig, SimBody, reset
from .surfaces import Surface

BEHIND_M = 1.0  # the first segment reaches this far behind the start (the hind legs stand there)
BEYOND_M = 1.5  # the last one this far past the course's end
HALF_WIDTH_M = 2.0  # of every slab (x); the height fields cover +-TEXTURE_HALF_WIDTH_M
TEXTURE_HALF_WIDTH_M = 1.0
SLAB_M = 0.05  # slab thickness
LENGTH_STEP_MM = 0.5  # the gait follows the extensions in steps of this much while they change
_COLOURS = [(0.55, 0.55, 0.5), (0.45, 0.5, 0.6), (0.6, 0.5, 0.4), (0.4, 0.55, 0.4), (0.6, 0.45, 0.55),
            (0.5, 0.6, 0.6)]


@dataclass(frozen=True)
class CourseWorld:
    sim: SimModel
    segments: tuple[Segment, ...]
    surfaces: tuple[Surface, ...]  # of each segment, its texture placed over the segment
    slab_geoms: np.ndarray  # (n,) geom id of each segment's slab
    texture_geoms: np.ndarray  # (n,) geom id of each segment's height field, -1 if flat

    def segment_at(self, y_m: float) -> int:
        return segment_at(self.segments, y_m)


def _placed(surface: Surface, seg: Segment, i: int, n: int) -> Surface:
    """The surface with its texture area over the segment's stretch."""
    y0 = seg.start_m - (BEHIND_M if i == 0 else 0.0)
    y1 = seg.end_m + (BEYOND_M if i == n - 1 else 0.0)
    return dataclasses.replace(surface, area_x_min=-TEXTURE_HALF_WIDTH_M, area_x_max=TEXTURE_HALF_WIDTH_M,
                               area_y_min=y0, area_y_max=y1)


def _lay(placed: Sequence[Surface], seed: int) -> Callable[[mujoco.MjSpec, Surface], None]:
    def floor(s: mujoco.MjSpec, _first: Surface) -> None:
        ground: list[tuple[str, Surface, bool]] = []
        for i, surf in enumerate(placed):
            y0, y1 = surf.area_y_min, surf.area_y_max
            s.worldbody.add_geom(name=f"seg{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                                 pos=[0, (y0 + y1) / 2, -SLAB_M / 2], size=[HALF_WIDTH_M, (y1 - y0) / 2, SLAB_M / 2],
                                 rgba=[*_COLOURS[i % len(_COLOURS)], 1], contype=1, conaffinity=1, condim=3,
                                 priority=1)
            ground.append((f"seg{i}", surf, False))
            if surf.textured:
                xs, ys = surf.grid()
                top = surf.knot_height_max + surf.texture_depth
                s.add_hfield(name=f"tex{i}", nrow=len(ys), ncol=len(xs),
                             size=[(xs[-1] - xs[0]) / 2, (ys[-1] - ys[0]) / 2, top, 0.01],
                             userdata=list(model.texture_elevation(surf, seed).ravel()))
                s.worldbody.add_geom(name=f"tex{i}", type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname=f"tex{i}",
                                     pos=[(xs[0] + xs[-1]) / 2, (ys[0] + ys[-1]) / 2, -surf.texture_depth],
                                     rgba=[0.45, 0.4, 0.3, 1], contype=1, conaffinity=1, condim=3, priority=1)
                ground.append((f"tex{i}", surf, True))
        for leg in geo.LEGS:
            for geom, surf, texture in ground:
                k, b = (surf.texture_stiffness, surf.texture_damping) if texture else (
                    surf.contact_stiffness, surf.contact_damping)
                d = surf.contact_impedance
                s.add_pair(name=f"{leg}_{geom}", geomname1=f"{leg}_foot", geomname2=geom, condim=3,
                           friction=list(surf.pair_friction(texture)), solref=[-k, -b],
                           solimp=[d, d, 0.001, 0.5, 2.0], solreffriction=[surf.friction_timeconst, 1.0])
    return floor


def build_course(segments: Sequence[Segment], table: Mapping[str, Surface], seed: int = 0) -> CourseWorld:
    """The world of a course (segments of surfaces in table), its textures drawn from seed."""
    n = len(segments)
    placed = [_placed(table[seg.surface], seg, i, n) for i, seg in enumerate(segments)]
    s = model.spec(placed[0], lay_floor=_lay(placed, seed))
    sim = model._compile(placed[0], 0.0, s)
    gid = lambda name: mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, name)  # noqa: E731
    return CourseWorld(sim, tuple(segments), tuple(placed), np.array([gid(f"seg{i}") for i in range(n)]),
                       np.array([gid(f"tex{i}") for i in range(n)]))


# --- the walk ---------------------------------------------------------------------------------
@dataclass
class Window:
    """What one window of walking told: the agent's own telemetry and the truth for the log."""

    index: int
    t0_s: float
    t1_s: float
    traces: sensors.SensorTraces  # noisy, the window's own rows only
    command: terrain.Commanded  # of the gait walking at the window's end
    individual: str  # who walked (its key, as given)
    speed_m_per_min: float
    stability: float
    steady: bool  # one individual walked all of it, its legs at their lengths throughout
    # the log only (never shown to decide):
    y0_m: float  # along the course (the world y; the robot starts near 0)
    y1_m: float
    segment: int


@dataclass
class Switch:
    t_s: float
    y_m: float  # true position (the log)
    individual: str
    reconfigure_s: float | None  # s the legs took to reach the new lengths (0: the same; None: a switch came first)


@dataclass
class CourseWalk(WalkFigures):
    status: str  # finished | fallen | timeout
    duration_s: float
    distance_m: float
    windows: list[Window] = field(default_factory=list)
    switches: list[Switch] = field(default_factory=list)
    rows: list[dict] = field(default_factory=list)  # the timeline, one per window (window fields + decide's)


Decide = Callable[[Window], "tuple[str | None, dict]"]  # -> (the individual to walk next or None, log)
TruthSwitch = Callable[[float], "str | None"]  # the oracle only: true y -> individual


class CourseBody(SimBody):
    """The runner's body (its tick: the physics steps, the sensor rows) on a course, with the pile
    drag of the segment under each foot set every sample in Python: a single floor's drag is a
    plugin in its model (sim_agent.pile_drag) holding one value, so a course walks tick by tick."""

    def __init__(self, world: CourseWorld, data: mujoco.MjData, rng: np.random.Generator, config: RunConfig):
        super().__init__(world.sim, data, rng, config, with_traces=False)
        self.world = world
        self.drag = max(s.pile_drag for s in world.surfaces)  # > 0: the runner calls pile_drag() every sample
        self.plays = False  # walked tick by tick: the drag is per sample in Python
        self._vel = np.zeros(6)

    def pile_drag(self) -> None:
        """Pile drag on the feet below the surface until the next sample: -pile_drag x the foot's
        horizontal velocity, scaled by its depth up to pile_depth (a small force, never Coulomb)."""
        sim, d = self.sim, self.data
        r = geo.FOOT_RADIUS_MM * MM
        vel, site_xpos, xipos, xfrc = self._vel, d.site_xpos, d.xipos, d.xfrc_applied
        for site, body in zip(sim.foot_sites.tolist(), sim.foot_bodies.tolist()):
            depth = r - site_xpos[site, 2]
            floor = self.world.surfaces[self.world.segment_at(float(site_xpos[site, 1]))]
            drag, pile_depth = floor.pile_drag, floor.pile_depth
            if depth <= 0 or drag <= 0:
                xfrc[body] = 0.0
                continue
            mujoco.mj_objectVelocity(sim.model, d, mujoco.mjtObj.mjOBJ_SITE, site, vel, 0)
            k = drag * min(1.0, depth / pile_depth)
            fx, fy = -vel[3] * k, -vel[4] * k  # the force is horizontal: its z is 0
            rx, ry, rz = (site_xpos[site] - xipos[body]).tolist()
            # r x f with f = (fx, fy, 0), in the float operations np.cross does (bit for bit)
            xfrc[body] = (fx, fy, 0.0, ry * 0.0 - rz * fy, rz * fx - rx * 0.0, rx * fy - ry * fx)


def walk_course(world: CourseWorld, individuals: Mapping[str, Mapping[str, float]], first: str, decide: Decide,
                *, window_s: float = 2.0, seed: int = 0, config: RunConfig = RunConfig(), max_s: float = 600.0,
                truth: TruthSwitch | None = None) -> CourseWalk:
    """Walk the course from its start to its end with individuals[first] first, asking decide() at
    every period boundary about the last window_s or so (module doc), or, for the oracle, truth(y)
    every tick. Deterministic for a seed."""
    sim, m = world.sim, world.sim.model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(seed)
    body = CourseBody(world, d, np.random.default_rng([seed, 1]), config)  # its rng: the sensor noise
    end_y = course_length(world.segments)
    fall_cos = math.cos(math.radians(config.fitness.fall_tilt_deg))
    speed = config.extension_speed_mm_s

    params = dict(individuals[first])
    key = first
    lengths = (params["femur_length"], params["tibia_length"])
    gait = gait_for(params)
    start = legs_ik(gait.start_pose(), *lengths).reshape(N_SERVOS)
    reset(sim, d, gait, start, rng, config)
    mujoco.mj_step(m, d, nstep=int(round(config.settle_s / model.TIMESTEP_S)))
    y_start = float(d.qpos[1])

    max_ticks = int(round(max_s / TICK_S))
    # the rows of each period walked (a block), its start (t, y) and whether it was steady
    block_ticks = int(math.ceil(max(1.0 / gait_for(p).frequency for p in individuals.values()) / TICK_S)) + 2
    body.start_walk(block_ticks)
    blocks: list[tuple[float, float, np.ndarray, bool]] = []
    walk = CourseWalk("timeout", 0.0, 0.0)
    goal = start.copy()
    gait_t0 = 0.0
    pending: str | None = None
    switch_started: Switch | None = None
    blk_t0, blk_y0 = 0.0, y_start
    steady = True  # of the period under way
    gait_key = (key, lengths)
    shown = lengths  # the lengths the gait is computed for (steps of LENGTH_STEP_MM)
    ext = np.array(lengths, dtype=float)  # the extension actuators' goals, mm

    for tick in range(1, max_ticks + 1):
        t = tick * TICK_S
        y_true = float(d.qpos[1])  # along the course (the world's y: the course starts at 0)
        if truth is not None:
            want = truth(y_true)
            if want is not None and want != key and want != pending:
                pending = want
        # the gait switches at its period boundary
        if pending is not None and math.floor((t - gait_t0) * gait.frequency) > math.floor(
                (t - TICK_S - gait_t0) * gait.frequency):
            key, params, pending = pending, dict(individuals[pending]), None
            gait_t0 = t
            switch_started = Switch(t, y_true, key, None)
            walk.switches.append(switch_started)
            steady = False
            blocks.clear()  # a window is of one walker: the next starts here
        target_len = np.array([params["femur_length"], params["tibia_length"]])
        if np.any(ext != target_len):
            ext = ext + np.clip(target_len - ext, -speed * TICK_S, speed * TICK_S)
            steady = False
        elif switch_started is not None:
            switch_started.reconfigure_s = t - switch_started.t_s
            switch_started = None
        now = tuple(float(v) for v in np.where(np.abs(ext - target_len) < 1e-9, target_len,
                                                np.round(ext / LENGTH_STEP_MM) * LENGTH_STEP_MM))
        if now != shown or gait_key != (key, now):
            shown, gait_key = now, (key, now)
            gait = gait_for({**params, "femur_length": now[0], "tibia_length": now[1]})
        try:
            goal_target = legs_ik(gait.foot_targets(t - gait_t0), *shown).reshape(N_SERVOS)
            goal = goal + np.clip(goal_target - goal, -MAX_GOAL_STEP_RAD, MAX_GOAL_STEP_RAD)
        except UnreachableError:
            pass  # an intermediate length out of reach: hold the last goal
        d.ctrl[N_SERVOS:] = np.tile(ext * MM, 4)
        body.advance(t, goal)
        y_now = float(d.qpos[1])
        done = y_now >= end_y
        fallen = body.read().cos_tilt < fall_cos
        period_ends = math.floor((t + TICK_S - gait_t0) * gait.frequency) > math.floor((t - gait_t0) * gait.frequency)
        if period_ends or done or fallen:
            blocks.append((blk_t0, blk_y0, body.raw[: body.i + 1].copy(), steady))
            body.start_walk(block_ticks)  # the next period's rows, from this state
            blk_t0, blk_y0, steady = t, y_now, True
            long_enough = window_s - 0.5 / gait.frequency
            while len(blocks) > 1 and t - blocks[1][0] >= long_enough:
                blocks.pop(0)  # the window: the last whole periods as near window_s as they come
            if t - blocks[0][0] >= long_enough or done or fallen:
                rows = np.concatenate([blocks[0][2]] + [b[2][1:] for b in blocks[1:]])
                traces = sensors.make_traces(rows, body.noise, body.rng)
                w = _window(world, len(walk.windows), blocks[0][0], t, traces, config, gait, key,
                            all(b[3] for b in blocks), blocks[0][1], y_now)
                walk.windows.append(w)
                nxt, log = decide(w) if not (done or fallen) else (None, {})
                walk.rows.append(timeline_row(w) | log)
                if nxt is not None and nxt != key:
                    pending = nxt
                elif nxt == key:
                    pending = None
        if done or fallen:
            walk.status = "finished" if done else FALLEN
            walk.duration_s, walk.distance_m = t, max(0.0, y_now - y_start)
            return walk
    walk.duration_s, walk.distance_m = max_ticks * TICK_S, max(0.0, float(d.qpos[1]) - y_start)
    return walk


def _window(world: CourseWorld, index: int, t0: float, t1: float, tr: sensors.SensorTraces, config: RunConfig,
            gait: Gait, key: str, steady: bool, y0: float, y1: float) -> Window:
    tr = dataclasses.replace(tr, imu_t=tr.imu_t + t0, pose_t=tr.pose_t + t0)
    fit = evaluate_fitness(tr.imu_t, tr.imu_acc, tr.imu_quat, tr.pose_t, tr.pose_pos, config.fitness)
    return Window(index, t0, t1, tr, terrain.commanded(gait), key, float(fit.speed_m_per_min),
                  float(fit.stability), steady, y0, y1, world.segment_at((y0 + y1) / 2))
