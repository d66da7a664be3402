"""The viewer's core: decoded bus messages in, rerun log calls out. No zenoh here.

`ViewerCore.handle(key, payload, encoding)` routes one bus sample by its key (common.keys), decodes
it with common.messages.decode and turns it into rerun data on entity paths that mirror the keys:

    /agents/<agent_id>/joints/<joint>/{position,goal,current,temperature}     Scalars
    /agents/<agent_id>/imu/{orientation,euler,rate_of_turn,acceleration}      Scalars (4/3 wide)
    /agents/<agent_id>/pose/position                                         Scalars (3 wide)
    /agents/<agent_id>/legs/<actuator>/{length,status}                       Scalars
    /agents/<agent_id>/legs/<leg>/power                                      Scalars (W, common.energy.leg_power_w)
    /agents/<agent_id>/health/{max_temperature,voltage,counters/<name>}      Scalars
    /agents/<agent_id>/health/faults                                         TextLog (on change)
    /agents/<agent_id>/state                                                 TextLog (on change)
    /agents/<agent_id>/events                                                TextLog (appear/leave, eval phases, results)
    /agents/<agent_id>/alive                                                 Scalars 1/0 (liveliness)
    /agents/<agent_id>/robot                                                 Transform3D (mocap pose, else AHRS)
    /agents/<agent_id>/robot/{chassis,legs,feet,foot_targets,foot_paths}     Boxes3D, LineStrips3D, Points3D
    /runs/<run_id>/status, /runs/<run_id>/events                             TextLog
    /runs/<run_id>/hypervolume, /runs/<run_id>/generation                    Scalars
    /runs/<run_id>/evaluations/{speed,stability,cost_of_transport}           Scalars (CoT if measured)
    /runs/<run_id>/evaluations                                               Points2D (every evaluation so far)
    /runs/<run_id>/front                                                     Points2D per generation
    /runs/<run_id>/foot_paths/<individual_id>/{commanded,measured}           LineStrips3D (from a result)
    /viewer/{received,logged,dropped,bad,decimated}, /viewer/events          the viewer's own counters

Timelines: `wall` (sender's timestamp), `eval_time` (seconds since the agent's current evaluation
started, on agent data while one runs, assigned by timestamp), `agent_time` (the telemetry's own `t`:
simulated walk time for a simulation agent), `eval_index` and `generation` (on run data).

The 2-D front view plots x = speed (m/min), y = -stability (2-D views point y down, so better
individuals are up and to the right); labels carry the raw values.

High-rate signals are batched: rows accumulate per entity and go out with `send_columns` on
`flush()` (a rerun call costs ~100 us, a row in a batch ~1 us), so the core sustains tens of
thousands of messages per second. Low-rate events are logged at once.
"""

from __future__ import annotations

import logging
import math
import time
from collections import defaultdict
from typing import Callable

import numpy as np

from common import energy
from common import geometry as geo
from common import keys
from common import messages as m
from common.status import (COOLDOWN, ESTOPPED, FAULT, IDLE, MEASURED_STATUSES, OK, RUN_ABORTED, RUN_PAUSED,
                           RUN_WAITING)

from . import robot3d

log = logging.getLogger("dyret.viewer")

JOINT_SIGNALS = ("position", "goal", "current", "temperature")
NO_PWM = [math.nan] * 12  # joint telemetry without the duty: its power is the bound at full duty
HIGH_RATE_STREAMS = frozenset({"joints", "imu", "pose"})
POSE_FRESH_S = 1.0  # use the AHRS for the body pose only if no valid mocap pose this recent
_ROUTED = frozenset({"telemetry", "state", "eval", "status", "evaluations", "front"})  # keys.parse topics shown
_STATE_LEVEL = {FAULT: "ERROR", ESTOPPED: "ERROR", COOLDOWN: "WARN"}
_TELEMETRY_TYPES = {
    "joints": m.JointTelemetry,
    "imu": m.ImuTelemetry,
    "pose": m.PoseTelemetry,
    "legs": m.LegTelemetry,
    "health": m.HealthTelemetry,
}


