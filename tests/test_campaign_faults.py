"""The campaign under faults, on real files and real processes: damaged, missing, read-only and
full storage, WAL checkpoints, SIGKILL / SIGTERM / SIGINT of the default LocalCluster driver.

Every fault ends with one line and exit status 2 (130 / 143 for SIGINT / SIGTERM, none for
SIGKILL), leaves a consistent database (every done encounter has both maneuver rows, the others
none), stops the local cluster's workers, and the next run resumes to a database equal to an
uninterrupted run's (:meth:`CampaignStore.content_hash`: every stored result, timings aside).

Tests may run as root, for whom ``chmod`` denies nothing: the read-only cases then inject the
failure (the directory reported unwritable, ``os.open`` raising EACCES) instead.
"""

from __future__ import annotations

import contextlib
import errno
import os
import resource
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from trace_ocp import cli
from trace_ocp.campaign import figures, runner, schema, store
from trace_ocp.campaign.store import CampaignError, CampaignStore

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
       "OMP_NUM_THREADS": "1"}
N, SEED = 6, 3
WORKERS = "2"
RUN_TIMEOUT_S = 240.0
EXIT_TIMEOUT_S = 30.0
IS_ROOT = os.geteuid() == 0


def campaign_argv(db: Path, n: int = N) -> list[str]:
    """The default driver: a LocalCluster, the default (boundary) solver."""
    return [sys.executable, "-m", "trace_ocp", "campaign", "--n", str(n), "--seed", str(SEED),
            "--db", str(db), "--no-progress", "--workers", WORKERS]


def run(argv: list[str], **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(argv, cwd=ROOT, env=ENV, capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S, check=False, **kwargs)


def done_count(db: Path) -> int:
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1.0)
        try:
            return int(con.execute("SELECT coalesce(sum(done), 0) FROM encounters"
                                   ).fetchone()[0])
        finally:
            con.close()
    except sqlite3.Error:
        return 0


def content(db: Path) -> str:
    with CampaignStore.open(db) as s:
        return s.content_hash()


def assert_consistent(db: Path) -> int:
    """Done encounters have both rows, the others none, and the file passes quick_check;
    returns the done count."""
    con = sqlite3.connect(db)
    try:
        assert con.execute("PRAGMA quick_check").fetchall() == [("ok",)]
        per = dict(con.execute("SELECT e.id, count(m.strategy) FROM encounters e LEFT JOIN "
                               "maneuvers m ON m.encounter_id = e.id GROUP BY e.id"))
        flags = dict(con.execute("SELECT id, done FROM encounters"))
    finally:
        con.close()
    assert all(per[i] == (2 if flags[i] else 0) for i in flags)
    return sum(flags.values())


def one_line(text: str) -> str:
    assert text.count("\n") == 1 and "Traceback" not in text, text
    return text


def fresh(path: Path) -> Path:
    for suffix in ("", "-wal", "-shm"):
        Path(f"{path}{suffix}").unlink(missing_ok=True)
    return path


@pytest.fixture(scope="module")
def checkpointed_run(tmp_path_factory) -> tuple[Path, list[tuple[int, Path]]]:
    """An uninterrupted run of the default driver (a LocalCluster of WORKERS processes, the
    default solver) with the WAL checkpointed after every encounter, and a copy of the
    .sqlite file alone taken as each result was stored: (database, [(done count, copy)]).
    One run serves as the reference of every resume below and as the checkpoint test's."""
    root = tmp_path_factory.mktemp("faults")
    db = root / "ref.sqlite"
    copies: list[tuple[int, Path]] = []

    def copy_main_file_only(result: dict) -> None:
        dst = root / f"copy{len(copies)}.sqlite"
        shutil.copyfile(db, dst)
        copies.append((done_count(db), dst))

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(store, "CHECKPOINT_INTERVAL_S", 0.0)
        result = runner.run_campaign(N, SEED, db, workers=int(WORKERS), progress=False,
                                     on_result=copy_main_file_only)
    assert result["done"] == N and result["failed_pending"] == 0
    return db, copies


