"""`dyret calibrate`: a tiny calibration as a real process (2 free parameters, K = 2, 1 s walks),
reproducible from its command whatever the number of worker processes; its output loads as a
surfaces config; the objective against a hand calculation; bad files refused with a clear message
and nothing written; the shipped observations and free-parameter spec parse and name real fields."""

import json
import os
import signal
import subprocess
import sys

from pathlib import Path

import numpy as np
import pytest

from dyret.cli import main as dyret
from studies.calibration import objective
from studies.calibration.errors import CalibrationError
from studies.calibration.fit import cmaes, stalled
from studies.calibration.free import load_free
from studies.calibration.observations import load_observations, parse_observations
from studies.experiments import stats
from sim_agent import overrides, runner
from sim_agent.surfaces import BUILTIN, load_surfaces
from tests.procs import Procs
from tests.waiting import wait_until

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs" / "calibration"
TINY = ["--free", "B.friction=0.6:1.4,D.friction=0.6:1.4", "--budget", "4", "--individuals", "2",
        "--repeats", "1", "--duration", "1", "--seed", "3"]


def _calibrate(out, *extra):
    """`dyret calibrate ... --out NAME` run in out's directory (so the commands are the same)."""
    return subprocess.run([sys.executable, "-m", "dyret.cli", "calibrate", *TINY, *extra, "--out", out.name],
                          cwd=out.parent, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})


@pytest.mark.slow
def test_a_tiny_calibration_is_reproducible_and_its_config_loads(tmp_path):
    one, two = tmp_path / "one" / "s.toml", tmp_path / "two" / "s.toml"
    one.parent.mkdir(), two.parent.mkdir()
    r1 = _calibrate(one, "--agents", "1")
    assert r1.returncode == 0, r1.stderr
    r2 = _calibrate(two, "--agents", "2")  # a pool of worker processes: the same result
    assert r2.returncode == 0, r2.stderr
    assert one.read_text() == two.read_text()
    rep1, rep2 = (json.loads((p.parent / "s-report.json").read_text()) for p in (one, two))
    assert rep1.pop("timing")["workers"] == 1 and rep2.pop("timing")["workers"] == 2
    assert rep1 == rep2
    assert (one.parent / "s-report.md").read_text() == (two.parent / "s-report.md").read_text()

    table = load_surfaces(one)  # the format --surfaces-config reads
    fitted = {p["name"]: p["fitted"] for p in rep1["free"]}
    assert table["B"].friction == fitted["B.friction"] and table["D"].friction == fitted["D.friction"]
    for p in rep1["free"]:
        assert p["low"] <= p["fitted"] <= p["high"]
    assert table["B"].contact_stiffness == BUILTIN["B"].contact_stiffness  # the rest as it was
    # the report: targets, fitted values, achieved matrix, objective over the iterations, command
    assert [t["name"] for t in rep1["best"]["terms"]][:6] == [f"distance {p}" for p in
                                                                ("A-C", "B-D", "A-B", "B-C", "A-D", "C-D")]
    m = np.array(rep1["best"]["matrix"], dtype=float)
    assert m.shape == (4, 4) and (np.diag(m) == 0).all()
    assert rep1["best"]["total"] <= rep1["start"]["total"] and rep1["history"][-1]["evaluations"] == 4
    assert rep1["simulations"] == 5 * 2 * 4  # (budget + start) x K x surfaces x repeats
    assert "H1" in rep1["objective"] and len(rep1["individuals"]) == 2
    assert rep1["command"].startswith("dyret calibrate ") and "--seed 3" in rep1["command"]
    md = (one.parent / "s-report.md").read_text()
    assert "Achieved distance matrix" in md and "B.friction" in md and rep1["command"] in md
    assert "Reproduce: dyret calibrate" in one.read_text()
    # an existing output is never overwritten without --force
    r3 = _calibrate(one, "--agents", "1")
    assert r3.returncode == 2 and "exists" in r3.stderr and one.read_text() == two.read_text()


