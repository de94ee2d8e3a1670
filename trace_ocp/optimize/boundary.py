"""The structure-exploiting optimizer ("boundary") of one reciprocal maneuver (eqs. 13–19, 26–28).

Structure (measured, docs/comparison.md): on every feasible DoE problem checked against a dense
grid, the energy optimum has t2 at its lower bound, the separation constraint active (the flight
passes at exactly d_safe) and the speed limit inactive; energy grows with the attribute. Under
that structure the NLP collapses to a root: the smallest attribute a* whose flight at
t2 = t2_min keeps d_safe. This module finds it with batched flights of the reference simulator
and **checks the structure on every problem** instead of assuming it:

1. *Bracket* (one batch): rows of the attribute grid at t2_min, at t2_min + ``LOCAL_T2_STEP_S``
   and at two later starts (the middle and the end of the t2 range).
2. *One root on the searched side*: along each row the flown separation crosses d_safe once,
   from below (sign pattern − … − + … +), and the energy grows with the attribute on the
   feasible side, so the smallest feasible attribute is the row's optimum.
3. *Root refinement* (batched, all open rows at once): a safeguarded regula falsi that flies
   two points around the secant estimate per row and round. It stops when the energies at the
   two ends of the bracket agree to ``ENERGY_REL_TOL``: the row's optimum lies between them, so
   the feasible end is within that tolerance of it.
4. *t2 at its bound is optimal along the boundary*: the refined optimum at t2_min is no dearer
   than the row at t2_min + ``LOCAL_T2_STEP_S`` (local) and than a lower bound of each later row
   (global, rows refined when their bound is inconclusive).
5. *The speed limit is inactive*: the optimum's peak speed stays ``SPEED_MARGIN_MPS`` below
   V_max.

If a check fails, the problem goes to IPOPT (collocation,
:func:`trace_ocp.optimize.ocp.solve_maneuver`)
started from the best flown point, and the result says so (``details['fallback']``, with the
check that failed); the better of IPOPT's flown optimum and the best point flown here is
reported. When no flight of the bracket keeps d_safe, a batched pattern search on the
violation (labels.py) refines the least-violation point: that is the infeasible verdict, ranked
by constrained dominance like any other (a feasible point found on the way goes to IPOPT).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from trace_ocp import labels
from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.labels import outcome_arrays
from trace_ocp.maneuvers.waypoints import (
    ReciprocalProblem,
    Strategy,
    plan_problem,
    reciprocal_problem,
)
from trace_ocp.result import ManeuverResult, Status
from trace_ocp.sim.flight import fly_plan

SOLVER_NAME = "boundary"
# How the method ended, in trace_ocp.result.Status's words: the root with every structure
# check passed; the least-violation verdict (d_safe out of reach); IPOPT took over.
STATUS_OPTIMAL = Status.SOLVE_SUCCEEDED
STATUS_INFEASIBLE = Status.SEPARATION_OUT_OF_REACH
STATUS_FALLBACK = Status.FALLBACK_TO_IPOPT
# Attribute points of the t2_min row of the bracket (the row whose root is the answer) and of
# the check rows; attribute 0 is not flown: it is the straight flight, closer than d_col.
ROOT_ROW_POINTS = 16
CHECK_ROW_POINTS = 8
# The later starts of the global t2 check, as fractions of the t2 range.
CHECK_ROW_T2_FRACTIONS = (0.5, 1.0)
# The local t2 check: a start this much later than t2_min (a twentieth of a second changes the
# boundary's energy by ~1e-5 of the total on DoE problems, far above ENERGY_REL_TOL).
LOCAL_T2_STEP_S = 0.05
# Stop the root refinement when the bracket's energies agree to this fraction (the optimum is
# then known to 1e-8 of the energy, a thousandth of the 0.001 % target of issue #11).
ENERGY_REL_TOL = 1e-8
# ... or when the bracket is this narrow relative to the attribute range (floating-point floor).
ATTRIBUTE_REL_TOL = 1e-12
MAX_ROUNDS = 30
# The two probes of a round sit at the secant estimate ± this fraction of the bracket; doubled
# after a round whose probes missed the root, halved after one that caught it.
PROBE_OFFSET = 0.02
PROBE_OFFSET_MAX = 0.25
# The speed check: an optimum that peaks within this of V_max may be shaped by the speed limit.
SPEED_MARGIN_MPS = 0.01
# The least-violation pattern search: initial steps as fractions of the ranges, rounds, floor.
PATTERN_STEP_T2 = 0.25
PATTERN_STEP_ATTRIBUTE = 1.0 / ROOT_ROW_POINTS
PATTERN_ROUNDS = 12
PATTERN_MIN_STEP = 1e-3


class StructureError(Exception):
    """A structure check failed on this problem (the message names it)."""


@dataclass
class _Flights:
    """Flies (t2, attribute) batches of one validated problem and counts them."""

    problem: ReciprocalProblem
    config: TraceConfig
    evaluations: int = 0
    rounds: int = 0
    log: list[tuple[float, float, float, float, float]] = field(default_factory=list)

    def __call__(self, t2: np.ndarray, a: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t2, a = np.broadcast_arrays(np.asarray(t2, float), np.asarray(a, float))
        t2, a = t2.ravel(), a.ravel()
        energy, sep, speed = outcome_arrays(fly_plan(plan_problem(self.problem, t2, a,
                                                                  self.config),
                                                     self.config, record=False))
        self.evaluations += t2.size
        self.rounds += 1
        for row in zip(t2, a, energy, sep, speed, strict=True):
            self.log.append(tuple(float(x) for x in row))
        return energy, sep, speed

    def best_point(self) -> tuple[float, float, float, float, float]:
        """(t2, a, energy, separation, speed) of the best flight so far (constrained dominance)."""
        arr = np.array(self.log)
        i = labels.best_index(arr[:, 2], arr[:, 3], arr[:, 4], self.config)
        return tuple(float(x) for x in arr[i])  # type: ignore[return-value]


@dataclass
class _Row:
    """One t2 row's bracket of the separation root: ``lo`` infeasible, ``hi`` feasible."""

    t2_s: float
    lo: float
    hi: float
    g_lo: float  # flown separation − limit at lo (< 0)
    g_hi: float  # at hi (≥ 0)
    e_lo: float
    e_hi: float
    speed_hi: float
    offset: float = PROBE_OFFSET

    def converged(self, a_range: float) -> bool:
        return (self.e_hi - self.e_lo <= ENERGY_REL_TOL * abs(self.e_hi)
                or self.hi - self.lo <= ATTRIBUTE_REL_TOL * a_range)


