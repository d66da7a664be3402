"""The rehearsal users run before the real robot: `dyret optimize --kind robot` evolves the
unchanged robot agent on emulated devices driven by MuJoCo (`dyret robot --emulate --physics`),
with no operator because the emulated robot resets itself; then an operator estop stops it."""

from __future__ import annotations

import subprocess
import sys

import pytest

from common import keys
from common import messages as m
from common.bus import request

from .conftest import wait_until

pytest.importorskip("mujoco")
pytest.importorskip("pymoo")

from optimizer_agent.store import RunStore  # noqa: E402


def test_optimize_kind_robot_evolves_the_hil_robot_then_estop(bus, tmp_path):
    flags = ["--connect", bus.endpoint, "--no-multicast-scouting"]
    robot = subprocess.Popen([sys.executable, "-m", "common.cli", "robot", "--emulate", "--physics",
                              "--actuator-speed", "50", "--id", "hil-opt", *flags],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        client = bus.connect()
        wait_until(lambda: list(client.liveliness().get(keys.agent("hil-opt"), timeout=1.0)), 60.0, 0.5)
        run = tmp_path / "hil"
        opt = subprocess.run([sys.executable, "-m", "common.cli", "optimize", "--kind", "robot", "--surface", "A",
                              "--population", "2", "--generations", "1", "--duration", "4", "--run-id", "hil",
                              "--out", str(run), "--no-report", "--agents-timeout", "60", *flags],
                             capture_output=True, text=True, timeout=300)
        assert opt.returncode == 0, opt.stdout + opt.stderr
        with RunStore.open(run, readonly=True) as store:
            rows = store.evaluations()
        assert [e["status"] for e in rows] == ["ok", "ok"]
        assert all(e["agent_kind"] == "robot" and e["agent_id"] == "hil-opt" for e in rows)
        assert all(e["has_traces"] and e["distance_m"] > 0.05 for e in rows)  # it walked
        stop = subprocess.run([sys.executable, "-m", "common.cli", "operator", "estop", "--agent", "hil-opt", *flags],
                              capture_output=True, text=True, timeout=60)
        assert stop.returncode == 0, stop.stderr
        wait_until(lambda: request(client, keys.state("hil-opt"), None, m.AgentState).state == "estopped", 10.0)
    finally:
        robot.terminate()
        try:
            robot.wait(15)
        except subprocess.TimeoutExpired:
            robot.kill()


def test_robot_without_self_reset_waits_for_the_operators_ready(bus, tmp_path):
    import threading
    import time

    from optimizer_agent.algorithm import AlgorithmConfig
    from optimizer_agent.run import EvolutionRun, RunSettings

    flags = ["--connect", bus.endpoint, "--no-multicast-scouting"]
    robot = subprocess.Popen([sys.executable, "-m", "common.cli", "robot", "--emulate", "--actuator-speed", "50",
                              "--id", "rb-ready", *flags], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        client = bus.connect()
        wait_until(lambda: list(client.liveliness().get(keys.agent("rb-ready"), timeout=1.0)), 60.0, 0.5)
        cfg = {"algorithm": AlgorithmConfig(population=2, generations=1, seed=1).to_dict(), "kind": "robot",
               "surface": "A"}
        store = RunStore.create(tmp_path / "ready", cfg, run_id="ready")
        run = EvolutionRun(bus.session, store, RunSettings(kind="robot", surface="A", duration_s=1.0,
                                                           agents_timeout_s=60))
        outcome = []
        t = threading.Thread(target=lambda: outcome.append(run.execute()), daemon=True)
        t.start()
        for k in range(2):
            waiting = wait_until(lambda: "ready" in run.status().waiting_for and run.status().waiting_for, 90.0, 0.2)
            assert "rb-ready is at the start pose" in waiting
            time.sleep(1.0)
            assert run.evaluations_done == k  # nothing walks before the operator says so
            rep = request(client, keys.run_operator("ready"), m.OperatorRequest(action="ready"), m.OperatorReply)
            assert rep.ok
            wait_until(lambda: run.evaluations_done == k + 1, 60.0, 0.2)
        t.join(60.0)
        assert outcome == ["finished"]
        assert [e["status"] for e in store.evaluations()] == ["ok", "ok"]
    finally:
        robot.terminate()
        try:
            robot.wait(15)
        except subprocess.TimeoutExpired:
            robot.kill()
