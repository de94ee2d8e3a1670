"""Reference simulator: analytic energies, tracking, limits, separation, one definition.

All flights use the default configuration; the exact-trim assertions hold for any stable gains,
the tracking bound is specific to the default gains.
"""

import math

import numpy as np
import pytest

from trace_ocp.config import DEFAULT_CONFIG, ControllerGains
from trace_ocp.sim.quadrotor import (
    casadi_closed_loop_rhs,
    casadi_controller,
    casadi_dynamics,
    params_from_config,
    simulate,
    trim,
)
from trace_ocp.sim.quadrotor import controller as ctl
from trace_ocp.sim.quadrotor import dynamics as dyn
from trace_ocp.sim.quadrotor import simulator as sim

C = DEFAULT_CONFIG
K = C.n_outer_steps
N = C.n_inner_steps
T_OUTER = np.arange(K + 1) * C.outer_dt_s
T_INNER = np.arange(N + 1) * C.inner_dt_s
G = np.array([0.0, 0.0, C.gravity_mps2])


def _power_W(thrust_N):
    return C.power_coeff_W * thrust_N ** C.power_exponent


def _straight(p0, v):
    """Reference (1, 1, K+1, 3) for straight constant-velocity flight."""
    p0 = np.asarray(p0, float)
    v = np.asarray(v, float)
    pos = p0 + T_OUTER[:, None] * v
    return (pos[None, None], np.broadcast_to(v, pos.shape)[None, None].copy(),
            np.zeros((1, 1, K + 1, 3)))


def _stack(*refs):
    """Stack single references (1, U, K+1, 3) along the UAV axis."""
    return tuple(np.concatenate([r[i] for r in refs], axis=1) for i in range(3))


# ----- 1, 2: analytic energies of exact trims --------------------------------------------------

def test_hover_energy_is_analytic():
    res = simulate(*_straight([0, 0, 5], [0, 0, 0]), C)
    analytic = 4 * _power_W(C.weight_N / 4) * C.horizon_s
    assert abs(res.energy_J[0, 0] / analytic - 1) < 1e-12  # spec: 0.5 %; it is exact
    np.testing.assert_allclose(res.rotor_thrusts_N, C.weight_N / 4, rtol=1e-13)
    np.testing.assert_allclose(res.positions[0, 0], [[0, 0, 5]] * (N + 1), atol=1e-12)


@pytest.mark.parametrize("v", [
    [10, 0, 0], [0, -5, 0], [7, 7, 0], [-15, 0, 0], [0.1, 0, 0],
    [9, 9, 6], [0, 0, 4], [12, 0, -9],   # climbs and a descent, |v| = 15 m/s for (12, 0, −9)
])
def test_straight_flight_energy_is_analytic(v):
    v = np.asarray(v, float)
    res = simulate(*_straight([1, -2, 3], v), C)
    force = np.linalg.norm(C.mass_kg * G + C.drag_kgps * v)  # |F| = |m g ẑ + A v|
    analytic = 4 * _power_W(force / 4) * C.horizon_s
    assert abs(res.energy_J[0, 0] / analytic - 1) < 1e-12  # spec: 0.5 %
    exact = np.array([1, -2, 3]) + T_INNER[:, None] * v
    assert np.abs(res.positions[0, 0] - exact).max() < 1e-9
    assert abs(res.max_speed_mps[0, 0] - np.linalg.norm(v)) < 1e-9
    thrust, roll, pitch = trim(v, config=C)
    assert thrust == pytest.approx(force, rel=1e-14)
    np.testing.assert_allclose(res.euler_rad[0, 0, -1], [roll, pitch, 0.0], atol=1e-12)


def test_trim_attitude_points_thrust_along_force():
    for v, a in (([10, -3, 2], [1, 2, -3]), ([0, 0, 0], [4, 0, 0]), ([-8, 5, 0], None)):
        thrust, roll, pitch = trim(v, a, C)
        force = C.mass_kg * (np.zeros(3) if a is None else np.asarray(a, float)) * 1.0
        force = force + C.mass_kg * G + C.drag_kgps * np.asarray(v, float)
        body_z = [math.sin(pitch) * math.cos(roll), -math.sin(roll),
                  math.cos(pitch) * math.cos(roll)]
        np.testing.assert_allclose(thrust * np.array(body_z), force, rtol=1e-13, atol=1e-13)


