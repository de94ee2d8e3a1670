"""Start points of the maneuver NLP from batches of reference-simulator flights (§3.3.3).

The problem is multi-modal, so the driver (:mod:`~trace_ocp.optimize.ocp.driver`) starts IPOPT
from flown points: a coarse (t2, attribute) grid ranked by constrained dominance
(:func:`seeds`); where its best flies feasible, the flown separation's root along the attribute
at the t2 lower bound, where every optimum of the DoE problems lies (:func:`root_start`); where
none flies feasible, one more line of flights at that bound (:func:`line_seed`); or the
caller's own starts (:func:`start_points`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trace_ocp import labels
from trace_ocp.config import TraceConfig
from trace_ocp.maneuvers.waypoints import ReciprocalProblem, Strategy
from trace_ocp.sim.flight import fly_outcomes

SEED_T2_POINTS = 5
SEED_ATTRIBUTE_POINTS = 8
# When no seed flies feasible: one more batch of flights along the attribute at the t2 lower
# bound, where every optimum of the DoE problems lies (docs/optimal-control.md). On the
# 300-encounter comparison 7 of the 600 problems had a feasible optimum but no feasible seed;
# this line found a feasible start for 4 (whose feasibility phase ran to its iteration limit);
# where it finds none, its least violation may still be a better start for that phase.
LINE_ATTRIBUTE_POINTS = 32
# Regula-falsi flights that narrow the seed row's separation root (root_start), at most, and
# the flown surplus at which they stop: 0.1 mm is ~3 mJ even where separation is dearest
# (27 J/m on the overtaking SC test problem).
ROOT_FLIGHTS = 6
ROOT_TOLERANCE_M = 1e-4


@dataclass
class Flights:
    """Flies (t2, attribute) points of one reciprocal problem in the reference simulator and
    counts them (``flights``)."""

    problem: ReciprocalProblem
    config: TraceConfig
    flights: int = field(default=0, kw_only=True)

    # The problem's fields under the short names the seeding and the driver use.
    @property
    def strategy(self) -> Strategy:
        return self.problem.strategy

    @property
    def p(self) -> np.ndarray:
        return self.problem.positions_m

    @property
    def v(self) -> np.ndarray:
        return self.problem.velocities_mps

    @property
    def t_col_s(self) -> float:
        return self.problem.t_col_s

    @property
    def t2_lim(self) -> tuple[float, float]:
        return self.problem.t2_bounds

    @property
    def attr_lim(self) -> tuple[float, float]:
        return self.problem.attribute_bounds

    def batch(self, t2_s: np.ndarray, attribute: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(energy, separation, peak speed) of each point, flown as one batch."""
        self.flights += np.size(t2_s)
        return fly_outcomes(self.strategy, self.p, self.v, self.t_col_s, t2_s, attribute,
                            self.config)

    def one(self, t2_s: float, attribute: float) -> tuple[float, float, float]:
        """(energy, separation, peak speed) of one point."""
        energy, sep, speed = self.batch(np.array([t2_s]), np.array([attribute]))
        return float(energy[0]), float(sep[0]), float(speed[0])


@dataclass(frozen=True)
class Start:
    """A start point (t2, attribute) and its flight (energy, separation, peak speed)."""

    t2_s: float
    attribute: float
    flown: tuple[float, float, float]

    def violation(self, config: TraceConfig) -> float:
        return float(labels.violation(*self.flown, config))


def starts_of(t2: np.ndarray, a: np.ndarray, flown: tuple[np.ndarray, ...],
               index: list[int]) -> list[Start]:
    return [Start(float(t2[i]), float(a[i]), tuple(float(x[i]) for x in flown))
            for i in index]


def seeds(fl: Flights, n_starts: int, root: bool = True) -> list[Start]:
    """Start points from one batch of reference-simulator flights over a (t2, attribute) grid,
    best first by constrained dominance (labels.py's rule and tie-breaks, stable); the batch
    also flies the lower attribute bound at the t2 lower bound, the root bracket's lower end
    (:func:`root_start`)."""
    t2_lim, attr_lim = fl.t2_lim, fl.attr_lim
    t2_grid = np.linspace(*t2_lim, SEED_T2_POINTS)
    if attr_lim[1] > attr_lim[0]:
        a_grid = np.linspace(*attr_lim, SEED_ATTRIBUTE_POINTS + 1)[1:]
    else:
        a_grid = np.array([attr_lim[0]])
    tt, aa = (x.ravel() for x in np.meshgrid(t2_grid, a_grid, indexing="ij"))
    n_grid = tt.size
    tt, aa = np.append(tt, t2_lim[0]), np.append(aa, attr_lim[0])
    flown = fl.batch(tt, aa)
    violation, energy_key = labels.sort_key(*flown, fl.config)
    order = [int(i) for i in np.lexsort((energy_key[:n_grid], violation[:n_grid]))]
    chosen = [order[0]]
    half = 0.5 * (t2_lim[1] - t2_lim[0])
    for i in order[1:]:
        if len(chosen) >= n_starts:
            break
        if abs(tt[i] - tt[order[0]]) >= half:
            chosen.append(i)
    best = starts_of(tt, aa, flown, chosen)
    if root and best[0].violation(fl.config) == 0.0 and attr_lim[1] > attr_lim[0]:
        # The row at the t2 lower bound (its first SEED_ATTRIBUTE_POINTS entries), preceded
        # by the lower attribute bound.
        row = [n_grid, *range(SEED_ATTRIBUTE_POINTS)]
        root = root_start(fl, starts_of(tt, aa, flown, row))
        if root is not None and labels.dominates_array(root.flown, best[0].flown, fl.config):
            best[0] = root
    return best


