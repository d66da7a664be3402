"""The run loop (`EvolutionRun`) without a bus: whole runs (population 8, 3 generations) against an
in-memory stand-in for the bus and its agents that scores individuals with a pure function.

What over the bus takes agents and a router is checked here on the loop alone: every planned
evaluation stored exactly once, the operator's actions, the published statuses and fronts, and a
resume from the store after an interruption that ends where an uninterrupted run ends.
"""

from __future__ import annotations

import threading

import msgspec
import numpy as np
import pytest

from common import messages as m
from common import objectives as obj
from common.fitness import hypervolume_2d, non_dominated
from common.parameters import PARAMETER_SPACE_ID, to_genome
from optimizer_agent.algorithm import AlgorithmConfig
from optimizer_agent.dispatcher import AgentEntry, DispatchControl, Job
from optimizer_agent.hypervolume import hypervolume
from optimizer_agent.run import EvolutionRun, RunSettings, evaluation_seed
from optimizer_agent.store import RunStore

from .synthetic import objective

POPULATION, GENERATIONS, SEED = 8, 3, 11
PLANNED = POPULATION * GENERATIONS
COUNTING = ("ok", "fallen", "invalid")


def score(request: m.EvaluationRequest, agent: AgentEntry) -> m.EvaluationResult:
    """The pure stand-in for walking: the synthetic objective of the request's parameters."""
    speed, stability = objective(to_genome(request.parameters))
    return m.EvaluationResult(
        sender=agent.agent_id, eval_id=request.eval_id, run_id=request.run_id,
        individual_id=request.individual_id, agent_id=agent.agent_id, agent_kind=agent.info.kind,
        surface=agent.info.surface, status="ok", speed_m_per_min=speed, stability=stability,
        duration_s=request.limits.duration_s, distance_m=speed / 6.0, parameters=request.parameters)


class BusStandInDispatcher:
    """A stand-in for the bus and its agents (not the zenoh `Dispatcher`): one in-memory agent
    that scores each job with `score` on the run's thread, and follows the operator's control as
    the bus dispatcher does: while paused no new job starts, an abort stops the running job and
    hands back the rest, a cancelled job is stopped and handed back.

    `on_submit(job)` is called while a job runs on the agent: the test acts as the operator there.
    """

    def __init__(self, kind: str = "sim", surface: str = "A", agent_id: str = "stand-in-1",
                 on_submit=None, command_error: str | None = None, scorer=score):
        info = m.AgentInfo(sender=agent_id, agent_id=agent_id, kind=kind, surface=surface,
                           parameter_space=PARAMETER_SPACE_ID)
        self.agent = AgentEntry(agent_id, info)
        self.ignored: dict[str, str] = {}
        self.without_energy: set[str] = set()
        self.on_submit = on_submit or (lambda job: None)
        self.scorer = scorer
        self.command_error = command_error
        self.submitted: list[Job] = []  # every job started on the agent, in order
        self.scored: list[str] = []  # eval_ids whose result was handed to the run
        self.commands: list[tuple[str, str, str]] = []
        self.holding = threading.Event()  # set while a pause holds the next job back
        self.lifecycle: list[str] = []

    def start(self) -> "BusStandInDispatcher":
        self.lifecycle.append("start")
        return self

    def close(self) -> None:
        self.lifecycle.append("close")

    def wait_for_agents(self, count: int = 1, timeout_s: float = 30.0) -> int:
        return 1

    def usable_agents(self) -> list[AgentEntry]:
        return [self.agent]

    def waiting_for(self) -> str:
        return ""

    def command(self, agent_id: str, name: str, reason: str) -> str | None:
        self.commands.append((agent_id, name, reason))
        return self.command_error

    def run(self, jobs, on_result, control: DispatchControl | None = None) -> list[Job]:
        control = control or DispatchControl()
        pending, returned = list(jobs), []
        while pending:
            if control.aborted.is_set():
                return pending
            for job in [j for j in pending if j.eval_id in control.cancel]:
                control.cancel.discard(job.eval_id)
                pending.remove(job)
                returned.append(job)
            if not pending:
                break
            if control.paused.is_set():
                control.waiting_for = "paused by the operator"
                self.holding.set()
                control.aborted.wait(0.01)
                continue
            self.holding.clear()
            control.waiting_for = ""
            job = pending.pop(0)
            job.agent_id, job.attempts = self.agent.agent_id, job.attempts + 1
            self.agent.jobs.append(job)
            self.submitted.append(job)
            self.on_submit(job)
            self.agent.jobs.remove(job)
            if control.aborted.is_set():
                job.agent_id = None
                return [job, *pending]
            if job.eval_id in control.cancel:
                control.cancel.discard(job.eval_id)
                job.agent_id = None
                returned.append(job)
                continue
            self.scored.append(job.eval_id)
            on_result(job, self.scorer(job.request, self.agent))
        return returned


