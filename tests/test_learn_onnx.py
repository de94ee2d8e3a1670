"""ONNX export (graphs built from the arrays): onnxruntime gives the same decisions as the
numpy evaluator on every test encounter, for the committed models and for each family's
precision trap (trees: the float32 compare inside a double-input graph; GP: double precision,
Matérn-½; constants). tests/test_arrays.py covers every family and the committed graphs."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest
from sklearn.ensemble import GradientBoostingClassifier, RandomForestClassifier

from trace_ocp.dataset import load_dataset
from trace_ocp.learn import DecisionModels, pair_features
from trace_ocp.learn.features import dataset_pairs
from trace_ocp.learn.persist import SCDC_MODEL_DIR
from trace_ocp.learn.zoo import OUTPUTS, ConstantRegressor, _gp

if TYPE_CHECKING:
    import onnxruntime as ort
# onnx and onnxruntime (~1 s to import) are imported by the tests that use them, not while the
# suite is collected.

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data" / "trace-doe-4271-seed0.npz"


@pytest.fixture(scope="module")
def data() -> dict:
    cols, _ = load_dataset(DATA)
    p, v = dataset_pairs(cols)
    te = cols["split"] == "test"
    tr = np.flatnonzero(~te)[:600]
    return {"p": p[te], "v": v[te], "t_col": np.full(int(te.sum()), 5.0),
            "x_test": pair_features(p[te], v[te], "relative"),
            "x_train": pair_features(p[tr], v[tr], "relative"), "y_train": cols["label_code"][tr],
            "phi_train": np.deg2rad(cols["dc_phi_deg"][tr])}


def _session(blob: bytes) -> ort.InferenceSession:
    import onnxruntime

    return onnxruntime.InferenceSession(blob, providers=["CPUExecutionProvider"])


def _to_onnx_bytes(model: object, n_features: int, kind: str) -> bytes:
    from trace_ocp.learn.onnx import to_onnx_bytes

    return to_onnx_bytes(model, n_features, kind)


def test_committed_models_same_decisions_on_every_test_encounter(data, tmp_path: Path) -> None:
    from trace_ocp.learn.onnx import OnnxDecision, export_onnx

    models = DecisionModels.load(SCDC_MODEL_DIR)
    paths = export_onnx(models, tmp_path)
    assert sorted(paths) == sorted(OUTPUTS)
    for twin in (OnnxDecision(models), OnnxDecision(models, tmp_path)):
        a = models.predict(data["p"], data["v"], data["t_col"])
        b = twin.predict(data["p"], data["v"], data["t_col"])
        assert np.array_equal(a.strategy, b.strategy)
        np.testing.assert_allclose(b.t2_s, a.t2_s, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.attribute, a.attribute, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.p_dc, a.p_dc, rtol=0, atol=1e-6)


def test_tree_ensembles_compare_float32_features_like_sklearn(data) -> None:
    for clf in (RandomForestClassifier(20, max_leaf_nodes=64, random_state=0),
                GradientBoostingClassifier(n_estimators=40, random_state=0)):
        clf.fit(data["x_train"], data["y_train"])
        sess = _session(_to_onnx_bytes(clf, data["x_test"].shape[1], "strategy"))
        # Double input: the graph casts to float32 before comparing, as scikit-learn does;
        # features just above a float32 threshold (rounded down) must still go right.
        x = data["x_test"]
        label, proba = sess.run(None, {"X": x})
        assert np.array_equal(label, clf.predict(x))
        np.testing.assert_allclose(proba, clf.predict_proba(x), rtol=0, atol=1e-12)


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
def test_matern_gp_in_double_precision(data) -> None:
    gp = _gp("matern12", data["x_train"].shape[1], 0, 80).fit(data["x_train"],
                                                              data["phi_train"])
    sess = _session(_to_onnx_bytes(gp, data["x_test"].shape[1], "gp"))
    y = sess.run(None, {"X": data["x_test"]})[0].ravel()
    np.testing.assert_allclose(y, gp.predict(data["x_test"]), rtol=0, atol=1e-9)


def test_constant_graph() -> None:
    model = ConstantRegressor().fit(np.zeros((5, 3)), np.array([0.1, 0.1, 0.2, 0.1, 0.3]))
    y = _session(_to_onnx_bytes(model, 3, "c")).run(None, {"X": np.ones((7, 3))})[0]
    assert y.shape == (7, 1) and np.all(y == 0.1)
