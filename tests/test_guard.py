"""The reciprocal velocity guard of more than two UAVs (trace_ocp/decide/loop/guard.py), each
piece against an independent reference: ORCA's half-planes against the velocity obstacle's
definition sampled densely, the guarded velocity against a dense grid, the guard's flight
against the plan it leaves alone."""

from __future__ import annotations

import numpy as np
import pytest

from trace_ocp.config import DEFAULT_CONFIG as C
from trace_ocp.config import DEFAULT_INFLIGHT_SETTINGS as S
from trace_ocp.decide.loop.guard import VelocityGuard, guarded_velocity, half_planes

RADIUS_M, HORIZON_S, PERIOD_S = 3.25, 2.0, 0.1
# The velocity obstacle's definition, sampled: v is inside when |v t − p| < R for some
# t ∈ (0, τ] (t on a fine grid; the closest approach in t is also taken exactly).
T_GRID = np.linspace(1e-3, HORIZON_S, 4001)


def _inside(v: np.ndarray, p: np.ndarray, radius: float = RADIUS_M,
            horizon: float = HORIZON_S) -> np.ndarray:
    """(…,) whether velocities v (…, 2) lie in VO^τ of relative position p (2,)."""
    vv = np.sum(v * v, axis=-1)
    t_star = np.clip(np.sum(v * p, axis=-1) / np.maximum(vv, 1e-300), 1e-3, horizon)
    closest = np.sqrt(np.sum((v * t_star[..., None] - p) ** 2, axis=-1))
    return closest < radius


