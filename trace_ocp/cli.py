"""Command line: ``python -m trace_ocp fly|solve|campaign|dataset|train|decide|evaluate …``.

Bad input of any kind ends with one line on stderr naming the problem and exit status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.files import write_text
from trace_ocp.maneuvers.waypoints import TIMINGS, Strategy, attribute_bounds
from trace_ocp.result import finite_or_none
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

EXIT_USAGE = 2
# Maneuver flags of `fly`: argparse destination → flag as the user typed it.
MANEUVER_FLAGS = {"t2_s": "--t2", "delta_v_mps": "--delta-v", "phi_deg": "--phi-deg",
                  "psi_deg": "--psi-deg"}
STRATEGY_CHOICES = {"sc": ["SC"], "dc": ["DC"], "ac": ["AC"], "bp": ["BP"],
                    "all": ["SC", "DC"], "rich": ["SC", "DC", "BP"]}
# The first solver of a choice is the one whose results label the encounter ("chosen").
SOLVER_CHOICES = {"ipopt": ["ipopt"], "pso": ["pso"], "boundary": ["boundary"],
                  "both": ["ipopt", "pso"], "all": ["ipopt", "boundary", "pso"]}


# A command-line word that is a number, not a flag: "-1e9", "-.5", "-inf", "-nan" (argparse's
# own test knows only "-1" and "-1.5", and reads "-1e9" as an unknown flag that leaves
# "--phi-deg" without its value). No option of ours looks like a number.
NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$",
                             re.IGNORECASE)


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage problem in one line (not usage + message) and reads
    negative numbers in any float notation as values (then refused by the bounds checks)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_NUMBER

    def error(self, message: str) -> None:  # type: ignore[override]
        raise ValueError(message)


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not np.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite: {text!r}")
    return value


def _add_io(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, dest="json_out", help="write the result as JSON")
    parser.add_argument("--plot", type=Path, dest="plot_out", help="write a PNG plot")


def _add_timing(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--timing", default="paper", choices=TIMINGS, type=str.lower,
                        help="where the maneuver's apex t3 sits: paper = at t_col (default), "
                             "closest = at the closest approach t_min when later "
                             "(docs/campaign.md)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m trace_ocp",
                     description="Reciprocal collision avoidance between quadrotors (TRACE).")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    fly = sub.add_parser("fly", help="fly an encounter, with or without a maneuver, in the "
                                     "reference simulator")
    fly.add_argument("--scenario", type=Path,
                     help="scenario JSON (default: the built-in head-on encounter)")
    fly.add_argument("--strategy", default="none", choices=["none", "sc", "dc", "ac"],
                     type=str.lower)
    fly.add_argument("--t2", type=_number, dest="t2_s",
                     help="maneuver start t2 in s (default: its lower bound)")
    fly.add_argument("--delta-v", type=_number, dest="delta_v_mps", help="SC speed change, m/s")
    fly.add_argument("--phi-deg", type=_number, help="DC heading change, degrees")
    fly.add_argument("--psi-deg", type=_number, help="AC climb angle, degrees")
    _add_timing(fly)
    _add_io(fly)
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
    _add_timing(solve)
    _add_io(solve)
    _add_campaign_parsers(sub)
    _add_train(sub)
    _add_decide_evaluate(sub)
    return parser


def _add_campaign_parsers(sub: argparse._SubParsersAction) -> None:
    from trace_ocp.campaign.runner import DEFAULT_SOLVER, SOLVER_CHOICES
    from trace_ocp.campaign.store import STRATEGIES, STRATEGY_CHOICES

    campaign = sub.add_parser("campaign", help="label the DoE: optimize SC and DC (and AC) for "
                                               "every encounter on Dask, store in SQLite "
                                               "(resumable)")
    campaign.add_argument("--n", type=int, default=DEFAULT_CONFIG.doe_n_train
                          + DEFAULT_CONFIG.doe_n_test, help="number of DoE encounters "
                          "(default: Table 3's 4271)")
    campaign.add_argument("--seed", type=int, default=0, help="DoE, PSO and split seed")
    campaign.add_argument("--db", type=Path, required=True, help="campaign SQLite database; "
                          "rerun the same command to resume")
    campaign.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. "
                          "tcp://host:8786 (default: a local cluster)")
    campaign.add_argument("--workers", type=int, help="local worker processes (default: the "
                          "core count); not with --scheduler")
    campaign.add_argument("--strategies", nargs="+", default=list(STRATEGIES),
                          type=str.upper, choices=list(STRATEGY_CHOICES),
                          help="strategies to label (default SC DC; BP the bump, "
                          "docs/maneuvers.md; with AC the planar DoE encounters fly lifted to a "
                          "level 3-D one, docs/altitude.md)")
    campaign.add_argument("--solver", default=DEFAULT_SOLVER, choices=SOLVER_CHOICES,
                          type=str.lower)
    _add_timing(campaign)
    campaign.add_argument("--allow-code-change", action="store_true",
                          help="resume a database written by another trace_ocp code version")
    campaign.add_argument("--no-progress", action="store_true", help="no progress bar")
    campaign.add_argument("--json", type=Path, dest="json_out", help="write the run summary "
                          "as JSON")
    dataset = sub.add_parser("dataset", help="export a campaign database: one row per "
                                             "encounter (.npz or .csv)")
    dataset.add_argument("--db", type=Path, required=True, help="campaign SQLite database")
    dataset.add_argument("--out", type=Path, required=True, help="FILE.npz or FILE.csv "
                         "(csv: provenance in FILE.csv.json)")
    dataset.add_argument("--allow-partial", action="store_true",
                         help="export an unfinished campaign's finished encounters")
    dataset.add_argument("--json", type=Path, dest="json_out", help="write the provenance "
                         "as JSON")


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


@contextlib.contextmanager
def _in_scenario(args: argparse.Namespace) -> Iterator[None]:
    """A refusal of the encounter itself (``uavs: …``) names the scenario file it came from."""
    try:
        yield
    except ValueError as exc:
        if args.scenario is not None and str(exc).startswith("uavs"):
            raise ValueError(f"--scenario {args.scenario}: {exc}") from None
        raise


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
        with _in_scenario(args):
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

        _write_plot(plot_flight, result, config, args.plot_out)
    return result


def run_solve(args: argparse.Namespace, config: TraceConfig = DEFAULT_CONFIG) -> dict:
    scenario = (load_scenario(args.scenario, config) if args.scenario is not None
                else BUILTIN[args.demo or "head-on"])
    with _in_scenario(args):
        result = solve_encounter(scenario, STRATEGY_CHOICES[args.strategy],
                                 SOLVER_CHOICES[args.solver], config, seed=args.seed,
                                 transcription=args.transcription, timing=args.timing)
    if args.plot_out is not None and result["maneuvers"]:
        from trace_ocp.plotting import plot_mixed, plot_solve

        _write_plot(plot_mixed if result.get("mixed") else plot_solve, result, config,
                    args.plot_out)
    return result


def run_campaign(args: argparse.Namespace, config: TraceConfig = DEFAULT_CONFIG) -> dict:
    """Run or resume the labelling campaign; an encounter that failed ends in an error."""
    from trace_ocp.campaign import run_campaign as campaign

    if args.scheduler is not None and args.workers is not None:
        raise ValueError("--workers: applies to the local cluster only, not with --scheduler")
    result = campaign(args.n, args.seed, args.db, solver=args.solver, scheduler=args.scheduler,
                      workers=args.workers, config=config,
                      allow_code_change=args.allow_code_change, progress=not args.no_progress,
                      strategies=args.strategies, timing=args.timing)
    if result["failed_pending"]:
        raise ValueError(f"campaign: {result['failed_pending']} encounters failed (see the "
                         f"failures table of {args.db}); rerun to retry them")
    return result


def campaign_summary(result: dict) -> str:
    rate = result["encounters_per_min"]
    return (f"campaign {result['db']}: {result['done']}/{result['n']} encounters done "
            f"({result['solved']} solved now, {result['already_done']} before), "
            f"{result['wall_s']:.1f} s" + ("" if rate is None else f", {rate:.1f} enc/min"))


def run_dataset(args: argparse.Namespace, config: TraceConfig = DEFAULT_CONFIG) -> dict:
    from trace_ocp.campaign.store import export_dataset

    provenance = export_dataset(args.db, args.out, allow_partial=args.allow_partial)
    return provenance | {"out": str(args.out)}


def dataset_summary(result: dict) -> str:
    camp = result["campaign"]
    state = "complete" if result["complete"] else "PARTIAL"
    return (f"dataset {result['out']}: {result['n_rows']}/{result['n_total']} encounters "
            f"({state}), n={camp['n']} seed={camp['seed']} solver={camp['solver']}, "
            f"data sha256 {result['data_sha256'][:12]}")


def _add_train(sub: argparse._SubParsersAction) -> None:
    train = sub.add_parser("train", help="cross-validate the candidate models on a data set, "
                                         "select one per output and save them")
    train.add_argument("--data", type=Path, required=True, help="data set FILE.npz or FILE.csv")
    train.add_argument("--out", type=Path, required=True, help="model directory to write")
    train.add_argument("--seed", type=int, default=0, help="seed of every random draw")
    train.add_argument("--folds", type=int, default=5, help="K of the K-fold CV")
    train.add_argument("--margin-quantile", type=_number, default=None,
                       help="safety margin saved with the models: CV-residual quantile in "
                            "[0, 1] (default: trace_ocp.learn.train.DEFAULT_MARGIN_QUANTILE)")
    train.add_argument("--quick", action="store_true",
                       help="two or three candidates per output (a fast check, not for "
                            "release)")
    train.add_argument("--json", type=Path, dest="json_out", help="write the manifest as JSON")


def _cmd_train(args: argparse.Namespace, config: TraceConfig = DEFAULT_CONFIG) -> dict:
    from trace_ocp.learn.train import DEFAULT_MARGIN_QUANTILE, run_train

    if args.seed < 0:
        raise ValueError(f"--seed: must be >= 0, got {args.seed}")
    if args.folds < 2:
        raise ValueError(f"--folds: must be >= 2, got {args.folds}")
    q = DEFAULT_MARGIN_QUANTILE if args.margin_quantile is None else args.margin_quantile
    if not 0.0 <= q <= 1.0:
        raise ValueError(f"--margin-quantile: must be in [0, 1], got {q}")
    return run_train(args.data, args.out, seed=args.seed, folds=args.folds, quick=args.quick,
                     margin_quantile=q, log=None)


def _train_summary(result: dict) -> str:
    from trace_ocp.learn.train import format_cv_table, format_summary

    return (f"{format_cv_table(result['manifest'])}\n{format_summary(result['manifest'])}\n"
            f"models {result['out']} ({result['wall_s']:.0f} s)")


def _add_decide_evaluate(sub: argparse._SubParsersAction) -> None:
    decide = sub.add_parser("decide", help="the online decision (Fig. 3): each UAV decides from "
                                           "its own view with the learned models; both "
                                           "decisions are flown in the reference simulator")
    decide.add_argument("--scenario", type=Path, help="scenario JSON with 2 UAVs (default: the "
                        "built-in head-on encounter)")
    _add_model_options(decide)
    decide.add_argument("--backend", default="python", choices=["python", "c"], type=str.lower,
                        help="python: decide.py with the models; c: the generated C library "
                        "(its compiled-in committed models, paper policy; docs/onboard.md)")
    _add_io(decide)
    evaluate = sub.add_parser("evaluate", help="the learned decision on the test split: "
                                               "Tables 5-7, closed loop, reciprocity, margin "
                                               "and noise studies")
    evaluate.add_argument("--data", type=Path, help="data set FILE.npz or FILE.csv (default: "
                          "the committed data set the models were trained on)")
    _add_model_options(evaluate, policy=False)
    evaluate.add_argument("--seed", type=int, default=0, help="first seed of the noise draws "
                          "(three seeds from it)")
    evaluate.add_argument("--plots", type=Path, help="directory for the PNG figures")
    evaluate.add_argument("--against", type=Path, help="models to compare with in closed loop "
                          "on the same test encounters (default for models with AC or BP: the "
                          "committed SC/DC models, trace_ocp/learn/models)")
    evaluate.add_argument("--baselines", nargs="+", default=[], choices=["orca"],
                          help="also fly these methods on the same test encounters, side by "
                          "side with TRACE (orca: needs the extra '.[orca]'; docs/orca.md)")
    evaluate.add_argument("--no-progress", action="store_true", help="no progress bar")
    evaluate.add_argument("--json", type=Path, dest="json_out", help="write every figure as JSON")


def _add_model_options(parser: argparse.ArgumentParser, policy: bool = True) -> None:
    parser.add_argument("--models", type=Path, help="model directory (default: the committed "
                        "models, trace_ocp/learn/models)")
    parser.add_argument("--margin-quantile", type=_number, help="safety margin as a CV-residual "
                        "quantile in [0, 1], overriding the saved one")
    if policy:
        parser.add_argument("--policy", default="paper", choices=["paper", "robust"],
                            type=str.lower, help="paper: the paper's pipeline; robust: maneuver "
                            "whenever the paths come within d_safe, always DC (docs/learning.md)")


def _load_models(args: argparse.Namespace, data_sha256: str | None = None):
    from trace_ocp.learn import DecisionModels

    q = args.margin_quantile
    if q is not None and not 0.0 <= q <= 1.0:
        raise ValueError(f"--margin-quantile: must be in [0, 1], got {q}")
    try:
        models = DecisionModels.load(args.models, data_sha256=data_sha256)
    except ValueError as exc:
        raise ValueError(f"--models: {exc}") from None
    return models if q is None else models.with_margin(q)


def run_decide(args: argparse.Namespace, config: TraceConfig = DEFAULT_CONFIG) -> dict:
    """Both UAVs decide from their own (exact) views; both decisions flown together."""
    from trace_ocp.decide.decide import PAPER_POLICY, ROBUST_POLICY, decide_batch, fly_decisions
    from trace_ocp.decide.evaluate import reciprocity
    from trace_ocp.labels import Outcome
    from trace_ocp.sim.flight import energy_increase_pct, inner_times_s

    scenario = (load_scenario(args.scenario, config) if args.scenario is not None
                else BUILTIN["head-on"])
    if scenario.n_uavs != 2:
        raise ValueError(f"uavs: the reciprocal decision takes 2 UAVs, got {scenario.n_uavs}")
    models = _load_models(args)
    policy = {"paper": PAPER_POLICY, "robust": ROBUST_POLICY}[args.policy]
    p, v = scenario.positions_m, scenario.velocities_mps
    if getattr(args, "backend", "python") == "c":
        views = _decide_c(args, p, v, policy, config)
    else:
        views = [decide_batch(p[i][None], v[i][None], p[1 - i][None], v[1 - i][None], models,
                              config, policy) for i in (0, 1)]
    decisions = [d[0] for d in views]
    flight, base = fly_decisions(views[0], views[1], config, record=True)
    energy = float(flight.energy_J[0].sum())
    base_energy = float(base.energy_J[0].sum())
    separation = float(flight.min_separation_m[0])
    speed = float(flight.max_speed_mps[0].max())
    finite = bool(np.isfinite(energy) and np.isfinite(speed))
    result: dict = {
        "scenario": scenario.to_dict(), "policy": policy.to_dict(),
        "models": {"dir": str(args.models) if args.models else "committed",
                   "margin": models.manifest.get("margin")},
        "detection": decisions[0].detection.to_dict(),
        "roles": [d.role for d in decisions],
        "reciprocal": bool(reciprocity(views[0], views[1])["all"][0]),
        "uavs": [d.to_dict() for d in decisions],
        "baseline": {"energy_J": base_energy,
                     "min_separation_m": float(base.min_separation_m[0])},
        "energy_J": energy if finite else None,
        "energy_increase_pct": (float(energy_increase_pct(energy, base_energy)) if finite
                                else None),
        "min_separation_m": separation, "max_speed_mps": speed if finite else None,
        "feasible": bool(finite and Outcome(energy, separation, speed).feasible(config)),
        "collision_free": bool(separation >= config.d_col_m and finite),
        "lost_control": bool(flight.lost_control[0].any()),
    }
    names = [d.strategy_name for d in decisions]
    if names[0] is not None and names[0] == names[1]:
        result |= {"strategy": names[0], "t2_s": decisions[0].t2_s}
    t = inner_times_s(config)
    result["trajectory"] = {"t": flight.t_s.tolist(),
                            "positions": [flight.positions[0, j].tolist() for j in (0, 1)],
                            "planned_positions": [d.reference(t)[0][0].tolist() for d in views]}
    if args.plot_out is not None:
        from trace_ocp.plotting import plot_flight

        _write_plot(plot_flight, result, config, args.plot_out)
    return result


def _decide_c(args: argparse.Namespace, p: np.ndarray, v: np.ndarray, policy: object,
              config: TraceConfig) -> list:
    """``decide --backend c``: both views through the generated C library (docs/onboard.md),
    which holds the committed models, their saved margin and the paper's policy."""
    from trace_ocp.decide.decide import PAPER_POLICY
    from trace_ocp.decide.onboard import decide_batch_c

    if args.models is not None or args.margin_quantile is not None or policy != PAPER_POLICY \
            or config != DEFAULT_CONFIG:
        raise ValueError("--backend: c runs the models, margin and policy compiled into "
                         "generated/ (the committed ones, --policy paper); regenerate it with "
                         "`python -m codegen --models DIR` for others")
    return [decide_batch_c(p[i][None], v[i][None], p[1 - i][None], v[1 - i][None])
            for i in (0, 1)]


