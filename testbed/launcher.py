"""Start the emulators in a subprocess (so the SDK's busy-wait cannot starve them) and drive them.

    with EmulatorProcess(devices=("servos",)) as emu:
        bus = ServoBus(emu.paths["servos"])
        emu.inject("servos", "overheat", ids=[3], temperature_c=85)
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile

from testbed.host import DEVICES


class EmulatorError(RuntimeError):
    pass


class EmulatorProcess:
    def __init__(self, devices=DEVICES, directory: str | None = None, stuck_window_s: float = 2.0,
                 actuator_speed_mm_s: float = 1.0, mocap_rate_hz: float = 100.0, start_timeout_s: float = 10.0) -> None:
        self.directory = directory or tempfile.mkdtemp(prefix="dyret-emu-")
        cmd = [sys.executable, "-m", "testbed.host", "--dir", self.directory,
               "--devices", ",".join(devices), "--stuck-window", str(stuck_window_s),
               "--actuator-speed", str(actuator_speed_mm_s), "--mocap-rate", str(mocap_rate_hz)]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})
        line = self.proc.stdout.readline()
        if not line:
            raise EmulatorError(f"emulator process exited with {self.proc.wait()} before printing its endpoints")
        self.paths: dict[str, str] = json.loads(line)

    def inject(self, device: str, fault: str, **kw) -> dict:
        """Send one fault command and wait for its answer; EmulatorError if it was refused."""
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

    def __enter__(self) -> "EmulatorProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