def test_trim_tilt_limit():
    thrust, roll, pitch = trim([0, 0, 0], [100.0, 0, 0], C)
    assert pitch == pytest.approx(math.radians(C.gains.max_tilt_deg), rel=1e-13)
    assert roll == pytest.approx(0.0, abs=1e-15)
    assert thrust == pytest.approx(C.weight_N / math.cos(pitch), rel=1e-13)
    # Vertical force floored: commanded free fall still points up with 10 % of the weight.
    thrust, roll, pitch = trim([0, 0, 0], [0, 0, -3 * C.gravity_mps2], C)
    assert thrust == pytest.approx(C.gains.min_vertical_force_fraction * C.weight_N, rel=1e-13)
    assert roll == 0.0 and pitch == 0.0


# ----- 3: tracking an aggressive smooth reference ---------------------------------------------

def _jog(t, amplitude_m, duration_s, start_s):
    """Rest-to-rest 7th-order (minimum-snap) lateral jog: position, its 3 derivatives."""
    tau = np.clip((t - start_s) / duration_s, 0.0, 1.0)
    s = [35 * tau**4 - 84 * tau**5 + 70 * tau**6 - 20 * tau**7,
         140 * tau**3 - 420 * tau**4 + 420 * tau**5 - 140 * tau**6,
         420 * tau**2 - 1680 * tau**3 + 2100 * tau**4 - 840 * tau**5,
         840 * tau - 5040 * tau**2 + 8400 * tau**3 - 4200 * tau**4]
    return [amplitude_m * s[k] / duration_s**k for k in range(4)]


def _tracking_cases(t):
    """(pos, vel, acc, jerk) arrays (n_cases, len(t), 3) of aggressive references."""
    cases = []
    for amp, dur, speed in ((3.0, 2.5, 10.0), (4.0, 2.0, 10.0), (2.0, 1.5, 15.0)):
        jog = _jog(t, amp, dur, 2.0)
        d = [np.zeros((t.size, 3)) for _ in range(4)]
        d[0][:, 0] = speed * t
        d[1][:, 0] = speed
        for k in range(4):
            d[k][:, 1] = jog[k]
        cases.append(d)
    # Lateral and vertical sinusoids at 8 m/s: 8.8 m/s² lateral, 1.1 m/s² vertical peaks.
    w, amp_y, amp_z = 2 * np.pi / 3, 2.0, 1.0
    d = [np.zeros((t.size, 3)) for _ in range(4)]
    d[0][:, 0], d[1][:, 0] = 8.0 * t, 8.0
    for k in range(4):
        d[k][:, 1] = amp_y * w**k * np.sin(w * t + k * np.pi / 2)
        d[k][:, 2] = amp_z * (w / 2)**k * np.sin(w / 2 * t + k * np.pi / 2)
    cases.append(d)
    return [np.stack([c[k] for c in cases]) for k in range(4)]


def test_tracks_aggressive_references():
    """Bound: at 20 Hz set-points the delivered acceleration lags a_ref by about
    τ = outer_dt/2 (hold) + 2ζ/ω_att (attitude loop, ω_att = √Kp_att, ζ = Kd_att/(2 ω_att)),
    a forcing τ·jerk on the error dynamics ë + Kd ė + Kp e, whose static gain is 1/Kp.
    Each case must stay within τ·max|jerk|/Kp (2.5–4× the measured errors of 4–8 cm) and
    below 0.25 m, a sixth of the 1.5 m gap between planned (3 m) and colliding (1.5 m)
    separation."""
    pos, vel, acc, jerk = _tracking_cases(T_OUTER)
    res = simulate(pos[:, None], vel[:, None], acc[:, None], C)
    exact = _tracking_cases(T_INNER)[0]
    err = np.linalg.norm(res.positions[:, 0] - exact, axis=-1).max(axis=1)
    g = C.gains
    omega_att = math.sqrt(g.kp_att_per_s2)
    lag_s = C.outer_dt_s / 2 + 2 * (g.kd_att_per_s / (2 * omega_att)) / omega_att
    bound = lag_s * np.linalg.norm(jerk, axis=-1).max(axis=1) / g.kp_pos_per_s2
    assert np.all(err < bound), (err, bound)
    assert np.all(err < 0.25)
    assert np.all(err > 1e-3)  # a real maneuver: not a trim
    assert not res.lost_control.any()
    # Back on the straight path at the end (the jogs finish by t = 4.5 s).
    assert np.all(np.linalg.norm(res.positions[:3, 0, -1] - exact[:3, -1], axis=-1) < 1e-3)


