"""Start the emulator host (testbed.host) in a subprocess, so the SDK's busy-wait cannot starve the
emulators (nor MuJoCo, with physics), and drive it over its stdin.

    with EmulatorProcess(devices=("servos",)) as emu:
        bus = ServoBus(emu.paths["servos"])
        emu.inject("servos", "overheat", ids=[3], temperature_c=85)

    emu = EmulatorProcess(body=True, physics=True)    # what `dyret robot --emulate --physics` runs on
    cfg = with_endpoints(cfg, emu.tables)             # robot_agent.agent_config
    emu.inject("body", "reset")
"""

from __future__ import annotations

import json
import select
import shutil
import subprocess
import sys
import tempfile
import threading

from common.edge.lifetime import child_environment
from testbed.host import DEVICES, MocapOptions, device_tables


class EmulatorError(RuntimeError):
    pass


class EmulatorProcess:
    """The emulators in a subprocess. `paths` are their endpoints as `dyret emulate` prints them,
    `tables` the robot.toml device tables that reach them. body: the "body" pseudo-device
    (testbed.body); physics: the physical state is the MuJoCo model on `surface` (testbed.hil)."""

    def __init__(self, devices=DEVICES, *, body: bool = False, physics: bool = False, surface: str = "A",
                 directory: str | None = None, stuck_window_s: float = 2.0, actuator_speed_mm_s: float = 1.0,
                 mocap_rate_hz: float = 100.0, mocap_protocol: str = "natnet", rigid_body_id: int = 1,
                 qtm_body: str = "dyret", start_timeout_s: float = 30.0) -> None:
        self.directory = directory or tempfile.mkdtemp(prefix="dyret-emu-")
        self._own_directory = directory is None  # made here: removed again by stop()
        cmd = [sys.executable, "-m", "testbed.host", "--dir", self.directory,
               "--devices", ",".join(devices), "--stuck-window", str(stuck_window_s),
               "--actuator-speed", str(actuator_speed_mm_s), "--mocap-rate", str(mocap_rate_hz),
               "--mocap-protocol", mocap_protocol, "--rigid-body-id", str(rigid_body_id), "--qtm-body", qtm_body,
               "--surface", surface] + (["--body"] if body else []) + (["--physics"] if physics else [])
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
                                     env={**child_environment(), "PYTHONUNBUFFERED": "1"})
        self._lock = threading.Lock()
        ready, _, _ = select.select([self.proc.stdout], [], [], start_timeout_s)
        line = self.proc.stdout.readline() if ready else ""
        if not line:
            if ready:
                raise EmulatorError(f"emulator process exited with {self.proc.wait()} before printing its endpoints")
            self.stop()
            raise EmulatorError(f"emulator process printed no endpoints within {start_timeout_s:g} s")
        self.paths: dict[str, str] = json.loads(line)
        self.tables: dict[str, dict] = device_tables(self.paths, mocap_protocol,
                                                     MocapOptions(mocap_rate_hz, rigid_body_id, qtm_body))

    def inject(self, device: str, fault: str, **kw) -> dict:
        """Send one fault command and wait for its answer; EmulatorError if it was refused."""
        with self._lock:  # one command, one answer: callers on several threads must not interleave
            self.proc.stdin.write(json.dumps({"device": device, "fault": fault, **kw}) + "\n")
            self.proc.stdin.flush()
            reply = json.loads(self.proc.stdout.readline())
        if not reply.get("ok"):
            raise EmulatorError(reply.get("error", "refused"))
        return reply

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._own_directory:
            shutil.rmtree(self.directory, ignore_errors=True)

    def __enter__(self) -> "EmulatorProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
