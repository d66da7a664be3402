"""The twin experiment once with the robot's own walks: the unchanged robot agent on emulated
devices driven by MuJoCo (`dyret robot --emulate --physics`) on a floor the fit never reads (B),
its walks a `dyret optimize --kind robot` run, and `dyret calibrate --from-runs` fitting them from
another built-in surface (A): the robot's traces (terrain descriptor, foot paths) are what it fits."""

from __future__ import annotations

import json
import math

import pytest

from common import keys
from sim_agent.surfaces import BUILTIN, load_surfaces

from tests.procs import Procs, run_dyret
from tests.waiting import wait_until


pytestmark = pytest.mark.slow  # an evolution on the HIL robot, then a fit


def test_calibrate_from_the_hil_robots_own_walks_moves_toward_its_floor(bus, tmp_path):
    flags = ["--connect", bus.endpoint, "--no-multicast-scouting"]
    procs = Procs(tmp_path / "logs")
    run = tmp_path / "robot-run"
    try:
        procs.dyret("robot", "robot", "--emulate", "--physics", "--surface", "B", "--actuator-speed", "50",
                    "--id", "hil-cal", *flags)
        client = bus.connect()
        wait_until(lambda: list(client.liveliness().get(keys.agent("hil-cal"), timeout=1.0)), 60.0, 0.5)
        p = run_dyret("optimize", "--kind", "robot", "--surface", "B", "--population", "4", "--generations", "1",
                      "--duration", "3", "--seed", "2", "--run-id", "hil-cal", "--out", str(run), "--no-report",
                      "--agents-timeout", "60", *flags, timeout_s=400)
        assert p.returncode == 0, p.stdout + p.stderr
    finally:
        procs.close()
    out = tmp_path / "fit.toml"
    p = run_dyret("calibrate", "--from-runs", str(run), "--surface", "lab", "--start", "A", "--free",
                  "contact_stiffness=300:30000:log", "--budget", "6", "--repeats", "1", "--folds", "2", "--agents",
                  "1", "--out", str(out), timeout_s=400)
    assert p.returncode == 0, p.stderr[-2000:]
    report = json.loads((tmp_path / "fit-report.json").read_text())
    assert report["kind"] == "robot" and report["floor"] == "B" and report["walks"] == 4
    # the robot's own traces: its terrain descriptor and the foot paths its mocap recorded
    assert report["error"]["walks_with_terrain"] == 4 and report["error"]["walks_with_foot_paths"] == 4
    assert report["all_walks"]["fitted"] < report["all_walks"]["start"]
    fitted = load_surfaces(out)["lab"].contact_stiffness
    truth, start = BUILTIN["B"].contact_stiffness, BUILTIN["A"].contact_stiffness
    assert abs(math.log(fitted / truth)) < abs(math.log(start / truth)), (fitted, truth, start)
