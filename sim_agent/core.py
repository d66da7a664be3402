"""SimCore: the simulation agent's logic behind common.edge.evaluator_edge.EvaluatorCore (no bus here).

One core simulates one surface. Evaluations run one at a time through common.walk with the
simulated body (runner.SimBody; the edge calls `evaluate` on its worker thread); commands arrive
decoded (`cmd_<name>(message)`, common.commands); `stop`/`estop` abort the walk in progress at the next 50 Hz tick. Telemetry is
produced from the simulation state every `RunConfig.telemetry_every` ticks of simulated time, so at
50x real time it costs a few percent, not a per-step Python call.

With `threads` N > 1 the core evaluates up to N - 1 of the edge's queued requests ahead, on
helper threads (each with its own MjData; the walks are rolled out, so MuJoCo steps them side by
side without the GIL), while the edge's worker runs the current one (N ahead while the worker
waits for one of them: N walks at a time in all); the edge still takes the
results one at a time, in order, and they are the ones a single thread gives (a queued request
that is dropped or stopped is aborted). Only with fast reconfiguration: a slow one starts from the
previous walk's leg lengths.

`cmd/gait` walks a manual gait as the robot does (state `walking`, detail `manual gait`): on its
own thread and MjData, paced to real time (runner.free_walk), until its watchdog expires without
a renewal, cmd/stop, cmd/estop, cmd/torque off, cmd/morphology or a fall. Evaluations are refused
meanwhile, as on the robot (one that starts anyway, in a race, takes over). Sending it again
renews the watchdog and replaces the parameters.
"""

from __future__ import annotations

import logging
import threading
import time
import zlib
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import replace
from typing import Callable, Mapping

import mujoco
import numpy as np

from common import commands
from common import energy
from common import hardware as hw
from common import messages as m
from common import status
from common import walk as walk_procedure
from common.gait import Gait, gait_for
from common.parameters import PARAMETER_SPACE_ID, ParameterError, describe

from . import model, runner
from .surfaces import Surface, get_surface

SOFTWARE_VERSION = "dyret-sim/0.1 mujoco-" + mujoco.__version__
SIM_TEMPERATURE_C = 30.0  # simulated servos neither heat nor sag
TICK_STREAMS = ("joints", "imu", "pose", "legs")  # the telemetry _on_tick sends
MANUAL_DETAIL = "manual gait"  # the robot's detail while it walks a manual gait
MANUAL_BUSY = "busy with a manual gait; send cmd/stop to end it"  # the robot's refusal of an evaluation then
log = logging.getLogger(__name__)


class _ManualWalk:
    """One manual gait: the gait now walked, its watchdog, the stop request and why (the fields
    change under SimCore._lock), and its own MjData, so it never shares state with an evaluation."""

    def __init__(self, gait: Gait, watchdog_s: float, data: mujoco.MjData):
        self.gait = gait
        self.watchdog_s = watchdog_s
        self.deadline = time.monotonic() + watchdog_s
        self.stop = threading.Event()
        self.why = ""
        self.data = data
        self.thread: threading.Thread | None = None


class _Ahead:
    """A queued evaluation started ahead on a helper thread: its future and its own abort flag."""

    def __init__(self, future: Future, abort: threading.Event):
        self.future, self.abort = future, abort


