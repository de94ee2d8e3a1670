"""The whole evaluation of ``python -m trace_ocp evaluate`` on the test split, JSON-ready."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.decide.evaluate.accuracy import accuracy_tables
from trace_ocp.decide.evaluate.baselines import baseline_comparison, check_baselines
from trace_ocp.decide.evaluate.closed_loop import (
    PAPER_CLOSED_LOOP,
    TARGETS,
    ClosedLoop,
    closed_loop,
    closed_loop_by_angle,
    failures,
    loop_summary,
    meets_targets,
)
from trace_ocp.decide.evaluate.comparison import strategy_comparison
from trace_ocp.decide.evaluate.figures import (
    plot_baselines,
    plot_closed_loop,
    plot_comparison,
    plot_in_flight,
    plot_margin_tradeoff,
    plot_noise,
)
from trace_ocp.decide.evaluate.inflight import in_flight_steps, in_flight_study
from trace_ocp.decide.evaluate.studies import (
    MARGIN_SWEEP,
    NOISE_LEVELS,
    NOISE_SEEDS,
    margin_sweep,
    noise_policies,
    noise_study,
)
from trace_ocp.decide.evaluate.tables import DatasetOptimum, encounters
from trace_ocp.decide.evaluate.views import reciprocity_report


def run_evaluation(models: Any, columns: dict[str, np.ndarray], provenance: dict[str, Any],
                   config: TraceConfig = DEFAULT_CONFIG, *, plots: str | Path | None = None,
                   seeds: Sequence[int] = NOISE_SEEDS, progress: bool = True,
                   baselines: Sequence[str] = (), against: Any = None,
                   in_flight: bool = True, backend: str = "python") -> dict[str, Any]:
    """Everything of ``python -m trace_ocp evaluate`` on the test split; JSON-ready. Each
    encounter is decided and flown on its first sight's horizon
    (:mod:`~trace_ocp.decide.evaluate.horizons`). ``baselines`` (e.g. ``("orca",)``) adds
    :func:`baseline_comparison` on the same split (and ORCA's rows in flight);
    ``against`` (other models, e.g. the SC/DC ones) adds :func:`strategy_comparison`;
    ``in_flight`` the split flown with the onboard loop (:func:`in_flight_study`), run by
    ``backend`` ('python', or 'c': the generated C library of the models and policy)."""
    from tqdm import tqdm

    table = encounters(columns, "test")
    check_baselines(baselines)
    n_steps = (5 if baselines else 4) + (1 if against is not None else 0) + len(MARGIN_SWEEP) \
        + len(noise_policies()) * (1 + len(NOISE_LEVELS) * len(seeds)) \
        + (in_flight_steps(seeds, baselines=baselines) if in_flight else 0)
    bar = tqdm(total=n_steps, desc="evaluate", unit="step", disable=not progress)
    tables = accuracy_tables(table, models, config)
    bar.update(1)
    loop = closed_loop(table, models, config)
    reference = closed_loop(table, DatasetOptimum(table), config)
    bar.update(1)
    recip = reciprocity_report(table.positions_m, table.velocities_mps, models, config,
                               t_col_s=table.t_col_s)
    bar.update(1)
    sweep = margin_sweep(table, models, config, progress=bar)
    noise = noise_study(table, models, config, seeds, progress=bar)
    summary = loop_summary(loop, config)
    result = {
        "data": {"file": provenance.get("file"), "data_sha256": provenance.get("data_sha256"),
                 "n_test": len(table)},
        "models": {"margin": models.manifest.get("margin"),
                   "data_sha256": models.manifest.get("data_sha256"),
                   "total": models.manifest.get("total")},
        "accuracy": tables,
        "closed_loop": summary | {"targets": TARGETS, "meets": meets_targets(summary),
                                  "paper": PAPER_CLOSED_LOOP},
        "closed_loop_by_angle": closed_loop_by_angle(loop),
        "dataset_optimum": loop_summary(reference, config),
        "failures": failures(loop, config),
        "reciprocity": recip,
        "margin_sweep": sweep,
        "noise": noise,
    }
    if in_flight:
        result["in_flight"] = in_flight_study(table, models, config, seeds,
                                              baselines=baselines, progress=bar,
                                              backend=backend)
    if baselines:
        result["baselines"] = baseline_comparison(table, models, config, baselines,
                                                  against=against)
        bar.update(1)
    if against is not None:
        result["comparison"] = strategy_comparison(table, models, against, config)
        bar.update(1)
    if plots is not None:
        result["plots"] = write_plots(result, loop, reference, plots, config)
    bar.update(1)
    bar.close()
    return result


def write_plots(result: dict[str, Any], loop: ClosedLoop, reference: ClosedLoop,
                plots: str | Path, config: TraceConfig = DEFAULT_CONFIG) -> list[str]:
    """The evaluation's figures in the directory ``plots`` (created): the closed loop, the
    margin trade-off and the noise study, and the split in flight, the baselines and the
    comparison when ``result`` holds them. Returns their paths; ``ValueError`` naming
    ``--plots``."""
    out = Path(plots)
    try:
        out.mkdir(parents=True, exist_ok=True)
        paths = [plot_closed_loop(loop, reference, out / "closed_loop.png", config),
                 plot_margin_tradeoff(result["margin_sweep"], out / "margin_tradeoff.png"),
                 plot_noise(result["noise"], out / "noise.png")]
        if "in_flight" in result:
            paths.append(plot_in_flight(result["in_flight"], out / "in_flight.png"))
        if "baselines" in result:
            paths.append(plot_baselines(result["baselines"], out / "baselines.png"))
        if "comparison" in result:
            paths.append(plot_comparison(result["comparison"], out / "three_vs_two.png"))
    except OSError as exc:
        raise ValueError(f"--plots: cannot write {out}: {exc.strerror}") from None
    return [str(p) for p in paths]
