"""ONNX export of the selected models (skl2onnx) and the onnxruntime twin of the decision.

:func:`export_onnx` writes one ``<output>.onnx`` per output next to (or away from) the pickles;
:class:`OnnxDecision` evaluates them with onnxruntime and finishes the decision with the same
margin and clipping code as :class:`~trace_ocp.learn.models.DecisionModels`, so any difference
between the two comes from the model graphs alone.

Precision choices (the known traps):

* MLPs, Gaussian processes, linear models: double-precision graphs (``DoubleTensorType``). A
  float32 GP is far off (a DotProduct kernel was off by ~2 in a probe); the GP is exported
  without ``optim='cdist'`` (which computes Matérn wrongly) and without ``return_std`` (which
  crashes with ``normalize_y`` in skl2onnx 1.20.0; the candidates do not normalise y anyway).
* Tree ensembles: scikit-learn compares the features cast to float32 against its thresholds,
  so the tree graphs take float32 input, fed with the same cast.
* A constant (t2 at its bound) has no skl2onnx converter: it is a three-node graph,
  Shape → ConstantOfShape, written here.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from onnx import TensorProto, helper
from sklearn.base import BaseEstimator
from sklearn.ensemble import (
    BaggingClassifier,
    GradientBoostingClassifier,
    GradientBoostingRegressor,
    RandomForestClassifier,
)
from sklearn.pipeline import Pipeline

from trace_ocp.learn.features import FEATURE_NAMES
from trace_ocp.learn.models import DecisionModels, Prediction, _states, class_probabilities
from trace_ocp.learn.zoo import ConstantRegressor, SubsetRegressor

ONNX_OPSET = 17
ONNX_ML_OPSET = 3
_TREES = (BaggingClassifier, GradientBoostingClassifier, GradientBoostingRegressor,
          RandomForestClassifier)


def _unwrap(est: BaseEstimator) -> BaseEstimator:
    return est.estimator_ if isinstance(est, SubsetRegressor) else est


def _final(est: BaseEstimator) -> BaseEstimator:
    est = _unwrap(est)
    return est.steps[-1][1] if isinstance(est, Pipeline) else est


def uses_float32(est: BaseEstimator) -> bool:
    """True for tree ensembles (scikit-learn casts their input to float32)."""
    return isinstance(_final(est), _TREES)


def _constant_graph(value: float, n_features: int, name: str) -> bytes:
    x = helper.make_tensor_value_info("X", TensorProto.DOUBLE, [None, n_features])
    y = helper.make_tensor_value_info("variable", TensorProto.DOUBLE, [None, 1])
    nodes = [
        helper.make_node("Shape", ["X"], ["shape"], end=1),
        helper.make_node("Constant", [], ["one"],
                         value=helper.make_tensor("one_v", TensorProto.INT64, [1], [1])),
        helper.make_node("Concat", ["shape", "one"], ["out_shape"], axis=0),
        helper.make_node("ConstantOfShape", ["out_shape"], ["variable"],
                         value=helper.make_tensor("c", TensorProto.DOUBLE, [1], [value])),
    ]
    graph = helper.make_graph(nodes, name, [x], [y])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", ONNX_OPSET)],
                              producer_name="trace_ocp.learn.onnx")
    return model.SerializeToString()


def to_onnx_bytes(est: BaseEstimator, n_features: int, name: str) -> bytes:
    """One fitted candidate as a serialised ONNX model with input ``X``."""
    from skl2onnx import to_onnx
    from skl2onnx.common.data_types import DoubleTensorType, FloatTensorType

    if isinstance(est, ConstantRegressor):
        return _constant_graph(est.constant_, n_features, name)
    inner = _unwrap(est)
    tensor = FloatTensorType if uses_float32(est) else DoubleTensorType
    options = None
    final = _final(est)
    if hasattr(final, "predict_proba"):
        options = {id(final): {"zipmap": False}}
    onx = to_onnx(inner, initial_types=[("X", tensor([None, n_features]))], options=options,
                  target_opset={"": ONNX_OPSET, "ai.onnx.ml": ONNX_ML_OPSET})
    return onx.SerializeToString()


def export_onnx(models: DecisionModels, directory: str | os.PathLike) -> dict[str, Path]:
    """Write ``<output>.onnx`` for every output into ``directory``; returns the paths."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name in models.outputs:
        n_features = len(FEATURE_NAMES[models.feature_sets[name]])
        path = directory / f"{name}.onnx"
        try:
            path.write_bytes(to_onnx_bytes(models.estimators[name], n_features, name))
        except OSError as exc:
            raise ValueError(f"--out: cannot write {path}: {exc.strerror}") from None
        paths[name] = path
    return paths


class OnnxDecision:
    """The decision of ``models`` computed by onnxruntime from ONNX graphs (exported in
    memory, or read from ``directory`` written by :func:`export_onnx`)."""

    def __init__(self, models: DecisionModels, directory: str | os.PathLike | None = None
                 ) -> None:
        import onnxruntime as ort

        self.models = models
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        self.sessions: dict[str, ort.InferenceSession] = {}
        self.float32: dict[str, bool] = {}
        for name in models.outputs:
            est = models.estimators[name]
            n_features = len(FEATURE_NAMES[models.feature_sets[name]])
            blob = (to_onnx_bytes(est, n_features, name) if directory is None
                    else (Path(directory) / f"{name}.onnx").read_bytes())
            self.sessions[name] = ort.InferenceSession(blob, opts,
                                                       providers=["CPUExecutionProvider"])
            self.float32[name] = uses_float32(est)

    def _run(self, name: str, x: np.ndarray) -> list[np.ndarray]:
        x = x.astype(np.float32 if self.float32[name] else np.float64)
        return self.sessions[name].run(None, {"X": x})

    def raw_outputs(self, feats: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Same keys as :meth:`DecisionModels.raw_outputs`, from onnxruntime."""
        fs = self.models.feature_sets
        label, proba = self._run("strategy", feats[fs["strategy"]])[:2]
        classes = self.models.estimators["strategy"].classes_
        out = {"strategy": np.asarray(label, dtype=np.int64).reshape(-1)}
        out.update(class_probabilities(np.asarray(proba, dtype=np.float64), classes,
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