@pytest.fixture(scope="module")
def reference(checkpointed_run) -> tuple[Path, str]:
    """The uninterrupted run's database and its content hash."""
    db, _ = checkpointed_run
    return db, content(db)


def copy_of(reference: tuple[Path, str], dst: Path) -> Path:
    shutil.copyfile(reference[0], dst)
    return dst


class Driver:
    """A campaign driver subprocess whose worker processes are tracked (psutil)."""

    def __init__(self, db: Path, n: int = N) -> None:
        self.proc = subprocess.Popen(campaign_argv(db, n), cwd=ROOT, env=ENV,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     start_new_session=True)
        self.children: set[int] = set()

    def watch(self) -> None:
        try:
            self.children |= {c.pid for c in psutil.Process(self.proc.pid).children(
                recursive=True)}
        except psutil.NoSuchProcess:
            pass

    def wait_until(self, condition, what: str) -> None:
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while not condition():
            self.watch()
            assert self.proc.poll() is None, f"{what}: the driver ended early"
            assert time.monotonic() < deadline, what
            time.sleep(0.02)
        self.watch()

    def finish(self) -> tuple[int, str]:
        _, err = self.proc.communicate(timeout=RUN_TIMEOUT_S)
        return self.proc.returncode, err

    def assert_workers_gone(self) -> None:
        deadline = time.monotonic() + EXIT_TIMEOUT_S
        while True:
            alive = [p for p in self.children if psutil.pid_exists(p)
                     and psutil.Process(p).status() != psutil.STATUS_ZOMBIE]
            if not alive:
                return
            assert time.monotonic() < deadline, f"worker processes left running: {alive}"
            time.sleep(0.1)


def resume_equals(db: Path, reference: tuple[Path, str]) -> None:
    proc = run(campaign_argv(db))
    assert proc.returncode == 0, proc.stderr
    assert f"{N}/{N} encounters done" in proc.stdout
    assert content(db) == reference[1]


# ----------------------------------------------------------------------------------------------
# Damaged, missing, read-only
# ----------------------------------------------------------------------------------------------

