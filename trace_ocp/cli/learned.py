"""``train``, ``decide`` and ``evaluate``: the learned decision (§3.5, Fig. 3, Tables 5–7),
its models trained on a data set, one encounter decided by both UAVs, the test split flown."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from trace_ocp.cli.common import add_io, detection_line, fmt, number, write_plot
from trace_ocp.config import DEFAULT_CONFIG, MAX_TRAIN_FOLDS, TraceConfig
from trace_ocp.decide.policy import DEFAULT_POLICY, DEFAULT_POLICY_NAME, POLICIES
from trace_ocp.scenario import BUILTIN, load_scenario
from trace_ocp.solve.pair import BUMP

# The committed data sets the committed models name (a checkout's data/, not in the wheel).
DATA_DIR = Path(__file__).resolve().parents[2] / "data"


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """The ``train``, ``half``, ``decide`` and ``evaluate`` subcommands."""
    _add_train(sub)
    _add_half(sub)
    _add_decide_evaluate(sub)


def _add_half(sub: argparse._SubParsersAction) -> None:
    half = sub.add_parser("half", help="round a model set's MLP weights to IEEE half precision "
                                       "(2 bytes each onboard), fly its acceptance panel and "
                                       "write it (docs/onboard.md)")
    half.add_argument("--models", type=Path, required=True, help="model directory to round")
    half.add_argument("--out", type=Path, required=True, help="model directory to write (may "
                      "be --models itself)")
    half.add_argument("--data", type=Path, default=None, help="data set of the test figures "
                      "and the panel (default: the manifest's data.file in data/)")
    half.add_argument("--json", type=Path, dest="json_out", help="write the record as JSON")


def run_half(args: argparse.Namespace, config: TraceConfig = DEFAULT_CONFIG) -> dict:
    """Round, fly the acceptance panel (trace_ocp.decide.acceptance), then write the set
    (trace_ocp.learn.convert.round_half): a set that fails the panel is refused in one line,
    nothing written."""
    from trace_ocp.decide.acceptance import acceptance_hook
    from trace_ocp.learn.convert import round_half

    record = round_half(args.models, args.out, data=args.data,
                        accept=acceptance_hook(args.out, config))
    return {"out": str(args.out), "half": record}


def half_summary(result: dict) -> str:
    record = result["half"]
    test = record["test"]
    moved = ", ".join(f"{k} {v:.3g}" for k, v in test["max_abs_regression_change"].items())
    return (f"half: {len(record['rounded'])} weight arrays rounded to IEEE half, largest "
            f"change {max(record['max_abs_weight_change'].values()):.3g}; on the "
            f"{test['rows']} test rows {test['strategy_choices_differ']} classifier choices "
            f"differ, regressions move by at most {moved}; acceptance panel passed; "
            f"models {result['out']}")


def _add_train(sub: argparse._SubParsersAction) -> None:
    train = sub.add_parser("train", help="cross-validate the candidate models on a data set, "
                                         "select one per output and save them")
    train.add_argument("--data", type=Path, required=True, help="data set FILE.npz or FILE.csv")
    train.add_argument("--out", type=Path, required=True, help="model directory to write")
    train.add_argument("--seed", type=int, default=0, help="seed of every random draw")
    train.add_argument("--folds", type=int, default=5, help="K of the K-fold CV")
    train.add_argument("--margin-quantile", type=number, default=None,
                       help="safety margin saved with the models: CV-residual quantile in "
                            "[0, 1] (default: trace_ocp.learn.train.DEFAULT_MARGIN_QUANTILE)")
    train.add_argument("--features", nargs="+", default=None, metavar="SET",
                       help="feature sets every candidate is tried on "
                       "(trace_ocp.learn.features.FEATURE_SETS; default: its "
                       "DEFAULT_FEATURE_SETS, paper relative; relative_tcol is relative and "
                       "the data set's first-sight t_col_s, docs/learning.md)")
    train.add_argument("--quick", action="store_true",
                       help="two or three candidates per output (a fast check, not for "
                            "release)")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.add_argument("--json", type=Path, dest="json_out", help="write the manifest as JSON")


def run_train(args: argparse.Namespace, config: TraceConfig = DEFAULT_CONFIG) -> dict:
    """Train, fly the acceptance panel (trace_ocp.decide.acceptance), then write the set:
    a set that fails the schema or the panel is refused in one line, nothing written."""
    from trace_ocp.decide.acceptance import acceptance_hook
    from trace_ocp.learn.features import DEFAULT_FEATURE_SETS
    from trace_ocp.learn.train import DEFAULT_MARGIN_QUANTILE
    from trace_ocp.learn.train import run_train as train_models

    if args.seed < 0:
        raise ValueError(f"--seed: must be >= 0, got {args.seed}")
    if not 2 <= args.folds <= MAX_TRAIN_FOLDS:
        raise ValueError(f"--folds: must lie in [2, {MAX_TRAIN_FOLDS}], got {args.folds}")
    q = DEFAULT_MARGIN_QUANTILE if args.margin_quantile is None else args.margin_quantile
    if not 0.0 <= q <= 1.0:
        raise ValueError(f"--margin-quantile: must be in [0, 1], got {q}")
    features = DEFAULT_FEATURE_SETS if args.features is None else tuple(args.features)
    return train_models(args.data, args.out, seed=args.seed, folds=args.folds,
                        quick=args.quick, margin_quantile=q, feature_sets=features, log=None,
                        progress=not args.no_progress,
                        accept=acceptance_hook(args.out, config))


def train_summary(result: dict) -> str:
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
                        "(generated/ for the default models and policy, else built for the "
                        "given ones and cached; docs/onboard.md)")
    add_io(decide)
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
                          "committed SC/DC set of the same test split, trace_ocp/learn/models "
                          "or models-tcol)")
    evaluate.add_argument("--baselines", nargs="+", default=[], choices=["orca"],
                          help="also fly these methods on the same test encounters, side by "
                          "side with TRACE (orca: needs the extra '.[orca]'; docs/orca.md)")
    evaluate.add_argument("--no-progress", action="store_true", help="no progress bar")
    evaluate.add_argument("--json", type=Path, dest="json_out", help="write every figure as JSON")
    evaluate.add_argument("--scenarios", type=Path, help="your own encounters: a JSON list of "
                          "scenarios (or one) in the format of solve --scenario, flown with the "
                          "decision in flight (docs/inflight.md)")
    evaluate.add_argument("--noise", nargs=2, type=number, metavar=("SIGMA_P", "SIGMA_V"),
                          help="with --scenarios: Gaussian sensing noise per axis, m and m/s, "
                          "drawn per sample at 10 Hz (default 0 0: exact views)")
    evaluate.add_argument("--backend", choices=["python", "c"], type=str.lower,
                          help="who runs the loop in flight (--scenarios, and the test split's "
                          "in-flight rows), python (the default) or c: the generated C library "
                          "of the models and policy (docs/onboard.md \"In flight\")")
    evaluate.add_argument("--seeds", type=int, help="with --scenarios: noise seeds per scenario "
                          "(default 1; from --seed on)")


def _add_model_options(parser: argparse.ArgumentParser, policy: bool = True) -> None:
    parser.add_argument("--models", type=Path, help="model directory (default: the committed "
                        "default set, trace_ocp/learn/models-bp-tcol; README \"The default "
                        "decision\")")
    parser.add_argument("--margin-quantile", type=number, help="safety margin as a CV-residual "
                        "quantile in [0, 1], overriding the saved one")
    if policy:
        parser.add_argument("--policy", default=DEFAULT_POLICY_NAME, choices=sorted(POLICIES),
                            type=str.lower, help="paper: the paper's pipeline; robust (the "
                            "default): maneuver whenever the paths come within d_safe, DC "
                            "where the models choose SC (docs/learning.md)")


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
    from trace_ocp.decide.decide import decide_batch, fly_decisions
    from trace_ocp.decide.evaluate import reciprocity
    from trace_ocp.labels import Outcome
    from trace_ocp.sim.flight import energy_increase_pct, inner_times_s

    scenario = (load_scenario(args.scenario, config) if args.scenario is not None
                else BUILTIN["head-on"])
    if scenario.n_uavs != 2:
        raise ValueError(f"uavs: the reciprocal decision takes 2 UAVs, got {scenario.n_uavs}")
    models = _load_models(args)
    policy = POLICIES[args.policy]
    p, v = scenario.positions_m, scenario.velocities_mps
    if getattr(args, "backend", "python") == "c":
        views = _decide_c(args, models, p, v, policy, config)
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

        write_plot(plot_flight, result, config, args.plot_out)
    return result


def _decide_c(args: argparse.Namespace, models, p: np.ndarray, v: np.ndarray, policy: object,
              config: TraceConfig) -> list:
    """``decide --backend c``: both views through a generated C library (docs/onboard.md):
    ``generated/`` for the default set, margin and policy; for any other set, margin or
    policy the library that codegen generates and builds for it (cached by its sources)."""
    from trace_ocp.decide.onboard import decide_batch_c
    from trace_ocp.learn.persist import DEFAULT_MODEL_DIR

    if config != DEFAULT_CONFIG:
        raise ValueError("--backend: c holds the default TraceConfig only")
    default = args.models is None or Path(args.models).resolve() == DEFAULT_MODEL_DIR.resolve()
    library = None
    if not default or args.margin_quantile is not None or policy != DEFAULT_POLICY:
        from codegen.library import library_for

        try:
            library = library_for(models, policy, str(args.models or DEFAULT_MODEL_DIR))
        except ValueError as exc:
            raise ValueError(f"--backend: c cannot take these models: {exc}") from None
    return [decide_batch_c(p[i][None], v[i][None], p[1 - i][None], v[1 - i][None],
                           library=library) for i in (0, 1)]


def decide_summary(result: dict) -> str:
    lines = [detection_line(result)]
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
    increase = fmt(result["energy_increase_pct"], "+.3f")
    lines.append(f"executed: min separation {result['min_separation_m']:.3f} m, energy "
                 f"{fmt(result['energy_J'], '.2f')} J ({increase} % vs the straight paths, "
                 f"{result['baseline']['energy_J']:.2f} J), collision "
                 f"free (>= d_col): {result['collision_free']}, feasible (>= d_safe, <= V_max): "
                 f"{result['feasible']}")
    return "\n".join(lines)


def run_evaluate(args: argparse.Namespace, config: TraceConfig = DEFAULT_CONFIG) -> dict:
    from trace_ocp.dataset import load_dataset
    from trace_ocp.decide.evaluate import run_evaluation

    if getattr(args, "scenarios", None) is not None:
        from trace_ocp.cli.inflight import run_inflight

        return run_inflight(args, config)
    for flag in ("noise", "seeds"):
        if getattr(args, flag, None) is not None:
            raise ValueError(f"--{flag}: only with --scenarios")

    if args.seed < 0:
        raise ValueError(f"--seed: must be >= 0, got {args.seed}")
    models = _load_models(args)
    if getattr(args, "backend", None) == "c":
        from trace_ocp.decide.loop.c_machine import check_serves

        # Before the one-shot sections run: the C flies the in-flight rows only.
        try:
            check_serves(models, config)
        except ValueError as exc:
            raise ValueError(f"--backend: c cannot fly these models: {exc}") from None
    data = args.data
    if data is None:
        name = models.manifest.get("data", {}).get("file")
        data = DATA_DIR / str(name)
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
                            against=against, backend=getattr(args, "backend", None) or "python")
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
    if path is None:
        path = _scdc_of_split(columns)
    try:
        against = DecisionModels.load(path)
    except ValueError as exc:
        raise ValueError(f"--against: {exc}") from None
    name = against.manifest.get("data", {}).get("file")
    data = DATA_DIR / str(name)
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


def _scdc_of_split(columns: dict) -> Path:
    """The committed SC/DC set trained on a data set with the same test encounters as
    ``columns`` (the same DoE: at t_col = 5 s, or first sight); the first one otherwise, which
    :func:`_against_models` then refuses in one line."""
    from trace_ocp.dataset import load_dataset
    from trace_ocp.decide.evaluate import encounters, same_encounters
    from trace_ocp.learn.persist import SCDC_MODEL_DIRS, read_manifest

    test = encounters(columns, "test")
    for directory in SCDC_MODEL_DIRS:
        try:
            name = read_manifest(directory).get("data", {}).get("file")
            other, _ = load_dataset(DATA_DIR / str(name))
        except (OSError, ValueError):
            continue
        if same_encounters(test, encounters(other, "test")):
            return directory
    return SCDC_MODEL_DIRS[0]


def evaluate_summary(result: dict) -> str:
    from trace_ocp.decide.evaluate import evaluation_text

    if result.get("mode") == "in-flight":
        from trace_ocp.cli.inflight import inflight_text

        return inflight_text(result)
    return evaluation_text(result)
