"""ORCA (optimal reciprocal collision avoidance) as a baseline, flown by the same quadrotor.

ORCA (van den Berg et al., "Reciprocal n-body collision avoidance", 2011) is the standard
reactive, reciprocal method TRACE competes with (paper §1). It runs here through RVO2, the
reference C++ library, via its PyPI binding ``pyrvo`` (the optional extra ``orca``:
``pip install -e '.[orca]'``). Every UAV is an RVO2 agent in the horizontal plane; each step,
every agent gets

* a **return-to-path preference**: the preferred velocity points back to where its original
  straight path and schedule (eq. 2) would have it,

      v_pref(t) = clip_{V_max}( v_0 + k_return · (p_0 + v_0 t − p(t)) ),

  a proportional law with gain ``k_return`` (``OrcaSettings.return_gain_per_s``) that is
  exactly v_0 when the UAV is on schedule (ORCA's usual "go to goal" preference would never
  bring it back onto its line);
* the ORCA half-planes of its neighbours with time horizon ``OrcaSettings.time_horizon_s`` and
  radius r = (d_safe + margin) / 2, so that two agents keep 2r = d_safe + margin apart in the
  plan; the margin (``OrcaSettings.safety_margin_m``) covers the smoothing and the tracking lag
  of the flown path, so the *flown* separation keeps d_safe = 3.0 m;
* the speed limit V_max (``TraceConfig.v_max_mps``).

RVO2 is stepped at the position-loop rate (``TraceConfig.outer_dt_s``, 20 Hz): each step picks
the new velocity (the linear program of ORCA) and moves every agent by it. ORCA's velocity
sequence is piecewise constant, so its path has a kink at every step; the vehicle cannot follow
a kink. The path is therefore smoothed by the project's minimum snap (eqs. 22–23,
:mod:`trace_ocp.minsnap`) through waypoints sampled from it every
``OrcaSettings.waypoint_interval_s`` (and at the horizon: a shorter last segment where the
horizon is not a whole number of intervals), starting with the original velocity and ending
with ORCA's last one, and that reference is flown by the same cascaded PID and 6-DoF model as
TRACE's maneuvers (:func:`trace_ocp.sim.flight.fly_reference`), with the rotor energy of
eqs. 24–25, against the straight flights (:func:`trace_ocp.sim.flight.energy_increase_pct`)
and the feasibility rule of :mod:`trace_ocp.labels`.

Deadlock. In an exactly symmetric encounter (head-on on one line, or a crossing at equal
speeds where each sees the other straight along the relative velocity) the relative velocity is
parallel to the relative position. While the meeting is further away than τ (w = v_rel − p/τ
points back, w·p < 0), ORCA's half-plane has no sideways component (the cut-off circle), both
agents only brake, the symmetry is never broken, and a head-on pair stops nose to nose. When τ
reaches the time to the meeting (w·p ≥ 0), ORCA projects on a leg of the velocity obstacle, and
RVO2's tie-break (det(p, w) = 0 → the right leg) sends both to their own right: no
deadlock. Both are measured in docs/orca.md. A UAV is flagged *stalled* when its planned speed
stays below ``stall_speed_fraction`` of its original speed for at least ``stall_duration_s``
(:attr:`OrcaFlight.stalled`); :func:`symmetric_encounters` builds the two exact cases.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.envelope import check_states
from trace_ocp.labels import feasible
from trace_ocp.minsnap import minimum_snap_batch

if TYPE_CHECKING:
    from trace_ocp.sim.flight import Reference

PLANE_DIM = 2  # ORCA (RVO2) plans in the horizontal plane
SPACE_DIM = 3  # the simulator flies in 3-D (trace_ocp.sim.flight.SPACE_DIM), at z = 0 here
MISSING_EXTRA = ("ORCA needs the optional dependency pyrvo (the RVO2 library): "
                 "pip install -e '.[orca]'")


def _rvo() -> Any:
    """The pyrvo module, or an ``ImportError`` naming the extra."""
    try:
        import pyrvo
    except ImportError as exc:
        raise ImportError(MISSING_EXTRA) from exc
    return pyrvo


def available() -> bool:
    """True when pyrvo is installed."""
    try:
        _rvo()
    except ImportError:
        return False
    return True


# Settings that may be 0: no margin (ORCA at exactly d_safe), no return (a sidestep that stays).
_MAY_BE_ZERO = ("safety_margin_m", "return_gain_per_s")


@dataclass(frozen=True)
class OrcaSettings:
    """Every choice of the ORCA baseline (module docstring); the physical limits (V_max, d_safe,
    rates, horizon) come from :class:`~trace_ocp.config.TraceConfig`."""

    # Added to d_safe for the ORCA radius r = (d_safe + margin)/2. ORCA keeps 2r in its plan;
    # the minimum-snap smoothing through 2 s waypoints cuts ORCA's corners and the PID lags the
    # reference, which together cost up to ~0.8 m of separation (measured on the test
    # encounters, docs/orca.md); 1.0 m keeps the flown separation >= d_safe.
    safety_margin_m: float = 1.0
    # ORCA's τ: velocities are collision-free for this long. Equal to the DoE's time to
    # collision t_col (5 s): ORCA then reacts from t = 0 on every DoE encounter, as early as
    # TRACE can plan; 3 s and 8 s cost about as much energy, but 3 s deadlocks the exact
    # head-on (docs/orca.md).
    time_horizon_s: float = 5.0
    # RVO2 considers agents within this distance: larger than any DoE encounter's initial
    # separation (t_col · 2 V_max = 150 m), so every UAV always sees every other.
    neighbor_distance_m: float = 200.0
    # Gain k of the return-to-path preference (module docstring), 1/s: a time constant of
    # 3.3 s, slow against the 12 s horizon (a gentle return that the smoothing can follow) and
    # fast enough to be back within ~0.2 m of the path by the horizon. 0.5 1/s returns closer
    # (5 cm) but at about the same energy loses d_safe on ~2 % of encounters; 0 is a sidestep
    # that never returns.
    return_gain_per_s: float = 0.3
    # Minimum-snap waypoints every 2 s of ORCA's path (6 segments over the 12 s horizon): the
    # smoothing is where ORCA's energy goes. At 1 s the reference follows every 20 Hz velocity
    # step of ORCA and costs ~3x the energy (median +0.12 %); at 2 s the corners are cut (hence
    # the margin above).
    waypoint_interval_s: float = 2.0
    # A UAV is stalled (deadlock) when its planned speed stays below 10 % of its original speed
    # for 1 s or longer: far below any sidestep's slowdown, and long enough to ignore a single
    # braking step.
    stall_speed_fraction: float = 0.1
    stall_duration_s: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{f.name}: must be a number, got {value!r}")
            may_be_zero = f.name in _MAY_BE_ZERO
            if not (math.isfinite(value) and (value >= 0 if may_be_zero else value > 0)):
                bound = ">= 0" if may_be_zero else "> 0"
                raise ValueError(f"{f.name}: must be finite and {bound}, got {value!r}")
        if self.stall_speed_fraction >= 1.0:
            raise ValueError(f"stall_speed_fraction: must be < 1, got "
                             f"{self.stall_speed_fraction!r}")

    def check(self, config: TraceConfig) -> None:
        """Settings that must fit the config's time grid."""
        for name in ("waypoint_interval_s", "stall_duration_s"):
            ticks = getattr(self, name) / config.outer_dt_s
            if abs(ticks - round(ticks)) > 1e-9 or round(ticks) < 1:
                raise ValueError(f"{name}: must be a positive multiple of outer_dt_s "
                                 f"({config.outer_dt_s} s), got {getattr(self, name)!r}")
        if self.waypoint_interval_s > config.horizon_s:
            raise ValueError(f"waypoint_interval_s: must be at most horizon_s "
                             f"({config.horizon_s} s), got {self.waypoint_interval_s!r}")

    def radius_m(self, config: TraceConfig = DEFAULT_CONFIG) -> float:
        """ORCA's agent radius: half of d_safe plus the margin."""
        return 0.5 * (config.d_safe_m + self.safety_margin_m)


