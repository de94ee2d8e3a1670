"""Reciprocal maneuver waypoints: SC (eqs. 11–12), DC (eq. 16), AC (§5.2.1), waypoints (eq. 20).

A maneuver of UAV i is fixed by its start time t2 and the average velocity it holds on
[t2, t3]; everything else follows from the paper's symmetry about t3 = t_col and the rule that
the UAV is back on its original straight path, on schedule, at t4 = 2·t3 − t2 (eq. 20):

    P1 = p1,  P2 = p1 + v1·t2,  P3 = P2 + V̄23·(t3 − t2),  P4 = p1 + v1·t4,  P5 = p1 + v1·t5.

The per-UAV building blocks (:func:`waypoints`, :func:`sc_velocity`, :func:`dc_velocity`,
:func:`ac_velocity`) take a signed attribute per UAV so that the N-UAV mixed maneuver (§5.2.2,
Table 4: each UAV its own strategy, t2 and signed δV or φ) is composed from them unchanged. The
pairwise reciprocal rule (:func:`reciprocal_signs`, used by :func:`plan` and the NLPs) assigns
the signs: SC speeds up the faster UAV and slows the other (exact speed ties broken by
:func:`trace_ocp.encounter.faster_uav`), DC veers both left by φ, AC climbs UAV-A and descends
UAV-B by ψ.

The one currency between the maneuver layer, the NLPs, PSO and MDPSO is the per-UAV
:class:`Assignment` (strategy, t2 and signed attribute of every UAV), planned by
:func:`plan_uavs`. The two-UAV reciprocal maneuver is its special case in which both UAVs share
t2 and |attribute| and the signs follow :func:`reciprocal_signs`
(:func:`reciprocal_assignment`; :func:`plan` is :func:`plan_uavs` of it, batched over
candidates); the N-UAV mixed maneuver (:mod:`trace_ocp.maneuvers.mixed`) gives every UAV its own.

All functions are pure and broadcast over a leading batch axis of candidate attributes, which is
how PSO flies a whole swarm at once. UAV order is the designation order: index 0 is UAV-A.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, ClassVar

import numpy as np

from trace_ocp.config import DEFAULT_BUMP_SETTINGS, DEFAULT_CONFIG, BumpSettings, TraceConfig
from trace_ocp.encounter import faster_uav
from trace_ocp.envelope import check_distinct, check_positions, check_velocities

# t1 is the decision time; the paper sets it to zero (§2.2).
T1_S = 0.0


class Strategy(StrEnum):
    """Maneuver strategies of §3.3 and §5.2.1."""

    SC = "SC"
    DC = "DC"
    AC = "AC"

    @classmethod
    def parse(cls, value: str | Strategy) -> Strategy:
        try:
            return cls(str(value).upper())
        except ValueError:
            raise ValueError(
                f"strategy: must be one of {[s.value for s in cls]}, got {value!r}"
            ) from None


ATTRIBUTE_NAME = {Strategy.SC: "delta_v_mps", Strategy.DC: "phi_rad", Strategy.AC: "psi_rad"}
# Integer codes of the strategies in batched per-UAV arrays (their order in Strategy), and the
# code of a UAV that keeps its straight path.
STRATEGY_ORDER = tuple(Strategy)
STRAIGHT_CODE = -1


def code_of(strategy: Strategy | None) -> int:
    """Integer code of a strategy in batched arrays (None: straight, :data:`STRAIGHT_CODE`)."""
    return STRAIGHT_CODE if strategy is None else STRATEGY_ORDER.index(strategy)


def _finite_array(name: str, value: object, ndim: int | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if ndim is not None and arr.ndim != ndim:
        raise ValueError(f"{name}: expected {ndim}-D array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN or inf")
    return arr


def check_state(positions_m: object, velocities_mps: object,
                config: TraceConfig | None = None, *,
                speed_limit_mps: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Validate the UAV states at t1: arrays (U, dim), dim 2 or 3, finite, non-zero speeds.

    With ``config``, also the physical envelope (:mod:`trace_ocp.envelope`): coordinates within
    ±``position_max_m``, speeds at most V_max (``speed_limit_mps`` overrides the limit).
    """
    p = _finite_array("positions_m", positions_m, ndim=2)
    v = _finite_array("velocities_mps", velocities_mps, ndim=2)
    if p.shape != v.shape:
        raise ValueError(f"velocities_mps: shape {v.shape} does not match positions {p.shape}")
    if p.shape[1] not in (2, 3):
        raise ValueError(f"positions_m: dimension must be 2 or 3, got {p.shape[1]}")
    if p.shape[0] < 1:
        raise ValueError("positions_m: needs at least one UAV")
    if config is not None:
        check_positions("positions_m", p, config)
        check_velocities("velocities_mps", v, config, moving=True,
                         speed_limit_mps=speed_limit_mps)
    if np.any(np.linalg.norm(v, axis=1) <= 0.0):
        raise ValueError("velocities_mps: every UAV needs a non-zero speed to define its path")
    return p, v