class RecordingPublisher:
    """The run's publisher, keeping what would go on the bus."""

    def __init__(self):
        self.statuses: list[m.RunStatus] = []
        self.evaluations: list[m.RunEvaluation] = []
        self.fronts: list[m.RunFront] = []

    def status(self, status: m.RunStatus) -> None:
        self.statuses.append(status)

    def evaluation(self, evaluation: m.RunEvaluation) -> None:
        self.evaluations.append(evaluation)

    def front(self, front: m.RunFront) -> None:
        self.fronts.append(front)


class Service:
    def __init__(self):
        self.lifecycle: list[str] = []

    def start(self):
        self.lifecycle.append("start")
        return self

    def close(self) -> None:
        self.lifecycle.append("close")


def _store(tmp_path, name: str, seed: int = SEED, objectives: str = "speed,stability") -> RunStore:
    cfg = {"algorithm": AlgorithmConfig(population=POPULATION, generations=GENERATIONS, seed=seed,
                                        objectives=objectives).to_dict(),
           "kind": "sim", "surface": "A"}
    return RunStore.create(tmp_path / name, cfg, run_id=name)


def _run(store, dispatcher=None, publisher=None, settings=None, **kw) -> EvolutionRun:
    return EvolutionRun(store, settings or RunSettings(), dispatcher or BusStandInDispatcher(),
                        publisher or RecordingPublisher(), **kw)


def _start(run: EvolutionRun):
    out = {}
    t = threading.Thread(target=lambda: out.setdefault("state", run.execute()), name="runner", daemon=True)
    t.start()
    return t, out


def _population(run: EvolutionRun) -> list[tuple[bytes, tuple[float, float]]]:
    return [(g.tobytes(), tuple(f)) for g, f in run.evolution.population()]


def _counting_points(store: RunStore) -> np.ndarray:
    """(speed, stability) of the counting results, in evaluation order."""
    return np.array([[e["speed_m_per_min"], e["stability"]] for e in store.evaluations(statuses=COUNTING)])


def _assert_every_individual_counted_once(store: RunStore) -> None:
    counting = store.evaluations(statuses=COUNTING)
    individuals = [i["individual_id"] for i in store.individuals()]
    assert len(individuals) == PLANNED
    assert sorted(e["individual_id"] for e in counting) == sorted(individuals)
    assert not store.pending()


def test_a_whole_run_stores_each_planned_evaluation_once_and_publishes_status_and_fronts(tmp_path):
    store = _store(tmp_path, "whole")
    dispatcher, publisher, service = BusStandInDispatcher(), RecordingPublisher(), Service()
    run = _run(store, dispatcher, publisher, services=[service])
    assert run.execute() == "finished" and store.finished

    _assert_every_individual_counted_once(store)
    rows = store.evaluations()
    assert [e["status"] for e in rows] == ["ok"] * PLANNED  # nothing planned twice, nothing left over
    assert sorted(dispatcher.scored) == sorted(e["eval_id"] for e in rows)  # each scored exactly once
    for job in dispatcher.submitted:  # the jobs carry the run's settings and seed
        assert job.request.seed == evaluation_seed(SEED, job.request.individual_id)
        assert job.request.limits == m.EvaluationLimits(distance_m=1.0, duration_s=10.0)
        assert job.request.surface == "A" and job.request.run_id == "whole"
    assert dispatcher.lifecycle == ["start", "close"] and service.lifecycle == ["start", "close"]

    assert [e.eval_id for e in publisher.evaluations] == [e["eval_id"] for e in rows]
    assert [e.eval_index for e in publisher.evaluations] == list(range(PLANNED))
    assert [f.generation for f in publisher.fronts] == list(range(GENERATIONS))
    pts = _counting_points(store)
    last = publisher.fronts[-1]
    assert last.hypervolume == pytest.approx(hypervolume_2d(pts))
    for k, e in enumerate(publisher.evaluations):  # each evaluation message: the results up to it
        assert e.hypervolume == pytest.approx(hypervolume_2d(pts[:k + 1]))
    assert run.hypervolume == pytest.approx(hypervolume_2d(pts))
    assert sorted(f.individual_id for f in last.members) == sorted(
        e["individual_id"] for e, keep in zip(store.evaluations(statuses=COUNTING), non_dominated(pts)) if keep)
    final = publisher.statuses[-1]
    assert (final.state, final.run_id, final.generation, final.generations) == ("finished", "whole", 3, 3)
    assert final.evaluations_done == final.evaluations_planned == PLANNED
    assert final.agents == ["stand-in-1"] and not final.paused

    # a finished run executes no more
    again = BusStandInDispatcher()
    assert _run(store, again).execute() == "finished" and not again.submitted


