"""Half-precision model sets (trace_ocp.learn.arrays "Half-precision MLPs",
trace_ocp.learn.convert.round_half, ``python -m trace_ocp half``): the default set's MLP weights
are IEEE half values stored as float16 and computed in float64 on their exact values; the
rounding command writes the rounded set with its provenance, and writes nothing when the
acceptance panel refuses it or there is nothing to round."""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from trace_ocp.cli import main
from trace_ocp.learn import DecisionModels
from trace_ocp.learn.arrays import ArrayModel
from trace_ocp.learn.convert import round_half
from trace_ocp.learn.persist import DEFAULT_MODEL_DIR, SCDC_MODEL_DIR

ROOT = Path(__file__).resolve().parents[1]


def _mlp_layers(models: DecisionModels) -> list[tuple[str, int, dict]]:
    return [(name, i, layer) for name, m in models.estimators.items() if m.ir.kind == "mlp"
            for i, layer in enumerate(m.ir.layers)]


def test_default_set_weights_are_half_values() -> None:
    """Every MLP weight of the default set is stored as float16 (the file itself), is exactly
    a half value in float64, and the biases stay float64."""
    models = DecisionModels.load()
    with np.load(io.BytesIO((DEFAULT_MODEL_DIR / "models.npz").read_bytes()),
                 allow_pickle=False) as data:
        stored = {key: data[key].dtype for key in data.files}
    layers = _mlp_layers(models)
    assert len(layers) == len(models.manifest["half"]["rounded"]) == 19
    for name, i, layer in layers:
        assert stored[f"{name}.layer{i}.weights"] == np.float16
        assert stored[f"{name}.layer{i}.bias"] == np.float64
        w = np.asarray(layer["weights"], dtype=np.float64)
        assert w.astype(np.float16).astype(np.float64).tobytes() == w.tobytes()


def test_half_set_predicts_in_float64_on_its_values() -> None:
    """The models of the half set predict exactly (bit for bit) what the same models with
    their weights as float64 arrays predict: one float64 computation on the same numbers."""
    models = DecisionModels.load()
    x = np.random.default_rng(3).normal(size=(500, 14))
    for name, m in models.estimators.items():
        if m.ir.kind != "mlp":
            continue
        wide = ArrayModel(dataclasses.replace(m.ir, layers=[
            {**layer, "weights": np.asarray(layer["weights"], dtype=np.float64)}
            for layer in m.ir.layers]))
        xi = x[:, :m.n_features_in_]
        assert m.raw(xi).tobytes() == wide.raw(xi).tobytes(), name


def test_round_half_writes_the_rounded_set(tmp_path: Path) -> None:
    """The SC/DC set rounded (no panel): its weights are its own rounded to nearest half, the
    rest as it was; the record names the source by hash; the set loads; the ONNX graphs are
    rebuilt; the source's acceptance record (other weights) is dropped."""
    out = tmp_path / "half"
    record = round_half(SCDC_MODEL_DIR, out)
    source, half = DecisionModels.load(SCDC_MODEL_DIR), DecisionModels.load(out)
    assert half.manifest["half"] == record
    assert record["from"]["models_npz_sha256"] == hashlib.sha256(
        (SCDC_MODEL_DIR / "models.npz").read_bytes()).hexdigest()
    assert "acceptance" not in half.manifest and half.margins == source.margins
    for (name, i, a), (_, _, b) in zip(_mlp_layers(half), _mlp_layers(source), strict=True):
        assert a["weights"].dtype == np.float16
        np.testing.assert_array_equal(a["weights"], b["weights"].astype(np.float16))
        np.testing.assert_array_equal(a["bias"], b["bias"])
        assert f"{name}.layer{i}.weights" in record["rounded"]
    assert set(half.manifest["files"]) == set(source.manifest["files"])
    assert record["test"]["rows"] == half.manifest["outputs"]["strategy"]["test"]["n"]


def test_round_half_refuses(tmp_path: Path) -> None:
    """Nothing is written when the acceptance hook refuses the rounded set, nor for a set that
    is already half."""
    def refuse(models, columns):
        raise ValueError("acceptance panel: 1 of 24 test encounters fly closer than d_col")

    out = tmp_path / "refused"
    with pytest.raises(ValueError, match=r"half: .*models: acceptance panel: 1 of 24"):
        round_half(SCDC_MODEL_DIR, out, accept=refuse)
    assert not out.exists()
    with pytest.raises(ValueError, match=r"strategy.layer0.weights: already IEEE half"):
        round_half(DEFAULT_MODEL_DIR, tmp_path / "again")
    assert not (tmp_path / "again").exists()


def test_half_command_reproduces_the_default_set(tmp_path: Path) -> None:
    """`python -m trace_ocp half` on the source of the default set (its float64 weights, from
    the git history) flies the panel and writes the committed set byte for byte."""
    rel = DEFAULT_MODEL_DIR.relative_to(ROOT).as_posix()
    sha = json.loads((DEFAULT_MODEL_DIR / "manifest.json").read_text())["half"]["from"]
    log = subprocess.run(["git", "log", "--format=%H", "--", f"{rel}/models.npz"], cwd=ROOT,
                         capture_output=True, text=True, check=False)
    src = tmp_path / DEFAULT_MODEL_DIR.name
    for commit in log.stdout.split():
        blob = subprocess.run(["git", "show", f"{commit}:{rel}/models.npz"], cwd=ROOT,
                              capture_output=True, check=False).stdout
        if hashlib.sha256(blob).hexdigest() == sha["models_npz_sha256"]:
            break
    else:
        pytest.skip("the source set is not in this checkout's git history")
    src.mkdir()
    for name in [*json.loads(subprocess.run(["git", "show", f"{commit}:{rel}/manifest.json"],
                                            cwd=ROOT, capture_output=True, check=True).stdout)
                 ["files"], "manifest.json"]:
        (src / name).write_bytes(subprocess.run(["git", "show", f"{commit}:{rel}/{name}"],
                                                cwd=ROOT, capture_output=True,
                                                check=True).stdout)
    out = tmp_path / "out" / DEFAULT_MODEL_DIR.name
    assert main(["half", "--models", str(src), "--out", str(out)]) == 0
    for path in sorted(DEFAULT_MODEL_DIR.iterdir()):
        assert (out / path.name).read_bytes() == path.read_bytes(), path.name
