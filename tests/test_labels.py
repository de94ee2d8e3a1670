"""Constrained dominance (§3.5.1): truth table, ties, violation, vectorized == scalar, labels."""

import math

import numpy as np
import pytest

from trace_ocp import labels
from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.labels import Outcome, dominates, label

D_SAFE = DEFAULT_CONFIG.d_safe_m
V_MAX = DEFAULT_CONFIG.v_max_mps

FEAS_LOW = Outcome(2000.0, 3.5, 10.0)
FEAS_HIGH = Outcome(2100.0, 4.0, 12.0)
INF_SMALL = Outcome(1900.0, 2.7, 10.0)   # violation 0.1
INF_LARGE = Outcome(1800.0, 1.5, 10.0)   # violation 0.5
LOST = Outcome(math.inf, 2.9, math.inf)


TOL_M = DEFAULT_CONFIG.feasibility_tol_m
TOL_MPS = DEFAULT_CONFIG.feasibility_tol_mps


def test_violation_definition():
    assert FEAS_LOW.violation() == 0.0 and FEAS_LOW.feasible()
    assert INF_SMALL.violation() == pytest.approx((0.3 - TOL_M) / D_SAFE)
    assert Outcome(2000.0, 2.0, 16.5).violation() == pytest.approx(
        (1.0 - TOL_M) / D_SAFE + (1.5 - TOL_MPS) / V_MAX)
    assert Outcome(2000.0, 4.0, 15.3).violation() == pytest.approx((0.3 - TOL_MPS) / V_MAX)
    # The limits themselves are feasible (≥ d_safe, ≤ V_max), and so is floating-point noise
    # within the tolerances; beyond them, not.
    assert Outcome(2000.0, D_SAFE, V_MAX).feasible()
    assert Outcome(2000.0, D_SAFE - 0.5 * TOL_M, V_MAX + 0.5 * TOL_MPS).feasible()
    assert not Outcome(2000.0, np.nextafter(D_SAFE - TOL_M, 0.0), V_MAX).feasible()
    assert not Outcome(2000.0, D_SAFE, np.nextafter(V_MAX + TOL_MPS, 100.0)).feasible()
    assert LOST.violation() == math.inf and not LOST.feasible()
    # Config is honoured.
    loose = DEFAULT_CONFIG.replace(d_safe_m=2.0)
    assert INF_SMALL.feasible(loose)
    exact = DEFAULT_CONFIG.replace(feasibility_tol_m=0.0, feasibility_tol_mps=0.0)
    assert not Outcome(2000.0, D_SAFE, np.nextafter(V_MAX, 100.0)).feasible(exact)


def test_straight_flight_at_v_max_is_feasible():
    """Issue #11: a straight flight at exactly V_max peaks at V_max + ~2e-13 in the simulator;
    the verdict must not flip on that noise."""
    from trace_ocp.sim.flight import fly_straight

    flight = fly_straight(np.array([[0.0, 0.0], [0.0, 50.0]]),
                          np.array([[V_MAX, 0.0], [V_MAX, 0.0]]), record=False)
    energy, sep, speed = labels.outcome_arrays(flight)
    assert speed[0] >= V_MAX  # the noise is there
    assert labels.feasible(energy, sep, speed)[0]


def test_truth_table():
    # Case I: both feasible → lower energy wins.
    assert dominates(FEAS_LOW, FEAS_HIGH) and not dominates(FEAS_HIGH, FEAS_LOW)
    # Case II: one feasible → it wins, whatever the energies.
    assert dominates(FEAS_HIGH, INF_SMALL) and not dominates(INF_SMALL, FEAS_HIGH)
    # Case III: neither feasible → smaller violation wins, whatever the energies.
    assert dominates(INF_SMALL, INF_LARGE) and not dominates(INF_LARGE, INF_SMALL)
    # Lost control is worse than any controlled flight, feasible or not.
    for other in (FEAS_LOW, INF_SMALL, INF_LARGE):
        assert dominates(other, LOST) and not dominates(LOST, other)