def _first_crossing(t2: float, a: np.ndarray, energy: np.ndarray, sep: np.ndarray,
                    speed: np.ndarray, baseline_energy_J: float, config: TraceConfig
                    ) -> _Row | None:
    """The row's bracket from its grid (attribute 0, the straight flight, prepended), after
    checking one crossing from below and growing energy on the feasible side; None when no grid
    point keeps d_safe."""
    g = sep - config.separation_limit_m
    above = g >= 0.0
    if not above.any():
        return None
    j = int(np.argmax(above))
    if not above[j:].all():
        raise StructureError(f"separation crosses d_safe more than once along the attribute "
                             f"at t2 = {t2:.3f} s")
    if np.any(np.diff(energy[j:]) <= 0.0):
        raise StructureError(f"energy does not grow with the attribute beyond the root at "
                             f"t2 = {t2:.3f} s")
    if j == 0:
        # The straight flight (attribute 0) passes closer than d_col < d_safe by detection.
        return _Row(t2, 0.0, float(a[0]), -config.separation_limit_m, float(g[0]),
                    baseline_energy_J, float(energy[0]), float(speed[0]))
    return _Row(t2, float(a[j - 1]), float(a[j]), float(g[j - 1]), float(g[j]),
                float(energy[j - 1]), float(energy[j]), float(speed[j]))


def _refine(rows: list[_Row], fly: _Flights, a_range: float, config: TraceConfig) -> None:
    """Safeguarded regula falsi on every row at once (module docstring, step 3)."""
    for _ in range(MAX_ROUNDS):
        open_rows = [r for r in rows if not r.converged(a_range)]
        if not open_rows:
            return
        t2s, probes = [], []
        for r in open_rows:
            w = r.hi - r.lo
            frac = -r.g_lo / (r.g_hi - r.g_lo) if r.g_hi > r.g_lo else 0.5
            centre = r.lo + w * min(max(frac, r.offset), 1.0 - r.offset)
            probes += [centre - r.offset * w, centre + r.offset * w]
            t2s += [r.t2_s, r.t2_s]
        energy, sep, speed = fly(np.array(t2s), np.array(probes))
        g = sep - config.separation_limit_m
        for k, r in enumerate(open_rows):
            pts = [(r.lo, r.g_lo, r.e_lo, np.nan), *(
                (probes[2 * k + i], g[2 * k + i], energy[2 * k + i], speed[2 * k + i])
                for i in (0, 1)), (r.hi, r.g_hi, r.e_hi, r.speed_hi)]
            signs = [pt[1] >= 0.0 for pt in pts]
            if signs != sorted(signs):
                raise StructureError(f"separation is not monotone in the attribute near the "
                                     f"root at t2 = {r.t2_s:.3f} s")
            j = signs.index(True)
            caught = j == 2
            (r.lo, r.g_lo, r.e_lo, _), (r.hi, r.g_hi, r.e_hi, r.speed_hi) = pts[j - 1], pts[j]
            r.offset = max(r.offset / 2.0, 1e-6) if caught else min(2.0 * r.offset,
                                                                    PROBE_OFFSET_MAX)
            if r.e_hi < r.e_lo:
                raise StructureError(f"energy falls with the attribute at the root at "
                                     f"t2 = {r.t2_s:.3f} s")
    raise StructureError(f"root refinement did not converge in {MAX_ROUNDS} rounds")


