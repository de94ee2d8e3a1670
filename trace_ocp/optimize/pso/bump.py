"""The paper's PSO on the bump family (trace_ocp.maneuvers.bump), for comparison with IPOPT.

The swarm is :mod:`trace_ocp.optimize.pso.pair`'s, unchanged: the continuous MDPSO update
(:func:`~trace_ocp.optimize.pso.pair.swarm_step`, diversity repulsion
:func:`~trace_ocp.optimize.pso.pair.diversity_coefficient`
of :func:`~trace_ocp.optimize.pso.pair.diversity_metric`), the paper's settings
(``config.pso_particles`` = 20
particles, ``config.pso_iterations`` = 50 iterations, relative tolerance ``config.pso_rel_tol``
= 1e-6 with the stall rule :func:`~trace_ocp.optimize.pso.pair.stalled`), personal and global bests
by
constrained dominance (:mod:`trace_ocp.labels`). Only the variables differ: the four bump
parameters in the unit box, every candidate flown (:func:`trace_ocp.sim.bump.outcomes`), one
swarm
iteration one batch. Deterministic for a given seed.
"""

from __future__ import annotations

import time

import numpy as np

from trace_ocp import labels
from trace_ocp.maneuvers.bump import N_PARAMS, BumpProblem
from trace_ocp.optimize.pso.pair import (
    STATUS_CONVERGED,
    STATUS_MAX_ITERATIONS,
    diversity_coefficient,
    diversity_metric,
    stalled,
    swarm_step,
)
from trace_ocp.result import ManeuverResult
from trace_ocp.sim.bump import bump_result, outcomes

SOLVER_NAME = "pso-bump"


def solve_bump_pso(problem: BumpProblem, seed: int = 0) -> ManeuverResult:
    """MDPSO over (t_peak, t_end, lateral, split) of one bump problem (module docstring)."""
    if not isinstance(problem, BumpProblem):
        raise ValueError(f"problem: must be a BumpProblem, got {type(problem).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: must be a non-negative integer, got {seed!r}")
    start = time.perf_counter()
    cfg = problem.config
    settings = cfg.pso
    rng = np.random.default_rng(int(seed))

    def fly(unit: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        out = outcomes(problem, problem.physical(unit))
        return out.energy_J, out.min_separation_m, out.max_speed_mps

    x = rng.random((cfg.pso_particles, N_PARAMS))
    vel = np.zeros_like(x)
    best_x = x.copy()
    best = [a.copy() for a in fly(x)]
    flights = x.shape[0]

    def record(g: int) -> None:
        e, d, s = (a[g] for a in best)
        energy_hist.append(float(e))
        viol_hist.append(float(labels.violation(e, d, s, cfg)))

    energy_hist: list[float] = []
    viol_hist: list[float] = []
    g = labels.best_index(*best, config=cfg)
    record(g)
    iterations, status = 1, STATUS_MAX_ITERATIONS
    while iterations < cfg.pso_iterations:
        gamma = diversity_coefficient(diversity_metric(x), settings.diversity_gain)
        x, vel = swarm_step(x, vel, best_x, g, gamma, settings, rng)
        new = fly(x)
        flights += x.shape[0]
        better = labels.dominates_array(new, tuple(best), cfg)
        best_x[better] = x[better]
        for b, n in zip(best, new, strict=True):
            b[better] = n[better]
        g = labels.best_index(*best, config=cfg)
        iterations += 1
        record(g)
        if stalled(energy_hist, viol_hist, settings.stall_iterations, cfg.pso_rel_tol):
            status = STATUS_CONVERGED
            break
    xg = problem.physical(best_x[g])[0]
    return bump_result(problem, SOLVER_NAME, xg, status, iterations, flights,
                       time.perf_counter() - start)
