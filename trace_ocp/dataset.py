"""The labelled data set of the training step (§3.5): columns, feature order, label codes, hash.

numpy, json and hashlib only (and :mod:`trace_ocp.files` for whole-file writes): the campaign
store (:mod:`trace_ocp.campaign.store`) writes this format, the learning code reads it, and
neither reader needs SQLite.

Format (version :data:`DATASET_FORMAT_VERSION`)
-----------------------------------------------
One row per encounter, columns in :func:`dataset_columns` order for the campaign's strategies
(the provenance's ``strategies``; :data:`DATASET_COLUMNS` for SC and DC), SI units in the names:

* ``id`` (int), ``split`` ('train' / 'test'), ``label`` ('SC', 'DC', 'AC' or 'BP': the
  chosen strategy among the labelled ones) and ``label_code`` (:data:`LABEL_CODES`);
* the paper's 8 model inputs (:data:`FEATURE_COLUMNS`, §3.5.1–3.5.2): the states at t1 in
  designation order (UAV-A first, :func:`trace_ocp.encounter.designate`), planar (an AC
  campaign flies them lifted to a level 3-D encounter, :func:`trace_ocp.scenario.lifted`);
* per strategy s ∈ {sc, dc, ac, bp}: its optimal parameters (:data:`STRATEGY_PARAMS`:
  ``sc_t2_s``, ``sc_delta_v_mps``, ``dc_t2_s``, ``dc_phi_deg``, ``ac_t2_s``, ``ac_psi_deg``;
  the bump's ``bp_t_peak_s``, ``bp_t_end_s``, ``bp_lateral_m``, ``bp_split``), feasibility,
  energy increase in % (+inf for a flight that lost control) and minimum separation, all from
  the reference simulator; the approach angle;
* from format 4, ``t_col_s``: the first-sight time to collision of the encounter, its detected
  t_col (eqs. 2–4) at t1 = 0, the quantity a UAV computes in flight (the DoE's row t_col to
  ~1e-12 s; constant for the fixed-t_col DoE of §3.2, varying with the campaign's
  ``--t-col-range``, whose range the provenance's ``campaign.t_col_range_s`` records).

Version 1 (SC and DC only, no ``strategies`` in the provenance) is read as version 2 with
strategies SC and DC: its columns are exactly :data:`DATASET_COLUMNS`. Version 3 added the
bump (BP, :mod:`trace_ocp.maneuvers.bump`); a version-2 data set has the same columns as version 3
with
the same strategies. Version 4 added ``t_col_s`` (last column); an older data set has none,
and :func:`load_dataset` fills it with the provenance config's fixed ``t_col_doe_s`` (the one
t_col its DoE had), so its ``data_sha256`` is that of its own columns, unchanged.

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

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.files import write_files

DATASET_KIND = "trace-ocp dataset"
DATASET_FORMAT_VERSION = 4
READABLE_FORMATS = (1, 2, 3, 4)
# The first format with the per-row first-sight ``t_col_s`` column.
T_COL_FORMAT = 4
T_COL_COLUMN = "t_col_s"
LABEL_CODES = {"SC": 0, "DC": 1, "AC": 2, "BP": 3}
# The strategies of a data set without a ``strategies`` provenance entry (format 1).
DEFAULT_STRATEGIES = ("SC", "DC")
# Each waypoint strategy's attribute column (degrees for the angles, as in the campaign store).
ATTRIBUTE_COLUMN = {"SC": "delta_v_mps", "DC": "phi_deg", "AC": "psi_deg"}
# Each strategy's parameter columns (``<tag>_<name>``): t2 and the attribute of the waypoint
# strategies, the four parameters of the bump (trace_ocp.maneuvers.bump.PARAM_NAMES; its start t2 is
# fixed at t2_min).
BUMP = "BP"
STRATEGY_PARAMS = {**{s: ("t2_s", a) for s, a in ATTRIBUTE_COLUMN.items()},
                   BUMP: ("t_peak_s", "t_end_s", "lateral_m", "split")}
# The solver whose bump rows label a data set, for each solver of the other strategies: the
# boundary method is SC/DC's, so the bump goes to IPOPT there (trace_ocp.optimize.flown.bump,
# trace_ocp.optimize.pso.bump; a test checks these names against theirs).
BUMP_SOLVERS = {"ipopt": "ipopt-bump", "boundary": "ipopt-bump", "pso": "pso-bump"}
# The paper's 8 model inputs (§3.5.1–3.5.2): P_A, V_A, P_B, V_B.
FEATURE_COLUMNS = ("p_a_x_m", "p_a_y_m", "v_a_x_mps", "v_a_y_mps", "p_b_x_m", "p_b_y_m",
                   "v_b_x_mps", "v_b_y_mps")


def dataset_columns(strategies: Sequence[str] = DEFAULT_STRATEGIES, *,
                    with_t_col: bool = False) -> tuple[str, ...]:
    """Export columns in file order (the CSV header; npz keys besides ``features`` and
    ``provenance``) of a data set labelling ``strategies`` (in :data:`LABEL_CODES` order);
    ``with_t_col``: format 4's, ending in :data:`T_COL_COLUMN`."""
    unknown = [s for s in strategies if s not in LABEL_CODES]
    if unknown or not strategies or len(set(strategies)) != len(strategies):
        raise ValueError(f"strategies: must be distinct names of {tuple(LABEL_CODES)}, "
                         f"got {list(strategies)}")
    tags = [s.lower() for s in sorted(strategies, key=LABEL_CODES.__getitem__)]
    return ("id", "split", "label", "label_code", *FEATURE_COLUMNS,
            *(f"{t}_{c}" for t in tags for c in STRATEGY_PARAMS[t.upper()]),
            *(f"{t}_feasible" for t in tags), *(f"{t}_energy_increase_pct" for t in tags),
            *(f"{t}_min_separation_m" for t in tags), "approach_angle_deg",
            *((T_COL_COLUMN,) if with_t_col else ()))