def test_rk4_one_step_is_converged():
    pos, vel, acc, _ = _tracking_cases(T_OUTER)
    one = simulate(pos[:, None], vel[:, None], acc[:, None], C)
    fine = simulate(pos[:, None], vel[:, None], acc[:, None], C, rk4_substeps=8)
    assert np.abs(one.energy_J / fine.energy_J - 1).max() < 1e-6
    assert np.abs(one.positions - fine.positions).max() < 1e-5


def test_rk4_trig_shift_equals_plain_rk4():
    P = params_from_config(C)
    rng = np.random.default_rng(7)
    for scale in (0.5, 30.0):  # body rates small (Taylor path) and large (direct sin/cos)
        x = tuple(np.concatenate([rng.normal(size=6) * 5, rng.normal(size=3) * 0.6,
                                  rng.normal(size=3) * scale]))
        f = tuple(rng.uniform(0, 10, 4))
        h = C.inner_dt_s

        def rhs(y, f=f):
            return np.array(dyn.rigid_body_rhs(tuple(y), f, P))

        y = np.array(x)
        k1 = rhs(y)
        k2 = rhs(y + h / 2 * k1)
        k3 = rhs(y + h / 2 * k2)
        k4 = rhs(y + h * k3)
        plain = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        fast = np.array(sim._rk4(x, dyn.attitude_trig(x), f, P, h))
        np.testing.assert_allclose(fast, plain, rtol=1e-13, atol=1e-13)


# ----- 4: limits, validation, separation -------------------------------------------------------

def test_rotor_thrusts_stay_within_bounds():
    cfg = C.replace(rotor_thrust_max_N=4.0)  # 1.6 × hover thrust per rotor
    pos, vel, acc = _straight([0, 0, 0], [10, 0, 0])
    pos[..., 1:, 1] += 3.0  # 3 m lateral set-point step: saturates both ends
    res = simulate(pos, vel, acc, cfg)
    thr = res.rotor_thrusts_N
    assert thr.min() >= cfg.rotor_thrust_min_N and thr.max() <= cfg.rotor_thrust_max_N
    assert np.isclose(thr.min(), cfg.rotor_thrust_min_N) and np.isclose(thr.max(), 4.0)
    assert not res.lost_control.any()
    assert abs(res.positions[0, 0, -1, 1] - 3.0) < 0.05  # and it still gets there


def test_mixer_inverts_moment_map_and_keeps_priority():
    P = params_from_config(C)
    f = ctl.mix_and_clip(10.0, (0.2, -0.3, 0.01), P)
    thrust, tau = dyn.thrust_and_moments(f, P)
    np.testing.assert_allclose([thrust, *tau], [10.0, 0.2, -0.3, 0.01], rtol=1e-14, atol=1e-15)
    # Saturated: roll kept (as far as the collective allows), collective kept, yaw gives way.
    f = ctl.mix_and_clip(10.0, (0.5, 0.0, 0.5), P)
    thrust, tau = dyn.thrust_and_moments(f, P)
    assert min(f) >= P.rotor_thrust_min_N and max(f) <= P.rotor_thrust_max_N
    assert thrust == pytest.approx(10.0) and tau[0] == pytest.approx(0.5)
    assert 0.0 <= tau[2] < 0.5


def test_lost_control_is_flagged_not_nan():
    cfg = C.replace(gains=ControllerGains(kp_att_per_s2=1e5, kd_att_per_s=1e3))  # unstable
    pos, vel, acc = _stack(_straight([0, 0, 0], [5, 0, 0]), _straight([0, 50, 0], [5, 0, 0]))
    pos[0, 0, 1:, 1] += 2.0
    res = simulate(pos, vel, acc, cfg)
    assert res.lost_control[0, 0] and np.isinf(res.energy_J[0, 0])
    assert np.isinf(res.max_speed_mps[0, 0])
    for arr in (res.positions, res.velocities, res.euler_rad, res.rotor_thrusts_N,
                res.min_separation_m, res.pair_min_separation_m):
        assert not np.isnan(arr).any()
    # The other UAV (no set-point step) stays in trim.
    assert not res.lost_control[0, 1] and np.isfinite(res.energy_J[0, 1])


