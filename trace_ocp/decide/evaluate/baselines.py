"""Baselines: ORCA next to TRACE on the same encounters (issue #14, ``evaluate --baselines
orca``, docs/orca.md), overall, per 30° approach-angle range and on the exact symmetric cases."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.dataset import DEFAULT_STRATEGIES
from trace_ocp.decide.decide import fly_decisions
from trace_ocp.decide.evaluate.horizons import on_horizon, per_horizon
from trace_ocp.decide.evaluate.tables import DatasetOptimum, Encounters
from trace_ocp.decide.evaluate.views import decide_views, exact_views

BASELINES = ("orca",)

# The comparison's approach-angle ranges: 30° wide (issue #14), finer than Fig. 10's 45°.
COMPARISON_ANGLE_EDGES_DEG = (0.0, 30.0, 60.0, 90.0, 120.0, 150.0, 180.0)

# ORCA's time horizons τ flown on the exact symmetric encounters besides the settings' own:
# whether ORCA deadlocks there depends on τ against the time to collision (docs/orca.md).
DEADLOCK_TIME_HORIZONS_S = (3.0, 5.0, 8.0)


@dataclass(frozen=True, eq=False)
class MethodFlight:
    """One method flown on N encounters, (N,) arrays: what the comparison tabulates.
    ``off_path_m`` / ``off_schedule_m``: the largest over the UAVs, at the horizon, of the
    distance to the original straight line / to the original schedule's point."""

    energy_increase_pct: np.ndarray
    min_separation_m: np.ndarray
    max_speed_mps: np.ndarray
    lost_control: np.ndarray
    off_path_m: np.ndarray
    off_schedule_m: np.ndarray
    deadlocked: np.ndarray


def fly_decision_model(positions_m: np.ndarray, velocities_mps: np.ndarray, models: Any,
                       config: TraceConfig = DEFAULT_CONFIG, t_col_s: np.ndarray | None = None
                       ) -> MethodFlight:
    """Both UAVs decide from exact views and fly their decisions, recorded so that the end of
    each path is known (the closed loop of :func:`closed_loop`, plus the distance off the path
    at the horizon); each encounter on its first sight's horizon (``t_col_s``,
    :mod:`~trace_ocp.decide.evaluate.horizons`)."""
    from trace_ocp.decide.orca import off_path_m
    from trace_ocp.sim.flight import energy_increase_pct

    def fly(rows: np.ndarray, cfg: TraceConfig) -> MethodFlight:
        p, v = positions_m[rows], velocities_mps[rows]
        first, second = decide_views(p, v, exact_views(p, v), on_horizon(models, config, cfg),
                                     cfg)
        flight, base = fly_decisions(first, second, cfg, record=True)
        with np.errstate(invalid="ignore"):
            increase = energy_increase_pct(flight.energy_J.sum(axis=1),
                                           base.energy_J.sum(axis=1))
        line, sched = off_path_m(flight.positions[:, :, -1, :p.shape[-1]], p, v, cfg.horizon_s)
        return MethodFlight(increase, flight.min_separation_m.copy(),
                            flight.max_speed_mps.max(axis=1), flight.lost_control.any(axis=1),
                            line.max(axis=1), sched.max(axis=1), np.zeros(rows.size, dtype=bool))

    return per_horizon(t_col_s, positions_m.shape[0], config, fly)


def fly_orca_method(positions_m: np.ndarray, velocities_mps: np.ndarray,
                    config: TraceConfig = DEFAULT_CONFIG, settings: Any = None,
                    t_col_s: np.ndarray | None = None) -> MethodFlight:
    """ORCA (:mod:`trace_ocp.decide.orca`) flown on the same encounters, each on its first
    sight's horizon (``t_col_s``)."""
    from trace_ocp.decide.orca import DEFAULT_SETTINGS, fly_orca

    def fly(rows: np.ndarray, cfg: TraceConfig) -> MethodFlight:
        f = fly_orca(positions_m[rows], velocities_mps[rows], cfg,
                     DEFAULT_SETTINGS if settings is None else settings)
        return MethodFlight(f.energy_increase_pct, f.min_separation_m, f.max_speed_mps,
                            f.lost_control, f.off_path_m, f.off_schedule_m, f.deadlocked)

    return per_horizon(t_col_s, positions_m.shape[0], config, fly)


def _method_row(m: MethodFlight, rows: np.ndarray, config: TraceConfig) -> dict[str, Any]:
    from trace_ocp.labels import feasible

    inc = m.energy_increase_pct[rows]
    sep = m.min_separation_m[rows]
    lost = m.lost_control[rows]
    ok = feasible(np.where(lost, np.inf, 0.0), sep, m.max_speed_mps[rows], config)
    n = int(rows.sum())

    def pct(x: np.ndarray) -> float | None:
        return 100.0 * float(np.mean(x)) if n else None

    def q(x: np.ndarray, p: float) -> float | None:
        return float(np.percentile(x, p)) if n else None

    return {"n": n, "success_pct": pct((sep >= config.d_col_m) & ~lost),
            "safe_pct": pct((sep >= config.separation_limit_m) & ~lost),
            "feasible_pct": pct(ok),
            "min_separation_m": float(sep.min()) if n else None,
            "median_energy_increase_pct": q(inc, 50), "p90_energy_increase_pct": q(inc, 90),
            "median_off_path_m": q(m.off_path_m[rows], 50),
            "p90_off_path_m": q(m.off_path_m[rows], 90),
            "max_off_path_m": float(m.off_path_m[rows].max()) if n else None,
            "median_off_schedule_m": q(m.off_schedule_m[rows], 50),
            "deadlocks": int(m.deadlocked[rows].sum())}