# The columns of an SC/DC data set (format 1's, unchanged).
DATASET_COLUMNS = dataset_columns()
INT_COLUMNS = frozenset({"id", "label_code"})
STR_COLUMNS = frozenset({"split", "label"})
# Boolean columns: each strategy's feasibility flag.
BOOL_SUFFIX = "_feasible"


def strategies_of(provenance: Mapping[str, Any]) -> tuple[str, ...]:
    """The labelled strategies of a data set, from its provenance (format 1: SC and DC)."""
    value = provenance.get("strategies", list(DEFAULT_STRATEGIES))
    if not isinstance(value, list) or not all(isinstance(s, str) for s in value):
        raise ValueError(f"provenance strategies: must be a list of names, got {value!r}")
    return tuple(value)


def carries_t_col(provenance: Mapping[str, Any]) -> bool:
    """Whether a data set of this provenance has the ``t_col_s`` column (format 4 on)."""
    version = provenance.get("format_version")
    return isinstance(version, int) and not isinstance(version, bool) and version >= T_COL_FORMAT


def provenance_columns(provenance: Mapping[str, Any]) -> tuple[str, ...]:
    """The columns of a data set of this provenance (its strategies and format)."""
    return dataset_columns(strategies_of(provenance), with_t_col=carries_t_col(provenance))


def fixed_t_col_s(provenance: Mapping[str, Any]) -> float:
    """The one t_col of a data set from before format 4: its config's ``t_col_doe_s`` (§3.2's
    DoE had no other), Table 2's when the provenance has no config."""
    config = provenance.get("config")
    value = config.get("t_col_doe_s") if isinstance(config, dict) else None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return float(DEFAULT_CONFIG.t_col_doe_s)
    return float(value)


def _is_bool(name: str) -> bool:
    return name.endswith(BOOL_SUFFIX)


def column_array(name: str, values: Sequence[Any] | np.ndarray) -> np.ndarray:
    """``values`` as the typed array of column ``name``: str, int64, bool or float64."""
    if name in STR_COLUMNS:
        return np.array(values, dtype=str)
    if name in INT_COLUMNS:
        return np.array(values, dtype=np.int64)
    if _is_bool(name):
        return np.array(values, dtype=bool)
    return np.array(values, dtype=float)


def _column_bytes(name: str, values: np.ndarray) -> bytes:
    if name in STR_COLUMNS:
        return "\0".join(str(v) for v in values).encode()
    if name in INT_COLUMNS or _is_bool(name):
        return np.asarray(values, dtype="<i8").tobytes()
    return np.asarray(values, dtype="<f8").tobytes()


def data_hash(columns: Mapping[str, np.ndarray],
              strategies: Sequence[str] = DEFAULT_STRATEGIES, *,
              with_t_col: bool = False) -> str:
    """sha256 of the exported columns (in :func:`dataset_columns` order), file-format
    independent: the npz and the csv export of one database have the same hash (and an
    SC/DC data set without ``t_col_s`` the same as in format 1)."""
    digest = hashlib.sha256()
    for name in dataset_columns(strategies, with_t_col=with_t_col):
        digest.update(name.encode() + b"\0" + _column_bytes(name, columns[name]) + b"\0")
    return digest.hexdigest()


