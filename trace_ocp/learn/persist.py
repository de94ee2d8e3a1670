"""Saved decision models: one directory, a manifest and plain arrays.

Layout of a model directory (format :data:`MODEL_FORMAT_VERSION`)::

    manifest.json     kind, format_version, the strategies the classifier chooses among
                      (absent: SC and DC, as in the committed two-strategy models), feature
                      definition (set, version, names), the data set's data_sha256, per
                      output: candidate, family, feature set, summary, size/cost, CV and
                      test figures; ``models``: per output the header of its arrays (kind,
                      layer sizes, activations, decision rule, class codes, the name, dtype
                      and shape of every array: :mod:`trace_ocp.learn.arrays`); the
                      scikit-learn version that trained it (provenance only); margin; sha256
                      of every other file
    models.npz        every output's arrays (``<output>.<name>``), numbers only: read with
                      ``allow_pickle=False``, independent of the scikit-learn version
    residuals.npz     out-of-fold CV residuals (target − prediction) of the regressors (of
                      every strategy: SC, DC, AC, the bump BP's four parameters), from which
                      the safety margin is taken
    <output>.onnx     the ONNX graph of each output, built from the arrays
                      (:mod:`trace_ocp.learn.onnx`), hashed too

What a set must be is :mod:`trace_ocp.learn.schema`, checked here on both sides: a set that
fails it is not written (nothing of it), and is not loaded. Loading refuses, with one line
naming the directory (or the file) and the field, anything that does not match this code:
another kind or format version (a format-1 set of pickles: convert it with
``python -m trace_ocp.learn.convert DIR``), a missing or mistyped field (the margin among
them), a feature definition this code does not compute the same way, a file whose hash differs
from the manifest (checked on the bytes before anything parses them), arrays that do not read
or do not match their headers, a classifier that does not know the strategies, or (when the
caller gives one) another data-set hash. Nothing is unpickled: a set is data, not code.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from trace_ocp.files import write_files
from trace_ocp.learn.arrays import ARRAYS_FILE, ArrayModel, as_ir, pack, unpack
from trace_ocp.learn.schema import (
    MODEL_FORMAT_VERSION,
    MODEL_KIND,
    RESIDUALS_FILE,
    check_contents,
    check_manifest,
    manifest_strategies,
    model_outputs,
)

__all__ = ["ARRAYS_FILE", "DEFAULT_MODEL_DIR", "MODEL_FORMAT_VERSION", "MODEL_KIND",
           "SCDC_MODEL_DIR", "SCDC_MODEL_DIRS", "load_models", "manifest_strategies",
           "model_outputs", "read_manifest", "save_models"]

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


def save_models(directory: str | os.PathLike, models: Mapping[str, Any],
                residuals: Mapping[str, np.ndarray], manifest: Mapping[str, Any], *,
                extra_files: Mapping[str, bytes] | None = None) -> None:
    """Write a model directory (layout in the module docstring) of the outputs' ``models``
    (:class:`~trace_ocp.learn.arrays.ArrayModel`, ModelIR or fitted estimators, saved as
    their arrays) after the schema's checks (``ValueError`` naming the directory and the
    field; nothing written); ``extra_files`` (``<output>.onnx``) are hashed into the manifest
    and written with the rest. The bytes depend only on the models and the manifest (no
    timestamps), so a reproducible training run reproduces them."""
    directory = Path(directory)
    # Every file is built in memory, then all are written whole or not at all (files.py): a
    # failure (full disk, Ctrl-C) leaves the directory as it was, never a half-written model.
    try:
        outputs = model_outputs(manifest)
        names = manifest["features"]["names"]
        headers, arrays = pack({name: as_ir(
            name, models[name], len(names[manifest["outputs"][name]["feature_set"]]),
            classifier=name == "strategy") for name in outputs})
        # What is written is what loads: the same checks as load_models, on the bytes.
        loaded = {name: ArrayModel(ir) for name, ir in unpack(headers, arrays, outputs).items()}
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"--out: {directory} not written: {_one_line(exc)}") from None
    blobs: dict[str, bytes] = {ARRAYS_FILE: arrays}
    buffer = io.BytesIO()
    np.savez(buffer, **{k: np.asarray(v, dtype=np.float64) for k, v in residuals.items()})
    blobs[RESIDUALS_FILE] = buffer.getvalue()
    blobs.update(extra_files or {})
    files = {name: hashlib.sha256(data).hexdigest() for name, data in blobs.items()}
    full = {**manifest, "kind": MODEL_KIND, "format_version": MODEL_FORMAT_VERSION,
            "models": headers, "files": files}
    try:
        check_manifest(full)
        check_contents(loaded, residuals, full)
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
    anything parses them (a truncated or altered file never reaches a reader)."""
    path = directory / name
    try:
        data = path.read_bytes()
    except OSError:
        data = None
    if data is None or hashlib.sha256(data).hexdigest() != files[name]:
        raise ValueError(f"models: {path} is missing or does not match its manifest hash")
    return data


def load_models(directory: str | os.PathLike, *, data_sha256: str | None = None
                ) -> tuple[dict[str, ArrayModel], dict[str, np.ndarray], dict[str, Any]]:
    """(models, residuals, manifest) of a model directory, after every check of the module
    docstring; ``data_sha256`` (optional) must equal the manifest's. The models are
    :class:`~trace_ocp.learn.arrays.ArrayModel` (numpy; nothing is unpickled)."""
    directory = Path(directory)
    manifest = read_manifest(directory)
    if data_sha256 is not None and manifest["data_sha256"] != data_sha256:
        raise ValueError(f"models: {directory} was trained on data set "
                         f"{manifest['data_sha256'][:12]}…, not {data_sha256[:12]}…")
    # Every listed file (the .onnx graphs too) before any is parsed.
    blobs = {name: _verified(directory, name, manifest["files"]) for name in manifest["files"]}
    try:
        irs = unpack(manifest["models"], blobs[ARRAYS_FILE], model_outputs(manifest))
    except ValueError as exc:
        raise ValueError(f"models: {directory / ARRAYS_FILE}: {exc}") from None
    models = {name: ArrayModel(ir) for name, ir in irs.items()}
    try:
        with np.load(io.BytesIO(blobs[RESIDUALS_FILE]), allow_pickle=False) as data:
            residuals = {k: np.asarray(data[k]) for k in data.files}
    except Exception as exc:  # any reading error: the one-line refusal
        raise ValueError(f"models: {directory / RESIDUALS_FILE} does not read "
                         f"({_one_line(exc)})") from None
    try:
        check_contents(models, residuals, manifest)
    except ValueError as exc:
        raise ValueError(f"models: {directory}: {exc}") from None
    return models, residuals, manifest
