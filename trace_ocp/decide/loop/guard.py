"""The reciprocal velocity guard of the joint decision in flight (docs/inflight.md "N UAVs",
"The guard"): every UAV of an encounter of more than two keeps, under its joint plan, ORCA's
half-plane of every neighbour over a short horizon.

Why: each UAV computes the cluster's joint plan from its own views (:mod:`~.cluster`). Under
noise the views differ, and so do the plans: the replicas decide at different samples, on
different edge sets, and the gains of a plan that cannot reach its σ target jump between
views. Pairs whose two UAVs fly plans from different views can then pass closer than either
planned. The guard makes any such pass safe without agreeing: a velocity constraint each UAV
evaluates from its own views, whose reciprocal halves add up (van den Berg, Guy, Lin and
Manocha, "Reciprocal n-body collision avoidance", 2011).

At every sensor sample, for UAV A with its plan's reference velocity v_ref and a guard offset
(δp, δv) from that reference:

1. **ORCA's half-plane of each neighbour B** (:func:`half_planes`, the paper's §IV): with
   p = p_B − p_A, the relative velocity v = v_A − v_B of the views (the own velocity through
   the same window as the neighbour's, for the timing reason of :mod:`~.orca_loop`) and the
   radius R below, the velocity obstacle VO^τ = {v : ∃ t ∈ [0, τ], |v t − p| < R}
   (a cone truncated by the disc of radius R/τ about p/τ; within R already: the disc of R/Δt
   about p/Δt, Δt the sensor period). u is the smallest change of v onto VO's boundary, n the
   boundary's outward normal there; ORCA_A^τ = {v' : (v' − (v_A + u/2))·n ≥ 0}.
2. **The guarded velocity** (:func:`guarded_velocity`): the velocity closest to the preferred
   one, v_ref − k δp (the plan, with the offset returning to it), within every half-plane; none
   there (three UAVs squeezing one), the one least inside any of them. Clipped to V_max.
3. **The offset** follows the guarded velocity less v_ref with a first-order lag
   (:func:`lagged_reference`, the ORCA loop's reference too; time constant ``guard_lag_s``)
   and the UAV flies its plan plus the offset. With no half-plane binding, the guarded
   velocity is the preferred one and the offset decays to zero: the plan is flown as planned.

R is what the joint plans keep a pair apart at the guard's horizon
(:func:`~.joint.plan_target_m`: d_safe + ``cluster_margin_m`` + ``cluster_margin_sigmas`` σ of
a view's predicted miss there): the guard binds only where a pass is predicted closer than the
plans themselves aim for, which with exact views (σ = 0, every replica the same) is rare.
Planar (x, y), as ORCA; z stays the plan's.
"""

from __future__ import annotations

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, InFlightSettings, TraceConfig
from trace_ocp.decide.loop.sensing import WindowEstimate
from trace_ocp.decide.orca import _clip_speed

__all__ = ["VelocityGuard", "guarded_velocity", "half_planes", "lagged_reference"]

PLANE_DIM = 2
# Below this a vector has no direction (m, m/s).
_TINY = 1e-12


