"""IPOPT (collocation and single shooting) against the paper's PSO: same problems, same simulator.

``python -m trace_ocp.compare --n 100 --seed 2024 --out docs/comparison`` optimizes SC and DC
for ``n`` DoE encounters with every method of :data:`METHODS`, interleaved in one process on
one core, flies every optimum in the reference simulator, and writes ``results.csv`` (one row
per encounter, strategy and method), ``summary.json`` (the figures of docs/comparison.md) and
the plots ``energy_gap.png``, ``feasibility.png`` and ``wall_time.png``.
"""

from __future__ import annotations

import os

# One core, as the targets are stated: keep BLAS/MUMPS from spreading over both cores.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import csv  # noqa: E402
import itertools  # noqa: E402
import json  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig  # noqa: E402
from trace_ocp.doe import sample_encounters  # noqa: E402
from trace_ocp.encounter import ANGLE_EDGES_DEG, angle_bin  # noqa: E402
from trace_ocp.flight import energy_increase_pct, fly_plan  # noqa: E402
from trace_ocp.labels import Outcome  # noqa: E402
from trace_ocp.maneuvers import Strategy, plan  # noqa: E402
from trace_ocp.ocp.driver import SEPARATION_OUT_OF_REACH  # noqa: E402
from trace_ocp.scenario import Scenario  # noqa: E402
from trace_ocp.solve import baseline, prepare, run_solver  # noqa: E402

# The quality target: IPOPT within this much of PSO's energy.
GAP_TOL_PCT = 0.1
# The optimizers compared: IPOPT on each transcription of the NLP, and the paper's PSO.
METHODS = {"ipopt-collocation": ("ipopt", "collocation"),
           "ipopt-shooting": ("ipopt", "shooting"),
           "pso": ("pso", "collocation")}
IPOPT_METHODS = tuple(m for m in METHODS if METHODS[m][0] == "ipopt")
CONVERGED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
FIELDS = ("encounter", "approach_angle_deg", "strategy", "solver", "t2_s", "attribute",
          "energy_J", "energy_increase_pct", "min_separation_m", "max_speed_mps", "feasible",
          "status", "phase", "iterations", "wall_s", "model_energy_J")


def run(n: int, seed: int, config: TraceConfig = DEFAULT_CONFIG,
        strategies: Sequence[str] = ("SC", "DC"), methods: Sequence[str] = tuple(METHODS),
        progress: bool = True) -> tuple[list[dict], dict[str, float]]:
    """Solve and fly every (encounter, strategy, method): rows of ``results.csv``, and each
    method's one-off build time in s (solver construction and JIT compilation, per strategy,
    summed over the run; 0 for PSO)."""
    for m in methods:
        if m not in METHODS:
            raise ValueError(f"methods: {m!r} is not one of {tuple(METHODS)}")
    enc = sample_encounters(n, seed, config)
    rows = []
    prepared = [prepare(Scenario(np.stack([enc.p_a[i], enc.p_b[i]]),
                                 np.stack([enc.v_a[i], enc.v_b[i]])), config) for i in range(n)]
    baseline_J = [float(baseline(e, config).energy_J[0].sum()) for e in prepared]
    # Warm the compiled simulator and build (and JIT-compile) the NLPs once, before the timed
    # problems: a one-off cost of any process, reported apart; wall_s leaves it out anyway.
    build_s = dict.fromkeys(methods, 0.0)
    for strategy in strategies:
        for m in methods:
            solver, transcription = METHODS[m]
            out = run_solver(prepared[0], Strategy.parse(strategy), solver, config, seed,
                             transcription)
            build_s[m] += float(out.get("build_s", 0.0))
    # Interleaved, so that a slow spell of the machine hits every method alike.
    jobs = [(i, s, m) for i in range(n) for s in strategies for m in methods]
    for i, strategy, m in tqdm(jobs, disable=not progress, desc="problems"):
        p, v = prepared[i].positions_m, prepared[i].velocities_mps
        strategy = Strategy.parse(strategy)
        solver, transcription = METHODS[m]
        out = run_solver(prepared[i], strategy, solver, config, seed + i, transcription)
        # Builds at first use (the feasibility phase's NLP, a new shooting grid) count too.
        build_s[m] += float(out.get("build_s", 0.0))
        flight = fly_plan(plan(strategy, p, v, enc.t_col_s, out["t2_s"], out["attribute"],
                               config), config, record=False)
        energy = float(flight.energy_J[0].sum())
        outcome = Outcome(energy, float(flight.min_separation_m[0]),
                          float(flight.max_speed_mps[0].max()))
        rows.append({
            "encounter": i, "approach_angle_deg": float(enc.approach_angle_deg[i]),
            "strategy": strategy.value, "solver": m, "t2_s": float(out["t2_s"]),
            "attribute": float(out["attribute"]), "energy_J": energy,
            "energy_increase_pct": float(energy_increase_pct(energy, baseline_J[i])),
            "min_separation_m": outcome.min_separation_m, "max_speed_mps": outcome.max_speed_mps,
            "feasible": outcome.feasible(config), "status": out["status"],
            "phase": out.get("phase", ""),
            "iterations": int(out["iterations"]), "wall_s": float(out["wall_s"]),
            "model_energy_J": float(out.get("model_energy_J", float("nan"))),
        })
    return rows, build_s