def test_the_objective_is_experiment_2s_matrix_plus_the_speed_penalties():
    obs = parse_observations({
        "distance": {"scale": 0.1, "targets": [{"pair": "A-B", "value": 0.2, "weight": 2.0}]},
        "speed": [{"kind": "ceiling", "surfaces": ["B"], "max_m_per_min": 5.0, "scale_m_per_min": 2.0},
                  {"kind": "reached", "surfaces": ["A"], "min_m_per_min": 20.0, "weight": 0.5},
                  {"kind": "alike", "surfaces": ["A", "B"], "below_m_per_min": 10.0, "tolerance": 0.1}]})
    rows = [{"individual": "p", "surface": "A", "status": "ok", "speed": 8.0, "stability": -0.2},
            {"individual": "p", "surface": "B", "status": "ok", "speed": 4.0, "stability": -0.4},
            {"individual": "q", "surface": "A", "status": "ok", "speed": 12.0, "stability": -0.3},
            {"individual": "q", "surface": "B", "status": "ok", "speed": 9.0, "stability": -0.3},
            {"individual": "q", "surface": "B", "status": "invalid", "speed": 0.0, "stability": -1.0}]
    s = objective.score(rows, obs, ["A", "B"])
    used = [r for r in rows if r["status"] != "invalid"]
    want_d = stats.distance_matrix(used, ["A", "B"])[0][0, 1]
    terms = {t["kind"]: t for t in s.terms}
    assert terms["distance"]["achieved"] == pytest.approx(want_d)
    assert terms["distance"]["cost"] == pytest.approx(2.0 * ((want_d - 0.2) / 0.1) ** 2)
    assert terms["speed ceiling"]["cost"] == pytest.approx(((9.0 - 5.0) / 2.0) ** 2)
    assert terms["speed reached"]["cost"] == pytest.approx(0.5 * (20.0 - 12.0) ** 2)
    # only p is below 10 m/min on A: |8 - 4| / 8 = 0.5, excess (0.5 - 0.1) / 0.1 = 4
    assert terms["speed alike"]["achieved"] == pytest.approx(0.5) and terms["speed alike"]["cost"] == pytest.approx(16.0)
    assert s.total == pytest.approx(sum(t["cost"] for t in s.terms))
    assert s.used == 4 and s.statuses == {"ok": 4, "invalid": 1}


def test_the_shipped_observations_and_spec_parse_and_name_real_fields():
    obs = load_observations(DOCS / "paper-observations.toml")
    got = {t.pair: t.value for t in obs.distances}
    assert got == {f"{a}-{b}": v for (a, b), v in stats.PAPER_DISTANCES.items()}  # one fact, two places agree
    assert obs.surfaces == ["A", "B", "C", "D"] and {o.kind for o in obs.speeds} == {"ceiling", "reached", "alike"}
    free = load_free(DOCS / "free-parameters.toml")
    for f in free:  # every name addresses a numeric field of today's surface table
        overrides.current_value(f.name, BUILTIN, runner.RunConfig())
    assert len(free) >= 2


