"""The time grids and the straight reference every maneuver is sampled on (pure numpy).

The reference simulator (:mod:`trace_ocp.sim`) samples a reference at the position-loop ticks
and reports on the attitude-loop ticks (SPEC.md §3); the maneuvers (:mod:`trace_ocp.maneuvers`)
build their references on the same grids, so both read them from here and the maneuvers need
no simulator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.maneuvers.waypoints import check_state

SPACE_DIM = 3  # the simulator flies in 3-D; 2-D encounters fly at constant altitude z = 0


def lift_3d(arr: np.ndarray) -> np.ndarray:
    """Embed 2-D vectors in 3-D at z = 0 (last axis); 3-D ones unchanged."""
    if arr.shape[-1] == SPACE_DIM:
        return arr
    pad = [(0, 0)] * (arr.ndim - 1) + [(0, SPACE_DIM - arr.shape[-1])]
    return np.pad(arr, pad)


def outer_times_s(config: TraceConfig = DEFAULT_CONFIG) -> np.ndarray:
    """Position-loop ticks 0, Δt_outer, …, t_H at which the reference is sampled."""
    return np.arange(config.n_outer_steps + 1) * config.outer_dt_s


def inner_times_s(config: TraceConfig = DEFAULT_CONFIG) -> np.ndarray:
    """Attitude-loop ticks 0, Δt_inner, …, t_H: the simulator's output grid."""
    return np.arange(config.n_inner_steps + 1) * config.inner_dt_s


@dataclass(frozen=True)
class Reference:
    """Reference position, velocity and acceleration (B, U, K+1, 3) at the outer-loop ticks."""

    pos_m: np.ndarray
    vel_mps: np.ndarray
    acc_mps2: np.ndarray


def straight_reference(positions_m: np.ndarray, velocities_mps: np.ndarray,
                       config: TraceConfig = DEFAULT_CONFIG,
                       times_s: np.ndarray | None = None) -> Reference:
    """The no-maneuver reference: every UAV on its original straight path (eq. 2), B = 1."""
    p, v = check_state(positions_m, velocities_mps, config)
    return straight_paths(p, v, outer_times_s(config) if times_s is None else times_s)


def straight_paths(positions_m: np.ndarray, velocities_mps: np.ndarray,
                   times_s: np.ndarray) -> Reference:
    """:func:`straight_reference` of states (U, dim) the caller has validated, at ``times_s``."""
    t = np.asarray(times_s, dtype=float)
    p3, v3 = lift_3d(np.asarray(positions_m, float)), lift_3d(np.asarray(velocities_mps, float))
    pos = p3[:, None, :] + v3[:, None, :] * t[None, :, None]
    vel = np.broadcast_to(v3[:, None, :], pos.shape).copy()
    return Reference(pos[None], vel[None], np.zeros_like(pos)[None])
