"""One pass down the pipeline: maneuver waypoints → minimum-snap reference → reference simulator.

This is the evaluation that every optimizer and every reported number goes through (Fig. 7 of
the paper): waypoints (eq. 20) → minimum snap (eqs. 22–23) sampled at the position-loop ticks →
cascaded PID and 6-DoF quadrotor (§3.4.4) → rotor energy (eqs. 24–25), separation, speed.
A batch of candidate maneuvers of one encounter is flown in one compiled call.
"""

from __future__ import annotations

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.labels import outcome_arrays
from trace_ocp.maneuvers.reference import (
    SPACE_DIM,
    Reference,
    inner_times_s,
    outer_times_s,
    straight_reference,
)
from trace_ocp.maneuvers.reference import lift_3d as _lift
from trace_ocp.maneuvers.waypoints import ManeuverPlan, Strategy, plan
from trace_ocp.minsnap import MinSnapBatch, minimum_snap_batch
from trace_ocp.sim.quadrotor import FlightResult, simulate


def plan_trajectories(plan: ManeuverPlan) -> MinSnapBatch:
    """Minimum-snap trajectories of every UAV of every candidate, flattened to B·U rows."""
    n_batch, n_uav = plan.times_s.shape[:2]
    dim = plan.waypoints_m.shape[-1]
    v_start = np.broadcast_to(plan.v_start_mps, (n_batch, n_uav, dim)).reshape(-1, dim)
    v_end = np.broadcast_to(plan.v_end_mps, (n_batch, n_uav, dim)).reshape(-1, dim)
    return minimum_snap_batch(plan.times_s.reshape(-1, 5),
                              plan.waypoints_m.reshape(-1, 5, dim), v_start, v_end)


def maneuver_reference(plan: ManeuverPlan, config: TraceConfig = DEFAULT_CONFIG,
                       times_s: np.ndarray | None = None) -> Reference:
    """The minimum-snap reference of a plan sampled at ``times_s`` (default: outer ticks)."""
    t = outer_times_s(config) if times_s is None else times_s
    n_batch, n_uav = plan.times_s.shape[:2]
    pos, vel, acc = plan_trajectories(plan).evaluate(t, (0, 1, 2))
    shape = (n_batch, n_uav, t.size, -1)
    return Reference(*(_lift(x.reshape(shape)) for x in (pos, vel, acc)))


def fly_reference(ref: Reference, config: TraceConfig = DEFAULT_CONFIG, *,
                  record: bool = True) -> FlightResult:
    """Fly references (B, U, K+1, 3) in the reference simulator."""
    return simulate(ref.pos_m, ref.vel_mps, ref.acc_mps2, config, record=record)


def fly_plan(plan: ManeuverPlan, config: TraceConfig = DEFAULT_CONFIG, *,
             record: bool = True) -> FlightResult:
    """Fly every candidate of a plan (one compiled batch)."""
    return fly_reference(maneuver_reference(plan, config), config, record=record)


def fly_outcomes(strategy: Strategy | str, positions_m: np.ndarray, velocities_mps: np.ndarray,
                 t_col_s: float, t2_s: object, attribute: object,
                 config: TraceConfig = DEFAULT_CONFIG
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(total energy, minimum separation, peak speed) of each (t2, attribute) candidate of one
    encounter, flown as one unrecorded batch: what every optimizer ranks (labels.py)."""
    return outcome_arrays(fly_plan(plan(strategy, positions_m, velocities_mps, t_col_s, t2_s,
                                        attribute, config), config, record=False))


def fly_straight(positions_m: np.ndarray, velocities_mps: np.ndarray,
                 config: TraceConfig = DEFAULT_CONFIG, *, record: bool = True) -> FlightResult:
    """Fly the no-maneuver baseline: both UAVs on their original paths."""
    return fly_reference(straight_reference(positions_m, velocities_mps, config), config,
                         record=record)


def tracking_error_m(flight: FlightResult, reference_pos_m: np.ndarray) -> np.ndarray:
    """How far each vehicle strayed from its reference: the largest distance (m) between its
    flown and its reference position over the recorded grid, (B, U); +inf for a UAV that lost
    control. ``reference_pos_m`` is (B, U, T, 3) or (U, T, 3) on the flight's time grid
    (``maneuver_reference(plan, config, inner_times_s(config)).pos_m``); the flight must have
    been recorded. The tilt limit acts on the attitude set-point only, so a reference asking
    for more than the vehicle can give is flown far from it (docs/simulator.md, "Known limit").
    """
    if flight.positions is None:
        raise ValueError("flight: the tracking error needs a recorded flight (record=True)")
    ref = np.asarray(reference_pos_m, dtype=float)
    if ref.ndim == 3:
        ref = ref[None]
    if ref.shape[-1] != SPACE_DIM or ref.shape[-2] != flight.positions.shape[-2]:
        raise ValueError(f"reference_pos_m: shape {ref.shape} does not match the flight's "
                         f"{flight.positions.shape}")
    error = np.sqrt(np.sum((flight.positions - ref) ** 2, axis=-1)).max(axis=-1)
    return np.where(flight.lost_control, np.inf, error)


def followed_reference(tracking_error: np.ndarray,
                       config: TraceConfig = DEFAULT_CONFIG) -> np.ndarray:
    """True where a vehicle stayed within ``config.tracking_tol_m`` of its reference."""
    return np.asarray(tracking_error) <= config.tracking_tol_m


def energy_increase_pct(energy_J: np.ndarray, baseline_energy_J: float) -> np.ndarray:
    """Energy change against both UAVs flying the original paths (SPEC.md §2, Figs. 11–12)."""
    return 100.0 * (np.asarray(energy_J) - baseline_energy_J) / baseline_energy_J


def maneuver_off_path_m(strategy: Strategy | str, p: np.ndarray, v: np.ndarray, t_col_s: float,
                        t2_s: float, attribute: float, config: TraceConfig
                        ) -> tuple[float, float]:
    """(the largest distance of a UAV at t5 from where its straight flight would be then —
    path and schedule — for the maneuver (t2, attribute) flown in the reference simulator;
    the largest distance of the *planned* path from the straight one after t4, where the
    maneuver is back on its path at the knot but free in between)."""
    maneuver = plan(strategy, p, v, t_col_s, t2_s, attribute, config)
    flight = fly_plan(maneuver, config)
    t = inner_times_s(config)
    straight = straight_reference(p, v, config, t).pos_m[0]
    at_t5 = float(np.linalg.norm(flight.positions[0][:, -1] - straight[:, -1], axis=1).max())
    planned = maneuver_reference(maneuver, config, t).pos_m[0]
    after_t4 = t[None, :] > maneuver.times_s[0, :, 3][:, None]
    gap = np.linalg.norm(planned - straight, axis=-1)
    return at_t5, float(np.where(after_t4, gap, 0.0).max())
