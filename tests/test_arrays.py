"""The array format of the model sets (trace_ocp.learn.arrays): no pickle is committed or loaded;
the numpy evaluator gives scikit-learn's predictions (the committed sets against the pickles they
were converted from, every candidate family of the zoo and every family of the export fitted
here); the committed ONNX graphs are rebuilt from the arrays byte for byte and agree with the
evaluator under onnxruntime; the header/array checks refuse in one line; the conversion command.

Tolerances (measured on this machine: every comparison below was equal bit for bit, the same
operations in the same order; the bounds leave room for another BLAS or CPU): regressions within
RTOL relative to the output's largest magnitude over the rows, class probabilities within RTOL
absolute, class choices identical; onnxruntime (its own kernels: tanh, exp, summation order)
within ONNX_TOL of the output's largest magnitude, a kernel model within KERNEL_ONNX_TOL of the
sum of its dual weights' magnitudes.
"""

from __future__ import annotations

import json
import pickle
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import sklearn
from sklearn.dummy import DummyClassifier, DummyRegressor
from sklearn.ensemble import (
    BaggingClassifier,
    BaggingRegressor,
    ExtraTreesClassifier,
    ExtraTreesRegressor,
    GradientBoostingRegressor,
    RandomForestClassifier,
    RandomForestRegressor,
)
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Matern, WhiteKernel
from sklearn.linear_model import LinearRegression, LogisticRegression, Ridge
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.tree import DecisionTreeClassifier, DecisionTreeRegressor

from trace_ocp.dataset import load_dataset
from trace_ocp.learn import DecisionModels
from trace_ocp.learn.arrays import ARRAYS_FILE, ArrayModel, pack, unpack
from trace_ocp.learn.convert import main as convert_main
from trace_ocp.learn.features import FEATURE_NAMES, dataset_pairs, pair_features
from trace_ocp.learn.ir import from_estimator
from trace_ocp.learn.persist import DEFAULT_MODEL_DIR
from trace_ocp.learn.zoo import classifier_candidates, regressor_candidates

ROOT = Path(__file__).resolve().parents[1]
LEARN = DEFAULT_MODEL_DIR.parent
COMMITTED = sorted(p for p in LEARN.glob("models*") if (p / "manifest.json").is_file())
# The SC/DC set by name (not DEFAULT_MODEL_DIR, which may point at another set).
SC_DC = LEARN / "models"
RTOL = 1e-12
ONNX_TOL = 1e-9
KERNEL_ONNX_TOL = 1e-12  # relative to Σ|α| (measured: 4.5e-14 for a Matérn-3/2 GP)


def _rows(manifest: dict) -> dict[str, np.ndarray]:
    """Every feature set of a committed set on every row of its data set."""
    cols, _ = load_dataset(ROOT / "data" / manifest["data"]["file"])
    p, v = dataset_pairs(cols)
    return {kind: pair_features(p, v, kind, t_col_s=cols.get("t_col_s"))
            for kind in manifest["features"]["names"]}


def _assert_same(model: object, reference: object, x: np.ndarray, classifier: bool,
                 tol: float = RTOL) -> None:
    if classifier:
        np.testing.assert_array_equal(model.predict(x), reference.predict(x))
        np.testing.assert_allclose(model.predict_proba(x), reference.predict_proba(x),
                                   rtol=0, atol=tol)
    else:
        b = np.asarray(reference.predict(x), dtype=np.float64).reshape(-1)
        np.testing.assert_allclose(model.predict(x), b, rtol=0,
                                   atol=tol * max(float(np.max(np.abs(b))), 1e-300))


def _round_trip(name: str, est: object, n_in: int, classifier: bool) -> ArrayModel:
    """The estimator as its arrays, through the bytes of a models.npz and back."""
    headers, blob = pack({name: from_estimator(name, est, n_in, classifier=classifier)})
    return ArrayModel(unpack(json.loads(json.dumps(headers)), blob, (name,))[name])


# -- no pickle committed, none loaded --------------------------------------------------------

def test_no_pickle_is_committed_under_the_model_sets() -> None:
    assert {p.name for p in COMMITTED} >= {"models", "models-ac", "models-bp", "models-bp-tcol"}
    assert not sorted(LEARN.glob("models*/**/*.pkl"))
    tracked = subprocess.run(["git", "ls-files", "trace_ocp/learn"], cwd=ROOT,
                             capture_output=True, text=True)
    if tracked.returncode == 0:  # a git checkout (not an installed copy)
        assert not [f for f in tracked.stdout.split() if f.endswith((".pkl", ".joblib"))]
    for directory in COMMITTED:
        manifest = json.loads((directory / "manifest.json").read_text())
        assert manifest["format_version"] == 2 and ARRAYS_FILE in manifest["files"]