def test_invalid_input_is_refused():
    good = _straight([0, 0, 0], [1, 0, 0])
    bad = good[0].copy()
    bad[0, 0, 7, 1] = np.nan
    with pytest.raises(ValueError, match="ref_pos"):
        simulate(bad, good[1], good[2], C)
    bad = good[2].copy()
    bad[0, 0, 3, 2] = np.inf
    with pytest.raises(ValueError, match="ref_acc"):
        simulate(good[0], good[1], bad, C)
    with pytest.raises(ValueError, match="ref_vel"):
        simulate(good[0], good[1][..., :2], good[2], C)
    with pytest.raises(ValueError, match="ref_pos"):
        simulate(good[0][:, :, :-1], good[1][:, :, :-1], good[2][:, :, :-1], C)
    with pytest.raises(ValueError, match="ref_pos"):
        simulate(good[0][0], good[1][0], good[2][0], C)
    with pytest.raises(ValueError, match="ref_vel"):
        simulate(good[0], np.concatenate([good[1]] * 2), good[2], C)
    with pytest.raises(ValueError, match="config"):
        simulate(*good, config={"mass_kg": 1.0})
    with pytest.raises(ValueError, match="rk4_substeps"):
        simulate(*good, C, rk4_substeps=0)
    with pytest.raises(ValueError, match="v_mps"):
        trim([np.nan, 0, 0])


def test_record_false_and_batching_change_nothing():
    pos, vel, acc, _ = _tracking_cases(T_OUTER)
    ref = (np.stack([pos, pos[::-1]], 1), np.stack([vel, vel[::-1]], 1),
           np.stack([acc, acc[::-1]], 1))
    ref = tuple(np.concatenate([r] * 3) for r in ref)  # B = 12 > one chunk
    ref[0][:, 1, :, 1] += 4.0
    full = simulate(*ref, C)
    light = simulate(*ref, C, record=False)
    assert light.positions is None and light.rotor_thrusts_N is None
    for name in ("energy_J", "max_speed_mps", "min_separation_m", "t_min_separation_s",
                 "pair_min_separation_m"):
        np.testing.assert_array_equal(getattr(light, name), getattr(full, name))
    one = simulate(*(r[5:6] for r in ref), C)
    np.testing.assert_array_equal(one.energy_J[0], full.energy_J[5])
    np.testing.assert_array_equal(one.positions[0], full.positions[5])
    assert full.positions.shape == (12, 2, N + 1, 3)
    assert full.rotor_thrusts_N.shape == (12, 2, N, 4)
    np.testing.assert_array_equal(full.t_s, T_INNER)


def test_head_on_separation_between_samples():
    """Straight flights are exact trims, so the executed relative motion is linear and the
    closest approach is analytic. The crossing time is placed at 35 % of an inner interval."""
    speed, miss = 10.0, np.array([0.0, 2.0, 0.7])
    t_star = 6.0035
    va, vb = np.array([speed, 0, 0]), np.array([-speed, 0, 0.0])
    pa0 = np.array([-speed * t_star, 0, 0])
    pb0 = np.array([speed * t_star, 0, 0]) + miss
    res = simulate(*_stack(_straight(pa0, va), _straight(pb0, vb)), C)
    exact = np.linalg.norm(miss)
    assert abs(res.min_separation_m[0] - exact) < 1e-9  # spec: 1e-6 m
    assert abs(res.t_min_separation_s[0] - t_star) < 1e-9
    sampled = np.linalg.norm(res.positions[0, 0] - res.positions[0, 1], axis=-1).min()
    assert sampled - exact > 1e-3  # the samples alone would miss it
    np.testing.assert_array_equal(res.pair_min_separation_m[0],
                                  [[np.inf, res.min_separation_m[0]],
                                   [res.min_separation_m[0], np.inf]])


def test_curved_separation_matches_dense_hermite():
    """One UAV jogs towards the other's straight path: the refined minimum equals a dense
    evaluation of the same cubic Hermite interpolant and is below the sampled minimum."""
    pos, vel, acc, _ = _tracking_cases(T_OUTER)
    a = (pos[:1, None], vel[:1, None], acc[:1, None])
    b = _straight([20.0 + 0.0037, 4.3, 0.0], [0.0, 0.0, 0.0])  # hovers near the jog
    res = simulate(*_stack(a, b), C)
    r = res.positions[0, 0] - res.positions[0, 1]
    w = res.velocities[0, 0] - res.velocities[0, 1]
    h = C.inner_dt_s
    s = np.linspace(0, 1, 2001)[:, None, None]
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    dense = h00 * r[:-1] + h * h10 * w[:-1] + h01 * r[1:] + h * h11 * w[1:]
    dense_min = np.linalg.norm(dense, axis=-1).min()
    assert abs(res.min_separation_m[0] - dense_min) < 1e-9
    assert res.min_separation_m[0] <= np.linalg.norm(r, axis=-1).min()


