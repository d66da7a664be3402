"""Run the device emulators in one process that share one PhysicalState; control them over stdin.

Prints one JSON line {"servos": PATH, "actuators": PATH, "ahrs": PATH, "mocap": ENDPOINT} once
everything serves (mocap: a NatNet server "udp/H:P", or with --mocap-protocol qualisys a QTM RT
server "tcp/H:P"), then reads one JSON command per line on stdin,
    {"device": "servos", "fault": "overheat", "ids": [3], "temperature_c": 85}
and answers one JSON line {"ok": true, ...} or {"ok": false, "error": "..."} on stdout. Serves
until SIGINT/SIGTERM (stdin closing does not stop it).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading

from common.lifetime import StopSignals

from testbed.actuator_emulator import ActuatorBoardEmulator
from testbed.ahrs_emulator import AhrsEmulator
from testbed.natnet_emulator import NatNetEmulator
from testbed.physical_state import StillRobot
from testbed.qtm_emulator import QtmEmulator
from testbed.pty import PtyPort
from testbed.servo_emulator import ServoBusEmulator, ServoEmulatorServer

DEVICES = ("servos", "actuators", "ahrs", "mocap")
MOCAP_PROTOCOLS = ("natnet", "qualisys")


class EmulatorHost:
    """The chosen emulators, started; `inject(device, fault, **kw)` routes a fault to one of them."""

    def __init__(self, directory: str, devices=DEVICES, state=None, stuck_window_s: float = 2.0,
                 mocap_rate_hz: float = 100.0, rigid_body_id: int = 1, mocap_protocol: str = "natnet",
                 qtm_body: str = "dyret") -> None:
        unknown = set(devices) - set(DEVICES)
        if unknown:
            raise ValueError(f"unknown device(s) {sorted(unknown)}; choose from {', '.join(DEVICES)}")
        if mocap_protocol not in MOCAP_PROTOCOLS:
            raise ValueError(f"unknown mocap protocol {mocap_protocol!r}; choose from {', '.join(MOCAP_PROTOCOLS)}")
        self.state = state or StillRobot()
        self.devices: dict = {}
        if "servos" in devices:
            self.devices["servos"] = ServoEmulatorServer(ServoBusEmulator(self.state), PtyPort(os.path.join(directory, "servos"))).start()
        if "actuators" in devices:
            self.devices["actuators"] = ActuatorBoardEmulator(PtyPort(os.path.join(directory, "actuators")), self.state,
                                                              stuck_window_s=stuck_window_s).start()
        if "ahrs" in devices:
            self.devices["ahrs"] = AhrsEmulator(PtyPort(os.path.join(directory, "ahrs")), self.state).start()
        if "mocap" in devices and mocap_protocol == "qualisys":
            self.devices["mocap"] = QtmEmulator(self.state, (qtm_body,), qtm_body, mocap_rate_hz).start()
        elif "mocap" in devices:
            self.devices["mocap"] = NatNetEmulator(self.state, rigid_body_id, mocap_rate_hz).start()

    def endpoints(self) -> dict[str, str]:
        out = {}
        for name, dev in self.devices.items():
            out[name] = dev.endpoint if name == "mocap" else dev.port.path
        return out

    def inject(self, device: str, fault: str, **kw) -> dict:
        if device not in self.devices:
            raise ValueError(f"device {device!r} is not running; running: {', '.join(self.devices)}")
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
    parser.add_argument("--mocap-protocol", choices=MOCAP_PROTOCOLS, default="natnet",
                        help="motion capture served: OptiTrack NatNet (UDP) or Qualisys QTM RT (TCP)")
    parser.add_argument("--qtm-body", default="dyret", metavar="NAME", help="QTM 6DOF body name of the robot")


def serve(args: argparse.Namespace) -> int:
    directory = args.dir or tempfile.mkdtemp(prefix="dyret-emulate-")
    os.makedirs(directory, exist_ok=True)
    devices = [d.strip() for d in args.devices.split(",") if d.strip()]
    try:
        host = EmulatorHost(directory, devices, StillRobot(actuator_speed_mm_s=args.actuator_speed),
                            stuck_window_s=args.stuck_window, mocap_rate_hz=args.mocap_rate,
                            rigid_body_id=args.rigid_body_id, mocap_protocol=args.mocap_protocol,
                            qtm_body=args.qtm_body)
    except ValueError as e:
        print(f"dyret emulate: {e}", file=sys.stderr)
        return 2
    stop = StopSignals()
    print(json.dumps(host.endpoints()), flush=True)
    threading.Thread(target=serve_commands, args=(host, sys.stdin, sys.stdout), daemon=True).start()
    stop.wait()
    host.stop()
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m testbed.host", description=__doc__)
    add_arguments(parser)
    return serve(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
