"""The closed loop (Fig. 18, §5.4): each UAV decides from its own view, both fly their
decisions in the reference simulator; success, energy increase (eq. 25), regret against the
data set's optimum, and every failure with its geometry."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.decide.decide import (
    CODE_NAME,
    NO_MANEUVER,
    DecisionBatch,
    DecisionModel,
    fly_decisions,
)
from trace_ocp.decide.evaluate.horizons import on_horizon, per_horizon
from trace_ocp.decide.evaluate.tables import Encounters
from trace_ocp.decide.evaluate.views import Views, decide_views, noisy_views
from trace_ocp.encounter import ANGLE_EDGES_DEG, angle_bin

# §5.4: 20 of the 425 test encounters failed (min separation < 1.5 m).
PAPER_CLOSED_LOOP = {"success_pct": 100.0 * (425 - 20) / 425, "median_energy_increase_pct": "< 1"}

# Issue #9's targets for the closed loop.
TARGETS = {"success_pct": 99.5, "safe_pct": 97.0, "median_energy_increase_pct": 0.1,
           "p90_regret_pp": 0.05}


@dataclass(frozen=True, eq=False)
class ClosedLoop:
    """Executed outcome of N encounters flown on the two UAVs' own decisions; (N,) arrays."""

    table: Encounters
    first: DecisionBatch
    second: DecisionBatch
    min_separation_m: np.ndarray
    energy_increase_pct: np.ndarray
    lost_control: np.ndarray
    max_speed_mps: np.ndarray

    @property
    def success(self) -> np.ndarray:
        """Executed separation ≥ d_col and both UAVs in control (SPEC.md §2 "Success")."""
        return (self.min_separation_m >= DEFAULT_CONFIG.d_col_m) & ~self.lost_control

    @property
    def regret_pp(self) -> np.ndarray:
        """Energy increase minus the data set's optimum, percentage points."""
        return self.energy_increase_pct - self.table.optimum_energy_increase_pct


def closed_loop(table: Encounters, models: DecisionModel, config: TraceConfig = DEFAULT_CONFIG,
                *, sigma_position_m: float = 0.0, sigma_velocity_mps: float = 0.0,
                seed: int = 0, policy: Any = None) -> ClosedLoop:
    """Decide (each UAV from its own, possibly noisy, view) and fly the encounters, in one
    batch per horizon (each on its first sight's, :mod:`~trace_ocp.decide.evaluate.horizons`;
    the noise is drawn once for the whole table, so the grouping does not change it)."""
    from trace_ocp.sim.flight import energy_increase_pct

    p, v = table.positions_m, table.velocities_mps
    views = noisy_views(p, v, sigma_position_m, sigma_velocity_mps, seed)

    def fly(rows: np.ndarray, cfg: TraceConfig) -> dict[str, Any]:
        seen = Views(views.other_positions_m[rows], views.other_velocities_mps[rows])
        first, second = decide_views(p[rows], v[rows], seen, on_horizon(models, config, cfg),
                                     cfg, policy)
        flight, base = fly_decisions(first, second, cfg)
        with np.errstate(invalid="ignore"):
            increase = energy_increase_pct(flight.energy_J.sum(axis=1),
                                           base.energy_J.sum(axis=1))
        return {"first": first, "second": second,
                "min_separation_m": flight.min_separation_m.copy(), "energy_increase_pct": increase,
                "lost_control": flight.lost_control.any(axis=1),
                "max_speed_mps": flight.max_speed_mps.max(axis=1)}

    return ClosedLoop(table, **per_horizon(table.t_col_s, len(table), config, fly))


def _decided_name(first: DecisionBatch, second: DecisionBatch, i: int) -> str:
    names = []
    for d in (first, second):
        code = int(d.strategy[i])
        names.append("none" if code == NO_MANEUVER else CODE_NAME[code])
    return names[0] if names[0] == names[1] else "/".join(names)


