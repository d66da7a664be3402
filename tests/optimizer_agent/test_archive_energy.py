"""The archive keeps each evaluation's energy and cost of transport (NULL where not measured), and
an archive from before them is read as it is and migrated when it is next built into (real SQLite
files, a real run store)."""

from __future__ import annotations

import json
import sqlite3

import numpy as np
import pytest

from common.parameters import mid_parameters, to_genome
from optimizer_agent import archive as ar
from optimizer_agent.algorithm_config import AlgorithmConfig
from optimizer_agent.store import RunStore

MEASURED = (210.0, 4.2)  # (J, cost of transport) of the first walk; the second's were not measured


def _run(path, run_id="run-e"):
    """A run of two walks on A: one with its energy, one without."""
    cfg = {"algorithm": AlgorithmConfig(population=2, generations=1).to_dict(), "kind": "sim", "surface": "A"}
    genome = to_genome(mid_parameters())
    with RunStore.create(path, cfg, run_id=run_id) as s:
        s.start_generation(0, [genome, np.clip(genome + 0.1, 0, 1)])
        for e, energy in zip(s.pending(0), (MEASURED, (None, None))):
            s.record_result(e["eval_id"], status="ok", speed_m_per_min=6.0, stability=-0.2, duration_s=10.0,
                            distance_m=1.0, agent_id="sim-1", agent_kind="sim", surface="A",
                            energy_j=energy[0], cost_of_transport=energy[1])
    return path


def _old_archive(path):
    """An archive as dyret wrote it before the energy: its schema then, one evaluation."""
    conn = sqlite3.connect(path)
    conn.executescript(ar._SCHEMA_BEFORE_ENERGY)
    conn.executemany("INSERT INTO meta VALUES (?, ?)", [("format", ar.FORMAT), ("format_version", str(ar.FORMAT_VERSION))])
    conn.execute("INSERT INTO runs VALUES (?, ?, ?)", ("run-old", "/somewhere", 1.7e9))
    conn.execute("INSERT INTO evaluations VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                 ("run-old", "e-old-1", "B", "sim", "ok", 5.0, -0.3, json.dumps(mid_parameters()), None))
    conn.commit()
    conn.close()
    return path


def _columns(path) -> list[str]:
    conn = sqlite3.connect(path)
    try:
        return [r[1] for r in conn.execute("PRAGMA table_info(evaluations)")]
    finally:
        conn.close()


def test_the_archive_keeps_energy_and_cost_of_transport(tmp_path):
    out = tmp_path / "archive.sqlite"
    ar.build([_run(tmp_path / "r")], out)
    with ar.Archive.open(out) as a:
        got = sorted(((e.energy_j, e.cost_of_transport) for e in a.entries()), key=str)
    assert got == sorted([MEASURED, (None, None)], key=str)  # not measured stays None, never 0


def test_an_archive_from_before_the_energy_is_read_then_migrated(tmp_path):
    old = _old_archive(tmp_path / "old.sqlite")
    before = _columns(old)
    with ar.Archive.open(old) as a:  # read only: read as it is, nothing changed
        (e,) = a.entries()
        assert (e.run_id, e.energy_j, e.cost_of_transport) == ("run-old", None, None)
    assert _columns(old) == before and "energy_j" not in before

    run = _run(tmp_path / "r")
    ar.build([run], old)  # built into: the columns are added, the old row kept
    assert _columns(old)[-2:] == list(ar.ENERGY_COLUMNS)
    with ar.Archive.open(old) as a:
        by_id = {(e.run_id, e.eval_id): (e.energy_j, e.cost_of_transport) for e in a.entries()}
    assert by_id[("run-old", "e-old-1")] == (None, None)
    assert sorted((v for k, v in by_id.items() if k[0] == "run-e"), key=str) == sorted([MEASURED, (None, None)], key=str)
    ar.build([run], old)  # and it opens for building again as a current archive
    with ar.Archive.open(old) as a:
        assert len(a.entries()) == 3


@pytest.mark.parametrize("column, value", [("energy_j", -1.0), ("cost_of_transport", float("inf")),
                                           ("energy_j", "lots")])
def test_a_tampered_energy_is_refused_by_name(tmp_path, column, value):
    out = tmp_path / "archive.sqlite"
    ar.build([_run(tmp_path / "r")], out)
    conn = sqlite3.connect(out)
    conn.execute(f"UPDATE evaluations SET {column}=? WHERE energy_j IS NOT NULL", (value,))
    conn.commit()
    conn.close()
    with pytest.raises(ar.ArchiveError, match="table evaluations, row .* is damaged or tampered with"):
        ar.Archive.open(out)
