"""``python -m trace_ocp.learn.convert DIR [DIR ...] [--data FILE]``: turn a format-1 model set
(one scikit-learn pickle per output) into the array format in place.

This is the one place that unpickles, once, by explicit command, on a set the user names (a
pickle executes code: convert only sets you trust). For each directory it checks every listed
file against the manifest's sha256, unpickles the estimators with the scikit-learn minor
version that wrote them (pickles do not cross minor versions), exports them to their arrays
(:func:`trace_ocp.learn.ir.from_estimator`), and compares the numpy evaluator with the
estimators on every row of the data set (``--data``, else the manifest's ``data.file`` in the
repository's ``data/``): the classifier's choices identical, its probabilities and every
regression within :data:`PARITY_RTOL` relative to the output's largest magnitude (measured: equal
bit for bit on the committed sets). Only then it writes the set
(:func:`trace_ocp.learn.persist.save_models`: ``models.npz``, the residuals, the ONNX graphs
rebuilt from the arrays, the manifest with its ``models`` headers and a ``converted`` record of
the check) and deletes the pickles. Anything refused leaves the directory as it was, with one
line naming the directory and the reason (exit status 2).

:func:`round_half` (``python -m trace_ocp half --models DIR --out DIR``, which passes the
acceptance panel of :mod:`trace_ocp.decide.acceptance`) rounds the weights of a set's MLPs to
IEEE half precision (binary16, round to nearest even) so that the onboard C stores them in two
bytes each (docs/onboard.md "Half-precision weights"); the biases, the input standardisation
and every other model stay float64. The rounded set is a set like any other: its arrays are
the half values (``models.npz`` stores them as float16, :mod:`trace_ocp.learn.arrays`), and
Python, the C double and the C float builds compute on exactly those values. It is written
only if its acceptance panel passes, with the test figures of ``outputs`` measured again on the
rounded models, the ONNX graphs rebuilt from its arrays, and a ``half`` record: the source
set (directory name, sha256 of its ``models.npz`` and manifest), the arrays rounded, the
largest change of a weight, and on the data set's test split how many classifier choices
differ from the source set and by how much each regression moves.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import io
import json
import os
import pickle
import sys
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from trace_ocp.dataset import load_dataset
from trace_ocp.learn.arrays import ARRAYS_FILE, ArrayModel
from trace_ocp.learn.features import FEATURE_NAMES, dataset_pairs, pair_features
from trace_ocp.learn.ir import ModelIR, from_estimator
from trace_ocp.learn.onnx import onnx_bytes
from trace_ocp.learn.persist import save_models
from trace_ocp.learn.schema import MODEL_KIND, RESIDUALS_FILE, model_outputs

# Largest difference accepted between the arrays' and the estimators' predictions, relative to
# the output's largest magnitude over the rows (the probabilities: absolute). Both compute the
# same operations in the same order, so anything beyond rounding is an export error.
PARITY_RTOL = 1e-12
DATA_DIR = Path(__file__).resolve().parents[2] / "data"


def _read_pickle_set(directory: Path) -> tuple[dict[str, Any], dict[str, np.ndarray],
                                                dict[str, Any]]:
    """(estimators, residuals, manifest) of a format-1 set, every listed file hash-checked
    before it is parsed."""
    import sklearn

    try:
        manifest = json.loads((directory / "manifest.json").read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"no readable manifest.json ({type(exc).__name__})") from None
    if not isinstance(manifest, dict) or manifest.get("kind") != MODEL_KIND:
        raise ValueError("kind: not a trace-ocp model directory")
    if manifest.get("format_version") != 1:
        raise ValueError(f"format_version: {manifest.get('format_version')!r}, convert reads "
                         "format 1 (scikit-learn pickles)")
    saved = str(manifest.get("sklearn_version"))
    if saved.split(".")[:2] != sklearn.__version__.split(".")[:2]:
        raise ValueError(f"sklearn_version: pickled with scikit-learn {saved}; convert with "
                         f"that minor version (this is {sklearn.__version__})")
    files = manifest.get("files") or {}
    blobs = {}
    for name, digest in files.items():
        try:
            data = (directory / Path(name).name).read_bytes()
        except OSError:
            data = b""
        if hashlib.sha256(data).hexdigest() != digest:
            raise ValueError(f"{directory / name} is missing or does not match its manifest "
                             "hash")
        blobs[name] = data
    estimators = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sklearn.exceptions.InconsistentVersionWarning)
        for name in model_outputs(manifest):
            try:
                estimators[name] = pickle.loads(blobs[f"{name}.pkl"])
            except Exception as exc:  # unpickling raises any type: one line for all
                raise ValueError(f"{directory / name}.pkl does not unpickle "
                                 f"({type(exc).__name__})") from None
    with np.load(io.BytesIO(blobs[RESIDUALS_FILE]), allow_pickle=False) as data:
        residuals = {k: np.asarray(data[k]) for k in data.files}
    return estimators, residuals, manifest


def parity(estimators: Mapping[str, Any], irs: Mapping[str, ModelIR],
           feats: Mapping[str, np.ndarray], feature_sets: Mapping[str, str]) -> dict[str, Any]:
    """The largest differences between the estimators and their arrays on the rows of
    ``feats``: per regressor relative to its largest magnitude, the classifier's
    probabilities absolute and its number of differing choices; ``ValueError`` naming the
    output beyond :data:`PARITY_RTOL` or on any differing choice."""
    out: dict[str, Any] = {}
    for name, ir in irs.items():
        x = feats[feature_sets[name]]
        model, est = ArrayModel(ir), estimators[name]
        if ir.classifier:
            differ = int(np.sum(model.predict(x) != np.asarray(est.predict(x))))
            dp = float(np.max(np.abs(model.predict_proba(x) - est.predict_proba(x))))
            out[name] = {"choices_differ": differ, "max_abs_proba": dp}
            if differ or dp > PARITY_RTOL:
                raise ValueError(f"outputs.{name}: the arrays choose differently on {differ} "
                                 f"rows, probabilities differ by {dp:.3g}")
        else:
            a, b = model.predict(x), np.asarray(est.predict(x), dtype=np.float64).reshape(-1)
            rel = float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(b))), 1e-300))
            out[name] = {"max_rel": rel}
            if rel > PARITY_RTOL:
                raise ValueError(f"outputs.{name}: the arrays differ from the estimator by "
                                 f"{rel:.3g} relative (> {PARITY_RTOL})")
    return out


def _features(manifest: Mapping[str, Any], data: Path | None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any], dict[str, np.ndarray]]:
    """(features of every feature set on every row, the check's record, the columns) of the
    data set the manifest names (or ``data``)."""
    name = (manifest.get("data") or {}).get("file")
    path = data if data is not None else (DATA_DIR / name if name else None)
    if path is None or not Path(path).is_file():
        raise ValueError(f"data: the data set {name or '?'} is not in {DATA_DIR} (give --data)")
    cols, prov = load_dataset(path)
    p, v = dataset_pairs(cols)
    feats = {kind: pair_features(p, v, kind, v_max_mps=manifest["features"]["v_max_mps"],
                                 t_col_s=cols.get("t_col_s"))
             for kind in manifest["features"]["names"]}
    return feats, {"data_file": Path(path).name, "data_sha256": prov.get("data_sha256"),
                   "rows": int(p.shape[0])}, cols


def convert(directory: str | os.PathLike, data: str | os.PathLike | None = None
            ) -> dict[str, Any]:
    """Convert one format-1 set in place (module docstring); returns the ``converted`` record.
    ``ValueError`` naming the directory: nothing written, nothing deleted."""
    import sklearn

    directory = Path(directory)
    try:
        estimators, residuals, manifest = _read_pickle_set(directory)
        feature_sets = {o: manifest["outputs"][o]["feature_set"] for o in estimators}
        irs = {o: from_estimator(o, est, len(FEATURE_NAMES[feature_sets[o]]),
                                 classifier=o == "strategy") for o, est in estimators.items()}
        feats, rows, _ = _features(manifest, None if data is None else Path(data))
        record = {"from_format_version": 1, "by_sklearn_version": sklearn.__version__,
                  "parity_rtol": PARITY_RTOL, "check": rows,
                  "parity": parity(estimators, irs, feats, feature_sets)}
    except (ValueError, KeyError, TypeError) as exc:
        text = " ".join(str(exc).split())
        raise ValueError(f"convert: {directory}: {text}") from None
    pickles = [name for name in manifest["files"] if name.endswith(".pkl")]
    fresh = {k: v for k, v in manifest.items() if k not in ("files", "format_version")}
    fresh["converted"] = record
    save_models(directory, irs, residuals, fresh,
                extra_files={f"{o}.onnx": onnx_bytes(ir) for o, ir in irs.items()})
    for name in pickles:
        (directory / name).unlink(missing_ok=True)
    return record


def _half_layers(name: str, ir: ModelIR) -> tuple[ModelIR, list[str], float]:
    """An MLP's IR with its layer weights rounded to IEEE half (float16 arrays), the names of
    the arrays rounded and the largest absolute change; ``ValueError`` for weights already
    half or beyond the half range (|w| > 65504 would round to infinity)."""
    layers, names, change = [], [], 0.0
    for i, layer in enumerate(ir.layers):
        w = np.asarray(layer["weights"])
        if w.dtype == np.float16:
            raise ValueError(f"models.{name}.layer{i}.weights: already IEEE half")
        with np.errstate(over="ignore"):
            h = w.astype(np.float16)
        if not np.all(np.isfinite(h)):
            raise ValueError(f"models.{name}.layer{i}.weights: beyond the IEEE half range "
                             "(|w| > 65504)")
        change = max(change, float(np.max(np.abs(h.astype(np.float64) - w))))
        layers.append({**layer, "weights": h})
        names.append(f"{name}.layer{i}.weights")
    return dataclasses.replace(ir, layers=layers), names, change


def round_half(directory: str | os.PathLike, out: str | os.PathLike, *,
               data: str | os.PathLike | None = None,
               accept: Callable[[Any, Mapping[str, np.ndarray]], Mapping[str, Any]]
               | None = None) -> dict[str, Any]:
    """Write to ``out`` (``directory`` itself is allowed) the set of ``directory`` with its
    MLP weights rounded to IEEE half (module docstring); returns the ``half`` record.
    ``accept`` (the CLI passes :func:`trace_ocp.decide.acceptance.acceptance_hook`) gets the
    rounded models and the data set's columns, raises ``ValueError`` to refuse them and
    returns the manifest's new ``acceptance``; without it the source's ``acceptance`` is
    dropped (it flew other weights). ``ValueError`` naming the directory: nothing written."""
    from trace_ocp.learn.models import DecisionModels
    from trace_ocp.learn.train import held_out_figures, targets

    directory = Path(directory)
    try:
        source = DecisionModels.load(directory)
        irs, rounded, change = source.irs(), [], {}
        for name, ir in irs.items():
            if ir.kind == "mlp":
                irs[name], names, change[name] = _half_layers(name, ir)
                rounded += names
        if not rounded:
            raise ValueError("models: no MLP weights to round")
        manifest = {k: v for k, v in source.manifest.items() if k != "acceptance"}
        manifest["outputs"] = {k: dict(v) for k, v in manifest["outputs"].items()}
        half = DecisionModels({n: ArrayModel(ir) for n, ir in irs.items()},
                              source.feature_sets, source.residuals, manifest,
                              source.margin_quantile, source.config)
        feats, rows, cols = _features(manifest, None if data is None else Path(data))
        test = np.asarray(cols["split"]) == "test"
        tg = targets(cols, half.strategies)
        moved: dict[str, float] = {}
        for name in half.outputs:
            x = feats[half.feature_sets[name]]
            a, b = half.estimators[name], source.estimators[name]
            if name == "strategy":
                differ = int(np.sum(a.predict(x[test]) != b.predict(x[test])))
            elif name in change:
                moved[name] = float(np.max(np.abs(a.predict(x[test]) - b.predict(x[test])),
                                           initial=0.0))
            # The test figures of the manifest describe the models it holds: the rounded ones.
            half.manifest["outputs"][name].update(held_out_figures(
                name, a, x, tg[name], test, cols, half.strategies))
        digest = {n: hashlib.sha256((directory / n).read_bytes()).hexdigest()
                  for n in (ARRAYS_FILE, "manifest.json")}
        record = {"from": {"set": directory.name, "models_npz_sha256": digest[ARRAYS_FILE],
                           "manifest_sha256": digest["manifest.json"]},
                  "rounding": "MLP layer weights to IEEE 754 binary16, round to nearest even "
                              "(numpy astype float16); biases and the rest float64",
                  "rounded": rounded, "max_abs_weight_change": change,
                  "test": {"rows": int(test.sum()), "data_file": rows["data_file"],
                           "strategy_choices_differ": differ,
                           "max_abs_regression_change": moved}}
        half.manifest["half"] = record
        if accept is not None:
            # learn/ does not fly (LAYOUT.md): the closed-loop check comes from above.
            half.manifest["acceptance"] = dict(accept(half, cols))
    except (ValueError, KeyError, TypeError, OSError) as exc:
        text = " ".join(str(exc).split())
        raise ValueError(f"half: {directory}: {text}") from None
    half.save(out, onnx=True)
    return record


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m trace_ocp.learn.convert",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("directories", nargs="+", type=Path, metavar="DIR",
                        help="format-1 model directories to convert in place")
    parser.add_argument("--data", type=Path, default=None,
                        help="data set whose rows check the arrays (default: the manifest's "
                             "data.file in the repository's data/)")
    args = parser.parse_args(argv)
    for directory in args.directories:
        try:
            record = convert(directory, args.data)
        except ValueError as exc:
            print(exc, file=sys.stderr)
            return 2
        worst = max((v.get("max_rel", v.get("max_abs_proba", 0.0))
                     for v in record["parity"].values()), default=0.0)
        print(f"convert: {directory}: {len(record['parity'])} outputs in the array format; "
              f"on {record['check']['rows']} rows of {record['check']['data_file']} the "
              f"largest difference from scikit-learn is {worst:.3g}; pickles removed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
