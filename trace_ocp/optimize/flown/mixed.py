"""The N-UAV mixed-maneuver NLP (paper §5.2.2, eqs. 29–31) and the exact enumeration of the
strategy combinations.

NLP for one strategy combination (every maneuvering UAV's s_i fixed)
--------------------------------------------------------------------
Variables: z ∈ [0, 1]^{2M}, each maneuvering UAV's (t2_i, signed attribute_i) mapped affinely
onto the unit box of eq. 31 (Table 4). Objective (eq. 29): the total flown energy as a
percentage increase over the straight flights, 100·(Σ E_i − E_straight)/E_straight. Constraints
(eq. 30): for every pair with at least one maneuvering UAV, (d_ij − d_safe − margin)/d_safe ≥ 0
with d_ij the flown between-sample minimum over [0, t_H] (the pair minimum of the reference
simulator), and for every maneuvering UAV (V_max − margin − max_t |v_i|)/V_max ≥ 0. One
constraint per pair and per UAV, not the minimum over them, so every row is smooth wherever
its own closest approach is.

Two transcriptions of the same rows:

* :class:`CombinationNlp` / :func:`solve_combination`: IPOPT over the reference simulator
  itself, derivatives by forward finite differences of flights (``fd_step_unit``,
  ``fd_central``), limited-memory Hessian, carried by a :class:`casadi.Callback`. Every point
  is a real flight; 2–4 ms of IPOPT, CasADi and flight overhead per evaluation batch. The
  enumeration runs it only when nothing else found a flown-feasible maneuver; it also gives
  the unit-box mapping.
* :class:`trace_ocp.optimize.flown.mixed_surrogate.SurrogateNlp`: the same rows on the per-UAV
surrogate
  (each UAV's flight tabulated once over a grid of its own (t2, attribute) and interpolated;
  UAVs do not interact in the simulator, so the surrogate of every combination is built from
  2·M grid batches), exact derivatives, SLSQP, all runs of a stage in lockstep.

Exact enumeration (:func:`solve_enumeration`)
--------------------------------------------
All 2^M strategy combinations of the M maneuvering UAVs are solved on the surrogate, each in
two phases (maximize the smallest pair separation from its best of ``seed_points``
Latin-hypercube seeds, then minimize the energy from there), the
``surrogate_restart_combinations`` best again from their next seeds. Every combination's
surrogate optimum is flown (one batch); the ``polish_combinations`` best by the surrogate and
by the flights are polished on flights: re-solved on the surrogate plus the flown-minus-
surrogate discrepancy at their last flown point (a zeroth-order correction, so the corrected
model is exact there), flown again, ``polish_rounds`` times. When nothing is flown-feasible,
the least-violating combinations go through the feasibility phase again, corrected
(``feasibility_rounds``), and if still nothing is, IPOPT on the flown NLP
(:func:`solve_combination`) starts from their best flown points. Every
ranking is :mod:`trace_ocp.labels`' constrained dominance on flown outcomes; the returned
maneuver is the best flown point, flown again with all N UAVs in one simulator call.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from trace_ocp import labels
from trace_ocp.config import DEFAULT_MIXED_SETTINGS, MixedSettings
from trace_ocp.maneuvers.mixed import (
    MIXED_STRATEGIES,
    MixedAssignment,
    MixedProblem,
    straight_codes_like,
)
from trace_ocp.optimize.flown.base import FlownNlp, flown_solver
from trace_ocp.optimize.flown.mixed_surrogate import SurrogateNlp, build_surrogate, solve_lockstep
from trace_ocp.result import ManeuverResult, Status
from trace_ocp.sim.mixed import FlightCache, MixedOutcomes, evaluate, mixed_result

SOLVER_NAME = "ipopt-enum"


def _check_settings(settings: object) -> MixedSettings:
    if not isinstance(settings, MixedSettings):
        raise ValueError(f"settings: must be a MixedSettings, got {type(settings).__name__}")
    return settings


class CombinationNlp(FlownNlp):
    """The flown NLP of one strategy combination on the unit box
    (:mod:`trace_ocp.optimize.flown.base`:
    f, g, their finite-difference Jacobian), and the best flown point seen."""

    def __init__(self, problem: MixedProblem, codes: np.ndarray,
                 settings: MixedSettings = DEFAULT_MIXED_SETTINGS) -> None:
        super().__init__()
        self.problem = problem
        self.settings = settings
        self.fd_step_unit = settings.fd_step_unit
        self.fd_central = settings.fd_central
        self.codes = np.asarray(codes, dtype=np.int64)
        self.moving = problem.moving_index
        lower, upper = problem.lower_upper(self.codes)
        self.lower = lower[self.moving].ravel()  # (2M,) t2_0, a_0, t2_1, a_1, ...
        self.upper = upper[self.moving].ravel()
        self.n_x = self.lower.size
        pairs = problem.pairs
        self.pair_rows = np.flatnonzero(problem.moving[pairs[:, 0]] | problem.moving[pairs[:, 1]])
        self.n_g = self.pair_rows.size + self.moving.size
        self.flights = 0
        self.flight_cache = FlightCache()
        self.best: tuple[float, float, np.ndarray] | None = None  # (violation, energy, z)

    # -- the physical point of unit z -----------------------------------------------------
    def physical(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(t2 (B, N), attribute (B, N)) of unit points z (B, 2M); straight UAVs get 0."""
        z = np.clip(np.atleast_2d(z), 0.0, 1.0)
        x = self.lower + z * (self.upper - self.lower)
        n_b = x.shape[0]
        t2 = np.zeros((n_b, self.problem.n_uavs))
        attr = np.zeros((n_b, self.problem.n_uavs))
        t2[:, self.moving] = x[:, 0::2]
        attr[:, self.moving] = x[:, 1::2]
        return t2, attr

    def assignment(self, z: np.ndarray) -> MixedAssignment:
        t2, attr = self.physical(z)
        return MixedAssignment.from_arrays(self.codes, t2[0], attr[0])

    # -- flights ----------------------------------------------------------------------------
    def fly(self, z: np.ndarray) -> np.ndarray:
        """[f; g] rows (B, 1 + n_g) of unit points z (B, 2M); NaN where control was lost."""
        t2, attr = self.physical(z)
        out = evaluate(self.problem, np.broadcast_to(self.codes, t2.shape), t2, attr,
                       cache=self.flight_cache)
        self.flights += out.flights
        cfg, s = self.problem.config, self.settings
        base = self.problem.baseline_energy_J
        energy, sep, speed = out.totals()
        f = 100.0 * (energy - base) / base
        g_sep = (out.pair_separation_m[:, self.pair_rows] - cfg.d_safe_m
                 - s.separation_margin_m) / cfg.d_safe_m
        g_speed = (cfg.v_max_mps - s.speed_margin_mps
                   - out.max_speed_mps[:, self.moving]) / cfg.v_max_mps
        rows = np.column_stack([f, g_sep, g_speed])
        lost = out.lost_control.any(axis=1)
        rows[lost] = np.nan
        self.offer(np.clip(np.atleast_2d(z), 0.0, 1.0), energy, sep, speed)
        return rows

    def offer(self, z: np.ndarray, energy_J: np.ndarray, separation_m: np.ndarray,
              speed_mps: np.ndarray) -> None:
        """Keep the best of flown unit points z (B, 2M) by constrained dominance."""
        viol, e = labels.sort_key(energy_J, separation_m, speed_mps, self.problem.config)
        k = int(np.lexsort((e, viol))[0])
        if self.best is None or (viol[k], e[k]) < self.best[:2]:
            self.best = (float(viol[k]), float(e[k]), np.array(z[k], dtype=float))