def _random_cases(seed: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    angle = rng.uniform(0, 2 * np.pi, n)
    dist = rng.uniform(RADIUS_M * 1.05, 25.0, n)
    p = dist[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    v = rng.uniform(-12.0, 12.0, (n, 2))
    return p, v


def test_the_half_plane_is_orcas_smallest_change_onto_the_obstacle():
    """u takes v onto the obstacle's boundary (just beyond along n it is outside, just before
    inside), and by the least change: no velocity nearer to v than |u| has the other
    membership (20 000 random points of that disc against the obstacle's definition)."""
    p, v = _random_cases(0, 200)
    point, normal = half_planes(p[:, None], v[:, None], np.zeros((200, 2)), RADIUS_M,
                                HORIZON_S, PERIOD_S)
    u, n = 2.0 * point[:, 0], normal[:, 0]
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    rng = np.random.default_rng(4)
    eps = 1e-4
    for q in range(200):
        on = v[q] + u[q]
        assert not _inside(on + eps * n[q], p[q]), q
        assert _inside(on - eps * n[q], p[q]), q
        dist = float(np.linalg.norm(u[q]))
        angle = rng.uniform(0, 2 * np.pi, 20000)
        rho = (dist - 1e-3) * np.sqrt(rng.uniform(0, 1, 20000))
        disc = v[q] + rho[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        assert np.all(_inside(disc, p[q]) == _inside(v[q], p[q])), q


def test_a_pair_already_closer_than_the_radius_separates_within_a_period():
    p = np.array([[[1.0, 0.0]]])
    v = np.array([[[0.0, 0.0]]])
    point, normal = half_planes(p, v, np.zeros((1, 2)), RADIUS_M, HORIZON_S, PERIOD_S)
    # The cut-off disc of R/Δt about p/Δt: away from the neighbour, fast enough to be out
    # within one period.
    assert np.allclose(normal[0, 0], [-1.0, 0.0])
    assert np.dot(2.0 * point[0, 0], normal[0, 0]) == pytest.approx(
        (RADIUS_M - 1.0) / PERIOD_S)


def test_the_half_planes_of_a_pair_are_reciprocal_bit_for_bit():
    """A's view of B and B's of A: the same change u and normal n, negated (ORCA's halves)."""
    p, v = _random_cases(1, 500)
    rest = np.zeros((500, 2))  # the point is then u/2 itself
    ua, na = half_planes(p[:, None], v[:, None], rest, RADIUS_M, HORIZON_S, PERIOD_S)
    ub, nb = half_planes(-p[:, None], -v[:, None], rest, RADIUS_M, HORIZON_S, PERIOD_S)
    assert np.array_equal(na, -nb)
    assert np.array_equal(ua, -ub)


def test_the_guarded_velocity_is_the_closest_within_every_half_plane():
    """Against a dense grid of velocities (no feasible grid point is closer to the preferred
    velocity) and SLSQP on the same program (the same optimum within 1e-6 m/s)."""
    from scipy.optimize import minimize

    rng = np.random.default_rng(3)
    grid = np.stack(np.meshgrid(np.linspace(-15, 15, 601), np.linspace(-15, 15, 601)),
                    axis=-1).reshape(-1, 2)
    checked = 0
    for _ in range(60):
        k = int(rng.integers(1, 6))
        angle = rng.uniform(0, 2 * np.pi, k)
        normal = np.stack([np.cos(angle), np.sin(angle)], axis=1)[None]
        point = rng.uniform(-4, 4, (1, k, 2))
        pref = rng.uniform(-6, 6, (1, 2))
        got = guarded_velocity(pref, point, normal)[0]
        inside = np.all(np.einsum("gd,kd->gk", grid, normal[0])
                        >= np.sum(point[0] * normal[0], axis=1) - 1e-12, axis=1)
        if not inside.any():
            continue
        checked += 1
        assert np.all(np.sum((got - point[0]) * normal[0], axis=1) >= -1e-9)
        best = np.sum((grid[inside] - pref[0]) ** 2, axis=1).min()
        assert np.sum((got - pref[0]) ** 2) <= best + 1e-9
        c = np.sum(point[0] * normal[0], axis=1)
        ref = minimize(lambda x, t=pref[0]: float(np.sum((x - t) ** 2)), grid[inside][0],
                       constraints=[{"type": "ineq", "fun": lambda x, a=normal[0], b=c:
                                     a @ x - b}], method="SLSQP",
                       options={"ftol": 1e-14, "maxiter": 200})
        assert np.linalg.norm(got - ref.x) < 1e-6, (got, ref.x)
    assert checked > 40


def test_the_preferred_velocity_is_kept_where_no_half_plane_binds():
    pref = np.array([[3.0, -1.0]])
    assert np.array_equal(guarded_velocity(pref, np.zeros((1, 0, 2)), np.zeros((1, 0, 2))),
                          pref)
    point = np.array([[[0.0, -5.0], [-9.0, 0.0]]])
    normal = np.array([[[0.0, 1.0], [1.0, 0.0]]])
    assert np.array_equal(guarded_velocity(pref, point, normal), pref)


def _plan(p0: np.ndarray, v0: np.ndarray, ticks: int, t0_s: float) -> tuple[np.ndarray, ...]:
    tau = t0_s + np.arange(ticks) * C.outer_dt_s
    pos = p0[:, None, :] + v0[:, None, :] * tau[None, :, None]
    vel = np.broadcast_to(v0[:, None, :], pos.shape).copy()
    return pos, vel, np.zeros_like(pos)


def _views(p: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = p.shape[0]
    others = [[j for j in range(n) if j != i] for i in range(n)]
    return p[others], v[others]


def test_the_guard_leaves_a_plan_alone_and_turns_converging_uavs_apart():
    """Three UAVs on straight plans: far apart, the guard flies the plans exactly; converging
    on one point, the reference it flies (integrated at the sample rate, the UAVs taken to be
    where their references are) keeps them apart where the plans would collide, and once
    past, the offsets return toward the plans."""
    per = round(1.0 / S.sensor_rate_hz / C.outer_dt_s)
    heading = np.deg2rad([0.0, 120.0, 240.0])
    v0 = -6.0 * np.stack([np.cos(heading), np.sin(heading), 0 * heading], axis=1)
    for start_m, collide in ((40.0, True), (400.0, False)):
        p0 = start_m * np.stack([np.cos(heading), np.sin(heading), 0 * heading], axis=1)
        guard = VelocityGuard(3, RADIUS_M, 1, S, C)
        p, v = p0.copy(), v0.copy()
        closest, flown = np.inf, []
        for j in range(150):
            t = j * per * C.outer_dt_s
            plan = _plan(p0, v0, per, t)
            est_p, est_v = _views(p, v)
            pos, vel, _ = guard.segment(t, plan, (p, v), est_p, est_v,
                                        np.zeros(3, dtype=bool))
            flown.append(pos)
            p, v = pos[:, -1] + vel[:, -1] * C.outer_dt_s, vel[:, -1].copy()
            gaps = pos[:, None, :, :2] - pos[None, :, :, :2]
            d = np.sqrt(np.sum(gaps ** 2, axis=-1)) + np.eye(3)[..., None] * 1e9
            closest = min(closest, float(d.min()))
        planned = np.concatenate([_plan(p0, v0, per, j * per * C.outer_dt_s)[0]
                                  for j in range(150)], axis=1)
        if collide:
            assert closest >= C.d_safe_m, closest
            assert guard.binding.min() > 0
            assert np.abs(np.concatenate(flown, axis=1)[:, -1] - planned[:, -1]).max() < 1.0
        else:
            assert guard.binding.max() == 0
            assert np.array_equal(np.concatenate(flown, axis=1), planned)


def test_the_guard_refuses_a_radius_that_is_not_positive():
    with pytest.raises(ValueError, match="radius_m"):
        VelocityGuard(3, 0.0, 1, S, C)
    with pytest.raises(ValueError, match="radius_m"):
        VelocityGuard(3, float("nan"), 1, S, C)


def test_the_guard_switch_is_checked():
    import dataclasses

    with pytest.raises(ValueError, match="guard"):
        dataclasses.replace(S, guard="yes")
    with pytest.raises(ValueError, match="guard_horizon_s"):
        dataclasses.replace(S, guard_horizon_s=0.0)


def test_a_flight_without_conflict_is_the_same_with_and_without_the_guard():
    """Three UAVs on parallel paths 20 m apart: the guard never binds, so it flies the plans
    as they are, bit for bit (plan + an offset of exactly zero), and records zero offsets."""
    import dataclasses

    from trace_ocp.decide.loop import fly_in_flight
    from trace_ocp.learn import DecisionModels

    models = DecisionModels.load()
    p = np.array([[[0.0, 0.0], [0.0, 20.0], [0.0, 40.0]]])
    v = np.array([[[5.0, 0.0], [5.0, 0.0], [5.0, 0.0]]])
    on = fly_in_flight(p, v, models, record=True)
    off = fly_in_flight(p, v, models, record=True,
                        settings=dataclasses.replace(S, guard=False))
    assert np.array_equal(on.positions_m, off.positions_m)
    assert on.guard_offset_m.shape == (1, 3, on.sample_times_s.size)
    assert np.all(on.guard_offset_m == 0.0) and off.guard_offset_m is None
