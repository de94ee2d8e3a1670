"""One result type for every maneuver family and every optimizer, and one status vocabulary.

Each optimizer — IPOPT on the NLP, PSO, the boundary method, the oracles, IPOPT over the flown
simulator, MDPSO — returns a :class:`ManeuverResult` for each family: the reciprocal SC / DC /
AC maneuver (``t2_s`` and ``attribute`` in SI), the bump (its :class:`BumpParams` in
``params``) and the N-UAV mixed maneuver (the per-UAV assignment in ``assignment``, per-UAV
energies and speeds, every pair's separation). Every reported number is the reference
simulator's (SPEC.md §3), and the result carries that recorded flight when its optimizer flew
it (``flight``), so nothing downstream flies it again. Solver-specific facts travel in
``details`` (JSON-ready scalars and strings), so that :meth:`ManeuverResult.to_dict` is the one
serialisation used by ``solve``, the campaign store and the studies.

Status vocabulary (:class:`Status`, the one place it is written down)
----------------------------------------------------------------------
IPOPT's return-status words, which the data sets and ``solve``'s JSON have always carried, are
the vocabulary; every other optimizer says how it ended in the same words:

``Solve_Succeeded``
    The optimizer's own convergence test passed: IPOPT's, PSO / MDPSO's stall rule, the
    boundary method's root with its structure checks, every Nelder–Mead start of an oracle.
``Solved_To_Acceptable_Level``
    IPOPT's acceptable-level stop (converged, to the looser tolerances).
``Maximum_Iterations_Exceeded``
    The iteration or flight budget ran out before the convergence test passed.
``Separation_Out_Of_Reach``
    d_safe is out of the strategy's reach: the reported point is the least-violation (largest
    separation) one, a verdict rather than a failure (IPOPT's feasibility phase, the boundary
    method's least-violation search, an empty attribute range).
``Fallback_To_Ipopt``
    The boundary method's structure check failed and IPOPT (collocation) solved the problem
    from its best flown point (``details`` say which check and how IPOPT ended).

Any other IPOPT return status (``Restoration_Failed``, ``Infeasible_Problem_Detected``, …)
passes through verbatim. :data:`CONVERGED` are the words for which ``success`` holds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from trace_ocp import labels
from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.maneuvers.waypoints import Assignment, Strategy

if TYPE_CHECKING:  # the types only: a result is built without the simulator or maneuvers.bump
    from trace_ocp.maneuvers.bump import BumpParams
    from trace_ocp.sim.quadrotor import FlightResult


class Status:
    """The status words of every optimizer (module docstring): plain ``str`` constants, so the
    JSON and the campaign store carry them as they are."""

    SOLVE_SUCCEEDED = "Solve_Succeeded"
    SOLVED_TO_ACCEPTABLE_LEVEL = "Solved_To_Acceptable_Level"
    MAXIMUM_ITERATIONS_EXCEEDED = "Maximum_Iterations_Exceeded"
    SEPARATION_OUT_OF_REACH = "Separation_Out_Of_Reach"
    FALLBACK_TO_IPOPT = "Fallback_To_Ipopt"


# The words of a converged optimizer (``success``).
CONVERGED = (Status.SOLVE_SUCCEEDED, Status.SOLVED_TO_ACCEPTABLE_LEVEL)
# ManeuverResult.strategy of the N-UAV mixed maneuver (each UAV's own is in ``assignment``).
MIXED = "mixed"


def converged(status: str) -> bool:
    """Whether ``status`` says the optimizer converged (:data:`CONVERGED`)."""
    return status in CONVERGED


def best_status(statuses: Sequence[str]) -> str:
    """One status for several starts of one optimizer whose answer is the best point of all
    of them: converged if any start converged (the first such word), else the first start's."""
    if not statuses:
        return Status.MAXIMUM_ITERATIONS_EXCEEDED
    return next((s for s in statuses if converged(s)), statuses[0])