def _damage(path: Path, where: str) -> None:
    size = path.stat().st_size
    with open(path, "r+b") as fh:
        if where == "middle":
            fh.seek(size // 2)
            fh.write(np.random.default_rng(0).integers(0, 256, 300, dtype=np.uint8).tobytes())
        else:
            fh.seek(size)
            fh.write(b"garbage " * 100)


@pytest.mark.parametrize(("where", "message"), [
    ("middle", "is damaged (quick_check: "), ("tail", "is damaged: 800 bytes after its last page")])
def test_damage_is_refused_by_campaign_dataset_and_figures(reference, tmp_path, capsys, where,
                                                             message):
    db = copy_of(reference, tmp_path / "d.sqlite")
    _damage(db, where)
    before = db.read_bytes()
    for main, argv in ((cli.main, ["campaign", "--n", str(N), "--seed", str(SEED), "--db",
                                   str(db), "--no-progress"]),
                       (cli.main, ["dataset", "--db", str(db), "--out", str(tmp_path / "x.npz")]),
                       (figures.main, ["--db", str(db), "--out", str(tmp_path / "figs")])):
        assert main(argv) == 2
        err = one_line(capsys.readouterr().err)
        assert message in err and str(db) in err, err
    assert db.read_bytes() == before and not (tmp_path / "x.npz").exists()


def test_a_finished_database_is_intact_and_self_contained(reference):
    db, _ = reference
    with CampaignStore.open(db) as s:
        store.check_integrity(s.con, db)
        assert s.con.execute("PRAGMA journal_mode").fetchone()[0] == "delete"
    assert not Path(f"{db}-wal").exists() and not Path(f"{db}-shm").exists()


def test_missing_directory_gets_one_line(tmp_path, capsys):
    db = tmp_path / "absent" / "c.sqlite"
    for argv in (["campaign", "--n", "2", "--db", str(db), "--no-progress"],
                 ["dataset", "--db", str(db), "--out", str(tmp_path / "x.npz")]):
        assert cli.main(argv) == 2
        assert f"the directory {db.parent} does not exist" in one_line(capsys.readouterr().err)
    assert not db.parent.exists()


def test_read_only_directory_gets_one_line(reference, tmp_path, capsys, monkeypatch):
    ro = tmp_path / "ro"
    ro.mkdir()
    existing = copy_of(reference, ro / "done.sqlite")
    if IS_ROOT:  # chmod denies root nothing: report the directory unwritable instead
        monkeypatch.setattr(schema, "_dir_writable", lambda path: path.parent != ro)
    else:
        ro.chmod(0o555)
    try:
        for db in (ro / "new.sqlite", existing):
            assert cli.main(["campaign", "--n", str(N), "--seed", str(SEED), "--db", str(db),
                             "--no-progress"]) == 2
            err = one_line(capsys.readouterr().err)
            assert f"cannot write in {ro} (read-only or no permission)" in err, err
        assert not (ro / "new.sqlite").exists()
    finally:
        ro.chmod(0o755)


def test_a_file_that_cannot_be_opened_for_writing_gets_one_line(reference, tmp_path, capsys,
                                                                monkeypatch):
    db = copy_of(reference, tmp_path / "locked.sqlite")
    real_open = os.open

    def denied(path, flags, *args):
        if Path(path) == db and flags & os.O_RDWR:
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))
        return real_open(path, flags, *args)

    if IS_ROOT:
        monkeypatch.setattr(store.os, "open", denied)
    else:
        db.chmod(0o444)
    assert cli.main(["campaign", "--n", str(N), "--seed", str(SEED), "--db", str(db),
                     "--no-progress"]) == 2
    assert "cannot open" in one_line(capsys.readouterr().err)


@pytest.mark.parametrize("journal", ["delete", "wal"])
def test_a_finished_database_is_read_on_a_read_only_mount(reference, tmp_path, monkeypatch,
                                                          journal):
    """WAL mode needs a -shm file it cannot create on a read-only mount: the reader opens the
    database immutable there (and a finished campaign is not in WAL mode at all)."""
    ro = tmp_path / "mount"
    ro.mkdir()
    db = copy_of(reference, ro / "c.sqlite")
    if journal == "wal":
        con = sqlite3.connect(db)
        con.execute("PRAGMA journal_mode=WAL")
        con.close()  # the last connection checkpoints and deletes the -wal
    if IS_ROOT:
        monkeypatch.setattr(schema, "_dir_writable", lambda path: path.parent != ro)
    else:
        ro.chmod(0o555)
    try:
        out = tmp_path / "d.npz"
        assert cli.main(["dataset", "--db", str(db), "--out", str(out)]) == 0
        assert sorted(p.name for p in ro.iterdir()) == ["c.sqlite"]  # nothing created there
        with CampaignStore.open(db) as s:
            assert s.counts()["done"] == N
    finally:
        ro.chmod(0o755)


# ----------------------------------------------------------------------------------------------
# WAL checkpoints and a full disk
# ----------------------------------------------------------------------------------------------

def test_wal_is_checkpointed_as_the_campaign_goes(checkpointed_run):
    """A copy of the .sqlite file alone, taken mid-run, holds the progress up to the last
    checkpoint (here: every encounter, the interval set to 0)."""
    _, copies = checkpointed_run
    assert len(copies) == N
    for done, dst in copies:
        assert not Path(f"{dst}-wal").exists()
        con = sqlite3.connect(f"file:{dst}?mode=ro", uri=True)
        assert con.execute("SELECT sum(done) FROM encounters").fetchone()[0] == done
        con.close()