def knot_list(t2: Any, t3: Any, horizon_s: Any) -> list[Any]:
    """The one definition of the knots t1…t5 of eq. 20: t1 = 0, t2, t3 (the apex, t_col),
    t4 = 2·t3 − t2, t5 = the horizon. Any arithmetic type (floats, numpy arrays, CasADi
    symbols: the NLPs use it too); :func:`knot_times` stacks it."""
    return [T1_S, t2, t3, 2 * t3 - t2, horizon_s]


def knot_times(t2_s: Any, t3_s: Any, horizon_s: float) -> np.ndarray:
    """:func:`knot_list` as an array (..., 5), broadcast over t2 and t3 (unvalidated)."""
    return np.stack(np.broadcast_arrays(*(np.asarray(k, dtype=float)
                                          for k in knot_list(t2_s, t3_s, horizon_s))), axis=-1)


# How the maneuver is timed (docs/campaign.md, "Timing on the closest approach"): "paper" puts
# the apex t3 at t_col, the first time the pair comes within d_col (§3.3, eq. 20); "closest"
# puts it at the unmaneuvered closest approach t_min (eq. 3) when that comes later.
TIMINGS = ("paper", "closest")


def apex_time(t_col_s: float, t_min_s: float, timing: str = "paper",
              config: TraceConfig = DEFAULT_CONFIG) -> float:
    """The apex t3 of eq. 20 under ``timing`` (:data:`TIMINGS`).

    "paper": t3 = t_col. "closest": t3 = clip(t_min, t_col, t3_max) with
    t3_max = (t5 − t2_min + μ·t_col)/2, the latest apex whose earliest start
    (t4 = 2·t3 − t2 ≤ t5 − t2_min, :func:`t2_bounds`) is still inside the paper's decision
    window t2 ≤ μ·t_col: a later apex would start the maneuver after the pair was due to
    come within d_col. A slow pair reaches d_col well before it
    passes closest (a 0.5 m/s head-on: t_col = 5 s, t_min = 6.5 s), so the paper's apex comes
    before the separation is needed most; for fast pairs t_min − t_col is small and the two
    rules nearly agree. Every optimizer takes t3 where it takes t_col (its decision window is
    then μ·t3)."""
    if timing not in TIMINGS:
        raise ValueError(f"timing: must be one of {TIMINGS}, got {timing!r}")
    for name, value in (("t_col_s", t_col_s), ("t_min_s", t_min_s)):
        if isinstance(value, bool) or not np.isfinite(value) or value < T1_S:
            raise ValueError(f"{name}: must be a finite time >= 0 s, got {value!r}")
    t_col = float(t_col_s)
    if timing == "paper":
        return t_col
    t3_max = 0.5 * (config.horizon_s - config.t2_min_s + config.mu * (t_col - T1_S))
    return float(min(max(float(t_min_s), t_col), max(t3_max, t_col)))


