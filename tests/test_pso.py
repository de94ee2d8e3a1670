"""MDPSO baseline (§3.3.3, §4.2): determinism, bounds, optimality against a grid, diversity
term, stall rule, infeasible problems, errors."""

import numpy as np
import pytest

from trace_ocp import labels
from trace_ocp.config import DEFAULT_CONFIG, MdpsoSettings
from trace_ocp.doe import sample_encounters
from trace_ocp.encounter import designate, detect
from trace_ocp.maneuvers.waypoints import attribute_bounds, plan, t2_bounds
from trace_ocp.optimize.pso.pair import (
    STATUS_CONVERGED,
    STATUS_MAX_ITERATIONS,
    _stalled,
    diversity_coefficient,
    diversity_metric,
    solve_pso,
)
from trace_ocp.scenario import BUILTIN
from trace_ocp.sim.flight import fly_plan

T_COL = DEFAULT_CONFIG.t_col_doe_s
GRID_N = 40
# PSO vs a 40 × 40 grid of the same box: the grid optimum is an upper bound of the true one
# (spacing 0.074 s × 0.77°). Over 20 DoE encounters the PSO beat the grid in every case (mean
# 0.017 % lower energy, worst -0.0002 %); allowing 0.01 % above it only absorbs that margin.
GRID_REL_TOL = 1e-4


def _encounter(seed=11, index=0):
    enc = sample_encounters(index + 1, seed=seed)
    return (np.stack([enc.p_a[index], enc.p_b[index]]),
            np.stack([enc.v_a[index], enc.v_b[index]]))


@pytest.fixture(scope="module")
def doe_pair():
    return _encounter()


@pytest.fixture(scope="module")
def dc_run(doe_pair):
    p, v = doe_pair
    return solve_pso(p, v, T_COL, "DC", seed=3, record_swarm=True)


def _grid_optimum(p, v, strategy):
    lo_t, hi_t = t2_bounds(T_COL)
    lo_a, hi_a = attribute_bounds(strategy, v)
    t2, attr = (g.ravel() for g in np.meshgrid(np.linspace(lo_t, hi_t, GRID_N),
                                               np.linspace(lo_a, hi_a, GRID_N), indexing="ij"))
    parts = []
    for k in range(0, t2.size, 160):
        flight = fly_plan(plan(strategy, p, v, T_COL, t2[k:k + 160], attr[k:k + 160]),
                          record=False)
        parts.append(labels.outcome_arrays(flight))
    e, d, s = (np.concatenate(x) for x in zip(*parts, strict=True))
    i = labels.best_index(e, d, s)
    return labels.Outcome(e[i], d[i], s[i])


def test_deterministic_per_seed(doe_pair, dc_run):
    p, v = doe_pair
    again = solve_pso(p, v, T_COL, "DC", seed=3, record_swarm=True)
    for name in ("t2_s", "attribute", "min_separation_m", "iterations", "evaluations", "status"):
        assert getattr(again, name) == getattr(dc_run, name)
    for name in ("energy_J", "max_speed_mps", "history", "violation_history",
                 "diversity_history", "swarm_t2_s", "swarm_attribute"):
        assert np.array_equal(getattr(again, name), getattr(dc_run, name))
    other = solve_pso(p, v, T_COL, "DC", seed=4, record_swarm=True)
    assert not np.array_equal(other.swarm_t2_s[0], dc_run.swarm_t2_s[0])


def test_respects_bounds_and_counts(doe_pair, dc_run):
    _, v = doe_pair
    lo_t, hi_t = t2_bounds(T_COL)
    lo_a, hi_a = attribute_bounds("DC", v)
    r = dc_run
    assert r.swarm_t2_s.shape == (r.iterations, DEFAULT_CONFIG.pso_particles)
    assert np.all((r.swarm_t2_s >= lo_t) & (r.swarm_t2_s <= hi_t))
    assert np.all((r.swarm_attribute >= lo_a) & (r.swarm_attribute <= hi_a))
    assert lo_t <= r.t2_s <= hi_t and lo_a <= r.attribute <= hi_a
    assert r.evaluations == r.iterations * DEFAULT_CONFIG.pso_particles
    assert 1 < r.iterations <= DEFAULT_CONFIG.pso_iterations
    assert r.history.shape == r.violation_history.shape == r.diversity_history.shape \
        == (r.iterations,)
    # The global best never gets worse under constrained dominance.
    assert np.all(np.diff(r.violation_history) <= 0)
    feasible_part = r.history[r.violation_history == 0]
    assert np.all(np.diff(feasible_part) <= 0)
    # The reported best is one of the flown candidates and its figures re-fly identically.
    hit = (r.swarm_t2_s == r.t2_s) & (r.swarm_attribute == r.attribute)
    assert hit.any()
    flight = fly_plan(plan("DC", *doe_pair, T_COL, r.t2_s, r.attribute), record=False)
    assert np.array_equal(flight.energy_J[0], r.energy_J)
    assert flight.min_separation_m[0] == r.min_separation_m


