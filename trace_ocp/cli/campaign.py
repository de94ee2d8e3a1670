"""``campaign`` and ``dataset``: label the DoE on Dask into SQLite (§3.2, §5.1, resumable)
and export it as the data set, one row per encounter (§3.5)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from trace_ocp.cli.common import add_timing, number
from trace_ocp.config import DEFAULT_CONFIG, DOE_T_COL_MAX_S, MAX_LOCAL_WORKERS, TraceConfig


def add_parsers(sub: argparse._SubParsersAction) -> None:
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
    add_timing(campaign)
    campaign.add_argument("--t-col-range", type=number, nargs=2, metavar=("LO", "HI"),
                          dest="t_col_range_s", help="first sight: each DoE encounter reaches "
                          "d_col LO to HI s after t1 (an LHS dimension; at most "
                          f"{DOE_T_COL_MAX_S:g} s; labelled on a horizon long enough for it, "
                          "docs/campaign.md); default: §3.2's fixed "
                          f"{DEFAULT_CONFIG.t_col_doe_s:g} s")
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


def run_campaign(args: argparse.Namespace, config: TraceConfig = DEFAULT_CONFIG) -> dict:
    """Run or resume the labelling campaign; an encounter that failed ends in an error."""
    from trace_ocp.campaign import run_campaign as campaign

    if args.scheduler is not None and args.workers is not None:
        raise ValueError("--workers: applies to the local cluster only, not with --scheduler")
    most = max(MAX_LOCAL_WORKERS, os.cpu_count() or 1)
    if args.workers is not None and args.workers > most:
        raise ValueError(f"--workers: at most {most} local worker processes (about 0.2 GB "
                         f"each), got {args.workers}; for more, start a Dask cluster and give "
                         "--scheduler")
    result = campaign(args.n, args.seed, args.db, solver=args.solver, scheduler=args.scheduler,
                      workers=args.workers, config=config,
                      allow_code_change=args.allow_code_change, progress=not args.no_progress,
                      strategies=args.strategies, timing=args.timing,
                      t_col_range_s=args.t_col_range_s)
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
