"""``fly`` and ``solve``: one encounter flown with a given maneuver, or its maneuvers
optimized and one chosen (Fig. 3; more than 2 UAVs: the mixed maneuver, §5.2.2)."""

from __future__ import annotations

import argparse
from pathlib import Path

from trace_ocp.cli.common import (
    add_io,
    add_timing,
    detection_line,
    fmt,
    in_scenario,
    number,
    tracking_line,
    write_plot,
)
from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.maneuvers.waypoints import Strategy, attribute_bounds
from trace_ocp.scenario import BUILTIN, Scenario, load_scenario
from trace_ocp.solve.pair import (
    ATTRIBUTE_OUTPUT,
    BUMP,
    TRANSCRIPTIONS,
    baseline,
    baseline_reference,
    check_maneuver,
    flight_summary,
    fly_attributes,
    prepare,
    solve_encounter,
    trajectory_record,
)

# Maneuver flags of `fly`: argparse destination → flag as the user typed it.
MANEUVER_FLAGS = {"t2_s": "--t2", "delta_v_mps": "--delta-v", "phi_deg": "--phi-deg",
                  "psi_deg": "--psi-deg"}
STRATEGY_CHOICES = {"sc": ["SC"], "dc": ["DC"], "ac": ["AC"], "bp": ["BP"],
                    "all": ["SC", "DC"], "rich": ["SC", "DC", "BP"]}
# The first solver of a choice is the one whose results label the encounter ("chosen").
SOLVER_CHOICES = {"ipopt": ["ipopt"], "pso": ["pso"], "boundary": ["boundary"],
                  "both": ["ipopt", "pso"], "all": ["ipopt", "boundary", "pso"]}


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """The ``fly`` and ``solve`` subcommands."""
    fly = sub.add_parser("fly", help="fly an encounter, with or without a maneuver, in the "
                                     "reference simulator")
    fly.add_argument("--scenario", type=Path,
                     help="scenario JSON (default: the built-in head-on encounter)")
    fly.add_argument("--strategy", default="none", choices=["none", "sc", "dc", "ac"],
                     type=str.lower)
    fly.add_argument("--t2", type=number, dest="t2_s",
                     help="maneuver start t2 in s (default: its lower bound)")
    fly.add_argument("--delta-v", type=number, dest="delta_v_mps", help="SC speed change, m/s")
    fly.add_argument("--phi-deg", type=number, help="DC heading change, degrees")
    fly.add_argument("--psi-deg", type=number, help="AC climb angle, degrees")
    add_timing(fly)
    add_io(fly)
    solve = sub.add_parser("solve", help="optimize the reciprocal maneuvers of an encounter and "
                                         "pick one (more than 2 UAVs: the mixed maneuver, "
                                         "ipopt = exact enumeration, pso = MDPSO)")
    source = solve.add_mutually_exclusive_group()
    source.add_argument("--scenario", type=Path, help="scenario JSON")
    source.add_argument("--demo", choices=sorted(BUILTIN), help="a built-in encounter "
                        "(default: head-on)")
    solve.add_argument("--strategy", default="all", choices=sorted(STRATEGY_CHOICES),
                       type=str.lower, help="all = SC and DC; bp = the minimum-snap lateral "
                       "bump (docs/maneuvers.md); rich = SC, DC and BP")
    solve.add_argument("--solver", default="ipopt", choices=sorted(SOLVER_CHOICES),
                       type=str.lower, help="boundary = the structure-exploiting method; both "
                       "= ipopt and pso; all = ipopt, boundary and pso (the first one labels)")
    solve.add_argument("--transcription", default="collocation",
                       choices=TRANSCRIPTIONS, type=str.lower,
                       help="IPOPT's NLP: direct collocation (default) or single shooting")
    solve.add_argument("--seed", type=int, default=0, help="PSO seed")
    add_timing(solve)
    add_io(solve)


def _fly_attribute(args: argparse.Namespace, strategy: Strategy) -> float:
    """The strategy's attribute in SI units; the other strategies' flags are refused."""
    for other, (dest, _) in ATTRIBUTE_OUTPUT.items():
        if other is not strategy and getattr(args, dest) is not None:
            raise ValueError(f"{MANEUVER_FLAGS[dest]}: does not apply to "
                             f"--strategy {strategy.value.lower()}")
    dest, scale = ATTRIBUTE_OUTPUT[strategy]
    value = getattr(args, dest)
    if value is None:
        raise ValueError(f"{MANEUVER_FLAGS[dest]}: required with "
                         f"--strategy {strategy.value.lower()}")
    return value / scale


