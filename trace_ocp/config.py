"""The one frozen, validated parameter set of trace-ocp (SPEC.md §1, paper Table 2).

Every physical constant, limit and algorithm setting used anywhere in the package lives here.
Code takes a :class:`TraceConfig` (default :data:`DEFAULT_CONFIG`) and never hard-codes a value.
Overrides go through :meth:`TraceConfig.replace`, which re-validates and raises ``ValueError``
naming the offending field.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import sys
from dataclasses import dataclass, field
from typing import Any


def _require(ok: bool, name: str, message: str) -> None:
    if not ok:
        raise ValueError(f"{name}: {message}")


def _finite_positive(obj: Any, names: tuple[str, ...]) -> None:
    for name in names:
        value = getattr(obj, name)
        _require(isinstance(value, (int, float)) and not isinstance(value, bool), name,
                 f"must be a number, got {value!r}")
        _require(math.isfinite(value) and value > 0, name, f"must be finite and > 0, got {value!r}")


def _positive_ints(obj: Any, names: tuple[str, ...]) -> None:
    for name in names:
        value = getattr(obj, name)
        _require(isinstance(value, int) and not isinstance(value, bool) and value > 0, name,
                 f"must be a positive integer, got {value!r}")


def _finite_nonnegative(obj: Any, names: tuple[str, ...]) -> None:
    for name in names:
        value = getattr(obj, name)
        _require(isinstance(value, (int, float)) and not isinstance(value, bool), name,
                 f"must be a number, got {value!r}")
        _require(math.isfinite(value) and value >= 0, name,
                 f"must be finite and >= 0, got {value!r}")


@dataclass(frozen=True)
class ControllerGains:
    """Cascaded PID gains and limits (paper §3.4.4 gives none: our choice, docs/simulator.md).

    Position loop gains act on position error (1/s²), velocity error (1/s) and the integral of
    position error (1/s³); they produce a commanded acceleration. Attitude gains act on Euler-angle
    error (1/s²) and Euler-rate error (1/s) and are multiplied by the inertia to give moments.
    """

    kp_pos_per_s2: float = 8.0
    kd_pos_per_s: float = 8.0
    ki_pos_per_s3: float = 0.0
    kp_att_per_s2: float = 625.0
    kd_att_per_s: float = 35.0
    kp_yaw_per_s2: float = 100.0
    kd_yaw_per_s: float = 20.0
    max_tilt_deg: float = 60.0
    # The commanded vertical force is floored at this fraction of the weight: rotors cannot pull
    # down, and the thrust direction (hence the attitude set-point) must stay defined.
    min_vertical_force_fraction: float = 0.1

    def __post_init__(self) -> None:
        _finite_positive(self, ("kp_pos_per_s2", "kd_pos_per_s", "kp_att_per_s2", "kd_att_per_s",
                                "kp_yaw_per_s2", "kd_yaw_per_s", "max_tilt_deg",
                                "min_vertical_force_fraction"))
        _require(self.min_vertical_force_fraction < 1.0, "min_vertical_force_fraction",
                 "must be < 1")
        _finite_nonnegative(self, ("ki_pos_per_s3",))
        _require(self.max_tilt_deg < 90.0, "max_tilt_deg",
                 f"must be < 90 deg, got {self.max_tilt_deg!r}")


@dataclass(frozen=True)
class MdpsoSettings:
    """MDPSO coefficients (trace_ocp.optimize.pso.pair docstring); the paper uses MDPSO's defaults
    without
    listing them (§4.2), so these are our reading, docs/comparison.md."""

    inertia: float = 0.5          # α
    cognitive: float = 1.4        # β_l
    social: float = 1.4           # β_g
    diversity_gain: float = 0.5   # γ_c0; 0 switches the diversity preservation off
    stall_iterations: int = 20    # W of the stall rule (MATLAB particleswarm default)

    def __post_init__(self) -> None:
        for name in ("inertia", "cognitive", "social", "diversity_gain"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or value < 0:
                raise ValueError(f"{name}: must be a finite number >= 0, got {value!r}")
        if self.inertia >= 1.0:
            raise ValueError(f"inertia: must be < 1 for a convergent swarm, got {self.inertia}")
        w = self.stall_iterations
        if isinstance(w, bool) or not isinstance(w, int) or w < 1:
            raise ValueError(f"stall_iterations: must be a positive integer, got {w!r}")


@dataclass(frozen=True)
class MixedSettings:
    """Settings of the N-UAV mixed maneuver's optimizers (trace_ocp.maneuvers.mixed,
    trace_ocp.optimize.flown.mixed,
    trace_ocp.optimize.pso.mixed; docs/multi-uav.md). Not a TraceConfig field on purpose: adding one
    would change TraceConfig.digest(), the identity of every campaign store and solver cache,
    for settings that no two-UAV result depends on."""

    # Central finite-difference step of the NLP's derivatives, in the unit-scaled variables
    # (t2 and the attribute each mapped to [0, 1]): 1e-4 of 2.9 s and of 60°.
    fd_step_unit: float = 1e-4
    # Central differences (4·M new single-UAV flights a Jacobian) or forward (2·M):
    # forward gave the same optimum on the 4-UAV case in 0.8 of the time (docs/multi-uav.md).
    fd_central: bool = False
    # The NLP asks for this much more than d_safe (m) and less than V_max (m/s), so that
    # IPOPT's constraint tolerance cannot leave the flown point a hair infeasible.
    separation_margin_m: float = 1e-4
    speed_margin_mps: float = 1e-4
    # Starts: this many Latin-hypercube points of the unit box, the same for every strategy
    # combination, ranked on the surrogate by constrained dominance.
    seed_points: int = 64
    seed: int = 0
    # IPOPT's tolerances act on the objective in percent of the straight flights' energy.
    ipopt_max_iter: int = 30
    ipopt_tol: float = 1e-4
    ipopt_acceptable_tol: float = 1e-3
    ipopt_acceptable_iter: int = 3
    # IPOPT stops "acceptable" after ipopt_acceptable_iter iterations whose relative objective
    # change is below this (IPOPT's default 1e20 switches it off) and whose constraint
    # violation (scaled by d_safe and V_max) is below the next.
    ipopt_acceptable_obj_change_tol: float = 1e20
    ipopt_acceptable_constr_viol_tol: float = 1e-6
    # The per-UAV surrogate (trace_ocp.optimize.flown.mixed_surrogate): every maneuvering UAV is
    # flown
    # under both strategies on a grid of surrogate_grid_t2 × surrogate_grid_attribute points
    # of the unit box; positions and velocities are kept every surrogate_stride inner ticks
    # over the window where some pair can come within d_safe + surrogate_window_slack_m (m).
    surrogate_grid_t2: int = 7
    surrogate_grid_attribute: int = 7
    surrogate_stride: int = 20
    surrogate_window_slack_m: float = 2.0
    # Newton iterations of the Hermite refinement of a pair's closest approach (as the
    # simulator's; converges in 2–3).
    surrogate_newton_iterations: int = 6
    # Every combination's NLP on the surrogate: SLSQP from the best of the seed points
    # (ranked on the surrogate), at most surrogate_max_iter iterations, stopping at a change
    # of the percent objective below surrogate_ftol.
    surrogate_starts: int = 5
    surrogate_max_iter: int = 20
    surrogate_ftol: float = 1e-6
    # The surrogate_restart_combinations best combinations on the surrogate get
    # surrogate_starts starts in all (the others one).
    surrogate_restart_combinations: int = 6
    # Polish on flights: the polish_combinations best combinations by the surrogate and by
    # their flown optimum are re-solved on the surrogate corrected by the flown-minus-surrogate
    # discrepancy and flown again, for at most polish_rounds rounds (a combination stops when
    # its step is below polish_step_tol in the unit box). When no combination is
    # flown-feasible, the infeasible_restarts least-violating ones go through the feasibility
    # phase again, corrected on flights for feasibility_rounds rounds (6-UAV encounter 9 of
    # the benchmark: 2.6053 m after 3 rounds, 2.6054 m = MDPSO's after 6); if still none is,
    # the flown feasibility phase and then IPOPT on the flown NLP (ipopt_* settings) from
    # their best flown points. 6-UAV encounter 12 (two UAVs 0.26 s from colliding at t = 0,
    # infeasible for every method): 1.201 m with 2 combinations and no flown feasibility
    # phase, 1.258 m with it, 1.383 m with 4 combinations (MDPSO 1.346 m; 8: 1.383 m).
    polish_combinations: int = 3
    polish_rounds: int = 3
    polish_step_tol: float = 1e-6
    infeasible_restarts: int = 4
    feasibility_rounds: int = 6
    # The flown feasibility phase (ocp.mixed.SeparationNlp) of those combinations, before the
    # flown energy NLP: at most this many IPOPT iterations.
    separation_max_iter: int = 60
    # MDPSO's discrete diversity preservation (trace_ocp.optimize.pso.mixed): the largest
    # probability per iteration of re-drawing a particle's strategy bit at zero diversity.
    discrete_diversity_gain: float = 0.1

    def __post_init__(self) -> None:
        _finite_positive(self, ("fd_step_unit", "ipopt_tol", "ipopt_acceptable_tol",
                                "ipopt_acceptable_obj_change_tol",
                                "ipopt_acceptable_constr_viol_tol"))
        _finite_nonnegative(self, ("separation_margin_m", "speed_margin_mps",
                                   "discrete_diversity_gain"))
        _require(self.fd_step_unit < 0.1, "fd_step_unit", "must be < 0.1 of the unit box")
        _require(self.discrete_diversity_gain <= 1.0, "discrete_diversity_gain",
                 "is a probability: must be <= 1")
        _require(isinstance(self.fd_central, bool), "fd_central", "must be True or False")
        _finite_nonnegative(self, ("polish_step_tol",))
        for name in ("polish_combinations", "polish_rounds", "infeasible_restarts",
                     "separation_max_iter",
                     "feasibility_rounds", "surrogate_restart_combinations"):
            value = getattr(self, name)
            _require(isinstance(value, int) and not isinstance(value, bool) and value >= 0,
                     name, f"must be a non-negative integer, got {value!r}")
        _finite_nonnegative(self, ("surrogate_window_slack_m",))
        _finite_positive(self, ("surrogate_ftol",))
        for name in ("surrogate_grid_t2", "surrogate_grid_attribute"):
            value = getattr(self, name)
            _require(isinstance(value, int) and not isinstance(value, bool) and value >= 4,
                     name, f"must be an integer >= 4 (a cubic spline's nodes), got {value!r}")
        _positive_ints(self, ("seed_points", "ipopt_max_iter", "ipopt_acceptable_iter",
                              "surrogate_stride", "surrogate_newton_iterations",
                              "surrogate_starts", "surrogate_max_iter"))
        _require(isinstance(self.seed, int) and not isinstance(self.seed, bool)
                 and self.seed >= 0, "seed", f"must be a non-negative integer, got {self.seed!r}")


DEFAULT_MIXED_SETTINGS = MixedSettings()


# Offset directions of the bump family (trace_ocp.maneuvers.bump): "miss" pushes the pair apart
# along the horizontal normal of the relative velocity that widens the predicted miss (A by +σ, B
# by −(1−σ) of it); "left" moves each UAV to its own left, as DC's "both veer left"; "dc" pushes
# the pair along the left normal of the relative velocity whatever the miss, the way DC flown by
# both pushes it (the in-flight compatibility rule's bump where the side of the miss is in doubt,
# trace_ocp.decide.loop.compat).
BUMP_DIRECTIONS = ("miss", "left", "dc")


@dataclass(frozen=True)
class BumpSettings:
    """The minimum-snap bump family (trace_ocp.maneuvers.bump, docs/maneuvers.md): its parameter
    box and
    the settings of its optimizers (IPOPT: trace_ocp.optimize.flown.bump; PSO:
    trace_ocp.optimize.pso.bump; the
    grid oracle: trace_ocp.optimize.oracle.bump). Not a TraceConfig field, for the reason given at
    :class:`MixedSettings` (TraceConfig.digest() is the identity of stores and caches)."""

    direction: str = "miss"
    # The box (t_peak_s, t_end_s, lateral_m, split). The offset starts at t2 = config.t2_min_s
    # (the data set's optimal t2 sits there, docs/horizon.md); the rise lasts at least
    # rise_min_s and the fall at least fall_min_s; the end lies in the last end_window_s of the
    # horizon (the optimum has it at the horizon in 30/30), which keeps the box a box:
    # t_peak ≤ t_H − end_window_s − fall_min_s < t_end. Both times follow TraceConfig.horizon_s
    # (bump.bump_bounds; the optimum at t_H = 16 and 20 s: docs/horizon.md).
    rise_min_s: float = 0.5
    fall_min_s: float = 1.0
    end_window_s: float = 3.0
    lateral_max_m: float = 8.0
    split_min: float = 0.0
    split_max: float = 1.0
    # NLP (IPOPT over the flown simulator, finite-difference Jacobian in the unit box).
    fd_step_unit: float = 1e-4
    fd_central: bool = False
    separation_margin_m: float = 1e-4
    speed_margin_mps: float = 1e-4
    seed_points: int = 24
    seed: int = 0
    ipopt_starts: int = 2
    ipopt_max_iter: int = 40
    ipopt_tol: float = 1e-6
    ipopt_acceptable_tol: float = 1e-4
    ipopt_acceptable_iter: int = 3
    # Grid oracle (trace_ocp.optimize.oracle.bump): points per parameter (t_peak, t_end, lateral,
    # split), then Nelder–Mead over (t_peak, t_end, split) on the separation boundary from the
    # best oracle_starts grid cells, at most oracle_max_evals reduced evaluations each, with an
    # exact penalty (% of energy per unit of violation).
    oracle_grid: tuple[int, int, int, int] = (6, 4, 13, 9)
    oracle_starts: int = 2
    oracle_max_evals: int = 300
    oracle_penalty_pct: float = 100.0

    def __post_init__(self) -> None:
        _require(self.direction in BUMP_DIRECTIONS, "direction",
                 f"must be one of {BUMP_DIRECTIONS}, got {self.direction!r}")
        _finite_positive(self, ("rise_min_s", "fall_min_s", "end_window_s", "lateral_max_m",
                                "fd_step_unit", "ipopt_tol", "ipopt_acceptable_tol",
                                "oracle_penalty_pct"))
        _finite_nonnegative(self, ("split_min", "split_max", "separation_margin_m",
                                   "speed_margin_mps"))
        _require(self.split_min < self.split_max <= 1.0, "split_max",
                 f"must satisfy split_min < split_max <= 1, got {self.split_min!r}, "
                 f"{self.split_max!r}")
        _require(self.fd_step_unit < 0.1, "fd_step_unit", "must be < 0.1 of the unit box")
        _require(isinstance(self.fd_central, bool), "fd_central", "must be True or False")
        _positive_ints(self, ("seed_points", "ipopt_starts", "ipopt_max_iter",
                              "ipopt_acceptable_iter", "oracle_starts", "oracle_max_evals"))
        _require(isinstance(self.seed, int) and not isinstance(self.seed, bool)
                 and self.seed >= 0, "seed", f"must be a non-negative integer, got {self.seed!r}")
        grid = self.oracle_grid
        _require(isinstance(grid, tuple) and len(grid) == 4
                 and all(isinstance(g, int) and not isinstance(g, bool) and g >= 2
                         for g in grid), "oracle_grid",
                 f"must be 4 integers >= 2 (t_peak, t_end, lateral, split), got {grid!r}")


DEFAULT_BUMP_SETTINGS = BumpSettings()


@dataclass(frozen=True)
class InFlightSettings:
    """The onboard loop of the decision in flight (trace_ocp.decide.loop, docs/inflight.md):
    each UAV senses, predicts and decides at every sensor sample. Not a TraceConfig field, for
    the reason given at :class:`MixedSettings` (no stored result depends on it)."""

    # Sensor samples per second (its period a multiple of outer_dt_s): a typical rate of a
    # UAV's neighbour tracking (ADS-B-like broadcasts, onboard radar or vision tracks).
    sensor_rate_hz: float = 10.0
    # Act when the predicted time to collision is at most this: the DoE's t_col, where the
    # models are trained densest; a neighbour seen earlier is watched until then (the tau
    # alerting threshold of TCAS and ACAS X, their time to closest approach).
    act_t_col_s: float = 5.0
    # Sensor samples averaged by the constant-velocity estimate of a noisy neighbour
    # (exact views use the last sample alone): sqrt(5) less noise, 0.4 s of lag.
    window_samples: int = 5
    # Consecutive samples that must predict the conflict before the UAV commits to a maneuver,
    # and that must agree on another strategy before it changes a committed one (hysteresis).
    confirm_samples: int = 2
    switch_samples: int = 3
    # A side, a speed order or a designation is trusted when the estimate lies this many
    # standard deviations of the estimate from its tie (the compatibility rule).
    ambiguity_sigmas: float = 3.0
    # The lateral offset of a bump flown where the side is ambiguous (the other may fly DC):
    # this times the models', so that the own half share is the whole pair's offset.
    alone_factor: float = 2.0
    # The plan check: both UAVs' planned references must keep d_safe plus this apart, else the
    # attribute is scaled by the repair factors in turn. 0: with exact views the flown
    # separation of a plan that passes is >= d_safe on the test encounters (tracking adds
    # as much as it takes), and 0.3 m costs +0.012 points of median energy there.
    plan_margin_m: float = 0.0
    # ... plus this many σ of the view's predicted miss distance (σ_p + σ_v·t_col of the
    # window estimate): the two views' plans differ by about that much.
    plan_margin_sigmas: float = 2.0
    repair_factors: tuple[float, ...] = (1.25, 1.5, 2.0, 3.0)
    # More than two UAVs (decide/loop/joint.py): a conflict whose pivot is at most this joins
    # the cluster decided when one of its pairs triggers at act_t_col_s: the first-sight data
    # set's range of t_col (2.5–10 s), where the models are trained.
    cluster_t_col_s: float = 10.0
    # ... and one within this joins it too, planned by its UAVs' own bumps (no learned
    # proposal beyond cluster_t_col_s) and checked: within the joint plan's horizon (17 s at
    # cluster_t_col_s) less an escape's rise and hold (3 s), where a bump can still act.
    link_t_col_s: float = 14.0
    # The joint plan (decide/loop/joint.py): its planned pairs keep d_safe plus this (and
    # plan_margin_sigmas σ) apart; the gains solve to it exactly, and the flown pairs come
    # out a few cm closer (0: 12 of 30 random 3-UAV encounters flew 2.99-3.0 m).
    cluster_margin_m: float = 0.25
    # ... plus this many σ of a view's predicted miss (plan_margin_sigmas' σ): under noise two
    # views may solve for different gains, beyond the pairwise plans' difference.
    cluster_margin_sigmas: float = 4.0
    # The gains on the learned pairwise proposals: at least the proposal (a pair alone needs
    # it whole), at most the pairwise repair's largest factor.
    gain_min: float = 1.0
    gain_max: float = 3.0
    # Each member's own bumps across and along its path (where the proposals cannot clear a
    # pair): at most this far (m) and this peak acceleration (m/s², well within the 60° tilt's
    # 17 m/s²).
    free_max_m: float = 4.0
    free_accel_max_mps2: float = 2.0
    # The gains' cutting-plane rounds and the quadratic program's iterations per round; a
    # planned pair within gain_tolerance_m of its target counts as cleared (SLSQP's
    # tolerance); the weight of a m² of separation short of the target against the
    # displacements' effort (m²/s³): far above any effort a maneuver within the bounds takes.
    gain_rounds: int = 6
    gain_iterations: int = 100
    gain_tolerance_m: float = 0.01
    gain_slack_weight: float = 1.0e4
    # The monitor (decide/loop/machine.py): the own reference over the next look_ahead_s
    # against the predicted neighbour; below d_safe − escalate_margin_m, an escape bump of the
    # shortfall (at most escape_max_m), peaking at the closest approach but not before
    # escape_rise_s (1.5 m in 1 s asks ~9 m/s², within the 60° tilt), held escape_hold_s.
    look_ahead_s: float = 3.0
    escalate_margin_m: float = 0.5
    escape_max_m: float = 3.0
    escape_rise_s: float = 1.0
    escape_hold_s: float = 2.0
    # The guard of more than two UAVs (decide/loop/guard.py): ORCA's half-planes over
    # guard_horizon_s (the monitor's look-ahead less an escape's rise: what a velocity change
    # can still clear) at the joint plans' target there; the offset from the plan lags the
    # guarded velocity by guard_lag_s (half the ORCA loop's: a guard acts late, on a short
    # horizon) and returns to the plan at guard_return_gain_per_s.
    # False flies the joint plans alone (the ablation of docs/inflight.md "The guard").
    guard: bool = True
    guard_horizon_s: float = 2.0
    guard_lag_s: float = 0.5
    guard_return_gain_per_s: float = 0.5

    def __post_init__(self) -> None:
        _finite_positive(self, ("sensor_rate_hz", "act_t_col_s", "cluster_t_col_s",
                                "link_t_col_s", "ambiguity_sigmas", "alone_factor",
                                "look_ahead_s", "escape_max_m", "escape_rise_s",
                                "escape_hold_s", "gain_min", "gain_max", "free_max_m",
                                "free_accel_max_mps2", "gain_slack_weight", "guard_horizon_s",
                                "guard_lag_s", "guard_return_gain_per_s"))
        _finite_nonnegative(self, ("plan_margin_m", "plan_margin_sigmas", "escalate_margin_m",
                                   "cluster_margin_m", "cluster_margin_sigmas",
                                   "gain_tolerance_m"))
        _positive_ints(self, ("window_samples", "confirm_samples", "switch_samples",
                              "gain_rounds", "gain_iterations"))
        _require(isinstance(self.guard, bool), "guard", f"must be True or False, got "
                 f"{self.guard!r}")
        _require(self.act_t_col_s <= self.cluster_t_col_s <= self.link_t_col_s,
                 "cluster_t_col_s", f"need act_t_col_s <= cluster_t_col_s <= link_t_col_s, got "
                 f"{self.act_t_col_s}, {self.cluster_t_col_s}, {self.link_t_col_s}")
        _require(self.gain_min <= self.gain_max, "gain_min",
                 f"must be <= gain_max ({self.gain_max}), got {self.gain_min}")
        f = self.repair_factors
        _require(isinstance(f, tuple) and all(isinstance(x, (int, float)) and x > 1.0
                                              and math.isfinite(x) for x in f),
                 "repair_factors", f"must be a tuple of finite numbers > 1, got {f!r}")

    def sample_period_s(self, config: TraceConfig) -> float:
        """The sensor period, checked to be a whole number of position-loop ticks."""
        ticks = 1.0 / (self.sensor_rate_hz * config.outer_dt_s)
        _require(abs(ticks - round(ticks)) < 1e-9 and round(ticks) >= 1, "sensor_rate_hz",
                 f"its period must be a multiple of outer_dt_s = {config.outer_dt_s} s, got "
                 f"{self.sensor_rate_hz!r} Hz")
        return round(ticks) * config.outer_dt_s


DEFAULT_INFLIGHT_SETTINGS = InFlightSettings()


# Work limits (README "Limits"): the largest sizes the command line serves. Each larger one is
# refused up front, before any work, in one line naming the limit: it would not finish in about
# a minute and a few GB on a 2-core machine. Module constants, not TraceConfig fields, for the
# reason given at MixedSettings (no result depends on them).
#
# solve with more than 2 UAVs, --solver ipopt: the exact enumeration solves all 2^N strategy
# combinations (§5.2.2, eq. 31). Measured on random encounters with every UAV in conflict
# (trace_ocp.studies.mixed_bench.random_encounter, seed 0; 2 cores shared, load average 6-7,
# warm caches): N = 6 in 3.2 s, 8 in 29 s (0.43 GB), 10 in 115 s (1.4 GB); 9 would take ~60 s.
MAX_ENUMERATION_UAVS = 8
# --solver pso: MDPSO flies its 20 × 50 candidates with all N UAVs and their N(N−1)/2 pairs.
# Same encounters: N = 6 in 1.9 s, 10 in 3.3 s, 20 in 15.5 s, 30 in 38 s (0.21 GB): ~N².
MAX_MDPSO_UAVS = 30
# A scenario file holds at most as many UAVs as some command serves (trace_ocp.scenario).
MAX_SCENARIO_UAVS = max(MAX_ENUMERATION_UAVS, MAX_MDPSO_UAVS)
# campaign --workers on the local cluster: a worker process holds 0.2 GB once it has solved an
# encounter (measured: 197 MB max RSS after the default solver's first encounter), so 16 take
# ~3 GB; a machine with more cores may start one per core. More: --scheduler.
MAX_LOCAL_WORKERS = 16
# train --folds: every fold refits every candidate model, so the time grows with K; 20 folds
# are four times the default's 5 (the default run takes minutes, not seconds).
MAX_TRAIN_FOLDS = 20
# The latest first sight a DoE serves (trace_ocp.doe.sample_encounters, campaign
# --t-col-range, docs/campaign.md): an encounter first seen t_col s before the collision is
# labelled on a horizon of t_col + (horizon_s − t_col_doe_s) s (TraceConfig.for_t_col), 17 s
# at 10 s: every flight of the optimizers is 40 % longer than today's 12 s, and a 10 s
# sight at V_max is 150 m away, the far end of a small UAV's sensing. Not a TraceConfig
# field, for the reason given at MixedSettings.
DOE_T_COL_MAX_S = 10.0
# The horizons of TraceConfig.for_t_col are whole multiples of this (s; itself rounded to whole
# outer_dt_s steps), not of outer_dt_s: each distinct horizon is another config digest, so
# another IPOPT NLP to build (15–38 s each, measured on the boundary method's fallbacks) and a
# ~120 MB solver-cache entry per strategy (trace_ocp.optimize.ocp.cache). On the 0.05 s grid a
# 5–10 s first sight gave 100 horizons; on 1 s it gives five (13–17 s), for at most 1 s more
# flight than the grid's. Measured in docs/campaign.md ("First sight").
FIRST_SIGHT_HORIZON_STEP_S = 1.0
# Tolerance of a horizon on its time grid, in steps: a horizon within this of a whole number
# of steps is that number (the floating-point quotient of 12.35 / 0.05 is 246.99999999999997).
GRID_STEP_TOL = 1e-9


@dataclass(frozen=True)
class TraceConfig:
    """All fixed parameters of SPEC.md §1.

    Quadrotor: plus frame, Luukkonen (2011) inertia scaled to this mass and arm, linear drag.
    Rotor power follows eq. 24: ``W = power_coeff_W * T**power_exponent`` per rotor.
    """

    # Vehicle (Table 2, Luukkonen 2011 scaled by m·l²).
    mass_kg: float = 1.0
    gravity_mps2: float = 9.81
    arm_length_m: float = 0.25
    inertia_xx_kgm2: float = 0.0128
    inertia_yy_kgm2: float = 0.0128
    inertia_zz_kgm2: float = 0.0232
    yaw_torque_per_thrust_m: float = 0.0383
    drag_kgps: float = 0.25
    rotor_thrust_min_N: float = 0.0
    rotor_thrust_max_N: float = 19.62
    # Eq. 24.
    power_coeff_W: float = 5.8688
    power_exponent: float = 1.4412
    # Safety and limits (Table 2, §4.1).
    v_max_mps: float = 15.0
    d_col_m: float = 1.5
    d_safe_m: float = 3.0
    # Feasibility tolerances (labels.py): the simulator's floating-point noise on a flight's
    # peak speed and smallest separation is ~1e-13; a verdict must not flip on it. A flight is
    # feasible when it keeps d_safe − tol_m and V_max + tol_mps; the NLPs and PSO use the same.
    feasibility_tol_m: float = 1e-6
    feasibility_tol_mps: float = 1e-6
    # The physical envelope (trace_ocp.envelope, README "Bad input"): every UAV state given to
    # trace-ocp (scenario files, the API) has speeds in [0, V_max] and coordinates within
    # ±position_max_m. 1000 km is far beyond any encounter and keeps a coordinate's rounding
    # (position_max_m · 2.2e-16 = 2e-10 m) far below feasibility_tol_m.
    position_max_m: float = 1.0e6
    # The one explicit override of the speed limit: a state a UAV *senses* of the other (the
    # views of decide.py, the noise study of evaluate.py) carries estimation error, so it may
    # exceed V_max by this much (the noise study's σ = 0.3 m/s per axis stays below ~2 m/s).
    sensed_speed_margin_mps: float = 5.0
    # A flight strayed from its reference when its largest distance from it exceeds this
    # (flight.tracking_error_m). Half the margin d_safe − d_col: two UAVs that each stay this
    # close to references keeping d_safe cannot come within d_col.
    tracking_tol_m: float = 0.75
    # Timing (§3.2, Table 2, SPEC.md §1).
    t_col_doe_s: float = 5.0
    mu: float = 0.6
    t2_min_s: float = 0.1
    horizon_s: float = 12.0
    outer_dt_s: float = 0.05
    inner_dt_s: float = 0.01
    # Maneuver bounds (§3.3.2, §5.2.1).
    phi_max_deg: float = 30.0
    psi_max_deg: float = 30.0
    # DoE (§3.2, Table 1, Table 3).
    doe_speed_min_mps: float = 0.1
    doe_n_train: int = 3846
    doe_n_test: int = 425
    # PSO (§4.2).
    pso_particles: int = 20
    pso_iterations: int = 50
    pso_rel_tol: float = 1e-6
    pso: MdpsoSettings = field(default_factory=MdpsoSettings)
    gains: ControllerGains = field(default_factory=ControllerGains)

    def __post_init__(self) -> None:
        _finite_positive(self, (
            "mass_kg", "gravity_mps2", "arm_length_m", "inertia_xx_kgm2", "inertia_yy_kgm2",
            "inertia_zz_kgm2", "yaw_torque_per_thrust_m", "rotor_thrust_max_N", "power_coeff_W",
            "power_exponent", "v_max_mps", "d_col_m", "d_safe_m", "t_col_doe_s", "mu",
            "t2_min_s", "horizon_s", "outer_dt_s", "inner_dt_s", "phi_max_deg", "psi_max_deg",
            "doe_speed_min_mps", "pso_rel_tol", "position_max_m", "tracking_tol_m",
        ))
        _finite_nonnegative(self, ("sensed_speed_margin_mps",))
        _require(self.position_max_m * sys.float_info.epsilon < 1e-6 * self.d_col_m,
                 "position_max_m", "too large: a coordinate's rounding (position_max_m · 2.2e-16) "
                 "must stay below a millionth of d_col_m")
        _finite_nonnegative(self, ("drag_kgps", "rotor_thrust_min_N", "feasibility_tol_m",
                                   "feasibility_tol_mps"))
        _require(self.feasibility_tol_m < 1e-3 * self.d_safe_m, "feasibility_tol_m",
                 "must be below a thousandth of d_safe_m")
        _require(self.feasibility_tol_mps < 1e-3 * self.v_max_mps, "feasibility_tol_mps",
                 "must be below a thousandth of v_max_mps")
        _require(self.rotor_thrust_min_N < self.rotor_thrust_max_N, "rotor_thrust_max_N",
                 "must exceed rotor_thrust_min_N")
        _require(4 * self.rotor_thrust_max_N > self.mass_kg * self.gravity_mps2,
                 "rotor_thrust_max_N", "four rotors at full thrust cannot carry the weight")
        _require(self.d_safe_m >= self.d_col_m, "d_safe_m",
                 f"must be >= d_col_m ({self.d_col_m}), got {self.d_safe_m}")
        _require(self.mu <= 1.0, "mu", f"must lie in (0, 1], got {self.mu}")
        _require(self.t2_min_s < self.mu * self.t_col_doe_s, "t2_min_s",
                 f"must be < mu * t_col_doe_s = {self.mu * self.t_col_doe_s}")
        _require(2 * self.t_col_doe_s - self.t2_min_s < self.horizon_s, "horizon_s",
                 "must exceed the latest maneuver end t4 = 2 t_col - t2_min")
        _require(self.inner_dt_s <= self.outer_dt_s, "inner_dt_s", "must be <= outer_dt_s")
        for name, dt in (("outer_dt_s", self.outer_dt_s), ("inner_dt_s", self.inner_dt_s)):
            steps = self.horizon_s / dt
            _require(abs(steps - round(steps)) < GRID_STEP_TOL, name,
                     "must divide horizon_s exactly")
        ratio = self.outer_dt_s / self.inner_dt_s
        _require(abs(ratio - round(ratio)) < GRID_STEP_TOL, "outer_dt_s",
                 "must be an integer multiple of inner_dt_s")
        _require(self.phi_max_deg < 90.0, "phi_max_deg", "must be < 90 deg")
        _require(self.psi_max_deg < 90.0, "psi_max_deg", "must be < 90 deg")
        _require(self.doe_speed_min_mps < self.v_max_mps, "doe_speed_min_mps",
                 "must be < v_max_mps")
        _positive_ints(self, ("doe_n_train", "doe_n_test", "pso_particles", "pso_iterations"))
        _require(isinstance(self.gains, ControllerGains), "gains",
                 "must be a ControllerGains instance")
        _require(isinstance(self.pso, MdpsoSettings), "pso", "must be an MdpsoSettings instance")

    # Derived quantities: computed, never stored, so they cannot drift from the fields.
    @property
    def weight_N(self) -> float:
        return self.mass_kg * self.gravity_mps2

    @property
    def separation_limit_m(self) -> float:
        """Smallest flown separation that counts as feasible: d_safe less its tolerance."""
        return self.d_safe_m - self.feasibility_tol_m

    @property
    def speed_limit_mps(self) -> float:
        """Largest flown speed that counts as feasible: V_max plus its tolerance."""
        return self.v_max_mps + self.feasibility_tol_mps

    @property
    def sensed_speed_limit_mps(self) -> float:
        """Largest speed accepted in a sensed state of another UAV (decide's views)."""
        return self.speed_limit_mps + self.sensed_speed_margin_mps

    @property
    def t2_max_s(self) -> float:
        """Latest maneuver start μ·t_col for the DoE's t_col (eqs. 15, 19, 28)."""
        return self.mu * self.t_col_doe_s

    @property
    def n_inner_steps(self) -> int:
        return round(self.horizon_s / self.inner_dt_s)

    @property
    def n_outer_steps(self) -> int:
        return round(self.horizon_s / self.outer_dt_s)

    @property
    def inner_per_outer(self) -> int:
        return round(self.outer_dt_s / self.inner_dt_s)

    def for_t_col(self, t_col_s: float) -> TraceConfig:
        """The config of an encounter first seen ``t_col_s`` s before its predicted collision
        (the DoE's first-sight dimension, campaign ``--t-col-range``, docs/campaign.md).

        Why: a maneuver decided at first sight ends at t4 = 2·t3 − t2 (eq. 12, t3 = t_col) and
        needs t4 ≤ t5 − t2_min (:func:`trace_ocp.maneuvers.waypoints.t2_bounds`), so with the
        fixed t5 = ``horizon_s`` = 12 s a collision later than ~6 s has no maneuver window. The
        rule keeps today's time after the collision, ``horizon_s − t_col_doe_s`` (7 s): the
        horizon is max(horizon_s, t_col_s + horizon_s − t_col_doe_s), rounded up to a whole
        number of :data:`FIRST_SIGHT_HORIZON_STEP_S` (1 s, a whole number of ``outer_dt_s``
        steps, the controller's grid; within :data:`GRID_STEP_TOL` of a step counts as on it;
        the coarse step bounds the distinct horizons, hence the NLP builds). For t_col_s ≤
        ``t_col_doe_s`` this is ``self``, unchanged: every label of the fixed-t_col DoE stays
        valid. At 10 s it is 17 s, where t2 ∈ [3.1, 6] s: beyond t_col ≈ 7 s the earliest
        start moves up with t4 ≤ t5 − t2_min (t2 ≥ 2·t_col − t5 + t2_min).

        ``t_col_doe_s`` stays: the two :meth:`__post_init__` constraints on it
        (t2_min < μ·t_col_doe, 2·t_col_doe − t2_min < horizon) only loosen as the horizon
        grows. The longer horizon changes :meth:`digest`, so each distinct horizon has its own
        solver cache entries (IPOPT's NLPs are built per horizon).
        """
        _require(isinstance(t_col_s, numbers.Real) and not isinstance(t_col_s, bool)
                 and math.isfinite(t_col_s) and t_col_s > 0, "t_col_s",
                 f"must be a finite time > 0 s, got {t_col_s!r}")
        needed_s = float(t_col_s) + self.horizon_s - self.t_col_doe_s
        steps = math.ceil(needed_s / self.outer_dt_s - GRID_STEP_TOL)
        if steps <= self.n_outer_steps:
            return self
        per_step = max(1, round(FIRST_SIGHT_HORIZON_STEP_S / self.outer_dt_s))
        steps = -(-steps // per_step) * per_step  # up to a whole horizon step
        return self.replace(horizon_s=steps * self.outer_dt_s)

    def replace(self, **overrides: Any) -> TraceConfig:
        """A validated copy with some fields changed; unknown names raise ``ValueError``."""
        known = {f.name for f in dataclasses.fields(self)}
        for name in overrides:
            _require(name in known, name, "is not a TraceConfig field")
        return dataclasses.replace(self, **overrides)

    def digest(self) -> str:
        """sha256 of the canonical JSON of every field (nested gains and PSO included): the
        config's identity in the campaign store and the solver cache."""
        import hashlib
        import json

        text = json.dumps(dataclasses.asdict(self), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


DEFAULT_CONFIG = TraceConfig()
