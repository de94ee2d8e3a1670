"""The minimum-snap offset bump: a reciprocal maneuver that returns exactly to path and schedule.

Definition (docs/maneuvers.md)
------------------------------
UAV i of a pair flies its original straight path (eq. 2) plus an offset,

    p_ref,i(t) = p_i + v_i·t + Δ_i·β(t),   v_ref,i = v_i + Δ_i·β'(t),   a_ref,i = Δ_i·β''(t),

where β is a rest-to-rest minimum-snap rise and fall:

    β(t) = s((t − t2)/(t_peak − t2))       on [t2, t_peak],
    β(t) = s((t_end − t)/(t_end − t_peak)) on [t_peak, t_end],   β = 0 elsewhere,

with the septic smoothstep s(τ) = 35τ⁴ − 84τ⁵ + 70τ⁶ − 20τ⁷, the one degree-7 polynomial with
s(0) = 0, s(1) = 1 and zero velocity, acceleration and jerk at both ends: the minimum-∫snap²
curve between two rest points (eqs. 22–23 with one segment). So the offset's velocity,
acceleration and jerk are zero at t2, t_peak and t_end (β is C³; the snap jumps at the knots),
the offset is exactly zero outside [t2, t_end] and the UAV is back on its original path *and
schedule* at t_end ≤ t_H, with its original velocity, by construction (SC and DC are back at
the waypoint t4 only, with a free velocity there, and overshoot afterwards, docs/horizon.md).
|Δ_i| is the largest distance off the path, at t_peak.

Parameters (physical units, :class:`BumpParams`): ``t_peak_s``, ``t_end_s``, ``lateral_m`` (the
relative offset of the pair, m) and ``split`` σ ∈ [0, 1] (UAV-A takes σ of it, UAV-B 1 − σ). The
start is t2 = ``config.t2_min_s`` (the earliest start of SPEC.md §1, where the data set's SC/DC
optima sit). The box is :attr:`BumpProblem.lower` … :attr:`BumpProblem.upper`
(:class:`~trace_ocp.config.BumpSettings`).

Reciprocity (:func:`offset_directions`): the roles and directions are functions of the
unordered pair. UAV-A is :func:`trace_ocp.encounter.designate`'s. With the default rule
``"miss"``, n̂ is the horizontal unit normal of the relative velocity w = v_A − v_B on the side
of the predicted miss (the component of r = p_A − p_B normal to w): Δ_A = +σ·a·n̂,
Δ_B = −(1 − σ)·a·n̂, so the relative path r(t) + w·t moves by a·β(t)·n̂, straight away from the
other UAV at every time (the separation grows monotonically with a). Ties, up to
:func:`trace_ocp.encounter.near` (zero miss, w × r within TIE_REL_TOL of its eight products
of the states: n̂ = the left normal of w; zero horizontal relative velocity, v_A and v_B near
in x and y: n̂ = A's left), are broken in designation order, the same in double and in the
generated C's float build. With ``"left"`` each UAV moves to its own left (DC's "both veer
left"). With ``"dc"`` n̂ is the left normal of w whatever the miss: the side DC flown by both
pushes r to (the in-flight compatibility rule, :mod:`trace_ocp.decide.loop.compat`). Both UAVs
evaluate the same floating-point operations on the same (A, B) pair, so either UAV's view gives
the same maneuver bit for bit (tested by swapping the UAVs).

Flight (:mod:`trace_ocp.sim.bump`, not here: this module is numpy geometry): the reference is
sampled at the position-loop ticks and flown by :func:`trace_ocp.sim.quadrotor.simulate` (the
cascaded PID on the 6-DoF model); energy (eq. 25), separation and speed are the simulator's,
feasibility and ranking :mod:`trace_ocp.labels`'.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from trace_ocp.config import DEFAULT_BUMP_SETTINGS, DEFAULT_CONFIG, BumpSettings, TraceConfig
from trace_ocp.dataset import BUMP, STRATEGY_PARAMS
from trace_ocp.encounter import TIE_REL_TOL, designate, near
from trace_ocp.envelope import check_distinct
from trace_ocp.maneuvers.reference import SPACE_DIM, Reference, outer_times_s
from trace_ocp.maneuvers.waypoints import (
    BUMP_BOX_TOL,
    T1_S,
    bump_bounds,
    check_state,
    finite_real,
)

if TYPE_CHECKING:  # the type only: the straight flight is flown by trace_ocp.sim.bump
    from trace_ocp.sim.quadrotor import FlightResult

FAMILY = "bump"
PARAM_NAMES = STRATEGY_PARAMS[BUMP]
N_PARAMS = len(PARAM_NAMES)


# ----------------------------------------------------------------------------------------------
# The profile β(t)
# ----------------------------------------------------------------------------------------------

def smoothstep7(tau: np.ndarray, order: int = 0) -> np.ndarray:
    """The septic smoothstep s(τ) = 35τ⁴ − 84τ⁵ + 70τ⁶ − 20τ⁷ or its ``order``-th derivative
    (0…4) at τ (unclipped). With u = τ(1 − τ): s' = 140τ³(1 − τ)³, s'' = 420u²(1 − 2τ),
    s''' = 840u(5τ² − 5τ + 1), s'''' = 840((1 − 2τ)(5τ² − 5τ + 1) + u(10τ − 5))."""
    t = np.asarray(tau, dtype=float)
    u = t * (1.0 - t)
    if order == 0:
        return t**4 * (35.0 + t * (-84.0 + t * (70.0 - 20.0 * t)))
    if order == 1:
        return 140.0 * u**3
    if order == 2:
        return 420.0 * u**2 * (1.0 - 2.0 * t)
    if order == 3:
        return 840.0 * u * (5.0 * t * t - 5.0 * t + 1.0)
    if order == 4:
        return 840.0 * ((1.0 - 2.0 * t) * (5.0 * t * t - 5.0 * t + 1.0) + u * (10.0 * t - 5.0))
    raise ValueError(f"order: must be 0..4, got {order!r}")


