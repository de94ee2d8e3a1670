"""The campaign database: one SQLite file holds a whole labelled DoE campaign (§3.2, §3.5).

Identity
--------
A campaign database is an SQLite file with ``PRAGMA application_id`` = :data:`APPLICATION_ID`
("TRCE") and ``PRAGMA user_version`` one of :data:`READABLE_SCHEMAS`. Anything else at the path
(a text file, another application's SQLite database, a newer schema) is refused; an absent
file, an empty file or an SQLite file without any table (what a crash before the first commit
leaves) is created afresh. Schema 2 added ``maneuvers.psi_deg`` (AC), schema 3 the bump's
parameters ``t_peak_s``, ``t_end_s``, ``lateral_m`` and ``split`` (BP,
:mod:`trace_ocp.maneuvers.bump`); an
older file is read as it is and migrated in place when a driver resumes it (:func:`_migrate`).

Schema (all quantities SI, names carry the unit)
------------------------------------------------
``campaign(key, value)``
    Run parameters, one JSON value per key: ``kind``, ``schema_version``, ``n``, ``seed``,
    ``solver``, ``strategies``, ``config_hash`` and ``config`` (the full :class:`TraceConfig`),
    ``code_version`` (at creation), ``code_versions`` (every version that wrote rows),
    ``doe_sha256`` (hash of the design arrays), ``split`` (the train/test rule), library
    versions and ``created_utc``.
``encounters``
    One row per DoE scenario, written in full when the campaign is created: the Table 1 inputs,
    approach and closing speed, the states at t1 (designation order, A first), the fixed split
    and the PSO seed. The result columns (detection, baseline, ``chosen`` label, ``done``) are
    filled in the same transaction as the encounter's maneuver rows, so ``done = 1`` means the
    encounter is complete and ``done = 0`` means nothing of it was stored.
``maneuvers``
    One row per encounter, strategy and solver: optimal attributes (``t2_s``, ``delta_v_mps``,
    ``phi_deg`` or ``psi_deg``; for BP its start ``t2_s`` and ``t_peak_s``, ``t_end_s``,
    ``lateral_m``, ``split``, solver "ipopt-bump" or "pso-bump"), reference-simulator energy
    (total and per UAV), energy increase, minimum separation, peak speed, feasibility, solver
    status/iterations/wall time, code version; solver fields the schema does not know are kept
    in ``extra_json``.
``failures``
    Encounters whose task raised (or whose worker died too often): error text; they stay
    ``done = 0`` and are retried by the next run.
``runs``
    One row per driver invocation: start/end, scheduler, workers, solved and failed counts.
``maneuver_rows`` (view)
    ``maneuvers`` joined with the design inputs and states of its encounter.

Writing: only the campaign driver writes (WAL journal, one transaction per finished encounter).
A second driver on the same file is refused through an advisory ``flock`` held for the whole run
(released by the kernel even on SIGKILL). The driver checkpoints the WAL into the database file
at least every :data:`CHECKPOINT_INTERVAL_S` (so a copy of the ``.sqlite`` file alone holds the
progress up to then) and, when the campaign is complete, switches the file out of WAL mode: a
finished campaign is one self-contained file.

Damage and faults. Opening a database, to resume or to read, runs ``PRAGMA quick_check`` and
compares the file's size with its page count: garbage in the middle or after the last page is
refused in one line (:class:`CampaignError`). A missing or read-only directory, a file that
cannot be opened for writing and a full disk give one line too; a write that fails (disk full,
I/O error) rolls its transaction back, so the database keeps every encounter stored before and
the next run resumes. Readers open the file read-only; in a directory they cannot write (a
read-only mount, where WAL mode could not create its ``-shm`` file) a database without an
unfinished ``-wal`` is opened immutable.
"""

from __future__ import annotations

import dataclasses
import fcntl
import hashlib
import json
import math
import os
import sqlite3
import time
import urllib.parse
from collections.abc import Iterable, Mapping
from datetime import UTC, datetime
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from trace_ocp.config import TraceConfig
from trace_ocp.dataset import (  # noqa: F401 (DATASET_COLUMNS: re-exported for readers)
    BUMP,
    BUMP_SOLVERS,
    DATASET_COLUMNS,
    DATASET_FORMAT_VERSION,
    DATASET_KIND,
    FEATURE_COLUMNS,
    LABEL_CODES,
    STRATEGY_PARAMS,
    column_array,
    data_hash,
    write_dataset,
)
from trace_ocp.dataset import dataset_columns as dataset_export_columns
from trace_ocp.dataset import load_dataset as load_dataset  # re-export for existing readers

