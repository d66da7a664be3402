"""One evolutionary run: the loop that joins the algorithm, the run store and the dispatcher.

Per generation: ask (or re-use the stored asked population on resume), store it with its planned
evaluations in leg-length order, dispatch what is still pending, commit each result as it arrives
(before the algorithm can use it), tell, save the algorithm's state. A run killed at any point and
resumed from its store loses nothing and evaluates nothing twice: every planned evaluation is either
pending (dispatched again, with the same eval_id, which agents treat idempotently) or final.

The loop knows no transport: it takes an `EvaluationDispatcher` (submit jobs and collect their
results, the agents it knows, forward an operator command such as `ready` to an agent), a
`RunPublisher` (status, each evaluation, the front) and the services that serve it while it executes
(the operator queryable). `optimizer_agent.bus_run.zenoh_run` composes the zenoh implementations.

The operator acts through `operator_action` (from the run's `operator` queryable); the store is
guarded by one lock because those actions arrive on other threads.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import threading
import time
from dataclasses import dataclass
from typing import Callable, Protocol, Sequence

import numpy as np

from common import messages as m
from common import run_defaults
from common import objectives as obj
from common.status import (OK, RUN_ABORTED, RUN_FINISHED, RUN_PAUSED, RUN_RUNNING, RUN_STARTING, RUN_WAITING,
                           SCORED_STATUSES)

from .dispatcher import AgentEntry, DispatchControl, Job
from .hypervolume import front_mask, hypervolume
from .ordering import order_genomes
from .store import RunStore, RunStoreError
from .traces import foot_paths_for_store
from .traces import for_store as traces_for_store

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunSettings:
    """How a run dispatches (the algorithm's settings live in AlgorithmConfig)."""

    kind: str = "sim"  # robot | sim
    surface: str | None = "A"
    distance_m: float = run_defaults.DISTANCE_M
    duration_s: float = run_defaults.DURATION_S
    eval_timeout_s: float = run_defaults.DISPATCHER_EVAL_TIMEOUT_S  # no progress for this long: re-queued
    agents_timeout_s: float | None = None  # give up if no agent appears (None: wait forever)
    traces: str = "full"  # what the store keeps of each result's traces (optimizer_agent.traces)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def evaluation_seed(run_seed: int, individual_id: str) -> int:
    """The simulation seed of an individual: the same for every attempt and agent, so a resumed or
    re-queued evaluation gives the same result."""
    digest = hashlib.sha256(f"{run_seed}/{individual_id}".encode()).digest()
    return int.from_bytes(digest[:8], "big") & (2**63 - 1)


class EvaluationDispatcher(Protocol):
    """Runs evaluations on agents (over the bus: `optimizer_agent.dispatcher.Dispatcher`)."""

    ignored: dict[str, str]  # agent_id -> why it is not used
    without_energy: set[str]  # agents not used because they measure no energy and the run needs it

    def start(self) -> object:
        """Begin following the agents."""

    def close(self) -> None:
        """Stop following the agents."""

    def wait_for_agents(self, count: int, timeout_s: float) -> int:
        """Wait until `count` usable agents are known (or the timeout, s); return how many are."""

    def usable_agents(self) -> list[AgentEntry]:
        """The agents of the run's kind and surface that are there now."""

    def waiting_for(self) -> str:
        """What the agents' side waits for, in words for the operator ('' if nothing)."""

    def run(self, jobs: list[Job], on_result: Callable[[Job, m.EvaluationResult], None],
            control: DispatchControl | None = None) -> list[Job]:
        """Run every job, calling on_result(job, result) once per job as results arrive; honour
        `control` (pause, abort, cancel, ready). Returns the jobs not finished."""

    def command(self, agent_id: str, name: str, reason: str) -> str | None:
        """Forward an operator command (e.g. `ready`) to an agent; None if delivered, else why not."""


class RunPublisher(Protocol):
    """Where the run tells the world how it goes (over the bus: `bus_run.BusRunPublisher`)."""

    def status(self, status: m.RunStatus) -> None: ...

    def evaluation(self, evaluation: m.RunEvaluation) -> None: ...

    def front(self, front: m.RunFront) -> None: ...


class RunService(Protocol):
    """Something served while the run executes (e.g. the operator queryable)."""

    def start(self) -> object: ...

    def close(self) -> None: ...


class EvolutionRun:
    def __init__(self, store: RunStore, settings: RunSettings, dispatcher: EvaluationDispatcher,
                 publisher: RunPublisher, services: Sequence[RunService] = (),
                 on_update: Callable[["EvolutionRun"], None] | None = None,
                 on_message: Callable[[str], None] | None = None,
                 restore: Callable[[], object] | None = None):
        """restore(): the algorithm to run (the ask/tell protocol of algorithm.Evolution), new or
        resumed from the store; default store.restore_evolution (the run's AlgorithmConfig)."""
        self.store = store
        self._restore = restore or store.restore_evolution
        self.settings = settings
        self.run_id = store.run_id
        self.on_update = on_update or (lambda run: None)
        self.on_message = on_message or (lambda text: log.info(text))
        self._lock = threading.RLock()
        self.control = DispatchControl()
        self.dispatcher = dispatcher
        self.publisher = publisher
        self.services = list(services)
        self.evolution = None
        self.state = RUN_STARTING
        self._running: list[Job] = []  # the current batch's jobs (submitted ones have an agent_id)
        self._last_finished: str | None = None
        self._status_stop = threading.Event()
        # ask + tell + store per generation (P7): wall time, and this thread's CPU time (the wall
        # time also counts waiting for cores the agents use)
        self.optimizer_ms: list[float] = []
        self.optimizer_cpu_ms: list[float] = []
        self._results_version = 0  # bumped at each change of _results: the hypervolume's cache key
        self._hv_cache: tuple[int, float] = (-1, 0.0)
        self.objectives = store.objectives_names  # the run's (common.objectives), frozen with it
        with self._lock:
            self._reload_results()

    def _reload_results(self) -> None:
        """The counting results so far, in eval order: (individual_id, the run's objectives read by
        common.objectives, parameters). Kept in memory so that a generation's bookkeeping does not
        grow with the run."""
        params = {i["individual_id"]: i["parameters"] for i in self.store.individuals()}
        self._results = [(e["individual_id"], obj.values(e, self.objectives), params[e["individual_id"]])
                         for e in sorted(self.store.evaluations(statuses=SCORED_STATUSES),
                                         key=lambda e: e["result_seq"])]
        self._results_version += 1

    @property
    def _hv_points(self) -> list[tuple[float, ...]]:
        return [values for _, values, _ in self._results]

    # --- numbers for the progress display and the status message ---------------------------------
    @property
    def seed(self) -> int:
        return int(self.store.config.get("algorithm", {}).get("seed", 0))

    @property
    def generations(self) -> int:
        return int(self.store.config.get("algorithm", {}).get("generations", run_defaults.GENERATIONS))

    @property
    def population(self) -> int:
        return int(self.store.config.get("algorithm", {}).get("population", run_defaults.POPULATION))

    @property
    def evaluations_done(self) -> int:
        return len(self._results)

    @property
    def hypervolume(self) -> float:
        """Of the counting results so far; computed once per change of them (it is asked for at
        every result, by the status, the evaluation message and the front)."""
        version, value = self._hv_cache
        current = self._results_version  # read first: the results change before their version does
        if version != current:
            points = self._hv_points
            value = hypervolume(points, self.objectives) if points else 0.0
            self._hv_cache = (current, value)
        return value

    def status(self) -> m.RunStatus:
        gen = self.evolution.generation if self.evolution is not None else 0
        return m.RunStatus(
            sender="optimizer", run_id=self.run_id, state=self.state,
            generation=gen, generations=self.generations,
            evaluations_done=self.evaluations_done,
            evaluations_planned=self.population * self.generations,
            hypervolume=self.hypervolume, paused=self.control.paused.is_set(),
            waiting_for="; ".join(w for w in (self.control.waiting_for, self.dispatcher.waiting_for()) if w),
            agents=sorted(a.agent_id for a in self.dispatcher.usable_agents()),
            refused_results=getattr(self.dispatcher, "counters", {}).get("rejected_results", 0),
        )

    def _publish_status(self) -> None:
        try:
            self.publisher.status(self.status())
        except Exception:  # noqa: BLE001 - status is best effort
            log.debug("status publish failed", exc_info=True)

    def _status_loop(self) -> None:
        while not self._status_stop.wait(1.0):
            self._publish_status()
            try:
                self.on_update(self)
            except Exception:  # noqa: BLE001 - a display error must not stop the status
                log.exception("progress display failed")

    # --- the loop --------------------------------------------------------------------------------
    def execute(self) -> str:
        """Run (or continue) the evolution to its end; returns finished | aborted."""
        if self.store.finished:
            self.state = self.store.state
            return self.state
        self.dispatcher.start()
        for service in self.services:
            service.start()
        status_thread = threading.Thread(target=self._status_loop, name="run-status", daemon=True)
        status_thread.start()
        try:
            self.state = RUN_WAITING
            self.control.waiting_for = f"an agent of kind {self.settings.kind}" + (
                f" on surface {self.settings.surface}" if self.settings.surface else "")
            n = self.dispatcher.wait_for_agents(1, self.settings.agents_timeout_s or 1e9)
            if n == 0 and self.dispatcher.without_energy:
                raise RuntimeError(
                    f"agent {sorted(self.dispatcher.without_energy)[0]} does not measure energy, and the run's "
                    f"objectives ({obj.text(self.objectives)}) include cot; use agents that do (simulation "
                    "agents; a robot whose servos report current) or a run without cot")
            if n == 0:
                raise RuntimeError(
                    f"no {self.settings.kind} agent on surface {self.settings.surface} appeared within "
                    f"{self.settings.agents_timeout_s:.0f} s; start one (dyret sim / dyret robot) or check "
                    f"--connect. Agents seen but not usable: {self.dispatcher.ignored or 'none'}")
            self.control.waiting_for = ""
            self.state = RUN_RUNNING
            with self._lock:
                self.evolution = self._restore()
            while not self.evolution.done:
                if not self._run_generation():
                    self.state = RUN_ABORTED
                    return self.state
            with self._lock:
                self.store.mark_finished()
            self.state = RUN_FINISHED
            return self.state
        finally:
            self._status_stop.set()
            status_thread.join(2.0)
            self._publish_status()
            self.on_update(self)
            for service in self.services:
                service.close()
            self.dispatcher.close()

    def _current_morphology(self) -> tuple[float, float]:
        """(femur, tibia) mm of the last evaluated individual: where the robot's legs are now."""
        if not self._results:
            return (0.0, 0.0)
        p = self._results[-1][2]
        return (p["femur_length"], p["tibia_length"])

    def _run_generation(self) -> bool:
        ev = self.evolution
        g = ev.generation
        with self._lock:
            t0, c0 = time.perf_counter(), time.thread_time()
            genomes = ev.ask()
            self.store.start_generation(g, genomes, order_genomes(genomes, self._current_morphology()))
            ask_ms, ask_cpu_ms = (time.perf_counter() - t0) * 1e3, (time.thread_time() - c0) * 1e3
        while True:
            with self._lock:
                planned = {e["individual_id"] for e in self.store.pending(g)}
                for iid in self.store.missing(g):  # e.g. aborted attempts: plan them again
                    if iid not in planned:
                        self.store.plan_evaluation(iid)
                pending = self.store.pending(g)
                if not pending:
                    # Tell under the same lock hold that saw nothing pending: an operator retry or
                    # discard in between would leave the generation without a result.
                    t0, c0 = time.perf_counter(), time.thread_time()
                    G, O = self.store.objectives(g)
                    ev.tell(G, O)
                    self.store.save_state(g, ev.state_bytes())
                    self.optimizer_ms.append(ask_ms + (time.perf_counter() - t0) * 1e3)
                    self.optimizer_cpu_ms.append(ask_cpu_ms + (time.thread_time() - c0) * 1e3)
                    break
            jobs = [self._job(e) for e in pending]
            with self._lock:
                self._running = jobs
            self.dispatcher.run(jobs, self._on_result, self.control)
            with self._lock:
                self._running = []
            if self.control.aborted.is_set():
                with self._lock:
                    self.store.abort_pending("operator abort")
                return False
        self._publish_front(g)
        self.on_update(self)
        return True

    def _job(self, e: dict) -> Job:
        ind = self.store.individual(e["individual_id"])
        req = m.EvaluationRequest(
            sender="optimizer", eval_id=e["eval_id"], run_id=self.run_id, individual_id=e["individual_id"],
            parameters=ind["parameters"], surface=self.settings.surface,
            limits=m.EvaluationLimits(distance_m=self.settings.distance_m, duration_s=self.settings.duration_s),
            seed=evaluation_seed(self.seed, e["individual_id"]), traces=self.settings.traces,
        )
        return Job(request=req)

    def _on_result(self, job: Job, result: m.EvaluationResult) -> None:
        with self._lock:
            try:
                self.store.record_result(
                    job.eval_id, status=result.status, speed_m_per_min=result.speed_m_per_min,
                    stability=result.stability, duration_s=result.duration_s, distance_m=result.distance_m,
                    reason=result.reason, agent_id=result.agent_id, agent_kind=result.agent_kind,
                    surface=result.surface, started_at=result.started_at, compute_s=result.compute_s,
                    surface_parameters=result.surface_parameters,
                    traces=traces_for_store(result.traces, self.settings.traces),
                    foot_paths=foot_paths_for_store(result.foot_paths, self.settings.traces), terrain=result.terrain,
                    energy_j=result.energy_j, cost_of_transport=result.cost_of_transport)
            except RunStoreError as e:  # superseded by the operator meanwhile: keep nothing
                self.on_message(f"result of {job.eval_id} not used: {e}")
                return
            row = self.store.evaluation(job.eval_id)
            if result.status in SCORED_STATUSES:
                self._results.append((job.request.individual_id, obj.values(result, self.objectives),
                                      job.request.parameters))
                self._results_version += 1
            self._last_finished = job.eval_id
        if result.status == OK and result.energy_j is None and obj.needs_energy(self.objectives):
            self.on_message(f"{job.eval_id}: its energy was not measured; it is stored as not measured and "
                            f"scores the worst cost of transport that counts ({obj.COT_REFERENCE:g})")
        self.on_message(f"{job.eval_id} on {result.agent_id}: {result.status}, "
                        f"{result.speed_m_per_min:.2f} m/min, stability {result.stability:.3f}"
                        + (f" ({result.reason})" if result.reason else ""))
        try:
            self.publisher.evaluation(m.RunEvaluation(
                sender="optimizer", run_id=self.run_id, eval_index=row["eval_index"],
                generation=row["generation"], individual_id=job.request.individual_id, eval_id=job.eval_id,
                agent_id=result.agent_id, agent_kind=result.agent_kind, surface=result.surface,
                status=result.status, speed_m_per_min=result.speed_m_per_min, stability=result.stability,
                duration_s=result.duration_s, parameters=job.request.parameters, hypervolume=self.hypervolume,
                cost_of_transport=result.cost_of_transport))
        except Exception:  # noqa: BLE001
            log.debug("evaluation publish failed", exc_info=True)
        self.on_update(self)

    def _publish_front(self, generation: int) -> None:
        with self._lock:
            results = list(self._results)
            hypervolume = self.hypervolume  # of these results
        if not results:
            return
        pts = np.array([values for _, values, _ in results])
        members = [m.FrontMember(individual_id=iid, speed_m_per_min=values[0], stability=values[1], parameters=params)
                   for (iid, values, params), keep in zip(results, front_mask(pts, self.objectives)) if keep]
        try:
            self.publisher.front(m.RunFront(
                sender="optimizer", run_id=self.run_id, generation=generation,
                hypervolume=hypervolume, members=members))
        except Exception:  # noqa: BLE001
            log.debug("front publish failed", exc_info=True)

    # --- the operator ----------------------------------------------------------------------------
    def operator_action(self, action: str, reason: str) -> str | None:
        if action == "pause":
            self.control.paused.set()
            self.state = RUN_PAUSED
            self.on_message("paused by the operator: no new evaluation starts")
        elif action == "resume":
            self.control.paused.clear()
            self.control.waiting_for = ""  # not "paused" any more; the dispatcher says what it waits for next
            self.state = RUN_RUNNING
            self.on_message("resumed by the operator")
        elif action == "abort":
            self.control.aborted.set()
            self.on_message("aborted by the operator; resume later with --resume")
        elif action == "ready":
            self.control.ready.set()
            self._forward_ready(reason)
        elif action in ("retry", "discard"):
            return self._redo(action, reason)
        else:
            return f"unknown action {action!r}"
        self._publish_status()
        return None

    def _redo(self, action: str, reason: str) -> str | None:
        """retry / discard the running evaluation if there is one, else the last finished one of
        this generation; the individual gets a new attempt."""
        with self._lock:
            # running = submitted to an agent; the batch's queued jobs have not run yet
            submitted = {j.eval_id for j in self._running if j.agent_id is not None}
            target = next(iter(sorted(submitted & {e["eval_id"] for e in self.store.pending()})), None)
            running = target is not None
            if target is None:
                target = self._last_finished
            if target is None:
                return f"nothing to {action}: no evaluation has run yet in this session"
            row = self.store.evaluation(target)
            if self.evolution is not None and row["generation"] != self.evolution.generation:
                return (f"nothing to {action}: the last evaluation ({target}) belongs to generation "
                        f"{row['generation']}, which the algorithm has already used")
            try:
                mark = self.store.mark_retried if action == "retry" else self.store.mark_discarded
                new_id = mark(target, reason)
            except RunStoreError as e:
                return str(e)
            if running:
                self.control.cancel.add(target)
            self._last_finished = None
            if not running:
                self._reload_results()
        self.on_message(f"{action}: {target} {'stopped' if running else 'dropped'}; new attempt {new_id}")
        return None

    def _forward_ready(self, reason: str) -> None:
        for agent in self.dispatcher.usable_agents():
            if agent.info.kind == "robot":
                error = self.dispatcher.command(agent.agent_id, "ready", reason or "operator ready")
                if error is not None:
                    self.on_message(f"ready not delivered to {agent.agent_id}: {error}")
