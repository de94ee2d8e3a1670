"""Every optimizer against a dense-grid oracle: same problems, same simulator, one run, one core.

``python -m trace_ocp.studies.compare --n 300 --seed 2024 --out docs/comparison`` optimizes SC and
DC
for ``n`` DoE encounters with every method of :data:`METHODS` (IPOPT on the collocation and
the single-shooting NLP, the paper's PSO, the structure-exploiting boundary method), and with
the refined dense-grid oracle (:mod:`trace_ocp.optimize.oracle.grid`), interleaved in one process
on one core.
Every reported point is flown in the reference simulator. It writes ``results.csv`` (one row
per encounter, strategy and method, the oracle included), ``summary.json`` (the figures of
docs/comparison.md: verdicts against the oracle, energy gap to it, wall time median, 90th
percentile and max) and the plots ``energy_gap.png``, ``feasibility.png`` and
``wall_time.png``. ``--fixture FILE`` writes only the oracle's results as a JSON test fixture.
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
from trace_ocp.files import save_figure  # noqa: E402
from trace_ocp.maneuvers.waypoints import Strategy  # noqa: E402
from trace_ocp.optimize.oracle.grid import OracleSettings, solve_oracle  # noqa: E402
from trace_ocp.result import ManeuverResult  # noqa: E402
from trace_ocp.scenario import Scenario  # noqa: E402
from trace_ocp.sim.flight import energy_increase_pct  # noqa: E402
from trace_ocp.solve.pair import PreparedEncounter, baseline, prepare, run_solver  # noqa: E402

# The targets of issue #11: IPOPT within 0.01 % of the oracle, the boundary method within
# 0.001 %; the same verdicts as the oracle.
GAP_TOL_PCT = {"ipopt-collocation": 0.01, "ipopt-shooting": 0.01, "pso": 0.01,
               "boundary": 0.001}
# The optimizers compared: (solver, IPOPT transcription).
METHODS = {"ipopt-collocation": ("ipopt", "collocation"),
           "ipopt-shooting": ("ipopt", "shooting"),
           "pso": ("pso", "collocation"),
           "boundary": ("boundary", "collocation")}
ORACLE = "oracle"
FIGURE_DPI = 110  # the figures of docs/comparison/
# The oracle's grid of the committed comparison and fixture (trace_ocp.optimize.oracle.grid's
# defaults).
ORACLE_SETTINGS = OracleSettings()
FIELDS = ("encounter", "approach_angle_deg", "strategy", "solver", "t2_s", "attribute",
          "energy_J", "energy_increase_pct", "min_separation_m", "max_speed_mps", "feasible",
          "violation", "status", "success", "phase", "fallback", "iterations", "evaluations",
          "wall_s", "build_s")


def _row(i: int, angle_deg: float, method: str, res: ManeuverResult, baseline_J: float,
         config: TraceConfig) -> dict:
    return {
        "encounter": i, "approach_angle_deg": angle_deg, "strategy": res.strategy.value,
        "solver": method, "t2_s": res.t2_s, "attribute": res.attribute,
        "energy_J": res.energy_J,
        "energy_increase_pct": float(energy_increase_pct(res.energy_J, baseline_J)),
        "min_separation_m": res.min_separation_m, "max_speed_mps": res.max_speed_mps,
        "feasible": res.feasible(config), "violation": res.violation(config),
        "status": res.status, "success": res.success,
        "phase": res.details.get("phase", ""), "fallback": res.details.get("fallback", ""),
        "iterations": res.iterations, "evaluations": res.evaluations, "wall_s": res.wall_s,
        "build_s": res.build_s,
    }


def encounters(n: int, seed: int, config: TraceConfig = DEFAULT_CONFIG
               ) -> tuple[list[PreparedEncounter], np.ndarray, list[float]]:
    """The comparison's DoE encounters, their approach angles and straight-flight energies."""
    enc = sample_encounters(n, seed, config)
    prepared = [prepare(Scenario(np.stack([enc.p_a[i], enc.p_b[i]]),
                                 np.stack([enc.v_a[i], enc.v_b[i]])), config) for i in range(n)]
    baseline_J = [float(baseline(e, config).energy_J[0].sum()) for e in prepared]
    return prepared, enc.approach_angle_deg, baseline_J


