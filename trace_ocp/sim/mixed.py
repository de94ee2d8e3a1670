"""The N-UAV mixed maneuver flown (:mod:`trace_ocp.maneuvers.mixed` is its geometry): the
straight baseline, every distinct per-UAV maneuver of a batch once, the pairs from the
recordings, and an optimizer's assignment as a :class:`~trace_ocp.result.ManeuverResult`.

UAVs do not interact in the reference simulator, so :func:`evaluate` flies each distinct
(UAV, strategy, t2, attribute) alone and pairs the recordings with
:func:`~trace_ocp.sim.quadrotor.simulator.pair_min_separation`; the outcome equals one N-UAV
call of :func:`~trace_ocp.sim.quadrotor.simulate` bit for bit (tested; the derivation is in
:mod:`trace_ocp.maneuvers.mixed`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from trace_ocp import labels
from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.maneuvers.mixed import (
    STRAIGHT_CODE,
    MixedAssignment,
    MixedPlan,
    MixedProblem,
    mixed_frame,
    plan_assignment,
    plan_batch,
)
from trace_ocp.maneuvers.reference import lift_3d, outer_times_s, straight_reference
from trace_ocp.minsnap import minimum_snap_batch
from trace_ocp.result import MIXED, ManeuverResult, converged
from trace_ocp.sim.quadrotor import FlightResult, simulate
from trace_ocp.sim.quadrotor.simulator import pair_min_separation

# Single-UAV flights recorded per simulator call (~60 kB kept each, ~150 kB while flying).
FLIGHT_CHUNK = 256


def mixed_problem(positions_m: object, velocities_mps: object,
                  config: TraceConfig = DEFAULT_CONFIG) -> MixedProblem:
    """Validate, detect and bound N ≥ 2 UAV states
    (:func:`~trace_ocp.maneuvers.mixed.mixed_frame`, eqs. 2–4 and 31) and fly the straight
    baseline of all of them, recorded (B = 1)."""
    p, v, detection, t_col, moving, t2_lim, attr_lim = mixed_frame(positions_m, velocities_mps,
                                                                   config)
    ref = straight_reference(p, v, config)
    straight = simulate(ref.pos_m, ref.vel_mps, ref.acc_mps2, config, record=True)
    return MixedProblem(p, v, detection, t_col, moving, t2_lim, attr_lim, straight, config)


def uav_references(problem: MixedProblem, uav: np.ndarray, times_s: np.ndarray,
                   waypoints_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimum-snap references (n, K+1, 3) of n single-UAV maneuvers at the outer ticks
    (eqs. 22–23): UAV ``uav[k]`` with knots ``times_s[k]`` (5,) and ``waypoints_m[k]``."""
    t = outer_times_s(problem.config)
    v = problem.velocities_mps[uav]
    traj = minimum_snap_batch(times_s, waypoints_m, v, v)
    pos, vel, acc = traj.evaluate(t, (0, 1, 2))
    return lift_3d(pos), lift_3d(vel), lift_3d(acc)


