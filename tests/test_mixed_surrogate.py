"""The per-UAV surrogate of the N-UAV mixed maneuver against real flights, its derivatives
against finite differences, the lockstep SLSQP against scipy's minimize, and the
enumeration's bookkeeping (every combination solved, the result flown again)."""

import numpy as np
import pytest

from trace_ocp.config import MixedSettings
from trace_ocp.maneuvers.mixed import straight_codes_like
from trace_ocp.optimize.flown.mixed import (
    CombinationNlp,
    combinations,
    latin_hypercube,
    solve_enumeration,
)
from trace_ocp.optimize.flown.mixed_surrogate import SurrogateNlp, build_surrogate, solve_lockstep
from trace_ocp.scenario import BUILTIN
from trace_ocp.sim.mixed import evaluate, mixed_problem

SC, DC = 0, 1
# Surrogate against flights at random off-grid points with the attribute in the central
# half of its range (measured on the paper's 4-UAV case with the default 7 × 7 grid: SC
# energy within 0.11 %, separations within 0.02 m; DC energy within 2e-5, separations within
# 1.2 mm, peak speed within 1e-3 m/s); the bounds below are about twice that.
TOLERANCE = {SC: {"energy_rel": 3e-3, "separation_m": 0.05},
             DC: {"energy_rel": 1e-4, "separation_m": 5e-3, "speed_mps": 5e-3}}
NEAR_M = 6.0  # separations compared only below this (the constraint's neighbourhood)


@pytest.fixture(scope="module")
def four():
    s = BUILTIN["paper-4uav"]
    return mixed_problem(s.positions_m, s.velocities_mps)


@pytest.fixture(scope="module")
def surrogate(four):
    return build_surrogate(four)


def test_surrogate_matches_real_flights_off_grid(four, surrogate):
    rng = np.random.default_rng(0)
    m = four.moving_index.size
    assert surrogate.lost_flights == 0
    assert surrogate.flights == 2 * m * 7 * 7
    for code, tol in TOLERANCE.items():
        combo = np.full(m, code)
        codes = straight_codes_like(four, combo)
        z = rng.random((40, 2 * m))
        z[:, 1::2] = 0.25 + 0.5 * z[:, 1::2]
        t2, attr = CombinationNlp(four, codes).physical(z)
        flown = evaluate(four, np.broadcast_to(codes, t2.shape), t2, attr)
        values, _ = surrogate.evaluate_many(z, combo, with_jac=False)
        rel = np.abs(values[:, :m] - flown.energy_J) / flown.energy_J
        assert rel.max() < tol["energy_rel"]
        sep = flown.pair_separation_m
        near = sep < NEAR_M
        assert near.sum() > 50
        assert np.abs(values[:, 2 * m:] - sep)[near].max() < tol["separation_m"]
        if "speed_mps" in tol:
            assert np.abs(values[:, m:2 * m] - flown.max_speed_mps).max() < tol["speed_mps"]


def test_surrogate_interpolates_its_grid_flights(four, surrogate):
    """At a grid node the B-spline is the flight itself (up to rounding)."""
    m = four.moving_index.size
    combo = np.array([DC, SC, DC, SC])
    codes = straight_codes_like(four, combo)
    z = np.array([[1 / 6, 4 / 6] * m])  # grid nodes of the default 7 × 7 grid
    t2, attr = CombinationNlp(four, codes).physical(z)
    flown = evaluate(four, codes[None], t2, attr)
    values, _ = surrogate.evaluate_many(z, combo, with_jac=False)
    np.testing.assert_allclose(values[0, :m], flown.energy_J[0], rtol=1e-9)
    np.testing.assert_allclose(values[0, m:2 * m], flown.max_speed_mps[0], rtol=1e-9)


def test_surrogate_jacobian_matches_finite_differences(four, surrogate):
    rng = np.random.default_rng(1)
    m = four.moving_index.size
    step = 1e-6
    for combo in (np.array([SC, DC, SC, DC]), np.full(m, DC)):
        z = 0.2 + 0.6 * rng.random(2 * m)
        _, jac = surrogate.evaluate(z, combo)
        fd = np.empty_like(jac)
        for k in range(2 * m):
            e = np.zeros(2 * m)
            e[k] = step
            fd[:, k] = (surrogate.evaluate(z + e, combo)[0]
                        - surrogate.evaluate(z - e, combo)[0]) / (2 * step)
        np.testing.assert_allclose(jac, fd, rtol=1e-4, atol=1e-4 * np.abs(jac).max())


