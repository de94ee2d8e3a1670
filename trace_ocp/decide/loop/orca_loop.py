"""ORCA as each UAV's onboard loop, flown under the same sensing as TRACE's loop.

ORCA (van den Berg, Guy, Lin and Manocha, "Reciprocal n-body collision avoidance", 2011)
through RVO2 (``pyrvo``, the optional extra ``orca``), with the baseline's choices of
:mod:`trace_ocp.decide.orca` (return-to-path preference, radius (d_safe + margin)/2, time
horizon τ, V_max), but decided *onboard*: where :func:`~trace_ocp.decide.orca.fly_orca` plans
open loop from exact positions and then flies the smoothed plan, here every UAV decides at
every sensor sample from what it sees, exactly as TRACE's loop (:mod:`.fly`) does, so that
``evaluate --baselines orca`` can put both in one table with the same seeds and noise.

Encounters of U ≥ 2 UAVs (every encounter of a batch the same U). At every sensor sample
t_j = j / rate, for every UAV, in lockstep over the batch:

1. **sense** its U − 1 neighbours' *flown* states (the simulator's) through
   :class:`~.sensing.Sensing` with the very draws of :func:`~.fly.fly_in_flight`
   (:class:`~.fly.NeighbourEstimate`, the one sensing of both loops: ``noise_rng(seed, b)``,
   one ``standard_normal((U (U − 1), 2, 3))`` per sample per encounter, observer-major,
   neighbours in UAV order) and update the window estimate of every (observer, neighbour) row;
2. **ORCA** in the UAV's own view: a U-agent RVO2 simulator holding the UAV's own flown state
   (exact: it knows itself; its velocity through the same window, "Timing" below) and its
   neighbours' estimates. The UAV's preferred velocity is the return-to-path preference toward
   its original straight path and schedule (:func:`~trace_ocp.decide.orca.preferred_velocity`);
   each neighbour's is its estimated velocity (all the UAV knows of its intent). One RVO2 step
   gives the UAV's ORCA velocity (the linear program over its neighbours' half-planes, ORCA's
   reciprocal half of each pair's avoidance); the neighbours' new velocities in that view are
   discarded, every neighbour decides in its own view;
3. **reference**: the reference velocity follows the ORCA command with a first-order lag of
   time constant :data:`REFERENCE_LAG_S`, the reference position integrates it and the
   acceleration is the lag's derivative, in closed form at the position-loop ticks up to the
   next sample; the simulator flies them
   (:class:`~trace_ocp.sim.quadrotor.stepper.Stepper`).

ORCA is planar (x, y), as in :mod:`trace_ocp.decide.orca`; z is the scenario's straight path
(0 for 2-D states). Flight horizon (of the encounter's last conflicting pair), energy (eq. 25
against the straight flights over the same horizon; for U > 2 the mean per-UAV increase) and
separation (the worst pair's) are :mod:`.fly`'s (:func:`~.fly.flight_horizon_s`, ``_result``).
For two UAVs the flights are those of the two-UAV loop this generalizes, bit for bit.

Timing. ORCA's reciprocity (each agent takes half of the change u that the pair's relative
velocity needs, relative to its *current* velocity) holds only when both views hold the pair's
velocities of the same instant. Under noise the neighbour's velocity is the window's mean over
W samples: (W − 1)/2 samples old for a neighbour that accelerates. A UAV that set its own
current velocity beside it would disagree with the neighbour's view by that lag times the
acceleration, and ORCA has no restoring force on the pair's common motion: measured with the
own exact velocity, pairs drifted sideways together for seconds before the pass, and 3 of 192
flights (64 DoE test encounters × seeds 0–2) flew below d_col under (0.1 m, 0.1 m/s) noise,
3 under (0.01 m, 0.01 m/s); with the rule below none came closer than 3.9 m. The
UAV's own velocity therefore goes through the same window estimate, without noise (it knows
itself); its position stays the flown one (a window lags it by centimetres only). Exact views
use W = 1: the own flown state itself.

The deadlock of the exactly symmetric encounters is ORCA's (docstring of
:mod:`trace_ocp.decide.orca`): with τ ≥ the time to the meeting RVO2's tie-break sends both
UAVs to their own right. With exact views the two views are mirror images and break the tie
alike; under noise the views differ and the noise breaks the symmetry. U > 2 UAVs converging
exactly on one point at evenly spaced headings did not break the tie alike (rotated copies
only up to rounding): the UAVs turned about the point in both senses and weaved, measured at
5 m/s with exact views 3.0 m at +5.8 % (U = 4) and 3.6 m at +2.6 % (U = 6) with bursts to
10 m/s; 0.3 m offsets from the point gave every UAV the same sense of turn about it (a
roundabout), 4.0 m at +0.16 % and +0.42 %.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from trace_ocp.config import (
    DEFAULT_CONFIG,
    DEFAULT_INFLIGHT_SETTINGS,
    InFlightSettings,
    TraceConfig,
)
from trace_ocp.decide.decide import NO_MANEUVER
from trace_ocp.decide.loop.fly import (
    FlightGrid,
    InFlightResult,
    NeighbourEstimate,
    _checked,
    _result,
)
from trace_ocp.decide.loop.guard import lagged_reference
from trace_ocp.decide.loop.sensing import Sensing, WindowEstimate
from trace_ocp.decide.orca import (
    DEFAULT_SETTINGS,
    MISSING_EXTRA,
    PLANE_DIM,
    OrcaSettings,
    _clip_speed,
    preferred_velocity,
)

__all__ = ["ORCA_STRATEGY", "REFERENCE_LAG_S", "OrcaView", "fly_orca_in_flight",
           "lagged_reference"]

# The strategy name reported for every UAV flown by this loop (InFlightResult.strategies).
ORCA_STRATEGY = "ORCA"
# Time constant (s) of the first-order lag from ORCA's command to the reference velocity.
# ORCA's command steps at a sample (its sidestep on the DoE test encounters: at most ~1.1 m/s,
# median 0.8 m/s); a step in the reference velocity would be a step in the cascaded PID's
# velocity error (kd = 8 1/s: 8 m/s² per m/s, a tilt spike). Through the lag the velocity is
# continuous and the acceleration at most Δv/τ (2.2 m/s², 13° of tilt, for the largest step).
# The lag delays ORCA's avoidance by about τ, a fifth of ORCA's time horizon (5 s) at 1 s. A
# longer lag is cheaper (a velocity change through it costs rotor energy ∝ Δv²/τ): on the first
# 64 DoE training encounters, exact views, median +0.117 % at 0.5 s and +0.068 % at 1.0 s (both
# ≥ 3.9 m), +0.068 % at 1.5 s (3.8 m, slower return); 1.0 s, the cheapest that keeps the
# separation, so that the baseline is not handicapped.
REFERENCE_LAG_S = 1.0
# Each UAV's view holds U RVO2 agents: the UAV itself first, then its U − 1 neighbours in UAV
# order (the order of fly.neighbour_rows and of the noise draws).
OWN_AGENT, FIRST_NEIGHBOUR_AGENT = 0, 1


def _rvo() -> Any:
    """The pyrvo module, or an ``ImportError`` naming the extra (:data:`MISSING_EXTRA`)."""
    try:
        import pyrvo
    except ImportError as exc:
        raise ImportError(MISSING_EXTRA) from exc
    return pyrvo


def _planar(x: np.ndarray) -> tuple[float, float]:
    """RVO2's 2-D vector from the first two components of a state."""
    return float(x[0]), float(x[1])