class SeparationNlp(FlownNlp):
    """The flown feasibility phase of one combination: over (z, τ) ∈ [0, 1]^(2M + 1), maximize
    τ subject to every pair row d_ij ≥ τ·(d_safe + margin) and the speed rows — the smallest
    pair separation, labels' violation, smooth — on flights (:mod:`trace_ocp.optimize.flown.base`).
    The
    wrapped :class:`CombinationNlp` keeps the best flown point by constrained dominance."""

    def __init__(self, combination: CombinationNlp) -> None:
        super().__init__()
        self.combination = combination
        self.n_x = combination.n_x + 1
        self.n_g = combination.n_g
        self.fd_step_unit = combination.fd_step_unit
        self.fd_central = combination.fd_central
        cfg = combination.problem.config
        self.reach_m = cfg.d_safe_m + combination.settings.separation_margin_m

    def fly(self, points: np.ndarray) -> np.ndarray:
        points = np.clip(np.atleast_2d(points), 0.0, 1.0)
        z, tau = points[:, :-1], points[:, -1]
        nlp = self.combination
        cfg, s = nlp.problem.config, nlp.settings
        t2, attr = nlp.physical(z)
        out = evaluate(nlp.problem, np.broadcast_to(nlp.codes, t2.shape), t2, attr,
                       cache=nlp.flight_cache)
        nlp.flights += out.flights
        g_sep = (out.pair_separation_m[:, nlp.pair_rows] - tau[:, None] * self.reach_m
                 ) / cfg.d_safe_m
        g_speed = (cfg.v_max_mps - s.speed_margin_mps
                   - out.max_speed_mps[:, nlp.moving]) / cfg.v_max_mps
        rows = np.column_stack([-tau, g_sep, g_speed])
        rows[out.lost_control.any(axis=1)] = np.nan
        nlp.offer(z, *out.totals())
        return rows


