"""The paper's campaign figures (§5.1, Figs. 10–15) and summary numbers, from a campaign database.

``python -m trace_ocp.campaign.figures --db PATH --out DIR [--allow-partial]`` writes
``fig10_feasibility.png`` (SC only / DC only / both / neither per approach-angle range),
``fig11_sc_energy.png``, ``fig12_dc_energy.png`` (energy increase vs approach angle),
``fig13_sc_separation.png``, ``fig14_dc_separation.png`` (minimum separation vs approach angle,
with d_col and d_safe), ``fig15_attributes.png`` (histograms of the optimal attributes) and
``summary.json`` (:func:`campaign_summary`), and prints the summary. Bad input: one line on
stderr, exit status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from trace_ocp.campaign.store import CampaignError, CampaignStore, dataset_columns
from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.encounter import ANGLE_EDGES_DEG, angle_bin
from trace_ocp.files import save_figure, write_text

OUTCOME_NAMES = ("SC only", "DC only", "both", "neither")
FIGURE_DPI = 120


def _ranges() -> list[str]:
    e = ANGLE_EDGES_DEG
    return [f"{e[i]:g}-{e[i + 1]:g}°" for i in range(len(e) - 1)]


def _outcome_counts(sc: np.ndarray, dc: np.ndarray) -> np.ndarray:
    return np.array([np.sum(sc & ~dc), np.sum(~sc & dc), np.sum(sc & dc), np.sum(~sc & ~dc)])


def _median(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else None


def _max(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return float(np.max(x)) if x.size else None


def campaign_summary(columns: dict[str, np.ndarray], store: CampaignStore) -> dict[str, Any]:
    """Headline numbers of §5.1: feasibility (overall and per angle range), energy increases
    (medians over the flights that stayed in control, DC maximum), label counts, run time."""
    sc, dc = columns["sc_feasible"], columns["dc_feasible"]
    n = int(sc.size)
    bins = angle_bin(columns["approach_angle_deg"])
    per_range = {}
    for k, name in enumerate(_ranges()):
        counts = _outcome_counts(sc[bins == k], dc[bins == k])
        total = int(counts.sum())
        per_range[name] = {"n": total, **{o: (100.0 * c / total if total else None)
                                          for o, c in zip(OUTCOME_NAMES, counts, strict=True)}}
    labels, label_counts = np.unique(columns["label"], return_counts=True)
    run_wall, solve_wall = store.con.execute(
        "SELECT (SELECT coalesce(sum(wall_s), 0) FROM runs), "
        "(SELECT coalesce(sum(wall_s), 0) FROM encounters WHERE done = 1)").fetchone()
    return {
        "n_encounters": n,
        "feasible_pct": 100.0 * float(np.mean(sc | dc)),
        "sc_feasible_pct": 100.0 * float(np.mean(sc)),
        "dc_feasible_pct": 100.0 * float(np.mean(dc)),
        "feasibility_by_angle_pct": per_range,
        "sc_median_energy_increase_pct": _median(columns["sc_energy_increase_pct"]),
        "dc_median_energy_increase_pct": _median(columns["dc_energy_increase_pct"]),
        "sc_max_energy_increase_pct": _max(columns["sc_energy_increase_pct"]),
        "dc_max_energy_increase_pct": _max(columns["dc_energy_increase_pct"]),
        "sc_lost_control": int(np.sum(~np.isfinite(columns["sc_energy_increase_pct"]))),
        "dc_lost_control": int(np.sum(~np.isfinite(columns["dc_energy_increase_pct"]))),
        "label_counts": {str(k): int(v) for k, v in zip(labels, label_counts, strict=True)},
        "run_wall_s": float(run_wall),
        "encounter_wall_s_total": float(solve_wall),
    }


def make_figures(db: str | Path, out_dir: str | Path, *, allow_partial: bool = False,
                 config: TraceConfig = DEFAULT_CONFIG) -> dict[str, Any]:
    """Write Figs. 10–15 and ``summary.json`` into ``out_dir``; returns the summary with the
    list of files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    with CampaignStore.open(db) as store:
        cols, provenance = dataset_columns(store, allow_partial=allow_partial)
        summary = campaign_summary(cols, store)
    summary["complete"] = provenance["complete"]
    summary["solver"] = provenance["campaign"]["solver"]
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"--out: cannot create {out}: {exc.strerror}") from None
    angle = cols["approach_angle_deg"]
    written = []

    def save(fig: Any, name: str) -> None:
        path = out / name
        try:
            save_figure(fig, path, flag="--out", dpi=FIGURE_DPI, bbox_inches="tight")
        finally:
            plt.close(fig)
        written.append(str(path))

    # Fig. 10: share of feasible outcomes per approach-angle range.
    bins = angle_bin(angle)
    fig, axes = plt.subplots(1, 4, figsize=(14, 4.6))
    colors = ("tab:blue", "tab:orange", "tab:green", "tab:gray")
    for k, (ax, name) in enumerate(zip(axes, _ranges(), strict=True)):
        counts = _outcome_counts(cols["sc_feasible"][bins == k], cols["dc_feasible"][bins == k])
        total = int(counts.sum())
        ax.set_title(f"({'abcd'[k]}) {name}  n={total}")
        if total:
            # Small slices (a few SC-only or neither cases) would overlap their neighbours'
            # labels on the pie: every number goes into the legend below it instead.
            wedges, _ = ax.pie(counts, colors=colors, startangle=90, counterclock=False,
                               wedgeprops={"linewidth": 0.5, "edgecolor": "white"})
            ax.legend(wedges, [f"{o}: {c} ({100.0 * c / total:.1f} %)"
                               for o, c in zip(OUTCOME_NAMES, counts, strict=True)],
                      loc="upper center", bbox_to_anchor=(0.5, 0.02), fontsize=9,
                      frameon=False)
        ax.set_aspect("equal")
    fig.suptitle("Fig. 10 — feasible (separation ≥ d_safe, speed ≤ V_max) optimized maneuvers "
                 "by approach angle")
    save(fig, "fig10_feasibility.png")

    for number, tag, name in ((11, "sc", "Speed change (SC)"), (12, "dc", "Direction change "
                                                                         "(DC)")):
        inc = cols[f"{tag}_energy_increase_pct"]
        ok = np.isfinite(inc)
        feas = cols[f"{tag}_feasible"]
        fig, ax = plt.subplots(figsize=(6.5, 4))
        ax.scatter(angle[ok & feas], inc[ok & feas], s=6, label="feasible")
        ax.scatter(angle[ok & ~feas], inc[ok & ~feas], s=6, marker="x", color="tab:red",
                   label="infeasible")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xlabel("approach angle (deg)")
        ax.set_ylabel("energy increase (%)")
        ax.set_xlim(0, 180)
        lost = int(np.sum(~ok))
        ax.set_title(f"Fig. {number} — {name}: energy increase"
                     + (f" ({lost} lost control, not shown)" if lost else ""))
        ax.legend(loc="best", fontsize=8)
        save(fig, f"fig{number}_{tag}_energy.png")

    for number, tag, name in ((13, "sc", "Speed change (SC)"), (14, "dc", "Direction change "
                                                                         "(DC)")):
        fig, ax = plt.subplots(figsize=(6.5, 4))
        ax.scatter(angle, cols[f"{tag}_min_separation_m"], s=6)
        ax.axhline(config.d_col_m, color="red", lw=2.5, label=f"d_col = {config.d_col_m:g} m")
        ax.axhline(config.d_safe_m, color="k", ls="--", lw=1,
                   label=f"d_safe = {config.d_safe_m:g} m")
        ax.set_xlabel("approach angle (deg)")
        ax.set_ylabel("minimum separation (m)")
        ax.set_xlim(0, 180)
        ax.set_title(f"Fig. {number} — {name}: minimum separation")
        ax.legend(loc="best", fontsize=8)
        save(fig, f"fig{number}_{tag}_separation.png")

    fig, axes = plt.subplots(2, 2, figsize=(9, 6.5))
    panels = (("sc_t2_s", "SC: t2 (s)", (0.0, config.t2_max_s)),
              ("sc_delta_v_mps", "SC: δV (m/s)", None),
              ("dc_t2_s", "DC: t2 (s)", (0.0, config.t2_max_s)),
              ("dc_phi_deg", "DC: φ (deg)", (0.0, config.phi_max_deg)))
    for ax, (key, title, rng) in zip(axes.ravel(), panels, strict=True):
        x = cols[key]
        ax.hist(x[np.isfinite(x)], bins=30, range=rng)
        ax.set_xlabel(title)
        ax.set_ylabel("encounters")
    fig.suptitle("Fig. 15 — optimal action attributes")
    fig.tight_layout()
    save(fig, "fig15_attributes.png")

    summary_path = out / "summary.json"
    summary["files"] = [*written, str(summary_path)]
    write_text(summary_path, json.dumps(summary, indent=2) + "\n", flag="--out")
    return summary


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise ValueError(message)


def main(argv: Sequence[str] | None = None) -> int:
    parser = _Parser(prog="python -m trace_ocp.campaign.figures",
                     description="Figs. 10-15 and the summary of a campaign database.")
    parser.add_argument("--db", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--allow-partial", action="store_true")
    try:
        args = parser.parse_args(argv)
        summary = make_figures(args.db, args.out, allow_partial=args.allow_partial)
    except (ValueError, CampaignError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