class OrcaView:
    """One UAV's ORCA (van den Berg et al. 2011) over its own view: an RVO2 simulator of
    ``n_agents`` agents (the UAV and its neighbours) whose states are set at every sample (RVO2
    lets them be set, so the simulator is built once and reused).

    RVO2's time step is the sensor period: the command is held for one period, and RVO2 uses
    the step only when two discs already overlap (it then pushes apart within one step).

    The command is clipped to V_max, RVO2's own bound on it: with two or more neighbours the
    half-planes can leave no velocity within V_max (nearly opposite ones: a UAV squeezed between
    a neighbour almost head-on and two crossing ones), and RVO2's fallback for that case, after
    V_max itself for 0.7 s, returned 25 m/s (1 of 30 random 4-UAV encounters), after which that
    UAV lost control; clipped, it keeps control. Within V_max the command is RVO2's, unchanged.
    """

    def __init__(self, rvo: Any, period_s: float, orca: OrcaSettings,
                 config: TraceConfig, n_agents: int = 2) -> None:
        if n_agents < FIRST_NEIGHBOUR_AGENT + 1:
            raise ValueError(f"n_agents: a view holds the UAV and >= 1 neighbour, got {n_agents}")
        self.n_neighbours = n_agents - FIRST_NEIGHBOUR_AGENT
        self._v_max_mps = config.v_max_mps
        self._sim = rvo.RVOSimulator()
        self._sim.set_time_step(period_s)
        radius = orca.radius_m(config)
        for _ in range(n_agents):
            # max_neighbors = n_agents − 1: every agent takes every other one within the
            # neighbour distance into account (OrcaSettings.neighbor_distance_m).
            self._sim.add_agent((0.0, 0.0), orca.neighbor_distance_m, n_agents - 1,
                                orca.time_horizon_s, orca.time_horizon_s, radius,
                                config.v_max_mps, (0.0, 0.0))

    def command(self, own_p_m: np.ndarray, own_v_mps: np.ndarray, preferred_mps: np.ndarray,
                neighbours_p_m: np.ndarray, neighbours_v_mps: np.ndarray) -> np.ndarray:
        """ORCA's new velocity (2,) of the own agent from its planar state (2,) and its
        neighbours' (n_agents − 1, 2+) (only x, y are read); every neighbour prefers its
        current (estimated) velocity."""
        if len(neighbours_p_m) != self.n_neighbours:
            # An agent left out would keep its last state: refuse rather than fly it.
            raise ValueError(f"neighbours_p_m: expected {self.n_neighbours} neighbours, got "
                             f"{len(neighbours_p_m)}")
        sim = self._sim
        sim.set_agent_position(OWN_AGENT, _planar(own_p_m))
        sim.set_agent_velocity(OWN_AGENT, _planar(own_v_mps))
        sim.set_agent_pref_velocity(OWN_AGENT, _planar(preferred_mps))
        for agent, (p_m, v_mps) in enumerate(zip(neighbours_p_m, neighbours_v_mps,
                                                 strict=True), start=FIRST_NEIGHBOUR_AGENT):
            velocity = _planar(v_mps)
            sim.set_agent_position(agent, _planar(p_m))
            sim.set_agent_velocity(agent, velocity)
            sim.set_agent_pref_velocity(agent, velocity)
        sim.do_step()
        return _clip_speed(np.array(sim.get_agent_velocity(OWN_AGENT).to_tuple()), self._v_max_mps)