@pytest.mark.parametrize("mode", ["full", "reduced", "none"])
def test_every_request_asks_for_the_traces_the_run_keeps(tmp_path, mode):
    dispatcher = BusStandInDispatcher()
    assert _run(_store(tmp_path, f"t-{mode}"), dispatcher, settings=RunSettings(traces=mode)).execute() == "finished"
    assert len(dispatcher.submitted) == PLANNED
    assert {job.request.traces for job in dispatcher.submitted} == {mode}


def test_pause_holds_new_evaluations_until_resume(tmp_path):
    store = _store(tmp_path, "pause")
    run = None

    def on_submit(job):
        if len(dispatcher.submitted) == 3:
            assert run.operator_action("pause", "") is None

    dispatcher, publisher = BusStandInDispatcher(on_submit=on_submit), RecordingPublisher()
    run = _run(store, dispatcher, publisher)
    t, out = _start(run)
    assert dispatcher.holding.wait(30.0)
    # the running evaluation finished; nothing new started
    assert len(dispatcher.submitted) == 3 and run.evaluations_done == 3
    status = run.status()
    assert status.paused and status.state == "paused" and "paused by the operator" in status.waiting_for
    assert publisher.statuses[-1].paused  # the pause was published at once
    assert run.operator_action("resume", "") is None
    t.join(60.0)
    assert out.get("state") == "finished"
    assert not publisher.statuses[-1].paused
    _assert_every_individual_counted_once(store)
    assert [e["status"] for e in store.evaluations()] == ["ok"] * PLANNED


def test_retry_and_discard_of_the_running_evaluation_give_it_a_new_attempt(tmp_path):
    store = _store(tmp_path, "redo")
    run, acted = None, {}

    def on_submit(job):
        n = len(dispatcher.submitted)
        if n == 2:
            acted["retry"] = job.eval_id
            assert run.operator_action("retry", "slipped") is None
        elif n == 13:  # generation 1
            acted["discard"] = job.eval_id
            assert run.operator_action("discard", "cable caught") is None

    messages = []
    dispatcher = BusStandInDispatcher(on_submit=on_submit)
    run = _run(store, dispatcher, on_message=messages.append)
    assert run.execute() == "finished"

    assert store.evaluation(acted["retry"])["status"] == "retried"
    assert store.evaluation(acted["discard"])["status"] == "discarded"
    assert acted["retry"] not in dispatcher.scored and acted["discard"] not in dispatcher.scored  # stopped
    _assert_every_individual_counted_once(store)
    statuses = [e["status"] for e in store.evaluations()]
    assert (statuses.count("retried"), statuses.count("discarded"), statuses.count("ok")) == (1, 1, PLANNED)
    for eid in acted.values():  # the individual was evaluated again, under a new eval_id
        iid = store.evaluation(eid)["individual_id"]
        again = [e for e in store.evaluations(statuses=COUNTING) if e["individual_id"] == iid]
        assert len(again) == 1 and again[0]["eval_id"] != eid and again[0]["eval_id"] in dispatcher.scored
    assert any(f"retry: {acted['retry']} stopped" in t for t in messages)
    assert not any("not used" in t for t in messages)  # no evaluation ran for nothing


