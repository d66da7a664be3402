"""`dyret adapt` end to end in real MuJoCo with its own simulation agents: an archive of two tiny runs
(A, B), an adaptation on D with a tiny budget; its run directory is an ordinary one; killed with
SIGKILL and resumed it loses nothing and evaluates nothing twice; a tampered state is refused;
`dyret probe-terrain` prints the descriptor of a simulation agent's surface."""

from __future__ import annotations

import json
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("mujoco")
pytest.importorskip("pymoo")
pytest.importorskip("sklearn")

from common import terrain  # noqa: E402
from common.edge.bus import free_tcp_port  # noqa: E402
from common.parameters import to_genome  # noqa: E402
from optimizer_agent.store import RunStore  # noqa: E402
from tests.procs import Procs  # noqa: E402
from tests.waiting import wait_until  # noqa: E402

pytestmark = pytest.mark.slow  # real archives and adapt runs in processes

ADAPT = ["--surface", "D", "--budget", "8", "--batch", "2", "--seeds", "3", "--agents", "2", "--duration", "2",
         "--agents-timeout", "60"]


def dyret(*args, timeout=240):
    return subprocess.run([sys.executable, "-m", "dyret.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture
def archive(sim_archive) -> Path:
    return sim_archive


def _counting(run_dir: Path) -> int:
    try:
        with RunStore.open(run_dir, readonly=True) as s:
            c = s.counts()
            return c["ok"] + c["fallen"] + c["invalid"]
    except Exception:  # noqa: BLE001 - not created yet
        return 0


def test_adapt_end_to_end_in_simulation(archive, tmp_path):
    run = tmp_path / "run"
    p = dyret("adapt", "--archive", archive, *ADAPT, "--out", run, "--run-id", "adapt-d", "--seed", "2")
    assert p.returncode == 0, p.stdout + p.stderr
    assert "archive surfaces by descriptor distance" in p.stdout + p.stderr
    assert (run / "evaluations.csv").is_file() and (run / "report").is_dir()
    with RunStore.open(run, readonly=True) as s:
        assert s.finished and s.config["adapt"]["budget"] == 8
        evals = s.evaluations()
        assert len(evals) == 8 and all(e["status"] in ("ok", "fallen", "invalid") for e in evals)
        assert all(e["surface"] == "D" for e in evals)
        probe = s.individual("g000-i00")
        assert probe["genome"].tobytes() == to_genome(terrain.PROBE).tobytes()
        assert s.evaluations(generation=0)[0]["terrain"] is not None
        assert len({s.individual(e["individual_id"])["genome"].tobytes() for e in evals}) == 8  # no walk repeated
    p = dyret("adapt", "--resume", run)
    assert p.returncode == 0 and "already finished" in p.stdout


def test_adapt_with_the_cost_of_transport_as_a_third_objective(archive, tmp_path):
    run = tmp_path / "run"
    p = dyret("adapt", "--archive", archive, *ADAPT, "--budget", "6", "--out", run, "--run-id", "adapt-cot",
              "--objectives", "cot,speed,stability", "--no-report")
    assert p.returncode == 0, p.stdout + p.stderr
    with RunStore.open(run, readonly=True) as s:
        assert s.finished and s.objectives_names == ("speed", "stability", "cot")
        evals = s.evaluations()
        assert len(evals) == 6 and all(e["cost_of_transport"] > 0 for e in evals if e["status"] == "ok")
        assert len(s.objectives(2)[1][0]) == 3  # generation 2, the surrogate's, proposed on all three


def test_adapt_killed_and_resumed_loses_nothing(archive, tmp_path):
    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "dyret.cli", "adapt", "--archive", str(archive), *ADAPT,
                             "--out", str(run), "--run-id", "adapt-k", "--no-report"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_until(lambda: _counting(run) >= 3 or proc.poll() is not None, 180, what="3 evaluations")
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    done = _counting(run)
    assert 3 <= done < 8
    p = dyret("adapt", "--resume", run, "--agents", "2", "--no-report")
    assert p.returncode == 0, p.stdout + p.stderr
    with RunStore.open(run, readonly=True) as s:
        assert s.finished
        scored = s.evaluations(statuses=("ok", "fallen", "invalid"))
        assert len(scored) == 8 and len({e["individual_id"] for e in scored}) == 8


def test_bad_options_and_a_tampered_state_are_refused(archive, tmp_path):
    p = dyret("adapt", "--surface", "D", "--out", tmp_path / "x")
    assert p.returncode == 2 and "--archive" in p.stderr and not (tmp_path / "x").exists()
    p = dyret("adapt", "--archive", archive, "--budget", "7", "--batch", "2", "--out", tmp_path / "y")
    assert p.returncode == 2 and "multiple of the batch" in p.stderr and not (tmp_path / "y").exists()
    p = dyret("adapt", "--archive", tmp_path / "none.sqlite", "--out", tmp_path / "z")
    assert p.returncode == 2 and "dyret archive build" in p.stderr and not (tmp_path / "z").exists()
    run = tmp_path / "run"
    p = dyret("adapt", "--archive", archive, *ADAPT, "--budget", "4", "--out", run, "--no-report")
    assert p.returncode == 0, p.stderr
    with sqlite3.connect(run / "run.sqlite") as c:
        c.execute("UPDATE meta SET value='running' WHERE key='state'")
        c.execute("UPDATE algorithm_state SET state=? WHERE generation=(SELECT MAX(generation) FROM algorithm_state)",
                      (b"\x80\x04garbage",))
    before = (run / "run.sqlite").read_bytes()
    p = dyret("adapt", "--resume", run)
    assert p.returncode == 1 and "damaged or tampered" in p.stderr and "Traceback" not in p.stderr
    assert (run / "run.sqlite").read_bytes() == before


def test_probe_terrain_prints_the_descriptor_of_an_agents_surface(tmp_path):
    port = free_tcp_port()
    procs = Procs(tmp_path / "logs")
    try:
        procs.dyret("sim", "sim", "--surface", "B", "--id", "probe-sim", "--mode", "peer",
                    "--listen", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting")
        p = dyret("probe-terrain", "--agent", "probe-sim", "--duration", "3", "--json", "--mode", "peer",
                  "--connect", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting", timeout=120)
    finally:
        procs.close()
    assert p.returncode == 0, p.stdout + p.stderr + procs.log("sim")
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["agent_id"] == "probe-sim" and out["surface"] == "B"
    assert set(out["terrain"]) == {"sinkage_mm", "bounce_mm", "speed_ratio", "tilt_deg", "acc_bands", "gyro_bands"}
