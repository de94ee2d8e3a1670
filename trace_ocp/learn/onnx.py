"""ONNX graphs of the saved arrays and the onnxruntime twin of the decision.

:func:`onnx_bytes` builds one output's graph from its array description
(:class:`~trace_ocp.learn.ir.ModelIR`, the arrays a set saves) with ``onnx.helper`` and the
standard operators only (opset :data:`ONNX_OPSET`, IR version :data:`ONNX_IR_VERSION`, both
fixed so that the bytes depend on the arrays alone: a committed ``<output>.onnx`` is rebuilt
from ``models.npz`` byte for byte, tests/test_arrays.py). :func:`export_onnx` writes them;
:class:`OnnxDecision` evaluates them with onnxruntime and finishes the decision with the same
margin and clipping code as :class:`~trace_ocp.learn.models.DecisionModels`, so any difference
between the two comes from the graphs alone.

Every graph reads ``X`` (N, n_in) in double precision; a regressor gives ``variable`` (N, 1), a
classifier ``label`` (N,) (its class codes) and ``probabilities`` (N, n_classes). The graphs
follow the numpy evaluator (:class:`~trace_ocp.learn.arrays.ArrayModel`) step by step:

* standardisation ``(X − mean) / scale``; linear ``X · w + b``; MLP ``MatMul``, ``Add`` and
  ``Relu`` / ``Tanh`` / ``Sigmoid`` / ``Softmax``;
* tree ensembles as a walk of all trees at once: the inputs cast to float32 (scikit-learn
  compares float32 features with its thresholds), then, as many times as the deepest leaf
  is deep, ``Gather`` the node's input column, threshold and children and step with ``Where``
  (a leaf points to itself); the leaves' values summed over the trees (``ReduceSum``), scaled,
  offset by the boosting prior, averaged for a forest;
* kernel models as the distance of the scaled inputs to the scaled support points
  (``Sub`` → ``Mul`` → ``ReduceSum`` → ``Sqrt``), the kernel of each term, their sum and its
  product with the dual coefficients;
* the decision rules of :mod:`trace_ocp.learn.ir` (``Greater`` / ``GreaterOrEqual`` /
  ``ArgMax``, first of equal maxima), the label gathered from the class codes.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from onnx import TensorProto, helper, numpy_helper

from trace_ocp.learn.arrays import as_ir, tree_walk
from trace_ocp.learn.ir import ModelIR
from trace_ocp.learn.models import DecisionModels, Prediction, _states, class_probabilities

ONNX_OPSET = 17
# The IR version of the written models, fixed (onnx.helper would stamp the installed onnx's):
# 8 is opset 17's (onnx 1.12+), read by every onnxruntime this package supports.
ONNX_IR_VERSION = 8
PRODUCER = "trace_ocp.learn.onnx"


class _Graph:
    """Nodes and initialisers of one graph under construction, with unique names."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.nodes: list[Any] = []
        self.initializers: list[Any] = []
        self._count = 0

    def _fresh(self, stem: str) -> str:
        self._count += 1
        return f"{stem}_{self._count}"

    def const(self, value: Any, dtype: Any = np.float64, stem: str = "c") -> str:
        name = self._fresh(stem)
        self.initializers.append(numpy_helper.from_array(np.asarray(value, dtype=dtype), name))
        return name

    def op(self, op_type: str, inputs: list[str], stem: str | None = None, **attrs: Any
           ) -> str:
        out = self._fresh(stem or op_type.lower())
        self.nodes.append(helper.make_node(op_type, inputs, [out], **attrs))
        return out

    def rows(self, x: str) -> str:
        """The (1,) int64 tensor holding the batch size N of ``x``."""
        return self.op("Shape", [x], end=1)

    def model(self, inputs: list[Any], outputs: list[Any]) -> bytes:
        graph = helper.make_graph(self.nodes, self.name, inputs, outputs,
                                  initializer=self.initializers)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", ONNX_OPSET)],
                                  producer_name=PRODUCER, ir_version=ONNX_IR_VERSION)
        return model.SerializeToString()


def _constant(g: _Graph, ir: ModelIR, x: str) -> str:
    shape = g.op("Concat", [g.rows(x), g.const([1], np.int64)], axis=0)
    return g.op("ConstantOfShape", [shape],
                value=helper.make_tensor("value", TensorProto.DOUBLE, [1], [ir.constant]))


def _mlp(g: _Graph, ir: ModelIR, x: str) -> str:
    ops = {"relu": "Relu", "tanh": "Tanh", "logistic": "Sigmoid"}
    h = x
    for i, layer in enumerate(ir.layers):
        h = g.op("MatMul", [h, g.const(layer["weights"], stem=f"w{i}")])
        h = g.op("Add", [h, g.const(layer["bias"], stem=f"b{i}")])
        act = layer["activation"]
        if act in ops:
            h = g.op(ops[act], [h])
        elif act == "softmax":
            h = g.op("Softmax", [h], axis=1)
    return h


