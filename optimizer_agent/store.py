"""The run store: one SQLite database per run, RUN_DIR/run.sqlite, in WAL mode (issue 4, R1, R6).

What it holds:
- `meta`: run_id, schema version, created_at, state (running | finished | aborted) and the run's
  frozen configuration (JSON; its "algorithm" key is an AlgorithmConfig dict);
- `individuals`: every asked individual (individual_id, generation, index in the asked order,
  genome as exact float64 bytes, parameters in physical units as JSON). The individuals of a
  generation ARE its asked population, stored before any of them is evaluated;
- `evaluations`: every evaluation attempt (eval_id unique, eval_index = order of planning across
  the run, status pending | ok | fallen | invalid | discarded | retried | aborted, fitness, agent,
  surface, timing, reason, surface parameters JSON, traces as MessagePack);
- `algorithm_state`: the Evolution's state as plain data (evolution_state.py: survivors, the RNG's
  numbers, ...; MessagePack, never a pickle) after each generation was told. A state row is
  untrusted on reading: a damaged, tampered or old (pickled) one is refused with RunStoreError.

Durability: every write is one explicit transaction (BEGIN IMMEDIATE ... COMMIT) with
synchronous=FULL by default, so when a method returns, its data survives a SIGKILL of the process
(and, with FULL, a power cut). An evaluation is therefore committed before the algorithm can use it.
SQLite's journal makes a half-done write invisible: a killed writer leaves the store as it was
after the last commit.

Invariants the database itself enforces: eval_id and eval_index are unique; at most one counting
result (ok, fallen, invalid) per individual, so an individual can never be scored twice; a final
status is never overwritten. A finished run is read-only: it is never overwritten by accident.
"""

from __future__ import annotations

import json
import math
import os
import re
import secrets
import sqlite3
import time
import zlib
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any, Iterable, Literal, Mapping, Sequence

import msgspec
import numpy as np
from msgspec import Meta, Struct

from common import bounds as b
from common import messages as m
from common import objectives as obj
from common.fitness import SPEED_MAX_M_PER_MIN, STABILITY_CEILING
from common.errors import UserError
from common.keys import SURFACE_NAME_PATTERN
from common.parameters import N_PARAMETERS, ParameterError, to_parameters, validate_parameters
from common.status import (
    ABORTED,
    DISCARDED,
    EVAL_STATUSES,
    RECORD_STATUSES,
    RETRIED,
    RUN_ABORTED,
    RUN_FINISHED,
    RUN_RUNNING,
    SCORED_STATUSES,
)

from . import sqlite_file
from .algorithm_config import ALGORITHMS, AlgorithmConfig
from .evolution_state import MAX_STATE_BYTES, PickledStateError, StateError, decode_state
from .hypervolume import front_mask, hypervolume
from .traces import expand as expand_traces

SCHEMA_VERSION = 1
DB_NAME = "run.sqlite"
FINAL_STATUSES = RECORD_STATUSES
COUNTING_STATUSES = SCORED_STATUSES  # results the algorithm uses
STATUSES = ("pending",) + FINAL_STATUSES
SUPERSEDED_STATUSES = (RETRIED, DISCARDED, ABORTED)  # final verdicts a retry or discard cannot change
RUN_STATES = (RUN_RUNNING, RUN_FINISHED, RUN_ABORTED)
_SQL_COUNTING = ", ".join(f"'{s}'" for s in COUNTING_STATUSES)  # for `status IN (...)`
_SLUG = re.compile(r"^[a-z0-9][a-z0-9_-]{0,49}$")

_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS individuals (
    individual_id TEXT PRIMARY KEY,
    generation INTEGER NOT NULL,
    idx INTEGER NOT NULL,
    genome BLOB NOT NULL,
    parameters TEXT NOT NULL,
    UNIQUE (generation, idx)
);
CREATE TABLE IF NOT EXISTS evaluations (
    eval_id TEXT PRIMARY KEY,
    eval_index INTEGER NOT NULL UNIQUE,
    individual_id TEXT NOT NULL REFERENCES individuals(individual_id),
    generation INTEGER NOT NULL,
    status TEXT NOT NULL CHECK (status IN ({", ".join(repr(s) for s in STATUSES)})),
    agent_id TEXT NOT NULL DEFAULT '',
    agent_kind TEXT NOT NULL DEFAULT '',
    surface TEXT,
    speed_m_per_min REAL,
    stability REAL,
    duration_s REAL,
    distance_m REAL,
    reason TEXT NOT NULL DEFAULT '',
    started_at REAL,
    compute_s REAL,
    surface_parameters TEXT,
    terrain TEXT,
    energy_j REAL,
    cost_of_transport REAL,
    traces BLOB,
    planned_at REAL NOT NULL,
    result_seq INTEGER UNIQUE,
    replaces TEXT
);
CREATE INDEX IF NOT EXISTS evaluations_generation ON evaluations (generation, status);
CREATE UNIQUE INDEX IF NOT EXISTS one_result_per_individual ON evaluations (individual_id)
    WHERE status IN ({_SQL_COUNTING});
