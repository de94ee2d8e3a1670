"""The data-set format (trace_ocp.dataset): committed file, round trips, refusal of bad files."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from trace_ocp import dataset
from trace_ocp.dataset import (
    DATASET_COLUMNS,
    FEATURE_COLUMNS,
    data_hash,
    load_dataset,
    write_dataset,
)

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "data" / "trace-doe-4271-seed0.npz"
# data_sha256 of the committed data set when it was exported by campaign/store.py, before the
# format moved to trace_ocp/dataset.py: the move must not change a byte of the hashed content.
COMMITTED_SHA256 = "4144ef6a3ab9a33525e3804f30e5969c9c7e42de81f39cdae6731aa622e3b74d"


@pytest.fixture(scope="module")
def committed() -> tuple[dict, dict]:
    return load_dataset(COMMITTED)


def _small(committed: tuple[dict, dict], n: int = 12) -> tuple[dict, dict]:
    cols, prov = committed
    arrays = {c: cols[c][:n] for c in DATASET_COLUMNS}
    prov = {**prov, "n_rows": n, "data_sha256": data_hash(arrays)}
    return arrays, prov


def test_committed_dataset_loads_with_its_recorded_hash(committed) -> None:
    cols, prov = committed
    assert prov["data_sha256"] == COMMITTED_SHA256
    assert cols["features"].shape == (4271, 8)
    assert np.array_equal(cols["features"][:, 0], cols[FEATURE_COLUMNS[0]])
    assert int(np.sum(cols["split"] == "test")) == 425
    # Independent recomputation of the hash from the raw npz arrays (no trace_ocp code).
    with np.load(COMMITTED) as raw:
        digest = hashlib.sha256()
        for name in DATASET_COLUMNS:
            a = raw[name]
            body = ("\0".join(map(str, a)).encode() if a.dtype.kind == "U"
                    else a.astype("<i8" if a.dtype.kind in "bi" else "<f8").tobytes())
            digest.update(name.encode() + b"\0" + body + b"\0")
    assert digest.hexdigest() == COMMITTED_SHA256


def test_store_uses_the_dataset_module() -> None:
    from trace_ocp.campaign import store

    assert store.load_dataset is dataset.load_dataset
    assert store.DATASET_COLUMNS is dataset.DATASET_COLUMNS
    assert store.FEATURE_COLUMNS is dataset.FEATURE_COLUMNS


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_round_trip_is_exact(committed, tmp_path: Path, suffix: str) -> None:
    arrays, prov = _small(committed)
    out = tmp_path / f"d{suffix}"
    write_dataset(arrays, prov, out)
    cols, prov2 = load_dataset(out)
    assert prov2["data_sha256"] == prov["data_sha256"]
    for c in DATASET_COLUMNS:
        assert np.array_equal(cols[c], arrays[c]), c
        assert cols[c].dtype.kind == arrays[c].dtype.kind, c


def _one_line_error(path: Path) -> str:
    with pytest.raises(ValueError) as err:
        load_dataset(path)
    text = str(err.value)
    assert "\n" not in text
    assert str(path) in text
    return text


def test_truncated_and_garbage_files_are_refused(committed, tmp_path: Path) -> None:
    arrays, prov = _small(committed)
    good = tmp_path / "good.npz"
    write_dataset(arrays, prov, good)
    blob = good.read_bytes()
    for k, cut in enumerate((10, len(blob) // 2, len(blob) - 5)):
        bad = tmp_path / f"cut{k}.npz"
        bad.write_bytes(blob[:cut])
        assert "not a trace-ocp data set" in _one_line_error(bad)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"\x00garbage" * 50)
    _one_line_error(junk)
    _one_line_error(tmp_path / "absent.npz")
    with pytest.raises(ValueError, match="suffix"):
        load_dataset(tmp_path / "d.txt")


def test_tampered_and_malformed_contents_are_refused(committed, tmp_path: Path) -> None:
    arrays, prov = _small(committed)
    tampered = dict(arrays, dc_phi_deg=arrays["dc_phi_deg"] + 1e-12)
    write_dataset(tampered, prov, tmp_path / "t.npz")
    assert "data_sha256" in _one_line_error(tmp_path / "t.npz")
    write_dataset(arrays, {**prov, "kind": "other"}, tmp_path / "k.npz")
    _one_line_error(tmp_path / "k.npz")
    csv = tmp_path / "d.csv"
    write_dataset(arrays, prov, csv)
    lines = csv.read_text().splitlines()
    csv.write_text("\n".join([*lines[:3], lines[3] + ",1.0", *lines[4:]]) + "\n")
    assert "cells" in _one_line_error(csv)
    csv.write_text("\n".join(lines[:5]) + "\n")  # fewer rows than the hash covers
    _one_line_error(csv)
    Path(f"{csv}.json").write_text("{not json")
    _one_line_error(csv)
    short = {**arrays, "id": arrays["id"][:-1]}
    np.savez(tmp_path / "s.npz", **short, provenance=np.array([json.dumps(prov)]))
    assert "shape" in _one_line_error(tmp_path / "s.npz")


def test_write_refuses_bad_suffix(committed, tmp_path: Path) -> None:
    arrays, prov = _small(committed)
    with pytest.raises(ValueError, match="--out"):
        write_dataset(arrays, prov, tmp_path / "d.parquet")


# -- format 2: the strategies a campaign labelled (AC as a third) ---------------------------------

def test_sc_dc_columns_are_format_1s() -> None:
    """An SC/DC data set of format 2 has exactly the columns (and hash) of format 1, so the
    committed format-1 file stays readable and its hash unchanged."""
    assert dataset.dataset_columns(("SC", "DC")) == DATASET_COLUMNS
    assert dataset.dataset_columns(("DC", "SC")) == DATASET_COLUMNS
    three = dataset.dataset_columns(("SC", "DC", "AC"))
    assert three[:len(FEATURE_COLUMNS) + 4] == DATASET_COLUMNS[:len(FEATURE_COLUMNS) + 4]
    for name in ("ac_t2_s", "ac_psi_deg", "ac_feasible", "ac_energy_increase_pct",
                 "ac_min_separation_m"):
        assert name in three and name not in DATASET_COLUMNS
    assert dataset.LABEL_CODES == {"SC": 0, "DC": 1, "AC": 2, "BP": 3}
    bump = dataset.dataset_columns(("SC", "DC", "BP"))
    assert bump[:len(FEATURE_COLUMNS) + 8] == DATASET_COLUMNS[:len(FEATURE_COLUMNS) + 8]
    assert [c for c in bump if c.startswith("bp_")] == [
        "bp_t_peak_s", "bp_t_end_s", "bp_lateral_m", "bp_split", "bp_feasible",
        "bp_energy_increase_pct", "bp_min_separation_m"]


def _with_ac(committed: tuple[dict, dict], n: int = 12) -> tuple[dict, dict]:
    """A three-strategy data set from the committed rows: AC's columns made up (a format test)."""
    cols, prov = committed
    rng = np.random.default_rng(3)
    arrays = {c: cols[c][:n] for c in DATASET_COLUMNS}
    arrays |= {"ac_t2_s": np.full(n, 0.1), "ac_psi_deg": rng.uniform(1, 10, n),
               "ac_feasible": rng.uniform(size=n) < 0.9,
               "ac_energy_increase_pct": rng.uniform(0.01, 0.05, n),
               "ac_min_separation_m": rng.uniform(3.0, 3.1, n)}
    arrays["label"] = np.where(arrays["ac_feasible"], "AC", arrays["label"])
    arrays["label_code"] = np.array([dataset.LABEL_CODES[s] for s in arrays["label"]])
    strategies = ["SC", "DC", "AC"]
    prov = {**prov, "format_version": 2, "strategies": strategies, "n_rows": n,
            "data_sha256": data_hash(arrays, strategies)}
    return arrays, prov


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_three_strategy_round_trip_is_exact(committed, tmp_path: Path, suffix: str) -> None:
    arrays, prov = _with_ac(committed)
    out = tmp_path / f"ac{suffix}"
    write_dataset(arrays, prov, out)
    cols, prov2 = load_dataset(out)
    assert dataset.strategies_of(prov2) == ("SC", "DC", "AC")
    for c in dataset.dataset_columns(("SC", "DC", "AC")):
        assert np.array_equal(cols[c], arrays[c]), c
        assert cols[c].dtype.kind == arrays[c].dtype.kind, c
    # Its hash covers the AC columns: one changed value is caught.
    tampered = {**arrays, "ac_psi_deg": arrays["ac_psi_deg"] + np.eye(1, 12)[0]}
    write_dataset(tampered, prov, tmp_path / f"t{suffix}")
    with pytest.raises(ValueError, match="does not match its provenance"):
        load_dataset(tmp_path / f"t{suffix}")


