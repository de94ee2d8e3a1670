"""The campaign database: one SQLite file holds a whole labelled DoE campaign (§3.2, §3.5).

The file (format identity, schema, opening, integrity, migration, lock) is
:mod:`trace_ocp.campaign.schema`, the campaign's identity (code and config hashes, seeds, split)
:mod:`trace_ocp.campaign.identity`; this module is the open store (:class:`CampaignStore`: rows
in, counts and content out) and the export of the training data set. Its names stay importable
from here.

Writing: only the campaign driver writes (WAL journal, one transaction per finished encounter).
A second driver on the same file is refused through an advisory ``flock`` held for the whole run
(released by the kernel even on SIGKILL). The driver checkpoints the WAL into the database file
at least every :data:`CHECKPOINT_INTERVAL_S` (so a copy of the ``.sqlite`` file alone holds the
progress up to then) and, when the campaign is complete, switches the file out of WAL mode: a
finished campaign is one self-contained file.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sqlite3
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

# The names of the file and the identity stay importable from here (the CLI, readers, tests).
from trace_ocp.campaign.identity import (  # noqa: F401
    SPLIT_RULE,
    STRATEGIES,
    STRATEGY_CHOICES,
    code_version,
    config_dict,
    config_hash,
    design_hash,
    design_table,
    n_test_for,
    pso_seed,
    split_labels,
    t_col_range_of,
)
from trace_ocp.campaign.schema import (  # noqa: F401
    _SCHEMA,
    ADDED_MANEUVER_COLUMNS,
    APPLICATION_ID,
    BUMP_COLUMNS,
    BUSY_TIMEOUT_S,
    DESIGN_COLUMNS,
    KIND,
    MANEUVER_COLUMNS,
    READABLE_SCHEMAS,
    RESULT_COLUMNS,
    SCHEMA_VERSION,
    CampaignError,
    _check_directory,
    _connect,
    _is_blank_sqlite,
    _lock,
    _migrate,
    _probe,
    check_integrity,
    storage_message,
    utc_now,
)
from trace_ocp.dataset import (  # noqa: F401 (DATASET_COLUMNS: re-exported for readers)
    BUMP,
    BUMP_SOLVERS,
    DATASET_COLUMNS,
    DATASET_FORMAT_VERSION,
    DATASET_KIND,
    FEATURE_COLUMNS,
    LABEL_CODES,
    STRATEGY_PARAMS,
    T_COL_COLUMN,
    column_array,
    data_hash,
    write_dataset,
)
from trace_ocp.dataset import dataset_columns as dataset_export_columns
from trace_ocp.dataset import load_dataset as load_dataset  # re-export for existing readers

# The driver copies the write-ahead log into the database file at least this often (s).
CHECKPOINT_INTERVAL_S = 5.0
# Columns that differ between two otherwise identical runs; excluded from content comparisons
# and from :func:`content_hash`.
VOLATILE_COLUMNS = frozenset({"wall_s", "worker", "finished_utc"})
# Solver fields kept in ``extra_json`` that are timings too: the one-off build of an IPOPT
# solver (the boundary method's fallback) depends on what the worker had built before.
VOLATILE_EXTRA_KEYS = frozenset({"build_s"})


def _finite_or_null(x: object) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None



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
    columns = dataset_export_columns(strategies, with_t_col=True)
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
        # The first-sight t_col: the detection the worker labelled the encounter on
        # (runner.first_sight_config), stored with its result.
        cols[T_COL_COLUMN].append(e["t_col_s"])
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
        | {"timing": meta.get("timing", "paper"), "t_col_range_s": t_col_range_of(meta)},
        "config": meta.get("config"),
        "code_versions": versions,
        "db_path": str(store.path.resolve()),
        "db_content_sha256": store.content_hash(),
        "complete": counts["done"] == counts["total"],
        "n_rows": len(enc), "n_total": counts["total"],
        "strategies": list(strategies),
        "columns": list(columns), "feature_columns": list(FEATURE_COLUMNS),
        "label_codes": {k: v for k, v in LABEL_CODES.items() if k in strategies},
        "data_sha256": data_hash(arrays, strategies, with_t_col=True),
        "exported_utc": utc_now(),
    }
    return arrays, provenance


def export_dataset(db: str | os.PathLike, out: str | os.PathLike, *,
                   allow_partial: bool = False) -> dict[str, Any]:
    """Write the data set of a campaign database; the suffix of ``out`` picks the format.

    ``.npz``: one array per column (:func:`trace_ocp.dataset.dataset_columns` of the
    campaign's strategies, with ``t_col_s``), ``features`` (n, 8) in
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