def oracle_rows(n: int, seed: int, config: TraceConfig = DEFAULT_CONFIG,
                strategies: Sequence[str] = ("SC", "DC"),
                settings: OracleSettings | None = None, progress: bool = True) -> list[dict]:
    """The oracle's result rows alone (the committed test fixture)."""
    prepared, angle, baseline_J = encounters(n, seed, config)
    rows = []
    jobs = [(i, s) for i in range(n) for s in strategies]
    for i, strategy in tqdm(jobs, disable=not progress, desc="oracle"):
        e = prepared[i]
        res = solve_oracle(e.positions_m, e.velocities_mps, e.detection.t_col, strategy,
                           config, settings)
        rows.append(_row(i, float(angle[i]), ORACLE, res, baseline_J[i], config))
    return rows


def run(n: int, seed: int, config: TraceConfig = DEFAULT_CONFIG,
        strategies: Sequence[str] = ("SC", "DC"), methods: Sequence[str] = tuple(METHODS),
        settings: OracleSettings | None = None, progress: bool = True,
        csv_path: Path | None = None) -> tuple[list[dict], dict[str, float]]:
    """Solve and fly every (encounter, strategy, method) and the oracle: rows of
    ``results.csv`` (appended to ``csv_path`` as they come, when given), and each method's
    one-off build time in s (solver construction and JIT compilation, summed over the run)."""
    for m in methods:
        if m not in METHODS:
            raise ValueError(f"methods: {m!r} is not one of {tuple(METHODS)}")
    prepared, angle, baseline_J = encounters(n, seed, config)
    rows = []
    # Warm the compiled simulator and build (and JIT-compile) the NLPs once, before the timed
    # problems: a one-off cost of any process, reported apart; wall_s leaves it out anyway.
    build_s = dict.fromkeys(methods, 0.0)
    for strategy in strategies:
        for m in methods:
            solver, transcription = METHODS[m]
            out = run_solver(prepared[0], Strategy.parse(strategy), solver, config, seed,
                             transcription, baseline_J[0])
            build_s[m] += out.build_s
    # Interleaved, so that a slow spell of the machine hits every method alike.
    jobs = [(i, s, m) for i in range(n) for s in strategies for m in (*methods, ORACLE)]
    sink = None
    if csv_path is not None:
        sink = csv_path.open("w", newline="")
        writer = csv.DictWriter(sink, fieldnames=FIELDS)
        writer.writeheader()
    for i, strategy, m in tqdm(jobs, disable=not progress, desc="problems"):
        e = prepared[i]
        strategy = Strategy.parse(strategy)
        if m == ORACLE:
            res = solve_oracle(e.positions_m, e.velocities_mps, e.detection.t_col, strategy,
                               config, settings)
        else:
            solver, transcription = METHODS[m]
            res = run_solver(e, strategy, solver, config, seed + i, transcription,
                             baseline_J[i])
            # Builds at first use (the feasibility phase's NLP, a new shooting grid) count too.
            build_s[m] += res.build_s
        rows.append(_row(i, float(angle[i]), m, res, baseline_J[i], config))
        if sink is not None:
            writer.writerow(rows[-1])
            sink.flush()
    if sink is not None:
        sink.close()
    return rows, build_s


def read_csv(path: Path) -> list[dict]:
    """Rows of a ``results.csv`` (of a finished or an interrupted run), typed."""
    ints = {"encounter", "iterations", "evaluations"}
    bools = {"feasible", "success"}
    strs = {"strategy", "solver", "status", "phase", "fallback"}
    out = []
    with path.open(newline="") as fh:
        for raw in csv.DictReader(fh):
            out.append({k: (int(v) if k in ints else v == "True" if k in bools
                            else v if k in strs else float(v)) for k, v in raw.items()})
    return out


def _median(x: Sequence[float]) -> float | None:
    return float(np.median(x)) if len(x) else None


def _gap_pct(a: dict, b: dict) -> float:
    return 100.0 * (a["energy_J"] - b["energy_J"]) / b["energy_J"]


