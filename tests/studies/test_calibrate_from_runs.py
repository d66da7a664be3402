"""`dyret calibrate --from-runs`: the twin experiment in small (a hidden truth, an observed `dyret
evolve` on it, a fit from another built-in surface, individuals in no observed run walked on the
truth, the fit and the start), the surfaces config and report it writes, the same fit in this
process and in a process killed and resumed, bad input refused with one line and nothing written,
and the prediction error against a hand calculation."""

import json
import math
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from dyret.cli import main as dyret
from sim_agent import batch
from sim_agent.surfaces import BUILTIN, load_surfaces
from studies.calibration import prediction
from studies.calibration.individuals import latin_hypercube
from tests.procs import Procs, one_line, run_dyret
from tests.waiting import wait_until

ROOT = Path(__file__).resolve().parents[2]
TRUTH = "[surfaces.T]\nbase = \"B\"\ncontact_stiffness = 1100.0\nfriction = 1.05\n"  # B perturbed: the fit never reads it
TRUTH_STIFFNESS = 1100.0
FREE = "contact_stiffness=300:30000:log"
SMALL_FIT = ["--surface", "T", "--start", "A", "--free", FREE, "--budget", "6", "--repeats", "1", "--folds", "2"]


def _evolve(out: Path, surfaces: Path | None, surface: str, seed: int) -> None:
    # The run id is fixed: the fit's replay seeds and folds derive from the walks' ids, which hold
    # it (a new random id each time made the 6-candidate fit below end anywhere between 0.15 and
    # 1.1 of the start's log error, five ids tried).
    extra = ["--surfaces-config", str(surfaces)] if surfaces else []
    extra += ["--run-id", f"twin-{out.name}"]
    r = subprocess.run([sys.executable, "-m", "dyret.cli", "evolve", *extra, "--surface", surface, "--population", "4",
                        "--generations", "3", "--duration", "3", "--seed", str(seed), "--agents", "1", "--no-rrd",
                        "--no-report", "--out", str(out)], capture_output=True, text=True, timeout=300,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr[-2000:]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs")
    truth = d / "truth.toml"
    truth.write_text(TRUTH)
    _evolve(d / "observed", truth, "T", seed=2)
    _evolve(d / "on-a", None, "A", seed=3)
    return d


@pytest.mark.slow
def test_the_twin_experiment_in_small_fits_toward_the_hidden_truth(runs, tmp_path):
    out = tmp_path / "fit.toml"
    p = run_dyret("calibrate", "--from-runs", str(runs / "observed"), *SMALL_FIT, "--agents", "1", "--out", str(out),
                  timeout_s=300)
    assert p.returncode == 0, p.stderr[-2000:]
    fitted = load_surfaces(out)["T"]  # the format `dyret evolve --surfaces-config FILE --surface T` reads
    assert "base = \"A\"" in out.read_text()
    assert fitted.friction == BUILTIN["A"].friction  # not free: the start's
    report = json.loads((tmp_path / "fit-report.json").read_text())
    assert report["walks"] == 12 and report["floor"] == "T" and report["kind"] == "sim"
    assert report["error"]["walks_with_terrain"] == 12  # evolve's runs record the descriptor
    (p,) = report["free"]
    assert p["name"] == "T.contact_stiffness" and p["fitted"] == fitted.contact_stiffness and len(p["folds"]) == 2
    assert report["all_walks"]["fitted"] < report["all_walks"]["start"]
    assert report["cost"]["simulated_walks"] == 12 + 2 * (6 * 6 + 6) + 12  # start, 2 folds, the median
    assert "ratio" in (tmp_path / "fit-report.md").read_text()
    # the stiffness moved from A's toward the truth's
    assert abs(math.log(fitted.contact_stiffness / TRUTH_STIFFNESS)) < \
        0.5 * abs(math.log(BUILTIN["A"].contact_stiffness / TRUTH_STIFFNESS))

    # individuals in no observed run: the fit predicts them better than the start
    truth = load_surfaces(runs / "truth.toml")["T"]
    start = load_surfaces(None)["A"]
    inds = latin_hypercube(6, 99)

    def walks(surface, seeds):
        return [[prediction.Replay(x.status, x.speed_m_per_min, x.stability, x.terrain, x.foot_error_mm) for x in r]
                for r in batch.Evaluator(1).run([batch.Task(surface, p, seeds, 1.0, 3.0) for p in inds])]

    obs, on_fit, on_start = walks(truth, (1, 2, 3)), walks(fitted, (5, 6, 7)), walks(start, (5, 6, 7))
    err = {k: prediction.mean_error([prediction.walk_error(prediction.mean_residuals(o, p)) for o, p in zip(obs, side)])
           for k, side in (("fit", on_fit), ("start", on_start))}
    assert err["fit"] < err["start"], err


def _fit(out: Path) -> tuple[dict, dict]:
    """The fitted surface and the report of a calibration, less what differs between runs of it
    (the wall time, where it wrote, the replays a resumed one took from its journal)."""
    report = json.loads(out.with_name(out.stem + "-report.json").read_text())
    for k in ("wall_min", "replays_from_journal"):
        report["cost"].pop(k)
    report.pop("command")
    return vars(load_surfaces(out)["T"]), report


@pytest.mark.slow
@pytest.mark.timeout(900)  # three small calibrations, one after another
def test_killed_and_resumed_it_gives_the_fit_of_an_uninterrupted_one_in_this_process(runs, tmp_path, capsys):
    # uninterrupted, in this process, while another thread draws from numpy's global generator
    # (which CMA-ES once drew from: the fit then came out differently from run to run here)
    ref = tmp_path / "ref" / "fit.toml"
    ref.parent.mkdir()
    stop = threading.Event()

    def draw():
        while not stop.wait(0.001):
            np.random.randn(3)

    drawing = threading.Thread(target=draw)
    drawing.start()
    try:
        assert dyret(["calibrate", "--from-runs", str(runs / "observed"), *SMALL_FIT, "--agents", "1",
                      "--out", str(ref)]) == 0
    finally:
        stop.set()
        drawing.join()
    capsys.readouterr()

    # a process killed (SIGKILL) mid-fit, after its first fold's first batch, then resumed
    out = tmp_path / "fit.toml"
    journal = tmp_path / "fit-progress.jsonl"
    args = ["calibrate", "--from-runs", str(runs / "observed"), *SMALL_FIT, "--agents", "1", "--out", str(out)]
    procs = Procs(tmp_path / "logs")
    try:
        p = procs.dyret("calibrate", *args)
        lines = lambda: len(journal.read_text().splitlines()) if journal.exists() else 0  # noqa: E731
        wait_until(lambda: lines() >= 49 or p.poll() is not None, 240, what="the first batch of fold 1 journalled")
        assert p.poll() is None, procs.log("calibrate")
        assert procs.kill(p, signal.SIGKILL) == -signal.SIGKILL
    finally:
        procs.close()
    assert journal.exists() and not out.exists()
    # started again without --resume: refused, the journal kept
    assert dyret(args) == 2
    assert "an interrupted calibration; continue it with --resume" in one_line(capsys.readouterr().err)
    r = run_dyret(*args, "--resume", timeout_s=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert not journal.exists()  # done: nothing left to resume
    assert json.loads((tmp_path / "fit-report.json").read_text())["cost"]["replays_from_journal"] >= 48
    assert _fit(out) == _fit(ref)


@pytest.mark.slow
@pytest.mark.parametrize("args, expect", [
    (["--from-runs", "{tmp}"], "not a run directory (no run.sqlite)"),
    (["--from-runs", "{runs}/observed", "{runs}/on-a"], "on surface 'A', the other runs on 'T'"),
    (["--from-runs", "{runs}/observed", "--free", "frictoin=0.5:1.5"], "'frictoin' is not a numeric field"),
    (["--from-runs", "{runs}/observed", "--free", "B.friction=0.5:1.5"], "only the fitted surface's fields"),
    (["--from-runs", "{runs}/observed"], "12 counting walks, too few to fit 8 free parameters"),
    (["--from-runs", "{runs}/observed", "--start", "Z"], "--start 'Z': unknown surface"),
    (["--from-runs", "{runs}/observed", "--folds", "1"], "--folds must be >= 2"),
    (["--from-runs", "{runs}/observed", "--start", "A", "--free", FREE, "--resume"],
     "no interrupted calibration to continue"),
])
def test_bad_input_is_refused_in_one_line_and_nothing_is_written(runs, tmp_path, capsys, args, expect):
    args = [a.format(tmp=tmp_path, runs=runs) for a in args]
    if "--start" not in args:
        args += ["--start", "C"]  # textured: 8 default free parameters
    out = tmp_path / "fit.toml"
    assert dyret(["calibrate", *args, "--surface", "T", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert expect in err and err.startswith("dyret calibrate:") and "\n" not in err
    assert list(tmp_path.iterdir()) == []


def test_the_prediction_error_of_a_walk_against_a_hand_calculation():
    observed = prediction.Replay("ok", 5.0, -0.2, (1.0, 2.0), (3.0, 4.0))
    replays = [prediction.Replay("fallen", 4.0, -0.3, (2.0, 2.0), (8.0, 4.0)),
               prediction.Replay("ok", 6.0, -0.2, None, None)]
    r = prediction.residuals(observed, replays)
    # speed (5 - 5) / 1; stability (-0.25 + 0.2) / 0.05; half the replays fell; terrain RMS of (1, 0);
    # feet mean |(5, 0)| / 5 mm (only the replays that have them)
    assert r == pytest.approx({"speed": 0.0, "stability": -1.0, "status": 0.5, "terrain": math.sqrt(0.5), "feet": 0.5})
    assert prediction.walk_error(r) == pytest.approx(math.sqrt(1 + 0.25 + 0.5 + 0.25))
    no_paths = prediction.Replay("fallen", 5.0, -0.2)
    assert set(prediction.residuals(no_paths, replays)) == {"speed", "stability", "status"}  # only what both have
    assert prediction.residuals(no_paths, replays)["status"] == pytest.approx(-0.5)


def test_folds_hold_out_every_individual_once():
    names = [f"r/i{k}" for k in range(7)]
    fs = prediction.folds(names, 3, seed=4)
    assert sorted(n for f in fs for n in f) == sorted(names) and sorted(len(f) for f in fs) == [2, 2, 3]
    assert fs == prediction.folds(names, 3, seed=4)
    with pytest.raises(ValueError):
        prediction.folds(names[:2], 3, seed=0)


def test_the_noise_corrected_bias_against_a_hand_calculation():
    obs = [prediction.Replay("ok", 5.0, -0.2), prediction.Replay("ok", 7.0, -0.2)]
    rep = [prediction.Replay("ok", 8.0, -0.1), prediction.Replay("fallen", 8.0, -0.1)]
    # speed: (8 - 6)^2 less var 2 / 2 + 0 / 2; stability: (0.1 / 0.05)^2; status: 0.5^2 less 0.5 / 2
    assert prediction.bias_squared(obs, rep) == pytest.approx((4 - 1) + 4 + (0.25 - 0.25))
    # the same walks on both sides: only the scatter, so below 0 (the RMS over individuals clips it)
    assert prediction.bias_squared(obs, obs) == pytest.approx(-2 * 1.0)
    assert prediction.rms_bias([prediction.bias_squared(obs, obs)]) == 0.0
    assert prediction.rms_bias([3.0, 5.0]) == pytest.approx(2.0)
    assert prediction.signed_rms_bias([-3.0, -5.0]) == pytest.approx(-2.0)  # the floor's stray below 0, kept
    assert prediction.signed_rms_bias([3.0, 5.0]) == pytest.approx(2.0)
    with pytest.raises(ValueError):
        prediction.bias_squared(obs[:1], rep)


def test_the_noise_corrected_bias_is_the_error_of_the_expected_outcome_whatever_the_scatter():
    # many individuals, 8 walks a side drawn about the same expected outcome (the floor itself) and
    # about one off by 0.3 m/min and 0.02 stability: the scatter (sd 1 m/min, 0.05) is large against
    # the offset, yet the mean bias_squared comes out near 0 and near the offset's own squared error
    rng = np.random.default_rng(7)

    def walks(n, speed, stability):
        return [prediction.Replay("ok", float(v), float(s)) for v, s in
                zip(rng.normal(speed, 1.0, n), rng.normal(stability, 0.05, n))]

    same, off, raw = [], [], []
    for _ in range(500):
        speed, stability = rng.uniform(2, 8), rng.uniform(-0.3, -0.1)
        obs = walks(8, speed, stability)
        same.append(prediction.bias_squared(obs, walks(8, speed, stability)))
        shifted = walks(8, speed + 0.3, stability + 0.02)
        off.append(prediction.bias_squared(obs, shifted))
        raw.append(prediction.walk_error(prediction.mean_residuals(obs, shifted)))
    expected = 0.3 ** 2 + (0.02 / prediction.STABILITY_SCALE) ** 2  # 0.25
    assert abs(np.mean(same)) < 0.07  # about 3 standard errors
    assert np.mean(off) == pytest.approx(expected, abs=0.08)
    assert np.mean(raw) > 1.3 * math.sqrt(expected)  # the raw error of the means: mostly the scatter
