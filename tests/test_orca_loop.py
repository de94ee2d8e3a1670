"""ORCA as each UAV's onboard loop under TRACE's sensing (trace_ocp/decide/loop/orca_loop.py).

Independent checks: encounters built here from the closed form of eq. 4 (straight paths closing
to d_col at exactly t_col), the separation and energy measured by the simulator, the distance
off the original line at the horizon, the first-order lag against its own derivatives, and the
noise draws against a fresh generator of :func:`~trace_ocp.decide.loop.sensing.noise_rng`.
Encounters of more than two UAVs are built here too (evenly spaced headings converging on one
point), their pairs' distances taken from the recorded track, and the order of the observations
written out by hand.
"""

import sys

import numpy as np
import pytest

pytest.importorskip("pyrvo", reason="ORCA tests need the optional extra: pip install -e '.[orca]'")

from trace_ocp.config import DEFAULT_CONFIG, DEFAULT_INFLIGHT_SETTINGS
from trace_ocp.decide.decide import NO_MANEUVER
from trace_ocp.decide.loop import fly, orca_loop
from trace_ocp.decide.loop.fly import first_sight_t_col_s
from trace_ocp.decide.loop.orca_loop import (
    ORCA_STRATEGY,
    REFERENCE_LAG_S,
    fly_orca_in_flight,
    lagged_reference,
)
from trace_ocp.decide.loop.sensing import Sensing, noise_rng
from trace_ocp.decide.orca import DEFAULT_SETTINGS, MISSING_EXTRA, off_path_m

T_COL_S = 5.0  # the DoE's time to collision (TraceConfig.t_col_doe_s)
NOISY = Sensing(0.1, 0.1)  # the brief's noise: 0.1 m and 0.1 m/s per axis
# "Small" energy: a sidestep of ~1 m/s and its return costs ~0.1 % here (measured 0.10 %
# head-on, 0.12 % crossing); a reciprocal dance costs tens of % (measured before the timing
# fix of the module docstring). 0.5 % separates the two with room.
SMALL_ENERGY_PCT = 0.5
# On an exact collision course (miss 0) ORCA first only brakes, while the meeting is further
# than τ (the cut-off circle, docstring of trace_ocp/decide/orca.py), then sidesteps and speeds
# back up to its schedule: with the 1 s reference lag measured 0.09 % head-on and at 90° (the
# head-on down to 97 % of its speed; 57 % and 1.05 % with a 0.5 s lag).
BRAKING_ENERGY_PCT = 2.0
BRAKED_SPEED_FRACTION = 0.99
# Back near the path: the return gain 0.3 1/s leaves ~exp(−0.3 · 7 s) ≈ 12 % of the sidestep
# 7 s after the pass (measured 0.16-0.30 m off the line); 0.5 m is far below a sidestep that
# stays (~2 m, d_safe + margin apart).
OFF_PATH_END_M = 0.5
# Far apart, ORCA's command is the preference (the straight velocity) up to RVO2's single
# precision: the energy matches the straight flights to 1e-6 % (measured ~1e-8 %).
FREE_ENERGY_TOL_PCT = 1e-6
# U UAVs converging on one point: 5 m/s, passing it at 6 s, each 0.3 m off it. The offsets turn
# by 0.7 rad from UAV to UAV so that no two views are mirror images: the exactly symmetric
# meeting is ORCA's tie (module docstring of orca_loop), not what these tests are about.
CONVERGE_SPEED_MPS = 5.0
CONVERGE_AT_S = 6.0
CONVERGE_OFFSET_M = 0.3
OFFSET_TURN_RAD = 0.7


def _encounter(speed_a_mps: float, speed_b_mps: float, approach_angle_deg: float,
               miss_m: float, t_col_s: float = T_COL_S) -> tuple[np.ndarray, np.ndarray]:
    """2-D states (2, 2): A along +x, B at the approach angle, straight paths passing
    ``miss_m`` apart and closing to d_col at exactly ``t_col_s`` (eq. 4 in closed form)."""
    h = np.deg2rad(approach_angle_deg)
    v = np.array([[speed_a_mps, 0.0], [speed_b_mps * np.cos(h), speed_b_mps * np.sin(h)]])
    w = v[1] - v[0]
    closing = float(np.linalg.norm(w))
    across = np.array([-w[1], w[0]]) / closing
    t_min = t_col_s + np.sqrt(DEFAULT_CONFIG.d_col_m ** 2 - miss_m ** 2) / closing
    p_a = -v[0] * t_min
    return np.stack([p_a, p_a + miss_m * across - w * t_min]), v


