"""Single shooting (trace_ocp.optimize.ocp.shooting): the second transcription of the same maneuver
NLP."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.encounter import designate, detect
from trace_ocp.maneuvers.waypoints import Strategy, attribute_bounds, plan, t2_bounds
from trace_ocp.optimize.ocp import OcpSolution, solve_maneuver
from trace_ocp.optimize.ocp.collocation import CollocationSettings
from trace_ocp.optimize.ocp.driver import SEPARATION_OUT_OF_REACH
from trace_ocp.optimize.ocp.shooting import (
    SEPARATION_MARGIN_M,
    ShootingSettings,
    get_solver,
    steps_per_phase,
)
from trace_ocp.scenario import BUILTIN
from trace_ocp.sim.flight import fly_plan

D_SAFE = DEFAULT_CONFIG.d_safe_m
V_MAX = DEFAULT_CONFIG.v_max_mps


def _builtin(name: str) -> tuple[np.ndarray, np.ndarray, float]:
    sc = BUILTIN[name]
    p, v = sc.positions_m, sc.velocities_mps
    if designate(p[0], v[0], p[1], v[1]).swapped:
        p, v = p[::-1].copy(), v[::-1].copy()
    return p, v, float(detect(p[0], v[0], p[1], v[1]).t_col)


@pytest.mark.parametrize("t_col", [1.0, 3.7, DEFAULT_CONFIG.t_col_doe_s, 6.0])
def test_steps_never_longer_than_the_bound(t_col: float) -> None:
    settings = ShootingSettings()
    steps = steps_per_phase(t_col, DEFAULT_CONFIG, settings)
    lo, hi = t2_bounds(t_col)
    for t2 in np.linspace(lo, hi, 7):
        durations = np.diff([0.0, t2, t_col, 2 * t_col - t2, DEFAULT_CONFIG.horizon_s])
        assert np.all(durations / np.array(steps) <= settings.max_step_s + 1e-12)


@pytest.fixture(scope="module")
def head_on() -> tuple[tuple, OcpSolution, OcpSolution]:
    enc = _builtin("head-on")
    return (enc, solve_maneuver(*enc, "DC", transcription="shooting"),
            solve_maneuver(*enc, "DC", transcription="collocation"))


def test_model_is_the_flight(head_on: tuple) -> None:
    """At fixed attributes the RK4 model is the simulator up to the simulator's 20 Hz hold of the
    position loop: with that loop at 100 Hz the energies agree to 3e-6."""
    (p, v, t_col), _, _ = head_on
    solver, _ = get_solver(Strategy.DC, 2, t_col)
    params = solver.parameters(p, v, t_col)
    fast_outer = DEFAULT_CONFIG.replace(outer_dt_s=DEFAULT_CONFIG.inner_dt_s)
    lo, hi = t2_bounds(t_col)
    for t2, phi in ((lo, 0.08), (0.5 * (lo + hi), 0.3), (hi, 0.5)):
        ev = solver.evaluate(solver.initial_guess(p, v, t_col, t2, phi, params), params)
        flown = fly_plan(plan("DC", p, v, t_col, t2, phi), record=False)
        # measured: 2e-6 and 0.6 mm near the optima, 2e-4 and 14 mm for a 29° turn started
        # late (the 20 Hz hold)
        assert ev["energy_J"] == pytest.approx(flown.energy_J.sum(), rel=5e-4)
        assert abs(ev["separation_m"].min() - flown.min_separation_m[0]) < 0.02
        assert abs(ev["speed_mps"].max() - flown.max_speed_mps.max()) < 0.01
        assert np.abs(ev["eq_residual"]).max() < 1e-9
        flown_fast = fly_plan(plan("DC", p, v, t_col, t2, phi, fast_outer), fast_outer,
                              record=False)
        assert ev["energy_J"] == pytest.approx(flown_fast.energy_J.sum(), rel=1e-5)


def test_head_on_dc_feasible_and_tight(head_on: tuple) -> None:
    _, sol, _ = head_on
    assert sol.transcription == "shooting" and sol.n_variables == 3
    assert sol.success and sol.status == "Solve_Succeeded"
    assert sol.flown_feasible
    # The 1 cm margin is what the flight keeps: no separation bought that is not needed.
    assert D_SAFE <= sol.flown_separation_m <= D_SAFE + 2 * SEPARATION_MARGIN_M
    assert abs(sol.model_energy_J - sol.flown_energy_J) / sol.flown_energy_J < 1e-4
    assert sol.minsnap_error < 1e-6


def test_transcriptions_agree(head_on: tuple) -> None:
    """Same problem, two transcriptions: the same optimum, and shooting (the tighter margin)
    no dearer than collocation."""
    _, shoot, colloc = head_on
    assert shoot.t2_s == pytest.approx(colloc.t2_s, abs=1e-3)
    assert shoot.attribute == pytest.approx(colloc.attribute, abs=math.radians(0.5))
    assert shoot.flown_energy_J <= colloc.flown_energy_J * (1 + 1e-5)
    assert shoot.flown_energy_J == pytest.approx(colloc.flown_energy_J, rel=1e-4)


def test_optimum_satisfies_its_own_constraints(head_on: tuple) -> None:
    (p, v, t_col), sol, _ = head_on
    solver, _ = get_solver(Strategy.DC, 2, t_col)
    params = solver.parameters(p, v, t_col)
    lo, hi = t2_bounds(t_col)
    alo, ahi = attribute_bounds("DC", v)
    start = sol.starts[0]
    w0 = solver.initial_guess(p, v, t_col, start.start_t2_s, start.start_attribute, params)
    raw = solver.solve(params, w0, (lo, hi), (alo, ahi), sol.separation_target_m,
                       sol.speed_target_mps)
    assert raw.success
    ev = solver.evaluate(raw.w, params)
    assert ev["separation_m"].min() >= sol.separation_target_m - 1e-6
    assert ev["speed_mps"].max() <= V_MAX + 1e-6
    assert abs(ev["energy_J"] - raw.w[2]) < 1e-6  # the epigraph variable is the energy
    t2, phi = solver.attributes(raw.w, (lo, hi), (alo, ahi))
    assert lo <= t2 <= hi and alo <= phi <= ahi


def test_head_on_sc_cannot_separate() -> None:
    """Paper §5.1 again, on the second transcription: the failure is reported."""
    sol = solve_maneuver(*_builtin("head-on"), "SC", transcription="shooting",
                         settings=ShootingSettings(ipopt=(("max_iter", 60),)))
    assert not sol.flown_feasible and sol.flown_separation_m < D_SAFE
    assert not sol.success and sol.status != "Solve_Succeeded"


def test_out_of_reach_point_is_the_largest_separation() -> None:
    """Head-on SC on shooting: the feasibility phase stops the solve, and its point is a local
    maximum of the model's smallest separation (every shooting iterate is a model trajectory,
    so neighbours can be evaluated directly)."""
    p, v, t_col = _builtin("head-on")
    sol = solve_maneuver(p, v, t_col, "SC", transcription="shooting")
    assert sol.status == SEPARATION_OUT_OF_REACH and sol.phase == "separation"
    assert [r.kind for r in sol.starts] == ["separation"]
    solver, _ = get_solver(Strategy.SC, 2, t_col)
    params = solver.parameters(p, v, t_col)
    t2_lim, a_lim = t2_bounds(t_col), attribute_bounds(Strategy.SC, v)

    def model_separation(t2: float, a: float) -> float:
        w = solver.initial_guess(p, v, t_col, t2, a, params)
        ev = solver.evaluate(w, params)
        return -np.inf if ev["speed_mps"].max() > V_MAX else ev["separation_m"].min()

    best = model_separation(sol.t2_s, sol.attribute)
    assert best == pytest.approx(sol.model_separation_m, abs=1e-9) and best < D_SAFE
    for dt2, da in ((0.02, 0), (-0.02, 0), (0, 0.01), (0, -0.01)):
        t2 = float(np.clip(sol.t2_s + dt2, *t2_lim))
        a = float(np.clip(sol.attribute + da, *a_lim))
        assert model_separation(t2, a) <= best + 1e-6


def test_overtaking_sc_is_feasible() -> None:
    sol = solve_maneuver(*_builtin("overtaking"), "SC", transcription="shooting")
    assert sol.success, sol.status
    assert sol.flown_feasible and sol.attribute > 0


def test_deterministic() -> None:
    enc = _builtin("crossing")
    a = solve_maneuver(*enc, "DC", transcription="shooting")
    b = solve_maneuver(*enc, "DC", transcription="shooting")
    for f in ("t2_s", "attribute", "model_energy_J", "status", "iterations", "flown_energy_J"):
        assert getattr(a, f) == getattr(b, f), f


def test_compiled_step_equals_the_virtual_machine() -> None:
    """The JIT-compiled RK4 step and CasADi's interpreter give the same model."""
    p, v, t_col = _builtin("crossing")
    jit, _ = get_solver(Strategy.DC, 2, t_col)
    vm, _ = get_solver(Strategy.DC, 2, t_col, settings=ShootingSettings(jit=False))
    params = jit.parameters(p, v, t_col)
    w = jit.initial_guess(p, v, t_col, 0.5, 0.2, params)
    a, b = jit.evaluate(w, params), vm.evaluate(w, params)
    assert a["energy_J"] == pytest.approx(b["energy_J"], rel=1e-12)
    np.testing.assert_allclose(a["separation_m"], b["separation_m"], rtol=1e-12)


