"""What each UAV sees of the other (exact, noisy, transformed copies, adversarial ties), both
UAVs' decisions from their own views, and how they agree: reciprocity bit for bit (§3.5.2)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.decide.decide import (
    CODE_NAME,
    PAPER_POLICY,
    DecisionBatch,
    DecisionModel,
    decide_batch,
)
from trace_ocp.decide.evaluate.horizons import on_horizon, per_horizon
from trace_ocp.decide.evaluate.tables import BP_PARAM_NAMES


@dataclass(frozen=True, eq=False)
class Views:
    """What each UAV sees of the other: (N, 2, dim) observed states of UAV 2 (as UAV 1 sees it)
    and of UAV 1 (as UAV 2 sees it), stacked [seen by 1, seen by 2]."""

    other_positions_m: np.ndarray
    other_velocities_mps: np.ndarray


def noisy_views(positions_m: np.ndarray, velocities_mps: np.ndarray, sigma_position_m: float,
                sigma_velocity_mps: float, seed: int) -> Views:
    """Each UAV sees the other's state with its own independent Gaussian noise (σ per axis);
    σ = 0 gives the exact states."""
    for name, s in (("sigma_position_m", sigma_position_m),
                    ("sigma_velocity_mps", sigma_velocity_mps)):
        if not (math.isfinite(s) and s >= 0):
            raise ValueError(f"{name}: must be finite and >= 0, got {s!r}")
    rng = np.random.default_rng(seed)
    seen_p = positions_m[:, ::-1].copy()
    seen_v = velocities_mps[:, ::-1].copy()
    noise_p = rng.standard_normal(seen_p.shape)
    noise_v = rng.standard_normal(seen_v.shape)
    if sigma_position_m > 0:
        seen_p = seen_p + sigma_position_m * noise_p
    if sigma_velocity_mps > 0:
        seen_v = seen_v + sigma_velocity_mps * noise_v
    return Views(seen_p, seen_v)


def decide_views(positions_m: np.ndarray, velocities_mps: np.ndarray, views: Views,
                 models: DecisionModel, config: TraceConfig = DEFAULT_CONFIG,
                 policy: Any = None) -> tuple[DecisionBatch, DecisionBatch]:
    """Both UAVs of N encounters decide from their own views: (UAV 1's, UAV 2's) decisions.

    Two calls of the same shape, so that a batched model computes each row the same way."""
    policy = PAPER_POLICY if policy is None else policy
    first = decide_batch(positions_m[:, 0], velocities_mps[:, 0], views.other_positions_m[:, 0],
                         views.other_velocities_mps[:, 0], models, config, policy)
    second = decide_batch(positions_m[:, 1], velocities_mps[:, 1],
                          views.other_positions_m[:, 1], views.other_velocities_mps[:, 1],
                          models, config, policy)
    return first, second


def _same(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Bitwise equality per row (NaN equals NaN; -0.0 differs from 0.0)."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    av = a.view(np.uint64).reshape(a.shape[0], -1)
    bv = b.view(np.uint64).reshape(b.shape[0], -1)
    return np.all(av == bv, axis=1)


def reciprocity(first: DecisionBatch, second: DecisionBatch) -> dict[str, np.ndarray]:
    """Per encounter, bit for bit: complementary roles, same strategy, t2, attribute, knot
    times, bump parameters, and each UAV's plan of the other (waypoints, bump offset) equal to
    the other's own plan. (N,) bools."""
    checks = {
        "roles_complementary": first.own_is_a != second.own_is_a,
        "strategy": first.strategy == second.strategy,
        "t2": _same(first.t2_s, second.t2_s),
        "attribute": _same(first.attribute, second.attribute),
        "t_col": _same(first.detection.t_col, second.detection.t_col),
        "times": _same(first.times_s, second.times_s),
        "plans": _same(first.waypoints_m, second.other_waypoints_m)
        & _same(second.waypoints_m, first.other_waypoints_m),
        "bump": _same(first.bump_params, second.bump_params),
        "bump_plans": _same(first.bump_offset_m, second.other_bump_offset_m)
        & _same(second.bump_offset_m, first.other_bump_offset_m),
    }
    checks["all"] = np.logical_and.reduce(list(checks.values()))
    return checks


