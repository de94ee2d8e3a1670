"""Three strategies against two (issue #12): what the third option buys, in closed loop on the
same encounters, overall and by approach angle (Fig. 10's ranges)."""

from __future__ import annotations

from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.dataset import DEFAULT_STRATEGIES
from trace_ocp.decide.decide import CODE_NAME, DecisionModel
from trace_ocp.decide.evaluate.closed_loop import ClosedLoop, closed_loop, median_or_none
from trace_ocp.decide.evaluate.tables import DatasetOptimum, Encounters
from trace_ocp.encounter import ANGLE_EDGES_DEG, angle_bin


def comparison_row(loop: ClosedLoop, config: TraceConfig = DEFAULT_CONFIG,
                   rows: np.ndarray | None = None) -> dict[str, Any]:
    """One decision's figures in the comparison on ``rows`` (None: all): success = flown
    feasible (≥ d_safe and ≤ V_max, labels.py's rule, in control), the ≥ 3.0 m and
    collision-free rates, the energy increase and the regret against the table's optimum, and
    the strategies flown (both UAVs)."""
    from trace_ocp.labels import feasible

    rows = np.arange(len(loop.table)) if rows is None else rows
    n = int(rows.size)
    lost = loop.lost_control[rows]
    sep = loop.min_separation_m[rows]
    inc = loop.energy_increase_pct[rows]
    ok = feasible(inc, sep, loop.max_speed_mps[rows], config) & ~lost
    safe = (sep >= config.separation_limit_m) & ~lost
    regret = loop.regret_pp[rows]
    finite = np.isfinite(regret)
    first, second = loop.first.strategy[rows], loop.second.strategy[rows]
    flown = {name: int(np.sum((first == c) & (second == c))) for c, name in CODE_NAME.items()}
    return {"n": n, "success_pct": 100.0 * float(ok.mean()), "n_success": int(ok.sum()),
            "safe_pct": 100.0 * float(safe.mean()),
            "collision_free_pct": 100.0 * float(loop.success[rows].mean()),
            "median_energy_increase_pct": median_or_none(inc[np.isfinite(inc)]),
            "p90_energy_increase_pct": float(np.percentile(inc[np.isfinite(inc)], 90)),
            "median_regret_pp": median_or_none(regret[finite]),
            "p90_regret_pp": float(np.percentile(regret[finite], 90)),
            "flown": flown}


def strategy_comparison(table: Encounters, models: DecisionModel, against: DecisionModel,
                        config: TraceConfig = DEFAULT_CONFIG) -> dict[str, Any]:
    """The decision of ``models`` (e.g. SC/DC/AC) against that of ``against`` (e.g. the committed
    SC/DC models) and the data set's optimum, in closed loop on the same encounters (each UAV
    from its own exact view), overall and by approach angle (Fig. 10's ranges). Regret is
    against the optimum of ``table`` (all its strategies)."""
    loops = {"learned": closed_loop(table, models, config),
             "against": closed_loop(table, against, config),
             "dataset_optimum": closed_loop(table, DatasetOptimum(table), config)}
    bins = angle_bin(table.approach_angle_deg)
    by_angle = []
    for b in range(len(ANGLE_EDGES_DEG) - 1):
        rows = np.flatnonzero(bins == b)
        entry: dict[str, Any] = {"angle_deg": [ANGLE_EDGES_DEG[b], ANGLE_EDGES_DEG[b + 1]],
                                 "n": int(rows.size)}
        for name, loop in loops.items():
            entry[name] = comparison_row(loop, config, rows) if rows.size else None
        by_angle.append(entry)
    return {"strategies": {"learned": list(getattr(models, "strategies", DEFAULT_STRATEGIES)),
                           "against": list(getattr(against, "strategies", DEFAULT_STRATEGIES)),
                           "dataset_optimum": list(table.strategies)},
            "overall": {name: comparison_row(loop, config) for name, loop in loops.items()},
            "by_angle": by_angle}
