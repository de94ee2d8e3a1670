"""The bump family's optimizers against its grid oracle, and the family against SC/DC.

``python -m trace_ocp.studies.compare_bump --n 100 --seed 7 --out docs/maneuvers`` draws ``n``
encounters from the data set's test split (``--dataset``, the committed
``data/trace-doe-4271-seed0.npz`` by default; a seeded draw without replacement), and for each
solves the bump family (:mod:`trace_ocp.maneuvers.bump`) with the grid oracle
(:mod:`trace_ocp.optimize.oracle.bump`), IPOPT (:mod:`trace_ocp.optimize.flown.bump`) and the
paper's PSO
(:mod:`trace_ocp.optimize.pso.bump`, seeded ``seed + encounter``), interleaved in one process on one
core, every reported figure flown in the reference simulator. It flies the optima once more,
recorded, for the distance off the original path and schedule at t_H, and does the same for the
data set's SC/DC optimum (its label's t2 and attribute). Writes ``results.csv`` (one row per
encounter and method), ``summary.json`` (IPOPT and PSO against the oracle: verdicts, energy
gaps, wall times and their ratio; the family against the data set's optimum overall and by 30°
approach-angle bin; distances off the path), ``table.md`` (the same as markdown tables) and the
plots ``paths.png``, ``separation.png``, ``energy_by_angle.png`` and ``oracle_gap.png``.

Energy gaps are compare.py's: 100·(E_method − E_oracle)/E_oracle of the total flown energy,
graded at :data:`GAP_TOL_PCT`; the gap relative to the oracle's energy *increase* is reported
next to it.
"""

from __future__ import annotations

import os

# One core, as the targets are stated: keep BLAS/MUMPS from spreading over both cores.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import csv  # noqa: E402
import dataclasses  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from trace_ocp.config import (  # noqa: E402
    BUMP_DIRECTIONS,
    DEFAULT_BUMP_SETTINGS,
    DEFAULT_CONFIG,
    BumpSettings,
    TraceConfig,
)
from trace_ocp.encounter import detect  # noqa: E402
from trace_ocp.files import save_figure, write_text  # noqa: E402
from trace_ocp.maneuvers import bump  # noqa: E402
from trace_ocp.maneuvers.waypoints import plan  # noqa: E402
from trace_ocp.optimize.flown.bump import solve_bump_ipopt  # noqa: E402
from trace_ocp.optimize.oracle.bump import solve_bump_oracle  # noqa: E402
from trace_ocp.optimize.pso.bump import solve_bump_pso  # noqa: E402
from trace_ocp.result import ManeuverResult  # noqa: E402
from trace_ocp.sim import bump as sim_bump  # noqa: E402
from trace_ocp.sim.flight import fly_plan, fly_straight, inner_times_s  # noqa: E402
from trace_ocp.sim.flight import maneuver_off_path_m as sc_dc_off_path_m  # noqa: E402

DEFAULT_DATASET = Path(__file__).resolve().parents[2] / "data" / "trace-doe-4271-seed0.npz"
ORACLE = "oracle"
METHODS: dict[str, Callable[[bump.BumpProblem, int], ManeuverResult]] = {
    ORACLE: lambda p, seed: solve_bump_oracle(p),
    "ipopt": lambda p, seed: solve_bump_ipopt(p),
    "pso": lambda p, seed: solve_bump_pso(p, seed),
}
# The targets of issue #14: IPOPT within 0.01 % of the oracle (compare.py's gap) on ≥ 99 %.
GAP_TOL_PCT = 0.01
ANGLE_BIN_DEG = 30.0
# The path plot shows the flights within this time of the predicted collision (s).
PATH_WINDOW_S = 3.0
FIGURE_DPI = 110
FIELDS = ("encounter", "id", "approach_angle_deg", "method", *bump.PARAM_NAMES, "energy_J",
          "energy_increase_pct", "min_separation_m", "max_speed_mps", "violation", "feasible",
          "off_path_m", "status", "iterations", "flights", "wall_s", "dataset_label",
          "dataset_energy_increase_pct", "dataset_feasible", "dataset_off_path_m",
          "dataset_planned_off_path_after_t4_m")


