"""The frozen config holds SPEC.md §1 and refuses bad overrides by name."""

import dataclasses

import pytest

from trace_ocp.config import DEFAULT_CONFIG, ControllerGains, TraceConfig


def test_spec_values():
    c = DEFAULT_CONFIG
    assert (c.mass_kg, c.gravity_mps2, c.arm_length_m) == (1.0, 9.81, 0.25)
    assert (c.inertia_xx_kgm2, c.inertia_yy_kgm2, c.inertia_zz_kgm2) == (0.0128, 0.0128, 0.0232)
    assert c.yaw_torque_per_thrust_m == 0.0383
    assert c.drag_kgps == 0.25
    assert (c.rotor_thrust_min_N, c.rotor_thrust_max_N) == (0.0, 19.62)
    assert (c.power_coeff_W, c.power_exponent) == (5.8688, 1.4412)
    assert (c.v_max_mps, c.d_col_m, c.d_safe_m) == (15.0, 1.5, 3.0)
    assert (c.t_col_doe_s, c.mu, c.t2_min_s, c.horizon_s) == (5.0, 0.6, 0.1, 12.0)
    assert (c.outer_dt_s, c.inner_dt_s) == (0.05, 0.01)
    assert (c.phi_max_deg, c.psi_max_deg) == (30.0, 30.0)
    assert (c.pso_particles, c.pso_iterations, c.pso_rel_tol) == (20, 50, 1e-6)
    assert (c.doe_n_train, c.doe_n_test) == (3846, 425)
    assert c.t2_max_s == pytest.approx(3.0)
    assert (c.n_inner_steps, c.n_outer_steps, c.inner_per_outer) == (1200, 240, 5)
    # Total thrust bound is 8 × weight (Table 2).
    assert 4 * c.rotor_thrust_max_N == pytest.approx(8 * c.weight_N)


def test_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        DEFAULT_CONFIG.mass_kg = 2.0  # type: ignore[misc]


@pytest.mark.parametrize(("field", "value"), [
    ("mass_kg", 0.0), ("mass_kg", -1.0), ("mass_kg", float("nan")), ("mass_kg", "1"),
    ("d_safe_m", 1.0), ("mu", 0.0), ("mu", 1.5), ("inner_dt_s", 0.1), ("outer_dt_s", 0.07),
    ("horizon_s", 9.0), ("rotor_thrust_max_N", 2.0), ("drag_kgps", -0.1),
    ("phi_max_deg", 90.0), ("pso_particles", 0), ("pso_particles", 2.5), ("t2_min_s", 3.0),
    ("no_such_field", 1.0),
])
def test_bad_override_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        DEFAULT_CONFIG.replace(**{field: value})


def test_valid_override_and_gains():
    c = DEFAULT_CONFIG.replace(mass_kg=1.5, mu=1.0)
    assert c.mass_kg == 1.5 and c.mu == 1.0 and DEFAULT_CONFIG.mass_kg == 1.0
    with pytest.raises(ValueError, match="kp_pos_per_s2"):
        ControllerGains(kp_pos_per_s2=-1.0)
    with pytest.raises(ValueError, match="max_tilt_deg"):
        ControllerGains(max_tilt_deg=95.0)
    with pytest.raises(ValueError, match="gains"):
        TraceConfig(gains=None)  # type: ignore[arg-type]


def test_for_t_col_keeps_todays_config_up_to_t_col_doe_and_lengthens_the_horizon_after():
    import math

    from trace_ocp.config import FIRST_SIGHT_HORIZON_STEP_S
    from trace_ocp.maneuvers.waypoints import t2_bounds

    c = DEFAULT_CONFIG
    for t_col in (0.5, 2.5, c.t_col_doe_s, c.t_col_doe_s + 1e-12):
        assert c.for_t_col(t_col) is c
    late = c.for_t_col(10.0)
    assert late.horizon_s == pytest.approx(17.0) and late.n_outer_steps == 340
    assert late.replace(horizon_s=c.horizon_s) == c  # the horizon is all that changes
    with pytest.raises(ValueError, match="too late"):
        t2_bounds(10.0, c)
    lo, hi = t2_bounds(10.0, late)
    assert lo < hi == pytest.approx(c.mu * 10.0)
    # Rounded up to a whole horizon step (whole controller steps), never short of
    # t_col + (t_H − t_col_doe): five horizons for first sights of 5–10 s.
    step = FIRST_SIGHT_HORIZON_STEP_S
    assert c.for_t_col(5.01).horizon_s == pytest.approx(13.0)
    horizons = set()
    for t_col in [5.0 + 0.137 * k for k in range(37)]:
        cfg = c.for_t_col(t_col)
        assert cfg.horizon_s >= t_col + c.horizon_s - c.t_col_doe_s - 1e-9
        assert cfg.horizon_s < t_col + c.horizon_s - c.t_col_doe_s + step
        assert cfg.n_outer_steps % round(step / c.outer_dt_s) == 0
        t2_bounds(t_col, cfg)
        horizons.add(cfg.horizon_s)
    assert len(horizons) == 6  # 12 s (up to 5 s) and 13–17 s
    for bad in (0.0, -1.0, math.nan, math.inf, True, "5"):
        with pytest.raises(ValueError, match="t_col_s"):
            c.for_t_col(bad)
