"""Model descriptions → the C model description (trace_internal.h: ``trace_model``).

The description itself is the package's (:mod:`trace_ocp.learn.ir`: ``ModelIR``, the arrays a
model set saves, built from fitted scikit-learn estimators by ``from_estimator``); a loaded
set's models (:class:`trace_ocp.learn.arrays.ArrayModel`) carry theirs. The fixed C evaluators
(codegen/c/src/trace_models.c) repeat the same arithmetic as the package's numpy evaluator.
This module adds what only the C library needs: the values of its enums, its size limits
(features, hidden units, classes, kernel terms, nodes and leaves of the 16-bit tree indices,
8-bit feature indices), and the ``class1_is_dc`` flag of an SC/DC classifier. Anything beyond
them raises ``ValueError`` naming the model.

Classifiers choose SC/DC (binary, ``class1_is_dc``) or, given ``class_codes`` (a decision among
SC/DC/BP), any of those strategies: the strategy codes of their classes are recorded
(``ModelIR.class_codes``), decided by the rules of :mod:`trace_ocp.learn.ir`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from trace_ocp.learn.arrays import ArrayModel
from trace_ocp.learn.ir import ModelIR, from_estimator

# Values of the C enums in trace_internal.h (trace_model_kind, trace_activation,
# trace_decision_rule, trace_kernel_kind).
KIND = {"constant": 0, "linear": 1, "mlp": 2, "trees": 3, "kernel": 4}
ACTIVATION = {"identity": 0, "relu": 1, "tanh": 2, "logistic": 3, "softmax": 4}
RULE = {"none": 0, "gt_half": 1, "gt_zero": 2, "argmax2": 3, "ge_zero": 4, "argmax": 5,
        "argmax_logit": 6}
KERNEL = {"rbf": 0, "matern05": 1, "matern15": 2, "matern25": 3, "dot": 4, "constant": 5}
# Class codes of the data set (trace_ocp/dataset.py LABEL_CODES): SC 0, DC 1.
SC_DC_CODES = {"SC": 0, "DC": 1}
MAX_FEATURES = 16  # TRACE_MAX_FEATURES
MAX_HIDDEN = 128  # TRACE_MAX_HIDDEN
MAX_KERNEL_TERMS = 4  # TRACE_MAX_KERNEL_TERMS
MAX_CLASSES = 4  # TRACE_MAX_CLASSES
MAX_TREE_INDEX = 65535  # uint16_t left / right / leaf rows
MAX_TREE_FEATURE = 127  # int8_t node feature


def _check_limits(ir: ModelIR) -> None:
    """The C library's sizes (module docstring); ``ValueError`` naming the model."""
    name = ir.name
    if ir.n_in > MAX_FEATURES:
        raise ValueError(f"{name}: {ir.n_in} features > {MAX_FEATURES}")
    if ir.kind == "mlp":
        for i, layer in enumerate(ir.layers[:-1]):
            if layer["weights"].shape[1] > MAX_HIDDEN:
                raise ValueError(f"{name}: layer {i} has {layer['weights'].shape[1]} units > "
                                 f"{MAX_HIDDEN}")
    if ir.n_out > MAX_CLASSES:
        raise ValueError(f"{name}: {ir.n_out} outputs > {MAX_CLASSES}")
    if ir.kind == "trees":
        t = ir.trees
        n_nodes, n_leaves = t["feature"].size, t["values"].size // t["n_values"]
        if n_nodes > MAX_TREE_INDEX or n_leaves > MAX_TREE_INDEX:
            raise ValueError(f"{name}: {n_nodes} nodes / {n_leaves} leaves exceed "
                             f"{MAX_TREE_INDEX}")
        n_tree_in = t["n_tree_features"] or ir.n_in
        if t["feature"].max(initial=-1) >= min(n_tree_in, MAX_TREE_FEATURE):
            raise ValueError(f"{name}: feature index out of range")
    if ir.kind == "kernel" and not 1 <= len(ir.kernel["terms"]) <= MAX_KERNEL_TERMS:
        raise ValueError(f"{name}: {len(ir.kernel['terms'])} kernel terms "
                         f"(1…{MAX_KERNEL_TERMS})")


def export_model(name: str, est: Any, n_in: int, *, classifier: bool,
                 class_codes: dict[str, int] | None = None) -> ModelIR:
    """The C description of one model reading ``n_in`` features: a loaded
    :class:`~trace_ocp.learn.arrays.ArrayModel`, a fitted estimator or a number.

    ``class_codes`` (classifier of a decision among other strategies than SC/DC: the strategy
    names and codes it may choose) admits those classes; without it the classifier must know
    SC and DC, and ``class1_is_dc`` says which of its two classes is DC.
    """
    if n_in > MAX_FEATURES:
        raise ValueError(f"{name}: {n_in} features > {MAX_FEATURES}")
    allowed = SC_DC_CODES if class_codes is None else class_codes
    if isinstance(est, ArrayModel):
        ir = dataclasses.replace(est.ir, name=name)
        if ir.n_in != n_in:
            raise ValueError(f"{name}: the model reads {ir.n_in} features, expected {n_in}")
        if ir.classifier != classifier:
            raise ValueError(f"{name}: a {'classifier' if ir.classifier else 'regressor'} "
                             f"where a {'classifier' if classifier else 'regressor'} belongs")
        if classifier and any(c not in allowed.values() for c in ir.class_codes):
            raise ValueError(f"{name}: class codes {ir.class_codes} are not among the "
                             f"strategies {allowed}")
    else:
        ir = from_estimator(name, est, n_in, classifier=classifier, class_codes=allowed)
    if classifier:
        if class_codes is None and len(ir.class_codes) != 2:
            raise ValueError(f"{name}: the strategy classifier must have 2 classes (SC, DC), "
                             f"got {ir.class_codes}")
        ir.class1_is_dc = int(ir.class_codes == [SC_DC_CODES["SC"], SC_DC_CODES["DC"]])
    _check_limits(ir)
    return ir
