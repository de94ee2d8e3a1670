"""N-UAV mixed maneuvers (paper §5.2.2, Table 4, eqs. 29–31; SPEC.md §2 "4-UAV").

Problem
-------
N ≥ 2 UAVs at t1 = 0 on straight paths (eq. 2). Every UAV in a predicted conflict picks its own
strategy s_i ∈ {SC, DC}, its own start t2_i and a *signed* attribute: δV_i ∈ [−V_i, V_max − V_i]
(m/s, SC, eq. 11 with the sign free) or φ_i ∈ [−φ_max, φ_max] (rad, DC, eq. 16; φ > 0 veers
left). The objective is the total executed energy Σ_i E_i (eq. 29, eq. 25 per UAV over
[t1, t5]); the constraints (eq. 30) are every pair's flown separation ≥ d_safe = 3.0 m (§4.1,
SPEC.md: the paper's d_col in eq. 30 is enforced with the safety factor 2) and every UAV's
speed ≤ V_max; the bounds are eq. 31 / Table 4 with t2_i ∈ [t2_min, μ·t_col,i] (SPEC.md §1:
0.1 s, not the table's 0 s, since eq. 23 is singular at t2 = t1).

Timing (our reading, the paper gives none for N UAVs): detection runs over all pairs
(:func:`trace_ocp.encounter.detect_all`) and UAV i is timed on its own t_col,i, the earliest
predicted collision involving it; its knots are t1 = 0, t2_i, t3 = t_col,i, t4 = 2·t_col,i − t2_i,
t5 = t_H (eq. 20). A UAV in no predicted conflict keeps its straight path (no decision
variables) but counts in every separation. With N = 2 and the reciprocal signs (SC: the
faster UAV +δV, the other −δV; DC: both +φ) this is exactly
:func:`trace_ocp.maneuvers.waypoints.plan`
(the tests check it waypoint for waypoint).

Flights
-------
UAVs do not interact in the reference simulator (each is flown by its own controller; only
the separation couples them), so a candidate's outcome decomposes: E_i and the peak speed of
UAV i depend on UAV i's own (s_i, t2_i, attribute_i) only, and the separation of pair (i, j)
on the two UAVs' recorded flights. :func:`trace_ocp.sim.mixed.evaluate` flies every distinct
per-UAV maneuver of a batch once (alone, recorded) and pairs the recordings with
:func:`trace_ocp.sim.quadrotor.simulator.pair_min_separation`, the simulator's own
between-sample minimum. The result equals one N-UAV call of
:func:`trace_ocp.sim.quadrotor.simulate` bit for bit (tested), at a fraction of the cost when
candidates share per-UAV maneuvers: a forward finite-difference Jacobian perturbs one UAV at a
time, so it needs 2·M new single-UAV flights for M maneuvering UAVs (the centre's are cached,
:class:`trace_ocp.sim.mixed.FlightCache`) instead of (2·M + 1)·N. This module is the geometry
(numpy only); :mod:`trace_ocp.sim.mixed` flies it.

Feasibility and ranking are :mod:`trace_ocp.labels`' with the minimum over all pairs.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.encounter import PairDetections, detect_all
from trace_ocp.envelope import check_distinct
from trace_ocp.maneuvers.waypoints import (
    STRAIGHT_CODE,
    Assignment,
    Strategy,
    check_state,
    code_of,
    plan_uavs,
    t2_bounds,
)

if TYPE_CHECKING:  # the type only: the straight flight is flown by trace_ocp.sim.mixed
    from trace_ocp.sim.quadrotor import FlightResult

# The strategies a UAV may pick in the mixed maneuver (Table 4); their integer codes in batched
# arrays are maneuvers.code_of's (SC 0, DC 1), STRAIGHT_CODE marks a UAV in no predicted
# conflict (no maneuver).
MIXED_STRATEGIES = (Strategy.SC, Strategy.DC)


# ----------------------------------------------------------------------------------------------
# The per-UAV assignment: the one currency between planner, NLP, MDPSO and solve
# ----------------------------------------------------------------------------------------------

class MixedAssignment(Assignment):
    """:class:`trace_ocp.maneuvers.waypoints.Assignment` restricted to the mixed maneuver's
    strategies
    (Table 4: SC or DC per UAV, or None to keep straight); :meth:`MixedProblem.check` checks
    it against the encounter's bounds (eq. 31)."""

    ALLOWED: ClassVar[tuple[Strategy, ...]] = MIXED_STRATEGIES


