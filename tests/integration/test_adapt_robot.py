"""`dyret adapt --agent ID` on the hardware-in-the-loop robot agent (`dyret robot --emulate --physics`:
the unchanged robot agent on emulated devices driven by MuJoCo): the archive comes from simulated
runs, the evaluations are the robot's, and every one carries the robot's own terrain descriptor."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.procs import hil_robot

pytest.importorskip("mujoco")
pytest.importorskip("pymoo")
pytest.importorskip("sklearn")

from optimizer_agent.store import RunStore  # noqa: E402

pytestmark = pytest.mark.slow  # adapt end to end on the HIL robot


def dyret(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "dyret.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def test_adapt_runs_end_to_end_on_the_hil_robot(bus, tmp_path):
    p = dyret("evolve", "--surface", "A", "--population", "4", "--generations", "1", "--agents", "1", "--no-rrd",
              "--no-report", "--duration", "2", "--seed", "1", "--out", tmp_path / "sim-a", "--run-id", "sim-a")
    assert p.returncode == 0, p.stdout + p.stderr
    assert dyret("archive", "build", tmp_path / "sim-a", "--out", tmp_path / "archive.sqlite").returncode == 0
    flags = ["--connect", bus.endpoint, "--no-multicast-scouting"]
    with hil_robot(bus, "hil-adapt", surface="B"):
        run = tmp_path / "adapt"
        p = dyret("adapt", "--agent", "hil-adapt", "--archive", tmp_path / "archive.sqlite", "--budget", "3",
                  "--batch", "1", "--seeds", "1", "--duration", "3", "--out", run, "--run-id", "hil-adapt",
                  "--agents-timeout", "60", "--no-report", *flags)
        assert p.returncode == 0, p.stdout + p.stderr
    with RunStore.open(run, readonly=True) as store:
        rows = store.evaluations()
        assert store.finished and store.config["kind"] == "robot" and store.config["surface"] == "B"
    assert len(rows) == 3 and all(e["agent_id"] == "hil-adapt" and e["agent_kind"] == "robot" for e in rows)
    assert all(e["surface"] == "B" for e in rows)
    assert rows[0]["status"] == "ok" and rows[0]["terrain"] is not None  # the probe, described by the robot