def format_csv_cell(name: str, value: object) -> str:
    """One csv cell of column ``name``; floats in shortest round-trip repr (exact reload)."""
    if _is_bool(name):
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
    if _is_bool(name):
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
    columns = provenance_columns(provenance)
    text = json.dumps(dict(provenance), sort_keys=True)
    # Whole files or none (trace_ocp.files): a full disk leaves no truncated .npz or empty .csv.
    if suffix == ".npz":
        features = np.stack([arrays[c] for c in FEATURE_COLUMNS], axis=1)
        write_files([(out, lambda fh: np.savez_compressed(
            fh, **{c: arrays[c] for c in columns}, features=features,
            provenance=np.array([text])))], flag="--out")
    else:
        lines = [",".join(columns)]
        for i in range(len(arrays["id"])):
            lines.append(",".join(format_csv_cell(c, arrays[c][i]) for c in columns))
        body = ("\n".join(lines) + "\n").encode()
        write_files([(out, lambda fh: fh.write(body)),
                     (Path(f"{out}.json"), lambda fh: fh.write((text + "\n").encode()))],
                    flag="--out")


def _provenance(text: str) -> dict[str, Any]:
    provenance = json.loads(text)
    if not isinstance(provenance, dict):
        raise ValueError("provenance is not a JSON object")
    return provenance


def _read_npz(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    with np.load(path, allow_pickle=False) as data:
        if not hasattr(data, "files"):
            raise ValueError("not an npz archive")
        if "provenance" not in data.files:
            raise ValueError("missing arrays ['provenance']")
        provenance = _provenance(str(data["provenance"][0]))
        columns = provenance_columns(provenance)
        missing = [c for c in columns if c not in data.files]
        if missing:
            raise ValueError(f"missing arrays {missing[:3]}")
        arrays = {c: data[c] for c in columns}
    return arrays, provenance


def _read_csv(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    provenance = _provenance(Path(f"{path}.json").read_text())
    columns = provenance_columns(provenance)
    lines = path.read_text().splitlines()
    if not lines or tuple(lines[0].split(",")) != columns:
        raise ValueError("unexpected csv header")
    cells = [line.split(",") for line in lines[1:]]
    for k, row in enumerate(cells, start=2):
        if len(row) != len(columns):
            raise ValueError(f"line {k} has {len(row)} cells, expected {len(columns)}")
    arrays = {name: parse_csv_column(name, [row[j] for row in cells])
              for j, name in enumerate(columns)}
    return arrays, provenance


def _check_columns(arrays: Mapping[str, np.ndarray], columns: Sequence[str]) -> None:
    n = arrays["id"].shape[0] if arrays["id"].ndim == 1 else -1
    for name in columns:
        a = arrays[name]
        if a.ndim != 1 or a.shape[0] != n:
            raise ValueError(f"column {name} has shape {a.shape}, expected ({n},)")
        kind = a.dtype.kind
        want = ("U" if name in STR_COLUMNS else "iu" if name in INT_COLUMNS
                else "b" if _is_bool(name) else "f")
        if kind not in want:
            raise ValueError(f"column {name} has dtype {a.dtype}")


def load_dataset(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read an exported data set (npz, or csv + sidecar) and verify it against its provenance
    (``data_sha256``); returns (columns, provenance). ``features`` is (n, 8) in
    :data:`FEATURE_COLUMNS` order; ``t_col_s`` is there for every format (before format 4:
    :func:`fixed_t_col_s`, module docstring).

    Anything that is not an intact data set (absent, truncated, garbage, wrong columns, hash
    mismatch) raises ``ValueError`` with one line naming the path.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".npz", ".csv"):
        raise ValueError(f"path: the suffix must be .npz or .csv, got {path.name!r}")
    try:
        arrays, provenance = _read_npz(path) if suffix == ".npz" else _read_csv(path)
        strategies = strategies_of(provenance)
        _check_columns(arrays, provenance_columns(provenance))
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
    if provenance.get("format_version") not in READABLE_FORMATS:
        raise ValueError(f"path: {path} has data-set format {provenance.get('format_version')!r}"
                         f", this code reads {', '.join(map(str, READABLE_FORMATS))}")
    if provenance.get("format_version") == 1 and strategies != DEFAULT_STRATEGIES:
        raise ValueError(f"path: {path} is format 1 but names strategies {list(strategies)}")
    with_t_col = carries_t_col(provenance)
    if data_hash(arrays, strategies, with_t_col=with_t_col) != provenance.get("data_sha256"):
        raise ValueError(f"path: {path} does not match its provenance (data_sha256)")
    arrays = dict(arrays)
    if not with_t_col:
        arrays[T_COL_COLUMN] = np.full(arrays["id"].shape[0], fixed_t_col_s(provenance))
    arrays["features"] = np.stack([arrays[c] for c in FEATURE_COLUMNS], axis=1)
    return arrays, provenance