def decide_summary(result: dict) -> str:
    lines = [_detection_line(result)]
    for k, uav in enumerate(result["uavs"]):
        head = f"UAV {k + 1}: role {uav['role']}" + (" (tie broken)" if uav["tie_broken"] else "")
        if uav["strategy"] is None:
            lines.append(f"{head}, no maneuver ({uav['note']})")
            continue
        if uav["strategy"] == BUMP:
            lines.append(f"{head}, BP t_peak={uav['t_peak_s']:.3f} s t_end={uav['t_end_s']:.3f}"
                         f" s lateral={uav['lateral_m']:.3f} m, own share {uav['share']:.3f}")
            lines.append("  own offset at the peak (m): ("
                         + ", ".join(f"{x:.3f}" for x in uav["offset_m"]) + ")")
            continue
        attr = (f"delta_v={uav['delta_v_mps']:.4f} m/s" if uav["strategy"] == "SC"
                else f"psi={uav['psi_deg']:.4f} deg" if uav["strategy"] == "AC"
                else f"phi={uav['phi_deg']:.4f} deg")
        lines.append(f"{head}, {uav['strategy']} t2={uav['t2_s']:.3f} s {attr} "
                     f"(t3={uav['t3_s']:.3f} s)")
        lines.append("  waypoints P1..P5 (m): " + " ".join(
            "(" + ", ".join(f"{x:.3f}" for x in wp) + ")" for wp in uav["waypoints_m"]))
    lines.append(f"reciprocal (same strategy and attributes, complementary roles, bit for bit): "
                 f"{result['reciprocal']}")
    increase = _fmt(result["energy_increase_pct"], "+.3f")
    lines.append(f"executed: min separation {result['min_separation_m']:.3f} m, energy "
                 f"{_fmt(result['energy_J'], '.2f')} J ({increase} % vs the straight paths, "
                 f"{result['baseline']['energy_J']:.2f} J), collision "
                 f"free (>= d_col): {result['collision_free']}, feasible (>= d_safe, <= V_max): "
                 f"{result['feasible']}")
    return "\n".join(lines)