def finite_or_none(x: float | None) -> float | None:
    """JSON has no inf or NaN: a lost-control figure is reported as null."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(frozen=True, eq=False)
class ManeuverResult:
    """The optimum one solver reports for one maneuver of one encounter, flown.

    ``strategy`` is SC / DC / AC (a :class:`Strategy`), ``"BP"`` (the bump) or :data:`MIXED`.
    Pair: ``attribute`` is δV (m/s, SC), φ (rad, DC) or ψ (rad, AC) at start ``t2_s``. Bump:
    ``params`` the four parameters, ``t2_s`` its fixed start, ``attribute`` NaN. Mixed:
    ``assignment`` each UAV's strategy, t2 and signed attribute, ``t2_s``/``attribute`` NaN.
    ``energy_J`` (all UAVs, eq. 25 / 29), ``min_separation_m`` (over all pairs) and
    ``max_speed_mps`` (over all UAVs) are the reference simulator's flight of that point;
    ``uav_energy_J`` / ``uav_max_speed_mps`` (U,) and ``pair_separation_m`` (P,) the per-UAV and
    per-pair figures where the family reports them. ``baseline_energy_J`` is the straight
    flights' (eq. 25's reference), NaN when not known. ``status`` is a :class:`Status` word,
    ``success`` the optimizer's own convergence flag. ``evaluations`` counts simulator flights
    (single-UAV flights for the mixed maneuver), ``iterations`` the optimizer's iterations.
    ``wall_s`` excludes the one-off build (``build_s``). ``flight`` is the recorded flight of
    the reported point (B = 1) when the optimizer kept it.
    """

    strategy: Strategy | str
    solver: str
    t2_s: float
    attribute: float
    energy_J: float
    min_separation_m: float
    max_speed_mps: float
    status: str
    success: bool
    iterations: int
    evaluations: int
    wall_s: float
    build_s: float = 0.0
    details: Mapping[str, Any] = field(default_factory=dict)
    params: BumpParams | None = None
    assignment: Assignment | None = None
    uav_energy_J: np.ndarray | None = None
    uav_max_speed_mps: np.ndarray | None = None
    pair_separation_m: np.ndarray | None = None
    baseline_energy_J: float = math.nan
    flight: FlightResult | None = None

    @property
    def strategy_name(self) -> str:
        return self.strategy.value if isinstance(self.strategy, Strategy) else str(self.strategy)

    @property
    def energy_increase_pct(self) -> float:
        """Energy change against the straight flights (eq. 25, SPEC.md §2); NaN if unknown."""
        return 100.0 * (self.energy_J - self.baseline_energy_J) / self.baseline_energy_J

    def outcome(self) -> labels.Outcome:
        return labels.Outcome(self.energy_J, self.min_separation_m, self.max_speed_mps)

    def violation(self, config: TraceConfig = DEFAULT_CONFIG) -> float:
        return self.outcome().violation(config)

    def feasible(self, config: TraceConfig = DEFAULT_CONFIG) -> bool:
        return self.outcome().feasible(config)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields: the family's parameters in SI (pair: ``t2_s`` and ``attribute``,
        ``solve`` adds the strategy's named attribute; bump: ``t2_s`` and its four parameters;
        mixed: ``uavs``), how the optimizer ended, and ``details``."""
        out: dict[str, Any] = {"strategy": self.strategy_name, "solver": self.solver}
        if self.params is not None:
            out |= {"t2_s": float(self.t2_s), **self.params.to_dict()}
        elif self.assignment is not None:
            out["uavs"] = self.assignment.to_list()
        else:
            out |= {"t2_s": float(self.t2_s), "attribute": float(self.attribute)}
        out |= {"status": self.status, "solver_success": bool(self.success),
                "iterations": int(self.iterations), "evaluations": int(self.evaluations),
                "wall_s": float(self.wall_s)}
        if self.params is None:  # a flown NLP (bump) has no build; the pair's NLPs do
            out["build_s"] = float(self.build_s)
        for key, value in self.details.items():
            out[key] = finite_or_none(value) if isinstance(value, float) else value
        return out
