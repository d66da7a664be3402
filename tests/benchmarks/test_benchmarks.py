"""Every script in benchmarks/ runs at a smoke-test size and prints its last line, so that a change
elsewhere cannot break one unnoticed (bench_robot.py once did). Nothing here judges a figure: the
sizes are far too small, and figures depend on the machine."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from tests.procs import ROOT

BENCHMARKS = ROOT / "benchmarks"
SLOW = pytest.mark.slow  # processes, emulators, agents or evolutions: seconds to tens of seconds even so
# script: (arguments, the last line's start, marks)
RUNS = {
    "bench_gait.py": (["--quick"], "tick_us=", ()),
    "bench_batch.py": (["--quick"], "batch_ratio=", SLOW),
    "bench_course.py": (["--quick", "--seeds", "1", "--course", "A:1,E:1", "--bound", "--keep-stability"], "vs_apriori=", SLOW),
    "bench_bus.py": (["--quick"], "errors: ", SLOW),
    "bench_store.py": (["--quick"], "kb_per_eval_reduced=", SLOW),
    "bench_robot.py": (["--quick"], "`dyret robot --emulate` agent process RSS: ", SLOW),
    "bench_sim.py": (["--quick", "--cpu-time"], "overhead_ratio=", SLOW),
    "bench_telemetry.py": (["--quick"], "P6: ", SLOW),
    "bench_evolve.py": (["--quick", "--objectives", "speed,stability,cot"], "wall_ratio=", SLOW),
    "bench_scale.py": (["--quick", "-v"], "overhead_ms_at_32=", SLOW),  # -v: the CPU per kind of thread too
    "bench_sysid.py": (["--quick"], "prediction_error_ratio=", SLOW),
    "bench_adapt.py": (["--quick", "--agents", "1", "--proposal-times"], "adapt_ratio_mean=", SLOW),
}


def test_every_benchmark_script_has_a_smoke_run():
    assert sorted(p.name for p in BENCHMARKS.glob("*.py")) == sorted(RUNS)


def _run(script: str, args: list[str], cwd) -> list[str]:
    """The bench's output lines, after it exited 0."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NO_COLOR": "1"}
    # a session of its own, so that a bench that overruns is stopped with every process it started
    p = subprocess.Popen([sys.executable, str(BENCHMARKS / script), *args], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=cwd, env=env, start_new_session=True)
    try:
        out, err = p.communicate(timeout=280)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, err = p.communicate()
        pytest.fail(f"{script} ran past 280 s:\n{out[-2000:]}{err[-3000:]}")
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 0, out[-2000:] + err[-3000:]
    return out.strip().splitlines()


@pytest.mark.parametrize("script", [pytest.param(s, marks=RUNS[s][2]) for s in RUNS])
def test_benchmark_runs_at_its_smoke_size(script, tmp_path):
    args, last, _ = RUNS[script]
    if script == "bench_adapt.py":
        args = [*args, "--out", str(tmp_path / "adapt.json"), "--work", str(tmp_path / "work")]
    if script == "bench_course.py":
        args = [*args, "--out", str(tmp_path / "course.json")]
    if script == "bench_sysid.py":
        args = [*args, "--keep", str(tmp_path / "keep")]
    lines = _run(script, args, tmp_path)
    assert lines and lines[-1].startswith(last), "\n".join(lines[-20:])
    if script == "bench_course.py":  # --bound: what switching among the front members allows, as ratios
        assert any(line.startswith("bound (seed 0, ") and " at most " in line for line in lines), "\n".join(lines[-20:])
    if script == "bench_adapt.py":  # --proposal-times: the surrogate's batches replayed as stored
        assert any(line.startswith("proposal_ms_median=") and line.endswith("same=True") for line in lines), \
            "\n".join(lines[-20:])
    if script == "bench_sysid.py":  # --resume: the kept run and fit taken as they are, judged again alike
        assert _run(script, [*args, "--resume"], tmp_path)[-1] == lines[-1]