def run_evaluate(args: argparse.Namespace, config: TraceConfig = DEFAULT_CONFIG) -> dict:
    from trace_ocp.dataset import load_dataset
    from trace_ocp.decide.evaluate import run_evaluation

    if args.seed < 0:
        raise ValueError(f"--seed: must be >= 0, got {args.seed}")
    models = _load_models(args)
    data = args.data
    if data is None:
        name = models.manifest.get("data", {}).get("file")
        data = Path(__file__).resolve().parent.parent / "data" / str(name)
        if name is None or not data.exists():
            raise ValueError("--data: the models do not name a data set in data/; give --data")
    try:
        columns, provenance = load_dataset(data)
    except ValueError as exc:
        raise ValueError(f"--data: {exc}") from None
    # The test split must be unseen by the models: refuse another data set.
    if provenance.get("data_sha256") != models.manifest.get("data_sha256"):
        raise ValueError(f"--data: {data} is not the data set the models were trained on "
                         f"(data_sha256 {str(provenance.get('data_sha256'))[:12]} vs "
                         f"{str(models.manifest.get('data_sha256'))[:12]})")
    against = _against_models(args, models, columns)
    result = run_evaluation(models, columns, provenance | {"file": str(data)}, config,
                            plots=args.plots, seeds=tuple(args.seed + k for k in range(3)),
                            progress=not args.no_progress, baselines=tuple(args.baselines),
                            against=against)
    return result


