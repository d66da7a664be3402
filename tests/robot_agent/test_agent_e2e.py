"""The robot agent end to end on emulated devices, over zenoh through the shared EvaluatorEdge:
info, state, an evaluation with progress phases and traces, the result kept until acknowledged,
the optimizer vanishing mid-evaluation, estop as a bare put, and `dyret robot --emulate` as a
process that switches torque off on SIGTERM."""

from __future__ import annotations

import collections
import os
import signal
import subprocess
import sys

import pytest

from common import foot_paths, keys
from common import messages as m
from common.edge.bus import free_tcp_port, loopback_options, open_session, request as bus_request
from robot_agent.agent import RobotAgent

from tests.waiting import wait_until

from .helpers import agent_config_for, clear_faults, request, testbed, ticks_pass  # noqa: F401

pytestmark = pytest.mark.timeout(120)
AID = "robot-test"


@pytest.fixture
def bus_agent(testbed):
    clear_faults(testbed)
    port = free_tcp_port()
    server = open_session(loopback_options(listen_port=port))
    agent = RobotAgent(agent_config_for(), server, emulator=testbed).start()
    wait_until(lambda: agent.core.loop.torque_on)
    clients = []

    def connect():
        s = open_session(loopback_options(connect_ports=(port,)))
        clients.append(s)
        wait_until(lambda: list(s.liveliness().get(keys.agent(AID), timeout=1.0)))
        return s

    yield agent, connect
    agent.close()
    for s in clients:
        try:
            s.close()
        except Exception:  # noqa: BLE001 - some tests close their own
            pass
    server.close()


def _result(client, eval_id: str, timeout_s: float = 30.0) -> m.ResultReply:
    return wait_until(lambda: (r := bus_request(client, keys.eval_result(AID, eval_id), None, m.ResultReply))
                      .state == "done" and r, timeout_s, 0.1)


@pytest.mark.slow
def test_evaluation_over_zenoh_with_progress_traces_and_ack(bus_agent):
    agent, connect = bus_agent
    client = connect()
    info = bus_request(client, keys.info(AID), None, m.AgentInfo)
    assert (info.kind, info.can_self_reset) == ("robot", False)
    assert bus_request(client, keys.state(AID), None, m.AgentState).state == "idle"
    seen, telemetry = [], collections.Counter()
    client.declare_subscriber(keys.eval_updates(AID, "e-bus-1"), lambda s: seen.append(
        m.decode_one_of((m.EvaluationProgress, m.EvaluationResult), s.payload)))
    client.declare_subscriber(f"{keys.agent(AID)}/telemetry/*",
                              lambda s: telemetry.update([str(s.key_expr).rsplit("/", 1)[-1]]))
    health, joints = [], []
    client.declare_subscriber(keys.telemetry(AID, "health"), lambda s: health.append(
        m.decode(m.HealthTelemetry, s.payload, s.encoding)))
    client.declare_subscriber(keys.telemetry(AID, "joints"), lambda s: joints.append(
        m.decode(m.JointTelemetry, s.payload, s.encoding)))
    assert bus_request(client, keys.command(AID, "ready"), m.SimpleCommand(reason="at the start"), m.CommandReply).ok
    rep = bus_request(client, keys.eval_submit(AID), request("e-bus-1", duration_s=1.0), m.SubmitReply)
    assert rep.accepted, rep.reason
    again = bus_request(client, keys.eval_submit(AID), request("e-bus-1", duration_s=1.0), m.SubmitReply)
    assert again.accepted and again.reason == "already known"  # idempotent
    res = _result(client, "e-bus-1").result
    assert res.status == "ok" and res.agent_kind == "robot"
    assert res.traces is not None and len(res.traces.imu_t) >= 80 and len(res.traces.pose_t) >= 80
    fp = res.foot_paths  # from the servos' positions through common.kinematics, at 25 Hz
    assert fp is not None and 20 <= len(fp.t) <= 26 and len(fp.measured) == len(fp.commanded) == len(fp.t)
    assert all(e < 60.0 for e in foot_paths.error_mm(fp).values()), foot_paths.error_mm(fp)
    # a still robot walks to the limit (1 s here, not the default 10 s); in wall time, longer when loaded
    assert 0.9 <= res.duration_s < 10.0
    phases = [x.phase for x in seen if isinstance(x, m.EvaluationProgress)]
    for ph in ("reconfiguring", "posing", "ready_wait", "walking"):
        assert ph in phases
    wait_until(lambda: any(isinstance(x, m.EvaluationResult) for x in seen))
    assert {"joints", "imu", "pose", "legs", "health"} <= set(telemetry)
    assert joints and all(j.pwm is not None and len(j.pwm) == 12 for j in joints)  # the duty the power needs
    counters = health[-1].counters  # the motion-capture source's counters are in health
    assert counters["mocap_frames"] > 0 and counters["mocap_send_errors"] == counters["mocap_foreign_frames"] == 0
    ack = bus_request(client, keys.eval_result(AID, "e-bus-1"), m.ResultQuery(ack=True), m.ResultReply)
    assert ack.state == "done"
    assert bus_request(client, keys.eval_result(AID, "e-bus-1"), None, m.ResultReply).state == "acknowledged"


