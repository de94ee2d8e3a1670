"""The paper's baseline on the N-UAV mixed maneuver: mixed-discrete PSO (MDPSO, §4.2, §5.2.2).

Design variables (the paper's five per UAV, §5.2.2): for each maneuvering UAV i the strategy
s_i ∈ {SC, DC} (discrete), t2_SC,i and δV_i (used when s_i = SC), t2_DC,i and φ_i (used when
s_i = DC), bounds eq. 31 / Table 4 (:class:`trace_ocp.maneuvers.mixed.MixedProblem`). Objective and
constraints are the enumeration's (eqs. 29–30): total flown energy, constrained dominance on
(energy, min separation over all pairs, max speed) (:mod:`trace_ocp.labels`).

Algorithm: the continuous update, the continuous diversity preservation, the absorbing walls
and the stall rule are :mod:`trace_ocp.optimize.pso.pair`'s (same coefficients, ``config.pso``) on
the 5·M
unit-scaled variables. The discrete variable is handled as in MDPSO (Chowdhury et al. 2013):
it moves with the continuous update in a relaxed coordinate x ∈ [0, 1] and is rounded to the
nearest discrete value (x < 0.5: SC, else DC); its diversity is preserved by re-drawing. With
the discrete diversity D_d ∈ [0, 1] (per UAV, 2·min(p, 1 − p) for p the swarm's fraction on
DC, averaged over the UAVs), every particle but the global best mirrors a UAV's relaxed
coordinate (x → 1 − x, i.e. flips its strategy) with probability
γ_d · exp(−D_d² / (2σ_c²)), γ_d = ``MixedSettings.discrete_diversity_gain``. The flip rule and
D_d are our reading of MDPSO's discrete diversity preservation, documented as a choice.

Flights: every candidate is flown with all N UAVs in one reference-simulator batch (one swarm
iteration, unrecorded); ``flights`` counts M single-UAV flights per candidate so that it
compares with the enumeration's count. Budget: ``config.pso_particles`` ×
``config.pso_iterations`` (the paper's 20 × 50), unless ``particles``/``iterations`` override.
"""

from __future__ import annotations

import math
import time

import numpy as np

from trace_ocp import labels
from trace_ocp.config import DEFAULT_MIXED_SETTINGS, MixedSettings
from trace_ocp.maneuvers.mixed import (
    MIXED_STRATEGIES,
    MixedAssignment,
    MixedProblem,
    code_of,
    plan_batch,
)
from trace_ocp.optimize.pso.pair import (
    DIVERSITY_SIGMA,
    STATUS_CONVERGED,
    STATUS_MAX_ITERATIONS,
    _stalled,
    diversity_coefficient,
    diversity_metric,
    swarm_step,
)
from trace_ocp.result import ManeuverResult
from trace_ocp.sim.mixed import fly_plans, mixed_result, outcomes_of_flight

SOLVER_NAME = "mdpso"
VARIABLES_PER_UAV = 5  # s, t2_SC, δV, t2_DC, φ (§5.2.2)
DISCRETE_THRESHOLD = 0.5  # relaxed coordinate below: SC, at or above: DC


def _positive_int(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}: must be a positive integer, got {value!r}")
    return int(value)


def discrete_diversity(bits: np.ndarray) -> float:
    """D_d of a swarm's strategy bits (P, M): mean over UAVs of 2·min(p, 1 − p)."""
    p = bits.mean(axis=0)
    return float(np.mean(2.0 * np.minimum(p, 1.0 - p))) if bits.size else 0.0


