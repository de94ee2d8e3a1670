"""Maneuver waypoints (eqs. 11–12, 15–16, 19–20, 28) checked against their geometric meaning."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.doe import sample_encounters
from trace_ocp.maneuvers.waypoints import (
    Strategy,
    attribute_bounds,
    plan,
    t2_bounds,
)

T_COL = DEFAULT_CONFIG.t_col_doe_s
ENCOUNTERS = sample_encounters(200, seed=7)


def _state(i: int, dim: int = 2) -> tuple[np.ndarray, np.ndarray]:
    p = np.stack([ENCOUNTERS.p_a[i], ENCOUNTERS.p_b[i]])
    v = np.stack([ENCOUNTERS.v_a[i], ENCOUNTERS.v_b[i]])
    if dim == 3:
        p, v = np.pad(p, ((0, 0), (0, 1))), np.pad(v, ((0, 0), (0, 1)))
    return p, v


def _distance_to_line(points: np.ndarray, p1: np.ndarray, v1: np.ndarray) -> np.ndarray:
    d = points - p1
    u = v1 / np.linalg.norm(v1)
    return np.linalg.norm(d - np.outer(d @ u, u), axis=1)


@settings(max_examples=200, deadline=None)
@given(i=st.integers(0, len(ENCOUNTERS) - 1), strategy=st.sampled_from(list(Strategy)),
       u_t2=st.floats(0, 1), u_value=st.floats(0, 1))
def test_p4_p5_on_original_path_and_on_schedule(i, strategy, u_t2, u_value):
    p, v = _state(i, 3 if strategy is Strategy.AC else 2)
    lo, hi = t2_bounds(T_COL)
    a_lo, a_hi = attribute_bounds(strategy, v)
    t2 = lo + u_t2 * (hi - lo)
    result = plan(strategy, p, v, T_COL, t2, a_lo + u_value * (a_hi - a_lo))
    times = result.times_s[0, 0]
    np.testing.assert_allclose(times, [0.0, t2, T_COL, 2 * T_COL - t2, DEFAULT_CONFIG.horizon_s])
    for k in range(2):
        w = result.waypoints_m[0, k]
        # P1, P2, P4, P5 sit exactly where the no-maneuver flight would be at t1, t2, t4, t5.
        np.testing.assert_allclose(w[[0, 1, 3, 4]], p[k] + np.outer(times[[0, 1, 3, 4]], v[k]),
                                   atol=1e-9)


def test_dc_isosceles_triangle_with_base_angle_phi():
    p, v = _state(3)
    phi = np.deg2rad(12.0)
    result = plan("dc", p, v, T_COL, 1.0, phi)
    for k in range(2):
        p2, p3, p4 = result.waypoints_m[0, k, 1:4]
        a, b = p3 - p2, p3 - p4
        assert np.linalg.norm(a) == pytest.approx(np.linalg.norm(b), rel=1e-12)
        base = p4 - p2
        angle = np.arccos(a @ base / np.linalg.norm(a) / np.linalg.norm(base))
        assert angle == pytest.approx(phi, rel=1e-12)
        # Left of the heading: the cross product heading × deviation points up (+z).
        assert v[k, 0] * a[1] - v[k, 1] * a[0] > 0
        # Average speed on [t2, t3] is |V1| / cos φ (eq. 16).
        assert np.linalg.norm(a) / (T_COL - 1.0) == pytest.approx(
            np.linalg.norm(v[k]) / np.cos(phi), rel=1e-12)


def test_sc_faster_speeds_up_slower_slows_down():
    p = np.array([[-20.0, 0.0], [-10.0, 0.0]])
    v = np.array([[5.0, 0.0], [3.0, 0.0]])
    dv = 1.5
    result = plan("sc", p, v, T_COL, 2.0, dv)
    w = result.waypoints_m[0]
    span = T_COL - 2.0
    assert np.linalg.norm(w[0, 2] - w[0, 1]) / span == pytest.approx(5.0 + dv)
    assert np.linalg.norm(w[1, 2] - w[1, 1]) / span == pytest.approx(3.0 - dv)
    # Eq. 12: the second half mirrors the first, so the mean speed over [t2, t4] is unchanged.
    assert np.linalg.norm(w[0, 3] - w[0, 2]) / span == pytest.approx(5.0 - dv)
    # A speed tie is broken identically whichever UAV asks (encounter.faster_uav).
    tie_v = np.array([[3.0, 0.0], [0.0, 3.0]])
    first = plan("sc", p, tie_v, T_COL, 2.0, dv).waypoints_m[0]
    second = plan("sc", p[::-1], tie_v[::-1], T_COL, 2.0, dv).waypoints_m[0]
    np.testing.assert_array_equal(first, second[::-1])


def test_ac_a_climbs_b_descends_compass_unchanged():
    p, v = _state(5, dim=3)
    psi = np.deg2rad(10.0)
    result = plan("ac", p, v, T_COL, 0.5, psi)
    w = result.waypoints_m[0]
    rise = T_COL - 0.5
    for k, sign in ((0, 1.0), (1, -1.0)):
        d = w[k, 2] - w[k, 1]
        horizontal = np.linalg.norm(v[k, :2]) * rise
        assert d[2] == pytest.approx(sign * horizontal * np.tan(psi), rel=1e-12)
        np.testing.assert_allclose(d[:2], v[k, :2] * rise, rtol=1e-12)
    # A 2-D encounter is lifted to 3-D for AC.
    p2, v2 = _state(5)
    assert plan("ac", p2, v2, T_COL, 0.5, psi).waypoints_m.shape == (1, 2, 5, 3)


def test_bounds_follow_eqs_15_19_28():
    v = np.array([[4.0, 0.0], [0.0, 12.0]])
    assert attribute_bounds("sc", v) == (0.0, pytest.approx(3.0))  # min(4, 15 − 12)
    assert attribute_bounds("dc", v)[1] == pytest.approx(np.deg2rad(30.0))
    assert attribute_bounds("ac", v)[1] == pytest.approx(np.deg2rad(30.0))
    assert t2_bounds(5.0) == (pytest.approx(0.1), pytest.approx(3.0))


def test_batch_matches_single():
    p, v = _state(11)
    t2 = np.array([0.1, 1.0, 2.5])
    phi = np.deg2rad([3.0, 10.0, 25.0])
    batch = plan("dc", p, v, T_COL, t2, phi)
    assert batch.waypoints_m.shape == (3, 2, 5, 2)
    for j in range(3):
        np.testing.assert_array_equal(batch.waypoints_m[j],
                                      plan("dc", p, v, T_COL, t2[j], phi[j]).waypoints_m[0])


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"t2_s": 0.0}, "t2_s"),
    ({"t2_s": 3.5}, "t2_s"),
    ({"attribute": np.deg2rad(31.0)}, "phi_rad"),
    ({"attribute": -0.1}, "phi_rad"),
    ({"attribute": np.nan}, "attribute"),
    ({"t_col_s": 0.1}, "t_col_s"),
    ({"t_col_s": 9.0}, "t_col_s"),
    ({"t_col_s": 7.0, "t2_s": 2.0}, "t2_s"),
    ({"strategy": "zz"}, "strategy"),
])
def test_bad_input_names_the_field(kwargs, field):
    p, v = _state(0)
    args = {"strategy": "dc", "positions_m": p, "velocities_mps": v, "t_col_s": T_COL,
            "t2_s": 1.0, "attribute": 0.1} | kwargs
    with pytest.raises(ValueError, match=field):
        plan(**args)


def test_bad_states_rejected():
    p, v = _state(0)
    with pytest.raises(ValueError, match="velocities_mps"):
        plan("dc", p, np.zeros_like(v), T_COL, 1.0, 0.1)
    with pytest.raises(ValueError, match="positions_m"):
        plan("dc", p[:1], v[:1], T_COL, 1.0, 0.1)
    with pytest.raises(ValueError, match="AC"):
        plan("ac", np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]]),
             np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]), T_COL, 1.0, 0.1)
    with pytest.raises(ValueError, match=r"positions_m\[1\]: coincides"):
        plan("dc", np.zeros((2, 2)), v, T_COL, 1.0, 0.1)
    with pytest.raises(ValueError, match=r"velocities_mps\[0\]: speed 100 m/s exceeds V_max"):
        plan("dc", p, v * 100.0 / np.linalg.norm(v[0]), T_COL, 1.0, 0.1)
    with pytest.raises(ValueError, match=r"positions_m\[1\]: coordinates must lie within"):
        plan("dc", p * [[1.0], [1e300]], v, T_COL, 1.0, 0.1)


def test_reciprocal_problem_validates_once_for_every_optimizer():
    """The shared entry check of IPOPT's driver, the boundary method, PSO and the oracle: its
    bounds are the module's own, and bad input is refused naming the argument."""
    from trace_ocp.maneuvers.waypoints import reciprocal_problem

    p = np.array([[-20.0, 0.0], [20.0, 0.5]])
    v = np.array([[4.0, 0.0], [-4.0, 0.0]])
    prob = reciprocal_problem(p, v, 4.8, "dc")
    assert prob.strategy is Strategy.DC and prob.t_col_s == 4.8
    assert prob.t2_bounds == t2_bounds(4.8)
    assert prob.attribute_bounds == attribute_bounds("dc", v)
    for bad_t_col in ("soon", True, None):
        with pytest.raises(ValueError, match="t_col_s"):
            reciprocal_problem(p, v, bad_t_col, "dc")
    with pytest.raises(ValueError, match="2 UAVs"):
        reciprocal_problem(np.vstack([p, [[0.0, 9.0]]]), np.vstack([v, [[1.0, 0.0]]]), 4.8, "dc")
    with pytest.raises(ValueError, match="config"):
        reciprocal_problem(p, v, 4.8, "dc", config=None)


