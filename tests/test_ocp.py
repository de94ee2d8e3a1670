"""The maneuver NLP (trace_ocp.optimize.ocp): problem statement, collocation, IPOPT, simulator
check."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.encounter import designate, detect
from trace_ocp.maneuvers.waypoints import Strategy, attribute_bounds, plan, t2_bounds
from trace_ocp.optimize.ocp import OcpSolution, solve_maneuver
from trace_ocp.optimize.ocp.collocation import CollocationSettings, get_solver
from trace_ocp.optimize.ocp.driver import SEPARATION_OUT_OF_REACH
from trace_ocp.optimize.ocp.problem import (
    ClosedLoop,
    ReciprocalRule,
    initial_state,
    minsnap_hermite_sym,
    phase_durations_sym,
    reference_sym,
    waypoints_sym,
)
from trace_ocp.scenario import BUILTIN
from trace_ocp.sim.flight import fly_outcomes, fly_plan, plan_trajectories
from trace_ocp.sim.quadrotor import simulate

D_SAFE = DEFAULT_CONFIG.d_safe_m
CONVERGED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


def _ordered(p: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    if designate(p[0], v[0], p[1], v[1]).swapped:
        p, v = p[::-1].copy(), v[::-1].copy()
    return p, v, float(detect(p[0], v[0], p[1], v[1]).t_col)


def _builtin(name: str) -> tuple[np.ndarray, np.ndarray, float]:
    sc = BUILTIN[name]
    return _ordered(sc.positions_m, sc.velocities_mps)


# The built-in near-parallel overtaking: 6 m/s catching up on 3 m/s with headings 20° apart
# (10° apart admits no feasible SC maneuver: a 60×60 grid of flights peaks at 1.99 m).
OVERTAKING_20 = _ordered(BUILTIN["overtaking"].positions_m, BUILTIN["overtaking"].velocities_mps)


def _random_encounter(rng: np.random.Generator, dim: int) -> tuple[np.ndarray, np.ndarray, float]:
    speeds = rng.uniform(2.0, 10.0, 2)
    heading = rng.uniform(0, 2 * np.pi, 2)
    v = np.stack([speeds * np.cos(heading), speeds * np.sin(heading)], axis=1)
    if dim == 3:
        v = np.concatenate([v, rng.uniform(-1, 1, (2, 1))], axis=1)
    p = rng.normal(scale=20.0, size=(2, dim))
    return p, v, float(rng.uniform(3.0, 5.5))


def _sx_eval(expr: object, *syms: object, values: tuple = ()) -> np.ndarray:
    return np.array(ca.Function("f", list(syms), [expr])(*values)).squeeze()


# ---------------------------------------------------------------------------------------------
# Problem statement against the numpy pipeline
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize(("strategy", "dim"), [("SC", 2), ("SC", 3), ("DC", 2), ("DC", 3),
                                               ("AC", 2), ("AC", 3)])
def test_symbolic_waypoints_equal_plan(strategy: str, dim: int) -> None:
    rng = np.random.default_rng(7)
    st = Strategy(strategy)
    for _ in range(5):
        p, v, t_col = _random_encounter(rng, dim)
        lo, hi = t2_bounds(t_col)
        alo, ahi = attribute_bounds(st, v)
        t2, value = rng.uniform(lo, hi), rng.uniform(alo, ahi)
        expect = plan(st, p, v, t_col, t2, value).waypoints_m[0]  # (2, 5, rdim)
        if st is Strategy.AC and dim == 2:
            p, v = np.pad(p, ((0, 0), (0, 1))), np.pad(v, ((0, 0), (0, 1)))
        signs = ReciprocalRule(st).signs(p, v)
        for u in range(2):
            got = np.array(ca.DM(waypoints_sym(st, ca.DM(p[u]).T, ca.DM(v[u]).T, t2, t_col,
                                               signs[u] * value)))
            np.testing.assert_allclose(got, expect[u], rtol=1e-13, atol=1e-11)


def _solve_hermite(durations: list[float], wp: np.ndarray, v0: np.ndarray) -> np.ndarray:
    """Knot derivatives solving the Hermite system (it is linear in them), and α."""
    dim = wp.shape[1]
    kd = ca.SX.sym("kd", 9, dim)
    resid, alpha = minsnap_hermite_sym(durations, ca.DM(wp), ca.DM(v0).T, ca.DM(v0).T, kd)
    f = ca.Function("f", [kd], [ca.vec(resid), alpha])
    jac = ca.Function("j", [kd], [ca.jacobian(ca.vec(resid), ca.vec(kd))])
    zero = np.zeros((9, dim))
    r0 = np.array(f(zero)[0]).ravel()
    sol = np.linalg.solve(np.array(jac(zero)), -r0).reshape(9, dim, order="F")
    return np.array(f(sol)[1]), np.array(f(sol)[0]).ravel()


@pytest.mark.parametrize("strategy", ["SC", "DC", "AC"])
def test_symbolic_reference_equals_numpy_minsnap(strategy: str) -> None:
    rng = np.random.default_rng(11)
    st = Strategy(strategy)
    p, v, t_col = _builtin("crossing")
    lo, hi = t2_bounds(t_col)
    alo, ahi = attribute_bounds(st, v)
    for t2, value in [(lo, ahi), *zip(rng.uniform(lo, hi, 4), rng.uniform(alo, ahi, 4),
                                      strict=True)]:
        pl = plan(st, p, v, t_col, t2, value)
        traj = plan_trajectories(pl)
        durations = list(np.diff(pl.times_s[0, 0]))
        for u in range(2):
            alpha, resid = _solve_hermite(durations, pl.waypoints_m[0, u], pl.v_start_mps[u])
            assert np.abs(resid).max() < 1e-9
            ref = traj.coefficients[u].reshape(alpha.shape)
            assert np.abs(alpha - ref).max() <= 1e-8 * np.abs(ref).max()
            # and the reference evaluation on a phase at a normalized time
            for k in range(4):
                s_norm = float(rng.uniform())
                t = pl.times_s[0, 0, k] + s_norm * durations[k]
                got = [np.array(ca.DM(x)).ravel()
                       for x in reference_sym(ca.DM(alpha), k, s_norm, durations[k])]
                want = traj[u].evaluate(np.array([t]), (0, 1, 2))[:, 0, :]
                for g, w_ in zip(got, want, strict=True):
                    np.testing.assert_allclose(g, w_, rtol=1e-9, atol=1e-8)


def test_phase_durations_follow_knots() -> None:
    h = phase_durations_sym(1.0, 5.0)
    assert h == [1.0, 4.0, 4.0, 3.0]


def test_initial_state_is_a_trim_of_the_simulator() -> None:
    p, v, _ = _builtin("crossing")
    x0 = initial_state(p, v)
    loop = ClosedLoop(DEFAULT_CONFIG)
    for u in range(2):
        p3, v3 = np.pad(p[u], (0, 1)), np.pad(v[u], (0, 1))
        xdot, _ = loop(ca.DM(x0[u]), ca.DM(p3), ca.DM(v3), ca.DM.zeros(3))
        xdot = np.array(xdot).ravel()
        np.testing.assert_allclose(xdot[:3], v3, atol=1e-12)
        assert np.abs(xdot[3:]).max() < 1e-10  # straight flight is an equilibrium
    # the simulator starts from the same state: its first samples match x0
    ref_p = (p[:, None, :] + v[:, None, :] * np.arange(241)[None, :, None] * 0.05)
    ref_p = np.pad(ref_p, ((0, 0), (0, 0), (0, 1)))[None]
    ref_v = np.broadcast_to(np.pad(v, ((0, 0), (0, 1)))[:, None, :], ref_p.shape[1:])[None]
    res = simulate(ref_p, ref_v, np.zeros_like(ref_p))
    np.testing.assert_allclose(res.euler_rad[0, :, 0, :2], x0[:, 6:8], atol=1e-15)


def test_integral_gain_adds_integral_states() -> None:
    cfg = DEFAULT_CONFIG.replace(gains=dataclasses.replace(DEFAULT_CONFIG.gains,
                                                           ki_pos_per_s3=0.5))
    loop = ClosedLoop(cfg)
    assert loop.nx == 15
    x = ca.DM.zeros(15)
    xdot, _ = loop(x, ca.DM([1.0, 2.0, 3.0]), ca.DM.zeros(3), ca.DM.zeros(3))
    np.testing.assert_allclose(np.array(xdot).ravel()[12:], [1.0, 2.0, 3.0])
    assert initial_state(*_builtin("crossing")[:2], cfg).shape == (2, 15)


# ---------------------------------------------------------------------------------------------
# Solutions
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def head_on_dc() -> tuple[OcpSolution, tuple]:
    enc = _builtin("head-on")
    return solve_maneuver(*enc, "DC"), enc


def test_head_on_dc_is_feasible_in_the_simulator(head_on_dc: tuple) -> None:
    sol, (p, v, t_col) = head_on_dc
    assert sol.success and sol.status == "Solve_Succeeded"
    assert sol.flown_feasible and sol.flown_separation_m >= D_SAFE
    # the reported numbers are the simulator's for the reported attributes
    res = fly_plan(plan("DC", p, v, t_col, sol.t2_s, sol.attribute), record=False)
    assert res.min_separation_m[0] == sol.flown_separation_m
    assert res.energy_J.sum() == sol.flown_energy_J
    assert 0 < sol.attribute < np.deg2rad(30.0)
    assert sol.separation_target_m >= D_SAFE


def test_optimum_satisfies_its_own_constraints(head_on_dc: tuple) -> None:
    sol, (p, v, t_col) = head_on_dc
    solver, _ = get_solver(Strategy.DC, 2)
    last = sol.starts[-1]
    params = solver.parameters(p, v, t_col)
    w0 = solver.initial_guess(p, v, t_col, last.start_t2_s, last.start_attribute, params)
    lo, hi = t2_bounds(t_col)
    alo, ahi = attribute_bounds("DC", v)
    raw = solver.solve(params, w0, (lo, hi), (alo, ahi), sol.separation_target_m,
                       sol.speed_target_mps)
    assert raw.success
    ev = solver.evaluate(raw.w, params)
    assert ev["separation_m"].min() >= sol.separation_target_m - 1e-6
    assert ev["speed_mps"].max() <= DEFAULT_CONFIG.v_max_mps + 1e-6
    assert np.abs(ev["eq_residual"]).max() < 1e-6
    t2, value = solver.attributes(raw.w, (lo, hi), (alo, ahi))
    assert lo <= t2 <= hi and alo <= value <= ahi
    assert abs(raw.objective_J - sol.model_energy_J) < 1e-3


def test_model_energy_close_to_simulator(head_on_dc: tuple) -> None:
    sol, _ = head_on_dc
    gap = abs(sol.model_energy_J - sol.flown_energy_J) / sol.flown_energy_J
    assert gap < 1e-4, gap
    assert sol.minsnap_error < 1e-6


def test_dc_beats_a_grid_of_flights(head_on_dc: tuple) -> None:
    """No feasible flight of a 30×30 (t2, φ) grid is cheaper than the optimum by > 0.1 %."""
    sol, (p, v, t_col) = head_on_dc
    lo, hi = t2_bounds(t_col)
    tt, aa = (x.ravel() for x in np.meshgrid(np.linspace(lo, hi, 30),
                                             np.linspace(0, np.deg2rad(30), 31)[1:],
                                             indexing="ij"))
    res = fly_plan(plan("DC", p, v, t_col, tt, aa), record=False)
    ok = (res.min_separation_m >= D_SAFE) & (res.max_speed_mps.max(axis=1) <= 15.0)
    best = res.energy_J.sum(axis=1)[ok].min()
    assert sol.flown_energy_J <= best * (1 + 1e-3)


def test_head_on_sc_cannot_separate() -> None:
    """Paper §5.1: SC cannot separate collinear head-on flights; the failure is reported."""
    enc = _builtin("head-on")
    sol = solve_maneuver(*enc, "SC", settings=CollocationSettings(ipopt=(("max_iter", 60),)))
    assert not sol.flown_feasible
    assert sol.flown_separation_m < D_SAFE
    assert not sol.success and sol.status != "Solve_Succeeded"


def test_out_of_reach_is_found_by_the_feasibility_phase() -> None:
    """Head-on SC: no seed flies feasible, so the largest separation is sought first; it is
    below d_safe, the energy NLP is not solved, and the point reported is that largest
    separation (the least violation, what constrained dominance ranks by)."""
    p, v, t_col = _builtin("head-on")
    sol = solve_maneuver(p, v, t_col, "SC")
    assert sol.status == SEPARATION_OUT_OF_REACH and not sol.success
    assert sol.phase == "separation"
    assert [r.kind for r in sol.starts] == ["separation"]
    assert sol.starts[0].status in CONVERGED
    solver, _ = get_solver(Strategy.SC, 2)
    params = solver.parameters(p, v, t_col)
    start = sol.starts[0]
    w0 = solver.initial_guess(p, v, t_col, start.start_t2_s, start.start_attribute, params)
    sep0 = solver.evaluate(w0, params)["separation_m"].min()
    assert sep0 <= sol.model_separation_m < D_SAFE  # climbed from its start, still short
    assert not sol.flown_feasible


def test_unconverged_feasibility_phase_reports_the_least_violation() -> None:
    """A feasibility phase stopped by its iteration limit found no feasible point: the energy
    NLP is not run from the same infeasible start, and the result is the less violating flight
    of the phase's last point and its start, with the phase's status."""
    from trace_ocp import labels

    p, v, t_col = _builtin("head-on")
    sol = solve_maneuver(p, v, t_col, "SC", settings=CollocationSettings(ipopt=(("max_iter", 3),)))
    assert [(r.kind, r.status) for r in sol.starts] == [
        ("separation", "Maximum_Iterations_Exceeded")]
    assert sol.status == "Maximum_Iterations_Exceeded" and not sol.success
    assert sol.phase == "separation" and not sol.flown_feasible
    start = sol.starts[0]
    candidates = [(start.start_t2_s, start.start_attribute), (start.t2_s, start.attribute)]
    assert any(np.allclose((sol.t2_s, sol.attribute), c, rtol=0.0, atol=1e-9)
               for c in candidates)
    violations = [labels.violation(*(x[0] for x in fly_outcomes("SC", p, v, t_col, t2, a)))
                  for t2, a in candidates]
    reported = labels.violation(sol.flown_energy_J, sol.flown_separation_m,
                                sol.flown_max_speed_mps)
    assert reported == pytest.approx(min(violations), rel=1e-9)


def test_infeasible_start_reaches_the_same_optimum() -> None:
    """A start that flies infeasible goes through the feasibility phase, then the energy NLP
    from its point: the optimum is the one the seeded solve finds."""
    p, v, t_col = OVERTAKING_20
    lo = t2_bounds(t_col)[0]
    alo, ahi = attribute_bounds(Strategy.SC, v)
    start = (lo, alo + 0.2 * (ahi - alo))
    flown = fly_plan(plan(Strategy.SC, p, v, t_col, *start), record=False)
    assert flown.min_separation_m[0] < D_SAFE  # the start itself is infeasible
    seeded = solve_maneuver(p, v, t_col, "SC")
    sol = solve_maneuver(p, v, t_col, "SC", starts=[start])
    assert [r.kind for r in sol.starts][:2] == ["separation", "start"]
    assert sol.success and sol.phase == "energy" and sol.flown_feasible
    assert abs(sol.flown_energy_J - seeded.flown_energy_J) <= 1e-5 * seeded.flown_energy_J


def test_overtaking_sc_is_feasible() -> None:
    sol = solve_maneuver(*OVERTAKING_20, "SC")
    assert sol.success, sol.status
    assert sol.flown_feasible and sol.flown_separation_m >= D_SAFE
    assert sol.attribute > 0


# DoE encounter 89 of seed 2024 (171°, 8.8 and 8.5 m/s): SC near head-on, where a speed change
# buys separation slowly (~49 J/m).
NEAR_HEAD_ON_SC = _ordered(np.array([[-41.566, -14.673], [37.369, 20.23]]),
                           np.array([[8.353, 2.79], [-7.514, -3.901]]))


def test_costly_separation_surplus_is_trimmed(monkeypatch: pytest.MonkeyPatch) -> None:
    """A first solve that asks for 25 cm above d_safe leaves ~22 cm of flown surplus here,
    which costs 0.5 % of the energy: the multipliers price it, and re-solves with the target
    lowered by the surplus fly within a few millimetres of d_safe. On crossing DC the surplus is
    cheap; any trim there must still fly feasible and cost no more."""
    from trace_ocp.optimize.ocp import collocation
    from trace_ocp.optimize.ocp.driver import MAX_TRIMS, TRIM_KEEP_M

    monkeypatch.setattr(collocation, "SEPARATION_MARGIN_M", 0.25)
    first = solve_maneuver(*NEAR_HEAD_ON_SC, "SC", feasibility_rounds=0)
    sol = solve_maneuver(*NEAR_HEAD_ON_SC, "SC")
    assert first.flown_feasible and first.flown_separation_m - D_SAFE > 0.2
    kinds = [r.kind for r in sol.starts]
    assert kinds[0] == "start" and 1 <= kinds.count("refine") <= MAX_TRIMS + 1
    assert sol.success and sol.flown_feasible
    assert D_SAFE - 1e-6 <= sol.flown_separation_m < D_SAFE + TRIM_KEEP_M + 0.01
    assert sol.flown_energy_J < first.flown_energy_J * (1 - 4e-3)
    assert sol.separation_target_m < first.separation_target_m
    crossing_first = solve_maneuver(*_builtin("crossing"), "DC", feasibility_rounds=0)
    crossing = solve_maneuver(*_builtin("crossing"), "DC")
    assert crossing.flown_feasible
    assert crossing.flown_energy_J <= crossing_first.flown_energy_J


@pytest.mark.parametrize("transcription", ["collocation", "shooting"])
def test_warm_re_solve_reaches_the_cold_optimum_in_fewer_iterations(transcription: str) -> None:
    """The driver's refine rounds re-solve from the previous optimum with its multipliers
    (ipopt.WARM_START_OPTIONS). Against a cold re-solve from the same point: with the
    separation target unchanged, the same optimum in fewer iterations (collocation 6 against
    8, shooting 5 against 20); with it moved 2 cm, the same optimum in about as many
    (collocation 7 against 6, shooting 15 against 17, with the IEEE-compiled simulator)."""
    from trace_ocp.maneuvers.waypoints import reciprocal_problem
    from trace_ocp.optimize.ocp.transcription import transcribe

    p, v, t_col = NEAR_HEAD_ON_SC
    solver, _ = transcribe(transcription, reciprocal_problem(p, v, t_col, "SC"),
                           DEFAULT_CONFIG)
    params = solver.parameters(p, v, t_col)
    t2_lim, a_lim = t2_bounds(t_col), attribute_bounds("SC", v)
    w0 = solver.initial_guess(p, v, t_col, t2_lim[0], 0.5 * a_lim[1], params)
    first = solver.solve(params, w0, t2_lim, a_lim, D_SAFE + 0.01, DEFAULT_CONFIG.v_max_mps)
    assert first.status in CONVERGED
    same = solver.solve(params, first.w, t2_lim, a_lim, D_SAFE + 0.01,
                        DEFAULT_CONFIG.v_max_mps, warm=first)
    same_cold = solver.solve(params, first.w, t2_lim, a_lim, D_SAFE + 0.01,
                             DEFAULT_CONFIG.v_max_mps)
    assert same.status in CONVERGED and same.iterations < same_cold.iterations
    assert same.objective_J == pytest.approx(first.objective_J, rel=1e-7)
    target = D_SAFE + 0.03
    cold = solver.solve(params, first.w, t2_lim, a_lim, target, DEFAULT_CONFIG.v_max_mps)
    warm = solver.solve(params, first.w, t2_lim, a_lim, target, DEFAULT_CONFIG.v_max_mps,
                        warm=first)
    assert cold.status in CONVERGED and warm.status in CONVERGED
    assert warm.objective_J == pytest.approx(cold.objective_J, rel=1e-7)
    assert warm.objective_J > first.objective_J  # more separation costs energy
    assert warm.iterations <= cold.iterations + 1
    assert solver.attributes(warm.w, t2_lim, a_lim) == pytest.approx(
        solver.attributes(cold.w, t2_lim, a_lim), rel=1e-5, abs=1e-7)


def test_results_are_deterministic() -> None:
    enc = _builtin("crossing")
    a = solve_maneuver(*enc, "DC")
    b = solve_maneuver(*enc, "DC")
    for f in ("t2_s", "attribute", "model_energy_J", "status", "iterations", "flown_energy_J",
              "flown_separation_m", "separation_target_m"):
        assert getattr(a, f) == getattr(b, f), f


def test_ipopt_failure_is_reported() -> None:
    enc = _builtin("crossing")
    sol = solve_maneuver(*enc, "DC", settings=CollocationSettings(ipopt=(("max_iter", 1),)))
    assert not sol.success
    assert sol.status == "Maximum_Iterations_Exceeded"
    assert all(r.status == "Maximum_Iterations_Exceeded" for r in sol.starts)
    assert all(r.kind == "start" for r in sol.starts)  # no refinement of a failed solve


def test_explicit_starts() -> None:
    p, v, t_col = _builtin("crossing")
    sol = solve_maneuver(p, v, t_col, "DC", starts=[(1.0, np.deg2rad(8.0))])
    assert sol.starts[0].start_t2_s == 1.0 and sol.starts[0].kind == "start"
    assert sum(r.kind == "start" for r in sol.starts) == 1
    with pytest.raises(ValueError, match="starts"):
        solve_maneuver(p, v, t_col, "DC", starts=[(100.0, 0.1)])


def test_bad_input_names_the_argument() -> None:
    p, v, t_col = _builtin("crossing")
    with pytest.raises(ValueError, match="strategy"):
        solve_maneuver(p, v, t_col, "XX")
    with pytest.raises(ValueError, match="t_col_s"):
        solve_maneuver(p, v, -1.0, "DC")
    with pytest.raises(ValueError, match="t_col_s"):
        solve_maneuver(p, v, 9.0, "DC")
    with pytest.raises(ValueError, match="positions_m"):
        solve_maneuver(p[:, :1], v[:, :1], t_col, "DC")
    with pytest.raises(ValueError, match="positions_m"):
        solve_maneuver(np.zeros((3, 2)), np.ones((3, 2)), t_col, "DC")
    with pytest.raises(ValueError, match="velocities_mps"):
        solve_maneuver(p, np.full((2, 2), np.nan), t_col, "DC")
    with pytest.raises(ValueError, match="transcription"):
        solve_maneuver(p, v, t_col, "DC", transcription="magic")


def test_impossible_separation_is_reported() -> None:
    cfg = DEFAULT_CONFIG.replace(d_safe_m=200.0)
    sol = solve_maneuver(*_builtin("crossing"), "DC", cfg)
    assert not sol.success and not sol.flown_feasible
    assert sol.status == SEPARATION_OUT_OF_REACH


@pytest.mark.slow
def test_3d_ac_head_on() -> None:
    p, v, t_col = _builtin("head-on")
    p3, v3 = np.pad(p, ((0, 0), (0, 1))), np.pad(v, ((0, 0), (0, 1)))
    sol = solve_maneuver(p3, v3, t_col, "AC")
    assert sol.success and sol.flown_feasible
