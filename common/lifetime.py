"""Child processes that must not outlive the process that started them (the agents `dyret evolve`
starts): the parent sets DYRET_PARENT_PID, the child asks the kernel for SIGTERM when its parent
dies (Linux PR_SET_PDEATHSIG) and exits at once if the parent is already gone. Done in the child
at start, not in a preexec_fn, which is unsafe in a parent that runs threads (zenoh's)."""

from __future__ import annotations

import os
import signal

PARENT_ENV = "DYRET_PARENT_PID"
_PR_SET_PDEATHSIG = 1


def child_environment() -> dict[str, str]:
    """The environment for a child that should die with this process."""
    return {**os.environ, PARENT_ENV: str(os.getpid())}


def die_with_parent() -> None:
    """If started by a dyret parent (DYRET_PARENT_PID set), end when that parent ends."""
    wanted = os.environ.get(PARENT_ENV)
    if not wanted:
        return
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except Exception:  # noqa: BLE001 - not Linux: the parent stops its children at exit instead
        return
    if str(os.getppid()) != wanted:  # the parent died before prctl took effect
        os.kill(os.getpid(), signal.SIGTERM)
