"""The 50 Hz control loop on its own thread: every bus transaction of the robot happens here.

Each tick (absolute monotonic deadlines start + k * period, so no drift accumulates; a tick that
overran is followed at once by the next, and only deadlines more than a whole period in the past
are skipped and counted as overruns, see `next_tick`):
  1. run the requests other threads queued (new motion, torque, lengths, reboot...);
  2. next goals from the current motion, clamped to the joint limits and the servos' per-tick
     speed, then one SyncWrite of Goal Position (only while torque is on);
  3. one SyncRead of the 124..146 block (positions, and the PWM, current and voltage a walk's
     energy is computed from); Hardware Error Status every 0.1 s;
  4. the actuator board, AHRS and motion-capture samples received since the last tick;
  5. the safety supervisor, then telemetry handed to a non-blocking callback.
An estop wakes the loop out of its sleep and sends torque off at once (one SyncWrite of Torque
Enable = 0 to every servo, then each servo individually as confirmation).
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from common import energy
from common import geometry as geo
from common import hardware as hw
from common import messages as m
from common.fitness import tilt_rad
from common.status import IDLE
from robot_agent.devices.servos import control_table as ct
from robot_agent.devices.actuators.board import ActuatorBoardError
from robot_agent.devices.ahrs.driver import AhrsError
from robot_agent.devices.servos.bus import ServoBusError, ServoPortLost
from robot_agent.devices.actuators import protocol as rs
from robot_agent.devices.ahrs import protocol as xbus

from .agent_config import AgentConfig
from .devices.assembly import Devices, pid_for
from .motion import Hold, Motion
from .safety import Readings, Supervisor

log = logging.getLogger(__name__)

TORQUE_ENABLE_ADDRESS = 64
MAX_SPEED_RAD_S = np.array(hw.NO_LOAD_SPEED_RAD_S)  # per servo, servo-id order
TelemetryFn = Callable[[str, m.Message], None]


@dataclass
class TimingStats:
    """Tick timing: period error = actual start - scheduled deadline (s), kept for the last ticks."""

    ticks: int = 0
    overruns: int = 0  # ticks that started a whole period late (deadlines skipped)
    errors_s: list[float] = field(default_factory=list)
    busy_s: list[float] = field(default_factory=list)  # time spent in the tick
    keep: int = 20000

    def add(self, error_s: float, busy_s: float) -> None:
        self.ticks += 1
        self.errors_s.append(error_s)
        self.busy_s.append(busy_s)
        if len(self.errors_s) > self.keep:
            del self.errors_s[: self.keep // 2]
            del self.busy_s[: self.keep // 2]


@dataclass
class Recording:
    """What a walk recorded, for common.walk (Recorded): the traces, and the servos' electrical
    power (W, the twelve together; common.energy) per tick on the poses' clock. The leg-length
    actuators' energy is not measured: their board reports no current."""

    imu_t: list[float]
    imu_quat: list[list[float]]
    imu_acc: list[list[float]]
    imu_gyro: list[list[float]]
    pose_t: list[float]
    pose_pos: list[list[float]]
    pose_quat: list[list[float]]
    power_t: list[float]
    power_w: np.ndarray