def test_dc_feasible_and_near_grid_optimum(doe_pair, dc_run):
    p, v = doe_pair
    grid = _grid_optimum(p, v, "DC")
    assert grid.feasible()
    assert dc_run.feasible and dc_run.violation == 0.0
    assert dc_run.min_separation_m >= DEFAULT_CONFIG.d_safe_m
    assert np.max(dc_run.max_speed_mps) <= DEFAULT_CONFIG.v_max_mps
    assert dc_run.total_energy_J <= grid.energy_J * (1.0 + GRID_REL_TOL)
    assert dc_run.history[-1] == pytest.approx(dc_run.total_energy_J, rel=1e-15)


def test_diversity_term_changes_the_swarm(doe_pair, dc_run):
    p, v = doe_pair
    off = solve_pso(p, v, T_COL, "DC", seed=3, record_swarm=True,
                    settings=MdpsoSettings(diversity_gain=0.0))
    # Same seed: same initial swarm and random draws; only the repulsion term differs.
    assert np.array_equal(off.swarm_t2_s[0], dc_run.swarm_t2_s[0])
    assert not np.array_equal(off.swarm_t2_s[1], dc_run.swarm_t2_s[1])
    assert not np.array_equal(off.swarm_attribute[1], dc_run.swarm_attribute[1])


def test_diversity_metric_and_coefficient():
    unit = np.array([[0.2, 0.5], [0.6, 0.5], [0.4, 0.9]])
    assert diversity_metric(unit) == pytest.approx(np.sqrt(0.4 * 0.4))
    assert diversity_metric(np.array([[0.0, 0.0], [1.0, 1.0]])) == pytest.approx(1.0)
    assert diversity_metric(np.full((4, 2), 0.3)) == 0.0
    assert diversity_coefficient(0.0, 0.5) == 0.5
    assert diversity_coefficient(1.0, 0.5) == pytest.approx(0.5 * np.exp(-np.pi))
    assert diversity_coefficient(0.3, 0.0) == 0.0


def test_stall_rule():
    w, tol = 3, 1e-6
    flat = [2000.0] * 4
    assert _stalled(flat, [0.0] * 4, w, tol)
    assert not _stalled(flat[:3], [0.0] * 3, w, tol)            # needs more than W iterations
    moving = [2000.0, 1999.0, 1999.0, 1999.0]
    assert not _stalled(moving, [0.0] * 4, w, tol)
    # Relative change compares the best W iterations back with the latest one.
    tiny = [2000.0, 2000.0 - 1e-4, 2000.0 - 2e-4, 2000.0 - 1.5e-3]
    assert _stalled(tiny, [0.0] * 4, w, tol)
    assert not _stalled([*tiny[:3], 2000.0 - 3e-3], [0.0] * 4, w, tol)
    # Infeasible best: the violation must have stalled too.
    assert not _stalled(flat, [0.5, 0.4, 0.4, 0.4], w, tol)
    assert _stalled(flat, [0.4] * 4, w, tol)
    assert _stalled([np.inf] * 4, [np.inf] * 4, w, tol)


def test_status_consistent_with_stall_rule(dc_run):
    w = DEFAULT_CONFIG.pso.stall_iterations
    h = dc_run.history
    if dc_run.status == STATUS_CONVERGED:
        assert dc_run.iterations > w
        assert abs(h[-1 - w] - h[-1]) / max(1.0, abs(h[-1])) < DEFAULT_CONFIG.pso_rel_tol
        assert not _stalled(list(h[:-1]), list(dc_run.violation_history[:-1]), w,
                            DEFAULT_CONFIG.pso_rel_tol)
    else:
        assert dc_run.status == STATUS_MAX_ITERATIONS
        assert dc_run.iterations == DEFAULT_CONFIG.pso_iterations


