"""One result type for every optimizer of a reciprocal maneuver (IPOPT, PSO, boundary).

Each optimizer returns a :class:`ManeuverResult`: the point it chose, (t2, attribute) in SI,
that point's executed outcome in the reference simulator (SPEC.md §3: every reported number is
the simulator's), and how it was found. Solver-specific facts travel in ``details`` (JSON-ready
scalars and strings), so that :meth:`ManeuverResult.to_dict` is the one serialisation used by
``solve``, the campaign store and the comparison.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from trace_ocp import labels
from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.maneuvers.waypoints import Strategy


def finite_or_none(x: float | None) -> float | None:
    """JSON has no inf or NaN: a lost-control figure is reported as null."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(frozen=True)
class ManeuverResult:
    """The optimum one solver reports for one strategy of one encounter.

    ``attribute`` is δV (m/s, SC), φ (rad, DC) or ψ (rad, AC). ``energy_J`` (both UAVs, eq. 25),
    ``min_separation_m`` and ``max_speed_mps`` are the reference simulator's flight of
    (t2, attribute); ``feasible`` and ``violation`` follow :mod:`trace_ocp.labels`.
    ``success`` is the solver's own convergence flag, ``status`` its word for how it ended;
    ``evaluations`` counts reference-simulator flights, ``iterations`` the solver's iterations
    (IPOPT iterations, swarm iterations, root-search rounds). ``wall_s`` excludes the one-off
    build (``build_s``).
    """

    strategy: Strategy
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

    def outcome(self) -> labels.Outcome:
        return labels.Outcome(self.energy_J, self.min_separation_m, self.max_speed_mps)

    def violation(self, config: TraceConfig = DEFAULT_CONFIG) -> float:
        return self.outcome().violation(config)

    def feasible(self, config: TraceConfig = DEFAULT_CONFIG) -> bool:
        return self.outcome().feasible(config)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (attribute in SI; ``solve`` adds the strategy's named attribute)."""
        out: dict[str, Any] = {
            "strategy": self.strategy.value, "solver": self.solver, "t2_s": float(self.t2_s),
            "attribute": float(self.attribute), "status": self.status,
            "solver_success": bool(self.success), "iterations": int(self.iterations),
            "evaluations": int(self.evaluations), "wall_s": float(self.wall_s),
            "build_s": float(self.build_s),
        }
        for key, value in self.details.items():
            out[key] = finite_or_none(value) if isinstance(value, float) else value
        return out