@dataclass(frozen=True)
class CombinationResult:
    """IPOPT's run on one strategy combination: the best flown point seen and how it ended."""

    codes: tuple[int, ...]
    z: np.ndarray
    violation: float
    energy_J: float
    status: str
    iterations: int
    flights: int
    wall_s: float


def _result(nlp: CombinationNlp, solver: Any, start: float) -> CombinationResult:
    """The best flown point of a solved combination NLP, with how IPOPT ended."""
    stats = solver.stats()
    assert nlp.best is not None
    viol, energy, z = nlp.best
    return CombinationResult(tuple(int(c) for c in nlp.codes), z, viol, energy,
                             str(stats.get("return_status", "unknown")),
                             int(stats.get("iter_count", 0)), nlp.flights,
                             time.perf_counter() - start)


def solve_combination(problem: MixedProblem, codes: np.ndarray, z0: np.ndarray,
                      settings: MixedSettings = DEFAULT_MIXED_SETTINGS) -> CombinationResult:
    """IPOPT on one combination's flown NLP from the unit point ``z0`` (module docstring)."""
    settings = _check_settings(settings)
    start = time.perf_counter()
    nlp = CombinationNlp(problem, codes, settings)
    solver, _keep = flown_solver("mixed", nlp, {
        "max_iter": settings.ipopt_max_iter, "tol": settings.ipopt_tol,
        "acceptable_tol": settings.ipopt_acceptable_tol,
        "acceptable_iter": settings.ipopt_acceptable_iter,
        "acceptable_obj_change_tol": settings.ipopt_acceptable_obj_change_tol,
        "acceptable_constr_viol_tol": settings.ipopt_acceptable_constr_viol_tol})
    solver(x0=np.clip(z0, 0.0, 1.0), lbx=0.0, ubx=1.0, lbg=0.0, ubg=np.inf)
    return _result(nlp, solver, start)


