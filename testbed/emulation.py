"""The emulated robot the agent runs on with --emulate: every device emulator in one subprocess.

Same as `dyret emulate` (testbed.host) plus a "body" pseudo-device on the fault
channel, for tests and rehearsal:
  {"device": "body", "fault": "inspect"}   -> servo goals (rad, None = torque off) as the physical
                                              state last received them, how often they changed,
                                              and the monotonic time torque last went off everywhere
  {"device": "body", "fault": "tilt", "roll_deg": 80}   the AHRS reports the body rolled (a fall)
  {"device": "body", "fault": "drift", "speed_m_s": 0.5}  the mocap body moves forward
  {"device": "body", "fault": "reset"}     teleport back to the start (physics: the model)
  {"device": "body", "fault": "clear"}
With --physics the physical state is a MuJoCo model stepped in real time (testbed.hil).
CLOCK_MONOTONIC is system-wide on Linux, so times compare with the agent's time.monotonic().
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time

from common.lifetime import StopSignals

from testbed.host import EmulatorHost, add_arguments, serve_commands
from testbed.launcher import EmulatorError, EmulatorProcess
from testbed.physical_state import BodyPose, ImuSample, StillRobot

GRAVITY = 9.81


class Watched:
    """Wraps a PhysicalState: records the goals the servo emulator pushes and torque-off times."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self._lock = threading.Lock()
        self.goals: list = [None] * 12
        self.goal_changes = 0
        self.torque_off_at: float | None = None  # when the last servo went limp
        self.roll_rad = 0.0
        self.drift_m_s = 0.0
        self._drift_t0: float | None = None

    # PhysicalState
    def command_joints(self, now, goals_rad, max_speed_rad_s):
        with self._lock:
            goals = list(goals_rad)
            if goals != self.goals:
                self.goal_changes += 1
                if all(g is None for g in goals) and not all(g is None for g in self.goals):
                    self.torque_off_at = time.monotonic()
                self.goals = goals
        self.inner.command_joints(now, goals_rad, max_speed_rad_s)

    def joints(self, now):
        return self.inner.joints(now)

    def command_leg_lengths(self, now, goals_mm):
        self.inner.command_leg_lengths(now, goals_mm)

    def leg_lengths(self, now):
        return self.inner.leg_lengths(now)

    def imu(self, now):
        s = self.inner.imu(now)
        if not self.roll_rad:
            return s
        r = self.roll_rad
        return ImuSample((math.cos(r / 2), math.sin(r / 2), 0.0, 0.0),
                         (0.0, GRAVITY * math.sin(r), GRAVITY * math.cos(r)), (0.0, 0.0, 0.0))

    def body_pose(self, now):
        p = self.inner.body_pose(now)
        if not self.drift_m_s:
            return p
        if self._drift_t0 is None:
            self._drift_t0 = now
        x, y, z = p.position_m
        return BodyPose((x, y + self.drift_m_s * (now - self._drift_t0), z), p.quaternion)

    def inject(self, fault: str, **kw) -> dict:
        if fault == "inspect":
            with self._lock:
                return {"goals": self.goals, "goal_changes": self.goal_changes, "torque_off_at": self.torque_off_at,
                        "now": time.monotonic(), "lengths": self.inner.leg_lengths(time.monotonic())}
        if fault == "tilt":
            self.roll_rad = math.radians(float(kw.get("roll_deg", 80.0)))
        elif fault == "drift":
            self.drift_m_s, self._drift_t0 = float(kw.get("speed_m_s", 0.5)), None
        elif fault == "clear":
            self.roll_rad, self.drift_m_s, self._drift_t0 = 0.0, 0.0, None
        elif fault == "reset":
            if hasattr(self.inner, "reset_to_start"):
                self.inner.reset_to_start()
            self._drift_t0 = None
        else:
            raise ValueError(f"unknown body fault {fault!r}; one of inspect, tilt, drift, reset, clear")
        return {"fault": fault}


class TestbedHost(EmulatorHost):
    __test__ = False  # not a pytest class

    def __init__(self, directory, devices, state, **kw) -> None:
        self.watched = Watched(state)
        super().__init__(directory, devices, self.watched, **kw)

    def inject(self, device: str, fault: str, **kw) -> dict:
        if device == "body":
            return self.watched.inject(fault, **kw)
        return super().inject(device, fault, **kw)


def serve(args: argparse.Namespace) -> int:
    directory = args.dir or tempfile.mkdtemp(prefix="dyret-robot-emu-")
    os.makedirs(directory, exist_ok=True)
    devices = [d.strip() for d in args.devices.split(",") if d.strip()]
    if args.physics:
        from testbed.hil import MujocoState

        state = MujocoState(surface=args.surface, actuator_speed_mm_s=args.actuator_speed).start()
    else:
        state = StillRobot(actuator_speed_mm_s=args.actuator_speed)
    host = TestbedHost(directory, devices, state, stuck_window_s=args.stuck_window,
                       mocap_rate_hz=args.mocap_rate, rigid_body_id=args.rigid_body_id,
                       mocap_protocol=args.mocap_protocol, qtm_body=args.qtm_body)
    stop = StopSignals()
    print(json.dumps(host.endpoints()), flush=True)
    threading.Thread(target=serve_commands, args=(host, sys.stdin, sys.stdout), daemon=True).start()
    stop.wait()
    host.stop()
    if hasattr(state, "stop"):
        state.stop()
    return 0


class TestbedProcess(EmulatorProcess):
    """The emulators (with the "body" device) in a subprocess; `physics=True` for MuJoCo."""

    __test__ = False  # not a pytest class

    def __init__(self, *, physics: bool = False, surface: str = "A", stuck_window_s: float = 2.0,
                 actuator_speed_mm_s: float = 1.0, mocap_rate_hz: float = 100.0, directory: str | None = None,
                 start_timeout_s: float = 30.0) -> None:
        self.directory = directory or tempfile.mkdtemp(prefix="dyret-robot-emu-")
        cmd = [sys.executable, "-m", "testbed.emulation", "--dir", self.directory,
               "--stuck-window", str(stuck_window_s), "--actuator-speed", str(actuator_speed_mm_s),
               "--mocap-rate", str(mocap_rate_hz), "--surface", surface] + (["--physics"] if physics else [])
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self._lock = threading.Lock()
        line = self.proc.stdout.readline()
        if not line:
            raise EmulatorError(f"emulator process exited with {self.proc.wait()} before printing its endpoints")
        self.paths: dict[str, str] = json.loads(line)

    def inject(self, device: str, fault: str, **kw) -> dict:
        with self._lock:  # one command, one answer: callers on several threads must not interleave
            return super().inject(device, fault, **kw)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m testbed.emulation", description=__doc__)
    add_arguments(parser)
    parser.add_argument("--physics", action="store_true", help="physical state from the MuJoCo model")
    parser.add_argument("--surface", default="A", help="simulated surface (with --physics)")
    return serve(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
