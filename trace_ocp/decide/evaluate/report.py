"""The console report of ``python -m trace_ocp evaluate``: Tables 5–7, the closed loop, the
studies, the baselines and the three-against-two comparison."""

from __future__ import annotations

from typing import Any

from trace_ocp.dataset import DEFAULT_STRATEGIES
from trace_ocp.decide.evaluate.closed_loop import PAPER_CLOSED_LOOP, TARGETS

# Width of the method names in the baseline table ("TRACE SC/DC/BP (learned)").
METHOD_WIDTH = 26


def _f(x: float | None, spec: str) -> str:
    return "—" if x is None else format(x, spec)


def evaluation_text(result: dict[str, Any]) -> str:
    """The console report of ``evaluate``: Tables 5–7, the closed loop and the studies."""
    lines = ["Tables 5-6: accuracy (SPEC.md: classifier % correct; attributes 100 - MAE as % "
             "of 3 s / 5 m/s / 30 deg (phi, psi); bump parameters of their box widths)",
             f"{'output':16}{'model':24}{'CV %':>8}{'test %':>8}   {'paper model':24}"
             f"{'CV %':>7}{'test %':>8}"]
    for r in result["accuracy"]["rows"]:
        lines.append(f"{r['output']:16}{(r['model'] or '?')[:23]:24}"
                     f"{_f(r['cv_accuracy_pct'], '8.2f')}{_f(r['test_accuracy_pct'], '8.2f')}   "
                     f"{r['paper_model'] or '—':24}{_f(r['paper_cv_accuracy_pct'], '7.1f'):>7}"
                     f"{_f(r['paper_test_accuracy_pct'], '8.1f'):>8}")
    c = result["accuracy"]["confusion"]
    cost = result["accuracy"]["strategy_costs"]
    names = result["accuracy"].get("strategies", list(DEFAULT_STRATEGIES))
    matrix = "  ".join(f"{s} [{' '.join(str(x) for x in row)}]"
                       for s, row in zip(names, c, strict=True))
    lines.append(f"Table 7: confusion (rows label {'/'.join(names)}, columns predicted "
                 f"{'/'.join(names)}): {matrix}; unsafe picks "
                 f"{cost['unsafe']}, picks of an infeasible strategy {cost['infeasible_picks']}")
    s = result["closed_loop"]
    ref = result["dataset_optimum"]
    lines.append(f"closed loop, {s['n']} test encounters, each UAV from its own view "
                 f"(margin q={result['models']['margin']['quantile']}):")
    lines.append(f"{'':18}{'success %':>10}{'>=3.0 m %':>10}{'median dE %':>12}"
                 f"{'p90 regret pp':>14}")
    for name, row in (("learned", s), ("data-set optimum", ref)):
        lines.append(f"{name:18}{row['success_pct']:10.2f}{row['safe_pct']:10.2f}"
                     f"{row['median_energy_increase_pct']:12.4f}{row['p90_regret_pp']:14.4f}")
    lines.append(f"{'target':18}{TARGETS['success_pct']:10.1f}{TARGETS['safe_pct']:10.1f}"
                 f"{TARGETS['median_energy_increase_pct']:>12}{TARGETS['p90_regret_pp']:>14}")
    lines.append(f"{'paper':18}{PAPER_CLOSED_LOOP['success_pct']:10.1f}{'':10}"
                 f"{PAPER_CLOSED_LOOP['median_energy_increase_pct']:>12}")
    met = [k for k, ok in s["meets"].items() if not ok]
    lines.append("targets met" if not met else f"targets missed: {', '.join(met)}")
    for f in result["failures"]:
        feasible = ", ".join(f"{k.removesuffix('_feasible').upper()} {f[k]}" for k in f
                             if k.endswith("_feasible"))
        lines.append(f"  failure id {f['id']}: angle {f['approach_angle_deg']:.1f} deg, speeds "
                     f"{f['speed_a_mps']:.2f}/{f['speed_b_mps']:.2f} m/s, label {f['label']} "
                     f"(feasible: {feasible}), flew "
                     f"{f['decided']}, min separation {f['min_separation_m']:.3f} m")
    rec = result["reciprocity"]
    lines.append("reciprocity (bit for bit): " + ", ".join(
        f"{k} {v['pass_pct']:.1f} % of {v['n']}" for k, v in rec.items()))
    lines.append("safety margin (quantile: success %, >=3.0 m %, median dE %):")
    lines.append("  " + "; ".join(f"{r['quantile']}: {r['success_pct']:.1f}, "
                                  f"{r['safe_pct']:.1f}, {r['median_energy_increase_pct']:.4f}"
                                  for r in result["margin_sweep"]))
    lines.append("noise, mean of the seeds (policy, sigma m/m/s: success %, >=3.0 m %, median "
                 "dE %, maneuver differs %, strategy differs %, failures where they differ / "
                 "agree):")
    for r in result["noise"]:
        lines.append(f"  {r['policy']:40} {r['noise'][0]:.1f}/{r['noise'][1]:.1f}: "
                     f"{r['success_pct']:6.2f} {r['safe_pct']:6.2f} "
                     f"{r['median_energy_increase_pct']:7.4f} {r['maneuver_disagree_pct']:6.2f} "
                     f"{r['strategy_disagree_pct']:6.2f} "
                     f"{r['failures_maneuver_or_strategy_differ']:5.1f} / "
                     f"{r['failures_same_strategy']:5.1f}")
    if "in_flight" in result:
        lines.extend(in_flight_text(result["in_flight"]))
    if "baselines" in result:
        lines.extend(baselines_text(result["baselines"]))
    if "comparison" in result:
        lines.extend(comparison_text(result["comparison"]))
    for p in result.get("plots", []):
        lines.append(f"plot: {p}")
    return "\n".join(lines)


