"""Plots of flown encounters, in the style of the paper's Fig. 6 (paths) and Fig. 1 (separation)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.files import save_figure
from trace_ocp.maneuvers.waypoints import knot_list

UAV_COLOURS = ("tab:blue", "tab:red", "tab:green", "tab:purple")


@contextmanager
def figure(path: str | Path, *, flag: str, dpi: int = 110, **subplots: Any
           ) -> Iterator[tuple[Any, Any]]:
    """``(fig, axes)`` of ``plt.subplots(**subplots)`` for the block to draw on; when the block
    ends without an error the PNG is written whole at ``path`` (:func:`trace_ocp.files.save_figure`,
    errors naming ``flag``); the figure is closed in any case. The one save tail of every plot."""
    fig, axes = plt.subplots(**subplots)
    try:
        yield fig, axes
        save_figure(fig, path, flag=flag, dpi=dpi)
    finally:
        plt.close(fig)


def _original_path(uav: dict, t: np.ndarray) -> np.ndarray:
    """The no-maneuver straight path (eq. 2) of a scenario UAV, in 3-D, at times ``t``."""
    p0 = np.pad(np.asarray(uav["position"], float), (0, 3 - len(uav["position"])))
    v0 = np.pad(np.asarray(uav["velocity"], float), (0, 3 - len(uav["velocity"])))
    return p0 + np.outer(t, v0)


def plot_flight(result: dict, config: TraceConfig = DEFAULT_CONFIG,
                path: str | Path = "flight.png") -> Path:
    """Original paths, planned and executed trajectories, and separation against time.

    ``result`` is the JSON-ready dict written by ``fly``. A 3-D maneuver gets a second, vertical
    (x–z) path panel.
    """
    traj = result["trajectory"]
    t = np.asarray(traj["t"])
    executed = [np.asarray(x) for x in traj["positions"]]
    planned = [np.asarray(x) for x in traj.get("planned_positions", [])]
    uavs = result["scenario"]["uavs"]
    vertical = (len(uavs[0]["position"]) == 3 or result.get("strategy") == "AC")
    panels = [(0, 1)] + ([(0, 2)] if vertical else [])
    fig, axes = plt.subplots(1, len(panels) + 1, figsize=(5.5 * (len(panels) + 1), 4.8))
    for ax, (i, j) in zip(axes, panels, strict=False):
        for k, (uav, x) in enumerate(zip(uavs, executed, strict=True)):
            straight = _original_path(uav, t)
            colour = UAV_COLOURS[k % len(UAV_COLOURS)]
            role = result["roles"][k]
            ax.plot(straight[:, i], straight[:, j], "--", color="0.6",
                    label="original paths" if k == 0 else None)
            if planned:
                ax.plot(planned[k][:, i], planned[k][:, j], ":", color=colour, lw=2,
                        label=f"UAV-{role} planned")
            ax.plot(x[:, i], x[:, j], "-", color=colour, lw=1.2, label=f"UAV-{role} executed")
            ax.plot(*x[0, [i, j]], "o", color=colour)
        ax.set_xlabel("xyz"[i] + " (m)")
        ax.set_ylabel("xyz"[j] + " (m)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    ax = axes[-1]
    separation = np.linalg.norm(executed[0] - executed[1], axis=1)
    ax.plot(t, separation, color="tab:green", label="executed separation")
    # Zoom on the close approach: the start, tens of metres apart, would flatten the minimum.
    top = min(separation.max(), max(5 * config.d_safe_m, 3 * separation.min()))
    ax.set_ylim(0.0, 1.05 * top)
    ax.axhline(config.d_col_m, color="tab:purple", label=f"d_col = {config.d_col_m} m")
    ax.axhline(config.d_safe_m, color="tab:orange", ls="--",
               label=f"enforced {config.d_safe_m} m")
    if "t2_s" in result:
        # The apex t3 is t_col under the paper's timing; results of older versions lack it.
        t3 = result.get("apex_s") or result["detection"]["t_col_s"]
        knots = knot_list(result["t2_s"], t3, config.horizon_s)
        for name, value in zip(("t2", "t3", "t4"), knots[1:4], strict=True):
            ax.axvline(value, color="0.7", lw=0.8)
            ax.text(value, ax.get_ylim()[1], name, ha="center", va="bottom", fontsize=8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("separation (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    title = result.get("strategy", "no maneuver")
    fig.suptitle(f"{title}: energy {result['energy_J']:.1f} J "
                 f"({result['energy_increase_pct']:+.2f} %), min separation "
                 f"{result['min_separation_m']:.2f} m")
    fig.tight_layout()
    try:
        return save_figure(fig, path, flag="--plot", dpi=110)
    finally:
        plt.close(fig)


SOLVER_STYLES = {"ipopt": "-", "pso": "--"}
STRATEGY_COLOURS = {"SC": "tab:blue", "DC": "tab:green", "AC": "tab:brown"}


def plot_solve(result: dict, config: TraceConfig = DEFAULT_CONFIG,
               path: str | Path = "solve.png") -> Path:
    """One path panel per strategy (IPOPT solid, PSO dashed, executed) and all separations.

    ``result`` is the JSON-ready dict written by ``solve``.
    """
    maneuvers = [m for m in result["maneuvers"] if "trajectory" in m]
    strategies = list(dict.fromkeys(m["strategy"] for m in maneuvers))
    uavs = result["scenario"]["uavs"]
    fig, axes = plt.subplots(1, len(strategies) + 1,
                             figsize=(5.5 * (len(strategies) + 1), 4.8), squeeze=False)
    axes = axes[0]
    for ax, strategy in zip(axes, strategies, strict=False):
        vertical = strategy == "AC"
        j = 2 if vertical else 1
        for m in (m for m in maneuvers if m["strategy"] == strategy):
            t = np.asarray(m["trajectory"]["t"])
            for k, x in enumerate(m["trajectory"]["positions"]):
                x = np.asarray(x)
                ax.plot(x[:, 0], x[:, j], SOLVER_STYLES.get(m["solver"], "-"),
                        color=UAV_COLOURS[k % len(UAV_COLOURS)], lw=1.3,
                        label=f"UAV-{result['roles'][k]} {m['solver']}")
        for k, uav in enumerate(uavs):
            straight = _original_path(uav, t)
            ax.plot(straight[:, 0], straight[:, j], ":", color="0.6",
                    label="original paths" if k == 0 else None)
        ax.set_title(strategy + (" (chosen)" if result["chosen"] == strategy else ""))
        ax.set_xlabel("x (m)")
        ax.set_ylabel("xyz"[j] + " (m)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    ax = axes[-1]
    top = 0.0
    for m in maneuvers:
        x = [np.asarray(p) for p in m["trajectory"]["positions"]]
        t = np.asarray(m["trajectory"]["t"])
        separation = np.linalg.norm(x[0] - x[1], axis=1)
        top = max(top, min(separation.max(), max(5 * config.d_safe_m, 3 * separation.min())))
        ax.plot(t, separation, SOLVER_STYLES.get(m["solver"], "-"),
                color=STRATEGY_COLOURS.get(m["strategy"], "k"),
                label=f"{m['strategy']} {m['solver']} ({m['energy_increase_pct'] or 0:+.2f} %)")
    ax.axhline(config.d_col_m, color="tab:purple", label=f"d_col = {config.d_col_m} m")
    ax.axhline(config.d_safe_m, color="tab:orange", ls=":",
               label=f"enforced {config.d_safe_m} m")
    ax.set_ylim(0.0, 1.05 * top)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("executed separation (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.suptitle(f"chosen: {result['chosen']} (IPOPT solid, PSO dashed; executed trajectories)")
    fig.tight_layout()
    try:
        return save_figure(fig, path, flag="--plot", dpi=110)
    finally:
        plt.close(fig)


def plot_mixed(result: dict, config: TraceConfig = DEFAULT_CONFIG,
               path: str | Path = "mixed.png") -> Path:
    """An N-UAV mixed maneuver in the style of the paper's Fig. 17: original paths (grey
    dashed), planned (dotted) and executed (solid) trajectories, and every pair's executed
    separation against time. ``result`` is ``solve``'s JSON-ready dict for more than 2 UAVs;
    the first solver's maneuver is drawn (the one that is ``chosen``)."""
    m = result["maneuvers"][0]
    traj = m["trajectory"]
    t = np.asarray(traj["t"])
    executed = [np.asarray(x) for x in traj["positions"]]
    planned = [np.asarray(x) for x in traj["planned_positions"]]
    uavs = result["scenario"]["uavs"]
    roles = result["roles"]
    colours = plt.get_cmap("tab10").colors
    fig, (ax, ax_sep) = plt.subplots(1, 2, figsize=(12, 5.2))
    for k, uav in enumerate(uavs):
        colour = colours[k % len(colours)]
        straight = _original_path(uav, t)
        ax.plot(straight[:, 0], straight[:, 1], "--", color="0.6",
                label="original paths" if k == 0 else None)
        ax.plot(planned[k][:, 0], planned[k][:, 1], ":", color=colour, lw=2)
        u = m["uavs"][k]
        how = u["strategy"] if u["strategy"] != "DC" else f"DC {u['phi_deg']:+.1f}°"
        if u["strategy"] == "SC":
            how = f"SC {u['delta_v_mps']:+.2f} m/s"
        ax.plot(executed[k][:, 0], executed[k][:, 1], "-", color=colour, lw=1.2,
                label=f"UAV-{roles[k]} ({how})")
        ax.plot(*executed[k][0, :2], "o", color=colour)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("paths: planned dotted, executed solid")
    lowest = np.inf
    for p in m["pair_separation_m"]:
        i, j = p["uavs"]
        sep = np.linalg.norm(executed[i] - executed[j], axis=1)
        lowest = min(lowest, sep.min())
        ax_sep.plot(t, sep, lw=1.1, label=f"{roles[i]}-{roles[j]} (min {p['separation_m']:.2f} m)")
    ax_sep.axhline(config.d_col_m, color="tab:purple", label=f"d_col = {config.d_col_m} m")
    ax_sep.axhline(config.d_safe_m, color="tab:orange", ls="--",
                   label=f"enforced {config.d_safe_m} m")
    ax_sep.set_ylim(0.0, max(5 * config.d_safe_m, 3 * lowest))
    ax_sep.set_xlabel("t (s)")
    ax_sep.set_ylabel("executed separation (m)")
    ax_sep.grid(True, alpha=0.3)
    ax_sep.legend(fontsize=7, ncol=2)
    fig.suptitle(f"{len(uavs)} UAVs, {m['solver']}: energy {m['energy_J']:.1f} J "
                 f"({m['energy_increase_pct']:+.2f} %), min separation over all pairs "
                 f"{m['min_separation_m']:.2f} m (no maneuver: "
                 f"{result['baseline']['min_separation_m']:.2f} m)")
    fig.tight_layout()
    try:
        return save_figure(fig, path, flag="--plot", dpi=110)
    finally:
        plt.close(fig)
