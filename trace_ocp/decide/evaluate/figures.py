"""The evaluation's figures (``evaluate --plots DIR``): Fig. 18 extended, the safety-margin
trade-off, the noise study, the split in flight, the baselines and the three-against-two
comparison. Each draws
into :func:`trace_ocp.plotting.figure`, which writes the PNG whole and closes the figure."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.decide.decide import CODE_NAME
from trace_ocp.decide.evaluate.closed_loop import TARGETS, ClosedLoop, loop_summary
from trace_ocp.encounter import ANGLE_EDGES_DEG, angle_bin

# The flag that names the output directory in errors (``evaluate --plots DIR``).
PLOTS_FLAG = "--plots"
FIGURE_DPI = 110

# Room below the lowest success bar of the comparison plot (percentage points).
SUCCESS_AXIS_PAD_PCT = 5.0


def plot_closed_loop(loop: ClosedLoop, reference: ClosedLoop | None, path: str | Path,
                     config: TraceConfig = DEFAULT_CONFIG) -> Path:
    """Fig. 18 of the paper, extended: energy increase by decided strategy and by approach-angle
    range (Fig. 10's bins), executed minimum separation, and the regret distribution."""
    from trace_ocp.plotting import figure

    with figure(path, flag=PLOTS_FLAG, dpi=FIGURE_DPI, ncols=4, figsize=(18, 4.6)) as (fig, axes):
        inc = loop.energy_increase_pct
        groups, names = [inc[np.isfinite(inc)]], ["all"]
        for code, name in CODE_NAME.items():
            rows = (loop.first.strategy == code) & (loop.second.strategy == code) & np.isfinite(inc)
            if name not in loop.table.strategies and not rows.any():
                continue  # a strategy neither labelled nor flown (AC, BP of an SC/DC data set)
            groups.append(inc[rows])
            names.append(f"{name} ({rows.sum()})")
        axes[0].boxplot(groups, tick_labels=names, showfliers=True)
        axes[0].set_ylabel("energy increase (%)")
        axes[0].set_yscale("symlog", linthresh=0.1)
        axes[0].set_title("energy increase by strategy")
        bins = angle_bin(loop.table.approach_angle_deg)
        edges = ANGLE_EDGES_DEG
        groups = [inc[(bins == b) & np.isfinite(inc)] for b in range(len(edges) - 1)]
        axes[1].boxplot(groups, tick_labels=[f"{edges[b]:.0f}-{edges[b + 1]:.0f}°"
                                             for b in range(len(edges) - 1)])
        axes[1].set_yscale("symlog", linthresh=0.1)
        axes[1].set_title("energy increase by approach angle")
        sep = [loop.min_separation_m]
        labels = ["learned"]
        if reference is not None:
            sep.append(reference.min_separation_m)
            labels.append("data-set optimum")
        axes[2].boxplot(sep, tick_labels=labels)
        axes[2].axhline(config.d_col_m, color="tab:purple", label=f"d_col {config.d_col_m} m")
        axes[2].axhline(config.d_safe_m, color="tab:orange", ls="--",
                        label=f"d_safe {config.d_safe_m} m")
        axes[2].set_ylabel("executed minimum separation (m)")
        axes[2].legend(fontsize=8)
        axes[2].set_title("minimum separation")
        regret = loop.regret_pp[np.isfinite(loop.regret_pp)]
        axes[3].hist(np.clip(regret, -0.5, 1.0), bins=60, color="tab:blue")
        axes[3].axvline(np.percentile(regret, 90), color="k", ls="--",
                        label=f"90th pct {np.percentile(regret, 90):.3f} pp")
        axes[3].set_yscale("log")
        axes[3].set_xlabel("energy regret vs the data set's optimum (pp, clipped to [-0.5, 1])")
        axes[3].legend(fontsize=8)
        axes[3].set_title("regret")
        for ax in axes:
            ax.grid(True, alpha=0.3)
        s = loop_summary(loop, config)
        fig.suptitle(f"closed loop on {s['n']} test encounters: success {s['success_pct']:.1f} %, "
                     f"≥ {config.d_safe_m} m {s['safe_pct']:.1f} %, median energy increase "
                     f"{s['median_energy_increase_pct']:.3f} %")
        fig.tight_layout()
    return Path(path)


def plot_margin_tradeoff(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Closed-loop success and ≥ 3 m rate against the median energy increase, one point per
    margin."""
    from trace_ocp.plotting import figure

    with figure(path, flag=PLOTS_FLAG, dpi=FIGURE_DPI, figsize=(7, 4.6)) as (fig, ax):
        x = [r["median_energy_increase_pct"] for r in rows]
        for key, label, marker in (("success_pct", "success (≥ 1.5 m)", "o"),
                                   ("safe_pct", "≥ 3.0 m", "s")):
            ax.plot(x, [r[key] for r in rows], marker=marker, label=label)
        for r in rows:
            ax.annotate(f"{r['margin']:g}", (r["median_energy_increase_pct"], r["safe_pct"]),
                        textcoords="offset points", xytext=(4, -10), fontsize=7)
        ax.axhline(TARGETS["success_pct"], color="tab:blue", ls=":", lw=0.8)
        ax.axhline(TARGETS["safe_pct"], color="tab:orange", ls=":", lw=0.8)
        ax.axvline(TARGETS["median_energy_increase_pct"], color="0.5", ls=":", lw=0.8)
        ax.set_xscale("log")
        ax.set_xlabel("median energy increase (%, log scale)")
        ax.set_ylabel("test encounters (%)")
        ax.set_title("safety margin trade-off (labels: margin)")
        ax.grid(True, alpha=0.3)
        ax.legend()
        fig.tight_layout()
    return Path(path)


def plot_noise(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Closed-loop success and the two UAVs' disagreement against the sensing noise, per
    decision policy."""
    from trace_ocp.plotting import figure

    policies = list(dict.fromkeys(r["policy"] for r in rows))
    levels = list(dict.fromkeys(tuple(r["noise"]) for r in rows))
    with figure(path, flag=PLOTS_FLAG, dpi=FIGURE_DPI, ncols=2, figsize=(15, 5.0)) as (fig, axes):
        width = 0.8 / len(policies)
        x = np.arange(len(levels))
        for k, name in enumerate(policies):
            mine = [next(r for r in rows if r["policy"] == name and tuple(r["noise"]) == lv)
                    for lv in levels]
            axes[0].bar(x + k * width, [r["success_pct"] for r in mine], width, label=name)
            axes[1].bar(x + k * width, [r["any_discrete_disagree_pct"] for r in mine], width,
                        label=name)
        for ax, title in ((axes[0], "closed-loop success (≥ 1.5 m), %"),
                          (axes[1], "two UAVs decide differently (role, maneuver or strategy), %")):
            ax.set_xticks(x + width * (len(policies) - 1) / 2,
                          [f"sigma {lv[0]:g} m, {lv[1]:g} m/s" for lv in levels])
            ax.set_title(title, fontsize=10)
            ax.grid(True, axis="y", alpha=0.3)
        axes[0].set_ylim(min(r["success_pct"] for r in rows) - 5, 100.5)
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8)
        fig.tight_layout(rect=(0, 0.1, 1, 1))
    return Path(path)


def plot_in_flight(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """The test split in flight (:func:`~trace_ocp.decide.evaluate.inflight.in_flight_study`):
    the ≥ d_safe rate, the smallest separation and the median energy increase per sensing
    (σ position m, σ velocity m/s), per method."""
    from trace_ocp.plotting import figure

    methods = list(dict.fromkeys(r["method"] for r in rows))
    levels = list(dict.fromkeys((r["sensing"]["sigma_position_m"],
                                 r["sensing"]["sigma_velocity_mps"]) for r in rows))
    panels = (("safe_pct", "flights >= d_safe (3.0 m), %"),
              ("min_separation_m", "smallest separation, m (d_col 1.5 m dashed)"),
              ("median_energy_increase_pct", "median energy increase, %"))
    with figure(path, flag=PLOTS_FLAG, dpi=FIGURE_DPI, ncols=3, figsize=(15, 4.6)) as (fig, axes):
        width = 0.8 / len(methods)
        x = np.arange(len(levels))
        for k, name in enumerate(methods):
            mine = [next(r for r in rows if r["method"] == name
                         and (r["sensing"]["sigma_position_m"],
                              r["sensing"]["sigma_velocity_mps"]) == lv) for lv in levels]
            for ax, (key, _) in zip(axes, panels, strict=True):
                ax.bar(x + k * width, [np.nan if r[key] is None else r[key] for r in mine],
                       width, label=name.upper() if name == "orca" else "TRACE")
        axes[1].axhline(DEFAULT_CONFIG.d_col_m, color="k", ls="--", lw=1)
        rate = rows[0]["sensing"]["rate_hz"]
        for ax, (_, title) in zip(axes, panels, strict=True):
            ax.set_xticks(x + width * (len(methods) - 1) / 2,
                          [f"sigma {lv[0]:g} m, {lv[1]:g} m/s" for lv in levels], fontsize=8)
            ax.set_title(title, fontsize=10)
            ax.grid(True, axis="y", alpha=0.3)
        axes[0].set_ylim(min(r["safe_pct"] for r in rows) - 2, 100.5)
        axes[0].legend(fontsize=8)
        fig.suptitle(f"the test split in flight: the loop at {rate:g} Hz from first sight, noise "
                     "per axis drawn per sample", fontsize=10)
        fig.tight_layout()
    return Path(path)


def plot_baselines(comparison: dict[str, Any], path: str | Path) -> Path:
    """Median (bar) and 90th-percentile (marker) energy increase of every method by 30°
    approach-angle range."""
    from trace_ocp.plotting import figure

    names = list(comparison["methods"])
    bins = comparison["by_angle"]
    with figure(path, flag=PLOTS_FLAG, dpi=FIGURE_DPI, figsize=(10, 5.4)) as (fig, ax):
        width = 0.8 / len(names)
        x = np.arange(len(bins))
        for k, name in enumerate(names):
            med, p90 = ([np.nan if b[name][key] is None else b[name][key] for b in bins]
                        for key in ("median_energy_increase_pct", "p90_energy_increase_pct"))
            bars = ax.bar(x + k * width, med, width, label=f"{name} (median)")
            ax.plot(x + k * width, p90, "v", color=bars.patches[0].get_facecolor(), ms=6,
                    label=f"{name} (90th pct)")
        ax.set_xticks(x + width * (len(names) - 1) / 2,
                      [f"{b['angle_deg'][0]:.0f}-{b['angle_deg'][1]:.0f}° "
                       f"({b[names[0]]['n']})" for b in bins])
        ax.set_xlabel("approach angle (encounters)")
        ax.set_ylabel("energy increase vs straight flights (%)")
        ax.set_title("energy increase by approach angle, flown by the same quadrotor")
        ax.grid(True, axis="y", alpha=0.3)
        # Below the axes: inside, the legend covers the 90th-percentile markers.
        fig.legend(*ax.get_legend_handles_labels(), loc="lower center", ncol=len(names),
                   fontsize=7, frameon=False)
        fig.tight_layout(rect=(0.0, 0.1, 1.0, 1.0))
    return Path(path)


def plot_comparison(comparison: dict[str, Any], path: str | Path) -> Path:
    """Success and median energy increase by approach angle for the compared decisions."""
    from trace_ocp.plotting import figure

    keys = list(comparison["overall"])
    names = {k: "/".join(v) for k, v in comparison["strategies"].items()}
    label = {"learned": f"learned {names['learned']}", "against": f"learned {names['against']}",
             "dataset_optimum": f"data-set optimum {names['dataset_optimum']}"}
    bins = comparison["by_angle"]
    x = np.arange(len(bins))
    width = 0.8 / len(keys)
    with figure(path, flag=PLOTS_FLAG, dpi=FIGURE_DPI, ncols=2, figsize=(11, 4)) as (fig, axes):
        for j, key in enumerate(keys):
            succ = [np.nan if b[key] is None else b[key]["success_pct"] for b in bins]
            med = [np.nan if b[key] is None or b[key]["median_energy_increase_pct"] is None
                   else b[key]["median_energy_increase_pct"] for b in bins]
            axes[0].bar(x + (j - (len(keys) - 1) / 2) * width, succ, width, label=label[key])
            axes[1].bar(x + (j - (len(keys) - 1) / 2) * width, med, width, label=label[key])
        ticks = [f"{b['angle_deg'][0]:.0f}-{b['angle_deg'][1]:.0f}°\n(n={b['n']})" for b in bins]
        for ax in axes:
            ax.set_xticks(x, ticks)
            ax.set_xlabel("approach angle")
            ax.grid(axis="y", alpha=0.3)
        axes[0].set_ylabel("success: flown ≥ 3.0 m and ≤ V_max (%)")
        lo = min(min(np.nan_to_num(b[k]["success_pct"], nan=100.0) for k in keys if b[k])
                 for b in bins)
        axes[0].set_ylim(max(0.0, lo - SUCCESS_AXIS_PAD_PCT), 100.0 + SUCCESS_AXIS_PAD_PCT / 10)
        axes[1].set_ylabel("median energy increase (%)")
        axes[0].legend(fontsize=8, loc="lower right")
        fig.suptitle(f"What the third strategy buys: {len(comparison['by_angle'])} angle ranges, "
                     f"{comparison['overall']['learned']['n']} test encounters")
        fig.tight_layout()
    return Path(path)