def test_bad_strategies_in_provenance_are_refused(committed, tmp_path: Path) -> None:
    arrays, prov = _with_ac(committed)
    out = tmp_path / "ac.npz"
    write_dataset(arrays, prov, out)
    # Format 1 never held AC; a format-1 provenance that claims it is refused.
    with np.load(out) as data:
        members = {k: data[k] for k in data.files}
    for bad in ({**prov, "format_version": 1}, {**prov, "strategies": ["SC", "XX"]},
                {**prov, "strategies": "SC"}):
        members["provenance"] = np.array([json.dumps(bad)])
        np.savez(tmp_path / "bad.npz", **members)
        text = _one_line_error(tmp_path / "bad.npz")
        assert "strateg" in text or "format 1" in text
    with pytest.raises(ValueError, match="strategies"):
        dataset.dataset_columns(("SC", "SC"))


# -- format 4: the first-sight t_col of each row ---------------------------------------------------

def test_data_sets_before_format_4_get_their_fixed_t_col(committed) -> None:
    """The committed files of the fixed-t_col DoE have no t_col_s column: it reads as their
    config's t_col_doe_s, and their hash (test_committed_dataset_loads_with_its_recorded_hash)
    is unchanged. The first-sight set (*-tcol.npz) carries each row's t_col in its range."""
    for path in sorted((ROOT / "data").glob("*.npz")):
        cols, prov = (committed if path == COMMITTED else load_dataset(path))
        if path.stem.endswith("-tcol"):
            assert dataset.carries_t_col(prov)
            lo, hi = prov["campaign"]["t_col_range_s"]
            assert (lo, hi) == (2.5, 10.0)
            assert lo <= cols["t_col_s"].min() < cols["t_col_s"].max() <= hi
            continue
        assert not dataset.carries_t_col(prov) and "t_col_s" not in prov.get("columns", [])
        np.testing.assert_array_equal(cols["t_col_s"], np.full(cols["id"].size, 5.0))
    assert dataset.fixed_t_col_s({"config": {"t_col_doe_s": 4.0}}) == 4.0
    assert dataset.fixed_t_col_s({}) == 5.0


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_format_4_round_trip_carries_t_col(committed, tmp_path: Path, suffix: str) -> None:
    cols, prov = committed
    n = 12
    columns = dataset.dataset_columns(("SC", "DC"), with_t_col=True)
    assert columns == (*DATASET_COLUMNS, "t_col_s")
    arrays = {c: cols[c][:n] for c in DATASET_COLUMNS} | {"t_col_s": np.linspace(2.5, 10, n)}
    prov = {**prov, "format_version": dataset.DATASET_FORMAT_VERSION, "n_rows": n,
            "columns": list(columns), "data_sha256": data_hash(arrays, with_t_col=True)}
    assert prov["data_sha256"] != data_hash(arrays)  # the column is hashed
    out = tmp_path / f"d{suffix}"
    write_dataset(arrays, prov, out)
    back, _ = load_dataset(out)
    np.testing.assert_array_equal(back["t_col_s"], arrays["t_col_s"])
    write_dataset({**arrays, "t_col_s": arrays["t_col_s"] + 1e-9}, prov, tmp_path / f"t{suffix}")
    with pytest.raises(ValueError, match="does not match its provenance"):
        load_dataset(tmp_path / f"t{suffix}")