def against_oracle(rows: Sequence[dict], oracle: Sequence[dict], tol_pct: float) -> dict:
    """One method against the oracle on the same problems (lists aligned by problem)."""
    pairs = list(zip(rows, oracle, strict=True))
    both = [(a, o) for a, o in pairs if a["feasible"] and o["feasible"]]
    gap = np.array([_gap_pct(a, o) for a, o in both])
    wall = np.array([a["wall_s"] for a in rows])
    return {
        "feasible": int(sum(a["feasible"] for a in rows)),
        "same_verdict": int(sum(a["feasible"] == o["feasible"] for a, o in pairs)),
        "oracle_feasible_method_not": [int(a["encounter"]) for a, o in pairs
                                       if o["feasible"] and not a["feasible"]],
        "method_feasible_oracle_not": [int(a["encounter"]) for a, o in pairs
                                       if a["feasible"] and not o["feasible"]],
        "both_feasible": len(both),
        "gap_tol_pct": tol_pct,
        "within_tol_pct": float(100 * np.mean(gap <= tol_pct)) if gap.size else None,
        "gap_pct_median": _median(gap),
        "gap_pct_min": float(gap.min()) if gap.size else None,
        "gap_pct_max": float(gap.max()) if gap.size else None,
        "wall_s_median": float(np.median(wall)),
        "wall_s_p90": float(np.percentile(wall, 90)),
        "wall_s_max": float(wall.max()),
        "wall_s_total": float(wall.sum()),
        "fallbacks": int(sum(bool(a.get("fallback")) for a in rows)),
    }


def summarize(rows: list[dict]) -> dict:
    """The comparison's figures: verdicts, energy gap, wall time, by approach-angle range."""
    by = {(r["encounter"], r["strategy"], r["solver"]): r for r in rows}
    methods = [m for m in METHODS if any(r["solver"] == m for r in rows)]
    summary: dict = {"problems": {}, "by_angle": []}
    for strategy in sorted({r["strategy"] for r in rows}):
        keys = sorted({r["encounter"] for r in rows if r["strategy"] == strategy})
        oracle = [by[(i, strategy, ORACLE)] for i in keys]
        t_or = [o["wall_s"] for o in oracle]
        summary["problems"][strategy] = {
            "n": len(keys),
            "oracle_feasible": int(sum(o["feasible"] for o in oracle)),
            "oracle_wall_s_median": float(np.median(t_or)),
            "oracle_flights_median": float(np.median([o["evaluations"] for o in oracle])),
            **{m: against_oracle([by[(i, strategy, m)] for i in keys], oracle, GAP_TOL_PCT[m])
               for m in methods},
        }
    for k, (lo, hi) in enumerate(itertools.pairwise(ANGLE_EDGES_DEG)):
        rng: dict = {"range_deg": [lo, hi]}
        for strategy in sorted({r["strategy"] for r in rows}):
            for m in [*methods, ORACLE]:
                sel = [r for r in rows if r["strategy"] == strategy and r["solver"] == m
                       and angle_bin(r["approach_angle_deg"]) == k]
                rng[f"{strategy}_{m}_feasible"] = [int(sum(r["feasible"] for r in sel)),
                                                   len(sel)]
                rng[f"{strategy}_{m}_wall_s_median"] = _median([r["wall_s"] for r in sel])
                if m == ORACLE:
                    continue
                gaps = [_gap_pct(r, by[(r["encounter"], strategy, ORACLE)]) for r in sel
                        if r["feasible"] and by[(r["encounter"], strategy, ORACLE)]["feasible"]]
                rng[f"{strategy}_{m}_gap_pct_median"] = _median(gaps)
        summary["by_angle"].append(rng)
    return summary