def _median(x: Sequence[float]) -> float | None:
    return float(np.median(x)) if len(x) else None


def _gap_pct(a: dict, b: dict) -> float:
    return 100.0 * (a["energy_J"] - b["energy_J"]) / b["energy_J"]


def _against_pso(ip: list[dict], ps: list[dict]) -> dict:
    """One IPOPT method against PSO on the same problems (lists aligned by encounter)."""
    both = [(a, b) for a, b in zip(ip, ps, strict=True) if a["feasible"] and b["feasible"]]
    gap = np.array([_gap_pct(a, b) for a, b in both])
    t_ip = np.array([a["wall_s"] for a in ip])
    t_ps = np.array([b["wall_s"] for b in ps])
    gap_model = np.array([100 * (a["model_energy_J"] - a["energy_J"]) / a["energy_J"]
                          for a in ip if a["feasible"]])
    return {
        "both_feasible": len(both),
        "feasible": int(sum(a["feasible"] for a in ip)),
        "pso_feasible_ipopt_not": int(sum(b["feasible"] and not a["feasible"]
                                          for a, b in zip(ip, ps, strict=True))),
        "ipopt_feasible_pso_not": int(sum(a["feasible"] and not b["feasible"]
                                          for a, b in zip(ip, ps, strict=True))),
        "within_tol_pct": float(100 * np.mean(gap <= GAP_TOL_PCT)) if gap.size else None,
        "gap_pct_median": _median(gap),
        "gap_pct_min": float(gap.min()) if gap.size else None,
        "gap_pct_max": float(gap.max()) if gap.size else None,
        "wall_s_median": float(np.median(t_ip)),
        "wall_s_p90": float(np.percentile(t_ip, 90)),
        "wall_s_median_where_feasible": _median([a["wall_s"] for a in ip if a["feasible"]]),
        "time_ratio_pso_over_ipopt": float(np.median(t_ps) / np.median(t_ip)),
        "iterations_median": float(np.median([a["iterations"] for a in ip])),
        # Out of reach is the feasibility phase's converged verdict, not a failure.
        "separation_out_of_reach": int(sum(a["status"] == SEPARATION_OUT_OF_REACH for a in ip)),
        "solver_failures": int(sum(a["status"] not in (*CONVERGED, SEPARATION_OUT_OF_REACH)
                                   for a in ip)),
        "wall_s_total": float(t_ip.sum()),
        "model_minus_sim_energy_pct_median": _median(gap_model),
        "model_minus_sim_energy_pct_maxabs": (float(np.abs(gap_model).max()) if gap_model.size
                                              else None),
    }


def summarize(rows: list[dict]) -> dict:
    """The comparison's figures: energy gap, feasibility, wall time, by approach-angle range."""
    by = {(r["encounter"], r["strategy"], r["solver"]): r for r in rows}
    methods = [m for m in IPOPT_METHODS if any(r["solver"] == m for r in rows)]
    summary: dict = {"problems": {}, "by_angle": []}
    for strategy in sorted({r["strategy"] for r in rows}):
        keys = sorted({r["encounter"] for r in rows if r["strategy"] == strategy})
        ps = [by[(i, strategy, "pso")] for i in keys]
        t_ps = [b["wall_s"] for b in ps]
        summary["problems"][strategy] = {
            "n": len(keys),
            "pso_feasible": int(sum(b["feasible"] for b in ps)),
            "pso_wall_s_median": float(np.median(t_ps)),
            "pso_wall_s_p90": float(np.percentile(t_ps, 90)),
            "pso_wall_s_total": float(np.sum(t_ps)),
            **{m: _against_pso([by[(i, strategy, m)] for i in keys], ps) for m in methods},
        }
    for k, (lo, hi) in enumerate(itertools.pairwise(ANGLE_EDGES_DEG)):
        rng: dict = {"range_deg": [lo, hi]}
        for strategy in sorted({r["strategy"] for r in rows}):
            for m in [*methods, "pso"]:
                sel = [r for r in rows if r["strategy"] == strategy and r["solver"] == m
                       and angle_bin(r["approach_angle_deg"]) == k]
                rng[f"{strategy}_{m}_feasible"] = [int(sum(r["feasible"] for r in sel)),
                                                   len(sel)]
                rng[f"{strategy}_{m}_wall_s_median"] = _median([r["wall_s"] for r in sel])
                if m == "pso":
                    continue
                gaps = [_gap_pct(r, by[(r["encounter"], strategy, "pso")]) for r in sel
                        if r["feasible"] and by[(r["encounter"], strategy, "pso")]["feasible"]]
                rng[f"{strategy}_{m}_gap_pct_median"] = _median(gaps)
        summary["by_angle"].append(rng)
    return summary


