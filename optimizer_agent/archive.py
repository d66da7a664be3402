"""The terrain archive: every scored evaluation of many runs (robot or simulation), by surface.

One SQLite file of plain data (numbers, text, JSON; never a pickle): the individual's parameters,
its objectives, the surface, the agent kind, the terrain descriptor (common.terrain) and the energy
and cost of transport (common.energy; NULL where not measured) of each evaluation. An archive from
before the energy is read as it is (its entries' energy not measured) and gains the two columns
when it is next built into. `build` adds the runs found under the given directories and grows: an
evaluation already in the archive (same run id and evaluation id) is never added twice. Everything read back
is checked (the parameters against their ranges, the descriptor against its bounds, the
objectives against the fitness' range): a damaged or tampered archive is an ArchiveError that
names the row, and no code runs.
"""

from __future__ import annotations

import json
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import msgspec
import numpy as np

from common import bounds as b
from common import messages as m
from common import terrain
from common.errors import UserError
from common.keys import check_slug
from common.output_file import check_output
from common.fitness import OBJECTIVE_UPPER, SPEED_MAX_M_PER_MIN, STABILITY_CEILING, STABILITY_FLOOR, hypervolume_2d, \
    non_dominated
from common.parameters import ParameterError, validate_parameters
from common.status import SCORED_STATUSES

from . import sqlite_file
from .store import DB_NAME, RunStore, RunStoreError, SurfaceName