# The built-in scenarios' geometry ("head-on" offset 0.5 m, "crossing" at 90°), at t_col 5 s.
CASES = {"head-on, 0.5 m offset": _encounter(4.0, 4.0, 180.0, 0.5),
         "90° crossing, 0.5 m miss": _encounter(5.0, 5.0, 90.0, 0.5)}
P = np.stack([c[0] for c in CASES.values()])
V = np.stack([c[1] for c in CASES.values()])
# Exact collision courses: the relative velocity along the relative position.
COURSES = {"exact head-on": _encounter(4.0, 4.0, 180.0, 0.0),
           "exact 90° crossing": _encounter(5.0, 5.0, 90.0, 0.0)}
P_COURSE = np.stack([c[0] for c in COURSES.values()])
V_COURSE = np.stack([c[1] for c in COURSES.values()])


def _converging(n_uav: int) -> tuple[np.ndarray, np.ndarray]:
    """2-D states (U, 2): evenly spaced headings, each UAV CONVERGE_OFFSET_M off the origin at
    CONVERGE_AT_S."""
    heading = 2.0 * np.pi * np.arange(n_uav) / n_uav
    v = CONVERGE_SPEED_MPS * np.column_stack([np.cos(heading), np.sin(heading)])
    turn = heading + np.pi / 2 + OFFSET_TURN_RAD * np.arange(n_uav)
    offset = CONVERGE_OFFSET_M * np.column_stack([np.cos(turn), np.sin(turn)])
    return offset - v * CONVERGE_AT_S, v


# A random 4-UAV encounter (mixed_bench.random_encounter, rounded to mm and mm/s) in which UAV 3
# is squeezed between UAV 0 almost head-on and UAVs 1, 2 crossing: RVO2 commanded it 25 m/s
# against V_max = 15 m/s and, without the view's clip to V_max, it lost control (measured).
P_SQUEEZED = np.array([[8.916, -47.552], [18.126, -12.224], [6.833, -25.512], [6.988, 45.012]])
V_SQUEEZED = np.array([[-1.377, 7.289], [-2.889, 2.092], [-1.188, 4.194], [-1.028, -6.677]])


@pytest.fixture(scope="module")
def exact():
    return fly_orca_in_flight(P, V, record=True)


def _off_path_end_m(result, p, v) -> np.ndarray:
    """(B,) the largest distance, over the UAVs, from the original line at the horizon."""
    end = np.rint(result.horizon_s / DEFAULT_CONFIG.outer_dt_s).astype(int)
    end = end * DEFAULT_CONFIG.inner_per_outer
    final = np.stack([result.positions_m[b, :, end[b], :2] for b in range(p.shape[0])])
    line, _ = off_path_m(final, p, v, result.horizon_s[:, None, None])
    return line.max(axis=1)


def _min_speed_fraction(result, v) -> np.ndarray:
    """(B, 2) the smallest flown speed over the original speed, from the inner-tick track."""
    speed = np.linalg.norm(np.diff(result.positions_m[..., :2], axis=2),
                           axis=-1) / DEFAULT_CONFIG.inner_dt_s
    return speed.min(axis=2) / np.linalg.norm(v, axis=-1)


def test_cases_are_at_the_doe_t_col():
    np.testing.assert_allclose(first_sight_t_col_s(np.concatenate([P, P_COURSE]),
                                                   np.concatenate([V, V_COURSE])),
                               T_COL_S, atol=1e-9)


def test_exact_views_keep_d_safe_cost_little_and_return(exact):
    assert np.all(exact.min_separation_m >= DEFAULT_CONFIG.d_safe_m), exact.min_separation_m
    assert np.all(exact.energy_increase_pct > 0.0)
    assert np.all(exact.energy_increase_pct < SMALL_ENERGY_PCT), exact.energy_increase_pct
    assert np.all(_off_path_end_m(exact, P, V) < OFF_PATH_END_M)
    assert not exact.lost_control.any()
    assert np.all(exact.max_speed_mps <= DEFAULT_CONFIG.v_max_mps + DEFAULT_CONFIG.tracking_tol_m)


