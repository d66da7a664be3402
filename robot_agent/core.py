"""RobotCore: the robot agent's logic behind common.edge.evaluator_edge.EvaluatorCore (no bus here).

It owns the control loop (and through it the devices) and the safety supervisor. The edge calls
`check_request` and `evaluate` for evaluations (the walk procedure of common.walk, with the robot
as its body: robot_agent.body) and `cmd_<name>(message)` for cmd/* (common.commands); every
payload is decoded by the edge first and nothing moves on bad input (the reply says why).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable

from common import commands
from common import messages as m
from common import status
from common import walk
from common.edge.evaluator_edge import Rejection
from common.gait import gait_for
from common.parameters import PARAMETER_SPACE_ID, ParameterError, describe
from common.walk import PlanError

from .agent_config import AgentConfig
from .body import RobotBody
from .control_loop import ControlLoop
from .devices.assembly import Devices, close_devices
from .motion import LiveGait, Standing, feet_from_angles
from .safety import Supervisor

log = logging.getLogger(__name__)
SOFTWARE_VERSION = "dyret-robot/0.1"


class RobotCore:
    """EvaluatorCore of the robot. self_reset: how the agent puts the robot back at the start by
    itself (the emulated robot in hardware-in-the-loop); None = wait for the operator's `ready`."""

    kind = "robot"

    def __init__(self, cfg: AgentConfig, devices: Devices, *, self_reset: Callable[[], None] | None = None,
                 agent_id: str | None = None) -> None:
        self.cfg = cfg
        self.agent_id = agent_id or cfg.agent.id
        self.devices = devices
        self.self_reset = self_reset if cfg.agent.can_self_reset else None
        self.sup = Supervisor(cfg.safety, list(cfg.devices.servos.ids))
        self.loop = ControlLoop(devices, cfg, self.sup)
        self.loop.state_hint = lambda sev: sev[0] if sev else self._activity
        self._lock = threading.Lock()
        self._activity, self._detail = status.IDLE, ""
        self._busy = False
        self._plans: dict[str, walk.Plan] = {}
        self._ready = threading.Event()
        self._state_changed: Callable[[str, str], None] | None = None
        self._last_state = None
        self._closed = False

    def start(self, torque: bool = True, timeout_s: float = 5.0) -> "RobotCore":
        """Start the loop, wait for the first servo state, switch torque on holding where it is."""
        self.loop.start()
        if not self.loop.have_state.wait(timeout_s):
            log.warning("no servo state within %s s; torque stays off", timeout_s)
            return self
        if torque:
            self.loop.set_torque(True)
        return self

    # --- EvaluatorCore ----------------------------------------------------------------------------
    def info(self) -> m.AgentInfo:
        return m.AgentInfo(sender=self.agent_id, agent_id=self.agent_id, kind="robot",
                           surface=self.cfg.agent.surface or None, parameter_space=PARAMETER_SPACE_ID,
                           parameters=describe(), limits=m.EvaluationLimits(),
                           can_self_reset=self.self_reset is not None, software_version=SOFTWARE_VERSION,
                           measures_energy=self.loop.reports_current)

    def state(self) -> tuple[str, str]:
        sev = self.sup.severity()
        if sev:
            out = sev
        else:
            with self._lock:
                out = (self._activity, self._detail)
        self._notify(out)
        return out

    def _notify(self, st) -> None:
        if st != self._last_state:
            self._last_state = st
            if self._state_changed:
                self._state_changed(*st)

    def _set_activity(self, activity: str, detail: str = "") -> None:
        with self._lock:
            self._activity, self._detail = activity, detail
        self.state()

    def check_request(self, request: m.EvaluationRequest) -> str | None:
        if request.surface is not None and self.cfg.agent.surface and request.surface != self.cfg.agent.surface:
            return f"wrong surface: the robot is on surface {self.cfg.agent.surface!r}, the request asks for {request.surface!r}"
        hot = max(range(12), key=lambda i: self.loop.temperatures[i])
        t = self.loop.temperatures[hot]
        if t > self.cfg.safety.reject_above_c:
            return (f"servo {self.cfg.devices.servos.ids[hot]} at {t:.0f} C is above {self.cfg.safety.reject_above_c:g} C: "
                    f"evaluations are rejected until it has cooled")
        sev = self.sup.severity()
        if sev:
            name, detail = sev
            if name == status.COOLDOWN:
                return f"cooling down: {detail}"
            return f"{name}: {detail}"
        if not self.loop.have_state.is_set():
            return "fault: no servo state yet"
        if not self.loop.torque_on:
            return "torque is off; send cmd/torque {enabled: true}"
        with self._lock:
            if self._busy:
                return "busy with another evaluation"
        motion = self.loop.motion
        if isinstance(motion, LiveGait) and not motion.done.is_set():
            return "busy with a manual gait; send cmd/stop to end it"  # someone walks it by hand
        try:
            plan = self._plan(request)
        except (ParameterError, PlanError) as e:
            return Rejection(f"rejected before moving: {e}")
        with self._lock:
            self._plans = {request.eval_id: plan}
        return None

    def _plan(self, request: m.EvaluationRequest) -> walk.Plan:
        """The walk's goals at the loop's rate, checked against the joint limits (PlanError)."""
        return walk.plan(gait_for(request.parameters), request.limits.duration_s,
                         rate_hz=self.cfg.control.rate_hz, joint_limits=self.cfg.plan_limits())

    def evaluate(self, request: m.EvaluationRequest, progress, should_abort) -> m.EvaluationResult:
        started = time.time()
        with self._lock:
            self._busy = True
            cached = self._plans.pop(request.eval_id, None)
        try:
            plan = cached if cached is not None else self._plan(request)

            def phase(name: str, elapsed: float, distance: float) -> None:
                if name != self._activity:
                    self._set_activity(name, f"eval {request.eval_id}")
                progress(name, elapsed, distance)

            body = RobotBody(self.loop, phase=phase, should_abort=should_abort, wait_ready=self._wait_ready,
                             self_reset=self.self_reset)
            outcome = walk.evaluate(body, plan, request.limits, body.fitness, progress=phase)
            self.loop.hold("evaluation over")
        except (ParameterError, PlanError) as e:
            outcome = walk.Outcome(status.INVALID, reason=str(e))
        finally:
            with self._lock:
                self._busy = False
            self._set_activity(status.IDLE, "")
        return walk.result_for(request, outcome, agent_id=self.agent_id, agent_kind="robot",
                               surface=self.cfg.agent.surface or None, started_at=started)

    def _wait_ready(self, interrupted: Callable[[], bool]) -> bool:
        deadline = time.monotonic() + self.cfg.control.ready_timeout_s
        while time.monotonic() < deadline:
            if self._ready.wait(0.05):
                self._ready.clear()  # one `ready` starts one walk
                return True
            if interrupted():
                return False
        return False

    def attach(self, telemetry, state_changed, watched=None) -> None:
        # the edge drops streams nobody watches; the loop's samples cost little to build at 50 Hz
        self.loop.telemetry = telemetry
        self._state_changed = state_changed

    def close(self) -> None:
        """Hold, stop the loop, torque off and close every device."""
        if self._closed:
            return
        self._closed = True
        try:
            self.loop.stop()
        finally:
            close_devices(self.devices)

    # --- commands (common.commands: decoded by the edge) -----------------------------------------
    def _reply(self, name: str, ok: bool, error: str = "") -> m.CommandReply:
        return commands.reply(self, name, ok, error)

    def cmd_estop(self, msg: m.SimpleCommand) -> m.CommandReply:
        self.loop.estop()
        return self._reply("estop", True)

    def cmd_stop(self, msg: m.SimpleCommand) -> m.CommandReply:
        self.loop.hold("stop command")
        with self._lock:
            manual = self._activity == status.WALKING and not self._busy_eval()
        if manual:
            self._set_activity(status.IDLE, "")
        return self._reply("stop", True)

    def _busy_eval(self) -> bool:
        return self._busy and self._activity in status.EVAL_PHASES \
            and not self._detail.startswith("manual")

    def cmd_ready(self, msg: m.SimpleCommand) -> m.CommandReply:
        self._ready.set()
        return self._reply("ready", True)

    def cmd_reset(self, msg: m.SimpleCommand) -> m.CommandReply:
        """Clear the estop and every fault whose cause is gone; torque back on if all is clear."""
        loop, sup = self.loop, self.sup
        sup.set_estopped(False)
        if sup.has_fault("voltage") and sup.voltage_ok(loop.voltages):
            sup.clear("voltage")
        if sup.has_fault("servo_reads") and self.devices.servos.counters.consecutive_failed_reads == 0:
            sup.clear("servo_reads")
        if sup.has_fault("actuators") and loop.actuator_problem(time.monotonic()) is None:
            sup.clear("actuators")
        if sup.has_fault("control_loop") and loop.running:
            sup.clear("control_loop")
        remaining = sup.severity()
        if remaining and remaining[0] == status.FAULT:
            return self._reply("reset", False, f"estop cleared, but still in fault: {remaining[1]}")
        if remaining is None:
            loop.set_torque(True)
        return self._reply("reset", True)

    def cmd_reboot(self, msg: m.SimpleCommand) -> m.CommandReply:
        with self._lock:
            if self._busy:
                return self._reply("reboot", False, "busy with an evaluation; send cmd/stop first")
        errors = self.loop.reboot_servos()
        bad = {i: e for i, e in errors.items() if e}
        if bad:
            return self._reply("reboot", False, f"hardware errors remain after reboot: {bad}")
        self.sup.clear("hardware_error")
        if self.sup.severity() is None:
            self.loop.set_torque(True)
        return self._reply("reboot", True)

    def cmd_torque(self, msg: m.TorqueCommand) -> m.CommandReply:
        if msg.enabled:
            sev = self.sup.severity()
            if sev:
                return self._reply("torque", False, f"{sev[0]}: {sev[1]}")
        else:
            self.loop.hold("torque off")
        self.loop.set_torque(bool(msg.enabled))
        return self._reply("torque", True)

    def cmd_morphology(self, msg: m.MorphologyCommand) -> m.CommandReply:
        why = self._refuse_motion()
        if why:
            return self._reply("morphology", False, why)
        ef, et = self.loop.mean_lengths()
        self.loop.set_motion(Standing(feet_from_angles(self.loop.goals, ef, et)), "morphology")
        self.loop.command_lengths(msg.femur_length, msg.tibia_length)
        return self._reply("morphology", True)

    def _refuse_motion(self) -> str | None:
        sev = self.sup.severity()
        if sev:
            return f"{sev[0]}: {sev[1]}"
        with self._lock:
            if self._busy:
                return "busy with an evaluation"
        if not self.loop.torque_on:
            return "torque is off; send cmd/torque {enabled: true}"
        return None

    def cmd_gait(self, msg: m.GaitCommand) -> m.CommandReply:
        why = self._refuse_motion()
        if why:
            return self._reply("gait", False, why)
        gait = gait_for(msg.parameters)
        current = self.loop.motion
        if isinstance(current, LiveGait) and not current.done.is_set() and current.gait is gait:
            current.renew(time.monotonic(), msg.watchdog_s)  # a renewal: keep walking
            return self._reply("gait", True)
        try:
            walk.check_cycle(gait, self.cfg.plan_limits())
        except PlanError as e:
            return self._reply("gait", False, f"rejected before moving: {e}")
        motion = LiveGait(gait, msg.watchdog_s, time.monotonic())
        self.loop.set_motion(motion, "new manual gait")
        self._set_activity(status.WALKING, "manual gait")
        threading.Thread(target=self._watch_manual, args=(motion,), daemon=True).start()
        return self._reply("gait", True)

    def _watch_manual(self, motion: LiveGait) -> None:
        motion.done.wait()
        with self._lock:
            still = self._activity == status.WALKING and self._detail == "manual gait" and not self._busy
        if still and self.loop.motion is not motion:
            pass
        if still and not isinstance(self.loop.motion, LiveGait):
            self._set_activity(status.IDLE, motion.outcome)