@dataclasses.dataclass(frozen=True, eq=False)
class SplitEncounter:
    """One encounter of the data set's test split with its SC/DC optimum."""

    id: int
    positions_m: np.ndarray
    velocities_mps: np.ndarray
    approach_angle_deg: float
    label: str
    t2_s: float
    attribute: float
    energy_increase_pct: float
    feasible: bool


def draw_test_encounters(n: int, seed: int, path: Path = DEFAULT_DATASET) -> list[SplitEncounter]:
    """``n`` encounters of the data set's test split, drawn without replacement, seeded."""
    with np.load(path, allow_pickle=False) as d:
        data = {k: d[k] for k in d.files if k != "provenance"}
    test = np.flatnonzero(data["split"] == "test")
    if not 1 <= n <= test.size:
        raise ValueError(f"--n: must be in [1, {test.size}] (the test split), got {n}")
    rows = np.sort(np.random.default_rng(seed).choice(test, size=n, replace=False))
    out = []
    for r in rows:
        label = str(data["label"][r])
        key = label.lower()
        attr = data["sc_delta_v_mps"][r] if label == "SC" else np.deg2rad(data["dc_phi_deg"][r])
        out.append(SplitEncounter(
            int(data["id"][r]),
            np.array([[data["p_a_x_m"][r], data["p_a_y_m"][r]],
                      [data["p_b_x_m"][r], data["p_b_y_m"][r]]]),
            np.array([[data["v_a_x_mps"][r], data["v_a_y_mps"][r]],
                      [data["v_b_x_mps"][r], data["v_b_y_mps"][r]]]),
            float(data["approach_angle_deg"][r]), label, float(data[f"{key}_t2_s"][r]),
            float(attr), float(data[f"{key}_energy_increase_pct"][r]),
            bool(data[f"{key}_feasible"][r])))
    return out


def _t_col(e: SplitEncounter, config: TraceConfig) -> float:
    p, v = e.positions_m, e.velocities_mps
    return float(detect(p[0], v[0], p[1], v[1], config=config).t_col)


def run(n: int, seed: int, config: TraceConfig = DEFAULT_CONFIG,
        settings: BumpSettings = DEFAULT_BUMP_SETTINGS, methods: Sequence[str] = tuple(METHODS),
        dataset: Path = DEFAULT_DATASET, progress: bool = True) -> list[dict[str, Any]]:
    """One row per (encounter, method) (module docstring)."""
    for m in methods:
        if m not in METHODS:
            raise ValueError(f"--methods: {m!r} is not one of {tuple(METHODS)}")
    encounters = draw_test_encounters(n, seed, dataset)
    # Warm the compiled simulator and build IPOPT once, before the timed problems.
    warm = sim_bump.bump_problem(encounters[0].positions_m, encounters[0].velocities_mps,
                                 config, settings)
    sim_bump.outcomes(warm, warm.physical(np.full((1, bump.N_PARAMS), 0.5)))
    rows = []
    jobs = [(i, m) for i in range(n) for m in methods]
    problems: dict[int, bump.BumpProblem] = {}
    dataset_off: dict[int, tuple[float, float]] = {}
    for i, m in tqdm(jobs, desc="bump", disable=not progress):
        e = encounters[i]
        if i not in problems:
            problems = {i: sim_bump.bump_problem(e.positions_m, e.velocities_mps, config,
                                                 settings)}
            dataset_off[i] = sc_dc_off_path_m(e.label, e.positions_m, e.velocities_mps,
                                              _t_col(e, config), e.t2_s, e.attribute, config)
        problem = problems[i]
        res = METHODS[m](problem, seed + i)
        rows.append({
            "encounter": i, "id": e.id, "approach_angle_deg": e.approach_angle_deg,
            "method": m, **res.params.to_dict(), "energy_J": res.energy_J,
            "energy_increase_pct": res.energy_increase_pct,
            "min_separation_m": res.min_separation_m, "max_speed_mps": res.max_speed_mps,
            "violation": res.violation(config), "feasible": res.feasible(config),
            "off_path_m": float(sim_bump.off_path_m(problem, res.flight)[0]),
            "status": res.status, "iterations": res.iterations, "flights": res.evaluations,
            "wall_s": res.wall_s,
            "dataset_label": e.label, "dataset_energy_increase_pct": e.energy_increase_pct,
            "dataset_feasible": e.feasible, "dataset_off_path_m": dataset_off[i][0],
            "dataset_planned_off_path_after_t4_m": dataset_off[i][1]})
    return rows


