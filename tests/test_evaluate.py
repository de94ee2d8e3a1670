"""Closed-loop evaluation (trace_ocp.decide.evaluate) and `python -m trace_ocp evaluate`.

Fast tests use a handful of test encounters; the full 425-encounter evaluation is marked slow.
"""

import json

import numpy as np
import pytest

from trace_ocp.cli import main
from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.dataset import LABEL_CODES, load_dataset
from trace_ocp.decide.decide import ROBUST_POLICY
from trace_ocp.decide.evaluate import (
    PAPER_CV_ACCURACY_PCT,
    PAPER_TEST_ACCURACY_PCT,
    DatasetOptimum,
    accuracy_tables,
    agreement,
    closed_loop,
    encounters,
    evaluation_text,
    failures,
    loop_summary,
    noisy_views,
    run_evaluation,
    tie_encounters,
    transformed,
)
from trace_ocp.encounter import designate_batch, detect_batch
from trace_ocp.learn import DecisionModels
from trace_ocp.learn.persist import SCDC_MODEL_DIR

DATA = "data/trace-doe-4271-seed0.npz"


@pytest.fixture(scope="module")
def columns():
    return load_dataset(DATA)


@pytest.fixture(scope="module")
def models():
    return DecisionModels.load(SCDC_MODEL_DIR)


@pytest.fixture(scope="module")
def table(columns):
    t = encounters(columns[0], "test")
    sc = np.flatnonzero(t.label == LABEL_CODES["SC"])[:4]
    dc = np.flatnonzero(t.label == LABEL_CODES["DC"])[:6]
    # The one test encounter where the data set's optimum itself fails (neither feasible).
    worst = np.flatnonzero(~t.feasible["SC"] & ~t.feasible["DC"])[:1]
    return t.subset(np.concatenate([sc, dc, worst]))


def test_split_is_the_papers(columns):
    t = encounters(columns[0], "test")
    assert len(t) == DEFAULT_CONFIG.doe_n_test
    assert len(encounters(columns[0], "train")) == DEFAULT_CONFIG.doe_n_train
    with pytest.raises(ValueError, match="split"):
        encounters(columns[0], "validation")
    # Designation order in the data set, as the decision computes it.
    p, v = t.positions_m, t.velocities_mps
    assert not designate_batch(p[:, 0], v[:, 0], p[:, 1], v[:, 1]).swapped.any()