def _against_models(args: argparse.Namespace, models, columns: dict):
    """The models of ``--against`` (default: the committed ones when ``models`` choose among
    more than SC/DC: with AC or the bump), checked to have the same test encounters in their
    own data set, so the comparison flies encounters that neither model set trained on; None
    without."""
    from trace_ocp.dataset import DEFAULT_STRATEGIES, load_dataset
    from trace_ocp.decide.evaluate import encounters, same_encounters
    from trace_ocp.learn import DecisionModels

    path = getattr(args, "against", None)
    if path is None and set(models.strategies) <= set(DEFAULT_STRATEGIES):
        return None
    try:
        against = DecisionModels.load(path)
    except ValueError as exc:
        raise ValueError(f"--against: {exc}") from None
    name = against.manifest.get("data", {}).get("file")
    data = Path(__file__).resolve().parent.parent / "data" / str(name)
    if name is None or not data.exists():
        raise ValueError(f"--against: its models name no data set in data/ ({name!r})")
    try:
        other, provenance = load_dataset(data)
    except ValueError as exc:
        raise ValueError(f"--against: {exc}") from None
    if provenance.get("data_sha256") != against.manifest.get("data_sha256"):
        raise ValueError(f"--against: {data} is not the data set those models were trained on")
    if not same_encounters(encounters(columns, "test"), encounters(other, "test")):
        raise ValueError(f"--against: the test split of {data} holds other encounters (the "
                         "comparison needs encounters neither model set trained on)")
    return against


