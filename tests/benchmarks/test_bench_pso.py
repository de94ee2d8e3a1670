"""Latency of one full MDPSO problem: 20 particles × up to 50 iterations, every swarm iteration
one batch in the reference simulator (the paper quotes ~4 s per single evaluation in MATLAB,
§4.2). Run with ``python -m pytest tests/benchmarks --benchmark-enable``; the flights per
problem are recorded in ``extra_info``. Without ``--benchmark-enable`` it is a one-run smoke
test.
"""

import numpy as np
import pytest

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.doe import sample_encounters
from trace_ocp.optimize.pso.pair import solve_pso


def _pair():
    enc = sample_encounters(1, seed=1)
    return np.stack([enc.p_a[0], enc.p_b[0]]), np.stack([enc.v_a[0], enc.v_b[0]])


@pytest.mark.parametrize("strategy", ["SC", "DC"])
def test_bench_pso_problem(benchmark, strategy):
    p, v = _pair()
    t_col = DEFAULT_CONFIG.t_col_doe_s
    solve_pso(p, v, t_col, strategy, DEFAULT_CONFIG.replace(pso_iterations=1))  # compile
    result = benchmark.pedantic(solve_pso, args=(p, v, t_col, strategy), kwargs={"seed": 0},
                                rounds=3, iterations=1)
    benchmark.extra_info["flights"] = result.evaluations
    benchmark.extra_info["iterations"] = result.iterations
    benchmark.extra_info["status"] = result.status
    assert result.evaluations == result.iterations * DEFAULT_CONFIG.pso_particles
    assert np.all(np.isfinite(result.energy_J))