def root_start(fl: Flights, row: list[Start]) -> Start | None:
    """The flown separation's root along the attribute at the t2 lower bound, where every
    optimum of the DoE problems lies (docs/optimal-control.md): the first crossing of d_safe on
    the seed grid's row, narrowed by :data:`ROOT_FLIGHTS` regula-falsi flights (Illinois rule);
    its feasible end, or None when the row has no crossing from below. A start there is a few
    millimetres from the energy NLP's optimum: IPOPT needs about half the iterations it needs
    from the best grid point (10 against 24 on the DC benchmark problem)."""
    limit = fl.config.separation_limit_m
    feasible = [s.violation(fl.config) == 0.0 for s in row]
    if not any(feasible) or feasible[0]:
        return None
    j = feasible.index(True)
    lo, hi = row[j - 1], row[j]
    if lo.flown[1] >= limit:  # infeasible by its speed, not its separation: no root here
        return None
    g_lo, g_hi = lo.flown[1] - limit, hi.flown[1] - limit
    side = 0
    for _ in range(ROOT_FLIGHTS):
        if g_hi <= ROOT_TOLERANCE_M:
            break
        a = hi.attribute - g_hi * (hi.attribute - lo.attribute) / (g_hi - g_lo)
        flown = fl.one(hi.t2_s, a)
        mid = Start(hi.t2_s, float(a), flown)
        g = flown[1] - limit
        if mid.violation(fl.config) == 0.0:
            hi, g_hi = mid, g
            g_lo = g_lo / 2.0 if side == 1 else g_lo  # Illinois: halve the stale end
            side = 1
        elif g < 0.0:
            lo, g_lo = mid, g
            g_hi = g_hi / 2.0 if side == -1 else g_hi
            side = -1
        else:  # feasible in separation, too fast: the root is not the optimum here
            return None
    return hi


def check_starts(starts: Any, t2_lim: tuple[float, float], attr_lim: tuple[float, float]
                  ) -> list[tuple[float, float]]:
    given = []
    for i, sp in enumerate(starts):
        try:
            t2_i, a_i = (float(x) for x in sp)
        except (TypeError, ValueError):
            raise ValueError(f"starts[{i}]: must be a (t2_s, attribute) pair") from None
        if not (t2_lim[0] <= t2_i <= t2_lim[1] and attr_lim[0] <= a_i <= attr_lim[1]):
            raise ValueError(f"starts[{i}]: ({t2_i}, {a_i}) outside the bounds "
                             f"t2 {t2_lim}, attribute {attr_lim}")
        given.append((t2_i, a_i))
    if not given:
        raise ValueError("starts: must contain at least one (t2_s, attribute) pair")
    return given


def start_points(fl: Flights, starts: Any, n_starts: int, root: bool = True) -> list[Start]:
    """The starts and their flights: the seeding grid's best (:func:`_seeds`), or the given
    starts, flown as one batch. When no seed flies feasible, :func:`line_seed` flies one more
    batch, and the best start becomes the best of both by constrained dominance (the
    feasibility phase then starts from the least violation)."""
    if starts is None:
        best = seeds(fl, n_starts, root)
        if best[0].violation(fl.config) > 0.0 and fl.attr_lim[1] > fl.attr_lim[0]:
            line = line_seed(fl)
            if line.violation(fl.config) < best[0].violation(fl.config):
                best[0] = line
        return best
    given = check_starts(starts, fl.t2_lim, fl.attr_lim)
    t2_given, a_given = (np.array(x) for x in zip(*given, strict=True))
    flown = fl.batch(t2_given, a_given)
    return starts_of(t2_given, a_given, flown, list(range(len(given))))


def line_seed(fl: Flights) -> Start:
    """The best of :data:`LINE_ATTRIBUTE_POINTS` flights along the attribute at the t2 lower
    bound (one batch), by constrained dominance."""
    a_line = np.linspace(*fl.attr_lim, LINE_ATTRIBUTE_POINTS + 1)[1:]
    t2_line = np.full(a_line.size, fl.t2_lim[0])
    flown = fl.batch(t2_line, a_line)
    return starts_of(t2_line, a_line, flown, [labels.best_index(*flown, fl.config)])[0]
