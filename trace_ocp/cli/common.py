"""What every subcommand shares: the one-line usage errors, number parsing, the ``--json`` /
``--plot`` / ``--timing`` options and the summary lines' pieces."""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.maneuvers.waypoints import TIMINGS

EXIT_USAGE = 2

# A command-line word that is a number, not a flag: "-1e9", "-.5", "-inf", "-nan" (argparse's
# own test knows only "-1" and "-1.5", and reads "-1e9" as an unknown flag that leaves
# "--phi-deg" without its value). No option of ours looks like a number.
NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$",
                             re.IGNORECASE)


class Parser(argparse.ArgumentParser):
    """argparse that reports a usage problem in one line (not usage + message) and reads
    negative numbers in any float notation as values (then refused by the bounds checks)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_NUMBER

    def error(self, message: str) -> None:  # type: ignore[override]
        raise ValueError(message)

    def _print_message(self, message: str, file: Any = None) -> None:
        # argparse drops a failed write, so `--help > /dev/full` would exit 0 having written
        # nothing; here the OSError reaches the CLI's main, which reports it in one line.
        if message:
            if file is None:  # the stream was closed at start (Python's sys.stdout is None)
                raise OSError(errno.EBADF, os.strerror(errno.EBADF))
            file.write(message)
            file.flush()


def number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not np.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite: {text!r}")
    return value


def add_io(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, dest="json_out", help="write the result as JSON")
    parser.add_argument("--plot", type=Path, dest="plot_out", help="write a PNG plot")


def add_timing(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--timing", default="paper", choices=TIMINGS, type=str.lower,
                        help="where the maneuver's apex t3 sits: paper = at t_col (default), "
                             "closest = at the closest approach t_min when later "
                             "(docs/campaign.md)")


@contextlib.contextmanager
def in_scenario(args: argparse.Namespace) -> Iterator[None]:
    """A refusal of the encounter itself (``uavs: …``) names the scenario file it came from."""
    try:
        yield
    except ValueError as exc:
        if args.scenario is not None and str(exc).startswith("uavs"):
            raise ValueError(f"--scenario {args.scenario}: {exc}") from None
        raise


def write_plot(fn, result: dict, config: TraceConfig, path: Path) -> None:
    """The plot as PNG at exactly ``path``, whole or not at all (trace_ocp.files)."""
    fn(result, config, path)


def fmt(x: float | None, spec: str) -> str:
    return "—" if x is None else format(x, spec)


def detection_line(result: dict) -> str:
    det = result["detection"]
    t_col = "none" if det["t_col_s"] is None else f"{det['t_col_s']:.3f} s"
    line = (f"detection: collision={det['collision']} t_col={t_col} "
            f"d_min={det['d_min_m']:.3f} m")
    if result.get("timing", "paper") != "paper" and result.get("apex_s") is not None:
        line += f"; apex t3={result['apex_s']:.3f} s ({result['timing']} timing)"
    return line


def tracking_line(entry: dict, config: TraceConfig = DEFAULT_CONFIG) -> str:
    """Whether the vehicles followed their references (flight_summary's tracking fields)."""
    error = entry["tracking_error_m"]
    if entry["followed_reference"]:
        return (f"tracking: within {error:.3f} m of the reference (followed it, <= "
                f"{config.tracking_tol_m:g} m)")
    strayed = "lost control" if error is None else f"strayed {error:.3f} m from the reference"
    return (f"tracking: the vehicle {strayed} (> {config.tracking_tol_m:g} m): it did NOT "
            "follow its reference; the numbers above are that flight's")


