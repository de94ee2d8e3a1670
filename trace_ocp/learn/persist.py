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
    <output>.onnx     (sets written by ``train``) the ONNX graph of each output, hashed too

What a set must be is :mod:`trace_ocp.learn.schema`, checked here on both sides: a set that
fails it is not written (nothing of it), and is not loaded. Loading refuses, with one line
naming the directory and the field, anything that does not match this code: another kind or
format version, a missing or mistyped field (the margin among them), a feature definition
this code does not compute the same way, another scikit-learn minor version (pickles are not
portable across them), a file whose hash differs from the manifest (checked on the bytes
before they are unpickled), a file that does not unpickle or read, a classifier that does not
know the strategies, or (when the caller gives one) another data-set hash. Pickles execute
code when loaded: load only model directories you trust (the committed ones).
"""

from __future__ import annotations

import contextlib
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

from trace_ocp.files import write_files
from trace_ocp.learn.schema import (
    MODEL_FORMAT_VERSION,
    MODEL_KIND,
    RESIDUALS_FILE,
    check_contents,
    check_manifest,
    manifest_strategies,
    model_outputs,
)

__all__ = ["DEFAULT_MODEL_DIR", "MODEL_FORMAT_VERSION", "MODEL_KIND", "SCDC_MODEL_DIR",
           "SCDC_MODEL_DIRS", "load_models", "manifest_strategies", "model_outputs",
           "read_manifest", "save_models"]

# The committed model sets live beside this module (docs/learning.md "The committed sets").
# The default of `decide`, `evaluate` and the generated C (README "The default decision"):
# SC, DC and the bump trained on the first-sight data set, the set that meets the in-flight
# targets with the lowest energy (docs/inflight.md "Default").
DEFAULT_MODEL_DIR = Path(__file__).resolve().parent / "models-bp-tcol"
# The SC/DC sets (the paper's two strategies): trained at t_col = 5 s, and on the first-sight
# data set; `evaluate` compares a set with AC or the bump against the one of its test split.
SCDC_MODEL_DIR = Path(__file__).resolve().parent / "models"
SCDC_MODEL_DIRS = (SCDC_MODEL_DIR, Path(__file__).resolve().parent / "models-tcol")


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def save_models(directory: str | os.PathLike, estimators: Mapping[str, BaseEstimator],
                residuals: Mapping[str, np.ndarray], manifest: Mapping[str, Any], *,
                extra_files: Mapping[str, bytes] | None = None) -> None:
    """Write a model directory (layout in the module docstring) after the schema's checks
    (``ValueError`` naming the directory and the field; nothing written); ``extra_files``
    (``<output>.onnx``) are hashed into the manifest and written with the rest. The bytes
    depend only on the models and the manifest (no timestamps), so a reproducible training
    run reproduces them."""
    directory = Path(directory)
    # Every file is built in memory, then all are written whole or not at all (files.py): a
    # failure (full disk, Ctrl-C) leaves the directory as it was, never a half-written model.
    try:
        blobs: dict[str, bytes] = {f"{name}.pkl": pickle.dumps(estimators[name], protocol=5)
                                   for name in model_outputs(manifest)}
    except (ValueError, KeyError) as exc:
        raise ValueError(f"--out: {directory} not written: {_one_line(exc)}") from None
    buffer = io.BytesIO()
    np.savez(buffer, **{k: np.asarray(v, dtype=np.float64) for k, v in residuals.items()})
    blobs[RESIDUALS_FILE] = buffer.getvalue()
    blobs.update(extra_files or {})
    files = {name: hashlib.sha256(data).hexdigest() for name, data in blobs.items()}
    full = {**manifest, "kind": MODEL_KIND, "format_version": MODEL_FORMAT_VERSION,
            "sklearn_version": sklearn.__version__, "files": files}
    try:
        check_manifest(full)
        check_contents(estimators, residuals, full)
    except ValueError as exc:
        raise ValueError(f"--out: {directory} not written: {exc}") from None
    blobs["manifest.json"] = (json.dumps(full, indent=1, sort_keys=True) + "\n").encode()
    created = not directory.exists()
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"--out: cannot write {directory}: {exc.strerror}") from None
    try:
        write_files([(directory / name, _writer(data)) for name, data in blobs.items()],
                    flag="--out")
    except BaseException:
        if created:  # no empty directory left behind by a failed first write
            with contextlib.suppress(OSError):  # not empty after all: leave it
                directory.rmdir()
        raise


def _writer(data: bytes) -> Callable[[BinaryIO], None]:
    def write(fh: BinaryIO) -> None:
        fh.write(data)
    return write


def read_manifest(directory: str | os.PathLike) -> dict[str, Any]:
    """The manifest of a model directory, checked against the schema
    (:func:`trace_ocp.learn.schema.check_manifest`; ``ValueError`` with one line naming the
    directory and the field otherwise)."""
    directory = Path(directory)
    try:
        manifest = json.loads((directory / "manifest.json").read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"models: {directory} has no readable manifest.json "
                         f"({_one_line(exc)})") from None
    try:
        check_manifest(manifest)
    except ValueError as exc:
        raise ValueError(f"models: {directory}: {exc}") from None
    return manifest


def _verified(directory: Path, name: str, files: Mapping[str, str]) -> bytes:
    """The bytes of ``name``, read once and checked against the manifest's sha256 before
    anything parses them (a truncated or altered file never reaches the unpickler)."""
    path = directory / name
    try:
        data = path.read_bytes()
    except OSError:
        data = None
    if data is None or hashlib.sha256(data).hexdigest() != files[name]:
        raise ValueError(f"models: {path} is missing or does not match its manifest hash")
    return data


def load_models(directory: str | os.PathLike, *, data_sha256: str | None = None
                ) -> tuple[dict[str, BaseEstimator], dict[str, np.ndarray], dict[str, Any]]:
    """(estimators, residuals, manifest) of a model directory, after every check of the
    module docstring; ``data_sha256`` (optional) must equal the manifest's."""
    directory = Path(directory)
    manifest = read_manifest(directory)
    if data_sha256 is not None and manifest["data_sha256"] != data_sha256:
        raise ValueError(f"models: {directory} was trained on data set "
                         f"{manifest['data_sha256'][:12]}…, not {data_sha256[:12]}…")
    # Every listed file (the .onnx graphs too, when listed) before any is parsed.
    blobs = {name: _verified(directory, name, manifest["files"]) for name in manifest["files"]}
    estimators: dict[str, BaseEstimator] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sklearn.exceptions.InconsistentVersionWarning)
        for name in model_outputs(manifest):
            estimators[name] = _unpickle(directory / f"{name}.pkl", blobs[f"{name}.pkl"])
    try:
        with np.load(io.BytesIO(blobs[RESIDUALS_FILE]), allow_pickle=False) as data:
            residuals = {k: np.asarray(data[k]) for k in data.files}
    except Exception as exc:  # any reading error: the one-line refusal
        raise ValueError(f"models: {directory / RESIDUALS_FILE} does not read "
                         f"({_one_line(exc)})") from None
    try:
        check_contents(estimators, residuals, manifest)
    except ValueError as exc:
        raise ValueError(f"models: {directory}: {exc}") from None
    return estimators, residuals, manifest


def _unpickle(path: Path, data: bytes) -> BaseEstimator:
    try:
        est = pickle.loads(data)
    except Exception as exc:  # unpickling raises any type: one line for all
        raise ValueError(f"models: {path} does not unpickle ({_one_line(exc)})") from None
    if not isinstance(est, BaseEstimator):
        raise ValueError(f"models: {path} is not an estimator")
    return est
