"""Constrained dominance (§3.5.1, SPEC.md §2): the rule that ranks maneuver outcomes.

One rule serves two users: the classifier labels (which strategy, SC or DC, wins a DoE
scenario, §3.5.1 Cases I–III) and the optimizer (personal and global bests of the PSO, which
MDPSO also ranks by constrained dominance, Deb 2000). An outcome is the executed result of one
flight in the reference simulator: total energy of both UAVs (eq. 25), minimum separation and
largest speed over the horizon.

Feasible (SPEC.md §2, §4.1 of the paper): separation ≥ ``config.d_safe_m`` (3.0 m, twice d_col)
and every UAV's speed ≤ ``config.v_max_mps``, each up to its tolerance
(``config.feasibility_tol_m``, ``config.feasibility_tol_mps``, 1e-6 by default): a straight
flight at exactly V_max peaks at V_max + 2e-13 in floating point, and a verdict must not flip on
that. The limits are ``config.separation_limit_m`` and ``config.speed_limit_mps``.

Violation (our definition; the paper only says "the smaller constraint violation"): the sum of
the two constraint shortfalls, each relative to its limit so that they add up without units,

    violation = max(0, d_lim − d_min)/d_safe + max(0, v_peak − v_lim)/V_max,

with d_lim = d_safe − tol_m and v_lim = V_max + tol_mps; zero exactly when feasible. A flight
that lost control (non-finite energy, speed or separation, which the simulator reports as +inf,
never NaN) has violation +inf: it is worse than every flight that stayed in control, feasible
or not.

Ranking (:func:`dominates`, :func:`sort_key`): feasible before infeasible; two feasible outcomes
by lower energy (Case I); one feasible wins (Case II); two infeasible by smaller violation
(Case III). Deterministic tie-breaks, documented because the PSO and the labels depend on them:
two infeasible outcomes with equal violation are ordered by lower energy (a NaN-free +inf counts
as the largest energy); complete ties are *not* dominance (``dominates`` is strict), and
:func:`label` resolves them by the fixed strategy order SC, DC, AC, then other names
alphabetically.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig

if TYPE_CHECKING:  # a type only: importing it would pull the compiled simulator in
    from trace_ocp.sim.quadrotor import FlightResult

# Tie-break order of strategies in :func:`label` (complete ties only): the paper's two main
# strategies first, in the order of §3.3, then AC (§5.2.1).
STRATEGY_ORDER = ("SC", "DC", "AC")


def _number(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}: must be a number, got {value!r}")
    value = float(value)
    if math.isnan(value):
        raise ValueError(f"{name}: is NaN")
    return value


@dataclass(frozen=True)
class Outcome:
    """Executed result of one maneuver: total energy of both UAVs (J, eq. 25), minimum
    separation (m) and the largest speed of any UAV (m/s). +inf marks a lost-control flight;
    NaN is refused."""

    energy_J: float
    min_separation_m: float
    max_speed_mps: float

    def __post_init__(self) -> None:
        for name in ("energy_J", "min_separation_m", "max_speed_mps"):
            object.__setattr__(self, name, _number(name, getattr(self, name)))
        if self.min_separation_m < 0:
            raise ValueError(f"min_separation_m: must be >= 0, got {self.min_separation_m}")
        if self.max_speed_mps < 0:
            raise ValueError(f"max_speed_mps: must be >= 0, got {self.max_speed_mps}")

    def violation(self, config: TraceConfig = DEFAULT_CONFIG) -> float:
        """Constraint violation (module docstring): 0 when feasible, +inf when control was lost."""
        return float(violation(self.energy_J, self.min_separation_m, self.max_speed_mps,
                               config))

    def feasible(self, config: TraceConfig = DEFAULT_CONFIG) -> bool:
        """Separation ≥ d_safe and speed ≤ V_max, up to the config's tolerances (SPEC.md §2)."""
        return self.violation(config) == 0.0

    @classmethod
    def from_flight(cls, flight: FlightResult, index: int = 0) -> Outcome:
        """The outcome of candidate ``index`` of a simulated batch."""
        energy, sep, speed = outcome_arrays(flight)
        return cls(float(energy[index]), float(sep[index]), float(speed[index]))


# ----------------------------------------------------------------------------------------------
# Vectorized helpers (one entry per candidate; used on a whole PSO swarm)
# ----------------------------------------------------------------------------------------------