def in_flight_text(rows: list[dict[str, Any]]) -> list[str]:
    """Console lines of :func:`in_flight_study`."""
    rate = rows[0]["sensing"]["rate_hz"] if rows else None
    lines = [f"in flight, the loop at {_f(rate, 'g')} Hz from first sight (noise per axis, drawn "
             "per sample): flights below 1.5 m, >= 3.0 m %, min separation, median / p90 dE %, "
             "re-decisions",
             f"{'':8}{'sigma m, m/s':>14}{'seeds':>6}{'flights':>8}{'< 1.5 m':>8}"
             f"{'>=3.0 m %':>10}{'min m':>7}{'median dE %':>12}{'p90 dE %':>9}{'redec.':>7}"]
    for r in rows:
        s = r["sensing"]
        lines.append(f"{r['method']:8}{s['sigma_position_m']:7.1f},{s['sigma_velocity_mps']:6.1f}"
                     f"{r['seeds']:6d}{r['n']:8d}{r['below_d_col']:8d}{r['safe_pct']:10.2f}"
                     f"{r['min_separation_m']:7.3f}"
                     f"{_f(r['median_energy_increase_pct'], '12.4f')}"
                     f"{_f(r['p90_energy_increase_pct'], '9.4f')}{r['redecisions']:7d}")
        for f in r["failures"]:
            flown = " / ".join("+".join(u) or "none" for u in f["strategies"])
            lines.append(f"  below 1.5 m: id {f['id']} seed {f['seed']}, first sight "
                         f"{f['t_col_first_s']:.2f} s, {f['min_separation_m']:.3f} m, flew "
                         f"{flown}")
    return lines


def comparison_text(comparison: dict[str, Any]) -> list[str]:
    """Console lines of :func:`strategy_comparison`."""
    names = {k: "/".join(v) for k, v in comparison["strategies"].items()}
    label = {"learned": f"learned {names['learned']}", "against": f"learned {names['against']}",
             "dataset_optimum": f"optimum {names['dataset_optimum']}"}
    lines = ["three strategies against two (closed loop, exact views; success = flown >= "
             "d_safe and <= V_max):",
             f"{'':22}{'success %':>10}{'>=3.0 m %':>10}{'median dE %':>12}{'p90 dE %':>10}"
             f"{'p90 regret pp':>14}  flown"]
    for key, row in comparison["overall"].items():
        flown = " ".join(f"{s} {n}" for s, n in row["flown"].items() if n)
        lines.append(f"{label[key]:22}{row['success_pct']:10.2f}{row['safe_pct']:10.2f}"
                     f"{_f(row['median_energy_increase_pct'], '12.4f')}"
                     f"{row['p90_energy_increase_pct']:10.4f}{row['p90_regret_pp']:14.4f}  "
                     f"{flown}")
    lines.append("by approach angle (success % / median dE %):")
    for entry in comparison["by_angle"]:
        lo, hi = entry["angle_deg"]
        cells = []
        for key in comparison["overall"]:
            r = entry[key]
            cells.append("—" if r is None else
                         f"{label[key]} {r['success_pct']:.1f} / "
                         f"{_f(r['median_energy_increase_pct'], '.4f')}")
        lines.append(f"  {lo:.0f}-{hi:.0f} deg (n={entry['n']}): " + "; ".join(cells))
    return lines


def baselines_text(comparison: dict[str, Any]) -> list[str]:
    """Console lines of the baseline comparison."""
    lines = ["baselines on the same test encounters (success >= 1.5 m, >= 3.0 m, feasible, "
             "energy increase, distance off the path at the horizon):",
             f"{'':{METHOD_WIDTH}}{'success %':>10}{'>=3.0 m %':>10}{'feas. %':>9}"
             f"{'median dE %':>12}{'p90 dE %':>10}{'off path m':>11}{'p90':>7}{'max':>7}"
             f"{'deadlocks':>10}"]
    for name, r in comparison["methods"].items():
        lines.append(f"{name:{METHOD_WIDTH}}{r['success_pct']:10.2f}{r['safe_pct']:10.2f}"
                     f"{r['feasible_pct']:9.2f}{r['median_energy_increase_pct']:12.4f}"
                     f"{r['p90_energy_increase_pct']:10.4f}{r['median_off_path_m']:11.3f}"
                     f"{r['p90_off_path_m']:7.3f}{r['max_off_path_m']:7.3f}"
                     f"{r['deadlocks']:10d}")
    names = list(comparison["methods"])
    lines.append("median / p90 energy increase % by approach angle: "
                 + "; ".join(names))
    for b in comparison["by_angle"]:
        cells = "  ".join(f"{_f(b[n]['median_energy_increase_pct'], '.4f')}/"
                          f"{_f(b[n]['p90_energy_increase_pct'], '.4f')}" for n in names)
        lines.append(f"  {b['angle_deg'][0]:3.0f}-{b['angle_deg'][1]:3.0f} deg "
                     f"(n {b[names[0]]['n']:3d}): {cells}")
    for c in comparison.get("symmetric_cases", []):
        lines.append(f"  {c['case']:20} {c['method']:{METHOD_WIDTH}} min sep "
                     f"{c['min_separation_m']:6.3f} m,"
                     f" dE {c['energy_increase_pct']:8.4f} %, off schedule "
                     f"{c['off_schedule_m']:6.2f} m, deadlock {c['deadlocked']}")
    return lines
