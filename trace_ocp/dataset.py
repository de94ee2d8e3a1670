"""The labelled data set of the training step (§3.5): columns, feature order, label codes, hash.

numpy, json and hashlib only (and :mod:`trace_ocp.files` for whole-file writes): the campaign
store (:mod:`trace_ocp.campaign.store`) writes this format, the learning code reads it, and
neither reader needs SQLite.

Format (version :data:`DATASET_FORMAT_VERSION`)
-----------------------------------------------
One row per encounter, columns in :data:`DATASET_COLUMNS` order, SI units in the names:

* ``id`` (int), ``split`` ('train' / 'test'), ``label`` ('SC' / 'DC') and ``label_code``
  (:data:`LABEL_CODES`);
* the paper's 8 model inputs (:data:`FEATURE_COLUMNS`, §3.5.1–3.5.2): the states at t1 in
  designation order (UAV-A first, :func:`trace_ocp.encounter.designate`);
* per strategy s ∈ {sc, dc}: its optimal attributes (``sc_t2_s``, ``sc_delta_v_mps``,
  ``dc_t2_s``, ``dc_phi_deg``), feasibility, energy increase in % (+inf for a flight that lost
  control) and minimum separation, all from the reference simulator; the approach angle.

``.npz``: one array per column, ``features`` (n, 8) in :data:`FEATURE_COLUMNS` order, and
``provenance`` (a 1-element str array holding JSON). ``.csv``: a header line and one line per
encounter (floats in shortest round-trip repr, booleans as 0/1); the provenance JSON is the
sidecar ``<file>.json``. The provenance's ``data_sha256`` (:func:`data_hash`) is the same for
both formats and :func:`load_dataset` checks it.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from trace_ocp.files import write_files

DATASET_KIND = "trace-ocp dataset"
DATASET_FORMAT_VERSION = 1
LABEL_CODES = {"SC": 0, "DC": 1}
# The paper's 8 model inputs (§3.5.1–3.5.2): P_A, V_A, P_B, V_B.
FEATURE_COLUMNS = ("p_a_x_m", "p_a_y_m", "v_a_x_mps", "v_a_y_mps", "p_b_x_m", "p_b_y_m",
                   "v_b_x_mps", "v_b_y_mps")
# Export columns in file order (the CSV header; npz keys besides ``features``/``provenance``).
DATASET_COLUMNS = (
    "id", "split", "label", "label_code", *FEATURE_COLUMNS,
    "sc_t2_s", "sc_delta_v_mps", "dc_t2_s", "dc_phi_deg",
    "sc_feasible", "dc_feasible", "sc_energy_increase_pct", "dc_energy_increase_pct",
    "sc_min_separation_m", "dc_min_separation_m", "approach_angle_deg",
)
INT_COLUMNS = frozenset({"id", "label_code"})
BOOL_COLUMNS = frozenset({"sc_feasible", "dc_feasible"})
STR_COLUMNS = frozenset({"split", "label"})


def column_array(name: str, values: Sequence[Any] | np.ndarray) -> np.ndarray:
    """``values`` as the typed array of column ``name``: str, int64, bool or float64."""
    if name in STR_COLUMNS:
        return np.array(values, dtype=str)
    if name in INT_COLUMNS:
        return np.array(values, dtype=np.int64)
    if name in BOOL_COLUMNS:
        return np.array(values, dtype=bool)
    return np.array(values, dtype=float)


def _column_bytes(name: str, values: np.ndarray) -> bytes:
    if name in STR_COLUMNS:
        return "\0".join(str(v) for v in values).encode()
    if name in INT_COLUMNS or name in BOOL_COLUMNS:
        return np.asarray(values, dtype="<i8").tobytes()
    return np.asarray(values, dtype="<f8").tobytes()


def data_hash(columns: Mapping[str, np.ndarray]) -> str:
    """sha256 of the exported columns (in :data:`DATASET_COLUMNS` order), format-independent:
    the npz and the csv export of one database have the same hash."""
    digest = hashlib.sha256()
    for name in DATASET_COLUMNS:
        digest.update(name.encode() + b"\0" + _column_bytes(name, columns[name]) + b"\0")
    return digest.hexdigest()


def format_csv_cell(name: str, value: object) -> str:
    """One csv cell of column ``name``; floats in shortest round-trip repr (exact reload)."""
    if name in BOOL_COLUMNS:
        return "1" if value else "0"
    if name in STR_COLUMNS or name in INT_COLUMNS:
        return str(value)
    return repr(float(value))


def parse_csv_column(name: str, cells: Sequence[str]) -> np.ndarray:
    """The typed array of column ``name`` from its csv cells (inverse of
    :func:`format_csv_cell`)."""
    if name in STR_COLUMNS:
        return np.array(cells, dtype=str)
    if name in INT_COLUMNS:
        return np.array([int(x) for x in cells], dtype=np.int64)
    if name in BOOL_COLUMNS:
        if any(x not in ("0", "1") for x in cells):
            raise ValueError(f"column {name}: booleans must be 0 or 1")
        return np.array([x == "1" for x in cells], dtype=bool)
    return np.array([float(x) for x in cells], dtype=float)


def write_dataset(arrays: Mapping[str, np.ndarray], provenance: Mapping[str, Any],
                  out: str | os.PathLike) -> None:
    """Write the columns and provenance to ``out``; its suffix (.npz or .csv) picks the format.
    Raises ``ValueError`` naming ``--out`` for a bad suffix or an unwritable path."""
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in (".npz", ".csv"):
        raise ValueError(f"--out: the suffix must be .npz or .csv, got {out.name!r}")
    text = json.dumps(dict(provenance), sort_keys=True)
    # Whole files or none (trace_ocp.files): a full disk leaves no truncated .npz or empty .csv.
    if suffix == ".npz":
        features = np.stack([arrays[c] for c in FEATURE_COLUMNS], axis=1)
        write_files([(out, lambda fh: np.savez_compressed(
            fh, **{c: arrays[c] for c in DATASET_COLUMNS}, features=features,
            provenance=np.array([text])))], flag="--out")
    else:
        lines = [",".join(DATASET_COLUMNS)]
        for i in range(len(arrays["id"])):
            lines.append(",".join(format_csv_cell(c, arrays[c][i]) for c in DATASET_COLUMNS))
        body = ("\n".join(lines) + "\n").encode()
        write_files([(out, lambda fh: fh.write(body)),
                     (Path(f"{out}.json"), lambda fh: fh.write((text + "\n").encode()))],
                    flag="--out")


def _read_npz(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    with np.load(path, allow_pickle=False) as data:
        if not hasattr(data, "files"):
            raise ValueError("not an npz archive")
        missing = [c for c in ("provenance", *DATASET_COLUMNS) if c not in data.files]
        if missing:
            raise ValueError(f"missing arrays {missing[:3]}")
        provenance = json.loads(str(data["provenance"][0]))
        arrays = {c: data[c] for c in DATASET_COLUMNS}
    return arrays, provenance


def _read_csv(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    provenance = json.loads(Path(f"{path}.json").read_text())
    lines = path.read_text().splitlines()
    if not lines or tuple(lines[0].split(",")) != DATASET_COLUMNS:
        raise ValueError("unexpected csv header")
    cells = [line.split(",") for line in lines[1:]]
    for k, row in enumerate(cells, start=2):
        if len(row) != len(DATASET_COLUMNS):
            raise ValueError(f"line {k} has {len(row)} cells, expected {len(DATASET_COLUMNS)}")
    arrays = {name: parse_csv_column(name, [row[j] for row in cells])
              for j, name in enumerate(DATASET_COLUMNS)}
    return arrays, provenance


def _check_columns(arrays: Mapping[str, np.ndarray]) -> None:
    n = arrays["id"].shape[0] if arrays["id"].ndim == 1 else -1
    for name in DATASET_COLUMNS:
        a = arrays[name]
        if a.ndim != 1 or a.shape[0] != n:
            raise ValueError(f"column {name} has shape {a.shape}, expected ({n},)")
        kind = a.dtype.kind
        want = ("U" if name in STR_COLUMNS else "iu" if name in INT_COLUMNS
                else "b" if name in BOOL_COLUMNS else "f")
        if kind not in want:
            raise ValueError(f"column {name} has dtype {a.dtype}")


def load_dataset(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read an exported data set (npz, or csv + sidecar) and verify it against its provenance
    (``data_sha256``); returns (columns, provenance). ``features`` is (n, 8) in
    :data:`FEATURE_COLUMNS` order.

    Anything that is not an intact data set (absent, truncated, garbage, wrong columns, hash
    mismatch) raises ``ValueError`` with one line naming the path.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".npz", ".csv"):
        raise ValueError(f"path: the suffix must be .npz or .csv, got {path.name!r}")
    try:
        arrays, provenance = _read_npz(path) if suffix == ".npz" else _read_csv(path)
        if not isinstance(provenance, dict):
            raise ValueError("provenance is not a JSON object")
        _check_columns(arrays)
    except (OSError, KeyError, IndexError, ValueError, EOFError, UnicodeDecodeError,
            zipfile.BadZipFile, zlib.error) as exc:
        # json.JSONDecodeError is a ValueError; a truncated npz raises BadZipFile or EOFError,
        # a damaged compressed member zlib.error.
        text = getattr(exc, "strerror", None) or str(exc)
        reason = text.splitlines()[0] if text else type(exc).__name__
        raise ValueError(f"path: {path} is not a trace-ocp data set ({reason})") from None
    if provenance.get("kind") != DATASET_KIND:
        raise ValueError(f"path: {path} is not a trace-ocp data set (kind "
                         f"{provenance.get('kind')!r})")
    if provenance.get("format_version") != DATASET_FORMAT_VERSION:
        raise ValueError(f"path: {path} has data-set format {provenance.get('format_version')!r}"
                         f", this code reads {DATASET_FORMAT_VERSION}")
    if data_hash(arrays) != provenance.get("data_sha256"):
        raise ValueError(f"path: {path} does not match its provenance (data_sha256)")
    arrays = dict(arrays)
    arrays["features"] = np.stack([arrays[c] for c in FEATURE_COLUMNS], axis=1)
    return arrays, provenance
