"""The Zenoh edge every evaluating agent (robot or simulation) shares, so both speak one interface.

An agent is an `EvaluatorCore` (its logic, testable without a bus) plus this edge, which owns the
bus side of docs/bus.md: the liveliness token, `info`, `state`, telemetry publishers, `eval/submit` with
an immediate accept/reject, progress and result publication (with no more raw traces than the
request asks for, common.traces), the `eval/<id>/result` queryable (results kept until
acknowledged), idempotent `eval_id`s and the `cmd/*` queryables, whose payloads it decodes and
hands to the core as typed messages through common.commands.
"""

from __future__ import annotations

from typing import Callable, Protocol

from .. import commands
from .. import messages as m
from ..status import IDLE, INVALID, OK

ProgressFn = Callable[[str, float, float], None]  # phase, elapsed_s, distance_m


class Rejection(str):
    """A reason to refuse a request that no retry can cure (e.g. a gait the legs cannot follow):
    return one from `check_request` and the optimizer records the evaluation `invalid` instead of
    submitting it again. A plain str means "not now" (busy, cooling down, fault)."""

    permanent = True
TelemetryFn = Callable[[str, m.Message], None]  # stream name (keys.TELEMETRY_STREAMS), message
StateFn = Callable[[str, str], None]  # state name, detail


class EvaluatorCore(Protocol):
    """What an agent's core provides to the edge. Every method but `evaluate` must return quickly."""

    agent_id: str
    kind: str  # "robot" | "sim"

    def info(self) -> m.AgentInfo:
        """The agent's description (kind, surface, limits, can_self_reset, ...)."""

    def state(self) -> tuple[str, str]:
        """Current (state, detail), state one of messages.AgentStateName."""

    def check_request(self, request: m.EvaluationRequest) -> str | None:
        """Why this request cannot start now (busy, cooling down, fault, wrong surface...), or None.
        Called before accepting; parameters are already validated by the decoder. Return a
        Rejection for a reason that will never go away for this individual."""

    def evaluate(self, request: m.EvaluationRequest, progress: ProgressFn,
                 should_abort: Callable[[], bool]) -> m.EvaluationResult:
        """Run one evaluation to the end (on the edge's worker thread) and return its result.
        Call progress() at phase changes and a few times a second; poll should_abort()."""

    # cmd/<name> (common.commands.COMMANDS): the edge has decoded the payload; reply ok=False
    # with the reason for anything refused (common.commands.reply builds a reply).
    def cmd_gait(self, message: m.GaitCommand) -> m.CommandReply: ...
    def cmd_morphology(self, message: m.MorphologyCommand) -> m.CommandReply: ...
    def cmd_torque(self, message: m.TorqueCommand) -> m.CommandReply: ...
    def cmd_stop(self, message: m.SimpleCommand) -> m.CommandReply: ...
    def cmd_estop(self, message: m.SimpleCommand) -> m.CommandReply: ...
    def cmd_reset(self, message: m.SimpleCommand) -> m.CommandReply: ...
    def cmd_reboot(self, message: m.SimpleCommand) -> m.CommandReply: ...
    def cmd_ready(self, message: m.SimpleCommand) -> m.CommandReply: ...

    def attach(self, telemetry: TelemetryFn, state_changed: StateFn,
               watched: Callable[[str], bool] | None = None) -> None:
        """Called once by the edge: where to send telemetry and state changes from now on.
        watched(stream) says whether anyone subscribes to that telemetry stream now (None: assume
        everyone does); a core may skip building what nobody watches (the edge drops it anyway)."""

    def close(self) -> None:
        """Stop everything safely (torque off / stop stepping)."""

    # Optional: accepted(requests), called (quickly, under the edge's lock) whenever the requests
    # the edge holds change: the running or next one first, then the queued ones in order. A core
    # that can evaluate several at once (a simulation on threads) may start the queued ones ahead;
    # the edge still hands them to `evaluate` one at a time, in order.


