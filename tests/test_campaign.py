"""The labelling campaign: real Dask processes, kill-and-resume, refusals, export, figures."""

from __future__ import annotations

import fcntl
import json
import math
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from dask_cluster import DaskProcesses

from trace_ocp import cli
from trace_ocp.campaign import runner, store
from trace_ocp.campaign.figures import make_figures
from trace_ocp.campaign.store import (
    VOLATILE_COLUMNS,
    CampaignError,
    CampaignStore,
    load_dataset,
    n_test_for,
    pso_seed,
    split_labels,
)
from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.doe import sample_encounters
from trace_ocp.encounter import angle_bin
from trace_ocp.labels import Outcome, label
from trace_ocp.maneuvers.waypoints import t2_bounds
from trace_ocp.scenario import Scenario

ROOT = Path(__file__).resolve().parents[1]
N, SEED = 6, 3
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
       "OMP_NUM_THREADS": "1"}
RUN_TIMEOUT_S = 240.0


# ----------------------------------------------------------------------------------------------
# A real Dask cluster: `dask scheduler` and `dask worker` processes on loopback
# ----------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def cluster(dask_cluster: DaskProcesses) -> DaskProcesses:
    """The session's external cluster (tests/conftest.py): two workers without nanny."""
    return dask_cluster


def campaign_argv(db: Path, *extra: str, n: int = N, seed: int = SEED) -> list[str]:
    return [sys.executable, "-m", "trace_ocp", "campaign", "--n", str(n), "--seed", str(seed),
            "--db", str(db), "--solver", "pso", "--no-progress", *extra]


def run_cli(argv: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(argv, cwd=ROOT, env=ENV, capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S)


def rows(db: Path, table: str) -> list[dict]:
    """Every row of a table without the volatile columns (wall time, worker, timestamps)."""
    con = sqlite3.connect(db)
    con.row_factory = sqlite3.Row
    order = {"encounters": "id", "maneuvers": "encounter_id, strategy, solver",
             "campaign": "key"}[table]
    out = [{k: r[k] for k in r.keys() if k not in VOLATILE_COLUMNS}
           for r in con.execute(f"SELECT * FROM {table} ORDER BY {order}")]
    con.close()
    if table == "campaign":
        out = [r for r in out if r["key"] not in ("created_utc", "code_versions")]
    return out


def assert_same_campaign(a: Path, b: Path) -> None:
    for table in ("campaign", "encounters", "maneuvers"):
        ra, rb = rows(a, table), rows(b, table)
        assert len(ra) == len(rb), table
        for x, y in zip(ra, rb, strict=True):
            assert x == y, (table, x, y)


def done_count(db: Path) -> int:
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1.0)
        try:
            return int(con.execute("SELECT coalesce(sum(done), 0) FROM encounters").fetchone()[0])
        finally:
            con.close()
    except sqlite3.Error:
        return 0


def copy_db(src: Path, dst: Path) -> Path:
    with sqlite3.connect(src) as a, sqlite3.connect(dst) as b:
        a.backup(b)
    b.close()
    a.close()
    return dst


@pytest.fixture(scope="module")
def reference_db(cluster, tmp_path_factory) -> Path:
    """An uninterrupted campaign (n = 6, PSO) sent to the external cluster."""
    db = tmp_path_factory.mktemp("ref") / "ref.sqlite"
    proc = run_cli(campaign_argv(db, "--scheduler", cluster.address))
    assert proc.returncode == 0, proc.stderr
    assert f"{N}/{N} encounters done" in proc.stdout
    return db


# ----------------------------------------------------------------------------------------------
# The campaign on a real cluster
# ----------------------------------------------------------------------------------------------