def evaluate_summary(result: dict) -> str:
    from trace_ocp.decide.evaluate import evaluation_text

    return evaluation_text(result)


def _write_plot(fn, result: dict, config: TraceConfig, path: Path) -> None:
    """The plot as PNG at exactly ``path``, whole or not at all (trace_ocp.files)."""
    fn(result, config, path)


def _fmt(x: float | None, spec: str) -> str:
    return "—" if x is None else format(x, spec)


def _detection_line(result: dict) -> str:
    det = result["detection"]
    t_col = "none" if det["t_col_s"] is None else f"{det['t_col_s']:.3f} s"
    line = (f"detection: collision={det['collision']} t_col={t_col} "
            f"d_min={det['d_min_m']:.3f} m")
    if result.get("timing", "paper") != "paper" and result.get("apex_s") is not None:
        line += f"; apex t3={result['apex_s']:.3f} s ({result['timing']} timing)"
    return line


def fly_summary(result: dict) -> str:
    lines = [_detection_line(result)]
    if "strategy" in result:
        name, _ = ATTRIBUTE_OUTPUT[Strategy.parse(result["strategy"])]
        lines.append(f"maneuver: {result['strategy']} t2={result['t2_s']:.3f} s "
                     f"{name}={result[name]:.4g}")
    lines.append(f"{'':14}{'energy_J':>12}{'min_sep_m':>12}{'max_speed':>12}")
    lines.append(f"{'flown':14}{_fmt(result['energy_J'], '12.2f')}"
                 f"{result['min_separation_m']:12.3f}{_fmt(result['max_speed_mps'], '12.3f')}")
    lines.append(f"{'no maneuver':14}{result['baseline']['energy_J']:12.2f}"
                 f"{result['baseline']['min_separation_m']:12.3f}")
    lines.append(f"energy increase {_fmt(result['energy_increase_pct'], '+.3f')} %, "
                 f"feasible (sep >= d_safe, speed <= V_max): {result['feasible']}")
    lines.append(_tracking_line(result))
    return "\n".join(lines)