class _Index:
    """Times of a batch -> rerun index columns: sender timestamps, seconds into the evaluation
    (if in one), and the agent's own clock (`t` of the telemetry: simulated walk time for a
    simulation agent, which runs faster than the wall clock)."""

    __slots__ = ("wall", "eval_t", "agent_t", "_columns")

    def __init__(self, wall: np.ndarray, eval_t: np.ndarray | None, agent_t: np.ndarray):
        self.wall, self.eval_t, self.agent_t = wall, eval_t, agent_t
        self._columns = None

    def subset(self, sel) -> "_Index":
        return _Index(self.wall[sel], None if self.eval_t is None else self.eval_t[sel], self.agent_t[sel])

    def __iter__(self):  # rerun TimeColumns, built once per batch and reused for every entity
        if self._columns is None:
            import rerun as rr

            cols = [rr.TimeColumn("wall", timestamp=self.wall),
                    rr.TimeColumn("agent_time", duration=self.agent_t)]
            if self.eval_t is not None:
                cols.append(rr.TimeColumn("eval_time", duration=self.eval_t))
            self._columns = cols
        return iter(self._columns)

    def arrow(self) -> tuple[list, list[str]]:
        """The same timelines as Arrow arrays (ns), for a multi-entity record batch."""
        import pyarrow as pa

        arrays = [pa.array(np.round(self.wall * 1e9).astype(np.int64), type=pa.timestamp("ns")),
                  pa.array(np.round(self.agent_t * 1e9).astype(np.int64), type=pa.duration("ns"))]
        names = ["wall", "agent_time"]
        if self.eval_t is not None:
            arrays.append(pa.array(np.round(self.eval_t * 1e9).astype(np.int64), type=pa.duration("ns")))
            names.append("eval_time")
        return arrays, names


_SCALARS_META = {b"rerun:archetype": b"rerun.archetypes.Scalars", b"rerun:component": b"Scalars:scalars",
                 b"rerun:kind": b"data", b"rerun:component_type": b"rerun.components.Scalar"}


def send_scalars(rec, idx: _Index, series: list[tuple[str, np.ndarray]]) -> None:
    """Scalars of many entities sharing one index in ONE rerun call (a record batch with one
    column per entity; rerun splits it into one chunk per entity). values: (n,) or (n, k)."""
    import pyarrow as pa

    arrays, names = idx.arrow()
    fields = [pa.field(n, a.type) for n, a in zip(names, arrays)]
    for entity, values in series:
        v = np.asarray(values, dtype=np.float64)
        n = v.shape[0]
        k = 1 if v.ndim == 1 else v.shape[1]
        offsets = pa.array(np.arange(0, (n + 1) * k, k, dtype=np.int32))
        arrays.append(pa.ListArray.from_arrays(offsets, pa.array(v.reshape(-1))))
        fields.append(pa.field(f"{entity}:Scalars:scalars", pa.list_(pa.float64()),
                               metadata={**_SCALARS_META, b"rerun:entity_path": entity.encode()}))
    rec.send_record_batch(pa.RecordBatch.from_arrays(arrays, schema=pa.schema(fields)), index=names)


class _Pending:
    """Rows waiting for one send_columns call: times and values."""

    __slots__ = ("wall", "t", "rows", "agent")

    def __init__(self, agent):
        self.wall: list[float] = []
        self.t: list[float] = []
        self.rows: list = []
        self.agent = agent


class _Agent:
    def __init__(self, agent_id: str):
        self.agent_id = agent_id
        self.base = f"/agents/{agent_id}"
        self.static_logged = False
        self.state: tuple | None = None
        self.faults: tuple | None = None
        self.eval_id: str | None = None  # the evaluation running now, if any
        self.eval_phase: str | None = None
        # eval_id -> [start, end or None] (sender wall clock) of the last few evaluations: rows get
        # their eval_time from these at flush, by timestamp, because zenoh delivers samples of
        # different keys on different threads (a state change may arrive after the first samples).
        self.evals: dict[str, list] = {}
        self.robot = f"{self.base}/robot"
        self.extensions: list[float] = [0.0] * 8  # femur x4 then tibia x4 (mm), from LegTelemetry
        self.standing_height = robot3d.standing_height_m(0.0, 0.0)
        self.last_pose_stamp = -1e18
        self.decimation: dict[str, int] = defaultdict(int)
        self.kept_t: dict[str, float] = {}  # stream -> agent time of the last sample kept (rate_hz)
        self.alive: bool | None = None
        self.info: m.AgentInfo | None = None


    def set_extensions(self, femur, tibia) -> None:
        self.extensions = [float(v) for v in femur] + [float(v) for v in tibia]
        self.standing_height = robot3d.standing_height_m(sum(femur) / 4, sum(tibia) / 4)

    def begin_eval(self, eval_id: str, start: float) -> None:
        iv = self.evals.get(eval_id)
        if iv is None:
            for other_id, other in self.evals.items():
                if other[1] is None and other_id != eval_id:
                    other[1] = start
            self.evals[eval_id] = [start, None]
            while len(self.evals) > 8:
                self.evals.pop(next(iter(self.evals)))
        elif start < iv[0]:
            iv[0] = start
        if self.eval_id != eval_id:
            self.eval_id, self.eval_phase = eval_id, None

    def end_eval(self, eval_id: str | None, stamp: float) -> None:
        iv = self.evals.get(eval_id) if eval_id else None
        if iv is not None and iv[1] is None:
            iv[1] = max(iv[0], stamp)
        if self.eval_id == eval_id:
            self.eval_id = self.eval_phase = None

    def eval_time_at(self, wall: float) -> float | None:
        for start, end in reversed(list(self.evals.values())):
            if start <= wall and (end is None or wall <= end):
                return wall - start
        return None

    def eval_times(self, walls: np.ndarray):
        """(mask of rows inside an evaluation, seconds since its start) for sender timestamps."""
        mask = np.zeros(len(walls), dtype=bool)
        et = np.zeros(len(walls))
        for start, end in self.evals.values():
            inside = (walls >= start) & (walls <= (np.inf if end is None else end)) & ~mask
            et[inside] = walls[inside] - start
            mask |= inside
        return mask, et


