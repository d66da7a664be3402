"""Zenoh key expressions of bus.md: the one place they are spelled."""

from __future__ import annotations

import re

PREFIX = "dyret/v1"
_SLUG = re.compile(r"^[a-z0-9][a-z0-9_-]{0,62}$")

TELEMETRY_STREAMS = ("joints", "imu", "pose", "legs", "health")
COMMANDS = ("gait", "morphology", "stop", "estop", "reset", "reboot", "torque", "ready")


def check_slug(value: str, what: str = "id") -> str:
    """Ids in keys are slugs: lowercase letters, digits, '-' and '_', starting alphanumeric."""
    if not isinstance(value, str) or not _SLUG.fullmatch(value):
        raise ValueError(
            f"{what} {value!r} is not a valid slug (lowercase letters, digits, '-' or '_', "
            f"1-63 characters, starting with a letter or digit)"
        )
    return value


def check_plain_key(value: str, what: str = "key") -> str:
    """A key expression that names exactly one key: '/'-separated slugs, so no wildcard ('*', '**',
    '$*'), no empty chunk, no '@' chunk and none of zenoh's reserved characters ('?', '#', '$')."""
    chunks = value.split("/") if isinstance(value, str) else [None]
    if not all(isinstance(c, str) and _SLUG.fullmatch(c) for c in chunks):
        raise ValueError(f"{what} {value!r} is not one plain key ('/'-separated slugs: lowercase letters, "
                         "digits, '-' or '_'; no wildcard '*', '**' or '$*')")
    return value


def agent(agent_id: str) -> str:
    """Liveliness token of a running agent."""
    return f"{PREFIX}/agents/{check_slug(agent_id, 'agent id')}"


AGENTS_ALL = f"{PREFIX}/agents/*"


def agent_id_from_key(key: str) -> str | None:
    parts = str(key).split("/")
    if len(parts) >= 4 and "/".join(parts[:3]) == f"{PREFIX}/agents":
        return parts[3]
    return None


def eval_id_from_key(key: str) -> str | None:
    """The <eval_id> of dyret/v1/agents/<agent_id>/eval/<eval_id>[/...] (None for other keys)."""
    parts = str(key).split("/")
    if len(parts) >= 6 and "/".join(parts[:3]) == f"{PREFIX}/agents" and parts[4] == "eval":
        return parts[5]
    return None


def info(agent_id: str) -> str:
    return f"{agent(agent_id)}/info"


def state(agent_id: str) -> str:
    return f"{agent(agent_id)}/state"


def telemetry(agent_id: str, stream: str) -> str:
    if stream not in TELEMETRY_STREAMS:
        raise ValueError(f"unknown telemetry stream {stream!r}; one of {TELEMETRY_STREAMS}")
    return f"{agent(agent_id)}/telemetry/{stream}"


def command(agent_id: str, name: str) -> str:
    if name not in COMMANDS:
        raise ValueError(f"unknown command {name!r}; one of {COMMANDS}")
    return f"{agent(agent_id)}/cmd/{name}"


def eval_submit(agent_id: str) -> str:
    return f"{agent(agent_id)}/eval/submit"


def eval_updates(agent_id: str, eval_id: str) -> str:
    """Progress and the final result of one evaluation are published here."""
    return f"{agent(agent_id)}/eval/{check_slug(eval_id, 'eval id')}"


def eval_result(agent_id: str, eval_id: str) -> str:
    """Queryable: the result again (and its acknowledgement, with ?ack)."""
    return f"{eval_updates(agent_id, eval_id)}/result"


def run_status(run_id: str) -> str:
    return f"{PREFIX}/runs/{check_slug(run_id, 'run id')}/status"


def run_evaluations(run_id: str) -> str:
    return f"{PREFIX}/runs/{check_slug(run_id, 'run id')}/evaluations"


def run_front(run_id: str) -> str:
    return f"{PREFIX}/runs/{check_slug(run_id, 'run id')}/front"


def run_operator(run_id: str) -> str:
    return f"{PREFIX}/runs/{check_slug(run_id, 'run id')}/operator"


RUNS_ALL = f"{PREFIX}/runs/**"
ALL_TELEMETRY = f"{PREFIX}/agents/*/telemetry/*"
ALL_STATES = f"{PREFIX}/agents/*/state"