# ----------------------------------------------------------------------------------------------
# The encounter
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class MixedProblem:
    """One N-UAV encounter, validated, with its detection and the Table 4 bounds.

    ``t_col_s`` (N,) is each UAV's earliest predicted collision (NaN: none, the UAV keeps
    straight); ``moving`` (N,) marks the UAVs with decision variables; ``t2_bounds_s`` (N, 2)
    and ``attribute_bounds`` (2, N, 2) (strategy code, UAV, lower/upper) are eq. 31's, NaN for
    straight UAVs. ``straight`` is the recorded no-maneuver flight of all UAVs (B = 1), the
    baseline of every energy increase.
    """

    positions_m: np.ndarray
    velocities_mps: np.ndarray
    detection: PairDetections
    t_col_s: np.ndarray
    moving: np.ndarray
    t2_bounds_s: np.ndarray
    attribute_bounds: np.ndarray
    straight: FlightResult
    config: TraceConfig = field(default=DEFAULT_CONFIG)

    @property
    def n_uavs(self) -> int:
        return self.positions_m.shape[0]

    @property
    def moving_index(self) -> np.ndarray:
        return np.flatnonzero(self.moving)

    @property
    def pairs(self) -> np.ndarray:
        return self.detection.pairs

    @property
    def baseline_energy_J(self) -> float:
        return float(self.straight.energy_J[0].sum())

    def lower_upper(self, codes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds (..., N, 2) of (t2, attribute) for strategy codes (..., N); NaN if straight."""
        codes = np.asarray(codes)
        safe = np.where(codes == STRAIGHT_CODE, 0, codes)
        attr = self.attribute_bounds[safe, np.arange(self.n_uavs)]  # (..., N, 2)
        lower = np.stack([np.broadcast_to(self.t2_bounds_s[:, 0], codes.shape), attr[..., 0]],
                         axis=-1)
        upper = np.stack([np.broadcast_to(self.t2_bounds_s[:, 1], codes.shape), attr[..., 1]],
                         axis=-1)
        return lower, upper

    def check(self, assignment: MixedAssignment) -> MixedAssignment:
        """Refuse an assignment that does not fit this encounter (``ValueError`` naming the
        field and UAV): wrong length, a maneuver for a UAV in no conflict, a UAV in conflict
        left straight, t2 or the attribute outside eq. 31's bounds. Returns it."""
        if not isinstance(assignment, MixedAssignment):
            raise ValueError(f"assignment: must be a MixedAssignment, "
                             f"got {type(assignment).__name__}")
        if assignment.n_uavs != self.n_uavs:
            raise ValueError(f"strategies: has {assignment.n_uavs} entries for "
                             f"{self.n_uavs} UAVs")
        codes = assignment.codes()
        lower, upper = self.lower_upper(codes)
        for i in range(self.n_uavs):
            if codes[i] == STRAIGHT_CODE:
                if self.moving[i]:
                    raise ValueError(f"strategies[{i}]: UAV {i} is in a predicted conflict "
                                     f"(t_col = {self.t_col_s[i]:.6g} s): it needs SC or DC")
                continue
            if not self.moving[i]:
                raise ValueError(f"strategies[{i}]: UAV {i} is in no predicted conflict, so it "
                                 "keeps straight (None)")
            name = "delta_v_mps" if codes[i] == code_of(Strategy.SC) else "phi_rad"
            for k, (field_name, value) in enumerate(
                    (("t2_s", assignment.t2_s[i]), (f"attribute ({name})",
                                                    assignment.attribute[i]))):
                lo, hi = lower[i, k], upper[i, k]
                if not lo - 1e-12 <= value <= hi + 1e-12:
                    label = "t2_s" if k == 0 else "attribute"
                    raise ValueError(f"{label}[{i}]: {field_name} must lie in [{lo:.6g}, "
                                     f"{hi:.6g}] for UAV {i}, got {value!r}")
        return assignment

    def permuted(self, order: Sequence[int]) -> MixedProblem:
        """The same encounter with its UAVs re-ordered (new UAV k = old UAV order[k]); the
        straight flights are re-indexed, not re-flown (each UAV flies alone, so they are the
        same bit for bit)."""
        order = np.asarray(order, dtype=np.int64)
        if sorted(order.tolist()) != list(range(self.n_uavs)):
            raise ValueError(f"order: must be a permutation of 0..{self.n_uavs - 1}, "
                             f"got {order.tolist()}")
        f = self.straight
        straight = dataclasses.replace(
            f, energy_J=f.energy_J[:, order], max_speed_mps=f.max_speed_mps[:, order],
            pair_min_separation_m=f.pair_min_separation_m[:, order][:, :, order],
            lost_control=f.lost_control[:, order],
            **{name: None if x is None else x[:, order] for name, x in (
                ("positions", f.positions), ("velocities", f.velocities),
                ("euler_rad", f.euler_rad), ("body_rates_radps", f.body_rates_radps),
                ("rotor_thrusts_N", f.rotor_thrusts_N))})
        p, v = self.positions_m[order], self.velocities_mps[order]
        return MixedProblem(p, v, detect_all(p, v, config=self.config), self.t_col_s[order],
                            self.moving[order], self.t2_bounds_s[order],
                            self.attribute_bounds[:, order], straight, self.config)

    def canonical_order(self) -> np.ndarray:
        """The UAVs sorted by their state tuple (x, y[, z], v_x, v_y[, v_z]) at t1: the order
        the optimizers work in, so that their results do not depend on how the UAVs were
        listed (two UAVs never share a position, so the order is strict)."""
        keys = np.concatenate([self.positions_m, self.velocities_mps], axis=1)
        return np.lexsort(keys.T[::-1])

    def straight_assignment_codes(self) -> np.ndarray:
        """(N,) codes with the straight UAVs marked and SC (code 0) elsewhere."""
        return np.where(self.moving, 0, STRAIGHT_CODE)


def mixed_frame(positions_m: object, velocities_mps: object,
                config: TraceConfig = DEFAULT_CONFIG) -> tuple[np.ndarray, ...]:
    """Validate N ≥ 2 UAV states (the physical envelope, distinct positions), detect over all
    pairs (eqs. 2–4) and set the bounds (eq. 31): (positions, velocities, detection, t_col,
    moving, t2 bounds, attribute bounds), every field of a :class:`MixedProblem` but its
    straight flight (:func:`trace_ocp.sim.mixed.mixed_problem` flies it). A UAV whose
    conflict leaves no time to maneuver (t_col = 0, or μ·t_col below t2_min, or too late for
    the horizon) is refused with ``uavs: …`` naming it."""
    if not isinstance(config, TraceConfig):
        raise ValueError(f"config: must be a TraceConfig, got {type(config).__name__}")
    p, v = check_state(positions_m, velocities_mps, config)
    if p.shape[0] < 2:
        raise ValueError(f"positions_m: a mixed maneuver needs at least 2 UAVs, got {p.shape[0]}")
    check_distinct("positions_m", p)
    detection = detect_all(p, v, config=config)
    t_col = detection.t_col_per_uav()
    moving = ~np.isnan(t_col)
    n = p.shape[0]
    t2_lim = np.full((n, 2), np.nan)
    attr_lim = np.full((2, n, 2), np.nan)
    speeds = np.linalg.norm(v, axis=1)
    phi_max = math.radians(config.phi_max_deg)
    for i in np.flatnonzero(moving):
        if t_col[i] == 0.0:
            raise ValueError(f"uavs: UAV {i} is already within d_col = {config.d_col_m:g} m of "
                             "another at t = 0: the collision has begun and no maneuver can "
                             "avoid it")
        try:
            t2_lim[i] = t2_bounds(float(t_col[i]), config)
        except ValueError as exc:
            raise ValueError(f"uavs: UAV {i}: " + str(exc).removeprefix("t_col_s: ")) from None
        attr_lim[code_of(Strategy.SC), i] = (-speeds[i], config.v_max_mps - speeds[i])
        attr_lim[code_of(Strategy.DC), i] = (-phi_max, phi_max)
    return p, v, detection, t_col, moving, t2_lim, attr_lim


# ----------------------------------------------------------------------------------------------
# Planning: per-UAV waypoints by the one per-UAV planner (maneuvers.plan_uavs)
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class MixedPlan:
    """Waypoints of B candidate assignments: ``times_s`` (B, N, 5), ``waypoints_m``
    (B, N, 5, dim) (eq. 20); NaN rows for straight UAVs (``codes`` = :data:`STRAIGHT_CODE`)."""

    codes: np.ndarray
    times_s: np.ndarray
    waypoints_m: np.ndarray


def _as_batch(problem: MixedProblem, codes: object, t2_s: object, attribute: object
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = problem.n_uavs
    c = np.atleast_2d(np.asarray(codes, dtype=np.int64))
    t2 = np.atleast_2d(np.asarray(t2_s, dtype=float))
    a = np.atleast_2d(np.asarray(attribute, dtype=float))
    shape = np.broadcast_shapes(c.shape, t2.shape, a.shape)
    if len(shape) != 2 or shape[1] != n:
        raise ValueError(f"t2_s: expected (B, {n}) candidates, got shapes {c.shape}, "
                         f"{t2.shape}, {a.shape}")
    c, t2, a = (np.broadcast_to(x, shape) for x in (c, t2, a))
    want = np.broadcast_to(problem.straight_assignment_codes() == STRAIGHT_CODE, shape)
    if np.any((c == STRAIGHT_CODE) != want):
        b, i = np.argwhere((c == STRAIGHT_CODE) != want)[0]
        raise ValueError(f"strategies[{i}]: candidate {b}: a UAV keeps straight exactly when "
                         "it is in no predicted conflict")
    if np.any((c != STRAIGHT_CODE) & ~np.isin(c, np.arange(len(MIXED_STRATEGIES)))):
        raise ValueError(f"strategies: codes must be {STRAIGHT_CODE} or "
                         f"0..{len(MIXED_STRATEGIES) - 1}")
    return c, t2, a


def plan_batch(problem: MixedProblem, codes: object, t2_s: object, attribute: object, *,
               check_bounds: bool = True) -> MixedPlan:
    """Waypoints P1…P5 (eq. 20) of B candidates (codes, t2, attribute) of shape (B, N).

    UAV i is timed on its own t_col,i (module docstring) and planned by
    :func:`~trace_ocp.maneuvers.waypoints.plan_uavs`, the planner of the reciprocal maneuver too.
    Bounds (eq. 31) are checked unless ``check_bounds`` is False.
    """
    c, t2, a = _as_batch(problem, codes, t2_s, attribute)
    cfg = problem.config
    moving = c != STRAIGHT_CODE
    if check_bounds:
        lower, upper = problem.lower_upper(c)
        for k, (name, x) in enumerate((("t2_s", t2), ("attribute", a))):
            bad = moving & ((x < lower[..., k] - 1e-12) | (x > upper[..., k] + 1e-12))
            if np.any(bad):
                b, i = np.argwhere(bad)[0]
                raise ValueError(f"{name}[{i}]: must lie in [{lower[b, i, k]:.6g}, "
                                 f"{upper[b, i, k]:.6g}] for UAV {i}, got {x[b, i]!r}")
    t_col = np.where(np.isnan(problem.t_col_s), 0.0, problem.t_col_s)
    # Each UAV on its own t_col (eq. 20 per UAV); straight rows are blanked below.
    times, wp = plan_uavs(problem.positions_m, problem.velocities_mps, c, t2, t_col, a,
                          cfg.horizon_s)
    times = np.where(moving[..., None], times, np.nan)
    wp = np.where(moving[..., None, None], wp, np.nan)
    return MixedPlan(c.copy(), times, wp)


def plan_assignment(problem: MixedProblem, assignment: MixedAssignment) -> MixedPlan:
    """:func:`plan_batch` of one validated assignment (B = 1)."""
    problem.check(assignment)
    return plan_batch(problem, assignment.codes()[None], np.array(assignment.t2_s)[None],
                      np.array(assignment.attribute)[None])


def straight_codes_like(problem: MixedProblem, combo: Sequence[int]) -> np.ndarray:
    """(N,) codes: ``combo`` (one code per moving UAV, in UAV order) on the moving UAVs."""
    codes = np.full(problem.n_uavs, STRAIGHT_CODE, dtype=np.int64)
    codes[problem.moving_index] = np.asarray(combo, dtype=np.int64)
    return codes
