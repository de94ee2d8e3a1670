"""The closest-approach timing against the paper's, on two data sets of the same DoE.

``python -m trace_ocp.campaign.timing --paper PAPER.npz --closest CLOSEST.npz --out DIR
[--strategies SC DC]`` compares a campaign labelled with the paper's timing (apex
t3 = t_col) and the same campaign with ``--timing closest`` (t3 on the closest approach,
:func:`trace_ocp.maneuvers.waypoints.apex_time`), for the strategies both labelled (or those of
``--strategies``): per approach-angle range and overall, the share of encounters with a
feasible maneuver under each timing and under the better of the two (the union), the median
energy increase of the cheapest feasible maneuver (over the encounters feasible under both),
and how many encounters each timing gains or loses. Writes ``timing.json``, ``timing.md``
(the table) and ``timing.png``; prints the table. Bad input: one line on stderr, exit
status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from trace_ocp.campaign.figures import (
    FIGURE_DPI,
    angle_ranges,
    cheapest_feasible,
    finite_median,
)
from trace_ocp.dataset import load_dataset, strategies_of
from trace_ocp.encounter import angle_bin
from trace_ocp.files import save_figure, write_text

TIMING_NAMES = ("paper", "closest", "better of both")


def _check_pair(paper: tuple[dict, dict], closest: tuple[dict, dict]) -> tuple[str, ...]:
    (a, pa), (b, pb) = paper, closest
    for name, prov, want in (("--paper", pa, "paper"), ("--closest", pb, "closest")):
        have = prov.get("campaign", {}).get("timing", "paper")
        if have != want:
            raise ValueError(f"{name}: is a campaign with timing {have!r}, not {want!r}")
    if a["id"].shape != b["id"].shape or not np.array_equal(a["id"], b["id"]):
        raise ValueError("--closest: its encounters are not those of --paper (another DoE)")
    for key in ("p_a_x_m", "p_a_y_m", "p_b_x_m", "p_b_y_m", "v_a_x_mps", "v_a_y_mps",
                "v_b_x_mps", "v_b_y_mps"):
        if not np.array_equal(a[key], b[key]):
            raise ValueError(f"--closest: column {key} differs from --paper's (another DoE)")
    strategies = tuple(s for s in strategies_of(pa) if s in strategies_of(pb))
    if not strategies:
        raise ValueError("--closest: shares no strategy with --paper")
    return strategies


def compare_timings(paper: dict[str, np.ndarray], closest: dict[str, np.ndarray],
                    strategies: Sequence[str]) -> dict[str, Any]:
    """The comparison of the module docstring for the strategy names ``strategies`` (SC, DC,
    AC), from two data sets' columns of the same encounters."""
    tags = tuple(s.lower() for s in strategies)
    e_paper = cheapest_feasible(paper, tags)
    e_closest = cheapest_feasible(closest, tags)
    e_best = np.minimum(e_paper, e_closest)
    bins = angle_bin(paper["approach_angle_deg"])

    def figures(mask: np.ndarray) -> dict[str, Any]:
        if not mask.any():
            return {"n": 0}
        f_p, f_c = np.isfinite(e_paper) & mask, np.isfinite(e_closest) & mask
        both = f_p & f_c
        return {"n": int(mask.sum()),
                "feasible_pct": {name: 100.0 * float(f.sum()) / float(mask.sum())
                                 for name, f in zip(TIMING_NAMES, (f_p, f_c, f_p | f_c),
                                                    strict=True)},
                "infeasible": {name: int(mask.sum() - f.sum())
                               for name, f in zip(TIMING_NAMES, (f_p, f_c, f_p | f_c),
                                                  strict=True)},
                "gained_by_closest": int(np.sum(f_c & ~f_p)),
                "lost_by_closest": int(np.sum(f_p & ~f_c)),
                "median_increase_pct": {name: finite_median(e[both]) for name, e in
                                        zip(TIMING_NAMES, (e_paper, e_closest, e_best),
                                            strict=True)},
                "closest_cheaper_pct": (100.0 * float(np.mean(e_closest[both] < e_paper[both]))
                                        if both.any() else None)}

    return {"strategies": list(strategies),
            "all": figures(np.ones(bins.size, dtype=bool)),
            "by_angle": {name: figures(bins == k) for k, name in enumerate(angle_ranges())}}


