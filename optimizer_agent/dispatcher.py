"""The dispatcher: sends evaluations to the agents on the bus and collects their results.

It finds agents by their liveliness tokens and `info`, keeps only those of the wanted kind and
surface, keeps each one busy with one evaluation at a time, follows progress, and hands every
result to the caller exactly once (the caller commits it, then the dispatcher acknowledges it to the
agent). An evaluation whose simulation agent disappears is re-queued at once; with a robot agent it
waits for the robot to come back and asks it for the result. Stuck evaluations time out. A result
counts only from the keys of the agent the job was sent to, with the job's run, evaluation and
individual ids; any other is counted (`counters["rejected_results"]`), logged and never stored. A
result from the job's own agent must also answer the job (the agent's kind, the job's surface) and
have numbers that follow from its own traces (common.result_check): one that does not is counted the
same way, never stored, its evaluation re-queued on another agent at once, and the agent that sent
it gets no more work from this dispatcher (it lies, or is broken).

Several runs on one bus (other dispatchers, in this process or others) share the agents fairly:
every dispatcher sees the results of the other runs (`eval/*` of every agent), counts the runs
active in the last OTHER_RUN_WINDOW_S, and holds at most its share of the agents' slots (running
plus queued) while others compete; an agent whose state says `idle` may always be taken, so no slot
stays empty when the others have nothing to run. An agent that refused us as busy with another
run's work is offered our next job as soon as one of its results shows a slot has freed.

All zenoh callbacks only enqueue events; one loop thread (the caller's, in `run`) owns the state.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import zenoh

from common import keys
from common import messages as m
from common import run_defaults
from common.edge.bus import RemoteError, Unreached, direct_callback, query, request
from common.result_check import is_surface_name, job_contradiction, traces_contradiction
from common.status import IDLE, INVALID, READY_WAIT, UNAVAILABLE_STATES

log = logging.getLogger(__name__)

POLL_AFTER_S = 2.0  # no news about an evaluation for this long: ask the agent for it
OTHER_RUN_WINDOW_S = 5.0  # a run whose results we saw this recently competes for the agents
SWEEP_S = 0.05  # without news that frees or adds a slot, assign and check timeouts this often
_RESULT_TAG = f'"{m.schema_id(m.EvaluationResult)}"'.encode()


@dataclass
class Job:
    """One evaluation to run: the request (with its eval_id) and bookkeeping."""

    request: m.EvaluationRequest
    needs_ready: bool = False  # robot without self-reset: wait for the operator's ready
    agent_id: str | None = None
    attempts: int = 0
    phase: str = ""
    last_progress: float = 0.0  # monotonic time of the last news from the agent about this job
    last_poll: float = 0.0
    submitting: bool = False  # sent to agent_id, its answer not in yet
    avoid: str | None = None  # timed out on this agent: another one takes it if there is one

    @property
    def eval_id(self) -> str:
        return self.request.eval_id


def mismatch(job: Job, aid: str | None, result: m.EvaluationResult) -> str:
    """Why `result`, received from agent `aid`'s keys, is not the result of `job` ('' if it is):
    only the agent the job was sent to answers it, with the job's run, evaluation and individual."""
    req = job.request
    if aid != job.agent_id:
        return f"it came from agent {aid}, but {job.eval_id} was sent to {job.agent_id}"
    for name, want, got in (("run_id", req.run_id, result.run_id), ("eval_id", req.eval_id, result.eval_id),
                            ("individual_id", req.individual_id, result.individual_id),
                            ("agent_id", job.agent_id, result.agent_id)):
        if got != want:
            return f"its {name} is {got!r}, the job's is {want!r}"
    return ""


@dataclass
class AgentEntry:
    agent_id: str
    info: m.AgentInfo
    alive: bool = True
    jobs: list[Job] = field(default_factory=list)  # submitted: the running one first, then queued
    state: str = IDLE
    state_detail: str = ""
    rejected_until: float = 0.0  # back off after a rejection (cooling down, fault)
    rejected_at: float = -1e9
    last_reason: str = ""
    refused: str = ""  # why it gets no more work: it sent a result its job or its traces contradict


def _news_from_state(agent: AgentEntry, eval_id: str | None) -> None:
    """An agent's state naming the evaluation it runs is news of that job and of the jobs queued
    behind it there (accepted, not started: no result of theirs can have been lost), so they need
    no poll; the jobs before it have ended there and hear of their results, or are polled."""
    if eval_id is None:
        return
    now = time.monotonic()
    found = False
    for job in agent.jobs:
        found = found or job.eval_id == eval_id
        if found and not job.submitting:
            job.last_progress = now


