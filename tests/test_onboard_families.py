"""Every model family the C export supports, fitted here on the committed data set, generated
into a temporary library and compared with the Python pipeline on the same decisions.

The committed models exercise MLPs and constants only; these exercise the tree ensembles
(random forest, extra trees, bagging with feature subsets, gradient boosting, a single tree),
Gaussian processes (Matérn-½ and dot-product kernels on a row subset, as the zoo builds them),
linear and logistic models, and both feature sets.
"""

from __future__ import annotations

import numpy as np
import pytest
from onboard_cases import both_views, dataset_pairs, random_pairs
from sklearn.ensemble import (
    BaggingClassifier,
    ExtraTreesRegressor,
    GradientBoostingClassifier,
    GradientBoostingRegressor,
    RandomForestClassifier,
    RandomForestRegressor,
)
from sklearn.linear_model import LogisticRegression, Ridge
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.tree import DecisionTreeClassifier, DecisionTreeRegressor

from codegen.generate import DecisionSpec, generate
from trace_ocp.decide import onboard
from trace_ocp.decide.decide import NO_MANEUVER, decide_batch
from trace_ocp.learn.features import pair_features
from trace_ocp.learn.models import DecisionModels
from trace_ocp.learn.zoo import ConstantRegressor, _gp

N_FIT = 600  # rows used for fitting: small and quick, the point is the arithmetic


def _data() -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    d = np.load(onboard.GENERATED_DIR.parent / "data" / "trace-doe-4271-seed0.npz")
    p, v = dataset_pairs()
    rows = slice(0, N_FIT)
    feats = {k: pair_features(p[rows], v[rows], k) for k in ("paper", "relative")}
    targets = {"strategy": d["label_code"][rows], "sc_t2_s": d["sc_t2_s"][rows],
               "sc_delta_v_mps": d["sc_delta_v_mps"][rows], "dc_t2_s": d["dc_t2_s"][rows],
               "dc_phi_rad": np.deg2rad(d["dc_phi_deg"][rows])}
    return feats, targets


def _tree_set(seed: int) -> tuple[dict, dict]:
    est = {
        "strategy": RandomForestClassifier(8, max_depth=6, random_state=seed),
        "sc_t2_s": DecisionTreeRegressor(max_depth=4, random_state=seed),
        "sc_delta_v_mps": ExtraTreesRegressor(6, max_depth=6, random_state=seed),
        "dc_t2_s": ConstantRegressor(),
        "dc_phi_rad": GradientBoostingRegressor(n_estimators=15, max_depth=3,
                                                random_state=seed),
    }
    return est, {"strategy": "relative", "sc_t2_s": "paper", "sc_delta_v_mps": "relative",
                 "dc_t2_s": "relative", "dc_phi_rad": "paper"}


def _bagging_gp_set(seed: int) -> tuple[dict, dict]:
    est = {
        "strategy": BaggingClassifier(DecisionTreeClassifier(max_depth=5), n_estimators=6,
                                      max_features=0.7, random_state=seed),
        "sc_t2_s": make_pipeline(StandardScaler(), Ridge(alpha=1.0)),
        "sc_delta_v_mps": _gp("matern12", 13, seed, 64),
        "dc_t2_s": RandomForestRegressor(4, max_depth=4, random_state=seed),
        "dc_phi_rad": _gp("dot", 13, seed, 64),
    }
    return est, {k: "relative" for k in est}


def _boost_linear_set(seed: int) -> tuple[dict, dict]:
    est = {
        "strategy": GradientBoostingClassifier(n_estimators=12, max_depth=3, random_state=seed),
        "sc_t2_s": ConstantRegressor(),
        "sc_delta_v_mps": make_pipeline(StandardScaler(), Ridge(alpha=0.1)),
        "dc_t2_s": ConstantRegressor(),
        "dc_phi_rad": make_pipeline(StandardScaler(), Ridge(alpha=0.1)),
    }
    return est, {k: "relative" for k in est}


def _logistic_set(seed: int) -> tuple[dict, dict]:
    est, fs = _boost_linear_set(seed)
    est["strategy"] = make_pipeline(StandardScaler(), LogisticRegression(max_iter=500))
    return est, fs


@pytest.mark.parametrize("build", [_tree_set, _bagging_gp_set, _boost_linear_set,
                                   _logistic_set])
def test_family_parity(build, tmp_path) -> None:
    feats, targets = _data()
    estimators, feature_sets = build(0)
    for name, est in estimators.items():
        est.fit(feats[feature_sets[name]], targets[name])
    models = DecisionModels(estimators, feature_sets, residuals={},
                            manifest={"format_version": 1, "data_sha256": "0" * 64})
    spec = DecisionSpec(models=dict(estimators), feature_sets=dict(feature_sets),
                        format_version=1, dataset_sha256="0" * 64, models_sha256="1" * 64,
                        source=f"tests/test_onboard_families.py {build.__name__}")
    generate(spec, tmp_path / "generated")
    lib = onboard.load(tmp_path / "generated", precision="double")
    p, v = dataset_pairs()
    rp, rv = random_pairs(300, seed=21)
    views = both_views(np.concatenate([p[N_FIT:N_FIT + 300], rp]),
                       np.concatenate([v[N_FIT:N_FIT + 300], rv]))
    py = decide_batch(*views, models)
    res = lib.decide_batch(*views)
    d = res.decisions
    assert np.all(res.status >= 0)
    strategy = np.where(d["decided"] == 1, d["strategy"], NO_MANEUVER)
    np.testing.assert_array_equal(strategy, py.strategy)
    rows = py.maneuvering
    assert rows.sum() > 500 and len(set(py.strategy[rows])) == 2  # both strategies occur
    np.testing.assert_allclose(d["t2_s"][rows], py.t2_s[rows], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(d["attribute"][rows], py.attribute[rows], rtol=1e-9, atol=1e-12)
