"""The base of every transcription of the maneuver NLP (rockit's ``SamplingMethod``).

rockit states the problem once and lets each method (direct collocation, single shooting, …)
subclass one ``SamplingMethod`` that holds what they share. Here
:mod:`~trace_ocp.optimize.ocp.problem` states the problem, and :class:`SamplingMethod` holds
what every transcription does alike once its graph is built: the energy solve (cold or warm,
:func:`~trace_ocp.optimize.ocp.ipopt.run_ipopt`), the feasibility phase
(:class:`~trace_ocp.optimize.ocp.ipopt.MaxSeparation`), the bounds on (t2, attribute), the
model's diagnostics through *named* CasADi outputs (:data:`DIAGNOSTICS_OUT`), and the disk-cache
key. A subclass (:mod:`~trace_ocp.optimize.ocp.collocation`,
:mod:`~trace_ocp.optimize.ocp.shooting`) builds the graph, the parameter vector and the start
``w0``, and calls :meth:`SamplingMethod._finish` with its Functions.

Decision vector: every method puts t2 at :data:`T2_INDEX` and the (unsigned) attribute at
:data:`ATTRIBUTE_INDEX` of ``w``; the rest is the method's own.
"""

from __future__ import annotations

import time
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from trace_ocp.config import TraceConfig
from trace_ocp.maneuvers.waypoints import Strategy
from trace_ocp.minsnap import N_COEF
from trace_ocp.optimize.ocp import cache
from trace_ocp.optimize.ocp.ipopt import (
    MaxSeparation,
    RawSolve,
    clip_attributes,
    constraint_bounds,
    run_ipopt,
    warm_start_args,
    warm_start_solver,
)
from trace_ocp.optimize.ocp.problem import N_PHASES, ReciprocalRule, reference_dim

# The reciprocal maneuver's UAVs (§3.3): every transcription carries both in one NLP.
N_UAV = 2
T2_INDEX = 0
ATTRIBUTE_INDEX = 1
# The named inputs and outputs of a transcription's diagnostics Function (w, p) → …, so that
# nobody indexes its outputs by position: the model energy (eqs. 13, 24–25), the speeds and
# separations at the path points (g1, g2), the equality residuals and each UAV's minimum-snap
# coefficients α (eq. 22, column-major (8 · 4) × dim).
DIAGNOSTICS_IN = ("w", "p")
DIAGNOSTICS_OUT = ("energy_J", "speed_mps", "separation_m", "eq_residual",
                   *(f"alpha{u}" for u in range(N_UAV)))
# The rows MaxSeparation takes from the energy NLP (ipopt.constraint_bounds' layout).
SEPARATION_PARTS_OUT = ("g_eq", "speed_sq", "separation_sq")


def diagnostics_function(w: Any, params: Any, energy_J: Any, speed_sq: Any, separation_sq: Any,
                         eq_residual: Any, alphas: list[Any]) -> Any:
    """The (w, p) → :data:`DIAGNOSTICS_OUT` Function of a built graph (speeds and separations
    from their squares, as g1 and g2 impose them)."""
    return ca.Function("diagnostics", [w, params],
                       [energy_J, ca.sqrt(speed_sq), ca.sqrt(separation_sq), eq_residual,
                        *(ca.vec(a) for a in alphas)], list(DIAGNOSTICS_IN),
                       list(DIAGNOSTICS_OUT))


def separation_parts_function(w: Any, params: Any, g_eq: Any, speed_sq: Any,
                              separation_sq: Any) -> Any:
    """The (w, p) → (equalities, |v|², |Δp|²) Function the feasibility phase is built from."""
    return ca.Function("separation_parts", [w, params], [g_eq, speed_sq, separation_sq],
                       list(DIAGNOSTICS_IN), list(SEPARATION_PARTS_OUT))