def outcome_arrays(flight: FlightResult) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(total energy (B,), min separation (B,), max speed over UAVs (B,)) of a flown batch."""
    energy = np.asarray(flight.energy_J, dtype=float).sum(axis=-1)
    speed = np.asarray(flight.max_speed_mps, dtype=float).max(axis=-1)
    return energy, np.asarray(flight.min_separation_m, dtype=float), speed


def _arrays(energy_J: object, min_separation_m: object, max_speed_mps: object
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    e, d, v = np.broadcast_arrays(*(np.asarray(x, dtype=float)
                                    for x in (energy_J, min_separation_m, max_speed_mps)))
    for name, x in (("energy_J", e), ("min_separation_m", d), ("max_speed_mps", v)):
        if np.any(np.isnan(x)):
            raise ValueError(f"{name}: contains NaN")
    return e, d, v


def violation(energy_J: object, min_separation_m: object, max_speed_mps: object,
              config: TraceConfig = DEFAULT_CONFIG) -> np.ndarray:
    """Violation of each outcome (module docstring); +inf where any quantity is not finite
    (lost control). Separation +inf alone (a single UAV) is not a loss of control."""
    e, d, v = _arrays(energy_J, min_separation_m, max_speed_mps)
    lost = ~np.isfinite(e) | ~np.isfinite(v) | np.isneginf(d)
    with np.errstate(invalid="ignore"):
        sep_short = np.maximum(0.0, config.separation_limit_m - d) / config.d_safe_m
        speed_excess = np.maximum(0.0, v - config.speed_limit_mps) / config.v_max_mps
    return np.where(lost, np.inf, sep_short + speed_excess)


def feasible(energy_J: object, min_separation_m: object, max_speed_mps: object,
             config: TraceConfig = DEFAULT_CONFIG) -> np.ndarray:
    """Feasibility of each outcome (separation ≥ d_safe and speed ≤ V_max)."""
    return violation(energy_J, min_separation_m, max_speed_mps, config) == 0.0


def sort_key(energy_J: object, min_separation_m: object, max_speed_mps: object,
             config: TraceConfig = DEFAULT_CONFIG) -> tuple[np.ndarray, np.ndarray]:
    """Lexicographic key (violation, energy): smaller is better, and the order it induces is
    exactly constrained dominance with the energy tie-break of the module docstring.

    Feasible outcomes have violation 0, so they precede every infeasible one and compare by
    energy among themselves. For ``np.lexsort`` pass the keys reversed (energy, violation)."""
    e, _, _ = _arrays(energy_J, min_separation_m, max_speed_mps)
    return violation(energy_J, min_separation_m, max_speed_mps, config), e


def dominates_array(a: tuple[object, object, object], b: tuple[object, object, object],
                    config: TraceConfig = DEFAULT_CONFIG) -> np.ndarray:
    """Element-wise "a strictly dominates b" for outcome arrays ``(energy, separation, speed)``."""
    va, ea = sort_key(*a, config=config)
    vb, eb = sort_key(*b, config=config)
    return (va < vb) | ((va == vb) & (ea < eb))


def best_index(energy_J: object, min_separation_m: object, max_speed_mps: object,
               config: TraceConfig = DEFAULT_CONFIG) -> int:
    """Index of the best outcome under constrained dominance; complete ties go to the lowest
    index (``np.lexsort`` is stable)."""
    v, e = sort_key(energy_J, min_separation_m, max_speed_mps, config)
    if v.ndim != 1 or v.size == 0:
        raise ValueError(f"energy_J: expected a non-empty 1-D array, got shape {v.shape}")
    return int(np.lexsort((e, v))[0])


# ----------------------------------------------------------------------------------------------
# Scalar rule and labels (§3.5.1)
# ----------------------------------------------------------------------------------------------

def dominates(a: Outcome, b: Outcome, config: TraceConfig = DEFAULT_CONFIG) -> bool:
    """True when ``a`` strictly dominates ``b`` (§3.5.1 Cases I–III, tie-break by energy)."""
    for name, x in (("a", a), ("b", b)):
        if not isinstance(x, Outcome):
            raise ValueError(f"{name}: must be an Outcome, got {type(x).__name__}")
    va, vb = a.violation(config), b.violation(config)
    if va != vb:
        return va < vb
    return a.energy_J < b.energy_J


def _strategy_rank(name: str) -> tuple[int, str]:
    upper = name.upper()
    if upper in STRATEGY_ORDER:
        return STRATEGY_ORDER.index(upper), upper
    return len(STRATEGY_ORDER), upper


def label(candidates: Mapping[str, Outcome], config: TraceConfig = DEFAULT_CONFIG) -> str:
    """The winning strategy among per-strategy optimized outcomes (§3.5.1).

    Returns the key of ``candidates`` that no other candidate dominates; complete ties go to
    the first in the order SC, DC, AC, then other names alphabetically (case-insensitive).
    """
    if not isinstance(candidates, Mapping) or len(candidates) == 0:
        raise ValueError("candidates: must be a non-empty mapping of strategy name to Outcome")
    for name, outcome in candidates.items():
        if not isinstance(name, str):
            raise ValueError(f"candidates: keys must be strategy names, got {name!r}")
        if not isinstance(outcome, Outcome):
            raise ValueError(f"candidates[{name!r}]: must be an Outcome, "
                             f"got {type(outcome).__name__}")
    names = sorted(candidates, key=_strategy_rank)
    best = names[0]
    for name in names[1:]:
        if dominates(candidates[name], candidates[best], config):
            best = name
    return best
