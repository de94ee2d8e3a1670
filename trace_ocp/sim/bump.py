"""The bump flown (:mod:`trace_ocp.maneuvers.bump` is its geometry): the straight baseline,
batches of candidates, and the flown optimum as a :class:`~trace_ocp.result.ManeuverResult`.

Every candidate's analytic reference (:func:`~trace_ocp.maneuvers.bump.bump_reference`) is
sampled at the position-loop ticks and flown by the reference simulator (the cascaded PID on
the 6-DoF model, SPEC.md §3); energy (eq. 25), separation and speed are the simulator's,
feasibility and ranking :mod:`trace_ocp.labels`'.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trace_ocp import labels
from trace_ocp.config import DEFAULT_BUMP_SETTINGS, DEFAULT_CONFIG, BumpSettings, TraceConfig
from trace_ocp.dataset import BUMP
from trace_ocp.maneuvers.bump import BumpParams, BumpProblem, bump_frame, bump_reference
from trace_ocp.maneuvers.reference import inner_times_s, straight_reference
from trace_ocp.result import ManeuverResult, converged
from trace_ocp.sim.flight import fly_reference
from trace_ocp.sim.quadrotor import FlightResult

# Flights per simulator call (unrecorded): bounds the reference arrays (~60 kB per candidate).
FLIGHT_CHUNK = 512


def bump_problem(positions_m: object, velocities_mps: object,
                 config: TraceConfig = DEFAULT_CONFIG,
                 settings: BumpSettings = DEFAULT_BUMP_SETTINGS, *,
                 straight: FlightResult | None = None) -> BumpProblem:
    """Validate two UAV states at t1 = 0 (:func:`~trace_ocp.maneuvers.bump.bump_frame`) and
    fly the straight baseline (eq. 25's reference), recorded. ``straight``: that flight
    already flown from validated states (``solve``: the same two UAVs in the same order,
    recorded, B = 1), so neither the states are checked nor the flight flown again."""
    p, v, a, dirs, t2, lower, upper = bump_frame(positions_m, velocities_mps, config, settings,
                                                 validated=straight is not None)
    if straight is None:
        straight = fly_reference(straight_reference(p, v, config), config)
    elif straight.positions is None or straight.energy_J.shape != (1, 2):
        raise ValueError("straight: must be the recorded straight flight of the two UAVs")
    return BumpProblem(p, v, a, dirs, t2, lower, upper, straight, config, settings)


def fly_bump(problem: BumpProblem, x: np.ndarray, *, record: bool = False) -> FlightResult:
    """Fly parameter rows x (B, 4) in the reference simulator (one call; record to keep the
    trajectories)."""
    return fly_reference(bump_reference(problem, x), problem.config, record=record)


@dataclass(frozen=True, eq=False)
class BumpOutcomes:
    """Flown outcomes of a batch (B,): total energy (J), min separation (m), peak speed (m/s),
    per-UAV peak speed (B, 2), lost control."""

    energy_J: np.ndarray
    min_separation_m: np.ndarray
    max_speed_mps: np.ndarray
    uav_speed_mps: np.ndarray
    lost_control: np.ndarray

    def sort_key(self, config: TraceConfig) -> tuple[np.ndarray, np.ndarray]:
        return labels.sort_key(self.energy_J, self.min_separation_m, self.max_speed_mps, config)


def _outcomes_of(flight: FlightResult) -> tuple[np.ndarray, ...]:
    energy, sep, speed = labels.outcome_arrays(flight)
    return (energy, sep, speed, np.asarray(flight.max_speed_mps, dtype=float),
            flight.lost_control.any(axis=1))


def outcomes(problem: BumpProblem, x: np.ndarray) -> BumpOutcomes:
    """Fly x (B, 4) unrecorded, in chunks, and return what the optimizers rank."""
    x = np.atleast_2d(np.asarray(x, dtype=float))
    parts = [_outcomes_of(fly_bump(problem, x[k:k + FLIGHT_CHUNK]))
             for k in range(0, x.shape[0], FLIGHT_CHUNK)]
    return BumpOutcomes(*(np.concatenate([p[i] for p in parts]) for i in range(5)))


def off_path_m(problem: BumpProblem, flight: FlightResult) -> np.ndarray:
    """(B,) the largest distance of a UAV at t_H from its original path and schedule
    (p + v·t_H), from a recorded flight."""
    if flight.positions is None:
        raise ValueError("flight: the distance off the path needs a recorded flight")
    t_h = inner_times_s(problem.config)[-1]
    target = problem.positions_m + problem.velocities_mps * t_h
    return np.linalg.norm(flight.positions[:, :, -1] - target[None], axis=-1).max(axis=1)


def energy_increase_pct(problem: BumpProblem, energy_J: np.ndarray) -> np.ndarray:
    """Energy change against both UAVs flying the original paths (eq. 25, SPEC.md §2)."""
    base = problem.baseline_energy_J
    return 100.0 * (np.asarray(energy_J, dtype=float) - base) / base


def bump_result(problem: BumpProblem, solver: str, x: np.ndarray, status: str,
                iterations: int, flights: int, wall_s: float,
                details: dict | None = None) -> ManeuverResult:
    """The :class:`~trace_ocp.result.ManeuverResult` of parameter row x (4,): flown once,
    recorded, so that the report (energy, the distance off the path, the trajectory) reads
    this flight and nothing flies it again. The simulator is deterministic, so this is the
    flight the optimizer ranked. ``flights`` counts the optimizer's own flights."""
    flight = fly_bump(problem, np.atleast_2d(x), record=True)
    energy, sep, speed, uav_speed, _ = _outcomes_of(flight)
    return ManeuverResult(
        BUMP, solver, problem.t_start_s, float("nan"), float(energy[0]), float(sep[0]),
        float(speed[0]), status, converged(status), iterations, flights, wall_s,
        details=details or {}, params=BumpParams.from_array(x),
        uav_energy_J=np.asarray(flight.energy_J[0], dtype=float), uav_max_speed_mps=uav_speed[0],
        pair_separation_m=np.asarray(sep[:1]), baseline_energy_J=problem.baseline_energy_J,
        flight=flight)