def plot(rows: list[dict], out: Path) -> None:
    """energy_gap.png, feasibility.png and wall_time.png of a comparison."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    strategies = sorted({r["strategy"] for r in rows})
    methods = [m for m in METHODS if any(r["solver"] == m for r in rows)]
    by = {(r["encounter"], r["strategy"], r["solver"]): r for r in rows}
    fig, axes = plt.subplots(1, len(strategies), figsize=(6 * len(strategies), 4.2))
    for ax, s in zip(np.atleast_1d(axes), strategies, strict=True):
        encounters = sorted({r["encounter"] for r in rows if r["strategy"] == s})
        data = []
        for m in methods:
            pairs = [(by[(i, s, m)], by[(i, s, ORACLE)]) for i in encounters]
            gaps = [_gap_pct(a, o) for a, o in pairs if a["feasible"] and o["feasible"]]
            # Symmetric log scale of the gap: most are within 1e-5 %, a few at 1e-2 %.
            data.append(gaps if gaps else [np.nan])
        ax.boxplot(data, tick_labels=methods, whis=(0, 100))
        ax.set_yscale("symlog", linthresh=1e-5)
        for m_tol in sorted({GAP_TOL_PCT[m] for m in methods}):
            ax.axhline(m_tol, color="tab:red", ls="--", lw=0.8)
        ax.set_ylabel("energy minus oracle (% of oracle), both feasible")
        ax.set_title(f"{s}: whiskers at min and max; red: targets")
        ax.tick_params(axis="x", labelrotation=15)
    fig.tight_layout()
    save_figure(fig, out / "energy_gap.png", flag="--out", dpi=FIGURE_DPI)
    plt.close(fig)

    present = [*methods, ORACLE]
    fig, axes = plt.subplots(1, len(strategies), figsize=(6 * len(strategies), 4.2))
    centres = 0.5 * (np.array(ANGLE_EDGES_DEG[:-1]) + np.array(ANGLE_EDGES_DEG[1:]))
    width = 40.0 / len(present)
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
        ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    save_figure(fig, out / "feasibility.png", flag="--out", dpi=FIGURE_DPI)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(3 + 1.3 * len(present) * len(strategies), 4.2))
    data, ticks = [], []
    for s in strategies:
        for m in present:
            data.append([r["wall_s"] for r in rows if r["strategy"] == s and r["solver"] == m])
            ticks.append(f"{s}\n{m}")
    ax.boxplot(data, tick_labels=ticks, whis=(0, 100))
    ax.set_yscale("log")
    ax.set_ylabel("wall time per problem (s, one core); whiskers: min, max")
    ax.grid(True, alpha=0.3)
    ax.tick_params(axis="x", labelsize=7)
    fig.tight_layout()
    save_figure(fig, out / "wall_time.png", flag="--out", dpi=FIGURE_DPI)
    plt.close(fig)


def _write_csv(rows: list[dict], path: Path) -> None:
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows(rows)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m trace_ocp.studies.compare",
                                     description=__doc__)
    parser.add_argument("--n", type=int, default=300)
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--out", type=Path, default=Path("docs/comparison"))
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    parser.add_argument("--fixture", type=Path, help="write only the oracle's results, as "
                        "JSON, to this file (the committed test fixture)")
    parser.add_argument("--from-csv", type=Path, help="summarize and plot an existing "
                        "results.csv (complete problems only) instead of running")
    parser.add_argument("--no-progress", dest="progress", action="store_false")
    args = parser.parse_args(argv)
    if args.n < 1:
        parser.error("--n: must be >= 1")
    if args.fixture is not None:
        rows = oracle_rows(args.n, args.seed, settings=ORACLE_SETTINGS, progress=args.progress)
        args.fixture.write_text(json.dumps({"n": args.n, "seed": args.seed,
                                            "settings": vars(ORACLE_SETTINGS),
                                            "rows": rows}, indent=1) + "\n")
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    if args.from_csv is not None:
        rows = read_csv(args.from_csv)
        per = len({r["solver"] for r in rows})
        # An interrupted run: keep the problems every method (and the oracle) finished.
        done = {k for k in {(r["encounter"], r["strategy"]) for r in rows}
                if sum((r["encounter"], r["strategy"]) == k for r in rows) == per}
        rows = [r for r in rows if (r["encounter"], r["strategy"]) in done]
        build_s = {}
        if args.from_csv.resolve() != (args.out / "results.csv").resolve():
            _write_csv(rows, args.out / "results.csv")
    else:
        rows, build_s = run(args.n, args.seed, methods=args.methods, settings=ORACLE_SETTINGS,
                            progress=args.progress, csv_path=args.out / "results.csv")
    n_done = len({r["encounter"] for r in rows})
    summary = summarize(rows) | {"n": n_done, "seed": args.seed, "build_s": build_s,
                                 "oracle_settings": vars(ORACLE_SETTINGS)}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    plot(rows, args.out)
    print(json.dumps(summary["problems"], indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
