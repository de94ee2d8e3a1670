"""The onboard C decision (generated/: the default model set and policy) against the same
decision through onnxruntime and scikit-learn, on both views of the first-sight data set's
425 test encounters.

One run, three groups (compare within a group; pytest-benchmark prints the ratios):

* ``onboard-single``: one UAV's whole decision (detection → … → own minimum snap) through the
  C library's batched entry point with one row, through decide.decide with the onnxruntime
  twin of the models (learn/onnx.py), and with the scikit-learn models;
* ``onboard-batch``: both UAVs of the 425 test encounters (850 decisions) in one call each;
* ``onboard-c-harness``: the C harness (codegen/harness/bench.c) timing >= 100 000 single
  calls of trace_decide in C, without Python, built at -O2 and -O3 in double and float, with
  the MLP weights as values and as half patterns converted on use (-DTRACE_HALF_WEIGHTS): its
  median and 99th percentile are in the benchmark's extra_info (``--benchmark-json``) and
  printed.

Run: ``python -m pytest tests/benchmarks/test_bench_onboard.py --benchmark-only``.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from trace_ocp.dataset import load_dataset
from trace_ocp.decide import onboard
from trace_ocp.decide.decide import decide, decide_batch
from trace_ocp.decide.evaluate import encounters
from trace_ocp.decide.policy import DEFAULT_POLICY
from trace_ocp.learn import DecisionModels
from trace_ocp.learn.onnx import OnnxDecision

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "data" / "trace-doe-4271-seed0-bp-tcol.npz"
HARNESS = ROOT / "codegen" / "harness" / "bench.c"
HARNESS_CALLS = 200_000


@pytest.fixture(scope="module")
def setup():
    table = encounters(load_dataset(DATA)[0], "test")
    models = DecisionModels.load()
    p, v = table.positions_m, table.velocities_mps
    views = (np.concatenate([p[:, 0], p[:, 1]]), np.concatenate([v[:, 0], v[:, 1]]),
             np.concatenate([p[:, 1], p[:, 0]]), np.concatenate([v[:, 1], v[:, 0]]))
    # The single-decision benchmarks take the first view that maneuvers (a first sight beyond
    # the 12 s horizon's window decides nothing).
    first = int(np.flatnonzero(decide_batch(*views, models, policy=DEFAULT_POLICY)
                               .maneuvering)[0])
    views = tuple(np.roll(x, -first, axis=0) for x in views)
    return models, OnnxDecision(models), onboard.load(precision="double"), views


@pytest.mark.benchmark(group="onboard-single")
def test_bench_single_c(benchmark, setup):
    _, _, lib, views = setup
    own = lib.states(views[0][:1], views[1][:1], "own")
    other = lib.states(views[2][:1], views[3][:1], "other")
    res = benchmark.pedantic(lib.decide_states, (own, other), rounds=2000, iterations=10,
                             warmup_rounds=10)
    assert res.decisions["decided"][0] == 1


@pytest.mark.benchmark(group="onboard-single")
def test_bench_single_onnxruntime(benchmark, setup):
    _, twin, _, views = setup
    args = [x[0] for x in views]
    d = benchmark(decide, *args, twin, policy=DEFAULT_POLICY)
    assert d.strategy_name is not None


@pytest.mark.benchmark(group="onboard-single")
def test_bench_single_onnxruntime_models_only(benchmark, setup):
    """onnxruntime on the five models alone (features prepared), no waypoints or minimum snap:
    the part of the decision that onnxruntime can do at all."""
    models, twin, _, views = setup
    p = np.stack([views[0][:1], views[2][:1]], axis=1)
    v = np.stack([views[1][:1], views[3][:1]], axis=1)
    feats = models.features(p, v, decide(*(x[0] for x in views), models,
                                         policy=DEFAULT_POLICY).t3_s)
    raw = benchmark(twin.raw_outputs, feats)
    assert raw["strategy"].shape == (1,)


@pytest.mark.benchmark(group="onboard-single")
def test_bench_single_sklearn(benchmark, setup):
    models, _, _, views = setup
    args = [x[0] for x in views]
    d = benchmark(decide, *args, models, policy=DEFAULT_POLICY)
    assert d.strategy_name is not None


@pytest.mark.benchmark(group="onboard-batch")
def test_bench_batch_c(benchmark, setup):
    _, _, lib, views = setup
    own = lib.states(views[0], views[1], "own")
    other = lib.states(views[2], views[3], "other")
    res = benchmark(lib.decide_states, own, other)
    assert np.all(res.status >= 0)


@pytest.mark.benchmark(group="onboard-batch")
def test_bench_batch_onnxruntime(benchmark, setup):
    _, twin, _, views = setup
    out = benchmark(decide_batch, *views, twin, policy=DEFAULT_POLICY)
    assert out.maneuvering.any()


@pytest.mark.benchmark(group="onboard-batch")
def test_bench_batch_sklearn(benchmark, setup):
    models, _, _, views = setup
    out = benchmark(decide_batch, *views, models, policy=DEFAULT_POLICY)
    assert out.maneuvering.any()


@pytest.mark.benchmark(group="onboard-c-harness")
@pytest.mark.parametrize("weights", ["real", "half"])
@pytest.mark.parametrize("opt", ["-O2", "-O3"])
@pytest.mark.parametrize("precision", ["double", "float"])
def test_bench_c_harness(benchmark, setup, tmp_path, precision, opt, weights):
    """The C harness: >= 100 000 timed calls of trace_decide, median and p99 (extra_info);
    ``weights`` half: the MLP weights stored as binary16 patterns and converted on use
    (-DTRACE_HALF_WEIGHTS, the Cortex-M4 build; docs/onboard.md "Half-precision weights")."""
    _, _, lib, views = setup
    own = lib.states(views[0], views[1], "own")
    other = lib.states(views[2], views[3], "other")
    states = tmp_path / "states.bin"
    real = np.float64 if precision == "double" else np.float32
    with open(states, "wb") as fh:
        np.array([own.shape[1]], dtype=np.int32).tofile(fh)
        np.concatenate([own, other], axis=1).astype(real).tofile(fh)
    exe = tmp_path / "bench"
    gen = onboard.GENERATED_DIR
    defs = [*(["-DTRACE_FLOAT"] if precision == "float" else []),
            *(["-DTRACE_HALF_WEIGHTS"] if weights == "half" else [])]
    subprocess.run(["cc", opt, *onboard.CFLAGS[1:3], *defs, f"-I{gen / 'include'}",
                    f"-I{gen / 'src'}", str(HARNESS),
                    *map(str, sorted((gen / "src").glob("*.c"))), "-lm", "-o", str(exe)],
                   check=True)

    def run() -> dict:
        out = subprocess.run([str(exe), str(states), str(HARNESS_CALLS)], capture_output=True,
                             text=True, check=True).stdout
        return json.loads(out)

    figures = benchmark.pedantic(run, rounds=1, iterations=1)
    benchmark.extra_info.update(figures)
    print(f"\nC harness {precision} {opt} {weights} weights: {figures}")
    assert figures["calls"] == HARNESS_CALLS and figures["decided"] > 0