DEFAULT_SETTINGS = OrcaSettings()


@dataclass(frozen=True, eq=False)
class OrcaPlan:
    """ORCA's plan of one encounter at the outer ticks: positions and velocities (U, K+1, 2),
    the preferred velocities it was given (U, K+1, 2), and a stall flag per UAV (U,)."""

    positions_m: np.ndarray
    velocities_mps: np.ndarray
    preferred_mps: np.ndarray
    stalled: np.ndarray


def _check_states(positions_m: Any, velocities_mps: Any, batched: bool
                  ) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(positions_m, dtype=float)
    v = np.asarray(velocities_mps, dtype=float)
    ndim = 3 if batched else 2
    shape = "(B, U, 2)" if batched else "(U, 2)"
    for name, x in (("positions_m", p), ("velocities_mps", v)):
        if x.ndim != ndim or x.shape[-1] != PLANE_DIM or x.shape[-2] < 2:
            raise ValueError(f"{name}: expected {shape} horizontal states of at least 2 UAVs, "
                             f"got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"{name}: contains non-finite values")
    if p.shape != v.shape:
        raise ValueError(f"velocities_mps: shape {v.shape} does not match positions_m {p.shape}")
    return p, v


def _clip_speed(v: np.ndarray, v_max: float) -> np.ndarray:
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(speed > v_max, v * (v_max / np.maximum(speed, v_max)), v)


def preferred_velocity(positions_m: np.ndarray, t_s: float, start_m: np.ndarray,
                       velocity0_mps: np.ndarray, settings: OrcaSettings,
                       config: TraceConfig) -> np.ndarray:
    """The return-to-path preference (module docstring) of U UAVs at time ``t_s``: (U, 2)."""
    scheduled = start_m + velocity0_mps * t_s
    return _clip_speed(velocity0_mps + settings.return_gain_per_s * (scheduled - positions_m),
                       config.v_max_mps)


def _stalled(velocities_mps: np.ndarray, velocity0_mps: np.ndarray, settings: OrcaSettings,
             config: TraceConfig) -> np.ndarray:
    """(U,) True where a UAV's speed stays below the stall fraction for the stall duration."""
    slow = (np.linalg.norm(velocities_mps, axis=-1)
            < settings.stall_speed_fraction * np.linalg.norm(velocity0_mps, axis=-1)[:, None])
    need = round(settings.stall_duration_s / config.outer_dt_s)
    out = np.zeros(slow.shape[0], dtype=bool)
    for u, row in enumerate(slow):
        run = 0
        for s in row:
            run = run + 1 if s else 0
            if run >= need:
                out[u] = True
                break
    return out


def orca_plan(positions_m: Any, velocities_mps: Any, config: TraceConfig = DEFAULT_CONFIG,
              settings: OrcaSettings = DEFAULT_SETTINGS) -> OrcaPlan:
    """Run RVO2's ORCA for one encounter of U ≥ 2 UAVs, (U, 2) states, over the horizon.

    RVO2 computes in single precision; the plan is returned in double."""
    p0, v0 = _check_states(positions_m, velocities_mps, batched=False)
    check_states(p0, v0, config)  # the physical envelope every entry applies (envelope.py)
    settings.check(config)
    rvo = _rvo()
    n_uav = p0.shape[0]
    sim = rvo.RVOSimulator()
    sim.set_time_step(config.outer_dt_s)
    radius = settings.radius_m(config)
    for u in range(n_uav):
        sim.add_agent(tuple(p0[u]), settings.neighbor_distance_m, n_uav - 1,
                      settings.time_horizon_s, settings.time_horizon_s, radius,
                      config.v_max_mps, tuple(v0[u]))
    n = config.n_outer_steps
    pos = np.empty((n_uav, n + 1, PLANE_DIM))
    vel = np.empty_like(pos)
    pref = np.empty_like(pos)
    pos[:, 0], vel[:, 0] = p0, v0
    for k in range(n):
        pref[:, k] = preferred_velocity(pos[:, k], k * config.outer_dt_s, p0, v0, settings,
                                        config)
        for u in range(n_uav):
            sim.set_agent_pref_velocity(u, tuple(pref[u, k]))
        sim.do_step()
        for u in range(n_uav):
            pos[u, k + 1] = sim.get_agent_position(u).to_tuple()
            vel[u, k + 1] = sim.get_agent_velocity(u).to_tuple()
    pref[:, n] = preferred_velocity(pos[:, n], n * config.outer_dt_s, p0, v0, settings, config)
    return OrcaPlan(pos, vel, pref, _stalled(vel[:, 1:], v0, settings, config))


def smoothed_reference(plans: list[OrcaPlan], config: TraceConfig = DEFAULT_CONFIG,
                       settings: OrcaSettings = DEFAULT_SETTINGS) -> Reference:
    """Minimum snap (eqs. 22–23) through ORCA's positions every ``waypoint_interval_s``, from
    the original velocity to ORCA's last one, sampled at the outer ticks: (B, U, K+1, 3)."""
    # The simulator only where ORCA is flown: planning needs minimum snap alone.
    from trace_ocp.sim.flight import Reference, outer_times_s

    settings.check(config)
    step = round(settings.waypoint_interval_s / config.outer_dt_s)
    n_uav = plans[0].positions_m.shape[0]
    if any(p.positions_m.shape[0] != n_uav for p in plans):
        raise ValueError("plans: every encounter must have the same number of UAVs")
    t = outer_times_s(config)
    # Every step from t = 0, and the horizon itself: a horizon that is not a whole number of
    # intervals (a first sight's, TraceConfig.for_t_col: 13, 15, 17 s) ends on a shorter segment.
    ticks = np.arange(0, t.size, step)
    if ticks[-1] != t.size - 1:
        ticks = np.append(ticks, t.size - 1)
    knots = t[ticks]
    way = np.stack([p.positions_m[:, ticks] for p in plans]).reshape(-1, knots.size, PLANE_DIM)
    v_start = np.stack([p.velocities_mps[:, 0] for p in plans]).reshape(-1, PLANE_DIM)
    v_end = np.stack([p.velocities_mps[:, -1] for p in plans]).reshape(-1, PLANE_DIM)
    traj = minimum_snap_batch(np.broadcast_to(knots, (way.shape[0], knots.size)), way,
                              v_start, v_end)
    pos, vel, acc = traj.evaluate(t, (0, 1, 2))
    pad = ((0, 0), (0, 0), (0, SPACE_DIM - PLANE_DIM))
    shape = (len(plans), n_uav, t.size, SPACE_DIM)
    return Reference(*(np.pad(x, pad).reshape(shape) for x in (pos, vel, acc)))


@dataclass(frozen=True, eq=False)
class OrcaFlight:
    """ORCA flown through the reference simulator on B encounters; (B,) arrays unless noted.

    ``off_path_m``: the largest, over the UAVs, distance at the horizon from the flown position
    to the UAV's original straight line; ``off_schedule_m``: to the point of that line where
    the original schedule has it (p_0 + v_0 t_H). ``stalled`` (B, U): the deadlock flag."""

    plans: list[OrcaPlan]
    energy_J: np.ndarray
    baseline_energy_J: np.ndarray
    energy_increase_pct: np.ndarray
    min_separation_m: np.ndarray
    planned_min_separation_m: np.ndarray
    max_speed_mps: np.ndarray
    lost_control: np.ndarray
    feasible: np.ndarray
    off_path_m: np.ndarray
    off_schedule_m: np.ndarray
    stalled: np.ndarray

    @property
    def success(self) -> np.ndarray:
        """Flown separation ≥ d_col and every UAV in control (SPEC.md §2 "Success")."""
        return (self.min_separation_m >= DEFAULT_CONFIG.d_col_m) & ~self.lost_control

    @property
    def deadlocked(self) -> np.ndarray:
        """(B,) some UAV of the encounter stalled."""
        return self.stalled.any(axis=1)


def _planned_separation(plan: OrcaPlan) -> float:
    p = plan.positions_m
    d = np.linalg.norm(p[:, None] - p[None, :], axis=-1)
    d[np.arange(p.shape[0]), np.arange(p.shape[0])] = np.inf
    return float(d.min())


def off_path_m(final_m: np.ndarray, start_m: np.ndarray, velocity0_mps: np.ndarray,
               horizon_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(distance to the original line, distance to the scheduled point) at the horizon, per
    UAV, for final positions (..., U, 2) and original states (..., U, 2)."""
    scheduled = start_m + velocity0_mps * horizon_s
    err = final_m - scheduled
    heading = velocity0_mps / np.linalg.norm(velocity0_mps, axis=-1, keepdims=True)
    along = np.sum(err * heading, axis=-1, keepdims=True)
    return (np.linalg.norm(err - along * heading, axis=-1), np.linalg.norm(err, axis=-1))


def fly_orca(positions_m: Any, velocities_mps: Any, config: TraceConfig = DEFAULT_CONFIG,
             settings: OrcaSettings = DEFAULT_SETTINGS) -> OrcaFlight:
    """Plan with ORCA, smooth, and fly B encounters of U UAVs, (B, U, 2) states, in one
    compiled batch; the straight flights of the same states are the energy baseline."""
    from trace_ocp.sim.flight import (
        Reference,
        energy_increase_pct,
        fly_reference,
        straight_reference,
    )

    p, v = _check_states(positions_m, velocities_mps, batched=True)
    plans = [orca_plan(p[b], v[b], config, settings) for b in range(p.shape[0])]
    flight = fly_reference(smoothed_reference(plans, config, settings), config)
    n_b, n_u, _ = p.shape
    straight = straight_reference(p.reshape(-1, PLANE_DIM), v.reshape(-1, PLANE_DIM), config)
    base = fly_reference(Reference(*(x.reshape(n_b, n_u, *x.shape[2:]) for x in (
        straight.pos_m, straight.vel_mps, straight.acc_mps2))), config, record=False)
    energy = flight.energy_J.sum(axis=1)
    base_energy = base.energy_J.sum(axis=1)
    speed = flight.max_speed_mps.max(axis=1)
    sep = flight.min_separation_m.copy()
    with np.errstate(invalid="ignore"):
        increase = energy_increase_pct(energy, base_energy)
    lost = flight.lost_control.any(axis=1)
    final = flight.positions[:, :, -1, :PLANE_DIM]
    line, sched = off_path_m(final, p, v, config.horizon_s)
    return OrcaFlight(
        plans=plans, energy_J=energy, baseline_energy_J=base_energy,
        energy_increase_pct=increase, min_separation_m=sep,
        planned_min_separation_m=np.array([_planned_separation(pl) for pl in plans]),
        max_speed_mps=speed, lost_control=lost,
        feasible=feasible(np.where(lost, np.inf, energy), sep, speed, config),
        off_path_m=line.max(axis=1), off_schedule_m=sched.max(axis=1),
        stalled=np.stack([pl.stalled for pl in plans]))


def symmetric_encounters(config: TraceConfig = DEFAULT_CONFIG) -> dict[str, tuple[np.ndarray,
                                                                                   np.ndarray]]:
    """The exactly symmetric cases where ORCA deadlocks, each meeting at the origin at the
    DoE's t_col: head-on on one line at 4 m/s each, and a 90° crossing at 5 m/s each (the
    speeds of the built-in scenarios "head-on" and "crossing"). Name → ((2, 2), (2, 2))."""
    cases = {"exact head-on": np.array([[4.0, 0.0], [-4.0, 0.0]]),
             "exact 90° crossing": np.array([[5.0, 0.0], [0.0, 5.0]])}
    return {name: (-v * config.t_col_doe_s + 0.0, v) for name, v in cases.items()}
