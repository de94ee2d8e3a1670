"""The bump (BP) rows of a decision: the models' four parameters checked against the box of
:func:`trace_ocp.maneuvers.waypoints.bump_bounds`, and each UAV's share and offset Δ of the
designation-ordered pair (the reciprocal rule of :mod:`trace_ocp.maneuvers.bump`,
docs/maneuvers.md).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from trace_ocp.config import BumpSettings, TraceConfig
from trace_ocp.dataset import BUMP, STRATEGY_PARAMS
from trace_ocp.maneuvers.waypoints import BUMP_BOX_TOL, bump_bounds

# The bump's parameters (t_peak, t_end, lateral, split: trace_ocp.maneuvers.bump.PARAM_NAMES).
BUMP_PARAMS = STRATEGY_PARAMS[BUMP]
N_BUMP_PARAMS = len(BUMP_PARAMS)


def bump_prediction(pred: Any, n: int) -> np.ndarray:
    """The models' ``bp_params`` of a prediction of n rows, (n, 4), checked present and of
    that shape (``ValueError`` naming ``models``)."""
    raw = getattr(pred, "bp_params", None)
    if raw is None:
        raise ValueError("models: predicted the bump (BP) but gave no bp_params")
    x = np.asarray(raw, dtype=float)
    if x.shape != (n, N_BUMP_PARAMS):
        raise ValueError(f"models: bp_params must have shape {(n, N_BUMP_PARAMS)}, got "
                         f"{x.shape}")
    return x


def checked_bump_params(pred: Any, bp: np.ndarray, config: TraceConfig,
                        settings: BumpSettings) -> tuple[float, np.ndarray]:
    """(the bump's start t2, the models' ``bp_params`` of the rows ``bp`` (M, 4)), checked:
    present, finite and inside the box of :func:`trace_ocp.maneuvers.waypoints.bump_bounds`."""
    x = np.ascontiguousarray(bump_prediction(pred, bp.size)[bp])
    t2, lower, upper = bump_bounds(config, settings)
    for k, name in enumerate(BUMP_PARAMS):
        bad = ~((x[:, k] >= lower[k] - BUMP_BOX_TOL) & (x[:, k] <= upper[k] + BUMP_BOX_TOL))
        if np.any(bad):
            raise ValueError(f"models: bp_params {name} must be finite and lie in "
                             f"[{lower[k]:.6g}, {upper[k]:.6g}], got {x[bad, k][0]!r}")
    return t2, x


def bump_offsets(positions_m: np.ndarray, velocities_mps: np.ndarray, own_is_a: bool,
                 x: np.ndarray, settings: BumpSettings) -> tuple[float, np.ndarray, np.ndarray]:
    """(own share, own Δ (3,), other's Δ (3,)) of parameters x (4,) on one designation-ordered
    pair (2, dim): :func:`trace_ocp.maneuvers.bump.offset_directions` and the share rule on the
    pair lifted to 3-D, Δ_u = :func:`trace_ocp.maneuvers.bump.offset_vectors_m` (the arithmetic of
    :func:`trace_ocp.maneuvers.bump.offsets_m`, so equal to the campaign's bit for bit)."""
    # Lazily: maneuvers/bump.py still imports the simulator (for its flights), which the
    # decision must not load (tests/test_decide.py).
    from trace_ocp.maneuvers.bump import lift_planar, offset_directions, offset_vectors_m, uav_share

    a, dirs = offset_directions(lift_planar(positions_m), lift_planar(velocities_mps),
                                settings.direction)
    shares = uav_share(x[3], np.arange(2) == a)
    delta = offset_vectors_m(shares, x[2], dirs)
    mine = 0 if own_is_a else 1
    return float(shares[mine]), delta[mine], delta[1 - mine]


def bump_plans(pred: Any, bp: np.ndarray, positions_m: np.ndarray, velocities_mps: np.ndarray,
               own_is_a: np.ndarray, config: TraceConfig, settings: BumpSettings
               ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The bump rows ``bp`` (mask over the M predicted rows) of one batch: (the start t2 (s),
    parameters (K, 4), own shares (K,), own Δ (K, 3), the other's Δ (K, 3)) for the K rows'
    designation-ordered pairs ``positions_m``, ``velocities_mps`` (K, 2, dim) and roles
    ``own_is_a`` (K,). Rows that the prediction's ``bp_dc_side`` flags push along DC's side
    (BumpSettings.direction "dc"), the others along ``settings``' direction."""
    t_start, x = checked_bump_params(pred, bp, config, settings)
    share = np.empty(x.shape[0])
    own, other = np.empty((x.shape[0], 3)), np.empty((x.shape[0], 3))
    dc_side = getattr(pred, "bp_dc_side", None)
    dc_side = (np.zeros(x.shape[0], dtype=bool) if dc_side is None
               else np.asarray(dc_side, dtype=bool)[bp])
    along_dc = dataclasses.replace(settings, direction="dc") if dc_side.any() else settings
    for k, xk in enumerate(x):
        share[k], own[k], other[k] = bump_offsets(positions_m[k], velocities_mps[k],
                                                  bool(own_is_a[k]), xk,
                                                  along_dc if dc_side[k] else settings)
    return t_start, x, share, own, other
