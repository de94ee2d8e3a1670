"""The decision in flight, flown: B encounters of U ≥ 2 UAVs, each running its onboard loop at
the sensor rate inside the reference simulator (docs/inflight.md; more than two UAVs decide
with the joint decision of their conflict cluster, :mod:`~.cluster`, docs/inflight.md "N
UAVs").

At every sensor sample t_j = j / rate, for every UAV, in lockstep over the batch:

1. **sense** the neighbour's *flown* state (the simulator's, :class:`~.sensing.Sensing`) and
   update the window estimate (:class:`~.sensing.WindowEstimate`);
2. **predict** the conflict of its own path (the straight mission path and schedule of eq. 2,
   which every maneuver returns to: P4, P5 of eq. 20 lie on it) against the estimate, eq. 4
   with the policy's detection radius;
3. **decide** (:mod:`~.machine`; :mod:`~.cluster` for U > 2): commit to a maneuver, keep it,
   change it, or return;
4. the UAV's reference from t_j on is the committed plan (for U > 2 under the reciprocal
   velocity guard, :mod:`~.guard`), and the simulator flies the position-loop ticks up to the
   next sample (:class:`~trace_ocp.sim.quadrotor.stepper.Stepper`).

The flight of an encounter lasts its flight horizon (:func:`flight_horizon_s`); energy is
eq. 25 over it, against the two UAVs' straight flights over the same horizon (eq. 25's
increase, :func:`~trace_ocp.sim.flight.energy_increase_pct`), and the separation is the
simulator's between-sample minimum over it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from trace_ocp.config import (
    DEFAULT_CONFIG,
    DEFAULT_INFLIGHT_SETTINGS,
    InFlightSettings,
    TraceConfig,
)
from trace_ocp.decide.decide import DEFAULT_POLICY, DecisionPolicy
from trace_ocp.decide.loop.cluster import ClusterMachine
from trace_ocp.decide.loop.compat import compatible_models
from trace_ocp.decide.loop.guard import VelocityGuard
from trace_ocp.decide.loop.joint import plan_target_m
from trace_ocp.decide.loop.machine import LoopMachine
from trace_ocp.decide.loop.sensing import Sensing, WindowEstimate, noise_rng
from trace_ocp.encounter import detect_batch

__all__ = ["InFlightResult", "first_sight_t_col_s", "flight_horizon_s", "fly_in_flight"]

N_UAV = 2
SPACE_DIM = 3
# Each UAV sees the other's flown state as it is.
EXACT_VIEWS = Sensing()
# How far ahead the first sight looks for a collision (s): beyond any encounter a user flies
# (two UAVs at V_max meet 3 km apart in 100 s).
FIRST_SIGHT_HORIZON_S = 100.0
# Who runs the loop: the Python machine, or the generated C (double or float build;
# decide/loop/c_machine.py, docs/onboard.md "In flight").
BACKENDS = ("python", "c", "c-float")


def first_sight_t_col_s(positions_m: np.ndarray, velocities_mps: np.ndarray,
                        config: TraceConfig = DEFAULT_CONFIG, *, latest: bool = False
                        ) -> np.ndarray:
    """The predicted time to collision (eq. 4, d_col) of each encounter's true states at t = 0,
    (B,): of its first conflicting pair (``latest``: its last); NaN where no two straight paths
    come within d_col."""
    p, v = np.asarray(positions_m, float), np.asarray(velocities_mps, float)
    n_uav = p.shape[1]
    first, second = np.triu_indices(n_uav, k=1)
    det = detect_batch(p[:, first].reshape(-1, p.shape[2]), v[:, first].reshape(-1, p.shape[2]),
                       p[:, second].reshape(-1, p.shape[2]),
                       v[:, second].reshape(-1, p.shape[2]), d_col=config.d_col_m,
                       horizon_s=FIRST_SIGHT_HORIZON_S, config=config,
                       speed_limit_mps=config.sensed_speed_limit_mps)
    t = np.where(det.collision, det.t_col, np.nan).reshape(p.shape[0], -1)
    # fmax/fmin skip NaN (no pair in conflict) and give NaN only where every pair is.
    return (np.fmax if latest else np.fmin).reduce(t, axis=1)


def flight_horizon_s(t_col_s: np.ndarray, period_s: float,
                     config: TraceConfig = DEFAULT_CONFIG) -> np.ndarray:
    """The flight of an encounter first seen at t_col: the data set's horizon,
    :meth:`~trace_ocp.config.TraceConfig.for_t_col` (12 s at t_col ≤ 5 s: the DoE's flight),
    as a whole number of sensor samples; t_H without a predicted collision."""
    h = np.array([config.for_t_col(float(t)).horizon_s if np.isfinite(t) and t > 0
                  else config.horizon_s for t in np.atleast_1d(t_col_s)])
    return np.ceil(h / period_s - 1e-9) * period_s


@dataclass(frozen=True, eq=False)
class InFlightResult:
    """B encounters flown with the loop; (B,) arrays unless noted.

    ``events[b]``: the loop's decisions in time order, dicts with ``t_s``, ``uav`` (0 … U − 1),
    ``event`` ("decide", "switch", "escape", "hold", "return"), ``strategy``, ``t_col_s``,
    ``repair_scale`` (with more than two UAVs also the cluster's, :mod:`~.cluster`).
    ``strategies[b]``: per UAV the strategies flown, in order. ``redecisions`` (B,) the
    changes of a committed maneuver (every UAV's). ``min_separation_m`` the worst pair's;
    ``energy_increase_pct`` eq. 25 of the pair, or with more than two UAVs the mean over the
    UAVs of each one's. ``positions_m`` (B, U, T, 3) on the inner ticks and ``timeline``
    (B, U, S) the strategy code flown at each sample (−1 none) when recorded; with more than
    two UAVs under the guard (:mod:`~.guard`) also ``guard_offset_m`` (B, U, S), each UAV's
    distance from its plan at each sample.
    """

    t_col_first_s: np.ndarray
    horizon_s: np.ndarray
    min_separation_m: np.ndarray
    energy_J: np.ndarray
    baseline_energy_J: np.ndarray
    energy_increase_pct: np.ndarray
    lost_control: np.ndarray
    max_speed_mps: np.ndarray
    events: list[list[dict]]
    strategies: list[list[list[str]]]
    redecisions: np.ndarray
    sample_times_s: np.ndarray
    positions_m: np.ndarray | None = None
    timeline: np.ndarray | None = None
    guard_offset_m: np.ndarray | None = None

    @property
    def success(self) -> np.ndarray:
        """Flown separation ≥ d_col and both UAVs in control (SPEC.md §2 "Success")."""
        return (self.min_separation_m >= DEFAULT_CONFIG.d_col_m) & ~self.lost_control


def flight_summary(min_separation_m: np.ndarray, energy_increase_pct: np.ndarray,
                   lost_control: np.ndarray, redecisions: np.ndarray,
                   config: TraceConfig = DEFAULT_CONFIG) -> dict[str, Any]:
    """The figures of N flights (in flight, any method), JSON-ready: how many below d_col (or
    out of control), success (≥ d_col) and ≥ d_safe rates, the smallest separation, the energy
    increase (median, p90, over the finite ones) and the re-decisions."""
    sep = np.asarray(min_separation_m, dtype=float)
    inc = np.asarray(energy_increase_pct, dtype=float)
    lost = np.asarray(lost_control, dtype=bool)
    finite = np.isfinite(inc)
    return {"n": int(sep.size),
            "below_d_col": int(np.count_nonzero(~(sep >= config.d_col_m) | lost)),
            "success_pct": 100.0 * float(np.mean((sep >= config.d_col_m) & ~lost)),
            "safe_pct": 100.0 * float(np.mean((sep >= config.separation_limit_m) & ~lost)),
            "min_separation_m": float(sep.min()),
            "median_energy_increase_pct": float(np.median(inc[finite])) if finite.any()
            else None,
            "p90_energy_increase_pct": float(np.percentile(inc[finite], 90)) if finite.any()
            else None,
            "redecisions": int(np.sum(redecisions))}


def _lifted(x: np.ndarray) -> np.ndarray:
    pad = [(0, 0)] * (x.ndim - 1) + [(0, SPACE_DIM - x.shape[-1])]
    return np.pad(x, pad)


def _checked(positions_m: Any, velocities_mps: Any) -> tuple[np.ndarray, np.ndarray]:
    p, v = np.asarray(positions_m, dtype=float), np.asarray(velocities_mps, dtype=float)
    if p.ndim != 3 or p.shape[1] < N_UAV or p.shape[2] not in (2, 3) or v.shape != p.shape:
        raise ValueError(f"positions_m: expected (B, U >= 2, 2|3) states with matching "
                         f"velocities, got {p.shape} and {v.shape}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
        raise ValueError("positions_m: states must be finite")
    return p, v


def _straight(p0: np.ndarray, v0: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, ...]:
    pos = p0[:, None, :] + v0[:, None, :] * t[None, :, None]
    return pos, np.broadcast_to(v0[:, None, :], pos.shape).copy(), np.zeros_like(pos)


@dataclass(frozen=True, eq=False)
class FlightGrid:
    """The time grid of B encounters flown by a loop: the sensor period (s) and its ticks
    ``per``, each encounter's first-sight t_col (its first conflicting pair) and flight horizon
    (its last pair's, :func:`flight_horizon_s`) with its outer ticks, the longest flight's
    ``n_outer`` ticks and times, and the mission paths (B·U, 3) of every UAV."""

    period_s: float
    per: int
    t_first_s: np.ndarray
    horizon_s: np.ndarray
    ticks: np.ndarray
    n_outer: int
    t_grid: np.ndarray
    path_p: np.ndarray
    path_v: np.ndarray

    @classmethod
    def of(cls, p: np.ndarray, v: np.ndarray, settings: InFlightSettings,
           config: TraceConfig) -> FlightGrid:
        period = settings.sample_period_s(config)
        horizon = flight_horizon_s(first_sight_t_col_s(p, v, config, latest=True), period,
                                   config)
        ticks = np.rint(horizon / config.outer_dt_s).astype(int)
        n_outer = int(ticks.max())
        return cls(period, round(period / config.outer_dt_s), first_sight_t_col_s(p, v, config),
                   horizon, ticks, n_outer, np.arange(n_outer + 1) * config.outer_dt_s,
                   _lifted(p).reshape(-1, SPACE_DIM), _lifted(v).reshape(-1, SPACE_DIM))

    @property
    def n_samples(self) -> int:
        return self.n_outer // self.per

    @property
    def sample_times_s(self) -> np.ndarray:
        return self.t_grid[::self.per][:self.n_samples]


class NeighbourEstimate:
    """Every UAV's window estimates of its U − 1 neighbours, sensed the one way both loops sense
    (this and :mod:`~.orca_loop`, so that the same seed gives TRACE and ORCA the same noise):
    the rows of :func:`neighbour_rows` (observer-major, neighbours in UAV order), one
    ``(U (U − 1), 2, 3)`` block of draws per sample from each encounter's
    :func:`~.sensing.noise_rng`, one :class:`~.sensing.WindowEstimate` over the B·U·(U − 1)
    observations."""

    def __init__(self, sensing: Sensing, n_enc: int, n_uav: int, window: int,
                 seed: int) -> None:
        self._sensing = sensing
        self._neighbours = neighbour_rows(n_enc, n_uav)
        self._block = (n_uav * (n_uav - 1), 2, SPACE_DIM)
        self._rngs = [noise_rng(seed, b) for b in range(n_enc)]
        self._estimate = WindowEstimate(self._neighbours.size, window)

    def update(self, t_s: float, p_true: np.ndarray, v_true: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        """Sense the flown states (B·U, 3) at ``t_s``: the estimates (B·U, U − 1, 3) each."""
        noise = np.concatenate([rng.standard_normal(self._block) for rng in self._rngs])
        seen_p, seen_v = self._sensing.observe(p_true[self._neighbours].reshape(-1, SPACE_DIM),
                                               v_true[self._neighbours].reshape(-1, SPACE_DIM),
                                               noise)
        est_p, est_v = self._estimate.update(t_s, seen_p, seen_v)
        return (est_p.reshape(*self._neighbours.shape, SPACE_DIM),
                est_v.reshape(*self._neighbours.shape, SPACE_DIM))

    @property
    def count(self) -> np.ndarray:
        """(B·U, U − 1): the samples each estimate holds."""
        return self._estimate.count.reshape(self._neighbours.shape)


def fly_in_flight(positions_m: Any, velocities_mps: Any, models: Any, *,
                  sensing: Sensing = EXACT_VIEWS, seed: int = 0,
                  settings: InFlightSettings = DEFAULT_INFLIGHT_SETTINGS,
                  policy: DecisionPolicy = DEFAULT_POLICY,
                  config: TraceConfig = DEFAULT_CONFIG, record: bool = False,
                  on_sample: Callable[[int, int], None] | None = None,
                  backend: str = "python",
                  shared_replicas: bool | None = None) -> InFlightResult:
    """Fly B encounters (B, U, dim) states at first sight (t = 0) with every UAV running the
    loop of the module docstring on ``models`` (the learned decision) under ``sensing``: two
    UAVs with :class:`~.machine.LoopMachine`, more with the joint decision of a conflict
    cluster (:class:`~.cluster.ClusterMachine`, docs/inflight.md "N UAVs").

    The noise of encounter b comes from :func:`~.sensing.noise_rng` (seed, b). ``on_sample``
    (sample, n_samples) reports progress. ``backend`` (:data:`BACKENDS`): the loop in Python,
    or in the generated C library of ``models`` and ``policy`` ("c", "c-float": its float
    build; two UAVs per encounter, no AC). ``shared_replicas`` (U > 2): every UAV computes the
    cluster's decisions from its own views, one replica per UAV (False); with exact views all
    views, hence all replicas, are equal and one per encounter is computed (None, the default:
    shared exactly when the views are exact; the two give the same flights bit for bit)."""
    from trace_ocp.sim.quadrotor.stepper import Stepper

    p, v = _checked(positions_m, velocities_mps)
    n_enc, n_uav, dim = p.shape
    grid = FlightGrid.of(p, v, settings, config)
    rows, per, t_grid = n_enc * n_uav, grid.per, grid.t_grid
    ref = list(_straight(grid.path_p, grid.path_v, t_grid))
    window = sensing.window(settings.window_samples)
    machine, window = _machine(backend, grid, dim, models, sensing, settings, policy, config,
                               window, n_enc, n_uav, shared_replicas)
    stepper = Stepper(rows, grid.n_outer, config)
    stepper.start(ref[0][:, 0], ref[1][:, 0], ref[2][:, 0])
    estimate = NeighbourEstimate(sensing, n_enc, n_uav, window, seed)
    n_samples = grid.n_samples
    look = round(settings.look_ahead_s / config.outer_dt_s) + 1
    timeline = np.full((rows, n_samples), -1)
    # More than two UAVs fly their joint plans under the reciprocal velocity guard (guard.py).
    guard = (VelocityGuard(rows, plan_target_m(settings.guard_horizon_s, machine.models,
                                               settings, config), window, settings, config)
             if isinstance(machine, ClusterMachine) and settings.guard else None)
    offsets = np.zeros((rows, n_samples)) if record and guard is not None else None
    for j in range(n_samples):
        k = j * per
        t = float(t_grid[k])
        state = stepper.state()
        est_p, est_v = estimate.update(t, *state)
        # The joint decision among more than two UAVs also takes each UAV's own flown state.
        own = {} if n_uav == N_UAV else {"own_state": state}
        ahead = ref[0][:, k:k + look]
        if ahead.shape[1] < look:
            ahead = np.concatenate([ahead, np.repeat(ahead[:, -1:], look - ahead.shape[1], 1)],
                                   axis=1)
        for row, change in machine.step(t, est_p, est_v, estimate.count, ahead,
                                        **own).items():
            _write_plan(ref, row, k, t_grid, change)
        timeline[:, j] = machine.code
        planned = tuple(x[:, k:k + per] for x in ref)
        if offsets is not None:
            offsets[:, j] = np.sqrt(np.sum(guard.offset_p ** 2, axis=1))
        stepper.advance(*(planned if guard is None else guard.segment(
            t, planned, state, est_p, est_v, stepper.lost_control)))
        if on_sample is not None:
            on_sample(j + 1, n_samples)
    stepper.finish()
    result = _result(stepper, machine.report(n_enc, n_uav), p, v, grid, timeline, record,
                     config)
    if offsets is not None:
        result = replace(result, guard_offset_m=offsets.reshape(n_enc, n_uav, -1))
    return result


def _machine(backend: str, grid: FlightGrid, dim: int, models: Any, sensing: Sensing,
             settings: InFlightSettings, policy: DecisionPolicy, config: TraceConfig,
             window: int, n_enc: int, n_uav: int, shared_replicas: bool | None
             ) -> tuple[Any, int]:
    """The loop's machine of ``backend`` and the window of the estimate fly_in_flight forms:
    the Python machine's (two UAVs: the pairwise one; more: the joint decision's), or 1 for
    the C, which forms its own from the raw samples."""
    if backend == "python":
        compatible = compatible_models(models, sensing, settings, config)
        if n_uav == N_UAV:
            return LoopMachine(grid.path_p, grid.path_v, dim, compatible, settings, policy,
                               config, window), window
        shared = sensing.exact if shared_replicas is None else shared_replicas
        return ClusterMachine(n_enc, n_uav, grid.path_p, grid.path_v, dim, compatible,
                              settings, policy, config, window, shared=shared), window
    if backend not in BACKENDS:
        raise ValueError(f"backend: must be one of {BACKENDS}, got {backend!r}")
    if n_uav != N_UAV:
        raise ValueError(f"backend: the C loop decides against one neighbour (two UAVs per "
                         f"encounter), got {n_uav}")
    from trace_ocp.decide.loop.c_machine import OnboardLoopMachine

    precision = "float" if backend == "c-float" else "double"
    return OnboardLoopMachine(grid.path_p, grid.path_v, dim, models, sensing, settings, policy,
                              config, end_s=float(grid.t_grid[-1]), n_ticks=grid.t_grid.size,
                              precision=precision), 1


def neighbour_rows(n_enc: int, n_uav: int) -> np.ndarray:
    """(B·U, U − 1): the rows of each UAV's neighbours (the other UAVs of its encounter), in
    UAV order; row b·U + u is UAV u of encounter b."""
    u = np.arange(n_uav)
    others = np.stack([np.delete(u, i) for i in u])
    return (np.arange(n_enc)[:, None, None] * n_uav + others[None]).reshape(-1, n_uav - 1)


def _write_plan(ref: list[np.ndarray], row: int, k: int, t_grid: np.ndarray,
                change: tuple) -> None:
    """A change of the machine from tick k on: a new reference ("set") or an escape bump
    added to it ("add"), (T, 3) each."""
    kind, *arrays = change
    n = min(arrays[0].shape[0], t_grid.size - k)
    for out, x in zip(ref, arrays, strict=True):
        if kind == "set":
            out[row, k:k + n] = x[:n]
        else:
            out[row, k:k + n] += x[:n]


def _result(stepper: Any, report: tuple[list, list, np.ndarray], p: np.ndarray,
            v: np.ndarray, grid: FlightGrid, timeline: np.ndarray, record: bool,
            config: TraceConfig) -> InFlightResult:
    """The figures of a stepped flight (module docstring): ``report`` the loop's (events,
    strategies, re-decisions), as :meth:`~.machine.LoopMachine.report` gives them."""
    from trace_ocp.sim.flight import energy_increase_pct
    from trace_ocp.sim.quadrotor.simulator import pair_min_separation
    from trace_ocp.sim.quadrotor.stepper import Stepper

    n_enc, n_uav = p.shape[:2]
    ticks = grid.ticks
    per_flight = np.repeat(ticks, n_uav)
    energy_uav = stepper.energy_J(per_flight).reshape(n_enc, n_uav)
    base = Stepper(n_enc * n_uav, int(ticks.max()), config)
    straight = _straight(grid.path_p, grid.path_v, grid.t_grid)
    base.start(*(x[:, 0] for x in straight))
    base.advance(*(x[:, :-1] for x in straight))
    base_uav = base.energy_J(per_flight).reshape(n_enc, n_uav)
    energy, base_energy = energy_uav.sum(axis=1), base_uav.sum(axis=1)
    sep = np.empty(n_enc)
    n_sub = config.inner_per_outer
    first, second = np.triu_indices(n_uav, k=1)
    for b in range(n_enc):
        end = int(ticks[b]) * n_sub + 1
        rows = slice(n_uav * b, n_uav * (b + 1))
        sep[b] = pair_min_separation(stepper.positions_m[rows, :end],
                                     stepper.velocities_mps[rows, :end], first, second,
                                     config)[0].min()
    lost = stepper.lost_control.reshape(n_enc, n_uav).any(axis=1)
    with np.errstate(invalid="ignore"):
        # Two UAVs: the pair's energy against the pair's straight flights (the data set's);
        # more: the mean over the UAVs of each one's increase (issue "N UAVs in flight").
        increase = (energy_increase_pct(energy, base_energy) if n_uav == N_UAV
                    else energy_increase_pct(energy_uav, base_uav).mean(axis=1))
    events, strategies, redecisions = report
    positions = (stepper.positions_m.reshape(n_enc, n_uav, *stepper.positions_m.shape[1:])
                 if record else None)
    return InFlightResult(grid.t_first_s, grid.horizon_s, sep, energy, base_energy, increase,
                          lost, stepper.max_speed_mps().reshape(n_enc, n_uav).max(axis=1),
                          events, strategies, redecisions, grid.sample_times_s, positions,
                          timeline.reshape(n_enc, n_uav, -1) if record else None)
