"""Latency of the online decision in Python (paper §5.4: 0.032 ms in MATLAB on an i7).

One UAV's decision end to end (:func:`trace_ocp.decide.decide.decide`: designation, detection,
features, the learned models, waypoints, its own minimum snap), the models' prediction alone
(the part the generated C replaces), and the 425 test encounters decided by both UAVs in one
batch each (the closed loop's decision step). Run with
``python -m pytest tests/benchmarks/test_bench_decide.py --benchmark-enable``; compare the
per-decision figure of the batch (time / 850) with the single decision of the same run.
"""

import numpy as np
import pytest

from trace_ocp.dataset import load_dataset
from trace_ocp.decide.decide import decide, decide_batch
from trace_ocp.decide.evaluate import encounters, exact_views
from trace_ocp.encounter import detect_batch
from trace_ocp.learn import DecisionModels
from trace_ocp.learn.persist import SCDC_MODEL_DIR

DATA = "data/trace-doe-4271-seed0.npz"


@pytest.fixture(scope="module")
def setup():
    table = encounters(load_dataset(DATA)[0], "test")
    return DecisionModels.load(SCDC_MODEL_DIR), table


def test_bench_one_decision(benchmark, setup):
    models, table = setup
    p, v = table.positions_m[0], table.velocities_mps[0]
    d = benchmark(decide, p[0], v[0], p[1], v[1], models)
    assert d.strategy is not None and d.trajectory is not None


def test_bench_one_prediction(benchmark, setup):
    models, table = setup
    p, v = table.positions_m[:1], table.velocities_mps[:1]
    t_col = detect_batch(p[:, 0], v[:, 0], p[:, 1], v[:, 1]).t_col
    pred = benchmark(models.predict, p, v, t_col)
    assert len(pred) == 1


def test_bench_batch_425(benchmark, setup):
    models, table = setup
    p, v = table.positions_m, table.velocities_mps
    views = exact_views(p, v)

    def both():
        return [decide_batch(p[:, k], v[:, k], views.other_positions_m[:, k],
                             views.other_velocities_mps[:, k], models) for k in (0, 1)]

    benchmark.extra_info["decisions"] = 2 * len(table)
    first, second = benchmark(both)
    assert np.array_equal(first.strategy, second.strategy)