def solve_combination_separation(problem: MixedProblem, codes: np.ndarray, z0: np.ndarray,
                                 settings: MixedSettings = DEFAULT_MIXED_SETTINGS
                                 ) -> CombinationResult:
    """IPOPT on one combination's flown feasibility phase (:class:`SeparationNlp`) from the
    unit point ``z0``, τ starting at z0's smallest pair separation; the best flown point."""
    settings = _check_settings(settings)
    start = time.perf_counter()
    nlp = CombinationNlp(problem, codes, settings)
    phase = SeparationNlp(nlp)
    z0 = np.clip(np.asarray(z0, dtype=float), 0.0, 1.0)
    centre = phase.fly(np.append(z0, 0.0)[None])[0]
    if np.all(np.isfinite(centre)):
        closest_m = float(np.min(centre[1:1 + nlp.pair_rows.size])) * problem.config.d_safe_m
        tau0 = float(np.clip(closest_m / phase.reach_m, 0.0, 1.0))
    else:
        tau0 = 0.0
    solver, _keep = flown_solver("mixed_separation", phase, {
        "max_iter": settings.separation_max_iter, "tol": settings.ipopt_tol,
        "acceptable_tol": settings.ipopt_acceptable_tol,
        "acceptable_iter": settings.ipopt_acceptable_iter})
    solver(x0=np.append(z0, tau0), lbx=0.0, ubx=1.0, lbg=0.0, ubg=np.inf)
    return _result(nlp, solver, start)


def latin_hypercube(n_points: int, n_dims: int, seed: int) -> np.ndarray:
    """``n_points`` Latin-hypercube points of [0, 1]^n_dims (cell centres jittered), seeded."""
    rng = np.random.default_rng(seed)
    cells = np.stack([rng.permutation(n_points) for _ in range(n_dims)], axis=1)
    return (cells + rng.random((n_points, n_dims))) / n_points


def combinations(problem: MixedProblem, allowed: tuple[int, ...] = (0, 1)) -> list[np.ndarray]:
    """The strategy-code vectors (N,) of the M maneuvering UAVs: all 2^M with both
    strategies ``allowed`` (codes of :data:`~trace_ocp.maneuvers.mixed.MIXED_STRATEGIES`), SC
    first."""
    if not allowed or any(a not in range(len(MIXED_STRATEGIES)) for a in allowed):
        raise ValueError(f"allowed: must be a non-empty subset of "
                         f"{tuple(range(len(MIXED_STRATEGIES)))}, got {allowed!r}")
    m = problem.moving_index.size
    return [straight_codes_like(problem, combo)
            for combo in itertools.product(sorted(set(allowed)), repeat=m)]


def _fly_points(problem: MixedProblem, nlps: list[CombinationNlp], index: np.ndarray,
                z: np.ndarray) -> MixedOutcomes:
    """Fly unit points z (B, 2M) of combinations ``index`` (B,) in one batch."""
    phys = [nlps[k].physical(x) for k, x in zip(index, z, strict=True)]
    t2 = np.concatenate([p[0] for p in phys])
    attr = np.concatenate([p[1] for p in phys])
    codes = np.stack([nlps[k].codes for k in index])
    return evaluate(problem, codes, t2, attr)


def _flown_values(out: MixedOutcomes, problem: MixedProblem) -> np.ndarray:
    """(B, 2M + P) flown energies and peak speeds of the maneuvering UAVs, then every pair's
    separation: the layout of :meth:`MixedSurrogate.evaluate`'s values."""
    moving = problem.moving_index
    return np.column_stack([out.energy_J[:, moving], out.max_speed_mps[:, moving],
                            out.pair_separation_m])


