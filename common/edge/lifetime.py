"""Child processes that must not outlive the process that started them (the agents `dyret evolve`
starts): the parent sets DYRET_PARENT_PID, the child asks the kernel for SIGTERM when its parent
dies (Linux PR_SET_PDEATHSIG) and exits at once if the parent is already gone. Done in the child
at start, not in a preexec_fn, which is unsafe in a parent that runs threads (zenoh's)."""

from __future__ import annotations

import os
import select
import signal
import threading
import time

PARENT_ENV = "DYRET_PARENT_PID"
_PR_SET_PDEATHSIG = 1
_PR_SET_NAME = 15
OS_THREAD_NAME_MAX = 15  # characters the kernel keeps of a thread's name
# StopSignals.wait in the main thread sleeps at most this long at a time (a signal or set() wakes
# it through the pipe); elsewhere at most POLL_CAP_S. A wake a second cost 32 idle agents about
# 3 ms of CPU a second.
WAKE_CAP_S = 30.0
POLL_CAP_S = 1.0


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


def name_os_thread(name: str) -> None:
    """Give the calling thread `name` in the kernel too (its first OS_THREAD_NAME_MAX characters), so
    `top -H`, `ps -L`, py-spy and /proc/<pid>/task/<tid>/comm tell an agent's threads apart
    (Python's own thread names stay inside Python). Nothing happens where it is not Linux."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_NAME, name.encode()[:OS_THREAD_NAME_MAX])
    except Exception:  # noqa: BLE001 - not Linux: the name is cosmetic
        return


def interrupt_on_sigterm() -> None:
    """SIGTERM ends the process like Ctrl-C: KeyboardInterrupt in the main thread, so a command
    that already stops cleanly on Ctrl-C (store consistent, children stopped) does so on SIGTERM."""

    def _raise(*_):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _raise)


class StopSignals:
    """SIGINT and SIGTERM as a stop request that is safe to wait for in the main thread.

    A handler that calls `threading.Event.set()` can deadlock: the handler runs in the main thread,
    between two bytecodes, possibly while that thread holds the Event's own lock inside
    `Event.wait()`, and the lock is not reentrant (an agent hung this way, orphaned, when its
    parent died). So the handler here only records the signal number and writes a byte to a pipe
    (a system call, no lock); `wait()` sleeps in select() on that pipe, so it wakes at once on a
    signal or a `set()` (from any thread) and costs nothing in between (an agent's main thread
    used to wake 20 times a second to poll, which 32 agents on two cores felt). `is_set()` is true
    once a signal arrived or `set()` was called.

        stop = StopSignals()
        while not stop.wait(0.5):
            ...
        stop.restore()  # optional: put back the previous handlers
    """

    def __init__(self, signals=(signal.SIGINT, signal.SIGTERM)) -> None:
        self.signum: int | None = None
        self._event = threading.Event()
        self._wake_r, self._wake_w = os.pipe()
        for fd in (self._wake_r, self._wake_w):
            os.set_blocking(fd, False)
        self._previous = {s: signal.signal(s, self._on_signal) for s in signals}

    def _on_signal(self, signum, _frame) -> None:
        self.signum = signum  # no lock taken here, by design (see the class docstring)
        self._wake()

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"\0")
        except OSError:  # full (a wake is pending anyway) or closed
            pass

    def set(self) -> None:
        """Request a stop from code (any thread)."""
        self._event.set()
        self._wake()

    def is_set(self) -> bool:
        if self.signum is not None and not self._event.is_set():
            self._event.set()  # from normal code, so other threads waiting on it wake up
        return self._event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        """Sleep until a stop is requested or timeout seconds pass; True if a stop was requested."""
        deadline = None if timeout is None else time.monotonic() + timeout
        # In the main thread the pipe is the interpreter's signal wakeup fd while we wait: a signal
        # that the kernel delivers to another thread (zenoh's) interrupts only that thread's system
        # call, and Python runs the handler in the main thread only once it is awake, so the pipe
        # written by C at the signal is what wakes the select at once.
        try:
            previous_fd = signal.set_wakeup_fd(self._wake_w, warn_on_full_buffer=False)
            cap = WAKE_CAP_S
        except ValueError:  # not the main thread: the handler's write (main thread) wakes us
            previous_fd, cap = None, POLL_CAP_S
        try:
            while not self.is_set():
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return False
                # a wake stays in the pipe until read, so none is lost; the cap only bounds the
                # damage of one that were
                select.select([self._wake_r], [], [], cap if remaining is None else min(cap, remaining))
                try:
                    os.read(self._wake_r, 512)
                except OSError:  # nothing to read (woken by the timeout)
                    pass
            return True
        finally:
            if previous_fd is not None:
                signal.set_wakeup_fd(previous_fd)

    def restore(self) -> None:
        """Put back the handlers that were installed before."""
        for s, h in self._previous.items():
            signal.signal(s, h)
