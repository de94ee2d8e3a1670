"""The committed bump models (trace_ocp/learn/models-bp, trained on
data/trace-doe-4271-seed0-bp.npz): what they predict, their reciprocity, and the closed loop
against the data set's own optimum."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.dataset import LABEL_CODES, load_dataset
from trace_ocp.decide.decide import decide_both
from trace_ocp.decide.evaluate import (
    DatasetOptimum,
    closed_loop,
    decide_views,
    encounters,
    exact_views,
    fly_decision_model,
    reciprocity,
    transformed,
)
from trace_ocp.learn import DecisionModels
from trace_ocp.learn.features import dataset_pairs
from trace_ocp.learn.onnx import OnnxDecision
from trace_ocp.learn.persist import SCDC_MODEL_DIR
from trace_ocp.maneuvers import bump
from trace_ocp.maneuvers.bump import bump_bounds

ROOT = Path(__file__).resolve().parents[1]
DATA_BP = ROOT / "data" / "trace-doe-4271-seed0-bp.npz"
MODELS_BP = ROOT / "trace_ocp" / "learn" / "models-bp"
STRATEGIES = ("SC", "DC", "BP")
BP = LABEL_CODES["BP"]
N_LOOP = 60  # test encounters flown in closed loop here (evaluate flies all 425)
# The family's promise (docs/maneuvers.md): back on the original path and schedule by t_end.
OFF_PATH_TOL_M = 0.05
# The other side of a millimetre miss (the zero-miss tie band): pp of energy increase.
ZERO_MISS_COST_TOL_PP = 1e-4


@pytest.fixture(scope="module")
def data_bp() -> tuple[dict[str, np.ndarray], dict]:
    return load_dataset(DATA_BP)


@pytest.fixture(scope="module")
def models_bp() -> DecisionModels:
    return DecisionModels.load(MODELS_BP)


def test_models_predict_the_bump_in_its_box(models_bp: DecisionModels, data_bp) -> None:
    cols, prov = data_bp
    assert models_bp.strategies == STRATEGIES
    assert models_bp.manifest["data_sha256"] == prov["data_sha256"]
    p, v = dataset_pairs(cols)
    test = np.flatnonzero(cols["split"] == "test")
    pred = models_bp.predict(p[test], v[test], 5.0)
    t2, lo, hi = bump_bounds(DEFAULT_CONFIG)
    assert np.all((pred.bp_params >= lo) & (pred.bp_params <= hi))
    assert np.all(pred.bp_params[:, 0] < pred.bp_params[:, 1])
    is_bp = pred.strategy == BP
    assert is_bp.mean() > 0.9  # BP is the label of 424 of the 425 test encounters
    assert np.all(pred.t2_s[is_bp] == t2)
    assert np.array_equal(pred.attribute[is_bp], pred.bp_params[is_bp, 2])
    # The margin raises the lateral offset, never lowers it.
    bare = models_bp.with_margin(None).predict(p[test], v[test], 5.0)
    assert models_bp.margins["bp_lateral_m"] > 0
    assert np.all(pred.bp_params[:, 2] >= bare.bp_params[:, 2])


def test_onnx_parity(models_bp: DecisionModels, data_bp) -> None:
    cols, _ = data_bp
    p, v = dataset_pairs(cols)
    test = np.flatnonzero(cols["split"] == "test")
    a = models_bp.predict(p[test], v[test], 5.0)
    b = OnnxDecision(models_bp, MODELS_BP).predict(p[test], v[test], 5.0)
    assert np.array_equal(a.strategy, b.strategy)
    assert np.max(np.abs(a.bp_params - b.bp_params)) <= 1e-6


def test_bump_decisions_are_reciprocal(models_bp: DecisionModels, data_bp) -> None:
    cols, _ = data_bp
    table = encounters(cols, "test").subset(np.arange(N_LOOP))
    p, v = table.positions_m, table.velocities_mps
    for kind in ("given", "swapped", "rotated", "mirrored"):
        pk, vk = (p, v) if kind == "given" else transformed(p, v, kind, seed=5)
        first, second = decide_views(pk, vk, exact_views(pk, vk), models_bp)
        assert reciprocity(first, second)["all"].all(), kind
    both = decide_both(p, v, models_bp)
    n = len(table)
    bump = np.flatnonzero(both.bumping[:n])
    assert bump.size > 0
    # Complementary offsets: the pair's relative offset is the lateral offset.
    rel = both.bump_offset_m[bump] - both.bump_offset_m[bump + n]
    assert np.allclose(np.linalg.norm(rel, axis=1), both.bump_params[bump, 2], rtol=1e-12)


def test_closed_loop_returns_to_the_path(models_bp: DecisionModels, data_bp) -> None:
    """Both UAVs fly their own learned decisions: no collision (>= d_col) and every bumping
    UAV back within 5 cm of its path and schedule at the horizon; the data set's optimum
    flown through the same loop reproduces the data set's energy increases."""
    cols, _ = data_bp
    table = encounters(cols, "test").subset(np.arange(N_LOOP))
    flown = fly_decision_model(table.positions_m, table.velocities_mps, models_bp)
    assert np.all(flown.min_separation_m >= DEFAULT_CONFIG.d_col_m)
    assert not flown.lost_control.any()
    both = decide_both(table.positions_m, table.velocities_mps, models_bp)
    n = len(table)
    bumped = both.bumping[:n] & both.bumping[n:]
    assert bumped.mean() > 0.9
    assert np.all(flown.off_schedule_m[bumped] <= OFF_PATH_TOL_M)
    ref = closed_loop(table, DatasetOptimum(table))
    gap = np.abs(ref.energy_increase_pct - table.optimum_energy_increase_pct)
    # A pair within the bump's zero-miss tie band (a miss of millimetres, encounter.near) now
    # bumps along w's left where it was labelled on its miss's side: the same cost to 1e-4 pp.
    tie = np.array([bump._zero_miss(bump.lift_planar(p), bump.lift_planar(v), 0, 1)
                    for p, v in zip(table.positions_m, table.velocities_mps, strict=True)])
    assert np.nanmax(np.where(tie, 0.0, gap)) < 1e-9
    assert np.all(gap[tie] < ZERO_MISS_COST_TOL_PP)


def test_one_command_puts_the_bump_sc_dc_and_orca_side_by_side(models_bp, data_bp) -> None:
    """`evaluate --models models-bp --baselines orca`: the bump's learned decision, the SC/DC
    one and ORCA on the same encounters, and on the exact symmetric cases."""
    from trace_ocp.decide import orca
    from trace_ocp.decide.evaluate import baseline_comparison, baselines_text

    if not orca.available():
        pytest.skip("the ORCA extra (pyrvo) is not installed")
    cols, _ = data_bp
    table = encounters(cols, "test").subset(np.arange(4))
    comp = baseline_comparison(table, models_bp, baselines=("orca",),
                               against=DecisionModels.load(SCDC_MODEL_DIR))
    names = ["TRACE (learned)", "data-set optimum", "TRACE SC/DC (learned)", "ORCA"]
    assert list(comp["methods"]) == names
    cases = {(c["case"], c["method"]) for c in comp["symmetric_cases"]}
    assert {("exact head-on", "TRACE (learned)"), ("exact head-on", "TRACE SC/DC (learned)")} \
        <= cases
    assert comp["methods"]["TRACE (learned)"]["max_off_path_m"] < OFF_PATH_TOL_M
    assert any("TRACE SC/DC (learned)" in line for line in baselines_text(comp))