def test_disk_full_then_resume_equals_uninterrupted(reference, tmp_path, capsys, monkeypatch):
    """Injected inside the store's own transaction: the third encounter's rows meet 'database
    or disk is full'."""
    db = tmp_path / "full.sqlite"
    real = store._maneuver_values
    seen: list[int] = []

    def full_on_third(m, result):
        if result["id"] not in seen:
            seen.append(result["id"])
        if len(seen) == 3:
            raise sqlite3.OperationalError("database or disk is full")
        return real(m, result)

    monkeypatch.setattr(store, "_maneuver_values", full_on_third)
    assert cli.main(["campaign", "--n", str(N), "--seed", str(SEED), "--db", str(db),
                     "--no-progress", "--workers", WORKERS]) == 2
    err = one_line(capsys.readouterr().err)
    assert "database or disk is full" in err and "rerun the same command to resume" in err
    assert "cannot rollback" not in err
    assert assert_consistent(db) == 2
    monkeypatch.undo()
    resume_equals(db, reference)


def test_real_file_size_limit_then_resume_equals_uninterrupted(reference, tmp_path,
                                                               monkeypatch):
    """A real write failure from the kernel: the driver runs under RLIMIT_FSIZE (EFBIG, what
    SQLite reports as a disk I/O error) one page above the freshly created database, so it
    must fail before the campaign completes."""
    db = tmp_path / "limited.sqlite"

    def stop_after_creation(*args, **kwargs):
        raise RuntimeError("stop after creation")

    monkeypatch.setattr(runner, "_drive", stop_after_creation)
    with pytest.raises(RuntimeError, match="stop after creation"):
        runner.run_campaign(N, SEED, db, progress=False)
    monkeypatch.undo()
    limit = db.stat().st_size + 4096
    assert limit < reference[0].stat().st_size  # the finished file is larger

    def size_limited() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    proc = run(campaign_argv(db), preexec_fn=size_limited)
    assert proc.returncode == 2
    err = one_line(proc.stderr)
    assert f"cannot write {db}" in err and "rerun the same command to resume" in err, err
    assert assert_consistent(db) < N
    resume_equals(db, reference)


# ----------------------------------------------------------------------------------------------
# Signals
# ----------------------------------------------------------------------------------------------

def test_sigkill_then_resume_equals_uninterrupted(reference, tmp_path):
    db = fresh(tmp_path / "killed.sqlite")
    driver = Driver(db)
    driver.wait_until(lambda: done_count(db) >= 1, "first encounter")
    os.kill(driver.proc.pid, signal.SIGKILL)
    driver.finish()
    driver.assert_workers_gone()
    assert 1 <= assert_consistent(db) < N
    resume_equals(db, reference)


@pytest.mark.parametrize(("sig", "status", "word"), [
    (signal.SIGTERM, cli.EXIT_TERMINATED, "terminated"),
    pytest.param(signal.SIGINT, cli.EXIT_INTERRUPTED, "interrupted", marks=pytest.mark.slow)])
def test_sigterm_and_ctrl_c_end_with_one_line_and_resume(reference, tmp_path, sig, status,
                                                         word):
    """SIGTERM to the driver (`kill PID`), SIGINT to its whole process group (Ctrl-C in a
    terminal reaches the workers too)."""
    db = fresh(tmp_path / "signalled.sqlite")
    driver = Driver(db)
    driver.wait_until(lambda: done_count(db) >= 1, "first encounter")
    if sig == signal.SIGINT:
        os.killpg(driver.proc.pid, sig)
    else:
        os.kill(driver.proc.pid, sig)
    code, err = driver.finish()
    assert code == status
    assert one_line(err).startswith(f"{word} (a campaign resumes")
    driver.assert_workers_gone()
    with sqlite3.connect(db) as con:
        assert con.execute("SELECT count(*) FROM runs WHERE ended_utc IS NULL").fetchone()[0] == 0
    assert 1 <= assert_consistent(db) < N
    resume_equals(db, reference)


