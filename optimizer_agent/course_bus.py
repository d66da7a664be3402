"""A course walked by an agent on the bus (the robot, or any agent): the thin Zenoh edge of the
course's decisions (optimizer_agent.course), the same loop the simulated course runs.

The individual walks as a manual gait (cmd/gait, renewed within its watchdog) and the agent's own
telemetry (telemetry/imu, telemetry/pose) is gathered. At every period boundary of the gait
walking, the last window (whole periods as near window_s as they come, since the last switch)
gives its speed and stability (common.fitness) and goes to decide(), which may name the
individual to walk next: its gait is sent there and then, at the period boundary. New leg lengths
go first as cmd/morphology (the agent stands while its actuators drive them: the robot's manual
gait does not change legs) and the walk goes on once telemetry/legs shows every actuator within
LENGTH_TOLERANCE_MM, so a change of legs takes its real duration. The walk ends when the body
(motion capture) is course_m from where it started, at max_s, on stop(), or when the agent stops
walking by itself (a fall, an e-stop, a fault); then cmd/stop. The segments are the log's only:
the operator may mark the boundaries (marked()), never seen by decide().
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np

from common import keys
from common import messages as m
from common import terrain
from common.course import WalkFigures, timeline_row
from common.edge.bus import RemoteError, request
from common.errors import UserError
from common.fitness import FitnessConfig, evaluate_fitness
from common.gait import Gait, gait_for
from common.status import UNAVAILABLE_STATES, WALKING

LENGTH_TOLERANCE_MM = 1.0  # every actuator within this of its target: the legs are there (the robot's own)
LEGS_TIMEOUT_S = 120.0  # a change of legs that takes longer is a fault
WATCHDOG_S = 1.0  # of the manual gait; renewed every third of it
POLL_S = 0.02
SENDER = "course"


class CourseBusError(UserError):
    """The agent refused a command, did not answer, or stopped: one line, what happened."""


class _AgentStopped(Exception):
    """The agent refused a command of the walk under way because it stopped by itself (an e-stop,
    a fault): the walk ends with what was walked, as when its state says so first."""

    def __init__(self, status: str):
        super().__init__(status)
        self.status = status


@dataclass
class Traces:
    """A window's telemetry, as common.terrain and common.fitness read traces (SI units, t from 0)."""

    imu_t: np.ndarray
    imu_acc: np.ndarray
    imu_gyro: np.ndarray
    imu_quat: np.ndarray
    pose_t: np.ndarray
    pose_pos: np.ndarray


@dataclass
class Window:
    """One window: the agent's own telemetry, and the operator's marks for the log."""

    index: int
    t0_s: float
    t1_s: float
    traces: Traces
    command: terrain.Commanded
    individual: str
    speed_m_per_min: float
    stability: float
    steady: bool
    y0_m: float  # the distance walked (motion capture, planar) at the window's start: the log
    y1_m: float
    segment: int  # boundaries the operator marked so far (-1: no marks given): the log


@dataclass
class Switch:
    t_s: float
    y_m: float
    individual: str
    reconfigure_s: float | None


@dataclass
class BusWalk(WalkFigures):
    status: str  # finished | stopped | timeout | the agent's state when it stopped by itself
    duration_s: float
    distance_m: float
    windows: list[Window] = field(default_factory=list)
    switches: list[Switch] = field(default_factory=list)
    rows: list[dict] = field(default_factory=list)
    marks: list[tuple[float, float]] = field(default_factory=list)  # (t_s, distance m) of each mark


