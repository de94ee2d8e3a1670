"""A dense-grid reference optimum of one reciprocal maneuver, independent of every optimizer.

The oracle assumes nothing about the problem's structure: it flies a full grid over the box
t2 × attribute (:func:`~trace_ocp.maneuvers.waypoints.t2_bounds` ×
:func:`~trace_ocp.maneuvers.waypoints.
attribute_bounds`) in the reference simulator, ranks every flight by constrained dominance
(:mod:`trace_ocp.labels`), and refines. The energy is far more sensitive to the attribute
than to t2 (a grid point just above a separation boundary wins by its distance to it, not by
its t2), so the refinement is anisotropic: first every t2 row is zoomed in the attribute
(``refine_points`` attributes over ±1 coarse cell around the row's best flight, shrinking by
2/(refine_points − 1) per level, ``attribute_levels`` times); then around each of the
``n_seeds`` best rows (not neighbours), ``t2_refine_points`` new rows are put between the
neighbouring rows and zoomed the same way from ±2 coarse cells, ``t2_levels`` times. Each row's
zoom follows its own best flight, so nothing assumes a boundary, a monotone constraint or t2 at
a bound; it assumes only that the coarse 24 × 48 grid has a point in the basin of the
optimum. Every flight is a candidate; the best one is the oracle's answer. The defaults fly
about 3500 points per problem (1.5 s on one idle core); the final spacing is 1.3e-4 of the
attribute range on the coarse rows, 5e-5 on the refined ones, and 0.01 s in t2.

The comparison (:mod:`trace_ocp.studies.compare`) grades every optimizer against it: feasibility
verdicts (the oracle is feasible when any of its flights is) and energy gaps.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from trace_ocp import labels
from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.maneuvers.waypoints import Strategy, reciprocal_problem
from trace_ocp.result import ManeuverResult
from trace_ocp.sim.flight import fly_outcomes

SOLVER_NAME = "oracle"
STATUS = "dense_grid"


@dataclass(frozen=True)
class OracleSettings:
    """Grid sizes of the oracle (module docstring)."""

    t2_points: int = 24
    attribute_points: int = 48
    refine_points: int = 12
    attribute_levels: int = 3
    t2_refine_points: int = 8
    t2_levels: int = 2
    n_seeds: int = 2

    def __post_init__(self) -> None:
        for name, lo in (("t2_points", 2), ("attribute_points", 2), ("refine_points", 3),
                         ("attribute_levels", 0), ("t2_refine_points", 3), ("t2_levels", 0),
                         ("n_seeds", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < lo:
                raise ValueError(f"{name}: must be an integer >= {lo}, got {value!r}")

    @property
    def flights(self) -> int:
        """Most flights per problem (fewer where points fall outside the box)."""
        m, la = self.refine_points, self.attribute_levels
        return (self.t2_points * (self.attribute_points + la * m)
                + self.n_seeds * self.t2_levels * self.t2_refine_points * (1 + la) * m)


class _Rows:
    """Every flight of one problem, grouped by t2 row (exact t2 values)."""

    def __init__(self, strategy: Strategy, p: np.ndarray, v: np.ndarray, t_col_s: float,
                 lo: np.ndarray, hi: np.ndarray, config: TraceConfig) -> None:
        self.args = (strategy, p, v, t_col_s)
        self.lo, self.hi, self.config = lo, hi, config
        self.x = np.empty((0, 2))
        self.out = np.empty((0, 3))
        self.batches = 0

    def fly(self, t2: np.ndarray, a: np.ndarray) -> None:
        x = np.unique(np.stack([t2, np.clip(a, self.lo[1], self.hi[1])], axis=1), axis=0)
        e, d, s = fly_outcomes(*self.args, x[:, 0], x[:, 1], self.config)
        self.x = np.concatenate([self.x, x])
        self.out = np.concatenate([self.out, np.stack([e, d, s], axis=1)])
        self.batches += 1

    def order(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Indices of the flights (of ``mask``), best first by constrained dominance."""
        idx = np.arange(self.x.shape[0]) if mask is None else np.flatnonzero(mask)
        viol, energy = labels.sort_key(*self.out[idx].T, config=self.config)
        return idx[np.lexsort((energy, viol))]

    def best_a(self, t2: np.ndarray) -> np.ndarray:
        """The best attribute flown on each row."""
        return np.array([self.x[self.order(self.x[:, 0] == t)[0], 1] for t in t2])

    def zoom(self, t2: np.ndarray, centre: np.ndarray, half_width: float, m: int,
             levels: int) -> None:
        """Per row: ``levels`` times, ``m`` attributes over ±half_width around the row's best,
        the width shrinking by 2/(m − 1) each time (all rows in one batch per level)."""
        unit = np.linspace(-1.0, 1.0, m)
        c, h = centre.copy(), half_width
        for _ in range(levels):
            self.fly(np.repeat(t2, m), (c[:, None] + h * unit[None, :]).ravel())
            c = self.best_a(t2)
            h *= 2.0 / (m - 1)


