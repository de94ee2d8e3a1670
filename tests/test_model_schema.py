"""No unsafe model set flies: the model-set schema (trace_ocp.learn.schema) refuses, in one line
naming the directory and the field, a manifest without its margin, with a field of the wrong
type, a truncated or damaged file, a classifier that does not know the strategies; `train`
flies the acceptance panel (trace_ocp.decide.acceptance) before it writes, and writes nothing
when either fails."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from trace_ocp.cli import main
from trace_ocp.dataset import DATASET_COLUMNS, data_hash, load_dataset, write_dataset
from trace_ocp.learn import DecisionModels
from trace_ocp.learn.persist import SCDC_MODEL_DIR, save_models
from trace_ocp.learn.schema import check_manifest

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data" / "trace-doe-4271-seed0.npz"
MODELS = SCDC_MODEL_DIR
MODELS_AC = SCDC_MODEL_DIR.parent / "models-ac"
MODELS_BP = SCDC_MODEL_DIR.parent / "models-bp"
# A small SC/DC set of the committed format (its first train and test rows): `train --quick
# --folds 3` on it takes seconds.
N_TRAIN, N_TEST = 150, 50


def _copy(src: Path, tmp_path: Path, edit=None, name: str = "set") -> Path:
    out = tmp_path / name
    shutil.copytree(src, out)
    if edit is not None:
        manifest = json.loads((out / "manifest.json").read_text())
        edit(manifest)
        (out / "manifest.json").write_text(json.dumps(manifest))
    return out


def _rehash(directory: Path, name: str) -> None:
    """Make the manifest agree with a damaged file (a hostile edit, not a stray truncation)."""
    manifest = json.loads((directory / "manifest.json").read_text())
    manifest["files"][name] = hashlib.sha256((directory / name).read_bytes()).hexdigest()
    (directory / "manifest.json").write_text(json.dumps(manifest))


def _one_line_refusal(capsys, *needles: str) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, (needle, err)
    return err


# -- the committed sets are read as committed ---------------------------------------------

@pytest.mark.parametrize("directory", [MODELS, MODELS_AC, MODELS_BP], ids=lambda p: p.name)
def test_committed_sets_pass_the_schema(directory: Path) -> None:
    manifest = json.loads((directory / "manifest.json").read_text())
    strategies = check_manifest(manifest)
    models = DecisionModels.load(directory)
    assert models.strategies == strategies
    assert models.manifest["margin"]["quantile"] == manifest["margin"]["quantile"]


def test_the_bump_set_lacks_sc_because_its_data_never_labels_it(tmp_path: Path) -> None:
    """The committed SC/DC/BP classifier knows DC and BP only: its test confusion shows no SC
    label, so the schema accepts it; the same classifier where SC was a label is refused."""
    classes = DecisionModels.load(MODELS_BP).estimators["strategy"].classes_
    assert list(classes) == [1, 3]

    def labelled_sc(m: dict) -> None:
        m["outputs"]["strategy"]["test"]["confusion"][0] = [1, 0, 0]

    with pytest.raises(ValueError, match="SC was never seen in training"):
        DecisionModels.load(_copy(MODELS_BP, tmp_path, labelled_sc))
    with pytest.raises(ValueError, match="SC was never seen in training"):
        DecisionModels.load(_copy(MODELS_BP, tmp_path, _set([], "outputs", "strategy", "test"),
                                  name="no-test"))


# -- refusals at load ---------------------------------------------------------------------

def _pop(*keys: str):
    def edit(m: dict) -> None:
        for k in keys[:-1]:
            m = m[k]
        del m[keys[-1]]
    return edit


def _set(value, *keys: str):
    def edit(m: dict) -> None:
        for k in keys[:-1]:
            m = m[k]
        m[keys[-1]] = value
    return edit


@pytest.mark.parametrize(("edit", "field"), [
    (_pop("margin"), "margin"),
    (_pop("margin", "quantile"), "margin.quantile"),
    (_pop("margin", "sc_delta_v_mps"), "margin.sc_delta_v_mps"),
    (_set(0.0, "margin", "dc_phi_rad"), "margin.dc_phi_rad"),
    (_set("high", "margin", "quantile"), "margin.quantile"),
    (_set(1.5, "margin", "quantile"), "margin.quantile"),
    (_set("relative", "features"), "features"),
    (_set(["relative"], "features", "names"), "features.names"),
    (_set("15", "features", "v_max_mps"), "features.v_max_mps"),
    (_pop("outputs", "dc_phi_rad"), "outputs.dc_phi_rad"),
    (_set(3, "outputs", "strategy", "feature_set"), "outputs.strategy.feature_set"),
    (_pop("files", "residuals.npz"), "files"),
    (_set("0" * 63, "files", "models.npz"), "files"),
    (_set({"../models.npz": "0" * 64}, "files"), "files"),
    (_pop("files", "models.npz"), "files"),
    (_pop("models", "strategy"), "models.strategy"),
    (_set({}, "models"), "models.strategy"),
    (_set("forest", "models", "strategy", "kind"), "models.strategy.kind"),
    (_set("argmax", "models", "strategy", "rule"), "models.strategy.class_codes"),
    (_set([13, 32, 31, 1], "models", "strategy", "layer_sizes"),
     "models.strategy.arrays"),
    (_set(["relu", "relu", "identity"], "models", "dc_phi_rad", "activations"),
     "models.dc_phi_rad"),
    (_set(0.2, "models", "sc_t2_s", "constant"), "models.sc_t2_s"),
    (_set([12], "models", "dc_phi_rad", "arrays", "in_offset", "shape"),
     "models.dc_phi_rad.arrays"),
    (_set(1, "format_version"), "format_version"),
    (_set(5, "data_sha256"), "data_sha256"),
    (_set("many", "data", "n_rows"), "data.n_rows"),
    (_set(["SC"], "strategies"), "strategies"),
    (_pop("training"), "training"),
    (_set(True, "format_version"), "format_version"),
], ids=lambda x: x if isinstance(x, str) else "")
def test_a_damaged_manifest_is_refused_naming_the_field(tmp_path: Path, edit, field: str
                                                         ) -> None:
    directory = _copy(MODELS, tmp_path, edit)
    with pytest.raises(ValueError) as err:
        DecisionModels.load(directory)
    text = str(err.value)
    assert "\n" not in text and str(directory) in text and f"{field}:" in text, text


@pytest.mark.parametrize("command", ["decide", "evaluate", "codegen"])
def test_every_command_refuses_a_set_without_its_margin(tmp_path: Path, capsys,
                                                        command: str) -> None:
    directory = _copy(MODELS, tmp_path, _pop("margin"))
    if command == "codegen":
        from codegen.__main__ import main as codegen_main

        code = codegen_main(["--models", str(directory), "--out", str(tmp_path / "gen"),
                             "--check"])
    else:
        code = main([command, "--models", str(directory)])
    assert code == 2
    _one_line_refusal(capsys, str(directory), "margin")


def test_features_of_the_wrong_type_refused_by_decide(tmp_path: Path, capsys) -> None:
    directory = _copy(MODELS, tmp_path, _set(["r_e_m", "r_n_m"], "features"))
    assert main(["decide", "--models", str(directory)]) == 2
    _one_line_refusal(capsys, str(directory), "features: must be dict")


def test_a_truncated_arrays_file_is_refused_before_it_is_read(tmp_path: Path,
                                                             capsys) -> None:
    directory = _copy(MODELS, tmp_path)
    path = directory / "models.npz"
    path.write_bytes(path.read_bytes()[:1000])
    assert main(["decide", "--models", str(directory)]) == 2
    _one_line_refusal(capsys, str(path), "manifest hash")
    # With the manifest's hash made to agree, numpy's reading error is the one line.
    _rehash(directory, "models.npz")
    assert main(["decide", "--models", str(directory)]) == 2
    _one_line_refusal(capsys, str(path), "does not read")


def test_a_truncated_arrays_file_in_a_subprocess_gives_no_traceback(tmp_path: Path) -> None:
    directory = _copy(MODELS, tmp_path)
    path = directory / "models.npz"
    path.write_bytes(path.read_bytes()[:1000])
    _rehash(directory, "models.npz")
    run = subprocess.run([sys.executable, "-m", "trace_ocp", "decide", "--models",
                          str(directory)], cwd=ROOT, capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 2 and run.stdout == ""
    assert run.stderr.count("\n") == 1 and "Traceback" not in run.stderr
    assert str(path) in run.stderr and "does not read" in run.stderr


def test_damaged_residuals_are_refused(tmp_path: Path) -> None:
    directory = _copy(MODELS, tmp_path)
    path = directory / "residuals.npz"
    path.write_bytes(path.read_bytes()[:200])
    _rehash(directory, "residuals.npz")
    with pytest.raises(ValueError, match=r"residuals\.npz does not read") as err:
        DecisionModels.load(directory)
    assert "\n" not in str(err.value)


def test_a_listed_onnx_graph_is_checked(tmp_path: Path) -> None:
    """The graphs listed in the manifest (every committed set lists them) are hash-checked."""
    directory = _copy(MODELS, tmp_path)
    assert "strategy.onnx" in json.loads((directory / "manifest.json").read_text())["files"]
    DecisionModels.load(directory)
    path = directory / "strategy.onnx"
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match=r"strategy\.onnx is missing or does not match"):
        DecisionModels.load(directory)


# -- refusals at save ---------------------------------------------------------------------

def test_save_refuses_a_set_without_margin_and_writes_nothing(tmp_path: Path) -> None:
    models = DecisionModels.load(MODELS)
    manifest = {k: v for k, v in models.manifest.items() if k != "margin"}
    out = tmp_path / "new" / "set"
    with pytest.raises(ValueError, match=r"not written: margin: missing") as err:
        save_models(out, models.estimators, models.residuals, manifest)
    assert str(out) in str(err.value)
    assert not (tmp_path / "new").exists()


def test_save_refuses_a_one_class_classifier(tmp_path: Path) -> None:
    from sklearn.dummy import DummyClassifier

    models = DecisionModels.load(MODELS)
    x = np.zeros((4, 13))
    estimators = {**models.estimators,
                  "strategy": DummyClassifier().fit(x, np.zeros(4, dtype=np.int64))}
    # A one-class classifier has no decision rule: the export to arrays refuses it.
    with pytest.raises(ValueError, match=r"one not written: .*DummyClassifier: the strategy "
                                         r"classifier must have 2 or more distinct classes"):
        save_models(tmp_path / "one", estimators, models.residuals, models.manifest)
    assert not (tmp_path / "one").exists()


# -- the acceptance panel -----------------------------------------------------------------

@pytest.fixture(scope="module")
def committed_columns() -> dict[str, np.ndarray]:
    return load_dataset(DATA)[0]


def test_the_committed_set_passes_the_panel(committed_columns) -> None:
    from trace_ocp.decide.acceptance import PANEL_SIZE, check_acceptance

    record = check_acceptance(DecisionModels.load(MODELS), committed_columns)
    assert record["n"] == PANEL_SIZE and len(set(record["ids"])) == PANEL_SIZE
    assert record["min_separation_m"] >= record["d_col_m"] == 1.5
    test_ids = set(committed_columns["id"][committed_columns["split"] == "test"].tolist())
    assert set(record["ids"]) <= test_ids


def test_the_panel_rejects_a_set_that_flies_too_close(committed_columns,
                                                      tmp_path: Path) -> None:
    """Attribute models that predict no maneuver (δV = φ = 0, no margin): schema-valid, and
    the panel's straight flights collide."""
    from trace_ocp.decide.acceptance import acceptance_hook
    from trace_ocp.learn.zoo import ConstantRegressor

    models = DecisionModels.load(MODELS)
    x = np.zeros((3, 13))
    zero = {name: ConstantRegressor().fit(x, np.zeros(3))
            for name in ("sc_delta_v_mps", "dc_phi_rad")}
    unsafe = DecisionModels({**models.estimators, **zero}, models.feature_sets,
                            models.residuals, models.manifest, None)
    unsafe.validate()
    with pytest.raises(ValueError, match=r"acceptance panel: \d+ of 24 test encounters fly "
                                         r"closer than d_col = 1.5 m") as err:
        acceptance_hook(tmp_path / "unsafe")(unsafe, committed_columns)
    assert str(tmp_path / "unsafe") in str(err.value) and "\n" not in str(err.value)


