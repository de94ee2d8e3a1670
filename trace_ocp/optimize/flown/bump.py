"""IPOPT on the bump family (trace_ocp.maneuvers.bump) over the flown simulator.

Transcription: IPOPT over the flights (:mod:`trace_ocp.optimize.flown.base`, as the mixed maneuver's
fallback). The NLP's variables are the four bump parameters scaled to the unit box
z ∈ [0, 1]⁴ (t_peak, t_end, lateral, split); f(z) is the flown energy increase in percent of
the straight flights (eq. 25), g(z) the flown separation and speed margins scaled by d_safe
and V_max,

    g_sep = (d_min − d_safe − margin)/d_safe ≥ 0,
    g_speed,u = (V_max − margin − |v|_max,u)/V_max ≥ 0,

each evaluated by one flight in the reference simulator through a ``casadi.Callback`` whose
Jacobian is a finite difference in z (one batched call of 5 flights forward, 9 central). The
optimum is therefore the *flown* optimum, not a model's, and nothing needs re-flying. The
margins keep IPOPT's constraint tolerance from leaving the flown point a hair infeasible.

Warm start: ``seed_points`` Latin-hypercube points of the box are flown in one batch; IPOPT
starts from the best by constrained dominance (:mod:`trace_ocp.labels`), then from the next
``ipopt_starts − 1``. The answer is the best flown point of all (every IPOPT trial and every
seed is a flown candidate), so IPOPT can only improve on its seed.

Exact gradients through a CasADi expression were not tried for this family (docs/maneuvers.md):
the reference is analytic, but the objective is the flown energy through the PID and 6-DoF
loop, and the CasADi model of that loop (the collocation NLP) costs about as much per problem
on two parameters as this NLP on four, with an optimum that must be re-flown.
"""

from __future__ import annotations

import time
from typing import Any

import casadi as ca
import numpy as np

from trace_ocp.maneuvers.bump import N_PARAMS, BumpProblem
from trace_ocp.optimize.flown.base import FlownNlp, flown_solver
from trace_ocp.optimize.flown.mixed import latin_hypercube
from trace_ocp.result import ManeuverResult, best_status
from trace_ocp.sim.bump import bump_result, energy_increase_pct, outcomes

SOLVER_NAME = "ipopt-bump"


class BumpNlp(FlownNlp):
    """The flown bump NLP (module docstring) on the unit box, and the best flown point seen."""

    n_x = N_PARAMS
    n_g = 3  # separation, speed of each UAV

    def __init__(self, problem: BumpProblem) -> None:
        super().__init__()
        self.problem = problem
        self.settings = problem.settings
        self.fd_step_unit = self.settings.fd_step_unit
        self.fd_central = self.settings.fd_central
        self.flights = 0
        self.best: tuple[float, float, np.ndarray] | None = None  # (violation, energy, z)

    def offer(self, z: np.ndarray, viol: np.ndarray, energy: np.ndarray) -> None:
        """Keep the best of flown unit points z (B, 4) by constrained dominance."""
        k = int(np.lexsort((energy, viol))[0])
        if self.best is None or (viol[k], energy[k]) < self.best[:2]:
            self.best = (float(viol[k]), float(energy[k]), np.array(z[k], dtype=float))

    def fly(self, z: np.ndarray) -> np.ndarray:
        """[f; g] rows (B, 1 + n_g) of unit points z (B, 4); NaN where control was lost (IPOPT
        backs off a NaN trial)."""
        zc = np.clip(np.atleast_2d(z), 0.0, 1.0)
        cfg, s = self.problem.config, self.settings
        out = outcomes(self.problem, self.problem.physical(zc))
        self.flights += zc.shape[0]
        f = energy_increase_pct(self.problem, out.energy_J)
        g_sep = (out.min_separation_m - cfg.d_safe_m - s.separation_margin_m) / cfg.d_safe_m
        g_speed = (cfg.v_max_mps - s.speed_margin_mps - out.uav_speed_mps) / cfg.v_max_mps
        rows = np.column_stack([f, g_sep, g_speed])
        rows[out.lost_control] = np.nan
        self.offer(zc, *out.sort_key(cfg))
        return rows


def _solver(nlp: BumpNlp) -> tuple[ca.Function, Any]:
    s = nlp.settings
    return flown_solver("bump", nlp, {
        "max_iter": s.ipopt_max_iter, "tol": s.ipopt_tol,
        "acceptable_tol": s.ipopt_acceptable_tol, "acceptable_iter": s.ipopt_acceptable_iter})


def solve_bump_ipopt(problem: BumpProblem) -> ManeuverResult:
    """IPOPT on the flown bump NLP (module docstring), warm-started from a flown seed batch."""
    if not isinstance(problem, BumpProblem):
        raise ValueError(f"problem: must be a BumpProblem, got {type(problem).__name__}")
    start = time.perf_counter()
    s = problem.settings
    nlp = BumpNlp(problem)
    seeds = latin_hypercube(s.seed_points, N_PARAMS, s.seed)
    seed_out = outcomes(problem, problem.physical(seeds))
    nlp.flights += seeds.shape[0]
    viol, energy = seed_out.sort_key(problem.config)
    nlp.offer(seeds, viol, energy)
    order = np.lexsort((energy, viol))
    solver, _keep = _solver(nlp)
    statuses, iterations = [], 0
    for rank in range(min(s.ipopt_starts, seeds.shape[0])):
        solver(x0=seeds[order[rank]], lbx=0.0, ubx=1.0, lbg=0.0, ubg=np.inf)
        stats = solver.stats()
        statuses.append(str(stats.get("return_status", "unknown")))
        iterations += int(stats.get("iter_count", 0))
    assert nlp.best is not None
    x = problem.physical(nlp.best[2])[0]
    flights = nlp.flights
    # The answer is the best flown point of every start and seed: converged when one start
    # converged (result.best_status). The reported flight is flown once more, recorded
    # (deterministic: the best seen, bit for bit), and the report reads it.
    return bump_result(problem, SOLVER_NAME, x, best_status(statuses), iterations, flights,
                       time.perf_counter() - start)