@dataclass(eq=False)
class _Enumeration:
    """The state of one :func:`solve_enumeration` (canonical UAV order): the combinations, their
    flown NLPs and surrogate NLPs, the seeds, per combination the best flown point and its
    (violation, energy J) key, and the counters of the report."""

    problem: MixedProblem
    settings: MixedSettings
    combos: list[np.ndarray]
    nlps: list[CombinationNlp]
    models: list[SurrogateNlp]
    surrogate: Any
    codes: np.ndarray
    seeds: np.ndarray
    seed_rank: list[np.ndarray]
    flights: int
    iterations: int = 0
    restarts: int = 0
    best_z: np.ndarray | None = None
    best_key: list[tuple[float, float]] | None = None

    def fly(self, index: list[int] | np.ndarray, z: np.ndarray
            ) -> tuple[MixedOutcomes, np.ndarray, np.ndarray]:
        """Fly combinations ``index`` at unit points z (counted): (outcomes, violation,
        energy J)."""
        out = _fly_points(self.problem, self.nlps, np.asarray(index), z)
        self.flights += out.flights
        viol, energy = labels.sort_key(*out.totals(), self.problem.config)
        return out, viol, energy

    def keep_better(self, index: list[int], z: np.ndarray, viol: np.ndarray,
                    energy: np.ndarray) -> None:
        """Each flown point that beats its combination's best by constrained dominance."""
        for i, k in enumerate(index):
            if (viol[i], energy[i]) < self.best_key[k]:
                self.best_key[k], self.best_z[k] = (float(viol[i]), float(energy[i])), z[i]

    def corrected_offsets(self, index: list[int], z: np.ndarray) -> np.ndarray:
        """Fly combinations ``index`` at z (counted) and return the flown-minus-surrogate
        discrepancy there: the zeroth-order correction of the polish."""
        flown = _flown_values(_fly_points(self.problem, self.nlps, np.array(index), z),
                              self.problem)
        self.flights += len(index) * self.codes.shape[1]
        return flown - self.surrogate.evaluate_many(z, self.codes[index], with_jac=False)[0]


def _two_phase(e: _Enumeration, rows: np.ndarray, z0: np.ndarray) -> tuple[np.ndarray, int]:
    """Feasibility phase then energy phase on the surrogate, in lockstep."""
    z_sep, its_sep = solve_lockstep(e.surrogate, e.codes[rows], z0, separation=True)
    z, its = solve_lockstep(e.surrogate, e.codes[rows], z_sep)
    return z, int(its_sep.sum() + its.sum())


def _surrogate_optima(e: _Enumeration) -> tuple[np.ndarray, list[tuple[float, float]], int]:
    """Step 1: every combination on the surrogate in two phases, all combinations in
    lockstep: the feasibility phase (maximize the smallest pair separation) from the
    combination's best seed, then the energy phase (the NLP) from there; then the
    surrogate_restart_combinations best again from their next surrogate_starts − 1 seeds
    (local optima of one combination differ by which side each pair passes). Returns the
    surrogate optima, their surrogate keys and the number of starts."""
    n_c, settings = len(e.combos), e.settings
    z_opt, e.iterations = _two_phase(e, np.arange(n_c), e.seeds[[r[0] for r in e.seed_rank]])
    sur_key = [e.models[k].key(z_opt[k]) for k in range(n_c)]
    by_surrogate = sorted(range(n_c), key=lambda k: sur_key[k])
    again = [(k, rank) for k in by_surrogate[:settings.surrogate_restart_combinations]
             for rank in range(1, min(len(e.seeds), settings.surrogate_starts))]
    if again:
        owner = np.array([k for k, _ in again])
        z_again, its = _two_phase(e, owner,
                                  e.seeds[[e.seed_rank[k][rank] for k, rank in again]])
        e.iterations += its
        for k, z in zip(owner, z_again, strict=True):
            key = e.models[k].key(z)
            if key < sur_key[k]:
                z_opt[k], sur_key[k] = z, key
    return z_opt, sur_key, n_c + len(again)


