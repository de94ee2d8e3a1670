"""The schema of a model set: what its manifest holds and what its files must be, defined once
and checked on both sides, when :func:`trace_ocp.learn.persist.save_models` writes a set and
when :func:`trace_ocp.learn.persist.load_models` reads one.

A set that fails any check is refused with one ``ValueError`` line naming the field
(``margin``, ``features.names``, ``files``, ``models.strategy.arrays``, ``outputs.strategy``,
…); the caller prefixes the directory. The checks, in the order they run:

* **manifest** (:func:`check_manifest`): every field of :data:`REQUIRED_FIELDS` present with
  its JSON type; ``kind``, ``format_version`` (a format-1 set, scikit-learn pickles, is refused
  with the command that converts it) and the feature definition (version, names, V_max) those
  of this code; the strategies (``strategies``; absent: SC/DC, the committed two-strategy set)
  two or more known names; every output of those strategies described
  (``outputs.<o>.feature_set`` one of ``features.names``) and given an array header
  (``models.<o>``, no header for anything else); the **margin** present: ``margin.quantile``
  null or in [0, 1] and one finite, non-negative value per attribute output (δV, φ; ψ with AC;
  the bump's lateral offset with BP) – a manifest without its margin would otherwise fly
  without one; ``files`` a sha256 for ``models.npz`` and the residuals (and for any ``.onnx``
  written with them), plain file names only (a ``.pkl`` is not one). ``sklearn_version`` is
  provenance, not checked: the arrays do not depend on it.
* **arrays** (:func:`trace_ocp.learn.arrays.unpack`, on the bytes of ``models.npz``): each
  output's header and arrays agree (kind, rule, activations, layer sizes, dtypes and shapes,
  tree links, finite values).
* **contents** (:func:`check_contents`), on the loaded models: every output reads as many
  features as its feature set has; the classifier knows two classes or more, all among the
  strategies, and every strategy the manifest decides among, unless the set's own test
  confusion shows the data set never labelled it (the committed SC/DC/BP set: SC is never the
  cheapest there, so its classifier knows DC and BP only – derived, not a manifest field); the
  residuals of every regressor finite and 1-D, and the saved margin the one the residuals give
  (:func:`margin_value`) to 1e-9 relative, so a margin edited in the manifest (which would be
  ignored) is refused rather than silently recomputed.

``strategies`` and ``acceptance`` (the closed-loop panel of :mod:`trace_ocp.decide.acceptance`)
are optional (the committed SC/DC set predates both). So are ``converted`` (a format-1 set
converted by :func:`trace_ocp.learn.convert.convert`) and ``half`` (MLP weights rounded to
IEEE half by :func:`trace_ocp.learn.convert.round_half`: from which set, what changed),
provenance only.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any

import numpy as np

from trace_ocp.dataset import DEFAULT_STRATEGIES, LABEL_CODES
from trace_ocp.learn.arrays import ARRAYS_FILE
from trace_ocp.learn.features import FEATURE_NAMES, FEATURES_VERSION
from trace_ocp.learn.zoo import ATTRIBUTE_OUTPUT, outputs_for

MODEL_KIND = "trace-ocp decision models"
# 2: plain arrays (models.npz) described in the manifest; 1 was one scikit-learn pickle per
# output (python -m trace_ocp.learn.convert turns a format-1 set into format 2).
MODEL_FORMAT_VERSION = 2
RESIDUALS_FILE = "residuals.npz"
# Every manifest field this code reads, with its JSON type (checked before any value is used).
REQUIRED_FIELDS: dict[str, type] = {
    "kind": str, "format_version": int, "features": dict, "data_sha256": str, "data": dict,
    "training": dict, "outputs": dict, "models": dict, "margin": dict, "total": dict,
    "cv_table": list, "files": dict,
}
OPTIONAL_FIELDS: dict[str, type] = {"strategies": list, "acceptance": dict,
                                    "sklearn_version": str, "converted": dict, "half": dict}
# Relative tolerance between the saved margin and the one recomputed from the residuals: the
# same quantile of the same float64 array (JSON round-trips a float64 exactly), so any
# difference beyond rounding is an edit.
MARGIN_RTOL = 1e-9
_SHA256 = re.compile(r"^[0-9a-f]{64}$")
_FILE_NAME = re.compile(r"^[A-Za-z0-9_]+\.(npz|onnx)$")
CODE_NAME = {code: name for name, code in LABEL_CODES.items()}


def _type_name(value: object) -> str:
    return "null" if value is None else type(value).__name__


def _need(value: object, kind: type | tuple[type, ...], field: str) -> None:
    """``value`` is of JSON type ``kind`` (a bool is not a number here)."""
    numeric = kind in (int, float, (int, float))
    if not isinstance(value, kind) or (numeric and isinstance(value, bool)):
        name = kind.__name__ if isinstance(kind, type) else "number"
        raise ValueError(f"{field}: must be {name}, got {_type_name(value)} {value!r:.60}")


def manifest_strategies(manifest: Mapping[str, Any]) -> tuple[str, ...]:
    """The strategies a model set decides among: the manifest's ``strategies`` (in
    LABEL_CODES order), SC/DC for a manifest without that entry (the committed models)."""
    value = manifest.get("strategies", list(DEFAULT_STRATEGIES))
    if (not isinstance(value, list | tuple) or any(not isinstance(s, str) for s in value)
            or any(s not in LABEL_CODES for s in value)
            or len(set(value)) != len(value) or len(value) < 2):
        raise ValueError(f"strategies: must be two or more distinct names of "
                         f"{tuple(LABEL_CODES)}, got {value!r}")
    return tuple(sorted(value, key=LABEL_CODES.__getitem__))


def model_outputs(manifest: Mapping[str, Any]) -> tuple[str, ...]:
    """The outputs of a model set: those of its manifest's strategies."""
    return outputs_for(manifest_strategies(manifest))


