"""The robot's four devices opened from the configuration, as the control loop uses them.

Only the control-loop thread touches the serial drivers (dynamixel-sdk's port is not thread-safe).
The motion-capture source, opened through the registry of robot_agent.devices.mocap, runs its own
receive thread and keeps every pose it receives (a Recording source), not only the latest, so an
evaluation's trace has the full 100 Hz.
"""

from __future__ import annotations

from dataclasses import dataclass

from common import hardware as hw
from robot_agent.agent_config import AgentConfig
from robot_agent.devices.actuators.board import ActuatorBoard
from robot_agent.devices.ahrs.driver import Ahrs
from robot_agent.devices.mocap import registry as mocap_registry
from robot_agent.devices.servos import control_table as ct
from robot_agent.devices.servos.bus import PidGains, ServoBus


@dataclass
class Devices:
    servos: ServoBus
    actuators: ActuatorBoard
    ahrs: Ahrs
    mocap: object  # a Recording pose source (robot_agent.devices.mocap.pose)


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
        mocap = mocap_registry.protocol(d.mocap.source).open(d.mocap, session)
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
