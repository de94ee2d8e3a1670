"""The dense-grid oracle, and every optimizer against its committed results (slow)."""

import json
from pathlib import Path

import numpy as np
import pytest

from trace_ocp import labels
from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.optimize.oracle.grid import OracleSettings, solve_oracle
from trace_ocp.scenario import BUILTIN
from trace_ocp.solve.pair import prepare

C = DEFAULT_CONFIG
FIXTURE = Path(__file__).parent / "fixtures" / "oracle_doe.json"


def test_settings_validated():
    with pytest.raises(ValueError, match="t2_points"):
        OracleSettings(t2_points=1)
    with pytest.raises(ValueError, match="n_seeds"):
        OracleSettings(n_seeds=0)
    assert OracleSettings().flights > 1000


def test_small_oracle_is_the_best_of_its_own_grid():
    """With no refinement the oracle is the constrained-dominance best of a plain grid."""
    from trace_ocp.maneuvers.waypoints import attribute_bounds, plan, t2_bounds
    from trace_ocp.sim.flight import fly_plan

    enc = prepare(BUILTIN["crossing"], C)
    p, v, t_col = enc.positions_m, enc.velocities_mps, enc.detection.t_col
    s = OracleSettings(t2_points=3, attribute_points=7, attribute_levels=0, t2_levels=0)
    res = solve_oracle(p, v, t_col, "DC", C, s)
    tt, aa = (x.ravel() for x in np.meshgrid(np.linspace(*t2_bounds(t_col, C), 3),
                                             np.linspace(*attribute_bounds("DC", v, C), 7),
                                             indexing="ij"))
    e, d, sp = labels.outcome_arrays(fly_plan(plan("DC", p, v, t_col, tt, aa, C), C,
                                              record=False))
    k = labels.best_index(e, d, sp, C)
    assert (res.t2_s, res.attribute) == (tt[k], aa[k]) and res.energy_J == e[k]
    assert res.evaluations == 21


@pytest.mark.slow
@pytest.mark.parametrize("method", ["boundary", "pso", "ipopt-collocation", "ipopt-shooting"])
def test_methods_against_committed_oracle(method):
    """Every optimizer against the committed oracle results (``python -m trace_ocp.studies.compare
    --fixture tests/fixtures/oracle_doe.json --n 8 --seed 99``): the same feasibility verdict,
    and within the method's energy tolerance of the oracle where both are feasible."""
    from trace_ocp.maneuvers.waypoints import Strategy
    from trace_ocp.solve.pair import run_solver
    from trace_ocp.studies.compare import GAP_TOL_PCT, METHODS, encounters

    data = json.loads(FIXTURE.read_text())
    prepared, _, baseline_J = encounters(data["n"], data["seed"], C)
    solver, transcription = METHODS[method]
    misses = []
    for row in data["rows"]:
        i = row["encounter"]
        res = run_solver(prepared[i], Strategy.parse(row["strategy"]), solver, C, i,
                         transcription, baseline_J[i])
        gap = 100 * (res.energy_J - row["energy_J"]) / row["energy_J"]
        if res.feasible(C) != row["feasible"] or (row["feasible"] and gap > GAP_TOL_PCT[method]):
            misses.append((i, row["strategy"], res.feasible(C), row["feasible"], gap))
    assert not misses
