"""What both transcriptions hand to IPOPT alike: base options, one solve, its result, and the
feasibility phase (:class:`MaxSeparation`)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from trace_ocp.optimize.ocp import cache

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
    # Stop after 3 consecutive iterations within acceptable_tol instead of IPOPT's 15: at an
    # energy of ~2000 J the last digits of tol = 1e-8 are round-off, and solves spent 10-20
    # iterations in line-search noise there (measured: docs/optimal-control.md, "Stopping").
    "acceptable_iter": 3,
}
# A re-solve from an earlier optimum (the driver's refine rounds move a target by millimetres)
# starts from its primal *and* dual point, kept as close to the boundary as it was: IPOPT's
# default warm start pushes it 1e-3 into the interior, which undoes it (measured:
# docs/optimal-control.md, "Feasibility once flown").
WARM_START_OPTIONS: dict[str, Any] = {
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-9,
    "warm_start_bound_frac": 1e-9,
    "warm_start_slack_bound_push": 1e-9,
    "warm_start_slack_bound_frac": 1e-9,
    "warm_start_mult_bound_push": 1e-9,
}

# nlpsol options every solver is built with (IPOPT's own go under "ipopt").
NLPSOL_OPTIONS: dict[str, Any] = {"print_time": False, "error_on_fail": False}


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


def run_ipopt(solver: Any, **args: Any) -> RawSolve:
    """Call a CasADi IPOPT ``nlpsol`` with ``args`` (x0, p, lbx, …) and collect its result."""
    t0 = time.perf_counter()
    res = solver(**args)
    wall = time.perf_counter() - t0
    stats = solver.stats()
    return RawSolve(w=np.array(res["x"]).ravel(), lam_w=np.array(res["lam_x"]).ravel(),
                    lam_g=np.array(res["lam_g"]).ravel(),
                    objective_J=float(res["f"]),
                    status=str(stats["return_status"]), success=bool(stats["success"]),
                    iterations=int(stats["iter_count"]), wall_s=wall)


def warm_start_solver(solver: Any, options: dict[str, Any]) -> Any:
    """The warm-start twin of an IPOPT ``nlpsol``: the same NLP with ``options`` plus
    :data:`WARM_START_OPTIONS`, sharing ``solver``'s derivative functions (so it takes ~0.2 s,
    not a new derivation, and keeps their compiled code). Call it with ``lam_x0``/``lam_g0``."""
    derivatives = {option: solver.get_function(name) for option, name in
                   (("grad_f", "nlp_grad_f"), ("jac_g", "nlp_jac_g"), ("hess_lag", "nlp_hess_l"))
                   if solver.has_function(name)}
    return cache.nlpsol(f"{solver.name()}_warm", "ipopt", solver.oracle(),
                     NLPSOL_OPTIONS | derivatives | {"ipopt": options | WARM_START_OPTIONS})


def warm_start_args(warm: RawSolve | None) -> dict[str, np.ndarray]:
    """The multipliers a warm-start solve starts from (none for a cold solve)."""
    return {} if warm is None else {"lam_x0": warm.lam_w, "lam_g0": warm.lam_g}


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


def separation_price_J_per_m(lam_g: np.ndarray, n_sep: int, target_m: float) -> float:
    """dE*/d(separation target) at an optimum, from the multipliers of the last ``n_sep`` rows
    of :func:`constraint_bounds`' layout (|Δp|² ≥ target²; CasADi's multipliers are
    ∂f*/∂(bound) with the opposite sign)."""
    return float(-lam_g[len(lam_g) - n_sep:].sum() * 2.0 * target_m)


class MaxSeparation:
    """The feasibility phase of a maneuver NLP: the largest smallest separation.

    Same variables, dynamics (equalities), speed limit (g1) and bounds as the energy NLP, one
    more variable s ≤ |Δp|² at every separation check, and the objective −s: it is feasible
    from any start, so IPOPT converges where the energy NLP would wander in its restoration
    phase. Its optimum says whether d_safe is within the model's reach (locally, from the
    start), and is a feasible start for the energy NLP when it is. Built (or loaded from the disk
    cache) on first use: most problems never need it.
    """

    def __init__(self, name: str, parts: Any, options: dict[str, Any], d_safe_m: float,
                 cache_key: dict[str, Any] | None = None,
                 sizes: tuple[int, int, int] | None = None, max_iter: int = 150) -> None:
        """``parts``: a CasADi Function (w, p) → (equalities, |v|², |Δp|²) of the energy NLP
        (a Function rather than expressions, so that a solver restored from the disk cache can
        build this one too), or a loader of it called only if this NLP must be built (then
        ``sizes`` gives its three row counts); ``cache_key``: the energy NLP's key, to keep
        this solver in the disk cache (:mod:`trace_ocp.optimize.ocp.cache`) beside it, None for no
        disk
        cache; ``max_iter``: its iteration limit (the transcription's, since the phase only has to
        tell whether d_safe is within reach)."""
        self._name = name
        self._parts = parts if isinstance(parts, ca.Function) else None
        self._parts_loader = None if self._parts is not None else parts
        # Its own iteration limit, or the energy NLP's if lower (a caller's budget).
        self._options = {**options, "max_iter": min(int(options.get("max_iter", max_iter)),
                                                    max_iter)}
        # s is a squared distance ~d_safe²: scaled to O(1) for IPOPT.
        self._scale_m2 = d_safe_m ** 2
        self._cache_key = cache_key
        if sizes is None:
            sizes = tuple(self.parts.numel_out(i) for i in range(3))
        self.n_eq, self.n_speed, self.n_sep = (int(n) for n in sizes)
        self._solver: Any = None

    @property
    def parts(self) -> Any:
        """The (w, p) → (equalities, |v|², |Δp|²) Function."""
        if self._parts is None:
            self._parts = self._parts_loader()
            self._parts_loader = None
        return self._parts

    def _build_solver(self) -> Any:
        parts = self.parts
        sym = ca.SX if parts.is_a("SXFunction") else ca.MX
        w = sym.sym("w", parts.numel_in(0))
        params = sym.sym("p", parts.numel_in(1))
        # Inlined, so that the NLP is the energy NLP's own expressions, not a call to them.
        g_eq, speed_sq, sep_sq = parts.call([w, params], True, False)
        s = sym.sym("separation_sq")
        nlp = {"x": ca.vertcat(w, s), "p": params, "f": -s / self._scale_m2,
               "g": ca.vertcat(g_eq, speed_sq, sep_sq - s)}
        return cache.nlpsol(self._name, "ipopt", nlp, NLPSOL_OPTIONS | {"ipopt": self._options})

    def _build(self) -> float:
        """Build (or load from the disk cache) the solver; the seconds it took."""
        if self._cache_key is None:
            t0 = time.perf_counter()
            self._solver = self._build_solver()
            return time.perf_counter() - t0
        key = {**self._cache_key, "kind": self._cache_key["kind"] + "-separation"}
        self._solver, seconds, _ = cache.cached(
            key, self._build_solver, lambda solver: ({}, {"solver": solver}),
            lambda _, functions: functions["solver"])
        return seconds

    def solve(self, params: np.ndarray, w0: np.ndarray, lbx: np.ndarray, ubx: np.ndarray,
              separation_cap_m: float, speed_target_mps: float,
              evaluate: Callable[[np.ndarray, np.ndarray], dict[str, Any]]
              ) -> tuple[RawSolve, float]:
        """Solve from ``w0`` (clipped into the bounds) for at most ``separation_cap_m``; the
        transcription's ``evaluate`` gives the start's smallest separation and the model energy
        at the result. Returns the result in the energy NLP's layout (``objective_J`` the model
        energy there) and the build time (0 once built)."""
        build_s = self._build() if self._solver is None else 0.0
        w0 = np.clip(w0, lbx, ubx)
        separation0_m = float(evaluate(w0, params)["separation_m"].min())
        lbg, ubg = constraint_bounds(self.n_eq, self.n_speed, self.n_sep, 0.0, speed_target_mps)
        cap = separation_cap_m ** 2
        raw = run_ipopt(self._solver, x0=np.append(w0, min(separation0_m ** 2, cap)), p=params,
                        lbx=np.append(lbx, 0.0), ubx=np.append(ubx, cap), lbg=lbg, ubg=ubg)
        raw.w, raw.lam_w = raw.w[:-1], raw.lam_w[:-1]
        raw.objective_J = float(evaluate(raw.w, params)["energy_J"])
        return raw, build_s
