"""The robustness studies of the closed loop: the safety-margin sweep and the sensing noise
(each UAV sees the other with its own Gaussian noise) per decision policy."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.decide.decide import PAPER_POLICY, ROBUST_POLICY, DecisionPolicy
from trace_ocp.decide.evaluate.closed_loop import closed_loop, loop_summary
from trace_ocp.decide.evaluate.tables import Encounters
from trace_ocp.decide.evaluate.views import agreement

# σ of the position (m) and velocity (m/s) noise levels of the robustness study (issue #9).
NOISE_LEVELS = ((0.1, 0.1), (0.3, 0.3))

# Safety-margin quantiles of the trade-off sweep (None: no margin).
MARGIN_SWEEP = (None, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.96, 0.97, 0.98, 0.99, 1.0)

# Seeds of the noise study: each draws both UAVs' noise afresh; the mean is reported.
NOISE_SEEDS = (0, 1, 2)
# A policy of the noise study that keeps the models' own (saved) safety margin.
SAVED_MARGIN = "saved"


def noise_policies() -> dict[str, tuple[Any, Any]]:
    """Decision policies of the noise study: name → (policy, margin quantile or the models'
    saved one)."""
    d_safe = DEFAULT_CONFIG.d_safe_m
    wide = DecisionPolicy(detection_radius_m=2.0 * d_safe, allow_sc=False)
    return {"paper": (PAPER_POLICY, SAVED_MARGIN),
            "radius d_safe": (DecisionPolicy(detection_radius_m=d_safe), SAVED_MARGIN),
            "radius d_safe, SC only if p_dc <= 0.05": (
                DecisionPolicy(detection_radius_m=d_safe, sc_max_p_dc=0.05), SAVED_MARGIN),
            "robust (radius d_safe, DC only)": (ROBUST_POLICY, SAVED_MARGIN),
            "radius 2 d_safe, DC only": (wide, SAVED_MARGIN),
            "radius 2 d_safe, DC only, margin q 0.99": (wide, 0.99)}


def noise_study(table: Encounters, models: Any, config: TraceConfig = DEFAULT_CONFIG,
                seeds: Sequence[int] = NOISE_SEEDS, progress: Any = None) -> list[dict[str, Any]]:
    """Per decision policy and noise level: disagreement and closed loop, averaged over the
    seeds (each seed draws both UAVs' noise afresh)."""
    rows = []
    for name, (policy, q) in noise_policies().items():
        m = models if q == SAVED_MARGIN else models.with_margin(q)
        for level in ((0.0, 0.0), *NOISE_LEVELS):
            per_seed = []
            for seed in (seeds if level != (0.0, 0.0) else seeds[:1]):
                loop = closed_loop(table, m, config, sigma_position_m=level[0],
                                   sigma_velocity_mps=level[1], seed=seed, policy=policy)
                a = agreement(loop.first, loop.second)
                fail = ~loop.success
                split = a["rows"]["maneuver"] | a["rows"]["strategy"]
                per_seed.append(loop_summary(loop, config) | {
                    k: a[k] for k in ("role_conflict_pct", "maneuver_disagree_pct",
                                      "strategy_disagree_pct", "any_discrete_disagree_pct")} | {
                    "failures_maneuver_or_strategy_differ": int((fail & split).sum()),
                    "failures_same_strategy": int((fail & ~split).sum())})
                if progress is not None:
                    progress.update(1)
            keys = ("success_pct", "safe_pct", "median_energy_increase_pct", "p90_regret_pp",
                    "role_conflict_pct", "maneuver_disagree_pct", "strategy_disagree_pct",
                    "any_discrete_disagree_pct", "failures_maneuver_or_strategy_differ",
                    "failures_same_strategy")
            rows.append({"policy": name, "noise": level, "seeds": len(per_seed),
                         **{k: float(np.mean([r[k] for r in per_seed])) for k in keys},
                         "min_success_pct": float(min(r["success_pct"] for r in per_seed))})
    return rows


def margin_sweep(table: Encounters, models: Any, config: TraceConfig = DEFAULT_CONFIG,
                 quantiles: Sequence[float | None] = MARGIN_SWEEP, progress: Any = None
                 ) -> list[dict[str, Any]]:
    """The closed loop (exact views, paper policy) for each safety-margin quantile."""
    rows = []
    for q in quantiles:
        m = models.with_margin(q)
        s = loop_summary(closed_loop(table, m, config), config)
        rows.append({"margin": q if q is not None else 0.0, "quantile": q,
                     "margins": dict(m.margins), **{k: s[k] for k in (
                         "success_pct", "safe_pct", "median_energy_increase_pct",
                         "p90_regret_pp", "n_failures")}})
        if progress is not None:
            progress.update(1)
    return rows
