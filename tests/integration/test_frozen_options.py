"""What a run is started with stays its own: bad --objectives are one line before a run directory
exists, a resume keeps the run's objectives and --surfaces-config, and a resume that names other
ones is one line that changes nothing (real `dyret` processes and real run stores)."""

from __future__ import annotations

import os

import pytest

from common.errors import UserError
from dyret.cli import subcommand_parser
from dyret.run_options import open_store
from optimizer_agent.algorithm_config import AlgorithmConfig
from optimizer_agent.store import RunStore
from tests.procs import one_line, run_dyret

# a session of its own, on loopback only, that reaches nobody
ALONE = ["--listen", "tcp/127.0.0.1:0", "--no-multicast-scouting"]


@pytest.mark.slow  # real processes, a few seconds each
@pytest.mark.parametrize("command", [
    ["evolve", "--agents", "0", "--out", "{out}"],
    ["optimize", "--out", "{out}"],
    ["adapt", "--archive", "nowhere.sqlite", "--agents", "0", "--out", "{out}"],
    ["experiment", "exp1", "--agents", "0", "--connect", "tcp/127.0.0.1:9", "--out", "{out}"],
])
@pytest.mark.parametrize("bad, says", [("speed,stability,joy", "unknown objective 'joy'"),
                                       ("speed,stability,cot,cot", "objective 'cot' is named twice")])
def test_bad_objectives_are_one_line_before_a_run_directory_exists(command, bad, says, tmp_path):
    out = tmp_path / "run"
    args = [a.replace("{out}", str(out)) for a in command]
    r = run_dyret(*args, "--objectives", bad, *([] if "--connect" in args else ALONE), cwd=tmp_path, timeout_s=60)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert says in one_line(r.stderr)
    assert not out.exists()


@pytest.mark.slow
def test_a_resume_with_other_objectives_is_one_line_and_changes_nothing(tmp_path):
    run = tmp_path / "run"
    cfg = {"algorithm": AlgorithmConfig(population=4, generations=2, objectives="speed,stability,cot").to_dict(),
           "kind": "sim", "surface": "A"}
    RunStore.create(run, cfg, run_id="frozen").close()
    before = (run / "run.sqlite").stat().st_mtime_ns
    for given in ("speed,stability", "stability,speed"):
        r = run_dyret("optimize", "--resume", str(run), "--objectives", given, *ALONE, cwd=tmp_path, timeout_s=60)
        assert r.returncode == 2, (r.returncode, r.stderr)
        assert "the run's objectives are speed,stability,cot, --objectives says speed,stability" in one_line(r.stderr)
    assert (run / "run.sqlite").stat().st_mtime_ns == before


def _args(*argv: str):
    _, parser = subcommand_parser("evolve")
    return parser.parse_args(list(argv))


def test_a_resume_keeps_the_surfaces_config_and_refuses_another(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine.toml").write_text('[surfaces.wet]\nbase = "B"\nfriction = 0.5\n')
    (tmp_path / "other.toml").write_text('[surfaces.wet]\nbase = "A"\n')
    run = tmp_path / "run"
    store = open_store(_args("--out", str(run), "--run-id", "sc", "--surface", "wet", "--surfaces-config", "mine.toml",
                             "--objectives", "cot,speed,stability"))
    store.close()

    resumed = _args("--resume", str(run))  # no --surfaces-config, no --objectives: the run's own
    store = open_store(resumed)
    assert resumed.surfaces_config == os.path.abspath(tmp_path / "mine.toml")
    assert store.objectives_names == ("speed", "stability", "cot")
    store.close()
    store = open_store(_args("--resume", str(run), "--surfaces-config", str(tmp_path / "mine.toml")))  # the same one
    store.close()
    with pytest.raises(UserError, match=r"started with --surfaces-config .*mine.toml, not .*other.toml") as e:
        open_store(_args("--resume", str(run), "--surfaces-config", "other.toml"))
    assert "\n" not in str(e.value)

    plain = tmp_path / "plain"  # a run started without one refuses one on resume too
    open_store(_args("--out", str(plain), "--run-id", "pl")).close()
    with pytest.raises(UserError, match=r"started with --surfaces-config \(none\)"):
        open_store(_args("--resume", str(plain), "--surfaces-config", "mine.toml"))