def test_exact_collision_course_brakes_then_passes():
    r = fly_orca_in_flight(P_COURSE, V_COURSE, record=True)
    assert np.all(r.min_separation_m >= DEFAULT_CONFIG.d_safe_m), r.min_separation_m
    assert np.all(r.energy_increase_pct > 0.0)
    assert np.all(r.energy_increase_pct < BRAKING_ENERGY_PCT), r.energy_increase_pct
    assert np.all(_off_path_end_m(r, P_COURSE, V_COURSE) < OFF_PATH_END_M)
    slowest = _min_speed_fraction(r, V_COURSE)
    assert np.all(slowest[0] < BRAKED_SPEED_FRACTION), slowest  # the head-on brakes
    assert np.all(slowest > DEFAULT_SETTINGS.stall_speed_fraction), slowest  # and never stalls


def test_result_fields(exact):
    n = P.shape[0]
    period = DEFAULT_INFLIGHT_SETTINGS.sample_period_s(DEFAULT_CONFIG)
    assert exact.events == [[] for _ in range(n)]
    assert exact.strategies == [[[ORCA_STRATEGY], [ORCA_STRATEGY]] for _ in range(n)]
    np.testing.assert_array_equal(exact.redecisions, np.zeros(n, dtype=int))
    np.testing.assert_allclose(np.diff(exact.sample_times_s), period)
    assert exact.timeline.shape == (n, 2, exact.sample_times_s.size)
    assert np.all(exact.timeline == NO_MANEUVER)
    assert exact.positions_m.shape[:2] == (n, 2)
    assert np.all(exact.success)


def test_noise_same_seed_same_flight_other_seed_differs():
    p, v = np.concatenate([P, P_COURSE]), np.concatenate([V, V_COURSE])
    first = fly_orca_in_flight(p, v, sensing=NOISY, seed=0)
    again = fly_orca_in_flight(p, v, sensing=NOISY, seed=0)
    other = fly_orca_in_flight(p, v, sensing=NOISY, seed=1)
    for name in ("min_separation_m", "energy_J", "energy_increase_pct", "max_speed_mps"):
        np.testing.assert_array_equal(getattr(first, name), getattr(again, name))
    assert not np.array_equal(first.energy_J, other.energy_J)
    assert not np.array_equal(first.min_separation_m, other.min_separation_m)
    assert np.all(first.min_separation_m >= DEFAULT_CONFIG.d_safe_m), first.min_separation_m


def test_noise_keeps_d_safe_and_costs_little_over_seeds():
    # The timing rule of the module docstring: with the UAV's own current velocity beside the
    # neighbour's window estimate, seed 2 here flew 2.2 m at +27 % (a sideways drift together).
    p, v = np.concatenate([P, P_COURSE]), np.concatenate([V, V_COURSE])
    for seed in range(4):
        r = fly_orca_in_flight(p, v, sensing=NOISY, seed=seed)
        assert np.all(r.min_separation_m >= DEFAULT_CONFIG.d_safe_m), (seed, r.min_separation_m)
        assert np.all(r.energy_increase_pct < SMALL_ENERGY_PCT), (seed, r.energy_increase_pct)


def test_far_apart_stays_on_the_path():
    # Parallel, diverging and far-away pairs: never within d_col; coordinates not exact in
    # single precision, so RVO2's rounding is exercised.
    p = np.array([[[0.0, 0.0], [0.0, 50.0]], [[12.345, -67.891], [40.123, 70.777]],
                  [[1000.0, 2000.0], [1000.0, 2100.0]]])
    v = np.array([[[5.0, 0.0], [5.0, 0.0]], [[4.1, 2.3], [-3.7, 2.9]],
                  [[3.0, 4.0], [-3.0, 4.0]]])
    assert np.all(np.isnan(first_sight_t_col_s(p, v)))
    for sensing in (Sensing(), NOISY):
        r = fly_orca_in_flight(p, v, sensing=sensing, record=True)
        np.testing.assert_allclose(r.energy_increase_pct, 0.0, atol=FREE_ENERGY_TOL_PCT)
        assert np.all(_off_path_end_m(r, p, v) < 1e-3)