def plot(rows: list[dict], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    strategies = sorted({r["strategy"] for r in rows})
    present = [m for m in METHODS if any(r["solver"] == m for r in rows)]
    methods = [m for m in present if m != "pso"]
    by = {(r["encounter"], r["strategy"], r["solver"]): r for r in rows}
    fig, axes = plt.subplots(1, len(strategies), figsize=(5.5 * len(strategies), 4))
    for ax, s in zip(np.atleast_1d(axes), strategies, strict=True):
        encounters = sorted({r["encounter"] for r in rows if r["strategy"] == s})
        gaps = []
        for m in methods:
            pairs = [(by[(i, s, m)], by[(i, s, "pso")]) for i in encounters]
            gaps.append([_gap_pct(a, b) for a, b in pairs if a["feasible"] and b["feasible"]])
        ax.hist(gaps, bins=30, label=methods)
        ax.axvline(GAP_TOL_PCT, color="tab:red", ls="--", label=f"+{GAP_TOL_PCT} %")
        ax.set_xlabel("energy, IPOPT - PSO (% of PSO), both feasible")
        ax.set_ylabel("problems")
        ax.set_title(s)
        ax.legend()
    fig.tight_layout()
    fig.savefig(out / "energy_gap.png", dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, len(strategies), figsize=(5.5 * len(strategies), 4))
    centres = 0.5 * (np.array(ANGLE_EDGES_DEG[:-1]) + np.array(ANGLE_EDGES_DEG[1:]))
    width = 36.0 / len(present)
    for ax, s in zip(np.atleast_1d(axes), strategies, strict=True):
        for j, m in enumerate(present):
            rate = []
            for k in range(len(ANGLE_EDGES_DEG) - 1):
                sel = [r["feasible"] for r in rows if r["strategy"] == s
                       and r["solver"] == m and angle_bin(r["approach_angle_deg"]) == k]
                rate.append(100 * np.mean(sel) if sel else np.nan)
            ax.bar(centres + (j - (len(present) - 1) / 2) * width, rate, width=width, label=m)
        ax.set_xticks(centres, [f"{a:.0f}-{b:.0f}°" for a, b in
                                itertools.pairwise(ANGLE_EDGES_DEG)])
        ax.set_ylabel("feasible (%)")
        ax.set_xlabel("approach angle")
        ax.set_title(s)
        ax.legend(loc="lower left")
    fig.tight_layout()
    fig.savefig(out / "feasibility.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(3 + 1.6 * len(present) * len(strategies), 4))
    data, labels = [], []
    for s in strategies:
        for m in present:
            data.append([r["wall_s"] for r in rows if r["strategy"] == s and r["solver"] == m])
            labels.append(f"{s}\n{m}")
    ax.boxplot(data, tick_labels=labels)
    ax.set_yscale("log")
    ax.set_ylabel("wall time per problem (s, one core)")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "wall_time.png", dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m trace_ocp.compare", description=__doc__)
    parser.add_argument("--n", type=int, default=100)
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--out", type=Path, default=Path("docs/comparison"))
    parser.add_argument("--no-progress", dest="progress", action="store_false")
    args = parser.parse_args(argv)
    if args.n < 1:
        parser.error("--n: must be >= 1")
    args.out.mkdir(parents=True, exist_ok=True)
    rows, build_s = run(args.n, args.seed, progress=args.progress)
    with (args.out / "results.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    summary = summarize(rows) | {"n": args.n, "seed": args.seed, "build_s": build_s}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    plot(rows, args.out)
    print(json.dumps(summary["problems"], indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
