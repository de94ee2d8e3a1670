"""One maneuver problem, four optimizers, one group: IPOPT on the collocation NLP, IPOPT on the
single-shooting NLP, the paper's MDPSO and the boundary method, each flying its optimum in the
reference simulator.

``python -m pytest tests/benchmarks/test_bench_optimizers.py --benchmark-enable
--benchmark-group-by=param:strategy`` prints them side by side, so the ratios come from one
run. The one-off solver builds (and shooting's C compilation) happen before the timed rounds.
Without ``--benchmark-enable`` each runs once as a smoke test. Then IPOPT's flown optimum
(collocation, the default) is checked against PSO's: no dearer, up to :data:`ENERGY_REL_TOL`.
"""

import numpy as np
import pytest

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.doe import sample_encounters
from trace_ocp.optimize.boundary import solve_boundary
from trace_ocp.optimize.ocp import solve_maneuver
from trace_ocp.optimize.pso.pair import solve_pso

# IPOPT keeps its flown separation ~1 mm above d_safe (the gap margin of its first solve,
# optimize/ocp/driver.py: GAP_MARGIN_M, and the model's drift), PSO lands on d_safe: ~1e-6 of
# the energy on this problem; 1e-5 (0.001 %, the boundary method's target against the oracle)
# leaves room for round-off on another CPU.
ENERGY_REL_TOL = 1e-5
# Flown energy of each (method, strategy) warm-up run, reused by the energy check.
_ENERGY: dict[tuple[str, str], float] = {}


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


RUNS = {"ipopt-collocation": _ipopt("collocation"), "ipopt-shooting": _ipopt("shooting"),
        "pso": _pso, "boundary": _boundary}


def _energy(method, result):
    """The flown energy of a method's result."""
    return result.flown_energy_J if method.startswith("ipopt") else result.energy_J


@pytest.mark.parametrize("strategy", ["DC", "SC"])
@pytest.mark.parametrize("method", ["ipopt-collocation", "ipopt-shooting", "pso", "boundary"])
def test_bench_optimizer(benchmark, strategy, method):
    p, v = _pair()
    t_col = DEFAULT_CONFIG.t_col_doe_s
    run = RUNS[method]
    _ENERGY[(method, strategy)] = _energy(method, run(p, v, t_col, strategy))  # build, warm
    result = benchmark.pedantic(run, args=(p, v, t_col, strategy), rounds=3, iterations=1)
    energy = _energy(method, result)
    benchmark.extra_info["energy_J"] = energy
    assert np.isfinite(energy) and energy > 0


@pytest.mark.parametrize("strategy", ["DC", "SC"])
def test_ipopt_is_no_dearer_than_pso(strategy):
    """IPOPT reaches an optimum at least as good as the swarm's (docs/comparison.md), up to
    :data:`ENERGY_REL_TOL`, on the benchmark's problem."""
    p, v = _pair()
    energy = {}
    for method in ("ipopt-collocation", "pso"):
        if (method, strategy) not in _ENERGY:  # the benchmark was deselected
            _ENERGY[(method, strategy)] = _energy(
                method, RUNS[method](p, v, DEFAULT_CONFIG.t_col_doe_s, strategy))
        energy[method] = _ENERGY[(method, strategy)]
    assert energy["ipopt-collocation"] <= energy["pso"] * (1 + ENERGY_REL_TOL), energy
