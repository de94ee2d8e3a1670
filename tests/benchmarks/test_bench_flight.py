"""Latency of the full evaluation: plan → minimum snap → fly 12 s → energy and separation.

One 2-UAV DoE encounter alone, and 40 candidate maneuvers of it in one batch (what one PSO
swarm iteration flies; the paper quotes ~4 s per evaluation in MATLAB). Run with
``python -m pytest tests/benchmarks --benchmark-enable``; the per-encounter figure of the batch
is the batch time divided by 40, reported next to the single-encounter time of the same run.
"""

import numpy as np
import pytest

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.doe import sample_encounters
from trace_ocp.maneuvers.waypoints import plan
from trace_ocp.sim.flight import fly_plan

BATCH = 40


def _candidates(n):
    enc = sample_encounters(1, seed=1)
    p = np.stack([enc.p_a[0], enc.p_b[0]])
    v = np.stack([enc.v_a[0], enc.v_b[0]])
    rng = np.random.default_rng(0)
    t2 = rng.uniform(DEFAULT_CONFIG.t2_min_s, DEFAULT_CONFIG.t2_max_s, n)
    phi = rng.uniform(0.0, np.deg2rad(DEFAULT_CONFIG.phi_max_deg), n)
    return p, v, t2, phi


def _evaluate(p, v, t2, phi):
    flight = fly_plan(plan("dc", p, v, DEFAULT_CONFIG.t_col_doe_s, t2, phi), record=False)
    return flight.energy_J, flight.min_separation_m


@pytest.mark.parametrize("n", [1, BATCH], ids=["alone", f"batch{BATCH}"])
def test_bench_encounter(benchmark, n):
    args = _candidates(n)
    _evaluate(*args)  # compile outside the timing
    benchmark.extra_info["encounters"] = n
    energy, separation = benchmark(_evaluate, *args)
    assert energy.shape == (n, 2) and np.all(np.isfinite(energy))
    assert separation.shape == (n,)
