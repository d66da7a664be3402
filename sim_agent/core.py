"""SimCore: the simulation agent's logic behind common.evaluator_edge.EvaluatorCore (no bus here).

One core simulates one surface. Evaluations run one at a time (the edge calls `evaluate` on its
worker thread); `stop`/`estop` abort the walk in progress at the next 50 Hz tick. Telemetry is
produced from the simulation state every `RunConfig.telemetry_every` ticks of simulated time, so at
50x real time it costs a few percent, not a per-step Python call.
"""

from __future__ import annotations

import threading
import time
import zlib
from dataclasses import replace
from typing import Callable, Mapping

import mujoco
import numpy as np

from common import messages as m
from common.parameters import PARAMETER_SPACE_ID, ParameterError, describe

from . import model, runner
from .surfaces import Surface, get_surface

SOFTWARE_VERSION = "dyret-sim/0.1 mujoco-" + mujoco.__version__
SERVO_AMPS_PER_NM = 0.6  # rough MX-106 torque constant, for the `current` field of joint telemetry




SIM_TEMPERATURE_C = 30.0  # simulated servos neither heat nor sag
SIM_VOLTAGE_V = 12.0

class SimCore:
    """EvaluatorCore for a simulated DyRET on one surface.

    agent_id: slug; surface: a name in `surfaces` (default the built-in table A-D);
    config: runner.RunConfig (noise, settle time, telemetry decimation...);
    with_traces: include the raw traces in every result (as the robot does).
    """

    kind = "sim"

    def __init__(self, agent_id: str = "sim-1", surface: str = "A", *,
                 surfaces: Mapping[str, Surface] | None = None,
                 config: runner.RunConfig = runner.RunConfig(), with_traces: bool = True):
        self.agent_id = agent_id
        self.surface: Surface = get_surface(surface, surfaces)
        self.sim = model.build(self.surface)
        self.data = mujoco.MjData(self.sim.model)
        self.config = config
        self.with_traces = with_traces
        self._lock = threading.Lock()
        self._state, self._detail = "idle", ""
        self._abort = threading.Event()
        self._busy = False
        self._estopped = False
        self._torque = True
        self._morphology = (0.0, 0.0)  # femur, tibia extension (mm) of the last pose
        self._telemetry: Callable[[str, m.Message], None] | None = None
        self._state_changed: Callable[[str, str], None] | None = None

    # --- EvaluatorCore -------------------------------------------------------------------------
    def info(self) -> m.AgentInfo:
        return m.AgentInfo(
            sender=self.agent_id, agent_id=self.agent_id, kind="sim", surface=self.surface.name,
            parameter_space=PARAMETER_SPACE_ID, parameters=describe(), limits=m.EvaluationLimits(),
            can_self_reset=True, software_version=SOFTWARE_VERSION,
            surface_parameters=self.surface.parameters(),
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
            if self._busy:
                return "busy with another evaluation"
        return None

    def evaluate(self, request: m.EvaluationRequest, progress, should_abort) -> m.EvaluationResult:
        started = time.time()
        with self._lock:
            self._busy = True
        self._abort.clear()
        seed = request.seed if request.seed is not None else zlib.crc32(request.eval_id.encode())

        def phase(name: str, elapsed: float, distance: float) -> None:
            if name != self._state:
                self._set_state(name, f"eval {request.eval_id}")
            progress(name, elapsed, distance)

        try:
            outcome = runner.evaluate(
                self.sim, request.parameters, limits=request.limits, seed=seed, config=self.config,
                data=self.data, on_tick=self._on_tick if self._telemetry else None,
                should_abort=lambda: self._abort.is_set() or should_abort(), progress=phase,
                with_traces=self.with_traces, from_lengths_mm=self._morphology,
            )
            if outcome.stop != "invalid":  # refused before moving: the legs kept their lengths
                with self._lock:
                    self._morphology = (request.parameters["femur_length"], request.parameters["tibia_length"])
        except ParameterError as e:
            outcome = runner.Outcome("invalid", 0.0, -1.0, 0.0, 0.0, reason=str(e),
                                     surface_parameters=self.surface.parameters())
        finally:
            with self._lock:
                self._busy = False
            self._set_state("estopped" if self._estopped else "idle", "")
        return m.EvaluationResult(
            sender=self.agent_id, eval_id=request.eval_id, run_id=request.run_id,
            individual_id=request.individual_id, agent_id=self.agent_id, agent_kind="sim",
            surface=self.surface.name, status=outcome.status, speed_m_per_min=outcome.speed_m_per_min,
            stability=outcome.stability, duration_s=outcome.duration_s, distance_m=outcome.distance_m,
            reason=outcome.reason, started_at=started, compute_s=time.time() - started,
            parameters=dict(request.parameters), surface_parameters=outcome.surface_parameters,
            traces=outcome.traces,
        )

    def command(self, name: str, payload: bytes) -> m.CommandReply:
        try:
            return self._command(name, payload)
        except Exception as e:  # noqa: BLE001 - the contract: never raise
            return self._reply(name, False, f"internal error: {type(e).__name__}: {e}")

    def attach(self, telemetry, state_changed) -> None:
        self._telemetry = telemetry
        self._state_changed = state_changed
        self._emit_health()

    def close(self) -> None:
        self._abort.set()

    # --- commands ------------------------------------------------------------------------------
    def _reply(self, name: str, ok: bool, error: str = "") -> m.CommandReply:
        return m.CommandReply(sender=self.agent_id, command=name, ok=ok, error=error, state=self.state()[0])

    def _command(self, name: str, payload: bytes) -> m.CommandReply:
        try:
            msg = m.decode_command(name, payload)
        except m.MessageError as e:
            return self._reply(name, False, str(e))
        if name == "stop":
            self._abort.set()
            return self._reply(name, True)
        if name == "estop":
            self._abort.set()
            with self._lock:
                self._estopped = True
            self._set_state("estopped", "emergency stop; send cmd/reset")
            return self._reply(name, True)
        if name == "reset":  # the simulation resets itself before every walk; this clears an estop
            with self._lock:
                self._estopped = False
                busy = self._busy
            if not busy:
                self._set_state("idle", "")
            return self._reply(name, True)
        if name in ("reboot", "ready"):
            return self._reply(name, True)
        if name == "torque":
            with self._lock:
                self._torque = bool(msg.enabled)
            return self._reply(name, True)
        if name == "morphology":
            with self._lock:
                if self._busy:
                    return self._reply(name, False, "busy: an evaluation sets its own leg lengths")
                self._morphology = (msg.femur_length, msg.tibia_length)
            self._emit_legs(time.time())
            return self._reply(name, True)
        return self._reply(name, False, "not supported in simulation: manual gaits are a robot "
                                        "feature; submit an evaluation (eval/submit) instead")

    # --- state and telemetry -------------------------------------------------------------------
    def _set_state(self, state: str, detail: str) -> None:
        with self._lock:
            self._state, self._detail = state, detail
        if self._state_changed:
            self._state_changed(state, detail)
        self._emit_health()

    def _emit_health(self) -> None:
        """Health on every state change, as the robot reports it (no hardware to fail here)."""
        if self._telemetry:
            self._telemetry("health", m.HealthTelemetry(
                sender=self.agent_id, state=self._state, max_temperature_c=SIM_TEMPERATURE_C,
                voltage_v=SIM_VOLTAGE_V, faults=["estopped"] if self._estopped else [],
                counters={}))

    def _emit_legs(self, t: float) -> None:
        if self._telemetry:
            f, tb = self._morphology
            self._telemetry("legs", m.LegTelemetry(t=t, lengths=[f, tb] * 4, status=[0] * 8))

    def _on_tick(self, d: mujoco.MjData, tick: int, t: float) -> None:
        """Telemetry from the simulation state (t = simulated walk time, s)."""
        emit = self._telemetry
        if emit is None:
            return
        sim = self.sim
        s = d.sensordata
        q = d.qpos[sim.servo_qpos].tolist()
        emit("joints", m.JointTelemetry(
            t=t, position=q, velocity=d.qvel[sim.servo_dof].tolist(),
            current=(np.abs(d.actuator_force[: model.N_SERVOS]) * SERVO_AMPS_PER_NM).tolist(),
            temperature=[SIM_TEMPERATURE_C] * model.N_SERVOS, voltage=[SIM_VOLTAGE_V] * model.N_SERVOS,
            goal=d.ctrl[: model.N_SERVOS].tolist()))
        quat = s[model.SENSOR_QUAT].tolist()
        emit("imu", m.ImuTelemetry(t=t, sample_time=t, quaternion=quat, rate_of_turn=s[model.SENSOR_GYRO].tolist(),
                                   acceleration=s[model.SENSOR_ACC].tolist()))
        emit("pose", m.PoseTelemetry(t=t, position=s[model.SENSOR_POS].tolist(), quaternion=quat))
        emit("legs", m.LegTelemetry(t=t, lengths=(d.qpos[sim.ext_qpos] / model.MM).tolist(), status=[0] * 8))


def make_core(agent_id: str, surface: str, surfaces=None, **config) -> SimCore:
    """A SimCore with RunConfig fields overridden by keyword (e.g. telemetry_every=10)."""
    return SimCore(agent_id, surface, surfaces=surfaces, config=replace(runner.RunConfig(), **config))