def _tracking_line(entry: dict, config: TraceConfig = DEFAULT_CONFIG) -> str:
    """Whether the vehicles followed their references (flight_summary's tracking fields)."""
    error = entry["tracking_error_m"]
    if entry["followed_reference"]:
        return (f"tracking: within {error:.3f} m of the reference (followed it, <= "
                f"{config.tracking_tol_m:g} m)")
    strayed = "lost control" if error is None else f"strayed {error:.3f} m from the reference"
    return (f"tracking: the vehicle {strayed} (> {config.tracking_tol_m:g} m): it did NOT "
            "follow its reference; the numbers above are that flight's")


def solve_summary(result: dict) -> str:
    if result.get("mixed"):
        from trace_ocp.solve.mixed import mixed_summary

        return mixed_summary(result)
    lines = [_detection_line(result)]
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
                     f"{_fmt(m['energy_J'], '11.2f')}{_fmt(m['energy_increase_pct'], '8.3f')}"
                     f"{m['min_separation_m']:8.3f}{_fmt(m['max_speed_mps'], '7.2f')}"
                     f"{m['feasible']!s:>9}{m['wall_s']:8.3f}  {m['status']}")
    for m in result["maneuvers"]:
        if not m["followed_reference"]:
            lines.append(f"{m['strategy']} {m['solver']}: {_tracking_line(m)}")
    lines.append(f"chosen: {result['chosen']}")
    return "\n".join(lines)