# --- the edge ------------------------------------------------------------------------------
import logging  # noqa: E402
import math  # noqa: E402
import queue  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from collections import OrderedDict  # noqa: E402

import zenoh  # noqa: E402

from .. import bounds, keys  # noqa: E402
from .bus import direct_callback, put, query_payload, reply, reply_error  # noqa: E402
from ..fitness import STABILITY_FLOOR  # noqa: E402
from .lifetime import name_os_thread  # noqa: E402
from ..traces import for_request as traces_for_request  # noqa: E402

log = logging.getLogger(__name__)

TELEMETRY_QUEUE = 2048
# Unacknowledged results kept (the oldest go first beyond this). Results pile up only when an
# optimizer submits and then does not acknowledge (it died in between: one or two each time); at
# about 0.8 MB of traces each, 64 keep a simulation agent well inside its 300 MB (P8).
KEEP_RESULTS = 64
# A change of state is published this long after it, as the state is then: the changes in
# between go out as one message (e.g. a simulated evaluation's short posing phase).
STATE_SETTLE_S = 0.01
# A simulation agent's repeated progress reports of one phase (the ticks while walking) go out at
# most once per this: at 32 agents on two cores a walk takes 16 times its CPU time in wall time,
# and every tick at the walk's wall-clock period costs each process on its way. A new phase always
# goes out at once. The ticks in between are dropped, not sent later: a tick sent next to the end
# of its walk could reach a viewer after the next evaluation's state (other subscribers, other
# threads) and open that walk again there.
SIM_PROGRESS_INTERVAL_S = 1.0


