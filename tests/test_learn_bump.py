"""The bump BP as a learned strategy: its four outputs and their budgets, the targets, and a
model set trained (`train --quick`) on a small synthetic SC/DC/BP data set: the bump's
parameters inside the box with the margin on the lateral offset, the class probabilities,
ONNX parity, a bit-identical save/load round trip, the CV table and the figures."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

from trace_ocp.cli import main
from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.dataset import (
    DATASET_FORMAT_VERSION,
    LABEL_CODES,
    STRATEGY_PARAMS,
    data_hash,
    dataset_columns,
    load_dataset,
    write_dataset,
)
from trace_ocp.learn import DecisionModels, Prediction
from trace_ocp.learn.features import dataset_pairs
from trace_ocp.learn.persist import SCDC_MODEL_DIR
from trace_ocp.learn.train import attribute_target, format_cv_table, format_summary, targets
from trace_ocp.learn.zoo import (
    ACCURACY_RANGE,
    ATTRIBUTE_OUTPUT,
    BP_OUTPUTS,
    BUDGET,
    OUTPUTS,
    STRATEGY_OUTPUTS,
    T2_MIN_BUDGET,
    TOTAL_OPS,
    TOTAL_PARAMS,
    budget_for,
    outputs_for,
)
from trace_ocp.maneuvers.bump import PARAM_NAMES, bump_bounds

ROOT = Path(__file__).resolve().parents[1]
DATA_2 = ROOT / "data" / "trace-doe-4271-seed0.npz"
BPS = ("SC", "DC", "BP")
SC, DC, BP = (LABEL_CODES[s] for s in BPS)
# The synthetic set: real SC/DC encounters (their first train and test rows) with bump columns
# made up as smooth functions of the geometry, so the regressors have something to learn.
N_TRAIN, N_TEST = 240, 60
# Fraction of the synthetic rows whose bump is infeasible (its regressors train on the rest).
BP_INFEASIBLE_FRACTION = 0.2
SEED = 3
QUANTILES = (None, 0.0, 0.5, 0.9, 0.98, 1.0)


def _synthetic_bump(cols: dict[str, np.ndarray], rng: np.random.Generator
                    ) -> dict[str, np.ndarray]:
    """The bump's columns of ``cols``'s encounters: parameters inside the box, smooth in the
    relative speed and the miss distance; feasibility, energy and separation made up."""
    _, lower, upper = bump_bounds(DEFAULT_CONFIG)
    p, v = dataset_pairs(cols)
    w = v[:, 0] - v[:, 1]
    speed_rel = np.linalg.norm(w, axis=1)
    r = p[:, 0] - p[:, 1]
    miss = np.abs(r[:, 0] * w[:, 1] - r[:, 1] * w[:, 0]) / np.maximum(speed_rel, 1e-9)
    speeds = np.linalg.norm(v, axis=2)
    u = np.tanh(speed_rel / np.median(speed_rel) - 1.0)           # in (-1, 1)
    frac = {"t_peak_s": 0.5 + 0.4 * u, "t_end_s": 0.9 + 0.1 * np.tanh(miss),
            "lateral_m": 0.4 + 0.2 * u - 0.1 * np.tanh(miss),
            "split": 0.5 + 0.4 * np.tanh(speeds[:, 1] - speeds[:, 0])}
    n = cols["id"].size
    out = {f"bp_{name}": lower[k] + (upper[k] - lower[k]) * np.clip(
        frac[name] + rng.normal(0.0, 0.01, n), 0.0, 1.0) for k, name in enumerate(PARAM_NAMES)}
    feasible = rng.random(n) >= BP_INFEASIBLE_FRACTION
    out["bp_feasible"] = feasible
    out["bp_energy_increase_pct"] = np.where(feasible, rng.uniform(0.02, 0.3, n), np.inf)
    out["bp_min_separation_m"] = np.where(feasible, DEFAULT_CONFIG.d_safe_m,
                                          rng.uniform(1.0, DEFAULT_CONFIG.d_safe_m, n))
    return out


@pytest.fixture(scope="module")
def bump_data(tmp_path_factory) -> Path:
    """A 300-row SC/DC/BP data set of the current format, labelled by the cheapest feasible
    strategy (the largest separation where none is)."""
    cols, prov = load_dataset(DATA_2)
    rows = np.concatenate([np.flatnonzero(cols["split"] == "train")[:N_TRAIN],
                           np.flatnonzero(cols["split"] == "test")[:N_TEST]])
    arrays = {c: cols[c][rows] for c in dataset_columns(("SC", "DC"))}
    arrays |= _synthetic_bump(arrays, np.random.default_rng(SEED))
    tags = [s.lower() for s in BPS]
    feasible = np.stack([arrays[f"{t}_feasible"] for t in tags], axis=1)
    energy = np.stack([arrays[f"{t}_energy_increase_pct"] for t in tags], axis=1)
    separation = np.stack([arrays[f"{t}_min_separation_m"] for t in tags], axis=1)
    pick = np.where(feasible.any(axis=1), np.argmin(np.where(feasible, energy, np.inf), axis=1),
                    np.argmax(separation, axis=1))
    arrays["label"] = np.array(BPS)[pick]
    arrays["label_code"] = np.array([LABEL_CODES[s] for s in BPS], dtype=np.int64)[pick]
    arrays["t_col_s"] = cols["t_col_s"][rows]  # the committed DoE's fixed first sight
    columns = dataset_columns(BPS, with_t_col=True)
    arrays = {c: arrays[c] for c in columns}
    prov = {**prov, "format_version": DATASET_FORMAT_VERSION, "strategies": list(BPS),
            "columns": list(columns), "n_rows": int(rows.size),
            "campaign": {**prov["campaign"], "strategies": list(BPS)},
            "data_sha256": data_hash(arrays, BPS, with_t_col=True)}
    path = tmp_path_factory.mktemp("bpdata") / "bp.npz"
    write_dataset(arrays, prov, path)
    return path


@pytest.fixture(scope="module")
def trained(bump_data: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bpmodels") / "m"
    assert main(["train", "--data", str(bump_data), "--out", str(out), "--quick", "--folds",
                 "3", "--seed", "1"]) == 0
    return out


@pytest.fixture(scope="module")
def models(trained: Path) -> DecisionModels:
    return DecisionModels.load(trained)


@pytest.fixture(scope="module")
def pairs(bump_data: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    cols, _ = load_dataset(bump_data)
    p, v = dataset_pairs(cols)
    return p, v, cols


# -- outputs, budgets, targets ------------------------------------------------------------

def test_bump_outputs_follow_the_data_set_and_the_bump() -> None:
    assert STRATEGY_OUTPUTS["BP"] == BP_OUTPUTS == ("bp_t_peak_s", "bp_t_end_s",
                                                     "bp_lateral_m", "bp_split")
    assert BP_OUTPUTS == tuple(f"bp_{n}" for n in STRATEGY_PARAMS["BP"])
    assert BP_OUTPUTS == tuple(f"bp_{n}" for n in PARAM_NAMES)
    assert ATTRIBUTE_OUTPUT["BP"] == "bp_lateral_m"
    assert ATTRIBUTE_OUTPUT["SC"] == "sc_delta_v_mps" and ATTRIBUTE_OUTPUT["AC"] == "ac_psi_rad"
    assert outputs_for(BPS) == (*OUTPUTS, *BP_OUTPUTS)
    assert outputs_for(("BP", "DC", "SC")) == outputs_for(BPS)  # LABEL_CODES order
    assert outputs_for(("SC", "DC", "AC", "BP"))[-4:] == BP_OUTPUTS
    _, lower, upper = bump_bounds(DEFAULT_CONFIG)
    for k, name in enumerate(BP_OUTPUTS):
        assert ACCURACY_RANGE[name] == float(upper[k] - lower[k]) > 0.0
    assert set(BP_OUTPUTS) <= set(ACCURACY_RANGE)
    assert ACCURACY_RANGE["sc_delta_v_mps"] == 5.0
    with pytest.raises(KeyError):
        ACCURACY_RANGE["bp_nothing"]


@pytest.mark.parametrize("strategies", [BPS, ("SC", "DC", "AC", "BP"), ("DC", "BP"),
                                        ("SC", "BP"), ("SC", "DC", "AC"), ("SC", "DC")])
def test_budgets_positive_and_within_the_totals(strategies: tuple[str, ...]) -> None:
    b = budget_for(strategies)
    assert list(b) == list(outputs_for(strategies))
    assert all(p > 0 and o > 0 for p, o in b.values())
    assert sum(x[0] for x in b.values()) <= TOTAL_PARAMS
    assert sum(x[1] for x in b.values()) <= TOTAL_OPS
    # The classifier keeps at least its SC/DC/AC share (room for the 32 × 32 MLP).
    floor = budget_for(("SC", "DC", "AC"))["strategy"]
    assert b["strategy"][0] >= floor[0] and b["strategy"][1] >= floor[1]
    for name in outputs_for(strategies)[1:]:
        assert b[name][0] >= T2_MIN_BUDGET[0] and b[name][1] >= T2_MIN_BUDGET[1], name


def test_budgets_of_the_existing_decisions_unchanged_and_of_the_bump() -> None:
    assert budget_for(("SC", "DC")) == BUDGET
    assert budget_for(("SC", "DC", "AC"))["strategy"] == (11264, 3500)
    b = budget_for(BPS)
    # The lateral offset like an attribute, the times and the split like a t2 regressor.
    assert b["bp_lateral_m"] == b["dc_phi_rad"] == BUDGET["dc_phi_rad"]
    assert b["bp_t_peak_s"] == b["bp_t_end_s"] == b["bp_split"] == b["sc_t2_s"]
    assert b["strategy"] == (11266, 3500) and b["bp_split"] == (614, 600)
    assert budget_for(("DC", "BP"))["bp_t_peak_s"] == BUDGET["dc_t2_s"]
    four = budget_for(("SC", "DC", "AC", "BP"))
    assert four["bp_split"] == T2_MIN_BUDGET and four["bp_lateral_m"] == four["ac_psi_rad"]


def test_bump_targets_read_their_columns(bump_data: Path) -> None:
    cols, _ = load_dataset(bump_data)
    for name in BP_OUTPUTS:
        assert attribute_target(cols, name) is cols[name]
    np.testing.assert_array_equal(attribute_target(cols, "dc_phi_rad"),
                                  np.deg2rad(cols["dc_phi_deg"]))
    assert attribute_target(cols, "sc_delta_v_mps") is cols["sc_delta_v_mps"]
    tg = targets(cols, BPS)
    assert set(tg) == set(outputs_for(BPS))
    for name in BP_OUTPUTS:
        np.testing.assert_array_equal(tg[name][1], cols["bp_feasible"])
    with pytest.raises(ValueError, match="output"):
        attribute_target(cols, "bp_nothing")


# -- the trained model set --------------------------------------------------------------------

def test_trained_bump_models(models: DecisionModels, trained: Path) -> None:
    assert models.strategies == BPS and models.outputs == outputs_for(BPS)
    assert list(models.estimators["strategy"].classes_) == [SC, DC, BP]
    assert set(models.margins) == {"sc_delta_v_mps", "dc_phi_rad", "bp_lateral_m"}
    assert "bp_lateral_m" in models.manifest["margin"]
    budget = budget_for(BPS)
    for name in outputs_for(BPS):
        out = models.manifest["outputs"][name]
        assert out["model"]["n_params"] <= budget[name][0], name
        assert out["model"]["n_ops"] <= budget[name][1], name
        assert out["budget"] == {"n_params": budget[name][0], "n_ops": budget[name][1]}
        assert (trained / f"{name}.onnx").is_file() and name in models.manifest["models"]
    assert np.array(models.manifest["outputs"]["strategy"]["test"]["confusion"]).shape == (3, 3)
    for name in BP_OUTPUTS:
        assert models.manifest["outputs"][name]["n_train"] > 0
        assert models.residuals[name].size == models.manifest["outputs"][name]["n_train"]
    # The lateral offset is learnable: better than the constant's CV accuracy.
    rows = [r for r in models.manifest["cv_table"] if r["output"] == "bp_lateral_m"]
    const = next(r["cv_score_pct"] for r in rows if r["candidate"] == "constant")
    assert max(r["cv_score_pct"] for r in rows) > const


def test_bump_predictions_inside_the_box(models: DecisionModels, pairs) -> None:
    p, v, _ = pairs
    pred = models.predict(p, v, 5.0)
    t2, lower, upper = bump_bounds(models.config)
    assert pred.bp_params.shape == (len(pred), len(PARAM_NAMES))
    assert np.all(pred.bp_params >= lower) and np.all(pred.bp_params <= upper)
    assert np.all(pred.bp_params[:, 0] < pred.bp_params[:, 1])  # t_peak < t_end
    is_bp = pred.strategy == BP
    assert is_bp.any() and (~is_bp).any()
    assert np.all(pred.t2_s[is_bp] == t2)
    np.testing.assert_array_equal(pred.attribute[is_bp], pred.bp_params[is_bp, 2])
    is_dc = pred.strategy == DC
    np.testing.assert_array_equal(pred.attribute[is_dc], pred.dc_phi_rad[is_dc])
    np.testing.assert_array_equal(pred.t2_s[is_dc], pred.dc_t2_s[is_dc])
    assert pred.strategy_names().count("BP") == int(is_bp.sum())
    assert pred.ac_t2_s is None and pred.ac_psi_rad is None and pred.p_ac is None
    # Raw outputs far outside the box are clipped into it.
    raw = models.raw_outputs(models.features(p, v))
    for k, name in enumerate(BP_OUTPUTS):
        raw[name] = raw[name] + (upper[k] - lower[k]) * np.where(np.arange(len(p)) % 2, 3, -3)
    wild = models.finish(raw, v, 5.0, len(p))
    assert np.all(wild.bp_params >= lower) and np.all(wild.bp_params <= upper)
    assert np.all(wild.bp_params[:, 0] < wild.bp_params[:, 1])
    assert set(np.unique(wild.bp_params[:, 0])) == {lower[0], upper[0]}


def test_margin_raises_the_lateral_offset_with_the_quantile(models: DecisionModels,
                                                            pairs) -> None:
    p, v, _ = pairs
    _, lower, upper = bump_bounds(models.config)
    bare = models.with_margin(None).predict(p, v, 5.0)
    raw = models.raw_outputs(models.features(p, v))
    np.testing.assert_array_equal(bare.bp_params[:, 2],
                                  np.clip(raw["bp_lateral_m"], lower[2], upper[2]))
    previous, margins = bare.bp_params, []
    for q in QUANTILES[1:]:
        m = models.with_margin(q)
        pred = m.predict(p, v, 5.0)
        margins.append(m.margins["bp_lateral_m"])
        assert m.margins["bp_lateral_m"] == max(
            float(np.quantile(models.residuals["bp_lateral_m"], q)), 0.0)
        assert np.all(pred.bp_params[:, 2] >= previous[:, 2]), q
        # Only the lateral offset moves; the exact margin where the clip does not bite.
        np.testing.assert_array_equal(pred.bp_params[:, [0, 1, 3]], bare.bp_params[:, [0, 1, 3]])
        inside = (raw["bp_lateral_m"] > lower[2]) & (pred.bp_params[:, 2] < upper[2])
        np.testing.assert_allclose((pred.bp_params[:, 2] - bare.bp_params[:, 2])[inside],
                                   m.margins["bp_lateral_m"], rtol=0, atol=1e-12)
        previous = pred.bp_params
    assert margins == sorted(margins) and margins[-1] > margins[0]
    assert np.any(previous[:, 2] > bare.bp_params[:, 2])


def test_class_probabilities_sum_to_one(models: DecisionModels, pairs) -> None:
    p, v, _ = pairs
    pred = models.predict(p, v, 5.0)
    clf = models.estimators["strategy"]
    proba = clf.predict_proba(models.features(p, v)[models.feature_sets["strategy"]])
    p_sc = proba[:, list(clf.classes_).index(SC)]
    np.testing.assert_array_equal(pred.p_bp, proba[:, list(clf.classes_).index(BP)])
    np.testing.assert_allclose(p_sc + pred.p_dc + pred.p_bp, 1.0, rtol=0, atol=1e-12)
    assert np.all((pred.p_bp >= 0) & (pred.p_bp <= 1))


def test_save_load_round_trip_bit_identical(models: DecisionModels, pairs, tmp_path: Path
                                            ) -> None:
    p, v, _ = pairs
    models.save(tmp_path / "copy")
    again = DecisionModels.load(tmp_path / "copy")
    assert again.strategies == BPS and again.margins == models.margins
    a, b = models.predict(p, v, 5.0), again.predict(p, v, 5.0)
    for f in fields(Prediction):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name.startswith("ac_") or f.name == "p_ac":
            assert x is None and y is None, f.name
        else:
            assert np.array_equal(x, y), f.name


def test_onnx_twin_of_the_bump_models(models: DecisionModels, trained: Path, pairs) -> None:
    from trace_ocp.learn.onnx import OnnxDecision

    p, v, _ = pairs
    a = models.predict(p, v, 5.0)
    b = OnnxDecision(models, trained).predict(p, v, 5.0)
    assert np.array_equal(a.strategy, b.strategy)
    np.testing.assert_allclose(b.bp_params, a.bp_params, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.attribute, a.attribute, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.p_bp, a.p_bp, rtol=0, atol=1e-6)


def test_reports_name_the_bump(models: DecisionModels) -> None:
    table, summary = format_cv_table(models.manifest), format_summary(models.manifest)
    for name in BP_OUTPUTS:
        assert name in table and name in summary
    assert "bump lateral +" in summary


def test_figures_of_the_bump_models(trained: Path, bump_data: Path, tmp_path: Path) -> None:
    from trace_ocp.learn.figures import make_figures

    paths = make_figures(trained, bump_data, tmp_path)
    assert len(paths) == 3 and all(path.stat().st_size > 0 for path in paths)


def test_a_bump_box_without_room_is_refused(models: DecisionModels, pairs,
                                            monkeypatch) -> None:
    import trace_ocp.learn.models as models_module

    p, v, _ = pairs
    t2, lower, upper = bump_bounds(models.config)
    bad_upper = upper.copy()
    bad_upper[0] = lower[1]  # the peak could reach the earliest end
    monkeypatch.setattr(models_module, "bump_bounds", lambda config: (t2, lower, bad_upper))
    with pytest.raises(ValueError, match="config"):
        models.predict(p, v, 5.0)


def test_committed_models_have_no_bump_fields() -> None:
    cols, _ = load_dataset(DATA_2)
    p, v = dataset_pairs(cols)
    pred = DecisionModels.load(SCDC_MODEL_DIR).predict(p[:20], v[:20], 5.0)
    assert pred.bp_params is None and pred.p_bp is None


def test_a_refit_over_budget_passes_to_the_next_selection() -> None:
    """The selection is made on the fold models; a refit on all rows that outgrows the budget
    (trees grow with the rows) gives way to the next choice (train._refit_selected)."""
    from sklearn.ensemble import GradientBoostingRegressor

    from trace_ocp.learn.selection import CvResult
    from trace_ocp.learn.train import _refit_selected
    from trace_ocp.learn.zoo import Candidate, ConstantRegressor, model_size

    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(200, 3)), rng.normal(size=200)
    trees = Candidate("bp_lateral_m", "trees", "trees", "relative",
                      lambda s, f: GradientBoostingRegressor(n_estimators=5, random_state=s))
    const = Candidate("bp_lateral_m", "constant", "constant", "relative",
                      lambda s, f: ConstantRegressor())
    budget = (40, 1000)
    # CV said the trees fit (their fold sizes, faked here) and score far better.
    results = [CvResult(trees, np.array([99.0, 99.0, 99.1]), np.zeros(1), 30, 10, 0.0,
                        budget=budget),
               CvResult(const, np.array([90.0, 90.0, 90.1]), np.zeros(1), 1, 1, 0.0,
                        budget=budget)]
    feats, rows, weight = {"relative": x}, np.ones(200, dtype=bool), np.ones(200)
    best, est, passed = _refit_selected(results, feats, y, rows, weight, 0, budget)
    assert model_size(trees.build(0, 3).fit(x, y)) > budget[0]
    assert best.candidate.name == "constant" and isinstance(est, ConstantRegressor)
    assert passed == ["trees@relative"]
    with pytest.raises(ValueError, match="budget"):
        _refit_selected(results[:1], feats, y, rows, weight, 0, budget)