def profile(t_s: np.ndarray, t_start_s: np.ndarray, t_peak_s: np.ndarray, t_end_s: np.ndarray,
            order: int = 0) -> np.ndarray:
    """β(t) (module docstring) or its ``order``-th time derivative (0…4), broadcast over
    ``t_s`` and the knots; exactly 0 outside [t_start, t_end]."""
    t = np.asarray(t_s, dtype=float)
    t2, tp, te = (np.asarray(x, dtype=float) for x in (t_start_s, t_peak_s, t_end_s))
    h_rise, h_fall = tp - t2, te - tp
    rising = (t >= t2) & (t <= tp)
    falling = (t > tp) & (t <= te)
    tau_rise = np.clip((t - t2) / h_rise, 0.0, 1.0)
    tau_fall = np.clip((te - t) / h_fall, 0.0, 1.0)
    # d/dt of s((te − t)/h) carries (−1/h)^order.
    rise = smoothstep7(tau_rise, order) / h_rise**order
    fall = smoothstep7(tau_fall, order) * (-1.0 / h_fall) ** order
    return np.where(rising, rise, np.where(falling, fall, 0.0))


# ----------------------------------------------------------------------------------------------
# Parameters
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class BumpParams:
    """One bump maneuver (module docstring): peak and end times (s), the pair's relative
    lateral offset (m) and UAV-A's share σ of it. Construction checks what needs no encounter
    (finite numbers, lateral ≥ 0, σ ∈ [0, 1], t_peak < t_end); :meth:`BumpProblem.check` the
    box. Every refusal is a ``ValueError`` naming the field."""

    t_peak_s: float
    t_end_s: float
    lateral_m: float
    split: float

    def __post_init__(self) -> None:
        for name in PARAM_NAMES:
            object.__setattr__(self, name, finite_real(name, getattr(self, name)))
        if self.lateral_m < 0.0:
            raise ValueError(f"lateral_m: must be >= 0, got {self.lateral_m!r}")
        if not 0.0 <= self.split <= 1.0:
            raise ValueError(f"split: must lie in [0, 1], got {self.split!r}")
        if not self.t_peak_s > T1_S:
            raise ValueError(f"t_peak_s: must be after t1 = {T1_S} s, got {self.t_peak_s!r}")
        if not self.t_end_s > self.t_peak_s:
            raise ValueError(f"t_end_s: must be after t_peak_s = {self.t_peak_s!r} s, "
                             f"got {self.t_end_s!r}")

    def array(self) -> np.ndarray:
        """(4,) in :data:`PARAM_NAMES` order."""
        return np.array([getattr(self, n) for n in PARAM_NAMES])

    @classmethod
    def from_array(cls, x: object) -> BumpParams:
        arr = np.asarray(x, dtype=float).ravel()
        if arr.size != N_PARAMS:
            raise ValueError(f"x: expected {N_PARAMS} values {PARAM_NAMES}, got {arr.size}")
        return cls(*(float(a) for a in arr))

    def to_dict(self) -> dict[str, float]:
        return {n: float(getattr(self, n)) for n in PARAM_NAMES}


