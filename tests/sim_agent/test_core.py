"""SimCore (the EvaluatorCore of the simulation) directly and over a real Zenoh session on loopback."""

import numpy as np
import pytest

from common import energy
from common.commands import run as run_command
from common import keys
from common.edge import bus
from common import messages as m
from sim_agent import runner
from sim_agent.core import SimCore
from sim_agent.surfaces import get_surface
from tests.waiting import wait_until


def _request(params, **kw):
    return m.EvaluationRequest(eval_id=kw.pop("eval_id", "e1"), run_id="r1", individual_id="i1",
                               parameters=params, **kw)


@pytest.fixture()
def core():
    c = SimCore("sim-t", "A", config=runner.RunConfig(telemetry_every=10))
    yield c
    c.close()


def test_info_and_state(core):
    info = core.info()
    assert info.kind == "sim" and info.surface == "A" and info.can_self_reset
    assert info.measures_energy  # its results carry energy and cost of transport
    assert info.surface_parameters["contact_stiffness"] == pytest.approx(get_surface("A").contact_stiffness)
    assert len(info.parameters) == 18
    m.decode(m.AgentInfo, m.encode(info))  # valid on the wire
    assert core.state() == ("idle", "")


def test_evaluate_matches_the_local_runner_and_publishes_telemetry(core, mid, sims):
    seen, states = [], []
    core.attach(lambda stream, msg: seen.append((stream, msg)), lambda s, d: states.append(s))
    phases = []
    res = core.evaluate(_request(mid, seed=5, surface="A"), lambda p, e, d: phases.append(p), lambda: False)
    local = runner.evaluate(sims["A"], mid, seed=5)
    assert (res.status, res.speed_m_per_min, res.stability, res.duration_s) == \
           (local.status, local.speed_m_per_min, local.stability, local.duration_s)
    assert res.traces == local.traces and res.surface_parameters == local.surface_parameters
    assert res.agent_kind == "sim" and res.surface == "A"
    m.decode(m.EvaluationResult, m.encode(res))
    streams = {s for s, _ in seen}
    assert streams == {"joints", "imu", "pose", "legs", "health"}
    for stream, msg in seen[:8]:
        m.decode(type(msg), m.encode(msg))
    assert phases[0] == "posing" and "walking" in phases
    assert states[-1] == "idle" and "walking" in states


def test_the_joint_telemetrys_power_is_the_power_the_walks_energy_integrates(mid):
    """Current and duty from the motor model the energy uses: the live power per leg (the viewer's)
    averages to the result's energy over its duration; without the duty it is only a bound."""
    c = SimCore("sim-p", "A", config=runner.RunConfig(telemetry_every=1))
    joints = []
    c.attach(lambda stream, msg: joints.append(msg) if stream == "joints" else None, lambda s, d: None)
    try:
        res = c.evaluate(_request(mid, seed=5), lambda *a: None, lambda: False)
    finally:
        c.close()
    live = np.mean([energy.leg_power_w(j.voltage, j.current, j.pwm).sum() for j in joints])
    assert live == pytest.approx(res.energy_j / res.duration_s, rel=0.15)
    bound = np.mean([energy.leg_power_w(j.voltage, j.current).sum() for j in joints])
    assert bound > 1.5 * live


def test_only_watched_telemetry_streams_are_built(core, mid):
    """The edge says which streams someone subscribes to; the core builds no other (and the same
    evaluation gives the same result whatever is watched)."""
    seen = []
    core.attach(lambda stream, msg: seen.append(stream), lambda s, d: None, watched=lambda stream: stream == "imu")
    watched_one = core.evaluate(_request(mid, seed=5, eval_id="e-imu"), lambda *a: None, lambda: False)
    assert seen and set(seen) == {"imu"}
    seen.clear()
    core.attach(lambda stream, msg: seen.append(stream), lambda s, d: None, watched=lambda stream: False)
    watched_none = core.evaluate(_request(mid, seed=5, eval_id="e-none"), lambda *a: None, lambda: False)
    assert seen == []
    assert (watched_none.speed_m_per_min, watched_none.stability, watched_none.traces) == \
           (watched_one.speed_m_per_min, watched_one.stability, watched_one.traces)


def test_check_request_rejects_another_surface_and_an_estop(core, mid):
    why = core.check_request(_request(mid, surface="B"))
    assert "surface" in why and "'A'" in why and "'B'" in why
    assert core.check_request(_request(mid)) is None
    assert run_command(core, "estop", b"").ok
    assert core.state()[0] == "estopped"
    assert "reset" in core.check_request(_request(mid))
    assert run_command(core, "reset", m.encode(m.SimpleCommand(reason="test"))).ok
    assert core.check_request(_request(mid)) is None
    assert run_command(core, "torque", m.encode(m.TorqueCommand(enabled=False))).ok
    assert "torque" in core.check_request(_request(mid))


def test_commands_reply_and_never_raise(core):
    assert run_command(core, "ready", b"").ok and run_command(core, "reboot", b"").ok and run_command(core, "stop", b"").ok
    assert run_command(core, "morphology", m.encode(m.MorphologyCommand(femur_length=10, tibia_length=20))).ok
    gait = run_command(core, "gait", m.encode(m.GaitCommand(parameters={})))
    assert not gait.ok and gait.error  # invalid parameters named
    bad = run_command(core, "morphology", b'{"schema": "dyret.MorphologyCommand/v1", "femur_length": 99, "tibia_length": 0}')
    assert not bad.ok and "femur_length" in bad.error
    assert not run_command(core, "torque", b"\xff\x00garbage").ok
    assert not run_command(core, "fly", b"").ok


