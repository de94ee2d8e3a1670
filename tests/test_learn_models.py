"""Decision models: selection rule, costs, the contract's shapes and bounds, safety margin,
persistence (bit-identical round trip, refusals), the `train` CLI and its reproducibility."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import sklearn

from trace_ocp.cli import main
from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.dataset import DATASET_COLUMNS, data_hash, load_dataset, write_dataset
from trace_ocp.learn import DecisionModels
from trace_ocp.learn.features import dataset_pairs, pair_features
from trace_ocp.learn.persist import SCDC_MODEL_DIR
from trace_ocp.learn.selection import CvResult, cross_validate, select, strategy_costs
from trace_ocp.learn.zoo import BUDGET, OUTPUTS, Candidate, regressor_candidates
from trace_ocp.maneuvers.waypoints import Strategy, attribute_bounds, t2_bounds

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data" / "trace-doe-4271-seed0.npz"
N_TRAIN, N_TEST = 240, 60


@pytest.fixture(scope="module")
def small_data(tmp_path_factory) -> Path:
    """A small data set of the committed format: the first train and test rows."""
    cols, prov = load_dataset(DATA)
    rows = np.concatenate([np.flatnonzero(cols["split"] == "train")[:N_TRAIN],
                           np.flatnonzero(cols["split"] == "test")[:N_TEST]])
    arrays = {c: cols[c][rows] for c in DATASET_COLUMNS}
    path = tmp_path_factory.mktemp("data") / "small.npz"
    write_dataset(arrays, {**prov, "n_rows": rows.size, "data_sha256": data_hash(arrays)}, path)
    return path


@pytest.fixture(scope="module")
def trained(small_data: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("models") / "m"
    assert main(["train", "--data", str(small_data), "--out", str(out), "--quick",
                 "--folds", "3", "--seed", "1"]) == 0
    return out


@pytest.fixture(scope="module")
def pairs(small_data: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cols, _ = load_dataset(small_data)
    p, v = dataset_pairs(cols)
    return p, v, np.full(p.shape[0], 5.0)


# -- selection and costs -------------------------------------------------------------------

def _fake(name: str, score: list[float], n_params: int, output: str = "dc_phi_rad"
          ) -> CvResult:
    cand = Candidate(output, name, "mlp", "relative", lambda s, f: None)
    return CvResult(cand, np.array(score), np.zeros(1), n_params, 10, 0.0)


def test_selection_one_standard_error_rule_and_budget() -> None:
    big = _fake("big", [99.0, 99.2, 99.4], 5000)
    small = _fake("small", [99.0, 99.1, 99.2], 100)    # within one SE of big (0.115)
    worse = _fake("worse", [97.0, 97.1, 97.2], 10)      # far below: not chosen
    over = _fake("over", [99.9, 99.9, 99.9], BUDGET["dc_phi_rad"][0] + 1)  # over budget
    assert select([big, small, worse, over]).candidate.name == "small"
    assert select([big, worse, over]).candidate.name == "big"
    with pytest.raises(ValueError, match="budget"):
        select([over])


def test_known_linear_function_is_learned_and_preferred_to_a_constant() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 9))
    y = 0.2 + x @ np.linspace(-0.01, 0.01, 9)  # radians, range 30° in the accuracy
    cands = {c.name: c for c in regressor_candidates("dc_phi_rad", ("relative",), quick=True)}
    ridge = cross_validate(cands["ridge"], x, y, folds=3, seed=0)
    const = cross_validate(cands["constant"], x, y, folds=3, seed=0)
    assert ridge.score > 99.99
    assert const.score < 99.0
    assert select([ridge, const]).candidate.name == "ridge"
    np.testing.assert_allclose(ridge.oof, y, atol=2e-4)


def test_strategy_costs_by_hand() -> None:
    cols = {"label_code": np.array([1, 1, 0, 0, 1]),
            "sc_feasible": np.array([True, False, True, True, False]),
            "dc_feasible": np.array([True, True, False, True, False]),
            "sc_energy_increase_pct": np.array([0.3, 9.0, 0.1, 0.2, 5.0]),
            "dc_energy_increase_pct": np.array([0.1, 0.4, 7.0, 0.5, 6.0])}
    c = strategy_costs(np.array([0, 0, 0, 1, 1]), cols)
    # Row 0: cheap error (regret 0.2 pp); row 1: unsafe (SC infeasible, DC feasible); row 3:
    # cheap (0.3 pp); row 4: right class although infeasible (neither strategy is feasible).
    assert c["accuracy_pct"] == pytest.approx(40.0)
    assert c["unsafe"] == 1 and c["infeasible_picks"] == 2
    assert c["score_pct"] == pytest.approx(100 * (1 - (2 + 5) / 5))
    assert c["regret_max_pp"] == pytest.approx(0.3)


# -- the contract --------------------------------------------------------------------------

def test_predict_shapes_codes_and_bounds(trained: Path, pairs) -> None:
    p, v, t_col = pairs
    t_col = np.linspace(2.0, 6.0, p.shape[0])
    models = DecisionModels.load(trained)
    pred = models.predict(p, v, t_col)
    n = p.shape[0]
    for field in ("strategy", "t2_s", "attribute", "p_dc"):
        assert getattr(pred, field).shape == (n,)
    assert set(np.unique(pred.strategy)) <= {0, 1}
    assert pred.strategy.dtype == np.int64
    for i in range(n):
        lo, hi = t2_bounds(float(t_col[i]))
        assert lo <= pred.t2_s[i] <= hi
        strategy = Strategy.SC if pred.strategy[i] == 0 else Strategy.DC
        a_lo, a_hi = attribute_bounds(strategy, v[i])
        assert a_lo <= pred.attribute[i] <= a_hi
    assert pred.strategy_names()[0] in ("SC", "DC")
    one = models.predict(p[0], v[0], t_col[0])
    assert len(one) == 1 and one.strategy[0] == pred.strategy[0]
    with pytest.raises(ValueError, match="designation order"):
        models.predict(p[:, ::-1], v[:, ::-1], t_col)
    with pytest.raises(ValueError, match=r"t_col_s\[0\]"):
        models.predict(p[:2], v[:2], [0.01, 5.0])


def test_margin_raises_attributes_monotonically(trained: Path, pairs) -> None:
    p, v, t_col = pairs
    base = DecisionModels.load(trained, margin_quantile=None)
    assert base.margins == {"sc_delta_v_mps": 0.0, "dc_phi_rad": 0.0}
    prev = base.predict(p, v, t_col)
    for q in (0.5, 0.8, 0.95):
        m = base.with_margin(q)
        r = np.asarray(base.residuals["dc_phi_rad"])
        assert m.margins["dc_phi_rad"] == max(float(np.quantile(r, q)), 0.0)
        cur = m.predict(p, v, t_col)
        assert np.all(cur.sc_delta_v_mps >= prev.sc_delta_v_mps)
        assert np.all(cur.dc_phi_rad >= prev.dc_phi_rad)
        assert np.array_equal(cur.strategy, prev.strategy)
        prev = cur
    with pytest.raises(ValueError, match="margin_quantile"):
        base.with_margin(1.5)


# -- persistence ---------------------------------------------------------------------------

def test_round_trip_is_bit_identical(trained: Path, pairs, tmp_path: Path) -> None:
    p, v, t_col = pairs
    a = DecisionModels.load(trained)
    a.save(tmp_path / "copy", onnx=True)
    b = DecisionModels.load(tmp_path / "copy")
    # Arrays in, the same arrays out: every file (the manifest too) byte for byte.
    assert sorted(f.name for f in (tmp_path / "copy").iterdir()) == \
        sorted(f.name for f in trained.iterdir())
    for f in trained.iterdir():
        assert (tmp_path / "copy" / f.name).read_bytes() == f.read_bytes(), f.name
    assert b.manifest == a.manifest
    pa, pb = a.predict(p, v, t_col), b.predict(p, v, t_col)
    for field in ("strategy", "t2_s", "attribute", "p_dc"):
        assert np.array_equal(getattr(pa, field), getattr(pb, field))


def test_a_failed_save_leaves_the_directory_as_it_was(trained: Path, tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """A disk that fills up while the models are written leaves the previous model directory
    intact (every file whole or none), with one ValueError naming --out."""
    import trace_ocp.files

    out = tmp_path / "models"
    DecisionModels.load(trained).save(out)
    before = {f.name: f.read_bytes() for f in out.iterdir()}
    calls = {"n": 0}
    real_fsync = trace_ocp.files.os.fsync

    def fsync(fd: int) -> None:
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError(28, "No space left on device")
        real_fsync(fd)

    monkeypatch.setattr(trace_ocp.files.os, "fsync", fsync)
    with pytest.raises(ValueError, match=r"--out: cannot write .*No space left on device"):
        DecisionModels.load(trained).save(out)
    assert calls["n"] == 3
    assert {f.name: f.read_bytes() for f in out.iterdir()} == before


def _edited(trained: Path, tmp_path: Path, edit) -> Path:
    out = tmp_path / "edited"
    shutil.copytree(trained, out)
    manifest = json.loads((out / "manifest.json").read_text())
    edit(manifest)
    (out / "manifest.json").write_text(json.dumps(manifest))
    return out


@pytest.mark.parametrize(("edit", "message"), [
    (lambda m: m.update(format_version=99), "model format 99"),
    (lambda m: m.update(kind="something else"), "not a trace-ocp model directory"),
    (lambda m: m["features"].update(version=0), "feature definition"),
    (lambda m: m["features"]["names"].update(relative=["x"]), "feature set 'relative'"),
    (lambda m: m.update(format_version=1), "python -m trace_ocp.learn.convert"),
    (lambda m: m["files"].update({"models.npz": "0" * 64}), "manifest hash"),
    (lambda m: m["files"].update({"strategy.pkl": "0" * 64}), "'strategy.pkl' is not a model "
                                                              "file name"),
])
def test_mismatched_manifest_is_refused_in_one_line(trained: Path, tmp_path: Path, edit,
                                                    message: str) -> None:
    with pytest.raises(ValueError, match=message) as err:
        DecisionModels.load(_edited(trained, tmp_path, edit))
    assert "\n" not in str(err.value)


def test_other_refusals(trained: Path, tmp_path: Path) -> None:
    manifest = json.loads((trained / "manifest.json").read_text())
    assert manifest["sklearn_version"] == sklearn.__version__
    DecisionModels.load(trained, data_sha256=manifest["data_sha256"])
    with pytest.raises(ValueError, match="trained on data set"):
        DecisionModels.load(trained, data_sha256="f" * 64)
    with pytest.raises(ValueError, match="no readable manifest"):
        DecisionModels.load(tmp_path / "absent")
    broken = tmp_path / "broken"
    shutil.copytree(trained, broken)
    (broken / "models.npz").write_bytes(b"\x80\x05garbage")
    with pytest.raises(ValueError, match="manifest hash"):
        DecisionModels.load(broken)
    # Another scikit-learn version is provenance only: the arrays load the same.
    _edited(trained, tmp_path, lambda m: m.update(sklearn_version="1.2.0"))
    DecisionModels.load(tmp_path / "edited")


# -- training ------------------------------------------------------------------------------

def test_train_is_reproducible(trained: Path, small_data: Path, tmp_path: Path,
                               capsys) -> None:
    out = tmp_path / "again"
    assert main(["train", "--data", str(small_data), "--out", str(out), "--quick",
                 "--folds", "3", "--seed", "1"]) == 0
    printed = capsys.readouterr().out
    assert "strategy" in printed and "selected (test split)" in printed
    names = ["models.npz", "residuals.npz", "manifest.json", *(f"{o}.onnx" for o in OUTPUTS)]
    assert sorted(f.name for f in out.iterdir()) == sorted(names)  # no pickle
    for name in names:
        assert (out / name).read_bytes() == (trained / name).read_bytes(), name


def test_train_manifest_records_the_data_and_the_selection(trained: Path, small_data: Path
                                                           ) -> None:
    manifest = json.loads((trained / "manifest.json").read_text())
    _, prov = load_dataset(small_data)
    assert manifest["data_sha256"] == prov["data_sha256"]
    assert manifest["data"]["n_train"] == N_TRAIN and manifest["data"]["n_test"] == N_TEST
    for name in OUTPUTS:
        out = manifest["outputs"][name]
        assert out["model"]["n_params"] <= BUDGET[name][0]
        assert out["feature_set"] in manifest["features"]["names"]
    clf = manifest["outputs"]["strategy"]["test"]
    assert sum(map(sum, clf["confusion"])) == N_TEST


def test_train_cli_refuses_bad_input(small_data: Path, tmp_path: Path, capsys) -> None:
    assert main(["train", "--data", str(tmp_path / "none.npz"), "--out", str(tmp_path)]) == 2
    assert main(["train", "--data", str(small_data), "--out", str(tmp_path),
                 "--margin-quantile", "2"]) == 2
    assert main(["train", "--data", str(small_data), "--out", str(tmp_path), "--folds", "1"]
                ) == 2
    err = capsys.readouterr().err
    assert err.count("error:") == 3 and "--margin-quantile" in err and "--folds" in err


def test_train_refuses_a_one_strategy_data_set(small_data: Path, tmp_path: Path,
                                               capsys) -> None:
    """A decision needs two strategies or more: a data set that labels SC only is refused in
    one line, nothing written. (A three-strategy data set trains: tests/test_learn_three.py;
    this test refused SC/DC/AC before issue #12's learning part.)"""
    from trace_ocp.dataset import dataset_columns

    cols, prov = load_dataset(small_data)
    strategies = ["SC"]
    arrays = {c: cols[c] for c in dataset_columns(strategies)}
    arrays["label"] = np.full(cols["id"].size, "SC")
    arrays["label_code"] = np.zeros(cols["id"].size, dtype=np.int64)
    path = tmp_path / "sc.npz"
    write_dataset(arrays, {**prov, "format_version": 2, "strategies": strategies,
                           "data_sha256": data_hash(arrays, strategies)}, path)
    assert main(["train", "--data", str(path), "--out", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert "--data" in err and "strategies" in err and err.count("\n") == 1
    assert not (tmp_path / "m").exists()


def test_train_on_the_first_sight_feature_set(small_data: Path, tmp_path: Path) -> None:
    """`train --features relative_tcol` end to end on a data set whose t_col varies (the
    small set's rows with made-up first sights: a pipeline test), and the C generator takes
    the set (its feature map in C reads the decision's pivot t3; parity in
    tests/test_onboard_bump.py)."""
    from codegen.generate import DecisionSpec
    from trace_ocp.dataset import DATASET_FORMAT_VERSION, dataset_columns

    cols, prov = load_dataset(small_data)
    columns = dataset_columns(("SC", "DC"), with_t_col=True)
    t_col = np.random.default_rng(2).uniform(2.5, 10.0, cols["id"].size)
    arrays = {c: cols[c] for c in DATASET_COLUMNS} | {"t_col_s": t_col}
    path = tmp_path / "tcol.npz"
    write_dataset(arrays, {**prov, "format_version": DATASET_FORMAT_VERSION,
                           "columns": list(columns),
                           "data_sha256": data_hash(arrays, with_t_col=True)}, path)
    out = tmp_path / "m"
    assert main(["train", "--data", str(path), "--out", str(out), "--quick", "--folds", "3",
                 "--features", "relative_tcol", "--no-progress"]) == 0
    models = DecisionModels.load(out)
    assert set(models.feature_sets.values()) == {"relative_tcol"}
    p, v = dataset_pairs(cols)
    feats = models.features(p, v, t_col)["relative_tcol"]
    assert np.array_equal(feats[:, -1], t_col)
    late = models.with_config(DEFAULT_CONFIG.for_t_col(10.0))  # a horizon for 10 s sights
    pred = late.predict(p[:8], v[:8], t_col[:8])
    for i in range(8):
        lo, hi = t2_bounds(t_col[i], late.config)
        assert lo - 1e-12 <= pred.t2_s[i] <= hi + 1e-12
    with pytest.raises(ValueError, match="t_col_s"):
        models.predict(p[:2], v[:2], None)
    spec = DecisionSpec.from_models(models, "test")
    assert set(spec.feature_sets.values()) == {"relative_tcol"}


def test_train_cli_refuses_unknown_feature_sets(small_data: Path, tmp_path: Path,
                                               capsys) -> None:
    for bad in (["polar"], ["relative", "relative"]):
        assert main(["train", "--data", str(small_data), "--out", str(tmp_path / "m"),
                     "--features", *bad]) == 2
    err = capsys.readouterr().err
    assert err.count("error: --features:") == 2 and err.count("\n") == 2
    assert not (tmp_path / "m").exists()


def test_committed_models_meet_the_targets_on_the_test_split() -> None:
    """The committed default models against the data set they were trained on."""
    models = DecisionModels.load(SCDC_MODEL_DIR)
    data = ROOT / "data" / models.manifest["data"].get("file", "")
    if not data.is_file():
        pytest.skip(f"training data set {data.name} not in data/")
    cols, prov = load_dataset(data)
    assert prov["data_sha256"] == models.manifest["data_sha256"]
    te = cols["split"] == "test"
    p, v = dataset_pairs(cols)
    raw = models.raw_outputs({k: pair_features(p[te], v[te], k) for k in ("paper", "relative")})
    acc = 100 * np.mean(raw["strategy"] == cols["label_code"][te])
    assert acc >= 95.0
    phi_rows = cols["dc_feasible"][te]
    err = np.abs(raw["dc_phi_rad"][phi_rows] - np.deg2rad(cols["dc_phi_deg"][te][phi_rows]))
    assert 100 - 100 * err.mean() / np.deg2rad(30.0) >= 98.0
    dv_rows = cols["sc_feasible"][te]
    err = np.abs(raw["sc_delta_v_mps"][dv_rows] - cols["sc_delta_v_mps"][te][dv_rows])
    assert 100 - 100 * err.mean() / 5.0 >= 98.0