CREATE TABLE IF NOT EXISTS algorithm_state (
    generation INTEGER PRIMARY KEY,
    state BLOB NOT NULL,
    saved_at REAL NOT NULL
);
"""
# The schemas a run store may have: the current one, and those of stores from before the terrain
# descriptor and from before the energy (as written, and after the ALTER TABLEs that an opening for
# writing adds: the terrain first, then the energy)
_SCHEMA_BEFORE_ENERGY = _SCHEMA.replace("    energy_j REAL,\n    cost_of_transport REAL,\n", "")
_SCHEMA_BEFORE_TERRAIN = _SCHEMA_BEFORE_ENERGY.replace("    terrain TEXT,\n", "")
_ADD_TERRAIN = "ALTER TABLE evaluations ADD COLUMN terrain TEXT;"
_ADD_ENERGY = ("ALTER TABLE evaluations ADD COLUMN energy_j REAL;"
               "ALTER TABLE evaluations ADD COLUMN cost_of_transport REAL;")
SCHEMAS = (_SCHEMA,) + tuple(old + energy for old in (_SCHEMA_BEFORE_ENERGY, _SCHEMA_BEFORE_TERRAIN,
                                                      _SCHEMA_BEFORE_TERRAIN + _ADD_TERRAIN)
                             for energy in ("", _ADD_ENERGY))

NonNegative = Annotated[int, Meta(ge=0)]
SurfaceName = Annotated[str, Meta(pattern=SURFACE_NAME_PATTERN)]
GENOME_BYTES = N_PARAMETERS * 8  # float64


# --- what a stored row may hold: read back as the bus reads messages (common.messages' types) ---
class _ConfigRow(Struct):
    """The keys of a run's frozen configuration that the code reads (others are kept as they are)."""

    algorithm: dict = {}
    kind: m.AgentKind = "sim"
    surface: SurfaceName | None = None
    distance_m: b.EvalDistanceM | None = None
    duration_s: b.EvalDurationS | None = None
    traces: m.TracesMode | None = None
    seed_from: dict | None = None
    adapt: dict | None = None
    adapt_archive: str | None = None
    surfaces_config: str | None = None


class _MetaRows(Struct):
    schema_version: str
    run_id: m.Slug
    config: str
    created_at: str
    state: Literal[RUN_STATES]  # type: ignore[valid-type]
    finished_at: str | None = None


class _IndividualRow(Struct, forbid_unknown_fields=True):
    individual_id: m.Slug
    generation: NonNegative
    idx: NonNegative
    genome: Annotated[bytes, Meta(min_length=GENOME_BYTES, max_length=GENOME_BYTES)]
    parameters: str


class _EvaluationRow(Struct, forbid_unknown_fields=True):
    eval_id: m.Slug
    eval_index: NonNegative
    individual_id: m.Slug
    generation: NonNegative
    status: Literal[STATUSES]  # type: ignore[valid-type]
    agent_id: m.SlugOrEmpty
    agent_kind: Literal["robot", "sim", ""]
    surface: SurfaceName | None
    speed_m_per_min: b.SpeedMPerMin | None
    stability: b.Stability | None
    duration_s: b.Seconds | None
    distance_m: b.Metres | None
    reason: str
    started_at: b.UnixSeconds | None
    compute_s: b.Seconds | None
    surface_parameters: str | None
    planned_at: b.UnixSeconds
    result_seq: NonNegative | None
    replaces: m.Slug | None
    traces_type: Literal["blob", "null"]
    terrain: str | None = None
    energy_j: b.Joules | None = None
    cost_of_transport: b.CostOfTransport | None = None


class _StateRow(Struct, forbid_unknown_fields=True):
    generation: NonNegative
    state_type: Literal["blob"]
    saved_at: b.UnixSeconds


def _check_config(config: _ConfigRow) -> None:
    """The run's algorithm settings within AlgorithmConfig's bounds (ValueError otherwise); an
    adaptation run's batches have the same bounds, its own settings are checked by optimizer_agent.adapt."""
    algorithm = dict(config.algorithm)
    if algorithm.get("algorithm") == "adapt":
        algorithm["algorithm"] = ALGORITHMS[0]
        if algorithm.get("population") == 1 and type(algorithm["population"]) is int:
            algorithm["population"] = 2  # an adaptation's batch may be one walk (dyret adapt --batch 1)
    AlgorithmConfig.from_dict(algorithm)


def _shown(value: Any) -> str:
    """A stored value in a message: one line, and short whatever the file holds."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _problem(e: Exception) -> tuple[str, str]:
    """(field, what is wrong) of a msgspec error, whose message ends with ` - at `$.field``."""
    text = str(e)
    head, sep, where = text.rpartition(" - at `$.")
    return (where.rstrip("`").split(".")[0].split("[")[0], head) if sep else ("", text)


def synchronous_for(kind: str) -> str:
    """SQLite durability: every commit reaches the disk (FULL) on the robot, where one evaluation
    costs minutes; on simulation runs commits survive any process crash but a power cut may lose
    the last few, which are recomputed deterministically on resume (NORMAL, WAL)."""
    return "FULL" if kind == "robot" else "NORMAL"


class RunStoreError(RuntimeError):
    """A run store is missing, damaged, or used against its rules; the message says which."""


def _check_fitness(eval_id: str, speed: float, stability: float, *others: float) -> None:
    """Defence in depth behind the message bounds: a result the run's arithmetic cannot use
    (non-finite, or faster or steadier than physically possible) is never stored."""
    values = (speed, stability, *others)
    if not all(math.isfinite(float(v)) for v in values):
        raise RunStoreError(f"result of {eval_id} not stored: non-finite numbers {values}")
    if not 0.0 <= speed <= SPEED_MAX_M_PER_MIN or stability > STABILITY_CEILING:
        raise RunStoreError(f"result of {eval_id} not stored: speed {speed} m/min (0..{SPEED_MAX_M_PER_MIN}) "
                            f"or stability {stability} (at most {STABILITY_CEILING}) out of range")


class StoreDamagedError(RunStoreError, UserError):
    """The file is not a store dyret wrote, or a value in it was changed: one line naming the table,
    row and field. Nothing was read into the run and nothing was changed."""

    def __init__(self, message: str):
        RunStoreError.__init__(self, message)
        self.exit_code = 1


class RunExistsError(RunStoreError):
    """The directory already holds a run (resume it, or choose another directory)."""


class RunFinishedError(RunStoreError):
    """A write to a finished (or aborted) run: finished runs are never changed."""


def new_run_id() -> str:
    """A fresh run id (a bus slug): run-YYYYmmdd-HHMMSS-xxxx."""
    return time.strftime("run-%Y%m%d-%H%M%S-", time.gmtime()) + secrets.token_hex(2)


def individual_id_for(generation: int, index: int) -> str:
    """The id of the index-th asked individual of a generation, e.g. g003-i05 (a bus slug)."""
    return f"g{generation:03d}-i{index:02d}"


# --- traces codec ----------------------------------------------------------------------------
def _enc_hook(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot store {type(obj).__name__} in traces")


ZLIB_HEADER = 0x78  # traces written by earlier versions were zlib-compressed; MessagePack never starts so


def encode_traces(traces: Any, foot_paths: Any = None) -> bytes | None:
    """MessagePack(traces), with the foot paths (common.messages.FootPaths or its plain data) under
    "foot_paths" when given; traces may be a msgspec Struct (common.messages.Traces), a dict of
    lists or numpy arrays, or None. Not compressed: float samples shrink by under 20% with zlib,
    which cost about 3 ms per evaluation on the optimizer's critical path."""

    if foot_paths is not None:
        # bytes stay bytes (reduced traces hold float32 blocks), not base64 text
        traces = dict(msgspec.to_builtins(traces, enc_hook=_enc_hook, builtin_types=(bytes, bytearray))
                      if traces is not None else {}, foot_paths=foot_paths)
    if traces is None:
        return None
    return msgspec.msgpack.encode(traces, enc_hook=_enc_hook)