def test_ties():
    same = Outcome(2000.0, 3.2, 11.0)
    assert not dominates(FEAS_LOW, Outcome(2000.0, 5.0, 1.0))  # equal energy, both feasible
    assert not dominates(same, same)
    # Equal violation: lower energy breaks the tie.
    a, b = Outcome(2000.0, 2.7, 10.0), Outcome(2050.0, 2.7, 10.0)
    assert dominates(a, b) and not dominates(b, a)
    # Two lost-control flights: neither dominates.
    assert not dominates(LOST, Outcome(math.inf, 0.5, math.inf))


def test_vectorized_equals_scalar():
    rng = np.random.default_rng(5)
    n = 400
    energy = rng.choice([2000.0, 2100.0, math.inf], n) + rng.integers(0, 3, n)
    sep = rng.choice([1.0, 2.7, 3.0, 3.5], n)
    speed = rng.choice([10.0, 15.0, 15.5], n)
    speed[~np.isfinite(energy)] = math.inf
    outcomes = [Outcome(*x) for x in zip(energy, sep, speed, strict=True)]
    viol = labels.violation(energy, sep, speed)
    assert np.array_equal(viol, [o.violation() for o in outcomes])
    assert np.array_equal(labels.feasible(energy, sep, speed), [o.feasible() for o in outcomes])
    perm = rng.permutation(n)
    dom = labels.dominates_array((energy, sep, speed), (energy[perm], sep[perm], speed[perm]))
    assert np.array_equal(dom, [dominates(outcomes[i], outcomes[j])
                                for i, j in zip(range(n), perm, strict=True)])
    best = labels.best_index(energy, sep, speed)
    assert not any(dominates(o, outcomes[best]) for o in outcomes)
    # Ties go to the lowest index.
    assert all(dominates(outcomes[best], outcomes[i]) for i in range(best))


def test_best_index_tie_goes_first():
    e = np.array([2100.0, 2000.0, 2000.0])
    assert labels.best_index(e, np.full(3, 4.0), np.full(3, 10.0)) == 1


def test_label_cases():
    assert label({"SC": FEAS_HIGH, "DC": FEAS_LOW}) == "DC"
    assert label({"SC": FEAS_HIGH, "DC": INF_SMALL}) == "SC"
    assert label({"SC": INF_LARGE, "DC": INF_SMALL}) == "DC"
    assert label({"SC": LOST, "DC": INF_LARGE, "AC": INF_SMALL}) == "AC"
    # Complete tie: fixed order SC, DC, AC, then alphabetical.
    tie = Outcome(2000.0, 3.5, 10.0)
    assert label({"DC": tie, "SC": tie}) == "SC"
    assert label({"AC": tie, "DC": tie}) == "DC"
    assert label({"ZZ": tie, "AC": tie}) == "AC"
    assert label({"ZZ": tie, "MX": tie}) == "MX"
    assert label({"DC": tie}) == "DC"


def test_outcome_from_flight():
    from trace_ocp.maneuvers.waypoints import plan
    from trace_ocp.scenario import BUILTIN
    from trace_ocp.sim.flight import fly_plan

    s = BUILTIN["crossing"]
    flight = fly_plan(plan("dc", s.positions_m, s.velocities_mps, 4.5, [1.0, 2.0],
                           [0.2, 0.3]), record=False)
    o = Outcome.from_flight(flight, 1)
    assert o.energy_J == pytest.approx(flight.energy_J[1].sum())
    assert o.min_separation_m == flight.min_separation_m[1]
    assert o.max_speed_mps == flight.max_speed_mps[1].max()


def test_errors():
    with pytest.raises(ValueError, match="energy_J"):
        Outcome(math.nan, 3.0, 10.0)
    with pytest.raises(ValueError, match="min_separation_m"):
        Outcome(2000.0, -1.0, 10.0)
    with pytest.raises(ValueError, match="max_speed_mps"):
        Outcome(2000.0, 3.0, "fast")
    with pytest.raises(ValueError, match="candidates"):
        label({})
    with pytest.raises(ValueError, match="candidates"):
        label({"SC": (2000.0, 3.0, 10.0)})
    with pytest.raises(ValueError, match="b"):
        dominates(FEAS_LOW, (2000.0, 3.0, 10.0))
    with pytest.raises(ValueError, match="min_separation_m"):
        labels.violation([1.0], [math.nan], [1.0])
    with pytest.raises(ValueError, match="energy_J"):
        labels.best_index([], [], [])