class Recorder:
    """The walk's traces: AHRS samples (device time), poses (receive time) and the servos' voltage,
    current and PWM of every tick's sync read (the loop's clock), from start()."""

    def __init__(self) -> None:
        self.imu_t: list[float] = []
        self.imu_quat: list[list[float]] = []
        self.imu_acc: list[list[float]] = []
        self.imu_gyro: list[list[float]] = []
        self.pose_t: list[float] = []
        self.pose_pos: list[list[float]] = []
        self.pose_quat: list[list[float]] = []
        self.servo_t: list[float] = []
        self.servo_vip: list[tuple[list[float], list[float], list[float]]] = []  # (V, A, pwm) per servo
        self.t0: float | None = None  # monotonic s
        self._imu_t0: float | None = None
        self._lock = threading.Lock()

    def add_imu(self, sample: xbus.AhrsSample, now: float) -> None:
        if sample.quaternion is None or sample.acceleration_m_s2 is None:
            return
        with self._lock:
            st = sample.sample_time_s
            if st is None:
                t = now - (self.t0 or now)
            else:
                if self._imu_t0 is None:
                    self._imu_t0 = st - (now - (self.t0 or now))
                t = st - self._imu_t0
            self.imu_t.append(t)
            self.imu_quat.append(list(sample.quaternion))
            self.imu_acc.append(list(sample.acceleration_m_s2))
            self.imu_gyro.append(list(sample.rate_of_turn_rad_s or (0.0, 0.0, 0.0)))

    def add_pose(self, pose) -> None:
        with self._lock:
            if self.t0 is None or pose.t < self.t0:
                return
            self.pose_t.append(pose.t - self.t0)
            self.pose_pos.append(list(pose.position_m))
            self.pose_quat.append(list(pose.quaternion))

    def add_servos(self, now: float, voltage_v: list[float], current_a: list[float], pwm: list[float]) -> None:
        """One tick's read of the twelve servos (a tick whose read failed adds nothing: a gap)."""
        with self._lock:
            if self.t0 is not None:
                self.servo_t.append(now - self.t0)
                self.servo_vip.append((voltage_v, current_a, pwm))

    def recording(self) -> Recording:
        """The traces and the servos' power, computed from the recorded reads after the walk."""
        tr = self.traces()
        with self._lock:
            t, vip = list(self.servo_t), np.array(self.servo_vip, dtype=float).reshape(-1, 3, len(hw.SERVO_IDS))
        power = energy.servo_power_w(vip[:, 0], vip[:, 1], vip[:, 2]).sum(axis=1)
        return Recording(tr.imu_t, tr.imu_quat, tr.imu_acc, tr.imu_gyro, tr.pose_t, tr.pose_pos, tr.pose_quat, t, power)

    def traces(self) -> m.Traces:
        with self._lock:
            return m.Traces(imu_t=list(self.imu_t), imu_quat=list(self.imu_quat), imu_acc=list(self.imu_acc),
                            imu_gyro=list(self.imu_gyro), pose_t=list(self.pose_t), pose_pos=list(self.pose_pos),
                            pose_quat=list(self.pose_quat))


