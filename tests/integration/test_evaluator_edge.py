"""The shared agent edge around a real SimCore over a real zenoh session pair on loopback."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest

from common import keys
from common import messages as m
from common.edge.bus import request
from common.edge.lifetime import OS_THREAD_NAME_MAX
from common.edge.evaluator_edge import EvaluatorEdge
from common.parameters import mid_parameters
from common.traces import REDUCED_RATE_HZ
from optimizer_agent.traces import for_store

from tests.waiting import wait_until

pytest.importorskip("mujoco")
from sim_agent import model, runner  # noqa: E402
from sim_agent.core import SimCore  # noqa: E402
from sim_agent.surfaces import get_surface  # noqa: E402


@pytest.fixture
def agent(bus):
    core = SimCore("edge-sim", "A")
    edge = EvaluatorEdge(bus.session, core).start()
    client = bus.connect()
    wait_until(lambda: list(client.liveliness().get(keys.agent("edge-sim"), timeout=1.0)))
    yield edge, client
    edge.close()


def _request(eval_id: str, seed: int = 7, **kw) -> m.EvaluationRequest:
    return m.EvaluationRequest(eval_id=eval_id, run_id="run-t", individual_id="g000-i00",
                               parameters=mid_parameters(), surface="A", seed=seed, **kw)


def _collect(client, eval_id: str, timeout_s: float = 60.0, agent_id: str = "edge-sim") -> m.EvaluationResult:
    rep = wait_until(lambda: (r := request(client, keys.eval_result(agent_id, eval_id), None,
                                           m.ResultReply)).state == "done" and r, timeout_s, 0.1)
    return rep.result


def _result_on(bus, core, eval_id: str) -> m.EvaluationResult:
    """The result, as a client on the bus receives it, of one evaluation on an edge around core."""
    edge = EvaluatorEdge(bus.session, core).start()
    try:
        client = bus.connect()
        assert request(client, keys.eval_submit(core.agent_id), _request(eval_id), m.SubmitReply).accepted
        return _collect(client, eval_id, agent_id=core.agent_id)
    finally:
        edge.close()


def _nothing_current(client, agent_id="edge-q"):
    """True when the agent's state names no evaluation. The edge makes the next queued request
    current (and counts the one that ended) under the lock hold that marks it done, and a queued
    request is never without a current one: so from then on nothing is left to run, and every
    evaluation that ran is counted."""
    st = request(client, keys.state(agent_id), None, m.AgentState)
    return st.eval_id is None


@pytest.mark.slow
def test_info_and_state_answer(agent):
    _, client = agent
    info = request(client, keys.info("edge-sim"), None, m.AgentInfo)
    assert (info.kind, info.surface, info.can_self_reset) == ("sim", "A", True)
    assert info.parameter_space.startswith("dyret-spline-18")
    st = request(client, keys.state("edge-sim"), None, m.AgentState)
    assert st.state == "idle" and st.agent_id == "edge-sim"


@pytest.mark.slow
def test_bus_result_equals_local_runner(agent):
    _, client = agent
    seen = []
    sub = client.declare_subscriber(keys.eval_updates("edge-sim", "e-local-1"),
                                    lambda s: seen.append(m.decode_one_of((m.EvaluationProgress, m.EvaluationResult),
                                                                          s.payload)))
    rep = request(client, keys.eval_submit("edge-sim"), _request("e-local-1"), m.SubmitReply)
    assert rep.accepted and rep.state == "accepted"
    result = _collect(client, "e-local-1")
    local = runner.evaluate(model.build(get_surface("A")), mid_parameters(), seed=7)
    assert result.status == local.status == "ok"
    assert result.speed_m_per_min == pytest.approx(local.speed_m_per_min, rel=1e-9)
    assert result.stability == pytest.approx(local.stability, rel=1e-9)
    assert result.speed_m_per_min > 2.0  # the mid-range gait walks on the hard floor
    assert result.traces is not None and len(result.traces.imu_t) > 50
    assert result.foot_paths == local.foot_paths and len(result.foot_paths.t) > 100  # 25 Hz, as walked
    wait_until(lambda: any(isinstance(x, m.EvaluationResult) for x in seen), 5.0)
    assert any(isinstance(x, m.EvaluationProgress) and x.phase == "walking" for x in seen)
    assert all(x.parameters == mid_parameters() for x in seen if isinstance(x, m.EvaluationProgress))
    sub.undeclare()


@pytest.mark.slow
def test_the_agent_sends_no_more_raw_traces_than_the_request_asks_for(agent):
    _, client = agent
    results, sizes = {}, {}

    def on_update(sample):
        msg = m.decode_one_of((m.EvaluationProgress, m.EvaluationResult), sample.payload)
        if isinstance(msg, m.EvaluationResult):  # its size on the wire
            sizes[msg.eval_id.removeprefix("e-tr-")] = len(sample.payload.to_bytes())

    sub = client.declare_subscriber(f"{keys.agent('edge-sim')}/eval/*", on_update)
    for mode in ("full", "reduced", "none"):  # one walk, the same seed: only the traces differ
        assert request(client, keys.eval_submit("edge-sim"), _request(f"e-tr-{mode}", traces=mode),
                       m.SubmitReply).accepted
        results[mode] = _collect(client, f"e-tr-{mode}")
    wait_until(lambda: len(sizes) == 3, 5.0)
    sub.undeclare()
    full, reduced, none = results["full"], results["reduced"], results["none"]
    assert full.speed_m_per_min == reduced.speed_m_per_min == none.speed_m_per_min
    assert full.foot_paths == reduced.foot_paths == none.foot_paths and len(none.foot_paths.t) > 100
    assert none.traces is None and len(full.traces.imu_t) > 100
    t = np.array(reduced.traces.imu_t)
    assert 0 < len(t) < len(full.traces.imu_t) / 5 and len(np.unique(np.floor(t * REDUCED_RATE_HZ))) == len(t)
    idx = np.searchsorted(full.traces.imu_t, t)  # each kept sample is a full one, unchanged
    assert reduced.traces.imu_acc == [full.traces.imu_acc[i] for i in idx]
    assert for_store(reduced.traces, "reduced") == for_store(full.traces, "reduced")  # the store keeps the same
    assert sizes["none"] < sizes["reduced"] < sizes["full"] / 3, sizes


@pytest.mark.slow
@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="thread names in the kernel: Linux")
def test_the_agents_threads_carry_their_names_in_the_kernel(agent):
    comm = {t.name: Path(f"/proc/self/task/{t.native_id}/comm").read_text().strip()
            for t in threading.enumerate() if t.name.startswith("edge-sim-")}
    assert comm == {f"edge-sim-{n}": f"edge-sim-{n}"[:OS_THREAD_NAME_MAX]
                    for n in ("eval", "results", "telemetry", "state")}
    assert comm["edge-sim-eval"] == "edge-sim-eval"


@pytest.mark.slow
def test_same_eval_id_never_runs_twice(agent):
    edge, client = agent
    first = request(client, keys.eval_submit("edge-sim"), _request("e-idem"), m.SubmitReply)
    assert first.accepted
    again = request(client, keys.eval_submit("edge-sim"), _request("e-idem"), m.SubmitReply)
    assert again.accepted and again.reason == "already known"
    result = _collect(client, "e-idem")
    third = request(client, keys.eval_submit("edge-sim"), _request("e-idem"), m.SubmitReply)
    assert third.state == "done" and third.result.speed_m_per_min == result.speed_m_per_min
    assert edge.counters["evaluations"] == 1


@pytest.mark.slow
def test_busy_agent_rejects_a_second_evaluation(agent):
    _, client = agent
    slow = _request("e-busy-1", limits=m.EvaluationLimits(distance_m=50, duration_s=60))
    assert request(client, keys.eval_submit("edge-sim"), slow, m.SubmitReply).accepted
    other = request(client, keys.eval_submit("edge-sim"), _request("e-busy-2"), m.SubmitReply)
    assert not other.accepted and "busy" in other.reason
    stop = request(client, keys.command("edge-sim", "stop"), m.SimpleCommand(), m.CommandReply)
    assert stop.ok
    result = _collect(client, "e-busy-1", 30.0)
    assert result.status == "aborted"


@pytest.mark.slow
def test_results_are_kept_until_acknowledged(agent):
    _, client = agent
    request(client, keys.eval_submit("edge-sim"), _request("e-ack"), m.SubmitReply)
    _collect(client, "e-ack")
    key = keys.eval_result("edge-sim", "e-ack")
    assert request(client, key, None, m.ResultReply).result is not None  # asking does not drop it
    acked = request(client, key, m.ResultQuery(ack=True), m.ResultReply)
    assert acked.state == "done" and acked.result is not None
    after = request(client, key, None, m.ResultReply)
    assert after.state == "acknowledged" and after.result is None


@pytest.mark.slow
def test_an_acknowledgement_may_leave_the_result_out_of_its_reply(agent):
    _, client = agent
    request(client, keys.eval_submit("edge-sim"), _request("e-ack-bare"), m.SubmitReply)
    _collect(client, "e-ack-bare")
    key = keys.eval_result("edge-sim", "e-ack-bare")
    acked = request(client, key, m.ResultQuery(ack=True, reply_result=False), m.ResultReply)
    assert (acked.state, acked.result) == ("done", None)  # the state only: nothing copied back
    assert request(client, key, None, m.ResultReply).state == "acknowledged"  # and it was dropped


@pytest.mark.slow
def test_a_burst_of_state_changes_goes_out_as_its_last_state(agent, monkeypatch):
    import common.edge.evaluator_edge as edge_module

    monkeypatch.setattr(edge_module, "STATE_SETTLE_S", 0.5)  # wide, so that a loaded machine cannot split the burst
    edge, client = agent
    seen: list[m.AgentState] = []
    sub = client.declare_subscriber(keys.state("edge-sim"), lambda s: seen.append(m.decode(m.AgentState, s.payload)))
    try:
        wait_until(lambda: seen, 5.0)  # subscribed: the 1 Hz state arrives
        edge.core._set_state("posing", "burst")  # noqa: SLF001 - a state that holds 0.1 s ...
        time.sleep(0.1)
        edge.core._set_state("walking", "burst")  # noqa: SLF001 - ... within the settle time
        wait_until(lambda: any(st.detail == "burst" for st in seen), 5.0)
        burst = [st.state for st in seen if st.detail == "burst"]
        assert burst and set(burst) == {"walking"}  # the momentary posing was never published
    finally:
        sub.undeclare()
        edge.core._set_state("idle", "")  # noqa: SLF001


@pytest.mark.slow
@pytest.mark.parametrize("key", [f"{keys.agent('edge-sim')}/eval/*/result", f"{keys.agent('edge-sim')}/eval/E-1/result"])
def test_a_result_query_for_no_one_eval_id_gets_an_error_naming_the_key(agent, key):
    """The eval id is taken from the key by common.keys: a wildcard or a non-slug id is refused
    with the reason and the key to ask, not answered as an evaluation called '*'."""
    _, client = agent
    replies = list(client.get(key, timeout=5.0))
    assert len(replies) == 1 and replies[0].err is not None
    err = m.decode(m.ErrorReply, replies[0].err.payload)
    assert err.code == "malformed" and "slug" in err.error and "/eval/<eval_id>/result" in err.error


@pytest.mark.slow
@pytest.mark.parametrize("payload, fragment", [
    (b"", "empty payload"),
    (b"{not json", "malformed"),
    (b'{"schema": "dyret.EvaluationRequest/v2"}', "EvaluationRequest/v1"),
    (b"x" * (m.MAX_CONTROL_BYTES + 1), "exceeds the limit"),
])
def test_malformed_submissions_get_an_error_reply(agent, payload, fragment):
    edge, client = agent
    replies = list(client.get(keys.eval_submit("edge-sim"), payload=payload, timeout=5.0))
    assert len(replies) == 1 and replies[0].err is not None
    err = m.decode(m.ErrorReply, replies[0].err.payload)
    assert fragment in err.error
    assert edge.counters["evaluations"] == 0 and request(client, keys.state("edge-sim"), None, m.AgentState).state == "idle"


@pytest.mark.slow
def test_out_of_range_parameter_is_rejected_by_name(agent):
    edge, client = agent
    bad = m.encode(_request("e-range")).replace(b'"frequency":0.625', b'"frequency":3.0')
    replies = list(client.get(keys.eval_submit("edge-sim"), payload=bad, timeout=5.0))
    err = m.decode(m.ErrorReply, replies[0].err.payload)
    assert "frequency" in err.error and "[0.25, 1.0]" in err.error and err.code == "out_of_range"
    # The edge accepts (and queues) under its lock before it replies, so once the error reply is
    # here an accepted request would already be the agent's current one, and known by its id.
    assert _nothing_current(client, "edge-sim")
    assert request(client, keys.eval_result("edge-sim", "e-range"), None, m.ResultReply).state == "unknown"
    assert edge.counters["evaluations"] == 0


@pytest.mark.slow
def test_wrong_surface_is_rejected_with_the_reason(agent):
    _, client = agent
    req = _request("e-surf")
    req.surface = "B"
    rep = request(client, keys.eval_submit("edge-sim"), req, m.SubmitReply)
    assert not rep.accepted and "surface" in rep.reason


@pytest.mark.slow
def test_bad_command_payload_is_refused_not_fatal(agent):
    _, client = agent
    rep = request(client, keys.command("edge-sim", "morphology"), m.SimpleCommand(), m.CommandReply)
    assert not rep.ok and rep.error
    info = request(client, keys.info("edge-sim"), None, m.AgentInfo)  # still alive
    assert info.agent_id == "edge-sim"


@pytest.mark.slow
def test_a_result_with_non_finite_values_still_reaches_the_optimizer(bus):
    class NanCore(SimCore):  # a real agent whose sensors produced garbage once
        def evaluate(self, request, progress, should_abort):
            result = super().evaluate(request, progress, should_abort)
            result.stability = float("nan")
            result.traces.imu_acc[3][0] = float("inf")
            return result

    res = _result_on(bus, NanCore("nan-sim", "A"), "e-nan")
    assert res.status == "invalid" and res.stability == -1.0 and "non-finite" in res.reason
    assert res.traces is None and "imu_acc" in res.reason


@pytest.mark.slow
def test_a_core_that_returns_no_result_gives_an_invalid_one(bus):
    class BrokenCore(SimCore):  # a core with a bug: it returns nothing
        def evaluate(self, request, progress, should_abort):
            super().evaluate(request, progress, should_abort)

    res = _result_on(bus, BrokenCore("broken-sim", "A"), "e-none")
    assert res.status == "invalid" and "not an EvaluationResult" in res.reason


@pytest.mark.slow
def test_the_worker_survives_its_own_failure_and_forgets_that_evaluation(agent, monkeypatch):
    edge, client = agent
    run_one = edge._run_one  # noqa: SLF001

    def fails_once(req):
        monkeypatch.setattr(edge, "_run_one", run_one)
        raise RuntimeError("a bug in the edge")

    monkeypatch.setattr(edge, "_run_one", fails_once)
    assert request(client, keys.eval_submit("edge-sim"), _request("e-lost"), m.SubmitReply).accepted
    key = keys.eval_result("edge-sim", "e-lost")
    wait_until(lambda: request(client, key, None, m.ResultReply).state == "unknown", 10.0, 0.05)  # not "running"
    assert edge.counters["evaluation_errors"] == 1
    assert request(client, keys.eval_submit("edge-sim"), _request("e-lost"), m.SubmitReply).accepted  # again
    assert _collect(client, "e-lost").status == "ok"  # the worker went on


@pytest.mark.slow
def test_a_result_out_of_its_physical_range_is_sent_as_invalid(bus):
    class BlownUpCore(SimCore):  # a real agent whose simulation blew up: finite but absurd numbers
        def evaluate(self, request, progress, should_abort):
            result = super().evaluate(request, progress, should_abort)
            result.speed_m_per_min, result.distance_m = 1e308, 5e306
            result.traces.pose_pos[-1][0] = 1e9
            return result

    res = _result_on(bus, BlownUpCore("blown-sim", "A"), "e-big")  # decoded: every receiver accepts it
    assert (res.status, res.speed_m_per_min, res.stability) == ("invalid", 0.0, -1.0)
    assert res.traces is None and "$.pose_pos" in res.reason and "$.speed_m_per_min" in res.reason
    assert res.distance_m == 1000.0 and m.out_of_range(res) is None


@pytest.mark.slow
def test_absurd_foot_paths_are_dropped_and_the_result_kept(bus):
    class BadPathsCore(SimCore):  # a real agent whose foot paths came out absurd (a blown-up model)
        def evaluate(self, request, progress, should_abort):
            result = super().evaluate(request, progress, should_abort)
            result.foot_paths.measured[2][5] = 1e9
            return result

    res = _result_on(bus, BadPathsCore("paths-sim", "A"), "e-paths")
    assert res.status == "ok" and res.foot_paths is None and "foot paths dropped" in res.reason
    assert res.traces is not None and m.out_of_range(res) is None


@pytest.mark.slow
def test_telemetry_out_of_its_physical_range_is_not_sent(bus):
    edge = EvaluatorEdge(bus.session, SimCore("tele-sim", "A")).start()
    try:
        client = bus.connect()
        got = []
        client.declare_subscriber(f"{keys.agent('tele-sim')}/telemetry/joints",
                                  lambda s: got.append(m.decode(m.JointTelemetry, s.payload, s.encoding)))
        good = m.JointTelemetry(t=1.0, position=[0.1] * 12, velocity=[0.0] * 12, current=[0.2] * 12,
                                temperature=[40.0] * 12, voltage=[12.0] * 12, goal=[0.1] * 12)
        blown = m.JointTelemetry(t=2.0, position=[0.1] * 12, velocity=[float("nan")] + [1e9] * 11,
                                 current=[0.2] * 12, temperature=[40.0] * 12, voltage=[12.0] * 12, goal=[0.1] * 12)
        wait_until(lambda: edge._enqueue_telemetry("joints", good) or got, 10.0, 0.1)
        edge._enqueue_telemetry("joints", blown)
        wait_until(lambda: edge.counters["telemetry_out_of_range"] == 1, 10.0, 0.05)
        edge._enqueue_telemetry("joints", msgspec.structs.replace(good, t=3.0))
        wait_until(lambda: got and got[-1].t == 3.0, 10.0, 0.05)
        assert all(x.t != 2.0 for x in got)  # receivers never see what they would refuse
    finally:
        edge.close()


# --- an agent that queues one evaluation behind the running one (queue_depth=1) ---------------
SLOW = m.EvaluationLimits(distance_m=50, duration_s=60)  # about a second of wall time


@pytest.fixture
def queuing(bus):
    core = SimCore("edge-q", "A")
    edge = EvaluatorEdge(bus.session, core, queue_depth=1).start()
    client = bus.connect()
    wait_until(lambda: list(client.liveliness().get(keys.agent("edge-q"), timeout=1.0)))
    yield edge, client
    edge.close()


def _submit(client, eval_id, **kw):
    return request(client, keys.eval_submit("edge-q"), _request(eval_id, **kw), m.SubmitReply)


def _state_of(client, eval_id):
    return request(client, keys.eval_result("edge-q", eval_id), None, m.ResultReply)


def _stop(client, eval_id=""):
    return request(client, keys.command("edge-q", "stop"), m.SimpleCommand(eval_id=eval_id), m.CommandReply)



@pytest.mark.slow
def test_a_queued_evaluation_starts_when_the_running_one_ends(queuing):
    edge, client = queuing
    assert request(client, keys.info("edge-q"), None, m.AgentInfo).queue_depth == 1
    assert _submit(client, "q-1", limits=SLOW).accepted
    second = _submit(client, "q-2")
    assert second.accepted and second.state == "accepted"
    third = _submit(client, "q-3")
    assert not third.accepted and "busy" in third.reason and "1 queued" in third.reason
    assert _state_of(client, "q-2").state == "accepted"  # waiting, not running
    wait_until(lambda: _state_of(client, "q-2").state == "done", 60.0, 0.1)
    first, then = _state_of(client, "q-1").result, _state_of(client, "q-2").result
    assert first.status == "ok" and then.status == "ok"
    assert then.started_at >= first.started_at + first.compute_s - 1e-3  # one after the other
    assert edge.counters["evaluations"] == 2


@pytest.mark.slow
def test_no_idle_state_is_published_between_two_queued_evaluations(queuing, monkeypatch):
    import common.edge.evaluator_edge as edge_module

    monkeypatch.setattr(edge_module, "STATE_SETTLE_S", 0.0)  # every change read at once: the idle moment too
    edge, client = queuing
    edge.state_period_s = 60.0  # after the next 1 Hz state, none during the test: only changes are published
    seen: list[m.AgentState] = []
    sub = client.declare_subscriber(keys.state("edge-q"), lambda s: seen.append(m.decode(m.AgentState, s.payload)))
    try:
        wait_until(lambda: seen, 5.0)
        assert _submit(client, "q-a").accepted and _submit(client, "q-b").accepted  # q-b waits behind q-a
        wait_until(lambda: _state_of(client, "q-b").state == "done", 60.0, 0.1)
        wait_until(lambda: seen[-1].state == "idle" and seen[-1].eval_id is None, 5.0)  # idle once both ended
        states = [(st.state, st.eval_id) for st in seen]
        assert ("walking", "q-b") in states
        assert not [st for st in states if st[0] == "idle" and st[1] is not None]  # never idle with work in hand
    finally:
        sub.undeclare()


@pytest.mark.slow
def test_stopping_a_queued_evaluation_drops_only_that_one(queuing):
    edge, client = queuing
    assert _submit(client, "q-run", limits=SLOW).accepted
    assert _submit(client, "q-wait").accepted
    reply = _stop(client, "q-wait")
    assert reply.ok
    assert _state_of(client, "q-wait").state == "unknown"  # forgotten: it will never run
    assert _state_of(client, "q-run").state == "running"  # the running one goes on
    nothing = _stop(client, "q-elsewhere")
    assert not nothing.ok and "nothing stopped" in nothing.error
    wait_until(lambda: _state_of(client, "q-run").state == "done", 60.0, 0.1)
    assert _state_of(client, "q-run").result.status == "ok"  # neither stop touched it
    wait_until(lambda: _nothing_current(client), 60.0, 0.05)  # had q-wait stayed queued, it has run by now
    assert _state_of(client, "q-wait").state == "unknown" and edge.counters["evaluations"] == 1
    again = _submit(client, "q-wait")  # a dropped evaluation can be submitted again and runs
    assert again.accepted and again.state == "accepted"
    wait_until(lambda: _state_of(client, "q-wait").state == "done", 60.0, 0.1)


@pytest.mark.slow
def test_a_stop_naming_the_running_evaluation_keeps_the_queue(queuing):
    _, client = queuing
    assert _submit(client, "q-a", limits=SLOW).accepted
    assert _submit(client, "q-b").accepted
    assert _stop(client, "q-a").ok
    wait_until(lambda: _state_of(client, "q-b").state == "done", 60.0, 0.1)
    assert _state_of(client, "q-a").result.status == "aborted"
    assert _state_of(client, "q-b").result.status == "ok"  # not aborted by the stop of q-a


@pytest.mark.slow
def test_a_plain_stop_aborts_the_running_one_and_drops_the_queue(queuing):
    edge, client = queuing
    assert _submit(client, "q-x", limits=SLOW).accepted
    assert _submit(client, "q-y").accepted
    assert _stop(client).ok
    wait_until(lambda: _state_of(client, "q-x").state == "done", 30.0, 0.1)
    assert _state_of(client, "q-x").result.status == "aborted"
    wait_until(lambda: _nothing_current(client), 60.0, 0.05)  # had q-y stayed queued, it has run by now
    assert _state_of(client, "q-y").state == "unknown" and edge.counters["evaluations"] == 1


def test_queue_depth_outside_its_range_is_refused(bus):
    with pytest.raises(ValueError, match="queue depth"):
        EvaluatorEdge(bus.session, SimCore("edge-bad", "A"), queue_depth=m.MAX_QUEUE_DEPTH + 1)


@pytest.mark.slow
def test_only_the_newest_unacknowledged_results_are_kept(bus, monkeypatch):
    from common.edge import evaluator_edge

    monkeypatch.setattr(evaluator_edge, "KEEP_RESULTS", 2)
    core = SimCore("edge-keep", "A")
    edge = EvaluatorEdge(bus.session, core).start()
    client = bus.connect()
    try:
        wait_until(lambda: list(client.liveliness().get(keys.agent("edge-keep"), timeout=1.0)))
        short = m.EvaluationLimits(distance_m=1.0, duration_s=1.0)
        for k in range(3):
            eid = f"keep-{k}"
            assert request(client, keys.eval_submit("edge-keep"), _request(eid, limits=short), m.SubmitReply).accepted
            wait_until(lambda: request(client, keys.eval_result("edge-keep", eid), None,
                                       m.ResultReply).state == "done", 60.0, 0.05)
        states = [request(client, keys.eval_result("edge-keep", f"keep-{k}"), None, m.ResultReply) for k in range(3)]
        assert [s.state for s in states] == ["acknowledged", "done", "done"]  # the oldest went first
        assert states[0].result is None and states[2].result.eval_id == "keep-2"
        again = request(client, keys.eval_submit("edge-keep"), _request("keep-0", limits=short), m.SubmitReply)
        assert again.accepted and again.reason == "already known"  # never run twice, even when dropped
        assert edge.counters["evaluations"] == 3
    finally:
        edge.close()


@pytest.mark.slow
def test_closing_ends_every_thread_of_the_edge(bus):
    edge = EvaluatorEdge(bus.session, SimCore("edge-c", "A")).start()
    threads = [t for t in threading.enumerate() if t.name.startswith("edge-c-")]
    assert {t.name for t in threads} == {f"edge-c-{n}" for n in ("eval", "results", "telemetry", "state")}
    edge.close()
    assert [t.name for t in threads if t.is_alive()] == []  # the telemetry thread waits without a timeout


class _RepeatingCore(SimCore):
    """A SimCore whose walks repeat every `walking` report twice more (later elapsed times): the
    ticks a long walk sends, without its wall time."""

    def evaluate(self, request, progress, should_abort):
        def repeating(phase, elapsed_s, distance_m):
            progress(phase, elapsed_s, distance_m)
            if phase == "walking":
                progress(phase, elapsed_s + 0.1, distance_m)
                progress(phase, elapsed_s + 0.2, distance_m)
        return super().evaluate(request, repeating, should_abort)


def _reports(bus, agent_id: str, **edge_options) -> list[m.Message]:
    """What a subscriber hears of one 1 s evaluation on an edge around a _RepeatingCore."""
    edge = EvaluatorEdge(bus.session, _RepeatingCore(agent_id, "A"), **edge_options).start()
    try:
        client = bus.connect()
        seen: list[m.Message] = []
        sub = client.declare_subscriber(f"{keys.agent(agent_id)}/eval/*", lambda s: seen.append(
            m.decode_one_of((m.EvaluationProgress, m.EvaluationResult), s.payload)))
        wait_until(lambda: list(client.liveliness().get(keys.agent(agent_id), timeout=1.0)))
        rep = request(client, keys.eval_submit(agent_id), _request("p-1", limits=m.EvaluationLimits(duration_s=1.0)),
                      m.SubmitReply)
        assert rep.accepted, rep.reason
        wait_until(lambda: any(isinstance(x, m.EvaluationResult) for x in seen))
        sub.undeclare()
        return seen
    finally:
        edge.close()


@pytest.mark.slow
def test_every_phase_goes_out_at_once_and_a_repeat_of_one_phase_at_most_once_per_interval(bus):
    # the robot's edge (no interval): every report
    every = _reports(bus, "edge-r")
    phases = [x.phase for x in every[:-1]]
    assert phases[:4] == ["posing", "walking", "walking", "walking"] and set(phases[4:]) <= {"walking"}
    assert isinstance(every[-1], m.EvaluationResult)
    # a simulation agent's: each phase's first report at once, its repeats within the interval dropped
    limited = _reports(bus, "edge-p", progress_interval_s=60.0)
    assert [type(x) for x in limited] == [m.EvaluationProgress] * 2 + [m.EvaluationResult], limited
    posing, walking, result = limited
    assert (posing.phase, walking.phase, walking.elapsed_s) == ("posing", "walking", 0.0)
    assert walking.parameters == mid_parameters() and result.status == "ok"
