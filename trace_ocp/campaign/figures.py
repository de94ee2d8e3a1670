"""The paper's campaign figures (§5.1, Figs. 10–15) and summary numbers, from a campaign database.

``python -m trace_ocp.campaign.figures --db PATH --out DIR [--allow-partial]`` writes
``fig10_feasibility.png`` (SC only / DC only / both / neither per approach-angle range),
``fig11_sc_energy.png``, ``fig12_dc_energy.png`` (energy increase vs approach angle),
``fig13_sc_separation.png``, ``fig14_dc_separation.png`` (minimum separation vs approach angle,
with d_col and d_safe), ``fig15_attributes.png`` (histograms of the optimal attributes) and
``summary.json`` (:func:`campaign_summary`), and prints the summary. A campaign that also
labelled AC adds ``ac_energy.png``, ``ac_separation.png``, AC's attributes to Fig. 15 and
``ac_benefit.png`` (:func:`third_option`: feasibility and the cheapest feasible maneuver's
energy increase per angle range, with SC/DC only and with AC as well). A campaign that labelled
the bump (BP) adds the same for it: ``bp_energy.png``, ``bp_separation.png``, its four
parameters to Fig. 15 and ``bp_benefit.png`` (``bp_option`` in the summary). Bad input: one
line on stderr, exit status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from trace_ocp.campaign.store import CampaignError, CampaignStore, dataset_columns
from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.encounter import ANGLE_EDGES_DEG, angle_bin
from trace_ocp.files import save_figure, write_text

OUTCOME_NAMES = ("SC only", "DC only", "both", "neither")
FIGURE_DPI = 120


def angle_ranges() -> list[str]:
    e = ANGLE_EDGES_DEG
    return [f"{e[i]:g}-{e[i + 1]:g}°" for i in range(len(e) - 1)]


def _outcome_counts(sc: np.ndarray, dc: np.ndarray) -> np.ndarray:
    return np.array([np.sum(sc & ~dc), np.sum(~sc & dc), np.sum(sc & dc), np.sum(~sc & ~dc)])


def finite_median(x: np.ndarray) -> float | None:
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
    for k, name in enumerate(angle_ranges()):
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
        "sc_median_energy_increase_pct": finite_median(columns["sc_energy_increase_pct"]),
        "dc_median_energy_increase_pct": finite_median(columns["dc_energy_increase_pct"]),
        "sc_max_energy_increase_pct": _max(columns["sc_energy_increase_pct"]),
        "dc_max_energy_increase_pct": _max(columns["dc_energy_increase_pct"]),
        "sc_lost_control": int(np.sum(~np.isfinite(columns["sc_energy_increase_pct"]))),
        "dc_lost_control": int(np.sum(~np.isfinite(columns["dc_energy_increase_pct"]))),
        "label_counts": {str(k): int(v) for k, v in zip(labels, label_counts, strict=True)},
        "run_wall_s": float(run_wall),
        "encounter_wall_s_total": float(solve_wall),
    }


def cheapest_feasible(columns: dict[str, np.ndarray], tags: Sequence[str]) -> np.ndarray:
    """Per encounter, the smallest energy increase (%) among the feasible strategies ``tags``
    (+inf where none is feasible)."""
    inc = np.stack([np.where(columns[f"{t}_feasible"], columns[f"{t}_energy_increase_pct"],
                             np.inf) for t in tags])
    return inc.min(axis=0)


# The strategies a campaign may label beside SC and DC: name in the figures, and the summary
# key of what each buys (AC's predates the bump's).
EXTRA_OPTIONS = {"ac": ("Altitude change (AC)", "third_option"),
                 "bp": ("Minimum-snap bump (BP)", "bp_option")}


def third_option(columns: dict[str, np.ndarray], tag: str = "ac") -> dict[str, Any]:
    """What strategy ``tag`` (AC, or the bump BP) buys beside SC and DC, overall and per
    approach-angle range: the share of encounters with a feasible maneuver and the median
    energy increase of the cheapest feasible one (over the encounters feasible both ways),
    with SC/DC only ("two") and with ``tag`` as well ("three")."""
    two = cheapest_feasible(columns, ("sc", "dc"))
    three = cheapest_feasible(columns, ("sc", "dc", tag))
    bins = angle_bin(columns["approach_angle_deg"])

    def figures(mask: np.ndarray) -> dict[str, Any]:
        if not mask.any():
            return {"n": 0}
        both = mask & np.isfinite(two)
        return {"n": int(mask.sum()),
                "feasible_two_pct": 100.0 * float(np.mean(np.isfinite(two[mask]))),
                "feasible_three_pct": 100.0 * float(np.mean(np.isfinite(three[mask]))),
                "median_increase_two_pct": finite_median(two[both]),
                "median_increase_three_pct": finite_median(three[both]),
                f"{tag}_chosen_pct": 100.0 * float(np.mean(columns["label"][mask]
                                                           == tag.upper()))}

    return {"all": figures(np.ones(two.size, dtype=bool)),
            "by_angle": {name: figures(bins == k) for k, name in enumerate(angle_ranges())}}


Save = Callable[[Any, str], None]
Tags = tuple[tuple[str, str], ...]


def _extra_summary(cols: dict[str, np.ndarray], extras: list[str], tags: Tags
                   ) -> dict[str, Any]:
    """The summary numbers of the strategies labelled beside SC and DC (AC, BP)."""
    summary: dict[str, Any] = {}
    for t in extras:
        inc = cols[f"{t}_energy_increase_pct"]
        summary |= {f"{t}_feasible_pct": 100.0 * float(np.mean(cols[f"{t}_feasible"])),
                    f"feasible_with_{t}_pct": 100.0 * float(np.mean(
                        cols["sc_feasible"] | cols["dc_feasible"] | cols[f"{t}_feasible"])),
                    f"{t}_median_energy_increase_pct": finite_median(inc),
                    f"{t}_lost_control": int(np.sum(~np.isfinite(inc))),
                    EXTRA_OPTIONS[t][1]: third_option(cols, t)}
    if len(extras) > 1:
        summary["feasible_with_all_pct"] = 100.0 * float(np.mean(np.any(
            [cols[f"{t}_feasible"] for t, _ in tags], axis=0)))
    return summary


def _fig10_feasibility(plt: Any, cols: dict[str, np.ndarray], save: Save) -> None:
    """Fig. 10: share of feasible outcomes per approach-angle range."""
    bins = angle_bin(cols["approach_angle_deg"])
    fig, axes = plt.subplots(1, 4, figsize=(14, 4.6))
    colors = ("tab:blue", "tab:orange", "tab:green", "tab:gray")
    for k, (ax, name) in enumerate(zip(axes, angle_ranges(), strict=True)):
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


def _energy_figures(plt: Any, cols: dict[str, np.ndarray], tags: Tags, save: Save) -> None:
    """Figs. 11–12 (SC, DC) and the extras': energy increase against approach angle."""
    angle = cols["approach_angle_deg"]
    for number, (tag, name) in zip((11, 12, None, None), tags, strict=False):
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
        ax.set_title(("" if number is None else f"Fig. {number} — ") + f"{name}: energy "
                     "increase" + (f" ({lost} lost control, not shown)" if lost else ""))
        ax.legend(loc="best", fontsize=8)
        save(fig, f"fig{number}_{tag}_energy.png" if number else f"{tag}_energy.png")