def test_retry_while_paused_retries_the_last_finished(tmp_path):
    store = _store(tmp_path, "prt")
    run = None

    def on_submit(job):
        if len(dispatcher.submitted) == 4:
            run.operator_action("pause", "")

    dispatcher = BusStandInDispatcher(on_submit=on_submit)
    run = _run(store, dispatcher)
    t, out = _start(run)
    assert dispatcher.holding.wait(30.0)
    last = dispatcher.submitted[-1].eval_id
    assert run.evaluations_done == 4
    before = run.hypervolume  # computed and cached for the four results
    assert before == pytest.approx(hypervolume_2d(_counting_points(store)))
    assert run.operator_action("retry", "slipped") is None
    with run._lock:
        assert store.evaluation(last)["status"] == "retried" and run.evaluations_done == 3
        # the cache follows the results the retry took away
        assert run.hypervolume == pytest.approx(hypervolume_2d(_counting_points(store)))
        # and any other change of them: without the fastest walk so far it shrinks
        fastest = max(store.evaluations(statuses=COUNTING), key=lambda e: e["speed_m_per_min"])
        three = run.hypervolume
        store.mark_discarded(fastest["eval_id"], "test")
        run._reload_results()  # noqa: SLF001 - what the operator's actions call
        assert run.hypervolume == pytest.approx(hypervolume_2d(_counting_points(store))) and run.hypervolume < three
    # nothing else to retry now: the retried one was the last finished
    assert "nothing to retry" in run.operator_action("retry", "again")
    assert run.operator_action("resume", "") is None
    t.join(60.0)
    assert out.get("state") == "finished"
    _assert_every_individual_counted_once(store)
    assert [e["status"] for e in store.evaluations()].count("retried") == 1
    assert [e["status"] for e in store.evaluations()].count("discarded") == 1


def test_abort_stops_the_run_and_a_resume_from_the_store_finishes_it(tmp_path):
    reference = _run(_store(tmp_path, "ref"))
    assert reference.execute() == "finished"

    store = _store(tmp_path, "abort")
    run, acted = None, {}

    def on_submit(job):
        if len(dispatcher.submitted) == 12:  # mid generation 1
            acted["abort"] = job.eval_id
            assert run.operator_action("abort", "") is None

    dispatcher = BusStandInDispatcher(on_submit=on_submit)
    run = _run(store, dispatcher)
    assert run.execute() == "aborted" and not store.finished
    assert acted["abort"] not in dispatcher.scored
    assert store.evaluation(acted["abort"])["status"] == "aborted"
    assert len(store.evaluations(statuses=COUNTING)) == 11 and not store.pending()
    store.close()

    store = RunStore.open(tmp_path / "abort")
    resumed_dispatcher = BusStandInDispatcher()
    resumed = _run(store, resumed_dispatcher)
    assert resumed.execute() == "finished"
    _assert_every_individual_counted_once(store)
    assert not set(dispatcher.scored) & set(resumed_dispatcher.scored)
    assert len(dispatcher.scored) + len(resumed_dispatcher.scored) == PLANNED
    assert _population(resumed) == _population(reference)


def test_ready_is_forwarded_to_robot_agents_only(tmp_path):
    robot = BusStandInDispatcher(kind="robot", agent_id="rb-1")
    run = _run(_store(tmp_path, "ready"), robot, settings=RunSettings(kind="robot"))
    assert run.operator_action("ready", "at the start") is None
    assert run.control.ready.is_set() and robot.commands == [("rb-1", "ready", "at the start")]

    messages = []
    unreachable = BusStandInDispatcher(kind="robot", agent_id="rb-2", command_error="no reply within 2 s")
    run = _run(_store(tmp_path, "ready2"), unreachable, settings=RunSettings(kind="robot"),
               on_message=messages.append)
    assert run.operator_action("ready", "") is None
    assert unreachable.commands == [("rb-2", "ready", "operator ready")]
    assert "ready not delivered to rb-2: no reply within 2 s" in messages

    sim = BusStandInDispatcher()
    run = _run(_store(tmp_path, "ready3"), sim)
    assert run.operator_action("ready", "") is None and run.control.ready.is_set() and not sim.commands
    assert run.operator_action("jump", "") == "unknown action 'jump'"


class Interrupted(KeyboardInterrupt):
    """The run's process is stopped (Ctrl-C) at a generation boundary."""


