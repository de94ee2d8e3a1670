"""The campaign database file (§3.2, §3.5): its format identity, schema, opening, integrity
check, migration and writer lock.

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

import fcntl
import json
import os
import sqlite3
import urllib.parse
from datetime import UTC, datetime
from pathlib import Path

from trace_ocp.dataset import BUMP, STRATEGY_PARAMS

APPLICATION_ID = 0x54524345  # "TRCE"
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
        except sqlite3.DatabaseError as exc:  # also "malformed": a truncated file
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