def failures(loop: ClosedLoop, config: TraceConfig = DEFAULT_CONFIG) -> list[dict[str, Any]]:
    """Every encounter with executed separation < d_col or a loss of control, with geometry."""
    t = loop.table
    out = []
    for i in np.flatnonzero(~loop.success):
        speeds = np.linalg.norm(t.velocities_mps[i], axis=1)
        out.append({
            "id": int(t.ids[i]), "approach_angle_deg": float(t.approach_angle_deg[i]),
            "speed_a_mps": float(speeds[0]), "speed_b_mps": float(speeds[1]),
            "label": CODE_NAME[int(t.label[i])],
            **{f"{s.lower()}_feasible": bool(t.feasible[s][i]) for s in t.strategies},
            "decided": _decided_name(loop.first, loop.second, i),
            "t2_s": [float(loop.first.t2_s[i]), float(loop.second.t2_s[i])],
            "attribute": [float(loop.first.attribute[i]), float(loop.second.attribute[i])],
            "optimum_attribute": float(t.attribute[CODE_NAME[int(t.label[i])]][i]),
            "min_separation_m": float(loop.min_separation_m[i]),
            "lost_control": bool(loop.lost_control[i]),
            "positions_m": t.positions_m[i].tolist(),
            "velocities_mps": t.velocities_mps[i].tolist(),
        })
    return out


def loop_summary(loop: ClosedLoop, config: TraceConfig = DEFAULT_CONFIG) -> dict[str, Any]:
    """The closed-loop figures against the targets; JSON-ready."""
    n = len(loop.table)
    # ≥ d_safe as labels.py counts it (up to feasibility_tol_m): the data set's optima fly at
    # d_safe to a micrometre, and a verdict must not flip on that.
    safe = (loop.min_separation_m >= config.separation_limit_m) & ~loop.lost_control
    inc = loop.energy_increase_pct
    regret = loop.regret_pp
    finite = np.isfinite(regret)
    by_strategy = {}
    for code, name in CODE_NAME.items():
        rows = (loop.first.strategy == code) & (loop.second.strategy == code)
        by_strategy[name] = {"n": int(rows.sum()),
                             "median_energy_increase_pct": median_or_none(inc[rows])}
    return {
        "n": n,
        "success_pct": 100.0 * float(loop.success.mean()),
        "n_failures": int(n - loop.success.sum()),
        "safe_pct": 100.0 * float(safe.mean()),
        "lost_control": int(loop.lost_control.sum()),
        "median_min_separation_m": float(np.median(loop.min_separation_m)),
        "median_energy_increase_pct": median_or_none(inc),
        "p90_energy_increase_pct": float(np.percentile(inc, 90)),
        "median_regret_pp": float(np.median(regret[finite])),
        "p90_regret_pp": float(np.percentile(regret[finite], 90)),
        "max_regret_pp": float(np.max(regret[finite])),
        "by_strategy": by_strategy,
        "strategy_disagreements": int(np.count_nonzero(loop.first.strategy
                                                       != loop.second.strategy)),
    }


def median_or_none(x: np.ndarray) -> float | None:
    return float(np.median(x)) if x.size else None


def meets_targets(summary: dict[str, Any]) -> dict[str, bool]:
    return {"success_pct": summary["success_pct"] >= TARGETS["success_pct"],
            "safe_pct": summary["safe_pct"] >= TARGETS["safe_pct"],
            "median_energy_increase_pct":
                summary["median_energy_increase_pct"] < TARGETS["median_energy_increase_pct"],
            "p90_regret_pp": summary["p90_regret_pp"] < TARGETS["p90_regret_pp"]}


def closed_loop_by_angle(loop: ClosedLoop) -> list[dict[str, Any]]:
    bins = angle_bin(loop.table.approach_angle_deg)
    edges = ANGLE_EDGES_DEG
    out = []
    for b in range(len(edges) - 1):
        rows = bins == b
        out.append({"angle_deg": [edges[b], edges[b + 1]], "n": int(rows.sum()),
                    "success_pct": 100.0 * float(loop.success[rows].mean()),
                    "median_energy_increase_pct": median_or_none(loop.energy_increase_pct[rows])})
    return out