# ----------------------------------------------------------------------------------------------
# The reciprocal rule
# ----------------------------------------------------------------------------------------------

def _left(v: np.ndarray) -> np.ndarray:
    """Horizontal unit left normal (CCW by 90°) of a 3-D vector's horizontal part; 0 if none."""
    n = np.array([-v[1], v[0], 0.0])
    norm = math.hypot(n[0], n[1])
    return n / norm if norm > 0.0 else n


def _zero_miss(p: np.ndarray, v: np.ndarray, a: int, b: int) -> bool:
    """True when the horizontal w × r (w = v_A − v_B, r = p_A − p_B) is zero up to a tie: its
    eight products of the states, |Σ| ≤ TIE_REL_TOL·Σ|·| (encounter.near's tolerance). Expanded
    in the states rather than formed from the differences, whose cancellation (a miss of 0 at
    r_y = 0.02 m between positions of tens of metres) would be ~1e-4 relative in single
    precision: this is what the generated C's float build can tell apart (docs/onboard.md)."""
    pos = ((v[a, 0] * p[a, 1] + v[b, 0] * p[b, 1]) + v[a, 1] * p[b, 0]) + v[b, 1] * p[a, 0]
    neg = ((v[a, 0] * p[b, 1] + v[b, 0] * p[a, 1]) + v[a, 1] * p[a, 0]) + v[b, 1] * p[b, 0]
    size = (((abs(v[a, 0] * p[a, 1]) + abs(v[b, 0] * p[b, 1])) + abs(v[a, 1] * p[b, 0]))
            + abs(v[b, 1] * p[a, 0]))
    size = (((size + abs(v[a, 0] * p[b, 1])) + abs(v[b, 0] * p[a, 1])) + abs(v[a, 1] * p[a, 0])
            + abs(v[b, 1] * p[b, 0]))
    return bool(abs(pos - neg) <= TIE_REL_TOL * size)


def offset_directions(positions_m: np.ndarray, velocities_mps: np.ndarray,
                      direction: str = DEFAULT_BUMP_SETTINGS.direction
                      ) -> tuple[int, np.ndarray]:
    """(index of UAV-A, unit offset directions (2, 3) in the given order): UAV u's offset is
    share_u·lateral_m·directions[u], share_A = σ, share_B = 1 − σ (module docstring). The
    arithmetic runs on the designated (A, B) pair, so swapping the inputs swaps the rows and
    nothing else, bit for bit."""
    p, v = positions_m, velocities_mps
    a = designate(p[0, :2], v[0, :2], p[1, :2], v[1, :2]).a_index
    b = 1 - a
    dirs = np.zeros((2, SPACE_DIM))
    if direction == "left":
        dirs[a], dirs[b] = _left(v[a]), _left(v[b])
        return a, dirs
    if direction not in ("miss", "dc"):
        raise ValueError(f"direction: must be 'miss', 'left' or 'dc', got {direction!r}")
    w = np.array([v[a, 0] - v[b, 0], v[a, 1] - v[b, 1], 0.0])
    r = np.array([p[a, 0] - p[b, 0], p[a, 1] - p[b, 1], 0.0])
    if near(v[a, 0], v[b, 0]) and near(v[a, 1], v[b, 1]):
        # No horizontal relative motion (up to a tie, encounter.near): any normal is as good;
        # A's left, B the opposite.
        n = _left(v[a])
    else:
        normal = _left(w)
        miss = r[0] * normal[0] + r[1] * normal[1]
        # The side of the predicted miss; a zero miss (head-on, _zero_miss) takes w's left,
        # and so does "dc" on either side.
        n = (-normal if miss < 0.0 and direction == "miss" and not _zero_miss(p, v, a, b)
             else normal)
    dirs[a], dirs[b] = n, -n
    return a, dirs