def test_reciprocal_signs_are_a_rule_of_the_unordered_pair() -> None:
    """One definition for plan() and the NLPs: the faster UAV speeds up in SC (whichever way
    the pair is listed, exact ties included), both veer alike in DC, A climbs and B descends
    in AC; and plan's waypoints follow it."""
    from trace_ocp.maneuvers.waypoints import reciprocal_signs
    from trace_ocp.optimize.ocp.problem import ReciprocalRule

    rng = np.random.default_rng(5)
    for _ in range(50):
        p = rng.normal(scale=30.0, size=(2, 2))
        v = rng.uniform(-8.0, 8.0, (2, 2))
        if rng.uniform() < 0.2:  # an exact speed tie
            v[1] = v[0][::-1].copy()
        sc = reciprocal_signs("SC", p, v)
        assert sorted(sc) == [-1.0, 1.0]
        np.testing.assert_array_equal(reciprocal_signs("SC", p[::-1], v[::-1]), sc[::-1])
        speeds = np.linalg.norm(v, axis=1)
        if speeds[0] != speeds[1]:
            assert sc[int(np.argmax(speeds))] == 1.0
        for s in ("SC", "DC", "AC"):
            np.testing.assert_array_equal(ReciprocalRule(Strategy(s)).signs(p, v),
                                          reciprocal_signs(s, p, v))
    np.testing.assert_array_equal(reciprocal_signs("DC", p, v), [1.0, 1.0])
    np.testing.assert_array_equal(reciprocal_signs("AC", p, v), [1.0, -1.0])