def maneuver_times(t2_s: object, t_col_s: float, config: TraceConfig = DEFAULT_CONFIG
                   ) -> np.ndarray:
    """Knot times t1…t5 (eq. 20, :func:`knot_list`) for t2 within its bounds. Shape (..., 5)."""
    t2 = _finite_array("t2_s", t2_s)
    lo, hi = t2_bounds(t_col_s, config)
    if np.any(t2 < lo - 1e-12) or np.any(t2 > hi + 1e-12):
        raise ValueError(f"t2_s: must lie in [{lo:.6g}, {hi:.6g}] s, got {t2}")
    return knot_times(t2, float(t_col_s), config.horizon_s)


def t2_bounds(t_col_s: float, config: TraceConfig = DEFAULT_CONFIG) -> tuple[float, float]:
    """Bounds of t2 (eqs. 15, 19, 28): t1 + t2_min ≤ t2 ≤ t1 + μ·(t_col − t1).

    The maneuver must also end before the horizon with a last segment no shorter than the first
    one can be, t5 − t4 ≥ t2_min, since eq. 23 is singular for a zero-length segment.
    """
    if not np.isfinite(t_col_s) or t_col_s <= T1_S:
        raise ValueError(f"t_col_s: must be finite and > 0, got {t_col_s!r}")
    lo = T1_S + config.t2_min_s
    hi = T1_S + config.mu * (t_col_s - T1_S)
    if hi < lo:
        raise ValueError(
            f"t_col_s: collision at {t_col_s:.3g} s leaves no time to maneuver "
            f"(mu·t_col < t2_min = {config.t2_min_s} s)")
    # t4 = 2 t_col − t2 ≤ t5 − t2_min: this caps t_col for the earliest start.
    if 2.0 * t_col_s - hi > config.horizon_s - config.t2_min_s:
        raise ValueError(
            f"t_col_s: collision at {t_col_s:.3g} s is too late for the {config.horizon_s} s "
            "horizon (the maneuver would end after t5); re-plan closer to the encounter")
    lo = max(lo, 2.0 * t_col_s - (config.horizon_s - config.t2_min_s))
    return lo, hi


def waypoints(positions_m: np.ndarray, velocities_mps: np.ndarray, times_s: np.ndarray,
              v_avg_23_mps: np.ndarray) -> np.ndarray:
    """Waypoints P1…P5 (eq. 20) for UAVs with states (U, dim) and knots (..., U, 5).

    ``v_avg_23_mps`` (..., U, dim) is the average velocity on [t2, t3] (eqs. 11, 16). Returns
    (..., U, 5, dim); P4 and P5 lie on the original path by construction.
    """
    t = np.asarray(times_s, dtype=float)
    if t.ndim < 2 or t.shape[-2:] != (positions_m.shape[0], 5):
        raise ValueError(f"times_s: expected shape (..., {positions_m.shape[0]}, 5), got {t.shape}")
    t1, t2, t3, t4, t5 = (t[..., k, None] for k in range(5))
    p1 = np.broadcast_to(positions_m, (*t.shape[:-1], positions_m.shape[1]))
    v1 = velocities_mps
    p2 = p1 + v1 * (t2 - t1)
    p3 = p2 + v_avg_23_mps * (t3 - t2)
    p4 = p1 + v1 * (t4 - t1)
    p5 = p1 + v1 * (t5 - t1)
    return np.stack([p1, p2, p3, p4, p5], axis=-2)


def sc_velocity(velocities_mps: np.ndarray, delta_v_mps: np.ndarray) -> np.ndarray:
    """SC average velocity on [t2, t3] (eq. 11): (|V1| + δV)·V̂1, δV signed per UAV (..., U)."""
    speed = np.linalg.norm(velocities_mps, axis=-1)
    return velocities_mps * ((speed + delta_v_mps) / speed)[..., None]


def _rotate_about(v: np.ndarray, axis: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """Rodrigues rotation of v about the unit axis by angle (right-hand rule)."""
    c = np.cos(angle_rad)[..., None]
    s = np.sin(angle_rad)[..., None]
    k_dot_v = np.sum(axis * v, axis=-1, keepdims=True)
    return v * c + np.cross(axis, v) * s + axis * k_dot_v * (1.0 - c)


def dc_velocity(velocities_mps: np.ndarray, phi_rad: np.ndarray) -> np.ndarray:
    """DC average velocity on [t2, t3] (eq. 16): R(φ)·V1 / cos φ, φ > 0 veers left (CCW).

    In 3D the rotation is about the vertical axis, so the maneuver stays in the horizontal plane.
    """
    v = np.asarray(velocities_mps, dtype=float)
    phi = np.asarray(phi_rad, dtype=float)
    if v.shape[-1] == 2:
        c, s = np.cos(phi), np.sin(phi)
        rotated = np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)
    else:
        rotated = _rotate_about(v, np.array([0.0, 0.0, 1.0]), phi)
    return rotated / np.cos(phi)[..., None]