def _trees(g: _Graph, ir: ModelIR, x: str) -> str:
    t = ir.trees
    walk = tree_walk(t)
    x32 = g.op("Cast", [x], to=TensorProto.FLOAT)
    shape = g.op("Concat", [g.rows(x), g.const([t["n_trees"]], np.int64)], axis=0)
    node = g.op("Expand", [g.const(t["tree_start"], np.int64, "tree_start"), shape])
    column = g.const(walk["column"], np.int64, "column")
    threshold = g.const(t["threshold"], np.float32, "threshold")
    left = g.const(walk["left"], np.int64, "left")
    right = g.const(walk["right"], np.int64, "right")
    for _ in range(walk["steps"]):
        xv = g.op("GatherElements", [x32, g.op("Gather", [column, node])], axis=1)
        go_left = g.op("LessOrEqual", [xv, g.op("Gather", [threshold, node])])
        node = g.op("Where", [go_left, g.op("Gather", [left, node]),
                              g.op("Gather", [right, node])])
    rows = g.op("Gather", [g.const(walk["leaf_row"], np.int64, "leaf_row"), node])
    values = g.const(t["values"].reshape(-1, t["n_values"]), stem="values")
    y = g.op("ReduceSum", [g.op("Gather", [values, rows]), g.const([1], np.int64)],
             keepdims=0)
    if t["scale"] != 1.0:
        y = g.op("Mul", [y, g.const(t["scale"])])
    if t["init"] is not None:
        y = g.op("Add", [g.const(t["init"], stem="init"), y])
    if t["average"]:
        y = g.op("Div", [y, g.const(float(t["n_trees"]))])
    return y


def _kernel(g: _Graph, ir: ModelIR, x: str) -> str:
    k = ir.kernel
    n_sup = k["alpha"].size
    gram = None
    for i, term in enumerate(k["terms"]):
        kind, amp = term["kind"], g.const(term["amplitude"])
        if kind == "constant":
            shape = g.op("Concat", [g.rows(x), g.const([n_sup], np.int64)], axis=0)
            value = g.op("Mul", [amp, g.op("Expand", [g.const([[1.0]]), shape])])
        elif kind == "dot":
            inner = g.op("MatMul", [x, g.const(k["raw_support"].T, stem="support_t")])
            value = g.op("Mul", [amp, g.op("Add", [inner, g.const(term["sigma0_sq"])])])
        else:
            xs = g.op("Unsqueeze", [g.op("Div", [x, g.const(term["length_scale"],
                                                            stem=f"ls{i}")]),
                                    g.const([1], np.int64)])
            diff = g.op("Sub", [xs, g.const(term["support"][None], stem=f"support{i}")])
            d2 = g.op("ReduceSum", [g.op("Mul", [diff, diff]), g.const([2], np.int64)],
                      keepdims=0)
            value = _kernel_of_distance(g, kind, d2)
            value = g.op("Mul", [amp, value])
        gram = value if gram is None else g.op("Add", [gram, value])
    return g.op("MatMul", [gram, g.const(k["alpha"][:, None], stem="alpha")])


def _kernel_of_distance(g: _Graph, kind: str, d2: str) -> str:
    if kind == "rbf":
        return g.op("Exp", [g.op("Mul", [g.const(-0.5), d2])])
    d = g.op("Sqrt", [d2])
    if kind == "matern05":
        return g.op("Exp", [g.op("Neg", [d])])
    d = g.op("Mul", [d, g.const(math.sqrt(3) if kind == "matern15" else math.sqrt(5))])
    e = g.op("Exp", [g.op("Neg", [d])])
    poly = g.op("Add", [g.const(1.0), d])
    if kind == "matern25":
        poly = g.op("Add", [poly, g.op("Div", [g.op("Mul", [d, d]), g.const(3.0)])])
    return g.op("Mul", [poly, e])


def _linear(g: _Graph, ir: ModelIR, x: str) -> str:
    y = g.op("MatMul", [x, g.const(ir.linear_w[:, None], stem="linear_w")])
    return g.op("Add", [y, g.const([ir.linear_b])])


# The graph of each kind of ModelIR: (N, n_out) model values before the decision rule.
_BODIES = {"constant": _constant, "linear": _linear, "mlp": _mlp, "trees": _trees,
           "kernel": _kernel}


def _decide(g: _Graph, ir: ModelIR, y: str) -> tuple[str, str]:
    """(class index (N,), probabilities (N, n_classes)) by the IR's rule."""
    rule = ir.rule
    if rule in ("argmax", "argmax2", "argmax_logit"):
        index = g.op("ArgMax", [y], axis=1, keepdims=0, select_last_index=0)
        return index, (g.op("Softmax", [y], axis=1) if rule == "argmax_logit" else y)
    p1 = y if rule == "gt_half" else g.op("Sigmoid", [y])
    compare = "GreaterOrEqual" if rule == "ge_zero" else "Greater"
    hit = g.op(compare, [y, g.const([[0.5 if rule == "gt_half" else 0.0]])])
    index = g.op("Squeeze", [g.op("Cast", [hit], to=TensorProto.INT64),
                             g.const([1], np.int64)])
    proba = g.op("Concat", [g.op("Sub", [g.const([[1.0]]), p1]), p1], axis=1)
    return index, proba