# ----------------------------------------------------------------------------------------------
# The per-UAV assignment and planner (the reciprocal maneuver is their special case)
# ----------------------------------------------------------------------------------------------

def test_reciprocal_assignment_signs_and_json():
    from trace_ocp.maneuvers.waypoints import reciprocal_assignment

    p = np.array([[-20.0, 0.0, 10.0], [20.0, 0.5, 10.0]])
    v = np.array([[5.0, 0.0, 0.0], [-4.0, 0.0, 0.0]])  # A is the faster one
    sc = reciprocal_assignment("SC", p, v, 0.4, 1.5)
    assert sc.strategies == (Strategy.SC, Strategy.SC) and sc.t2_s == (0.4, 0.4)
    assert sc.attribute == (1.5, -1.5)
    assert reciprocal_assignment("DC", p, v, 0.4, 0.2).attribute == (0.2, 0.2)
    ac = reciprocal_assignment("AC", p, v, 0.4, 0.1)
    assert ac.attribute == (0.1, -0.1)
    assert ac.to_list()[1] == {"strategy": "AC", "t2_s": 0.4,
                               "psi_deg": pytest.approx(-np.degrees(0.1))}


def test_plan_uavs_composes_per_uav_strategies_by_hand():
    """A climbs (AC), B veers (DC), each on its own apex: P3 = P2 + V̄23·(t3 − t2) with V̄23
    written out from §5.2.1 and eq. 16, P4 on the path at 2·t3 − t2 (eq. 20)."""
    from trace_ocp.maneuvers.waypoints import code_of, plan_uavs

    p = np.array([[-20.0, 0.0, 10.0], [20.0, 0.5, 10.0]])
    v = np.array([[4.0, 0.0, 0.0], [-4.0, 0.0, 0.0]])
    psi, phi = 0.2, -0.3
    times, wp = plan_uavs(p, v, np.array([[code_of(Strategy.AC), code_of(Strategy.DC)]]),
                          np.array([[0.5, 1.0]]), np.array([4.0, 4.5]),
                          np.array([[psi, phi]]), DEFAULT_CONFIG.horizon_s)
    np.testing.assert_allclose(times[0], [[0, 0.5, 4.0, 7.5, 12.0], [0, 1.0, 4.5, 8.0, 12.0]])
    v_a = 4.0 * np.array([np.cos(psi), 0.0, np.sin(psi)]) / np.cos(psi)  # climbs, same compass
    v_b = -4.0 * np.array([np.cos(phi), np.sin(phi), 0.0]) / np.cos(phi)  # veers by φ
    np.testing.assert_allclose(wp[0, 0, 2], p[0] + v[0] * 0.5 + v_a * 3.5, atol=1e-12)
    np.testing.assert_allclose(wp[0, 1, 2], p[1] + v[1] * 1.0 + v_b * 3.5, atol=1e-12)
    np.testing.assert_allclose(wp[0, :, 3], p + v * np.array([[7.5], [8.0]]), atol=1e-12)