class _Swarm:
    """Unit-box coordinates (P, 5M) → (codes, t2, attribute) (P, N) of the problem, flown;
    ``pinned`` holds every strategy coordinate at one value (one strategy allowed)."""

    def __init__(self, problem: MixedProblem, pinned: float | None = None) -> None:
        self.problem = problem
        self.moving = problem.moving_index
        self.pinned = pinned
        self.cols = np.arange(self.moving.size) * VARIABLES_PER_UAV
        self.flights = 0
        sc, dc = code_of(MIXED_STRATEGIES[0]), code_of(MIXED_STRATEGIES[1])
        lo_sc, hi_sc = problem.lower_upper(np.full(problem.n_uavs, sc))
        lo_dc, hi_dc = problem.lower_upper(np.full(problem.n_uavs, dc))
        self.lo = np.stack([lo_sc[self.moving], lo_dc[self.moving]])  # (2, M, 2)
        self.hi = np.stack([hi_sc[self.moving], hi_dc[self.moving]])

    def bits(self, x: np.ndarray) -> np.ndarray:
        return (x[:, 0::VARIABLES_PER_UAV] >= DISCRETE_THRESHOLD).astype(np.int64)

    def decode(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n_p, n = x.shape[0], self.problem.n_uavs
        bits = self.bits(x)  # (P, M)
        cont = x.reshape(n_p, -1, VARIABLES_PER_UAV)[:, :, 1:].reshape(n_p, -1, 2, 2)
        chosen = np.take_along_axis(cont, bits[:, :, None, None], axis=2)[:, :, 0]  # (P, M, 2)
        lo = self.lo[bits, np.arange(self.moving.size)]  # (P, M, 2)
        hi = self.hi[bits, np.arange(self.moving.size)]
        phys = np.clip(lo + chosen * (hi - lo), lo, hi)
        codes = np.tile(self.problem.straight_assignment_codes(), (n_p, 1))
        t2, attr = np.zeros((n_p, n)), np.zeros((n_p, n))
        codes[:, self.moving] = bits
        t2[:, self.moving], attr[:, self.moving] = phys[..., 0], phys[..., 1]
        return codes, t2, attr

    def fly(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(total energy, min separation, max speed) (P,) of coordinates x (P, 5M), each
        candidate flown with all N UAVs in one call (pins x's strategy coordinates)."""
        if self.pinned is not None:
            x[:, self.cols] = self.pinned
        codes, t2, attr = self.decode(x)
        out = outcomes_of_flight(fly_plans(self.problem, plan_batch(self.problem, codes, t2,
                                                                    attr)), self.problem)
        self.flights += out.flights
        return out.totals()


def _check(problem: MixedProblem, settings: MixedSettings, seed: object,
           allowed: tuple[int, ...]) -> tuple[int, ...]:
    """Refuse what MDPSO cannot run (``ValueError`` naming it); the allowed codes, sorted."""
    if not isinstance(settings, MixedSettings):
        raise ValueError(f"settings: must be a MixedSettings, got {type(settings).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: must be a non-negative integer, got {seed!r}")
    if problem.moving_index.size == 0:
        raise ValueError("uavs: no collision is predicted within the horizon, so there is "
                         "nothing to avoid")
    allowed = tuple(sorted(set(allowed)))
    if not allowed or any(a not in range(len(MIXED_STRATEGIES)) for a in allowed):
        raise ValueError(f"allowed: must be a non-empty subset of "
                         f"{tuple(range(len(MIXED_STRATEGIES)))}, got {allowed!r}")
    return allowed


def solve_mdpso(problem: MixedProblem, *, seed: int = 0,
                settings: MixedSettings = DEFAULT_MIXED_SETTINGS,
                particles: int | None = None, iterations: int | None = None,
                allowed: tuple[int, ...] = (0, 1)) -> ManeuverResult:
    """MDPSO on the mixed maneuver of ``problem`` (module docstring); deterministic per seed.
    ``allowed`` restricts the strategies (codes of
    :data:`~trace_ocp.maneuvers.mixed.MIXED_STRATEGIES`):
    with one, the discrete coordinate is pinned to it."""
    start = time.perf_counter()
    allowed = _check(problem, settings, seed, allowed)
    original = problem
    order = problem.canonical_order()  # the UAV order does not change the swarm
    problem = problem.permuted(order)
    cfg = problem.config
    pso = cfg.pso
    n_particles = _positive_int("particles", cfg.pso_particles if particles is None
                                else particles)
    n_iterations = _positive_int("iterations", cfg.pso_iterations if iterations is None
                                 else iterations)
    m = problem.moving_index.size
    # One strategy only: the relaxed coordinate is held at it (0.25 SC, 0.75 DC).
    swarm = _Swarm(problem, None if len(allowed) > 1 else 0.25 + 0.5 * allowed[0])
    cols = swarm.cols
    rng = np.random.default_rng(int(seed))
    x = rng.random((n_particles, VARIABLES_PER_UAV * m))
    vel = np.zeros_like(x)
    energy, sep, speed = swarm.fly(x)
    best_x = x.copy()
    best = [energy.copy(), sep.copy(), speed.copy()]
    energy_hist: list[float] = []
    viol_hist: list[float] = []

    def global_best() -> int:
        return labels.best_index(*best, cfg)

    def record(g: int) -> None:
        energy_hist.append(float(best[0][g]))
        viol_hist.append(float(labels.violation(best[0][g], best[1][g], best[2][g], cfg)))

    g = global_best()
    record(g)
    done, status = 1, STATUS_MAX_ITERATIONS
    while done < n_iterations:
        gamma = diversity_coefficient(diversity_metric(x), pso.diversity_gain)
        x, vel = swarm_step(x, vel, best_x, g, gamma, pso, rng)
        # Discrete diversity preservation: mirror a strategy coordinate (flip SC <-> DC).
        p_flip = settings.discrete_diversity_gain * math.exp(
            -discrete_diversity(swarm.bits(x)) ** 2 / (2.0 * DIVERSITY_SIGMA ** 2))
        flip = rng.random((n_particles, m)) < p_flip
        flip[g] = False
        x[:, cols] = np.where(flip, 1.0 - x[:, cols], x[:, cols])
        energy, sep, speed = swarm.fly(x)
        better = labels.dominates_array((energy, sep, speed), tuple(best), cfg)
        best_x[better] = x[better]
        for arr, new in zip(best, (energy, sep, speed), strict=True):
            arr[better] = new[better]
        g = global_best()
        done += 1
        record(g)
        if _stalled(energy_hist, viol_hist, pso.stall_iterations, cfg.pso_rel_tol):
            status = STATUS_CONVERGED
            break
    codes, t2, attr = swarm.decode(best_x[g][None])
    assignment = MixedAssignment.from_arrays(codes[0], t2[0], attr[0])
    assignment = assignment.permuted(np.argsort(order))
    return mixed_result(original, SOLVER_NAME, assignment, status, swarm.flights,
                        time.perf_counter() - start,
                        {"seed": int(seed), "iterations": done, "particles": n_particles},
                        iterations=done)
