"""The physical envelope: which UAV states trace-ocp accepts, defined once from the config.

Every entry that takes UAV states applies these checks — scenario files and the CLI
(:func:`trace_ocp.scenario.load_scenario`), the encounter API (:func:`trace_ocp.solve.pair.prepare`,
:func:`trace_ocp.encounter.detect`), the maneuver and flight API
(:func:`trace_ocp.maneuvers.waypoints.plan`, :func:`trace_ocp.sim.flight.fly_straight`) and the
decision
(:func:`trace_ocp.decide.decide.decide_batch`):

* every number finite;
* every coordinate within ±``position_max_m`` (1000 km by default), so that no product or
  square of positions overflows and a coordinate's rounding stays far below the feasibility
  tolerance;
* every speed |V| within [0, V_max] (``v_max_mps``, up to ``feasibility_tol_mps``: the DoE
  draws speeds up to V_max exactly, and rounding of V·(cos θ, sin θ) may exceed it by an ulp).
  The one explicit override is a *sensed* state of another UAV (the decision's views), which may
  exceed V_max by ``sensed_speed_margin_mps`` of estimation error
  (:attr:`~trace_ocp.config.TraceConfig.sensed_speed_limit_mps`);
* where a UAV must follow a path (maneuvers, flights, scenarios) its speed must be non-zero
  (and not so small that its square underflows).

Each refusal is a ``ValueError`` naming the field (``uavs[1].velocity``, ``v_a`` …) and the
unit; the callers prefix the file or flag.
"""

from __future__ import annotations

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig


def _label(name: str, index: int, batched: bool) -> str:
    """``name`` with its row: ``{i}`` in the name is the row index, else ``name[i]``."""
    if "{i}" in name:
        return name.format(i=index)
    return f"{name}[{index}]" if batched else name


def speeds_mps(velocities_mps: np.ndarray) -> np.ndarray:
    """|V| along the last axis without overflow for any finite components (hypot)."""
    return np.hypot.reduce(np.asarray(velocities_mps, dtype=float), axis=-1)


def check_finite(name: str, values: np.ndarray) -> None:
    """Every row of ``values`` (..., dim) finite; refuses the first bad row by name."""
    arr = np.asarray(values, dtype=float)
    rows = arr.reshape(-1, arr.shape[-1])
    bad = np.flatnonzero(~np.all(np.isfinite(rows), axis=-1))
    if bad.size:
        raise ValueError(f"{_label(name, int(bad[0]), arr.ndim > 1)}: must be finite numbers "
                         "(no NaN or inf)")


def check_positions(name: str, positions_m: np.ndarray,
                    config: TraceConfig = DEFAULT_CONFIG) -> None:
    """Finite coordinates within ±``config.position_max_m``; rows along the last axis."""
    p = np.asarray(positions_m, dtype=float)
    check_finite(name, p)
    rows = p.reshape(-1, p.shape[-1])
    worst = np.abs(rows).max(axis=-1)
    bad = np.flatnonzero(worst > config.position_max_m)
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{_label(name, i, p.ndim > 1)}: coordinates must lie within "
                         f"±{config.position_max_m:g} m (TraceConfig.position_max_m), got "
                         f"{worst[i]:.6g} m")


def check_velocities(name: str, velocities_mps: np.ndarray,
                     config: TraceConfig = DEFAULT_CONFIG, *, moving: bool = False,
                     speed_limit_mps: float | None = None) -> np.ndarray:
    """Finite velocities with speeds in [0, V_max] (``speed_limit_mps`` overrides the limit,
    default ``config.speed_limit_mps``); ``moving`` also refuses a zero speed. Returns the
    speeds."""
    v = np.asarray(velocities_mps, dtype=float)
    check_finite(name, v)
    speed = speeds_mps(v)
    flat = speed.reshape(-1)
    limit = config.speed_limit_mps if speed_limit_mps is None else float(speed_limit_mps)
    bad = np.flatnonzero(flat > limit)
    if bad.size:
        i = int(bad[0])
        what = (f"V_max = {config.v_max_mps:g} m/s (TraceConfig.v_max_mps)"
                if speed_limit_mps is None else f"the limit of {limit:g} m/s")
        raise ValueError(f"{_label(name, i, v.ndim > 1)}: speed {flat[i]:.6g} m/s exceeds "
                         f"{what}")
    if moving:
        # A speed whose square underflows (|V| < ~1e-154 m/s) is zero for every later step.
        squares = np.sum(v.reshape(-1, v.shape[-1]) ** 2, axis=-1)
        still = np.flatnonzero((flat == 0.0) | (squares == 0.0))
        if still.size:
            i = int(still[0])
            zero = "0 m/s" if flat[i] == 0.0 else f"{flat[i]:.3g} m/s, zero to machine precision"
            raise ValueError(f"{_label(name, i, v.ndim > 1)}: speed {zero}; every UAV needs a "
                             "non-zero speed to define its path")
    return speed


def check_states(positions_m: np.ndarray, velocities_mps: np.ndarray,
                 config: TraceConfig = DEFAULT_CONFIG, *,
                 names: tuple[str, str] = ("positions_m", "velocities_mps"),
                 moving: bool = True) -> None:
    """UAV states (U, dim): the envelope (module docstring), and no two UAVs at one point."""
    check_positions(names[0], positions_m, config)
    check_velocities(names[1], velocities_mps, config, moving=moving)
    check_distinct(names[0], positions_m)


def check_distinct(name: str, positions_m: np.ndarray) -> None:
    """No two rows of ``positions_m`` (U, dim) equal: two UAVs cannot occupy one point."""
    p = np.asarray(positions_m, dtype=float)
    for j in range(1, p.shape[0]):
        same = np.flatnonzero(np.all(p[:j] == p[j], axis=-1))
        if same.size:
            raise ValueError(f"{_label(name, j, True)}: coincides with "
                             f"{_label(name, int(same[0]), True)}; two UAVs cannot occupy one "
                             "point")