APPLICATION_ID = 0x54524345  # "TRCE"
# The driver copies the write-ahead log into the database file at least this often (s).
CHECKPOINT_INTERVAL_S = 5.0
# Seconds a connection waits for a lock held by another (a reader, a checkpoint).
BUSY_TIMEOUT_S = 30.0
# Schema 2 added ``maneuvers.psi_deg`` (AC's climb angle), schema 3 the bump's parameters. An
# older database is read as it is, and migrated in place (the columns added, nothing else
# changed) when a driver resumes it.
SCHEMA_VERSION = 3
READABLE_SCHEMAS = (1, 2, 3)
# The columns each schema added to ``maneuvers`` (what :func:`_migrate` adds to older files).
ADDED_MANEUVER_COLUMNS = {2: ("psi_deg",), 3: STRATEGY_PARAMS[BUMP]}
BUMP_COLUMNS = ADDED_MANEUVER_COLUMNS[3]
KIND = "trace-ocp campaign"
# The strategies a campaign labels by default, and the ones it can: AC (eqs. 26–28) flies the
# planar DoE encounter lifted to a level 3-D one (trace_ocp.scenario.lifted); BP is the bump.
STRATEGIES = ("SC", "DC")
STRATEGY_CHOICES = ("SC", "DC", "AC", "BP")
# Columns that differ between two otherwise identical runs; excluded from content comparisons
# and from :func:`content_hash`.
VOLATILE_COLUMNS = frozenset({"wall_s", "worker", "finished_utc"})
# Solver fields kept in ``extra_json`` that are timings too: the one-off build of an IPOPT
# solver (the boundary method's fallback) depends on what the worker had built before.
VOLATILE_EXTRA_KEYS = frozenset({"build_s"})
# Tag mixed into the seed sequences so the PSO seeds and the split never share a stream.
_PSO_SEED_TAG = 0x5053_4F00  # "PSO"
_SPLIT_TAG = 0x5350_4C54     # "SPLT"

DESIGN_COLUMNS = (
    "theta_col_deg", "theta_a_deg", "theta_b_deg", "speed_a_mps", "speed_b_mps",
    "approach_angle_deg", "closing_speed_mps", "swapped",
    "p_a_x_m", "p_a_y_m", "v_a_x_mps", "v_a_y_mps", "p_b_x_m", "p_b_y_m", "v_b_x_mps",
    "v_b_y_mps",
)
RESULT_COLUMNS = ("collision", "t_col_s", "t_min_s", "d_min_m", "baseline_energy_J",
                  "baseline_min_separation_m", "chosen", "code_version", "wall_s", "worker",
                  "finished_utc")
MANEUVER_COLUMNS = (
    "t2_s", "delta_v_mps", "phi_deg", "energy_J", "energy_a_J", "energy_b_J",
    "energy_increase_pct", "min_separation_m", "max_speed_mps", "feasible", "collision_free",
    "lost_control", "status", "solver_success", "iterations", "evaluations", "model_energy_J",
    "wall_s", "code_version", "extra_json", "psi_deg", "t_peak_s", "t_end_s", "lateral_m",
    "split",
)

_SCHEMA = f"""
CREATE TABLE campaign (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE encounters (
    id INTEGER PRIMARY KEY,
    split TEXT NOT NULL CHECK (split IN ('train', 'test')),
    pso_seed INTEGER NOT NULL,
    {", ".join(f"{c} REAL NOT NULL" for c in DESIGN_COLUMNS)},
    done INTEGER NOT NULL DEFAULT 0 CHECK (done IN (0, 1)),
    collision INTEGER, t_col_s REAL, t_min_s REAL, d_min_m REAL,
    baseline_energy_J REAL, baseline_min_separation_m REAL,
    chosen TEXT, code_version TEXT, wall_s REAL, worker TEXT, finished_utc TEXT
);
CREATE TABLE maneuvers (
    encounter_id INTEGER NOT NULL REFERENCES encounters(id),
    strategy TEXT NOT NULL, solver TEXT NOT NULL,
    t2_s REAL NOT NULL, delta_v_mps REAL, phi_deg REAL,
    energy_J REAL, energy_a_J REAL, energy_b_J REAL, energy_increase_pct REAL,
    min_separation_m REAL NOT NULL, max_speed_mps REAL,
    feasible INTEGER NOT NULL, collision_free INTEGER NOT NULL, lost_control INTEGER NOT NULL,
    status TEXT NOT NULL, solver_success INTEGER, iterations INTEGER, evaluations INTEGER,
    model_energy_J REAL, wall_s REAL, code_version TEXT NOT NULL, extra_json TEXT,
    psi_deg REAL, t_peak_s REAL, t_end_s REAL, lateral_m REAL, split REAL,
    PRIMARY KEY (encounter_id, strategy, solver)
);
CREATE TABLE failures (
    encounter_id INTEGER NOT NULL REFERENCES encounters(id),
    attempt_utc TEXT NOT NULL, code_version TEXT NOT NULL, error TEXT NOT NULL
);
CREATE TABLE runs (
    run_id INTEGER PRIMARY KEY, started_utc TEXT NOT NULL, ended_utc TEXT,
    code_version TEXT NOT NULL, scheduler TEXT, n_workers INTEGER,
    solved INTEGER NOT NULL DEFAULT 0, failed INTEGER NOT NULL DEFAULT 0, wall_s REAL
);
CREATE VIEW maneuver_rows AS
    SELECT m.*, e.split, e.pso_seed, {", ".join(f"e.{c}" for c in DESIGN_COLUMNS)}
    FROM maneuvers m JOIN encounters e ON e.id = m.encounter_id;
"""


