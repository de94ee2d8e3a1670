"""Tables 5–7 of the paper: the accuracy of every learned output on the test encounters, the
confusion matrix and what the wrong classes cost (SPEC.md §2)."""

from __future__ import annotations

from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.dataset import DEFAULT_STRATEGIES
from trace_ocp.decide.decide import bump_prediction
from trace_ocp.decide.evaluate.horizons import on_horizon, per_horizon
from trace_ocp.decide.evaluate.tables import BP, BP_PARAM_NAMES, Encounters

# The paper's numbers (Tables 5 and 6, §5.4); Table 7's entries are not in the converted text.
PAPER_CV_ACCURACY_PCT = {"classifier": 87.6, "sc_t2": 91.6, "sc_delta_v": 96.4, "dc_t2": 94.9,
                         "dc_phi": 97.4}

PAPER_TEST_ACCURACY_PCT = {"classifier": 87.5, "sc_t2": 90.7, "sc_delta_v": 97.6,
                           "dc_t2": 96.2, "dc_phi": 94.7}

PAPER_MODELS = {"classifier": "ensemble bagged tree", "sc_t2": "NN, 3 hidden neurons",
                "sc_delta_v": "Kriging, exp. kernel", "dc_t2": "NN, 20 hidden neurons",
                "dc_phi": "Kriging, linear kernel"}

# Table rows: our output name, the paper's key, the strategy whose feasible rows are scored.
ACCURACY_ROWS = (("strategy", "classifier", None), ("sc_t2_s", "sc_t2", "SC"),
                 ("sc_delta_v_mps", "sc_delta_v", "SC"), ("dc_t2_s", "dc_t2", "DC"),
                 ("dc_phi_rad", "dc_phi", "DC"))

# The AC rows of a three-strategy model set (the paper has no AC models).
AC_ACCURACY_ROWS = (("ac_t2_s", "ac_t2", "AC"), ("ac_psi_rad", "ac_psi", "AC"))

# The bump's rows (the paper has no bump): bp_<parameter>, scored against its box width.
BP_ACCURACY_ROWS = tuple((f"bp_{name}", f"bp_{name}", BP) for name in BP_PARAM_NAMES)


def _bump_prediction(pred: Any, n: int) -> np.ndarray:
    """The models' ``bp_params`` (n, 4) (:func:`trace_ocp.decide.decide.bump_prediction`), finite
    on every row (``ValueError`` naming the field)."""
    x = bump_prediction(pred, n)
    if not np.all(np.isfinite(x)):
        raise ValueError("models: bp_params must be finite")
    return x


def accuracy_tables(table: Encounters, models: Any,
                    config: TraceConfig = DEFAULT_CONFIG) -> dict[str, Any]:
    """Tables 5–7 on ``table``: per output the selected model, its CV score (from the models'
    manifest), its test accuracy (measured here, SPEC.md §2, margin off, clipped to the
    bounds as flown) and the paper's numbers; the confusion matrix; what the wrong classes
    cost."""
    from trace_ocp.encounter import detect_batch
    from trace_ocp.learn.selection import confusion, spec_accuracy, strategy_costs
    from trace_ocp.learn.zoo import ATTRIBUTE_OUTPUT

    p, v = table.positions_m, table.velocities_mps
    strategies = tuple(getattr(models, "strategies", DEFAULT_STRATEGIES))
    if "AC" in strategies:
        from trace_ocp.scenario import lift_states

        p, v = lift_states(p, v)
    missing = [s for s in strategies if s not in table.strategies]
    if missing:
        raise ValueError(f"models: choose {missing}, which the data set does not label "
                         f"(its strategies: {list(table.strategies)})")
    plain = models.with_margin(None)

    def predict(rows: np.ndarray, cfg: TraceConfig) -> Any:
        det = detect_batch(p[rows, 0], v[rows, 0], p[rows, 1], v[rows, 1], d_col=cfg.d_col_m,
                           horizon_s=cfg.horizon_s)
        return on_horizon(plain, config, cfg).predict(p[rows], v[rows], det.t_col)

    # Each encounter on its first sight's horizon (the bounds its optimum was labelled in).
    pred = per_horizon(table.t_col_s, len(table), config, predict)
    waypoint = tuple(s for s in strategies if s != BP)
    target = {f"{s.lower()}_t2_s": table.t2_s[s] for s in waypoint}
    target |= {ATTRIBUTE_OUTPUT[s]: table.attribute[s] for s in waypoint}
    predicted = {name: getattr(pred, name) for name in target}
    # The bump's parameters: the columns of bp_params, scored as the outputs of those names
    # (their ACCURACY_RANGE is the width of the box).
    if BP in strategies:
        bp_pred = _bump_prediction(pred, len(table))
        for k, (name, _, _) in enumerate(BP_ACCURACY_ROWS):
            target[name], predicted[name] = table.bump_params[:, k], bp_pred[:, k]
    outputs = models.manifest.get("outputs", {})
    rows = []
    for name, paper_key, strategy in (ACCURACY_ROWS
                                      + (AC_ACCURACY_ROWS if "AC" in strategies else ())
                                      + (BP_ACCURACY_ROWS if BP in strategies else ())):
        sel = outputs.get(name, {})
        if strategy is None:
            test = 100.0 * float(np.mean(pred.strategy == table.label))
            cv = sel.get("cv_accuracy_pct", sel.get("cv_score_pct"))
            n = len(table)
        else:
            ok = table.feasible[strategy]
            # None (not NaN) where no test encounter has that strategy feasible to score.
            test = (spec_accuracy(name, target[name][ok], predicted[name][ok]) if ok.any()
                    else None)
            cv = sel.get("cv_score_pct")
            n = int(ok.sum())
        rows.append({"output": name, "model": sel.get("candidate"), "family": sel.get("family"),
                     "feature_set": sel.get("feature_set"), "cv_accuracy_pct": cv,
                     "test_accuracy_pct": test, "n_test": n,
                     "paper_model": PAPER_MODELS.get(paper_key),
                     "paper_cv_accuracy_pct": PAPER_CV_ACCURACY_PCT.get(paper_key),
                     "paper_test_accuracy_pct": PAPER_TEST_ACCURACY_PCT.get(paper_key)})
    cols = {"label_code": table.label}
    for s in strategies:
        cols[f"{s.lower()}_feasible"] = table.feasible[s]
        cols[f"{s.lower()}_energy_increase_pct"] = table.energy_increase_pct[s]
    names = ", ".join(strategies)
    return {"rows": rows, "confusion": confusion(pred.strategy, table.label, strategies),
            "confusion_layout": f"rows: data-set label ({names}); columns: prediction ({names})",
            "strategies": list(strategies),
            "strategy_costs": strategy_costs(np.asarray(pred.strategy, dtype=np.int64), cols,
                                             strategies)}