def test_stop_aborts_a_running_walk(core, mid):
    def abort_soon():
        run_command(core, "stop", b"")
        return False
    res = core.evaluate(_request(mid), lambda *a: None, abort_soon)
    assert res.status == "aborted"


@pytest.mark.slow
def test_evaluation_over_zenoh_on_loopback_equals_the_local_runner(mid, sims):
    from common.edge.evaluator_edge import EvaluatorEdge

    port = bus.free_tcp_port()
    agent_session = bus.open_session(bus.loopback_options(listen_port=port))
    client = bus.open_session(bus.loopback_options(connect_ports=(port,)))
    core = SimCore("sim-z", "A")
    edge = EvaluatorEdge(agent_session, core).start()
    try:
        def info_or_none():  # the peers see each other
            try:
                return bus.request(client, keys.info("sim-z"), None, m.AgentInfo, timeout_s=1.0)
            except TimeoutError:
                return None

        info = wait_until(info_or_none, what="the agent's info")
        assert info.kind == "sim"
        bad = _request(mid, eval_id="z0", surface="C")
        rep = bus.request(client, keys.eval_submit("sim-z"), bad, m.SubmitReply)
        assert not rep.accepted and "surface" in rep.reason
        with pytest.raises(bus.RemoteError, match="frequency"):
            bus.request(client, keys.eval_submit("sim-z"), _request({**mid, "frequency": 5.0}, eval_id="z9"),
                        m.SubmitReply)
        rep = bus.request(client, keys.eval_submit("sim-z"), _request(mid, eval_id="z1", seed=3), m.SubmitReply)
        assert rep.accepted
        rr = wait_until(lambda: (r := bus.request(client, keys.eval_result("sim-z", "z1"), m.ResultQuery(),
                                                  m.ResultReply)).state == "done" and r, what="the result")
        local = runner.evaluate(sims["A"], mid, seed=3)
        r = rr.result
        assert (r.status, r.speed_m_per_min, r.stability, r.distance_m) == \
               (local.status, local.speed_m_per_min, local.stability, local.distance_m)
        assert r.surface_parameters["name"] == "A"
    finally:
        edge.close()
        client.close()
        agent_session.close()


def _serve(threads: int, requests: list) -> dict:
    """Results (eval_id -> EvaluationResult) of an agent with `threads` evaluation threads, over a
    real Zenoh session on loopback, the requests submitted at once (all queued behind the first)."""
    from common.edge.evaluator_edge import EvaluatorEdge

    port = bus.free_tcp_port()
    agent_session = bus.open_session(bus.loopback_options(listen_port=port))
    client = bus.open_session(bus.loopback_options(connect_ports=(port,)))
    core = SimCore(f"sim-th{threads}", "A", threads=threads)
    aid = core.agent_id
    edge = EvaluatorEdge(agent_session, core, queue_depth=len(requests)).start()
    try:
        def info_or_none():
            try:
                return bus.request(client, keys.info(aid), None, m.AgentInfo, timeout_s=1.0)
            except TimeoutError:
                return None

        wait_until(info_or_none, what="the agent's info")
        for r in requests:
            assert bus.request(client, keys.eval_submit(aid), r, m.SubmitReply).accepted
        stopped = requests[-1].eval_id  # dropped from the queue: never a result
        assert bus.request(client, keys.command(aid, "stop"), m.SimpleCommand(eval_id=stopped), m.CommandReply).ok

        def result(eid):
            rr = bus.request(client, keys.eval_result(aid, eid), m.ResultQuery(), m.ResultReply)
            return rr.result if rr.state == "done" else None

        out = {r.eval_id: wait_until(lambda r=r: result(r.eval_id), timeout_s=120, what=f"result {r.eval_id}")
               for r in requests[:-1]}
        assert bus.request(client, keys.eval_result(aid, stopped), m.ResultQuery(), m.ResultReply).state == "unknown"
        return out
    finally:
        edge.close()
        client.close()
        agent_session.close()


@pytest.mark.slow
def test_two_evaluation_threads_give_the_results_of_one(mid):
    limits = m.EvaluationLimits(duration_s=2.0)
    params = [mid, {**mid, "frequency": 0.8}, {**mid, "lift_duration": 0.15}]
    requests = [_request(params[k % 3], eval_id=f"t{k}", seed=k, limits=limits, traces="full") for k in range(6)]
    one, two = _serve(1, requests), _serve(2, requests)
    assert set(one) == set(two) == {f"t{k}" for k in range(5)}
    for eid in one:
        a, b = one[eid], two[eid]
        assert (a.status, a.speed_m_per_min, a.stability, a.distance_m, a.duration_s, a.traces, a.foot_paths) == \
               (b.status, b.speed_m_per_min, b.stability, b.distance_m, b.duration_s, b.traces, b.foot_paths), eid


def test_several_threads_need_fast_reconfiguration():
    with pytest.raises(ValueError, match="fast reconfiguration"):
        SimCore("sim-x", "A", config=runner.RunConfig(reconfigure="slow"), threads=2)
    with pytest.raises(ValueError, match="threads"):
        SimCore("sim-x", "A", threads=0)