def run_fly(args: argparse.Namespace, config: TraceConfig = DEFAULT_CONFIG) -> dict:
    """Fly the scenario with the requested maneuver; returns the JSON-ready result."""
    scenario: Scenario = (load_scenario(args.scenario, config) if args.scenario is not None
                          else BUILTIN["head-on"])
    enc = prepare(scenario, config, timing=args.timing)
    base = baseline(enc, config)
    base_energy = float(base.energy_J[0].sum())
    result: dict = {"scenario": scenario.to_dict(), "detection": enc.detection.to_dict(),
                    "timing": enc.timing, "apex_s": enc.t3_s, "roles": enc.roles,
                    "baseline": {"energy_J": base_energy,
                                 "min_separation_m": float(base.min_separation_m[0])}}
    if args.strategy == "none":
        for dest, flag in MANEUVER_FLAGS.items():
            if getattr(args, dest) is not None:
                raise ValueError(f"{flag}: needs a --strategy other than none")
        flight, planned = base, None
    else:
        strategy = Strategy.parse(args.strategy)
        value = _fly_attribute(args, strategy)
        if not enc.detection.collision:
            raise ValueError("--strategy: no collision is predicted within the horizon, so "
                             "there is nothing to avoid; use --strategy none")
        with in_scenario(args):
            t2_lim = check_maneuver(enc, strategy, config)
        t2_s = args.t2_s if args.t2_s is not None else t2_lim[0]
        if not t2_lim[0] <= t2_s <= t2_lim[1]:
            raise ValueError(f"--t2: must lie in [{t2_lim[0]:.6g}, {t2_lim[1]:.6g}] s for this "
                             f"encounter, got {t2_s:g}")
        # Refused in the unit the user wrote (degrees for --phi-deg), before the maneuver
        # layer would refuse it in SI.
        dest, scale = ATTRIBUTE_OUTPUT[strategy]
        lo, hi = attribute_bounds(strategy, enc.velocities_mps, config)
        if not lo - 1e-12 <= value <= hi + 1e-12:  # the maneuver layer's rounding slack
            unit = "m/s" if strategy is Strategy.SC else "deg"
            raise ValueError(f"{MANEUVER_FLAGS[dest]}: must lie in [{lo * scale:.6g}, "
                             f"{hi * scale:.6g}] {unit} for this encounter, got "
                             f"{value * scale:g}")
        flight, planned = fly_attributes(enc, strategy, t2_s, value, config)
        name, scale = ATTRIBUTE_OUTPUT[strategy]
        result.update({"strategy": strategy.value, "t2_s": float(t2_s), name: value * scale})
    reference = planned if planned is not None else baseline_reference(enc, config)
    result |= flight_summary(enc, flight, 0, base_energy, config, reference_m=reference)
    result["trajectory"] = trajectory_record(enc, flight, 0, planned)
    if args.plot_out is not None:
        from trace_ocp.plotting import plot_flight

        write_plot(plot_flight, result, config, args.plot_out)
    return result


def run_solve(args: argparse.Namespace, config: TraceConfig = DEFAULT_CONFIG) -> dict:
    scenario = (load_scenario(args.scenario, config) if args.scenario is not None
                else BUILTIN[args.demo or "head-on"])
    with in_scenario(args):
        result = solve_encounter(scenario, STRATEGY_CHOICES[args.strategy],
                                 SOLVER_CHOICES[args.solver], config, seed=args.seed,
                                 transcription=args.transcription, timing=args.timing)
    if args.plot_out is not None and result["maneuvers"]:
        from trace_ocp.plotting import plot_mixed, plot_solve

        write_plot(plot_mixed if result.get("mixed") else plot_solve, result, config,
                    args.plot_out)
    return result


def fly_summary(result: dict) -> str:
    lines = [detection_line(result)]
    if "strategy" in result:
        name, _ = ATTRIBUTE_OUTPUT[Strategy.parse(result["strategy"])]
        lines.append(f"maneuver: {result['strategy']} t2={result['t2_s']:.3f} s "
                     f"{name}={result[name]:.4g}")
    lines.append(f"{'':14}{'energy_J':>12}{'min_sep_m':>12}{'max_speed':>12}")
    lines.append(f"{'flown':14}{fmt(result['energy_J'], '12.2f')}"
                 f"{result['min_separation_m']:12.3f}{fmt(result['max_speed_mps'], '12.3f')}")
    lines.append(f"{'no maneuver':14}{result['baseline']['energy_J']:12.2f}"
                 f"{result['baseline']['min_separation_m']:12.3f}")
    lines.append(f"energy increase {fmt(result['energy_increase_pct'], '+.3f')} %, "
                 f"feasible (sep >= d_safe, speed <= V_max): {result['feasible']}")
    lines.append(tracking_line(result))
    return "\n".join(lines)


def solve_summary(result: dict) -> str:
    if result.get("mixed"):
        from trace_ocp.solve.mixed import mixed_summary

        return mixed_summary(result)
    lines = [detection_line(result)]
    base = result["baseline"]
    lines.append(f"no maneuver: energy {base['energy_J']:.2f} J, min separation "
                 f"{base['min_separation_m']:.3f} m")
    if not result["detection"]["collision"]:
        lines.append("no collision predicted within the horizon: no maneuver needed")
        return "\n".join(lines)
    head = (f"{'strategy':9}{'solver':9}{'t2_s':>7}{'attribute':>17}{'energy_J':>11}"
            f"{'dE_%':>8}{'sep_m':>8}{'vmax':>7}{'feasible':>9}{'wall_s':>8}  status")
    lines.append(head)
    for m in result["maneuvers"]:
        if m["strategy"] == BUMP:
            attr = f"lateral={m['lateral_m']:.3f}"
        else:
            name, _ = ATTRIBUTE_OUTPUT[Strategy.parse(m["strategy"])]
            attr = f"{name.rsplit('_', 1)[0]}={m[name]:.3f}"
        lines.append(f"{m['strategy']:9}{m['solver']:9}{m['t2_s']:7.3f}{attr:>17}"
                     f"{fmt(m['energy_J'], '11.2f')}{fmt(m['energy_increase_pct'], '8.3f')}"
                     f"{m['min_separation_m']:8.3f}{fmt(m['max_speed_mps'], '7.2f')}"
                     f"{m['feasible']!s:>9}{m['wall_s']:8.3f}  {m['status']}")
    for m in result["maneuvers"]:
        if not m["followed_reference"]:
            lines.append(f"{m['strategy']} {m['solver']}: {tracking_line(m)}")
    lines.append(f"chosen: {result['chosen']}")
    return "\n".join(lines)