class SimCore:
    """EvaluatorCore for a simulated DyRET on one surface.

    agent_id: slug; surface: a name in `surfaces` (default the built-in table A-D);
    config: runner.RunConfig (noise, settle time, telemetry decimation...);
    with_traces: include the raw traces in every result (as the robot does);
    threads: evaluations at once when the edge has several requests (see the module docstring).
    """

    kind = "sim"

    def __init__(self, agent_id: str = "sim-1", surface: str = "A", *,
                 surfaces: Mapping[str, Surface] | None = None,
                 config: runner.RunConfig = runner.RunConfig(), with_traces: bool = True, threads: int = 1):
        if threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        if threads > 1 and config.reconfigure == "slow":
            raise ValueError("several evaluation threads need fast reconfiguration (a slow one starts "
                             "from the previous walk's leg lengths, so walks cannot run side by side)")
        self.agent_id = agent_id
        self.surface: Surface = get_surface(surface, surfaces)
        self.sim = model.build(self.surface, config.backlash_deg)
        self.data = mujoco.MjData(self.sim.model)
        self.config = config
        self.with_traces = with_traces
        self._lock = threading.Lock()
        self._state, self._detail = status.IDLE, ""
        self._abort = threading.Event()
        self._busy = False
        self._estopped = False
        self._torque = True
        self._morphology = (0.0, 0.0)  # femur, tibia extension (mm) of the last pose
        self._telemetry: Callable[[str, m.Message], None] | None = None
        self._state_changed: Callable[[str, str], None] | None = None
        self._watched: Callable[[str], bool] = lambda stream: True  # the edge's: anyone subscribed?
        self._manual: _ManualWalk | None = None  # the manual gait being walked
        self._manual_thread: threading.Thread | None = None  # the last one started
        self.threads = threads
        # up to `threads` helpers: threads - 1 beside the edge's worker, all of them while it waits for one
        self._helpers = ThreadPoolExecutor(threads, thread_name_prefix=f"{agent_id}-ahead") if threads > 1 else None
        self._ahead: dict[str, _Ahead] = {}  # eval_id -> queued evaluation started ahead
        self._accepted: list[m.EvaluationRequest] = []  # the edge's requests, current first
        self._running_ahead = 0  # helper threads evaluating now
        self._worker_waiting = False  # the edge's worker waits for a helper's evaluation

    # --- EvaluatorCore -------------------------------------------------------------------------
    def info(self) -> m.AgentInfo:
        return m.AgentInfo(
            sender=self.agent_id, agent_id=self.agent_id, kind="sim", surface=self.surface.name,
            parameter_space=PARAMETER_SPACE_ID, parameters=describe(), limits=m.EvaluationLimits(),
            can_self_reset=True, software_version=SOFTWARE_VERSION,
            surface_parameters=self.surface.parameters(), measures_energy=True,
        )

    def state(self) -> tuple[str, str]:
        with self._lock:
            return self._state, self._detail

    def check_request(self, request: m.EvaluationRequest) -> str | None:
        if request.surface is not None and request.surface != self.surface.name:
            return (f"wrong surface: this agent simulates surface {self.surface.name!r}, the request "
                    f"asks for {request.surface!r}")
        with self._lock:
            if self._estopped:
                return "emergency-stopped; send cmd/reset to clear it"
            if not self._torque:
                return "torque is off; send cmd/torque {enabled: true}"
            if self._manual is not None:
                return MANUAL_BUSY
        # one evaluation at a time is the edge's rule (it may queue behind the running one)
        return None

    def evaluate(self, request: m.EvaluationRequest, progress, should_abort) -> m.EvaluationResult:
        started = time.time()
        with self._lock:
            self._busy = True
            ahead = self._ahead.pop(request.eval_id, None)
            if ahead is not None:  # the worker idles meanwhile: one more helper may start
                self._worker_waiting = True
                self._start_ahead()
        self._stop_manual("stopped: evaluation")  # refused by check_request; a race: it takes over
        self._abort.clear()

        def phase(name: str, elapsed: float, distance: float) -> None:
            if name != self._state:
                self._set_state(name, f"eval {request.eval_id}")
            progress(name, elapsed, distance)

        try:
            if ahead is None:
                outcome = self._outcome(request, self.data, lambda: self._abort.is_set() or should_abort(), phase,
                                        self._on_tick if self._watching() else None)
            else:
                phase(status.WALKING, 0.0, 0.0)
                outcome = self._wait(ahead, lambda: self._abort.is_set() or should_abort())
            if outcome.stop != status.INVALID:  # refused before moving: the legs kept their lengths
                with self._lock:
                    self._morphology = (request.parameters["femur_length"], request.parameters["tibia_length"])
        finally:
            with self._lock:
                self._busy = self._worker_waiting = False
            self._set_state(status.ESTOPPED if self._estopped else status.IDLE, "")
        return walk_procedure.result_for(request, outcome, agent_id=self.agent_id, agent_kind="sim",
                                         surface=self.surface.name, started_at=started)

    def _outcome(self, request: m.EvaluationRequest, data: mujoco.MjData | None, should_abort, progress,
                 on_tick) -> walk_procedure.Outcome:
        """One walk of the request (data None: the thread's own MjData)."""
        seed = request.seed if request.seed is not None else zlib.crc32(request.eval_id.encode())
        try:
            return runner.evaluate(
                self.sim, request.parameters, limits=request.limits, seed=seed, config=self.config,
                data=data, on_tick=on_tick, should_abort=should_abort, progress=progress,
                with_traces=self.with_traces, from_lengths_mm=self._morphology,
            )
        except ParameterError as e:
            return walk_procedure.Outcome(status.INVALID, reason=str(e), surface_parameters=self.surface.parameters())

    def _wait(self, ahead: _Ahead, should_abort) -> walk_procedure.Outcome:
        """The outcome of an evaluation started ahead, passing a stop on to it while it runs."""
        while True:
            try:
                return ahead.future.result(timeout=0.05)
            except FutureTimeout:
                if should_abort():
                    ahead.abort.set()

    # --- evaluations ahead (threads > 1) -------------------------------------------------------
    def accepted(self, requests: list[m.EvaluationRequest]) -> None:
        """The edge's requests changed (current first): abort those started ahead that it no longer
        holds, start the next queued ones on the free helper threads."""
        if self._helpers is None:
            return
        with self._lock:
            self._accepted = list(requests)
            held = {r.eval_id for r in requests}
            for eid in [e for e in self._ahead if e not in held]:
                self._ahead.pop(eid).abort.set()
            self._start_ahead()

    def _start_ahead(self) -> None:
        """Start queued requests (not the current one: the edge's worker runs it) on the helper
        threads that are free (lock held)."""
        if self._helpers is None or self._estopped or not self._torque or self._manual is not None:
            return
        for r in self._accepted[1:]:
            if self._running_ahead >= self.threads - (0 if self._worker_waiting else 1):
                break
            if r.eval_id in self._ahead:
                continue
            abort = threading.Event()
            self._running_ahead += 1
            self._ahead[r.eval_id] = _Ahead(self._helpers.submit(self._run_ahead, r, abort), abort)

    def _run_ahead(self, request: m.EvaluationRequest, abort: threading.Event) -> walk_procedure.Outcome:
        """A helper thread's evaluation; then the next queued one starts on it."""
        try:
            return self._outcome(request, None, abort.is_set, None, None)
        finally:
            with self._lock:
                self._running_ahead -= 1
                self._start_ahead()

    def _abort_ahead(self) -> None:
        """Abort every evaluation started ahead (lock held)."""
        for a in self._ahead.values():
            a.abort.set()
        self._ahead.clear()

    def attach(self, telemetry, state_changed, watched=None) -> None:
        self._telemetry = telemetry
        self._state_changed = state_changed
        self._watched = watched or (lambda stream: True)
        self._emit_health()

    def close(self) -> None:
        self._abort.set()
        with self._lock:
            self._abort_ahead()
            helpers, self._helpers = self._helpers, None
        if helpers is not None:
            helpers.shutdown(wait=True, cancel_futures=True)
        self._stop_manual("stopped: agent closing")

    # --- commands (common.commands: decoded by the edge) ----------------------------------------
    def _reply(self, name: str, ok: bool, error: str = "") -> m.CommandReply:
        return commands.reply(self, name, ok, error)

    def cmd_stop(self, msg: m.SimpleCommand) -> m.CommandReply:
        self._abort.set()
        self._stop_manual("")
        return self._reply("stop", True)

    def cmd_estop(self, msg: m.SimpleCommand) -> m.CommandReply:
        self._abort.set()
        with self._lock:
            self._estopped = True
            self._abort_ahead()
            walk, self._manual = self._manual, None  # detached: its end changes no state
            if walk is not None:
                walk.why = "stopped: emergency stop"
                walk.stop.set()
        self._set_state(status.ESTOPPED, "emergency stop; send cmd/reset")
        return self._reply("estop", True)

    def cmd_reset(self, msg: m.SimpleCommand) -> m.CommandReply:
        """The simulation resets itself before every walk; this clears an estop."""
        with self._lock:
            self._estopped = False
            busy = self._busy or self._manual is not None
        if not busy:
            self._set_state(status.IDLE, "")
        return self._reply("reset", True)

    def cmd_reboot(self, msg: m.SimpleCommand) -> m.CommandReply:
        return self._reply("reboot", True)

    def cmd_ready(self, msg: m.SimpleCommand) -> m.CommandReply:
        return self._reply("ready", True)

    def cmd_torque(self, msg: m.TorqueCommand) -> m.CommandReply:
        with self._lock:
            self._torque = bool(msg.enabled)
        if not msg.enabled:
            self._stop_manual("stopped: torque off")
        return self._reply("torque", True)

    def cmd_morphology(self, msg: m.MorphologyCommand) -> m.CommandReply:
        with self._lock:
            busy = self._busy
        if busy:
            return self._reply("morphology", False, "busy: an evaluation sets its own leg lengths")
        self._stop_manual("stopped: morphology")  # the robot stands for a length change too
        with self._lock:
            self._morphology = (msg.femur_length, msg.tibia_length)
        self._emit_legs(time.time())
        return self._reply("morphology", True)

    # --- the manual gait -----------------------------------------------------------------------
    def _refuse_gait(self) -> str | None:
        """Why a manual gait cannot start now (the robot's refusals, in its order), or None."""
        if self._estopped:
            return f"estopped: {self._detail or 'emergency stop; send cmd/reset'}"
        if self._busy:
            return "busy with an evaluation"
        if not self._torque:
            return "torque is off; send cmd/torque {enabled: true}"
        return None

    def cmd_gait(self, msg: m.GaitCommand) -> m.CommandReply:
        """Start a manual walk, or renew the one walking (and replace its parameters)."""
        with self._lock:
            why = self._refuse_gait()
            walk = self._manual
        if why:
            return self._reply("gait", False, why)
        gait = gait_for(msg.parameters)  # the decoder has validated them, naming any bad one
        if walk is None or walk.gait is not gait:
            try:
                runner.check_gait(gait)
            except walk_procedure.PlanError as e:
                return self._reply("gait", False, f"rejected before moving: {e}")
        with self._lock:
            why = self._refuse_gait()
            walk = self._manual
            renewed = not why and walk is not None and not walk.stop.is_set()
            if renewed:
                walk.gait = gait  # the walk takes it at its next tick
                walk.watchdog_s = msg.watchdog_s
                walk.deadline = time.monotonic() + msg.watchdog_s
        if why or renewed:
            return self._reply("gait", not why, why or "")
        previous = self._manual_thread
        if previous is not None and previous is not threading.current_thread():
            previous.join(5.0)  # one walk at a time: the last one may still be ending
        walk = _ManualWalk(gait, msg.watchdog_s, mujoco.MjData(self.sim.model))
        walk.thread = threading.Thread(target=self._run_manual, args=(walk,),
                                       name=f"{self.agent_id}-manual-gait", daemon=True)
        with self._lock:
            why = self._refuse_gait()  # an estop or an evaluation may have come meanwhile
            if not why:
                self._manual, self._manual_thread = walk, walk.thread
                self._state, self._detail = status.WALKING, MANUAL_DETAIL
                walk.thread.start()
        if why:
            return self._reply("gait", False, why)
        self._notify_state(status.WALKING, MANUAL_DETAIL)
        return self._reply("gait", True)

    def _run_manual(self, walk: _ManualWalk) -> None:
        reason = ""
        try:
            reason = runner.free_walk(
                self.sim, walk.data, lambda: walk.gait, wait=walk.stop.wait,
                until=lambda: self._watchdog(walk), config=self.config, from_lengths_mm=self._morphology,
                on_tick=self._on_tick if self._telemetry else None, on_lengths=self._manual_lengths)
            reason = f"stopped: {reason}" if reason else ""
        except Exception as e:  # noqa: BLE001 - a failed walk stops; the agent goes on
            log.exception("manual gait failed")
            reason = f"stopped: internal error: {type(e).__name__}: {e}"
        finally:
            with self._lock:
                mine = self._manual is walk
                if mine:
                    self._manual = None
                if walk.stop.is_set():
                    reason = walk.why
                to_idle = mine and not self._busy and not self._estopped
            if to_idle:
                self._set_state(status.IDLE, reason)

    def _watchdog(self, walk: _ManualWalk) -> str | None:
        with self._lock:
            if time.monotonic() > walk.deadline:
                return f"manual gait watchdog of {walk.watchdog_s:g} s expired"
        return None

    def _manual_lengths(self, lengths: tuple[float, float]) -> None:
        with self._lock:
            self._morphology = lengths

    def _stop_manual(self, why: str) -> None:
        """Stop the manual walk, if one runs, and wait for its thread to end (at its next tick)."""
        with self._lock:
            walk = self._manual
            if walk is None:
                return
            if not walk.stop.is_set():
                walk.why = why
                walk.stop.set()
        if walk.thread is not None and walk.thread is not threading.current_thread():
            walk.thread.join(5.0)

    # --- state and telemetry -------------------------------------------------------------------
    def _set_state(self, state: str, detail: str) -> None:
        with self._lock:
            self._state, self._detail = state, detail
        self._notify_state(state, detail)

    def _notify_state(self, state: str, detail: str) -> None:
        if self._state_changed:
            self._state_changed(state, detail)
        self._emit_health()

    def _emit_health(self) -> None:
        """Health on every state change, as the robot reports it (no hardware to fail here)."""
        if self._telemetry and self._watched("health"):
            self._telemetry("health", m.HealthTelemetry(
                sender=self.agent_id, state=self._state, max_temperature_c=SIM_TEMPERATURE_C,
                voltage_v=hw.SUPPLY_V, faults=[status.ESTOPPED] if self._estopped else [],
                counters={}))

    def _emit_legs(self, t: float) -> None:
        if self._telemetry and self._watched("legs"):
            f, tb = self._morphology
            self._telemetry("legs", m.LegTelemetry(t=t, lengths=[f, tb] * 4, status=[0] * 8))

    def _watching(self) -> bool:
        """Whether anyone watches the walk's telemetry now: if not, the walk is rolled out (no
        per-tick telemetry; a viewer that subscribes mid-walk sees the next walk)."""
        return self._telemetry is not None and any(self._watched(s) for s in TICK_STREAMS)

    def _on_tick(self, d: mujoco.MjData, tick: int, t: float) -> None:
        """Telemetry from the simulation state (t = simulated walk time, s)."""
        emit, watched = self._telemetry, self._watched
        if emit is None:
            return
        sim = self.sim
        s = d.sensordata
        if watched("joints"):
            velocity = d.qvel[sim.servo_dof]
            pwm, current = energy.drive(s[model.SENSOR_DRIVE], s[model.SENSOR_SERVO_VEL])  # what the energy integrates
            emit("joints", m.JointTelemetry(
                t=t, position=d.qpos[sim.servo_qpos].tolist(), velocity=velocity.tolist(), current=current.tolist(),
                temperature=[SIM_TEMPERATURE_C] * model.N_SERVOS, voltage=[hw.SUPPLY_V] * model.N_SERVOS,
                goal=d.ctrl[: model.N_SERVOS].tolist(), pwm=pwm.tolist()))
        if watched("imu"):
            emit("imu", m.ImuTelemetry(t=t, sample_time=t, quaternion=s[model.SENSOR_QUAT].tolist(),
                                       rate_of_turn=s[model.SENSOR_GYRO].tolist(),
                                       acceleration=s[model.SENSOR_ACC].tolist()))
        if watched("pose"):
            emit("pose", m.PoseTelemetry(t=t, position=s[model.SENSOR_POS].tolist(),
                                         quaternion=s[model.SENSOR_QUAT].tolist()))
        if watched("legs"):
            emit("legs", m.LegTelemetry(t=t, lengths=(d.qpos[sim.ext_qpos] / model.MM).tolist(), status=[0] * 8))


def make_core(agent_id: str, surface: str, surfaces=None, **config) -> SimCore:
    """A SimCore with RunConfig fields overridden by keyword (e.g. telemetry_every=10)."""
    return SimCore(agent_id, surface, surfaces=surfaces, config=replace(runner.RunConfig(), **config))

