"""A grid oracle of the bump family (trace_ocp.maneuvers.bump): an optimum independent of IPOPT and
PSO.

1. **Grid.** A full grid over the unit box of (t_peak, t_end, lateral, split)
   (``BumpSettings.oracle_grid`` points per parameter, bounds included) is flown in the
   reference simulator and ranked by constrained dominance (:mod:`trace_ocp.labels`).
2. **Polish on the separation boundary.** For fixed (t_peak, t_end, split) the flown
   separation grows with the lateral amplitude a (the "miss" rule moves the relative path
   straight away from the other UAV) and so does the energy, so the best a is the smallest one
   that keeps d_safe: a*(t_peak, t_end, split), the root of d_min(a) = d_safe found by Brent's
   method (scipy ``brentq``) on single flights, bracketed near the last root and widened to
   [0, lateral_max] when that fails. Nelder–Mead (scipy, derivative-free: nothing is shared
   with IPOPT's finite differences) then minimizes the flown energy increase at a* over the
   three others, from each of the ``oracle_starts`` best distinct grid points (time and split
   cells), with an exact penalty ``oracle_penalty_pct`` per unit of violation (the speed limit;
   or the separation when even lateral_max does not reach d_safe) and per unit of distance
   outside the box.
3. Every flight is a candidate; the answer is the best flown one by constrained dominance, so
   the oracle is feasible when any of its flights is, and the grid still answers where the
   monotonicity that step 2 uses failed.
"""

from __future__ import annotations

import itertools
import time

import numpy as np
from scipy.optimize import brentq, minimize

from trace_ocp.maneuvers.bump import BumpProblem
from trace_ocp.result import ManeuverResult, Status
from trace_ocp.sim.bump import bump_result, energy_increase_pct, outcomes

SOLVER_NAME = "oracle-bump"
# Nelder–Mead's simplex and value tolerances in the unit box and in % of the baseline energy
# (1e-7 % is ~2e-6 J on 2100 J, far below the 0.01 % that is graded).
NM_XATOL = 1e-6
NM_FATOL = 1e-8
# Initial simplex edge (unit box) around each start: about a grid cell.
NM_SIMPLEX_UNIT = 0.05
# Brent's tolerance on the lateral amplitude (m), and the half-width of the first bracket
# around the last root (m): the separation moves ~1 m per metre of amplitude.
ROOT_XTOL_M = 1e-9
BRACKET_M = 0.05


def grid_unit(points: tuple[int, ...]) -> np.ndarray:
    """The full grid (Π points, len(points)) over the unit box, bounds included."""
    axes = [np.linspace(0.0, 1.0, n) for n in points]
    return np.array(list(itertools.product(*axes)))


class _Oracle:
    def __init__(self, problem: BumpProblem) -> None:
        self.problem = problem
        self.flights = 0
        self.best: list = [np.inf, np.inf, None]  # violation, energy, x
        self.last_root_m: float | None = None

    def fly(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(violation, energy, separation) of parameter rows x (B, 4); keeps the best."""
        x = np.atleast_2d(x)
        out = outcomes(self.problem, x)
        self.flights += x.shape[0]
        v, e = out.sort_key(self.problem.config)
        k = int(np.lexsort((e, v))[0])
        if (v[k], e[k]) < (self.best[0], self.best[1]):
            self.best = [float(v[k]), float(e[k]), x[k].copy()]
        return v, e, out.min_separation_m

    def root(self, x: np.ndarray) -> float | None:
        """a*(t_peak, t_end, split) of x (module docstring); None when lateral_max is short."""
        p = self.problem
        target = p.config.d_safe_m
        lo_box, hi_box = p.lower[2], p.upper[2]

        def gap(a: float) -> float:
            row = x.copy()
            row[2] = a
            return float(self.fly(row)[2][0] - target)

        if self.last_root_m is not None:
            lo = max(lo_box, self.last_root_m - BRACKET_M)
            hi = min(hi_box, self.last_root_m + BRACKET_M)
            g_lo, g_hi = gap(lo), gap(hi)
            if g_lo < 0.0 < g_hi:
                self.last_root_m = brentq(gap, lo, hi, xtol=ROOT_XTOL_M)
                return self.last_root_m
        g_lo, g_hi = gap(lo_box), gap(hi_box)
        if g_lo >= 0.0:
            return lo_box
        if g_hi < 0.0:
            return None
        self.last_root_m = brentq(gap, lo_box, hi_box, xtol=ROOT_XTOL_M)
        return self.last_root_m

    def reduced(self, w: np.ndarray) -> float:
        """Penalized flown energy increase (%) at a* of unit (t_peak, t_end, split) w."""
        p, s = self.problem, self.problem.settings
        wc = np.clip(w, 0.0, 1.0)
        outside = s.oracle_penalty_pct * float(np.sum(np.abs(w - wc)))
        x = p.physical(np.array([wc[0], wc[1], 0.0, wc[2]]))[0]
        a = self.root(x)
        if a is None:
            x[2] = p.upper[2]
        else:
            x[2] = a
        v, e, _ = self.fly(x)
        if not np.isfinite(v[0]):
            return float("inf")
        return float(energy_increase_pct(p, e[0])) + s.oracle_penalty_pct * float(v[0]) \
            + outside


def solve_bump_oracle(problem: BumpProblem) -> ManeuverResult:
    """The grid oracle of one bump problem (module docstring)."""
    if not isinstance(problem, BumpProblem):
        raise ValueError(f"problem: must be a BumpProblem, got {type(problem).__name__}")
    start = time.perf_counter()
    s = problem.settings
    oracle = _Oracle(problem)
    grid = grid_unit(s.oracle_grid)
    viol, energy, _ = oracle.fly(problem.physical(grid))
    order = np.lexsort((energy, viol))
    # Starts: the best grid points of distinct (t_peak, t_end, split) cells.
    starts: list[np.ndarray] = []
    for k in order:
        w = grid[k][[0, 1, 3]]
        if not any(np.array_equal(w, u) for u in starts):
            starts.append(w)
        if len(starts) == s.oracle_starts:
            break
    iterations, all_converged = 0, True
    for w0 in starts:
        oracle.last_root_m = None
        simplex = np.vstack([w0, w0 + NM_SIMPLEX_UNIT * np.eye(w0.size)])
        res = minimize(oracle.reduced, w0, method="Nelder-Mead",
                       options={"initial_simplex": simplex, "xatol": NM_XATOL,
                                "fatol": NM_FATOL, "maxfev": s.oracle_max_evals})
        iterations += int(res.nit)
        all_converged &= bool(res.success)
    status = Status.SOLVE_SUCCEEDED if all_converged else Status.MAXIMUM_ITERATIONS_EXCEEDED
    return bump_result(problem, SOLVER_NAME, oracle.best[2], status, iterations,
                       oracle.flights, time.perf_counter() - start)
