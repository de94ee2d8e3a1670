"""Reference simulator timing: 2-UAV encounters over the 12 s horizon, B = 1 and B = 40.

Run with ``python3 -m pytest tests/benchmarks --benchmark-enable``; divide the mean by B for
the time per encounter (target ≤ 0.4 ms on one core for B = 40, record=False). Without
``--benchmark-enable`` each benchmark runs once as a smoke test.
"""

import numpy as np
import pytest

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.sim.quadrotor import simulate

C = DEFAULT_CONFIG
T = np.arange(C.n_outer_steps + 1) * C.outer_dt_s


def _encounters(n_batch: int, seed: int = 0):
    """Two UAVs per encounter weaving (lateral sinusoids of up to 3 m) at up to 10 m/s."""
    rng = np.random.default_rng(seed)
    shape = (n_batch, 2, T.size, 3)
    pos, vel, acc = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    omega = 2 * np.pi / 4
    for b in range(n_batch):
        for u in range(2):
            v = rng.uniform(-10, 10, 3) * np.array([1, 1, 0.2])
            amp = rng.uniform(0, 3)
            pos[b, u] = T[:, None] * v + [0, 30 * u, 0]
            vel[b, u] = v
            pos[b, u, :, 1] += amp * np.sin(omega * T)
            vel[b, u, :, 1] += amp * omega * np.cos(omega * T)
            acc[b, u, :, 1] = -amp * omega**2 * np.sin(omega * T)
    return pos, vel, acc


@pytest.fixture(scope="module", autouse=True)
def _compiled():
    simulate(*_encounters(1), C)  # compile (or load the cache) outside the timings


@pytest.mark.parametrize("record", [False, True], ids=["scalars", "record"])
@pytest.mark.parametrize("n_batch", [1, 40])
def test_bench_simulate(benchmark, n_batch, record):
    ref = _encounters(n_batch)
    benchmark.extra_info["encounters"] = n_batch
    res = benchmark(simulate, *ref, C, record=record)
    assert res.energy_J.shape == (n_batch, 2)
    assert np.all(np.isfinite(res.energy_J)) and not res.lost_control.any()
