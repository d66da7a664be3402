"""The robot's four devices opened from the configuration, as the control loop uses them.

Only the control-loop thread touches the serial drivers (dynamixel-sdk's port is not thread-safe).
The motion-capture source runs its own receive thread; the Recording sources also keep every pose
they receive (not only the latest) so an evaluation's trace has the full 100 Hz.
"""

from __future__ import annotations

import collections
import threading
from dataclasses import dataclass

from common import hardware as hw
from robot_agent.devices.servos import control_table as ct
from robot_agent.devices.actuators.board import ActuatorBoard
from robot_agent.devices.ahrs.driver import Ahrs
from robot_agent.devices.mocap.sources import NatNetSource, PoseSample, QualisysSource, ZenohPoseSource
from robot_agent.devices.servos.bus import PidGains, ServoBus

from robot_agent.agent_config import AgentConfig

POSE_BUFFER = 4096  # poses kept between two drains (40 s at 100 Hz)


class _Recording:
    """Mixin for a mocap source: every valid pose also goes into a bounded buffer."""

    def _init_recording(self) -> None:
        self._buffer: collections.deque[PoseSample] = collections.deque(maxlen=POSE_BUFFER)
        self._buffer_lock = threading.Lock()

    def put(self, sample: PoseSample) -> None:
        super().put(sample)  # type: ignore[misc]
        if sample.valid:
            with self._buffer_lock:
                self._buffer.append(sample)

    def drain(self) -> list[PoseSample]:
        """The poses received since the last drain, oldest first."""
        with self._buffer_lock:
            out = list(self._buffer)
            self._buffer.clear()
        return out


class RecordingNatNet(_Recording, NatNetSource):
    def __init__(self, *a, **kw):
        self._init_recording()
        super().__init__(*a, **kw)


class RecordingQualisys(_Recording, QualisysSource):
    def __init__(self, *a, **kw):
        self._init_recording()
        super().__init__(*a, **kw)


class RecordingZenohPose(_Recording, ZenohPoseSource):
    def __init__(self, *a, **kw):
        self._init_recording()
        super().__init__(*a, **kw)


class NoPose(_Recording):
    """mocap.source = "none": never a pose (evaluations are then invalid: stale motion capture)."""

    def __init__(self) -> None:
        self._init_recording()

    def start(self) -> None: ...
    def stop(self) -> None: ...
    def latest(self):
        return None

    def age_s(self, now=None) -> float:
        return float("inf")

    def counters(self) -> dict[str, int]:
        return {}


@dataclass
class Devices:
    servos: ServoBus
    actuators: ActuatorBoard
    ahrs: Ahrs
    mocap: object  # a _Recording pose source


def pid_for(cfg: AgentConfig) -> dict[int, PidGains]:
    p = cfg.pid
    gains = {"coxa": p.coxa_p, "femur": p.femur_p, "tibia": p.tibia_p}
    return {sid: PidGains(gains[hw.joint_of(k)], 0.0, p.d) for k, sid in enumerate(cfg.devices.servos.ids)}


def open_devices(cfg: AgentConfig, session=None) -> Devices:
    """Open and configure every device; raises the driver's error naming the device that failed."""
    d = cfg.devices
    ids = list(d.servos.ids)
    servos = ServoBus(d.servos.port, d.servos.baudrate, ids=ids,
                      models={sid: ct.expected_model(k) for k, sid in enumerate(ids)},
                      latency_timer_ms=d.servos.latency_timer_ms)
    servos.open()
    opened: list = []
    try:
        servos.check_servos()
        servos.configure(pid_for(cfg))
        servos.read_hardware_errors()
        actuators = ActuatorBoard(d.actuators.port, d.actuators.baudrate)
        actuators.open()
        opened.append(actuators)
        actuators.wait_connected(5.0)
        ahrs = Ahrs(d.ahrs.port, d.ahrs.baudrate, d.ahrs.rate_hz)
        ahrs.open()
        opened.append(ahrs)
        if d.mocap.source == "natnet":
            mocap = RecordingNatNet.from_endpoint(d.mocap.server, d.mocap.rigid_body_id, d.mocap.local_address)
        elif d.mocap.source == "qualisys":
            mocap = RecordingQualisys.from_endpoint(d.mocap.server, d.mocap.body_name, d.mocap.body_index)
        elif d.mocap.source == "zenoh":
            if session is None:
                raise RuntimeError("mocap.source = 'zenoh' needs the agent's zenoh session")
            mocap = RecordingZenohPose(session, d.mocap.zenoh_key)
        elif d.mocap.source == "none":
            mocap = NoPose()
        else:
            raise RuntimeError(f"mocap.source {d.mocap.source!r} is not supported by the agent "
                               "(use natnet, qualisys, zenoh or none)")
        mocap.start()  # QualisysSource: raises QualisysError if QTM has no such body
    except BaseException:
        servos.close()
        for dev in opened:
            try:
                dev.close()
            except Exception:  # noqa: BLE001 - already failing: report the first error
                pass
        raise
    return Devices(servos, actuators, ahrs, mocap)


def close_devices(dev: Devices) -> None:
    """Torque off first (the one that matters), then everything else, each best effort."""
    for fn in (lambda: dev.servos.close(torque_off=True), dev.actuators.close, dev.ahrs.close, dev.mocap.stop):
        try:
            fn()
        except Exception:  # noqa: BLE001 - shutting down: keep going
            pass