def ac_velocity(velocities_mps: np.ndarray, psi_rad: np.ndarray) -> np.ndarray:
    """AC average velocity on [t2, t3] (§5.2.1): V1 tilted by ψ in its vertical plane, / cos ψ.

    ψ > 0 climbs. The tilt axis is V1 × ẑ, so the compass direction is unchanged.
    """
    v = np.asarray(velocities_mps, dtype=float)
    if v.shape[-1] != 3:
        raise ValueError("velocities_mps: AC needs 3-D states")
    axis = np.cross(v, np.array([0.0, 0.0, 1.0]))
    norm = np.linalg.norm(axis, axis=-1, keepdims=True)
    if np.any(norm <= 1e-12 * np.linalg.norm(v, axis=-1, keepdims=True)):
        raise ValueError("velocities_mps: AC is undefined for vertical flight")
    psi = np.asarray(psi_rad, dtype=float)
    return _rotate_about(v, axis / norm, psi) / np.cos(psi)[..., None]


def attribute_bounds(strategy: Strategy | str, velocities_mps: object,
                     config: TraceConfig = DEFAULT_CONFIG) -> tuple[float, float]:
    """Bounds of the strategy's attribute: δV (eq. 15, m/s), φ (eq. 19, rad), ψ (eq. 28, rad)."""
    strategy = Strategy.parse(strategy)
    if strategy is Strategy.SC:
        speeds = np.linalg.norm(np.asarray(velocities_mps, dtype=float), axis=-1)
        dv_max = min(float(speeds.min()), config.v_max_mps - float(speeds.max()))
        return 0.0, max(dv_max, 0.0)
    if strategy is Strategy.DC:
        return 0.0, float(np.deg2rad(config.phi_max_deg))
    return 0.0, float(np.deg2rad(config.psi_max_deg))


# Tolerance of a bump parameter against its box (floating-point noise of a clip).
BUMP_BOX_TOL = 1e-12


def bump_bounds(config: TraceConfig = DEFAULT_CONFIG,
                settings: BumpSettings = DEFAULT_BUMP_SETTINGS
                ) -> tuple[float, np.ndarray, np.ndarray]:
    """(t2, lower (4,), upper (4,)) of the box of the minimum-snap bump
    (:mod:`trace_ocp.maneuvers.bump`, :class:`~trace_ocp.config.BumpSettings`), beside SC/DC/AC's
    :func:`attribute_bounds`; numpy and the config only, so the learning and onboard code
    read it without the simulator. The
    times follow the horizon t_H = ``config.horizon_s``: t_end ∈ [t_H − end_window_s, t_H],
    t_peak ∈ [t2 + rise_min_s, t_H − end_window_s − fall_min_s] (12 s: [9, 12] and
    [0.6, 8] s; the horizon study, docs/horizon.md, solves the bump at 16 and 20 s with it)."""
    t2 = T1_S + config.t2_min_s
    t_end_lo = config.horizon_s - settings.end_window_s
    t_peak_hi = t_end_lo - settings.fall_min_s
    t_peak_lo = t2 + settings.rise_min_s
    if not t_peak_lo < t_peak_hi:
        raise ValueError(f"end_window_s: the {config.horizon_s} s horizon leaves no room for a "
                         f"rise of {settings.rise_min_s} s and a fall of "
                         f"{settings.fall_min_s} s before the end window")
    lower = np.array([t_peak_lo, t_end_lo, 0.0, settings.split_min])
    upper = np.array([t_peak_hi, config.horizon_s, settings.lateral_max_m, settings.split_max])
    return t2, lower, upper


