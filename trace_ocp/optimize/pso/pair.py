"""The paper's baseline optimizer: MDPSO on one reciprocal maneuver (§3.3.3, §4.2).

Problem (eqs. 13–15 for SC, 17–19 for DC, 26–28 for AC): minimize the executed energy of both
UAVs over (t2, attribute) in the box of :func:`~trace_ocp.maneuvers.waypoints.t2_bounds` ×
:func:`~trace_ocp.maneuvers.waypoints.attribute_bounds`, subject to separation ≥ d_safe and speed ≤
V_max.
Every candidate is flown in the reference simulator; one swarm iteration is one batch.

Algorithm: the continuous part of MDPSO (Chowdhury, Tong, Messac, Zhang 2013, "A mixed-discrete
particle swarm optimization algorithm with explicit diversity-preservation", Struct. Multidisc.
Optim. 47:367–388), on variables scaled to the unit box. With r1, r2, r3 ~ U(0, 1) drawn per
particle and per component,

    V_i ← α V_i + β_l r1 (P_i − X_i) + β_g r2 (P_g − X_i) + γ_c r3 (X_i − P_g)
    X_i ← X_i + V_i

P_i the personal best, P_g the global best. The last term is MDPSO's explicit diversity
preservation: a repulsion away from the global best whose coefficient grows as the swarm's
diversity falls,

    γ_c = γ_c0 · exp(−D_c² / (2 σ_c²)),   σ_c = 1/√(2π)   (so γ_c = γ_c0 at D_c = 0),

D_c ∈ [0, 1] the continuous diversity metric: the geometric mean over the variables of the
extent of the swarm (max − min of the particles' scaled positions), i.e. the n-th root of the
swarm's bounding-box volume as a fraction of the design box. Sources and what is our reading:
the update of the first three terms and the existence of a fourth term "r3 γ_c" on the velocity
are in the MDPSO authors' own summary (Tong, Chowdhury, Messac, AIAA Aviation 2015 slides); the
abstract of Chowdhury et al. 2013 says the diversity measure drives "a dynamic repulsion away
from the best global solution". The exact form of the repulsion vector, the Gaussian law of γ_c
and the metric D_c (MDPSO measures it on a "fractional domain" around the global best) are our
reading — the paper's body could not be consulted — and are documented here as choices.
Constants: α = 0.5, β_l = β_g = 1.4 (MDPSO's published settings as we recall them), γ_c0 = 0.5
(our choice; see :class:`trace_ocp.config.MdpsoSettings`). On 20 DoE encounters
γ_c0 ∈ {0, 0.5, 1} gave the same optima to 1e-5 relative: with 2 variables and 1000 flights the
repulsion changes the path of the swarm, not where it ends. Repelling from the global best is the
source's wording; a repulsion from the swarm centre would be a different algorithm.

Constraints: personal and global bests are ranked by constrained dominance
(:mod:`trace_ocp.labels`), MDPSO's constraint handling (Deb's feasibility rules): a new position
replaces the personal best only when it strictly dominates it; the global best is the best
personal best, ties to the lowest particle index.

Bounds: a component that leaves the unit box is put on the bound and its velocity component is
zeroed (absorbing wall), so every flown candidate is inside the bounds. Known weakness: when the
global best sits on a bound and the whole swarm has been absorbed there, that component has no
spread left (D_c = 0) and the repulsion (X_i − P_g) is zero in it; seen on infeasible SC problems
whose least-violation point is δV = 0 while a second, better basin lies at δV_max.

Counting: iteration 1 flies the initial swarm (uniform in the box, zero velocity); every later
iteration is one update and one batch. ``pso_iterations`` = 50 with 20 particles is 1000 flights.

Termination (MATLAB ``particleswarm``'s stall rule, which the paper's "relative termination
tolerance of 1e-6 on the objective" follows): after iteration k > W (W = ``stall_iterations``,
MATLAB's default 20), stop when

    |f(k − W) − f(k)| / max(1, |f(k)|) < pso_rel_tol

for the global best's energy f, and, if the best is still infeasible, the same holds for its
violation; otherwise stop at ``pso_iterations``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from trace_ocp import labels
from trace_ocp.config import DEFAULT_CONFIG, MdpsoSettings, TraceConfig
from trace_ocp.maneuvers.waypoints import (
    ReciprocalProblem,
    Strategy,
    plan_problem,
    reciprocal_problem,
)
from trace_ocp.result import ManeuverResult, Status
from trace_ocp.sim.flight import fly_plan

# The stall rule held / the iteration budget ran out (trace_ocp.result.Status's words).
STATUS_CONVERGED = Status.SOLVE_SUCCEEDED
STATUS_MAX_ITERATIONS = Status.MAXIMUM_ITERATIONS_EXCEEDED
N_VARIABLES = 2  # (t2, attribute)
# σ_c of the diversity coefficient's Gaussian: 1/√(2π) makes γ_c = γ_c0 at zero diversity.
DIVERSITY_SIGMA = 1.0 / math.sqrt(2.0 * math.pi)


@dataclass(frozen=True, eq=False)
class PsoResult:
    """Best maneuver found and how it was found; all figures from the reference simulator.

    ``energy_J``, ``max_speed_mps`` (2,) per UAV in designation order; ``history``,
    ``violation_history`` and ``diversity_history`` (iterations,) give the global best's total
    energy (J), its violation and the swarm's D_c after each iteration. ``swarm_t2_s`` and
    ``swarm_attribute`` (iterations, particles) are the flown candidates when recorded.
    """

    strategy: Strategy
    t2_s: float
    attribute: float
    energy_J: np.ndarray
    min_separation_m: float
    max_speed_mps: np.ndarray
    feasible: bool
    violation: float
    iterations: int
    evaluations: int
    wall_s: float
    status: str
    seed: int
    history: np.ndarray
    violation_history: np.ndarray
    diversity_history: np.ndarray
    swarm_t2_s: np.ndarray | None = None
    swarm_attribute: np.ndarray | None = None

    @property
    def total_energy_J(self) -> float:
        return float(np.sum(self.energy_J))

    def outcome(self) -> labels.Outcome:
        """The result as a :class:`~trace_ocp.labels.Outcome` (for :func:`labels.label`)."""
        return labels.Outcome(self.total_energy_J, self.min_separation_m,
                              float(np.max(self.max_speed_mps)))

    def result(self) -> ManeuverResult:
        """The common result type of every optimizer."""
        return ManeuverResult(self.strategy, "pso", self.t2_s, self.attribute,
                              self.total_energy_J, self.min_separation_m,
                              float(np.max(self.max_speed_mps)), self.status,
                              self.status == STATUS_CONVERGED, self.iterations,
                              self.evaluations, self.wall_s, 0.0, {"seed": self.seed})


def diversity_metric(unit_positions: np.ndarray) -> float:
    """D_c of a swarm in the unit box (P, n): the n-th root of its bounding-box volume."""
    span = unit_positions.max(axis=0) - unit_positions.min(axis=0)
    return float(np.prod(span) ** (1.0 / span.size))


def diversity_coefficient(d_c: float, gain: float) -> float:
    """γ_c = γ_c0 · exp(−D_c²/(2σ_c²)) (module docstring)."""
    return gain * math.exp(-d_c * d_c / (2.0 * DIVERSITY_SIGMA**2))


def swarm_step(x: np.ndarray, vel: np.ndarray, best_x: np.ndarray, g: int, gamma: float,
               settings: MdpsoSettings, rng: np.random.Generator
               ) -> tuple[np.ndarray, np.ndarray]:
    """One update of the continuous variables (module docstring): the velocity with the
    personal-best, global-best and diversity-repulsion terms (r1, r2, r3 drawn per particle
    and component), the move, and the absorbing walls of the unit box. Returns (x, vel)."""
    r1, r2, r3 = rng.random((3, *x.shape))
    g_x = best_x[g]
    vel = (settings.inertia * vel + settings.cognitive * r1 * (best_x - x)
           + settings.social * r2 * (g_x - x) + gamma * r3 * (x - g_x))
    x = x + vel
    outside = (x < 0.0) | (x > 1.0)
    vel[outside] = 0.0
    return np.clip(x, 0.0, 1.0), vel


def _settings(config: TraceConfig, settings: MdpsoSettings | None) -> MdpsoSettings:
    """The swarm's settings (``config.pso`` unless given), type-checked with the config."""
    if not isinstance(config, TraceConfig):
        raise ValueError(f"config: must be a TraceConfig, got {type(config).__name__}")
    if settings is None:
        settings = config.pso
    if not isinstance(settings, MdpsoSettings):
        raise ValueError(f"settings: must be an MdpsoSettings, got {type(settings).__name__}")
    return settings