def test_noise_draws_are_fly_in_flight_s(monkeypatch):
    # Each encounter's generator must have drawn one (2, 2, 3) block per sample, as fly.py
    # does: its next draw equals a fresh generator's after as many blocks.
    made = {}

    def recording(seed, encounter):
        made[encounter] = noise_rng(seed, encounter)
        return made[encounter]

    monkeypatch.setattr(fly, "noise_rng", recording)  # the one sensing of both loops
    calls = []
    r = fly_orca_in_flight(P, V, sensing=NOISY, seed=7,
                           on_sample=lambda j, n: calls.append((j, n)))
    n = r.sample_times_s.size
    assert calls == [(j + 1, n) for j in range(n)]
    for b in range(2):
        fresh = noise_rng(7, b)
        for _ in range(r.sample_times_s.size):
            fresh.standard_normal((2, 2, 3))
        assert made[b].standard_normal() == fresh.standard_normal()


def test_three_d_states_keep_their_altitude():
    altitude_m = 10.0
    p = np.concatenate([P[:1], np.full((1, 2, 1), altitude_m)], axis=-1)
    v = np.concatenate([V[:1], np.zeros((1, 2, 1))], axis=-1)
    r = fly_orca_in_flight(p, v, record=True)
    assert r.min_separation_m[0] >= DEFAULT_CONFIG.d_safe_m
    # The reference's z is the straight path; the tilt of the sidestep moves z by centimetres.
    assert np.max(np.abs(r.positions_m[..., 2] - altitude_m)) < 0.05


def test_lagged_reference_is_its_own_derivative():
    rng = np.random.default_rng(0)
    pos, vel, cmd = (rng.normal(size=(3, 2)) for _ in range(3))
    dt = 1e-6
    s = np.array([0.0, 0.1, 0.37, 2.0])
    p0, v0, a0 = lagged_reference(pos, vel, cmd, s, REFERENCE_LAG_S)
    p1, v1, _ = lagged_reference(pos, vel, cmd, s + dt, REFERENCE_LAG_S)
    np.testing.assert_allclose((p1 - p0) / dt, v0, atol=1e-5)
    np.testing.assert_allclose((v1 - v0) / dt, a0, atol=1e-5)
    np.testing.assert_allclose(p0[:, 0], pos)
    np.testing.assert_allclose(v0[:, 0], vel)
    # Velocity reaches the command with the time constant: 1 − 1/e of the gap after τ.
    _, v_tau, _ = lagged_reference(pos, vel, cmd, np.array([REFERENCE_LAG_S]), REFERENCE_LAG_S)
    np.testing.assert_allclose(v_tau[:, 0] - cmd, (vel - cmd) / np.e)


def test_missing_pyrvo_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrvo", None)
    with pytest.raises(ImportError, match="pyrvo"):
        fly_orca_in_flight(P, V)
    with pytest.raises(ImportError) as info:
        fly_orca_in_flight(P, V)
    assert str(info.value) == MISSING_EXTRA


def test_bad_orca_settings_raise():
    with pytest.raises(ValueError, match="orca"):
        fly_orca_in_flight(P, V, orca={"time_horizon_s": 5.0})


def _pair_min_distance_m(result) -> np.ndarray:
    """(B, U (U − 1)/2) each pair's smallest distance on the recorded inner ticks."""
    first, second = np.triu_indices(result.positions_m.shape[1], k=1)
    gap = result.positions_m[:, first] - result.positions_m[:, second]
    return np.linalg.norm(gap, axis=-1).min(axis=-1)


@pytest.mark.parametrize("n_uav", [3, 4])
def test_converging_group_keeps_d_safe_costs_little_and_returns(n_uav):
    p, v = (x[None] for x in _converging(n_uav))
    t_first = first_sight_t_col_s(p, v)
    assert np.all((t_first > 0) & (t_first < CONVERGE_AT_S)), t_first
    r = fly_orca_in_flight(p, v, record=True)
    # Measured: every pair 3.97 m (the cross pairs of four 5.6 m), +0.09 % (U = 3), +0.16 % (4).
    assert np.all(r.min_separation_m >= DEFAULT_CONFIG.d_safe_m), r.min_separation_m
    assert np.all(_pair_min_distance_m(r) >= DEFAULT_CONFIG.d_safe_m), _pair_min_distance_m(r)
    assert np.all(r.energy_increase_pct > 0.0)
    assert np.all(r.energy_increase_pct < SMALL_ENERGY_PCT), r.energy_increase_pct
    assert np.all(_off_path_end_m(r, p, v) < OFF_PATH_END_M)
    assert not r.lost_control.any()
    assert np.all(r.max_speed_mps <= DEFAULT_CONFIG.v_max_mps + DEFAULT_CONFIG.tracking_tol_m)
    assert r.strategies == [[[ORCA_STRATEGY]] * n_uav]
    assert r.positions_m.shape[:2] == r.timeline.shape[:2] == (1, n_uav)
    assert np.all(r.timeline == NO_MANEUVER)