def model_files(manifest: Mapping[str, Any]) -> tuple[str, ...]:
    """The files a set must hold (the arrays of every output and the residuals)."""
    return (ARRAYS_FILE, RESIDUALS_FILE)


def margin_outputs(strategies: tuple[str, ...]) -> tuple[str, ...]:
    """The attribute outputs a margin raises, in ATTRIBUTE_OUTPUT order."""
    return tuple(o for s, o in ATTRIBUTE_OUTPUT.items() if s in strategies)


def margin_value(residuals: np.ndarray, quantile: float | None) -> float:
    """The safety margin of one attribute (learn/models.py, "Safety margin"): the
    ``quantile`` of its CV residuals, never negative; 0 without a quantile or residuals."""
    r = np.asarray(residuals, dtype=float)
    return 0.0 if quantile is None or r.size == 0 else max(float(np.quantile(r, quantile)), 0.0)


# -- the manifest ------------------------------------------------------------------------

def check_manifest(manifest: object) -> tuple[str, ...]:
    """Every check of the manifest (module docstring); returns its strategies."""
    if not isinstance(manifest, dict) or manifest.get("kind") != MODEL_KIND:
        raise ValueError("kind: not a trace-ocp model directory")
    for name, kind in REQUIRED_FIELDS.items():
        if name not in manifest:
            raise ValueError(f"{name}: missing from the manifest")
        _need(manifest[name], kind, name)
    for name, kind in OPTIONAL_FIELDS.items():
        if name in manifest:
            _need(manifest[name], kind, name)
    if manifest["format_version"] != MODEL_FORMAT_VERSION:
        hint = (" (scikit-learn pickles: convert the set with `python -m "
                "trace_ocp.learn.convert DIR`)" if manifest["format_version"] == 1 else "")
        raise ValueError(f"format_version: model format {manifest['format_version']!r}, this "
                         f"code reads {MODEL_FORMAT_VERSION}{hint}")
    if not _SHA256.match(manifest["data_sha256"]):
        raise ValueError(f"data_sha256: must be 64 hex digits, got {manifest['data_sha256']!r}")
    _check_features(manifest["features"])
    strategies = manifest_strategies(manifest)
    _check_outputs(manifest["outputs"], manifest["features"]["names"], strategies)
    _check_headers(manifest["models"], strategies)
    _check_margin(manifest["margin"], strategies)
    _check_files(manifest["files"], model_files(manifest))
    _check_counts(manifest)
    return strategies