def _least_violation(fly: _Flights, t2_lim: tuple[float, float], a_lim: tuple[float, float],
                     config: TraceConfig) -> tuple[float, float, float, float, float]:
    """Batched compass search on (t2, attribute) for the least violation (then lowest energy),
    from the best flight so far; returns the best point (t2, a, energy, separation, speed)."""
    lo = np.array([t2_lim[0], a_lim[0]])
    span = np.array([t2_lim[1] - t2_lim[0], a_lim[1] - a_lim[0]])
    step = np.array([PATTERN_STEP_T2, PATTERN_STEP_ATTRIBUTE])
    best = fly.best_point()
    for _ in range(PATTERN_ROUNDS):
        if np.all(step < PATTERN_MIN_STEP) or labels.feasible(*best[2:], config=config):
            break
        x = (np.array(best[:2]) - lo) / np.where(span > 0, span, 1.0)
        moves = np.array([(dt, da) for dt in (-1, 0, 1) for da in (-1, 0, 1) if dt or da])
        cand = np.clip(x + moves * step, 0.0, 1.0)
        cand = np.unique(cand, axis=0)
        phys = lo + cand * span
        fly(phys[:, 0], phys[:, 1])
        new = fly.best_point()
        if new == best:
            step = step / 2.0
        best = new
    return best


def solve_boundary(positions_m: object, velocities_mps: object, t_col_s: float,
                   strategy: Strategy | str, config: TraceConfig = DEFAULT_CONFIG, *,
                   baseline_energy_J: float | None = None,
                   fallback: bool = True) -> ManeuverResult:
    """Energy-optimal reciprocal maneuver by the boundary structure (module docstring).

    ``positions_m``/``velocities_mps`` (2, dim) in designation order (UAV-A first) at t1 = 0,
    ``t_col_s`` from detection. ``baseline_energy_J`` (both UAVs on their straight paths) is
    the energy at attribute 0; flown when not given. With ``fallback`` False a failed check
    raises :class:`StructureError` instead of calling IPOPT.
    """
    problem = reciprocal_problem(positions_m, velocities_mps, t_col_s, strategy, config)
    return solve_boundary_problem(problem, config, baseline_energy_J=baseline_energy_J,
                                  fallback=fallback)


def solve_boundary_problem(problem: ReciprocalProblem, config: TraceConfig = DEFAULT_CONFIG,
                           *, baseline_energy_J: float | None = None,
                           fallback: bool = True) -> ManeuverResult:
    """:func:`solve_boundary` of a validated problem (its states are not checked again)."""
    start = time.perf_counter()
    strategy = problem.strategy
    t2_lim, a_lim = problem.t2_bounds, problem.attribute_bounds
    fly = _Flights(problem, config)
    if baseline_energy_J is None:
        baseline_energy_J = float(fly(np.array([t2_lim[0]]), np.array([a_lim[0]]))[0][0])
    a_range = a_lim[1] - a_lim[0]
    details: dict = {"t2_check": None}

    def result(t2: float, a: float, e: float, d: float, s: float, status: str, success: bool,
               extra: dict | None = None, evaluations: int | None = None,
               iterations: int | None = None, build_s: float = 0.0) -> ManeuverResult:
        return ManeuverResult(
            strategy, SOLVER_NAME, t2, a, e, d, s, status, success,
            fly.rounds if iterations is None else iterations,
            fly.evaluations if evaluations is None else evaluations,
            time.perf_counter() - start - build_s, build_s, details | (extra or {}))

    if a_range <= 0.0:  # no maneuver is possible (SC with a UAV at V_max): the straight flight
        e, d, s = fly(np.array([t2_lim[0]]), np.array([a_lim[0]]))
        details["reason"] = "attribute range is empty"
        return result(t2_lim[0], a_lim[0], float(e[0]), float(d[0]), float(s[0]),
                      STATUS_INFEASIBLE, True)
    try:
        return _structured(fly, t2_lim, a_lim, baseline_energy_J, details, result, config)
    except StructureError as exc:
        if not fallback:
            raise
        return _fallback(fly, str(exc), details, result, config)


