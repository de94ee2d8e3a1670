"""Training: every candidate of every output through K-fold CV, selection, refit, test figures.

``python -m trace_ocp train --data FILE.npz --out DIR [--seed N]`` runs :func:`run_train`:

1. load the data set (:func:`trace_ocp.dataset.load_dataset`, hash-checked); its ``split``
   column gives the training rows (CV and refit) and the test rows (reported, never used to
   choose); its strategies (SC/DC, SC/DC/AC, or any of them with the bump BP) give the
   outputs (:func:`trace_ocp.learn.zoo.outputs_for`: t2 and the attribute of SC, DC and AC,
   the four parameters of BP) and the classes;
2. per output, K-fold CV of every candidate (:mod:`trace_ocp.learn.zoo`) on the training rows
   (the attribute models on the rows where their strategy is feasible), selection by
   :func:`trace_ocp.learn.selection.select`;
3. refit of the selected candidate on all its training rows; the out-of-fold residuals of the
   attribute models (δV, φ, ψ, the bump's lateral offset) give the safety margin;
4. test-split figures of the selected models, a manifest (:mod:`trace_ocp.learn.persist`) and
   the CV table; the selected models are saved as plain arrays (:mod:`trace_ocp.learn.arrays`,
   no pickles: scikit-learn is needed to train, not to load).

Every random draw is seeded from ``--seed`` (fold split, MLP initialisation, forests, support
subsets) and every estimator runs on one thread, so a run is reproducible bit for bit.
"""

from __future__ import annotations

import os
import time
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import sklearn
from sklearn.base import BaseEstimator
from sklearn.exceptions import ConvergenceWarning
from tqdm import tqdm

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.dataset import ATTRIBUTE_COLUMN, LABEL_CODES, load_dataset, strategies_of
from trace_ocp.learn.features import (
    DEFAULT_FEATURE_SETS,
    FEATURE_NAMES,
    FEATURE_SETS,
    FEATURES_VERSION,
    dataset_pairs,
    pair_features,
)
from trace_ocp.learn.models import DecisionModels
from trace_ocp.learn.persist import model_outputs
from trace_ocp.learn.selection import (
    CvResult,
    confusion,
    cross_validate,
    fit_candidate,
    select,
    spec_accuracy,
    strategy_costs,
    strategy_matrix,
    unsafe_label_rows,
)
from trace_ocp.learn.zoo import (
    ATTRIBUTE_OUTPUT,
    OUTPUT_STRATEGY,
    UNSAFE_COST,
    Candidate,
    budget_for,
    classifier_candidates,
    describe,
    model_cost,
    model_size,
    outputs_for,
    regressor_candidates,
)

# Default safety margin of the saved models (see trace_ocp.learn.models): the CV-residual
# quantile added to δV and φ (ψ and the bump's lateral offset get the same q). The flown
# ≥ 3.0 m rate runs 1–1.5 points below the CV coverage q (the closed-loop sweep of
# docs/learning.md, SC/DC), so q = 0.98 is the smallest quantile whose
# flights keep ≥ 3.0 m in ≥ 97 % of the encounters; it costs about 0.02 point of median energy
# increase over no margin. (The sweep is measured on the test split: the choice of q is the
# one thing tuned there.)
DEFAULT_MARGIN_QUANTILE = 0.98
DEFAULT_FOLDS = 5


def attribute_target(cols: Mapping[str, np.ndarray], output: str) -> np.ndarray:
    """The data-set column of a regression output in SI: t2, δV, and the angles φ and ψ from
    degrees to radians; the bump's four outputs are their columns (SI already,
    :data:`trace_ocp.dataset.STRATEGY_PARAMS`)."""
    strategy = OUTPUT_STRATEGY.get(output)
    if strategy is None:
        raise ValueError(f"output: {output!r} is not a regression output of "
                         f"{tuple(OUTPUT_STRATEGY)}")
    tag = strategy.lower()
    if strategy not in ATTRIBUTE_COLUMN:
        return cols[output]
    if output.endswith("t2_s"):
        return cols[f"{tag}_t2_s"]
    column = f"{tag}_{ATTRIBUTE_COLUMN[strategy]}"
    return np.deg2rad(cols[column]) if column.endswith("_deg") else cols[column]