def uav_share(split: np.ndarray, is_a: np.ndarray | bool) -> np.ndarray:
    """A UAV's share of the pair's relative offset (module docstring): σ for UAV-A, 1 − σ for
    UAV-B; ``split`` σ and ``is_a`` broadcast."""
    s = np.asarray(split, dtype=float)
    return np.where(is_a, s, 1.0 - s)


def offset_vectors_m(share: np.ndarray, lateral_m: np.ndarray,
                     direction: np.ndarray) -> np.ndarray:
    """Δ_u = (share_u · lateral) · n̂_u (module docstring), (..., 3): ``share`` and
    ``lateral_m`` broadcast against the leading axes of ``direction`` (..., 3). The one
    floating-point order of the offset, shared by :func:`offsets_m` and
    :mod:`trace_ocp.decide.decide`."""
    return (np.asarray(share, dtype=float) * lateral_m)[..., None] * direction


# ----------------------------------------------------------------------------------------------
# The problem
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class BumpProblem:
    """One two-UAV bump problem, validated: lifted 3-D states (2, 3) in the caller's order,
    UAV-A's index, the offset directions, the box (:func:`bump_frame`) and the recorded
    straight-flight baseline (flown by :func:`trace_ocp.sim.bump.bump_problem`)."""

    positions_m: np.ndarray
    velocities_mps: np.ndarray
    a_index: int
    directions: np.ndarray
    t_start_s: float
    lower: np.ndarray
    upper: np.ndarray
    straight: FlightResult
    config: TraceConfig = field(default=DEFAULT_CONFIG)
    settings: BumpSettings = field(default=DEFAULT_BUMP_SETTINGS)

    @property
    def baseline_energy_J(self) -> float:
        return float(self.straight.energy_J[0].sum())

    def shares(self, split: np.ndarray) -> np.ndarray:
        """(B, 2) each UAV's share of the relative offset: A σ, B 1 − σ."""
        s = np.asarray(split, dtype=float).reshape(-1)
        out = np.empty((s.size, 2))
        for u in (0, 1):
            out[:, u] = uav_share(s, u == self.a_index)
        return out

    def physical(self, z: np.ndarray) -> np.ndarray:
        """Parameters (B, 4) of unit-box points z (B, 4), clipped into the box."""
        z = np.clip(np.atleast_2d(np.asarray(z, dtype=float)), 0.0, 1.0)
        return self.lower + z * (self.upper - self.lower)

    def unit(self, x: np.ndarray) -> np.ndarray:
        return (np.atleast_2d(x) - self.lower) / (self.upper - self.lower)

    def check(self, params: BumpParams) -> BumpParams:
        """Refuse parameters outside this problem's box (``ValueError`` naming the field)."""
        if not isinstance(params, BumpParams):
            raise ValueError(f"params: must be a BumpParams, got {type(params).__name__}")
        for k, name in enumerate(PARAM_NAMES):
            value = getattr(params, name)
            lo, hi = self.lower[k], self.upper[k]
            if not lo - BUMP_BOX_TOL <= value <= hi + BUMP_BOX_TOL:
                raise ValueError(f"{name}: must lie in [{lo:.6g}, {hi:.6g}], got {value!r}")
        return params


def lift_planar(arr: np.ndarray) -> np.ndarray:
    """States (..., dim) in 3-D: planar ones with z = 0 (the bump's lift; not the level
    altitude of :func:`trace_ocp.scenario.lift_states`), 3-D ones unchanged."""
    pad = [(0, 0)] * (arr.ndim - 1) + [(0, SPACE_DIM - arr.shape[-1])]
    return np.pad(arr, pad)


