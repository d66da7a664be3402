"""The Zenoh edge every evaluating agent (robot or simulation) shares, so both speak one interface.

An agent is an `EvaluatorCore` (its logic, testable without a bus) plus this edge, which owns the
bus side of bus.md: the liveliness token, `info`, `state`, telemetry publishers, `eval/submit` with
an immediate accept/reject, progress and result publication, the `eval/<id>/result` queryable
(results kept until acknowledged), idempotent `eval_id`s and the `cmd/*` queryables.
"""

from __future__ import annotations

from typing import Callable, Protocol

from . import messages as m

ProgressFn = Callable[[str, float, float], None]  # phase, elapsed_s, distance_m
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
        Called before accepting; parameters are already validated by the decoder."""

    def evaluate(self, request: m.EvaluationRequest, progress: ProgressFn,
                 should_abort: Callable[[], bool]) -> m.EvaluationResult:
        """Run one evaluation to the end (on the edge's worker thread) and return its result.
        Call progress() at phase changes and a few times a second; poll should_abort()."""

    def command(self, name: str, payload: bytes) -> m.CommandReply:
        """Handle cmd/<name> (keys.COMMANDS); decode the payload with messages.decode and reply
        ok=False with the reason for anything it refuses. Must never raise."""

    def attach(self, telemetry: TelemetryFn, state_changed: StateFn) -> None:
        """Called once by the edge: where to send telemetry and state changes from now on."""

    def close(self) -> None:
        """Stop everything safely (torque off / stop stepping)."""
