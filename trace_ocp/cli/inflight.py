"""``evaluate --scenarios FILE``: the decision in flight on a user's own encounters
(docs/inflight.md). Each scenario is flown once per seed with every UAV running the onboard
loop at the sensor rate under the given sensing; with ``--baselines orca`` ORCA flies the same
scenarios under the same sensing, seeds and noise. Scenarios of any number of UAVs (≥ 2), one
batch per number; for more than two a record's ``min_separation_m`` is its worst pair's and
``energy_increase_pct`` the mean over its UAVs (docs/inflight.md "N UAVs"). One record per
scenario and seed in ``encounters``; the summary per method."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, DEFAULT_INFLIGHT_SETTINGS, TraceConfig

__all__ = ["inflight_text", "run_inflight"]

# Seeds served by one run (each seed flies every scenario once more).
MAX_SEEDS = 100


def _checked_args(args: argparse.Namespace) -> tuple[Any, int, tuple[str, ...]]:
    from trace_ocp.decide.loop import Sensing

    noise = args.noise if args.noise is not None else (0.0, 0.0)
    try:
        sensing = Sensing(float(noise[0]), float(noise[1]))
    except ValueError as exc:
        raise ValueError(f"--noise: {exc}") from None
    seeds = args.seeds if args.seeds is not None else 1
    if not 1 <= seeds <= MAX_SEEDS:
        raise ValueError(f"--seeds: must be in [1, {MAX_SEEDS}], got {seeds}")
    if args.seed < 0:
        raise ValueError(f"--seed: must be >= 0, got {args.seed}")
    for flag in ("data", "against", "margin_quantile"):
        if getattr(args, flag, None) is not None:
            raise ValueError(f"--{flag.replace('_', '-')}: not used with --scenarios")
    return sensing, seeds, tuple(args.baselines)


def _groups(scenarios: list) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The scenarios by their number of UAVs (one batch each, in order of first appearance):
    (their indices in the file, positions (B, U, dim), velocities)."""
    dims = {s.dim for s in scenarios}
    if len(dims) != 1:
        raise ValueError("--scenarios: all scenarios must have the same dimension (2 or 3)")
    sizes = list(dict.fromkeys(s.n_uavs for s in scenarios))
    out = []
    for size in sizes:
        rows = np.array([i for i, s in enumerate(scenarios) if s.n_uavs == size])
        out.append((rows, np.stack([scenarios[i].positions_m for i in rows]),
                    np.stack([scenarios[i].velocities_mps for i in rows])))
    return out


def run_inflight(args: argparse.Namespace, config: TraceConfig = DEFAULT_CONFIG) -> dict:
    """Fly every scenario × seed with the loop (and the baselines): the JSON-ready result."""
    from tqdm import tqdm

    from trace_ocp.decide.loop import fly_in_flight
    from trace_ocp.learn import DecisionModels
    from trace_ocp.learn.persist import DEFAULT_MODEL_DIR
    from trace_ocp.scenario import load_scenarios

    sensing, n_seeds, baselines = _checked_args(args)
    scenarios = load_scenarios(args.scenarios, config)
    groups = _groups(scenarios)
    if "orca" in baselines:
        from trace_ocp.decide.orca import _rvo

        try:
            _rvo()
        except ImportError as exc:
            raise ValueError(f"--baselines: {exc}") from None
    path = DEFAULT_MODEL_DIR if args.models is None else args.models
    try:
        models = DecisionModels.load(path)
    except ValueError as exc:
        raise ValueError(f"--models: {exc}") from None
    seeds = [args.seed + k for k in range(n_seeds)]
    flights = {"trace": []} | {name: [] for name in baselines}
    settings = DEFAULT_INFLIGHT_SETTINGS
    backend = getattr(args, "backend", None) or "python"
    with tqdm(total=len(seeds) * len(flights) * len(groups), desc="evaluate in flight",
              unit="run", disable=args.no_progress) as bar:
        for seed in seeds:
            # Per method, per scenario in file order: (its group's flights, its row there).
            runs: dict[str, list] = {name: [None] * len(scenarios) for name in flights}
            for rows, p, v in groups:
                flown = {"trace": _fly(fly_in_flight, p, v, models, sensing, seed, settings,
                                       config, backend)}
                bar.update()
                if "orca" in baselines:
                    from trace_ocp.decide.loop.orca_loop import fly_orca_in_flight

                    flown["orca"] = fly_orca_in_flight(p, v, sensing=sensing, seed=seed,
                                                       settings=settings, config=config)
                    bar.update()
                for name, result in flown.items():
                    for k, b in enumerate(rows):
                        runs[name][b] = (result, k)
            for name in flights:
                flights[name].append(runs[name])
    return _report(args, path, scenarios, seeds, sensing, settings, flights, config)