def _polish(e: _Enumeration, polish: list[int], z_opt: np.ndarray, out: MixedOutcomes
            ) -> tuple[list[int], int]:
    """Step 3: the combinations ``polish`` re-solved on the surrogate corrected by the
    flown-minus-surrogate discrepancy at their last flown point (zeroth-order correction) and
    flown again, for polish_rounds rounds. Returns the last round's combinations and the
    rounds flown."""
    settings = e.settings
    current_z = {k: z_opt[k] for k in polish}
    current_values = dict(zip(polish, _flown_values(out, e.problem)[polish], strict=True))
    rounds = 0
    for _ in range(settings.polish_rounds):
        todo = [k for k in polish if np.all(np.isfinite(current_values[k]))]
        if not todo:
            break
        z_cur = np.array([current_z[k] for k in todo])
        sur_values, _ = e.surrogate.evaluate_many(z_cur, e.codes[todo], with_jac=False)
        offsets = np.array([current_values[k] for k in todo]) - sur_values
        z_new, its = solve_lockstep(e.surrogate, e.codes[todo], z_cur, offsets)
        e.iterations += int(its.sum())
        moved = np.max(np.abs(z_new - z_cur), axis=1) > settings.polish_step_tol
        todo = [k for k, mv in zip(todo, moved, strict=True) if mv]
        z_new = z_new[moved]
        if not todo:
            break
        rounds += 1
        out, viol, energy = e.fly(todo, z_new)
        values = _flown_values(out, e.problem)
        for j, k in enumerate(todo):
            current_z[k], current_values[k] = z_new[j], values[j]
        e.keep_better(todo, z_new, viol, energy)
        polish = todo
    return polish, rounds


def _feasibility_restarts(e: _Enumeration) -> None:
    """Step 4, nothing flown-feasible: the feasibility phase (maximize the smallest pair
    separation, labels' violation) for the infeasible_restarts least-violating combinations,
    from their best flown point and their next seeds, on the surrogate corrected at their last
    flown point; flown; feasibility_rounds rounds of correction; then the energy phase from
    there."""
    settings, seeds = e.settings, e.seeds
    n_starts = min(len(seeds), settings.surrogate_starts)
    hard = sorted(range(len(e.combos)), key=lambda k: e.best_key[k])[:settings.infeasible_restarts]
    z_hard = np.array([e.best_z[k] for k in hard])
    offsets = e.corrected_offsets(hard, z_hard)
    owner = [j for j in range(len(hard)) for _ in range(n_starts)]
    starts = np.concatenate([[z_hard[j], *seeds[e.seed_rank[k][:n_starts - 1]]]
                             for j, k in enumerate(hard)])
    for phase in range(1 + settings.feasibility_rounds):
        rows = [hard[j] for j in owner]
        z_new, its = solve_lockstep(e.surrogate, e.codes[rows], starts, offsets[owner],
                                    separation=True)
        e.iterations += int(its.sum())
        e.restarts += len(owner)
        out, viol, energy = e.fly(rows, z_new)
        values = _flown_values(out, e.problem)
        latest = {}
        for i, j in enumerate(owner):
            if j not in latest or (viol[i], energy[i]) < latest[j][0]:
                latest[j] = ((viol[i], energy[i]), z_new[i], values[i])
        e.keep_better(rows, z_new, viol, energy)
        if phase == settings.feasibility_rounds or any(e.best_key[k][0] == 0.0 for k in hard):
            break
        # Next round: from each combination's best new point, corrected there.
        owner = sorted(latest)
        starts = np.array([latest[j][1] for j in owner])
        offsets = np.zeros_like(offsets)
        sur = e.surrogate.evaluate_many(starts, e.codes[[hard[j] for j in owner]],
                                        with_jac=False)[0]
        for i, j in enumerate(owner):
            offsets[j] = latest[j][2] - sur[i]
    feasible = [k for k in hard if e.best_key[k][0] == 0.0]
    if feasible:
        z_f = np.array([e.best_z[k] for k in feasible])
        offsets = e.corrected_offsets(feasible, z_f)
        z_new, its = solve_lockstep(e.surrogate, e.codes[feasible], z_f, offsets)
        e.iterations += int(its.sum())
        _, viol, energy = e.fly(feasible, z_new)
        e.keep_better(feasible, z_new, viol, energy)


def _flown_restarts(e: _Enumeration) -> None:
    """Step 5, still nothing flown-feasible (the surrogate can be far off when a UAV has
    almost no time to maneuver): the flown feasibility phase, then IPOPT on the flown NLP,
    from the best flown points of the infeasible_restarts least-violating combinations."""
    order = sorted(range(len(e.combos)), key=lambda k: e.best_key[k])
    for k in order[:e.settings.infeasible_restarts]:
        for solve in (solve_combination_separation, solve_combination):
            res = solve(e.problem, e.combos[k], e.best_z[k], e.settings)
            e.restarts += 1
            e.flights += res.flights
            e.iterations += res.iterations
            if (res.violation, res.energy_J) < e.best_key[k]:
                e.best_key[k], e.best_z[k] = (res.violation, res.energy_J), res.z