def bump_frame(positions_m: object, velocities_mps: object,
               config: TraceConfig = DEFAULT_CONFIG,
               settings: BumpSettings = DEFAULT_BUMP_SETTINGS, *, validated: bool = False
               ) -> tuple[np.ndarray, np.ndarray, int, np.ndarray, float, np.ndarray, np.ndarray]:
    """Validate two UAV states at t1 = 0 ((2, 2) or (2, 3), in the envelope, distinct) and set
    the roles, directions and box: (positions (2, 3), velocities (2, 3), UAV-A's index,
    directions (2, 3), t2, lower, upper), every field of a :class:`BumpProblem` but its
    straight flight (:func:`trace_ocp.sim.bump.bump_problem` flies it). ``validated``: the
    caller checked the states already (``solve``'s prepare), so they are not checked again."""
    if not isinstance(config, TraceConfig):
        raise ValueError(f"config: must be a TraceConfig, got {type(config).__name__}")
    if not isinstance(settings, BumpSettings):
        raise ValueError(f"settings: must be a BumpSettings, got {type(settings).__name__}")
    if validated:
        p, v = np.asarray(positions_m, dtype=float), np.asarray(velocities_mps, dtype=float)
    else:
        p, v = check_state(positions_m, velocities_mps, config)
        check_distinct("positions_m", p)
    if p.shape[0] != 2:
        raise ValueError(f"positions_m: the bump is a two-UAV maneuver, got {p.shape[0]} UAVs")
    p, v = lift_planar(p), lift_planar(v)
    a, dirs = offset_directions(p, v, settings.direction)
    t2, lower, upper = bump_bounds(config, settings)
    return p, v, a, dirs, t2, lower, upper


# ----------------------------------------------------------------------------------------------
# Reference
# ----------------------------------------------------------------------------------------------

def bump_profiles(t_s: np.ndarray, t_start_s: float, x: np.ndarray) -> list[np.ndarray]:
    """[β, β', β''] (B, T) each (module docstring) of parameter rows x (B, 4) at times t_s
    (T,), the rise starting at ``t_start_s``. The one evaluation of the profile, shared by
    :func:`bump_reference` and :mod:`trace_ocp.decide.decide` (called with the same array shapes,
    B = 1 for one maneuver, the profile is the same bit for bit)."""
    t = np.asarray(t_s, dtype=float)
    x = np.atleast_2d(np.asarray(x, dtype=float))
    knots = (t_start_s, x[:, 0, None], x[:, 1, None])
    return [profile(t[None, :], *knots, order=k) for k in range(3)]


def offset_path(t_s: np.ndarray, positions_m: np.ndarray, velocities_mps: np.ndarray,
                offsets: np.ndarray, beta: Sequence[np.ndarray]
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(p_ref, v_ref, a_ref) = (p + v·t + Δ·β, v + Δ·β', Δ·β'') (module docstring), all
    arguments broadcast (``beta`` = [β, β', β''], :func:`bump_profiles`). The one
    floating-point order of the reference, shared by :func:`bump_reference` and
    :mod:`trace_ocp.decide.decide`."""
    p0, v0, delta = positions_m, velocities_mps, offsets
    return p0 + v0 * t_s + delta * beta[0], v0 + delta * beta[1], delta * beta[2]


def offsets_m(problem: BumpProblem, x: np.ndarray) -> np.ndarray:
    """Δ (B, 2, 3) of parameter rows x (B, 4): share · lateral · direction."""
    x = np.atleast_2d(x)
    return offset_vectors_m(problem.shares(x[:, 3]), x[:, 2:3], problem.directions[None])


def bump_reference(problem: BumpProblem, x: np.ndarray,
                   times_s: np.ndarray | None = None) -> Reference:
    """The analytic reference (B, 2, T, 3) of parameter rows x (B, 4) at ``times_s``
    (default: the position-loop ticks the simulator samples)."""
    t = outer_times_s(problem.config) if times_s is None else np.asarray(times_s, dtype=float)
    x = np.atleast_2d(np.asarray(x, dtype=float))
    beta = [b[:, None, :, None] for b in bump_profiles(t, problem.t_start_s, x)]
    delta = offsets_m(problem, x)[:, :, None, :]  # (B, 2, 1, 3)
    p0, v0 = problem.positions_m[None, :, None, :], problem.velocities_mps[None, :, None, :]
    tt = t[None, None, :, None]
    return Reference(*offset_path(tt, p0, v0, delta, beta))