def table(summary: dict[str, Any]) -> str:
    """The comparison as a markdown table (one row per angle range and overall)."""
    rows = ["| approach angle | n | feasible, paper | closest | better of both | gained / lost "
            "| median increase of the cheapest, paper | closest | closest cheaper |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for name, f in [*summary["by_angle"].items(), ("all", summary["all"])]:
        if not f["n"]:
            continue
        fp, mi = f["feasible_pct"], f["median_increase_pct"]
        med = [("—" if mi[k] is None else f"{mi[k]:.4f} %") for k in ("paper", "closest")]
        cheaper = "—" if f["closest_cheaper_pct"] is None else f"{f['closest_cheaper_pct']:.1f} %"
        rows.append(f"| {name} | {f['n']} | {fp['paper']:.2f} % | {fp['closest']:.2f} % | "
                    f"{fp['better of both']:.2f} % | {f['gained_by_closest']} / "
                    f"{f['lost_by_closest']} | {med[0]} | {med[1]} | {cheaper} |")
    return "\n".join(rows) + "\n"


def write_outputs(summary: dict[str, Any], out_dir: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    # Angle ranges without encounters (a small campaign) are drawn empty.
    by_angle = {n: f for n, f in summary["by_angle"].items() if f["n"]}
    names = list(by_angle)
    x = np.arange(len(names))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, key, ylabel in ((axes[0], "feasible_pct", "encounters with a feasible maneuver (%)"),
                            (axes[1], "median_increase_pct",
                             "median energy increase of the cheapest (%)")):
        for k, timing in enumerate(("paper", "closest")):
            values = [np.nan if by_angle[n][key][timing] is None else by_angle[n][key][timing]
                      for n in names]
            ax.bar(x + (k - 0.5) * 0.4, values, 0.4, label=f"{timing} timing")
        ax.set_xticks(x, names)
        ax.set_xlabel("approach angle")
        ax.set_ylabel(ylabel)
    axes[0].set_ylim(min(95.0, *(by_angle[n]["feasible_pct"]["paper"] for n in names)) - 1,
                     101)
    axes[0].legend(loc="lower right", fontsize=9)
    fig.suptitle(f"Apex on the closest approach against the paper's t_col "
                 f"({'/'.join(summary['strategies'])})")
    fig.tight_layout()
    png = out_dir / "timing.png"
    save_figure(fig, png, dpi=FIGURE_DPI, flag="--out")
    plt.close(fig)
    md, js = out_dir / "timing.md", out_dir / "timing.json"
    write_text(md, table(summary), flag="--out")
    write_text(js, json.dumps(summary, indent=2) + "\n", flag="--out")
    return [str(png), str(md), str(js)]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise ValueError(message)


def main(argv: Sequence[str] | None = None) -> int:
    parser = _Parser(prog="python -m trace_ocp.campaign.timing",
                     description="The closest-approach timing against the paper's.")
    parser.add_argument("--paper", type=Path, required=True,
                        help="data set of the campaign with the paper's timing")
    parser.add_argument("--closest", type=Path, required=True,
                        help="data set of the same campaign with --timing closest")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--strategies", nargs="+", type=str.upper,
                        help="compare these only (default: every strategy both labelled)")
    try:
        args = parser.parse_args(argv)
        paper, closest = load_dataset(args.paper), load_dataset(args.closest)
        strategies = _check_pair(paper, closest)
        if args.strategies is not None:
            missing = [s for s in args.strategies if s not in strategies]
            if missing or len(set(args.strategies)) != len(args.strategies):
                raise ValueError(f"--strategies: must be distinct names of {list(strategies)}, "
                                 f"got {args.strategies}")
            strategies = tuple(s for s in strategies if s in args.strategies)
        summary = compare_timings(paper[0], closest[0], strategies)
        summary["files"] = write_outputs(summary, args.out)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(table(summary), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
