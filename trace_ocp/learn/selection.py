"""K-fold cross-validation and the per-output selection rule (§3.5, Tables 3 and 5).

Scores (higher is better, in %):

* strategy: the cost-weighted accuracy 100·(1 − (cheap + UNSAFE_COST·unsafe) / n), where an
  *unsafe* error picks a strategy that is infeasible for that encounter while the labelled one
  is feasible, and a *cheap* error is any other wrong class (both feasible: it costs the small
  energy difference, median 0.11 %). The same rule for any number K of strategies (SC/DC,
  SC/DC/AC, with the bump BP; with two, "the labelled one" is "the other one"). Plain
  accuracy, unsafe count and energy regret are reported next to it.
* regressions: SPEC.md's accuracy, 100 − MAE as % of the range (3 s t2, 5 m/s δV, 30° φ; the
  bump's parameters on the width of its box, :data:`~trace_ocp.learn.zoo.ACCURACY_RANGE`).

Selection per output: a candidate is admissible when every fold's fitted model fits that
output's budget (:func:`~trace_ocp.learn.zoo.budget_for`; SC/DC:
:data:`~trace_ocp.learn.zoo.BUDGET`; float parameters and operations); among the
admissible ones, the smallest (fewest parameters, then fewest operations) whose mean CV score
is within one standard error of the best admissible score wins (the one-standard-error rule:
accuracy differences smaller than the fold-to-fold noise do not buy parameters).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.model_selection import KFold, StratifiedKFold
from sklearn.pipeline import Pipeline

from trace_ocp.dataset import DEFAULT_STRATEGIES, LABEL_CODES
from trace_ocp.learn.zoo import (
    ACCURACY_RANGE,
    BUDGET,
    UNSAFE_COST,
    Candidate,
    model_cost,
    model_size,
)


def spec_accuracy(output: str, y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """SPEC.md §2: 100 − mean absolute error as a percentage of the output's range."""
    return float(100.0 - 100.0 * np.mean(np.abs(y_pred - y_true)) / ACCURACY_RANGE[output])


def strategy_matrix(cols: Mapping[str, np.ndarray], strategies: Sequence[str], suffix: str
                    ) -> np.ndarray:
    """(n, K) stack of the per-strategy columns ``<s>_<suffix>`` in ``strategies`` order."""
    return np.stack([cols[f"{s.lower()}_{suffix}"] for s in strategies], axis=1)


def code_columns(codes: np.ndarray, strategies: Sequence[str]) -> np.ndarray:
    """Column index in ``strategies`` order of each LABEL_CODES code (ValueError if a code
    names a strategy that is not among them)."""
    lookup = np.full(max(LABEL_CODES.values()) + 1, -1, dtype=np.int64)
    for k, s in enumerate(strategies):
        lookup[LABEL_CODES[s]] = k
    codes = np.asarray(codes, dtype=np.int64)
    bad = (codes < 0) | (codes >= lookup.size)
    cols = np.where(bad, -1, lookup[np.clip(codes, 0, lookup.size - 1)])
    if np.any(cols < 0):
        raise ValueError(f"label: code {int(codes[cols < 0][0])} is not one of "
                         f"{list(strategies)}")
    return cols


def unsafe_label_rows(label: np.ndarray, feasible: np.ndarray,
                      strategies: Sequence[str] = DEFAULT_STRATEGIES) -> np.ndarray:
    """Rows where a wrong class can be unsafe: the labelled strategy is feasible and at least
    one other strategy is not. ``feasible`` is (n, K) in ``strategies`` order."""
    feasible = np.asarray(feasible, dtype=bool)
    rows = np.arange(feasible.shape[0])
    own = code_columns(label, strategies)
    return feasible[rows, own] & (np.sum(~feasible, axis=1) > 0)


def unsafe_rows(label: np.ndarray, sc_feasible: np.ndarray, dc_feasible: np.ndarray
                ) -> np.ndarray:
    """SC/DC rows where only the labelled strategy is feasible: the wrong class there is
    unsafe (:func:`unsafe_label_rows` with two strategies)."""
    return unsafe_label_rows(label, np.stack([sc_feasible, dc_feasible], axis=1))


def strategy_costs(pred: np.ndarray, cols: Mapping[str, np.ndarray],
                   strategies: Sequence[str] = DEFAULT_STRATEGIES) -> dict:
    """What the picks ``pred`` (LABEL_CODES) cost on rows of data-set columns ``cols`` among
    ``strategies``: accuracy, unsafe picks (the pick infeasible, the label feasible), picks of
    an infeasible strategy, the cost-weighted score and the energy regret in percentage points
    against the data set's optimum (over feasible picks)."""
    label = cols["label_code"]
    feas = strategy_matrix(cols, strategies, "feasible")
    inc = strategy_matrix(cols, strategies, "energy_increase_pct")
    rows = np.arange(pred.size)
    picked, own = code_columns(pred, strategies), code_columns(label, strategies)
    wrong = pred != label
    picked_feasible = feas[rows, picked]
    unsafe = wrong & ~picked_feasible & feas[rows, own]
    regret = inc[rows, picked] - inc[rows, own]
    ok = picked_feasible & np.isfinite(regret)
    n = max(pred.size, 1)
    cheap = int(np.sum(wrong & ~unsafe))
    return {
        "n": int(pred.size),
        "accuracy_pct": float(100.0 * np.mean(~wrong)) if pred.size else float("nan"),
        "score_pct": float(100.0 * (1.0 - (cheap + UNSAFE_COST * np.sum(unsafe)) / n)),
        "unsafe": int(np.sum(unsafe)),
        "infeasible_picks": int(np.sum(~picked_feasible)),
        "regret_median_pp": float(np.median(regret[ok])) if ok.any() else float("nan"),
        "regret_p90_pp": float(np.percentile(regret[ok], 90)) if ok.any() else float("nan"),
        "regret_max_pp": float(np.max(regret[ok])) if ok.any() else float("nan"),
    }