def _fly(fly_in_flight: Any, p: np.ndarray, v: np.ndarray, models: Any, sensing: Any,
         seed: int, settings: Any, config: TraceConfig, backend: str) -> Any:
    """One seed's flights with the loop of ``backend``; a set or config the C cannot take is
    one line naming --backend."""
    if backend == "python":
        return fly_in_flight(p, v, models, sensing=sensing, seed=seed, settings=settings,
                             config=config)
    try:
        return fly_in_flight(p, v, models, sensing=sensing, seed=seed, settings=settings,
                             config=config, backend=backend)
    except ValueError as exc:
        raise ValueError(f"--backend: c cannot fly these models: {exc}") from None


def _record(result: Any, b: int, *, events: bool) -> dict:
    out = {"min_separation_m": float(result.min_separation_m[b]),
           "energy_increase_pct": float(result.energy_increase_pct[b]),
           "success": bool(result.success[b]), "lost_control": bool(result.lost_control[b]),
           "strategies": result.strategies[b], "redecisions": int(result.redecisions[b])}
    if events:
        out["events"] = result.events[b]
    return out


def _summary(records: list[dict], config: TraceConfig) -> dict:
    from trace_ocp.decide.loop.fly import flight_summary

    return flight_summary(*(np.array([r.get(k, 0) for r in records]) for k in (
        "min_separation_m", "energy_increase_pct", "lost_control", "redecisions")), config)


def _report(args: argparse.Namespace, models_path: Path, scenarios: list, seeds: list[int],
            sensing: Any, settings: Any, flights: dict, config: TraceConfig) -> dict:
    encounters, per_method = [], {name: [] for name in flights}
    for k, seed in enumerate(seeds):
        for b in range(len(scenarios)):
            trace, row = flights["trace"][k][b]
            record = {"scenario": b, "seed": seed,
                      "t_col_first_s": _finite(trace.t_col_first_s[row]),
                      "horizon_s": float(trace.horizon_s[row]),
                      **_record(trace, row, events=True)}
            per_method["trace"].append(record)
            for name in flights:
                if name != "trace":
                    other = _record(*flights[name][k][b], events=False)
                    record[name] = other
                    per_method[name].append(other)
            encounters.append(record)
    return {"mode": "in-flight", "scenarios": str(args.scenarios), "models": str(models_path),
            "backend": getattr(args, "backend", None) or "python",
            "sensing": sensing.to_dict(settings.sensor_rate_hz), "seeds": seeds,
            "settings": {"act_t_col_s": settings.act_t_col_s,
                         "window_samples": settings.window_samples,
                         "confirm_samples": settings.confirm_samples,
                         "switch_samples": settings.switch_samples,
                         "ambiguity_sigmas": settings.ambiguity_sigmas,
                         "plan_margin_m": settings.plan_margin_m,
                         "plan_margin_sigmas": settings.plan_margin_sigmas,
                         # The joint decision of more than two UAVs (decide/loop/joint.py).
                         "cluster_t_col_s": settings.cluster_t_col_s,
                         "link_t_col_s": settings.link_t_col_s,
                         "cluster_margin_m": settings.cluster_margin_m,
                         "cluster_margin_sigmas": settings.cluster_margin_sigmas},
            "summary": {name: _summary(rows, config) for name, rows in per_method.items()},
            "encounters": encounters}


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def inflight_text(result: dict) -> str:
    """The summary table: one row per method."""
    s = result["sensing"]
    lines = [f"in flight: {len(result['encounters'])} flights ({len(result['seeds'])} seeds), "
             f"sensing sigma {s['sigma_position_m']} m, {s['sigma_velocity_mps']} m/s at "
             f"{s['rate_hz']} Hz, models {result['models']}"
             + (", the loop in C" if result.get("backend") == "c" else ""),
             f"{'method':8} {'n':>5} {'<d_col':>7} {'>=d_safe %':>11} {'min sep m':>10} "
             f"{'median +E %':>12} {'p90 +E %':>9} {'re-decisions':>13}"]
    for name, m in result["summary"].items():
        med = "-" if m["median_energy_increase_pct"] is None \
            else f"{m['median_energy_increase_pct']:.4f}"
        p90 = "-" if m["p90_energy_increase_pct"] is None \
            else f"{m['p90_energy_increase_pct']:.4f}"
        lines.append(f"{name:8} {m['n']:5d} {m['below_d_col']:7d} {m['safe_pct']:11.1f} "
                     f"{m['min_separation_m']:10.2f} {med:>12} {p90:>9} {m['redecisions']:13d}")
    return "\n".join(lines)