EXACT_SENSING = Sensing()  # the default: exact views


def fly_orca_in_flight(positions_m: Any, velocities_mps: Any, *,
                       sensing: Sensing = EXACT_SENSING, seed: int = 0,
                       settings: InFlightSettings = DEFAULT_INFLIGHT_SETTINGS,
                       orca: OrcaSettings = DEFAULT_SETTINGS,
                       config: TraceConfig = DEFAULT_CONFIG, record: bool = False,
                       on_sample: Callable[[int, int], None] | None = None) -> InFlightResult:
    """Fly B encounters of U ≥ 2 UAVs, (B, U, 2|3) states at first sight (t = 0), with every
    UAV running ORCA (van den Berg et al. 2011) as its onboard loop (module docstring) under
    ``sensing``.

    The same flight horizon, sensor rate and estimate window (``settings``), simulator and
    noise draws (:func:`~.sensing.noise_rng` (seed, b)) as :func:`~.fly.fly_in_flight`;
    ORCA's radius, τ, neighbour distance and return gain from ``orca``. ``events`` empty,
    ``strategies`` ["ORCA"] per UAV, ``redecisions`` 0, ``timeline`` NO_MANEUVER throughout.
    ``on_sample`` (sample, n_samples) reports progress. ``ImportError`` without pyrvo."""
    from trace_ocp.sim.quadrotor.stepper import Stepper

    rvo = _rvo()
    if not isinstance(orca, OrcaSettings):
        raise ValueError(f"orca: expected OrcaSettings, got {type(orca).__name__}")
    p, v = _checked(positions_m, velocities_mps)
    n_enc, n_uav = p.shape[:2]
    n_rows = n_enc * n_uav
    grid = FlightGrid.of(p, v, settings, config)
    period, per, t_grid, n_outer = grid.period_s, grid.per, grid.t_grid, grid.n_outer
    # The position-loop ticks of one sensor period and its end (the next sample).
    offsets = np.arange(per + 1) * config.outer_dt_s
    path_p, path_v = grid.path_p, grid.path_v
    plane_p, plane_v = path_p[:, :PLANE_DIM], path_v[:, :PLANE_DIM]
    stepper = Stepper(n_rows, n_outer, config)
    stepper.start(path_p, path_v, np.zeros_like(path_p))
    # The planar reference state, carried from sample to sample (it starts on the path).
    ref_p, ref_v = plane_p.copy(), plane_v.copy()
    views = [OrcaView(rvo, period, orca, config, n_uav) for _ in range(n_rows)]
    window = sensing.window(settings.window_samples)
    estimate = NeighbourEstimate(sensing, n_enc, n_uav, window, seed)
    own_window = WindowEstimate(n_rows, window)
    n_samples = grid.n_samples
    command = np.empty((n_rows, PLANE_DIM))
    for j in range(n_samples):
        k = j * per
        t = float(t_grid[k])
        p_true, v_true = stepper.state()
        est_p, est_v = estimate.update(t, p_true, v_true)
        # The UAV's own velocity in its view goes through the same window as its neighbours'
        # (without noise: it knows itself): ORCA's reciprocity needs both views of a pair to
        # hold the pair's velocities of the same instant (module docstring, "Timing").
        _, own_v = own_window.update(t, p_true, v_true)
        own_p = p_true[:, :PLANE_DIM]
        preferred = preferred_velocity(own_p, t, plane_p, plane_v, orca, config)
        _commands(command, views, stepper.lost_control, own_p, own_v, preferred, est_p, est_v,
                  plane_v)
        seg_p, seg_v, seg_a = lagged_reference(ref_p, ref_v, command, offsets, REFERENCE_LAG_S)
        stepper.advance(*_with_z(seg_p[:, :per], seg_v[:, :per], seg_a[:, :per],
                                 path_p[:, 2], path_v[:, 2], t + offsets[:per]))
        ref_p, ref_v = seg_p[:, per], seg_v[:, per]
        if on_sample is not None:
            on_sample(j + 1, n_samples)
    stepper.finish()
    timeline = np.full((n_rows, n_samples), NO_MANEUVER)
    # ORCA logs no decision (events empty), flies one strategy and commits to nothing.
    report = ([[] for _ in range(n_enc)],
              [[[ORCA_STRATEGY] for _ in range(n_uav)] for _ in range(n_enc)],
              np.zeros(n_enc, dtype=int))
    return _result(stepper, report, p, v, grid, timeline, record, config)


