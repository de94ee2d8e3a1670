"""Random N-UAV benchmark of the mixed maneuver: exact enumeration (IPOPT) against MDPSO, one run.

``python -m trace_ocp.studies.mixed_bench`` draws ``--encounters`` random encounters for each size
in
``--sizes`` (default 20 each of 3, 4 and 6 UAVs, seed 0), solves each with both optimizers
in the same reference simulator, and writes under ``--out`` (default ``docs/multi-uav``):
``benchmark.json`` (one row per encounter and solver), ``benchmark.md`` (the table of
docs/multi-uav.md) and ``benchmark.png`` (energy increase and wall time per encounter); any
other sizes or count write ``benchmark-<sizes>uav-<count>.*`` instead (``--uavs 4 --n 60``:
``benchmark-4uav-60.*``, issue #23's 4-UAV benchmark). ``--only K ...`` solves only those
encounter indices of each size (``-only-K`` in the file names): the same draws, so encounter K
is the full run's K, for rerunning one row without the rest.

Wall times: both optimizers on an encounter back to back in this process (the optimizer's
own ``wall_s``; the process has compiled or loaded every kernel at the first encounter).
``--cli`` also times the user's path: each encounter written as a scenario file and
``python -m trace_ocp solve --scenario F --solver ipopt|pso --seed K`` run as a fresh process
for each solver, back to back, the whole command timed (imports, numba's cache loads, the
solve and the report included).

Encounters (:func:`random_encounter`): N 2-D UAVs converging on the origin. UAV i has a
heading uniform in [0°, 360°), a speed uniform in [``speed_min_mps``, ``speed_max_mps``]
and passes the point ``offset`` (uniform in the disc of radius ``offset_max_m``) at a time
uniform in ``pass_time_s`` ± ``pass_spread_s``. A draw is kept only when every UAV is in a
predicted collision (eq. 4 over all pairs) that leaves time to maneuver and no two UAVs are
within d_col at t = 0; otherwise the generator draws again from the same seeded stream, so
the benchmark is the same on every run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from trace_ocp import labels
from trace_ocp.config import DEFAULT_CONFIG, DEFAULT_MIXED_SETTINGS, MixedSettings, TraceConfig
from trace_ocp.files import write_text
from trace_ocp.maneuvers.mixed import MixedProblem
from trace_ocp.result import ManeuverResult
from trace_ocp.scenario import Scenario
from trace_ocp.sim.mixed import mixed_problem


@dataclass(frozen=True)
class BenchmarkDesign:
    """The random encounters' distribution (module docstring); SI units."""

    speed_min_mps: float = 2.0
    speed_max_mps: float = 6.0
    offset_max_m: float = 1.0
    pass_time_s: float = 5.0
    pass_spread_s: float = 0.3
    max_draws: int = 1000

    def __post_init__(self) -> None:
        if not 0 < self.speed_min_mps < self.speed_max_mps <= DEFAULT_CONFIG.v_max_mps:
            raise ValueError("speed_min_mps: need 0 < speed_min_mps < speed_max_mps <= V_max")
        for name in ("offset_max_m", "pass_time_s", "pass_spread_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name}: must be >= 0")
        if self.pass_spread_s >= self.pass_time_s:
            raise ValueError("pass_spread_s: must be < pass_time_s")


DEFAULT_DESIGN = BenchmarkDesign()
# The encounters of the decision in flight among N UAVs (issue "N UAVs in flight",
# docs/inflight.md "N UAVs"): faster UAVs, conflicts among several pairs passed 5–8 s after
# first sight.
INFLIGHT_DESIGN = BenchmarkDesign(speed_min_mps=2.0, speed_max_mps=8.0, offset_max_m=1.0,
                                  pass_time_s=6.5, pass_spread_s=1.5)
MATCHED = "mdpso-matched"
ENUM, MDPSO = "ipopt-enum", "mdpso"
# solve's --solver names of the two optimizers (trace_ocp.solve.mixed.MIXED_SOLVERS).
CLI_SOLVERS = {ENUM: "ipopt", MDPSO: "pso"}
DEFAULT_SIZES, DEFAULT_ENCOUNTERS = (3, 4, 6), 20