@pytest.mark.parametrize("strategy", ["SC", "DC", "AC"])
def test_plan_is_the_planner_of_the_reciprocal_assignment(strategy):
    from trace_ocp.maneuvers.waypoints import plan_uavs, reciprocal_assignment

    p, v = _state(3, dim=3)
    t2, value = 0.7, 0.2
    pl = plan(strategy, p, v, T_COL, t2, value)
    assignment = reciprocal_assignment(strategy, p, v, t2, value)
    times, wp = plan_uavs(p, v, assignment.codes()[None], np.array(assignment.t2_s)[None],
                          T_COL, np.array(assignment.attribute)[None],
                          DEFAULT_CONFIG.horizon_s)
    np.testing.assert_array_equal(pl.times_s, times)
    np.testing.assert_array_equal(pl.waypoints_m, wp)


def test_assignment_refusals_name_the_field():
    from trace_ocp.maneuvers.mixed import MIXED_STRATEGIES, MixedAssignment
    from trace_ocp.maneuvers.waypoints import STRAIGHT_CODE, Assignment, code_of

    assert Assignment(("AC", None), (0.5, 0.0), (0.1, 0.0)).codes().tolist() == [
        code_of(Strategy.AC), STRAIGHT_CODE]
    # The mixed maneuver's codes are its strategies' positions (batched arrays index by them).
    assert [code_of(s) for s in MIXED_STRATEGIES] == list(range(len(MIXED_STRATEGIES)))
    with pytest.raises(ValueError, match=r"strategies\[0\]: must be SC, DC or None"):
        MixedAssignment(("AC", None), (0.5, 0.0), (0.1, 0.0))
    with pytest.raises(ValueError, match=r"strategies\[1\]: must be SC, DC, AC or None"):
        Assignment(("SC", "XX"), (0.5, 0.5), (0.1, 0.1))
    with pytest.raises(ValueError, match=r"attribute\[1\]: must be finite"):
        Assignment(("SC", "DC"), (0.5, 0.5), (0.1, float("nan")))
    with pytest.raises(ValueError, match="attribute: must be finite"):
        from trace_ocp.maneuvers.waypoints import reciprocal_assignment

        reciprocal_assignment("DC", *_state(3), 0.5, float("inf"))


def test_maneuvers_are_geometry_without_the_simulator_or_optimizers():
    """LAYOUT.md: maneuvers/ is numpy geometry; the flights live in trace_ocp.sim (sim.bump,
    sim.mixed). Importing every maneuvers module (and the result type) loads no numba,
    casadi, simulator or optimizer."""
    import subprocess
    import sys
    from pathlib import Path

    modules = ["trace_ocp.maneuvers.waypoints", "trace_ocp.maneuvers.reference",
               "trace_ocp.maneuvers.bump", "trace_ocp.maneuvers.mixed", "trace_ocp.result"]
    code = (f"import sys, {', '.join(modules)}; "
            "print(sorted(m for m in sys.modules if m in ('numba', 'casadi') "
            "or m.startswith(('trace_ocp.sim', 'trace_ocp.optimize', 'trace_ocp.minsnap'))))")
    out = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1],
                         capture_output=True, text=True, check=True, timeout=120).stdout
    assert out.strip() == "[]", out
