"""Command line: ``python -m trace_ocp fly|solve|campaign|dataset|train|decide|evaluate …``.

Bad input of any kind ends with one line on stderr naming the problem and exit status 2.
One module per family of subcommands: :mod:`.encounter` (fly, solve), :mod:`.campaign`
(campaign, dataset), :mod:`.learned` (train, decide, evaluate), on :mod:`.common`; this module
parses, dispatches, writes ``--json`` and turns every refusal and signal into one line.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
from collections.abc import Sequence

from trace_ocp.cli import campaign, encounter, learned
from trace_ocp.cli.campaign import campaign_summary, dataset_summary, run_campaign, run_dataset
from trace_ocp.cli.common import EXIT_USAGE, NEGATIVE_NUMBER, Parser
from trace_ocp.cli.encounter import (
    MANEUVER_FLAGS,
    SOLVER_CHOICES,
    STRATEGY_CHOICES,
    fly_summary,
    run_fly,
    run_solve,
    solve_summary,
)
from trace_ocp.cli.learned import (
    decide_summary,
    evaluate_summary,
    run_decide,
    run_evaluate,
    run_train,
    train_summary,
)
from trace_ocp.files import write_text
from trace_ocp.result import finite_or_none

__all__ = ["EXIT_INTERRUPTED", "EXIT_TERMINATED", "EXIT_USAGE", "MANEUVER_FLAGS",
           "NEGATIVE_NUMBER", "SOLVER_CHOICES", "STRATEGY_CHOICES", "Terminated",
           "build_parser", "campaign_summary", "dataset_summary", "decide_summary",
           "evaluate_summary", "fly_summary", "json_safe", "main", "run_campaign",
           "run_dataset", "run_decide", "run_evaluate", "run_fly", "run_solve", "run_train",
           "solve_summary", "train_summary"]


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="python -m trace_ocp",
                    description="Reciprocal collision avoidance between quadrotors (TRACE).")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    encounter.add_parsers(sub)
    campaign.add_parsers(sub)
    learned.add_parsers(sub)
    return parser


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
                        "train": (run_train, train_summary),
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