def uav_velocity_23(codes: np.ndarray, velocities_mps: np.ndarray,
                    attribute: np.ndarray) -> np.ndarray:
    """Average velocity on [t2, t3] of every UAV (..., U, dim) for per-UAV strategy codes and
    signed attributes (..., U): :func:`sc_velocity` (eq. 11), :func:`dc_velocity` (eq. 16) or
    :func:`ac_velocity` (§5.2.1) by code; a straight UAV (:data:`STRAIGHT_CODE`) keeps V1."""
    codes = np.asarray(codes)
    v = np.asarray(velocities_mps, dtype=float)
    a = np.asarray(attribute, dtype=float)
    out = np.broadcast_to(v, (*codes.shape, v.shape[-1])).copy()
    # Only the strategies present are computed (a reciprocal batch has one; PSO plans a
    # swarm per call); AC needs the third axis, so it is never evaluated on 2-D states.
    for strategy, velocity in ((Strategy.SC, sc_velocity), (Strategy.DC, dc_velocity),
                               (Strategy.AC, ac_velocity)):
        rows = codes == code_of(strategy)
        if np.any(rows):
            out = np.where(rows[..., None], velocity(v, np.where(rows, a, 0.0)), out)
    return out


def plan_uavs(positions_m: np.ndarray, velocities_mps: np.ndarray, codes: np.ndarray,
              t2_s: np.ndarray, t3_s: np.ndarray, attribute: np.ndarray,
              horizon_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Knots (B, U, 5) and waypoints P1…P5 (B, U, 5, dim) of B candidate per-UAV assignments
    (eq. 20): UAV u of candidate b flies strategy ``codes[b, u]`` from ``t2_s[b, u]`` with the
    signed ``attribute[b, u]``, its apex at ``t3_s[b, u]`` (its t_col). Inputs broadcast to
    (B, U); unvalidated (:func:`plan` and :func:`trace_ocp.maneuvers.mixed.plan_batch` check
    bounds).
    The one planner of the reciprocal and the mixed maneuvers."""
    codes, t2, t3, a = np.broadcast_arrays(np.asarray(codes), np.asarray(t2_s, dtype=float),
                                           np.asarray(t3_s, dtype=float),
                                           np.asarray(attribute, dtype=float))
    times = knot_times(t2, t3, horizon_s)
    v23 = uav_velocity_23(codes, velocities_mps, a)
    return times, waypoints(positions_m, velocities_mps, times, v23)


def finite_real(name: str, value: object) -> float:
    """``value`` as a finite float; ``ValueError`` naming ``name`` otherwise (bools refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}: must be a real number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    return value


@dataclass(frozen=True)
class Assignment:
    """Strategy, t2 (s) and signed attribute of every UAV, in the encounter's order: the one
    currency between the maneuver layer, the NLPs, PSO and MDPSO (module docstring).

    ``strategies[i]`` is one of :attr:`ALLOWED` or ``None`` (UAV i keeps its straight path;
    its ``t2_s`` and ``attribute`` must then be 0). ``attribute[i]`` is δV_i (m/s, SC), φ_i
    (rad, DC) or ψ_i (rad, AC), signed. Construction checks what needs no encounter (lengths,
    strategy names, finite numbers, t2 > t1); the encounter checks its bounds. Every refusal is
    a ``ValueError`` naming the field and the UAV (``t2_s[2]: …``).
    """

    strategies: tuple[Strategy | None, ...]
    t2_s: tuple[float, ...]
    attribute: tuple[float, ...]
    ALLOWED: ClassVar[tuple[Strategy, ...]] = STRATEGY_ORDER

    def __post_init__(self) -> None:
        for name in ("strategies", "t2_s", "attribute"):
            value = getattr(self, name)
            if isinstance(value, (str, bytes)) or not isinstance(value, Sequence | np.ndarray):
                raise ValueError(f"{name}: must be a sequence (one entry per UAV), "
                                 f"got {value!r}")
        n = len(self.strategies)
        if n < 1:
            raise ValueError("strategies: needs at least one UAV")
        for name in ("t2_s", "attribute"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name}: has {len(getattr(self, name))} entries for {n} UAVs")
        names = ", ".join(s.value for s in self.ALLOWED)
        strategies = []
        for i, s in enumerate(self.strategies):
            if s is None:
                strategies.append(None)
                continue
            try:
                parsed = Strategy.parse(s)
            except ValueError:
                parsed = None
            if parsed not in self.ALLOWED:
                raise ValueError(f"strategies[{i}]: must be {names} or None (straight), "
                                 f"got {s!r}")
            strategies.append(parsed)
        t2 = tuple(finite_real(f"t2_s[{i}]", x) for i, x in enumerate(self.t2_s))
        attr = tuple(finite_real(f"attribute[{i}]", x) for i, x in enumerate(self.attribute))
        for i, s in enumerate(strategies):
            if s is None and (t2[i] != 0.0 or attr[i] != 0.0):
                raise ValueError(f"t2_s[{i}]: UAV {i} keeps straight (strategy None), so its "
                                 f"t2_s and attribute must be 0, got {t2[i]!r}, {attr[i]!r}")
            if s is not None and not t2[i] > T1_S:
                raise ValueError(f"t2_s[{i}]: must be after t1 = {T1_S} s, got {t2[i]!r}")
        object.__setattr__(self, "strategies", tuple(strategies))
        object.__setattr__(self, "t2_s", t2)
        object.__setattr__(self, "attribute", attr)

    @property
    def n_uavs(self) -> int:
        return len(self.strategies)

    def codes(self) -> np.ndarray:
        """(N,) integer strategy codes (:func:`code_of`)."""
        return np.array([code_of(s) for s in self.strategies], dtype=np.int64)

    def permuted(self, order: Sequence[int]) -> Assignment:
        """The assignment of the UAVs re-ordered as ``order`` (new UAV k = old UAV order[k])."""
        return type(self)(tuple(self.strategies[k] for k in order),
                          tuple(self.t2_s[k] for k in order),
                          tuple(self.attribute[k] for k in order))

    @classmethod
    def from_arrays(cls, codes: np.ndarray, t2_s: np.ndarray,
                    attribute: np.ndarray) -> Assignment:
        """From the batched arrays' row (codes, t2, attribute); straight UAVs get zeros."""
        strategies = tuple(None if c == STRAIGHT_CODE else STRATEGY_ORDER[int(c)]
                           for c in codes)
        straight = np.asarray(codes) == STRAIGHT_CODE
        return cls(strategies, tuple(np.where(straight, 0.0, t2_s).tolist()),
                   tuple(np.where(straight, 0.0, attribute).tolist()))

    def to_list(self) -> list[dict[str, Any]]:
        """JSON-ready per-UAV entries: strategy (or "straight"), t2_s, and delta_v_mps,
        phi_deg or psi_deg."""
        out: list[dict[str, Any]] = []
        for s, t2, a in zip(self.strategies, self.t2_s, self.attribute, strict=True):
            if s is None:
                out.append({"strategy": "straight"})
            elif s is Strategy.SC:
                out.append({"strategy": "SC", "t2_s": t2, "delta_v_mps": a})
            else:
                out.append({"strategy": s.value, "t2_s": t2,
                            ("phi_deg" if s is Strategy.DC else "psi_deg"): math.degrees(a)})
        return out


@dataclass(frozen=True)
class ManeuverPlan:
    """Waypoint plans for a batch of candidate attributes of one encounter.

    ``times_s`` (B, U, 5) and ``waypoints_m`` (B, U, 5, dim) with dim 3 for AC; ``v_start_mps``
    and ``v_end_mps`` (U, dim) are the original velocities (eq. 21: the maneuver starts and ends
    on the straight path at the original velocity).
    """

    strategy: Strategy
    t2_s: np.ndarray
    attribute: np.ndarray
    times_s: np.ndarray
    waypoints_m: np.ndarray
    v_start_mps: np.ndarray
    v_end_mps: np.ndarray

    def __len__(self) -> int:
        return self.times_s.shape[0]


def reciprocal_signs(strategy: Strategy | str, positions_m: np.ndarray,
                     velocities_mps: np.ndarray) -> np.ndarray:
    """The reciprocal rule (§3.3): UAV u of a designated pair (A first) flies sign_u · a for
    the pair's one |attribute| a. SC: the faster UAV +δV, the slower −δV (eqs. 11–12,
    :func:`~trace_ocp.encounter.faster_uav`'s tie rule); DC: both veer by +φ (eq. 16); AC: A
    climbs (+ψ), B descends (−ψ) (eq. 28). Both UAVs compute it alike from the unordered
    pair; :func:`plan` and the NLPs (:class:`trace_ocp.optimize.ocp.problem.ReciprocalRule`) use
    it."""
    strategy = Strategy.parse(strategy)
    if strategy is Strategy.SC:
        sign = np.full(2, -1.0)
        sign[faster_uav(positions_m[0], velocities_mps[0], positions_m[1],
                        velocities_mps[1]).faster_index] = 1.0
        return sign
    if strategy is Strategy.DC:
        return np.ones(2)
    return np.array([1.0, -1.0])


def plan(strategy: Strategy | str, positions_m: object, velocities_mps: object, t_col_s: float,
         t2_s: object, attribute: object, config: TraceConfig = DEFAULT_CONFIG,
         *, check_bounds: bool = True, speed_limit_mps: float | None = None) -> ManeuverPlan:
    """Reciprocal two-UAV maneuver waypoints for scalar or 1-D arrays of (t2, attribute).

    ``attribute`` is δV (m/s) for SC, φ (rad) for DC, ψ (rad) for AC; UAV 0 is UAV-A. The
    bounds (eqs. 15, 19, 28) are enforced unless ``check_bounds`` is False (PSO never needs it
    off; the optimal-control issue may probe outside). The states must lie in the physical
    envelope (:func:`check_state` with ``config``; ``speed_limit_mps`` overrides V_max for
    sensed states) and the two UAVs at different points.
    """
    strategy = Strategy.parse(strategy)
    p, v = check_state(positions_m, velocities_mps, config, speed_limit_mps=speed_limit_mps)
    if p.shape[0] != 2:
        raise ValueError(f"positions_m: a reciprocal maneuver needs 2 UAVs, got {p.shape[0]}")
    check_distinct("positions_m", p)
    return _plan_states(strategy, p, v, float(t_col_s), t2_s, attribute, config, check_bounds)


def plan_problem(problem: ReciprocalProblem, t2_s: object, attribute: object,
                 config: TraceConfig = DEFAULT_CONFIG, *,
                 check_bounds: bool = True) -> ManeuverPlan:
    """:func:`plan` of a validated :class:`ReciprocalProblem`: its states were checked once
    (:func:`reciprocal_problem`), so an optimizer's batches check only (t2, attribute)."""
    return _plan_states(problem.strategy, problem.positions_m, problem.velocities_mps,
                        problem.t_col_s, t2_s, attribute, config, check_bounds)


def _plan_states(strategy: Strategy, p: np.ndarray, v: np.ndarray, t_col_s: float,
                 t2_s: object, attribute: object, config: TraceConfig,
                 check_bounds: bool) -> ManeuverPlan:
    """:func:`plan` on validated states (2, dim): the (t2, attribute) checks and eq. 20."""
    t2 = np.atleast_1d(_finite_array("t2_s", t2_s))
    value = np.atleast_1d(_finite_array("attribute", attribute))
    if t2.ndim != 1 or value.shape != t2.shape:
        raise ValueError(f"attribute: shape {value.shape} must match t2_s {t2.shape} (1-D)")
    maneuver_times(t2, t_col_s, config)  # refuses a t2 outside its bounds
    if check_bounds:
        lo, hi = attribute_bounds(strategy, v, config)
        if np.any(value < lo - 1e-12) or np.any(value > hi + 1e-12):
            raise ValueError(
                f"{ATTRIBUTE_NAME[strategy]}: must lie in [{lo:.6g}, {hi:.6g}], got {value}")
    if strategy is Strategy.AC and p.shape[1] == 2:
        p = np.pad(p, ((0, 0), (0, 1)))
        v = np.pad(v, ((0, 0), (0, 1)))
    # The reciprocal special case of the per-UAV planner: both UAVs share the strategy, t2 and
    # |attribute|; the signs are the pair's rule.
    signed = value[:, None] * reciprocal_signs(strategy, p, v)
    times, wp = plan_uavs(p, v, np.full(signed.shape, code_of(strategy)), t2[:, None],
                          float(t_col_s), signed, config.horizon_s)
    return ManeuverPlan(strategy=strategy, t2_s=t2, attribute=value, times_s=times,
                        waypoints_m=wp, v_start_mps=v.copy(), v_end_mps=v.copy())


def reciprocal_assignment(strategy: Strategy | str, positions_m: np.ndarray,
                          velocities_mps: np.ndarray, t2_s: float, attribute: float
                          ) -> Assignment:
    """The per-UAV :class:`Assignment` of a reciprocal two-UAV maneuver (designation order):
    both UAVs fly ``strategy`` from ``t2_s`` with sign_u · ``attribute``
    (:func:`reciprocal_signs`)."""
    strategy = Strategy.parse(strategy)
    signs = reciprocal_signs(strategy, np.asarray(positions_m, dtype=float),
                             np.asarray(velocities_mps, dtype=float))
    a = finite_real("attribute", attribute)
    return Assignment((strategy, strategy), (t2_s, t2_s), tuple(float(x) for x in signs * a))


@dataclass(frozen=True)
class ReciprocalProblem:
    """One two-UAV reciprocal maneuver problem, validated: what every optimizer starts from
    (IPOPT's driver, the boundary method, PSO, the oracle). States in designation order."""

    strategy: Strategy
    positions_m: np.ndarray
    velocities_mps: np.ndarray
    t_col_s: float
    t2_bounds: tuple[float, float]
    attribute_bounds: tuple[float, float]


def reciprocal_problem(positions_m: object, velocities_mps: object, t_col_s: object,
                       strategy: Strategy | str, config: TraceConfig = DEFAULT_CONFIG
                       ) -> ReciprocalProblem:
    """Validate a reciprocal two-UAV problem (states in the envelope, 2 UAVs, a numeric t_col,
    AC not on a vertical path) and give its bounds (eqs. 15, 19, 28 and t2 ∈ [0.1, μ·t_col]);
    ``ValueError`` naming the argument otherwise."""
    if not isinstance(config, TraceConfig):
        raise ValueError(f"config: must be a TraceConfig, got {type(config).__name__}")
    strategy = Strategy.parse(strategy)
    p, v = check_state(positions_m, velocities_mps, config)
    if p.shape[0] != 2:
        raise ValueError(f"positions_m: a reciprocal maneuver needs 2 UAVs, got {p.shape[0]}")
    if isinstance(t_col_s, bool) or not isinstance(t_col_s, (int, float, np.integer,
                                                              np.floating)):
        raise ValueError(f"t_col_s: must be a number, got {t_col_s!r}")
    t_col = float(t_col_s)
    t2_lim = t2_bounds(t_col, config)
    attr_lim = attribute_bounds(strategy, v, config)
    if strategy is Strategy.AC:
        plan(strategy, p, v, t_col, t2_lim[0], attr_lim[0], config)  # refuses vertical flight
    return ReciprocalProblem(strategy, p, v, t_col, t2_lim, attr_lim)


def validated_problem(positions_m: np.ndarray, velocities_mps: np.ndarray, t_col_s: float,
                      strategy: Strategy | str, config: TraceConfig = DEFAULT_CONFIG
                      ) -> ReciprocalProblem:
    """The :class:`ReciprocalProblem` of states the caller has validated already (``solve``'s
    :func:`~trace_ocp.solve.pair.prepare` checks the scenario and the maneuver's window once):
    the bounds only, no second envelope check."""
    strategy = Strategy.parse(strategy)
    p, v = np.asarray(positions_m, dtype=float), np.asarray(velocities_mps, dtype=float)
    return ReciprocalProblem(strategy, p, v, float(t_col_s), t2_bounds(float(t_col_s), config),
                             attribute_bounds(strategy, v, config))
