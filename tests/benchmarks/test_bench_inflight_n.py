"""Benchmarks of the decision in flight among N UAVs (docs/inflight.md "N UAVs"): the issue's
30 random encounters per N = 3, 4, 6 (conflicts among several pairs first seen 5–8 s before
them) flown with the joint decision and with ORCA, timed, with the issue's targets checked,
with exact views and under noise. Run with ``python -m pytest
tests/benchmarks/test_bench_inflight_n.py --benchmark-enable -n 0`` (about 6 minutes on 2
cores)."""

from __future__ import annotations

import numpy as np
import pytest

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.decide.loop import fly_in_flight
from trace_ocp.studies.mixed_bench import random_states

pytestmark = pytest.mark.benchmark(group="inflight-n")
ENCOUNTERS = 30
# The encounters of size N are drawn from the generator seeded 100 + N.
SEED_BASE = 100


def _encounters(n_uavs: int) -> tuple[np.ndarray, np.ndarray]:
    return random_states(n_uavs, ENCOUNTERS, SEED_BASE + n_uavs)


@pytest.mark.parametrize("n_uavs", [3, 4, 6])
def test_bench_n_uavs_in_flight(benchmark, models, n_uavs):
    """Every pair ≥ 1.5 m in ≥ 29 of 30 encounters, ≥ 3 m in ≥ 27 (the issue's targets), and
    the median energy increase at most ORCA's on the same encounters."""
    from trace_ocp.decide.loop.orca_loop import fly_orca_in_flight

    p, v = _encounters(n_uavs)
    result = benchmark.pedantic(fly_in_flight, args=(p, v, models), rounds=1, iterations=1)
    sep = result.min_separation_m
    assert np.sum(sep >= DEFAULT_CONFIG.d_col_m) >= ENCOUNTERS - 1, sep
    assert np.sum(sep >= DEFAULT_CONFIG.separation_limit_m) >= ENCOUNTERS - 3, sep
    orca = fly_orca_in_flight(p, v)
    assert np.median(result.energy_increase_pct) <= np.median(orca.energy_increase_pct)


@pytest.mark.parametrize("n_uavs", [3, 4, 6])
def test_bench_n_uavs_in_flight_under_noise(benchmark, models, n_uavs):
    """The same encounters under (0.1 m, 0.1 m/s) per axis, drawn per sample at 10 Hz,
    independent per observer (seed 0), one replica per UAV under the guard: no pair below
    1.5 m, and the issue's ≥ 3 m target and energy at most ORCA's under the same noise."""
    from trace_ocp.decide.loop import Sensing
    from trace_ocp.decide.loop.orca_loop import fly_orca_in_flight

    p, v = _encounters(n_uavs)
    noise = Sensing(0.1, 0.1)
    result = benchmark.pedantic(fly_in_flight, args=(p, v, models),
                                kwargs={"sensing": noise, "seed": 0}, rounds=1, iterations=1)
    sep = result.min_separation_m
    assert np.all(sep >= DEFAULT_CONFIG.d_col_m), sep
    assert np.sum(sep >= DEFAULT_CONFIG.separation_limit_m) >= ENCOUNTERS - 3, sep
    orca = fly_orca_in_flight(p, v, sensing=noise, seed=0)
    assert np.median(result.energy_increase_pct) <= np.median(orca.energy_increase_pct)
