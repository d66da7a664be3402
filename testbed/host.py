"""Run the device emulators in one process that share one physical state; control them over stdin.

This is `dyret emulate`, and the subprocess testbed.launcher.EmulatorProcess starts for the tests
and `dyret robot --emulate`. Prints one JSON line {"servos": PATH, "actuators": PATH, "ahrs": PATH,
"mocap": ENDPOINT} once everything serves (mocap: a NatNet server "udp/H:P", or with
--mocap-protocol qualisys a QTM RT server "tcp/H:P"), then reads one JSON command per line on stdin,
    {"device": "servos", "fault": "overheat", "ids": [3], "temperature_c": 85}
and answers one JSON line {"ok": true, ...} or {"ok": false, "error": "..."} on stdout. Serves
until SIGINT/SIGTERM (stdin closing does not stop it). With --body the "body" pseudo-device
(testbed.body) answers too; with --physics the physical state is the MuJoCo model stepped in real
time (testbed.hil), otherwise a still robot on a stand (testbed.physical_state).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import threading
from dataclasses import dataclass
from typing import Callable

from common.edge.lifetime import StopSignals, die_with_parent

from testbed.actuator_emulator import ActuatorBoardEmulator
from testbed.ahrs_emulator import AhrsEmulator
from testbed.body import BodyDevice
from testbed.natnet_emulator import NatNetEmulator
from testbed.physical_state import StillRobot
from testbed.pty import PtyPort
from testbed.qtm_emulator import QtmEmulator
from testbed.servo_emulator import ServoBusEmulator, ServoEmulatorServer

DEVICES = ("servos", "actuators", "ahrs", "mocap")
SERIAL_DEVICES = ("servos", "actuators", "ahrs")  # served on pseudo-terminals: robot.toml's `port`


@dataclass(frozen=True)
class MocapOptions:
    rate_hz: float = 100.0
    rigid_body_id: int = 1  # natnet: the robot's rigid body
    qtm_body: str = "dyret"  # qualisys: the robot's 6DOF body name


@dataclass(frozen=True)
class MocapEmulator:
    """How the host serves one motion-capture protocol of robot_agent.devices.mocap's registry."""

    start: Callable[..., object]  # (physical state, MocapOptions) -> a started emulator with .endpoint
    table: Callable[[str, MocapOptions], dict]  # (its endpoint, options) -> the [mocap] table that reaches it


MOCAP_EMULATORS = {
    "natnet": MocapEmulator(
        lambda state, o: NatNetEmulator(state, o.rigid_body_id, o.rate_hz).start(),
        lambda endpoint, o: {"source": "natnet", "server": endpoint, "rigid_body_id": o.rigid_body_id}),
    "qualisys": MocapEmulator(
        lambda state, o: QtmEmulator(state, (o.qtm_body,), o.qtm_body, o.rate_hz).start(),
        lambda endpoint, o: {"source": "qualisys", "server": endpoint, "body_name": o.qtm_body}),
}


def device_tables(endpoints: dict[str, str], mocap_protocol: str = "natnet",
                  mocap: MocapOptions = MocapOptions()) -> dict[str, dict]:
    """The robot.toml device tables that reach emulators serving at `endpoints` (what
    robot_agent.agent_config.with_endpoints takes)."""
    tables = {name: {"port": endpoints[name]} for name in SERIAL_DEVICES if name in endpoints}
    if "mocap" in endpoints:
        tables["mocap"] = MOCAP_EMULATORS[mocap_protocol].table(endpoints["mocap"], mocap)
    return tables


class EmulatorHost:
    """The chosen emulators, started; `inject(device, fault, **kw)` routes a fault to one of them.

    body: also the "body" pseudo-device (testbed.body) between the emulators and `state`."""

    def __init__(self, directory: str, devices=DEVICES, state=None, *, body: bool = False,
                 stuck_window_s: float = 2.0, mocap_rate_hz: float = 100.0, rigid_body_id: int = 1,
                 mocap_protocol: str = "natnet", qtm_body: str = "dyret") -> None:
        unknown = set(devices) - set(DEVICES)
        if unknown:
            raise ValueError(f"unknown device(s) {sorted(unknown)}; choose from {', '.join(DEVICES)}")
        if mocap_protocol not in MOCAP_EMULATORS:
            raise ValueError(f"unknown mocap protocol {mocap_protocol!r}; choose from {', '.join(MOCAP_EMULATORS)}")
        state = state or StillRobot()
        self.body = BodyDevice(state) if body else None
        self.state = self.body or state
        self.mocap_protocol = mocap_protocol
        self.mocap_options = MocapOptions(mocap_rate_hz, rigid_body_id, qtm_body)
        self.devices: dict = {}
        if "servos" in devices:
            self.devices["servos"] = ServoEmulatorServer(ServoBusEmulator(self.state), PtyPort(os.path.join(directory, "servos"))).start()
        if "actuators" in devices:
            self.devices["actuators"] = ActuatorBoardEmulator(PtyPort(os.path.join(directory, "actuators")), self.state,
                                                              stuck_window_s=stuck_window_s).start()
        if "ahrs" in devices:
            self.devices["ahrs"] = AhrsEmulator(PtyPort(os.path.join(directory, "ahrs")), self.state).start()
        if "mocap" in devices:
            self.devices["mocap"] = MOCAP_EMULATORS[mocap_protocol].start(self.state, self.mocap_options)

    def endpoints(self) -> dict[str, str]:
        out = {}
        for name, dev in self.devices.items():
            out[name] = dev.endpoint if name == "mocap" else dev.port.path
        return out

    def tables(self) -> dict[str, dict]:
        """The robot.toml device tables that reach these emulators."""
        return device_tables(self.endpoints(), self.mocap_protocol, self.mocap_options)

    def inject(self, device: str, fault: str, **kw) -> dict:
        if device == "body" and self.body is not None:
            return self.body.inject(fault, **kw)
        if device not in self.devices:
            running = list(self.devices) + (["body"] if self.body is not None else [])
            raise ValueError(f"device {device!r} is not running; running: {', '.join(running)}")
        return self.devices[device].inject(fault, **kw)

    def stop(self) -> None:
        for dev in self.devices.values():
            dev.stop()


