"""AC as a learned third strategy (issue #12): K-strategy costs against hand-computed values,
the SC/DC path bit for bit as before on the committed models, the three-strategy model set
(outputs, AC fields, margin, ONNX parity, persistence), the decision lifted to 3-D and its
reciprocity, and `train` on a small three-strategy subset."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from trace_ocp.cli import main
from trace_ocp.dataset import LABEL_CODES, data_hash, dataset_columns, load_dataset, write_dataset
from trace_ocp.decide.decide import NO_MANEUVER, decide_both
from trace_ocp.decide.evaluate import (
    DatasetOptimum,
    closed_loop,
    decide_views,
    encounters,
    exact_views,
    reciprocity,
    same_encounters,
    strategy_comparison,
    transformed,
)
from trace_ocp.encounter import detect_batch
from trace_ocp.learn import DecisionModels
from trace_ocp.learn.features import dataset_pairs
from trace_ocp.learn.persist import SCDC_MODEL_DIR, manifest_strategies, model_outputs
from trace_ocp.learn.selection import (
    confusion,
    strategy_costs,
    unsafe_label_rows,
    unsafe_rows,
)
from trace_ocp.learn.zoo import (
    BUDGET,
    OUTPUTS,
    TOTAL_OPS,
    TOTAL_PARAMS,
    UNSAFE_COST,
    budget_for,
    outputs_for,
)
from trace_ocp.maneuvers.waypoints import Strategy, attribute_bounds
from trace_ocp.scenario import LEVEL_ALTITUDE_M, lift_states

ROOT = Path(__file__).resolve().parents[1]
DATA_2 = ROOT / "data" / "trace-doe-4271-seed0.npz"
DATA_3 = ROOT / "data" / "trace-doe-4271-seed0-ac.npz"
MODELS_3 = ROOT / "trace_ocp" / "learn" / "models-ac"
THREE = ("SC", "DC", "AC")
SC, DC, AC = (LABEL_CODES[s] for s in THREE)
N_TRAIN, N_TEST = 150, 40  # the small three-strategy subset of the train test
N_RECIPROCAL = 120  # test encounters whose decisions are checked for reciprocity


@pytest.fixture(scope="module")
def data3() -> tuple[dict[str, np.ndarray], dict]:
    return load_dataset(DATA_3)


@pytest.fixture(scope="module")
def models3() -> DecisionModels:
    return DecisionModels.load(MODELS_3)


# -- outputs, budget, manifest ------------------------------------------------------------

def test_outputs_and_budget_follow_the_strategies() -> None:
    assert outputs_for(("SC", "DC")) == OUTPUTS
    assert budget_for(("SC", "DC")) == BUDGET
    assert outputs_for(THREE) == (*OUTPUTS, "ac_t2_s", "ac_psi_rad")
    assert outputs_for(("AC", "SC", "DC")) == outputs_for(THREE)  # LABEL_CODES order
    b = budget_for(THREE)
    assert list(b) == list(outputs_for(THREE))
    assert sum(x[0] for x in b.values()) == TOTAL_PARAMS
    assert sum(x[1] for x in b.values()) == TOTAL_OPS
    assert b["ac_psi_rad"] == BUDGET["dc_phi_rad"] and b["ac_t2_s"] == BUDGET["dc_t2_s"]
    assert b["strategy"] == (11264, 3500)
    for bad in (("SC",), ("SC", "SC"), ("SC", "XX")):
        with pytest.raises(ValueError, match="strategies"):
            outputs_for(bad)


def test_manifest_without_strategies_is_sc_dc() -> None:
    assert manifest_strategies({}) == ("SC", "DC")
    assert manifest_strategies({"strategies": ["AC", "DC", "SC"]}) == THREE
    assert model_outputs({}) == OUTPUTS
    for bad in (["SC"], ["SC", "SC"], ["SC", "ZZ"], "SCDC"):
        with pytest.raises(ValueError, match="strategies"):
            manifest_strategies({"strategies": bad})


# -- costs against a hand-computed example ----------------------------------------------------

def _hand_cols() -> dict[str, np.ndarray]:
    # Five encounters; feasibility (SC, DC, AC) and energy increases in %.
    feas = np.array([[1, 1, 1], [0, 1, 1], [0, 0, 1], [1, 0, 0], [0, 0, 0]], dtype=bool)
    inc = np.array([[0.3, 0.2, 0.1], [9.0, 0.4, 0.1], [9.0, 9.0, 0.2], [0.5, 9.0, 9.0],
                    [1.0, 2.0, 3.0]])
    cols = {"label_code": np.array([AC, AC, AC, SC, SC])}
    for k, s in enumerate(("sc", "dc", "ac")):
        cols[f"{s}_feasible"] = feas[:, k]
        cols[f"{s}_energy_increase_pct"] = inc[:, k]
    return cols


def test_costs_by_hand() -> None:
    cols = _hand_cols()
    pred = np.array([DC, SC, DC, SC, DC])
    # Row 0: DC for AC, both feasible: cheap, regret 0.2 - 0.1. Row 1: SC infeasible, AC
    # feasible: unsafe. Row 2: DC infeasible, AC feasible: unsafe. Row 3: right. Row 4: wrong,
    # but the label is infeasible too: cheap (not unsafe), and no regret (infeasible pick).
    c = strategy_costs(pred, cols, THREE)
    assert c["n"] == 5 and c["accuracy_pct"] == pytest.approx(20.0)
    assert c["unsafe"] == 2 and c["infeasible_picks"] == 3
    assert c["score_pct"] == pytest.approx(100.0 * (1.0 - (2 + UNSAFE_COST * 2) / 5))
    # Feasible picks: rows 0 (0.1 pp) and 3 (0 pp).
    assert c["regret_median_pp"] == pytest.approx(0.05)
    assert c["regret_max_pp"] == pytest.approx(0.1)
    feas = np.stack([cols[f"{s}_feasible"] for s in ("sc", "dc", "ac")], axis=1)
    # Unsafe-prone rows: the label feasible and some other strategy not.
    assert unsafe_label_rows(cols["label_code"], feas, THREE).tolist() == [
        False, True, True, True, False]
    assert confusion(pred, cols["label_code"], THREE) == [[1, 1, 0], [0, 0, 0], [1, 2, 0]]


def test_two_strategy_costs_equal_the_old_rules() -> None:
    """On the committed SC/DC data set, the K-strategy functions with K = 2 equal the old
    closed-form two-class rules (copied here) bit for bit."""
    cols, _ = load_dataset(DATA_2)
    label, sc, dc = cols["label_code"], cols["sc_feasible"], cols["dc_feasible"]
    old_unsafe_rows = np.where(label == 0, ~dc & sc, ~sc & dc)
    assert np.array_equal(unsafe_rows(label, sc, dc), old_unsafe_rows)
    assert np.array_equal(unsafe_label_rows(label, np.stack([sc, dc], 1)), old_unsafe_rows)
    pred = np.random.default_rng(0).integers(0, 2, label.size)
    feas = np.stack([sc, dc], axis=1)
    inc = np.stack([cols["sc_energy_increase_pct"], cols["dc_energy_increase_pct"]], axis=1)
    rows = np.arange(pred.size)
    wrong = pred != label
    unsafe = wrong & ~feas[rows, pred] & feas[rows, 1 - pred]
    regret = inc[rows, pred] - inc[rows, label]
    ok = feas[rows, pred] & np.isfinite(regret)
    c = strategy_costs(pred, cols)
    assert c["unsafe"] == int(unsafe.sum())
    assert c["infeasible_picks"] == int((~feas[rows, pred]).sum())
    assert c["regret_p90_pp"] == float(np.percentile(regret[ok], 90))
    assert confusion(pred, label) == [[int(np.sum((label == i) & (pred == j))) for j in (0, 1)]
                                      for i in (0, 1)]


# -- the committed SC/DC models: unchanged ----------------------------------------------------

def test_committed_models_decide_as_before() -> None:
    """The committed models (no strategies entry) load as SC/DC and their prediction equals the
    two-strategy rule written out here (strategy pick, margin, clip), bit for bit."""
    models = DecisionModels.load(SCDC_MODEL_DIR)
    assert models.strategies == ("SC", "DC") and models.outputs == OUTPUTS
    assert set(models.margins) == {"sc_delta_v_mps", "dc_phi_rad"}
    cols, _ = load_dataset(DATA_2)
    p, v = dataset_pairs(cols)
    test = np.flatnonzero(cols["split"] == "test")
    p, v = p[test], v[test]
    pred = models.predict(p, v, 5.0)
    raw = models.raw_outputs(models.features(p, v))
    clf = models.estimators["strategy"]
    assert np.array_equal(raw["p_dc"], clf.predict_proba(
        models.features(p, v)[models.feature_sets["strategy"]])[:, 1])
    lo, hi = 0.1, np.inf  # t2 is the constant at its lower bound
    dv = np.array([np.clip(raw["sc_delta_v_mps"][i] + models.margins["sc_delta_v_mps"], 0.0,
                           attribute_bounds(Strategy.SC, v[i])[1]) for i in range(len(test))])
    phi = np.clip(raw["dc_phi_rad"] + models.margins["dc_phi_rad"], 0.0,
                  attribute_bounds(Strategy.DC, v[0])[1])
    is_sc = raw["strategy"] == SC
    assert np.array_equal(pred.strategy, raw["strategy"])
    assert np.array_equal(pred.attribute, np.where(is_sc, dv, phi))
    assert np.all(pred.t2_s >= lo) and np.all(pred.t2_s < hi)
    assert pred.ac_t2_s is None and pred.ac_psi_rad is None and pred.p_ac is None


# The committed models' predictions and decisions on the 425 test encounters as the code before
# issue #12's learning part computed them (main at 78b594a; regenerate only with that code:
# the file is the reference, not this branch's output). Strategies must agree exactly; the
# floats to 1e-12 relative, which a change of BLAS or CPU (1e-16-level rounding) keeps and any
# change of the decision breaks (the margins alone are 1e-2 of the attributes). On the machine
# that made the file they agreed bit for bit.
OLD_DECISIONS = Path(__file__).resolve().parent / "fixtures" / "committed_decisions.npz"


def test_committed_models_as_the_old_code() -> None:
    old = np.load(OLD_DECISIONS)
    models = DecisionModels.load(SCDC_MODEL_DIR)
    cols, _ = load_dataset(DATA_2)
    p, v = dataset_pairs(cols)
    test = cols["split"] == "test"
    pred = models.predict(p[test], v[test], 5.0)
    table = encounters(cols, "test")
    both = decide_both(table.positions_m, table.velocities_mps, models)
    new = {f"predict_{k}": getattr(pred, k) for k in (
        "strategy", "t2_s", "attribute", "p_dc", "sc_t2_s", "sc_delta_v_mps", "dc_t2_s",
        "dc_phi_rad")}
    new |= {f"decide_{k}": getattr(both, k) for k in (
        "strategy", "t2_s", "attribute", "times_s", "waypoints_m", "other_waypoints_m")}
    assert set(new) == set(old.files)
    for key, value in new.items():
        value = np.asarray(value)
        assert value.shape == old[key].shape, key
        if key.endswith("strategy"):
            np.testing.assert_array_equal(value, old[key], err_msg=key)
        else:
            np.testing.assert_allclose(value, old[key], rtol=1e-12, atol=1e-12, err_msg=key)


# -- the three-strategy models ---------------------------------------------------------------

def test_three_strategy_models(models3: DecisionModels, data3) -> None:
    cols, prov = data3
    assert models3.strategies == THREE
    assert models3.outputs == outputs_for(THREE)
    assert models3.manifest["data_sha256"] == prov["data_sha256"]
    assert list(models3.estimators["strategy"].classes_) == [SC, DC, AC]
    assert set(models3.margins) == {"sc_delta_v_mps", "dc_phi_rad", "ac_psi_rad"}
    assert models3.manifest["total"]["n_params"] <= TOTAL_PARAMS
    for name, out in models3.manifest["outputs"].items():
        assert out["model"]["n_params"] <= budget_for(THREE)[name][0], name
    p, v = dataset_pairs(cols)
    test = np.flatnonzero(cols["split"] == "test")
    p3, v3 = lift_states(p[test], v[test])
    pred = models3.predict(p3, v3, 5.0)
    hi_psi = attribute_bounds(Strategy.AC, v3[0])[1]
    assert np.all((pred.ac_psi_rad >= 0) & (pred.ac_psi_rad <= hi_psi))
    is_ac = pred.strategy == AC
    assert is_ac.mean() > 0.5  # AC is the label of ~89 % of the encounters
    assert np.array_equal(pred.attribute[is_ac], pred.ac_psi_rad[is_ac])
    assert np.array_equal(pred.t2_s[is_ac], pred.ac_t2_s[is_ac])
    is_dc = pred.strategy == DC
    assert np.array_equal(pred.attribute[is_dc], pred.dc_phi_rad[is_dc])
    # The margin raises ψ by its saved quantile (never lowers it) before the clip.
    bare = models3.with_margin(None).predict(p3, v3, 5.0)
    assert np.all(pred.ac_psi_rad >= bare.ac_psi_rad)
    inside = pred.ac_psi_rad < hi_psi
    assert np.allclose((pred.ac_psi_rad - bare.ac_psi_rad)[inside & (bare.ac_psi_rad > 0)],
                       models3.margins["ac_psi_rad"], atol=1e-15)
    # The planar states give the same features as the lifted ones.
    assert np.array_equal(models3.predict(p[test], v[test], 5.0).strategy, pred.strategy)


def test_three_strategy_onnx_parity(models3: DecisionModels, data3) -> None:
    from trace_ocp.learn.onnx import OnnxDecision

    cols, _ = data3
    p, v = dataset_pairs(cols)
    test = np.flatnonzero(cols["split"] == "test")
    a = models3.predict(p[test], v[test], 5.0)
    b = OnnxDecision(models3, MODELS_3).predict(p[test], v[test], 5.0)
    assert np.array_equal(a.strategy, b.strategy)
    for name in ("attribute", "t2_s", "ac_psi_rad", "ac_t2_s", "dc_phi_rad", "sc_delta_v_mps"):
        assert np.max(np.abs(getattr(a, name) - getattr(b, name))) <= 1e-9, name
    assert np.max(np.abs(a.p_ac - b.p_ac)) <= 1e-6
    assert np.max(np.abs(a.p_dc - b.p_dc)) <= 1e-6


# -- the decision with AC ----------------------------------------------------------------------

def test_decision_lifts_to_3d_and_is_reciprocal(models3: DecisionModels, data3) -> None:
    cols, _ = data3
    table = encounters(cols, "test").subset(np.arange(N_RECIPROCAL))
    p, v = table.positions_m, table.velocities_mps
    for kind in ("given", "swapped", "rotated", "mirrored"):
        pk, vk = (p, v) if kind == "given" else transformed(p, v, kind, seed=3)
        first, second = decide_views(pk, vk, exact_views(pk, vk), models3)
        assert first.own_positions_m.shape[1] == 3
        assert np.all(first.own_positions_m[:, 2] == LEVEL_ALTITUDE_M)
        assert reciprocity(first, second)["all"].all(), kind
        assert np.any(first.strategy == AC)
    # AC climbs UAV-A and descends UAV-B: the waypoint P3 is above / below the level.
    both = decide_both(p, v, models3)
    n = len(table)
    rows = np.flatnonzero(both.strategy[:n] == AC)
    for i in rows[:10]:
        for j in (i, i + n):
            dz = both.waypoints_m[j, 2, 2] - LEVEL_ALTITUDE_M
            assert (dz > 0) == bool(both.own_is_a[j])


def test_sc_dc_decision_stays_planar() -> None:
    cols, _ = load_dataset(DATA_2)
    table = encounters(cols, "test").subset(np.arange(5))
    both = decide_both(table.positions_m, table.velocities_mps, DecisionModels.load(SCDC_MODEL_DIR))
    assert both.own_positions_m.shape[1] == 2 and np.all(both.strategy != NO_MANEUVER)


def test_same_test_encounters(data3) -> None:
    cols2, _ = load_dataset(DATA_2)
    t3, t2 = encounters(data3[0], "test"), encounters(cols2, "test")
    assert t3.strategies == THREE and t2.strategies == ("SC", "DC")
    assert same_encounters(t3, t2)
    assert not same_encounters(t3, t3.subset(np.arange(10)))


# -- train ------------------------------------------------------------------------------------

def test_train_three_strategies_quick(data3, tmp_path: Path) -> None:
    """`train --quick` on a small SC/DC/AC subset: seven outputs, a three-class classifier,
    K × K confusion, the strategies in the manifest, and a model set that loads."""
    cols, prov = data3
    rows = np.concatenate([np.flatnonzero(cols["split"] == "train")[:N_TRAIN],
                           np.flatnonzero(cols["split"] == "test")[:N_TEST]])
    arrays = {c: cols[c][rows] for c in dataset_columns(THREE)}
    small = tmp_path / "small.npz"
    write_dataset(arrays, {**prov, "data_sha256": data_hash(arrays, THREE)}, small)
    out = tmp_path / "m"
    assert main(["train", "--data", str(small), "--out", str(out), "--quick", "--folds", "3",
                 "--seed", "2"]) == 0
    models = DecisionModels.load(out)
    assert models.strategies == THREE
    assert sorted(models.manifest["outputs"]) == sorted(outputs_for(THREE))
    assert np.array(models.manifest["outputs"]["strategy"]["test"]["confusion"]).shape == (3, 3)
    assert (out / "ac_psi_rad.onnx").is_file() and "ac_psi_rad" in models.manifest["models"]
    assert (out / "models.npz").is_file() and not list(out.glob("*.pkl"))
    assert "ac_psi_rad" in models.manifest["margin"]


# -- closed loop ----------------------------------------------------------------------------------

def test_comparison_closed_loop(models3: DecisionModels, data3) -> None:
    """The data set's optimum flown through the lifted closed loop reproduces the AC data
    set's energy increases; the comparison has the three decisions overall and by angle."""
    cols, _ = data3
    table = encounters(cols, "test").subset(np.arange(40))
    ref = closed_loop(table, DatasetOptimum(table))
    assert np.nanmax(np.abs(ref.energy_increase_pct - table.optimum_energy_increase_pct)) < 1e-9
    comp = strategy_comparison(table, models3, DecisionModels.load(SCDC_MODEL_DIR))
    assert set(comp["overall"]) == {"learned", "against", "dataset_optimum"}
    assert comp["strategies"]["learned"] == list(THREE)
    assert sum(b["n"] for b in comp["by_angle"]) == len(table)
    # The data set's optimum flown again reproduces its stored increase within 1e-9 pp (above),
    # on another CPU not bit for bit: its regret is zero within that.
    assert comp["overall"]["dataset_optimum"]["median_regret_pp"] == pytest.approx(0.0,
                                                                                  abs=1e-9)
    det = detect_batch(table.positions_m[:, 0], table.velocities_mps[:, 0],
                       table.positions_m[:, 1], table.velocities_mps[:, 1])
    assert np.all(det.collision)


def test_decide_cli_with_three_strategies(capsys) -> None:
    """`decide --models models-ac` on the built-in head-on encounter: both UAVs fly AC (A
    climbs, B descends), reciprocal bit for bit, feasible in the reference simulator."""
    assert main(["decide", "--models", str(MODELS_3)]) == 0
    out = capsys.readouterr().out
    assert out.count(" AC t2=") == 2 and "psi=" in out
    assert "bit for bit): True" in out and "feasible (>= d_safe, <= V_max): True" in out