# Exit status after Ctrl-C and after SIGTERM (128 + the signal, the shell's convention).
EXIT_INTERRUPTED = 128 + signal.SIGINT
EXIT_TERMINATED = 128 + signal.SIGTERM


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that it unwinds like Ctrl-C: a campaign keeps
    every stored encounter, shuts its local cluster down, and resumes on the next run."""


def _on_sigterm(signum: int, frame: object) -> None:
    # One termination is enough: a second SIGTERM must not break the shutdown half-way.
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise Terminated


def json_safe(value: object) -> object:
    """``value`` with every non-finite float replaced by None: JSON has no inf or NaN, and a
    bare ``Infinity`` in the output is not valid JSON (``json.dumps`` would write one)."""
    if isinstance(value, float):
        return finite_or_none(value)
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def main(argv: Sequence[str] | None = None) -> int:
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if in_main_thread else None
    try:
        return _main(argv)
    finally:
        if in_main_thread:
            signal.signal(signal.SIGTERM, previous)


def _main(argv: Sequence[str] | None) -> int:
    try:
        args = build_parser().parse_args(argv)
        run, summary = {"fly": (run_fly, fly_summary),
                        "solve": (run_solve, solve_summary),
                        "campaign": (run_campaign, campaign_summary),
                        "dataset": (run_dataset, dataset_summary),
                        "train": (_cmd_train, _train_summary),
                        "decide": (run_decide, decide_summary),
                        "evaluate": (run_evaluate, evaluate_summary)}[args.command]
        result = run(args)
        if args.json_out is not None:
            write_text(args.json_out, json.dumps(json_safe(result), allow_nan=False),
                       flag="--json")
        print(summary(result), flush=True)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt as exc:
        # One line, no traceback; a campaign keeps every encounter it stored and resumes.
        what = "terminated" if isinstance(exc, Terminated) else "interrupted"
        print(f"{what} (a campaign resumes when the same command is run again)",
              file=sys.stderr)
        return EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED
    except BrokenPipeError:
        # The reader of stdout went away (`fly | head -3`): end quietly. Python would print
        # a second error when it flushes stdout at exit, so stdout goes to /dev/null first.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
