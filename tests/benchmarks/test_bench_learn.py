"""Benchmark: the learned decision (features → classifier → attribute models → margin, clip),
the numpy evaluator of the saved arrays against onnxruntime, for one decision and for the 425
test encounters at once.

Run with ``python -m pytest tests/benchmarks/test_bench_learn.py --benchmark-enable``; compare
the groups' rows (same run, same machine). ``raw`` rows time the models alone (features in,
model outputs out), without the per-row bound checks of the clip step.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from trace_ocp.dataset import load_dataset
from trace_ocp.learn import DecisionModels
from trace_ocp.learn.features import dataset_pairs
from trace_ocp.learn.onnx import OnnxDecision
from trace_ocp.learn.persist import SCDC_MODEL_DIR

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "data" / "trace-doe-4271-seed0.npz"


@pytest.fixture(scope="module")
def setup() -> dict:
    cols, _ = load_dataset(DATA)
    p, v = dataset_pairs(cols)
    te = cols["split"] == "test"
    models = DecisionModels.load(SCDC_MODEL_DIR)
    return {"models": models, "onnx": OnnxDecision(models), "p": p[te], "v": v[te],
            "t_col": np.full(int(te.sum()), 5.0)}


def _check(a, b) -> None:
    assert np.array_equal(a.strategy, b.strategy)


@pytest.mark.benchmark(group="decision-one")
@pytest.mark.parametrize("backend", ["numpy", "onnxruntime"])
def test_bench_one_decision(benchmark, setup, backend: str) -> None:
    engine = setup["models"] if backend == "numpy" else setup["onnx"]
    p, v, t = setup["p"][:1], setup["v"][:1], setup["t_col"][:1]
    out = benchmark(engine.predict, p, v, t)
    _check(out, setup["models"].predict(p, v, t))


@pytest.mark.benchmark(group="decision-batch-425")
@pytest.mark.parametrize("backend", ["numpy", "onnxruntime"])
def test_bench_batch_decision(benchmark, setup, backend: str) -> None:
    engine = setup["models"] if backend == "numpy" else setup["onnx"]
    out = benchmark(engine.predict, setup["p"], setup["v"], setup["t_col"])
    _check(out, setup["models"].predict(setup["p"], setup["v"], setup["t_col"]))


@pytest.mark.benchmark(group="models-raw-one")
@pytest.mark.parametrize("backend", ["numpy", "onnxruntime"])
def test_bench_raw_one(benchmark, setup, backend: str) -> None:
    engine = setup["models"] if backend == "numpy" else setup["onnx"]
    feats = setup["models"].features(setup["p"][:1], setup["v"][:1])
    out = benchmark(engine.raw_outputs, feats)
    assert out["strategy"].shape == (1,)


@pytest.mark.benchmark(group="models-raw-425")
@pytest.mark.parametrize("backend", ["numpy", "onnxruntime"])
def test_bench_raw_batch(benchmark, setup, backend: str) -> None:
    engine = setup["models"] if backend == "numpy" else setup["onnx"]
    feats = setup["models"].features(setup["p"], setup["v"])
    out = benchmark(engine.raw_outputs, feats)
    assert out["strategy"].shape == (setup["p"].shape[0],)