@pytest.fixture
def no_unpickling(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every way of unpickling raises (pickle, its C unpickler, joblib, numpy's object
    arrays): a load that still works read no pickle."""
    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("unpickled at run time")

    for name in ("load", "loads", "Unpickler"):
        monkeypatch.setattr(pickle, name, refuse)
    try:
        import joblib
    except ImportError:
        pass
    else:
        monkeypatch.setattr(joblib, "load", refuse)


@pytest.mark.parametrize("directory", COMMITTED, ids=lambda p: p.name)
def test_committed_sets_load_without_unpickling(directory: Path, no_unpickling) -> None:
    with pytest.raises(AssertionError, match="unpickled"):
        pickle.loads(pickle.dumps(1))  # the trap is set
    models = DecisionModels.load(directory)
    assert all(isinstance(m, ArrayModel) for m in models.estimators.values())
    feats = _rows(models.manifest)
    for name in models.outputs:
        assert np.all(np.isfinite(models.estimators[name].predict(
            feats[models.feature_sets[name]][:50])))


def test_a_set_of_another_scikit_learn_version_loads(tmp_path: Path) -> None:
    out = tmp_path / "set"
    shutil.copytree(SC_DC, out)
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["sklearn_version"] = "0.24.2"
    (out / "manifest.json").write_text(json.dumps(manifest))
    a, b = DecisionModels.load(out), DecisionModels.load(SC_DC)
    feats = _rows(manifest)
    for name in a.outputs:
        x = feats[a.feature_sets[name]][:200]
        assert np.array_equal(a.estimators[name].predict(x), b.estimators[name].predict(x))


def test_a_format_1_set_is_refused_with_the_conversion_command(tmp_path: Path) -> None:
    out = tmp_path / "old"
    shutil.copytree(SC_DC, out)
    manifest = json.loads((out / "manifest.json").read_text())
    (out / "manifest.json").write_text(json.dumps({**manifest, "format_version": 1}))
    with pytest.raises(ValueError, match=r"model format 1, this code reads 2 .*python -m "
                                         r"trace_ocp\.learn\.convert DIR") as err:
        DecisionModels.load(out)
    assert "\n" not in str(err.value)


# -- the committed sets against the pickles they were converted from --------------------------

def _git(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True)


def _pickled(directory: Path) -> tuple[dict, dict] | None:
    """(estimators, format-1 manifest) of a committed set from the last commit that held its
    pickles (git history), or None outside a git checkout or with another scikit-learn."""
    rel = directory.relative_to(ROOT).as_posix()
    last = _git("log", "-1", "--format=%H", "--", f"{rel}/strategy.pkl")
    if last.returncode != 0 or not last.stdout.strip():
        return None
    commit = last.stdout.decode().strip()
    # The commit that deleted them, or (not yet committed) the one that still has them.
    for ref in (f"{commit}^", commit):
        shown = _git("show", f"{ref}:{rel}/manifest.json")
        if shown.returncode == 0 and json.loads(shown.stdout)["format_version"] == 1:
            manifest = json.loads(shown.stdout)
            break
    else:
        return None
    if manifest["sklearn_version"].split(".")[:2] != sklearn.__version__.split(".")[:2]:
        return None
    estimators = {name: pickle.loads(_git("show", f"{ref}:{rel}/{name}.pkl").stdout)
                  for name in manifest["outputs"]}
    return estimators, manifest


@pytest.mark.parametrize("directory", COMMITTED, ids=lambda p: p.name)
def test_committed_sets_predict_as_their_pickles(directory: Path) -> None:
    """On every row of the set's data set: the same choices, probabilities and regressions
    (RTOL) as the scikit-learn estimators the set was converted from; for a set whose MLP
    weights were then rounded to IEEE half (``python -m trace_ocp half``, the manifest's
    ``half``), as those estimators' arrays with their MLP weights rounded to nearest half."""
    old = _pickled(directory)
    if old is None:
        pytest.skip("no format-1 pickles of this set in the git history (or another "
                    "scikit-learn minor version)")
    estimators, old_manifest = old
    models = DecisionModels.load(directory)
    assert set(estimators) == set(models.outputs)
    assert models.manifest["converted"]["from_format_version"] == 1
    half = "half" in models.manifest
    feats = _rows(models.manifest)
    for name in models.outputs:
        x = feats[models.feature_sets[name]]
        reference = estimators[name]
        if half:
            ir = from_estimator(name, reference, x.shape[1], classifier=name == "strategy")
            ir.layers = [{**layer, "weights": layer["weights"].astype(np.float16)}
                         for layer in ir.layers]
            reference = ArrayModel(ir)
        _assert_same(models.estimators[name], reference, x, name == "strategy")
    # The half command measures the test figures and flies the panel again on its weights.
    measured = ("outputs", "acceptance") if half else ()
    kept = {k: v for k, v in old_manifest.items()
            if k not in ("files", "format_version", *measured)}
    assert {k: models.manifest[k] for k in kept} == kept  # the rest of the manifest as it was
    if half:
        figures = ("test", "test_accuracy_pct", "n_test")
        assert ({o: {k: v for k, v in s.items() if k not in figures}
                 for o, s in models.manifest["outputs"].items()}
                == {o: {k: v for k, v in s.items() if k not in figures}
                    for o, s in old_manifest["outputs"].items()})


# -- every family: the zoo's candidates and the export's families, fitted here ----------------

@pytest.fixture(scope="module")
def fit_data() -> dict[str, np.ndarray]:
    """Relative features of the SC/DC/AC data set: 500 fitting rows holding every SC row (it
    is rare), the DC φ target, and 1000 other rows to compare on."""
    cols, _ = load_dataset(ROOT / "data" / "trace-doe-4271-seed0-ac.npz")
    p, v = dataset_pairs(cols)
    x = pair_features(p, v, "relative")
    code = cols["label_code"]
    sc = np.flatnonzero(code == 0)
    fit = np.unique(np.concatenate([sc[: sc.size - 2], np.arange(500)]))
    other = np.setdiff1d(np.arange(code.size), fit)[:1000]
    binary = np.where(code == 0, 1, code)  # DC/AC
    return {"x": x[fit], "x_test": x[other], "three": code[fit], "two": binary[fit],
            "phi": np.deg2rad(cols["dc_phi_deg"][fit])}


def _candidates(kind: str) -> list:
    seen, out = set(), []
    cands = (classifier_candidates(("relative",)) if kind == "classifier"
             else regressor_candidates("dc_phi_rad", ("relative",))
             + regressor_candidates("dc_t2_s", ("relative",)))
    for c in cands:
        if c.name not in seen:
            seen.add(c.name)
            out.append(c)
    return out


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
@pytest.mark.parametrize("classes", ["two", "three"])
@pytest.mark.parametrize("cand", _candidates("classifier"), ids=lambda c: c.name)
def test_zoo_classifiers(cand, classes: str, fit_data) -> None:
    est = cand.build(0, 13).fit(fit_data["x"], fit_data[classes])
    model = _round_trip("strategy", est, 13, classifier=True)
    assert len(model.classes_) == (2 if classes == "two" else 3)
    _assert_same(model, est, fit_data["x_test"], classifier=True)
    _onnx_parity(model, fit_data["x_test"])


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
@pytest.mark.parametrize("cand", _candidates("regressor"), ids=lambda c: c.name)
def test_zoo_regressors(cand, fit_data) -> None:
    est = cand.build(0, 13).fit(fit_data["x"], fit_data["phi"])
    model = _round_trip("dc_phi_rad", est, 13, classifier=False)
    _assert_same(model, est, fit_data["x_test"], classifier=False)
    _onnx_parity(model, fit_data["x_test"])


def _gp(kernel: object) -> object:
    return make_pipeline(StandardScaler(), GaussianProcessRegressor(kernel, random_state=0))


EXPORT_FAMILIES = {
    "dummy_classifier": lambda: DummyClassifier(),
    "dummy_most_frequent": lambda: DummyClassifier(strategy="most_frequent"),
    "logistic": lambda: make_pipeline(StandardScaler(), LogisticRegression(max_iter=500)),
    "decision_tree": lambda: DecisionTreeClassifier(max_depth=6, random_state=0),
    "extra_trees": lambda: ExtraTreesClassifier(8, max_depth=6, random_state=0),
    "bagging_subsets": lambda: BaggingClassifier(DecisionTreeClassifier(max_depth=5), 6,
                                                 max_features=0.7, random_state=0),
    "dummy_regressor": lambda: DummyRegressor(),
    "linear_regression": lambda: LinearRegression(),
    "ridge_unscaled": lambda: Ridge(alpha=0.1),
    "tree_regressor": lambda: DecisionTreeRegressor(max_depth=5, random_state=0),
    "forest_regressor": lambda: RandomForestRegressor(6, max_depth=5, random_state=0),
    "extra_trees_regressor": lambda: ExtraTreesRegressor(6, max_depth=6, random_state=0),
    "bagging_regressor": lambda: BaggingRegressor(DecisionTreeRegressor(max_depth=4), 5,
                                                  max_features=0.6, random_state=0),
    "gbm_regressor": lambda: GradientBoostingRegressor(n_estimators=15, random_state=0),
    "gp_rbf": lambda: _gp(ConstantKernel(0.5) * RBF(np.ones(13)) + WhiteKernel(1e-3)),
    "gp_matern15": lambda: _gp(ConstantKernel() * Matern(1.0, nu=1.5) + WhiteKernel(1e-3)),
    "gp_matern25": lambda: _gp(Matern(np.ones(13), nu=2.5) + ConstantKernel(0.1)),
}
CLASSIFIERS = ("dummy_classifier", "dummy_most_frequent", "logistic", "decision_tree",
               "extra_trees", "bagging_subsets")


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
@pytest.mark.parametrize("family", sorted(EXPORT_FAMILIES))
def test_export_families(family: str, fit_data) -> None:
    classifier = family in CLASSIFIERS
    rows = slice(0, 200) if family.startswith("gp") else slice(None)
    y = fit_data["two" if classifier else "phi"][rows]
    est = EXPORT_FAMILIES[family]().fit(fit_data["x"][rows], y)
    model = _round_trip("strategy" if classifier else "dc_phi_rad", est, 13, classifier)
    _assert_same(model, est, fit_data["x_test"], classifier)
    _onnx_parity(model, fit_data["x_test"])


def test_a_plain_number_is_a_constant() -> None:
    model = _round_trip("dc_t2_s", 0.25, 13, classifier=False)
    assert model.ir.kind == "constant" and np.all(model.predict(np.zeros((3, 13))) == 0.25)


def test_unsupported_estimators_are_refused_naming_them() -> None:
    from sklearn.neighbors import KNeighborsRegressor

    est = KNeighborsRegressor(2).fit(np.zeros((4, 13)), np.arange(4.0))
    with pytest.raises(ValueError, match="dc_phi_rad: KNeighborsRegressor is not supported"):
        from_estimator("dc_phi_rad", est, 13, classifier=False)


# -- ONNX: built from the arrays, byte for byte; onnxruntime agrees -------------------------

def _onnx_parity(model: ArrayModel, x: np.ndarray) -> None:
    import onnxruntime

    from trace_ocp.learn.onnx import onnx_bytes

    sess = onnxruntime.InferenceSession(onnx_bytes(model.ir),
                                        providers=["CPUExecutionProvider"])
    out = sess.run(None, {"X": x})
    if model.ir.classifier:
        label, proba = out
        np.testing.assert_array_equal(label, model.predict(x))
        np.testing.assert_allclose(proba, model.predict_proba(x), rtol=0, atol=ONNX_TOL)
    else:
        y = model.predict(x)
        assert out[0].shape == (x.shape[0], 1)
        scale = max(float(np.max(np.abs(y))), 1e-300)
        tol = ONNX_TOL
        if model.ir.kind == "kernel":
            # y = Σ K·α: an ulp of one kernel value (onnxruntime's exp and its summation of
            # the squared distances are not numpy's) costs up to |α|, and a GP's dual weights
            # are large (Σ|α| 9e3 for 0.55 here): bounded by that sum instead.
            scale = max(scale, float(np.sum(np.abs(model.ir.kernel["alpha"]))
                                     * abs(model.ir.out_scale)))
            tol = KERNEL_ONNX_TOL
        np.testing.assert_allclose(out[0][:, 0], y, rtol=0, atol=tol * scale)


@pytest.mark.parametrize("directory", COMMITTED, ids=lambda p: p.name)
def test_committed_onnx_is_rebuilt_from_the_arrays(directory: Path) -> None:
    import onnx

    from trace_ocp.learn.onnx import onnx_bytes

    models = DecisionModels.load(directory)
    feats = _rows(models.manifest)
    for name, ir in models.irs().items():
        blob = (directory / f"{name}.onnx").read_bytes()
        assert onnx_bytes(ir) == blob, name
        onnx.checker.check_model(onnx.load_from_string(blob), full_check=True)
        _onnx_parity(models.estimators[name], feats[models.feature_sets[name]])


# -- refusals of the arrays ---------------------------------------------------------------

@pytest.fixture(scope="module")
def forest(fit_data) -> tuple[dict, bytes]:
    est = RandomForestClassifier(4, max_depth=4, random_state=0).fit(fit_data["x"],
                                                                     fit_data["two"])
    return pack({"strategy": from_estimator("strategy", est, 13, classifier=True)})


def _damaged(forest: tuple[dict, bytes], edit_arrays=None, edit_header=None) -> str:
    import io

    headers, blob = json.loads(json.dumps(forest[0])), forest[1]
    with np.load(io.BytesIO(blob)) as d:
        arrays = {k: d[k].copy() for k in d.files}
    if edit_arrays is not None:
        edit_arrays(arrays)
    if edit_header is not None:
        edit_header(headers["strategy"])
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    with pytest.raises(ValueError) as err:
        unpack(headers, buffer.getvalue(), ("strategy",))
    assert "\n" not in str(err.value)
    return str(err.value)


def test_a_tree_child_pointing_backwards_is_refused(forest) -> None:
    def loop(a: dict) -> None:
        inner = np.flatnonzero(a["strategy.trees.feature"] >= 0)
        a["strategy.trees.left"][inner[1]] = 0  # back to its tree's root: a cycle

    assert _damaged(forest, loop).startswith("models.strategy.trees.left: a child does not "
                                             "point forward")


@pytest.mark.parametrize(("edit", "field"), [
    (lambda a: a["strategy.trees.threshold"].__setitem__(0, np.nan), "trees.threshold"),
    (lambda a: a["strategy.trees.feature"].__setitem__(0, 13), "trees.feature"),
    (lambda a: a.update({"strategy.trees.init": np.zeros(2)}), "strategy: models.npz lacks"),
    (lambda a: a.update({"other.w": np.zeros(2)}), "holds arrays of ['other']"),
    (lambda a: a.update({"strategy.trees.left": a["strategy.trees.left"].astype(np.int32)}),
     "trees.left"),
    (lambda a: a.pop("strategy.header"), "the manifest's header is not the one"),
], ids=["nan", "feature", "extra", "stray", "dtype", "no-header"])
def test_damaged_arrays_are_refused_naming_the_field(forest, edit, field: str) -> None:
    assert field in _damaged(forest, edit)


def test_an_object_array_is_refused_without_unpickling(forest, no_unpickling) -> None:
    def add(a: dict) -> None:
        a["strategy.trees.values"] = np.array([{"x": 1}], dtype=object)

    assert "does not read" in _damaged(forest, add)


# -- the conversion command ----------------------------------------------------------------

def _format_1_copy(directory: Path, out: Path) -> bool:
    """The format-1 files of a committed set (git history) written to ``out``."""
    rel = directory.relative_to(ROOT).as_posix()
    last = _git("log", "-1", "--format=%H", "--", f"{rel}/strategy.pkl")
    if last.returncode != 0 or not last.stdout.strip():
        return False
    ref = last.stdout.decode().strip() + "^"
    names = _git("ls-tree", "--name-only", f"{ref}:{rel}")
    if names.returncode != 0:
        return False
    out.mkdir()
    for name in names.stdout.decode().split():
        (out / name).write_bytes(_git("show", f"{ref}:{rel}/{name}").stdout)
    manifest = json.loads((out / "manifest.json").read_text())
    return manifest["sklearn_version"].split(".")[:2] == sklearn.__version__.split(".")[:2]


def test_convert_reproduces_the_committed_set(tmp_path: Path, capsys) -> None:
    out = tmp_path / "models"
    if not _format_1_copy(SC_DC, out):
        pytest.skip("no format-1 pickles of the committed set in the git history")
    # The data set's rows: the manifest's data.file in the repository's data/.
    assert convert_main([str(out)]) == 0
    assert "largest difference from scikit-learn is 0" in capsys.readouterr().out
    assert not list(out.glob("*.pkl"))
    for path in SC_DC.iterdir():
        assert (out / path.name).read_bytes() == path.read_bytes(), path.name
    # Converting again is refused: the set is already format 2.
    assert convert_main([str(out)]) == 2
    assert "convert reads format 1" in capsys.readouterr().err


def test_convert_refuses_a_damaged_pickle_and_changes_nothing(tmp_path: Path, capsys) -> None:
    out = tmp_path / "models"
    if not _format_1_copy(SC_DC, out):
        pytest.skip("no format-1 pickles of the committed set in the git history")
    path = out / "dc_phi_rad.pkl"
    path.write_bytes(path.read_bytes()[:100])
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert convert_main([str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err and "manifest hash" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_feature_counts_of_the_committed_headers() -> None:
    for directory in COMMITTED:
        manifest = json.loads((directory / "manifest.json").read_text())
        for name, header in manifest["models"].items():
            kind = manifest["outputs"][name]["feature_set"]
            assert header["n_in"] == len(FEATURE_NAMES[kind]), (directory.name, name)