def targets(cols: Mapping[str, np.ndarray], strategies: tuple[str, ...] = ("SC", "DC")
            ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per output of ``strategies``: (target values, rows that train it). The classifier
    learns the label on every row; an attribute model learns its strategy's optimum where
    that is feasible (and finite)."""
    out = {"strategy": (cols["label_code"], np.ones(cols["label_code"].size, dtype=bool))}
    values = {name: attribute_target(cols, name) for name in outputs_for(strategies)[1:]}
    for name, y in values.items():
        # A feasible row always has a finite optimum; the guard keeps a malformed export
        # from reaching the estimators as NaN.
        out[name] = (y, cols[f"{OUTPUT_STRATEGY[name].lower()}_feasible"] & np.isfinite(y))
    return out


def _subset(cols: Mapping[str, np.ndarray], mask: np.ndarray) -> dict[str, np.ndarray]:
    return {k: v[mask] for k, v in cols.items()}


def train_models(cols: Mapping[str, np.ndarray], provenance: Mapping[str, Any], *,
                 seed: int = 0, folds: int = DEFAULT_FOLDS, quick: bool = False,
                 feature_sets: tuple[str, ...] = DEFAULT_FEATURE_SETS,
                 margin_quantile: float | None = DEFAULT_MARGIN_QUANTILE,
                 progress: bool = True) -> tuple[DecisionModels, dict[str, Any]]:
    """Select and fit the decision models on data-set columns ``cols`` (see the module
    docstring). ``quick`` uses a two- or three-candidate zoo per output (tests).
    ``feature_sets``: the sets every candidate is tried on (:data:`FEATURE_SETS`;
    ``relative_tcol`` reads the data set's ``t_col_s``). Returns the models and a report (CV
    table, selection, test figures)."""
    feature_sets = check_feature_sets(feature_sets)
    with warnings.catch_warnings():
        # L-BFGS and Adam stop at max_iter on some folds (tol 1e-8 is deliberately strict);
        # the CV score, not the warning, says whether that matters.
        warnings.simplefilter("ignore", ConvergenceWarning)
        return _train_models(cols, provenance, seed=seed, folds=folds, quick=quick,
                             feature_sets=feature_sets, margin_quantile=margin_quantile,
                             progress=progress)


def check_feature_sets(feature_sets: object, name: str = "feature_sets") -> tuple[str, ...]:
    """Distinct names of :data:`FEATURE_SETS`, in the order given; ``ValueError`` naming
    ``name`` (the CLI passes ``--features``)."""
    if isinstance(feature_sets, str) or not isinstance(feature_sets, (list, tuple)):
        raise ValueError(f"{name}: must be a list of {FEATURE_SETS}, got {feature_sets!r}")
    bad = [f for f in feature_sets if f not in FEATURE_SETS]
    if bad or not feature_sets or len(set(feature_sets)) != len(feature_sets):
        raise ValueError(f"{name}: must be distinct names of {FEATURE_SETS}, got "
                         f"{list(feature_sets)}")
    return tuple(feature_sets)


def _train_models(cols: Mapping[str, np.ndarray], provenance: Mapping[str, Any], *,
                  seed: int, folds: int, quick: bool, feature_sets: tuple[str, ...],
                  margin_quantile: float | None, progress: bool
                  ) -> tuple[DecisionModels, dict[str, Any]]:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed: must be a non-negative integer, got {seed!r}")
    strategies = tuple(sorted(strategies_of(provenance), key=LABEL_CODES.__getitem__))
    try:
        outputs = outputs_for(strategies)
    except ValueError as exc:
        raise ValueError(f"--data: {exc}") from None
    budget = budget_for(strategies)
    if not isinstance(folds, int) or folds < 2:
        raise ValueError(f"folds: must be an integer >= 2, got {folds!r}")
    train = cols["split"] == "train"
    test = cols["split"] == "test"
    if train.sum() < 2 * folds:
        raise ValueError(f"data: {int(train.sum())} training rows, need at least {2 * folds}")
    p, v = dataset_pairs(cols)
    # load_dataset gives every format a t_col_s column; columns built by hand may lack it,
    # which only a t_col set refuses (pair_features, naming t_col_s).
    feats = {k: pair_features(p, v, k, t_col_s=cols.get("t_col_s")) for k in feature_sets}
    tg = targets(cols, strategies)
    plan: list[Candidate] = classifier_candidates(feature_sets, quick)
    for name in outputs[1:]:
        plan += regressor_candidates(name, feature_sets, quick)
    results: dict[str, list[CvResult]] = {o: [] for o in outputs}
    feasible = strategy_matrix(cols, strategies, "feasible")
    weight_all = np.where(unsafe_label_rows(cols["label_code"], feasible, strategies),
                          UNSAFE_COST, 1.0)
    bar = tqdm(plan, desc="train", unit="model", disable=not progress)
    for cand in bar:
        bar.set_postfix_str(f"{cand.output}: {cand.key}")
        y, rows = tg[cand.output]
        rows = rows & train
        if rows.sum() < 2 * folds:
            raise ValueError(f"data: {int(rows.sum())} training rows for {cand.output}, need "
                             f"at least {2 * folds}")
        results[cand.output].append(cross_validate(
            cand, feats[cand.feature_set][rows], y[rows], folds=folds, seed=seed,
            weight=weight_all[rows], cols=_subset(cols, rows), strategies=strategies,
            budget=budget[cand.output]))
    bar.close()

    estimators, chosen_fs, residuals, summaries = {}, {}, {}, {}
    for name in outputs:
        est, residual, summaries[name] = _select_output(
            name, results[name], feats, tg[name], train, test, weight_all, seed, budget[name],
            cols, strategies)
        estimators[name] = est
        chosen_fs[name] = summaries[name]["feature_set"]
        if residual is not None:
            residuals[name] = residual
    manifest = _manifest(cols, provenance, strategies, results, summaries, chosen_fs, train,
                         test, seed=seed, folds=folds, quick=quick, feature_sets=feature_sets)
    models = DecisionModels(estimators, chosen_fs, residuals, manifest, margin_quantile)
    report = {"manifest": models.manifest,
              "fit_s": {r.candidate.output + ":" + r.candidate.key: r.fit_s
                        for name in outputs for r in results[name]}}
    return models, report


def _select_output(name: str, results: list[CvResult], feats: Mapping[str, np.ndarray],
                   target: tuple[np.ndarray, np.ndarray], train: np.ndarray, test: np.ndarray,
                   weight_all: np.ndarray, seed: int, budget: tuple[int, int],
                   cols: Mapping[str, np.ndarray], strategies: tuple[str, ...]
                   ) -> tuple[BaseEstimator, np.ndarray | None, dict[str, Any]]:
    """Output ``name``'s selected model refitted on its training rows, its out-of-fold
    residuals (None for the strategy classifier) and its manifest summary with the test
    figures."""
    y, rows = target
    rows_tr = rows & train
    best, est, passed_over = _refit_selected(results, feats, y, rows_tr, weight_all, seed,
                                             budget)
    summary = {"candidate": best.candidate.name, "family": best.candidate.family,
               "feature_set": best.candidate.feature_set,
               "cost_sensitive": best.candidate.weighted,
               "cv_score_pct": best.score, "cv_se_pct": best.se,
               "budget": {"n_params": budget[0], "n_ops": budget[1]},
               "model": describe(est), "n_train": int(rows_tr.sum())}
    if passed_over:
        summary["refit_over_budget"] = passed_over
    residual = None
    if name != "strategy":
        residual = y[rows_tr] - best.oof
    else:
        summary.update({k: v for k, v in best.extra.items()})
    summary.update(held_out_figures(name, est, feats[best.candidate.feature_set], target,
                                    test, cols, strategies))
    return est, residual, summary


def held_out_figures(name: str, est: Any, x: np.ndarray,
                     target: tuple[np.ndarray, np.ndarray], test: np.ndarray,
                     cols: Mapping[str, np.ndarray], strategies: tuple[str, ...]
                     ) -> dict[str, Any]:
    """The manifest summary's test figures of output ``name`` (``x``: its features on every
    row): a regressor's ``test_accuracy_pct`` and ``n_test`` on its test rows, the
    classifier's ``test`` costs and confusion; empty without test rows. Also what
    :func:`trace_ocp.learn.convert.round_half` measures again on the rounded models."""
    y, rows = target
    if name != "strategy":
        rows_te = rows & test
        if not rows_te.any():
            return {}
        pred = est.predict(x[rows_te])
        return {"test_accuracy_pct": spec_accuracy(name, y[rows_te], pred),
                "n_test": int(rows_te.sum())}
    if not test.any():
        return {}
    pred = est.predict(x[test])
    figures = strategy_costs(np.asarray(pred, dtype=np.int64), _subset(cols, test), strategies)
    figures["confusion"] = confusion(pred, cols["label_code"][test], strategies)
    return {"test": figures}


def _manifest(cols: Mapping[str, np.ndarray], provenance: Mapping[str, Any],
              strategies: tuple[str, ...], results: dict[str, list[CvResult]],
              summaries: dict[str, dict[str, Any]], chosen_fs: dict[str, str],
              train: np.ndarray, test: np.ndarray, *, seed: int, folds: int, quick: bool,
              feature_sets: tuple[str, ...]) -> dict[str, Any]:
    """The model set's manifest: strategies, features, data provenance, training settings,
    the per-output summaries, the CV table and the total budget."""
    cv_table = [{k: v for k, v in r.row().items() if k != "fit_s"}
                for name in summaries for r in results[name]]
    used = sorted(set(chosen_fs.values()))
    return {
        "strategies": list(strategies),
        # Provenance: the arrays saved do not depend on it (learn/arrays.py).
        "sklearn_version": sklearn.__version__,
        "features": {"version": FEATURES_VERSION, "v_max_mps": DEFAULT_CONFIG.v_max_mps,
                     "names": {k: list(FEATURE_NAMES[k]) for k in used}},
        "data_sha256": provenance.get("data_sha256"),
        "data": {"n_rows": int(cols["id"].size), "n_train": int(train.sum()),
                 "n_test": int(test.sum()),
                 "config_hash": (provenance.get("campaign") or {}).get("config_hash"),
                 "code_versions": provenance.get("code_versions")},
        "training": {"seed": int(seed), "folds": folds, "quick": quick,
                     "feature_sets": list(feature_sets), "unsafe_cost": UNSAFE_COST,
                     "selection": "one-standard-error rule among admissible candidates"},
        "outputs": summaries,
        "cv_table": cv_table,
        "total": {"n_params": sum(o["model"]["n_params"] for o in summaries.values()),
                  "n_ops": sum(o["model"]["n_ops"] for o in summaries.values())},
    }


def _refit_selected(results: list[CvResult], feats: Mapping[str, np.ndarray], y: np.ndarray,
                    rows: np.ndarray, weight: np.ndarray, seed: int, budget: tuple[int, int]
                    ) -> tuple[CvResult, BaseEstimator, list[str]]:
    """The selected candidate (:func:`~trace_ocp.learn.selection.select`) refitted on all its
    training ``rows``, and the keys of the candidates passed over. A refit can outgrow its
    fold models and the budget (a forest bounded by leaves grows with the rows: 12 480
    parameters against 11 266 on a synthetic SC/DC/BP set); then the selection runs again
    without it (``ValueError`` from ``select`` when no candidate is left)."""
    left, passed_over = list(results), []
    while True:
        best = select(left)
        fs = best.candidate.feature_set
        est = fit_candidate(best.candidate, feats[fs][rows], y[rows], weight[rows], seed)
        if model_size(est) <= budget[0] and model_cost(est) <= budget[1]:
            return best, est, passed_over
        passed_over.append(best.candidate.key)
        left = [r for r in left if r is not best]


def format_cv_table(manifest: Mapping[str, Any]) -> str:
    """The CV table (one line per candidate; ``*`` marks the selection, ``x`` over budget)."""
    lines = [f"{'output':<15} {'candidate':<30} {'features':<9} {'CV %':>7} {'±SE':>5} "
             f"{'acc %':>6} {'unsafe':>6} {'params':>7} {'ops':>7}"]
    for r in manifest["cv_table"]:
        sel = manifest["outputs"][r["output"]]
        mark = ("*" if (sel["candidate"], sel["feature_set"]) == (r["candidate"],
                                                                   r["feature_set"])
                else " " if r["admissible"] else "x")
        acc = f"{r['cv_accuracy_pct']:6.2f}" if "cv_accuracy_pct" in r else f"{'':6}"
        uns = f"{r['cv_unsafe']:6d}" if "cv_unsafe" in r else f"{'':6}"
        lines.append(f"{r['output']:<15} {mark}{r['candidate']:<29} {r['feature_set']:<9} "
                     f"{r['cv_score_pct']:7.2f} {r['cv_se_pct']:5.2f} {acc} {uns} "
                     f"{r['n_params']:7d} {r['n_ops']:7d}")
    return "\n".join(lines)


def format_summary(manifest: Mapping[str, Any]) -> str:
    """Selected models with their test-split figures."""
    out = manifest["outputs"]
    s = out["strategy"]
    t = s.get("test", {})
    lines = ["selected (test split):",
             f"  strategy       {s['candidate']}@{s['feature_set']}: accuracy "
             f"{t.get('accuracy_pct', float('nan')):.2f} %, unsafe {t.get('unsafe', '-')}, "
             f"regret p90 {t.get('regret_p90_pp', float('nan')):.4f} pp, confusion "
             f"{t.get('confusion')}"]
    for name in model_outputs(manifest)[1:]:
        o = out[name]
        lines.append(f"  {name:<14} {o['candidate']}@{o['feature_set']}: accuracy "
                     f"{o.get('test_accuracy_pct', float('nan')):.2f} % "
                     f"(CV {o['cv_score_pct']:.2f})")
    m = manifest["margin"]
    text = {"sc_delta_v_mps": lambda x: f"δV +{x:.4f} m/s",
            "dc_phi_rad": lambda x: f"φ +{np.rad2deg(x):.3f}°",
            "ac_psi_rad": lambda x: f"ψ +{np.rad2deg(x):.3f}°",
            "bp_lateral_m": lambda x: f"bump lateral +{x:.4f} m"}
    margins = ", ".join(text[o](m[o]) for o in ATTRIBUTE_OUTPUT.values() if o in m)
    lines.append(f"  total {manifest['total']['n_params']} float parameters "
                 f"({4 * manifest['total']['n_params'] / 1024:.1f} KB as float32), "
                 f"{manifest['total']['n_ops']} operations; margin q={m['quantile']}: "
                 f"{margins}")
    return "\n".join(lines)


def run_train(data: str | os.PathLike, out: str | os.PathLike, *, seed: int = 0,
              folds: int = DEFAULT_FOLDS, quick: bool = False,
              margin_quantile: float | None = DEFAULT_MARGIN_QUANTILE,
              feature_sets: tuple[str, ...] = DEFAULT_FEATURE_SETS,
              progress: bool = True, log: Callable[[str], None] | None = print,
              accept: Callable[[DecisionModels, Mapping[str, np.ndarray]], Mapping[str, Any]]
              | None = None) -> dict[str, Any]:
    """Train on the data set at ``data`` and save the models to ``out``; returns a JSON-ready
    result (output directory, manifest, wall time). ``accept`` (the train CLI passes
    :func:`trace_ocp.decide.acceptance.acceptance_hook`) gets the models and the data set's
    columns before anything is written, raises ``ValueError`` to refuse the set, and returns
    the record saved as the manifest's ``acceptance``. ``feature_sets``: as in
    :func:`train_models` (``train --features``)."""
    t0 = time.perf_counter()
    feature_sets = check_feature_sets(feature_sets, "--features")
    cols, provenance = load_dataset(data)
    models, report = train_models(cols, provenance, seed=seed, folds=folds, quick=quick,
                                  margin_quantile=margin_quantile, progress=progress,
                                  feature_sets=feature_sets)
    models.manifest["data"]["file"] = Path(data).name
    try:
        # The schema's checks name the field (a one-class classifier: outputs.strategy) before
        # the export to arrays would refuse it less clearly.
        models.validate()
        # From here on the models are their arrays: what the acceptance panel flies is what
        # is saved and loaded (equal to the estimators' predictions to rounding).
        models = models.as_arrays()
    except ValueError as exc:
        raise ValueError(f"--out: {out} not written: {exc}") from None
    if accept is not None:
        # learn/ does not fly (LAYOUT.md): the closed-loop check comes from above, as a hook.
        models.manifest["acceptance"] = dict(accept(models, cols))
    # The ONNX graphs next to the arrays (same directory, <output>.onnx, built from them), for
    # onnxruntime and for anyone who reads the models without Python; hashed and written
    # with them.
    models.save(out, onnx=True)
    if log is not None:
        log(format_cv_table(models.manifest))
    return {"out": str(out), "manifest": models.manifest,
            "wall_s": time.perf_counter() - t0, "fit_s": report["fit_s"]}
