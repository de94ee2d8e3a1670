"""One maneuver problem, four optimizers, one group: IPOPT on the collocation NLP, IPOPT on the
single-shooting NLP, the paper's MDPSO and the boundary method, each flying its optimum in the
reference simulator.

``python -m pytest tests/benchmarks/test_bench_optimizers.py --benchmark-enable
--benchmark-group-by=param:strategy`` prints them side by side, so the ratios come from one
run. The one-off solver builds (and shooting's C compilation) happen before the timed rounds.
Without ``--benchmark-enable`` each runs once as a smoke test.
"""

import numpy as np
import pytest

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.doe import sample_encounters
from trace_ocp.optimize.boundary import solve_boundary
from trace_ocp.optimize.ocp import solve_maneuver
from trace_ocp.optimize.pso.pair import solve_pso


def _pair():
    enc = sample_encounters(1, seed=1)
    return np.stack([enc.p_a[0], enc.p_b[0]]), np.stack([enc.v_a[0], enc.v_b[0]])


def _ipopt(transcription):
    def run(p, v, t_col, strategy):
        return solve_maneuver(p, v, t_col, strategy, transcription=transcription)
    return run


def _pso(p, v, t_col, strategy):
    return solve_pso(p, v, t_col, strategy, seed=0).result()


def _boundary(p, v, t_col, strategy):
    return solve_boundary(p, v, t_col, strategy)


@pytest.mark.parametrize("strategy", ["DC", "SC"])
@pytest.mark.parametrize("method", ["ipopt-collocation", "ipopt-shooting", "pso", "boundary"])
def test_bench_optimizer(benchmark, strategy, method):
    p, v = _pair()
    t_col = DEFAULT_CONFIG.t_col_doe_s
    run = {"ipopt-collocation": _ipopt("collocation"), "ipopt-shooting": _ipopt("shooting"),
           "pso": _pso, "boundary": _boundary}[method]
    run(p, v, t_col, strategy)  # build, compile, warm the simulator
    result = benchmark.pedantic(run, args=(p, v, t_col, strategy), rounds=3, iterations=1)
    energy = result.flown_energy_J if method.startswith("ipopt") else result.energy_J
    benchmark.extra_info["energy_J"] = energy
    assert np.isfinite(energy) and energy > 0