def solve_enumeration(problem: MixedProblem, settings: MixedSettings = DEFAULT_MIXED_SETTINGS,
                      *, allowed: tuple[int, ...] = (0, 1), progress: bool = False
                      ) -> ManeuverResult:
    """Exact enumeration (module docstring): every strategy combination's NLP solved on the
    per-UAV surrogate, every combination's optimum flown, the best polished on flights, the
    best flown point returned (flown again with all N UAVs in one simulator call, the reported
    flight). The UAVs are solved in
    :meth:`~trace_ocp.maneuvers.mixed.MixedProblem.canonical_order`, so
    listing them in another order gives the same maneuvers."""
    settings = _check_settings(settings)
    start = time.perf_counter()
    original = problem
    order = problem.canonical_order()
    problem = problem.permuted(order)
    m = problem.moving_index.size
    if m == 0:
        raise ValueError("uavs: no collision is predicted within the horizon, so there is "
                         "nothing to avoid")
    combos = combinations(problem, allowed)
    n_c = len(combos)
    moving = problem.moving_index
    surrogate = build_surrogate(problem, settings)
    seeds = latin_hypercube(settings.seed_points, 2 * m, settings.seed)
    models = [SurrogateNlp(surrogate, c[moving]) for c in combos]
    e = _Enumeration(problem, settings, combos, [CombinationNlp(problem, c, settings)
                                                 for c in combos],
                     models, surrogate, np.stack([c[moving] for c in combos]), seeds,
                     [model.rank_seeds(seeds) for model in models], surrogate.flights)
    z_opt, sur_key, n_starts = _surrogate_optima(e)
    by_surrogate = sorted(range(n_c), key=lambda k: sur_key[k])
    # 2. Every combination's surrogate optimum flown, in one batch.
    out, viol, energy = e.fly(np.arange(n_c), z_opt)
    e.best_z = z_opt.copy()
    e.best_key = list(zip(viol.tolist(), energy.tolist(), strict=True))
    # 3. Polish on flights: the best combinations by the surrogate and by the flights.
    by_flight = sorted(range(n_c), key=lambda k: e.best_key[k])
    polish, rounds = _polish(e, list(dict.fromkeys(by_surrogate[:settings.polish_combinations]
                                                   + by_flight[:settings.polish_combinations])),
                             z_opt, out)
    if not any(key[0] == 0.0 for key in e.best_key):
        _feasibility_restarts(e)  # 4.
    if not any(key[0] == 0.0 for key in e.best_key):
        _flown_restarts(e)  # 5.
    best_key, best_z = e.best_key, e.best_z
    best = min(range(n_c), key=lambda k: best_key[k])
    # Back to the caller's UAV order.
    assignment = e.nlps[best].assignment(best_z[best]).permuted(np.argsort(order))
    table = [{"strategies": "".join(MIXED_STRATEGIES[c].value[0] for c in combos[k][moving]),
              "surrogate_energy_J": sur_key[k][1], "surrogate_violation": sur_key[k][0],
              "energy_J": best_key[k][1], "violation": best_key[k][0],
              "polished": k in polish} for k in range(n_c)]
    return mixed_result(
        original, SOLVER_NAME, assignment,
        Status.SOLVE_SUCCEEDED if best_key[best][0] == 0.0 else Status.SEPARATION_OUT_OF_REACH,
        e.flights,
        time.perf_counter() - start,
        {"combinations": n_c, "surrogate_flights": surrogate.flights,
         "surrogate_lost_flights": surrogate.lost_flights, "starts": n_starts,
         "iterations": e.iterations, "polish_rounds": rounds, "restarts": e.restarts,
         "per_combination": table})
