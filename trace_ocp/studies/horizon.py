"""How the optimal SC, DC, AC and bump maneuvers move with the horizon t5 (issue #14, item 4).

``python -m trace_ocp.studies.horizon --n 200 --seed 7 --out docs/horizon`` optimizes SC, DC and AC
(AC on the planar DoE encounter lifted to a level 3-D one, :func:`trace_ocp.scenario.lifted`)
and the bump (below; ``--strategies`` picks among ``SC DC AC bump``) on the
same ``n`` DoE encounters for each horizon of ``--horizons`` (12, 16 and 20 s by default) with
the boundary method, each problem against its own straight-flight baseline over [0, t5] (eq.
25 integrates the rotor power over the horizon, so a percentage over a longer horizon has a
larger denominator: the energy increase is reported in J as well). For every optimum it flies
the maneuver once more, recorded, and measures how far each UAV is from its straight path
(original path *and* schedule) at t5, and how far the planned path strays from the original
one between t4 (where it is back on it, a waypoint) and t5. Writes ``results.csv`` (one row
per horizon, encounter and strategy), ``summary.json`` (per horizon and strategy: feasible
share, medians of the energy increase in J and %, of t2 and of the attribute, the attribute's
move against the first horizon, the distances off the path) and ``horizon.png``.

Only the horizon changes between the runs (``TraceConfig.horizon_s``): the maneuver's knots
t1–t4 depend on t_col and t2 alone, so t5 lengthens the last minimum-snap segment (from the
waypoint at t4, on the path, to the one at t5) and the flight.

The minimum-snap offset bump (``bump``, :mod:`trace_ocp.maneuvers.bump`, docs/maneuvers.md) is
solved by
IPOPT over the flown simulator (:func:`trace_ocp.optimize.flown.bump.solve_bump_ipopt`) on the same
planar
encounters, against the same straight-flight baseline of its horizon. Its box follows the
horizon by :func:`trace_ocp.maneuvers.bump.bump_bounds`' one rule, evaluated on the horizon's own
config: the end lies in the last ``end_window_s`` of the horizon and the peak leaves a fall of
at least ``fall_min_s`` before that window,

    t_end ∈ [t5 − end_window_s, t5],   t_peak ∈ [t2 + rise_min_s, t5 − end_window_s − fall_min_s],

(12 s: t_end ∈ [9, 12] s, t_peak ≤ 8 s; 16 s: [13, 16] s, ≤ 12 s; 20 s: [17, 20] s, ≤ 16 s),
lateral amplitude and split unchanged. ``--bump-t-end-min T`` (:func:`bump_settings_at`) nests
the boxes instead: t_end ∈ [T, t5] and t_peak ≤ T − fall_min_s at every horizon, so the box of
a shorter horizon lies in that of a longer one (docs/horizon.md: the same optima). The bump
rows carry its parameters (``t_peak_s``, ``t_end_s``, ``lateral_m``, ``split``; t2 is its
fixed start, ``attribute`` and the planned path after t4 are SC/DC/AC's and NaN here), the
bounds of its box, and ``planned_off_path_at_12s_m``: how far the planned bump is still off
its path at 12 s, the paper's horizon (0 when it ends there). Its summary adds the medians of
the parameters, how many optima sit on a bound, and the bump against the best feasible
SC/DC/AC optimum of the same encounter and horizon.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from trace_ocp.config import DEFAULT_BUMP_SETTINGS, DEFAULT_CONFIG, BumpSettings, TraceConfig
from trace_ocp.doe import sample_encounters
from trace_ocp.encounter import detect
from trace_ocp.files import save_figure, write_text
from trace_ocp.maneuvers import bump
from trace_ocp.optimize.boundary import solve_boundary
from trace_ocp.optimize.flown.bump import solve_bump_ipopt
from trace_ocp.scenario import Scenario, lifted
from trace_ocp.sim import bump as sim_bump
from trace_ocp.sim.flight import (
    fly_straight,
    maneuver_off_path_m,
)

HORIZONS_S = (12.0, 16.0, 20.0)
STRATEGIES = ("SC", "DC", "AC")
BUMP = bump.FAMILY
FAMILIES = (*STRATEGIES, BUMP)
# The paper's horizon, where the bump's planned offset is measured for every t5.
PAPER_HORIZON_S = DEFAULT_CONFIG.horizon_s
# A bump time within this of a bound counts as on it (IPOPT stops within ~1e-4 s of it).
BOUND_TOL_S = 1e-3

FIELDS = ("horizon_s", "encounter", "strategy", "feasible", "t2_s", "attribute",
          "energy_J", "baseline_energy_J", "energy_increase_J", "energy_increase_pct",
          "min_separation_m", "off_path_m", "planned_off_path_after_t4_m", "status",
          *bump.PARAM_NAMES, "t_peak_max_s", "t_end_min_s", "planned_off_path_at_12s_m")
BUMP_ONLY = FIELDS[FIELDS.index("status") + 1:]
FIGURE_DPI = 120


def _states(enc: Any, i: int, strategy: str) -> tuple[np.ndarray, np.ndarray]:
    scenario = Scenario(np.stack([enc.p_a[i], enc.p_b[i]]), np.stack([enc.v_a[i], enc.v_b[i]]))
    if strategy == "AC":
        scenario = lifted(scenario)
    return scenario.positions_m, scenario.velocities_mps


def _family(name: str) -> str:
    """A --strategies entry: SC/DC/AC in capitals, the bump as ``bump`` (any case)."""
    return BUMP if name.lower() == BUMP else name.upper()


def bump_row(problem: bump.BumpProblem, baseline_energy_J: float) -> dict[str, Any]:
    """The bump's columns of a row: IPOPT's flown optimum on ``problem`` and its recorded
    flight, for the distance off the path at t5; against ``baseline_energy_J``."""
    res = solve_bump_ipopt(problem)
    x = res.params.array()
    at_12 = bump.bump_reference(problem, x, np.array([PAPER_HORIZON_S])).pos_m[0, :, 0]
    straight_12 = problem.positions_m + problem.velocities_mps * PAPER_HORIZON_S
    base = baseline_energy_J
    return {"feasible": res.feasible(problem.config), "t2_s": problem.t_start_s,
            "attribute": float("nan"),
            "energy_J": res.energy_J, "baseline_energy_J": base,
            "energy_increase_J": res.energy_J - base,
            "energy_increase_pct": 100.0 * (res.energy_J - base) / base,
            "min_separation_m": res.min_separation_m,
            "off_path_m": float(sim_bump.off_path_m(problem, res.flight)[0]),
            "planned_off_path_after_t4_m": float("nan"), "status": res.status,
            **res.params.to_dict(), "t_peak_max_s": float(problem.upper[0]),
            "t_end_min_s": float(problem.lower[1]),
            "planned_off_path_at_12s_m": float(np.linalg.norm(at_12 - straight_12,
                                                              axis=-1).max())}


def bump_settings_at(horizon_s: float, settings: BumpSettings = DEFAULT_BUMP_SETTINGS,
                     t_end_min_s: float | None = None,
                     config: TraceConfig = DEFAULT_CONFIG) -> BumpSettings:
    """The bump's settings at horizon t5: ``settings`` as they are (the default rule, module
    docstring: t_end in the last ``end_window_s`` of each horizon), or, with ``t_end_min_s``,
    nested boxes: t_end ∈ [t_end_min_s, t5] and t_peak ≤ t_end_min_s − fall_min_s at every
    horizon (``end_window_s = t5 − t_end_min_s``), so the box of a shorter horizon lies in
    that of a longer one. Refuses a box the horizon cannot hold, naming the setting."""
    if t_end_min_s is not None:
        settings = dataclasses.replace(settings, end_window_s=float(horizon_s) - t_end_min_s)
    bump.bump_bounds(dataclasses.replace(config, horizon_s=float(horizon_s)), settings)
    return settings


def run(n: int, seed: int, horizons: Sequence[float] = HORIZONS_S,
        strategies: Sequence[str] = FAMILIES, config: TraceConfig = DEFAULT_CONFIG,
        progress: bool = True, bump_settings: BumpSettings = DEFAULT_BUMP_SETTINGS,
        bump_t_end_min_s: float | None = None) -> list[dict[str, Any]]:
    """One row per (horizon, encounter, strategy): the boundary method's optimum (SC, DC,
    AC) or IPOPT's (the bump, its box from each horizon's config, :func:`bump_settings_at`),
    flown."""
    for s in strategies:
        if s not in FAMILIES:
            raise ValueError(f"strategies: {s!r} is not one of {FAMILIES}")
    configs = {h: dataclasses.replace(config, horizon_s=float(h)) for h in horizons}
    # Refuses, before any solve, a box one of the horizons cannot hold.
    bump_at = ({h: bump_settings_at(h, bump_settings, bump_t_end_min_s, config)
                for h in horizons} if BUMP in strategies else {})
    enc = sample_encounters(n, seed, config)
    jobs = [(h, i, s) for h in horizons for i in range(n) for s in strategies]
    rows = []
    baselines: dict[tuple[float, int], float] = {}
    nan_bump = dict.fromkeys(BUMP_ONLY, float("nan"))
    for h, i, s in tqdm(jobs, desc="horizon", disable=not progress):
        cfg = configs[h]
        p, v = _states(enc, i, s)
        if (h, i) not in baselines:
            baselines[(h, i)] = float(fly_straight(p, v, cfg).energy_J[0].sum())
        base = baselines[(h, i)]
        if s == BUMP:
            problem = sim_bump.bump_problem(p, v, cfg, bump_at[h])
            rows.append({"horizon_s": float(h), "encounter": i, "strategy": s,
                         **bump_row(problem, base)})
            continue
        det = detect(p[0], v[0], p[1], v[1], d_col=cfg.d_col_m, horizon_s=cfg.horizon_s)
        res = solve_boundary(p, v, det.t_col, s, cfg, baseline_energy_J=base)
        rows.append({
            "horizon_s": float(h), "encounter": i, "strategy": s,
            "feasible": bool(res.feasible(cfg)), "t2_s": res.t2_s,
            "attribute": res.attribute, "energy_J": res.energy_J, "baseline_energy_J": base,
            "energy_increase_J": res.energy_J - base,
            "energy_increase_pct": 100.0 * (res.energy_J - base) / base,
            "min_separation_m": res.min_separation_m,
            **dict(zip(("off_path_m", "planned_off_path_after_t4_m"),
                       maneuver_off_path_m(s, p, v, det.t_col, res.t2_s, res.attribute, cfg),
                       strict=True)),
            "status": res.status, **nan_bump})
    return rows


def summarize(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per horizon and strategy (module docstring); the attribute's move is against the
    first horizon's optimum of the same encounter, over the encounters feasible at both. The
    bump's block is :func:`summarize_bump`'s."""
    horizons = sorted({r["horizon_s"] for r in rows})
    first = {(r["encounter"], r["strategy"]): r for r in rows if r["horizon_s"] == horizons[0]}
    out: dict[str, Any] = {}
    for h in horizons:
        for s in sorted({r["strategy"] for r in rows}, key=FAMILIES.index):
            rs = [r for r in rows if r["horizon_s"] == h and r["strategy"] == s]
            if s == BUMP:
                out[f"{h:g}s/{s}"] = summarize_bump(rows, h, first)
                continue
            ok = [r for r in rs if r["feasible"]]
            moved = [abs(r["attribute"] - first[(r["encounter"], s)]["attribute"]) for r in ok
                     if first[(r["encounter"], s)]["feasible"]]

            def med(key: str, sub: list[dict[str, Any]] = ok) -> float | None:
                return float(np.median([r[key] for r in sub])) if sub else None

            out[f"{h:g}s/{s}"] = {
                "n": len(rs), "feasible_pct": 100.0 * len(ok) / max(len(rs), 1),
                "median_energy_increase_J": med("energy_increase_J"),
                "median_energy_increase_pct": med("energy_increase_pct"),
                "median_baseline_energy_J": med("baseline_energy_J", rs),
                "median_t2_s": med("t2_s"), "median_attribute": med("attribute"),
                "median_attribute_move": float(np.median(moved)) if moved else None,
                "max_attribute_move": float(np.max(moved)) if moved else None,
                "median_off_path_m": med("off_path_m"),
                "max_off_path_m": float(max(r["off_path_m"] for r in ok)) if ok else None,
                "median_planned_off_path_after_t4_m": med("planned_off_path_after_t4_m"),
                "max_planned_off_path_after_t4_m": float(max(
                    r["planned_off_path_after_t4_m"] for r in ok)) if ok else None}
    return out