class EvaluatorEdge:
    """The bus side of an evaluating agent (see the module docstring).

    Evaluations run one at a time on a worker thread. With `queue_depth` N > 0 up to N more
    accepted requests wait behind the running one (a simulation agent then starts its next
    evaluation the moment one ends, without a bus round trip in between); beyond that a request is
    rejected as busy. A robot keeps N = 0: every evaluation needs its operator and start pose.
    `info` tells the optimizer N. A `cmd/stop` naming an `eval_id` stops only that evaluation (a
    queued one is dropped and forgotten); one without stops the running evaluation and drops the
    queue. A progress report of a new phase goes out at once; with `progress_interval_s` a repeat
    of the same phase goes out at most once per that interval (those in between are dropped: the
    next one, or the result, says more). Telemetry from the core is queued (bounded, oldest
    dropped and counted) and published by its own thread, so the core never waits for the network;
    a stream nobody subscribes to (zenoh's matching status of its publisher) is neither queued nor
    sent, and `watched` tells the core so.
    """

    def __init__(self, session: zenoh.Session, core: EvaluatorCore, *, state_period_s: float = 1.0,
                 telemetry_queue: int = TELEMETRY_QUEUE, queue_depth: int = 0, progress_interval_s: float = 0.0):
        self.session = session
        self.core = core
        self.agent_id = keys.check_slug(core.agent_id, "agent id")
        self.state_period_s = state_period_s
        if not 0 <= queue_depth <= m.MAX_QUEUE_DEPTH:
            raise ValueError(f"queue depth {queue_depth} is outside 0..{m.MAX_QUEUE_DEPTH}")
        self.queue_depth = queue_depth
        self.progress_interval_s = progress_interval_s
        self._lock = threading.Lock()
        self._known: OrderedDict[str, str] = OrderedDict()  # eval_id -> accepted|running|done|acknowledged
        self._results: OrderedDict[str, m.EvaluationResult] = OrderedDict()
        self._current: m.EvaluationRequest | None = None  # running, or next to run
        self._queued: list[m.EvaluationRequest] = []  # accepted behind _current (never without it)
        self._abort = threading.Event()
        self._closing = threading.Event()
        self._jobs: queue.Queue[m.EvaluationRequest | None] = queue.Queue()
        # results to put: (key, result, the request's traces mode)
        self._outbox: queue.Queue[tuple[str, m.EvaluationResult, str] | None] = queue.Queue()
        self._telemetry: queue.Queue[tuple[str, m.Message] | None] = queue.Queue(maxsize=telemetry_queue)
        self._state_event = threading.Event()
        self.counters = {"telemetry_dropped": 0, "telemetry_out_of_range": 0, "bad_requests": 0,
                         "bad_commands": 0, "evaluations": 0, "evaluation_errors": 0}
        self._entities: list = []
        self._threads: list[threading.Thread] = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._watched: dict[str, bool] = {}  # telemetry stream -> a subscriber matches its key now

    # --- lifecycle ----------------------------------------------------------------------------
    def start(self) -> "EvaluatorEdge":
        s, aid = self.session, self.agent_id
        for stream in keys.TELEMETRY_STREAMS:
            pub = s.declare_publisher(keys.telemetry(aid, stream), congestion_control=zenoh.CongestionControl.DROP)
            self._publishers[stream] = pub
            self._entities.append(pub.declare_matching_listener(direct_callback(
                lambda status, stream=stream: self._watched.__setitem__(stream, status.matching))))
            self._watched[stream] = pub.matching_status.matching  # after the listener: no change missed
        self._publishers["state"] = s.declare_publisher(keys.state(aid))
        self._entities += [
            s.declare_queryable(keys.info(aid), self._on_info),
            s.declare_queryable(keys.state(aid), self._on_state_query),
            # the evaluation's hot path answers on zenoh's receiving thread (no Python thread hop
            # per query): both only decode, take the lock briefly and reply
            s.declare_queryable(keys.eval_submit(aid), direct_callback(self._on_submit)),
            s.declare_queryable(f"{keys.agent(aid)}/eval/*/result", direct_callback(self._on_result_query)),
        ]
        for name in keys.COMMANDS:
            self._entities.append(s.declare_queryable(keys.command(aid, name), self._command_handler(name)))
        # estop also as a plain put, so a bare `z_put` from any tool stops the robot.
        self._entities.append(s.declare_subscriber(keys.command(aid, "estop"), self._on_estop_put))
        self.core.attach(self._enqueue_telemetry, self._on_state_changed, self.watched)
        for target, name in ((self._work, "eval"), (self._publish_results, "results"),
                             (self._publish_telemetry, "telemetry"),
                             (self._publish_state, "state")):
            t = threading.Thread(target=_named(target, f"{aid}-{name}"), name=f"{aid}-{name}", daemon=True)
            t.start()
            self._threads.append(t)
        # The token last: an agent is announced only once it answers.
        self._entities.append(s.liveliness().declare_token(keys.agent(aid)))
        return self

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop: abort a running evaluation, stop the core safely, undeclare everything."""
        if self._closing.is_set():
            return
        self._closing.set()
        self._abort.set()
        self._jobs.put(None)
        self._outbox.put(None)  # after the results already queued: they still go out
        self._state_event.set()
        try:
            self._telemetry.put_nowait(None)  # wake the publisher now rather than at its next poll
        except queue.Full:
            pass
        for t in self._threads:
            t.join(timeout_s)
        try:
            self.core.close()
        finally:
            for e in reversed(self._entities):
                try:
                    e.undeclare()
                except Exception:  # noqa: BLE001 - the session may already be closed
                    pass
            for p in self._publishers.values():
                try:
                    p.undeclare()
                except Exception:  # noqa: BLE001
                    pass

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    # --- queryables ---------------------------------------------------------------------------
    def _on_info(self, query: zenoh.Query) -> None:
        try:
            info = self.core.info()
            info.sender = self.agent_id
            info.queue_depth = self.queue_depth
            reply(query, info)
        except Exception as e:  # noqa: BLE001 - a handler must never die
            reply_error(query, f"info failed: {e}", "internal", self.agent_id)

    def _state_message(self) -> m.AgentState:
        state, detail = self.core.state()
        cur = self._current
        return m.AgentState(sender=self.agent_id, agent_id=self.agent_id, state=state, detail=detail,
                            eval_id=cur.eval_id if cur else None)

    def _on_state_query(self, query: zenoh.Query) -> None:
        try:
            reply(query, self._state_message())
        except Exception as e:  # noqa: BLE001
            reply_error(query, f"state failed: {e}", "internal", self.agent_id)

    def _on_submit(self, query: zenoh.Query) -> None:
        try:
            request = m.decode(m.EvaluationRequest, query_payload(query), max_bytes=m.MAX_CONTROL_BYTES)
        except m.MessageError as e:
            self.counters["bad_requests"] += 1
            code = "out_of_range" if "outside its range" in str(e) else "malformed"
            reply_error(query, str(e), code, self.agent_id)
            return
        try:
            reply(query, self._submit(request))
        except Exception as e:  # noqa: BLE001
            log.exception("submit failed")
            reply_error(query, f"submit failed: {e}", "internal", self.agent_id)

    def _submit(self, request: m.EvaluationRequest) -> m.SubmitReply:
        eid = request.eval_id
        with self._lock:
            known = self._known.get(eid)
            if known is not None:  # idempotent: the same eval_id never runs twice
                return m.SubmitReply(sender=self.agent_id, eval_id=eid, accepted=True,
                                     state="done" if known in ("done", "acknowledged") else known,
                                     reason="already known", result=self._results.get(eid))
            if self._closing.is_set():
                return self._rejected(eid, "agent is shutting down")
            if self._current is not None and len(self._queued) >= self.queue_depth:
                return self._rejected(eid, f"busy with evaluation {self._current.eval_id}"
                                      + (f" and {len(self._queued)} queued" if self._queued else ""))
            why = self.core.check_request(request)
            if why:
                return self._rejected(eid, why, permanent=isinstance(why, Rejection))
            self._known[eid] = "accepted"
            if self._current is None:
                self._current = request
                self._abort.clear()
            else:
                self._queued.append(request)
            self._tell_accepted()
        self._jobs.put(request)
        return m.SubmitReply(sender=self.agent_id, eval_id=eid, accepted=True, state="accepted")

    def _rejected(self, eval_id: str, reason: str, permanent: bool = False) -> m.SubmitReply:
        return m.SubmitReply(sender=self.agent_id, eval_id=eval_id, accepted=False, state="rejected",
                             reason=str(reason), permanent=permanent)

    def _on_result_query(self, query: zenoh.Query) -> None:
        try:
            _, eid = keys.parse_eval_result_key(query.key_expr)
        except ValueError as e:  # e.g. a wildcard query: ask for one eval id
            reply_error(query, f"{e}: ask {keys.agent(self.agent_id)}/eval/<eval_id>/result for one evaluation",
                        "malformed", self.agent_id)
            return
        payload = query_payload(query)
        ask = m.ResultQuery()
        if payload:
            try:
                ask = m.decode(m.ResultQuery, payload, max_bytes=m.MAX_CONTROL_BYTES)
            except m.MessageError as e:
                reply_error(query, str(e), "malformed", self.agent_id)
                return
        with self._lock:
            state = self._known.get(eid, "unknown")
            result = self._results.get(eid) if ask.reply_result else None
            if ask.ack and state == "done":
                self._results.pop(eid, None)
                self._known[eid] = "acknowledged"
        reply(query, m.ResultReply(sender=self.agent_id, eval_id=eid, state=state, result=result))

    def _command_handler(self, name: str):
        def handle(query: zenoh.Query) -> None:
            payload = query_payload(query)
            if len(payload) > m.MAX_CONTROL_BYTES:
                self.counters["bad_commands"] += 1
                reply_error(query, f"command payload of {len(payload)} bytes exceeds "
                            f"{m.MAX_CONTROL_BYTES} bytes", "malformed", self.agent_id)
                return
            reply(query, self._command(name, payload))
        return handle

    def _command(self, name: str, payload: bytes) -> m.CommandReply:
        try:
            message, error = commands.decode(name, payload), ""
        except m.MessageError as e:
            message, error = None, str(e)
        if name == "stop":
            not_running = self._stop(message)
            if not_running is not None:
                return not_running
        elif name == "estop":
            with self._lock:
                self._drop_queued()
                self._abort.set()  # the walk in progress ends whatever the core replies
        if message is None:  # never reaches the core: nothing moves on bad input
            answer = m.CommandReply(command=name, ok=False, error=error, state=self.core.state()[0])
        else:
            answer = commands.dispatch(self.core, name, message)
        if not answer.ok:
            self.counters["bad_commands"] += 1
        answer.sender = self.agent_id
        self._state_event.set()
        return answer

    def _stop(self, message: m.SimpleCommand | None) -> m.CommandReply | None:
        """cmd/stop on the edge's side. Naming a queued evaluation drops it (and the reply is
        returned here: the core has nothing to stop); naming one that is neither queued nor
        running stops nothing. Naming the running one, or none, aborts the running one (no eval_id
        also drops the queue); then None, and the core stops its motion."""
        # an undecodable stop (None) stops the running one anyway: the safe side
        eid = message.eval_id if message is not None else ""
        with self._lock:
            if not eid or (self._current is not None and self._current.eval_id == eid):
                if not eid:
                    self._drop_queued()
                self._abort.set()  # under the lock: never the next evaluation by mistake
                return None
            queued = next((r for r in self._queued if r.eval_id == eid), None)
            if queued is not None:
                self._queued.remove(queued)
                self._known.pop(eid, None)  # forgotten: never runs; a new submit may run it
                self._tell_accepted()
        self._state_event.set()
        return m.CommandReply(sender=self.agent_id, command="stop", ok=queued is not None,
                              state=self.core.state()[0],
                              error="" if queued is not None else f"{eid} is neither running nor queued here; "
                                                                  "nothing stopped")

    def _next_current(self) -> None:
        """The first queued request becomes current, with a clear abort flag (lock held)."""
        self._current = self._queued.pop(0) if self._queued else None
        if self._current is not None:
            self._abort.clear()
        self._tell_accepted()

    def _drop_queued(self) -> None:
        """Forget every queued request (lock held)."""
        for r in self._queued:
            self._known.pop(r.eval_id, None)
        self._queued.clear()
        self._tell_accepted()

    def _tell_accepted(self) -> None:
        """The core's optional `accepted` hook: the requests held now, current first (lock held)."""
        hook = getattr(self.core, "accepted", None)
        if hook is not None:
            hook(([self._current] if self._current is not None else []) + list(self._queued))

    def _on_estop_put(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        if len(payload) > m.MAX_CONTROL_BYTES:  # refused and counted, like any unreadable estop
            self.counters["bad_commands"] += 1
            return
        self._command("estop", payload)

    # --- evaluation worker --------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            request = self._jobs.get()
            if request is None:
                return
            with self._lock:
                runnable = request is self._current and not self._closing.is_set()
            if runnable:  # else stopped while queued, or the agent is closing
                try:
                    self._run_one(request)
                except Exception:  # noqa: BLE001 - a bug here must not stop the agent's evaluations
                    self._lost(request)

    def _lost(self, request: m.EvaluationRequest) -> None:
        """The edge itself failed on this evaluation (not the core: its errors are results): the
        agent forgets it, so the optimizer's next poll hears "unknown" and runs it again, and the
        worker goes on with the next one, instead of answering "running" for ever."""
        log.exception("the evaluation worker failed on %s; forgotten, the optimizer will run it again",
                      request.eval_id)
        self.counters["evaluation_errors"] += 1
        with self._lock:
            self._known.pop(request.eval_id, None)
            if self._current is request:
                self._next_current()
        self._state_event.set()

    def _run_one(self, request: m.EvaluationRequest) -> None:
        eid = request.eval_id
        key = keys.eval_updates(self.agent_id, eid)
        with self._lock:
            self._known[eid] = "running"

        last = ["", -math.inf]  # the phase last sent, and when (monotonic)

        def progress(phase: str, elapsed_s: float, distance_m: float) -> None:
            now = time.monotonic()
            if phase == last[0] and now - last[1] < self.progress_interval_s:
                return  # a repeat of the phase: a later one, or the result, says more
            last[:] = [phase, now]
            try:
                put(self.session, key, m.EvaluationProgress(sender=self.agent_id, eval_id=eid, phase=phase,
                                                            elapsed_s=elapsed_s, distance_m=distance_m,
                                                            parameters=request.parameters))
            except Exception:  # noqa: BLE001 - progress is best effort
                log.debug("progress publish failed", exc_info=True)

        started = time.time()
        try:
            result = self.core.evaluate(request, progress, self._abort.is_set)
            if not isinstance(result, m.EvaluationResult):
                raise TypeError(f"the core returned {type(result).__name__}, not an EvaluationResult")
        except Exception as e:  # noqa: BLE001 - an evaluation error is a result, not a crash
            log.exception("evaluation %s failed", eid)
            self.counters["evaluation_errors"] += 1
            info = self.core.info()
            result = m.EvaluationResult(
                eval_id=eid, run_id=request.run_id, individual_id=request.individual_id,
                agent_id=self.agent_id, agent_kind=info.kind, surface=info.surface, status=INVALID,
                speed_m_per_min=0.0, stability=-1.0, duration_s=0.0, distance_m=0.0,
                reason=f"agent error: {type(e).__name__}: {e}", started_at=started,
                compute_s=time.time() - started, parameters=request.parameters)
        result.sender = self.agent_id
        with self._lock:
            # the next queued request becomes current at once, so a submit arriving now queues
            # behind it instead of jumping ahead
            self._next_current()
            self.counters["evaluations"] += 1
        # reduced, checked, kept and published by the results thread: the next queued evaluation
        # starts now, not after the range check and the put (until then a query finds this one "running")
        self._outbox.put((key, result, request.traces))
        self._state_event.set()

    def _keep(self, result: m.EvaluationResult, traces_mode: str) -> None:
        """Make the result one every receiver accepts, with no more raw traces than its run keeps
        (common.traces), and keep it until acknowledged."""
        result.traces = traces_for_request(result.traces, traces_mode)
        _make_in_range(result)
        with self._lock:
            self._results[result.eval_id] = result
            self._known[result.eval_id] = "done"
            while len(self._results) > KEEP_RESULTS:
                old, _ = self._results.popitem(last=False)
                self._known[old] = "acknowledged"

    def _publish_results(self) -> None:
        while (item := self._outbox.get()) is not None:
            key, result, traces_mode = item
            self._keep(result, traces_mode)
            try:
                put(self.session, key, result)
            except Exception:  # noqa: BLE001 - the result stays queryable
                log.warning("result publish failed for %s; it stays queryable", result.eval_id, exc_info=True)

    # --- telemetry and state ------------------------------------------------------------------
    def watched(self, stream: str) -> bool:
        """Whether a subscriber matches this telemetry stream's key now."""
        return self._watched.get(stream, False)

    def _enqueue_telemetry(self, stream: str, message: m.Message) -> None:
        if not self.watched(stream):
            return  # nobody listens: not worth a queue slot, a thread switch and a put
        try:
            self._telemetry.put_nowait((stream, message))
        except queue.Full:
            self.counters["telemetry_dropped"] += 1

    def _publish_telemetry(self) -> None:
        while not self._closing.is_set():
            # no timeout: a wake a second cost each idle agent more than its state does; close()
            # wakes it (with None or, the queue being full, with the item it takes next)
            item = self._telemetry.get()
            if item is None:
                return
            stream, message = item
            pub = self._publishers.get(stream)
            if pub is None:
                continue
            message.sender = self.agent_id
            error = m.out_of_range(message)
            if error is not None:  # a sensor fault or a simulation blow-up: receivers would refuse it
                self.counters["telemetry_out_of_range"] += 1
                log.debug("%s telemetry not sent: %s", stream, error)
                continue
            try:
                put(pub, message)
            except Exception:  # noqa: BLE001 - telemetry is best effort
                self.counters["telemetry_dropped"] += 1

    def _on_state_changed(self, state: str, detail: str) -> None:
        self._state_event.set()

    def _publish_state(self) -> None:
        last = None
        next_periodic = 0.0
        while True:
            if self._state_event.wait(self.state_period_s):
                self._closing.wait(STATE_SETTLE_S)
            self._state_event.clear()
            if self._closing.is_set():
                return
            try:
                msg = self._state_message()
                now = time.monotonic()
                changed = (msg.state, msg.detail, msg.eval_id) != last
                # idle while an accepted evaluation is current: the moment between two queued
                # evaluations, which the next one's first phase ends at once (the 1 Hz state still
                # says it, should the next one not start)
                between = msg.state == IDLE and msg.eval_id is not None
                if (changed and not between) or now >= next_periodic:
                    put(self._publishers["state"], msg)
                    last = (msg.state, msg.detail, msg.eval_id)
                    next_periodic = now + self.state_period_s
            except Exception:  # noqa: BLE001
                log.debug("state publish failed", exc_info=True)


def _named(target: Callable[[], None], name: str) -> Callable[[], None]:
    """target, run in a thread that the OS knows by `name` too (common.edge.lifetime.name_os_thread)."""
    def run() -> None:
        name_os_thread(name)
        target()
    return run


def _make_in_range(result: m.EvaluationResult) -> None:
    """A result must be one every receiver accepts (the ranges of common.bounds; JSON has no NaN)
    and the optimizer's arithmetic can use: traces and foot paths with non-finite or out-of-range
    samples are dropped, and fitness numbers out of their range (a simulation blow-up, a sensor fault) make
    the evaluation invalid, with the reason said, rather than a result nobody can decode."""
    if m.out_of_range(result) is None:  # the common case, in one pass
        if result.status == INVALID:
            result.speed_m_per_min, result.stability = 0.0, STABILITY_FLOOR
        return
    traces, result.traces = result.traces, None  # checked once, on their own (most of the work)
    if traces is not None and (error := m.out_of_range(traces)):
        traces = None
        result.reason = (result.reason + f"; traces dropped: non-finite or out-of-range samples ({error})")[:2000]
        if result.status == OK:  # the optimizer counts an ok result only with the traces it follows from
            result.status = INVALID
    if result.foot_paths is not None and (error := m.out_of_range(result.foot_paths)):
        result.foot_paths = None
        result.reason = (result.reason + f"; foot paths dropped: out-of-range samples ({error})")[:2000]
    error = m.out_of_range(result)
    result.traces = traces
    if result.status == INVALID:  # whatever made it invalid, it scores nothing
        result.speed_m_per_min, result.stability = 0.0, STABILITY_FLOOR
    if error is None:
        return
    result.reason = (f"non-finite or out-of-range result ({error}); " + result.reason)[:2000]
    result.status, result.speed_m_per_min, result.stability = INVALID, 0.0, STABILITY_FLOOR
    result.duration_s = _clamp(result.duration_s, 0.0, bounds.DURATION_MAX_S)
    result.distance_m = _clamp(result.distance_m, 0.0, bounds.DISTANCE_MAX_M)
    result.compute_s = _clamp(result.compute_s, 0.0, bounds.DURATION_MAX_S)
    result.started_at = _clamp(result.started_at, 0.0, bounds.UNIX_TIME_MAX_S)


def _clamp(value: float, low: float, high: float) -> float:
    """value inside [low, high]; low if it is not a number."""
    return min(max(value, low), high) if math.isfinite(value) else low