def _check_features(feats: dict) -> None:
    for key, kind in (("version", int), ("v_max_mps", (int, float)), ("names", dict)):
        if key not in feats:
            raise ValueError(f"features.{key}: missing from the manifest")
        _need(feats[key], kind, f"features.{key}")
    if feats["version"] != FEATURES_VERSION:
        raise ValueError(f"features.version: trained on feature definition "
                         f"{feats['version']!r}, this code computes {FEATURES_VERSION}")
    if not (math.isfinite(feats["v_max_mps"]) and feats["v_max_mps"] > 0):
        raise ValueError(f"features.v_max_mps: must be finite and > 0, got {feats['v_max_mps']}")
    if not feats["names"]:
        raise ValueError("features.names: no feature set")
    for kind, names in feats["names"].items():
        _need(names, list, f"features.names.{kind}")
        if tuple(names) != FEATURE_NAMES.get(kind):
            raise ValueError(f"features.names: feature set {kind!r} with features {names}, "
                             f"this code computes {FEATURE_NAMES.get(kind)}")


def _check_outputs(outputs: dict, feature_names: dict, strategies: tuple[str, ...]) -> None:
    for name in outputs_for(strategies):
        field = f"outputs.{name}"
        if name not in outputs:
            raise ValueError(f"{field}: missing (the set decides among {list(strategies)})")
        _need(outputs[name], dict, field)
        kind = outputs[name].get("feature_set")
        _need(kind, str, f"{field}.feature_set")
        if kind not in feature_names:
            raise ValueError(f"{field}.feature_set: {kind!r} is not one of features.names "
                             f"{sorted(feature_names)}")


def _check_headers(headers: dict, strategies: tuple[str, ...]) -> None:
    """One array header per output and none for anything else (their contents are checked
    against the arrays by :func:`trace_ocp.learn.arrays.unpack`)."""
    outputs = outputs_for(strategies)
    for name in outputs:
        if name not in headers:
            raise ValueError(f"models.{name}: missing (the set decides among "
                             f"{list(strategies)})")
        _need(headers[name], dict, f"models.{name}")
    stray = sorted(set(headers) - set(outputs))
    if stray:
        raise ValueError(f"models: {stray} are not outputs of a set deciding among "
                         f"{list(strategies)}")


def _check_margin(margin: dict, strategies: tuple[str, ...]) -> None:
    if "quantile" not in margin:
        raise ValueError("margin.quantile: missing (a set without its margin would fly "
                         "without one)")
    q = margin["quantile"]
    if q is not None:
        _need(q, (int, float), "margin.quantile")
        if not 0.0 <= q <= 1.0:
            raise ValueError(f"margin.quantile: must be null or in [0, 1], got {q!r}")
    for name in margin_outputs(strategies):
        if name not in margin:
            raise ValueError(f"margin.{name}: missing (a set without its margin would fly "
                             "without one)")
        _need(margin[name], (int, float), f"margin.{name}")
        if not (math.isfinite(margin[name]) and margin[name] >= 0.0):
            raise ValueError(f"margin.{name}: must be finite and >= 0, got {margin[name]!r}")