@pytest.mark.parametrize("content, expect", [
    ("[distance]\nscale = 0.05\ntargets = [{ pair = \"A-C\", value = 0.05, wieght = 1 }]\n", "unknown key 'wieght'"),
    ("[distance]\ntargets = [{ pair = \"AC\", value = 0.05 }]\n", "'pair' must name two different surfaces"),
    ("[[speed]]\nkind = \"fastest\"\nsurfaces = [\"A\"]\n", "'kind' must be one of ceiling, reached, alike"),
    ("[distance]\ntargets = [{ pair = \"A-Z\", value = 0.05 }]\n", "surface 'Z' is not in the surface table"),
    ("[distance\n", "is not valid TOML"),
    ("[source]\ncitation = \"x\"\n", "no observations"),
])
def test_a_bad_observations_file_is_refused_with_a_clear_error(tmp_path, capsys, content, expect):
    f = tmp_path / "obs.toml"
    f.write_text(content)
    out = tmp_path / "s.toml"
    assert dyret(["calibrate", *TINY, "--observations", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert expect in err and "dyret calibrate:" in err
    assert list(tmp_path.iterdir()) == [f]  # nothing written


@pytest.mark.parametrize("free, expect", [
    ("B.frictoin=0.5:1.5", "'frictoin' is not a numeric field of a surface; numeric fields: contact_stiffness"),
    ("Q.friction=0.5:1.5", "unknown surface 'Q'"),
    ("B.friction=1.5:0.5", "need finite low < high"),
    ("B.friction=0.5", "expected NAME=LOW:HIGH"),
    ("B.friction=0:1:log", "a log scale needs low > 0"),
    ("B.description=0:1", "'description' is not a numeric field"),
    ("run.no_such=0:1", "the run settings have no field 'no_such'"),
])
def test_a_bad_free_parameter_spec_is_refused_with_a_clear_error(tmp_path, capsys, free, expect):
    out = tmp_path / "s.toml"
    assert dyret(["calibrate", "--free", free, "--budget", "2", "--out", str(out)]) == 2
    assert expect in capsys.readouterr().err
    assert not out.exists()


def test_a_bad_spec_file_and_run_settings_by_name(tmp_path):
    f = tmp_path / "free.toml"
    f.write_text("[[free]]\nname = \"B.friction\"\nlow = 0.5\nhigh = 1.5\nscael = \"log\"\n")
    with pytest.raises(CalibrationError, match="unknown key 'scael'"):
        load_free(f)
    # run settings are addressable by name too (randomization spreads live there or in the table)
    table, config = overrides.apply({"run.start_jitter_m": 0.03, "B.friction": 0.7}, BUILTIN, runner.RunConfig())
    assert config.start_jitter_m == 0.03 and table["B"].friction == 0.7 and table["A"] is BUILTIN["A"]
    with pytest.raises(ValueError, match="knot_height_max"):  # an invalid surface is refused, not simulated
        overrides.apply({"C.knot_height_max": 0.001}, BUILTIN, runner.RunConfig())  # below knot_height_min


@pytest.mark.slow
def test_a_budget_that_is_not_a_multiple_of_the_population_finishes_and_keeps_every_candidate():
    """The last batch is cut to the budget; cma refuses a batch smaller than its parent number, so
    that batch is evaluated and recorded but not told (a budget of 14 with a population of 10)."""
    from studies.calibration.fit import cmaes

    def sphere(points):
        return [float(np.sum((np.asarray(p) - 0.3) ** 2)) for p in points]

    fit = cmaes(sphere, [0.5] * 9, 14, seed=0, popsize=10)
    assert len(fit.candidates) == 14 and fit.stop == "budget"
    assert fit.best == min(f for _, f in fit.candidates)


def test_a_fit_is_the_same_whatever_else_draws_from_numpys_global_generator():
    """cma draws from numpy's global generator unless given one: anything else in the process (a
    thread, a library) drawing from it between two batches changed the fit; each fit has its own."""
    from studies.calibration.fit import cmaes

    def sphere(points):
        return [float(np.sum((np.asarray(p) - 0.3) ** 2)) for p in points]

    def drawing(points):
        np.random.randn(5)  # what another thread of the process may do between two batches
        return sphere(points)

    quiet = cmaes(sphere, [0.5] * 3, 30, seed=4)
    np.random.seed(1)
    disturbed = cmaes(drawing, [0.5] * 3, 30, seed=4)
    assert [(list(p), f) for p, f in quiet.candidates] == [(list(p), f) for p, f in disturbed.candidates]
    assert cmaes(sphere, [0.5] * 3, 30, seed=5).best != quiet.best  # the seed still matters


@pytest.mark.parametrize("bests, patience, tolerance, expect", [
    ([10.0, 9.0, 8.95, 8.92, 8.9], 3, 0.01, False),  # 9.0 -> 8.9 in the last 3 generations: 1.1%
    ([10.0, 9.0, 8.95, 8.92, 8.9], 3, 0.02, True),
    ([10.0, 9.0, 8.95, 8.92, 8.9], 4, 0.01, False),  # 10 -> 8.9 in the last 4: 11%
    ([10.0, 9.0, 8.95], 3, 0.5, False),  # fewer generations than the patience: never
    ([float("inf"), 5.0, 5.0, 5.0], 3, 0.01, False),  # no start value: no stall measured from it
    ([float("inf"), 5.0, 5.0, 5.0, 5.0], 3, 0.01, True),
    ([4.0, 4.0, 4.0], 2, 0.0, True),  # tolerance 0: stalls only when nothing improved at all
    ([4.0, 4.0, 3.99], 2, 0.0, False),
    ([4.0, 4.0, 4.0], 0, 0.5, False),  # patience 0: off
])
def test_a_fit_has_stalled_when_its_best_improved_by_at_most_the_tolerance(bests, patience, tolerance, expect):
    assert stalled(bests, patience, tolerance) is expect


def test_the_convergence_stop_ends_a_fit_whose_best_no_longer_improves():
    """A floor at 0.05 the best reaches and cannot pass: with a patience the fit stops soon after
    (the report says why), without one it uses the whole budget."""
    def floored(points):
        return [max(0.05, float(np.sum((np.asarray(p) - 0.3) ** 2))) for p in points]

    fit = cmaes(floored, [0.5] * 3, 600, seed=2, popsize=6, start_value=floored([[0.5] * 3])[0],
                patience=4, tolerance=0.01)
    assert fit.stop.startswith("converged") and "4 generations" in fit.stop
    assert len(fit.candidates) < 600 and fit.best == 0.05
    bests = [h.best for h in fit.history]
    assert bests[-5] - bests[-1] <= 0.01 * bests[-5]  # stalled over the last 4 generations ...
    assert not any(stalled(bests[:i], 4, 0.01) for i in range(1, len(bests)))  # ... and not before
    assert cmaes(floored, [0.5] * 3, 120, seed=2, popsize=6).stop == "budget"


def test_bad_fit_options_are_refused_with_one_line(tmp_path, capsys):
    """--cma-seed and --patience belong to the fit to the paper's observations; bad values and
    a --resume with nothing to continue are refused with one line, nothing written."""
    out = tmp_path / "s.toml"
    for extra, expect in [(["--patience", "-1"], "--patience must be >= 0"),
                          (["--tolerance", "1.5"], "--tolerance must be in [0, 1)"),
                          (["--cma-seed", "-2"], "--cma-seed must be >= 0"),
                          (["--resume"], "no interrupted calibration to continue"),
                          (["--from-runs", str(tmp_path), "--patience", "3"], "--cma-seed and --patience are options")]:
        assert dyret(["calibrate", *TINY, *extra, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert expect in err and len(err.strip().splitlines()) == 1, err
        assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_killed_fit_resumes_to_the_result_of_an_uninterrupted_one_and_a_restart_differs(tmp_path):
    """A calibration killed (SIGKILL) after its first generation, then run again with --resume,
    writes what an uninterrupted one writes; resumed with a smaller --budget it ends on the walks it
    has; resumed with other walks' options it is refused; --cma-seed changes the fit, not its
    individuals or walks."""
    opts = ["--budget", "12", "--popsize", "4", "--patience", "5", "--cma-seed", "7"]
    ref = tmp_path / "ref" / "s.toml"
    ref.parent.mkdir()
    r = _calibrate(ref, *opts, "--agents", "1")
    assert r.returncode == 0, r.stderr

    out = tmp_path / "run" / "s.toml"
    out.parent.mkdir()
    journal = out.with_name("s-progress.jsonl")
    procs = Procs(tmp_path / "logs")
    try:
        p = procs.dyret("calibrate", "calibrate", *TINY, *opts, "--agents", "1", "--out", out.name, cwd=out.parent)
        lines = lambda: len(journal.read_text().splitlines()) if journal.exists() else 0  # noqa: E731
        # 1 head + 8 tasks of the start point + 4 candidates x 8 tasks (2 individuals x 4 surfaces)
        wait_until(lambda: lines() >= 41 or p.poll() is not None, 240, what="the first generation journalled")
        assert p.poll() is None, procs.log("calibrate")
        assert procs.kill(p, signal.SIGKILL) == -signal.SIGKILL
    finally:
        procs.close()
    assert not out.exists() and journal.exists()
    # a resume may stop the fit sooner (--budget, --patience): the same walks, ended at its first generation
    short = tmp_path / "short" / "s.toml"
    short.parent.mkdir()
    short.with_name("s-progress.jsonl").write_bytes(journal.read_bytes())
    r = _calibrate(short, "--budget", "4", *opts[2:], "--agents", "1", "--resume")
    assert r.returncode == 0, r.stderr
    rep_short = json.loads(short.with_name("s-report.json").read_text())
    # nothing walked again: the screening's 8 genomes on A and B, then 5 candidates x 2 individuals x 4 surfaces
    assert rep_short["stop"] == "budget" and rep_short["timing"]["tasks_from_journal"] == 16 + 5 * 8
    assert rep_short["candidates"] == json.loads(ref.with_name("s-report.json").read_text())["candidates"][:4]
    again = _calibrate(out, *opts, "--agents", "1")
    assert again.returncode == 2 and "--resume" in again.stderr  # an interrupted fit is not overwritten
    other_walks = _calibrate(out, *opts, "--repeats", "2", "--agents", "1", "--resume")
    assert other_walks.returncode == 2 and "is of another calibration" in other_walks.stderr
    resumed = _calibrate(out, *opts, "--agents", "1", "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert out.read_text() == ref.read_text() and not journal.exists()
    rep, rep_ref = (json.loads(f.with_name("s-report.json").read_text()) for f in (out, ref))
    # (a candidate that changes only D's friction walks A-C as the one before: those come from the journal too)
    assert rep.pop("timing")["tasks_from_journal"] >= rep_ref.pop("timing")["tasks_from_journal"] + 40
    assert rep == rep_ref and rep["options"]["cma_seed"] == 7 and rep["options"]["patience"] == 5

    other = tmp_path / "other" / "s.toml"
    other.parent.mkdir()
    r = _calibrate(other, *opts[:-1], "8", "--agents", "1")
    assert r.returncode == 0, r.stderr
    rep_other = json.loads(other.with_name("s-report.json").read_text())
    assert rep_other["individuals"] == rep["individuals"] and rep_other["start"] == rep["start"]
    assert rep_other["candidates"] != rep["candidates"]