def test_scheduler_campaign_is_complete_and_correct(reference_db):
    enc = rows(reference_db, "encounters")
    man = rows(reference_db, "maneuvers")
    assert [e["id"] for e in enc] == list(range(N))
    assert all(e["done"] == 1 and e["collision"] == 1 for e in enc)
    assert len(man) == 2 * N
    # Design inputs are the DoE, in designation order, with the schedule-free seeds and split.
    doe = sample_encounters(N, SEED)
    feats = np.array([[e[c] for c in store.FEATURE_COLUMNS] for e in enc])
    np.testing.assert_array_equal(feats, doe.model_inputs())
    np.testing.assert_array_equal([e["approach_angle_deg"] for e in enc],
                                  doe.approach_angle_deg)
    assert [e["pso_seed"] for e in enc] == [pso_seed(SEED, i) for i in range(N)]
    assert [e["split"] for e in enc] == list(split_labels(N, SEED, DEFAULT_CONFIG))
    by = {(m["encounter_id"], m["strategy"]): m for m in man}
    for e in enc:
        sc, dc = by[(e["id"], "SC")], by[(e["id"], "DC")]
        assert sc["solver"] == dc["solver"] == "pso"
        assert sc["delta_v_mps"] is not None and sc["phi_deg"] is None
        assert dc["phi_deg"] is not None and dc["delta_v_mps"] is None
        for m in (sc, dc):
            assert DEFAULT_CONFIG.t2_min_s - 1e-12 <= m["t2_s"] <= DEFAULT_CONFIG.t2_max_s + 1e-12
            assert m["energy_a_J"] + m["energy_b_J"] == pytest.approx(m["energy_J"], rel=1e-12)
            assert m["energy_increase_pct"] == pytest.approx(
                100.0 * (m["energy_J"] - e["baseline_energy_J"]) / e["baseline_energy_J"])
            feasible = (m["min_separation_m"] >= DEFAULT_CONFIG.separation_limit_m
                        and m["max_speed_mps"] <= DEFAULT_CONFIG.speed_limit_mps)
            assert bool(m["feasible"]) == feasible
        # The stored label is constrained dominance over the stored outcomes.
        outcomes = {m["strategy"]: Outcome(m["energy_J"], m["min_separation_m"],
                                           m["max_speed_mps"]) for m in (sc, dc)}
        assert e["chosen"] == label(outcomes)
        chosen = sc if e["chosen"] == "SC" else dc
        assert chosen["feasible"] == max(sc["feasible"], dc["feasible"])


def test_rerun_resumes_nothing_and_changes_nothing(reference_db, cluster, tmp_path):
    db = copy_db(reference_db, tmp_path / "again.sqlite")
    before = CampaignStore.open(db)
    h0 = before.content_hash()
    before.close()
    proc = run_cli(campaign_argv(db, "--scheduler", cluster.address))
    assert proc.returncode == 0, proc.stderr
    assert "0 solved now" in proc.stdout
    with CampaignStore.open(db) as s:
        assert s.content_hash() == h0


def test_local_cluster_run_is_identical(reference_db, tmp_path):
    """Default LocalCluster (2 processes) vs the external cluster: same rows, wall time aside."""
    db = tmp_path / "local.sqlite"
    proc = run_cli(campaign_argv(db, "--workers", "2"))
    assert proc.returncode == 0, proc.stderr
    assert_same_campaign(reference_db, db)
    with CampaignStore.open(db) as a, CampaignStore.open(reference_db) as b:
        assert a.content_hash() == b.content_hash()