def _check_files(files: dict, required: tuple[str, ...]) -> None:
    for name in required:
        if name not in files:
            raise ValueError(f"files: {name} is missing from the manifest hash list")
    for name, digest in files.items():
        if not _FILE_NAME.match(name):
            raise ValueError(f"files: {name!r} is not a model file name (models.npz, "
                             "residuals.npz or <output>.onnx in the set's directory)")
        if not isinstance(digest, str) or not _SHA256.match(digest):
            raise ValueError(f"files: the hash of {name} must be 64 hex digits, got {digest!r}")


def _check_counts(manifest: dict) -> None:
    for field, keys in (("data", ("n_rows", "n_train", "n_test")),
                        ("total", ("n_params", "n_ops"))):
        for key in keys:
            value = manifest[field].get(key)
            _need(value, int, f"{field}.{key}")
            if value < 0:
                raise ValueError(f"{field}.{key}: must be >= 0, got {value}")
    if "file" in manifest["data"]:
        _need(manifest["data"]["file"], str, "data.file")


# -- the loaded contents ------------------------------------------------------------------

def check_contents(estimators: Mapping[str, Any], residuals: Mapping[str, np.ndarray],
                   manifest: Mapping[str, Any]) -> None:
    """The models (:class:`~trace_ocp.learn.arrays.ArrayModel`, or fitted estimators in
    memory) and residuals of a set against its manifest (module docstring)."""
    strategies = manifest_strategies(manifest)
    for name in outputs_for(strategies):
        est = estimators.get(name)
        if est is None or not hasattr(est, "predict"):
            raise ValueError(f"outputs.{name}: {type(est).__name__} is not a fitted estimator")
        kind = manifest["outputs"][name]["feature_set"]
        n_in = getattr(est, "n_features_in_", None)
        if n_in is not None and n_in != len(FEATURE_NAMES[kind]):
            raise ValueError(f"outputs.{name}: the estimator reads {n_in} features, the "
                             f"{kind!r} set has {len(FEATURE_NAMES[kind])}")
    _check_classes(estimators["strategy"], manifest, strategies)
    for name in outputs_for(strategies)[1:]:
        r = residuals.get(name)
        if r is None or np.ndim(r) != 1 or not np.all(np.isfinite(r)):
            raise ValueError(f"residuals: {name} must be a finite 1-D array in "
                             f"{RESIDUALS_FILE}")
    q = manifest["margin"]["quantile"]
    for name in margin_outputs(strategies):
        saved, derived = manifest["margin"][name], margin_value(residuals[name], q)
        if not math.isclose(saved, derived, rel_tol=MARGIN_RTOL, abs_tol=1e-15):
            raise ValueError(f"margin.{name}: {saved!r} is not the quantile {q} of its CV "
                             f"residuals ({derived!r})")


def _check_classes(clf: Any, manifest: Mapping[str, Any], strategies: tuple[str, ...]
                   ) -> None:
    """The classifier knows two classes or more, all among ``strategies``, and every strategy
    but those the data set never labelled (the set's test confusion: an all-zero row)."""
    classes = getattr(clf, "classes_", None)
    if classes is None or not hasattr(clf, "predict_proba"):
        raise ValueError("outputs.strategy: not a fitted classifier (no classes_)")
    known = [CODE_NAME.get(int(c), str(c)) for c in np.asarray(classes).reshape(-1)]
    stray = [c for c in known if c not in strategies]
    if stray or len(set(known)) < 2:
        raise ValueError(f"outputs.strategy: the classifier was trained on {known}, the set "
                         f"decides among {list(strategies)} (a one-class set always picks "
                         "the same strategy)")
    test = manifest["outputs"]["strategy"].get("test")
    confusion = test.get("confusion") if isinstance(test, dict) else None
    for i, name in enumerate(strategies):
        if name in known:
            continue
        never = (isinstance(confusion, list) and len(confusion) == len(strategies)
                 and isinstance(confusion[i], list) and not any(confusion[i]))
        if not never:
            raise ValueError(f"outputs.strategy: {name} was never seen in training (the "
                             f"classifier knows {known}), yet the set decides among "
                             f"{list(strategies)}")
