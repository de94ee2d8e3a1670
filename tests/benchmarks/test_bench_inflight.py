"""Benchmarks of the decision in flight (docs/inflight.md "Speed"): one loop step (sense,
predict, decide) per UAV, batched over a panel as ``evaluate --scenarios`` runs it, against a
step that only senses and predicts; and the 64-encounter evaluation with 3 seeds (the issue's
target: within 5 minutes). Run with ``python -m pytest tests/benchmarks/test_bench_inflight.py
--benchmark-enable -n 0``."""

from __future__ import annotations

import numpy as np
import pytest

from trace_ocp.config import DEFAULT_CONFIG, DEFAULT_INFLIGHT_SETTINGS
from trace_ocp.decide.decide import ROBUST_POLICY
from trace_ocp.decide.loop import Sensing, fly_in_flight
from trace_ocp.decide.loop.compat import compatible_models
from trace_ocp.decide.loop.figures import panel
from trace_ocp.decide.loop.machine import LoopMachine

pytestmark = pytest.mark.benchmark(group="inflight")
DATA = "data/trace-doe-4271-seed0-bp.npz"


def _machine(models, p, v):
    path_p = np.pad(p.reshape(-1, 2), ((0, 0), (0, 1)))
    path_v = np.pad(v.reshape(-1, 2), ((0, 0), (0, 1)))
    sensing = Sensing()  # exact views: a conflict seen once is decided
    machine = LoopMachine(path_p, path_v, 2,
                          compatible_models(models, sensing, DEFAULT_INFLIGHT_SETTINGS),
                          DEFAULT_INFLIGHT_SETTINGS, ROBUST_POLICY, DEFAULT_CONFIG,
                          sensing.window(DEFAULT_INFLIGHT_SETTINGS.window_samples))
    seen_p = np.pad(p[:, ::-1].reshape(-1, 2), ((0, 0), (0, 1)))[:, None]
    seen_v = np.pad(v[:, ::-1].reshape(-1, 2), ((0, 0), (0, 1)))[:, None]
    count = np.full((path_p.shape[0], 1), DEFAULT_INFLIGHT_SETTINGS.window_samples)
    return machine, seen_p, seen_v, count


@pytest.mark.parametrize("kind", ["decide", "predict"])
def test_bench_loop_step_per_uav(benchmark, models, kind):
    """One sample of 128 UAVs (64 encounters) at first sight, t_col 5 s: ``decide`` every UAV
    commits (the dearest sample: detection, the models, the plan check), ``predict`` no
    neighbour in conflict (the common sample). The per-UAV time is the mean over 128."""
    p, v, t_col = panel(DATA)
    p = p + v * (t_col - DEFAULT_CONFIG.t_col_doe_s)[:, None, None]  # back to t_col = 5 s
    if kind == "predict":
        p = p + np.array([[0.0, 0.0], [0.0, 500.0]])  # paths 500 m apart: nothing to decide
    rows = p.shape[0] * 2

    def step():
        machine, seen_p, seen_v, count = _machine(models, p, v)
        return machine.step(0.0, seen_p, seen_v, count)

    result = benchmark(step)
    assert (len(result) > 0) == (kind == "decide")
    benchmark.extra_info["uavs"] = rows
    benchmark.extra_info["per_uav_ms"] = 1e3 * benchmark.stats.stats.mean / rows


def test_bench_evaluate_64_encounters_3_seeds(benchmark, models):
    """The 64-encounter panel (first sight 2.7–10 s) under (0.1 m, 0.1 m/s), 3 seeds."""
    p, v, _ = panel(DATA)

    def run():
        return [fly_in_flight(p, v, models, sensing=Sensing(0.1, 0.1), seed=s)
                for s in range(3)]

    flights = benchmark.pedantic(run, rounds=1, iterations=1)
    assert all(np.all(f.min_separation_m >= DEFAULT_CONFIG.d_col_m) for f in flights)