def test_four_uav_pairs():
    refs = [_straight([0, 10 * i, 0], [5, 0, 0]) for i in range(3)]
    refs.append(_straight([0, 25, 0], [5, 0, 0]))
    res = simulate(*_stack(*refs), C, record=False)
    pm = res.pair_min_separation_m[0]
    assert pm.shape == (4, 4)
    np.testing.assert_allclose(pm, pm.T)
    assert np.all(np.isinf(np.diag(pm)))
    np.testing.assert_allclose(pm[0, 1:], [10, 20, 25], rtol=1e-12)
    assert res.min_separation_m[0] == pytest.approx(5.0, rel=1e-12)  # UAVs 2 and 3
    single = simulate(*refs[0], C)
    assert np.isinf(single.min_separation_m[0])


# ----- 5: one definition, two uses ---------------------------------------------------------------

def _random_states(rng, n):
    x = np.empty((n, 12))
    x[:, :3] = rng.normal(size=(n, 3)) * 20
    x[:, 3:6] = rng.normal(size=(n, 3)) * 8
    x[:, 6:9] = rng.uniform(-1.2, 1.2, size=(n, 3))
    x[:, 9:] = rng.normal(size=(n, 3)) * 3
    return x


def _close(a, b):
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    return np.all(np.abs(a - b) <= 1e-12 * np.maximum(1.0, np.abs(b)))


def test_casadi_forms_share_the_code():
    for name, jitted in dyn._SHARED.items():
        assert dyn.symbolic(name).__code__ is jitted.py_func.__code__
    with pytest.raises(ValueError, match="name"):
        dyn.symbolic("not_a_function")


def test_casadi_dynamics_equals_numba():
    P = params_from_config(C)
    fn = casadi_dynamics(C)
    rng = np.random.default_rng(11)
    for x in _random_states(rng, 200):
        f = rng.uniform(0, C.rotor_thrust_max_N, 4)
        assert _close(fn(x, f), dyn.rigid_body_rhs(tuple(x), tuple(f), P))


def test_casadi_controller_equals_numba():
    P = params_from_config(C)
    fns = casadi_controller(C)
    rng = np.random.default_rng(12)
    for i, x in enumerate(_random_states(rng, 300)):
        # Reference errors up to tens of metres: tilt limit and vertical floor both active.
        scale = 0.1 if i % 3 == 0 else 10.0
        p_ref = x[:3] + rng.normal(size=3) * scale
        v_ref = x[3:6] + rng.normal(size=3) * scale
        a_ref = rng.normal(size=3) * scale
        e_int = rng.normal(size=3)
        args = (tuple(x[:3]), tuple(x[3:6]), tuple(p_ref), tuple(v_ref), tuple(a_ref),
                tuple(e_int), 0.1)
        sp_nb = ctl.position_control(*args, P)
        assert _close(fns["outer"](*(np.array(a) for a in args)), sp_nb)
        sp = (rng.uniform(0, 80), *(x[6:9] + rng.normal(size=3) * 0.5))
        assert _close(fns["inner"](x, sp), ctl.inner_control(tuple(x), sp, P))


def test_casadi_closed_loop_equals_numba_composition():
    P = params_from_config(C)
    fn = casadi_closed_loop_rhs(C)
    rng = np.random.default_rng(13)
    for x in _random_states(rng, 100):
        p_ref, v_ref, a_ref, e_int = (tuple(rng.normal(size=3) * 3) for _ in range(4))
        xt = tuple(x)
        thrust, roll, pitch = ctl.position_control(xt[:3], xt[3:6], p_ref, v_ref, a_ref, e_int,
                                                   0.0, P)
        f = ctl.inner_control(xt, (thrust, roll, pitch, 0.0), P)
        xdot, f_cas, power = fn(x, p_ref, v_ref, a_ref, e_int)
        assert _close(f_cas, f)
        assert _close(xdot, dyn.rigid_body_rhs(xt, f, P))
        assert _close(power, dyn.rotor_power_W(f, P))
        assert _close(power, sum(_power_W(fi) for fi in f))


