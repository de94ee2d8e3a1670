"""The structure-exploiting boundary method: its optimum, its checks, its fallback, its verdicts.

Independent references: flights of the reference simulator at points the method did not choose
(just below its root, a later t2, a grid over the box), and the dense-grid oracle.
"""

import numpy as np
import pytest

from trace_ocp import labels
from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.maneuvers.waypoints import attribute_bounds, plan, t2_bounds
from trace_ocp.optimize.boundary import (
    STATUS_FALLBACK,
    STATUS_INFEASIBLE,
    STATUS_OPTIMAL,
    StructureError,
    solve_boundary,
)
from trace_ocp.scenario import BUILTIN
from trace_ocp.sim.flight import fly_plan
from trace_ocp.solve.pair import prepare

C = DEFAULT_CONFIG


def _encounter(name):
    enc = prepare(BUILTIN[name], C)
    return enc.positions_m, enc.velocities_mps, enc.detection.t_col


def _fly(p, v, t_col, strategy, t2, a):
    return labels.outcome_arrays(fly_plan(plan(strategy, p, v, t_col, np.atleast_1d(t2),
                                               np.atleast_1d(a), C), C, record=False))


@pytest.mark.parametrize(("name", "strategy"), [("crossing", "DC"), ("crossing", "SC"),
                                                ("head-on", "DC"), ("overtaking", "SC")])
def test_root_is_the_smallest_feasible_attribute_at_t2_min(name, strategy):
    p, v, t_col = _encounter(name)
    res = solve_boundary(p, v, t_col, strategy, C)
    assert res.status == STATUS_OPTIMAL and res.success and res.feasible(C)
    assert res.t2_s == t2_bounds(t_col, C)[0]
    # The separation constraint is active: a flight 1e-4 of the range below the root is short.
    lo, hi = attribute_bounds(strategy, v, C)
    energy, sep, _ = _fly(p, v, t_col, strategy, [res.t2_s] * 2,
                              [res.attribute, res.attribute - 1e-4 * (hi - lo)])
    assert energy[0] == pytest.approx(res.energy_J, rel=1e-12)
    assert C.d_safe_m - 1e-6 <= sep[0] < C.d_safe_m + 1e-3
    assert sep[1] < C.d_safe_m
    # Independent scan: every feasible flight of a t2 × attribute grid costs at least as much.
    tt, aa = (x.ravel() for x in np.meshgrid(np.linspace(*t2_bounds(t_col, C), 6),
                                             np.linspace(lo, hi, 12), indexing="ij"))
    e, d, s = _fly(p, v, t_col, strategy, tt, aa)
    ok = labels.feasible(e, d, s, config=C)
    assert ok.any() and np.all(e[ok] >= res.energy_J * (1 - 1e-9))
    assert res.evaluations < 200


def test_head_on_sc_least_violation_verdict():
    """SC cannot separate a head-on pair: the verdict is infeasible, with the least violation
    among an independent grid of flights."""
    p, v, t_col = _encounter("head-on")
    res = solve_boundary(p, v, t_col, "SC", C)
    assert res.status == STATUS_INFEASIBLE and not res.feasible(C)
    tt, aa = (x.ravel() for x in np.meshgrid(np.linspace(*t2_bounds(t_col, C), 5),
                                             np.linspace(*attribute_bounds("SC", v, C), 9),
                                             indexing="ij"))
    e, d, s = _fly(p, v, t_col, "SC", tt, aa)
    assert res.violation(C) <= labels.violation(e, d, s, C).min() + 1e-12


def test_failed_check_raises_without_fallback_and_goes_to_ipopt_with_it():
    """A 14.99 m/s crossing: the DC root flies above V_max, so the speed check fails; with
    fallback IPOPT solves it and the result says why."""
    from trace_ocp.scenario import Scenario

    p = np.array([[-74.95, 0.0], [0.0, -74.95]])
    v = np.array([[14.99, 0.0], [0.0, 14.99]])
    enc = prepare(Scenario(p, v), C)
    p, v, t_col = enc.positions_m, enc.velocities_mps, enc.detection.t_col
    with pytest.raises(StructureError, match="speed limit"):
        solve_boundary(p, v, t_col, "DC", C, fallback=False)
    res = solve_boundary(p, v, t_col, "DC", C)
    assert res.status == STATUS_FALLBACK
    assert "speed limit" in res.details["fallback_reason"]
    assert res.details["fallback"] == "ipopt-collocation"
    assert res.details["reported"] in ("ipopt", "boundary-flight")


def test_empty_attribute_range_is_the_straight_flight():
    """SC with a UAV at V_max has δV_max = 0 (eq. 15): nothing to optimize."""
    from trace_ocp.scenario import Scenario

    enc = prepare(Scenario(np.array([[-75.0, 0.0], [0.0, -20.0]]),
                           np.array([[15.0, 0.0], [0.0, 4.0]])), C)
    res = solve_boundary(enc.positions_m, enc.velocities_mps, enc.detection.t_col, "SC", C)
    assert res.attribute == 0.0 and res.status == STATUS_INFEASIBLE
    assert res.details["reason"] == "attribute range is empty"


def test_refuses_bad_input():
    p, v, t_col = _encounter("crossing")
    with pytest.raises(ValueError, match="t_col_s"):
        solve_boundary(p, v, "soon", "DC", C)
    with pytest.raises(ValueError, match="positions_m"):
        solve_boundary(p[:1], v[:1], t_col, "DC", C)
    with pytest.raises(ValueError, match="config"):
        solve_boundary(p, v, t_col, "DC", config={})