def _count(flags: Any) -> int:
    return int(sum(bool(f) for f in flags))


def _median(values: Sequence[float]) -> float | None:
    return float(np.median(values)) if len(values) else None


def summarize_bump(rows: Sequence[dict[str, Any]], horizon_s: float,
                   first: dict[tuple[int, str], dict[str, Any]]) -> dict[str, Any]:
    """The bump at one horizon (module docstring): medians over its feasible optima, optima on
    a bound of the box, parameter moves against the first horizon, and the bump against the
    best feasible SC/DC/AC optimum of the same encounter (over the strategies run)."""
    at = [r for r in rows if r["horizon_s"] == horizon_s]
    rs = [r for r in at if r["strategy"] == BUMP]
    ok = [r for r in rs if r["feasible"]]
    tol = BOUND_TOL_S
    out: dict[str, Any] = {
        "n": len(rs), "feasible_pct": 100.0 * len(ok) / max(len(rs), 1),
        "median_energy_increase_J": _median([r["energy_increase_J"] for r in ok]),
        "median_energy_increase_pct": _median([r["energy_increase_pct"] for r in ok]),
        "median_baseline_energy_J": _median([r["baseline_energy_J"] for r in rs]),
        **{f"median_{k}": _median([r[k] for r in ok]) for k in bump.PARAM_NAMES},
        **{f"range_{k}": [float(min(r[k] for r in ok)), float(max(r[k] for r in ok))]
           if ok else None for k in bump.PARAM_NAMES},
        "t_end_at_horizon": _count(r["t_end_s"] >= horizon_s - tol for r in ok),
        "t_end_at_lower_bound": _count(r["t_end_s"] <= r["t_end_min_s"] + tol for r in ok),
        "t_peak_at_upper_bound": _count(r["t_peak_s"] >= r["t_peak_max_s"] - tol for r in ok),
        "t_peak_max_s": _median([r["t_peak_max_s"] for r in rs]),
        "t_end_min_s": _median([r["t_end_min_s"] for r in rs]),
        "median_off_path_m": _median([r["off_path_m"] for r in ok]),
        "max_off_path_m": float(max(r["off_path_m"] for r in ok)) if ok else None,
        "median_planned_off_path_at_12s_m": _median([r["planned_off_path_at_12s_m"]
                                                     for r in ok]),
        "max_planned_off_path_at_12s_m": float(max(r["planned_off_path_at_12s_m"]
                                                   for r in ok)) if ok else None}
    for k in ("t_peak_s", "lateral_m"):
        moved = [abs(r[k] - first[(r["encounter"], BUMP)][k]) for r in ok
                 if first[(r["encounter"], BUMP)]["feasible"]]
        out[f"median_{k}_move"] = _median(moved)
    for name, group in (("vs_best_sc_dc_ac", STRATEGIES), ("vs_best_sc_dc", ("SC", "DC")),
                        ("vs_ac", ("AC",))):
        if any(r["strategy"] in group for r in at):
            out[name] = _versus(at, ok, group)
    return out


