"""The candidate models of each output (the role of COSMOS's model pool, §3.5, Table 3).

Outputs (:data:`OUTPUTS`): the strategy classifier and four regressors, SC t2, SC δV, DC t2 and
DC φ (radians); a data set that also labels AC adds AC t2 and AC ψ (radians), one that labels
the minimum-snap bump BP (:mod:`trace_ocp.maneuvers.bump`) adds its four parameters, peak time
``bp_t_peak_s``, end time ``bp_t_end_s``, relative lateral offset ``bp_lateral_m`` and UAV-A's
share ``bp_split`` (:func:`outputs_for`, :func:`budget_for`). Every candidate is a
scikit-learn estimator (``__init__`` stores parameters, ``fit`` returns ``self``) from a family
the C generator evaluates exactly and cheaply: dense MLPs, tree ensembles, Gaussian processes
on a small support set, linear models, constants.

:func:`model_size` and :func:`model_cost` measure a fitted candidate: float parameters (what
goes onboard as float32) and arithmetic operations of one evaluation. :data:`BUDGET` caps them
per output so that the whole decision fits 128 KB of float32 parameters (32 768 numbers) and
about 5 µs in C (≈ 20 000 operations at a few operations per ns); :func:`budget_for` shares
the same totals among the outputs of any other set of strategies.

The bump's box is :func:`trace_ocp.maneuvers.waypoints.bump_bounds` (numpy and the config only, so
the
learning modules still load without the simulator, tests/test_imports.py).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin, clone
from sklearn.ensemble import (
    BaggingClassifier,
    GradientBoostingClassifier,
    GradientBoostingRegressor,
    RandomForestClassifier,
)
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import ConstantKernel, DotProduct, Matern, WhiteKernel
from sklearn.linear_model import Ridge
from sklearn.neural_network import MLPClassifier, MLPRegressor
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.tree import DecisionTreeClassifier
from sklearn.utils.validation import check_is_fitted, validate_data

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.dataset import BUMP, STRATEGY_PARAMS
from trace_ocp.learn.features import INVARIANT_FEATURE_SETS
from trace_ocp.maneuvers.waypoints import bump_bounds

OUTPUTS = ("strategy", "sc_t2_s", "sc_delta_v_mps", "dc_t2_s", "dc_phi_rad")
REGRESSION_OUTPUTS = OUTPUTS[1:]
# The regression outputs of each strategy (SI): the waypoint strategies' maneuver start t2 and
# attribute; the bump's four parameters in trace_ocp.maneuvers.bump.PARAM_NAMES order, named as
# their
# data-set columns (trace_ocp.dataset.STRATEGY_PARAMS; its start t2 is fixed, bump_bounds).
STRATEGY_OUTPUTS = {"SC": ("sc_t2_s", "sc_delta_v_mps"), "DC": ("dc_t2_s", "dc_phi_rad"),
                    "AC": ("ac_t2_s", "ac_psi_rad"),
                    BUMP: tuple(f"bp_{name}" for name in STRATEGY_PARAMS[BUMP])}
# The attribute output of each strategy (the one a safety margin raises): δV, φ, ψ, and the
# bump's lateral offset (a larger offset is safer: the separation grows monotonically with it,
# trace_ocp.maneuvers.bump's reciprocity paragraph).
ATTRIBUTE_OUTPUT = {"SC": "sc_delta_v_mps", "DC": "dc_phi_rad", "AC": "ac_psi_rad",
                    "BP": "bp_lateral_m"}
# Strategy each regression output belongs to (its training rows: where that strategy is
# feasible, so the target is a true optimum).
OUTPUT_STRATEGY = {o: s for s, outs in STRATEGY_OUTPUTS.items() for o in outs}
# The bump's outputs in trace_ocp.maneuvers.bump.PARAM_NAMES order (the columns of
# Prediction.bp_params).
BP_OUTPUTS = STRATEGY_OUTPUTS["BP"]


# SPEC.md §2 accuracy: 100 − MAE as % of these ranges (3 s t2, 5 m/s δV, 30° φ; ψ is scored
# on its own 30° range, config.psi_max_deg; each bump parameter on the width of its box, for
# the default config 7.4 s t_peak, 3 s t_end, 8 m lateral, 1 split).
ACCURACY_RANGE: dict[str, float] = {
    "sc_t2_s": 3.0, "sc_delta_v_mps": 5.0, "dc_t2_s": 3.0,
    "dc_phi_rad": float(np.deg2rad(30.0)), "ac_t2_s": 3.0,
    "ac_psi_rad": float(np.deg2rad(30.0)),
    **{output: float(hi - lo) for output, lo, hi in
       zip(BP_OUTPUTS, *bump_bounds(DEFAULT_CONFIG)[1:], strict=True)}}
FAMILIES = ("mlp", "trees", "gp", "linear", "constant")
# The onboard totals of the whole decision: 128 KB of float32 parameters and ≈ 5 µs.
TOTAL_PARAMS = 32768
TOTAL_OPS = 20000
# (float parameters, operations) per output of the SC/DC decision (totals 30 720 and 19 000).
BUDGET = {"strategy": (16384, 8000), "sc_t2_s": (1024, 1000), "sc_delta_v_mps": (6144, 4500),
          "dc_t2_s": (1024, 1000), "dc_phi_rad": (6144, 4500)}
# Another strategy's regressors get the shares of the SC/DC ones by kind (t2 as t2, ψ as φ).
STRATEGY_BUDGET = {"t2_s": BUDGET["dc_t2_s"], "attribute": BUDGET["dc_phi_rad"]}
# The kind of every regression output, for its budget share and its candidates: the
# attributes, and the "t2-like" rest (t2; the bump's times and split, whose optimum the box
# pins near its bounds, docs/horizon.md: t_end at the horizon, t2 fixed).
OUTPUT_KIND = {o: "attribute" if o in ATTRIBUTE_OUTPUT.values() else "t2_s"
               for o in OUTPUT_STRATEGY}
# The smallest share a t2-like output keeps when the totals cannot hold every nominal share
# (budget_for): a quarter of its nominal share, still 3.5 × what the largest t2 candidate of the
# quick zoo needs (mlp_3 on the 13 relative features: 72 parameters, 118 operations).
T2_MIN_BUDGET = (STRATEGY_BUDGET["t2_s"][0] // 4, STRATEGY_BUDGET["t2_s"][1] // 4)


def outputs_for(strategies: tuple[str, ...]) -> tuple[str, ...]:
    """The outputs of a decision among ``strategies`` (in LABEL_CODES order): the classifier,
    then the regressors of each strategy (t2 and the attribute; the bump's four parameters).
    SC/DC gives :data:`OUTPUTS`."""
    unknown = [s for s in strategies if s not in STRATEGY_OUTPUTS]
    if unknown or len(strategies) < 2 or len(set(strategies)) != len(strategies):
        raise ValueError(f"strategies: must be at least two distinct names of "
                         f"{tuple(STRATEGY_OUTPUTS)}, got {list(strategies)}")
    order = [s for s in STRATEGY_OUTPUTS if s in strategies]
    return ("strategy", *(o for s in order for o in STRATEGY_OUTPUTS[s]))


def _nominal_budget() -> dict[str, tuple[int, int]]:
    return {o: BUDGET.get(o) or STRATEGY_BUDGET[OUTPUT_KIND[o]] for o in OUTPUT_STRATEGY}


def budget_for(strategies: tuple[str, ...]) -> dict[str, tuple[int, int]]:
    """Per-output (parameters, operations) budget of a decision among ``strategies``.

    SC/DC: :data:`BUDGET`. Otherwise every regressor gets its nominal share by kind
    (:data:`OUTPUT_KIND`, :data:`STRATEGY_BUDGET`: 1024 / 1000 for t2 and the bump's times and
    split, 6144 / 4500 for δV, φ, ψ and the bump's lateral offset) and the classifier what is
    left of :data:`TOTAL_PARAMS` / :data:`TOTAL_OPS` (SC/DC/AC: 11 264 / 3 500, unchanged).

    The classifier keeps at least that SC/DC/AC share, which holds the 32 × 32 MLP of three or
    four classes (3 232 operations for three classes on the relative features, models-ac; 3 298
    for four); with less no classifier of the zoo is admissible. Where the nominal shares leave
    it less, the shortfall (separately in parameters and operations) comes out of the t2-like
    shares first, equally, down to :data:`T2_MIN_BUDGET` (their candidates are small), then out
    of the attribute shares, equally. With the numbers of this module:

    * SC/DC/BP: nominal regressors 23 552 / 18 500 would leave the classifier 9 216 / 1 500;
      the five t2-like outputs give 2 050 / 2 000 up and get 614 / 600 each, the three
      attributes keep 6 144 / 4 500, the classifier gets 11 266 / 3 500;
    * SC/DC/AC/BP: nominal regressors 30 720 / 24 000 exceed the totals; the six t2-like
      outputs drop to 256 / 250, the four attributes to 4 992 / 3 750 (the 32 × 32 tanh MLP,
      4 335 operations, no longer fits them; the 20-neuron MLPs do), the classifier keeps
      11 264 / 3 500;
    * two strategies with BP (SC/BP, DC/BP): the nominal shares fit, the classifier gets the
      rest (16 384 / 7 000).
    """
    outputs = outputs_for(strategies)
    if outputs == OUTPUTS:
        return dict(BUDGET)
    nominal = _nominal_budget()
    floor = _classifier_floor()
    regressors = {o: nominal[o] for o in outputs[1:]}
    shares = [_shrink({o: b[k] for o, b in regressors.items()}, total - floor[k],
                      T2_MIN_BUDGET[k]) for k, total in enumerate((TOTAL_PARAMS, TOTAL_OPS))]
    out = {o: (shares[0][o], shares[1][o]) for o in outputs[1:]}
    clf = (TOTAL_PARAMS - sum(b[0] for b in out.values()),
           TOTAL_OPS - sum(b[1] for b in out.values()))
    return {"strategy": clf, **out}


def _classifier_floor() -> tuple[int, int]:
    """The classifier's share in the SC/DC/AC decision (every nominal share fits there)."""
    used = [_nominal_budget()[o] for o in outputs_for(("SC", "DC", "AC"))[1:]]
    return TOTAL_PARAMS - sum(b[0] for b in used), TOTAL_OPS - sum(b[1] for b in used)


def _shrink(shares: dict[str, int], available: int, t2_min: int) -> dict[str, int]:
    """One component (parameters or operations) of :func:`budget_for`: ``shares`` as they are
    if they fit ``available``, else reduced, t2-like ones first down to ``t2_min``, then the
    attributes, each group equally (integer shares, the sum never above ``available``)."""
    excess = sum(shares.values()) - available
    if excess <= 0:
        return dict(shares)
    out = dict(shares)
    for kind, minimum in (("t2_s", t2_min), ("attribute", 0)):
        group = [o for o in out if OUTPUT_KIND[o] == kind]
        if not group or excess <= 0:
            continue
        give = min(excess, sum(out[o] - minimum for o in group))
        cut = -(-give // len(group))  # ceil: the group gives at least its part of the excess
        for o in group:
            out[o] = max(out[o] - cut, minimum)
        excess = sum(out.values()) - available
    if excess > 0:
        raise ValueError(f"strategies: the totals {TOTAL_PARAMS} parameters / {TOTAL_OPS} "
                         f"operations cannot hold {len(shares)} regressors and the classifier")
    return out


# Misclassification cost of an unsafe pick (a strategy infeasible for that encounter while the
# other one is feasible) relative to a cheap one (both feasible: median energy cost 0.11 %).
UNSAFE_COST = 5.0
# Cost of one exp() in the operation count (a polynomial evaluation in C).
EXP_OPS = 20


class ConstantRegressor(RegressorMixin, BaseEstimator):
    """Predicts one constant: the median of the training targets (a legitimate t2 model when
    the optimum sits at its bound)."""

    def fit(self, X: np.ndarray, y: np.ndarray) -> ConstantRegressor:
        X, y = validate_data(self, X, y)
        self.constant_ = float(np.median(y))
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        check_is_fitted(self)
        X = validate_data(self, X, reset=False)
        return np.full(X.shape[0], self.constant_)


class SubsetRegressor(RegressorMixin, BaseEstimator):
    """Fits ``estimator`` on a seeded random subset of ``n_support`` training rows: the small
    support set that keeps a Gaussian process cheap enough to evaluate onboard."""

    def __init__(self, estimator: BaseEstimator | None = None, n_support: int = 256,
                 random_state: int = 0) -> None:
        self.estimator = estimator
        self.n_support = n_support
        self.random_state = random_state

    def fit(self, X: np.ndarray, y: np.ndarray) -> SubsetRegressor:
        X, y = validate_data(self, X, y)
        if self.estimator is None or self.n_support < 1:
            raise ValueError("n_support: must be >= 1 with an estimator")
        rng = np.random.default_rng(self.random_state)
        rows = np.sort(rng.permutation(X.shape[0])[:self.n_support])
        self.estimator_ = clone(self.estimator).fit(X[rows], y[rows])
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        check_is_fitted(self)
        return self.estimator_.predict(X)


def _scaled(est: BaseEstimator) -> Pipeline:
    return Pipeline([("scale", StandardScaler()), ("model", est)])


def _gp(kernel: str, n_features: int, seed: int, n_support: int) -> SubsetRegressor:
    # Double precision throughout (the arrays and the ONNX graphs too); no return_std, no
    # normalize_y (the decision needs the mean only).
    if kernel == "matern12":
        k = ConstantKernel(1.0) * Matern(length_scale=np.ones(n_features), nu=0.5)
    else:
        k = ConstantKernel(1.0) * DotProduct(sigma_0=1.0)
    gp = GaussianProcessRegressor(k + WhiteKernel(1e-3), normalize_y=False, random_state=seed)
    return SubsetRegressor(_scaled(gp), n_support=n_support, random_state=seed)


@dataclass(frozen=True)
class Candidate:
    """One candidate of one output: ``build(seed, n_features)`` gives the unfitted estimator;
    ``weighted`` trains with the cost-sensitive sample weights (unsafe rows × UNSAFE_COST)."""

    output: str
    name: str
    family: str
    feature_set: str
    build: Callable[[int, int], BaseEstimator]
    weighted: bool = False

    @property
    def key(self) -> str:
        return f"{self.name}@{self.feature_set}"


def _mlp_clf(activation: str, max_iter: int = 1500) -> Callable[[int, int], BaseEstimator]:
    # L-BFGS rather than Adam: on this data set +1.4 points of CV accuracy for 32 × 32 and
    # half the training time (full-batch problem of a few thousand rows).
    return lambda s, f: _scaled(MLPClassifier(hidden_layer_sizes=(32, 32),
                                              activation=activation, solver="lbfgs",
                                              max_iter=max_iter, random_state=s))


def classifier_candidates(feature_sets: tuple[str, ...], quick: bool = False
                          ) -> list[Candidate]:
    """Strategy classifiers: the paper's bagged trees, random forests (unbounded and bounded
    to fit the budget), gradient boosting, MLPs, and cost-sensitive variants."""
    out: list[Candidate] = []

    def add(name: str, family: str, fs: str, build: Callable[[int, int], BaseEstimator],
            weighted: bool = False) -> None:
        out.append(Candidate("strategy", name, family, fs, build, weighted))

    for fs in feature_sets:
        # On the paper's features L-BFGS runs to any max_iter without a better CV score (83.9 %
        # after 1500 iterations, 2.5 min of the training run): 400 keeps the reference cheap.
        add("mlp_32x32", "mlp", fs, _mlp_clf("relu", 1500 if fs in INVARIANT_FEATURE_SETS
                                             else 400))
        add("random_forest_small", "trees", fs, lambda s, f: RandomForestClassifier(
            32, max_leaf_nodes=48, random_state=s, n_jobs=1))
        if quick:
            continue
        # The paper's reference models on every feature set.
        add("bagged_trees", "trees", fs, lambda s, f: BaggingClassifier(
            DecisionTreeClassifier(), n_estimators=100, random_state=s, n_jobs=1))
        add("random_forest", "trees", fs, lambda s, f: RandomForestClassifier(
            200, random_state=s, n_jobs=1))
        add("gradient_boosting", "trees", fs, lambda s, f: GradientBoostingClassifier(
            n_estimators=200, max_depth=3, random_state=s))
        if fs not in INVARIANT_FEATURE_SETS:
            continue
        # tanh and cost-sensitive variants on the invariant sets only (training time).
        add("mlp_32x32_tanh", "mlp", fs, _mlp_clf("tanh"))
        add("mlp_32x32_costsens", "mlp", fs, _mlp_clf("relu"), weighted=True)
        add("mlp_32x32_tanh_costsens", "mlp", fs, _mlp_clf("tanh"), weighted=True)
        add("random_forest_small_costsens", "trees", fs, lambda s, f: RandomForestClassifier(
            32, max_leaf_nodes=48, random_state=s, n_jobs=1), weighted=True)
        add("gradient_boosting_costsens", "trees", fs, lambda s, f: GradientBoostingClassifier(
            n_estimators=200, max_depth=3, random_state=s), weighted=True)
    return out


def _mlp_reg(hidden: tuple[int, ...], activation: str = "relu"
             ) -> Callable[[int, int], BaseEstimator]:
    # tol well below the default 1e-4: φ in radians has a squared loss of ~1e-4, where L-BFGS
    # would stop early (CV accuracy 97.7 % instead of 99.3 % for 32 × 32).
    return lambda s, f: _scaled(MLPRegressor(hidden_layer_sizes=hidden, activation=activation,
                                             solver="lbfgs", max_iter=3000, tol=1e-8,
                                             random_state=s))


def regressor_candidates(output: str, feature_sets: tuple[str, ...], quick: bool = False
                         ) -> list[Candidate]:
    """Regressors of one attribute output: the paper's MLPs (3 and 20 hidden neurons),
    Kriging (Matérn-½ and linear kernels) on a support subset, a wider MLP, gradient boosting,
    ridge and a constant. t2-like outputs (:data:`OUTPUT_KIND`: t2, whose optimum sits at the
    bound, and the bump's times and split, whose budget admits small models only) get the
    cheap ones only."""
    out: list[Candidate] = []
    # The set the full list runs on: the t_col set when asked for, else the invariant one.
    main = next((fs for fs in ("relative_tcol", "relative") if fs in feature_sets),
                feature_sets[0])

    def add(name: str, family: str, fs: str, build: Callable[[int, int], BaseEstimator]
            ) -> None:
        out.append(Candidate(output, name, family, fs, build))

    add("constant", "constant", main, lambda s, f: ConstantRegressor())
    add("ridge", "linear", main, lambda s, f: _scaled(Ridge(alpha=1e-3)))
    add("mlp_3", "mlp", main, _mlp_reg((3,)))
    if quick:
        return out
    if OUTPUT_KIND.get(output) == "t2_s":
        add("gradient_boosting_small", "trees", main, lambda s, f: GradientBoostingRegressor(
            n_estimators=50, max_depth=2, random_state=s))
        return out
    add("mlp_20", "mlp", main, _mlp_reg((20,)))
    add("mlp_20_tanh", "mlp", main, _mlp_reg((20,), "tanh"))
    add("mlp_32x32_tanh", "mlp", main, _mlp_reg((32, 32), "tanh"))
    add("gradient_boosting_60", "trees", main, lambda s, f: GradientBoostingRegressor(
        n_estimators=60, max_depth=3, learning_rate=0.2, random_state=s))
    add("kriging_matern12_200", "gp", main, lambda s, f: _gp("matern12", f, s, 200))
    add("kriging_linear_200", "gp", main, lambda s, f: _gp("linear", f, s, 200))
    add("kriging_matern12_64", "gp", main, lambda s, f: _gp("matern12", f, s, 64))
    for fs in feature_sets:
        if fs != main:
            add("mlp_20", "mlp", fs, _mlp_reg((20,)))
    return out


# ----------------------------------------------------------------------------------------------
# Size and cost of a fitted model
# ----------------------------------------------------------------------------------------------

def _steps(est: BaseEstimator) -> list[BaseEstimator]:
    if isinstance(est, SubsetRegressor):
        return _steps(est.estimator_)
    if isinstance(est, Pipeline):
        return [s for _, s in est.steps]
    return [est]


def _trees(est: BaseEstimator) -> list:
    if isinstance(est, GradientBoostingClassifier | GradientBoostingRegressor):
        return [t.tree_ for t in est.estimators_.ravel()]
    if isinstance(est, RandomForestClassifier | BaggingClassifier):
        return [t.tree_ for t in est.estimators_]
    if isinstance(est, DecisionTreeClassifier):
        return [est.tree_]
    return []


def _size_cost_step(step: BaseEstimator) -> tuple[int, int]:
    if isinstance(step, StandardScaler):
        n = int(step.n_features_in_)
        return 2 * n, 2 * n
    if isinstance(step, MLPClassifier | MLPRegressor):
        w = sum(c.size for c in step.coefs_)
        b = sum(c.size for c in step.intercepts_)
        act = EXP_OPS if step.activation in ("logistic", "tanh") else 1
        return int(w + b), int(2 * w + b * (1 + act))
    if isinstance(step, GaussianProcessRegressor):
        m, f = step.X_train_.shape
        # Support points, dual weights, per-feature length scales, amplitude, target offset.
        return int(m * f + m + f + 3), int(m * (3 * f + EXP_OPS + 2))
    if isinstance(step, Ridge):
        return int(step.coef_.size + 1), int(2 * step.coef_.size)
    if isinstance(step, ConstantRegressor):
        return 1, 1
    trees = _trees(step)
    if trees:
        # Per node: feature, threshold, two children, value; one comparison per level walked.
        nodes = sum(int(t.node_count) for t in trees)
        return 5 * nodes, int(sum(3 * int(t.max_depth) for t in trees) + len(trees))
    raise ValueError(f"model: no size rule for {type(step).__name__}")


def model_size(est: BaseEstimator) -> int:
    """Float parameters of a fitted candidate (each a float32 onboard)."""
    return sum(_size_cost_step(s)[0] for s in _steps(est))


def model_cost(est: BaseEstimator) -> int:
    """Arithmetic operations of one evaluation of a fitted candidate (exp = EXP_OPS)."""
    return sum(_size_cost_step(s)[1] for s in _steps(est))


def describe(est: BaseEstimator) -> dict:
    """A JSON summary of a fitted candidate for the manifest (kind and the numbers that
    matter: layers, trees and nodes, support size, kernel, constant)."""
    info: dict = {"estimator": type(est).__name__}
    for step in _steps(est):
        if isinstance(step, MLPClassifier | MLPRegressor):
            info.update(kind="mlp", layers=[int(step.n_features_in_),
                                            *map(int, step.hidden_layer_sizes),
                                            int(step.n_outputs_)],
                        activation=step.activation, output_activation=step.out_activation_)
        elif isinstance(step, GaussianProcessRegressor):
            info.update(kind="gp", n_support=int(step.X_train_.shape[0]),
                        kernel=str(step.kernel_))
        elif isinstance(step, Ridge):
            info.update(kind="linear")
        elif isinstance(step, ConstantRegressor):
            info.update(kind="constant", constant=step.constant_)
        elif isinstance(step, StandardScaler):
            info["scaled"] = True
        elif _trees(step):
            trees = _trees(step)
            info.update(kind="trees", estimator=type(step).__name__, n_trees=len(trees),
                        n_nodes=sum(int(t.node_count) for t in trees),
                        max_depth=max(int(t.max_depth) for t in trees))
    info.update(n_params=model_size(est), n_ops=model_cost(est))
    return info


__all__ = [
    "ACCURACY_RANGE",
    "ATTRIBUTE_OUTPUT",
    "BP_OUTPUTS",
    "BUDGET",
    "FAMILIES",
    "OUTPUTS",
    "OUTPUT_KIND",
    "OUTPUT_STRATEGY",
    "REGRESSION_OUTPUTS",
    "STRATEGY_BUDGET",
    "STRATEGY_OUTPUTS",
    "T2_MIN_BUDGET",
    "TOTAL_OPS",
    "TOTAL_PARAMS",
    "UNSAFE_COST",
    "Candidate",
    "ConstantRegressor",
    "SubsetRegressor",
    "budget_for",
    "classifier_candidates",
    "describe",
    "model_cost",
    "model_size",
    "outputs_for",
    "regressor_candidates",
]