@pytest.mark.slow
def test_five_sigkills_at_random_moments_then_resume_equals_uninterrupted(tmp_path):
    """Five SIGKILLs at seeded random moments: the first while the driver is creating its
    cluster (its worker processes are being spawned), the others within a second after the
    run has stored another encounter (so each lands mid-run, with work in flight)."""
    n = 40
    ref = tmp_path / "ref40.sqlite"
    proc = run(campaign_argv(ref, n))
    assert proc.returncode == 0, proc.stderr
    db = fresh(tmp_path / "kill5.sqlite")
    rng = np.random.default_rng(20261216)
    kills = 0
    for k in range(5):
        driver = Driver(db, n)
        if k == 0:
            driver.wait_until(lambda d=driver: bool(d.children), "cluster creation")
        else:
            before = done_count(db)
            driver.wait_until(lambda b=before: done_count(db) > b, "progress")
            deadline = time.monotonic() + rng.uniform(0.0, 1.0)
            while time.monotonic() < deadline and driver.proc.poll() is None:
                driver.watch()
                time.sleep(0.02)
        if driver.proc.poll() is None:
            os.kill(driver.proc.pid, signal.SIGKILL)
            kills += 1
        driver.finish()
        driver.assert_workers_gone()
        assert_consistent(db)
    assert kills == 5 and 4 <= done_count(db) < n
    proc = run(campaign_argv(db, n))
    assert proc.returncode == 0, proc.stderr
    assert content(db) == content(ref)


def test_store_errors_are_campaign_errors():
    """A storage failure reaches the CLI as CampaignError (a ValueError): one line, exit 2."""
    assert issubclass(CampaignError, ValueError)
    msg = store.storage_message(Path("x.sqlite"), sqlite3.OperationalError("disk I/O error"))
    assert msg.startswith("--db: cannot write x.sqlite (disk I/O error)")
    msg = store.storage_message(Path("x.sqlite"),
                                sqlite3.DatabaseError("database disk image is malformed"))
    assert "is damaged" in msg


def test_ctrl_c_while_the_cluster_starts_ends_with_one_line(tmp_path):
    """Ctrl-C (SIGINT to the process group) as soon as the first worker process exists, while
    the LocalCluster is still starting: held back until the cluster is up, then one line,
    exit 130, no worker left, nothing stored."""
    db = fresh(tmp_path / "starting.sqlite")
    driver = Driver(db)

    def a_worker_is_starting() -> bool:
        for pid in driver.children:
            with contextlib.suppress(psutil.Error):
                if "spawn_main" in " ".join(psutil.Process(pid).cmdline()):
                    return True
        return False

    driver.wait_until(a_worker_is_starting, "a worker process")
    os.killpg(driver.proc.pid, signal.SIGINT)
    code, err = driver.finish()
    assert code == cli.EXIT_INTERRUPTED, err
    assert one_line(err).startswith("interrupted (a campaign resumes")
    driver.assert_workers_gone()
    assert done_count(db) < N


@pytest.mark.parametrize("size", [100, 4096, "half"])
def test_a_truncated_database_is_refused_in_one_line(reference, tmp_path, capsys, size):
    """A database cut short (a copy interrupted, a full disk): every reader refuses it."""
    db = copy_of(reference, tmp_path / "cut.sqlite")
    os.truncate(db, db.stat().st_size // 2 if size == "half" else size)
    for main, argv in ((cli.main, ["dataset", "--db", str(db), "--out",
                                   str(tmp_path / "x.npz")]),
                       (cli.main, ["campaign", "--n", str(N), "--seed", str(SEED), "--db",
                                   str(db), "--no-progress"]),
                       (figures.main, ["--db", str(db), "--out", str(tmp_path / "figs")])):
        assert main(argv) == 2
        err = one_line(capsys.readouterr().err)
        assert "is damaged" in err and str(db) in err, err
    assert not (tmp_path / "x.npz").exists()