class SamplingMethod:
    """What every transcription of the maneuver NLP (eqs. 13–19, 26–28) shares once built.

    A subclass sets :attr:`method` (its name in the registry and the cache key) and
    :attr:`separation_max_iter`, builds its graph, and hands the Functions to
    :meth:`_finish`; it supplies :meth:`parameters`, :meth:`initial_guess` and
    :meth:`initial_separation_margin_m` (the :class:`~trace_ocp.optimize.ocp.transcription.
    Transcription` interface), and may defer the energy NLP's read (:meth:`_load_solver`).
    """

    method: ClassVar[str]
    separation_max_iter: ClassVar[int]
    # Whether the driver starts this NLP at the flown separation root (seeding.root_start).
    root_start: ClassVar[bool] = True
    strategy: Strategy
    config: TraceConfig
    n_variables: int
    n_eq: int
    n_speed: int
    n_sep: int

    def _setup(self, strategy: Strategy, dim: int, config: TraceConfig, settings: Any) -> None:
        """What both a build and a restore from the disk cache start from (cheap, numeric)."""
        self.strategy = strategy
        self.dim = dim
        self.config = config
        self.settings = settings
        self.rule = ReciprocalRule(strategy)
        self.rdim = reference_dim(strategy, dim)

    def _finish(self, solver: Any, diagnostics: Any, separation_parts: Any,
                sizes: tuple[int, int, int] | None = None) -> None:
        """The built (or restored) Functions: the energy nlpsol (or, for a subclass that defers
        it, None and its own loader), the diagnostics (:data:`DIAGNOSTICS_OUT`), and the
        feasibility phase's rows (or their loader, then with ``sizes``)."""
        self._solver = solver
        self._warm_solver: Any = None  # its warm-start twin, made at the first re-solve
        self.diagnostics = diagnostics
        self._separation = MaxSeparation(
            f"maneuver_{self.method}_separation", separation_parts,
            self.settings.ipopt_options(), self.config.d_safe_m, cache_key=self.cache_key(),
            sizes=sizes, max_iter=self.separation_max_iter)
        self.n_eq, self.n_speed, self.n_sep = (self._separation.n_eq, self._separation.n_speed,
                                               self._separation.n_sep)
        self.n_variables = diagnostics.numel_in(DIAGNOSTICS_IN[0])
        self._lbx, self._ubx = self._state_bounds()

    def _state_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds on ``w`` besides (t2, attribute): none by default."""
        return np.full(self.n_variables, -np.inf), np.full(self.n_variables, np.inf)

    def _functions(self) -> dict[str, Any]:
        """The Functions a disk-cache entry stores (:mod:`~trace_ocp.optimize.ocp.cache`)."""
        return {"solver": self.solver, "diagnostics": self.diagnostics,
                "separation_parts": self._separation.parts}

    def _key_extra(self) -> dict[str, Any]:
        """What the cache key holds besides (method, strategy, dim, config, settings)."""
        return {}

    def cache_key(self) -> dict[str, Any]:
        """The disk-cache key of this solver
        (:func:`~trace_ocp.optimize.ocp.cache.transcription_key`)."""
        return cache.transcription_key(self.method, self.strategy, self.dim, self.config,
                                       self.settings, **self._key_extra())

    # -- the energy NLP -----------------------------------------------------------------------

    @property
    def solver(self) -> Any:
        """The energy NLP's IPOPT nlpsol."""
        self.prepare_solve()
        return self._solver

    def _load_solver(self) -> float:
        """Make the energy nlpsol ready; the seconds it took (0: it is in memory)."""
        return 0.0

    def prepare_solve(self, warm: bool = False) -> float:
        """Make ready to solve: read a deferred energy NLP (:meth:`_load_solver`) and, with
        ``warm``, make its warm-start twin (:func:`~trace_ocp.optimize.ocp.ipopt.
        warm_start_solver`, ~0.2 s once); the seconds it took, 0 when there was nothing to do."""
        seconds = self._load_solver()
        if warm and self._warm_solver is None:
            t0 = time.perf_counter()
            self._warm_solver = warm_start_solver(self._solver, self.settings.ipopt_options())
            dt = time.perf_counter() - t0
            seconds += dt
            self.build_s += dt
        return seconds

    def _bounds(self, t2_bounds: tuple[float, float], attribute_bounds: tuple[float, float]
                ) -> tuple[np.ndarray, np.ndarray]:
        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        lbx[T2_INDEX], ubx[T2_INDEX] = t2_bounds
        lbx[ATTRIBUTE_INDEX], ubx[ATTRIBUTE_INDEX] = attribute_bounds
        return lbx, ubx

    def solve(self, params: np.ndarray, w0: np.ndarray, t2_bounds: tuple[float, float],
              attribute_bounds: tuple[float, float], separation_target_m: float,
              speed_target_mps: float, warm: RawSolve | None = None) -> RawSolve:
        """One energy solve from ``w0``; ``warm``, an earlier solve of this NLP, makes it a
        warm start from that solve's multipliers too (``w0`` is then its point)."""
        lbx, ubx = self._bounds(t2_bounds, attribute_bounds)
        lbg, ubg = constraint_bounds(self.n_eq, self.n_speed, self.n_sep, separation_target_m,
                                     speed_target_mps)
        self.prepare_solve(warm is not None)
        solver = self._solver if warm is None else self._warm_solver
        return run_ipopt(solver, x0=np.clip(w0, lbx, ubx), p=params, lbx=lbx, ubx=ubx,
                         lbg=lbg, ubg=ubg, **warm_start_args(warm))

    def solve_separation(self, params: np.ndarray, w0: np.ndarray,
                         t2_bounds: tuple[float, float], attribute_bounds: tuple[float, float],
                         separation_cap_m: float, speed_target_mps: float
                         ) -> tuple[RawSolve, float]:
        """The largest smallest separation at the path points, up to ``separation_cap_m``,
        under the same dynamics, speed limit and bounds
        (:class:`~trace_ocp.optimize.ocp.ipopt.MaxSeparation`); and the one-off build time of
        that NLP (0 once built)."""
        lbx, ubx = self._bounds(t2_bounds, attribute_bounds)
        return self._separation.solve(params, w0, lbx, ubx, separation_cap_m, speed_target_mps,
                                      self.evaluate)

    def attributes(self, w: np.ndarray, t2_bounds: tuple[float, float],
                   attribute_bounds: tuple[float, float]) -> tuple[float, float]:
        """(t2, attribute) of a solution, clipped into their bounds (:func:`clip_attributes`)."""
        return clip_attributes(w[T2_INDEX], w[ATTRIBUTE_INDEX], t2_bounds, attribute_bounds)

    def evaluate(self, w: np.ndarray, params: np.ndarray) -> dict[str, Any]:
        """Model energy, speeds and separations at the path points, equality residuals and
        each UAV's α (8 · 4 × dim), by the diagnostics' output names."""
        out = self.diagnostics.call({"w": w, "p": params})
        return {"energy_J": float(out["energy_J"]),
                "speed_mps": np.array(out["speed_mps"]).ravel(),
                "separation_m": np.array(out["separation_m"]).ravel(),
                "eq_residual": np.array(out["eq_residual"]).ravel(),
                "alpha": [np.array(out[f"alpha{u}"]).reshape(N_COEF * N_PHASES, -1, order="F")
                          for u in range(N_UAV)]}