class _Telemetry:
    """The agent's imu, pose, legs and state, gathered from the bus (wall time of arrival)."""

    def __init__(self, session, agent_id: str):
        self.lock = threading.Lock()
        self.imu: list[tuple] = []
        self.pose: list[tuple] = []
        self.lengths: list[float] | None = None
        self.state: tuple[str, str] | None = None
        self._subs = [session.declare_subscriber(keys.telemetry(agent_id, "imu"), self._on_imu),
                      session.declare_subscriber(keys.telemetry(agent_id, "pose"), self._on_pose),
                      session.declare_subscriber(keys.telemetry(agent_id, "legs"), self._on_legs),
                      session.declare_subscriber(keys.state(agent_id), self._on_state)]

    def _decode(self, kind, sample):
        try:
            return m.decode(kind, sample.payload, sample.encoding)
        except m.MessageError:
            return None  # counted nowhere: a bad sample says nothing about the floor

    def _on_imu(self, sample) -> None:
        x = self._decode(m.ImuTelemetry, sample)
        if x is not None:
            with self.lock:
                self.imu.append((x.t, x.acceleration, x.rate_of_turn, x.quaternion))

    def _on_pose(self, sample) -> None:
        x = self._decode(m.PoseTelemetry, sample)
        if x is not None and x.valid:
            with self.lock:
                self.pose.append((x.t, x.position))

    def _on_legs(self, sample) -> None:
        x = self._decode(m.LegTelemetry, sample)
        if x is not None:
            with self.lock:
                self.lengths = list(x.lengths)

    def _on_state(self, sample) -> None:
        x = self._decode(m.AgentState, sample)
        if x is not None:
            with self.lock:
                self.state = (x.state, x.detail)

    def take(self, t0: float, t1: float) -> Traces:
        """The samples of [t0, t1) (wall s), t from t0; those before t0 are dropped."""
        with self.lock:
            self.imu = [s for s in self.imu if s[0] >= t0]
            self.pose = [s for s in self.pose if s[0] >= t0]
            imu = [s for s in self.imu if s[0] < t1]
            pose = [s for s in self.pose if s[0] < t1]
        return Traces(np.array([s[0] - t0 for s in imu]), np.array([s[1] for s in imu]).reshape(-1, 3),
                      np.array([s[2] for s in imu]).reshape(-1, 3), np.array([s[3] for s in imu]).reshape(-1, 4),
                      np.array([s[0] - t0 for s in pose]), np.array([s[1] for s in pose]).reshape(-1, 3))

    def position(self) -> np.ndarray | None:
        with self.lock:
            return np.array(self.pose[-1][1]) if self.pose else None

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def legs_at(lengths: list[float] | None, femur: float, tibia: float) -> bool:
    """Every actuator (FL_femur, FL_tibia, FR_femur, ...) within LENGTH_TOLERANCE_MM of (femur, tibia)."""
    if lengths is None:
        return False
    want = np.tile([femur, tibia], 4)
    return bool(np.all(np.abs(np.asarray(lengths) - want) <= LENGTH_TOLERANCE_MM))