def _perp(x: np.ndarray) -> np.ndarray:
    """x rotated by +90° (..., 2)."""
    return np.stack([-x[..., 1], x[..., 0]], axis=-1)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def half_planes(rel_p_m: np.ndarray, rel_v_mps: np.ndarray, own_v_mps: np.ndarray,
                radius_m: float, horizon_s: float, period_s: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """ORCA's half-planes (step 1 of the module docstring) of R UAVs against K neighbours:
    ``rel_p_m`` p_B − p_A and ``rel_v_mps`` v_A − v_B (R, K, 2), ``own_v_mps`` v_A (R, 2).
    Returns (point, outward normal) (R, K, 2) each: the allowed velocities v' satisfy
    (v' − point)·normal ≥ 0."""
    p, v = rel_p_m, rel_v_mps
    dist2 = np.sum(p * p, axis=-1)
    inside = dist2 <= radius_m * radius_m
    # The cut-off disc: p/τ with radius R/τ, or within R already p/Δt with R/Δt.
    cut = np.where(inside, period_s, horizon_s)[..., None]
    centre, small_r = p / cut, radius_m / cut[..., 0]
    w = v - centre
    w_norm = np.sqrt(np.sum(w * w, axis=-1))
    w_dot_p = np.sum(w * p, axis=-1)
    # The closest boundary point lies on the cut-off arc where w points back from p within the
    # tangent points (the angle of w from −p below 90° less the cone's half-angle).
    on_arc = inside | ((w_dot_p < 0.0) & (w_dot_p * w_dot_p > radius_m ** 2 * w_norm ** 2))
    unit_w = w / np.maximum(w_norm, _TINY)[..., None]
    arc_n = np.where((w_norm > _TINY)[..., None], unit_w, -p / np.sqrt(
        np.maximum(dist2, _TINY))[..., None])
    arc_u = (small_r - w_norm)[..., None] * arc_n
    # The legs: the cone's edges at ± its half-angle α from p (sin α = R/|p|), outward normal
    # away from the axis; the side of w picks the leg.
    leg = np.sqrt(np.maximum(dist2 - radius_m ** 2, 0.0))
    px, py = p[..., 0], p[..., 1]
    left = _cross(p, w) > 0.0
    sign = np.where(left, 1.0, -1.0)
    direction = np.stack([px * leg - sign * py * radius_m,
                          sign * px * radius_m + py * leg], axis=-1) / np.maximum(
        dist2, _TINY)[..., None]
    leg_n = sign[..., None] * _perp(direction)
    leg_u = np.sum(v * direction, axis=-1)[..., None] * direction - v
    normal = np.where(on_arc[..., None], arc_n, leg_n)
    u = np.where(on_arc[..., None], arc_u, leg_u)
    return own_v_mps[:, None, :] + 0.5 * u, normal


def guarded_velocity(preferred_mps: np.ndarray, point: np.ndarray, normal: np.ndarray
                     ) -> np.ndarray:
    """Step 2 of the module docstring for R UAVs: the velocity (R, 2) closest to
    ``preferred_mps`` (R, 2) within the half-planes (``point``, ``normal``) (R, K, 2); where
    none satisfies them all, the candidate least inside any. The optimum of a 2-D quadratic
    program lies at the preferred velocity, its projection on one line, or where two lines
    cross: every candidate is checked."""
    n_row, k = point.shape[:2]
    offset = np.sum(point * normal, axis=-1)  # line k: normal·v' = offset
    cands = [preferred_mps[:, None, :]]
    gap = offset - np.sum(preferred_mps[:, None, :] * normal, axis=-1)
    cands.append(preferred_mps[:, None, :] + gap[..., None] * normal)
    first, second = np.triu_indices(k, k=1)
    if first.size:
        n1, n2 = normal[:, first], normal[:, second]
        det = _cross(n1, n2)
        ok = np.abs(det) > 1e-9
        safe = np.where(ok, det, 1.0)
        c1, c2 = offset[:, first], offset[:, second]
        # Solve n1·x = c1, n2·x = c2.
        x = (c1 * n2[..., 1] - c2 * n1[..., 1]) / safe
        y = (n1[..., 0] * c2 - n2[..., 0] * c1) / safe
        meet = np.stack([x, y], axis=-1)
        cands.append(np.where(ok[..., None], meet, preferred_mps[:, None, :]))
    cand = np.concatenate(cands, axis=1)  # (R, C, 2)
    # Signed violation of every candidate against every line (> 0 inside the obstacle side).
    viol = offset[:, None, :] - np.einsum("rcd,rkd->rck", cand, normal)
    worst = viol.max(axis=-1) if k else np.zeros(cand.shape[:2])
    cost = np.sum((cand - preferred_mps[:, None, :]) ** 2, axis=-1)
    feasible = worst <= 1e-9
    any_ok = feasible.any(axis=1)
    best_ok = np.where(feasible, cost, np.inf).argmin(axis=1)
    best_bad = worst.argmin(axis=1)
    pick = np.where(any_ok, best_ok, best_bad)
    return cand[np.arange(n_row), pick]


def lagged_reference(pos_m: np.ndarray, vel_mps: np.ndarray, command_mps: np.ndarray,
                     offsets_s: np.ndarray, lag_s: float
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The first-order lag v' = (command − v)/τ from the reference state (R, D) toward the
    command (R, D), in closed form at ``offsets_s`` (K,) after it: position, velocity and
    acceleration (R, K, D) each.

    With e = exp(−s/τ): v(s) = c + (v₀ − c)e, a(s) = −(v₀ − c)e/τ and
    p(s) = p₀ + cs + (v₀ − c)τ(1 − e).
    """
    s = np.asarray(offsets_s, dtype=float)[None, :, None]
    decay = np.exp(-s / lag_s)
    gap = (vel_mps - command_mps)[:, None, :]
    pos = pos_m[:, None, :] + command_mps[:, None, :] * s + gap * lag_s * (1.0 - decay)
    return pos, command_mps[:, None, :] + gap * decay, -gap * decay / lag_s


class VelocityGuard:
    """The guard of R UAV rows (module docstring), B encounters of U UAVs (row b·U + u), each
    row seeing its U − 1 neighbours in UAV order; ``radius_m`` the separation it holds (R),
    ``window`` the samples of the own velocity's estimate (the neighbours')."""

    def __init__(self, n_rows: int, radius_m: float, window: int,
                 settings: InFlightSettings, config: TraceConfig = DEFAULT_CONFIG) -> None:
        if not (np.isfinite(radius_m) and radius_m > 0.0):
            raise ValueError(f"radius_m: must be finite and > 0, got {radius_m!r}")
        self.radius_m = float(radius_m)
        self.settings, self.config = settings, config
        self.period_s = settings.sample_period_s(config)
        self._own = WindowEstimate(n_rows, window)
        self.offset_p = np.zeros((n_rows, PLANE_DIM))
        self.offset_v = np.zeros((n_rows, PLANE_DIM))
        # Samples at which the guard changed a row's velocity (a binding half-plane).
        self.binding = np.zeros(n_rows, dtype=int)

    def segment(self, t_s: float, plan: tuple[np.ndarray, np.ndarray, np.ndarray],
                own_state: tuple[np.ndarray, np.ndarray], est_p: np.ndarray,
                est_v: np.ndarray, lost: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The references (R, K, 3) to fly over the K position-loop ticks from the sample at
        ``t_s`` to the next one: ``plan`` the planned (pos, vel, acc) there (R, K, 3), the own
        flown states (R, 3), the neighbours' estimates (R, U − 1, 3); rows ``lost`` (no longer
        flown) keep their plan. The offset is carried to the next sample."""
        st, config = self.settings, self.config
        p_true, v_true = own_state
        _, own_v = self._own.update(t_s, p_true, v_true)
        own_p, own_v = p_true[:, :PLANE_DIM], own_v[:, :PLANE_DIM]
        v_ref = plan[1][:, 0, :PLANE_DIM]
        preferred = _clip_speed(v_ref - st.guard_return_gain_per_s * self.offset_p,
                                config.v_max_mps)
        rel_p = est_p[..., :PLANE_DIM] - own_p[:, None, :]
        rel_v = own_v[:, None, :] - est_v[..., :PLANE_DIM]
        point, normal = half_planes(rel_p, rel_v, own_v, self.radius_m, st.guard_horizon_s,
                                    self.period_s)
        command = _clip_speed(guarded_velocity(preferred, point, normal), config.v_max_mps)
        command = np.where(lost[:, None], preferred, command)
        self.binding += np.any(np.abs(command - preferred) > 1e-9, axis=1)
        ticks = plan[0].shape[1]
        offsets = np.arange(ticks + 1) * config.outer_dt_s
        pos, vel, acc = lagged_reference(self.offset_p, self.offset_v, command - v_ref,
                                         offsets, st.guard_lag_s)
        self.offset_p, self.offset_v = pos[:, -1], vel[:, -1]
        out = tuple(x.copy() for x in plan)
        for x, d in zip(out, (pos, vel, acc), strict=True):
            x[..., :PLANE_DIM] += d[:, :ticks]
        return out