def serve_commands(host: EmulatorHost, lines, out) -> None:
    for line in lines:
        line = line.strip()
        if not line:
            continue
        try:
            cmd = json.loads(line)
            if not isinstance(cmd, dict) or "device" not in cmd or "fault" not in cmd:
                raise ValueError('a command is a JSON object with "device" and "fault"')
            device, fault = cmd.pop("device"), cmd.pop("fault")
            reply = {"ok": True, **host.inject(device, fault, **cmd)}
        except (ValueError, TypeError, KeyError) as e:
            reply = {"ok": False, "error": str(e)}
        out.write(json.dumps(reply) + "\n")
        out.flush()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dir", default=None, help="directory for the device symlinks (default: a new temporary one)")
    parser.add_argument("--devices", default=",".join(DEVICES), help="comma-separated subset of " + ", ".join(DEVICES))
    parser.add_argument("--stuck-window", type=float, default=2.0, metavar="S",
                        help="actuator board stuck-motor detection window (firmware: 2 s)")
    parser.add_argument("--actuator-speed", type=float, default=1.0, metavar="MM_S", help="leg actuator speed")
    parser.add_argument("--mocap-rate", type=float, default=100.0, metavar="HZ", help="motion-capture frame rate")
    parser.add_argument("--rigid-body-id", type=int, default=1, help="NatNet rigid body id of the robot")
    parser.add_argument("--mocap-protocol", choices=tuple(MOCAP_EMULATORS), default="natnet",
                        help="motion capture served: OptiTrack NatNet (UDP) or Qualisys QTM RT (TCP)")
    parser.add_argument("--qtm-body", default="dyret", metavar="NAME", help="QTM 6DOF body name of the robot")
    parser.add_argument("--body", action="store_true",
                        help='also the "body" pseudo-device: inspect servo goals, tilt, drift, reset (testbed.body)')
    parser.add_argument("--physics", action="store_true", help="physical state from the MuJoCo model (the sim extra)")
    parser.add_argument("--surface", default="A", help="simulated surface (with --physics)")


def physical_state(args: argparse.Namespace):
    """The still robot, or with --physics the MuJoCo model stepped in real time (started)."""
    if args.physics:
        from testbed.hil import MujocoState  # lazy: MuJoCo is the sim extra, the emulators need only the robot one

        return MujocoState(surface=args.surface, actuator_speed_mm_s=args.actuator_speed).start()
    return StillRobot(actuator_speed_mm_s=args.actuator_speed)


def serve(args: argparse.Namespace) -> int:
    directory = args.dir or tempfile.mkdtemp(prefix="dyret-emulate-")
    os.makedirs(directory, exist_ok=True)
    devices = [d.strip() for d in args.devices.split(",") if d.strip()]
    state = physical_state(args)
    try:
        try:
            host = EmulatorHost(directory, devices, state, body=args.body, stuck_window_s=args.stuck_window,
                                mocap_rate_hz=args.mocap_rate, rigid_body_id=args.rigid_body_id,
                                mocap_protocol=args.mocap_protocol, qtm_body=args.qtm_body)
        except ValueError as e:
            print(f"dyret emulate: {e}", file=sys.stderr)
            return 2
        stop = StopSignals()
        print(json.dumps(host.endpoints()), flush=True)
        threading.Thread(target=serve_commands, args=(host, sys.stdin, sys.stdout), daemon=True).start()
        stop.wait()
        host.stop()
        return 0
    finally:
        if hasattr(state, "stop"):
            state.stop()
        if not args.dir:  # made here for the endpoints' links: gone with them
            shutil.rmtree(directory, ignore_errors=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m testbed.host", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    args = parser.parse_args(argv)
    die_with_parent()  # started by an EmulatorProcess: end with it, even when it is SIGKILLed
    return serve(args)


if __name__ == "__main__":
    raise SystemExit(main())