def walk_course_on(session, agent_id: str, individuals: Mapping[str, Mapping[str, float]], first: str,
                   decide: Callable[[Window], "tuple[str | None, dict]"], *, course_m: float, window_s: float = 2.0,
                   max_s: float = 600.0, stop: Callable[[], bool] = lambda: False,
                   marked: Callable[[], int] = lambda: -1, timeout_s: float = 5.0,
                   fitness: FitnessConfig = FitnessConfig()) -> BusWalk:
    """Walk the course on the agent with individuals[first] first, asking decide() every window_s
    (module doc). marked(): how many boundaries the operator has marked so far (-1: none given)."""
    tel = _Telemetry(session, agent_id)
    walk = BusWalk("timeout", 0.0, 0.0)
    started = False  # the first gait taken: from then on a refusal in a safety state ends the walk

    def command(name: str, message) -> None:
        try:
            reply = request(session, keys.command(agent_id, name), message, m.CommandReply, timeout_s)
        except (TimeoutError, RemoteError, m.MessageError) as e:
            raise CourseBusError(f"agent {agent_id} did not take {name}: {e}") from None
        if not reply.ok and started and reply.state in UNAVAILABLE_STATES:
            raise _AgentStopped(reply.state + (f" ({reply.error})" if reply.error else ""))
        if not reply.ok:
            raise CourseBusError(f"agent {agent_id} refused {name}: {reply.error} (state {reply.state or '?'})")

    def legs(params: Mapping[str, float]) -> float:
        """Drive the legs to the individual's lengths (standing) if they are not there; the s it took."""
        t0 = time.monotonic()
        f, t = params["femur_length"], params["tibia_length"]
        deadline = t0 + timeout_s
        while tel.lengths is None:  # the agent's legs telemetry (10 Hz) says where they are
            if time.monotonic() > deadline:
                raise CourseBusError(f"agent {agent_id} sent no telemetry/legs within {timeout_s:g} s")
            time.sleep(POLL_S)
        if legs_at(tel.lengths, f, t):
            return 0.0
        command("morphology", m.MorphologyCommand(sender=SENDER, femur_length=f, tibia_length=t))
        while not legs_at(tel.lengths, f, t):
            if time.monotonic() - t0 > LEGS_TIMEOUT_S or stop():
                raise CourseBusError(f"agent {agent_id}'s legs did not reach {f:g}/{t:g} mm within "
                                     f"{LEGS_TIMEOUT_S:g} s" if not stop() else "stopped while the legs changed")
            time.sleep(POLL_S)
        return time.monotonic() - t0

    def send_gait(params: Mapping[str, float]) -> None:
        command("gait", m.GaitCommand(sender=SENDER, parameters=dict(params), watchdog_s=WATCHDOG_S))

    try:
        key = first
        params = dict(individuals[key])
        deadline = time.monotonic() + timeout_s
        while tel.position() is None:  # before anything moves: the distance walked is motion capture's
            if time.monotonic() > deadline:
                raise CourseBusError(f"agent {agent_id} sent no telemetry/pose within {timeout_s:g} s (motion "
                                     "capture is needed to walk a course); nothing moved")
            time.sleep(POLL_S)
        legs(params)
        gait: Gait = gait_for(params)
        p0 = tel.position()  # distances are from where the walk starts
        send_gait(params)
        started = True
        start_wall = time.time()
        t_mono0 = time.monotonic()
        gait_t0 = t_last = renewed = 0.0  # walk time the gait was sent, last looked, renewed
        y = 0.0
        blocks: list[tuple[float, float, bool]] = []  # (t, y, steady) where each period since the switch began
        blk = (0.0, 0.0, True)
        seen_walking = False
        while True:
            time.sleep(POLL_S)
            t = time.monotonic() - t_mono0
            pos = tel.position()
            y = float(np.hypot(*(pos - p0)[:2])) if pos is not None else y
            with tel.lock:
                state = tel.state
            if state is not None and state[0] == WALKING:
                seen_walking = True
            elif seen_walking and state is not None:
                walk.status = state[0] + (f" ({state[1]})" if state[1] else "")  # it stopped by itself
                break
            if y >= course_m:
                walk.status = "finished"
                break
            if t >= max_s or stop():
                walk.status = "timeout" if t >= max_s else "stopped"
                break
            if t - renewed >= WATCHDOG_S / 3.0:
                send_gait(params)
                renewed = t
            if math.floor((t - gait_t0) * gait.frequency) <= math.floor((t_last - gait_t0) * gait.frequency):
                t_last = t
                continue
            t_last = t  # a period boundary of the gait walking: a window ends, and a switch comes here
            blocks.append(blk)
            blk = (t, y, True)
            long_enough = window_s - 0.5 / gait.frequency
            while len(blocks) > 1 and t - blocks[1][0] >= long_enough:
                blocks.pop(0)  # the window: the last whole periods as near window_s as they come
            if t - blocks[0][0] < long_enough:
                continue
            w0, y0 = blocks[0][0], blocks[0][1]
            tr = tel.take(start_wall + w0, start_wall + t)
            ok = len(tr.pose_t) >= 2 and len(tr.imu_t) >= 2
            fit = evaluate_fitness(tr.imu_t, tr.imu_acc, tr.imu_quat, tr.pose_t, tr.pose_pos, fitness) if ok else None
            w = Window(len(walk.windows), w0, t, tr, terrain.commanded(gait), key,
                       float(fit.speed_m_per_min) if fit else 0.0, float(fit.stability) if fit else 0.0,
                       all(b[2] for b in blocks) and ok, y0, y, marked())
            walk.windows.append(w)
            nxt, log = decide(w)
            walk.rows.append(timeline_row(w) | log)
            if nxt is not None and nxt != key:
                key, params = nxt, dict(individuals[nxt])
                switch = Switch(t, y, key, None)
                walk.switches.append(switch)
                switch.reconfigure_s = legs(params)  # standing, if the legs change
                seen_walking = False
                gait = gait_for(params)
                send_gait(params)
                gait_t0 = renewed = t_last = time.monotonic() - t_mono0
                blocks = []
                blk = (gait_t0, y, switch.reconfigure_s == 0.0)
    except _AgentStopped as e:  # a refused renewal or switch told it before its state did
        walk.status = e.status
    finally:
        try:
            command("stop", m.SimpleCommand(sender=SENDER, reason=f"course: {walk.status}"))
        except (CourseBusError, _AgentStopped):
            pass  # the agent is gone or already stopped: its watchdog stops any walk anyway
        tel.close()
    walk.duration_s, walk.distance_m = time.monotonic() - t_mono0, y
    return walk