def onnx_bytes(ir: ModelIR) -> bytes:
    """One output's serialised ONNX model (module docstring), built from its arrays only."""
    g = _Graph(ir.name)
    x = "X"
    if ir.in_offset is not None:
        x = g.op("Div", [g.op("Sub", [x, g.const(ir.in_offset, stem="in_offset")]),
                         g.const(ir.in_scale, stem="in_scale")])
    y = _BODIES[ir.kind](g, ir, x)
    inputs = [helper.make_tensor_value_info("X", TensorProto.DOUBLE, [None, ir.n_in])]
    if not ir.classifier:
        if ir.out_scale != 1.0:
            y = g.op("Mul", [y, g.const(ir.out_scale)])
        if ir.out_offset != 0.0:
            y = g.op("Add", [y, g.const(ir.out_offset)])
        g.nodes.append(helper.make_node("Identity", [y], ["variable"]))
        return g.model(inputs, [helper.make_tensor_value_info("variable", TensorProto.DOUBLE,
                                                              [None, 1])])
    index, proba = _decide(g, ir, y)
    codes = g.const(ir.class_codes, np.int64, "class_codes")
    g.nodes.append(helper.make_node("Gather", [codes, index], ["label"]))
    g.nodes.append(helper.make_node("Identity", [proba], ["probabilities"]))
    n_classes = len(ir.class_codes)
    return g.model(inputs, [
        helper.make_tensor_value_info("label", TensorProto.INT64, [None]),
        helper.make_tensor_value_info("probabilities", TensorProto.DOUBLE, [None, n_classes])])


def to_onnx_bytes(model: Any, n_features: int, name: str) -> bytes:
    """:func:`onnx_bytes` of an :class:`~trace_ocp.learn.arrays.ArrayModel` or of a fitted
    estimator (exported to its arrays first; one with ``classes_`` is a classifier)."""
    return onnx_bytes(as_ir(name, model, n_features, classifier=hasattr(model, "classes_")))


def export_onnx(models: DecisionModels, directory: str | os.PathLike) -> dict[str, Path]:
    """Write ``<output>.onnx`` for every output into ``directory``; returns the paths."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, ir in models.irs().items():
        path = directory / f"{name}.onnx"
        try:
            path.write_bytes(onnx_bytes(ir))
        except OSError as exc:
            raise ValueError(f"--out: cannot write {path}: {exc.strerror}") from None
        paths[name] = path
    return paths


class OnnxDecision:
    """The decision of ``models`` computed by onnxruntime from ONNX graphs (built in memory
    from the arrays, or read from ``directory`` written by :func:`export_onnx` or ``train``)."""

    def __init__(self, models: DecisionModels, directory: str | os.PathLike | None = None
                 ) -> None:
        import onnxruntime as ort

        self.models = models
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        irs = models.irs()
        self.classes = np.asarray(irs["strategy"].class_codes, dtype=np.int64)
        self.sessions: dict[str, ort.InferenceSession] = {}
        for name, ir in irs.items():
            blob = (onnx_bytes(ir) if directory is None
                    else (Path(directory) / f"{name}.onnx").read_bytes())
            self.sessions[name] = ort.InferenceSession(blob, opts,
                                                       providers=["CPUExecutionProvider"])

    def _run(self, name: str, x: np.ndarray) -> list[np.ndarray]:
        return self.sessions[name].run(None, {"X": np.asarray(x, dtype=np.float64)})

    def raw_outputs(self, feats: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Same keys as :meth:`DecisionModels.raw_outputs`, from onnxruntime."""
        fs = self.models.feature_sets
        label, proba = self._run("strategy", feats[fs["strategy"]])[:2]
        out = {"strategy": np.asarray(label, dtype=np.int64).reshape(-1)}
        out.update(class_probabilities(np.asarray(proba, dtype=np.float64), self.classes,
                                       self.models.strategies))
        for name in self.models.outputs[1:]:
            out[name] = np.asarray(self._run(name, feats[fs[name]])[0],
                                   dtype=np.float64).reshape(-1)
        return out

    def predict(self, positions_m: object, velocities_mps: object, t_col_s: object
                ) -> Prediction:
        """:meth:`DecisionModels.predict` with the models evaluated by onnxruntime."""
        p, v = _states(positions_m, velocities_mps)
        raw = self.raw_outputs(self.models.features(p, v, t_col_s))
        return self.models.finish(raw, v, t_col_s, p.shape[0])


__all__ = ["ONNX_IR_VERSION", "ONNX_OPSET", "OnnxDecision", "export_onnx", "onnx_bytes",
           "to_onnx_bytes"]