# ----------------------------------------------------------------------------------------------
# Figures
# ----------------------------------------------------------------------------------------------

def _median(x: Sequence[float]) -> float | None:
    return float(np.median(x)) if len(x) else None


def _p90(x: Sequence[float]) -> float | None:
    return float(np.percentile(x, 90)) if len(x) else None


def _gap_pct(a: dict[str, Any], o: dict[str, Any]) -> float:
    return 100.0 * (a["energy_J"] - o["energy_J"]) / o["energy_J"]


def against_oracle(rows: Sequence[dict[str, Any]], oracle: Sequence[dict[str, Any]]
                   ) -> dict[str, Any]:
    """One method against the oracle on the same problems (lists aligned by encounter)."""
    pairs = list(zip(rows, oracle, strict=True))
    both = [(a, o) for a, o in pairs if a["feasible"] and o["feasible"]]
    gap = np.array([_gap_pct(a, o) for a, o in both])
    rel = np.array([(a["energy_increase_pct"] - o["energy_increase_pct"])
                    / o["energy_increase_pct"] for a, o in both if o["energy_increase_pct"] > 0])
    same = [a["feasible"] == o["feasible"] for a, o in pairs]
    # Within the tolerance: same verdict and, when both are feasible, the gap at most the tol.
    ok = [s and (not a["feasible"] or _gap_pct(a, o) <= GAP_TOL_PCT)
          for s, (a, o) in zip(same, pairs, strict=True)]
    wall = np.array([a["wall_s"] for a in rows])
    return {
        "n": len(pairs), "feasible": int(sum(a["feasible"] for a in rows)),
        "same_verdict": int(sum(same)), "both_feasible": len(both),
        "gap_tol_pct": GAP_TOL_PCT, "within_tol": int(sum(ok)),
        "within_tol_pct": 100.0 * float(np.mean(ok)),
        "gap_pct_median": _median(gap), "gap_pct_min": float(gap.min()) if gap.size else None,
        "gap_pct_max": float(gap.max()) if gap.size else None,
        "gap_of_increase_median": _median(rel),
        "gap_of_increase_max": float(rel.max()) if rel.size else None,
        "wall_s_median": float(np.median(wall)), "wall_s_p90": float(np.percentile(wall, 90)),
        "flights_median": float(np.median([a["flights"] for a in rows])),
    }


