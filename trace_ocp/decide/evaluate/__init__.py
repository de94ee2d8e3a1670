"""The decision system on unseen encounters: accuracy tables, closed loop, reciprocity, noise.

What is measured (the paper's §5.3–5.4, Tables 5–7 and Fig. 18, and beyond):

* **Accuracy** (Tables 5–6, SPEC.md §2): classifier = % correct against the data set's label;
  an attribute = 100 − MAE as % of its range (t2: μ·t_col = 3 s, δV: 5 m/s, φ: φ_max = 30°;
  a bump parameter: the width of its box, :func:`trace_ocp.maneuvers.bump.bump_bounds`), against the
  data set's optimum of that strategy, on the test encounters where that strategy is feasible
  (elsewhere the optimum is not a target). The predictions are the models' raw
  estimates, without the safety margin. The confusion matrix is Table 7's layout (the converted
  paper text lost its numbers).
* **Closed loop** (Fig. 18 and §5.4): each UAV decides from its own view
(:mod:`trace_ocp.decide.decide`,
  so reciprocity is exercised, not assumed); both fly their own decisions through minimum snap
  and the cascaded PID of the reference simulator in one batch. Success = executed minimum
  separation ≥ d_col = 1.5 m with no loss of control; the ≥ d_safe = 3.0 m rate; the energy
  increase against both UAVs flying their straight paths (eq. 25); the energy regret = that
  increase minus the data set's optimum (the label strategy's energy increase), in percentage
  points; and every failure with its geometry.
* **Reference row**: the data set's own optimum flown through the same loop
  (:class:`DatasetOptimum`), which reproduces the data set's energy increases bit for bit.
* **Reciprocity**: the two views give the same strategy, t2 and attribute bit for bit, and
  complementary roles; each UAV's plan of the other equals the other's own plan.
* **Noise** (robustness): each UAV sees the other's position and velocity with its own
  Gaussian noise (σ per axis, seeded); how often the two decide differently, and the closed loop
  under that.
* **Safety margin**: the closed loop against the models' margin parameter.
* **Horizons**: a data set whose first sight varies (its ``t_col_s``) was labelled on each
  encounter's own horizon (:meth:`trace_ocp.config.TraceConfig.for_t_col`); everything above
  decides and flies each encounter on that horizon, in one batch per horizon.
* **In flight**: the same encounters flown with the onboard loop (docs/inflight.md) at the
  sensor rate, exact and with each noise level (σ position m, σ velocity m/s per axis, drawn
  per sample), with ORCA's loop beside it under ``--baselines orca``.

The package, by role (each module imports only those above it):

* :mod:`.tables` – the test encounters of a data set, its optimum as a decision;
* :mod:`.horizons` – each encounter on its first sight's horizon: groups, merged results;
* :mod:`.accuracy` – Tables 5–7;
* :mod:`.views` – what each UAV sees, both decisions, reciprocity and agreement;
* :mod:`.closed_loop` – the flown outcome, its summary against the targets, the failures;
* :mod:`.studies` – the safety-margin sweep and the noise study;
* :mod:`.inflight` – the test split flown with the onboard loop;
* :mod:`.comparison` – three strategies against two;
* :mod:`.baselines` – ORCA next to TRACE;
* :mod:`.report`, :mod:`.figures` – the console report and the plots;
* :mod:`.run` – everything of ``python -m trace_ocp evaluate`` (:func:`run_evaluation`).

The public names of every module are importable from here, at the dotted path they had when
this was one module.
"""

from __future__ import annotations

from trace_ocp.decide.evaluate.accuracy import (
    AC_ACCURACY_ROWS,
    ACCURACY_ROWS,
    BP_ACCURACY_ROWS,
    PAPER_CV_ACCURACY_PCT,
    PAPER_MODELS,
    PAPER_TEST_ACCURACY_PCT,
    accuracy_tables,
)
from trace_ocp.decide.evaluate.baselines import (
    BASELINES,
    COMPARISON_ANGLE_EDGES_DEG,
    DEADLOCK_TIME_HORIZONS_S,
    MethodFlight,
    baseline_comparison,
    check_baselines,
    comparison_bins,
    fly_decision_model,
    fly_orca_method,
    symmetric_cases,
)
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
from trace_ocp.decide.evaluate.comparison import (
    comparison_row,
    strategy_comparison,
)
from trace_ocp.decide.evaluate.figures import (
    SUCCESS_AXIS_PAD_PCT,
    plot_baselines,
    plot_closed_loop,
    plot_comparison,
    plot_margin_tradeoff,
    plot_noise,
)
from trace_ocp.decide.evaluate.report import (
    METHOD_WIDTH,
    baselines_text,
    comparison_text,
    evaluation_text,
)
from trace_ocp.decide.evaluate.run import (
    run_evaluation,
)
from trace_ocp.decide.evaluate.studies import (
    MARGIN_SWEEP,
    NOISE_LEVELS,
    NOISE_SEEDS,
    SAVED_MARGIN,
    margin_sweep,
    noise_policies,
    noise_study,
)
from trace_ocp.decide.evaluate.tables import (
    BP,
    BP_PARAM_NAMES,
    DatasetOptimum,
    Encounters,
    TablePrediction,
    encounters,
    same_encounters,
)
from trace_ocp.decide.evaluate.views import (
    Views,
    agreement,
    decide_views,
    exact_views,
    noisy_views,
    reciprocity,
    reciprocity_report,
    tie_encounters,
    transformed,
)

__all__ = [
    "ACCURACY_ROWS",
    "AC_ACCURACY_ROWS",
    "BASELINES",
    "BP",
    "BP_ACCURACY_ROWS",
    "BP_PARAM_NAMES",
    "COMPARISON_ANGLE_EDGES_DEG",
    "DEADLOCK_TIME_HORIZONS_S",
    "MARGIN_SWEEP",
    "METHOD_WIDTH",
    "NOISE_LEVELS",
    "NOISE_SEEDS",
    "PAPER_CLOSED_LOOP",
    "PAPER_CV_ACCURACY_PCT",
    "PAPER_MODELS",
    "PAPER_TEST_ACCURACY_PCT",
    "SAVED_MARGIN",
    "SUCCESS_AXIS_PAD_PCT",
    "TARGETS",
    "ClosedLoop",
    "DatasetOptimum",
    "Encounters",
    "MethodFlight",
    "TablePrediction",
    "Views",
    "accuracy_tables",
    "agreement",
    "baseline_comparison",
    "baselines_text",
    "check_baselines",
    "closed_loop",
    "closed_loop_by_angle",
    "comparison_bins",
    "comparison_row",
    "comparison_text",
    "decide_views",
    "encounters",
    "evaluation_text",
    "exact_views",
    "failures",
    "fly_decision_model",
    "fly_orca_method",
    "loop_summary",
    "margin_sweep",
    "meets_targets",
    "noise_policies",
    "noise_study",
    "noisy_views",
    "plot_baselines",
    "plot_closed_loop",
    "plot_comparison",
    "plot_margin_tradeoff",
    "plot_noise",
    "reciprocity",
    "reciprocity_report",
    "run_evaluation",
    "same_encounters",
    "strategy_comparison",
    "symmetric_cases",
    "tie_encounters",
    "transformed",
]
