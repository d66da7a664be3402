"""R1: `dyret evolve` SIGKILLed at several points and resumed gives exactly the planned evaluations,
none lost, none run twice, and the same final population as an uninterrupted run with the seed."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("pymoo")

from optimizer_agent.algorithm import Evolution  # noqa: E402
from optimizer_agent.store import RunStore  # noqa: E402
from tests.procs import one_line, run_dyret  # noqa: E402
from tests.waiting import wait_until  # noqa: E402

pytestmark = pytest.mark.slow  # real evolutions killed and resumed

ARGS = ["--population", "4", "--generations", "3", "--seed", "11", "--agents", "2", "--no-rrd",
        "--no-report", "--agents-timeout", "60"]


def _evolve(*extra):
    return subprocess.Popen([sys.executable, "-m", "dyret.cli", "evolve", *ARGS, *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def _counting(run_dir) -> int:
    try:
        with RunStore.open(run_dir, readonly=True) as s:
            c = s.counts()
            return c["ok"] + c["fallen"] + c["invalid"]
    except Exception:  # noqa: BLE001 - not created yet
        return 0


def _agents_alive(prefix: str) -> int:
    """Processes whose command line names an agent id starting with prefix."""
    n = 0
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                if f"{prefix}-".encode() in f.read():
                    n += 1
        except OSError:
            pass
    return n


def _final_population(run_dir):
    with RunStore.open(run_dir, readonly=True) as s:
        ev = Evolution.from_state(s.latest_state()[1])
        return sorted((g.tobytes(), o) for g, o in ev.population()), s.evaluations(), s.finished


def _kill_and_resume(tmp_path, kill_points, *extra):
    """A reference run and a run SIGKILLed after each of kill_points counting evaluations and
    resumed (without the extra options: the run keeps its own); both end alike. Returns the
    resumed run's directory and its counting evaluations."""
    ref = tmp_path / "ref"
    p = _evolve("--out", str(ref), "--run-id", "ref", *extra)
    assert p.wait(180) == 0, p.stdout.read().decode()
    ref_pop, ref_evals, ref_finished = _final_population(ref)
    assert ref_finished and len(ref_evals) == 12

    run = tmp_path / "killed"
    p = _evolve("--out", str(run), "--run-id", "killed", *extra)
    for kill_after in kill_points:
        wait_until(lambda: _counting(run) >= kill_after or p.poll() is not None, 120, 0.02,
                   f"{kill_after} evaluations in the run store")
        assert p.poll() is None, "the run ended before it could be killed"
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)
        assert _counting(run) < 12
        # its simulation agents die with it
        wait_until(lambda: _agents_alive("killed-sim") == 0, 15, 0.05, "the killed run's agents to exit")
        assert _agents_alive("killed-sim") == 0
        p = _evolve("--resume", str(run))
    assert p.wait(180) == 0, p.stdout.read().decode()

    pop, evals, finished = _final_population(run)
    assert finished
    counting = [e for e in evals if e["status"] in ("ok", "fallen", "invalid")]
    assert len(counting) == 12  # exactly the planned number
    assert len({e["individual_id"] for e in counting}) == 12  # none scored twice
    assert len({e["eval_id"] for e in evals}) == len(evals)
    assert all(e["status"] != "pending" for e in evals)
    assert [x[0] for x in pop] == [x[0] for x in ref_pop]  # the same final population, bit for bit
    assert np.allclose([x[1] for x in pop], [x[1] for x in ref_pop])
    fields = ("speed_m_per_min", "stability", "energy_j", "cost_of_transport")
    by_id = {e["individual_id"]: tuple(e[f] for f in fields) for e in counting}
    ref_by_id = {e["individual_id"]: tuple(e[f] for f in fields) for e in ref_evals}
    assert by_id == ref_by_id  # simulated evaluations are deterministic per individual
    return run, counting


def test_sigkill_at_several_points_then_resume(tmp_path):
    _kill_and_resume(tmp_path, (2, 6, 9))  # mid generation 0, mid generation 1, mid generation 2


def test_three_objectives_sigkill_resume_and_export(tmp_path):
    """`--objectives speed,stability,cot`: killed mid generation 1, resumed bit for bit with its three
    objectives kept (the resume names none), and exported with a cost_of_transport column."""
    run, counting = _kill_and_resume(tmp_path, (6,), "--objectives", "speed,stability,cot")
    with RunStore.open(run, readonly=True) as s:
        assert s.objectives_names == ("speed", "stability", "cot")
        assert len(Evolution.from_state(s.latest_state()[1]).population()[0][1]) == 3
    assert all(e["energy_j"] is not None and e["energy_j"] > 0 for e in counting)  # simulation measures it
    out = run_dyret("export", str(run), "--out", str(tmp_path / "e.csv"))
    assert out.returncode == 0, out.stderr
    with open(tmp_path / "e.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["status"] in ("ok", "fallen", "invalid")]
    assert "cost_of_transport" in rows[0] and len(rows) == len(counting)
    exported = {r["individual_id"]: r["cost_of_transport"] for r in rows}
    for e in counting:  # empty where not measured, never 0
        cot = e["cost_of_transport"]
        assert exported[e["individual_id"]] == "" if cot is None else float(exported[e["individual_id"]]) == pytest.approx(cot)
    # a resume that names other objectives is one line, and changes nothing
    before = (run / "run.sqlite").stat().st_mtime_ns
    bad = run_dyret("evolve", "--resume", str(run), "--objectives", "speed,stability")
    assert bad.returncode == 2 and "objectives are speed,stability,cot" in one_line(bad.stderr)
    assert (run / "run.sqlite").stat().st_mtime_ns == before


def test_finished_run_is_never_overwritten(tmp_path):
    run = tmp_path / "done"
    p = _evolve("--out", str(run), "--run-id", "done", "--generations", "1")
    assert p.wait(180) == 0
    before = (run / "run.sqlite").stat().st_mtime_ns
    again = subprocess.run([sys.executable, "-m", "dyret.cli", "evolve", *ARGS, "--out", str(run)],
                           capture_output=True, text=True, timeout=60)
    assert again.returncode != 0 and "never overwrites" in (again.stdout + again.stderr)
    resumed = subprocess.run([sys.executable, "-m", "dyret.cli", "evolve", "--resume", str(run)],
                             capture_output=True, text=True, timeout=60)
    assert resumed.returncode == 0 and "already finished" in resumed.stdout
    assert (run / "run.sqlite").stat().st_mtime_ns == before


def test_replay_evaluates_a_stored_individual_on_another_surface(tmp_path):
    import json

    run = tmp_path / "rp"
    p = subprocess.run([sys.executable, "-m", "dyret.cli", "evolve", "--population", "2", "--generations", "1",
                        "--agents", "1", "--no-rrd", "--no-report", "--out", str(run), "--run-id", "rp"],
                       capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr
    out = subprocess.run([sys.executable, "-m", "dyret.cli", "replay", str(run), "g000-i01", "--embedded",
                          "--surface", "B"], capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["surface"] == "B" and result["individual_id"] == "g000-i01" and result["status"] in ("ok", "fallen")
    with RunStore.open(run, readonly=True) as s:
        assert len(s.evaluations()) == 2  # the run itself is unchanged
    bad = subprocess.run([sys.executable, "-m", "dyret.cli", "replay", str(run), "g009-i09", "--embedded"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "g009-i09" in bad.stderr