def _structured(fly: _Flights, t2_lim: tuple[float, float], a_lim: tuple[float, float],
                baseline_energy_J: float, details: dict, result, config: TraceConfig
                ) -> ManeuverResult:
    a_range = a_lim[1] - a_lim[0]
    t2_lo = t2_lim[0]
    t2_local = min(t2_lo + LOCAL_T2_STEP_S, t2_lim[1])
    row_t2 = [t2_lo, t2_local, *(t2_lo + f * (t2_lim[1] - t2_lo) for f in CHECK_ROW_T2_FRACTIONS)]
    sizes = [ROOT_ROW_POINTS] + [CHECK_ROW_POINTS] * (len(row_t2) - 1)
    grids = [a_lim[0] + a_range * np.arange(1, n + 1) / n for n in sizes]
    energy, sep, speed = fly(np.concatenate([np.full(n, t) for t, n in zip(row_t2, sizes,
                                                                            strict=True)]),
                             np.concatenate(grids))
    bounds = np.cumsum([0, *sizes])
    rows: list[_Row | None] = []
    for k, (t2, a) in enumerate(zip(row_t2, grids, strict=True)):
        sl = slice(bounds[k], bounds[k + 1])
        rows.append(_first_crossing(t2, a, energy[sl], sep[sl], speed[sl], baseline_energy_J,
                                    config))
    root = rows[0]
    if root is None:
        if any(r is not None for r in rows[1:]):
            raise StructureError("t2 at its bound is not optimal: a later start keeps d_safe "
                                 "where t2_min does not")
        t2, a, e, d, s = _least_violation(fly, t2_lim, a_lim, config)
        if labels.feasible(e, d, s, config=config):
            raise StructureError("the least-violation search found a feasible point the "
                                 "bracket missed")
        return result(t2, a, e, d, s, STATUS_INFEASIBLE, True,
                      {"max_grid_separation_m": float(sep.max())})
    # Rows whose lower energy bound is not above the root row's upper bound must be refined.
    refine = [root] + [r for r in rows[1:] if r is not None]
    _refine(refine, fly, a_range, config)
    e_star = root.e_hi
    tol = ENERGY_REL_TOL * abs(e_star)
    for r in refine[1:]:
        if r.e_lo < e_star - tol:
            raise StructureError(f"t2 at its bound is not optimal along the boundary: "
                                 f"t2 = {r.t2_s:.3f} s costs {r.e_lo:.6f} J < {e_star:.6f} J")
    if root.speed_hi > config.v_max_mps - SPEED_MARGIN_MPS:
        raise StructureError(f"the speed limit is active: the root flies "
                             f"{root.speed_hi:.4f} m/s")
    details["t2_check"] = {f"{r.t2_s:.4f}": r.e_lo for r in refine[1:]}
    d_star = root.g_hi + config.separation_limit_m
    return result(root.t2_s, root.hi, e_star, d_star, root.speed_hi, STATUS_OPTIMAL, True,
                  {"bracket": root.hi - root.lo})


def _fallback(fly: _Flights, reason: str, details: dict, result, config: TraceConfig
              ) -> ManeuverResult:
    """Hand the problem to IPOPT from the best flown point; report the better of the two."""
    from trace_ocp.optimize.ocp import solve_maneuver

    own = fly.best_point()
    pb = fly.problem
    sol = solve_maneuver(pb.positions_m, pb.velocities_mps, pb.t_col_s, pb.strategy, fly.config,
                         starts=[own[:2]])
    details["fallback"] = "ipopt-collocation"
    details["fallback_reason"] = reason
    details["ipopt_status"] = sol.status
    ip = (sol.t2_s, sol.attribute, sol.flown_energy_J, sol.flown_separation_m,
          sol.flown_max_speed_mps)
    pick = labels.best_index(np.array([ip[2], own[2]]), np.array([ip[3], own[3]]),
                             np.array([ip[4], own[4]]), config)
    t2, a, e, d, s = (ip, own)[pick]
    details["reported"] = ("ipopt", "boundary-flight")[pick]
    return result(t2, a, e, d, s, STATUS_FALLBACK, bool(sol.success) or pick == 1,
                  evaluations=fly.evaluations, iterations=fly.rounds + sol.iterations,
                  build_s=sol.build_s)