def agreement(first: DecisionBatch, second: DecisionBatch) -> dict[str, Any]:
    """How the two UAVs' decisions differ: roles (both A or both B), maneuver or not, strategy,
    and for the same strategy the largest t2 and attribute differences."""
    same_role = first.own_is_a == second.own_is_a
    man = first.maneuvering != second.maneuvering
    both = first.maneuvering & second.maneuvering
    strat = both & (first.strategy != second.strategy)
    same = both & (first.strategy == second.strategy)
    d_t2 = np.abs(first.t2_s - second.t2_s)[same]
    d_attr = {name: np.abs(first.attribute - second.attribute)[same & (first.strategy == c)]
              for c, name in CODE_NAME.items()}
    both_bump = same & first.bumping
    d_bump = {name: np.abs(first.bump_params[:, k] - second.bump_params[:, k])[both_bump]
              for k, name in enumerate(BP_PARAM_NAMES)}
    n = len(first)
    differ = same_role | man | strat

    def pct(x: np.ndarray) -> float:
        return 100.0 * float(np.count_nonzero(x)) / n

    return {
        "n": n, "role_conflict_pct": pct(same_role), "maneuver_disagree_pct": pct(man),
        "strategy_disagree_pct": pct(strat), "any_discrete_disagree_pct": pct(differ),
        "t2_abs_diff_s": _quantiles(d_t2),
        "attribute_abs_diff": {k: _quantiles(v) for k, v in d_attr.items()},
        "bump_abs_diff": {k: _quantiles(v) for k, v in d_bump.items()},
        "rows": {"role_conflict": same_role, "maneuver": man, "strategy": strat},
    }


def _quantiles(x: np.ndarray) -> dict[str, float | None]:
    if x.size == 0:
        return {"median": None, "p90": None, "max": None}
    return {"median": float(np.median(x)), "p90": float(np.percentile(x, 90)),
            "max": float(np.max(x))}


def exact_views(positions_m: np.ndarray, velocities_mps: np.ndarray) -> Views:
    """Each UAV sees the other exactly."""
    return Views(positions_m[:, ::-1].copy(), velocities_mps[:, ::-1].copy())


def transformed(positions_m: np.ndarray, velocities_mps: np.ndarray, kind: str, seed: int = 0
                ) -> tuple[np.ndarray, np.ndarray]:
    """Copies of N encounters (N, 2, 2): 'swapped' (the two UAVs listed in the other order),
    'rotated' (each turned about the origin by its own random angle and shifted by up to
    100 m, seeded), 'rotated90' (turned by k·90°, exact in floating point, so exact ties stay
    exact), 'mirrored' (y → −y: the designation flips)."""
    p, v = np.array(positions_m, dtype=float), np.array(velocities_mps, dtype=float)
    if kind == "swapped":
        return p[:, ::-1].copy(), v[:, ::-1].copy()
    if kind == "mirrored":
        flip = np.array([1.0, -1.0])
        return p * flip + 0.0, v * flip + 0.0
    rng = np.random.default_rng(seed)
    if kind == "rotated90":
        k = rng.integers(1, 4, size=p.shape[0])
        for _ in range(3):
            turn = k > 0
            p[turn] = np.stack([-p[turn][..., 1], p[turn][..., 0]], axis=-1) + 0.0
            v[turn] = np.stack([-v[turn][..., 1], v[turn][..., 0]], axis=-1) + 0.0
            k = k - 1
        return p, v
    if kind == "rotated":
        angle = rng.uniform(0.0, 2.0 * np.pi, size=p.shape[0])
        shift = rng.uniform(-100.0, 100.0, size=(p.shape[0], 1, 2))
        c, s_ = np.cos(angle)[:, None], np.sin(angle)[:, None]

        def turn(x: np.ndarray) -> np.ndarray:
            return np.stack([c * x[..., 0] - s_ * x[..., 1], s_ * x[..., 0] + c * x[..., 1]], -1)

        return turn(p) + shift, turn(v)
    raise ValueError(f"kind: must be swapped, mirrored, rotated or rotated90, got {kind!r}")