def test_driver_sigkill_then_resume_equals_uninterrupted(reference_db, cluster, tmp_path):
    db = tmp_path / "killed.sqlite"
    proc = subprocess.Popen(campaign_argv(db, "--scheduler", cluster.address), cwd=ROOT,
                            env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + RUN_TIMEOUT_S
    while done_count(db) < 1:
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() < deadline
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    proc.stderr.close()
    at_kill = done_count(db)
    assert 1 <= at_kill < N, "the kill must land mid-run"
    # The interrupted database is consistent: done encounters have both rows, others none.
    con = sqlite3.connect(db)
    per = dict(con.execute("SELECT e.id, count(m.strategy) FROM encounters e LEFT JOIN "
                           "maneuvers m ON m.encounter_id = e.id GROUP BY e.id"))
    flags = dict(con.execute("SELECT id, done FROM encounters"))
    unfinished_runs = con.execute("SELECT count(*) FROM runs WHERE ended_utc IS NULL"
                                  ).fetchone()[0]
    con.close()
    assert all(per[i] == (2 if flags[i] else 0) for i in range(N))
    assert unfinished_runs == 1
    resumed = run_cli(campaign_argv(db, "--scheduler", cluster.address))
    assert resumed.returncode == 0, resumed.stderr
    assert f"{N - at_kill} solved now, {at_kill} before" in resumed.stdout
    assert_same_campaign(reference_db, db)


def test_worker_sigkill_is_rescheduled(reference_db, tmp_path):
    own = DaskProcesses(tmp_path, 2)
    try:
        db = tmp_path / "worker-killed.sqlite"
        proc = subprocess.Popen(campaign_argv(db, "--scheduler", own.address), cwd=ROOT,
                                env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while done_count(db) < 1:
            assert proc.poll() is None
            assert time.monotonic() < deadline
            time.sleep(0.02)
        # Kill a worker that is computing an encounter right now, and remember which one.
        from distributed import Client

        with Client(own.address, timeout="30s") as client:
            pids = client.run(os.getpid)
            busy = {addr: keys for addr, keys in client.processing().items() if keys}
        assert busy, "no worker was busy"
        addr, keys = next(iter(busy.items()))
        victim = next(p for p in own.workers if p.pid == pids[addr])
        lost_ids = {int(str(k).split("-")[2]) for k in keys}
        os.kill(victim.pid, signal.SIGKILL)
        victim.wait()
        _, err = proc.communicate(timeout=RUN_TIMEOUT_S)
        assert proc.returncode == 0, err
        assert done_count(db) == N
        con = sqlite3.connect(db)
        assert con.execute("SELECT count(*) FROM failures").fetchone()[0] == 0
        finished_by = dict(con.execute("SELECT id, worker FROM encounters"))
        con.close()
        # The lost task was recomputed by the surviving worker (a task finishing in the few ms
        # between the query and the kill would legitimately stay the victim's, hence "any").
        assert any(not finished_by[i].endswith(f":{victim.pid}") for i in lost_ids)
        assert_same_campaign(reference_db, db)
    finally:
        own.close()


# ----------------------------------------------------------------------------------------------
# Refusals
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize(("flags", "message"), [
    (["--n", "7"], "n=6, not 7"),
    (["--seed", "4"], "seed=3, not 4"),
    (["--solver", "ipopt"], "solver='pso', not 'ipopt'"),
])
def test_mismatched_parameters_are_refused(reference_db, tmp_path, capsys, flags, message):
    db = copy_db(reference_db, tmp_path / "m.sqlite")
    base = {"--n": str(N), "--seed": str(SEED), "--solver": "pso"}
    base[flags[0]] = flags[1]
    argv = ["campaign", "--db", str(db), "--no-progress"]
    for flag, value in base.items():
        argv += [flag, value]
    assert cli.main(argv) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: --db:") and message in err
    assert_same_campaign(reference_db, db)


def test_other_config_and_code_version_are_refused(reference_db, tmp_path, monkeypatch):
    db = copy_db(reference_db, tmp_path / "c.sqlite")
    with pytest.raises(CampaignError, match="config_hash"):
        runner.run_campaign(N, SEED, db, solver="pso",
                            config=DEFAULT_CONFIG.replace(pso_iterations=10),
                            progress=False)
    monkeypatch.setattr(runner, "code_version", lambda: "9.9.9+src.other")
    with pytest.raises(CampaignError, match="allow-code-change"):
        runner.run_campaign(N, SEED, db, solver="pso", progress=False)
    # With the flag the (already complete) campaign is accepted and the version is recorded.
    result = runner.run_campaign(N, SEED, db, solver="pso", progress=False,
                                 allow_code_change=True)
    assert result["solved"] == 0 and result["done"] == N
    with CampaignStore.open(db) as s:
        assert s.meta()["code_versions"][-1] == "9.9.9+src.other"
    assert_same_campaign(reference_db, db)


def test_foreign_files_are_refused(tmp_path, capsys):
    text = tmp_path / "notes.sqlite"
    text.write_text("not a database\n")
    foreign = tmp_path / "foreign.sqlite"
    con = sqlite3.connect(foreign)
    con.execute("CREATE TABLE t (x)")
    con.commit()
    con.close()
    for path, what in ((text, "not an SQLite file"), (foreign, "not a trace-ocp campaign")):
        for argv in (["campaign", "--n", "2", "--db", str(path), "--no-progress"],
                     ["dataset", "--db", str(path), "--out", str(tmp_path / "x.npz")]):
            assert cli.main(argv) == cli.EXIT_USAGE
            err = capsys.readouterr().err
            assert err.count("\n") == 1 and what in err, err
    assert text.read_text() == "not a database\n"
    assert cli.main(["dataset", "--db", str(tmp_path / "absent.sqlite"), "--out",
                     str(tmp_path / "x.npz")]) == cli.EXIT_USAGE
    assert "does not exist" in capsys.readouterr().err


def test_second_driver_is_refused(reference_db, tmp_path):
    db = copy_db(reference_db, tmp_path / "locked.sqlite")
    fd = os.open(db, os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        with pytest.raises(CampaignError, match="in use by another campaign driver"):
            runner.run_campaign(N, SEED, db, solver="pso", progress=False)
    finally:
        os.close(fd)


def test_bad_arguments(tmp_path, capsys):
    for argv, what in ((["--n", "0"], "--n"), (["--n", "100000"], "--n: at most 50000"),
                       (["--seed", "-1"], "--seed"),
                       (["--workers", "0"], "--workers"),
                       (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--workers")):
        assert cli.main(["campaign", "--db", str(tmp_path / "a.sqlite"), "--no-progress",
                         *argv]) == cli.EXIT_USAGE
        assert what in capsys.readouterr().err
    assert not (tmp_path / "a.sqlite").exists() or (tmp_path / "a.sqlite").stat().st_size == 0


def test_solve_one_returns_errors_instead_of_raising():
    doe = sample_encounters(1, 0)
    task = {"id": 0, "pso_seed": 1, "solver": "nonsense", "config": DEFAULT_CONFIG,
            "p": [doe.p_a[0].tolist(), doe.p_b[0].tolist()],
            "v": [doe.v_a[0].tolist(), doe.v_b[0].tolist()]}
    out = runner.solve_one(task)
    assert out["id"] == 0 and "--solver" in out["error"] and "maneuvers" not in out


# ----------------------------------------------------------------------------------------------
# Split, seeds
# ----------------------------------------------------------------------------------------------

def test_split_sizes_and_determinism():
    assert n_test_for(4271, DEFAULT_CONFIG) == 425
    assert n_test_for(100, DEFAULT_CONFIG) == 10
    assert n_test_for(2, DEFAULT_CONFIG) == 1 and n_test_for(1, DEFAULT_CONFIG) == 0
    full = split_labels(4271, 0, DEFAULT_CONFIG)
    assert np.sum(full == "test") == 425 and np.sum(full == "train") == 3846
    np.testing.assert_array_equal(full, split_labels(4271, 0, DEFAULT_CONFIG))
    assert not np.array_equal(full, split_labels(4271, 1, DEFAULT_CONFIG))


def test_pso_seeds_depend_on_campaign_seed_and_id_only():
    seeds = [pso_seed(5, i) for i in range(1000)]
    assert len(set(seeds)) == 1000
    assert seeds == [pso_seed(5, i) for i in range(1000)]
    assert pso_seed(6, 0) != pso_seed(5, 0)


# ----------------------------------------------------------------------------------------------
# Export and figures
# ----------------------------------------------------------------------------------------------

def test_export_round_trip(reference_db, tmp_path):
    npz, csv = tmp_path / "d.npz", tmp_path / "d.csv"
    assert cli.main(["dataset", "--db", str(reference_db), "--out", str(npz)]) == 0
    assert cli.main(["dataset", "--db", str(reference_db), "--out", str(csv)]) == 0
    a, pa = load_dataset(npz)
    b, pb = load_dataset(csv)
    assert pa["data_sha256"] == pb["data_sha256"]
    for key in (*store.DATASET_COLUMNS, "features"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert a["features"].shape == (N, 8)
    np.testing.assert_array_equal(a["features"], sample_encounters(N, SEED).model_inputs())
    man = {(m["encounter_id"], m["strategy"]): m for m in rows(reference_db, "maneuvers")}
    enc = rows(reference_db, "encounters")
    for i, e in enumerate(enc):
        assert a["label"][i] == e["chosen"]
        assert a["label_code"][i] == {"SC": 0, "DC": 1}[e["chosen"]]
        assert a["sc_delta_v_mps"][i] == man[(i, "SC")]["delta_v_mps"]
        assert a["dc_phi_deg"][i] == man[(i, "DC")]["phi_deg"]
        assert a["dc_min_separation_m"][i] == man[(i, "DC")]["min_separation_m"]
        assert a["split"][i] == e["split"]
    assert pa["campaign"]["n"] == N and pa["campaign"]["seed"] == SEED and pa["complete"]
    with CampaignStore.open(reference_db) as s:
        assert pa["db_content_sha256"] == s.content_hash()
    # Tampering is detected.
    text = csv.read_text().splitlines()
    cells = text[1].split(",")
    cells[text[0].split(",").index("dc_phi_deg")] = "1.0"
    csv.write_text("\n".join([text[0], ",".join(cells), *text[2:]]) + "\n")
    with pytest.raises(ValueError, match="data_sha256"):
        load_dataset(csv)


def test_partial_database_needs_allow_partial(reference_db, tmp_path, capsys):
    db = copy_db(reference_db, tmp_path / "p.sqlite")
    con = sqlite3.connect(db)
    con.execute("DELETE FROM maneuvers WHERE encounter_id = 2")
    con.execute("UPDATE encounters SET done = 0, chosen = NULL WHERE id = 2")
    con.commit()
    con.close()
    out = tmp_path / "p.npz"
    assert cli.main(["dataset", "--db", str(db), "--out", str(out)]) == cli.EXIT_USAGE
    assert "incomplete (5 of 6" in capsys.readouterr().err and not out.exists()
    assert cli.main(["dataset", "--db", str(db), "--out", str(out), "--allow-partial"]) == 0
    data, prov = load_dataset(out)
    assert prov["complete"] is False and prov["n_rows"] == 5
    assert list(data["id"]) == [0, 1, 3, 4, 5]


def test_figures_and_summary(reference_db, tmp_path):
    out = tmp_path / "figs"
    summary = make_figures(reference_db, out)
    names = {Path(f).name for f in summary["files"]}
    assert names == {"fig10_feasibility.png", "fig11_sc_energy.png", "fig12_dc_energy.png",
                     "fig13_sc_separation.png", "fig14_dc_separation.png",
                     "fig15_attributes.png", "summary.json"}
    for f in summary["files"]:
        assert Path(f).stat().st_size > 1000
    man = rows(reference_db, "maneuvers")
    enc = rows(reference_db, "encounters")
    feas = {(m["encounter_id"], m["strategy"]): m["feasible"] for m in man}
    either = [feas[(i, "SC")] or feas[(i, "DC")] for i in range(N)]
    assert summary["feasible_pct"] == pytest.approx(100.0 * np.mean(either))
    dc_inc = [m["energy_increase_pct"] for m in man if m["strategy"] == "DC"]
    assert summary["dc_max_energy_increase_pct"] == pytest.approx(max(dc_inc))
    assert summary["dc_median_energy_increase_pct"] == pytest.approx(float(np.median(dc_inc)))
    counts = {k: sum(e["chosen"] == k for e in enc) for k in ("SC", "DC")}
    assert summary["label_counts"] == {k: v for k, v in counts.items() if v}
    assert sum(r["n"] for r in summary["feasibility_by_angle_pct"].values()) == N
    assert json.loads((out / "summary.json").read_text())["feasible_pct"] == summary[
        "feasible_pct"]
    assert summary["run_wall_s"] > 0 and math.isfinite(summary["run_wall_s"])


def test_angle_bins():
    np.testing.assert_array_equal(angle_bin(np.array([0.0, 44.9, 45.0, 90.0, 134.9, 135.0,
                                                      180.0])), [0, 0, 1, 2, 2, 3, 3])


# ----------------------------------------------------------------------------------------------
# AC as a third strategy (schema 2, data-set format 2)
# ----------------------------------------------------------------------------------------------

N_AC = 4


@pytest.fixture(scope="module")
def planar_and_ac_dbs(cluster, tmp_path_factory) -> tuple[Path, Path]:
    """The same small DoE labelled with SC/DC and with SC/DC/AC (boundary method, on the
    session's cluster)."""
    root = tmp_path_factory.mktemp("ac")
    planar, ac = root / "planar.sqlite", root / "ac.sqlite"
    for db, strategies in ((planar, ["SC", "DC"]), (ac, ["SC", "DC", "AC"])):
        result = runner.run_campaign(N_AC, SEED, db, solver="boundary",
                                     scheduler=cluster.address, progress=False,
                                     strategies=strategies)
        assert result["done"] == N_AC and result["failed_pending"] == 0
    return planar, ac


def test_ac_campaign_labels_the_best_of_three(planar_and_ac_dbs, tmp_path):
    from trace_ocp.dataset import DATASET_FORMAT_VERSION, LABEL_CODES, strategies_of
    from trace_ocp.maneuvers.waypoints import attribute_bounds, plan
    from trace_ocp.scenario import LEVEL_ALTITUDE_M
    from trace_ocp.sim.flight import fly_plan

    planar, ac = planar_and_ac_dbs
    out = tmp_path / "ac.npz"
    assert cli.main(["dataset", "--db", str(ac), "--out", str(out)]) == 0
    cols, prov = load_dataset(out)
    assert strategies_of(prov) == ("SC", "DC", "AC")
    assert prov["format_version"] == DATASET_FORMAT_VERSION
    man = {(m["encounter_id"], m["strategy"]): m for m in rows(ac, "maneuvers")}
    flat = {(m["encounter_id"], m["strategy"]): m for m in rows(planar, "maneuvers")}
    enc = sample_encounters(N_AC, SEED)
    for i in range(N_AC):
        outcomes = {s: Outcome(man[(i, s)]["energy_J"], man[(i, s)]["min_separation_m"],
                               man[(i, s)]["max_speed_mps"]) for s in ("SC", "DC", "AC")}
        assert cols["label"][i] == label(outcomes) == rows(ac, "encounters")[i]["chosen"]
        assert cols["label_code"][i] == LABEL_CODES[cols["label"][i]]
        assert cols["ac_psi_deg"][i] == man[(i, "AC")]["psi_deg"]
        assert man[(i, "AC")]["delta_v_mps"] is None and man[(i, "AC")]["phi_deg"] is None
        # Lifting the encounter to 10 m changes nothing for SC and DC (no ground effect).
        for s in ("SC", "DC"):
            for key in ("t2_s", "energy_J", "min_separation_m"):
                assert man[(i, s)][key] == pytest.approx(flat[(i, s)][key], rel=1e-9), (s, key)
        # The stored AC row is what its (t2, ψ) flies: A climbs, B descends, at 10 m.
        p = np.stack([enc.p_a[i], enc.p_b[i]])
        v = np.stack([enc.v_a[i], enc.v_b[i]])
        p3 = np.column_stack([p, np.full(2, LEVEL_ALTITUDE_M)])
        v3 = np.column_stack([v, np.zeros(2)])
        psi = math.radians(man[(i, "AC")]["psi_deg"])
        assert 0.0 <= psi <= attribute_bounds("AC", v3)[1]
        flight = fly_plan(plan("AC", p3, v3, rows(ac, "encounters")[i]["t_col_s"],
                               man[(i, "AC")]["t2_s"], psi), record=False)
        assert flight.energy_J[0].sum() == pytest.approx(man[(i, "AC")]["energy_J"], rel=1e-12)
        assert flight.min_separation_m[0] == pytest.approx(man[(i, "AC")]["min_separation_m"],
                                                          abs=1e-9)


def test_schema_1_database_is_read_and_migrated_on_resume(planar_and_ac_dbs, tmp_path):
    planar, _ = planar_and_ac_dbs
    old = copy_db(planar, tmp_path / "old.sqlite")
    con = sqlite3.connect(old)
    for column in ("psi_deg", *store.BUMP_COLUMNS):  # what schema 1 wrote
        con.execute(f"ALTER TABLE maneuvers DROP COLUMN {column}")
    con.execute("UPDATE campaign SET value = '1' WHERE key = 'schema_version'")
    con.execute("PRAGMA user_version = 1")
    con.commit()
    con.close()
    new_out, old_out = tmp_path / "new.npz", tmp_path / "old.npz"
    assert cli.main(["dataset", "--db", str(planar), "--out", str(new_out)]) == 0
    assert cli.main(["dataset", "--db", str(old), "--out", str(old_out)]) == 0  # read as is
    assert load_dataset(old_out)[1]["data_sha256"] == load_dataset(new_out)[1]["data_sha256"]
    con = sqlite3.connect(old)
    assert con.execute("PRAGMA user_version").fetchone()[0] == 1  # a reader changes nothing
    con.close()
    result = runner.run_campaign(N_AC, SEED, old, solver="boundary", workers=1, progress=False)
    assert result["solved"] == 0 and result["done"] == N_AC
    con = sqlite3.connect(old)
    assert con.execute("PRAGMA user_version").fetchone()[0] == store.SCHEMA_VERSION
    columns = [r[1] for r in con.execute("PRAGMA table_info(maneuvers)")]
    assert {"psi_deg", *store.BUMP_COLUMNS} <= set(columns)
    con.close()
    assert_same_campaign(old, planar)


@pytest.fixture(scope="module")
def bump_db(cluster, tmp_path_factory) -> Path:
    """The planar fixture's DoE labelled with SC, DC and the bump (BP)."""
    db = tmp_path_factory.mktemp("bump") / "bump.sqlite"
    result = runner.run_campaign(N_AC, SEED, db, solver="boundary", scheduler=cluster.address,
                                 progress=False, strategies=["BP", "SC", "DC"])
    assert result["done"] == N_AC and result["failed_pending"] == 0
    return db


def test_bump_campaign_labels_the_best_of_three(planar_and_ac_dbs, bump_db, tmp_path):
    """The bump rows re-fly bit for bit from their stored parameters, the label is the
    constrained-dominance best of the three, and SC/DC are those of the SC/DC campaign."""
    from trace_ocp.dataset import BUMP_SOLVERS, DATASET_COLUMNS, LABEL_CODES, strategies_of
    from trace_ocp.maneuvers.bump import BumpParams
    from trace_ocp.sim.bump import bump_problem, fly_bump, off_path_m

    planar, _ = planar_and_ac_dbs
    out, flat_out = tmp_path / "bump.npz", tmp_path / "flat.npz"
    assert cli.main(["dataset", "--db", str(bump_db), "--out", str(out)]) == 0
    assert cli.main(["dataset", "--db", str(planar), "--out", str(flat_out)]) == 0
    cols, prov = load_dataset(out)
    flat, _ = load_dataset(flat_out)
    assert strategies_of(prov) == ("SC", "DC", "BP")
    for name in DATASET_COLUMNS:
        if name not in ("label", "label_code"):
            np.testing.assert_array_equal(cols[name], flat[name], err_msg=name)
    man = {(m["encounter_id"], m["strategy"]): m for m in rows(bump_db, "maneuvers")}
    enc = sample_encounters(N_AC, SEED)
    for i in range(N_AC):
        bp = man[(i, "BP")]
        assert bp["solver"] == BUMP_SOLVERS["boundary"]
        params = BumpParams(bp["t_peak_s"], bp["t_end_s"], bp["lateral_m"], bp["split"])
        problem = bump_problem(np.stack([enc.p_a[i], enc.p_b[i]]),
                               np.stack([enc.v_a[i], enc.v_b[i]]))
        assert bp["t2_s"] == problem.t_start_s
        problem.check(params)
        flight = fly_bump(problem, params.array(), record=True)
        assert float(flight.energy_J[0].sum()) == bp["energy_J"]
        assert float(flight.min_separation_m[0]) == bp["min_separation_m"]
        assert bool(bp["feasible"]) == (bp["min_separation_m"] >= DEFAULT_CONFIG.d_safe_m)
        # Back on the original path and schedule at the horizon (the family's definition).
        extra = json.loads(bp["extra_json"])
        assert extra["off_path_m"] == pytest.approx(float(off_path_m(problem, flight)[0]))
        assert extra["off_path_m"] < 0.05
        outcomes = {s: Outcome(man[(i, s)]["energy_J"] if man[(i, s)]["energy_J"] is not None
                               else math.inf, man[(i, s)]["min_separation_m"],
                               man[(i, s)]["max_speed_mps"] or math.inf)
                    for s in ("SC", "DC", "BP")}
        assert cols["label"][i] == label(outcomes)
        assert cols["label_code"][i] == LABEL_CODES[cols["label"][i]]
        assert cols["bp_lateral_m"][i] == bp["lateral_m"]


def test_bump_needs_a_waypoint_strategy_beside_it():
    with pytest.raises(ValueError, match="--strategies: BP needs"):
        runner.check_strategies(["BP"])
    assert runner.check_strategies(["bp", "dc"]) == ("DC", "BP")


def test_bump_solver_names_match_the_solvers():
    from trace_ocp.dataset import BUMP_SOLVERS
    from trace_ocp.optimize.flown.bump import SOLVER_NAME as IPOPT_NAME
    from trace_ocp.optimize.pso.bump import SOLVER_NAME as PSO_NAME

    assert set(BUMP_SOLVERS) == set(runner.SOLVER_CHOICES)
    assert set(BUMP_SOLVERS.values()) == {IPOPT_NAME, PSO_NAME}
    assert BUMP_SOLVERS["pso"] == PSO_NAME


def test_bad_strategies_are_refused_by_name(tmp_path):
    for bad in (["SC", "XX"], [], ["DC", "DC"], "SC"):
        with pytest.raises(ValueError, match="--strategies"):
            runner.run_campaign(N_AC, SEED, tmp_path / "x.sqlite", progress=False,
                                strategies=bad)
    assert not (tmp_path / "x.sqlite").exists()


def test_third_option_by_hand():
    """campaign.figures.third_option on four encounters whose figures are worked out by hand."""
    from trace_ocp.campaign.figures import third_option

    inf = math.inf
    cols = {  # 10° and 100° (bins 0 and 2), 170° twice (bin 3)
        "approach_angle_deg": np.array([10.0, 100.0, 170.0, 170.0]),
        "sc_feasible": np.array([True, False, False, False]),
        "dc_feasible": np.array([True, True, False, False]),
        "ac_feasible": np.array([True, True, True, False]),
        "sc_energy_increase_pct": np.array([0.30, 0.50, 0.90, inf]),
        "dc_energy_increase_pct": np.array([0.10, 0.20, 0.40, 0.70]),
        "ac_energy_increase_pct": np.array([0.05, 0.30, 0.02, 0.01]),
        "label": np.array(["AC", "DC", "AC", "DC"]),
    }
    out = third_option(cols)
    a = out["all"]
    # Two strategies: encounters 0 and 1 feasible (cheapest 0.10 and 0.20); three: 0, 1, 2.
    assert a["n"] == 4 and a["feasible_two_pct"] == 50.0 and a["feasible_three_pct"] == 75.0
    # Medians over the encounters feasible with two: [0.10, 0.20] and [0.05, 0.20].
    assert a["median_increase_two_pct"] == pytest.approx(0.15)
    assert a["median_increase_three_pct"] == pytest.approx(0.125)
    assert a["ac_chosen_pct"] == 50.0
    by = out["by_angle"]
    names = list(by)
    assert [by[k]["n"] for k in names] == [1, 0, 1, 2]
    assert by[names[1]] == {"n": 0}
    last = by[names[3]]
    assert last["feasible_two_pct"] == 0.0 and last["feasible_three_pct"] == 50.0
    assert last["median_increase_two_pct"] is None and last["ac_chosen_pct"] == 50.0


# ----------------------------------------------------------------------------------------------
# First sight: a DoE whose t_col varies (--t-col-range)
# ----------------------------------------------------------------------------------------------

N_TCOL, T_RANGE = 8, (2.5, 10.0)


@pytest.fixture(scope="module")
def tcol_db(cluster, tmp_path_factory) -> Path:
    """A small SC/DC campaign whose first sight spans 2.5–10 s (boundary method; seed 0's
    eight encounters need no IPOPT fallback, whose NLP is built per horizon)."""
    db = tmp_path_factory.mktemp("tcol") / "tcol.sqlite"
    result = runner.run_campaign(N_TCOL, 0, db, scheduler=cluster.address, progress=False,
                                 strategies=["SC", "DC"], t_col_range_s=T_RANGE)
    assert result["done"] == N_TCOL and result["failed_pending"] == 0
    return db


def test_t_col_range_campaign_exports_each_rows_first_sight(tcol_db, tmp_path):
    out = tmp_path / "tcol.csv"
    assert cli.main(["dataset", "--db", str(tcol_db), "--out", str(out)]) == 0
    cols, prov = load_dataset(out)
    doe = sample_encounters(N_TCOL, 0, t_col_range_s=T_RANGE)
    np.testing.assert_array_equal(cols["features"], doe.model_inputs())
    np.testing.assert_allclose(cols["t_col_s"], doe.row_t_col_s, rtol=0, atol=1e-9)
    assert doe.row_t_col_s.max() > 8.0 and doe.row_t_col_s.min() < 4.0  # both sides of 5 s
    assert prov["campaign"]["t_col_range_s"] == list(T_RANGE) and prov["format_version"] == 4
    with CampaignStore.open(tcol_db) as s:
        assert s.meta()["t_col_range_s"] == list(T_RANGE)
    # Each row labelled on its own horizon: the late ones' optima end before their t5.
    for i in np.flatnonzero(doe.row_t_col_s > 7.0):
        scenario = Scenario(np.stack([doe.p_a[i], doe.p_b[i]]),
                            np.stack([doe.v_a[i], doe.v_b[i]]))
        cfg = runner.first_sight_config(scenario, DEFAULT_CONFIG)
        assert cfg.horizon_s > DEFAULT_CONFIG.horizon_s
        for s in ("sc", "dc"):
            lo, hi = t2_bounds(doe.row_t_col_s[i], cfg)
            assert lo - 1e-9 <= cols[f"{s}_t2_s"][i] <= hi + 1e-9


def test_a_campaign_refuses_another_t_col_range(tcol_db, reference_db, tmp_path, capsys):
    db = copy_db(tcol_db, tmp_path / "r.sqlite")
    for other in (None, (2.5, 9.0)):
        with pytest.raises(CampaignError, match=r"t_col_range_s=\[2.5, 10.0\], not"):
            runner.run_campaign(N_TCOL, 0, db, progress=False, strategies=["SC", "DC"],
                                t_col_range_s=other)
    argv = ["campaign", "--n", str(N_TCOL), "--seed", "0", "--db", str(db), "--no-progress"]
    assert cli.main(argv) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "t_col_range_s=[2.5, 10.0], not [5.0, 5.0]" in err
    assert_same_campaign(tcol_db, db)
    # A database from before the key holds the fixed t_col of its config: a range is refused,
    # the fixed one (implied or given) resumes it.
    old = copy_db(reference_db, tmp_path / "old.sqlite")
    con = sqlite3.connect(old)
    con.execute("DELETE FROM campaign WHERE key = 't_col_range_s'")
    con.commit()
    con.close()
    with pytest.raises(CampaignError, match=r"t_col_range_s=\[5.0, 5.0\], not \[2.5, 10.0\]"):
        runner.run_campaign(N, SEED, old, solver="pso", progress=False, t_col_range_s=T_RANGE)
    for fixed in (None, (5.0, 5.0)):
        result = runner.run_campaign(N, SEED, old, solver="pso", progress=False,
                                     t_col_range_s=fixed)
        assert result["solved"] == 0 and result["done"] == N


@pytest.mark.parametrize("values", [["3", "2"], ["0.1", "5"], ["2.5", "11"], ["nan", "5"],
                                    ["x", "5"], ["5"]])
def test_bad_t_col_range_is_one_line_naming_the_flag(tmp_path, capsys, values):
    db = tmp_path / "b.sqlite"
    argv = ["campaign", "--n", "4", "--db", str(db), "--no-progress", "--t-col-range", *values]
    assert cli.main(argv) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--t-col-range" in err, err
    assert not db.exists()
