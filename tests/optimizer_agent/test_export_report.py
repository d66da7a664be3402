"""`dyret export` (the column contract) and `dyret report` (PNGs and summary)."""

import csv
import subprocess
import sys

import numpy as np
import pytest

from dyret.cli import main as dyret
from common.parameters import PARAMETER_NAMES
from optimizer_agent.export import COLUMNS, ExportError, export_run
from optimizer_agent.store import RunStore

from .synthetic import config_dict, drive

CONTRACT = ("run_id, eval_index, generation, individual_id, agent_id, agent_kind, surface, status, "
            "speed_m_per_min, stability, duration_s, started_at").split(", ")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs") / "a1"
    with RunStore.create(d, config_dict(seed=2, generations=3), run_id="a1") as s:
        drive(s)
    return d


def test_every_attempt_is_exported_but_pending_ones_are_not(tmp_path):
    from optimizer_agent.export import export_rows

    with RunStore.create(tmp_path, {}, run_id="r") as s:
        ids = s.start_generation(0, list(np.random.default_rng(0).random((8, 18))))
        s.record_result(ids[0], status="ok", speed_m_per_min=2.0, stability=-0.2, started_at=0.0)
        again = s.mark_retried(ids[0])
        s.record_result(again, status="fallen", speed_m_per_min=0.0, stability=-1.0)
        s.record_result(ids[1], status="ok", speed_m_per_min=1.0, stability=-0.1)
        s.mark_discarded(ids[1])
        rows = export_rows(s)
    assert [(r["eval_index"], r["individual_id"], r["status"]) for r in rows] == [
        (0, "g000-i00", "retried"), (1, "g000-i01", "discarded"), (8, "g000-i00", "fallen")]
    assert rows[0]["started_at"] == "1970-01-01T00:00:00.000Z" and rows[2]["started_at"] == ""


@pytest.mark.slow
def test_columns_are_exactly_the_contract(run_dir, tmp_path, capsys):
    assert list(COLUMNS) == CONTRACT + list(PARAMETER_NAMES) + ["energy_j", "cost_of_transport"]
    out = tmp_path / "x.csv"
    assert dyret(["export", str(run_dir), "--out", str(out)]) == 0
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
        header = rows and list(rows[0].keys())
    assert header == list(COLUMNS)
    assert len(rows) == 24 and [int(r["eval_index"]) for r in rows] == list(range(24))
    with RunStore.open(run_dir, readonly=True) as s:
        e = s.evaluations()[5]
        ind = s.individual(e["individual_id"])
    r = rows[5]
    assert r["run_id"] == "a1" and r["individual_id"] == e["individual_id"] and r["status"] == "ok"
    assert float(r["speed_m_per_min"]) == e["speed_m_per_min"]  # exact round trip
    assert r["surface"] == "A" and r["agent_kind"] == "sim" and r["started_at"].endswith("Z")
    for name in PARAMETER_NAMES:  # physical units, not genes
        assert float(r[name]) == ind["parameters"][name]
    assert float(r["tibia_length"]) == pytest.approx(100.0 * ind["genome"][-1])