@dataclass
class DispatchControl:
    """What the operator can change while a batch runs (set from other threads)."""

    paused: threading.Event = field(default_factory=threading.Event)
    aborted: threading.Event = field(default_factory=threading.Event)
    ready: threading.Event = field(default_factory=threading.Event)  # operator's `ready`
    cancel: set = field(default_factory=set)  # eval_ids to stop and give back (retry/discard)
    waiting_for: str = ""


class Dispatcher:
    def __init__(self, session: zenoh.Session, *, kind: str = "sim", surface: str | None = None,
                 eval_timeout_s: float = run_defaults.DISPATCHER_EVAL_TIMEOUT_S, query_timeout_s: float = 5.0,
                 on_status: Callable[[str], None] | None = None, needs_energy: bool = False):
        """needs_energy: the run minimises the cost of transport, so an agent whose AgentInfo does
        not say it measures energy is not used (`without_energy`), and waiting for agents ends as
        soon as one such agent is all there is."""
        self.session = session
        self.kind = kind
        self.surface = surface
        self.needs_energy = needs_energy
        self.without_energy: set[str] = set()  # agents of the run's kind and surface that measure no energy
        self.eval_timeout_s = eval_timeout_s
        self.query_timeout_s = query_timeout_s
        self.on_status = on_status or (lambda text: None)
        self.agents: dict[str, AgentEntry] = {}
        self.ignored: dict[str, str] = {}  # agent_id -> why it is not used
        self._events: queue.Queue = queue.Queue()
        self._entities: list = []
        self.counters = {"requeued": 0, "timeouts": 0, "rejections": 0, "bad_messages": 0, "queued_on_agents": 0,
                         "duplicate_results": 0, "polls": 0, "rejected_results": 0, "held_back": 0}
        self._run_ids: set[str] = set()  # the runs of the jobs given to this dispatcher
        self._other_runs: dict[str, float] = {}  # run_id -> monotonic time of its last result seen

    # --- lifecycle ----------------------------------------------------------------------------
    def start(self) -> "Dispatcher":
        self._entities.append(self.session.liveliness().declare_subscriber(
            keys.AGENTS_ALL, self._on_liveliness, history=True))
        self._entities.append(self.session.declare_subscriber(
            f"{keys.PREFIX}/agents/*/eval/*", direct_callback(self._on_eval_update)))
        self._entities.append(self.session.declare_subscriber(keys.ALL_STATES, direct_callback(self._on_state)))
        return self

    def close(self) -> None:
        for e in self._entities:
            try:
                e.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self._entities.clear()

    # --- zenoh callbacks: enqueue only --------------------------------------------------------
    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        aid = keys.agent_id_from_key(str(sample.key_expr))
        if aid:
            self._events.put(("up" if sample.kind == zenoh.SampleKind.PUT else "down", aid, None))

    def _on_eval_update(self, sample: zenoh.Sample) -> None:
        try:
            msg = m.decode_one_of((m.EvaluationProgress, m.EvaluationResult), sample.payload)
        except m.MessageError as e:  # e.g. a result out of its physical range (S6): never used
            self.counters["bad_messages"] += 1
            if _RESULT_TAG in sample.payload.to_bytes()[:4096]:  # a result: the user sees it counted
                self.counters["rejected_results"] += 1
            log.info("refused an update on %s: %s", sample.key_expr, str(e)[:300])
            return
        key = str(sample.key_expr)
        aid = keys.agent_id_from_key(key)
        if keys.eval_id_from_key(key) != msg.eval_id:  # the key names another evaluation than the payload
            if isinstance(msg, m.EvaluationResult):
                self._events.put(("rejected", aid, (msg, f"it was published on {key}")))
            return
        self._events.put(("update", aid, msg))

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            msg = m.decode(m.AgentState, sample.payload)
        except m.MessageError:
            self.counters["bad_messages"] += 1
            return
        self._events.put(("state", msg.agent_id, msg))

    # --- the loop -----------------------------------------------------------------------------
    def wait_for_agents(self, count: int = 1, timeout_s: float = 30.0) -> int:
        """Process events until `count` usable agents are known (or the timeout); return how many."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self._drain(0.1, {}, lambda job, res: None)
            if len(self.usable_agents()) >= count or (self.without_energy and not self.usable_agents()):
                break
        return len(self.usable_agents())

    def waiting_for(self) -> str:
        """What the run is waiting for on the agents' side, in words for the operator ('' if
        nothing): a robot at the start pose waiting for `ready`, cooling down, in fault, or agents
        refusing work."""
        notes = []
        now = time.monotonic()
        for a in self.usable_agents():
            if a.state == READY_WAIT:
                notes.append(f"operator `ready`: {a.agent_id} is at the start pose")
            elif a.state in UNAVAILABLE_STATES:
                notes.append(f"{a.agent_id} {a.state}" + (f" ({a.state_detail})" if a.state_detail else ""))
            elif not a.jobs and now - a.rejected_at < 3.0 and a.last_reason:
                notes.append(f"{a.agent_id} refuses work: {a.last_reason}")
        refused = [a for a in list(self.agents.values()) if a.alive and a.refused]
        if refused and not self.usable_agents():  # say why the run stands still, never wait in silence
            notes.append(f"no agent left to use: {len(refused)} given no more work ({refused[0].agent_id} "
                         f"{refused[0].refused[:160]}); start other agents")
        return "; ".join(notes)

    def usable_agents(self) -> list[AgentEntry]:
        # list(): called from the status and operator threads while the loop adds agents
        return [a for a in list(self.agents.values()) if a.alive and not a.refused]

    def command(self, agent_id: str, name: str, reason: str, timeout_s: float = 2.0) -> str | None:
        """Forward an operator command (e.g. `ready`) to an agent; None if it answered, else why not."""
        try:
            request(self.session, keys.command(agent_id, name), m.SimpleCommand(sender="optimizer", reason=reason),
                    m.CommandReply, timeout_s)
        except (TimeoutError, RemoteError, m.MessageError) as e:
            return str(e)
        return None

    def run(self, jobs: list[Job], on_result: Callable[[Job, m.EvaluationResult], None],
            control: DispatchControl | None = None) -> list[Job]:
        """Run every job; call on_result(job, result) once per job, in completion order.

        Returns the jobs not finished (empty unless the batch was aborted or a job was cancelled
        by the operator; cancelled jobs are returned so the caller can re-plan them).
        """
        control = control or DispatchControl()
        pending = list(jobs)
        self._run_ids.update(j.request.run_id for j in jobs)
        inflight: dict[str, Job] = {}
        done: set[str] = set()
        returned: list[Job] = []

        def finish(job: Job, result: m.EvaluationResult) -> None:
            if job.eval_id in done:
                self.counters["duplicate_results"] += 1
                return
            done.add(job.eval_id)
            inflight.pop(job.eval_id, None)
            self._release(job)
            # The agent is free: give it its next evaluation before we spend time committing this
            # one, so agents never wait for the store. The result is committed before the caller's
            # algorithm can use it, and acknowledged to the agent only once committed.
            self._assign(pending, inflight, control)
            on_result(job, result)
            self._ack(job.agent_id, job.eval_id)

        changed, sweep_at = True, 0.0  # news that may free or add a slot; the next sweep
        while pending or inflight:
            if control.aborted.is_set():
                self._settle_submits(inflight, finish, pending)  # a submit answered later would run
                for job in inflight.values():
                    self._stop(job)
                return pending + list(inflight.values())
            if control.cancel:
                self._settle_submits(inflight, finish, pending, control.cancel)
            for eid in list(control.cancel):
                changed = True
                control.cancel.discard(eid)
                job = inflight.pop(eid, None)
                if job is not None:
                    self._stop(job)
                    returned.append(job)
                else:  # not submitted (yet, or again after a re-queue): never run it
                    job = next((j for j in pending if j.eval_id == eid), None)
                    if job is not None:
                        pending.remove(job)
                        returned.append(job)
            # Most news is progress, which frees no slot: assigning (every agent) and checking
            # timeouts (every job) after each piece of it took a fifth of this loop's CPU at 32 agents.
            now = time.monotonic()
            sweep = now >= sweep_at
            if changed or sweep:
                self._assign(pending, inflight, control)
            changed = self._drain(SWEEP_S, inflight, finish, pending=pending)
            if sweep:
                self._check_timeouts(pending, inflight)
                sweep_at = now + SWEEP_S
        return returned

    def _settle_submits(self, inflight: dict[str, Job], finish, pending, eval_ids=None) -> None:
        """Process events until every submit in flight (of eval_ids, if given) has its answer (or
        query_timeout_s passed), so that a stop sent next reaches an evaluation the agent knows of."""
        deadline = time.monotonic() + self.query_timeout_s + 1.0
        while time.monotonic() < deadline and any(
                j.submitting and (eval_ids is None or j.eval_id in eval_ids) for j in inflight.values()):
            self._drain(0.05, inflight, finish, pending=pending)

    def _drain(self, timeout_s: float, inflight: dict[str, Job], finish, pending=None) -> bool:
        """Process the events waiting (or the first within timeout_s); True if one of them may
        have freed or added a slot (anything but progress and a state the agent already had)."""
        try:
            event = self._events.get(timeout=timeout_s)
        except queue.Empty:
            return False
        changed = False
        while True:
            kind, aid, payload = event
            changed = changed or kind not in ("update", "alive", "state") or isinstance(payload, m.EvaluationResult)
            if kind == "up":
                self._agent_up(aid)
            elif kind == "down":
                self._agent_down(aid, pending, inflight)
            elif kind == "state" and aid in self.agents:
                agent = self.agents[aid]
                changed = changed or agent.state != payload.state
                agent.state, agent.state_detail = payload.state, payload.detail
                _news_from_state(agent, payload.eval_id)
            elif kind == "alive":  # a poll found the job still running
                job = inflight.get(payload)
                if job is not None:
                    job.last_progress = time.monotonic()
            elif kind == "forgotten":  # the agent restarted and lost it: run it again
                job = inflight.pop(payload, None)
                if job is not None and pending is not None:
                    self._release(job)
                    job.agent_id = None
                    pending.insert(0, job)
                    self.counters["requeued"] += 1
                    self.on_status(f"evaluation {payload} re-queued: agent {aid} no longer knows it")
            elif kind == "rejected":
                self._reject(payload[0], aid, payload[1])
            elif kind == "submitted":
                self._submitted(aid, *payload, inflight, pending)
            elif kind == "update":
                job = inflight.get(payload.eval_id)
                if job is None:
                    if isinstance(payload, m.EvaluationResult):
                        self._foreign_result(aid, payload)  # finished already (a late duplicate) or never ours
                elif isinstance(payload, m.EvaluationResult):
                    why = mismatch(job, aid, payload)
                    if why:
                        self._reject(payload, aid, why)
                    elif why := self._contradiction(job, payload):
                        self._refuse(job, payload, why, inflight, pending)
                    else:
                        finish(job, payload)
                elif aid == job.agent_id:  # progress from anyone else must not keep a stuck job alive
                    job.phase, job.last_progress = payload.phase, time.monotonic()
            try:
                event = self._events.get_nowait()
            except queue.Empty:
                return changed

    def _foreign_result(self, aid: str | None, result: m.EvaluationResult) -> None:
        """Another run's result (or a late duplicate of ours): that run competes for the agents, and
        the agent has a free slot now, so a busy refusal from it no longer holds us back."""
        if result.run_id not in self._run_ids:
            self._other_runs[result.run_id] = time.monotonic()
        agent = self.agents.get(aid) if aid else None
        if agent is not None and agent.last_reason.startswith("busy"):
            agent.rejected_until = 0.0

    def competing_runs(self) -> int:
        """Runs other than ours seen using the agents in the last OTHER_RUN_WINDOW_S."""
        now = time.monotonic()
        for rid, seen in list(self._other_runs.items()):
            if now - seen > OTHER_RUN_WINDOW_S:
                del self._other_runs[rid]
        return len(self._other_runs)

    def _share(self, agents: list[AgentEntry]) -> int:
        """The slots (running + queued) this dispatcher may hold: all of them alone, else its share."""
        slots = sum(1 + a.info.queue_depth for a in agents)
        runs = 1 + self.competing_runs()
        return slots if runs == 1 else -(-slots // runs)

    def _reject(self, result, aid: str | None, why: str) -> None:
        """A result that is not the answer to the job it names: counted and logged, never stored."""
        self.counters["rejected_results"] += 1
        log.warning("rejected a result for %s from agent %s: %s (not stored)", result.eval_id, aid, why)

    def _contradiction(self, job: Job, result: m.EvaluationResult) -> str:
        """Why the result of `job` from its own agent does not count ('' if it does)."""
        agent = self.agents.get(job.agent_id)
        info = agent.info if agent is not None else None
        if info is None:
            return f"agent {job.agent_id} is not known"
        if agent.refused:  # e.g. a job it had accepted before it was found out
            return f"agent {agent.agent_id} gets no more work ({agent.refused})"
        return (job_contradiction(result, kind=info.kind, agent_surface=info.surface, job_surface=job.request.surface)
                or traces_contradiction(result, job.request.traces))

    def _refuse(self, job: Job, result: m.EvaluationResult, why: str, inflight, pending) -> None:
        """A result its own agent sent that contradicts its job or its traces: counted, not stored, the
        evaluation re-queued at once on another agent, and that agent given no more work."""
        self._reject(result, job.agent_id, why)
        agent = self.agents.get(job.agent_id)
        if agent is not None and not agent.refused:
            agent.refused = f"refused its result of {job.eval_id}: {why}"[:300]
            self.ignored[agent.agent_id] = agent.refused
            self.on_status(f"agent {agent.agent_id} gets no more work: {agent.refused}")
            for other in list(agent.jobs):  # its queued jobs too: it is not trusted with them
                if other is not job and other.eval_id in inflight and not other.submitting:
                    self._stop(other)
                    inflight.pop(other.eval_id, None)
                    if pending is not None:
                        pending.insert(0, other)
                    self.counters["requeued"] += 1
        inflight.pop(job.eval_id, None)
        self._release(job)
        job.agent_id = None
        if pending is not None:
            pending.insert(0, job)
        self.counters["requeued"] += 1

    # --- agents -------------------------------------------------------------------------------
    def _agent_up(self, aid: str) -> None:
        try:
            info = request(self.session, keys.info(aid), None, m.AgentInfo, self.query_timeout_s)
        except (RemoteError, TimeoutError, m.MessageError) as e:
            self.ignored[aid] = f"no valid info: {e}"
            return
        if info.kind != self.kind:
            self.ignored[aid] = f"kind {info.kind}, the run wants {self.kind}"
            return
        if info.surface is not None and not is_surface_name(info.surface):
            self.ignored[aid] = f"its surface {info.surface[:80]!r} is not a surface name"
            return
        if self.surface and info.surface and info.surface != self.surface:
            self.ignored[aid] = f"surface {info.surface}, the run wants {self.surface}"
            return
        if self.needs_energy and not info.measures_energy:
            self.without_energy.add(aid)
            self.ignored[aid] = "it does not measure energy, and the run's objectives include cot"
            return
        self.without_energy.discard(aid)
        entry = self.agents.get(aid)
        if entry is not None and entry.refused:  # coming back does not make it trusted again
            entry.alive = True
            return
        if entry is None:
            self.agents[aid] = AgentEntry(aid, info)
            self.on_status(f"agent {aid} joined ({info.kind}, surface {info.surface})")
        else:
            entry.alive, entry.info = True, info
            self.on_status(f"agent {aid} is back")
            if entry.jobs:  # a robot that returned: ask for the result it kept
                self._recover(entry)

    def _agent_down(self, aid: str, pending, inflight) -> None:
        entry = self.agents.get(aid)
        if entry is None:
            return
        entry.alive = False
        self.on_status(f"agent {aid} left")
        if not entry.jobs or pending is None:
            return
        if entry.info.kind == "sim":  # re-queue at once on another agent, same eval_ids, same order
            jobs, entry.jobs = entry.jobs, []
            for job in reversed(jobs):
                inflight.pop(job.eval_id, None)
                job.agent_id = None
                pending.insert(0, job)
                self.counters["requeued"] += 1
                self.on_status(f"evaluation {job.eval_id} re-queued: agent {aid} disappeared")
        # a robot keeps its job: we wait for it to come back

    def _recover(self, entry: AgentEntry) -> None:
        job = entry.jobs[0]
        try:
            rep = request(self.session, keys.eval_result(entry.agent_id, job.eval_id), None,
                          m.ResultReply, self.query_timeout_s)
        except (RemoteError, TimeoutError, m.MessageError):
            return
        if rep.state == "done" and rep.result is not None:
            self._events.put(("update", entry.agent_id, rep.result))
        elif rep.state == "unknown":  # the agent restarted and forgot it: submit again
            self._submit(entry, job)

    # --- submitting ---------------------------------------------------------------------------
    def _assign(self, pending: list[Job], inflight: dict[str, Job], control: DispatchControl) -> None:
        if control.aborted.is_set():
            return
        if control.paused.is_set():
            control.waiting_for = "paused by the operator"
            return
        now = time.monotonic()
        agents = self.usable_agents()
        share = self._share(agents) if pending else 0

        def may_take(agent: AgentEntry) -> bool:
            """Within our share of the slots, or an agent that says it is idle (nobody's)."""
            if len(inflight) < share or (agent.state == "idle" and not agent.jobs):
                return True
            self.counters["held_back"] += 1
            return False

        for agent in agents:  # first every idle agent gets a job...
            if not pending:
                break
            if agent.jobs or agent.rejected_until > now or not may_take(agent):
                continue
            job = pending[0]
            if job.avoid == agent.agent_id and len(agents) > 1:
                continue
            if job.needs_ready and not agent.info.can_self_reset:
                if not control.ready.is_set():
                    control.waiting_for = (f"operator `ready` for {job.eval_id} on {agent.agent_id} "
                                           f"(put the robot at the start)")
                    continue
                control.ready.clear()
            control.waiting_for = ""
            pending.pop(0)
            if self._submit(agent, job):
                inflight[job.eval_id] = job
            else:
                pending.insert(0, job)
        # ...then agents that queue get the next ones behind their running one, but only while
        # more jobs wait than there are agents: the last of a batch go to whichever agent frees
        # first, so no agent idles at the end while another still has a queue.
        for agent in agents:
            while (len(pending) > len(agents) and agent.jobs and agent.rejected_until <= now
                   and len(agent.jobs) <= agent.info.queue_depth and not pending[0].needs_ready
                   and pending[0].avoid != agent.agent_id
                   and len(inflight) < share):
                job = pending.pop(0)
                if not self._submit(agent, job):
                    pending.insert(0, job)
                    break
                inflight[job.eval_id] = job
                self.counters["queued_on_agents"] += 1
        if pending and not self.usable_agents():
            control.waiting_for = f"an agent of kind {self.kind}" + (
                f" on surface {self.surface}" if self.surface else "")

    def _submit(self, agent: AgentEntry, job: Job) -> bool:
        """Send the job to the agent without waiting for its answer (an event, see _submitted):
        the job holds its slot on the agent meanwhile, so many submits can be on their way at once.
        False if the query could not even be sent."""
        job.attempts += 1
        aid, eid, attempt = agent.agent_id, job.eval_id, job.attempts
        job.agent_id, job.submitting = aid, True
        job.last_progress = time.monotonic()
        if job not in agent.jobs:
            agent.jobs.append(job)
        try:
            query(self.session, keys.eval_submit(aid), job.request, m.SubmitReply,
                  lambda answer: self._events.put(("submitted", aid, (eid, attempt, answer))), self.query_timeout_s)
        except Exception as e:  # noqa: BLE001 - e.g. the session is closing
            self._submit_failed(agent, job, str(e))
            return False
        return True

    def _submit_failed(self, agent: AgentEntry, job: Job, why: str, backoff_s: float = 1.0) -> None:
        self._release(job)
        job.agent_id, job.submitting = None, False
        agent.rejected_until = time.monotonic() + backoff_s
        agent.last_reason = why

    def _submitted(self, aid: str, eid: str, attempt: int, answer, inflight: dict[str, Job],
                   pending: list[Job] | None) -> None:
        """The agent's answer to a submit (or the error in its place)."""
        job = inflight.get(eid)
        agent = self.agents.get(aid)
        if job is None or job.agent_id != aid or not job.submitting or job.attempts != attempt or agent is None:
            return  # finished (its result came first), given back meanwhile, or sent again since
        job.submitting = False
        rep = answer if isinstance(answer, m.SubmitReply) else None
        if rep is not None and (rep.accepted or rep.permanent):
            job.last_progress = time.monotonic()
            if not rep.accepted:
                # The individual can never run there (e.g. a gait the legs cannot follow): it scores
                # invalid instead of being offered again and again.
                self.on_status(f"{aid} refused {eid} for good: {rep.reason}")
                self._events.put(("update", aid, m.EvaluationResult(
                    sender=aid, eval_id=eid, run_id=job.request.run_id,
                    individual_id=job.request.individual_id, agent_id=aid,
                    agent_kind=agent.info.kind, surface=agent.info.surface, status=INVALID,
                    speed_m_per_min=0.0, stability=-1.0, duration_s=0.0, distance_m=0.0,
                    reason=f"refused by {aid}: {rep.reason}"[:2000], started_at=time.time(),
                    parameters=job.request.parameters)))
            elif rep.state == "done" and rep.result is not None:  # it already ran (idempotent resubmit)
                self._events.put(("update", aid, rep.result))
            return
        # not taken: the job goes back to the front of the queue
        inflight.pop(eid, None)
        if pending is not None:
            pending.insert(0, job)
        if isinstance(answer, Unreached):  # nobody got it (routes not known yet): soon again
            self._submit_failed(agent, job, str(answer), backoff_s=0.1)
            return
        self.counters["rejections"] += 1
        if rep is not None:
            self._submit_failed(agent, job, rep.reason)
            agent.rejected_at = time.monotonic()
            self.on_status(f"{aid} rejected {eid}: {rep.reason}")
        else:
            self._submit_failed(agent, job, str(answer))
            log.warning("submit of %s to %s failed: %s", eid, aid, answer)

    def _stop(self, job: Job) -> None:
        """Stop this job on its agent (running: aborted; queued: dropped), nothing else there."""
        if job.agent_id is None:
            return
        try:
            request(self.session, keys.command(job.agent_id, "stop"),
                    m.SimpleCommand(reason="operator", eval_id=job.eval_id), m.CommandReply, self.query_timeout_s)
        except (TimeoutError, RemoteError, m.MessageError):
            pass
        self._release(job)
        job.agent_id = None

    def _release(self, job: Job) -> None:
        """The job no longer occupies its agent."""
        agent = self.agents.get(job.agent_id) if job.agent_id else None
        if agent is not None:
            agent.jobs = [j for j in agent.jobs if j is not job]

    def _ack(self, aid: str | None, eval_id: str) -> None:
        """Tell the agent it may forget the result (fire and forget: an agent that misses it keeps
        the result until its bounded cache drops it, which is harmless)."""
        if aid is None:
            return
        try:
            # no handler kept: zenoh drops the reply in its own thread, with no Python call per ack
            self.session.get(keys.eval_result(aid, eval_id), encoding=m.ENCODING_JSON, timeout=self.query_timeout_s,
                             payload=m.encode(m.ResultQuery(ack=True, reply_result=False)))
        except Exception:  # noqa: BLE001
            log.info("could not acknowledge %s on %s (it keeps the result; harmless)", eval_id, aid)

    def _poll(self, job: Job) -> None:
        """Ask the agent about a job we have heard nothing of for a while (a put can be lost, e.g.
        while a new link's declarations propagate or a router restarts); the answer comes back as
        an event. Non-blocking."""
        aid, eid = job.agent_id, job.eval_id

        def on_reply(reply) -> None:
            if reply.ok is None:
                return
            try:
                rep = m.decode(m.ResultReply, reply.ok.payload)
            except m.MessageError:
                self.counters["bad_messages"] += 1
                return
            if rep.state == "done" and rep.result is not None:
                self._events.put(("update", aid, rep.result))
            elif rep.state in ("accepted", "running"):
                self._events.put(("alive", aid, eid))
            elif rep.state == "unknown":
                self._events.put(("forgotten", aid, eid))

        self.counters["polls"] = self.counters.get("polls", 0) + 1
        try:
            self.session.get(keys.eval_result(aid, eid), direct_callback(on_reply), timeout=self.query_timeout_s)
        except Exception:  # noqa: BLE001 - the next poll tries again
            log.debug("poll of %s failed", eid, exc_info=True)

    def _check_timeouts(self, pending: list[Job], inflight: dict[str, Job]) -> None:
        now = time.monotonic()
        for job in list(inflight.values()):
            agent = self.agents.get(job.agent_id) if job.agent_id else None
            if agent is not None and not agent.alive:
                continue  # robot away: waiting for it is the policy
            if job.submitting:  # its submit's own timeout answers for it
                continue
            if job.agent_id and now - job.last_progress > POLL_AFTER_S and now - job.last_poll > POLL_AFTER_S:
                job.last_poll = now
                self._poll(job)
            if now - job.last_progress > self.eval_timeout_s:
                self.counters["timeouts"] += 1
                self.on_status(f"evaluation {job.eval_id} on {job.agent_id} timed out; re-queued")
                job.avoid = job.agent_id
                self._stop(job)
                inflight.pop(job.eval_id, None)
                pending.insert(0, job)