def _commands(out: np.ndarray, views: list[OrcaView], lost: np.ndarray, own_p: np.ndarray,
              own_v: np.ndarray, preferred: np.ndarray, est_p: np.ndarray, est_v: np.ndarray,
              path_v: np.ndarray) -> None:
    """Each UAV's ORCA velocity (R, 2) from its own view, into ``out``: own states (R, 2),
    neighbours' estimates (R, U − 1, 3)."""
    for row, view in enumerate(views):
        if lost[row]:
            # No longer flown (the stepper skips it): its reference only stays finite.
            out[row] = path_v[row]
            continue
        out[row] = view.command(own_p[row], own_v[row], preferred[row], est_p[row], est_v[row])


def _with_z(pos_m: np.ndarray, vel_mps: np.ndarray, acc_mps2: np.ndarray, z0_m: np.ndarray,
            vz_mps: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Planar references (R, K, 2) with z the scenario's straight path z₀ + v_z t: (R, K, 3)."""
    z = z0_m[:, None] + vz_mps[:, None] * t_s[None, :]
    vz = np.broadcast_to(vz_mps[:, None], z.shape)
    return (np.concatenate([pos_m, z[..., None]], axis=-1),
            np.concatenate([vel_mps, vz[..., None]], axis=-1),
            np.concatenate([acc_mps2, np.zeros_like(z)[..., None]], axis=-1))