def _panel_key(key: str, strategy: str) -> str:
    if strategy == BUMP and key == "planned_off_path_after_t4_m":
        return "planned_off_path_at_12s_m"
    return key


def _versus(at: Sequence[dict[str, Any]], ok: Sequence[dict[str, Any]],
            group: Sequence[str]) -> dict[str, Any]:
    """The feasible bump optima ``ok`` against the cheapest feasible optimum of ``group`` of
    the same encounter (rows ``at`` of one horizon)."""
    others: dict[int, dict[str, Any]] = {}
    for r in at:
        if r["strategy"] in group and r["feasible"]:
            best = others.get(r["encounter"])
            if best is None or r["energy_increase_J"] < best["energy_increase_J"]:
                others[r["encounter"]] = r
    both = [(r, others[r["encounter"]]) for r in ok if r["encounter"] in others]
    ratios = [b["energy_increase_J"] / o["energy_increase_J"] for b, o in both
              if o["energy_increase_J"] > 0.0]
    return {
        "n_both_feasible": len(both),
        "bump_feasible_only": _count(r["encounter"] not in others for r in ok),
        "bump_beats": _count(b["energy_increase_J"] < o["energy_increase_J"] for b, o in both),
        "best_strategy_counts": {s: _count(o["strategy"] == s for _, o in both) for s in group},
        "median_best_energy_increase_J": _median([o["energy_increase_J"] for _, o in both]),
        "median_best_energy_increase_pct": _median([o["energy_increase_pct"] for _, o in both]),
        "median_ratio_bump_to_best": _median(ratios),
        "p10_ratio_bump_to_best": float(np.percentile(ratios, 10)) if ratios else None,
        "p90_ratio_bump_to_best": float(np.percentile(ratios, 90)) if ratios else None}