def tie_encounters() -> tuple[np.ndarray, np.ndarray]:
    """Adversarial ties of the designation and SC rules (SPEC.md §2), all colliding at about
    t = 5 s: exactly opposite headings (head-on, offset or not), equal headings (overtaking),
    equal speeds (crossing, head-on), each also turned by 90°, 180° and 270° (exact) and
    mirrored, and listed in both orders. Returns (M, 2, 2) positions and velocities."""
    def meeting(v1: tuple[float, float], v2: tuple[float, float],
                offset: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        v = np.array([v1, v2], dtype=float)
        p = -5.0 * v + np.array([[0.0, 0.0], offset])
        return p, v

    base = [meeting((4.0, 0.0), (-4.0, 0.0), (0.0, 0.5)),      # head-on, equal speeds
            meeting((4.0, 0.0), (-4.0, 0.0), (0.0, 0.0)),      # head-on, on one line
            meeting((6.0, 0.0), (-2.5, 0.0), (0.0, -0.75)),    # head-on, unequal speeds
            meeting((6.0, 0.0), (3.0, 0.0), (0.0, 0.5)),       # overtaking, equal headings
            meeting((5.0, 0.0), (0.0, 5.0), (0.0, 0.0)),       # crossing, equal speeds
            meeting((3.0, 4.0), (-4.0, 3.0), (0.25, 0.0)),     # crossing, equal speeds (5 m/s)
            meeting((5.0, 0.0), (-3.0, 4.0), (0.0, 0.0))]      # 127°, equal speeds
    p = np.stack([b[0] for b in base])
    v = np.stack([b[1] for b in base])
    copies_p, copies_v = [p], [v]
    for _ in range(3):
        q, w = copies_p[-1], copies_v[-1]
        copies_p.append(np.stack([-q[..., 1], q[..., 0]], axis=-1) + 0.0)
        copies_v.append(np.stack([-w[..., 1], w[..., 0]], axis=-1) + 0.0)
    p, v = np.concatenate(copies_p), np.concatenate(copies_v)
    mp, mv = transformed(p, v, "mirrored")
    p, v = np.concatenate([p, mp]), np.concatenate([v, mv])
    return np.concatenate([p, p[:, ::-1]]), np.concatenate([v, v[:, ::-1]])


def reciprocity_report(positions_m: np.ndarray, velocities_mps: np.ndarray, models: DecisionModel,
                       config: TraceConfig = DEFAULT_CONFIG, policy: Any = None,
                       seed: int = 0, t_col_s: np.ndarray | None = None) -> dict[str, Any]:
    """Reciprocity (bit for bit) of the encounters as given and of their swapped, rotated,
    rotated-by-90° and mirrored copies, and of :func:`tie_encounters`: the % of encounters
    that pass every check, per set, and the failing checks. ``t_col_s`` (N,): the
    encounters' first sights, each decided on its horizon
    (:mod:`~trace_ocp.decide.evaluate.horizons`; the copies keep it, the ties collide at 5 s)."""
    policy = PAPER_POLICY if policy is None else policy
    sets = {"as given": (positions_m, velocities_mps)}
    for kind in ("swapped", "rotated", "rotated90", "mirrored"):
        sets[kind] = transformed(positions_m, velocities_mps, kind, seed)
    sets["ties"] = tie_encounters()
    out = {}
    for name, (p, v) in sets.items():
        def check(rows: np.ndarray, cfg: TraceConfig, p: np.ndarray = p, v: np.ndarray = v
                  ) -> dict[str, Any]:
            first, second = decide_views(p[rows], v[rows], exact_views(p[rows], v[rows]),
                                         on_horizon(models, config, cfg), cfg, policy)
            return {"maneuvering": first.maneuvering, **reciprocity(first, second)}

        checks = per_horizon(None if name == "ties" else t_col_s, p.shape[0], config, check)
        maneuvering = checks.pop("maneuvering")
        out[name] = {"n": int(p.shape[0]), "pass_pct": 100.0 * float(checks["all"].mean()),
                     "maneuvering": int(maneuvering.sum()),
                     "failed_checks": {k: int((~c).sum()) for k, c in checks.items()
                                       if k != "all" and not c.all()}}
    return out
