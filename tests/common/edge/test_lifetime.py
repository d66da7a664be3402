"""common.edge.lifetime: stop signals that cannot deadlock the main thread, and children that die with
their parent. Real processes and real signals."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import pytest

from common.edge.lifetime import PARENT_ENV, StopSignals

# A main loop like every agent's: wait on the stop request, then say how it ended.
_LOOP = textwrap.dedent("""
    import sys
    from common.edge.lifetime import StopSignals
    stop = StopSignals()
    print("ready", flush=True)
    while not stop.wait(0.5):
        pass
    print("stopped by", stop.signum, flush=True)
""")


def _loop_process():
    p = subprocess.Popen([sys.executable, "-c", _LOOP], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"
    return p


def test_sigterm_ends_the_wait_and_names_the_signal():
    p = _loop_process()
    p.send_signal(signal.SIGTERM)
    out, _ = p.communicate(timeout=10)
    assert p.returncode == 0
    assert out.strip() == f"stopped by {int(signal.SIGTERM)}"


# A main loop that waits without a timeout while the kernel delivers SIGTERM to another thread
# (as it may to one of zenoh's): only the signal wakeup fd wakes the main thread before its cap.
_OTHER_THREAD = textwrap.dedent("""
    import signal, threading, time
    from common.edge.lifetime import StopSignals
    stop = StopSignals()
    sleeper = threading.Thread(target=time.sleep, args=(60,), daemon=True)
    sleeper.start()
    print("ready", flush=True)
    threading.Timer(0.2, signal.pthread_kill, (sleeper.ident, signal.SIGTERM)).start()
    stop.wait()
    print("stopped by", stop.signum, flush=True)
""")


def test_a_signal_delivered_to_another_thread_wakes_the_wait_at_once():
    p = subprocess.Popen([sys.executable, "-c", _OTHER_THREAD], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"
    out, _ = p.communicate(timeout=10)  # the main thread's wait sleeps up to 30 s between wakes
    assert p.returncode == 0
    assert out.strip() == f"stopped by {int(signal.SIGTERM)}"


@pytest.mark.slow
def test_a_storm_of_signals_never_hangs_the_main_thread():
    """Signals arriving while the main thread is inside the wait, many times over: the process
    still ends promptly (a handler calling Event.set() could deadlock on the Event's own lock)."""
    for _ in range(5):
        p = _loop_process()
        for _ in range(300):
            try:
                p.send_signal(signal.SIGINT)
            except ProcessLookupError:
                break
        out, _ = p.communicate(timeout=10)  # the point: it ends (a deadlock would time out here)
        assert out.startswith("stopped by")
        # a SIGINT still in flight while the interpreter finalizes (which restores the default
        # handlers) ends the process with -SIGINT after it has stopped cleanly
        assert p.returncode in (0, -signal.SIGINT)


def test_wait_times_out_false_and_set_from_another_thread_wakes_it():
    stop = StopSignals(signals=())  # no handlers installed: set() only
    t0 = time.monotonic()
    assert stop.wait(0.1) is False
    assert time.monotonic() - t0 >= 0.1
    threading.Timer(0.1, stop.set).start()
    assert stop.wait(30) is True  # woken by set(), not by the timeout
    assert stop.is_set() and stop.signum is None


def test_restore_puts_back_the_previous_handler():
    def mine(*_):
        pass

    before = signal.signal(signal.SIGUSR1, mine)
    try:
        stop = StopSignals(signals=(signal.SIGUSR1,))
        assert signal.getsignal(signal.SIGUSR1) == stop._on_signal
        os.kill(os.getpid(), signal.SIGUSR1)
        assert stop.wait(2) and stop.signum == signal.SIGUSR1
        stop.restore()
        assert signal.getsignal(signal.SIGUSR1) is mine
    finally:
        signal.signal(signal.SIGUSR1, before)


def test_a_child_dies_when_its_parent_is_sigkilled():
    """The parent starts a dyret child with child_environment(), then is SIGKILLed: the child,
    waiting in its stop loop, ends by itself."""
    child_code = textwrap.dedent("""
        from common.edge.lifetime import StopSignals, die_with_parent
        stop = StopSignals()
        die_with_parent()
        print("child up", flush=True)
        while not stop.wait(0.5):
            pass
    """)
    parent_code = textwrap.dedent(f"""
        import subprocess, sys, time
        from common.edge.lifetime import child_environment
        child = subprocess.Popen([sys.executable, "-c", {child_code!r}], env=child_environment(),
                                 stdout=sys.stdout)
        print(child.pid, flush=True)
        time.sleep(60)
    """)
    parent = subprocess.Popen([sys.executable, "-c", parent_code], stdout=subprocess.PIPE, text=True,
                              env={**os.environ, PARENT_ENV: ""})
    lines = [parent.stdout.readline().strip(), parent.stdout.readline().strip()]
    child_pid = int(next(x for x in lines if x.isdigit()))
    assert "child up" in lines
    parent.kill()
    parent.wait(10)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            os.kill(child_pid, 0)
        except ProcessLookupError:
            break
        # an orphan is reaped by init (or a subreaper): a zombie counts as gone
        try:
            with open(f"/proc/{child_pid}/stat") as f:
                if f.read().split(") ")[1].startswith("Z"):
                    break
        except OSError:
            break
        time.sleep(0.05)
    else:
        os.kill(child_pid, signal.SIGKILL)
        raise AssertionError("the child outlived its SIGKILLed parent by 10 s")
