"""S5 at the dispatcher: a result counts only from the keys of the agent its job was sent to, with
the job's run, evaluation and individual ids. A real SimCore behind the real agent edge (held at
the start of its evaluation until the forgeries are in) and a forging session, on loopback."""

from __future__ import annotations

import threading

import msgspec
import pytest

from common import keys
from common import messages as m
from common.edge.evaluator_edge import EvaluatorEdge
from common.parameters import mid_parameters

from tests.waiting import wait_until

pytest.importorskip("mujoco")
from optimizer_agent.dispatcher import Dispatcher, Job  # noqa: E402
from sim_agent.core import SimCore  # noqa: E402

AGENT, OTHER = "honest-1", "other-1"


class HeldSimCore(SimCore):
    """A simulation agent whose evaluation starts only once `go` is set."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.go = threading.Event()
        self.started = threading.Event()

    def evaluate(self, request, progress, should_abort):
        self.started.set()
        assert self.go.wait(60), "the test never released the evaluation"
        return super().evaluate(request, progress, should_abort)


def _forged(req: m.EvaluationRequest, **changes) -> m.EvaluationResult:
    fields = dict(sender=AGENT, eval_id=req.eval_id, run_id=req.run_id, individual_id=req.individual_id,
                  agent_id=AGENT, agent_kind="sim", surface="A", status="ok", speed_m_per_min=7.77,
                  stability=-0.01, duration_s=10.0, distance_m=1.3, reason="forged", parameters=req.parameters)
    return m.EvaluationResult(**{**fields, **changes})


@pytest.mark.slow
def test_only_the_jobs_own_agent_with_matching_ids_is_stored(bus):
    core = HeldSimCore(AGENT, "A")
    edge = EvaluatorEdge(bus.connect(), core).start()
    forger = bus.connect()
    dispatcher = Dispatcher(bus.session, kind="sim", surface="A").start()
    results: list[m.EvaluationResult] = []
    try:
        assert dispatcher.wait_for_agents(1, 30) == 1
        req = m.EvaluationRequest(eval_id="e-forge-1", run_id="run-f", individual_id="g000-i00",
                                  parameters=mid_parameters(), surface="A", seed=3)
        job = Job(req)
        worker = threading.Thread(target=lambda: dispatcher.run([job], lambda j, r: results.append(r)), daemon=True)
        worker.start()
        assert core.started.wait(30), "the agent never started the evaluation"

        own_key = keys.eval_updates(AGENT, req.eval_id)
        forgeries = [
            (own_key, _forged(req, individual_id="g000-i99")),  # the attack: wrong individual
            (own_key, _forged(req, run_id="run-other")),
            (own_key, _forged(req, agent_id=OTHER)),
            (keys.eval_updates(AGENT, "e-forge-2"), _forged(req)),  # the key names another evaluation
            (keys.eval_updates(OTHER, req.eval_id), _forged(req, sender=OTHER, agent_id=OTHER)),  # another agent
            (keys.eval_updates(OTHER, req.eval_id), _forged(req)),
        ]
        for key, result in forgeries:
            forger.put(key, m.encode(result), encoding=m.ENCODING_JSON)
        wait_until(lambda: results or dispatcher.counters.get("rejected_results", 0) >= len(forgeries), 10)
        assert results == [] and worker.is_alive()  # nothing forged was handed over to be stored
        assert dispatcher.counters["rejected_results"] == len(forgeries)

        core.go.set()  # now the real evaluation runs and its result is the one stored
        worker.join(60)
        assert not worker.is_alive()
        assert len(results) == 1, results
        real = results[0]
        assert (real.agent_id, real.eval_id, real.run_id, real.individual_id) == (AGENT, "e-forge-1", "run-f", "g000-i00")
        assert real.reason != "forged" and real.speed_m_per_min != 7.77
        assert dispatcher.counters["rejected_results"] == len(forgeries)
    finally:
        core.go.set()
        dispatcher.close()
        edge.close()


# --- S9: an agent with a valid identity lying on its own keys ------------------------------------
LIAR = "liar-1"


class LyingEdge(EvaluatorEdge):
    """A real agent edge that alters each result after its own range check, as a modified agent
    could: on its own keys, with the job's ids."""

    def __init__(self, *args, lie, **kw):
        super().__init__(*args, **kw)
        self.lie, self.lies = lie, 0

    def _keep(self, result, traces_mode):
        super()._keep(result, traces_mode)
        if result.status == "ok":
            self.lie(result)
            self.lies += 1


