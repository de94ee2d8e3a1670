"""The test-split evaluation of a first-sight data set (the default set's): each encounter
decided and flown on its own horizon (trace_ocp.decide.evaluate.horizons), and the split flown
in flight. Fast tests use a dozen test encounters spread over every horizon; the whole
`evaluate` of the default set (≈ 2 min) is marked slow."""

import dataclasses
import json

import numpy as np
import pytest

from trace_ocp.cli import main
from trace_ocp.cli.learned import DATA_DIR
from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.dataset import LABEL_CODES, load_dataset
from trace_ocp.decide.decide import DEFAULT_POLICY, decide_batch
from trace_ocp.decide.evaluate import (
    DatasetOptimum,
    accuracy_tables,
    closed_loop,
    encounters,
    reciprocity_report,
)
from trace_ocp.decide.evaluate.horizons import horizon_groups, merge_rows
from trace_ocp.decide.evaluate.inflight import in_flight_study
from trace_ocp.decide.evaluate.report import in_flight_text
from trace_ocp.decide.loop import Sensing, fly_in_flight
from trace_ocp.learn import DecisionModels
from trace_ocp.learn.persist import DEFAULT_MODEL_DIR, SCDC_MODEL_DIRS

# The SC/DC set of the same first-sight DoE.
SCDC_TCOL_DIR = SCDC_MODEL_DIRS[1]

# Two encounters per horizon group of the test split (12 s … 17 s), and two DC labels.
PER_GROUP = 2


@pytest.fixture(scope="module")
def models():
    return DecisionModels.load(DEFAULT_MODEL_DIR)


@pytest.fixture(scope="module")
def table(models):
    columns, _ = load_dataset(DATA_DIR / models.manifest["data"]["file"])
    t = encounters(columns, "test")
    rows = [r[:PER_GROUP] for _, r in horizon_groups(t.t_col_s, len(t), DEFAULT_CONFIG)]
    # And the first DC labels (the waypoint rows beside the bumps).
    rows.append(np.flatnonzero(t.label == LABEL_CODES["DC"])[:PER_GROUP])
    return t.subset(np.unique(np.concatenate(rows)))


def test_horizon_groups_follow_for_t_col():
    t = np.array([2.7, 5.0, 5.2, 6.0, 6.01, 9.99, 10.0, np.nan])
    groups = horizon_groups(t, t.size, DEFAULT_CONFIG)
    assert groups[0][0] is DEFAULT_CONFIG and groups[0][1].tolist() == [0, 1, 7]
    assert sorted(np.concatenate([r for _, r in groups]).tolist()) == list(range(t.size))
    for cfg, rows in groups[1:]:
        assert all(cfg.horizon_s == DEFAULT_CONFIG.for_t_col(float(t[r])).horizon_s
                   for r in rows)
    assert [c.horizon_s for c, _ in groups] == pytest.approx([12.0, 13.0, 14.0, 17.0], abs=1e-9)
    (cfg, rows), = horizon_groups(None, 3, DEFAULT_CONFIG)
    assert cfg is DEFAULT_CONFIG and rows.tolist() == [0, 1, 2]
    with pytest.raises(ValueError, match="t_col_s"):
        horizon_groups(t[:3], 4, DEFAULT_CONFIG)


def test_the_split_spans_every_first_sight_horizon(table):
    horizons = sorted(c.horizon_s for c, _ in horizon_groups(table.t_col_s, len(table),
                                                             DEFAULT_CONFIG))
    assert horizons == pytest.approx([12.0, 13.0, 14.0, 15.0, 16.0, 17.0], abs=1e-9)


def test_merged_decisions_are_their_rows_bit_for_bit(table, models):
    """Decisions taken apart by rows and merged back (here the waypoint rows of the SC/DC set
    on the even rows, the default set's bumps on the odd): every row is its source's, and so is
    its reference (data moved, not recomputed)."""
    p, v = table.positions_m, table.velocities_mps
    cfg = DEFAULT_CONFIG.for_t_col(float(table.t_col_s.max()))
    bumps = decide_batch(p[:, 0], v[:, 0], p[:, 1], v[:, 1], models.with_config(cfg), cfg,
                         DEFAULT_POLICY)
    waypoints = decide_batch(p[:, 0], v[:, 0], p[:, 1], v[:, 1],
                             DecisionModels.load(SCDC_TCOL_DIR).with_config(cfg), cfg,
                             DEFAULT_POLICY)
    assert waypoints.waypoint_rows.all() and bumps.bumping.any()
    n = len(table)
    even = np.arange(n) % 2 == 0
    groups = [(cfg, np.flatnonzero(even)), (cfg, np.flatnonzero(~even))]
    merged = merge_rows([waypoints.take(groups[0][1]), bumps.take(groups[1][1])], groups, n)
    for f in dataclasses.fields(bumps):
        a, b = getattr(waypoints, f.name), getattr(bumps, f.name)
        if isinstance(a, np.ndarray):
            want = np.where(even.reshape(-1, *([1] * (a.ndim - 1))), a, b)
            np.testing.assert_array_equal(getattr(merged, f.name), want, err_msg=f.name)
    assert merged.notes == tuple(waypoints.notes[i] if even[i] else bumps.notes[i]
                                 for i in range(n))
    t = np.linspace(0.0, cfg.horizon_s, 41)
    for x, y, z in zip(waypoints.reference(t), bumps.reference(t), merged.reference(t),
                       strict=True):
        np.testing.assert_array_equal(z, np.where(even[:, None, None], x, y))
    # Three groups of one batch: the batch itself.
    thirds = [(cfg, np.flatnonzero(np.arange(n) % 3 == k)) for k in range(3)]
    again = merge_rows([waypoints.take(r) for _, r in thirds], thirds, n)
    for x, y in zip(waypoints.reference(t), again.reference(t), strict=True):
        np.testing.assert_array_equal(x, y)