def next_tick(k: int, t1: float, start: float, period_s: float) -> tuple[int, int]:
    """After tick k ended at t1: the index of the next tick on the grid start + k * period, and how
    many deadlines were skipped. A tick that ran past the next deadline is followed at once by the
    next (late, but on the grid, so a slow tick costs no tick); only when more than a whole period
    behind are the deadlines missed skipped, rather than run in a burst."""
    k += 1
    behind = t1 - (start + k * period_s)
    if behind < period_s:
        return k, 0
    skipped = int(behind // period_s)
    return k + skipped, skipped


class ControlLoop:
    """Owns the devices on one thread. Other threads call the public methods, which queue work."""

    def __init__(self, devices: Devices, cfg: AgentConfig, supervisor: Supervisor,
                 telemetry: TelemetryFn | None = None) -> None:
        self.dev = devices
        self.cfg = cfg
        self.sup = supervisor
        self.telemetry = telemetry
        self.ids = list(cfg.devices.servos.ids)
        self.period_s = 1.0 / cfg.control.rate_hz
        lim = np.array(cfg.joint_limits())
        self.lo, self.hi = lim[:, 0], lim[:, 1]
        self._last_goals_at = -math.inf  # when goals were last written (the slew limit's clock)
        self.timing = TimingStats()
        self.counters = {"tick_overruns": 0, "failed_reads": 0, "write_failures": 0, "actuator_errors": 0,
                         "ahrs_errors": 0, "requests": 0}
        # the loop's own state (written on the loop thread; read by others as snapshots)
        self.goals = np.zeros(12)
        self.present = np.zeros(12)
        self.temperatures = [0.0] * 12
        self.voltages = [12.0] * 12
        self.currents_read = False  # the last servo read had every servo's current (a walk's energy needs them)
        self.torque_on = False
        self.motion: Motion = Hold()
        self.lengths = [0.0] * 8
        self.length_status = [0] * 8
        self.length_targets: list[float] | None = None
        self.length_state_time = -math.inf
        self.imu_latest: xbus.AhrsSample | None = None
        self.imu_time = -math.inf
        self.recorder: Recorder | None = None
        self.have_state = threading.Event()  # first successful servo read
        self._requests: queue.SimpleQueue = queue.SimpleQueue()
        self._wake = threading.Event()
        self._estop = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_health = -math.inf
        self._health_version = -1
        self._last_error_poll = -math.inf
        self._last_errors: dict[int, int] = {}
        self._tick_index = 0
        self.estop_sent_at: float | None = None  # monotonic time the torque-off went out

    # --- lifecycle ----------------------------------------------------------------------------
    def start(self) -> "ControlLoop":
        self._thread = threading.Thread(target=self._run, name="control-loop", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 3.0) -> None:
        """End the loop; torque goes off (in close_devices, called by the owner)."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout_s)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # --- requests (any thread) ----------------------------------------------------------------
    def call(self, fn: Callable[[], object], timeout_s: float = 5.0):
        """Run fn on the loop thread before the next tick's bus I/O and return its result."""
        if not self.running or threading.current_thread() is self._thread:
            return fn()
        box: dict = {}
        done = threading.Event()

        def job():
            try:
                box["value"] = fn()
            except BaseException as e:  # noqa: BLE001 - re-raised on the caller's thread
                box["error"] = e
            done.set()

        self._requests.put(job)
        if not done.wait(timeout_s):
            raise TimeoutError("the control loop did not run the request in time")
        if "error" in box:
            raise box["error"]
        return box.get("value")

    def set_motion(self, motion: Motion, why: str = "replaced") -> Motion:
        def swap():
            old = self.motion
            if old is not motion:
                old.finish(f"stopped: {why}")
            self.motion = motion
            return motion
        return self.call(swap)

    def hold(self, why: str = "stop") -> None:
        self.set_motion(Hold(), why)

    def estop(self) -> None:
        """Torque off at once (the loop wakes from its sleep for it). Never blocks."""
        self.sup.set_estopped(True)
        self._estop.set()
        self._wake.set()

    def set_torque(self, enabled: bool) -> None:
        self.call(lambda: self._torque(enabled))

    def command_lengths(self, femur_mm: float, tibia_mm: float) -> None:
        def send():
            self.length_targets = [femur_mm, tibia_mm] * 4
            self.dev.actuators.command_lengths([femur_mm, tibia_mm])
        self.call(send)

    def reboot_servos(self) -> dict[int, ct.HardwareError]:
        """Reboot every servo (clears latched errors), configure it again and read the errors."""
        def reboot():
            self.motion.finish("stopped: reboot")
            self.motion = Hold()
            self.dev.servos.reboot()
            self.torque_on = False
            self.dev.servos.configure(pid_for(self.cfg))
            self.dev.servos.read_states()
            errors = self.dev.servos.read_hardware_errors()
            self._last_errors = dict(errors)
            return errors
        return self.call(reboot, timeout_s=10.0)

    def mean_lengths(self) -> tuple[float, float]:
        """Average measured femur and tibia extensions (mm)."""
        ls = self.lengths
        return float(np.mean(ls[0::2])), float(np.mean(ls[1::2]))

    # --- the loop -----------------------------------------------------------------------------
    def _run(self) -> None:
        start = time.monotonic()
        k = 0
        while not self._stop.is_set():
            deadline = start + k * self.period_s
            now = time.monotonic()
            while now < deadline and not self._stop.is_set():
                self._wake.wait(deadline - now)
                self._wake.clear()
                if self._estop.is_set():
                    self._torque_off_now()
                now = time.monotonic()
            if self._stop.is_set():
                break
            t0 = time.monotonic()
            try:
                self._tick(t0)
            except Exception as e:  # noqa: BLE001 - the loop must never die; the fault is logged and counted
                log.exception("control tick failed")
                self.counters["tick_errors"] = self.counters.get("tick_errors", 0) + 1
                self._tick_failed(e)
            t1 = time.monotonic()
            self.timing.add(t0 - deadline, t1 - t0)
            k, skipped = next_tick(k, t1, start, self.period_s)
            if skipped:
                self.timing.overruns += 1
                self.counters["tick_overruns"] += 1

    def _tick_failed(self, e: Exception) -> None:
        """A tick raised: nothing after the failure ran (reads, safety checks), so stop, torque off
        and fault until `reset`."""
        try:
            self.sup.on_control_error(f"control tick failed: {type(e).__name__}: {e}; send cmd/reset")
            self.motion.finish(f"stopped: control tick failed: {e}")
            self.motion = Hold()
            self.torque_on = False
            self._broadcast_torque_off()
        except Exception:  # noqa: BLE001 - the loop must never die
            log.exception("could not stop after a failed tick")

    def _tick(self, now: float) -> None:
        if self._estop.is_set():
            self._torque_off_now()
        while True:
            try:
                job = self._requests.get_nowait()
            except queue.Empty:
                break
            self.counters["requests"] += 1
            job()
        self._write_goals(now)
        self._read_servos(now)
        self._poll_actuators(now)
        self._poll_ahrs(now)
        self._poll_mocap(now)
        self._tick_index += 1
        self._emit_health(now)

    # --- servos -------------------------------------------------------------------------------
    def _write_goals(self, now: float) -> None:
        if not self.torque_on or self.sup.estopped:
            return
        try:
            target = np.asarray(self.motion.next_goals(now, self.goals.copy(), self), dtype=float)
        except Exception as e:  # noqa: BLE001 - a broken motion holds the pose
            log.exception("motion %s failed", self.motion.name)
            self.motion.finish(f"stopped: motion error {e}")
            self.motion = Hold()
            target = self.goals
        if self.motion.done.is_set() and not isinstance(self.motion, Hold):
            self.motion = Hold()
        if not np.all(np.isfinite(target)):
            target = self.goals  # never NaN to a servo
        # the servos' speed over the time since the last goals, never more than one period's worth
        # (a tick run late to catch up moves less, one after a skipped deadline no more)
        limit = MAX_SPEED_RAD_S * min(self.period_s, max(0.0, now - self._last_goals_at))
        self._last_goals_at = now
        step = np.clip(np.clip(target, self.lo, self.hi) - self.goals, -limit, limit)
        self.goals = np.clip(self.goals + step, self.lo, self.hi)
        try:
            self.dev.servos.write_goal_positions(dict(zip(self.ids, self.goals.tolist())))
        except ServoBusError as e:
            self.counters["write_failures"] += 1
            self._maybe_reconnect(e)

    @property
    def reports_current(self) -> bool:
        """The servos report their current (the last read had it for every one): a walk's energy
        can be measured (AgentInfo.measures_energy)."""
        return self.have_state.is_set() and self.currents_read

    def _read_servos(self, now: float) -> None:
        bus = self.dev.servos
        try:
            states = bus.read_states()
        except ServoBusError as e:
            self.counters["failed_reads"] += 1
            self.sup.on_failed_reads(bus.counters.consecutive_failed_reads, str(e))
            if self.sup.has_fault("servo_reads"):
                self._stop_motion("servos not answering")
            self._maybe_reconnect(e)
            return
        self.present = np.array([states[i].position_rad for i in self.ids])
        self.temperatures = [states[i].temperature_c for i in self.ids]
        self.voltages = [states[i].voltage_v for i in self.ids]
        currents = [states[i].current_a for i in self.ids]
        self.currents_read = all(math.isfinite(c) for c in currents)
        recorder = self.recorder
        if recorder is not None:  # the walk's power, from this same read (no bus transaction of its own)
            recorder.add_servos(now, self.voltages, currents, [states[i].pwm for i in self.ids])
        if not self.have_state.is_set():
            self.goals = self.present.copy()
            self.have_state.set()
        was_cooling = self.sup.cooling
        self.sup.on_readings(Readings(self.temperatures, self.voltages))
        if self.sup.cooling and self.torque_on and self.motion.name != "walk":
            # cooling: rest with torque off (an evaluation's walk is let finish first)
            self.motion.finish("stopped: cooling down")
            self.motion = Hold()
            self._torque(False)
        elif was_cooling and not self.sup.cooling and self.sup.severity() is None:
            self._torque(True)
        if now - self._last_error_poll >= self.cfg.control.hardware_error_period_s:
            self._last_error_poll = now
            try:
                errors = bus.read_hardware_errors()
            except ServoBusError as e:
                self.counters["failed_reads"] += 1
                self._maybe_reconnect(e)
                errors = {}
            # A bit counts when two polls in a row agree: a late reply to a timed-out read can
            # be taken by the SDK as this read's answer (random bits), a real error stays latched.
            confirmed = {k: v & self._last_errors.get(k, 0) for k, v in errors.items()}
            self._last_errors = errors
            if any(confirmed.values()):
                self.sup.on_hardware_errors(confirmed)
                self._stop_motion("hardware error")
        if self.sup.has_fault("voltage"):
            self._stop_motion("input voltage")
        if self.telemetry is not None:
            self.telemetry("joints", m.JointTelemetry(
                t=time.time(), position=self.present.tolist(),
                velocity=[states[i].velocity_rad_s for i in self.ids],
                current=currents, temperature=self.temperatures,
                voltage=self.voltages, goal=self.goals.tolist(), pwm=[states[i].pwm for i in self.ids]))

    def _stop_motion(self, why: str) -> None:
        if not isinstance(self.motion, Hold):
            self.motion.finish(f"stopped: {why}")
            self.motion = Hold()

    def _maybe_reconnect(self, e: Exception) -> None:
        if isinstance(e, ServoPortLost):
            try:
                self.dev.servos.reconnect()
            except ServoBusError:
                pass

    def _torque(self, enabled: bool) -> None:
        if enabled and self.sup.estopped:
            return  # checked before an estop, run after it: the estop wins
        if enabled:
            if self.have_state.is_set():
                self.goals = self.present.copy()  # switch on where the joints are: no jump
                self.dev.servos.write_goal_positions(dict(zip(self.ids, self.goals.tolist())))
            self.dev.servos.set_torque(True)
            self.torque_on = True
        else:
            self.torque_on = False
            self._broadcast_torque_off()
            try:
                self.dev.servos.set_torque(False)
            except ServoBusError:
                pass

    def _broadcast_torque_off(self) -> None:
        try:
            self.dev.servos._sync_write(TORQUE_ENABLE_ADDRESS, 1, {i: 0 for i in self.ids})
        except ServoBusError as e:
            self._maybe_reconnect(e)

    def _torque_off_now(self) -> None:
        """The estop: one SyncWrite of Torque Enable 0 first (no reply to wait for), then confirm."""
        self._estop.clear()
        self.motion.finish("stopped: emergency stop")
        self.motion = Hold()
        self.torque_on = False
        self._broadcast_torque_off()
        self.estop_sent_at = time.monotonic()
        try:
            self.dev.servos.set_torque(False)
        except ServoBusError:
            pass

    # --- other devices ------------------------------------------------------------------------
    def _poll_actuators(self, now: float) -> None:
        try:
            state = self.dev.actuators.poll(now)
        except (ActuatorBoardError, ValueError) as e:
            self.counters["actuator_errors"] += 1
            log.debug("actuator board: %s", e)
            return
        if state is None:
            return
        self.lengths = list(state.position_mm)
        self.length_status = list(state.status)
        self.length_state_time = now
        if self.telemetry is not None:
            self.telemetry("legs", m.LegTelemetry(t=time.time(), lengths=self.lengths,
                                                  status=[min(2, int(s)) for s in state.status]))

    def _poll_ahrs(self, now: float) -> None:
        try:
            samples = self.dev.ahrs.read(now)
        except AhrsError as e:
            self.counters["ahrs_errors"] += 1
            log.debug("ahrs: %s", e)
            if self._tick_index % 50 == 0:  # a vanished port: try to reopen once a second
                try:
                    self.dev.ahrs.reconnect()
                except AhrsError:
                    pass
            return
        rec = self.recorder
        for s in samples:
            if s.quaternion is None:
                continue
            self.imu_latest, self.imu_time = s, now
            if rec is not None:
                rec.add_imu(s, now)
            if self.telemetry is not None:
                self.telemetry("imu", m.ImuTelemetry(
                    t=time.time(), sample_time=s.sample_time_s or 0.0, quaternion=list(s.quaternion),
                    rate_of_turn=list(s.rate_of_turn_rad_s or (0.0, 0.0, 0.0)),
                    acceleration=list(s.acceleration_m_s2 or (0.0, 0.0, 0.0))))

    def _poll_mocap(self, now: float) -> None:
        poses = self.dev.mocap.drain()
        rec = self.recorder
        wall = time.time()
        for p in poses:
            if rec is not None:
                rec.add_pose(p)
            if self.telemetry is not None:
                self.telemetry("pose", m.PoseTelemetry(t=wall - (now - p.t), position=list(p.position_m),
                                                       quaternion=list(p.quaternion), valid=p.valid))

    def tilt_deg(self) -> float | None:
        s = self.imu_latest
        if s is None or s.quaternion is None:
            return None
        return float(np.degrees(tilt_rad(np.array([s.quaternion]))[0]))

    def actuator_problem(self, now: float) -> str | None:
        """Why the leg actuators are not usable now (stuck/error status, no state), or None."""
        stuck = [geo.ACTUATOR_NAMES[i] for i, s in enumerate(self.length_status) if s == rs.STATUS_ERROR]
        if stuck:
            return f"actuator board reports stuck/error on {', '.join(stuck)}"
        if now - self.length_state_time > self.cfg.safety.actuator_stale_s:
            return f"no actuator board state for {now - self.length_state_time:.1f} s"
        return None

    # --- health ---------------------------------------------------------------------------------
    def _emit_health(self, now: float) -> None:
        if self.telemetry is None:
            return
        if now - self._last_health < 1.0 and self.sup.version == self._health_version:
            return
        self._last_health = now
        self._health_version = self.sup.version
        sev = self.sup.severity()
        c = self.dev.servos.counters
        self.telemetry("health", m.HealthTelemetry(
            state=self.state_hint(sev), max_temperature_c=max(self.temperatures),
            voltage_v=min(self.voltages), faults=self.sup.fault_list()[:20],
            counters={"ticks": self.timing.ticks, "tick_overruns": self.timing.overruns,
                      "failed_reads": self.counters["failed_reads"], "servo_rx_timeouts": c.rx_timeouts,
                      "servo_retries": c.retries, "actuator_errors": self.counters["actuator_errors"],
                      "ahrs_errors": self.counters["ahrs_errors"],
                      **{f"mocap_{k}": v for k, v in self.dev.mocap.counters().items()}}))

    state_hint: Callable = staticmethod(lambda sev: sev[0] if sev else IDLE)