def solve_oracle(positions_m: object, velocities_mps: object, t_col_s: float,
                 strategy: Strategy | str, config: TraceConfig = DEFAULT_CONFIG,
                 settings: OracleSettings | None = None) -> ManeuverResult:
    """The best flight of the refined dense grid (module docstring); designation order."""
    start = time.perf_counter()
    settings = OracleSettings() if settings is None else settings
    if not isinstance(settings, OracleSettings):
        raise ValueError(f"settings: must be an OracleSettings, got {type(settings).__name__}")
    problem = reciprocal_problem(positions_m, velocities_mps, t_col_s, strategy, config)
    strategy, p, v, t_col = (problem.strategy, problem.positions_m, problem.velocities_mps,
                             problem.t_col_s)
    lo = np.array([problem.t2_bounds[0], problem.attribute_bounds[0]])
    hi = np.array([problem.t2_bounds[1], problem.attribute_bounds[1]])
    rows = _Rows(strategy, p, v, t_col, lo, hi, config)
    m = settings.refine_points
    grid_t = np.linspace(lo[0], hi[0], settings.t2_points)
    grid_a = np.linspace(lo[1], hi[1], settings.attribute_points)
    rows.fly(np.repeat(grid_t, grid_a.size), np.tile(grid_a, grid_t.size))
    cell_a = (hi[1] - lo[1]) / (settings.attribute_points - 1)
    rows.zoom(grid_t, rows.best_a(grid_t), cell_a, m, settings.attribute_levels)
    # The best rows (not neighbours of each other) seed the refinement in t2.
    best_rows: list[float] = []
    for i in rows.order():
        t = rows.x[i, 0]
        if all(abs(t - b) > 1.5 * (grid_t[1] - grid_t[0]) for b in best_rows):
            best_rows.append(t)
        if len(best_rows) == settings.n_seeds:
            break
    cell_t = grid_t[1] - grid_t[0]
    for centre_t in best_rows:
        c, h = centre_t, cell_t
        for _ in range(settings.t2_levels):
            known = np.unique(rows.x[:, 0])
            new_t = np.setdiff1d(np.clip(c + h * np.linspace(-1.0, 1.0, settings.t2_refine_points),
                                         lo[0], hi[0]), known)
            if new_t.size:
                # Each new row starts around the best attribute of its nearest flown row.
                nearest = known[np.abs(known[None, :] - new_t[:, None]).argmin(axis=1)]
                rows.zoom(new_t, rows.best_a(nearest), 2.0 * cell_a, m,
                          settings.attribute_levels + 1)
            near = np.abs(rows.x[:, 0] - c) <= h * (1 + 1e-9)
            c = rows.x[rows.order(near)[0], 0]
            h *= 2.0 / (settings.t2_refine_points - 1)
    b = rows.order()[0]
    e, d, s = rows.out[:, 0], rows.out[:, 1], rows.out[:, 2]
    return ManeuverResult(strategy, SOLVER_NAME, float(rows.x[b, 0]), float(rows.x[b, 1]),
                          float(e[b]), float(d[b]), float(s[b]), STATUS, True, rows.batches,
                          int(rows.x.shape[0]), time.perf_counter() - start, 0.0,
                          {"feasible_flights": int(np.sum(labels.feasible(e, d, s, config))),
                           "max_separation_m": float(np.max(d))})