def test_dataset_optimum_closed_loop_reproduces_the_data_set(table):
    loop = closed_loop(table, DatasetOptimum(table))
    np.testing.assert_allclose(loop.energy_increase_pct, table.optimum_energy_increase_pct,
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(loop.regret_pp, 0.0, atol=1e-9)
    s = loop_summary(loop)
    # Neither strategy is feasible on the last encounter; the optimum still fails there.
    assert s["n_failures"] == len(failures(loop)) == int((~loop.success).sum())
    assert s["strategy_disagreements"] == 0


def test_dataset_optimum_refuses_unknown_states(table):
    oracle = DatasetOptimum(table)
    with pytest.raises(ValueError, match="not in the data set"):
        oracle.predict(table.positions_m[:1] + 1e-3, table.velocities_mps[:1], np.ones(1))


def test_learned_closed_loop_and_failures(table, models):
    loop = closed_loop(table, models)
    s = loop_summary(loop)
    assert s["n"] == len(table) and 0 <= s["success_pct"] <= 100
    assert s["strategy_disagreements"] == 0  # exact views: reciprocity
    assert np.all(np.isfinite(loop.energy_increase_pct))
    for f in failures(loop):
        assert f["min_separation_m"] < DEFAULT_CONFIG.d_col_m or f["lost_control"]
        json.dumps(f)


def test_noisy_views_are_seeded_and_unbiased(table):
    p, v = table.positions_m, table.velocities_mps
    exact = noisy_views(p, v, 0.0, 0.0, seed=5)
    np.testing.assert_array_equal(exact.other_positions_m, p[:, ::-1])
    a = noisy_views(p, v, 0.3, 0.1, seed=5)
    b = noisy_views(p, v, 0.3, 0.1, seed=5)
    c = noisy_views(p, v, 0.3, 0.1, seed=6)
    np.testing.assert_array_equal(a.other_positions_m, b.other_positions_m)
    assert not np.array_equal(a.other_positions_m, c.other_positions_m)
    big = np.repeat(p, 400, axis=0), np.repeat(v, 400, axis=0)
    n = noisy_views(*big, 0.3, 0.1, seed=1)
    dp = n.other_positions_m - big[0][:, ::-1]
    dv = n.other_velocities_mps - big[1][:, ::-1]
    assert dp.std() == pytest.approx(0.3, rel=0.03) and abs(dp.mean()) < 0.01
    assert dv.std() == pytest.approx(0.1, rel=0.03)
    with pytest.raises(ValueError, match="sigma_position_m"):
        noisy_views(p, v, -1.0, 0.0, seed=0)


def test_noise_makes_views_disagree_and_robust_policy_keeps_one_strategy(table, models):
    loop = closed_loop(table, models, sigma_position_m=0.3, sigma_velocity_mps=0.3, seed=2)
    a = agreement(loop.first, loop.second)
    assert a["n"] == len(table)
    # With σ 0.3 m the t_col estimates differ, so attributes differ too.
    assert a["any_discrete_disagree_pct"] > 0 or np.any(loop.first.t2_s != loop.second.t2_s) \
        or np.any(loop.first.attribute != loop.second.attribute)
    robust = closed_loop(table, models, sigma_position_m=0.3, sigma_velocity_mps=0.3, seed=2,
                         policy=ROBUST_POLICY)
    ra = agreement(robust.first, robust.second)
    # A count, not a float of two paths: the robust policy never flies SC, so two maneuvering
    # UAVs fly DC both, whatever each sees.
    assert ra["strategy_disagree_pct"] == 0.0
    assert ra["maneuver_disagree_pct"] <= a["maneuver_disagree_pct"]


def test_accuracy_tables(table, models):
    t = accuracy_tables(table, models)
    rows = {r["output"]: r for r in t["rows"]}
    assert set(rows) == {"strategy", "sc_t2_s", "sc_delta_v_mps", "dc_t2_s", "dc_phi_rad"}
    # Paper numbers as printed in Tables 5 and 6.
    assert rows["strategy"]["paper_test_accuracy_pct"] == 87.5
    assert PAPER_CV_ACCURACY_PCT["classifier"] == 87.6
    assert sorted(PAPER_TEST_ACCURACY_PCT.values()) == [87.5, 90.7, 94.7, 96.2, 97.6]
    # The classifier row is % correct, recomputed independently here.
    p, v = table.positions_m, table.velocities_mps
    det = detect_batch(p[:, 0], v[:, 0], p[:, 1], v[:, 1])
    pred = models.with_margin(None).predict(p, v, det.t_col)
    assert rows["strategy"]["test_accuracy_pct"] == pytest.approx(
        100 * np.mean(pred.strategy == table.label))
    conf = np.array(t["confusion"])
    assert conf.sum() == len(table) and np.trace(conf) == np.sum(pred.strategy == table.label)
    # SPEC.md accuracy of φ: 100 − MAE/30°, over the DC-feasible rows.
    ok = table.feasible["DC"]
    mae = np.mean(np.abs(pred.dc_phi_rad[ok] - table.attribute["DC"][ok]))
    assert rows["dc_phi_rad"]["test_accuracy_pct"] == pytest.approx(
        100 - 100 * mae / np.deg2rad(30.0))


def test_transformed_copies():
    p, v = tie_encounters()
    assert p.shape == (112, 2, 2)
    det = detect_batch(p[:, 0], v[:, 0], p[:, 1], v[:, 1])
    assert det.collision.all()
    r90 = transformed(p, v, "rotated90", seed=0)
    np.testing.assert_array_equal(np.linalg.norm(r90[1], axis=2), np.linalg.norm(v, axis=2))
    mp, mv = transformed(p, v, "mirrored")
    des = designate_batch(p[:, 0], v[:, 0], p[:, 1], v[:, 1])
    mdes = designate_batch(mp[:, 0], mv[:, 0], mp[:, 1], mv[:, 1])
    heads = ~des.tie_broken
    assert np.all(des.a_index[heads] != mdes.a_index[heads])
    with pytest.raises(ValueError, match="kind"):
        transformed(p, v, "sheared")


def test_cli_evaluate_bad_input(capsys, tmp_path):
    assert main(["evaluate", "--data", str(tmp_path / "none.npz")]) == 2
    assert "--data" in capsys.readouterr().err
    assert main(["evaluate", "--models", str(tmp_path)]) == 2
    assert "--models" in capsys.readouterr().err
    assert main(["evaluate", "--seed", "-1"]) == 2
    assert "--seed" in capsys.readouterr().err


@pytest.mark.slow
def test_full_evaluation(columns, models, tmp_path):
    """The whole evaluation on the 425 test encounters (≈ 30 s)."""
    cols, prov = columns
    # The split in flight: tests/test_evaluate_first_sight.py.
    result = run_evaluation(models, cols, prov, plots=tmp_path, progress=False, in_flight=False)
    json.dumps(result)
    assert result["closed_loop"]["n"] == 425
    for name, rec in result["reciprocity"].items():
        assert rec["pass_pct"] == 100.0, name
    ref = result["dataset_optimum"]
    assert ref["success_pct"] >= 99.5 and ref["p90_regret_pp"] == pytest.approx(0, abs=1e-9)
    assert len(result["plots"]) == 3 and all((tmp_path / p).exists() for p in result["plots"])
    assert "closed loop" in evaluation_text(result)
    # The committed models: the success target at the saved margin, and all four
    # closed-loop targets at some margin of the sweep (docs/learning.md "Safety margin").
    assert result["closed_loop"]["success_pct"] >= 99.5
    assert any(r["success_pct"] >= 99.5 and r["safe_pct"] >= 97.0
               and r["median_energy_increase_pct"] < 0.1 and r["p90_regret_pp"] < 0.05
               for r in result["margin_sweep"])


@pytest.mark.slow
def test_cli_evaluate(tmp_path, capsys):
    out = tmp_path / "e.json"
    # The SC/DC set at t_col = 5 s (the default set: tests/test_evaluate_first_sight.py).
    assert main(["evaluate", "--models", str(SCDC_MODEL_DIR), "--json", str(out),
                 "--no-progress"]) == 0
    assert "Tables 5-6" in capsys.readouterr().out
    assert json.loads(out.read_text())["closed_loop"]["n"] == 425