def plot(rows: Sequence[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    horizons = sorted({r["horizon_s"] for r in rows})
    strategies = [s for s in FAMILIES if any(r["strategy"] == s for r in rows)]
    fig, axes = plt.subplots(1, 4, figsize=(18, 4))
    panels = (("energy_increase_J", "energy increase (J)"),
              ("energy_increase_pct", "energy increase (%)"),
              ("planned_off_path_after_t4_m", "planned path off the original (m):\n"
               "SC/DC/AC after t4, bump at 12 s"),
              ("off_path_m", "off the path at t5 (m)"))
    width = 0.8 / len(horizons)
    for ax, (key, label) in zip(axes, panels, strict=True):
        for k, h in enumerate(horizons):
            # The bump has no waypoint t4: it shows its planned offset at 12 s there.
            data = [[r[_panel_key(key, s)] for r in rows if r["horizon_s"] == h
                     and r["strategy"] == s and r["feasible"]] for s in strategies]
            pos = np.arange(len(strategies)) + (k - (len(horizons) - 1) / 2) * width
            ax.boxplot(data, positions=pos, widths=width * 0.9, showfliers=False,
                       patch_artist=True, boxprops={"facecolor": f"C{k}", "alpha": 0.6},
                       medianprops={"color": "k"})
            ax.plot([], [], color=f"C{k}", lw=6, alpha=0.6, label=f"t5 = {h:g} s")
        ax.set_xticks(np.arange(len(strategies)), strategies)
        ax.set_ylabel(label)
    axes[0].legend(fontsize=8)
    fig.suptitle("Optimal maneuvers by horizon (feasible optima; boxes: quartiles, whiskers "
                 "1.5 IQR)")
    fig.tight_layout()
    try:
        save_figure(fig, path, flag="--out", dpi=FIGURE_DPI, bbox_inches="tight")
    finally:
        plt.close(fig)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise ValueError(message)


def main(argv: Sequence[str] | None = None) -> int:
    parser = _Parser(prog="python -m trace_ocp.studies.horizon",
                     description="How the optimal SC/DC/AC and bump maneuvers move with the "
                                 "horizon.")
    parser.add_argument("--n", type=int, default=200)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--horizons", type=float, nargs="+", default=list(HORIZONS_S))
    parser.add_argument("--strategies", nargs="+", type=_family, default=list(FAMILIES),
                        choices=list(FAMILIES))
    parser.add_argument("--bump-t-end-min", type=float, default=None,
                        help="nested bump boxes: t_end in [this, t5] and t_peak up to this - "
                             "fall_min_s at every horizon (default: t_end in the last "
                             "BumpSettings.end_window_s of each horizon)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--no-progress", dest="progress", action="store_false")
    try:
        args = parser.parse_args(argv)
        if args.n < 1:
            raise ValueError(f"--n: must be >= 1, got {args.n}")
        if args.seed < 0:
            raise ValueError(f"--seed: must be >= 0, got {args.seed}")
        for h in args.horizons:
            dataclasses.replace(DEFAULT_CONFIG, horizon_s=h)  # refuses a bad horizon by name
        if args.bump_t_end_min is not None and BUMP in args.strategies:
            try:
                for h in args.horizons:
                    bump_settings_at(h, t_end_min_s=args.bump_t_end_min)
            except ValueError as exc:
                raise ValueError(f"--bump-t-end-min: {exc}") from None
        rows = run(args.n, args.seed, args.horizons, args.strategies, progress=args.progress,
                   bump_t_end_min_s=args.bump_t_end_min)
        args.out.mkdir(parents=True, exist_ok=True)
        lines = [",".join(FIELDS)] + [",".join(str(r[f]) for f in FIELDS) for r in rows]
        write_text(args.out / "results.csv", "\n".join(lines) + "\n", flag="--out")
        summary = {"n": args.n, "seed": args.seed, "horizons_s": args.horizons,
                   "bump_t_end_min_s": args.bump_t_end_min,
                   "by_horizon": summarize(rows)}
        write_text(args.out / "summary.json", json.dumps(summary, indent=2) + "\n",
                   flag="--out")
        plot(rows, args.out / "horizon.png")
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(summary["by_horizon"], indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