class CampaignError(ValueError):
    """A database that cannot be used for the requested campaign (one-line message)."""


def utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


@lru_cache(maxsize=1)
def code_version() -> str:
    """``<package version>+src.<12 hex>``: the package version and a hash of every ``.py`` file
    of the installed ``trace_ocp`` package (path and content), so any source edit shows."""
    import trace_ocp

    root = Path(trace_ocp.__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(b"\0")
        digest.update(path.read_bytes())
        digest.update(b"\0")
    return f"{trace_ocp.__version__}+src.{digest.hexdigest()[:12]}"


def config_dict(config: TraceConfig) -> dict:
    return dataclasses.asdict(config)


def config_hash(config: TraceConfig) -> str:
    """sha256 of the canonical JSON of every config field (nested gains and PSO included)."""
    text = json.dumps(config_dict(config), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def pso_seed(campaign_seed: int, encounter_id: int) -> int:
    """The PSO seed of one encounter: a pure function of (campaign seed, id), never of the
    schedule (numpy SeedSequence, 32-bit)."""
    seq = np.random.SeedSequence([_PSO_SEED_TAG, int(campaign_seed), int(encounter_id)])
    return int(seq.generate_state(1, dtype=np.uint32)[0])


def n_test_for(n: int, config: TraceConfig) -> int:
    """Test-set size: ``config.doe_n_test`` out of ``doe_n_train + doe_n_test`` (Table 3),
    scaled to n and rounded half up; at least 1 when n ≥ 2 so both sets exist, 0 for n = 1.
    4271 → 425 test, 3846 train."""
    total = config.doe_n_train + config.doe_n_test
    n_test = math.floor(n * config.doe_n_test / total + 0.5)
    if n >= 2:
        n_test = min(max(n_test, 1), n - 1)
    else:
        n_test = 0
    return n_test


def split_labels(n: int, seed: int, config: TraceConfig) -> np.ndarray:
    """The fixed train/test split: a seeded permutation of the ids (numpy SeedSequence of
    (tag, seed)); its first :func:`n_test_for` ids are the test set. Returns (n,) of str."""
    rng = np.random.default_rng(np.random.SeedSequence([_SPLIT_TAG, int(seed)]))
    order = rng.permutation(n)
    labels = np.full(n, "train", dtype=object)
    labels[order[:n_test_for(n, config)]] = "test"
    return labels


SPLIT_RULE = ("seeded permutation of ids (SeedSequence([0x53504C54, seed])); first "
              "round_half_up(n * doe_n_test / (doe_n_train + doe_n_test)) ids (at least 1 "
              "when n >= 2) are 'test', the rest 'train'")


def design_table(encounters: Any) -> np.ndarray:
    """(n, len(DESIGN_COLUMNS)) float array of an EncounterSet, in column order."""
    cols = [encounters.theta_col_deg, encounters.theta_a_deg, encounters.theta_b_deg,
            encounters.speed_a_mps, encounters.speed_b_mps, encounters.approach_angle_deg,
            encounters.closing_speed_mps, encounters.swapped.astype(float),
            encounters.p_a[:, 0], encounters.p_a[:, 1], encounters.v_a[:, 0],
            encounters.v_a[:, 1], encounters.p_b[:, 0], encounters.p_b[:, 1],
            encounters.v_b[:, 0], encounters.v_b[:, 1]]
    return np.ascontiguousarray(np.stack([np.asarray(c, dtype=float) for c in cols], axis=1))


def design_hash(table: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(table, dtype="<f8").tobytes()).hexdigest()


def _finite_or_null(x: object) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


# ----------------------------------------------------------------------------------------------
# Opening
# ----------------------------------------------------------------------------------------------

def storage_message(path: Path, exc: BaseException) -> str:
    """One line for an SQLite or OS failure on the campaign database at ``path``."""
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    text = getattr(exc, "strerror", None) or text
    low = text.lower()
    if "malformed" in low or "not a database" in low or "corrupt" in low:
        return (f"--db: {path} is damaged ({text}); restore it from a copy or use another --db")
    if "full" in low or "i/o" in low or "too large" in low or "no space" in low:
        return (f"--db: cannot write {path} ({text}); every encounter stored before is kept: "
                "free space and rerun the same command to resume")
    return f"--db: cannot use {path} ({text})"


def _dir_writable(path: Path) -> bool:
    """Whether this process can create files next to ``path`` (its -wal, -shm, a new file)."""
    return os.access(path.parent if str(path.parent) else Path("."), os.W_OK)


def _uri(path: Path, **params: str) -> str:
    return (f"file:{urllib.parse.quote(str(path.resolve()))}?"
            f"{urllib.parse.urlencode(params)}")


def _connect(path: Path, *, readonly: bool = False) -> sqlite3.Connection:
    """A connection (autocommit, rows by name). ``readonly``: ``mode=ro``; where the directory
    cannot be written and no unfinished ``-wal`` exists, ``immutable=1`` (WAL mode would need
    to create a ``-shm`` file there)."""
    if not readonly:
        con = sqlite3.connect(path, isolation_level=None, timeout=BUSY_TIMEOUT_S)
    else:
        wal = Path(f"{path}-wal")
        unfinished = wal.exists() and wal.stat().st_size > 0
        params = {"mode": "ro"}
        if not _dir_writable(path) and not unfinished:
            params["immutable"] = "1"
        con = sqlite3.connect(_uri(path, **params), uri=True, isolation_level=None,
                              timeout=BUSY_TIMEOUT_S)
        try:
            con.execute("SELECT count(*) FROM sqlite_master").fetchone()
        except sqlite3.OperationalError as exc:
            con.close()
            if unfinished and not _dir_writable(path):
                raise CampaignError(f"--db: {path} has an unfinished write-ahead log ({wal.name})"
                                    " in a directory that cannot be written; copy the database"
                                    " with its -wal and -shm files somewhere writable") from None
            raise CampaignError(storage_message(path, exc)) from None
    con.row_factory = sqlite3.Row
    return con


def check_integrity(con: sqlite3.Connection, path: Path) -> None:
    """``PRAGMA quick_check`` and the file size against the page count: damage in the middle
    (a page that does not parse) or at the tail (bytes after the last page) raise
    :class:`CampaignError`."""
    try:
        result = [r[0] for r in con.execute("PRAGMA quick_check").fetchall()]
        page_size = con.execute("PRAGMA page_size").fetchone()[0]
        page_count = con.execute("PRAGMA page_count").fetchone()[0]
    except sqlite3.DatabaseError as exc:
        raise CampaignError(storage_message(path, exc)) from None
    if result != ["ok"]:
        first = " ".join(str(result[0]).replace("*** in database main ***", "").split())
        raise CampaignError(f"--db: {path} is damaged (quick_check: {first}); restore it "
                            "from a copy or use another --db")
    size = path.stat().st_size
    if size > page_size * page_count:
        raise CampaignError(f"--db: {path} is damaged: {size - page_size * page_count} bytes "
                            f"after its last page ({page_count} pages of {page_size} bytes); "
                            "restore it from a copy or use another --db")


def _is_blank_sqlite(con: sqlite3.Connection) -> bool:
    tables = con.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]
    app = con.execute("PRAGMA application_id").fetchone()[0]
    return tables == 0 and app == 0


def _check_directory(path: Path, *, create: bool) -> None:
    """One line for a --db whose directory is missing or (to write) read-only."""
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.exists():
        raise CampaignError(f"--db: the directory {parent} does not exist")
    if not parent.is_dir():
        raise CampaignError(f"--db: {parent} is not a directory")
    if create and not _dir_writable(path):
        raise CampaignError(f"--db: cannot write in {parent} (read-only or no permission); a "
                            "campaign needs to create its database and journal files there")


def _probe(path: Path) -> str:
    """'new' (absent, empty, blank SQLite) or 'campaign'; raises CampaignError otherwise."""
    _check_directory(path, create=False)
    if not path.exists():
        return "new"
    if not path.is_file():
        raise CampaignError(f"--db: {path} is not a file")
    if path.stat().st_size == 0:
        return "new"
    try:
        with open(path, "rb") as fh:
            header = fh.read(16)
    except OSError as exc:
        raise CampaignError(f"--db: cannot read {path}: {exc.strerror}") from None
    if header != b"SQLite format 3\x00":
        raise CampaignError(f"--db: {path} is not a campaign database (not an SQLite file)")
    con = _connect(path, readonly=True)
    try:
        if _is_blank_sqlite(con):
            return "new"
        app = con.execute("PRAGMA application_id").fetchone()[0]
        version = con.execute("PRAGMA user_version").fetchone()[0]
    except sqlite3.DatabaseError as exc:
        raise CampaignError(storage_message(path, exc)) from None
    finally:
        con.close()
    if app != APPLICATION_ID:
        raise CampaignError(f"--db: {path} is an SQLite database but not a trace-ocp campaign "
                            f"(application_id {app:#x})")
    if version not in READABLE_SCHEMAS:
        raise CampaignError(f"--db: {path} has campaign schema {version}, this code reads "
                            f"schemas {', '.join(map(str, READABLE_SCHEMAS))}")
    return "campaign"


def _migrate(con: sqlite3.Connection) -> None:
    """Bring a writer's database to :data:`SCHEMA_VERSION` in one transaction: each later
    schema's :data:`ADDED_MANEUVER_COLUMNS` (NULL in the existing rows) and its
    ``schema_version``."""
    version = con.execute("PRAGMA user_version").fetchone()[0]
    if version == SCHEMA_VERSION:
        return
    con.execute("BEGIN IMMEDIATE")
    try:
        for schema in range(version + 1, SCHEMA_VERSION + 1):
            for column in ADDED_MANEUVER_COLUMNS[schema]:
                con.execute(f"ALTER TABLE maneuvers ADD COLUMN {column} REAL")
        con.execute("INSERT OR REPLACE INTO campaign (key, value) VALUES (?, ?)",
                    ("schema_version", json.dumps(SCHEMA_VERSION)))
        con.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
        con.execute("COMMIT")
    except BaseException:
        if con.in_transaction:
            con.execute("ROLLBACK")
        raise


class CampaignStore:
    """An open campaign database. Create with :meth:`create` / :meth:`open`; use as a context
    manager. Only the driver writes; readers (dataset, figures) open with ``writer=False``."""

    def __init__(self, path: Path, con: sqlite3.Connection, lock_fd: int | None) -> None:
        self.path = path
        self.con = con
        self._lock_fd = lock_fd
        self._checkpointed = time.monotonic()

    # -- lifecycle -------------------------------------------------------------------------
    @classmethod
    def open(cls, path: str | os.PathLike, *, writer: bool = False) -> CampaignStore:
        """Open an existing campaign database (refusing anything else, and damage:
        :func:`check_integrity`). Readers open it read-only."""
        path = Path(path)
        if not path.exists():
            _check_directory(path, create=False)
            raise CampaignError(f"--db: {path} does not exist")
        if _probe(path) != "campaign":
            raise CampaignError(f"--db: {path} is not a campaign database (it is empty)")
        if writer:
            _check_directory(path, create=True)
        lock_fd = _lock(path) if writer else None
        con = None
        try:
            con = _connect(path, readonly=not writer)
            check_integrity(con, path)  # before anything is written to a damaged file
            if writer:
                con.execute("PRAGMA journal_mode=WAL")
                con.execute("PRAGMA synchronous=NORMAL")
                _migrate(con)
            store = cls(path, con, lock_fd)
            if store.meta().get("kind") != KIND:
                raise CampaignError(f"--db: {path} has no campaign parameters")
        except BaseException as exc:
            if con is not None:
                con.close()
            if lock_fd is not None:
                os.close(lock_fd)
            if isinstance(exc, sqlite3.Error):
                raise CampaignError(storage_message(path, exc)) from None
            raise
        return store

    @classmethod
    def open_or_create(cls, path: str | os.PathLike, params: Mapping[str, Any],
                       make_design: Any) -> tuple[CampaignStore, bool]:
        """Open the campaign at ``path`` or create it with ``params`` (a dict of the
        ``campaign`` table) and the encounter rows from ``make_design()`` →
        (design table, split labels, pso seeds). Returns (store, created)."""
        path = Path(path)
        if _probe(path) == "campaign":
            return cls.open(path, writer=True), False
        _check_directory(path, create=True)
        lock_fd = _lock(path)
        con = None
        try:
            con = _connect(path)
            if not _is_blank_sqlite(con):  # another driver created it meanwhile
                con.close()
                os.close(lock_fd)
                return cls.open(path, writer=True), False
            con.execute("PRAGMA journal_mode=WAL")
            con.execute("PRAGMA synchronous=NORMAL")
            table, split, seeds = make_design()
            # Schema, parameters and design go in one transaction, so a crash leaves a blank
            # file (executescript would commit early, hence statement by statement).
            con.execute("BEGIN IMMEDIATE")
            for statement in _SCHEMA.split(";"):
                if statement.strip():
                    con.execute(statement)
            con.execute(f"PRAGMA application_id = {APPLICATION_ID}")
            con.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            con.executemany("INSERT INTO campaign (key, value) VALUES (?, ?)",
                            [(k, json.dumps(v)) for k, v in params.items()])
            cols = ("id", "split", "pso_seed", *DESIGN_COLUMNS)
            con.executemany(
                f"INSERT INTO encounters ({', '.join(cols)}) VALUES "
                f"({', '.join('?' * len(cols))})",
                [(i, str(split[i]), int(seeds[i]), *map(float, table[i]))
                 for i in range(table.shape[0])])
            con.execute("COMMIT")
            con.execute("PRAGMA wal_checkpoint(PASSIVE)")
        except BaseException as exc:
            if con is not None:
                con.close()  # an open transaction is rolled back: the file stays blank
            os.close(lock_fd)
            if isinstance(exc, sqlite3.Error):
                raise CampaignError(storage_message(path, exc)) from None
            raise
        return cls(path, con, lock_fd), True

    def checkpoint(self, *, force: bool = False) -> None:
        """Copy the write-ahead log into the database file when :data:`CHECKPOINT_INTERVAL_S`
        has passed since the last time (or ``force``); never waits for readers (PASSIVE)."""
        now = time.monotonic()
        if force or now - self._checkpointed >= CHECKPOINT_INTERVAL_S:
            self.con.execute("PRAGMA wal_checkpoint(PASSIVE)")
            self._checkpointed = now

    def finish(self) -> None:
        """End of a driver run: checkpoint the whole log; a complete campaign leaves WAL mode
        (one self-contained file, readable on a read-only mount). Best effort: a reader that
        holds the file open keeps it in WAL mode, which is fine."""
        try:
            self.con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            counts = self.counts()
            if counts["done"] == counts["total"]:
                self.con.execute("PRAGMA journal_mode=DELETE")
        except sqlite3.OperationalError:
            pass

    def close(self) -> None:
        self.con.close()
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> CampaignStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- reading ---------------------------------------------------------------------------
    def meta(self) -> dict[str, Any]:
        try:
            rows = self.con.execute("SELECT key, value FROM campaign").fetchall()
        except sqlite3.DatabaseError as exc:
            raise CampaignError(f"--db: {self.path} has no campaign table ({exc})") from None
        return {r["key"]: json.loads(r["value"]) for r in rows}

    def counts(self) -> dict[str, int]:
        total, done = self.con.execute(
            "SELECT count(*), coalesce(sum(done), 0) FROM encounters").fetchone()
        failed = self.con.execute(
            "SELECT count(DISTINCT f.encounter_id) FROM failures f JOIN encounters e "
            "ON e.id = f.encounter_id WHERE e.done = 0").fetchone()[0]
        return {"total": int(total), "done": int(done), "failed_pending": int(failed)}

    def pending_ids(self) -> list[int]:
        return [r[0] for r in self.con.execute("SELECT id FROM encounters WHERE done = 0 "
                                               "ORDER BY id")]

    def design_rows(self, ids: Iterable[int] | None = None) -> list[sqlite3.Row]:
        rows = self.con.execute("SELECT * FROM encounters ORDER BY id").fetchall()
        if ids is None:
            return rows
        wanted = set(ids)
        return [r for r in rows if r["id"] in wanted]

    def design_table(self) -> np.ndarray:
        rows = self.con.execute(
            f"SELECT {', '.join(DESIGN_COLUMNS)} FROM encounters ORDER BY id").fetchall()
        return np.array([tuple(r) for r in rows], dtype=float).reshape(len(rows),
                                                                       len(DESIGN_COLUMNS))

    def content_hash(self) -> str:
        """sha256 of every stored result except :data:`VOLATILE_COLUMNS` (wall times, worker
        names, timestamps) and :data:`VOLATILE_EXTRA_KEYS` (build times): equal for two runs of
        the same campaign however they were scheduled or interrupted. The ``runs`` and
        ``failures`` logs are not part of it."""
        digest = hashlib.sha256()
        for table, order in (("campaign", "key"), ("encounters", "id"),
                             ("maneuvers", "encounter_id, strategy, solver")):
            cols = [r[1] for r in self.con.execute(f"PRAGMA table_info({table})")
                    if r[1] not in VOLATILE_COLUMNS]
            if table == "campaign":
                rows = self.con.execute(
                    "SELECT key, value FROM campaign WHERE key NOT IN "
                    "('created_utc', 'code_versions') ORDER BY key")
            else:
                rows = self.con.execute(f"SELECT {', '.join(cols)} FROM {table} "
                                        f"ORDER BY {order}")
            digest.update(table.encode())
            extra = cols.index("extra_json") if "extra_json" in cols else None
            for row in rows:
                values = list(row)
                if extra is not None and values[extra] is not None:
                    fields = {k: v for k, v in json.loads(values[extra]).items()
                              if k not in VOLATILE_EXTRA_KEYS}
                    values[extra] = json.dumps(fields, sort_keys=True)
                digest.update(json.dumps(values, allow_nan=True).encode())
        return digest.hexdigest()

    # -- writing (driver only) -------------------------------------------------------------
    def set_meta(self, key: str, value: Any) -> None:
        self.con.execute("INSERT OR REPLACE INTO campaign (key, value) VALUES (?, ?)",
                         (key, json.dumps(value)))

    def start_run(self, scheduler: str | None, n_workers: int | None) -> int:
        cur = self.con.execute("INSERT INTO runs (started_utc, code_version, scheduler, "
                               "n_workers) VALUES (?, ?, ?, ?)",
                               (utc_now(), code_version(), scheduler, n_workers))
        return int(cur.lastrowid)

    def update_run(self, run_id: int, solved: int, failed: int, wall_s: float) -> None:
        """Counts so far (kept current so that a killed run still shows its work)."""
        self.con.execute("UPDATE runs SET solved = ?, failed = ?, wall_s = ? WHERE run_id = ?",
                         (solved, failed, wall_s, run_id))

    def end_run(self, run_id: int, solved: int, failed: int, wall_s: float) -> None:
        self.con.execute("UPDATE runs SET ended_utc = ?, solved = ?, failed = ?, wall_s = ? "
                         "WHERE run_id = ?", (utc_now(), solved, failed, wall_s, run_id))

    def record_failure(self, encounter_id: int, error: str, version: str) -> None:
        self.con.execute("INSERT INTO failures (encounter_id, attempt_utc, code_version, error) "
                         "VALUES (?, ?, ?, ?)", (encounter_id, utc_now(), version, error))

    def record_result(self, result: Mapping[str, Any]) -> None:
        """Store one finished encounter (:func:`trace_ocp.campaign.runner.solve_one`'s result)
        atomically: its maneuver rows and its result columns in one transaction."""
        eid = int(result["id"])
        det, base = result["detection"], result["baseline"]
        self.con.execute("BEGIN IMMEDIATE")
        try:
            done = self.con.execute("SELECT done FROM encounters WHERE id = ?",
                                    (eid,)).fetchone()
            if done is None:
                raise CampaignError(f"encounter {eid}: not in {self.path}")
            if done[0]:  # a duplicate (a rescheduled task that finished twice): keep the first
                self.con.execute("ROLLBACK")
                return
            for m in result["maneuvers"]:
                self.con.execute(
                    f"INSERT INTO maneuvers (encounter_id, strategy, solver, "
                    f"{', '.join(MANEUVER_COLUMNS)}) VALUES "
                    f"({', '.join('?' * (3 + len(MANEUVER_COLUMNS)))})",
                    (eid, m["strategy"], m["solver"], *_maneuver_values(m, result)))
            self.con.execute(
                "UPDATE encounters SET done = 1, collision = ?, t_col_s = ?, t_min_s = ?, "
                "d_min_m = ?, baseline_energy_J = ?, baseline_min_separation_m = ?, chosen = ?, "
                "code_version = ?, wall_s = ?, worker = ?, finished_utc = ? WHERE id = ?",
                (int(bool(det["collision"])), _finite_or_null(det.get("t_col_s")),
                 _finite_or_null(det.get("t_min_s")), _finite_or_null(det.get("d_min_m")),
                 _finite_or_null(base["energy_J"]), _finite_or_null(base["min_separation_m"]),
                 result["chosen"], result["code_version"], float(result["wall_s"]),
                 result.get("worker"), utc_now(), eid))
            self.con.execute("COMMIT")
        except BaseException:
            # A failed write (disk full, I/O error) may have rolled back already; the database
            # keeps every encounter committed before either way.
            if self.con.in_transaction:
                try:
                    self.con.execute("ROLLBACK")
                except sqlite3.Error:
                    pass
            raise


_KNOWN_MANEUVER_KEYS = frozenset({"strategy", "solver", "uavs", *MANEUVER_COLUMNS})


def _maneuver_values(m: Mapping[str, Any], result: Mapping[str, Any]) -> tuple:
    uavs = m.get("uavs") or [{}, {}]
    by_role = {u.get("role"): u for u in uavs}
    extra = {k: v for k, v in m.items() if k not in _KNOWN_MANEUVER_KEYS}
    values = {
        "t2_s": float(m["t2_s"]),
        "delta_v_mps": _finite_or_null(m.get("delta_v_mps")),
        "phi_deg": _finite_or_null(m.get("phi_deg")),
        "psi_deg": _finite_or_null(m.get("psi_deg")),
        **{k: _finite_or_null(m.get(k)) for k in BUMP_COLUMNS},
        "energy_J": _finite_or_null(m["energy_J"]),
        "energy_a_J": _finite_or_null(by_role.get("A", {}).get("energy_J")),
        "energy_b_J": _finite_or_null(by_role.get("B", {}).get("energy_J")),
        "energy_increase_pct": _finite_or_null(m["energy_increase_pct"]),
        "min_separation_m": float(m["min_separation_m"]),
        "max_speed_mps": _finite_or_null(m["max_speed_mps"]),
        "feasible": int(bool(m["feasible"])),
        "collision_free": int(bool(m["collision_free"])),
        "lost_control": int(bool(m["lost_control"])),
        "status": str(m["status"]),
        "solver_success": None if m.get("solver_success") is None
        else int(bool(m["solver_success"])),
        "iterations": None if m.get("iterations") is None else int(m["iterations"]),
        "evaluations": None if m.get("evaluations") is None else int(m["evaluations"]),
        "model_energy_J": _finite_or_null(m.get("model_energy_J")),
        "wall_s": _finite_or_null(m.get("wall_s")),
        "code_version": result["code_version"],
        "extra_json": json.dumps(extra, sort_keys=True) if extra else None,
    }
    return tuple(values[c] for c in MANEUVER_COLUMNS)


def _lock(path: Path) -> int:
    """Exclusive advisory lock on the database file itself (flock is independent of SQLite's
    POSIX locks on Linux); the kernel drops it when the driver dies, even by SIGKILL."""
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise CampaignError(f"--db: cannot open {path} for writing: {exc.strerror}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise CampaignError(f"--db: {path} is in use by another campaign driver") from None
    return fd


# ----------------------------------------------------------------------------------------------
# Export: the data set of the training step
# ----------------------------------------------------------------------------------------------

# The format itself (columns, label codes, hash, reader, writer) lives in trace_ocp.dataset
# (numpy only); the store fills it from SQLite.


def dataset_columns(store: CampaignStore, *, allow_partial: bool = False
                    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The export columns of the finished encounters and the provenance record."""
    meta = store.meta()
    counts = store.counts()
    if counts["done"] < counts["total"] and not allow_partial:
        raise CampaignError(f"--db: {store.path} is incomplete ({counts['done']} of "
                            f"{counts['total']} encounters done); finish the campaign or pass "
                            "--allow-partial")
    if counts["done"] == 0:
        raise CampaignError(f"--db: {store.path} has no finished encounter")
    solver = meta["solver"]
    strategies = tuple(meta.get("strategies", STRATEGIES))
    columns = dataset_export_columns(strategies)
    enc = store.con.execute("SELECT * FROM encounters WHERE done = 1 ORDER BY id").fetchall()
    # Each strategy's rows of the campaign's solver; the bump's of the solver that serves it.
    man = {(r["encounter_id"], r["strategy"]): r for r in store.con.execute(
        "SELECT * FROM maneuvers WHERE solver = CASE WHEN strategy = ? THEN ? ELSE ? END",
        (BUMP, BUMP_SOLVERS[solver], solver))}
    cols: dict[str, list] = {name: [] for name in columns}
    for e in enc:
        rows = {s: man.get((e["id"], s)) for s in strategies}
        if any(row is None for row in rows.values()):
            raise CampaignError(f"--db: encounter {e['id']} is marked done but lacks its "
                                f"{solver} {'/'.join(strategies)} rows")
        cols["id"].append(e["id"])
        cols["split"].append(e["split"])
        cols["label"].append(e["chosen"])
        cols["label_code"].append(LABEL_CODES[e["chosen"]])
        for c in FEATURE_COLUMNS:
            cols[c].append(e[c])
        cols["approach_angle_deg"].append(e["approach_angle_deg"])
        for strategy, row in rows.items():
            tag = strategy.lower()
            for param in STRATEGY_PARAMS[strategy]:
                cols[f"{tag}_{param}"].append(row[param])
            cols[f"{tag}_feasible"].append(bool(row["feasible"]))
            inc = row["energy_increase_pct"]
            cols[f"{tag}_energy_increase_pct"].append(math.inf if inc is None else inc)
            cols[f"{tag}_min_separation_m"].append(row["min_separation_m"])
    arrays = {name: column_array(name, values) for name, values in cols.items()}
    versions = sorted({r[0] for r in store.con.execute(
        "SELECT DISTINCT code_version FROM encounters WHERE done = 1")})
    provenance = {
        "kind": DATASET_KIND, "format_version": DATASET_FORMAT_VERSION,
        "campaign": {k: meta.get(k) for k in ("n", "seed", "solver", "strategies",
                                               "config_hash", "schema_version", "split",
                                               "n_test", "doe_sha256", "created_utc")}
        | {"timing": meta.get("timing", "paper")},
        "config": meta.get("config"),
        "code_versions": versions,
        "db_path": str(store.path.resolve()),
        "db_content_sha256": store.content_hash(),
        "complete": counts["done"] == counts["total"],
        "n_rows": len(enc), "n_total": counts["total"],
        "strategies": list(strategies),
        "columns": list(columns), "feature_columns": list(FEATURE_COLUMNS),
        "label_codes": {k: v for k, v in LABEL_CODES.items() if k in strategies},
        "data_sha256": data_hash(arrays, strategies),
        "exported_utc": utc_now(),
    }
    return arrays, provenance


def export_dataset(db: str | os.PathLike, out: str | os.PathLike, *,
                   allow_partial: bool = False) -> dict[str, Any]:
    """Write the data set of a campaign database; the suffix of ``out`` picks the format.

    ``.npz``: one array per :data:`DATASET_COLUMNS` entry, ``features`` (n, 8) in
    :data:`FEATURE_COLUMNS` order, and ``provenance`` (a 1-element str array holding JSON).
    ``.csv``: a header line and one line per encounter; the provenance JSON goes to the sidecar
    ``<out>.json``. Returns the provenance.
    """
    if Path(out).suffix.lower() not in (".npz", ".csv"):
        raise ValueError(f"--out: the suffix must be .npz or .csv, got {Path(out).name!r}")
    with CampaignStore.open(db) as store:
        arrays, provenance = dataset_columns(store, allow_partial=allow_partial)
    write_dataset(arrays, provenance, out)
    return provenance