def _separation_figures(plt: Any, cols: dict[str, np.ndarray], tags: Tags, save: Save,
                        config: TraceConfig) -> None:
    """Figs. 13–14 (SC, DC) and the extras': minimum separation against approach angle."""
    angle = cols["approach_angle_deg"]
    for number, (tag, name) in zip((13, 14, None, None), tags, strict=False):
        fig, ax = plt.subplots(figsize=(6.5, 4))
        ax.scatter(angle, cols[f"{tag}_min_separation_m"], s=6)
        ax.axhline(config.d_col_m, color="red", lw=2.5, label=f"d_col = {config.d_col_m:g} m")
        ax.axhline(config.d_safe_m, color="k", ls="--", lw=1,
                   label=f"d_safe = {config.d_safe_m:g} m")
        ax.set_xlabel("approach angle (deg)")
        ax.set_ylabel("minimum separation (m)")
        ax.set_xlim(0, 180)
        ax.set_title(("" if number is None else f"Fig. {number} — ") + f"{name}: minimum "
                     "separation")
        ax.legend(loc="best", fontsize=8)
        save(fig, f"fig{number}_{tag}_separation.png" if number else f"{tag}_separation.png")


def _fig15_attributes(plt: Any, cols: dict[str, np.ndarray], extras: list[str], save: Save,
                      config: TraceConfig) -> None:
    """Fig. 15: histograms of the optimal attributes (and the extras' parameters)."""
    panels = (("sc_t2_s", "SC: t2 (s)", (0.0, config.t2_max_s)),
              ("sc_delta_v_mps", "SC: δV (m/s)", None),
              ("dc_t2_s", "DC: t2 (s)", (0.0, config.t2_max_s)),
              ("dc_phi_deg", "DC: φ (deg)", (0.0, config.phi_max_deg)))
    if "ac" in extras:
        panels += (("ac_t2_s", "AC: t2 (s)", (0.0, config.t2_max_s)),
                   ("ac_psi_deg", "AC: ψ (deg)", (0.0, config.psi_max_deg)))
    if "bp" in extras:
        from trace_ocp.maneuvers.waypoints import bump_bounds

        _, lo, hi = bump_bounds(config)
        panels += (("bp_t_peak_s", "BP: t_peak (s)", (lo[0], hi[0])),
                   ("bp_t_end_s", "BP: t_end (s)", (lo[1], hi[1])),
                   ("bp_lateral_m", "BP: lateral offset (m)", (lo[2], hi[2])),
                   ("bp_split", "BP: UAV-A's share (split)", (lo[3], hi[3])))
    fig, axes = plt.subplots(len(panels) // 2, 2, figsize=(9, 3.25 * len(panels) // 2))
    for ax, (key, title, rng) in zip(axes.ravel(), panels, strict=True):
        x = cols[key]
        ax.hist(x[np.isfinite(x)], bins=30, range=rng)
        ax.set_xlabel(title)
        ax.set_ylabel("encounters")
    fig.suptitle("Fig. 15 — optimal action attributes")
    fig.tight_layout()
    save(fig, "fig15_attributes.png")


def _benefit_figure(plt: Any, third: dict[str, Any], t: str, save: Save) -> None:
    """What strategy ``t`` buys beside SC and DC per angle range (:func:`third_option`)."""
    names = list(third)
    x = np.arange(len(names))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, (key, ylabel) in zip(axes, (("feasible", "encounters with a feasible "
                                                      "maneuver (%)"),
                                        ("median_increase", "median energy increase of "
                                                            "the cheapest (%)")),
                                 strict=True):
        two = [third[n][f"{key}_two_pct"] or np.nan for n in names]
        three = [third[n][f"{key}_three_pct"] or np.nan for n in names]
        ax.bar(x - 0.2, two, 0.4, label="SC / DC")
        ax.bar(x + 0.2, three, 0.4, label=f"SC / DC / {t.upper()}")
        for xi, (a, b) in enumerate(zip(two, three, strict=True)):
            ax.annotate(f"{a:.3g}\n{b:.3g}", (xi, max(a, b)), ha="center", va="bottom",
                        fontsize=8)
        ax.set_xticks(x, names)
        ax.set_xlabel("approach angle")
        ax.set_ylabel(ylabel)
    axes[0].set_ylim(min(95.0, *(third[n]["feasible_two_pct"] for n in names)) - 1, 101)
    # Below the panels: inside, the legend would cover bars (annotated two over three).
    fig.legend(*axes[0].get_legend_handles_labels(), loc="lower center", ncol=2,
               fontsize=9, frameon=False)
    fig.suptitle(f"What {t.upper()} buys beside SC and DC (optimized maneuvers of the "
                 f"campaign; numbers: SC/DC over SC/DC/{t.upper()})")
    fig.tight_layout(rect=(0.0, 0.07, 1.0, 1.0))
    save(fig, f"{t}_benefit.png")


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
    extras = [t for t in EXTRA_OPTIONS if f"{t}_feasible" in cols]
    tags = (("sc", "Speed change (SC)"), ("dc", "Direction change (DC)"),
            *((t, EXTRA_OPTIONS[t][0]) for t in extras))
    summary |= _extra_summary(cols, extras, tags)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"--out: cannot create {out}: {exc.strerror}") from None
    written = []

    def save(fig: Any, name: str) -> None:
        path = out / name
        try:
            save_figure(fig, path, flag="--out", dpi=FIGURE_DPI, bbox_inches="tight")
        finally:
            plt.close(fig)
        written.append(str(path))

    _fig10_feasibility(plt, cols, save)
    _energy_figures(plt, cols, tags, save)
    _separation_figures(plt, cols, tags, save, config)
    _fig15_attributes(plt, cols, extras, save, config)
    for t in extras:
        _benefit_figure(plt, summary[EXTRA_OPTIONS[t][1]]["by_angle"], t, save)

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
