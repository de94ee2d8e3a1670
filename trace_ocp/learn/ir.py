"""Fitted scikit-learn estimators → plain arrays (:class:`ModelIR`): the one description of a
model that the saved model sets (:mod:`trace_ocp.learn.arrays`), the numpy evaluator, the ONNX
graphs (:mod:`trace_ocp.learn.onnx`) and the C generator (``codegen/export.py``) all read.

Each family reads only the fitted attributes that scikit-learn's own ``predict`` uses and
prepares them so that a fixed evaluator repeats scikit-learn's arithmetic: MLP weights as
scikit-learn's (in, out) ``coefs_``, tree thresholds rounded down to float32 (scikit-learn
compares float32 inputs with float64 thresholds; for a float32 ``f``,
``f <= t`` ⇔ ``f <= round_down_f32(t)``), classifier leaf values normalised the way
``predict_proba`` does, Gaussian-process support vectors divided by the length scales the way
the kernel does before its distance.

Supported: Pipeline (StandardScaler + one estimator), DummyRegressor/DummyClassifier, plain
numbers, LinearRegression/Ridge/Lasso/ElasticNet/LogisticRegression (and the other linear
regressors with ``coef_``/``intercept_``), MLPRegressor/MLPClassifier, DecisionTree*,
RandomForest*, ExtraTrees*, Bagging* (of trees), GradientBoosting*, GaussianProcessRegressor
(sums of [constant ×] RBF / Matern ν ∈ {0.5, 1.5, 2.5, ∞} / DotProduct / ConstantKernel,
WhiteKernel dropped: it is zero between distinct points), and trace-ocp's ConstantRegressor
and SubsetRegressor (:mod:`trace_ocp.learn.zoo`). Anything else raises ``ValueError`` naming
the estimator.

A classifier's classes are strategies (codes or names of :data:`trace_ocp.dataset.LABEL_CODES`),
recorded as their codes (``ModelIR.class_codes``, ``classes_`` order). Two classes are decided
by a binary rule (``gt_half`` on an MLP's logistic output, ``gt_zero`` on a linear score,
``ge_zero`` on a binary gradient boosting's raw score, ``argmax2`` on a forest's two
probabilities); more than two by numpy's argmax (first of equal maxima, as scikit-learn's
``predict``) over a softmax MLP's output, a forest / bagging / tree's class probabilities, or a
multi-class gradient boosting's raw scores (``argmax_logit``: the probabilities are their
softmax), whose trees add to one class each (their leaves hold a value for every class, zero
but their own). A DummyClassifier is a one-leaf tree holding its class prior.

This module knows no limits of the C library (its feature, hidden-unit, class and node counts):
``codegen/export.py`` checks those when it generates code.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trace_ocp.dataset import LABEL_CODES

KINDS = ("constant", "linear", "mlp", "trees", "kernel")
ACTIVATIONS = ("identity", "relu", "tanh", "logistic", "softmax")
# Decision rules of a classifier (module docstring); "none" for a regressor.
RULES = ("none", "gt_half", "gt_zero", "argmax2", "ge_zero", "argmax", "argmax_logit")
BINARY_RULES = ("gt_half", "gt_zero", "argmax2", "ge_zero")
KERNELS = ("rbf", "matern05", "matern15", "matern25", "dot", "constant")
# The linear estimators whose predict (or decision_function) is X · coef_ + intercept_.
LINEAR = ("LinearRegression", "Ridge", "Lasso", "ElasticNet", "LogisticRegression",
          "SGDRegressor", "HuberRegressor", "QuantileRegressor", "LinearSVR")


@dataclass
class ModelIR:
    """One model as plain arrays and the few scalars that say how to combine them.

    ``kind`` (:data:`KINDS`) selects the evaluator; inputs are first standardised,
    ``(x − in_offset) / in_scale``, when ``in_offset`` is set; a regressor's output is
    ``y · out_scale + out_offset``. ``source`` names the estimator it came from (for the C
    comments and the manifest). ``feature_kind`` and ``class1_is_dc`` are set by the C export
    only (``codegen/export.py``) and are not part of a saved set."""

    name: str
    source: str  # what it was exported from, for the comment in trace_data.c
    kind: str
    n_in: int
    feature_kind: int = 0
    n_out: int = 1
    rule: str = "none"
    class1_is_dc: int = 1
    class_codes: list[int] | None = None  # strategy codes of classes_ (a classifier)
    in_offset: np.ndarray | None = None
    in_scale: np.ndarray | None = None
    out_scale: float = 1.0
    out_offset: float = 0.0
    constant: float = 0.0
    linear_w: np.ndarray | None = None
    linear_b: float = 0.0
    layers: list[dict[str, Any]] = field(default_factory=list)
    trees: dict[str, Any] | None = None
    kernel: dict[str, Any] | None = None

    @property
    def classifier(self) -> bool:
        """True for the strategy classifier (a decision rule other than ``none``)."""
        return self.rule != "none"


def _name(est: Any) -> str:
    return type(est).__name__


def class_codes_of(est: Any, allowed: dict[str, int] | None = None) -> list[int]:
    """The strategy codes of a classifier's ``classes_`` (codes or names of ``allowed``,
    :data:`~trace_ocp.dataset.LABEL_CODES` by default); two or more distinct ones."""
    allowed = LABEL_CODES if allowed is None else allowed
    classes = list(getattr(est, "classes_", []))
    names = {code: name for name, code in allowed.items()}
    out = []
    for c in classes:
        c = c.item() if isinstance(c, np.generic) else c
        if isinstance(c, str) and c in allowed:
            out.append(allowed[c])
        elif not isinstance(c, str | bool) and float(c).is_integer() and int(c) in names:
            out.append(int(c))
        else:
            raise ValueError(f"{_name(est)}: class {c!r} is not one of the strategies "
                             f"{sorted(allowed)} ({sorted(names)})")
    if len(out) < 2 or len(set(out)) != len(out):
        raise ValueError(f"{_name(est)}: the strategy classifier must have 2 or more "
                         f"distinct classes, got {classes}")
    return out


def round_down_f32(threshold: np.ndarray) -> np.ndarray:
    """Largest float32 ≤ each float64 threshold (exact float32 comparison, module docstring)."""
    t = np.asarray(threshold, dtype=np.float64)
    f = t.astype(np.float32)
    above = f.astype(np.float64) > t
    f[above] = np.nextafter(f[above], np.float32(-np.inf))
    return f


# ----------------------------------------------------------------------------------------------
# Families
# ----------------------------------------------------------------------------------------------

def _mlp(est: Any, ir: ModelIR, classifier: bool) -> None:
    layers = []
    n = len(est.coefs_)
    for i, (w, b) in enumerate(zip(est.coefs_, est.intercepts_, strict=True)):
        act = est.out_activation_ if i == n - 1 else est.activation
        if act not in ACTIVATIONS:
            raise ValueError(f"{_name(est)}: activation {act!r} is not supported")
        layers.append({"weights": np.ascontiguousarray(w, dtype=np.float64),
                       "bias": np.asarray(b, dtype=np.float64), "activation": act})
    n_out = layers[-1]["weights"].shape[1]
    multiclass = classifier and est.out_activation_ == "softmax"
    if n_out != 1 and not multiclass:
        raise ValueError(f"{_name(est)}: only one output (or a softmax over the classes) is "
                         "supported")
    ir.kind = "mlp"
    ir.layers = layers
    if multiclass:
        ir.rule, ir.n_out = "argmax", n_out
    elif classifier:
        if est.out_activation_ != "logistic":
            raise ValueError(f"{_name(est)}: a binary MLP classifier has a logistic output")
        ir.rule = "gt_half"


def _tree_list(est: Any) -> tuple[list[Any], list[np.ndarray] | None, bool, float, Any]:
    """(trees, feature subsets or None, average, scale, init) of a tree model."""
    name = _name(est)
    if name.startswith(("DecisionTree", "ExtraTree")) and not name.startswith("ExtraTrees"):
        return [est], None, False, 1.0, None
    if name.startswith(("RandomForest", "ExtraTrees")):
        return list(est.estimators_), None, True, 1.0, None
    if name.startswith("Bagging"):
        trees = list(est.estimators_)
        for t in trees:
            if not _name(t).startswith(("DecisionTree", "ExtraTree")):
                raise ValueError(f"{name}: only bagged trees are supported, got {_name(t)}")
        feats = [np.asarray(f, dtype=np.int64) for f in est.estimators_features_]
        identity = all(f.size == est.n_features_in_
                       and np.array_equal(f, np.arange(est.n_features_in_)) for f in feats)
        return trees, None if identity else feats, True, 1.0, None
    if name.startswith("GradientBoosting"):
        stages = np.asarray(est.estimators_)
        if stages.ndim != 2:
            raise ValueError(f"{name}: only one output (binary or regression) or one tree per "
                             "class and stage is supported")
        init = est._raw_predict_init(np.zeros((1, est.n_features_in_)))
        # Stage-major, class-minor: scikit-learn's predict_stages adds them in this order.
        return (list(stages.ravel()), None, False, float(est.learning_rate),
                np.asarray(init, dtype=np.float64).ravel())
    raise ValueError(f"{name}: not a supported tree model")


def _trees(est: Any, ir: ModelIR, classifier: bool) -> None:
    trees, subsets, average, scale, init = _tree_list(est)
    boosting = _name(est).startswith("GradientBoosting")
    n_classes = len(getattr(est, "classes_", ())) if classifier else 0
    boost_classes = n_classes if boosting and n_classes > 2 else 0
    n_values = boost_classes or (n_classes if classifier and not boosting else 1)
    starts, feature, threshold, left, right, values = [], [], [], [], [], []
    node0 = leaf0 = 0
    for index, tree in enumerate(trees):
        t = tree.tree_
        leaf = t.children_left < 0
        leaf_index = np.cumsum(leaf) - 1 + leaf0
        starts.append(node0)
        feature.append(np.where(leaf, -1, t.feature))
        threshold.append(np.where(leaf, 0.0, t.threshold))
        left.append(np.where(leaf, leaf_index, t.children_left))
        right.append(np.where(leaf, 0, t.children_right))
        v = t.value[leaf]
        if boost_classes:
            # Tree (stage, class k) adds to class k only: its leaves are e_k times its value.
            one = np.zeros((v.shape[0], n_values))
            one[:, index % boost_classes] = v[:, 0, 0]
            values.append(one)
        elif n_values >= 2:
            # Bagging fits a tree on the classes of its sample only; BaggingClassifier's
            # predict_proba adds its columns to those classes (their indices in classes_).
            cols = (np.asarray(tree.classes_, dtype=np.int64) if _name(est).startswith("Bagging")
                    else np.arange(n_values))
            if t.n_classes[0] != cols.size or cols.size > n_values or (
                    not _name(est).startswith("Bagging") and cols.size != n_values):
                raise ValueError(f"{_name(est)}: a tree saw {t.n_classes[0]} classes, need "
                                 f"{n_values}")
            proba = v[:, 0, :cols.size].astype(np.float64)
            norm = proba.sum(axis=1)
            norm[norm == 0.0] = 1.0
            full = np.zeros((v.shape[0], n_values))
            full[:, cols] = proba / norm[:, None]
            values.append(full)
        else:
            values.append(v[:, 0, :1].astype(np.float64))
        node0 += t.node_count
        leaf0 += int(leaf.sum())
    if subsets is not None and len({len(s) for s in subsets}) != 1:
        raise ValueError(f"{_name(est)}: feature subsets of different sizes")
    ir.kind = "trees"
    ir.trees = {
        "n_trees": len(trees), "n_values": n_values,
        "tree_start": np.asarray(starts, dtype=np.int64),
        "feature": np.concatenate(feature).astype(np.int64),
        "threshold": round_down_f32(np.concatenate(threshold)),
        "left": np.concatenate(left).astype(np.int64),
        "right": np.concatenate(right).astype(np.int64),
        "values": np.concatenate(values).reshape(-1),
        "tree_features": None if subsets is None else np.concatenate(subsets).astype(np.int64),
        "n_tree_features": 0 if subsets is None else len(subsets[0]),
        "average": int(average), "scale": scale,
        "init": None if init is None else np.atleast_1d(np.asarray(init, dtype=np.float64)),
    }
    if classifier and n_classes > 2:
        ir.rule, ir.n_out = ("argmax_logit" if boosting else "argmax"), n_classes
    elif classifier:
        ir.rule = "ge_zero" if boosting else "argmax2"


def _prior_tree(est: Any, ir: ModelIR) -> None:
    """A DummyClassifier as a one-leaf tree holding its class prior (its predict_proba for
    the default "prior" strategy; predict is the argmax of the prior)."""
    if getattr(est, "strategy", "prior") not in ("prior", "most_frequent"):
        raise ValueError(f"{_name(est)}: strategy {est.strategy!r} is not supported")
    prior = np.asarray(est.class_prior_, dtype=np.float64)
    if est.strategy == "most_frequent":
        prior = (np.arange(prior.size) == int(np.argmax(prior))).astype(np.float64)
    n = prior.size
    ir.kind = "trees"
    ir.trees = {"n_trees": 1, "n_values": n, "tree_start": np.zeros(1, dtype=np.int64),
                "feature": np.full(1, -1, dtype=np.int64),
                "threshold": np.zeros(1, dtype=np.float32),
                "left": np.zeros(1, dtype=np.int64), "right": np.zeros(1, dtype=np.int64),
                "values": prior, "tree_features": None, "n_tree_features": 0, "average": 0,
                "scale": 1.0, "init": None}
    ir.rule, ir.n_out = ("argmax", n) if n > 2 else ("argmax2", 1)


def _kernel_terms(kernel: Any, n_in: int) -> list[dict[str, Any]]:
    from sklearn.gaussian_process import kernels as k

    if isinstance(kernel, k.Sum):
        return _kernel_terms(kernel.k1, n_in) + _kernel_terms(kernel.k2, n_in)
    if isinstance(kernel, k.WhiteKernel):
        return []  # zero between a query and the training points
    if isinstance(kernel, k.Product):
        for amp, base in ((kernel.k1, kernel.k2), (kernel.k2, kernel.k1)):
            if isinstance(amp, k.ConstantKernel):
                terms = _kernel_terms(base, n_in)
                if len(terms) != 1:
                    break
                terms[0]["amplitude"] = float(amp.constant_value) * terms[0]["amplitude"]
                return terms
        raise ValueError(f"kernel: only constant * base products are supported, got {kernel}")
    if isinstance(kernel, k.ConstantKernel):
        return [{"kind": "constant", "amplitude": float(kernel.constant_value)}]
    if isinstance(kernel, k.DotProduct):
        return [{"kind": "dot", "amplitude": 1.0, "sigma0_sq": float(kernel.sigma_0) ** 2}]
    if isinstance(kernel, k.RBF | k.Matern):
        ls = np.broadcast_to(np.asarray(kernel.length_scale, dtype=np.float64), (n_in,)).copy()
        if isinstance(kernel, k.Matern):
            kinds = {0.5: "matern05", 1.5: "matern15", 2.5: "matern25", np.inf: "rbf"}
            if kernel.nu not in kinds:
                raise ValueError(f"kernel: Matern nu={kernel.nu} is not supported")
            kind = kinds[kernel.nu]
        else:
            kind = "rbf"
        return [{"kind": kind, "amplitude": 1.0, "length_scale": ls}]
    raise ValueError(f"kernel: {type(kernel).__name__} is not supported")


def _gp(est: Any, ir: ModelIR) -> None:
    x_train = np.asarray(est.X_train_, dtype=np.float64)
    terms = _kernel_terms(est.kernel_, ir.n_in)
    if not terms:
        raise ValueError(f"{_name(est)}: the kernel has no term but WhiteKernel")
    for term in terms:
        if "length_scale" in term:
            term["support"] = x_train / term["length_scale"]
    alpha = np.asarray(est.alpha_, dtype=np.float64)
    if alpha.ndim == 2:
        if alpha.shape[1] != 1:
            raise ValueError(f"{_name(est)}: only one output is supported")
        alpha = alpha[:, 0]
    ir.kind = "kernel"
    ir.kernel = {"terms": terms, "alpha": alpha,
                 "raw_support": x_train if any(t["kind"] == "dot" for t in terms) else None}
    ir.out_scale = float(np.ravel(est._y_train_std)[0])
    ir.out_offset = float(np.ravel(est._y_train_mean)[0])


# ----------------------------------------------------------------------------------------------
# Entry point
# ----------------------------------------------------------------------------------------------

def from_estimator(name: str, est: Any, n_in: int, *, classifier: bool,
                   class_codes: dict[str, int] | None = None) -> ModelIR:
    """The array description of one fitted estimator (or number) reading ``n_in`` features;
    ``class_codes`` (a classifier: the strategy names and codes it may choose,
    :data:`~trace_ocp.dataset.LABEL_CODES` by default) records the codes of its classes."""
    if isinstance(est, int | float | np.floating | np.integer) and not isinstance(est, bool):
        return ModelIR(name, "constant", "constant", n_in, constant=float(est),
                       rule="gt_half" if classifier else "none",
                       class_codes=[0, 1] if classifier else None)
    ir = ModelIR(name, _name(est), "constant", n_in)
    wrappers = []
    while _name(est) == "SubsetRegressor":  # trace_ocp.learn.zoo: fitted on a row subset
        wrappers.append(_name(est))
        est = est.estimator_
    steps = getattr(est, "steps", None)
    if steps is not None:
        *pre, (_, final) = steps
        if len(pre) > 1:
            raise ValueError(f"{name}: a Pipeline may hold one scaler before the estimator")
        for _, scaler in pre:
            if _name(scaler) != "StandardScaler":
                raise ValueError(f"{name}: only StandardScaler is supported in a Pipeline, got "
                                 f"{_name(scaler)}")
            ir.in_offset = (np.asarray(scaler.mean_, float) if scaler.with_mean
                            else np.zeros(n_in))
            ir.in_scale = (np.asarray(scaler.scale_, float) if scaler.with_std
                           else np.ones(n_in))
        ir.source = " → ".join(_name(s) for _, s in steps)
        est = final
    if wrappers:
        ir.source = " → ".join([*wrappers, ir.source])
    fitted_in = getattr(est, "n_features_in_", n_in)
    if fitted_in != n_in:
        raise ValueError(f"{name}: {_name(est)} reads {fitted_in} features, expected {n_in}")
    if classifier:
        ir.class_codes = class_codes_of(est, class_codes)
    cls = _name(est)
    if cls == "ConstantRegressor":  # trace_ocp.learn.zoo
        ir.constant = float(est.constant_)
    elif cls == "DummyClassifier" and classifier:
        _prior_tree(est, ir)
    elif cls == "DummyRegressor" and not classifier:
        ir.constant = float(np.ravel(est.constant_)[0])
    elif cls in LINEAR:
        coef = np.atleast_2d(np.asarray(est.coef_, dtype=np.float64))
        if coef.shape[0] != 1:
            raise ValueError(f"{name}: {cls} with {coef.shape[0]} outputs is not supported")
        ir.kind, ir.linear_w = "linear", coef[0]
        ir.linear_b = float(np.ravel(est.intercept_)[0]) if np.size(est.intercept_) else 0.0
        if classifier:
            ir.rule = "gt_zero"
    elif cls in ("MLPRegressor", "MLPClassifier"):
        _mlp(est, ir, classifier)
    elif cls.startswith(("DecisionTree", "RandomForest", "ExtraTree", "Bagging",
                         "GradientBoosting")) and "Hist" not in cls:
        _trees(est, ir, classifier)
    elif cls == "GaussianProcessRegressor":
        if classifier:
            raise ValueError(f"{name}: a GaussianProcessRegressor cannot be the classifier")
        _gp(est, ir)
    else:
        raise ValueError(f"{name}: {cls} is not supported by the array format")
    if classifier:
        n_classes = ir.n_out if ir.rule in ("argmax", "argmax_logit") else 2
        if n_classes != len(ir.class_codes):
            raise ValueError(f"{name}: {cls} with {len(ir.class_codes)} classes is not "
                             "supported (linear models decide between two)")
    return ir
