"""The learned decision (§3.5, Fig. 3): features, candidate models, CV selection, persistence.

* :func:`pair_features` / :data:`FEATURE_SETS` — the paper's 8 inputs and a rotation- and
  translation-invariant set, from a designated pair (UAV-A first).
* :class:`DecisionModels` — the selected classifier and attribute regressors with a safety
  margin; ``DecisionModels.load()`` gives the committed models.
* :func:`trace_ocp.learn.train.run_train` — ``python -m trace_ocp train``.
* :mod:`trace_ocp.learn.onnx` — ONNX export and the onnxruntime twin of the decision.

Only the config, detection/designation, maneuver bounds and the data-set format are imported
(never the campaign store, the optimizers or the simulator); the bump's box is
:func:`trace_ocp.maneuvers.waypoints.bump_bounds`.
"""

from trace_ocp.learn.features import FEATURE_NAMES, FEATURE_SETS, pair_features
from trace_ocp.learn.models import DecisionModels, Prediction

__all__ = ["FEATURE_NAMES", "FEATURE_SETS", "DecisionModels", "Prediction", "pair_features"]