def _seed(seed: object) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: must be a non-negative integer, got {seed!r}")
    return int(seed)


def _triple(energy: np.ndarray, sep: np.ndarray, speed: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-UAV simulator arrays → (total energy, separation, max speed) of each candidate."""
    return energy.sum(axis=-1), sep, speed.max(axis=-1)


def _stalled(energy: list[float], viol: list[float], window: int, tol: float) -> bool:
    if len(energy) <= window:
        return False

    def rel_change(series: list[float]) -> float:
        old, new = series[-1 - window], series[-1]
        if old == new:  # also inf == inf: no change
            return 0.0
        return abs(old - new) / max(1.0, abs(new))

    if rel_change(energy) >= tol:
        return False
    return viol[-1] == 0.0 or rel_change(viol) < tol


# The stall rule of the module docstring, public for the other swarms (trace_ocp.optimize.pso.bump).
stalled = _stalled


def _fly_unit(problem: ReciprocalProblem, unit: np.ndarray, config: TraceConfig
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fly unit-box candidates (P, 2) of ``problem`` as one unrecorded batch: (per-UAV
    energies, separations, per-UAV peak speeds, the physical (t2, attribute) points)."""
    lower = np.array([problem.t2_bounds[0], problem.attribute_bounds[0]])
    upper = np.array([problem.t2_bounds[1], problem.attribute_bounds[1]])
    x = np.clip(lower + unit * (upper - lower), lower, upper)
    # The problem's states were validated once (reciprocal_problem); a batch checks (t2, a).
    flight = fly_plan(plan_problem(problem, x[:, 0], x[:, 1], config), config, record=False)
    return (np.asarray(flight.energy_J, dtype=float),
            np.asarray(flight.min_separation_m, dtype=float),
            np.asarray(flight.max_speed_mps, dtype=float), x)


def solve_pso(positions_m: object, velocities_mps: object, t_col_s: float,
              strategy: Strategy | str, config: TraceConfig = DEFAULT_CONFIG, *,
              seed: int = 0, settings: MdpsoSettings | None = None,
              record_swarm: bool = False) -> PsoResult:
    """Optimize (t2, attribute) of one two-UAV maneuver with MDPSO (module docstring).

    ``positions_m``, ``velocities_mps``: (2, dim) at t1 = 0 in designation order (UAV-A first);
    ``t_col_s`` the predicted collision time (eq. 4); ``strategy`` "SC", "DC" or "AC". The
    attribute is δV (m/s), φ (rad) or ψ (rad). Fully deterministic for a given ``seed``.
    """
    problem = reciprocal_problem(positions_m, velocities_mps, t_col_s, strategy, config)
    return solve_pso_problem(problem, config, seed=seed, settings=settings,
                             record_swarm=record_swarm)


def solve_pso_problem(problem: ReciprocalProblem, config: TraceConfig = DEFAULT_CONFIG, *,
                      seed: int = 0, settings: MdpsoSettings | None = None,
                      record_swarm: bool = False) -> PsoResult:
    """:func:`solve_pso` of a validated problem (its states are not checked again)."""
    start = time.perf_counter()
    settings = _settings(config, settings)
    seed = _seed(seed)
    n_particles, n_iterations = config.pso_particles, config.pso_iterations
    rng = np.random.default_rng(seed)

    x = rng.random((n_particles, N_VARIABLES))
    vel = np.zeros_like(x)
    energy, sep, speed, phys = _fly_unit(problem, x, config)
    # Copies: the bests are updated in place and must not alias the recorded swarm.
    best_x, best_phys = x.copy(), phys.copy()
    best_energy, best_sep, best_speed = energy.copy(), sep.copy(), speed.copy()
    swarm = [phys] if record_swarm else []

    def global_best() -> int:
        return labels.best_index(*_triple(best_energy, best_sep, best_speed), config)

    def record(g: int, x: np.ndarray) -> None:
        e, d, s = _triple(best_energy[g], best_sep[g], best_speed[g])
        energy_hist.append(float(e))
        viol_hist.append(float(labels.violation(e, d, s, config)))
        div_hist.append(diversity_metric(x))

    energy_hist: list[float] = []
    viol_hist: list[float] = []
    div_hist: list[float] = []
    g = global_best()
    record(g, x)
    iterations, status = 1, STATUS_MAX_ITERATIONS
    while iterations < n_iterations:
        gamma = diversity_coefficient(div_hist[-1], settings.diversity_gain)
        x, vel = swarm_step(x, vel, best_x, g, gamma, settings, rng)
        energy, sep, speed, phys = _fly_unit(problem, x, config)
        if record_swarm:
            swarm.append(phys)
        better = labels.dominates_array(_triple(energy, sep, speed),
                                        _triple(best_energy, best_sep, best_speed), config)
        best_x[better], best_phys[better] = x[better], phys[better]
        best_energy[better], best_sep[better] = energy[better], sep[better]
        best_speed[better] = speed[better]
        g = global_best()
        iterations += 1
        record(g, x)
        if _stalled(energy_hist, viol_hist, settings.stall_iterations, config.pso_rel_tol):
            status = STATUS_CONVERGED
            break

    arrays = [best_energy[g].copy(), best_speed[g].copy(), np.array(energy_hist),
              np.array(viol_hist), np.array(div_hist)]
    if record_swarm:
        swarm_arr = np.stack(swarm)
        arrays += [swarm_arr[..., 0].copy(), swarm_arr[..., 1].copy()]
    for arr in arrays:
        arr.flags.writeable = False
    return PsoResult(
        strategy=problem.strategy, t2_s=float(best_phys[g, 0]), attribute=float(best_phys[g, 1]),
        energy_J=arrays[0], min_separation_m=float(best_sep[g]), max_speed_mps=arrays[1],
        feasible=viol_hist[-1] == 0.0, violation=viol_hist[-1], iterations=iterations,
        evaluations=iterations * n_particles, wall_s=time.perf_counter() - start,
        status=status, seed=seed, history=arrays[2], violation_history=arrays[3],
        diversity_history=arrays[4], swarm_t2_s=arrays[5] if record_swarm else None,
        swarm_attribute=arrays[6] if record_swarm else None)
