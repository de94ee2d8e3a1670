"""How the optimal SC, DC and AC maneuvers move with the horizon t5 (issue #14, item 4).

``python -m trace_ocp.horizon --n 200 --seed 7 --out docs/horizon`` optimizes SC, DC and AC
(the planar DoE encounter lifted to a level 3-D one, :func:`trace_ocp.scenario.lifted`) on the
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

from trace_ocp.boundary import solve_boundary
from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.doe import sample_encounters
from trace_ocp.encounter import detect
from trace_ocp.files import save_figure, write_text
from trace_ocp.flight import (
    fly_plan,
    fly_straight,
    inner_times_s,
    maneuver_reference,
    straight_reference,
)
from trace_ocp.maneuvers import plan
from trace_ocp.scenario import Scenario, lifted

HORIZONS_S = (12.0, 16.0, 20.0)
STRATEGIES = ("SC", "DC", "AC")

FIELDS = ("horizon_s", "encounter", "strategy", "feasible", "t2_s", "attribute",
          "energy_J", "baseline_energy_J", "energy_increase_J", "energy_increase_pct",
          "min_separation_m", "off_path_m", "planned_off_path_after_t4_m", "status")
FIGURE_DPI = 120


def _states(enc: Any, i: int, strategy: str) -> tuple[np.ndarray, np.ndarray]:
    scenario = Scenario(np.stack([enc.p_a[i], enc.p_b[i]]), np.stack([enc.v_a[i], enc.v_b[i]]))
    if strategy == "AC":
        scenario = lifted(scenario)
    return scenario.positions_m, scenario.velocities_mps


def off_path_m(strategy: str, p: np.ndarray, v: np.ndarray, t_col_s: float, t2_s: float,
               attribute: float, config: TraceConfig) -> tuple[float, float]:
    """(the largest distance of a UAV at t5 from where its straight flight would be then —
    path and schedule — for the maneuver (t2, attribute) flown in the reference simulator;
    the largest distance of the *planned* path from the straight one after t4, where the
    maneuver is back on its path at the knot but free in between)."""
    maneuver = plan(strategy, p, v, t_col_s, t2_s, attribute, config)
    flight = fly_plan(maneuver, config)
    t = inner_times_s(config)
    straight = straight_reference(p, v, config, t).pos_m[0]
    at_t5 = float(np.linalg.norm(flight.positions[0][:, -1] - straight[:, -1], axis=1).max())
    planned = maneuver_reference(maneuver, config, t).pos_m[0]
    after_t4 = t[None, :] > maneuver.times_s[0, :, 3][:, None]
    gap = np.linalg.norm(planned - straight, axis=-1)
    return at_t5, float(np.where(after_t4, gap, 0.0).max())


def run(n: int, seed: int, horizons: Sequence[float] = HORIZONS_S,
        strategies: Sequence[str] = STRATEGIES, config: TraceConfig = DEFAULT_CONFIG,
        progress: bool = True) -> list[dict[str, Any]]:
    """One row per (horizon, encounter, strategy): the boundary method's optimum, flown."""
    enc = sample_encounters(n, seed, config)
    jobs = [(h, i, s) for h in horizons for i in range(n) for s in strategies]
    rows = []
    configs = {h: dataclasses.replace(config, horizon_s=float(h)) for h in horizons}
    baselines: dict[tuple[float, int], float] = {}
    for h, i, s in tqdm(jobs, desc="horizon", disable=not progress):
        cfg = configs[h]
        p, v = _states(enc, i, s)
        det = detect(p[0], v[0], p[1], v[1], d_col=cfg.d_col_m, horizon_s=cfg.horizon_s)
        if (h, i) not in baselines:
            baselines[(h, i)] = float(fly_straight(p, v, cfg).energy_J[0].sum())
        base = baselines[(h, i)]
        res = solve_boundary(p, v, det.t_col, s, cfg, baseline_energy_J=base)
        rows.append({
            "horizon_s": float(h), "encounter": i, "strategy": s,
            "feasible": bool(res.feasible(cfg)), "t2_s": res.t2_s,
            "attribute": res.attribute, "energy_J": res.energy_J, "baseline_energy_J": base,
            "energy_increase_J": res.energy_J - base,
            "energy_increase_pct": 100.0 * (res.energy_J - base) / base,
            "min_separation_m": res.min_separation_m,
            **dict(zip(("off_path_m", "planned_off_path_after_t4_m"),
                       off_path_m(s, p, v, det.t_col, res.t2_s, res.attribute, cfg),
                       strict=True)),
            "status": res.status})
    return rows


def summarize(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per horizon and strategy (module docstring); the attribute's move is against the
    first horizon's optimum of the same encounter, over the encounters feasible at both."""
    horizons = sorted({r["horizon_s"] for r in rows})
    first = {(r["encounter"], r["strategy"]): r for r in rows if r["horizon_s"] == horizons[0]}
    out: dict[str, Any] = {}
    for h in horizons:
        for s in sorted({r["strategy"] for r in rows}, key=STRATEGIES.index):
            rs = [r for r in rows if r["horizon_s"] == h and r["strategy"] == s]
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


def plot(rows: Sequence[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    horizons = sorted({r["horizon_s"] for r in rows})
    strategies = [s for s in STRATEGIES if any(r["strategy"] == s for r in rows)]
    fig, axes = plt.subplots(1, 4, figsize=(18, 4))
    panels = (("energy_increase_J", "energy increase (J)"),
              ("energy_increase_pct", "energy increase (%)"),
              ("planned_off_path_after_t4_m", "planned path off the original after t4 (m)"),
              ("off_path_m", "off the path at t5 (m)"))
    width = 0.8 / len(horizons)
    for ax, (key, label) in zip(axes, panels, strict=True):
        for k, h in enumerate(horizons):
            data = [[r[key] for r in rows if r["horizon_s"] == h and r["strategy"] == s
                     and r["feasible"]] for s in strategies]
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
    parser = _Parser(prog="python -m trace_ocp.horizon",
                     description="How the optimal SC/DC/AC maneuvers move with the horizon.")
    parser.add_argument("--n", type=int, default=200)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--horizons", type=float, nargs="+", default=list(HORIZONS_S))
    parser.add_argument("--strategies", nargs="+", type=str.upper, default=list(STRATEGIES),
                        choices=list(STRATEGIES))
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
        rows = run(args.n, args.seed, args.horizons, args.strategies, progress=args.progress)
        args.out.mkdir(parents=True, exist_ok=True)
        lines = [",".join(FIELDS)] + [",".join(str(r[f]) for f in FIELDS) for r in rows]
        write_text(args.out / "results.csv", "\n".join(lines) + "\n", flag="--out")
        summary = {"n": args.n, "seed": args.seed, "horizons_s": args.horizons,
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