def _set(**changes):
    return lambda r: [setattr(r, k, v(r) if callable(v) else v) for k, v in changes.items()]


LIES = {
    "599 m/min": _set(speed_m_per_min=599.0, stability=0.0),
    "speed its traces contradict": _set(speed_m_per_min=lambda r: r.speed_m_per_min * 1.5 + 1.0),
    "stability its traces contradict": _set(stability=0.0),
    "another surface": _set(surface="B"),
    "a surface that is not a slug": _set(surface='=HYPERLINK("http://x","y")'),
    "another kind": _set(agent_kind="robot"),
    "no traces": _set(traces=None),
}


FAST_LIES = ("speed its traces contradict", "another surface")  # the rest in the full run only (seconds each)


@pytest.mark.security
@pytest.mark.parametrize(("lie", "traces"), [
    pytest.param(lie, traces, marks=() if lie in FAST_LIES else pytest.mark.slow, id=f"{lie}-{traces}")
    for lie in LIES for traces in ("full", "reduced") if not (lie == "no traces" and traces == "reduced")])  # one mode is enough
def test_a_lying_agent_is_refused_counted_never_stored(bus, lie, traces):
    """S9: a result its job or its own traces contradict is refused and counted, never handed over
    to be stored; its evaluation runs again on the honest agent and the batch completes."""
    honest = EvaluatorEdge(bus.connect(), SimCore(AGENT, "A")).start()
    liar = LyingEdge(bus.connect(), SimCore(LIAR, "A"), lie=LIES[lie]).start()
    dispatcher = Dispatcher(bus.session, kind="sim", surface="A", eval_timeout_s=4.0).start()
    results: list[m.EvaluationResult] = []
    try:
        assert dispatcher.wait_for_agents(2, 30) == 2
        jobs = [Job(m.EvaluationRequest(eval_id=f"e-lie-{i}", run_id="run-l", individual_id=f"g000-i{i:02d}",
                                        parameters=mid_parameters(), surface="A", seed=i, traces=traces,
                                        limits=m.EvaluationLimits(distance_m=50.0, duration_s=3.0)))
                for i in range(4)]
        assert dispatcher.run(jobs, lambda j, r: results.append(r)) == []
        assert liar.lies >= 1, "the liar never got a job"
        assert sorted(r.eval_id for r in results) == sorted(j.eval_id for j in jobs)
        assert {r.agent_id for r in results} == {AGENT}, "a lie was handed over to be stored"
        for r in results:
            assert r.surface == "A" and r.agent_kind == "sim" and 0 < r.speed_m_per_min < 100 and r.stability < 0
        assert dispatcher.counters["rejected_results"] >= 1
    finally:
        dispatcher.close()
        liar.close()
        honest.close()


# --- a run that minimises the cost of transport takes only agents that measure energy ------------
class NoEnergySimCore(SimCore):
    """A real simulation agent that announces what an agent from before the energy did: no
    measures_energy (AgentInfo's default)."""

    def info(self):
        return msgspec.structs.replace(super().info(), measures_energy=False)


@pytest.mark.slow
def test_a_cot_run_takes_no_agent_that_measures_no_energy(bus):
    old = EvaluatorEdge(bus.connect(), NoEnergySimCore("old-1", "A")).start()
    dispatcher = Dispatcher(bus.session, kind="sim", surface="A", needs_energy=True).start()
    plain = Dispatcher(bus.session, kind="sim", surface="A").start()  # a run without cot
    new = None
    try:
        assert dispatcher.wait_for_agents(1, 30) == 0  # ends as soon as that agent is all there is
        assert dispatcher.without_energy == {"old-1"}
        assert "does not measure energy" in dispatcher.ignored["old-1"]
        assert plain.wait_for_agents(1, 30) == 1  # the same agent serves a run without cot
        new = EvaluatorEdge(bus.connect(), SimCore("new-1", "A")).start()
        assert dispatcher.wait_for_agents(1, 30) == 1
        assert [a.agent_id for a in dispatcher.usable_agents()] == ["new-1"]
        assert dispatcher.agents["new-1"].info.measures_energy
    finally:
        dispatcher.close()
        plain.close()
        old.close()
        if new is not None:
            new.close()