def check_baselines(baselines: Sequence[str]) -> None:
    """``ValueError`` naming ``--baselines`` for an unknown baseline or a missing extra."""
    from trace_ocp.decide.orca import MISSING_EXTRA, available

    for b in baselines:
        if b not in BASELINES:
            raise ValueError(f"--baselines: unknown baseline {b!r} (known: "
                             f"{', '.join(BASELINES)})")
    if "orca" in baselines and not available():
        raise ValueError(f"--baselines: {MISSING_EXTRA}")


def comparison_bins(approach_angle_deg: np.ndarray) -> np.ndarray:
    """Index of the 30° range (0…5) of each approach angle."""
    edges = np.asarray(COMPARISON_ANGLE_EDGES_DEG)
    return np.clip(np.searchsorted(edges, approach_angle_deg, side="right") - 1, 0,
                   len(edges) - 2)


def symmetric_cases(models: Any, config: TraceConfig = DEFAULT_CONFIG, settings: Any = None,
                    time_horizons_s: Sequence[float] = DEADLOCK_TIME_HORIZONS_S,
                    against: Any = None) -> list[dict[str, Any]]:
    """The exact symmetric head-on and 90° crossing
    (:func:`trace_ocp.decide.orca.symmetric_encounters`)
    flown by TRACE's learned decision (and the ``against`` models' when given) and by ORCA at
    its settings and at each τ of ``time_horizons_s``: separation, energy, distance off the
    schedule, deadlock."""
    import dataclasses

    from trace_ocp.decide.orca import DEFAULT_SETTINGS, symmetric_encounters

    base = DEFAULT_SETTINGS if settings is None else settings
    cases = symmetric_encounters(config)
    p = np.stack([c[0] for c in cases.values()])
    v = np.stack([c[1] for c in cases.values()])
    methods = {"TRACE (learned)": fly_decision_model(p, v, models, config)}
    if against is not None:
        methods[_against_name(against)] = fly_decision_model(p, v, against, config)
    taus = [base.time_horizon_s, *(t for t in time_horizons_s if t != base.time_horizon_s)]
    for tau in taus:
        methods[f"ORCA tau {tau:g} s"] = fly_orca_method(
            p, v, config, dataclasses.replace(base, time_horizon_s=tau))
    out = []
    for i, name in enumerate(cases):
        for method, m in methods.items():
            out.append({"case": name, "method": method,
                        "min_separation_m": float(m.min_separation_m[i]),
                        "energy_increase_pct": float(m.energy_increase_pct[i]),
                        "off_schedule_m": float(m.off_schedule_m[i]),
                        "off_path_m": float(m.off_path_m[i]),
                        "deadlocked": bool(m.deadlocked[i])})
    return out


def _against_name(models: Any) -> str:
    """The comparison's name of other learned models: their strategies."""
    return f"TRACE {'/'.join(getattr(models, 'strategies', DEFAULT_STRATEGIES))} (learned)"


def baseline_comparison(table: Encounters, models: Any, config: TraceConfig = DEFAULT_CONFIG,
                        baselines: Sequence[str] = BASELINES, orca_settings: Any = None,
                        against: Any = None) -> dict[str, Any]:
    """TRACE's learned decision, the data set's optimum, the ``against`` models' learned
    decision (e.g. the SC/DC one beside the bump's) and each baseline flown on the same
    encounters: overall and per 30° approach-angle range, plus the exact symmetric cases."""
    check_baselines(baselines)
    p, v, t_col = table.positions_m, table.velocities_mps, table.t_col_s
    methods = {"TRACE (learned)": fly_decision_model(p, v, models, config, t_col),
               "data-set optimum": fly_decision_model(p, v, DatasetOptimum(table), config,
                                                      t_col)}
    if against is not None:
        methods[_against_name(against)] = fly_decision_model(p, v, against, config, t_col)
    if "orca" in baselines:
        methods["ORCA"] = fly_orca_method(p, v, config, orca_settings, t_col)
    bins = comparison_bins(table.approach_angle_deg)
    edges = COMPARISON_ANGLE_EDGES_DEG
    everything = np.ones(len(table), dtype=bool)
    result: dict[str, Any] = {
        "methods": {name: _method_row(m, everything, config) for name, m in methods.items()},
        "by_angle": [{"angle_deg": [edges[b], edges[b + 1]],
                      **{name: _method_row(m, bins == b, config) for name, m in methods.items()}}
                     for b in range(len(edges) - 1)],
    }
    if "orca" in baselines:
        from dataclasses import asdict

        from trace_ocp.decide.orca import DEFAULT_SETTINGS

        s = DEFAULT_SETTINGS if orca_settings is None else orca_settings
        result["orca_settings"] = asdict(s)
        result["symmetric_cases"] = symmetric_cases(models, config, s, against=against)
    return result