def confusion(pred: np.ndarray, label: np.ndarray,
              strategies: Sequence[str] = DEFAULT_STRATEGIES) -> list[list[int]]:
    """K × K confusion matrix, rows = data-set label, columns = prediction, in ``strategies``
    order (SC/DC: 2 × 2)."""
    codes = [LABEL_CODES[s] for s in strategies]
    return [[int(np.sum((label == i) & (pred == j))) for j in codes] for i in codes]


@dataclass
class CvResult:
    """Cross-validation of one candidate: per-fold scores, out-of-fold predictions, and the
    largest size and cost of its fold models."""

    candidate: Candidate
    fold_scores: np.ndarray
    oof: np.ndarray
    n_params: int
    n_ops: int
    fit_s: float
    extra: dict = field(default_factory=dict)
    # (parameters, operations) share of the output; None: the SC/DC :data:`BUDGET`.
    budget: tuple[int, int] | None = None

    @property
    def score(self) -> float:
        return float(np.mean(self.fold_scores))

    @property
    def se(self) -> float:
        k = self.fold_scores.size
        return float(np.std(self.fold_scores, ddof=1) / np.sqrt(k)) if k > 1 else 0.0

    @property
    def admissible(self) -> bool:
        max_params, max_ops = (BUDGET[self.candidate.output] if self.budget is None
                               else self.budget)
        return self.n_params <= max_params and self.n_ops <= max_ops

    def row(self) -> dict:
        return {"output": self.candidate.output, "candidate": self.candidate.name,
                "family": self.candidate.family, "feature_set": self.candidate.feature_set,
                "cv_score_pct": self.score, "cv_se_pct": self.se, "n_params": self.n_params,
                "n_ops": self.n_ops, "admissible": self.admissible, "fit_s": self.fit_s,
                **self.extra}


def _fit(est: BaseEstimator, X: np.ndarray, y: np.ndarray, weight: np.ndarray | None
         ) -> BaseEstimator:
    if weight is None:
        return est.fit(X, y)
    key = "model__sample_weight" if isinstance(est, Pipeline) else "sample_weight"
    return est.fit(X, y, **{key: weight})


def fit_candidate(cand: Candidate, X: np.ndarray, y: np.ndarray, weight: np.ndarray | None,
                  seed: int) -> BaseEstimator:
    """The candidate's estimator fitted on (X, y); ``weight`` is used if it is weighted."""
    return _fit(cand.build(seed, X.shape[1]), X, y, weight if cand.weighted else None)


def cross_validate(cand: Candidate, X: np.ndarray, y: np.ndarray, *, folds: int, seed: int,
                   weight: np.ndarray | None = None,
                   cols: Mapping[str, np.ndarray] | None = None,
                   strategies: Sequence[str] = DEFAULT_STRATEGIES,
                   budget: tuple[int, int] | None = None) -> CvResult:
    """K-fold CV (stratified for the classifier), seeded. ``cols`` (the rows' data-set
    columns) is needed for the classifier's costs among ``strategies``; ``budget`` is the
    output's share (None: :data:`BUDGET`)."""
    is_clf = cand.output == "strategy"
    splitter = (StratifiedKFold if is_clf else KFold)(folds, shuffle=True, random_state=seed)
    oof = np.zeros(y.shape, dtype=y.dtype if is_clf else float)
    scores, sizes, costs = [], [], []
    t0 = time.perf_counter()
    for train_idx, test_idx in splitter.split(X, y):
        w = None if weight is None else weight[train_idx]
        est = fit_candidate(cand, X[train_idx], y[train_idx], w, seed)
        oof[test_idx] = est.predict(X[test_idx])
        if is_clf:
            sub = {k: v[test_idx] for k, v in cols.items()}
            scores.append(strategy_costs(oof[test_idx], sub, strategies)["score_pct"])
        else:
            scores.append(spec_accuracy(cand.output, y[test_idx], oof[test_idx]))
        sizes.append(model_size(est))
        costs.append(model_cost(est))
    extra: dict = {}
    if is_clf:
        c = strategy_costs(oof, cols, strategies)
        extra = {"cv_accuracy_pct": c["accuracy_pct"], "cv_unsafe": c["unsafe"],
                 "cv_regret_p90_pp": c["regret_p90_pp"]}
    return CvResult(cand, np.array(scores), oof, max(sizes), max(costs),
                    time.perf_counter() - t0, extra, budget)


def select(results: list[CvResult]) -> CvResult:
    """The selection rule of the module docstring; raises ``ValueError`` if no candidate of the
    output fits its budget."""
    admissible = [r for r in results if r.admissible]
    if not admissible:
        out = results[0].candidate.output if results else "?"
        budget = results[0].budget if results and results[0].budget else BUDGET.get(out)
        raise ValueError(f"{out}: no candidate fits the budget {budget}")
    best = max(admissible, key=lambda r: r.score)
    near = [r for r in admissible if r.score >= best.score - best.se]
    return min(near, key=lambda r: (r.n_params, r.n_ops, -r.score))