def test_three_uavs_noise_same_seed_same_bits_other_seed_differs():
    # Two encounters in one batch: the group and the same group with its UAVs in reverse order.
    p0, v0 = _converging(3)
    p, v = np.stack([p0, p0[::-1]]), np.stack([v0, v0[::-1]])
    first = fly_orca_in_flight(p, v, sensing=NOISY, seed=0, record=True)
    again = fly_orca_in_flight(p, v, sensing=NOISY, seed=0, record=True)
    other = fly_orca_in_flight(p, v, sensing=NOISY, seed=1)
    for name in ("min_separation_m", "energy_J", "energy_increase_pct", "max_speed_mps",
                 "positions_m"):
        np.testing.assert_array_equal(getattr(first, name), getattr(again, name))
    assert not np.array_equal(first.energy_J, other.energy_J)
    assert not np.array_equal(first.min_separation_m, other.min_separation_m)
    # Measured 3.93-3.97 m at +0.11-0.17 % over seeds 0-3.
    assert np.all(first.min_separation_m >= DEFAULT_CONFIG.d_safe_m), first.min_separation_m


def test_three_uavs_see_fly_in_flight_s_noise_in_its_order(monkeypatch):
    # fly.py's draws: per encounter per sample one (U (U − 1), 2, 3) block, observer-major,
    # neighbours in UAV order. At the first sample the flown states are the initial ones.
    p, v = (x[None] for x in _converging(3))
    made, seen = {}, []
    observe = Sensing.observe

    def recording_rng(seed, encounter):
        made[encounter] = noise_rng(seed, encounter)
        return made[encounter]

    def recording_observe(self, positions_m, velocities_mps, noise):
        seen.append(observe(self, positions_m, velocities_mps, noise))
        return seen[-1]

    monkeypatch.setattr(fly, "noise_rng", recording_rng)
    monkeypatch.setattr(Sensing, "observe", recording_observe)
    r = fly_orca_in_flight(p, v, sensing=NOISY, seed=7)
    observed = [1, 2, 0, 2, 0, 1]  # UAV 0 sees 1, 2; UAV 1 sees 0, 2; UAV 2 sees 0, 1
    block = (len(observed), 2, 3)
    fresh = noise_rng(7, 0)
    first = fresh.standard_normal(block)
    initial_p, initial_v = (np.concatenate([x[0], np.zeros((3, 1))], axis=1)[observed]
                            for x in (p, v))
    np.testing.assert_allclose(seen[0][0], initial_p + NOISY.sigma_position_m * first[:, 0],
                               atol=1e-12)
    np.testing.assert_allclose(seen[0][1], initial_v + NOISY.sigma_velocity_mps * first[:, 1],
                               atol=1e-12)
    # One block per sample: the flight's generator is where a fresh one is after as many.
    assert len(seen) == r.sample_times_s.size
    for _ in range(r.sample_times_s.size - 1):
        fresh.standard_normal(block)
    assert made[0].standard_normal() == fresh.standard_normal()


def test_squeezed_uav_keeps_control_within_v_max():
    r = fly_orca_in_flight(P_SQUEEZED[None], V_SQUEEZED[None])
    assert not r.lost_control.any()
    assert np.all(r.max_speed_mps <= DEFAULT_CONFIG.v_max_mps), r.max_speed_mps
    assert np.all(r.min_separation_m >= DEFAULT_CONFIG.d_safe_m), r.min_separation_m


def test_view_refuses_a_wrong_neighbour_count():
    period = DEFAULT_INFLIGHT_SETTINGS.sample_period_s(DEFAULT_CONFIG)
    view = orca_loop.OrcaView(orca_loop._rvo(), period, DEFAULT_SETTINGS, DEFAULT_CONFIG,
                              n_agents=3)
    with pytest.raises(ValueError, match="neighbours"):
        view.command(np.zeros(2), np.zeros(2), np.zeros(2), np.ones((1, 2)), np.ones((1, 2)))
