"""A background process's share of the CPU (the simulation agents): a niceness for every thread,
and for the thread that computes, the batch policy (SCHED_BATCH: its wake-ups do not interrupt
other tasks) and, on Linux 6.12 or later, a longer time slice (sched_setattr's sched_runtime for a
fair task: how long it runs before the scheduler may switch to another task of its kind; a waking
task with a shorter slice, such as the agent's own bus threads, a router or an optimizer at the
default, still preempts it). All three are per thread on Linux; threads inherit them from the
thread that starts them. Raising the niceness, choosing the batch policy and setting the slice
need no privilege; nothing is ever lowered."""

from __future__ import annotations

import ctypes
import functools
import logging
import os
import platform
import threading

log = logging.getLogger(__name__)

# sched_setattr / sched_getattr system call numbers (Python's os module has neither)
_SYSCALLS = {"x86_64": (314, 315), "aarch64": (274, 275)}
SLICE_MIN_S, SLICE_MAX_S = 0.0001, 0.1  # the kernel clamps a custom slice to 0.1-100 ms


class _SchedAttr(ctypes.Structure):  # struct sched_attr, include/uapi/linux/sched/types.h
    _fields_ = [("size", ctypes.c_uint32), ("sched_policy", ctypes.c_uint32), ("sched_flags", ctypes.c_uint64),
                ("sched_nice", ctypes.c_int32), ("sched_priority", ctypes.c_uint32),
                ("sched_runtime", ctypes.c_uint64), ("sched_deadline", ctypes.c_uint64),
                ("sched_period", ctypes.c_uint64), ("sched_util_min", ctypes.c_uint32),
                ("sched_util_max", ctypes.c_uint32)]


@functools.cache
def _libc():
    return ctypes.CDLL(None, use_errno=True)


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # not Linux: the process
        return [0]


def has_custom_slice() -> bool:
    """Whether this kernel takes a time slice for ordinary tasks (Linux 6.12 or later, with the
    system call numbers known here)."""
    if platform.system() != "Linux" or platform.machine() not in _SYSCALLS:
        return False
    try:
        major, minor = (int(p) for p in platform.release().split(".")[:2])
    except ValueError:
        return False
    return (major, minor) >= (6, 12)


def thread_slice_s(tid: int = 0) -> float | None:
    """The time slice of a thread (0: the calling one), s; None where it cannot be read."""
    if not has_custom_slice():
        return None
    attr = _SchedAttr()
    if _libc().syscall(_SYSCALLS[platform.machine()][1], tid, ctypes.byref(attr), ctypes.sizeof(attr), 0) != 0:
        return None
    return attr.sched_runtime / 1e9


def _set_slice(tid: int, slice_s: float) -> None:
    attr = _SchedAttr(size=ctypes.sizeof(_SchedAttr), sched_policy=os.sched_getscheduler(tid),
                      sched_nice=os.getpriority(os.PRIO_PROCESS, tid), sched_runtime=round(slice_s * 1e9))
    if _libc().syscall(_SYSCALLS[platform.machine()][0], tid, ctypes.byref(attr), 0) != 0:
        raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))


def yield_cpu(nice: int) -> None:
    """Run every thread of this process at niceness at least `nice` (a thread that ends meanwhile,
    or a refusal, is logged and skipped)."""
    for tid in _threads():
        try:
            if nice > os.getpriority(os.PRIO_PROCESS, tid):
                os.setpriority(os.PRIO_PROCESS, tid, nice)
        except OSError as e:
            log.debug("thread %d keeps its niceness: %s", tid, e)


def batch_thread(slice_s: float) -> None:
    """Make the calling thread a batch task (where the OS has the policy) with this time slice
    (where the kernel takes one): for a thread that computes for long stretches, such as a
    simulation agent's evaluations, while its process's other threads (the bus) keep the default
    slice and the normal policy, so that they still preempt it when a message arrives. A setting
    the OS refuses is logged and skipped."""
    if not SLICE_MIN_S <= slice_s <= SLICE_MAX_S:
        raise ValueError(f"a time slice must be {SLICE_MIN_S * 1e3:g}-{SLICE_MAX_S * 1e3:g} ms, got {slice_s * 1e3:g} ms")
    tid = threading.get_native_id()
    try:
        if hasattr(os, "SCHED_BATCH") and os.sched_getscheduler(tid) == os.SCHED_OTHER:
            os.sched_setscheduler(tid, os.SCHED_BATCH, os.sched_param(0))
        if has_custom_slice():
            _set_slice(tid, slice_s)
    except OSError as e:
        log.debug("the thread keeps part of its scheduling: %s", e)
