"""Real `dyret` processes for the fault and security tests: started with their output in files,
always cleaned up (terminate, then kill) by the `procs` fixture's finalizer."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

from common import keys

from tests.waiting import wait_until

ROOT = Path(__file__).resolve().parents[1]


def port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


class Procs:
    """The processes one test started; `close` stops every one of them, by its own pid."""

    def __init__(self, log_dir: Path):
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.started: list[tuple[str, subprocess.Popen]] = []

    def dyret(self, name: str, *args: str, cwd: Path | None = None) -> subprocess.Popen:
        """Start `dyret ARGS` (this interpreter, this source tree); output goes to LOG_DIR/name.log."""
        log = open(self.log_dir / f"{name}.log", "ab")
        env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1", "NO_COLOR": "1"}
        p = subprocess.Popen([sys.executable, "-m", "dyret.cli", *args], cwd=cwd or ROOT, stdout=log,
                             stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env)
        log.close()
        self.started.append((name, p))
        return p

    def log(self, name: str) -> str:
        path = self.log_dir / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def router(self, name: str, port: int, *args: str, cwd: Path | None = None) -> subprocess.Popen:
        """A `dyret router` process; returns once it accepts connections on 127.0.0.1:port."""
        p = self.dyret(name, "router", *args, cwd=cwd)
        wait_until(lambda: port_open(port) or p.poll() is not None, 20, what=f"router {name} on port {port}")
        assert p.poll() is None, f"router {name} exited with {p.returncode}:\n{self.log(name)}"
        return p

    @staticmethod
    def kill(p: subprocess.Popen, sig: int = signal.SIGKILL, timeout_s: float = 10) -> int:
        if p.poll() is None:
            p.send_signal(sig)
        return p.wait(timeout_s)

    def close(self) -> None:
        for _, p in reversed(self.started):
            if p.poll() is None:
                p.terminate()
        for _, p in reversed(self.started):
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


def run_dyret(*args: str, cwd: Path | None = None, timeout_s: float = 120, stdout=subprocess.PIPE,
              unbuffered: bool = True) -> subprocess.CompletedProcess:
    """Run `dyret ARGS` (this interpreter, this source tree) to its end; stderr (and stdout, unless
    given) captured as text."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NO_COLOR": "1"}
    env.pop("PYTHONUNBUFFERED", None)
    if unbuffered:
        env["PYTHONUNBUFFERED"] = "1"
    return subprocess.run([sys.executable, "-m", "dyret.cli", *args], cwd=cwd or ROOT, stdout=stdout,
                          stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, env=env, text=True,
                          timeout=timeout_s)


def one_line(stderr: str) -> str:
    """The one line a refused `dyret` command prints (no traceback); fails the test otherwise."""
    assert "Traceback" not in stderr, stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, stderr
    return lines[0]


@contextmanager
def hil_robot(bus, agent_id: str, surface: str = "A", actuator_speed_mm_s: float = 50.0):
    """`dyret robot --emulate --physics` (the robot agent on emulated devices driven by MuJoCo) on
    bus, waited for until its liveliness token is there; terminated (then killed) at the end."""
    robot = subprocess.Popen([sys.executable, "-m", "dyret.cli", "robot", "--emulate", "--physics", "--surface", surface,
                              "--actuator-speed", str(actuator_speed_mm_s), "--id", agent_id, "--connect", bus.endpoint,
                              "--no-multicast-scouting"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        client = bus.connect()
        wait_until(lambda: list(client.liveliness().get(keys.agent(agent_id), timeout=1.0)), 60.0, 0.5)
        yield robot
    finally:
        robot.terminate()
        try:
            robot.wait(15)
        except subprocess.TimeoutExpired:
            robot.kill()