def test_max_iterations_with_small_budget(doe_pair):
    cfg = DEFAULT_CONFIG.replace(pso_particles=4, pso_iterations=3)
    r = solve_pso(*doe_pair, T_COL, "SC", cfg, seed=0)
    assert r.status == STATUS_MAX_ITERATIONS
    assert (r.iterations, r.evaluations) == (3, 12)
    assert r.wall_s > 0


def test_head_on_sc_infeasible_dc_feasible():
    s = BUILTIN["head-on"]
    p, v = s.positions_m, s.velocities_mps
    if designate(p[0], v[0], p[1], v[1]).swapped:
        p, v = p[::-1], v[::-1]
    t_col = detect(p[0], v[0], p[1], v[1]).t_col
    sc = solve_pso(p, v, t_col, "SC", seed=0)
    # Speed changes cannot widen the 0.5 m lateral miss of a head-on pair.
    assert not sc.feasible and sc.violation > 0
    assert sc.min_separation_m < DEFAULT_CONFIG.d_safe_m
    assert sc.min_separation_m == pytest.approx(0.5, abs=0.05)
    dc = solve_pso(p, v, t_col, "DC", seed=0)
    assert dc.feasible
    assert labels.label({"SC": sc.outcome(), "DC": dc.outcome()}) == "DC"


def test_ac_runs_within_bounds(doe_pair):
    cfg = DEFAULT_CONFIG.replace(pso_particles=4, pso_iterations=2)
    r = solve_pso(*doe_pair, T_COL, "ac", cfg, seed=1, record_swarm=True)
    lo, hi = attribute_bounds("AC", doe_pair[1])
    assert np.all((r.swarm_attribute >= lo) & (r.swarm_attribute <= hi))
    assert r.strategy == "AC" and r.energy_J.shape == (2,)


def test_errors(doe_pair):
    p, v = doe_pair
    with pytest.raises(ValueError, match="strategy"):
        solve_pso(p, v, T_COL, "XX")
    with pytest.raises(ValueError, match="positions_m"):
        solve_pso(np.vstack([p, p[:1] + 10.0]), np.vstack([v, v[:1]]), T_COL, "DC")
    with pytest.raises(ValueError, match="velocities_mps"):
        solve_pso(p, v[:, :1], T_COL, "DC")
    with pytest.raises(ValueError, match="positions_m"):
        solve_pso(np.full((2, 2), np.nan), v, T_COL, "DC")
    with pytest.raises(ValueError, match="t_col_s"):
        solve_pso(p, v, -1.0, "DC")
    with pytest.raises(ValueError, match="t_col_s"):
        solve_pso(p, v, True, "DC")
    with pytest.raises(ValueError, match="t_col_s"):
        solve_pso(p, v, 9.0, "DC")  # too late for the horizon
    for seed in (-1, 1.5, True):
        with pytest.raises(ValueError, match="seed"):
            solve_pso(p, v, T_COL, "DC", seed=seed)
    with pytest.raises(ValueError, match="config"):
        solve_pso(p, v, T_COL, "DC", config={"pso_particles": 20})
    with pytest.raises(ValueError, match="settings"):
        solve_pso(p, v, T_COL, "DC", settings="MDPSO")
    with pytest.raises(ValueError, match="inertia"):
        MdpsoSettings(inertia=1.2)
    with pytest.raises(ValueError, match="diversity_gain"):
        MdpsoSettings(diversity_gain=-0.1)
    with pytest.raises(ValueError, match="stall_iterations"):
        MdpsoSettings(stall_iterations=0)


@pytest.mark.slow
@pytest.mark.parametrize("strategy", ["SC", "DC"])
def test_near_grid_optimum_on_doe(strategy):
    """20 DoE encounters: feasibility agrees with the grid; where feasible, PSO ≤ grid + 0.01 %."""
    enc = sample_encounters(20, seed=7)
    for j in range(len(enc)):
        p = np.stack([enc.p_a[j], enc.p_b[j]])
        v = np.stack([enc.v_a[j], enc.v_b[j]])
        grid = _grid_optimum(p, v, strategy)
        r = solve_pso(p, v, T_COL, strategy, seed=0)
        assert r.feasible == grid.feasible(), j
        if grid.feasible():
            assert r.total_energy_J <= grid.energy_J * (1.0 + GRID_REL_TOL), j