def _bins(angle: np.ndarray) -> np.ndarray:
    n_bins = round(180.0 / ANGLE_BIN_DEG)
    return np.clip((angle // ANGLE_BIN_DEG).astype(int), 0, n_bins - 1)


def family_vs_dataset(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The family's energy increase (rows of one method) against the data set's optimum."""
    def block(sel: Sequence[dict[str, Any]]) -> dict[str, Any]:
        fam = [r["energy_increase_pct"] for r in sel if r["feasible"]]
        ds = [r["dataset_energy_increase_pct"] for r in sel if r["dataset_feasible"]]
        beats = sum(r["feasible"] and (not r["dataset_feasible"] or r["energy_increase_pct"]
                                       < r["dataset_energy_increase_pct"]) for r in sel)
        return {"n": len(sel), "feasible": len(fam), "dataset_feasible": len(ds),
                "median_pct": _median(fam), "p90_pct": _p90(fam),
                "dataset_median_pct": _median(ds), "dataset_p90_pct": _p90(ds),
                "beats_dataset": int(beats),
                "median_split": _median([r["split"] for r in sel if r["feasible"]]),
                "median_lateral_m": _median([r["lateral_m"] for r in sel if r["feasible"]]),
                "median_t_peak_s": _median([r["t_peak_s"] for r in sel if r["feasible"]]),
                "median_t_end_s": _median([r["t_end_s"] for r in sel if r["feasible"]]),
                "off_path_m_median": _median([r["off_path_m"] for r in sel]),
                "off_path_m_max": float(max(r["off_path_m"] for r in sel)) if sel else None,
                "dataset_off_path_m_median": _median([r["dataset_off_path_m"] for r in sel]),
                "dataset_off_path_m_max": float(max(r["dataset_off_path_m"] for r in sel))
                if sel else None,
                "dataset_planned_off_path_after_t4_m_max": float(max(
                    r["dataset_planned_off_path_after_t4_m"] for r in sel)) if sel else None}

    angle = np.array([r["approach_angle_deg"] for r in rows])
    bins = _bins(angle)
    by_angle = {}
    for b in range(round(180.0 / ANGLE_BIN_DEG)):
        sel = [r for r, k in zip(rows, bins, strict=True) if k == b]
        lo = b * ANGLE_BIN_DEG
        by_angle[f"{lo:g}-{lo + ANGLE_BIN_DEG:g}"] = block(sel)
    return {"all": block(rows), "by_angle_deg": by_angle}


def summarize(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    by = {(r["encounter"], r["method"]): r for r in rows}
    methods = sorted({r["method"] for r in rows}, key=list(METHODS).index)
    keys = sorted({r["encounter"] for r in rows})
    out: dict[str, Any] = {"methods": methods}
    if ORACLE in methods:
        oracle = [by[(i, ORACLE)] for i in keys]
        out["against_oracle"] = {m: against_oracle([by[(i, m)] for i in keys], oracle)
                                 for m in methods if m != ORACLE}
    if "ipopt" in methods and "pso" in methods:
        w_i = np.array([by[(i, "ipopt")]["wall_s"] for i in keys])
        w_p = np.array([by[(i, "pso")]["wall_s"] for i in keys])
        out["wall_ratio_ipopt_over_pso"] = {
            "of_medians": float(np.median(w_i) / np.median(w_p)),
            "median_per_problem": float(np.median(w_i / w_p)),
            "ipopt_faster_share": float(np.mean(w_i < w_p))}
    best = ORACLE if ORACLE in methods else methods[0]
    out["family"] = {"method": best, **family_vs_dataset([by[(i, best)] for i in keys])}
    return out


def _fmt(x: float | None, spec: str) -> str:
    return "n/a" if x is None else format(x, spec)


def markdown(summary: dict[str, Any]) -> str:
    """The summary's tables as markdown."""
    lines = []
    if "against_oracle" in summary:
        lines += ["| method | within 0.01 % of the oracle | same verdict | gap median / max "
                  "(% of energy) | gap of the increase, median / max | wall median / p90 | "
                  "flights median |", "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
        for m, a in summary["against_oracle"].items():
            lines.append(
                f"| {m} | {a['within_tol']}/{a['n']} ({a['within_tol_pct']:.1f} %) | "
                f"{a['same_verdict']}/{a['n']} | {_fmt(a['gap_pct_median'], '.1e')} / "
                f"{_fmt(a['gap_pct_max'], '.1e')} | {_fmt(a['gap_of_increase_median'], '.1e')} "
                f"/ {_fmt(a['gap_of_increase_max'], '.1e')} | {a['wall_s_median']:.3f} / "
                f"{a['wall_s_p90']:.3f} s | {a['flights_median']:.0f} |")
        if "wall_ratio_ipopt_over_pso" in summary:
            w = summary["wall_ratio_ipopt_over_pso"]
            lines += ["", f"IPOPT / PSO wall time: ratio of medians {w['of_medians']:.2f}, "
                      f"median per-problem ratio {w['median_per_problem']:.2f}, IPOPT faster "
                      f"on {100 * w['ipopt_faster_share']:.0f} % of the problems."]
        lines.append("")
    fam = summary["family"]
    lines += [f"Bump family ({fam['method']}) against the data set's SC/DC optimum:", "",
              "| approach angle | n | bump median / 90th pct | SC/DC median / 90th pct | "
              "bump beats SC/DC | split median | lateral median | t_peak median | "
              "off the path at t_H (flown): bump max / SC/DC max | SC/DC planned path off "
              "the original after t4: max |",
              "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for name, b in [("all", fam["all"]), *fam["by_angle_deg"].items()]:
        if not b["n"]:
            continue
        label = "all" if name == "all" else f"{name}°"
        lines.append(
            f"| {label} | {b['n']} | {_fmt(b['median_pct'], '.4f')} / "
            f"{_fmt(b['p90_pct'], '.4f')} % | {_fmt(b['dataset_median_pct'], '.4f')} / "
            f"{_fmt(b['dataset_p90_pct'], '.4f')} % | {b['beats_dataset']}/{b['n']} | "
            f"{_fmt(b['median_split'], '.2f')} | {_fmt(b['median_lateral_m'], '.2f')} m | "
            f"{_fmt(b['median_t_peak_s'], '.2f')} s | {_fmt(b['off_path_m_max'] * 1e3, '.1f')}"
            f" / {_fmt(b['dataset_off_path_m_max'] * 1e3, '.1f')} mm | "
            f"{_fmt(b['dataset_planned_off_path_after_t4_m_max'] * 1e2, '.1f')} cm |")
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------------
# Plots
# ----------------------------------------------------------------------------------------------

def _examples(rows: Sequence[dict[str, Any]], method: str) -> list[dict[str, Any]]:
    """Two optima to draw: the feasible ones closest to 45° and to 150°."""
    sel = [r for r in rows if r["method"] == method and r["feasible"]]
    picks = []
    for target in (45.0, 150.0):
        if sel:
            picks.append(min(sel, key=lambda r: abs(r["approach_angle_deg"] - target)))
    return picks


def _save(plt: Any, fig: Any, path: Path) -> None:
    """Write ``fig`` atomically (:func:`trace_ocp.files.save_figure`) and close it."""
    try:
        save_figure(fig, path, flag="--out", dpi=FIGURE_DPI)
    finally:
        plt.close(fig)


def _separation(f: Any) -> np.ndarray:
    """Pair separation (m) over time of flight ``f``'s first row."""
    return np.linalg.norm(f.positions[0, 0] - f.positions[0, 1], axis=-1)


def _draw_example(ax_p: Any, ax_d: Any, ax_s: Any, r: dict[str, Any], e: Any,
                  config: TraceConfig, settings: BumpSettings, t: np.ndarray) -> None:
    """One example encounter: paths near t_col, flown distance off the original path and
    schedule, separation; straight, the bump (planned and flown), the SC/DC optimum."""
    problem = sim_bump.bump_problem(e.positions_m, e.velocities_mps, config, settings)
    x = np.array([r[k] for k in bump.PARAM_NAMES])
    flown = sim_bump.fly_bump(problem, x, record=True)
    planned = bump.bump_reference(problem, x, t).pos_m[0]
    straight = fly_straight(e.positions_m, e.velocities_mps, config)
    t_col = _t_col(e, config)
    sc_dc = fly_plan(plan(e.label, e.positions_m, e.velocities_mps, t_col, e.t2_s,
                          e.attribute, config), config)
    on_path = (problem.positions_m[:, None, :]
               + problem.velocities_mps[:, None, :] * t[None, :, None])
    near = np.abs(t - t_col) <= PATH_WINDOW_S
    for u, name in ((problem.a_index, "A"), (1 - problem.a_index, "B")):
        c = "C0" if name == "A" else "C3"
        ax_p.plot(*on_path[u, near, :2].T, color=c, lw=0.8, ls=":",
                  label=f"{name} original path")
        ax_p.plot(*sc_dc.positions[0, u, near, :2].T, color=c, lw=0.8, ls="--",
                  label=f"{name} {e.label} optimum (flown)")
        ax_p.plot(*planned[u, near, :2].T, color="k", lw=0.6, alpha=0.6)
        ax_p.plot(*flown.positions[0, u, near, :2].T, color=c, lw=1.6,
                  label=f"{name} bump (flown; planned in black)")
        ax_d.plot(t, np.linalg.norm(sc_dc.positions[0, u] - on_path[u], axis=-1), color=c,
                  ls="--", lw=0.8, label=f"{name} {e.label} optimum")
        ax_d.plot(t, np.linalg.norm(flown.positions[0, u] - on_path[u], axis=-1), color=c,
                  lw=1.6, label=f"{name} bump")
    ax_p.set_aspect("equal", adjustable="datalim")
    ax_p.set_title(f"encounter {e.id}: {e.approach_angle_deg:.0f}°, split "
                   f"{r['split']:.2f}, lateral {r['lateral_m']:.2f} m "
                   f"(t_col ± {PATH_WINDOW_S:g} s)")
    ax_p.set_xlabel("x (m)")
    ax_p.set_ylabel("y (m)")
    ax_p.legend(fontsize=7)
    ax_d.set_yscale("log")
    ax_d.set_ylim(1e-4, None)
    ax_d.set_xlabel("t (s)")
    ax_d.set_ylabel("flown distance off the original path and schedule (m)")
    ax_d.legend(fontsize=7)
    ax_s.plot(t, _separation(straight), "k:", label="straight")
    ax_s.plot(t, _separation(sc_dc), "C2--", label=f"{e.label} optimum")
    ax_s.plot(t, _separation(flown), "C1", label="bump")
    ax_s.axhline(config.d_safe_m, color="r", lw=0.8, label="d_safe")
    ax_s.set_ylim(0, 4 * config.d_safe_m)
    ax_s.set_xlabel("t (s)")
    ax_s.set_ylabel("separation (m)")
    ax_s.set_title(f"encounter {e.id} ({e.approach_angle_deg:.0f}°)")
    ax_s.legend(fontsize=8)


def _plot_energy(plt: Any, fam: list[dict[str, Any]], out: Path) -> None:
    """Energy increase by approach angle: the bump against the data set's SC/DC optimum."""
    bins = _bins(np.array([r["approach_angle_deg"] for r in fam]))
    n_bins = round(180.0 / ANGLE_BIN_DEG)
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for k, (key, feas, label) in enumerate((
            ("energy_increase_pct", "feasible", "bump"),
            ("dataset_energy_increase_pct", "dataset_feasible", "SC/DC optimum (data set)"))):
        data = [[r[key] for r, b in zip(fam, bins, strict=True) if b == j and r[feas]] or
                [np.nan] for j in range(n_bins)]
        pos = np.arange(n_bins) + (k - 0.5) * 0.38
        ax.boxplot(data, positions=pos, widths=0.34, showfliers=True, patch_artist=True,
                   boxprops={"facecolor": f"C{k}", "alpha": 0.6}, medianprops={"color": "k"})
        ax.plot([], [], color=f"C{k}", lw=6, alpha=0.6, label=label)
    ax.set_xticks(np.arange(n_bins), [f"{j * ANGLE_BIN_DEG:g}-{(j + 1) * ANGLE_BIN_DEG:g}°"
                                      for j in range(n_bins)])
    ax.set_ylabel("energy increase (%)")
    ax.set_yscale("log")
    ax.set_title("Energy increase by approach angle (feasible optima)")
    ax.legend()
    fig.tight_layout()
    _save(plt, fig, out / "energy_by_angle.png")


def _plot_oracle_gap(plt: Any, rows: Sequence[dict[str, Any]], others: list[str],
                     out: Path) -> None:
    """Each method's energy gap to the oracle by approach angle, and the wall times."""
    by = {(r["encounter"], r["method"]): r for r in rows}
    keys = sorted({r["encounter"] for r in rows})
    fig, (ax_g, ax_w) = plt.subplots(1, 2, figsize=(11, 4))
    for k, m in enumerate(others):
        pairs = [(by[(i, m)], by[(i, ORACLE)]) for i in keys]
        gaps = [_gap_pct(a, o) for a, o in pairs if a["feasible"] and o["feasible"]]
        ax_g.scatter([o["approach_angle_deg"] for a, o in pairs
                      if a["feasible"] and o["feasible"]], gaps, s=10, color=f"C{k}",
                     label=m)
    ax_g.axhline(GAP_TOL_PCT, color="r", lw=0.8, label=f"{GAP_TOL_PCT} % target")
    ax_g.set_yscale("symlog", linthresh=1e-6)
    ax_g.set_xlabel("approach angle (deg)")
    ax_g.set_ylabel("energy gap to the oracle (%)")
    ax_g.legend(fontsize=8)
    ax_w.boxplot([[by[(i, m)]["wall_s"] for i in keys] for m in [ORACLE, *others]])
    ax_w.set_xticks(np.arange(1, len(others) + 2), [ORACLE, *others])
    ax_w.set_yscale("log")
    ax_w.set_ylabel("wall time per problem (s)")
    fig.tight_layout()
    _save(plt, fig, out / "oracle_gap.png")


def plot(rows: Sequence[dict[str, Any]], summary: dict[str, Any], out: Path,
         config: TraceConfig, settings: BumpSettings, dataset: Path, n: int,
         seed: int) -> None:
    """The study's figures: paths and separation of two examples, energy by approach angle,
    and (with the oracle) the gaps to it and the wall times."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    method = summary["family"]["method"]
    encounters = draw_test_encounters(n, seed, dataset)
    picks = _examples(rows, method)
    t = inner_times_s(config)
    fig_p, axes_p = plt.subplots(2, len(picks), figsize=(6.5 * len(picks), 9), squeeze=False)
    fig_s, axes_s = plt.subplots(1, len(picks), figsize=(6.5 * len(picks), 4), squeeze=False)
    for ax_p, ax_d, ax_s, r in zip(axes_p[0], axes_p[1], axes_s[0], picks, strict=True):
        _draw_example(ax_p, ax_d, ax_s, r, encounters[r["encounter"]], config, settings, t)
    for fig, name in ((fig_p, "paths.png"), (fig_s, "separation.png")):
        fig.tight_layout()
        _save(plt, fig, out / name)
    _plot_energy(plt, [r for r in rows if r["method"] == method], out)
    if "against_oracle" in summary:
        _plot_oracle_gap(plt, rows, list(summary["against_oracle"]), out)


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a results.csv written by :func:`main`, with their types back."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise ValueError(f"--out: cannot read {path} ({exc.strerror})") from None
    rows = []
    for raw in csv.DictReader(io.StringIO(text)):
        row: dict[str, Any] = {}
        for k, value in raw.items():
            if k in ("method", "status", "dataset_label"):
                row[k] = value
            elif k in ("feasible", "dataset_feasible"):
                row[k] = value == "True"
            elif k in ("encounter", "id", "iterations", "flights"):
                row[k] = int(value)
            else:
                row[k] = float(value)
        rows.append(row)
    return rows


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise ValueError(message)


def main(argv: Sequence[str] | None = None) -> int:
    parser = _Parser(prog="python -m trace_ocp.studies.compare_bump",
                     description="The bump family: IPOPT and PSO against a grid oracle, and "
                                 "the family against the data set's SC/DC optimum.")
    parser.add_argument("--n", type=int, default=100)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--dataset", type=Path, default=DEFAULT_DATASET)
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    parser.add_argument("--direction", default=DEFAULT_BUMP_SETTINGS.direction,
                        choices=list(BUMP_DIRECTIONS))
    parser.add_argument("--plot-only", action="store_true",
                        help="redraw the plots and tables from --out/results.csv")
    parser.add_argument("--no-progress", dest="progress", action="store_false")
    try:
        args = parser.parse_args(argv)
        if args.seed < 0:
            raise ValueError(f"--seed: must be >= 0, got {args.seed}")
        settings = dataclasses.replace(DEFAULT_BUMP_SETTINGS, direction=args.direction)
        if args.plot_only:
            rows = read_rows(args.out / "results.csv")
        else:
            rows = run(args.n, args.seed, DEFAULT_CONFIG, settings, args.methods, args.dataset,
                       args.progress)
        args.out.mkdir(parents=True, exist_ok=True)
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=FIELDS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        write_text(args.out / "results.csv", buf.getvalue(), flag="--out")
        summary = {"n": args.n, "seed": args.seed, "direction": args.direction,
                   "settings": dataclasses.asdict(settings), **summarize(rows)}
        write_text(args.out / "summary.json", json.dumps(summary, indent=2) + "\n",
                   flag="--out")
        write_text(args.out / "table.md", markdown(summary), flag="--out")
        plot(rows, summary, args.out, DEFAULT_CONFIG, settings, args.dataset, args.n,
             args.seed)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(markdown(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