@pytest.mark.parametrize("where", ["after generation 1 was told", "after generation 2 was asked"])
def test_resume_after_an_interruption_at_a_generation_boundary_ends_as_an_uninterrupted_run(tmp_path, where):
    reference = _run(_store(tmp_path, "ref"))
    assert reference.execute() == "finished"

    store = _store(tmp_path, "cut")
    runner, fired = threading.current_thread(), []

    def interrupt():
        if not fired and threading.current_thread() is runner:
            fired.append(1)
            raise Interrupted

    if where == "after generation 1 was told":
        def on_update(run):  # the loop calls it after each generation's front
            if len(publisher.fronts) == 2 and run.store.latest_state()[0] == 1:
                interrupt()
        dispatcher = BusStandInDispatcher()
    else:
        def on_update(run):
            pass

        def on_submit(job):  # the first job of generation 2: its population is stored, nothing ran
            if job.request.individual_id.startswith("g002"):
                interrupt()
        dispatcher = BusStandInDispatcher(on_submit=on_submit)
    publisher = RecordingPublisher()
    run = _run(store, dispatcher, publisher, on_update=on_update)
    with pytest.raises(Interrupted):
        run.execute()
    assert fired and not store.finished and dispatcher.lifecycle == ["start", "close"]
    assert store.latest_state()[0] == 1 and len(store.evaluations(statuses=COUNTING)) == 2 * POPULATION
    store.close()

    store = RunStore.open(tmp_path / "cut")
    resumed_dispatcher = BusStandInDispatcher()
    resumed = _run(store, resumed_dispatcher)
    assert resumed.execute() == "finished"
    _assert_every_individual_counted_once(store)
    assert not set(dispatcher.scored) & set(resumed_dispatcher.scored)
    assert len(resumed_dispatcher.scored) == POPULATION
    assert _population(resumed) == _population(reference)
    with RunStore.open(tmp_path / "ref", readonly=True) as ref:
        assert [(i["individual_id"], i["parameters"]) for i in store.individuals()] == [
            (i["individual_id"], i["parameters"]) for i in ref.individuals()]


# --- a run that minimises the cost of transport ------------------------------------------------
def _with_energy(request: m.EvaluationRequest, agent: AgentEntry) -> m.EvaluationResult:
    """score, with an energy for every other individual (the odd ones: energy not measured)."""
    result = score(request, agent)
    if int(request.individual_id[-2:]) % 2:
        return result
    energy = 50.0 + 100.0 * float(np.mean(to_genome(request.parameters)))
    return msgspec.structs.replace(result, energy_j=energy, cost_of_transport=energy / (5.2 * 9.81 * result.distance_m))


def test_a_cot_run_keeps_unmeasured_energy_as_not_measured_and_scores_it_the_worst_cost(tmp_path):
    """A walk whose energy was not measured (None) counts with its speed and stability, is stored as
    not measured (NULL, never 0) and scores the worst cost of transport that counts, said in a message."""
    store = _store(tmp_path, "cot", objectives="speed,stability,cot")
    messages: list[str] = []
    run = _run(store, BusStandInDispatcher(scorer=_with_energy), on_message=messages.append)
    assert run.execute() == "finished"
    _assert_every_individual_counted_once(store)
    rows = store.evaluations(statuses=COUNTING)
    unmeasured = [e for e in rows if int(e["individual_id"][-2:]) % 2]
    assert unmeasured and all(e["energy_j"] is None and e["cost_of_transport"] is None for e in unmeasured)
    assert all(e["energy_j"] > 0 for e in rows if e not in unmeasured)
    genomes, told = store.objectives(0)
    by_id = {e["individual_id"]: e for e in store.evaluations(generation=0, statuses=COUNTING)}
    for (iid, _), values in zip(store.asked(0), told):
        cot = by_id[iid]["cost_of_transport"]
        assert len(values) == 3 and values[2] == (obj.COT_REFERENCE if cot is None else cot)
    assert sum("its energy was not measured" in t for t in messages) == len(unmeasured)
    assert all(len(o) == 3 for _, o in run.evolution.population())
    points = [obj.values(e, obj.parse("speed,stability,cot")) for e in rows]
    assert run.hypervolume == pytest.approx(hypervolume(points, ("speed", "stability", "cot"))) and run.hypervolume > 0


class NoEnergyDispatcher(BusStandInDispatcher):
    """The stand-in as the bus dispatcher is when the only agent measures no energy in a cot run."""

    def __init__(self):
        super().__init__(kind="robot", agent_id="robot-1")
        self.without_energy = {"robot-1"}
        self.ignored = {"robot-1": "it does not measure energy, and the run's objectives include cot"}

    def wait_for_agents(self, count: int = 1, timeout_s: float = 30.0) -> int:
        return 0

    def usable_agents(self) -> list[AgentEntry]:
        return []


def test_a_cot_run_whose_agent_measures_no_energy_stops_before_the_first_walk(tmp_path):
    store = _store(tmp_path, "noenergy", objectives="speed,stability,cot")
    dispatcher = NoEnergyDispatcher()
    run = _run(store, dispatcher, settings=RunSettings(kind="robot"))
    with pytest.raises(RuntimeError) as e:
        run.execute()
    assert "agent robot-1 does not measure energy" in str(e.value) and "\n" not in str(e.value)
    assert dispatcher.submitted == [] and store.individuals() == []  # nothing walked, nothing asked