def test_export_to_stdout_default_path_and_errors(run_dir, tmp_path, capsys):
    assert dyret(["export", str(run_dir), "--out", "-"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split(",") == list(COLUMNS) and len(lines) == 25
    assert dyret(["export", str(tmp_path / "nothing")]) == 1
    assert "holds no run" in capsys.readouterr().err


def test_parquet_or_a_clear_error(run_dir, tmp_path):
    out = tmp_path / "x.parquet"
    try:
        import pyarrow.parquet as pq
    except ImportError:
        with pytest.raises(ExportError, match="pip install pyarrow"):
            export_run(run_dir, out)
        return
    assert export_run(run_dir, out) == 24
    t = pq.read_table(out)
    assert t.column_names == list(COLUMNS) and t.num_rows == 24


@pytest.mark.slow
def test_report_writes_pngs_and_summary(run_dir, tmp_path, capsys):
    other = tmp_path / "b1"
    with RunStore.create(other, config_dict(seed=3, generations=2), run_id="b1") as s:
        drive(s)
    assert dyret(["report", str(run_dir)]) == 0
    out = capsys.readouterr().out
    for name in ("pareto.png", "hypervolume.png", "summary.md"):
        assert (run_dir / "report" / name).stat().st_size > 1000 or name == "summary.md"
    assert (run_dir / "report" / "pareto.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| a1 | A | finished | 24 |" in out and "## Front of a1" in out
    with RunStore.open(run_dir, readonly=True) as s:
        hv = s.hypervolume_history()[-1][1]
        front = s.best_front()
    assert f"{hv:.4f}" in out and len([l for l in out.splitlines() if l.startswith("| g0")]) == len(front)
    figs = tmp_path / "figs"
    assert dyret(["report", str(run_dir), str(other), "--out", str(figs)]) == 0
    summary = (figs / "summary.md").read_text()
    assert "| a1 |" in summary and "| b1 |" in summary
    assert (figs / "hypervolume.png").exists() and (figs / "pareto.png").exists()
    assert dyret(["report", str(tmp_path / "none")]) == 1


@pytest.mark.slow
def test_cli_modules_are_light_and_documented():
    # --help works and neither pymoo nor matplotlib is imported for it
    code = ("import sys; from dyret.cli import subcommand_parser\n"
            "for n in ('export', 'report'):\n"
            "    m, p = subcommand_parser(n); assert m.EXAMPLES and m.__doc__; p.format_help()\n"
            "assert 'pymoo' not in sys.modules and 'matplotlib' not in sys.modules, sorted(sys.modules)")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.slow
def test_report_draws_the_best_individuals_foot_paths_from_stored_results(run_dir, tmp_path, capsys):
    """Real simulated results (their traces carry foot paths) stored as the optimizer stores them."""
    from common.messages import EvaluationLimits
    from sim_agent import model, runner
    from sim_agent.surfaces import BUILTIN

    walked = tmp_path / "fp"
    with RunStore.create(walked, config_dict(seed=4, generations=1), run_id="fp") as s:
        ids = s.start_generation(0, list(np.random.default_rng(4).random((4, 18))))
        sim = model.build(BUILTIN["A"])
        for k, eval_id in enumerate(ids):
            ind = s.individual(s.evaluation(eval_id)["individual_id"])
            out = runner.evaluate(sim, ind["parameters"], seed=k, limits=EvaluationLimits(duration_s=2.0))
            s.record_result(eval_id, status=out.status, speed_m_per_min=out.speed_m_per_min,
                            stability=out.stability, duration_s=out.duration_s, distance_m=out.distance_m,
                            surface="A", traces=out.traces, foot_paths=out.foot_paths)
        stored = s.traces(s.best_front()[0]["eval_id"])["foot_paths"]
    assert len(stored["t"]) == len(stored["commanded"]) == len(stored["measured"]) > 5
    assert dyret(["report", str(walked)]) == 0
    png = walked / "report" / "foot_paths.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert "foot_paths.png" in capsys.readouterr().err
    assert dyret(["report", str(run_dir)]) == 0  # results without foot paths: no figure, no error
    assert not (run_dir / "report" / "foot_paths.png").exists()


def test_the_reports_summary_gives_the_lowest_cost_of_transport(run_dir, tmp_path):
    from studies.report import load_run, summary_markdown

    with RunStore.create(tmp_path / "c1", {}, run_id="c1") as s:
        ids = s.start_generation(0, list(np.random.default_rng(0).random((3, 18))))
        s.record_result(ids[0], status="ok", speed_m_per_min=2.0, stability=-0.2, energy_j=200.0, cost_of_transport=4.5)
        s.record_result(ids[1], status="ok", speed_m_per_min=1.0, stability=-0.1, energy_j=150.0, cost_of_transport=3.25)
        s.record_result(ids[2], status="ok", speed_m_per_min=1.5, stability=-0.3)  # not measured
    summary = summary_markdown([load_run(tmp_path / "c1"), load_run(run_dir)])
    assert "lowest cost of transport" in summary
    row = next(line for line in summary.splitlines() if line.startswith("| c1 |"))
    assert row.endswith("| 3.250 |")
    assert next(line for line in summary.splitlines() if line.startswith("| a1 |")).endswith("| not measured |")


@pytest.mark.slow  # three matplotlib panels: seconds here
def test_a_three_objective_runs_report_projects_its_front(tmp_path):
    """A run with the cost of transport: its front is non-dominated in all three (a low cost keeps a
    walk that two objectives would drop), the figure has the three 2-D projections side by side, and
    the hypervolume is the 3-D one (reference speed 0, stability -1, cost 15)."""
    from studies.report import make_report

    cfg = {"algorithm": {**config_dict(seed=1, generations=1)["algorithm"], "objectives": "speed,stability,cot"}}
    with RunStore.create(tmp_path / "t1", cfg, run_id="t1") as s:
        ids = s.start_generation(0, list(np.random.default_rng(0).random((3, 18))))
        s.record_result(ids[0], status="ok", speed_m_per_min=2.0, stability=-0.2, energy_j=200.0, cost_of_transport=4.5)
        s.record_result(ids[1], status="ok", speed_m_per_min=1.0, stability=-0.3, energy_j=60.0, cost_of_transport=2.0)
        s.record_result(ids[2], status="ok", speed_m_per_min=1.5, stability=-0.3)  # not measured: the worst cost
        assert [e["eval_id"] for e in s.best_front()] == ids[:2]
        hv = s.hypervolume_history()[-1][1]
    assert hv == pytest.approx(2.0 * 0.8 * 10.5 + 1.0 * 0.7 * 13.0 - 1.0 * 0.7 * 10.5)
    rep = make_report([tmp_path / "t1"])
    png = rep.pareto_png.read_bytes()
    width = int.from_bytes(png[16:20], "big")
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and width > 3 * 500  # three panels
    assert f"{hv:.4f}" in rep.summary
