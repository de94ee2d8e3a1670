"""The minimum-snap bump family (trace_ocp.maneuvers.bump): profile, reference, reciprocity, flight,
validation, and its optimizers (IPOPT, PSO) against a grid."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from trace_ocp.config import DEFAULT_BUMP_SETTINGS, DEFAULT_CONFIG, BumpSettings
from trace_ocp.doe import sample_encounters
from trace_ocp.maneuvers import bump
from trace_ocp.optimize.flown.bump import solve_bump_ipopt
from trace_ocp.optimize.oracle.bump import grid_unit, solve_bump_oracle
from trace_ocp.optimize.pso.bump import solve_bump_pso
from trace_ocp.sim import bump as sim_bump
from trace_ocp.sim.flight import inner_times_s, straight_reference

T2, T_PEAK, T_END = 0.1, 4.3, 11.2
# Flown distance off the original path and schedule at t_H (m) that the family guarantees:
# measured ≤ 1.0 mm on the 100 compared optima (docs/maneuvers.md); 5 mm leaves room.
OFF_PATH_TOL_M = 5e-3


def _states(i: int) -> tuple[np.ndarray, np.ndarray]:
    e = sample_encounters(6, 3)
    return np.stack([e.p_a[i], e.p_b[i]]), np.stack([e.v_a[i], e.v_b[i]])


@pytest.fixture(scope="module")
def problem() -> bump.BumpProblem:
    return sim_bump.bump_problem(*_states(0))


# ----------------------------------------------------------------------------------------------
# The profile
# ----------------------------------------------------------------------------------------------

def test_profile_is_exactly_zero_outside_the_bump() -> None:
    t = np.concatenate([np.linspace(0.0, T2, 50), np.linspace(T_END, 12.0, 50)])
    for order in range(4):
        assert np.all(bump.profile(t, T2, T_PEAK, T_END, order) == 0.0)
    # The snap jumps at the knots themselves (β is C³), and is zero strictly outside.
    strictly = (t < T2) | (t > T_END)
    assert np.all(bump.profile(t[strictly], T2, T_PEAK, T_END, 4) == 0.0)
    inside = np.linspace(T2, T_END, 1001)[1:-1]
    assert np.all(bump.profile(inside, T2, T_PEAK, T_END) > 0.0)
    assert bump.profile(T_PEAK, T2, T_PEAK, T_END) == 1.0


def test_smoothstep_closed_form_knot_values() -> None:
    # s(0) = 0, s(1) = 1 and s', s'', s''' vanish at both ends, exactly (closed form).
    assert bump.smoothstep7(0.0) == 0.0 and bump.smoothstep7(1.0) == 1.0
    for order in (1, 2, 3):
        assert bump.smoothstep7(0.0, order) == 0.0
        assert bump.smoothstep7(1.0, order) == 0.0
    # The snap does not vanish: s''''(0) = 840, s''''(1) = −840 (β is C³, not C⁴).
    assert bump.smoothstep7(0.0, 4) == 840.0 and bump.smoothstep7(1.0, 4) == -840.0


@pytest.mark.parametrize("knot", [T2, T_PEAK, T_END])
def test_profile_is_c3_at_the_knots(knot: float) -> None:
    eps = 1e-9
    for order in (1, 2, 3):
        left = bump.profile(knot - eps, T2, T_PEAK, T_END, order)
        right = bump.profile(knot + eps, T2, T_PEAK, T_END, order)
        at = bump.profile(knot, T2, T_PEAK, T_END, order)
        assert at == 0.0
        assert abs(left) < 1e-6 and abs(right) < 1e-6
    value = [bump.profile(knot + s, T2, T_PEAK, T_END) for s in (-eps, eps)]
    assert abs(value[0] - value[1]) < 1e-12


def test_profile_derivatives_match_finite_differences() -> None:
    t = np.linspace(0.0, 12.0, 120001)
    for order in range(4):
        b = bump.profile(t, T2, T_PEAK, T_END, order)
        db = bump.profile(t, T2, T_PEAK, T_END, order + 1)
        numeric = np.gradient(b, t)
        scale = max(1.0, float(np.abs(db).max()))
        # Away from the knots, where the snap (order 4) jumps.
        away = np.min(np.abs(t[:, None] - np.array([T2, T_PEAK, T_END])), axis=1) > 1e-3
        assert np.abs(numeric - db)[away].max() < 1e-4 * scale


# ----------------------------------------------------------------------------------------------
# Reference, reciprocity, flight
# ----------------------------------------------------------------------------------------------

def test_reference_is_the_straight_path_outside_the_bump(problem: bump.BumpProblem) -> None:
    t = inner_times_s(problem.config)
    x = np.array([[T_PEAK, T_END, 2.5, 0.3]])
    ref = bump.bump_reference(problem, x, t)
    straight = straight_reference(problem.positions_m, problem.velocities_mps,
                                  problem.config, t)
    outside = (t <= T2) | (t >= T_END)
    np.testing.assert_array_equal(ref.pos_m[0][:, outside], straight.pos_m[0][:, outside])
    np.testing.assert_array_equal(ref.vel_mps[0][:, outside], straight.vel_mps[0][:, outside])
    assert np.all(ref.acc_mps2[0][:, outside] == 0.0)
    # The largest offset is at the peak, split σ : 1 − σ between A and B.
    gap = np.linalg.norm(ref.pos_m[0] - straight.pos_m[0], axis=-1).max(axis=1)
    a = problem.a_index
    np.testing.assert_allclose(gap[a], 0.3 * 2.5, rtol=1e-12)
    np.testing.assert_allclose(gap[1 - a], 0.7 * 2.5, rtol=1e-12)


def test_miss_rule_pushes_the_relative_path_apart(problem: bump.BumpProblem) -> None:
    a, b = problem.a_index, 1 - problem.a_index
    n = problem.directions[a]
    np.testing.assert_array_equal(problem.directions[b], -n)
    w = problem.velocities_mps[a] - problem.velocities_mps[b]
    r = problem.positions_m[a] - problem.positions_m[b]
    assert abs(n @ w) < 1e-12 * np.linalg.norm(w)  # normal to the relative velocity
    assert n @ r > 0.0  # on the side of the miss
    x = np.array([[5.8, 12.0, lat, 0.5] for lat in (0.0, 1.0, 2.0, 3.0)])
    sep = sim_bump.outcomes(problem, x).min_separation_m
    assert np.all(np.diff(sep) > 0.9)  # about a metre of separation per metre of offset


@pytest.mark.parametrize("direction", ["miss", "left", "dc"])
@pytest.mark.parametrize("case", ["doe", "head_on", "parallel"])
def test_swapping_the_uavs_gives_the_same_maneuver(case: str, direction: str) -> None:
    if case == "doe":
        p, v = _states(1)
    elif case == "head_on":  # exact tie: zero miss, opposite headings
        p, v = np.array([[-20.0, 0.0], [20.0, 0.0]]), np.array([[5.0, 0.0], [-5.0, 0.0]])
    else:  # zero relative velocity: side by side at the same velocity
        p, v = np.array([[0.0, 0.0], [0.0, 1.0]]), np.array([[5.0, 0.0], [5.0, 0.0]])
    settings = dataclasses.replace(DEFAULT_BUMP_SETTINGS, direction=direction)
    one = sim_bump.bump_problem(p, v, settings=settings)
    two = sim_bump.bump_problem(p[::-1], v[::-1], settings=settings)
    assert one.a_index == 1 - two.a_index
    np.testing.assert_array_equal(one.directions, two.directions[::-1])
    x = np.array([[T_PEAK, T_END, 2.0, 0.3], [6.0, 12.0, 3.0, 0.9]])
    r1, r2 = bump.bump_reference(one, x), bump.bump_reference(two, x)
    for f in ("pos_m", "vel_mps", "acc_mps2"):
        np.testing.assert_array_equal(getattr(r1, f), getattr(r2, f)[:, ::-1])
    f1, f2 = sim_bump.fly_bump(one, x), sim_bump.fly_bump(two, x)
    np.testing.assert_array_equal(f1.energy_J, f2.energy_J[:, ::-1])
    np.testing.assert_array_equal(f1.max_speed_mps, f2.max_speed_mps[:, ::-1])
    # The simulator's between-sample separation refinement works on r = p_0 − p_1, whose
    # sign flips with the order: equal to rounding, not bit for bit (the maneuver is).
    np.testing.assert_allclose(f1.min_separation_m, f2.min_separation_m, rtol=1e-14)


def test_dc_direction_is_the_left_of_the_relative_velocity_on_either_side() -> None:
    """"dc" pushes r = p_A − p_B along left(v_A − v_B) whatever the miss, "miss" along the
    side of the miss: the same on one side, opposite on the other."""
    sides = set()
    for miss in (1.0, -1.0):
        p = np.array([[-20.0, miss], [20.0, 0.0]])
        v = np.array([[5.0, 0.0], [-5.0, 0.0]])
        a, dirs = bump.offset_directions(bump.lift_planar(p), bump.lift_planar(v), "dc")
        _, along_miss = bump.offset_directions(bump.lift_planar(p), bump.lift_planar(v))
        w = v[a] - v[1 - a]
        # An independent normalisation of left(w): to rounding.
        np.testing.assert_allclose(dirs[a, :2], np.array([-w[1], w[0]]) / np.hypot(*w),
                                   rtol=0, atol=1e-15)
        np.testing.assert_array_equal(dirs[1 - a], -dirs[a])
        on_dc_side = bool(dirs[a, :2] @ (p[a] - p[1 - a]) > 0)
        sides.add(on_dc_side)
        np.testing.assert_array_equal(along_miss, dirs if on_dc_side else -dirs)
    assert sides == {True, False}


def test_flight_returns_to_path_and_schedule(problem: bump.BumpProblem) -> None:
    x = np.array([[5.8, 12.0, 3.0, 0.5], [4.0, 9.0, 4.0, 0.0], [2.0, 10.5, 2.0, 1.0]])
    flight = sim_bump.fly_bump(problem, x, record=True)
    assert np.all(sim_bump.off_path_m(problem, flight) < OFF_PATH_TOL_M)
    assert not flight.lost_control.any()


def test_energy_grows_with_the_offset(problem: bump.BumpProblem) -> None:
    x = np.array([[5.8, 12.0, lat, 0.5] for lat in (0.0, 1.0, 2.0)])
    inc = sim_bump.energy_increase_pct(problem, sim_bump.outcomes(problem, x).energy_J)
    assert abs(inc[0]) < 1e-9  # no offset: the straight flight, bit for bit up to rounding
    assert 0.0 < inc[1] < inc[2]


# ----------------------------------------------------------------------------------------------
# Validation
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize(("kwargs", "field"), [
    ({"t_peak_s": float("nan")}, "t_peak_s"),
    ({"t_peak_s": 0.0}, "t_peak_s"),
    ({"t_end_s": 4.0}, "t_end_s"),
    ({"lateral_m": -1.0}, "lateral_m"),
    ({"lateral_m": "2"}, "lateral_m"),
    ({"split": 1.5}, "split"),
    ({"split": True}, "split"),
])
def test_bad_params_raise_naming_the_field(kwargs: dict, field: str) -> None:
    good = {"t_peak_s": 5.0, "t_end_s": 12.0, "lateral_m": 2.0, "split": 0.5}
    with pytest.raises(ValueError, match=rf"^{field}:"):
        bump.BumpParams(**{**good, **kwargs})


def test_box_check_names_the_field(problem: bump.BumpProblem) -> None:
    with pytest.raises(ValueError, match=r"^t_end_s:"):
        problem.check(bump.BumpParams(5.0, 8.0, 2.0, 0.5))
    with pytest.raises(ValueError, match=r"^lateral_m:"):
        problem.check(bump.BumpParams(5.0, 12.0, 99.0, 0.5))
    assert problem.check(bump.BumpParams(5.0, 12.0, 2.0, 0.5)).split == 0.5


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"direction": "up"}, "direction"),
    ({"lateral_max_m": 0.0}, "lateral_max_m"),
    ({"split_min": 0.6, "split_max": 0.4}, "split_max"),
    ({"oracle_grid": (1, 2, 3, 4)}, "oracle_grid"),
    ({"seed_points": 0}, "seed_points"),
    ({"fd_step_unit": 0.5}, "fd_step_unit"),
])
def test_bad_settings_raise_naming_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=rf"^{field}:"):
        BumpSettings(**kwargs)


def test_bad_problems_raise_naming_the_argument() -> None:
    p, v = _states(0)
    with pytest.raises(ValueError, match=r"^positions_m:"):
        sim_bump.bump_problem(np.vstack([p, p[:1] + 5.0]), np.vstack([v, v[:1]]))
    with pytest.raises(ValueError, match=r"^settings:"):
        sim_bump.bump_problem(p, v, settings=object())
    with pytest.raises(ValueError, match=r"^end_window_s:"):
        sim_bump.bump_problem(p, v, settings=BumpSettings(end_window_s=11.0))
    with pytest.raises(ValueError, match=r"^problem:"):
        solve_bump_ipopt(object())
    with pytest.raises(ValueError, match=r"^seed:"):
        solve_bump_pso(sim_bump.bump_problem(p, v), seed=-1)


def test_settings_are_not_in_the_config_digest() -> None:
    # The bump's settings live beside TraceConfig: its digest (store and cache identity) holds.
    assert not any(f.name.startswith("bump") for f in dataclasses.fields(DEFAULT_CONFIG))


# ----------------------------------------------------------------------------------------------
# Optimizers
# ----------------------------------------------------------------------------------------------

def _grid_best(problem: bump.BumpProblem, points: tuple[int, ...]) -> tuple[float, float]:
    grid = problem.physical(grid_unit(points))
    viol, energy = sim_bump.outcomes(problem, grid).sort_key(problem.config)
    k = int(np.lexsort((energy, viol))[0])
    return float(viol[k]), float(energy[k])


def test_ipopt_beats_a_grid(problem: bump.BumpProblem) -> None:
    res = solve_bump_ipopt(problem)
    assert res.feasible(problem.config)
    assert res.min_separation_m >= problem.config.d_safe_m
    viol, energy = _grid_best(problem, (4, 3, 9, 5))
    assert viol == 0.0 and res.energy_J <= energy
    assert res.params.t_end_s == pytest.approx(problem.config.horizon_s, abs=1e-3)


def test_pso_is_seeded_and_reproducible(problem: bump.BumpProblem) -> None:
    one, two = solve_bump_pso(problem, seed=3), solve_bump_pso(problem, seed=3)
    np.testing.assert_array_equal(one.params.array(), two.params.array())
    assert one.energy_J == two.energy_J and one.iterations == two.iterations
    assert one.evaluations == one.iterations * problem.config.pso_particles
    assert one.feasible(problem.config)


@pytest.mark.slow
@pytest.mark.parametrize("i", [2, 4])
def test_ipopt_against_the_dense_grid_oracle(i: int) -> None:
    problem = sim_bump.bump_problem(*_states(i))
    ipopt, oracle = solve_bump_ipopt(problem), solve_bump_oracle(problem)
    assert ipopt.feasible(problem.config) == oracle.feasible(problem.config)
    # compare.py's gap: % of the oracle's energy; issue #14's target 0.01 %.
    assert 100.0 * (ipopt.energy_J - oracle.energy_J) / oracle.energy_J <= 0.01
    # and the oracle is no worse than a plain dense grid
    viol, energy = _grid_best(problem, (6, 4, 25, 9))
    assert (oracle.violation(problem.config), oracle.energy_J) <= (viol, energy)
