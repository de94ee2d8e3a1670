"""Saved decision models: one directory, a manifest and one file per output.

Layout of a model directory (format :data:`MODEL_FORMAT_VERSION`)::

    manifest.json     kind, format_version, the strategies the classifier chooses among
                      (absent: SC and DC, as in the committed two-strategy models), feature
                      definition (set, version, names), the data set's data_sha256, per
                      output: candidate, family, feature set, summary, size/cost, CV and
                      test figures; scikit-learn version; margin; sha256 of every other file
    <output>.pkl      the fitted scikit-learn estimator (pickle; scikit-learn-version bound)
    residuals.npz     out-of-fold CV residuals (target − prediction) of the regressors (of
                      every strategy: SC, DC, AC, the bump BP's four parameters), from which
                      the safety margin is taken

Loading refuses, with one line naming the directory, anything that does not match this code:
another kind or format version, a feature definition this code does not compute the same way,
another scikit-learn minor version (pickles are not portable across them), a file whose hash
differs from the manifest, or (when the caller gives one) another data-set hash. Pickles
execute code when loaded: load only model directories you trust (the committed ones).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import sklearn
from sklearn.base import BaseEstimator

from trace_ocp.dataset import DEFAULT_STRATEGIES, LABEL_CODES
from trace_ocp.files import write_files
from trace_ocp.learn.features import FEATURE_NAMES, FEATURES_VERSION
from trace_ocp.learn.zoo import outputs_for

MODEL_KIND = "trace-ocp decision models"
MODEL_FORMAT_VERSION = 1
DEFAULT_MODEL_DIR = Path(__file__).resolve().parent / "models"
_RESIDUALS = "residuals.npz"


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _minor(version: str) -> tuple[str, ...]:
    return tuple(version.split(".")[:2])


def manifest_strategies(manifest: Mapping[str, Any]) -> tuple[str, ...]:
    """The strategies a model set decides among: the manifest's ``strategies`` (in
    LABEL_CODES order), SC/DC for a manifest without that entry (the committed models)."""
    value = manifest.get("strategies", list(DEFAULT_STRATEGIES))
    if (not isinstance(value, list | tuple) or any(s not in LABEL_CODES for s in value)
            or len(set(value)) != len(value) or len(value) < 2):
        raise ValueError(f"models: manifest strategies must be two or more distinct names of "
                         f"{tuple(LABEL_CODES)}, got {value!r}")
    return tuple(sorted(value, key=LABEL_CODES.__getitem__))


def model_outputs(manifest: Mapping[str, Any]) -> tuple[str, ...]:
    """The outputs of a model set: those of its manifest's strategies."""
    return outputs_for(manifest_strategies(manifest))


def save_models(directory: str | os.PathLike, estimators: Mapping[str, BaseEstimator],
                residuals: Mapping[str, np.ndarray], manifest: Mapping[str, Any]) -> None:
    """Write a model directory (layout in the module docstring); the bytes depend only on the
    models and the manifest (no timestamps), so a reproducible training run reproduces them."""
    directory = Path(directory)
    # Every file is built in memory, then all are written whole or not at all (files.py): a
    # failure (full disk, Ctrl-C) leaves the directory as it was, never a half-written model.
    blobs: dict[str, bytes] = {f"{name}.pkl": pickle.dumps(estimators[name], protocol=5)
                               for name in model_outputs(manifest)}
    buffer = io.BytesIO()
    np.savez(buffer, **{k: np.asarray(v, dtype=np.float64) for k, v in residuals.items()})
    blobs[_RESIDUALS] = buffer.getvalue()
    files = {name: hashlib.sha256(data).hexdigest() for name, data in blobs.items()}
    full = {**manifest, "kind": MODEL_KIND, "format_version": MODEL_FORMAT_VERSION,
            "sklearn_version": sklearn.__version__, "files": files}
    blobs["manifest.json"] = (json.dumps(full, indent=1, sort_keys=True) + "\n").encode()
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"--out: cannot write {directory}: {exc.strerror}") from None
    write_files([(directory / name, _writer(data)) for name, data in blobs.items()],
                flag="--out")


def _writer(data: bytes) -> Callable[[BinaryIO], None]:
    def write(fh: BinaryIO) -> None:
        fh.write(data)
    return write


def read_manifest(directory: str | os.PathLike) -> dict[str, Any]:
    """The manifest of a model directory, checked for kind, format, feature definition and
    scikit-learn version (``ValueError`` with one line otherwise)."""
    directory = Path(directory)
    try:
        manifest = json.loads((directory / "manifest.json").read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"models: {directory} has no readable manifest.json ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("kind") != MODEL_KIND:
        raise ValueError(f"models: {directory} is not a trace-ocp model directory")
    if manifest.get("format_version") != MODEL_FORMAT_VERSION:
        raise ValueError(f"models: {directory} has model format {manifest.get('format_version')!r}"
                         f", this code reads {MODEL_FORMAT_VERSION}")
    feats = manifest.get("features", {})
    if feats.get("version") != FEATURES_VERSION:
        raise ValueError(f"models: {directory} was trained on feature definition "
                         f"{feats.get('version')!r}, this code computes {FEATURES_VERSION}")
    for kind, names in feats.get("names", {}).items():
        if tuple(names) != FEATURE_NAMES.get(kind):
            raise ValueError(f"models: {directory} uses feature set {kind!r} with features "
                             f"{names}, this code computes {FEATURE_NAMES.get(kind)}")
    saved = str(manifest.get("sklearn_version"))
    if _minor(saved) != _minor(sklearn.__version__):
        raise ValueError(f"models: {directory} was saved with scikit-learn {saved}, this is "
                         f"{sklearn.__version__} (retrain with `python -m trace_ocp train`)")
    return manifest


def load_models(directory: str | os.PathLike, *, data_sha256: str | None = None
                ) -> tuple[dict[str, BaseEstimator], dict[str, np.ndarray], dict[str, Any]]:
    """(estimators, residuals, manifest) of a model directory, after every check of the
    module docstring; ``data_sha256`` (optional) must equal the manifest's."""
    directory = Path(directory)
    manifest = read_manifest(directory)
    if data_sha256 is not None and manifest.get("data_sha256") != data_sha256:
        raise ValueError(f"models: {directory} was trained on data set "
                         f"{str(manifest.get('data_sha256'))[:12]}…, not {data_sha256[:12]}…")
    files = manifest.get("files", {})
    outputs = model_outputs(manifest)
    for name in [f"{o}.pkl" for o in outputs] + [_RESIDUALS]:
        path = directory / name
        if name not in files or not path.is_file() or _sha256(path) != files[name]:
            raise ValueError(f"models: {path} is missing or does not match its manifest hash")
    estimators: dict[str, BaseEstimator] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sklearn.exceptions.InconsistentVersionWarning)
        for name in outputs:
            est = pickle.loads((directory / f"{name}.pkl").read_bytes())
            if not isinstance(est, BaseEstimator):
                raise ValueError(f"models: {directory / name}.pkl is not an estimator")
            estimators[name] = est
    with np.load(directory / _RESIDUALS, allow_pickle=False) as data:
        residuals = {k: data[k] for k in data.files}
    return estimators, residuals, manifest
