"""What both transcriptions hand to IPOPT alike: base options, one solve, its result."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

# Options every transcription starts from; each adds its linear-algebra and Hessian choices.
BASE_IPOPT_OPTIONS: dict[str, Any] = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-8,
    "acceptable_tol": 1e-6,
    "max_iter": 150,
    "linear_solver": "mumps",
    # Every solve starts from a flown seed or from the previous optimum, close to the
    # solution: starting the barrier at 0.1 first walked away from it (8 iterations at μ = 0.1
    # on the head-on problem). 1e-4 cut collocation's median iterations from 28 to 22 on DC
    # problems, with the same optima.
    "mu_init": 1e-4,
    "bound_push": 1e-6,
    "bound_frac": 1e-6,
}


@dataclass
class RawSolve:
    """One IPOPT solve: the decision vector, multipliers and solver statistics."""

    w: np.ndarray
    lam_w: np.ndarray
    lam_g: np.ndarray
    objective_J: float
    status: str
    success: bool
    iterations: int
    wall_s: float


def run_ipopt(solver: Any, objective_scale_J: float = 1.0, **args: Any) -> RawSolve:
    """Call a CasADi IPOPT ``nlpsol`` with ``args`` (x0, p, lbx, …) and collect its result."""
    t0 = time.perf_counter()
    res = solver(**args)
    wall = time.perf_counter() - t0
    stats = solver.stats()
    return RawSolve(w=np.array(res["x"]).ravel(), lam_w=np.array(res["lam_x"]).ravel(),
                    lam_g=np.array(res["lam_g"]).ravel(),
                    objective_J=float(res["f"]) * objective_scale_J,
                    status=str(stats["return_status"]), success=bool(stats["success"]),
                    iterations=int(stats["iter_count"]), wall_s=wall)


def clip_attributes(t2_s: float, attribute: float, t2_bounds: tuple[float, float],
                    attribute_bounds: tuple[float, float]) -> tuple[float, float]:
    """(t2, attribute) of a solution, clipped into their bounds (IPOPT may return values a few
    ulps outside, which maneuvers.plan would refuse)."""
    return (float(np.clip(t2_s, *t2_bounds)), float(np.clip(attribute, *attribute_bounds)))


def constraint_bounds(n_eq: int, n_speed: int, n_sep: int, separation_target_m: float,
                      speed_target_mps: float) -> tuple[np.ndarray, np.ndarray]:
    """(lbg, ubg) for constraints ordered [equalities, |v|² (g1), |Δp|² (g2)], as both
    transcriptions lay them out: g1 ≤ V², g2 ≥ d²."""
    lbg = np.concatenate([np.zeros(n_eq), np.full(n_speed, -np.inf),
                          np.full(n_sep, separation_target_m ** 2)])
    ubg = np.concatenate([np.zeros(n_eq), np.full(n_speed, speed_target_mps ** 2),
                          np.full(n_sep, np.inf)])
    return lbg, ubg