def test_simulator_loop_applies_the_shared_control_law():
    """Re-derive the recorded thrusts from the recorded states: set-point from the reference
    sample at each outer tick, held over its five inner ticks (also catches a stale numba
    cache of the simulator after editing dynamics.py or controller.py)."""
    P = params_from_config(C)
    pos, vel, acc, _ = _tracking_cases(T_OUTER)
    res = simulate(pos[1:2, None], vel[1:2, None], acc[1:2, None], C)
    x = np.concatenate([res.positions, res.velocities, res.euler_rad, res.body_rates_radps],
                       axis=-1)[0, 0]
    n_sub = C.inner_per_outer
    for k in (0, 40, 41, 50, 60, 75, 90, 200):
        n = k * n_sub
        setpoint = ctl.position_control(tuple(x[n, :3]), tuple(x[n, 3:6]), tuple(pos[1, k]),
                                        tuple(vel[1, k]), tuple(acc[1, k]), (0.0, 0.0, 0.0),
                                        0.0, P)
        for j in range(n_sub):
            f = ctl.inner_control(tuple(x[n + j]), (*setpoint, 0.0), P)
            np.testing.assert_allclose(res.rotor_thrusts_N[0, 0, n + j], f, rtol=1e-12,
                                       atol=1e-12)


def _mixer_from_the_docs(thrust, tau, P):
    """docs/simulator.md's four saturation steps, written from the text alone."""
    lo, hi = P.rotor_thrust_min_N, P.rotor_thrust_max_N
    d13 = float(np.clip(tau[1] / (2 * P.arm_length_m), -(hi - lo) / 2, (hi - lo) / 2))  # 1.
    d24 = float(np.clip(tau[0] / (2 * P.arm_length_m), -(hi - lo) / 2, (hi - lo) / 2))
    base = float(np.clip(thrust / 4, lo, hi - max(abs(d13), abs(d24))))  # 2.
    d13 = float(np.clip(d13, -(base - lo), base - lo))  # 3.
    d24 = float(np.clip(d24, -(base - lo), base - lo))
    yaw = tau[2] / (4 * P.yaw_torque_per_thrust_m)  # 4.: what keeps every rotor in range
    yaw = float(np.clip(yaw, max(lo - base + abs(d13), base - hi + abs(d24)),
                        min(hi - base - abs(d13), base - lo - abs(d24))))
    return base + yaw - d13, base - yaw - d24, base + yaw + d13, base - yaw + d24


def test_mixer_saturation_follows_the_documented_priority():
    P = params_from_config(C)
    rng = np.random.default_rng(13)
    cases = [(thrust, tuple(rng.normal(0.0, scale, 3)))
             for thrust in (0.5, 4.0, 9.81, 30.0, 39.24, 50.0, 78.0)
             for scale in (0.01, 0.5, 5.0, 50.0) for _ in range(10)]
    low_regime_total_kept = 0
    for thrust, tau in cases:
        f = ctl.mix_and_clip(thrust, tau, P)
        np.testing.assert_allclose(f, _mixer_from_the_docs(thrust, tau, P), rtol=0, atol=1e-12)
        assert min(f) >= P.rotor_thrust_min_N and max(f) <= P.rotor_thrust_max_N
        if thrust / 4 <= (P.rotor_thrust_max_N - P.rotor_thrust_min_N) / 2:
            # Total thrust first; roll and pitch each within ±min(T/4 − T_min, T_max − T/4).
            total, moments = dyn.thrust_and_moments(f, P)
            assert total == pytest.approx(thrust, rel=1e-12)
            bound = 2 * P.arm_length_m * min(thrust / 4 - P.rotor_thrust_min_N,
                                             P.rotor_thrust_max_N - thrust / 4)
            assert abs(moments[0]) <= bound + 1e-12 and abs(moments[1]) <= bound + 1e-12
            low_regime_total_kept += 1
    # Above 4 × weight the collective gives way to roll and pitch (up to half the range).
    f = ctl.mix_and_clip(70.0, (2.0, 0.0, 0.0), P)
    total, moments = dyn.thrust_and_moments(f, P)
    assert total < 70.0 and moments[0] == pytest.approx(2.0)
    assert low_regime_total_kept > 100


def test_recorded_batches_beyond_the_maximum_are_refused_by_name(monkeypatch):
    pos, vel, acc = _stack(_straight([0, 0, 0], [5, 0, 0]), _straight([0, 50, 0], [5, 0, 0]))
    monkeypatch.setattr(sim, "MAX_RECORDED_FLIGHTS", 1)
    with pytest.raises(ValueError, match="ref_pos: 2 UAV flights recorded at once; at most 1"):
        simulate(pos, vel, acc, C)
    assert np.isfinite(simulate(pos, vel, acc, C, record=False).energy_J).all()