class _Run:
    def __init__(self, run_id: str):
        self.run_id = run_id
        self.base = f"/runs/{run_id}"
        self.state: tuple | None = None
        self.last_hv: tuple | None = None
        self.eval_index = 0
        self.generation = 0
        self.points: list[tuple[float, float]] = []
        self.labels: list[str] = []


class ViewerCore:
    """Turns bus messages into rerun data on one RecordingStream. Not thread-safe: one caller."""

    def __init__(self, recording, *, decimate: int = 1, rate_hz: float | None = None,
                 on_message: Callable[[str, m.Message], None] | None = None):
        import rerun as rr

        self.rr = rr
        self.rec = recording
        self.decimate = max(1, int(decimate))
        # rate_hz: at most this many high-rate samples per second of the agent's own time (its
        # telemetry `t`: walk time); 0 none, None every one (then `decimate` alone thins them)
        self.min_gap_s = None if rate_hz is None else (math.inf if rate_hz <= 0 else 1.0 / rate_hz)
        self.on_message = on_message  # hook after a message is handled (benchmarks, tests)
        self.agents: dict[str, _Agent] = {}
        self.runs: dict[str, _Run] = {}
        self.counts: dict[str, int] = defaultdict(int)  # received, logged, bad, unknown, decimated
        self.bad_by_key: dict[str, int] = defaultdict(int)
        self.dropped = 0  # set by the edge (queue overflow)
        self._pending: dict[tuple, _Pending] = {}
        self._emitters: dict[tuple, Callable] = {}
        self.layout_changed = False  # a new agent or run appeared since the last blueprint
        self._bad_log_at = 0.0
        self._routes: dict[str, tuple] = {}
        self.rows_sent = 0  # batched rows sent to rerun (written by whoever emits)

    # --- entry points ---------------------------------------------------------------------
    def handle(self, key: str, payload, encoding: str | None = None) -> bool:
        """Route and log one bus sample. Returns False (and counts it) if it was bad or unknown."""
        self.counts["received"] += 1
        route = self._routes.get(key)
        if route is None:
            route = self._route(key)
            if len(self._routes) > 20_000:
                self._routes.clear()
            self._routes[key] = route
        kind, ident, extra = route
        if kind == "bad":
            return self._bad(key, extra)
        try:
            if kind == "telemetry":
                return self._telemetry(ident, extra, key, payload, encoding)
            if kind == "state":
                msg = m.decode(m.AgentState, payload, encoding)
                self._state(self._agent(ident), msg)
                return self._done(key, msg)
            if kind == "eval":
                return self._eval_update(ident, extra, key, payload, encoding)
            if kind == "status":
                msg = m.decode(m.RunStatus, payload, encoding)
                self._run_status(self._run(ident), msg)
            elif kind == "evaluations":
                msg = m.decode(m.RunEvaluation, payload, encoding)
                self._run_evaluation(self._run(ident), msg)
            elif kind == "front":
                msg = m.decode(m.RunFront, payload, encoding)
                self._run_front(self._run(ident), msg)
            else:
                return self._unknown(key)
            return self._done(key, msg)
        except m.MessageError as e:
            return self._bad(key, str(e))
        except Exception as e:  # noqa: BLE001 - a bad message must never stop the viewer
            log.exception("viewer: error handling %s", key)
            return self._bad(key, f"{type(e).__name__}: {e}")

    @staticmethod
    def _route(key: str) -> tuple:
        """(kind, agent or run id, stream or eval id) of a key, ("unknown", ...) if not one the
        viewer shows (common.keys.parse takes it apart)."""
        try:
            parsed = keys.parse(key)
        except keys.BadKeyId as e:  # ours, with an id that is not a slug: a bad message
            return ("bad", None, str(e))
        except ValueError:
            return ("unknown", None, None)
        if parsed.topic in _ROUTED:
            return parsed
        return ("unknown", None, None)

    def agent_liveliness(self, agent_id: str, alive: bool, stamp: float | None = None) -> None:
        """An agent's liveliness token appeared (alive) or went away."""
        try:
            keys.check_slug(agent_id, "agent id")
        except ValueError:
            self.counts["bad"] += 1
            return
        a = self._agent(agent_id)
        if a.alive == alive:
            return
        a.alive = alive
        stamp = time.time() if stamp is None else stamp
        self._ensure_static(a)
        self._log_now(f"{a.base}/alive", self.rr.Scalars(1.0 if alive else 0.0), wall=stamp)
        text = f"{agent_id} {'joined the bus' if alive else 'left the bus'}"
        self._log_now(f"{a.base}/events", self.rr.TextLog(text, level="INFO" if alive else "WARN"), wall=stamp)
        if not alive:
            a.end_eval(a.eval_id, stamp)

    def agent_info(self, info: m.AgentInfo) -> None:
        a = self._agent(info.agent_id)
        a.info = info
        text = (f"{info.agent_id}: {info.kind}, surface {info.surface or '-'}, parameter space "
                f"{info.parameter_space}, software {info.software_version or '?'}")
        self._log_now(f"{a.base}/events", self.rr.TextLog(text, level="INFO"), wall=info.stamp)

    def flush(self) -> None:
        """Send every pending batch (one send_columns per entity and timeline set)."""
        self.emit_batches(self.take_batches())

    def take_batches(self) -> list:
        """The pending rows as ready-to-send batches, and a fresh pending set.

        Split from emit_batches so an edge can send them on another thread: the evaluation
        timeline is resolved here, against the agents' state, by the thread that owns it.
        """
        pending, self._pending = self._pending, {}
        out = []
        for gkey, p in pending.items():
            if not p.rows:
                continue
            walls = np.asarray(p.wall, dtype=float)
            ts = np.asarray(p.t, dtype=float)
            emit = self._emitters[gkey]
            if p.agent is not None and p.agent.evals:
                mask, et = p.agent.eval_times(walls)
                if mask.all():
                    out.append((emit, _Index(walls, et, ts), p.rows, gkey))
                elif mask.any():
                    inside, outside = np.flatnonzero(mask), np.flatnonzero(~mask)
                    out.append((emit, _Index(walls[inside], et[inside], ts[inside]), [p.rows[i] for i in inside], gkey))
                    out.append((emit, _Index(walls[outside], None, ts[outside]), [p.rows[i] for i in outside], gkey))
                else:
                    out.append((emit, _Index(walls, None, ts), p.rows, gkey))
            else:
                out.append((emit, _Index(walls, None, ts), p.rows, gkey))
        return out

    def emit_batches(self, batches) -> int:
        """Send batches from take_batches to rerun; returns the rows sent."""
        sent = 0
        for emit, idx, rows, gkey in batches:
            try:
                emit(idx, rows)
                sent += len(rows)
            except Exception:  # noqa: BLE001 - keep going with the other entities
                log.exception("viewer: cannot send %s", gkey)
        self.rows_sent += sent
        return sent

    def log_stats(self, wall: float | None = None) -> None:
        """Log the viewer's own counters under /viewer."""
        wall = time.time() if wall is None else wall
        for name in ("received", "logged", "bad", "decimated"):
            self._log_now(f"/viewer/{name}", self.rr.Scalars(float(self.counts[name])), wall=wall)
        self._log_now("/viewer/dropped", self.rr.Scalars(float(self.dropped)), wall=wall)

    def log_event(self, text: str, level: str = "INFO") -> None:
        self._log_now("/viewer/events", self.rr.TextLog(text, level=level), wall=time.time())

    def summary(self) -> dict:
        return {
            "received": self.counts["received"],
            "logged": self.counts["logged"],
            "bad": self.counts["bad"],
            "unknown": self.counts["unknown"],
            "decimated": self.counts["decimated"],
            "dropped": self.dropped,
            "agents": sorted(self.agents),
            "runs": sorted(self.runs),
        }

    # --- bookkeeping ----------------------------------------------------------------------
    def _agent(self, agent_id: str) -> _Agent:
        return self._entry(self.agents, agent_id, _Agent, "agent id")

    def _run(self, run_id: str) -> _Run:
        return self._entry(self.runs, run_id, _Run, "run id")

    def _entry(self, table: dict, ident: str, cls, what: str):
        """The agent or run `ident`, created (and the layout marked changed) on first sight."""
        entry = table.get(ident)
        if entry is None:
            try:
                keys.check_slug(ident, what)
            except ValueError as e:
                raise m.MessageError(str(e)) from None
            entry = table[ident] = cls(ident)
            self.layout_changed = True
        return entry

    def _done(self, key: str, msg: m.Message) -> bool:
        self.counts["logged"] += 1
        if self.on_message is not None:
            self.on_message(key, msg)
        return True

    def _unknown(self, key: str) -> bool:
        self.counts["unknown"] += 1
        return False

    def _bad(self, key: str, reason: str) -> bool:
        self.counts["bad"] += 1
        self.bad_by_key[key] += 1
        now = time.monotonic()
        if now - self._bad_log_at > 5.0:  # rate-limited: a flood of bad samples must not flood the log
            self._bad_log_at = now
            log.warning("viewer: skipped a malformed message on %s (%d so far): %s",
                        key, self.counts["bad"], reason)
        return False

    def _log_now(self, entity: str, archetype, *, wall: float, static: bool = False, **times) -> None:
        rec = self.rec
        if not static:
            rec.reset_time()
            rec.set_time("wall", timestamp=wall)
            for name, value in times.items():
                if name == "eval_time":
                    rec.set_time(name, duration=value)
                else:
                    rec.set_time(name, sequence=int(value))
        rec.log(entity, archetype, static=static)

    def _queue(self, kind: str, entity, a: _Agent | None, wall: float, t: float, row) -> None:
        gkey = (kind, entity)
        p = self._pending.get(gkey)
        if p is None:
            p = self._pending[gkey] = _Pending(a)
            if gkey not in self._emitters:
                self._emitters[gkey] = getattr(self, f"_emit_{kind}")(entity)
        p.wall.append(wall)
        p.t.append(t)
        p.rows.append(row)

    # emitters: (index columns, rows) -> send_columns; the per-row work is vectorised here
    def _emit_scalars(self, entity: str):
        rr, rec = self.rr, self.rec

        def emit(idx, rows):
            rec.send_columns(entity, indexes=idx, columns=rr.Scalars.columns(scalars=np.asarray(rows, dtype=float)))
        return emit

    def _emit_split(self, entities: tuple[str, ...]):
        """Rows of N values -> N scalar entities (one per actuator)."""
        rr, rec = self.rr, self.rec

        def emit(idx, rows):
            arr = np.asarray(rows, dtype=float)
            send_scalars(rec, idx, [(entity, arr[:, j]) for j, entity in enumerate(entities)])
        return emit

    def _emit_transform(self, entity: str):
        rr, rec = self.rr, self.rec

        def emit(idx, rows):
            arr = np.asarray(rows, dtype=float)
            rec.send_columns(entity, indexes=idx, columns=rr.Transform3D.columns(
                translation=arr[:, :3], quaternion=arr[:, 3:7]))
        return emit

    def _emit_imu(self, base: str):
        """Rows (q w-first 4, rate 3, acc 3) -> orientation (xyzw), euler (deg), rate, acceleration."""
        rr, rec = self.rr, self.rec

        def emit(idx, rows):
            arr = np.asarray(rows, dtype=float)  # (n, 10)
            q = arr[:, 0:4]
            xyzw = q[:, [1, 2, 3, 0]]
            send_scalars(rec, idx, [(f"{base}/imu/orientation", xyzw),
                                    (f"{base}/imu/euler", robot3d.euler_deg_batch(q)),
                                    (f"{base}/imu/rate_of_turn", arr[:, 4:7]),
                                    (f"{base}/imu/acceleration", arr[:, 7:10])])
        return emit

    def _emit_pose(self, base: str):
        """Rows (position 3, q w-first 4, valid) -> pose/position and, if valid, the body transform."""
        rr, rec = self.rr, self.rec

        def emit(idx, rows):
            arr = np.asarray(rows, dtype=float)  # (n, 8)
            rec.send_columns(f"{base}/pose/position", indexes=idx, columns=rr.Scalars.columns(scalars=arr[:, 0:3]))
            valid = arr[:, 7] > 0.5
            if valid.any():
                sel = np.flatnonzero(valid)
                vidx = idx.subset(sel) if not valid.all() else idx
                rec.send_columns(f"{base}/robot", indexes=vidx, columns=rr.Transform3D.columns(
                    translation=arr[sel, 0:3], quaternion=arr[sel][:, [4, 5, 6, 3]]))
        return emit

    def _emit_joints(self, base: str):
        """Rows (position 12, goal 12, current 12, temperature 12, femur ext 4, tibia ext 4,
        voltage 12, pwm 12 (NaN: not sent)) -> one scalar entity per joint and signal, each leg's power, plus the legs drawn
        by forward kinematics."""
        rr, rec = self.rr, self.rec
        entities = {sig: [f"{base}/joints/{j}/{sig}" for j in geo.JOINT_NAMES] for sig in JOINT_SIGNALS}
        power_entities = [f"{base}/legs/{leg}/power" for leg in geo.LEGS]

        def emit(idx, rows):
            arr = np.asarray(rows, dtype=float)  # (n, 80)
            n = len(arr)
            series = [(entity, arr[:, 12 * k + j]) for k, sig in enumerate(JOINT_SIGNALS)
                      for j, entity in enumerate(entities[sig])]
            # a missing (NaN) current never gets here: the decoder refuses its message, so no power for it
            power = energy.leg_power_w(arr[:, 56:68], arr[:, 24:36], arr[:, 68:80])  # (n, 4)
            series += [(entity, power[:, leg]) for leg, entity in enumerate(power_entities)]
            send_scalars(rec, idx, series)
            fe, ti = arr[:, 48:52], arr[:, 52:56]
            legs = robot3d.leg_polylines_batch_m(arr[:, 0:12], fe, ti)  # (n, 4, 4, 3)
            targets = robot3d.leg_polylines_batch_m(arr[:, 12:24], fe, ti)[:, :, 3, :]
            rec.send_columns(f"{base}/robot/legs", indexes=idx,
                             columns=rr.LineStrips3D.columns(strips=list(legs.reshape(n * 4, 4, 3))).partition([4] * n))
            rec.send_columns(f"{base}/robot/feet", indexes=idx,
                             columns=rr.Points3D.columns(positions=legs[:, :, 3, :].reshape(n * 4, 3)).partition([4] * n))
            rec.send_columns(f"{base}/robot/foot_targets", indexes=idx,
                             columns=rr.Points3D.columns(positions=targets.reshape(n * 4, 3)).partition([4] * n))
        return emit

    def _ensure_static(self, a: _Agent) -> None:
        if a.static_logged:
            return
        a.static_logged = True
        rr = self.rr
        rec = self.rec
        rec.log(a.base, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        half = np.array(geo.CHASSIS_SIZE_MM) / 2000.0
        rec.log(f"{a.base}/robot/chassis", rr.Boxes3D(half_sizes=[half], colors=[(90, 110, 140)]), static=True)
        rec.log(f"{a.base}/robot/legs", rr.LineStrips3D.from_fields(radii=0.008, colors=(230, 160, 40)), static=True)
        rec.log(f"{a.base}/robot/feet", rr.Points3D.from_fields(radii=0.014, colors=(40, 40, 40)), static=True)
        rec.log(f"{a.base}/robot/foot_targets", rr.Points3D.from_fields(radii=0.01, colors=(60, 200, 90)), static=True)
        rec.log(f"{a.base}/imu/orientation", rr.SeriesLines(names=["x", "y", "z", "w"]), static=True)
        rec.log(f"{a.base}/imu/euler", rr.SeriesLines(names=["roll", "pitch", "yaw"]), static=True)
        rec.log(f"{a.base}/imu/rate_of_turn", rr.SeriesLines(names=["x", "y", "z"]), static=True)
        rec.log(f"{a.base}/imu/acceleration", rr.SeriesLines(names=["x", "y", "z"]), static=True)
        rec.log(f"{a.base}/pose/position", rr.SeriesLines(names=["x", "y", "z"]), static=True)

    def _decimated(self, a: _Agent, stream: str, msg) -> bool:
        if stream not in HIGH_RATE_STREAMS:
            return False
        if self.min_gap_s is not None:
            t, last = msg.t, a.kept_t.get(stream)
            # 1 us of slack: samples exactly 1/rate apart stay despite float steps
            if self.min_gap_s == math.inf or (last is not None and 0.0 <= t - last < self.min_gap_s - 1e-6):
                self.counts["decimated"] += 1
                return True
            a.kept_t[stream] = t  # kept (an earlier t: a new walk, kept at once)
        if self.decimate <= 1:
            return False
        n = a.decimation[stream]
        a.decimation[stream] = n + 1
        if n % self.decimate:
            self.counts["decimated"] += 1
            return True
        return False

    # --- agents ---------------------------------------------------------------------------
    def _telemetry(self, agent_id: str, stream: str, key: str, payload, encoding) -> bool:
        mtype = _TELEMETRY_TYPES.get(stream)
        if mtype is None:
            return self._unknown(key)
        msg = m.decode(mtype, payload, encoding)
        a = self._agent(agent_id)
        if self._decimated(a, stream, msg):
            return True
        self._ensure_static(a)
        getattr(self, f"_{stream}")(a, msg)
        return self._done(key, msg)

    def _joints(self, a: _Agent, msg: m.JointTelemetry) -> None:
        self._queue("joints", a.base, a, msg.stamp, msg.t,
                    msg.position + msg.goal + msg.current + msg.temperature + a.extensions + msg.voltage
                    + (msg.pwm or NO_PWM))

    def _imu(self, a: _Agent, msg: m.ImuTelemetry) -> None:
        w = msg.stamp
        q = msg.quaternion
        self._queue("imu", a.base, a, w, msg.t, q + msg.rate_of_turn + msg.acceleration)
        if w - a.last_pose_stamp > POSE_FRESH_S:  # no motion capture: draw the AHRS orientation
            self._queue("transform", a.robot, a, w, msg.t, [0.0, 0.0, a.standing_height, q[1], q[2], q[3], q[0]])

    def _pose(self, a: _Agent, msg: m.PoseTelemetry) -> None:
        if msg.valid:
            a.last_pose_stamp = msg.stamp
        else:
            self.counts["invalid_pose"] += 1
        self._queue("pose", a.base, a, msg.stamp, msg.t, msg.position + msg.quaternion + [1.0 if msg.valid else 0.0])

    def _legs(self, a: _Agent, msg: m.LegTelemetry) -> None:
        a.set_extensions(msg.lengths[0::2], msg.lengths[1::2])
        for sig, values in (("length", msg.lengths), ("status", msg.status)):
            entities = tuple(f"{a.base}/legs/{act}/{sig}" for act in geo.ACTUATOR_NAMES)
            self._queue("split", entities, a, msg.stamp, msg.t, values)

    def _health(self, a: _Agent, msg: m.HealthTelemetry) -> None:
        w = msg.stamp
        t = self._eval_times(a, w)
        rr = self.rr
        self._log_now(f"{a.base}/health/max_temperature", rr.Scalars(msg.max_temperature_c), wall=w, **t)
        self._log_now(f"{a.base}/health/voltage", rr.Scalars(msg.voltage_v), wall=w, **t)
        for name, value in sorted(msg.counters.items())[:32]:
            safe = "".join(c if c.isalnum() or c in "_-" else "_" for c in name)[:63] or "_"
            self._log_now(f"{a.base}/health/counters/{safe}", rr.Scalars(float(value)), wall=w, **t)
        faults = tuple(msg.faults)
        if faults != a.faults:
            if faults or a.faults:
                text = ("faults: " + "; ".join(faults)) if faults else "faults cleared"
                self._log_now(f"{a.base}/health/faults", rr.TextLog(text, level="ERROR" if faults else "INFO"),
                              wall=w, **t)
            a.faults = faults

    def _eval_times(self, a: _Agent, wall: float) -> dict:
        t = a.eval_time_at(wall)
        return {} if t is None else {"eval_time": t}

    def _state(self, a: _Agent, msg: m.AgentState) -> None:
        self._ensure_static(a)
        if msg.eval_id:
            a.begin_eval(msg.eval_id, msg.stamp)
        elif msg.state in (IDLE, FAULT, ESTOPPED) and a.eval_id:
            a.end_eval(a.eval_id, msg.stamp)
        cur = (msg.state, msg.detail, msg.eval_id)
        if cur == a.state:
            return
        a.state = cur
        text = msg.state + (f" ({msg.detail})" if msg.detail else "") + (f" eval {msg.eval_id}" if msg.eval_id else "")
        self._log_now(f"{a.base}/state", self.rr.TextLog(text, level=_STATE_LEVEL.get(msg.state, "INFO")),
                      wall=msg.stamp, **self._eval_times(a, msg.stamp))

    def _eval_update(self, agent_id: str, eval_id: str, key: str, payload, encoding) -> bool:
        try:
            msg = m.decode(m.EvaluationProgress, payload, encoding)
        except m.MessageError as first:
            try:
                msg = m.decode(m.EvaluationResult, payload, encoding)
            except m.MessageError:
                raise first from None
        a = self._agent(agent_id)
        self._ensure_static(a)
        rr = self.rr
        if isinstance(msg, m.EvaluationProgress):
            a.begin_eval(msg.eval_id, msg.stamp - msg.elapsed_s)
            if msg.parameters and getattr(a, "paths_eval", None) != msg.eval_id:
                a.paths_eval = msg.eval_id  # the running individual's foot path, once per evaluation
                self._foot_paths(a, msg.parameters, msg.eval_id, msg.stamp)
            if msg.phase != a.eval_phase:
                a.eval_phase = msg.phase
                text = f"eval {msg.eval_id}: {msg.phase} (t={msg.elapsed_s:.2f} s, {msg.distance_m:.3f} m)"
                self._log_now(f"{a.base}/events", rr.TextLog(text, level="INFO"), wall=msg.stamp,
                              **self._eval_times(a, msg.stamp))
        else:
            text = (f"eval {msg.eval_id} ({msg.run_id}/{msg.individual_id}): {msg.status}, "
                    f"{msg.speed_m_per_min:.3f} m/min, stability {msg.stability:.4f}, "
                    f"{msg.distance_m:.3f} m in {msg.duration_s:.2f} s, energy {_measured(msg.energy_j, '.1f', ' J')}, "
                    f"cost of transport {_measured(msg.cost_of_transport, '.3f')}"
                    + (f" - {msg.reason}" if msg.reason else ""))
            self._log_now(f"{a.base}/events", rr.TextLog(text, level="INFO" if msg.status == OK else "WARN"),
                          wall=msg.stamp, **self._eval_times(a, msg.stamp))
            if msg.parameters and getattr(a, "paths_eval", None) != msg.eval_id:
                self._foot_paths(a, msg.parameters, msg.eval_id, msg.stamp)
            if msg.foot_paths is not None and msg.foot_paths.t:
                self._result_foot_paths(msg)
            a.end_eval(msg.eval_id, msg.stamp)
        return self._done(key, msg)

    def _foot_paths(self, a, parameters, eval_id: str, stamp: float) -> None:
        try:
            paths = robot3d.foot_paths_m(parameters)
            self._log_now(f"{a.base}/robot/foot_paths",
                          self.rr.LineStrips3D(paths, radii=0.003, colors=(120, 120, 255)), wall=stamp)
        except Exception as e:  # noqa: BLE001 - partial parameter sets: no path
            log.debug("viewer: no foot path for %s: %s", eval_id, e)

    def _result_foot_paths(self, msg: m.EvaluationResult) -> None:
        """The result's commanded and measured foot paths (4 strips each, body frame, m)."""
        commanded, measured = robot3d.result_foot_paths_m(msg.foot_paths)
        base = f"{self._run(msg.run_id).base}/foot_paths/{msg.individual_id}"
        self._log_now(f"{base}/commanded", self.rr.LineStrips3D(commanded, radii=0.002, colors=(60, 120, 230)),
                      wall=msg.stamp)
        self._log_now(f"{base}/measured", self.rr.LineStrips3D(measured, radii=0.002, colors=(230, 80, 60)),
                      wall=msg.stamp)

    # --- runs -----------------------------------------------------------------------------
    def _run_times(self, r: _Run) -> dict:
        return {"eval_index": r.eval_index, "generation": r.generation}

    def _hypervolume(self, r: _Run, wall: float, hv: float) -> None:
        cur = (r.eval_index, hv)
        if r.last_hv is not None and r.last_hv[1] == hv:
            return
        r.last_hv = cur
        self._log_now(f"{r.base}/hypervolume", self.rr.Scalars(hv), wall=wall, **self._run_times(r))

    def _run_status(self, r: _Run, msg: m.RunStatus) -> None:
        r.eval_index = max(r.eval_index, msg.evaluations_done)
        r.generation = max(r.generation, msg.generation)
        cur = (msg.state, msg.generation, msg.paused, msg.waiting_for)
        if cur != r.state:
            r.state = cur
            text = (f"{msg.state}: generation {msg.generation}/{msg.generations}, evaluations "
                    f"{msg.evaluations_done}/{msg.evaluations_planned}, hypervolume {msg.hypervolume:.4f}"
                    + (" (paused)" if msg.paused else "") + (f", waiting for {msg.waiting_for}" if msg.waiting_for else ""))
            level = "WARN" if msg.state in (RUN_PAUSED, RUN_WAITING, RUN_ABORTED) else "INFO"
            self._log_now(f"{r.base}/status", self.rr.TextLog(text, level=level), wall=msg.stamp, **self._run_times(r))
            self._log_now(f"{r.base}/generation", self.rr.Scalars(float(msg.generation)), wall=msg.stamp,
                          **self._run_times(r))
        self._hypervolume(r, msg.stamp, msg.hypervolume)

    def _run_evaluation(self, r: _Run, msg: m.RunEvaluation) -> None:
        r.eval_index = max(r.eval_index, msg.eval_index)
        rr = self.rr
        t = {"eval_index": msg.eval_index, "generation": msg.generation}
        self._log_now(f"{r.base}/evaluations/speed", rr.Scalars(msg.speed_m_per_min), wall=msg.stamp, **t)
        self._log_now(f"{r.base}/evaluations/stability", rr.Scalars(msg.stability), wall=msg.stamp, **t)
        if msg.cost_of_transport is not None:
            self._log_now(f"{r.base}/evaluations/cost_of_transport", rr.Scalars(msg.cost_of_transport),
                          wall=msg.stamp, **t)
        if msg.status in MEASURED_STATUSES:
            r.points.append((msg.speed_m_per_min, -msg.stability))
            r.labels.append(msg.individual_id)
            self._log_now(f"{r.base}/evaluations", rr.Points2D(r.points, radii=0.02, colors=(150, 150, 150)),
                          wall=msg.stamp, **t)
        text = (f"#{msg.eval_index} gen {msg.generation} {msg.individual_id} on {msg.agent_id}: {msg.status}, "
                f"{msg.speed_m_per_min:.3f} m/min, stability {msg.stability:.4f}, "
                f"cost of transport {_measured(msg.cost_of_transport, '.3f')}")
        self._log_now(f"{r.base}/events", rr.TextLog(text, level="INFO" if msg.status == OK else "WARN"),
                      wall=msg.stamp, **t)

    def _run_front(self, r: _Run, msg: m.RunFront) -> None:
        r.generation = max(r.generation, msg.generation)
        rr = self.rr
        pts = [(f.speed_m_per_min, -f.stability) for f in msg.members]
        labels = [f"{f.individual_id}: {f.speed_m_per_min:.2f} m/min, {f.stability:.3f}" for f in msg.members]
        t = {"eval_index": r.eval_index, "generation": msg.generation}
        self._log_now(f"{r.base}/front", rr.Points2D(pts, labels=labels, radii=0.04, colors=(230, 60, 60)),
                      wall=msg.stamp, **t)
        self._log_now(f"{r.base}/events", rr.TextLog(
            f"generation {msg.generation}: front of {len(msg.members)}, hypervolume {msg.hypervolume:.4f}",
            level="INFO"), wall=msg.stamp, **t)
        self._hypervolume(r, msg.stamp, msg.hypervolume)


def _measured(value: float | None, fmt: str, unit: str = "") -> str:
    """A result's energy figure for the log: formatted, or "not measured" (None, never 0)."""
    return "not measured" if value is None else f"{value:{fmt}}{unit}"