def decode_traces(blob: bytes | None) -> Any:
    """The traces as plain data (dicts and lists), or None; reads compressed and reduced ones too
    (optimizer_agent.traces)."""
    if blob is None:
        return None

    if blob[0] == ZLIB_HEADER:
        blob = zlib.decompress(blob)
    return expand_traces(msgspec.msgpack.decode(blob))


# --- the store -------------------------------------------------------------------------------
class RunStore(sqlite_file.SQLiteFile):
    """A run's SQLite store. Create with `create`, reopen with `open`, or `open_or_create`."""

    SCHEMAS = SCHEMAS

    def __init__(self, run_dir: Path, conn: sqlite3.Connection, readonly: bool):
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / DB_NAME
        self._conn = conn
        self.readonly = readonly
        try:
            self._validate()
        except BaseException:
            conn.close()
            raise
        self.asked_mismatch = False  # set by restore_evolution
        cols = {r[1] for r in conn.execute("PRAGMA table_info(evaluations)")}
        if not readonly and not {"terrain", "energy_j"} <= cols:
            if "terrain" not in cols:  # a store from before the terrain descriptor
                conn.executescript(_ADD_TERRAIN)
            if "energy_j" not in cols:  # ... and from before the energy
                conn.executescript(_ADD_ENERGY)
            self.__dict__.pop("_cols", None)  # the columns read while validating are not all there are

    # -- reading a store from elsewhere: every row is checked once, on opening --
    def _damaged(self, table: str, row: Any, field: str, problem: Any) -> StoreDamagedError:
        where = f"table {table}, row {_shown(row)}" + (f", field {field}" if field else "")
        return StoreDamagedError(f"{self.path}: damaged or tampered with ({where}: {problem}); "
                                 "nothing was read or changed")

    def _row(self, table: str, key: str, r: sqlite3.Row, type_: type):
        try:
            return msgspec.convert(dict(r), type=type_)
        except msgspec.ValidationError as e:
            raise self._damaged(table, r[key], *_problem(e)) from None

    def _validate(self) -> None:
        """Refuse a store whose rows a run, an export or a report cannot trust (StoreDamagedError
        naming the table, row and field): the same types and bounds as the bus' messages."""
        c = self._conn
        meta = dict(c.execute("SELECT key, value FROM meta").fetchall())
        if meta.get("schema_version") != str(SCHEMA_VERSION):
            raise self._damaged("meta", "schema_version", "value", f"schema version {meta.get('schema_version')!r}, "
                                f"this dyret reads {SCHEMA_VERSION}")
        try:
            rows = msgspec.convert(meta, type=_MetaRows)
        except msgspec.ValidationError as e:
            raise self._damaged("meta", _problem(e)[0], "value", _problem(e)[1]) from None
        try:
            self.created_at = float(rows.created_at)
            if not 0.0 <= self.created_at <= b.UNIX_TIME_MAX_S:
                raise ValueError(f"{self.created_at} is no time")
        except ValueError as e:
            raise self._damaged("meta", "created_at", "value", e) from None
        try:
            self.config: dict = json.loads(rows.config)
            _check_config(msgspec.convert(self.config, type=_ConfigRow))
        except msgspec.ValidationError as e:
            raise self._damaged("meta", "config", _problem(e)[0] or "value", _problem(e)[1]) from None
        except (ValueError, TypeError, RecursionError) as e:  # json.JSONDecodeError is a ValueError
            raise self._damaged("meta", "config", "value", e) from None
        self.run_id: str = rows.run_id
        ids = set()
        for r in c.execute("SELECT * FROM individuals"):
            ind = self._row("individuals", "individual_id", r, _IndividualRow)
            genome = np.frombuffer(ind.genome, dtype=np.float64)
            if not (np.all(np.isfinite(genome)) and np.all((genome >= 0.0) & (genome <= 1.0))):
                raise self._damaged("individuals", ind.individual_id, "genome", "genes not finite numbers in [0, 1]")
            try:
                validate_parameters(msgspec.json.decode(ind.parameters, type=m.ParameterDict))
            except (msgspec.DecodeError, msgspec.ValidationError, ParameterError) as e:
                raise self._damaged("individuals", ind.individual_id, "parameters", e) from None
            ids.add(ind.individual_id)
        cols = ", ".join(self._columns_without_traces().split(", "))
        for r in c.execute(f"SELECT {cols}, typeof(traces) AS traces_type FROM evaluations"):
            e = self._row("evaluations", "eval_id", r, _EvaluationRow)
            if e.individual_id not in ids:
                raise self._damaged("evaluations", e.eval_id, "individual_id", f"no individual {e.individual_id!r}")
            if e.status in COUNTING_STATUSES and (e.speed_m_per_min is None or e.stability is None):
                raise self._damaged("evaluations", e.eval_id, "speed_m_per_min", f"a {e.status} result without its "
                                    "speed and stability")
            for field, text, type_ in (("surface_parameters", e.surface_parameters, dict[str, m.Scalar]),
                                       ("terrain", e.terrain, m.TerrainDescriptor)):
                try:
                    if text is not None:
                        msgspec.json.decode(text, type=type_)
                except (msgspec.DecodeError, msgspec.ValidationError) as x:
                    raise self._damaged("evaluations", e.eval_id, field, x) from None
        for r in c.execute("SELECT generation, typeof(state) AS state_type, saved_at FROM algorithm_state"):
            self._row("algorithm_state", "generation", r, _StateRow)

    # -- opening --
    @classmethod
    def _connect(cls, path: Path, readonly: bool, synchronous: str) -> sqlite3.Connection:
        if synchronous not in ("FULL", "NORMAL", "EXTRA"):
            raise ValueError(f"synchronous must be FULL, NORMAL or EXTRA, got {synchronous!r}")
        conn = cls._connect_file(path, readonly)
        if not readonly:
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute(f"PRAGMA synchronous={synchronous}")
        conn.execute("PRAGMA foreign_keys=ON")
        conn.row_factory = sqlite3.Row
        return conn

    @classmethod
    def create(cls, run_dir, config: Mapping[str, Any], run_id: str | None = None,
               synchronous: str = "FULL") -> "RunStore":
        """Create a new run in run_dir (made if needed). Refuses a directory that holds a run.

        config: the run's frozen configuration (JSON-serialisable); put the AlgorithmConfig dict
        under "algorithm". run_id: a slug (lowercase letters, digits, - and _; <= 50 chars).
        """
        run_dir = Path(run_dir)
        path = run_dir / DB_NAME
        if path.exists():
            raise RunExistsError(
                f"{run_dir} already holds a run ({DB_NAME}); resume it, or choose another directory"
            )
        run_id = run_id or new_run_id()
        if not _SLUG.match(run_id):
            raise ValueError(f"run_id {run_id!r} must be lowercase letters, digits, - or _ (<= 50 chars)")
        config_json = json.dumps(dict(config), sort_keys=True)
        run_dir.mkdir(parents=True, exist_ok=True)
        # Build the database under a temporary name and rename it into place: a run.sqlite that
        # exists is always a complete store, and two creators cannot both win (link fails).
        tmp = run_dir / f".{DB_NAME}.{os.getpid()}.{secrets.token_hex(4)}"
        conn = cls._connect_file(tmp, readonly=False)
        try:
            conn.execute("BEGIN")
            conn.executemany(
                "INSERT INTO meta (key, value) VALUES (?, ?)",
                [
                    ("schema_version", str(SCHEMA_VERSION)),
                    ("run_id", run_id),
                    ("config", config_json),
                    ("created_at", repr(time.time())),
                    ("state", "running"),
                ],
            )
            conn.execute("COMMIT")
        finally:
            conn.close()
        try:
            os.link(tmp, path)  # atomic, and fails if path exists
        except FileExistsError:
            raise RunExistsError(f"{run_dir} already holds a run ({DB_NAME})") from None
        finally:
            os.unlink(tmp)
        _fsync_dir(run_dir)
        return cls(run_dir, cls._connect(path, False, synchronous), readonly=False)

    @classmethod
    def open(cls, run_dir, readonly: bool = False, synchronous: str = "FULL") -> "RunStore":
        """Open an existing run (to resume it, or readonly=True to analyse it)."""
        run_dir = Path(run_dir)
        path = run_dir / DB_NAME
        if not path.exists():
            raise RunStoreError(f"{run_dir} holds no run ({DB_NAME} not found)")
        try:
            conn = cls._connect(path, readonly, synchronous)
            return cls(run_dir, conn, readonly)
        except sqlite_file.SchemaError as e:
            raise StoreDamagedError(f"{path}: damaged or tampered with ({e}); nothing was read or changed") from None
        except sqlite3.DatabaseError as e:
            raise RunStoreError(f"{path}: not a readable run store ({e})") from None

    @classmethod
    def open_or_create(cls, run_dir, config: Mapping[str, Any], resume: bool,
                       run_id: str | None = None, synchronous: str = "FULL") -> "RunStore":
        """`--resume` opens the existing run (its frozen config wins; a finished run opens but
        refuses writes); otherwise create a new run and refuse a directory that holds one."""
        if resume:
            return cls.open(run_dir, synchronous=synchronous)
        return cls.create(run_dir, config, run_id=run_id, synchronous=synchronous)

    # -- transactions --
    @contextmanager
    def _tx(self):
        """One durable write: BEGIN IMMEDIATE (takes the write lock up front) ... COMMIT."""
        if self.readonly:
            raise RunStoreError(f"{self.path} is open read-only")
        c = self._conn
        c.execute("BEGIN IMMEDIATE")
        try:
            state = c.execute("SELECT value FROM meta WHERE key='state'").fetchone()[0]
            if state != "running":
                raise RunFinishedError(f"run {self.run_id} is {state}; a {state} run is never changed")
            yield c
        except BaseException:
            c.execute("ROLLBACK")
            raise
        else:
            c.execute("COMMIT")

    # -- run state --
    @property
    def state(self) -> str:
        return self._conn.execute("SELECT value FROM meta WHERE key='state'").fetchone()[0]

    @property
    def finished(self) -> bool:
        return self.state != "running"

    def mark_finished(self, state: str = "finished") -> None:
        """End the run (finished or aborted); from then on the store refuses writes."""
        if state not in (RUN_FINISHED, RUN_ABORTED):
            raise ValueError(f"state must be {RUN_FINISHED} or {RUN_ABORTED}, got {state!r}")
        with self._tx() as c:
            c.execute("UPDATE meta SET value=? WHERE key='state'", (state,))
            c.execute("INSERT OR REPLACE INTO meta (key, value) VALUES ('finished_at', ?)", (repr(time.time()),))

    # -- individuals: the asked population --
    def start_generation(self, generation: int, genomes: Sequence[Sequence[float]],
                         order: Sequence[int] | None = None) -> list[str]:
        """Store a generation's asked genomes (in asked order) and plan one evaluation each, in
        `order` (indices into genomes; default asked order), in ONE transaction. Returns the
        eval_ids in evaluation order. Idempotent for the same genomes (resume): plans nothing and
        returns the generation's existing eval_ids (every attempt, eval_index order; use
        pending(generation) for what is left to run); different genomes are an error."""
        X = np.asarray(genomes, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != N_PARAMETERS:
            raise ValueError(f"genomes must be (n, {N_PARAMETERS}), got {X.shape}")
        order = list(range(len(X))) if order is None else [int(i) for i in order]
        if sorted(order) != list(range(len(X))):
            raise ValueError(f"order must be a permutation of 0..{len(X) - 1}, got {order}")
        stored = self.asked(generation)
        if stored:
            if len(stored) != len(X) or any(s.tobytes() != x.tobytes() for (_, s), x in zip(stored, X)):
                raise RunStoreError(f"generation {generation} is stored with different genomes")
            return [e["eval_id"] for e in self.evaluations(generation=generation)]
        now = time.time()
        with self._tx() as c:
            ids = []
            for i, x in enumerate(X):
                iid = individual_id_for(generation, i)
                c.execute(
                    "INSERT INTO individuals (individual_id, generation, idx, genome, parameters) "
                    "VALUES (?, ?, ?, ?, ?)",
                    (iid, generation, i, x.tobytes(), json.dumps(to_parameters(x))),
                )
                ids.append(iid)
            return [self._plan(c, generation, ids[i], now) for i in order]

    def asked(self, generation: int) -> list[tuple[str, np.ndarray]]:
        """[(individual_id, genome)] of a generation in asked order (empty if not stored)."""
        rows = self._conn.execute(
            "SELECT individual_id, genome FROM individuals WHERE generation=? ORDER BY idx", (generation,)
        ).fetchall()
        return [(r[0], np.frombuffer(r[1], dtype=np.float64).copy()) for r in rows]

    def individual(self, individual_id: str) -> dict:
        r = self._conn.execute("SELECT * FROM individuals WHERE individual_id=?", (individual_id,)).fetchone()
        if r is None:
            raise KeyError(f"no individual {individual_id!r} in run {self.run_id}")
        return _individual_row(r)

    def individuals(self, generation: int | None = None) -> list[dict]:
        q, a = "SELECT * FROM individuals", ()
        if generation is not None:
            q, a = q + " WHERE generation=?", (generation,)
        return [_individual_row(r) for r in self._conn.execute(q + " ORDER BY generation, idx", a)]

    @property
    def last_generation(self) -> int | None:
        """The highest generation with a stored asked population, or None."""
        return self._conn.execute("SELECT MAX(generation) FROM individuals").fetchone()[0]

    # -- evaluations --
    def _plan(self, c: sqlite3.Connection, generation: int, individual_id: str, now: float,
              replaces: str | None = None) -> str:
        index = c.execute("SELECT COALESCE(MAX(eval_index) + 1, 0) FROM evaluations").fetchone()[0]
        eval_id = f"{self.run_id}-e{index:05d}"
        c.execute(
            "INSERT INTO evaluations (eval_id, eval_index, individual_id, generation, status, planned_at, replaces) "
            "VALUES (?, ?, ?, ?, 'pending', ?, ?)",
            (eval_id, index, individual_id, generation, now, replaces),
        )
        return eval_id

    def plan_evaluation(self, individual_id: str) -> str:
        """Plan one more evaluation (status pending) of a stored individual; returns its eval_id."""
        ind = self.individual(individual_id)
        with self._tx() as c:
            return self._plan(c, ind["generation"], individual_id, time.time())

    def assign(self, eval_id: str, agent_id: str, agent_kind: str, surface: str | None = None,
               started_at: float | None = None) -> None:
        """Note which agent a pending evaluation was submitted to (it stays pending)."""
        with self._tx() as c:
            n = c.execute(
                "UPDATE evaluations SET agent_id=?, agent_kind=?, surface=?, started_at=? "
                "WHERE eval_id=? AND status='pending'",
                (agent_id, agent_kind, surface, started_at, eval_id),
            ).rowcount
            if n != 1:
                raise RunStoreError(f"evaluation {eval_id} is not pending")

    def record_result(
        self,
        eval_id: str,
        *,
        status: str,
        speed_m_per_min: float,
        stability: float,
        duration_s: float = 0.0,
        distance_m: float = 0.0,
        reason: str = "",
        agent_id: str = "",
        agent_kind: str = "",
        surface: str | None = None,
        started_at: float | None = None,
        compute_s: float = 0.0,
        surface_parameters: Mapping[str, Any] | None = None,
        traces: Any = None,
        foot_paths: Any = None,
        terrain: Any = None,
        energy_j: float | None = None,
        cost_of_transport: float | None = None,
    ) -> int:
        """Commit the result of a pending evaluation (durable when this returns); foot_paths are
        kept with the traces (traces(eval_id)["foot_paths"]).

        status: ok | fallen | invalid | aborted (the agent's verdict). speed in m/min, durations
        in s, distance in m, started_at in Unix seconds. Returns the result's sequence number
        (1, 2, ... in the order results were committed). Raises RunStoreError if the evaluation
        is unknown or already final (a result is never recorded twice), or if its individual
        already has a counting result. terrain: the result's common.terrain descriptor, or None;
        energy_j (J) and cost_of_transport: common.energy's, or None (not measured).
        """
        if status not in EVAL_STATUSES:
            raise ValueError(f"result status must be {', '.join(EVAL_STATUSES[:-1])} or {EVAL_STATUSES[-1]}, "
                             f"got {status!r}")
        _check_fitness(eval_id, speed_m_per_min, stability, duration_s, distance_m, compute_s)
        blob = encode_traces(traces, foot_paths)  # outside the transaction
        sp = json.dumps(dict(surface_parameters)) if surface_parameters else None
        tj = msgspec.json.encode(terrain).decode() if terrain is not None else None
        with self._tx() as c:
            row = c.execute("SELECT status FROM evaluations WHERE eval_id=?", (eval_id,)).fetchone()
            if row is None:
                raise RunStoreError(f"no evaluation {eval_id} in run {self.run_id}")
            if row[0] != "pending":
                raise RunStoreError(f"evaluation {eval_id} is already {row[0]}; a result is recorded once")
            seq = c.execute("SELECT COALESCE(MAX(result_seq) + 1, 1) FROM evaluations").fetchone()[0]
            try:
                c.execute(
                    "UPDATE evaluations SET status=?, speed_m_per_min=?, stability=?, duration_s=?, "
                    "distance_m=?, reason=?, agent_id=COALESCE(NULLIF(?, ''), agent_id), "
                    "agent_kind=COALESCE(NULLIF(?, ''), agent_kind), surface=COALESCE(?, surface), "
                    "started_at=COALESCE(?, started_at), compute_s=?, surface_parameters=?, terrain=?, energy_j=?, "
                    "cost_of_transport=?, traces=?, result_seq=? WHERE eval_id=?",
                    (status, float(speed_m_per_min), float(stability), float(duration_s), float(distance_m),
                     reason, agent_id, agent_kind, surface, started_at, float(compute_s), sp, tj,
                     _optional_float(energy_j), _optional_float(cost_of_transport), blob, seq, eval_id),
                )
            except sqlite3.IntegrityError:
                raise RunStoreError(f"the individual of {eval_id} already has a result") from None
            return int(seq)

    def _supersede(self, eval_id: str, status: str, reason: str, replan: bool) -> str | None:
        with self._tx() as c:
            row = c.execute("SELECT status, individual_id, generation FROM evaluations WHERE eval_id=?",
                            (eval_id,)).fetchone()
            if row is None:
                raise RunStoreError(f"no evaluation {eval_id} in run {self.run_id}")
            if row[0] in SUPERSEDED_STATUSES:
                raise RunStoreError(f"evaluation {eval_id} is already {row[0]}")
            c.execute("UPDATE evaluations SET status=?, reason=? WHERE eval_id=?",
                      (status, reason or row[0], eval_id))
            if replan:
                return self._plan(c, row[2], row[1], time.time(), replaces=eval_id)
            return None

    def mark_retried(self, eval_id: str, reason: str = "", replan: bool = True) -> str | None:
        """Operator `retry`: this attempt no longer counts; plan a new one of the same individual
        (returned eval_id) in the same transaction. The attempt's measured values are kept."""
        return self._supersede(eval_id, RETRIED, reason or "operator retry", replan)

    def mark_discarded(self, eval_id: str, reason: str = "", replan: bool = True) -> str | None:
        """Operator `discard`: drop this attempt without penalising the individual; by default a
        new attempt is planned, because the algorithm needs a result for every individual."""
        return self._supersede(eval_id, DISCARDED, reason or "operator discard", replan)

    def abort_pending(self, reason: str = "run aborted") -> int:
        """Mark every pending evaluation aborted (run `abort`); returns how many."""
        with self._tx() as c:
            return c.execute("UPDATE evaluations SET status=?, reason=? WHERE status='pending'",
                             (ABORTED, reason)).rowcount

    def evaluation(self, eval_id: str, with_traces: bool = False) -> dict:
        cols = "*" if with_traces else f"{self._columns_without_traces()}, traces IS NOT NULL AS has_traces"
        r = self._conn.execute(f"SELECT {cols} FROM evaluations WHERE eval_id=?", (eval_id,)).fetchone()
        if r is None:
            raise KeyError(f"no evaluation {eval_id!r} in run {self.run_id}")
        return _evaluation_row(r, with_traces)

    def evaluations(self, generation: int | None = None, statuses: Iterable[str] | None = None,
                    with_traces: bool = False) -> list[dict]:
        """Evaluation attempts in eval_index order, optionally of one generation / some statuses."""
        # Without traces, leave the blobs (about 100 kB each) on disk: reading them made every
        # call cost milliseconds per evaluation.
        cols = "*" if with_traces else f"{self._columns_without_traces()}, traces IS NOT NULL AS has_traces"
        q, a = f"SELECT {cols} FROM evaluations WHERE 1=1", []
        if generation is not None:
            q += " AND generation=?"
            a.append(generation)
        if statuses is not None:
            st = list(statuses)
            q += f" AND status IN ({','.join('?' * len(st))})"
            a += st
        return [_evaluation_row(r, with_traces) for r in self._conn.execute(q + " ORDER BY eval_index", a)]

    def _columns_without_traces(self) -> str:
        if not hasattr(self, "_cols"):
            names = [r[1] for r in self._conn.execute("PRAGMA table_info(evaluations)")]
            self._cols = ", ".join(n for n in names if n != "traces")
        return self._cols

    def pending(self, generation: int | None = None) -> list[dict]:
        """Planned evaluations without a result yet (to dispatch, or re-dispatch after a resume)."""
        return self.evaluations(generation, statuses=("pending",))

    def missing(self, generation: int) -> list[str]:
        """individual_ids of a generation (asked order) that have no counting result yet."""
        rows = self._conn.execute(
            "SELECT i.individual_id FROM individuals i WHERE i.generation=? AND NOT EXISTS "
            "(SELECT 1 FROM evaluations e WHERE e.individual_id=i.individual_id "
            f" AND e.status IN ({_SQL_COUNTING})) ORDER BY i.idx",
            (generation,),
        ).fetchall()
        return [r[0] for r in rows]

    def _objective_columns(self) -> str:
        """What common.objectives reads of an evaluation row: the status and the run's objectives'
        fields (only those: a store from before the energy has no cost column)."""
        cols = ["status"] + [o.field for o in obj.of(self.objectives_names)]
        return ", ".join(f"e.{c} AS {c}" for c in cols)

    @property
    def objectives_names(self) -> tuple[str, ...]:
        """The run's objectives (common.objectives), from its frozen configuration."""
        return obj.parse(self.config.get("algorithm", {}).get("objectives", obj.DEFAULT))

    def objectives(self, generation: int) -> tuple[list[np.ndarray], list[tuple[float, ...]]]:
        """(genomes, [(speed, stability[, cot])]) of a complete generation in asked order, for tell
        (the run's objectives, read by common.objectives)."""
        missing = self.missing(generation)
        if missing:
            raise RunStoreError(f"generation {generation} lacks results for {', '.join(missing)}")
        rows = self._conn.execute(
            f"SELECT i.genome, {self._objective_columns()} FROM individuals i JOIN evaluations e "
            f"ON e.individual_id=i.individual_id AND e.status IN ({_SQL_COUNTING}) "
            "WHERE i.generation=? ORDER BY i.idx",
            (generation,),
        ).fetchall()
        if not rows:
            raise RunStoreError(f"generation {generation} is not stored")
        names = self.objectives_names
        return ([np.frombuffer(r[0], dtype=np.float64).copy() for r in rows],
                [obj.values(dict(r), names) for r in rows])

    def counts(self) -> dict[str, int]:
        """Evaluation attempts by status (every status present, zeros included)."""
        out = {s: 0 for s in STATUSES}
        for s, n in self._conn.execute("SELECT status, COUNT(*) FROM evaluations GROUP BY status"):
            out[s] = n
        return out

    def traces(self, eval_id: str) -> Any:
        r = self._conn.execute("SELECT traces FROM evaluations WHERE eval_id=?", (eval_id,)).fetchone()
        if r is None:
            raise KeyError(f"no evaluation {eval_id!r} in run {self.run_id}")
        return decode_traces(r[0])

    # -- algorithm state --
    def save_state(self, generation: int, state: bytes) -> None:
        """Store the Evolution state after `generation` was told (generation 0 = the first)."""
        with self._tx() as c:
            c.execute("INSERT OR REPLACE INTO algorithm_state (generation, state, saved_at) VALUES (?, ?, ?)",
                      (generation, bytes(state), time.time()))

    def latest_state(self) -> tuple[int, bytes] | None:
        """(generation, state bytes) of the last told generation, or None before the first.
        A row larger than any state can be is refused without reading it."""
        r = self._conn.execute(
            "SELECT generation, length(state) FROM algorithm_state ORDER BY generation DESC LIMIT 1").fetchone()
        if r is None:
            return None
        if r[1] > MAX_STATE_BYTES:
            raise RunStoreError(self._state_problem(int(r[0]), f"it is {r[1]} bytes, more than the "
                                                    f"{MAX_STATE_BYTES} an algorithm state can be"))
        blob = self._conn.execute("SELECT state FROM algorithm_state WHERE generation=?", (r[0],)).fetchone()[0]
        return int(r[0]), bytes(blob)

    def check_state(self) -> None:
        """Check the last saved algorithm state without loading the algorithm (a resume does this
        before it starts anything). Raises RunStoreError saying what is wrong and what to do."""
        latest = self.latest_state()
        if latest is not None:
            try:
                _, config = decode_state(latest[1])
            except StateError as e:
                raise RunStoreError(self._state_problem(latest[0], e)) from None
            self._check_state_config(latest[0], config.to_dict())

    def _check_state_config(self, generation: int, config: dict) -> None:
        frozen = AlgorithmConfig.from_dict(self.config.get("algorithm", {})).to_dict()
        if frozen != config:
            raise RunStoreError(self._state_problem(
                generation, f"its configuration {config} is not the run's {frozen}"))

    def _state_problem(self, generation: int, problem) -> str:
        a = self.config.get("algorithm") or {}
        options = ", ".join(f"{k} {a[k]}" for k in ("population", "generations", "seed", "algorithm") if k in a)
        todo = ("nothing was loaded or changed. Start the run again with the same options in a new "
                f"directory ({options}); the evaluations recorded here stay readable (dyret report, dyret export)")
        if isinstance(problem, PickledStateError):
            return f"{self.path}: the algorithm state of generation {generation} {problem}, so {todo}"
        return (f"{self.path}: the algorithm state of generation {generation} is damaged or was tampered with "
                f"({problem}); {todo}")

    def restore_evolution(self):
        """The Evolution to continue this run with (resume, R1).

        From the last saved state (or a fresh one from config["algorithm"]); if the next
        generation's asked genomes are stored, they are re-used: the regenerated ones are
        compared bit for bit and, should they ever differ (another pymoo), the stored ones win,
        because evaluations of them may already be recorded. A state that cannot be used raises
        RunStoreError (and runs no code: it is plain data).
        """
        from .algorithm import Evolution, EvolutionError, seeded_population  # pymoo loads only when needed

        latest = self.latest_state()
        if latest is None:
            ev = Evolution(AlgorithmConfig.from_dict(self.config.get("algorithm", {})))
            if self.config.get("seed_from"):  # a sim-seeded run: its first generation starts from a front
                try:
                    ev.adopt_asked(seeded_population(ev.ask(), self.config["seed_from"]["genomes"]))
                except (EvolutionError, KeyError, TypeError, ValueError) as e:
                    raise RunStoreError(f"{self.path}: the run's seed_from is damaged ({e}); start the run "
                                        "again in a new directory") from None
        else:
            try:
                ev = Evolution.from_state(latest[1])
            except StateError as e:
                raise RunStoreError(self._state_problem(latest[0], e)) from None
            self._check_state_config(latest[0], ev.config.to_dict())
        if not ev.done:
            stored = self.asked(ev.generation)
            if stored:
                fresh = ev.ask()
                genomes = [g for _, g in stored]
                self.asked_mismatch = not all(a.tobytes() == b.tobytes() for a, b in zip(fresh, genomes))
                if self.asked_mismatch or len(fresh) != len(genomes):
                    ev.adopt_asked(genomes)
        return ev

    # -- analysis --
    def _counting(self) -> tuple[np.ndarray, np.ndarray]:
        """(generation of each counting result, its objectives (n, k)), in commit order."""
        rows = self._conn.execute(
            f"SELECT e.generation, {self._objective_columns()} FROM evaluations e "
            f"WHERE e.status IN ({_SQL_COUNTING}) ORDER BY e.result_seq").fetchall()
        names = self.objectives_names
        return (np.array([r[0] for r in rows], dtype=int),
                np.array([obj.values(dict(r), names) for r in rows], dtype=float).reshape(-1, len(names)))

    def hypervolume_history(self) -> list[tuple[int, float]]:
        """[(evaluations so far, hypervolume)] after every counting result, in commit order
        (the reference point of common.objectives: speed 0 m/min, stability -1[, cot 15])."""
        names = self.objectives_names
        _, points = self._counting()
        out, front = [], np.zeros((0, len(names)))
        for n, p in enumerate(points, start=1):
            pts = np.vstack([front, p[None]])
            front = pts[front_mask(pts, names)]
            out.append((n, hypervolume(front, names)))
        return out

    def hypervolume_by_generation(self) -> list[tuple[int, float]]:
        """[(generation, hypervolume of every counting result of generations <= it)]."""
        names = self.objectives_names
        gen, points = self._counting()
        return [(int(g), hypervolume(points[gen <= g], names)) for g in sorted(set(gen.tolist()))]

    def best_front(self) -> list[dict]:
        """The non-dominated counting evaluations of the run (speed desc), with parameters; in a
        run with the cost of transport, non-dominated in all three."""
        rows = self.evaluations(statuses=COUNTING_STATUSES)
        if not rows:
            return []
        names = self.objectives_names
        pts = np.array([obj.values(e, names) for e in rows])
        front = [e for e, keep in zip(rows, front_mask(pts, names)) if keep]
        params = {i["individual_id"]: i["parameters"] for i in self.individuals()}
        for e in front:
            e["parameters"] = params[e["individual_id"]]
        return sorted(front, key=lambda e: (-e["speed_m_per_min"], -e["stability"]))

    def integrity_ok(self) -> bool:
        return self._conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


def _optional_float(x: float | None) -> float | None:
    return None if x is None else float(x)


def _individual_row(r: sqlite3.Row) -> dict:
    return {
        "individual_id": r["individual_id"],
        "generation": r["generation"],
        "index": r["idx"],
        "genome": np.frombuffer(r["genome"], dtype=np.float64).copy(),
        "parameters": json.loads(r["parameters"]),
    }


def _evaluation_row(r: sqlite3.Row, with_traces: bool) -> dict:
    d = {k: r[k] for k in r.keys() if k not in ("traces", "has_traces")}
    d["surface_parameters"] = json.loads(d["surface_parameters"]) if d["surface_parameters"] else {}
    d["terrain"] = json.loads(d["terrain"]) if d.get("terrain") else None  # plain dict, common.terrain fields
    d.setdefault("energy_j", None)  # a store from before the energy, read only
    d.setdefault("cost_of_transport", None)
    if with_traces:
        d["has_traces"] = r["traces"] is not None
        d["traces"] = decode_traces(r["traces"])
    else:
        d["has_traces"] = bool(r["has_traces"])
    return d


def _fsync_dir(path: Path) -> None:
    """Make a new directory entry (the renamed run.sqlite) durable."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