# -- train: schema and panel before anything is written -----------------------------------

@pytest.fixture(scope="module")
def small_arrays() -> tuple[dict[str, np.ndarray], dict]:
    cols, prov = load_dataset(DATA)
    rows = np.concatenate([np.flatnonzero(cols["split"] == "train")[:N_TRAIN],
                           np.flatnonzero(cols["split"] == "test")[:N_TEST]])
    return {c: cols[c][rows] for c in DATASET_COLUMNS}, prov


def _write(arrays: dict[str, np.ndarray], prov: dict, path: Path) -> Path:
    n = int(arrays["id"].size)
    write_dataset(arrays, {**prov, "n_rows": n, "data_sha256": data_hash(arrays)}, path)
    return path


def test_train_refuses_a_one_class_data_set_and_writes_nothing(small_arrays, tmp_path: Path,
                                                               capsys) -> None:
    """SC and DC labelled, every label SC (SC is flown where only DC keeps d_safe): the set
    would always pick SC. Refused in one line naming the directory, nothing written."""
    arrays, prov = small_arrays
    one = dict(arrays, label=np.full(arrays["id"].size, "SC"),
               label_code=np.zeros(arrays["id"].size, dtype=np.int64))
    data = _write(one, prov, tmp_path / "one-class.npz")
    out = tmp_path / "models" / "one"
    assert main(["train", "--data", str(data), "--out", str(out), "--quick", "--folds", "3",
                 "--no-progress"]) == 2
    _one_line_refusal(capsys, str(out), "not written", "outputs.strategy")
    assert not (tmp_path / "models").exists()


def test_train_writes_a_set_that_passes_the_panel(small_arrays, tmp_path: Path,
                                                  capsys) -> None:
    arrays, prov = small_arrays
    data = _write(arrays, prov, tmp_path / "small.npz")
    out = tmp_path / "m"
    assert main(["train", "--data", str(data), "--out", str(out), "--quick", "--folds", "3",
                 "--no-progress"]) == 0
    capsys.readouterr()
    manifest = json.loads((out / "manifest.json").read_text())
    record = manifest["acceptance"]
    assert 16 <= record["n"] <= 32 and record["min_separation_m"] >= 1.5
    models = DecisionModels.load(out)
    # The arrays and the ONNX graphs are written and hashed; no pickle.
    assert {"models.npz", *(f"{o}.onnx" for o in models.outputs)} <= set(manifest["files"])
    assert not list(out.glob("*.pkl"))
    assert main(["decide", "--models", str(out)]) == 0