def test_dataset_optimum_flies_its_labels_on_their_own_horizons(table):
    """The reference row: every label's optimum flown on the horizon it was labelled on
    reproduces the data set's energy increase (on one horizon for all, the bump's optimum
    would leave the box of the other horizons)."""
    loop = closed_loop(table, DatasetOptimum(table))
    np.testing.assert_allclose(loop.energy_increase_pct, table.optimum_energy_increase_pct,
                               rtol=0, atol=1e-9)


def test_learned_closed_loop_by_horizon(table, models):
    loop = closed_loop(table, models)
    assert np.all(np.isfinite(loop.energy_increase_pct))
    assert np.array_equal(loop.first.strategy, loop.second.strategy)  # exact views
    assert loop.success.all()
    # One group flown alone gives its rows of the merged loop (a smaller batch of the same
    # simulator: compared to 1e-9).
    _, rows = horizon_groups(table.t_col_s, len(table), DEFAULT_CONFIG)[-1]
    alone = closed_loop(table.subset(rows), models)
    np.testing.assert_allclose(alone.min_separation_m, loop.min_separation_m[rows], rtol=1e-9)
    np.testing.assert_allclose(alone.energy_increase_pct, loop.energy_increase_pct[rows],
                               rtol=1e-9, atol=1e-12)


def test_accuracy_and_reciprocity_by_horizon(table, models):
    tables = accuracy_tables(table, models)
    scores = {r["output"]: r["test_accuracy_pct"] for r in tables["rows"]}
    assert scores["strategy"] is not None and scores["bp_t_end_s"] is not None
    rec = reciprocity_report(table.positions_m, table.velocities_mps, models,
                             t_col_s=table.t_col_s)
    for name, r in rec.items():
        assert r["pass_pct"] == 100.0, name


def test_in_flight_study_rows(table, models):
    few = table.subset(np.arange(4))
    rows = in_flight_study(few, models, seeds=(3,), levels=((0.1, 0.1),))
    json.dumps(rows)
    assert [(r["method"], r["sensing"]["sigma_position_m"], r["sensing"]["sigma_velocity_mps"])
            for r in rows] == [("trace", 0.0, 0.0), ("trace", 0.1, 0.1)]
    assert all(r["n"] == 4 and r["sensing"]["rate_hz"] == 10.0 for r in rows)
    assert all(r["below_d_col"] == len(r["failures"]) for r in rows)
    direct = fly_in_flight(few.positions_m, few.velocities_mps, models,
                           sensing=Sensing(0.1, 0.1), seed=3)
    assert rows[1]["min_separation_m"] == float(direct.min_separation_m.min())
    assert "in flight" in "\n".join(in_flight_text(rows))


def test_in_flight_study_through_the_c(table, models):
    """`evaluate --backend c`: the split's in-flight rows flown by the generated C loop are
    the Python loop's (min separation within 1e-6 m, the same failures and re-decisions)."""
    few = table.subset(np.arange(6))
    kw = {"seeds": (3,), "levels": ((0.1, 0.1),)}
    py = in_flight_study(few, models, **kw)
    cc = in_flight_study(few, models, backend="c", **kw)
    assert [r["backend"] for r in cc] == ["c", "c"] and py[0]["backend"] == "python"
    for a, b in zip(py, cc, strict=True):
        assert abs(a["min_separation_m"] - b["min_separation_m"]) <= 1e-6
        assert (a["below_d_col"], a["redecisions"]) == (b["below_d_col"], b["redecisions"])


@pytest.mark.slow
def test_cli_evaluate_default_set(tmp_path, capsys):
    out = tmp_path / "e.json"
    assert main(["evaluate", "--json", str(out), "--no-progress"]) == 0
    result = json.loads(out.read_text())
    assert result["closed_loop"]["n"] == 425 and result["closed_loop"]["success_pct"] == 100.0
    assert result["in_flight"][0]["below_d_col"] == 0
    assert "in flight" in capsys.readouterr().out