def test_lockstep_equals_sequential_minimize(four, surrogate):
    m = four.moving_index.size
    seeds = latin_hypercube(16, 2 * m, 0)
    combos = np.array([c[four.moving_index] for c in combinations(four)])[:6]
    starts = np.array([seeds[SurrogateNlp(surrogate, c).rank_seeds(seeds)[0]] for c in combos])
    z, iterations = solve_lockstep(surrogate, combos, starts)
    for k, c in enumerate(combos):
        ref, nit = SurrogateNlp(surrogate, c).solve(starts[k],
                                                    surrogate.settings.surrogate_max_iter)
        np.testing.assert_array_equal(z[k], ref)
        assert iterations[k] == nit


def test_feasibility_phase_raises_the_smallest_separation(four, surrogate):
    m = four.moving_index.size
    combo = np.full(m, DC)
    seeds = latin_hypercube(16, 2 * m, 0)
    rank = SurrogateNlp(surrogate, combo).rank_seeds(seeds)
    start = seeds[rank[[0, -1]]]  # the best and the worst seed
    z, _ = solve_lockstep(surrogate, np.stack([combo, combo]), start, separation=True)
    for k in range(2):
        before, after = (surrogate.evaluate(x, combo)[0][2 * m:].min() for x in (start[k], z[k]))
        assert after >= min(before, four.config.d_safe_m)
    assert surrogate.evaluate(z[0], combo)[0][2 * m:].min() >= four.config.d_safe_m


def test_enumeration_solves_every_combination_and_reports_a_flown_point(four):
    res = solve_enumeration(four)
    table = res.details["per_combination"]
    assert res.details["combinations"] == len(table) == 2 ** 4
    assert len({row["strategies"] for row in table}) == 16
    assert all(np.isfinite(row["surrogate_energy_J"]) and np.isfinite(row["energy_J"])
               for row in table)
    # The reported outcome is the assignment flown again, here per UAV and paired.
    a = res.assignment
    out = evaluate(four, a.codes()[None], np.array(a.t2_s)[None], np.array(a.attribute)[None])
    np.testing.assert_array_equal(out.energy_J[0], res.uav_energy_J)
    np.testing.assert_array_equal(out.pair_separation_m[0], res.pair_separation_m)
    # The winner is the best flown point of the table.
    best = min(table, key=lambda row: (row["violation"], row["energy_J"]))
    assert res.energy_J == pytest.approx(best["energy_J"], rel=1e-12)


def test_surrogate_settings_refusals_name_the_field():
    for name, value in (("surrogate_grid_t2", 3), ("surrogate_stride", 0),
                        ("surrogate_window_slack_m", -1.0), ("surrogate_starts", 0),
                        ("polish_step_tol", -1.0)):
        with pytest.raises(ValueError, match=name):
            MixedSettings(**{name: value})


def test_lockstep_without_scipys_core_runs_minimize_per_run(four, surrogate, monkeypatch):
    """The fallback for a scipy without the private SLSQP core gives the same points."""
    from trace_ocp.optimize.flown import lockstep

    m = four.moving_index.size
    seeds = latin_hypercube(8, 2 * m, 1)
    combos = np.array([c[four.moving_index] for c in combinations(four)])[:3]
    starts = seeds[:3]
    for separation in (False, True):
        z, iterations = solve_lockstep(surrogate, combos, starts, separation=separation)
        monkeypatch.setattr(lockstep, "_slsqp_step", None)
        z_seq, it_seq = solve_lockstep(surrogate, combos, starts, separation=separation)
        monkeypatch.undo()
        np.testing.assert_allclose(z_seq, z, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(it_seq, iterations)


def test_a_changed_private_core_falls_back_on_minimize(monkeypatch):
    """scipy's SLSQP core is private API: one that raises or computes something else is not
    used (checked once per core), and the enumeration runs one minimize() per NLP instead."""
    from trace_ocp.optimize.flown import lockstep

    assert lockstep.lockstep_available() == (lockstep._slsqp_step is not None)

    def raises(*args):
        raise TypeError("slsqp() takes 12 positional arguments")

    def does_nothing(state, *args):
        state["mode"] = 0  # "converged" at the start

    for broken in (raises, does_nothing):
        monkeypatch.setattr(lockstep, "_slsqp_step", broken)
        assert not lockstep.lockstep_available()
    monkeypatch.setattr(lockstep, "_slsqp_step", None)
    assert not lockstep.lockstep_available()