FORMAT = "dyret-archive"
FORMAT_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS runs (run_id TEXT PRIMARY KEY, path TEXT NOT NULL, added_at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS evaluations (
    run_id TEXT NOT NULL,
    eval_id TEXT NOT NULL,
    surface TEXT NOT NULL,
    agent_kind TEXT NOT NULL,
    status TEXT NOT NULL,
    speed_m_per_min REAL NOT NULL,
    stability REAL NOT NULL,
    parameters TEXT NOT NULL,
    terrain TEXT,
    energy_j REAL,
    cost_of_transport REAL,
    PRIMARY KEY (run_id, eval_id)
);
CREATE INDEX IF NOT EXISTS evaluations_surface ON evaluations (surface);
"""
ENERGY_COLUMNS = ("energy_j", "cost_of_transport")
# the archive from before the energy, as written and after the ALTER TABLE that building into it adds
_SCHEMA_BEFORE_ENERGY = _SCHEMA.replace("    energy_j REAL,\n    cost_of_transport REAL,\n", "")
_ADD_ENERGY = ("ALTER TABLE evaluations ADD COLUMN energy_j REAL;"
               "ALTER TABLE evaluations ADD COLUMN cost_of_transport REAL;")


class ArchiveError(UserError):
    """The archive cannot be read or written: the message names the file, the row and what to do."""


@dataclass(frozen=True)
class Entry:
    """One archived evaluation."""

    run_id: str
    eval_id: str
    surface: str
    agent_kind: str
    status: str
    speed_m_per_min: float
    stability: float
    parameters: dict
    terrain: m.TerrainDescriptor | None
    energy_j: float | None = None  # J; None: not measured (or archived before the energy)
    cost_of_transport: float | None = None


@dataclass(frozen=True)
class SurfaceSummary:
    surface: str
    count: int
    kinds: dict
    front: list  # Entry, non-dominated, speed descending
    hypervolume: float
    descriptor: m.TerrainDescriptor | None  # the median of the surface's descriptors


def spread(front: Sequence, n: int) -> list:
    """n members of a front (in its order) evenly spread along it, both ends included."""
    if n >= len(front):
        return list(front)
    idx = np.unique(np.round(np.linspace(0, len(front) - 1, n)).astype(int))
    return [front[i] for i in idx]


def find_runs(paths: Iterable[str | Path]) -> list[Path]:
    """The run directories at or under each path (a run, or an experiment of runs). ArchiveError
    for a path that does not exist or holds no run."""
    out: list[Path] = []
    for p in map(Path, paths):
        if not p.exists():
            raise ArchiveError(f"{p} does not exist; give run or experiment directories", 2)
        found = [p] if (p / DB_NAME).is_file() else sorted(q.parent for q in p.rglob(DB_NAME))
        if not found:
            raise ArchiveError(f"{p} holds no run ({DB_NAME} found neither there nor below)", 2)
        out += [q for q in found if q not in out]
    return out


class Archive(sqlite_file.SQLiteFile):
    """An open archive. `Archive.open(path)` to read, `Archive.open(path, create=True)` to build."""

    SCHEMAS = (_SCHEMA, _SCHEMA_BEFORE_ENERGY + _ADD_ENERGY, _SCHEMA_BEFORE_ENERGY)

    def __init__(self, path: Path, conn: sqlite3.Connection):
        self.path, self._conn = path, conn

    @classmethod
    def open(cls, path: str | Path, create: bool = False) -> "Archive":
        """Open an archive (create=True: the one `build` grows, made if new). The whole archive is
        checked first (its schema, then every row): ArchiveError naming what is wrong."""
        path = check_output(path) if create else Path(path)
        if not create and not path.is_file():
            raise ArchiveError(f"{path}: no archive there; build one with `dyret archive build RUN_DIR... --out {path}`", 2)
        try:
            conn = cls._connect_file(path, readonly=not create)
        except sqlite3.DatabaseError as e:
            raise ArchiveError(f"{path}: not a dyret archive, or damaged or tampered with ({e}); nothing was read "
                               "or changed; rebuild it with `dyret archive build`") from None
        try:
            meta = dict(conn.execute("SELECT key, value FROM meta").fetchall())
            if create and not meta and not conn.execute("SELECT 1 FROM evaluations LIMIT 1").fetchone():  # new
                meta = {"format": FORMAT, "format_version": str(FORMAT_VERSION)}
                conn.executemany("INSERT INTO meta VALUES (?, ?)", list(meta.items()))
            if meta.get("format") != FORMAT or meta.get("format_version") != str(FORMAT_VERSION):
                raise ArchiveError(f"{path}: not a dyret archive (format {meta.get('format')!r} version "
                                   f"{meta.get('format_version')!r}, expected {FORMAT!r} {FORMAT_VERSION}); "
                                   "rebuild it with `dyret archive build`")
            cols = {r[1] for r in conn.execute("PRAGMA table_info(evaluations)")}
            if create and "energy_j" not in cols:  # an archive from before the energy, built into
                conn.executescript(_ADD_ENERGY)
            archive = cls(path, conn)
            archive._check_runs()
            archive.entries()
        except BaseException:
            conn.close()
            raise
        return archive

    def _check_runs(self) -> None:
        for run_id, path, added_at in self._conn.execute("SELECT run_id, path, added_at FROM runs"):
            try:
                check_slug(run_id, "run_id")
                if not isinstance(path, str) or not (isinstance(added_at, float) and 0 <= added_at <= b.UNIX_TIME_MAX_S):
                    raise ValueError("the path is not text or added_at is no time")
            except (ValueError, TypeError) as e:
                raise ArchiveError(f"{self.path}: table runs, row {str(run_id)[:60]!r} is damaged or tampered with "
                                   f"({e}); rebuild the archive with `dyret archive build`") from None

    # -- building --
    def add(self, run_dir: Path, run_id: str, values: list) -> int:
        """Add one run's rows (_run_rows) that are not yet in the archive; how many were added."""
        c = self._conn
        c.execute("BEGIN")
        try:
            before = c.total_changes
            c.executemany("INSERT OR IGNORE INTO evaluations VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", values)
            added = c.total_changes - before
            c.execute("INSERT OR IGNORE INTO runs VALUES (?, ?, ?)", (run_id, str(run_dir), time.time()))
            c.execute("COMMIT")
        except BaseException:
            c.execute("ROLLBACK")
            raise
        return added

    # -- reading --
    def entries(self, surface: str | None = None) -> list[Entry]:
        q, a = "SELECT * FROM evaluations", ()
        if surface is not None:
            q, a = q + " WHERE surface=?", (surface,)
        try:
            rows = self._conn.execute(q + " ORDER BY run_id, eval_id", a).fetchall()
        except sqlite3.DatabaseError as e:
            raise ArchiveError(f"{self.path}: damaged archive ({e}); rebuild it with `dyret archive build`") from None
        return [self._entry(r) for r in rows]

    def _entry(self, r: Sequence) -> Entry:
        run_id, eval_id, surface, kind, st, speed, stab, params, ter = r[:9]
        energy, cot = tuple(r[9:11]) if len(r) >= 11 else (None, None)  # an archive from before the energy, read only
        where = f"{self.path}: table evaluations, row {str(eval_id)[:60]!r} of run {str(run_id)[:60]!r}"
        try:
            if not all(isinstance(v, str) for v in (run_id, eval_id, surface, kind, st, params)):
                raise ValueError("a text column holds something else (binary data?)")
            if st not in SCORED_STATUSES or kind not in ("robot", "sim", ""):
                raise ValueError(f"status {st!r} / agent kind {kind!r} unknown")
            check_slug(run_id, "run_id")
            check_slug(eval_id, "eval_id")
            msgspec.convert(surface, type=SurfaceName)
            speed, stab = float(speed), float(stab)
            if not (0.0 <= speed <= SPEED_MAX_M_PER_MIN and STABILITY_FLOOR <= stab <= STABILITY_CEILING):
                raise ValueError(f"objectives ({speed}, {stab}) outside their range")
            p = validate_parameters(json.loads(params))
            d = None
            if ter is not None:
                if not isinstance(ter, str):
                    raise ValueError("the terrain column holds something else (binary data?)")
                d = msgspec.json.decode(ter, type=m.TerrainDescriptor)
            energy = None if energy is None else msgspec.convert(energy, type=b.Joules)
            cot = None if cot is None else msgspec.convert(cot, type=b.CostOfTransport)
        except (ValueError, TypeError, ParameterError, msgspec.ValidationError, msgspec.DecodeError) as e:
            raise ArchiveError(f"{where} is damaged or tampered with ({e}); rebuild the archive with "
                               "`dyret archive build`") from None
        return Entry(run_id, eval_id, surface, kind, st, speed, stab, p, d, energy, cot)

    def surfaces(self) -> list[str]:
        return [r[0] for r in self._conn.execute("SELECT DISTINCT surface FROM evaluations ORDER BY surface")]

    def runs(self) -> int:
        return int(self._conn.execute("SELECT COUNT(*) FROM runs").fetchone()[0])

    def summary(self, surface: str) -> SurfaceSummary:
        es = self.entries(surface)
        pts = np.array([[e.speed_m_per_min, e.stability] for e in es]).reshape(-1, 2)
        front = [e for e, keep in zip(es, non_dominated(pts)) if keep] if len(es) else []
        front.sort(key=lambda e: -e.speed_m_per_min)
        kinds: dict = {}
        for e in es:
            kinds[e.agent_kind or "?"] = kinds.get(e.agent_kind or "?", 0) + 1
        hv = hypervolume_2d(pts, upper=OBJECTIVE_UPPER) if len(es) else 0.0
        return SurfaceSummary(surface, len(es), kinds, front, hv,
                              terrain.mean([e.terrain for e in es if e.terrain is not None]))

    def nearest(self, descriptor: m.TerrainDescriptor) -> list[tuple[str, float]]:
        """The archive's surfaces with a descriptor, nearest first: [(surface, distance)]."""
        out = []
        for s in self.surfaces():
            d = self.summary(s).descriptor
            if d is not None:
                out.append((s, terrain.distance(descriptor, d)))
        return sorted(out, key=lambda t: (t[1], t[0]))


def _run_rows(run_dir: Path) -> tuple[str, list]:
    """(run_id, the archive rows of its scored evaluations) of one run; ArchiveError if its store
    is missing, damaged or tampered with."""
    try:
        with RunStore.open(run_dir, readonly=True) as store:
            run_surface = store.config.get("surface")
            rows = store.evaluations(statuses=SCORED_STATUSES)
            params = {i["individual_id"]: i["parameters"] for i in store.individuals()}
            run_id = store.run_id
    except RunStoreError as e:
        raise ArchiveError(f"{run_dir}: {e}") from None
    values = []
    for e in rows:
        surface = e.get("surface") or run_surface
        if not surface:
            continue  # no surface known: nothing to file it under
        values.append((run_id, e["eval_id"], str(surface), e["agent_kind"] or "", e["status"],
                       float(e["speed_m_per_min"]), float(e["stability"]),
                       json.dumps(params[e["individual_id"]], sort_keys=True),
                       json.dumps(e["terrain"]) if e.get("terrain") else None,
                       e.get("energy_j"), e.get("cost_of_transport")))
    return run_id, values


def build(paths: Iterable[str | Path], out: str | Path) -> tuple[int, int]:
    """Add every run under paths to the archive out (created if new): (runs seen, evaluations added).
    Every run and the archive itself are read and checked before anything is added."""
    runs = find_runs(paths)
    check_output(out)
    batches = [(r, *_run_rows(r)) for r in runs]
    with Archive.open(out, create=True) as a:
        added = sum(a.add(*batch) for batch in batches)
    return len(runs), added


def describe_summary(s: SurfaceSummary, front_rows: int = 5) -> str:
    kinds = ", ".join(f"{k} {n}" for k, n in sorted(s.kinds.items()))
    lines = [f"surface {s.surface}: {s.count} evaluations ({kinds}), front of {len(s.front)}, "
             f"hypervolume {s.hypervolume:.3f}"]
    d = s.descriptor
    if d is not None:
        lines.append(f"  descriptor: sinkage {d.sinkage_mm:.1f} mm, bounce {d.bounce_mm:.2f} mm, speed ratio "
                     f"{d.speed_ratio:.2f}, tilt {d.tilt_deg:.2f} deg, acc bands "
                     + "/".join(f"{v:.2f}" for v in d.acc_bands) + " m/s^2, gyro bands "
                     + "/".join(f"{v:.3f}" for v in d.gyro_bands) + " rad/s")
    else:
        lines.append("  descriptor: none (runs from before the terrain descriptor)")
    for e in s.front[:front_rows]:
        lines.append(f"  front: {e.speed_m_per_min:7.2f} m/min  stability {e.stability:.3f}  ({e.run_id}/{e.eval_id})")
    if len(s.front) > front_rows:
        lines.append(f"  ... {len(s.front) - front_rows} more on the front")
    return "\n".join(lines)