def test_bad_settings_name_the_field() -> None:
    with pytest.raises(ValueError, match="max_step_s"):
        ShootingSettings(max_step_s=0.2)
    with pytest.raises(ValueError, match="jit"):
        ShootingSettings(jit="yes")  # type: ignore[arg-type]
    p, v, t_col = _builtin("crossing")
    with pytest.raises(ValueError, match="settings"):
        solve_maneuver(p, v, t_col, "DC", transcription="shooting",
                       settings=CollocationSettings())
    with pytest.raises(ValueError, match="settings"):
        solve_maneuver(p, v, t_col, "DC", settings=ShootingSettings())


@pytest.mark.slow
def test_3d_ac_head_on() -> None:
    p, v, t_col = _builtin("head-on")
    p3, v3 = np.pad(p, ((0, 0), (0, 1))), np.pad(v, ((0, 0), (0, 1)))
    sol = solve_maneuver(p3, v3, t_col, "AC", transcription="shooting")
    assert sol.success and sol.flown_feasible


@pytest.mark.slow
def test_integral_gain_states() -> None:
    """ki_pos > 0 adds three integral states per UAV; the model still is the flight."""
    cfg = DEFAULT_CONFIG.replace(gains=dataclasses.replace(DEFAULT_CONFIG.gains,
                                                           ki_pos_per_s3=0.5))
    p, v, t_col = _builtin("crossing")
    solver, _ = get_solver(Strategy.DC, 2, t_col, cfg)
    assert solver.nx == 15
    params = solver.parameters(p, v, t_col)
    ev = solver.evaluate(solver.initial_guess(p, v, t_col, 0.5, 0.2, params), params)
    flown = fly_plan(plan("DC", p, v, t_col, 0.5, 0.2, cfg), cfg, record=False)
    assert ev["energy_J"] == pytest.approx(flown.energy_J.sum(), rel=1e-4)


def test_jit_leaves_no_files_behind(tmp_path, monkeypatch) -> None:
    """The compiled step's C source and shared objects go to a private temporary directory."""
    monkeypatch.chdir(tmp_path)
    p, v, t_col = _builtin("crossing")
    solver, _ = get_solver(Strategy.DC, 2, t_col,
                           settings=ShootingSettings(jit_flags=("-O0",)))
    params = solver.parameters(p, v, t_col)
    assert solver.evaluate(solver.initial_guess(p, v, t_col, 0.5, 0.2, params),
                           params)["energy_J"] > 0
    assert list(tmp_path.iterdir()) == []