def random_encounter(n_uavs: int, rng: np.random.Generator,
                     design: BenchmarkDesign = DEFAULT_DESIGN,
                     config: TraceConfig = DEFAULT_CONFIG) -> MixedProblem:
    """One random N-UAV encounter in which every UAV is in a predicted conflict."""
    if isinstance(n_uavs, bool) or not isinstance(n_uavs, int) or n_uavs < 2:
        raise ValueError(f"n_uavs: must be an integer >= 2, got {n_uavs!r}")
    for _ in range(design.max_draws):
        heading = rng.uniform(0.0, 2.0 * np.pi, n_uavs)
        speed = rng.uniform(design.speed_min_mps, design.speed_max_mps, n_uavs)
        radius = design.offset_max_m * np.sqrt(rng.random(n_uavs))
        angle = rng.uniform(0.0, 2.0 * np.pi, n_uavs)
        at_s = design.pass_time_s + rng.uniform(-design.pass_spread_s, design.pass_spread_s,
                                                n_uavs)
        v = speed[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])
        point = radius[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
        p = point - v * at_s[:, None]
        try:
            problem = mixed_problem(p, v, config)
        except ValueError:
            continue
        if problem.moving.all():
            return problem
    raise ValueError(f"max_draws: no encounter with every UAV in conflict in "
                     f"{design.max_draws} draws")


def random_states(n_uavs: int, count: int, seed: int,
                  design: BenchmarkDesign = INFLIGHT_DESIGN,
                  config: TraceConfig = DEFAULT_CONFIG) -> tuple[np.ndarray, np.ndarray]:
    """(count, N, 2) positions and velocities of ``count`` :func:`random_encounter` draws from
    the generator seeded ``seed``."""
    rng = np.random.default_rng(seed)
    drawn = [random_encounter(n_uavs, rng, design, config) for _ in range(count)]
    return (np.stack([e.positions_m for e in drawn]),
            np.stack([e.velocities_mps for e in drawn]))


def _row(problem: MixedProblem, res: ManeuverResult, n_uavs: int, index: int,
         config: TraceConfig) -> dict:
    base = problem.baseline_energy_J
    return {"n_uavs": n_uavs, "encounter": index, "solver": res.solver,
            "strategies": "".join(u["strategy"][0] for u in res.assignment.to_list()),
            "energy_J": res.energy_J, "baseline_energy_J": base,
            "energy_increase_pct": 100.0 * (res.energy_J - base) / base,
            "min_separation_m": res.min_separation_m,
            "baseline_min_separation_m": float(problem.straight.min_separation_m[0]),
            "max_speed_mps": res.max_speed_mps,
            "feasible": res.feasible(config), "violation": res.violation(config),
            "flights": res.evaluations, "wall_s": res.wall_s, "status": res.status}


def benchmark_problems(sizes: tuple[int, ...], encounters: int, seed: int = 0,
                       design: BenchmarkDesign = DEFAULT_DESIGN,
                       config: TraceConfig = DEFAULT_CONFIG) -> dict[tuple[int, int], MixedProblem]:
    """The benchmark's encounters by (size, index): one seeded stream per size, so the first
    20 of ``--n 60`` are the default benchmark's 20 of that size."""
    rngs = {n: np.random.default_rng([seed, n]) for n in sizes}
    return {(n, k): random_encounter(n, rngs[n], design, config)
            for n in sizes for k in range(encounters)}


def run_benchmark(sizes: tuple[int, ...] = DEFAULT_SIZES, encounters: int = DEFAULT_ENCOUNTERS,
                  seed: int = 0, config: TraceConfig = DEFAULT_CONFIG,
                  settings: MixedSettings = DEFAULT_MIXED_SETTINGS,
                  design: BenchmarkDesign = DEFAULT_DESIGN, progress: bool = True,
                  matched: bool = True, only: tuple[int, ...] | None = None) -> list[dict]:
    """Both optimizers on every encounter (module docstring), back to back; one row per
    encounter and solver. MDPSO's seed is the encounter's index. With ``matched``, MDPSO runs
    a second time with as many iterations as make the enumeration's flight count (solver
    "mdpso-matched"). ``only``: just those encounter indices of each size (the same draws)."""
    from trace_ocp.optimize.flown.mixed import solve_enumeration
    from trace_ocp.optimize.pso.mixed import solve_mdpso

    rows: list[dict] = []
    problems = select(benchmark_problems(sizes, encounters, seed, design, config), only)
    for n, k in tqdm(list(problems), desc="encounters", disable=not progress):
        problem = problems[(n, k)]
        enum = solve_enumeration(problem, settings)
        rows.append(_row(problem, enum, n, k, config))
        rows.append(_row(problem, solve_mdpso(problem, seed=k, settings=settings), n, k,
                         config))
        if matched:
            # MDPSO given the enumeration's flight count (its stall rule may stop it sooner).
            per_iteration = config.pso_particles * int(problem.moving.sum())
            iterations = max(config.pso_iterations, math.ceil(enum.evaluations / per_iteration))
            row = _row(problem, solve_mdpso(problem, seed=k, settings=settings,
                                            iterations=iterations), n, k, config)
            rows.append(row | {"solver": MATCHED})
    return rows


def select(problems: dict[tuple[int, int], MixedProblem], only: tuple[int, ...] | None
           ) -> dict[tuple[int, int], MixedProblem]:
    """The encounters whose index is in ``only`` (all for None). Every encounter is still
    drawn, because each is redrawn from its size's one stream until it qualifies."""
    return problems if only is None else {key: p for key, p in problems.items()
                                          if key[1] in only}


def time_commands(problems: dict[tuple[int, int], MixedProblem], rows: list[dict],
                  progress: bool = True) -> None:
    """The user's path (module docstring): per encounter, ``python -m trace_ocp solve`` on its
    scenario file with each optimizer, back to back, as a fresh process; the whole command's
    wall time goes into the solver's row as ``command_s`` (its seed is MDPSO's in-process
    one, so both runs solve the same problem with the same seed)."""
    by_key = {(r["n_uavs"], r["encounter"], r["solver"]): r for r in rows}
    env = dict(os.environ)
    # The child imports this checkout's package, wherever the benchmark was started from.
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
    with tempfile.TemporaryDirectory(prefix="mixed-bench-") as tmp:
        for (n, k), problem in tqdm(problems.items(), desc="solve commands",
                                    disable=not progress):
            scenario = Path(tmp) / f"{n}uav-{k}.json"
            scenario.write_text(json.dumps(Scenario(problem.positions_m,
                                                    problem.velocities_mps).to_dict()))
            for solver, flag in CLI_SOLVERS.items():
                command = [sys.executable, "-m", "trace_ocp", "solve", "--scenario",
                           str(scenario), "--solver", flag, "--seed", str(k)]
                start = time.perf_counter()
                done = subprocess.run(command, env=env, capture_output=True, text=True,
                                      check=False)
                wall = time.perf_counter() - start
                if done.returncode != 0:
                    raise RuntimeError(f"{' '.join(command)} failed: {done.stderr.strip()}")
                by_key[(n, k, solver)]["command_s"] = wall


def _pairs(rows: list[dict]) -> dict[tuple[int, int], dict[str, dict]]:
    out: dict[tuple[int, int], dict[str, dict]] = {}
    for r in rows:
        out.setdefault((r["n_uavs"], r["encounter"]), {})[r["solver"]] = r
    return out


def no_worse(a: dict, b: dict, config: TraceConfig = DEFAULT_CONFIG) -> bool:
    """``a`` is not dominated by ``b`` (constrained dominance, :mod:`trace_ocp.labels`)."""
    key = [labels.sort_key(r["energy_J"], r["min_separation_m"], r["max_speed_mps"], config)
           for r in (a, b)]
    return (float(key[0][0]), float(key[0][1])) <= (float(key[1][0]), float(key[1][1]))


def summary_table(rows: list[dict], config: TraceConfig = DEFAULT_CONFIG) -> str:
    """The markdown table of docs/multi-uav.md."""
    pairs = _pairs(rows)
    sizes = sorted({n for n, _ in pairs})
    head = ("| UAVs | encounters | feasible enum / MDPSO | energy increase enum: median (max) "
            "% | MDPSO: median (max) % | enum no worse than MDPSO | wall enum: median (max) s "
            "| MDPSO: median (max) s | enum faster | flights enum / MDPSO (median) "
            "| MDPSO at enum's flights: feasible, median (max) %, enum no worse |")
    commands = all("command_s" in r for r in rows if r["solver"] in CLI_SOLVERS)
    if commands:
        head += " solve command enum / MDPSO: median (max) s | enum command faster |"
    lines = [head, "|---" * (13 if commands else 11) + "|"]
    for n in [*sizes, None]:
        group = [v for (m, _), v in pairs.items() if n is None or m == n]
        e = [g[ENUM] for g in group]
        p = [g[MDPSO] for g in group]

        def med_max(xs: list[float], spec: str) -> str:
            return f"{statistics.median(xs):{spec}} ({max(xs):{spec}})"

        def feasible_increase(rs: list[dict]) -> list[float]:
            return [r["energy_increase_pct"] for r in rs if r["feasible"]] or [float("nan")]

        lines.append(
            f"| {'all' if n is None else n} | {len(group)} | "
            f"{sum(r['feasible'] for r in e)} / {sum(r['feasible'] for r in p)} | "
            f"{med_max(feasible_increase(e), '.3f')} | {med_max(feasible_increase(p), '.3f')} | "
            f"{sum(no_worse(a, b, config) for a, b in zip(e, p, strict=True))} / {len(group)} | "
            f"{med_max([r['wall_s'] for r in e], '.2f')} | "
            f"{med_max([r['wall_s'] for r in p], '.2f')} | "
            f"{sum(a['wall_s'] < b['wall_s'] for a, b in zip(e, p, strict=True))} / "
            f"{len(group)} | {statistics.median(r['flights'] for r in e):.0f} / "
            f"{statistics.median(r['flights'] for r in p):.0f} | " + _matched(group, config)
            + (_commands(e, p) if commands else ""))
    return "\n".join(lines)


def _commands(e: list[dict], p: list[dict]) -> str:
    """The user's path columns: median (max) command wall of each, and how often the
    enumeration's command finished first."""
    def med_max(rs: list[dict]) -> str:
        xs = [r["command_s"] for r in rs]
        return f"{statistics.median(xs):.2f} ({max(xs):.2f})"

    faster = sum(a["command_s"] < b["command_s"] for a, b in zip(e, p, strict=True))
    return f" {med_max(e)} / {med_max(p)} | {faster} / {len(e)} |"


def _matched(group: list[dict[str, dict]], config: TraceConfig) -> str:
    rows = [(g[ENUM], g[MATCHED]) for g in group if MATCHED in g]
    if not rows:
        return "- |"
    feasible = [m["energy_increase_pct"] for _, m in rows if m["feasible"]] or [float("nan")]
    return (f"{sum(m['feasible'] for _, m in rows)}, {statistics.median(feasible):.3f} "
            f"({max(feasible):.3f}), {sum(no_worse(e, m, config) for e, m in rows)} / "
            f"{len(rows)} |")


def plot_benchmark(rows: list[dict], path: Path) -> Path:
    """Energy increase (feasible results) and wall time per encounter, both optimizers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from trace_ocp.files import save_figure

    pairs = _pairs(rows)
    sizes = sorted({n for n, _ in pairs})
    fig, (ax_e, ax_t) = plt.subplots(1, 2, figsize=(12, 4.8))
    markers = {3: "o", 4: "s", 6: "^"}
    for n in sizes:
        group = [v for (m, _), v in sorted(pairs.items()) if m == n]
        e = np.array([g[ENUM]["energy_increase_pct"] if g[ENUM]["feasible"]
                      else np.nan for g in group])
        p = np.array([g[MDPSO]["energy_increase_pct"] if g[MDPSO]["feasible"] else np.nan
                      for g in group])
        ax_e.scatter(p, e, marker=markers.get(n, "x"), label=f"{n} UAVs")
        te = [g[ENUM]["wall_s"] for g in group]
        tp = [g[MDPSO]["wall_s"] for g in group]
        ax_t.scatter(tp, te, marker=markers.get(n, "x"), label=f"{n} UAVs, optimizer")
        if all("command_s" in g[s] for g in group for s in CLI_SOLVERS):
            ax_t.scatter([g[MDPSO]["command_s"] for g in group],
                         [g[ENUM]["command_s"] for g in group], marker=markers.get(n, "x"),
                         facecolors="none", edgecolors="C3",
                         label=f"{n} UAVs, solve command")
    for ax, what in ((ax_e, "energy increase (%)"), (ax_t, "wall time (s)")):
        lo, hi = ax.get_xlim()
        lo2, hi2 = ax.get_ylim()
        lim = (min(lo, lo2), max(hi, hi2))
        ax.plot(lim, lim, color="0.6", lw=0.8, label="equal")
        ax.set_xlabel(f"MDPSO {what}")
        ax.set_ylabel(f"exact enumeration {what}")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    ax_t.set_xscale("log")
    ax_t.set_yscale("log")
    ax_e.set_title("feasible results (below the line: enumeration cheaper)")
    ax_t.set_title("wall time per encounter (below the line: enumeration faster)")
    fig.tight_layout()
    try:
        return save_figure(fig, path, flag="--out", dpi=110)
    finally:
        plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m trace_ocp.studies.mixed_bench",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", "--uavs", type=int, nargs="+", default=list(DEFAULT_SIZES),
                        help="UAVs per encounter, one or more sizes")
    parser.add_argument("--encounters", "--n", type=int, default=DEFAULT_ENCOUNTERS,
                        help="encounters per size")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("docs/multi-uav"))
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--no-matched", action="store_true",
                        help="skip MDPSO at the enumeration's flight count")
    parser.add_argument("--cli", action="store_true",
                        help="also time `python -m trace_ocp solve` per scenario and solver "
                             "(the user's path, a fresh process each)")
    parser.add_argument("--only", type=int, nargs="+", metavar="K",
                        help="solve only these encounter indices of each size (the same "
                             "draws as the full run)")
    args = parser.parse_args(argv)
    sizes = tuple(args.sizes)
    if any(n < 3 for n in sizes) or args.encounters < 1:
        parser.error("--sizes: the mixed maneuver takes 3 or more UAVs; --encounters >= 1")
    only = None if args.only is None else tuple(sorted(set(args.only)))
    if only is not None and not all(0 <= k < args.encounters for k in only):
        parser.error(f"--only: encounter indices must lie in [0, {args.encounters - 1}], "
                     f"got {args.only}")
    start = time.perf_counter()
    rows = run_benchmark(sizes, args.encounters, args.seed,
                         progress=not args.no_progress, matched=not args.no_matched, only=only)
    if args.cli:
        time_commands(select(benchmark_problems(sizes, args.encounters, args.seed), only),
                      rows, progress=not args.no_progress)
    wall = time.perf_counter() - start
    args.out.mkdir(parents=True, exist_ok=True)
    command = ("python -m trace_ocp.studies.mixed_bench --sizes " + " ".join(map(str, sizes))
               + f" --encounters {args.encounters} --seed {args.seed}"
               + (" --no-matched" if args.no_matched else "") + (" --cli" if args.cli else "")
               + ("" if only is None else " --only " + " ".join(map(str, only))))
    stem = ("benchmark" if (sizes, args.encounters, only) == (DEFAULT_SIZES, DEFAULT_ENCOUNTERS,
                                                               None)
            else f"benchmark-{'-'.join(map(str, sizes))}uav-{args.encounters}"
            + ("" if only is None else "-only-" + "-".join(map(str, only))))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    write_text(args.out / f"{stem}.json",
               json.dumps({"command": command, "wall_s": wall, "load_average_1min": load,
                           "cpus": os.cpu_count(), "rows": rows}, indent=1),
               flag="--out")
    table = summary_table(rows)
    write_text(args.out / f"{stem}.md",
               f"Made by `{command}` in {wall:.0f} s (load average {load:.1f} at the end, "
               f"{os.cpu_count()} CPUs).\n\n{table}\n", flag="--out")
    plot_benchmark(rows, args.out / f"{stem}.png")
    print(table)
    print(f"{len(_pairs(rows))} encounters in {wall:.0f} s; written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

__all__ = ["BenchmarkDesign", "benchmark_problems", "random_encounter", "run_benchmark",
           "select", "summary_table", "time_commands"]
