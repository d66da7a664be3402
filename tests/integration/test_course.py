"""`dyret course` end to end in real MuJoCo: an archive of tiny runs on A and B, a course A|B|E (E a
surface the archive never saw) walked adaptively with --baselines; the run directory holds the
timeline, the comparison, the figure and the rerun recording, `dyret report` shows it, and the last
line is the comparison. --learn files the windows walked on an unknown floor in the archive. Bad
input (a course that does not parse, an unknown surface, a missing or empty archive, an archive of
another robot, --prefer cot on an archive without energy, an --agent walk asked for what only a
simulation can do) is one line, and nothing is walked."""

from __future__ import annotations

import csv
import json
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mujoco")
pytest.importorskip("matplotlib")

HELDOUT = Path(__file__).resolve().parents[2] / "benchmarks" / "heldout_surfaces.toml"


def dyret(*args, timeout=400):
    return subprocess.run([sys.executable, "-m", "dyret.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture
def archive(sim_archive) -> Path:
    return sim_archive


@pytest.mark.slow
def test_course_end_to_end_with_baselines(archive, tmp_path):
    out = tmp_path / "run"
    p = dyret("course", "--course", "A:1.2,B:1.2,E:1.2", "--surfaces-config", HELDOUT, "--archive", archive,
              "--window-s", "1.5", "--seed", "3", "--baselines", "--out", out)
    assert p.returncode == 0, p.stderr
    last = p.stdout.strip().splitlines()[-1]
    assert last.startswith("vs_apriori=") and " vs_hindsight=" in last and " vs_oracle=" in last and " delay_m=" in last
    comparison = json.loads((out / "comparison.json").read_text())
    assert f"vs_apriori={comparison['vs_apriori']:.3f}" in last
    # the line before names the baselines the adaptive walk is less stable than, as comparison.json says
    stability = p.stdout.strip().splitlines()[-2]
    assert stability.startswith(f"stability: adaptive {comparison['adaptive']['stability']:.3f}, ")
    less = [n for n, ok in comparison["stability_at_least"].items() if not ok]
    assert ("as stable or more than every baseline" in stability) == (not less)
    assert all(n in stability.split("less stable than")[-1] for n in less)
    # by default the preference alone decides (--keep-stability: never less stable than the a-priori pick)
    assert comparison["keep_stability"] is False
    assert comparison["adaptive"]["status"] == "finished" and comparison["adaptive"]["distance_m"] >= 3.6
    assert set(comparison["singles"]) == {"A", "B"} and comparison["hindsight_pick"] in ("A", "B")
    timeline = json.loads((out / "timeline.json").read_text())
    rows = timeline["rows"]
    assert [r["segment"] for r in rows] == sorted(r["segment"] for r in rows) and rows[-1]["segment"] == 2
    assert all(r["sensed"] in ("A", "B", "unknown", "") for r in rows[:-1])
    with open(out / "timeline.csv") as f:
        assert len(list(csv.DictReader(f))) == len(rows)
    assert (out / "course.png").stat().st_size > 10_000
    for name in ("baseline_apriori", "baseline_oracle", "baseline_single_A", "baseline_single_B"):
        assert (out / f"{name}.json").is_file()
    oracle = json.loads((out / "baseline_oracle.json").read_text())
    assert oracle["rows"][0]["individual"].startswith("A:")
    assert (out / "course.rrd").stat().st_size > 1_000
    rep = dyret("report", out)
    assert rep.returncode == 0, rep.stderr
    assert "| adaptive | finished |" in rep.stdout and "| oracle |" in rep.stdout and last in rep.stdout
    assert stability in rep.stdout
    assert (out / "report" / "summary.md").read_text() == rep.stdout.rstrip("\n") + "\n"
    assert (out / "report" / "course.png").stat().st_size > 10_000


@pytest.mark.slow
@pytest.mark.parametrize("args,words", [
    (["--course", "A:1,B"], "segment 2 'B' is not surface:length"),
    (["--course", "A:1,Q:1"], "unknown surface 'Q'"),
    (["--course", "A:1", "--window-s", "0"], "--window-s must be"),
    (["--course", "A:1", "--archive", "/nonexistent/archive.sqlite"], "no archive there"),
    (["--course", "A:1", "--agent", "robot-1", "--baselines"], "--baselines walks the course once per baseline"),
    (["--course", "A:1", "--agent", "Robot 1"], "is not a valid slug"),
    (["--course", "A:1", "--mark-boundaries"], "--mark-boundaries is for a course walked with --agent"),
    (["--course", "A:1", "--max-s", "nan"], "--max-s must be > 0 s"),
])
def test_bad_input_is_one_line_and_walks_nothing(archive, tmp_path, args, words):
    out = tmp_path / "run"
    full = ["course", "--archive", archive, "--out", out, *args]
    p = dyret(*full)
    assert p.returncode == 2, p.stderr
    assert words in p.stderr and len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr
    assert not out.exists()


def _altered(archive: Path, tmp_path: Path, name: str, sql: str) -> Path:
    """A copy of the shared archive with `sql` run on it."""
    copy = tmp_path / f"{name}.sqlite"
    copy.write_bytes(archive.read_bytes())
    with sqlite3.connect(copy) as c:
        c.execute(sql)
    return copy


@pytest.mark.slow
def test_prefer_cot_on_an_archive_without_energy_is_refused(archive, tmp_path):
    """Runs that did not measure energy (an archive from before it, or a robot without current sensing)."""
    plain = _altered(archive, tmp_path, "plain", "UPDATE evaluations SET energy_j = NULL, cost_of_transport = NULL")
    p = dyret("course", "--course", "A:1", "--prefer", "cot", "--archive", plain, "--out", tmp_path / "run")
    assert p.returncode == 2 and "no member of its front has a cost of transport" in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and not (tmp_path / "run").exists()


@pytest.mark.slow
def test_an_archive_of_another_robot_is_refused(archive, tmp_path):
    """Its individuals are not this robot's parameters (another parameter space): one line, nothing walked."""
    other = _altered(archive, tmp_path, "other",
                     """UPDATE evaluations SET parameters = '{"wheel_radius": 40.0, "frequency": 0.5}'""")
    p = dyret("course", "--course", "A:1", "--archive", other, "--out", tmp_path / "run")
    assert p.returncode != 0 and "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert "other.sqlite" in p.stderr and "parameter" in p.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_learn_files_an_unknown_floor_in_the_archive(archive, tmp_path):
    grown = _altered(archive, tmp_path, "grown", "SELECT 1")
    # every floor is unknown this near: the first walker's steady windows are what is learned
    p = dyret("course", "--course", "A:1.2", "--archive", grown, "--unknown-distance", "0.01", "--window-s", "1.5",
              "--learn", "--no-rrd", "--out", tmp_path / "lab")
    assert p.returncode == 0, p.stderr
    assert "--learn:" in p.stdout and "added to" in p.stdout and "unknown-lab-1" in p.stdout
    with sqlite3.connect(grown) as c:
        rows = c.execute("SELECT surface, run_id, terrain FROM evaluations WHERE surface LIKE 'unknown-%'").fetchall()
    assert rows and {r[0] for r in rows} == {"unknown-lab-1"} and all(r[1] == "course-lab" and r[2] for r in rows)
    show = dyret("archive", "show", grown)
    assert show.returncode == 0 and "surface unknown-lab-1:" in show.stdout
    again = dyret("course", "--course", "A:1.2", "--archive", grown, "--window-s", "1.5", "--no-rrd", "--out",
                  tmp_path / "again")
    assert again.returncode == 0, again.stderr  # the grown archive is read as any other


@pytest.mark.slow
def test_an_empty_archive_is_refused(archive, tmp_path):
    empty = _altered(archive, tmp_path, "empty", "DELETE FROM evaluations")
    p = dyret("course", "--course", "A:1", "--archive", empty, "--out", tmp_path / "run")
    assert p.returncode == 2 and "is empty" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()
