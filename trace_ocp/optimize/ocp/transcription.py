"""The interface every transcription of the maneuver NLP implements (rockit's shape).

rockit keeps the problem (its ``stage.py``) apart from how it is transcribed (one
``SamplingMethod`` subclass per method). Here :mod:`trace_ocp.optimize.ocp.problem` states the
problem once; :class:`~trace_ocp.optimize.ocp.sampling.SamplingMethod` holds what every method
does alike once built (the solves, the feasibility phase, the bounds, the named diagnostics);
each method subclasses it in its own module (:mod:`~trace_ocp.optimize.ocp.collocation`,
:mod:`~trace_ocp.optimize.ocp.shooting`) and gives :class:`Transcription` objects;
:mod:`~trace_ocp.optimize.ocp.driver` (seeding, multi-start, feasibility in the reference
simulator) sees only this interface and :data:`METHODS`.

The decision vector ``w`` and the parameter vector ``params`` are the method's own; the driver
only moves them between the methods below. (t2, attribute) come out through
:meth:`Transcription.attributes`, the model's energy, speeds and separations through
:meth:`Transcription.evaluate`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from trace_ocp.config import TraceConfig
from trace_ocp.maneuvers.waypoints import ReciprocalProblem, Strategy
from trace_ocp.optimize.ocp.ipopt import RawSolve


@runtime_checkable
class Transcription(Protocol):
    """One transcribed maneuver NLP (eqs. 13–19, 26–28) for a (strategy, dim, config,
    settings), built once per process and cached on disk.

    ``n_variables``: size of ``w``; ``n_sep``: separation rows of g (their multipliers price
    the separation target, :func:`~trace_ocp.optimize.ocp.ipopt.separation_price_J_per_m`)."""

    strategy: Strategy
    config: TraceConfig
    n_variables: int
    n_sep: int

    def initial_separation_margin_m(self, closing_speed_mps: float) -> float:
        """Separation asked of the model above d_safe in the first solve."""
        ...

    def parameters(self, positions_m: np.ndarray, velocities_mps: np.ndarray,
                   t_col_s: float) -> np.ndarray:
        """The parameter vector of one encounter (designation order; ``t_col_s`` is the
        apex t3 of eq. 20)."""
        ...

    def initial_guess(self, positions_m: np.ndarray, velocities_mps: np.ndarray,
                      t_col_s: float, t2_s: float, attribute: float,
                      params: np.ndarray) -> np.ndarray:
        """A start ``w0`` at (t2, attribute)."""
        ...

    def prepare_solve(self, warm: bool = False) -> float:
        """Make ready to solve (a deferred read from the disk cache, the warm-start twin);
        returns the seconds it took, 0 when there was nothing to do."""
        ...

    def solve(self, params: np.ndarray, w0: np.ndarray, t2_bounds: tuple[float, float],
              attribute_bounds: tuple[float, float], separation_target_m: float,
              speed_target_mps: float, warm: RawSolve | None = None) -> RawSolve:
        """One energy solve from ``w0`` (warm from the solve ``warm`` when given)."""
        ...

    def solve_separation(self, params: np.ndarray, w0: np.ndarray,
                         t2_bounds: tuple[float, float], attribute_bounds: tuple[float, float],
                         separation_cap_m: float, speed_target_mps: float
                         ) -> tuple[RawSolve, float]:
        """The feasibility phase (:class:`~trace_ocp.optimize.ocp.ipopt.MaxSeparation`) and its
        one-off build time."""
        ...

    def attributes(self, w: np.ndarray, t2_bounds: tuple[float, float],
                   attribute_bounds: tuple[float, float]) -> tuple[float, float]:
        """(t2, attribute) of ``w``, clipped into their bounds."""
        ...

    def evaluate(self, w: np.ndarray, params: np.ndarray) -> dict[str, Any]:
        """``energy_J``, ``speed_mps``, ``separation_m`` (at the path points),
        ``eq_residual`` and the minimum-snap coefficients ``alpha`` at ``w``."""
        ...


@dataclass(frozen=True)
class Method:
    """A transcription method: its settings type and how it transcribes one problem
    (returning the :class:`Transcription` and the seconds a build or load took)."""

    settings_type: type
    transcribe: Callable[[ReciprocalProblem, TraceConfig, Any], tuple[Transcription, float]]


def _collocation(problem: ReciprocalProblem, config: TraceConfig, settings: Any
                 ) -> tuple[Transcription, float]:
    from trace_ocp.optimize.ocp import collocation

    return collocation.get_solver(problem.strategy, problem.positions_m.shape[1], config,
                                  settings)


def _shooting(problem: ReciprocalProblem, config: TraceConfig, settings: Any
              ) -> tuple[Transcription, float]:
    from trace_ocp.optimize.ocp import shooting

    # The RK4 grid follows the phase durations, so a solver is built per t_col grid.
    return shooting.get_solver(problem.strategy, problem.positions_m.shape[1],
                               problem.t_col_s, config, settings)


def _methods() -> dict[str, Method]:
    from trace_ocp.optimize.ocp.collocation import CollocationSettings
    from trace_ocp.optimize.ocp.shooting import ShootingSettings

    return {"collocation": Method(CollocationSettings, _collocation),
            "shooting": Method(ShootingSettings, _shooting)}


METHODS: dict[str, Method] = _methods()


def transcribe(name: str, problem: ReciprocalProblem, config: TraceConfig,
               settings: Any = None) -> tuple[Transcription, float]:
    """The :class:`Transcription` of ``problem`` by the method ``name`` (:data:`METHODS`),
    with ``settings`` of that method's type (its defaults when None)."""
    if name not in METHODS:
        raise ValueError(f"transcription: must be one of {tuple(METHODS)}, got {name!r}")
    method = METHODS[name]
    settings = method.settings_type() if settings is None else settings
    if not isinstance(settings, method.settings_type):
        raise ValueError(f"settings: {name} takes {method.settings_type.__name__}, got "
                         f"{type(settings).__name__}")
    return method.transcribe(problem, config, settings)