# ----------------------------------------------------------------------------------------------
# Flying: every distinct per-UAV maneuver once, then all pairs
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class MixedOutcomes:
    """Flown outcomes of B candidates: per-UAV ``energy_J`` and ``max_speed_mps`` (B, N),
    ``pair_separation_m`` (B, P) over :attr:`MixedProblem.pairs`, ``lost_control`` (B, N);
    ``flights`` counts the single-UAV simulations this evaluation needed."""

    energy_J: np.ndarray
    max_speed_mps: np.ndarray
    pair_separation_m: np.ndarray
    lost_control: np.ndarray
    flights: int

    def totals(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(total energy, min separation over all pairs, max speed over UAVs), each (B,):
        the triple :mod:`trace_ocp.labels` ranks."""
        return (self.energy_J.sum(axis=1), self.pair_separation_m.min(axis=1),
                self.max_speed_mps.max(axis=1))

    def violation(self, config: TraceConfig = DEFAULT_CONFIG) -> np.ndarray:
        return labels.violation(*self.totals(), config)

    def feasible(self, config: TraceConfig = DEFAULT_CONFIG) -> np.ndarray:
        return labels.feasible(*self.totals(), config)


def fly_uavs(problem: MixedProblem, uav: np.ndarray, times_s: np.ndarray,
             waypoints_m: np.ndarray) -> tuple[np.ndarray, ...]:
    """Fly n single-UAV maneuvers alone (recorded): (energy (n,), max speed (n,), lost (n,),
    positions (n, T, 3), velocities (n, T, 3))."""
    cfg = problem.config
    n = len(uav)
    n_t = cfg.n_inner_steps + 1
    energy, speed = np.empty(n), np.empty(n)
    lost = np.empty(n, dtype=bool)
    pos, vel = np.empty((n, n_t, 3)), np.empty((n, n_t, 3))
    for k0 in range(0, n, FLIGHT_CHUNK):
        sl = slice(k0, min(n, k0 + FLIGHT_CHUNK))
        ref = uav_references(problem, uav[sl], times_s[sl], waypoints_m[sl])
        flight = simulate(*(x[:, None] for x in ref), cfg, record=True)
        energy[sl], speed[sl] = flight.energy_J[:, 0], flight.max_speed_mps[:, 0]
        lost[sl] = flight.lost_control[:, 0]
        pos[sl], vel[sl] = flight.positions[:, 0], flight.velocities[:, 0]
    return energy, speed, lost, pos, vel


class FlightCache:
    """The last ``max_flights`` single-UAV flights of one problem, keyed by (UAV, strategy
    code, t2, attribute): an NLP's Jacobian reuses its centre's flights, a line search its
    last trial's. ~60 kB a flight."""

    def __init__(self, max_flights: int = 512) -> None:
        self.max_flights = max_flights
        self._store: dict[tuple[float, ...], tuple[Any, ...]] = {}

    def get(self, key: tuple[float, ...]) -> tuple[Any, ...] | None:
        return self._store.get(key)

    def put(self, key: tuple[float, ...], value: tuple[Any, ...]) -> None:
        if len(self._store) >= self.max_flights:
            self._store.pop(next(iter(self._store)))
        self._store[key] = value


def evaluate(problem: MixedProblem, codes: object, t2_s: object, attribute: object, *,
             check_bounds: bool = True, cache: FlightCache | None = None) -> MixedOutcomes:
    """Fly B candidates (codes, t2, attribute) of shape (B, N) in the reference simulator.

    Every distinct (UAV, strategy, t2, attribute) is flown once, alone (or taken from
    ``cache``); straight UAVs reuse the baseline flight; pair separations come from the
    recordings (module docstring). ``flights`` counts the simulations actually run.
    """
    plan = plan_batch(problem, codes, t2_s, attribute, check_bounds=check_bounds)
    c = plan.codes
    n_b, n = c.shape
    moving = c != STRAIGHT_CODE
    b_idx, u_idx = np.nonzero(moving)
    a = np.broadcast_to(np.asarray(attribute, dtype=float), c.shape)
    keys = np.column_stack([u_idx, c[b_idx, u_idx], plan.times_s[b_idx, u_idx, 1],
                            a[b_idx, u_idx]])
    unique, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    energy = np.broadcast_to(problem.straight.energy_J[0], (n_b, n)).copy()
    speed = np.broadcast_to(problem.straight.max_speed_mps[0], (n_b, n)).copy()
    lost = np.broadcast_to(problem.straight.lost_control[0], (n_b, n)).copy()
    # Flight index per (b, u): 0..F-1 the distinct maneuvers, F + u the straight flight of u.
    n_f = len(unique)
    flight_of = np.broadcast_to(n_f + np.arange(n), (n_b, n)).copy()
    flown = 0
    if n_f:
        cached = [None if cache is None else cache.get(tuple(k)) for k in unique.tolist()]
        todo_rows = np.array([r for r, hit in zip(first, cached, strict=True) if hit is None],
                             dtype=np.int64)
        n_t = problem.config.n_inner_steps + 1
        e, s, lc = np.empty(n_f), np.empty(n_f), np.empty(n_f, dtype=bool)
        pos, vel = np.empty((n_f + n, n_t, 3)), np.empty((n_f + n, n_t, 3))
        if todo_rows.size:
            new = fly_uavs(problem, u_idx[todo_rows],
                           plan.times_s[b_idx[todo_rows], u_idx[todo_rows]],
                           plan.waypoints_m[b_idx[todo_rows], u_idx[todo_rows]])
            flown = todo_rows.size
        k_new = 0
        for f, hit in enumerate(cached):
            if hit is None:
                hit = tuple(x[k_new] for x in new)
                k_new += 1
                if cache is not None:
                    cache.put(tuple(unique[f].tolist()), hit)
            e[f], s[f], lc[f], pos[f], vel[f] = hit
        energy[b_idx, u_idx], speed[b_idx, u_idx] = e[inverse], s[inverse]
        lost[b_idx, u_idx] = lc[inverse]
        flight_of[b_idx, u_idx] = inverse
        pos[n_f:], vel[n_f:] = problem.straight.positions[0], problem.straight.velocities[0]
    else:
        pos, vel = problem.straight.positions[0], problem.straight.velocities[0]
    pairs = problem.pairs
    fa, fb = flight_of[:, pairs[:, 0]], flight_of[:, pairs[:, 1]]  # (B, P)
    # Each distinct pair of flights once.
    pair_keys = np.stack([fa.ravel(), fb.ravel()], axis=1)
    uniq_pairs, inv_pairs = np.unique(pair_keys, axis=0, return_inverse=True)
    sep_unique = np.empty(len(uniq_pairs))
    from_straight = (uniq_pairs[:, 0] >= n_f) & (uniq_pairs[:, 1] >= n_f)
    if np.any(from_straight):
        ua, ub = uniq_pairs[from_straight, 0] - n_f, uniq_pairs[from_straight, 1] - n_f
        sep_unique[from_straight] = problem.straight.pair_min_separation_m[0][ua, ub]
    todo = ~from_straight
    if np.any(todo):
        ia, ib = uniq_pairs[todo, 0], uniq_pairs[todo, 1]
        sep_unique[todo] = pair_min_separation(pos, vel, ia, ib, problem.config)[0]
    sep = sep_unique[inv_pairs.ravel()].reshape(fa.shape)
    # A UAV that lost control has +inf energy and speed (the simulator's marker), so labels
    # rank the candidate below every controlled flight whatever its separation.
    return MixedOutcomes(energy, speed, sep, lost, flown)


def fly_assignment(problem: MixedProblem, assignment: MixedAssignment, *,
                   record: bool = True) -> FlightResult:
    """Fly one assignment with all N UAVs in one simulator call (the reported flight)."""
    plan = plan_assignment(problem, assignment)
    return fly_plans(problem, plan, record=record)


def fly_plans(problem: MixedProblem, plan: MixedPlan, *, record: bool = False) -> FlightResult:
    """Fly B candidate plans with all N UAVs per call (MDPSO's flights, and the reported one)."""
    c = plan.codes
    n_b = c.shape[0]
    straight = straight_reference(problem.positions_m, problem.velocities_mps, problem.config)
    ref = [np.broadcast_to(x, (n_b, *x.shape[1:])).copy()
           for x in (straight.pos_m, straight.vel_mps, straight.acc_mps2)]
    b_idx, u_idx = np.nonzero(c != STRAIGHT_CODE)
    if len(b_idx):
        for x, y in zip(ref, uav_references(problem, u_idx, plan.times_s[b_idx, u_idx],
                                            plan.waypoints_m[b_idx, u_idx]), strict=True):
            x[b_idx, u_idx] = y
    return simulate(*ref, problem.config, record=record)


def outcomes_of_flight(flight: FlightResult, problem: MixedProblem) -> MixedOutcomes:
    """:class:`MixedOutcomes` of an N-UAV simulator batch (counting N flights a candidate)."""
    pairs = problem.pairs
    sep = flight.pair_min_separation_m[:, pairs[:, 0], pairs[:, 1]]
    return MixedOutcomes(np.asarray(flight.energy_J), np.asarray(flight.max_speed_mps), sep,
                         np.asarray(flight.lost_control),
                         int(flight.energy_J.shape[0] * int(problem.moving.sum())))


def mixed_result(problem: MixedProblem, solver: str, assignment: MixedAssignment, status: str,
                 flights: int, wall_s: float, details: dict[str, Any] | None = None, *,
                 iterations: int = 0) -> ManeuverResult:
    """Fly ``assignment`` with all N UAVs in one call, recorded (the reported flight, which the
    report reads instead of flying it again), and wrap it as a
    :class:`~trace_ocp.result.ManeuverResult`: total energy (eq. 29), the smallest pair
    separation and the largest speed, with per-UAV energies and speeds and every pair's
    separation. ``flights`` counts the optimizer's single-UAV flights."""
    flight = fly_assignment(problem, assignment, record=True)
    out = outcomes_of_flight(flight, problem)
    energy, sep, speed = (float(x[0]) for x in out.totals())
    nan = float("nan")
    return ManeuverResult(
        MIXED, solver, nan, nan, energy, sep, speed, status, converged(status), iterations,
        flights, wall_s, details=details or {}, assignment=assignment,
        uav_energy_J=out.energy_J[0], uav_max_speed_mps=out.max_speed_mps[0],
        pair_separation_m=out.pair_separation_m[0], baseline_energy_J=problem.baseline_energy_J,
        flight=flight)