@pytest.mark.slow
def test_optimizer_disappearing_mid_evaluation_keeps_the_result(bus_agent):
    agent, connect = bus_agent
    client = connect()
    bus_request(client, keys.command(AID, "ready"), m.SimpleCommand(), m.CommandReply)
    assert bus_request(client, keys.eval_submit(AID), request("e-gone", duration_s=1.0), m.SubmitReply).accepted
    wait_until(lambda: agent.core.state()[0] in ("posing", "walking"))
    client.close()  # the optimizer is gone
    wait_until(lambda: agent.core.state()[0] == "idle", 30.0)
    later = connect()
    res = _result(later, "e-gone").result
    assert res.status == "ok"
    goals = agent.emulator.inject("body", "inspect")
    ticks_pass(agent.core, 25)  # half a second of ticks in which nothing may move
    assert agent.emulator.inject("body", "inspect")["goals"] == goals["goals"]  # nothing more moves


@pytest.mark.slow
def test_estop_as_a_bare_put_and_status_shows_estopped(bus_agent):
    agent, connect = bus_agent
    client = connect()
    client.put(keys.command(AID, "estop"), b"")
    wait_until(lambda: agent.core.state()[0] == "estopped")
    wait_until(lambda: bus_request(client, keys.state(AID), None, m.AgentState).state == "estopped")
    rep = bus_request(client, keys.eval_submit(AID), request("e-after-estop"), m.SubmitReply)
    assert not rep.accepted and "estopped" in rep.reason
    assert bus_request(client, keys.command(AID, "reset"), m.SimpleCommand(), m.CommandReply).ok
    wait_until(lambda: agent.core.state()[0] == "idle")


@pytest.mark.slow
def test_dyret_robot_emulate_runs_and_sigterm_turns_torque_off(tmp_path):
    port = free_tcp_port()
    proc = subprocess.Popen([sys.executable, "-m", "dyret.cli", "robot", "--emulate", "--id", "robot-proc",
                             "--listen", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        line = proc.stdout.readline()
        assert "running on emulated devices" in line, line + proc.stdout.read() if proc.poll() is not None else line
        client = open_session(loopback_options(connect_ports=(port,)))
        try:
            info = wait_until(lambda: bus_request(client, keys.info("robot-proc"), None, m.AgentInfo, 2.0))
            assert info.kind == "robot"
        finally:
            client.close()
        proc.send_signal(signal.SIGTERM)
        out = proc.communicate(timeout=20)[0]
        assert proc.returncode == 0 and "torque off" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
