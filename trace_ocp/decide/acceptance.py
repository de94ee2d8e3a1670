"""The acceptance panel: a model set flies before it is written.

``python -m trace_ocp train`` passes :func:`acceptance_hook` to
:func:`trace_ocp.learn.train.run_train`, which calls it on the trained set before anything is
written. The panel is :data:`PANEL_SIZE` encounters of the data set's test split (never
trained on), evenly spread over those where the data set holds a feasible maneuver (a strategy
that keeps d_safe: where none does, no decision is expected to keep even d_col); each UAV
decides from its own exact view with the paper's policy and both fly their decisions in the
reference simulator (:func:`trace_ocp.decide.evaluate.closed_loop`, Fig. 18's loop). The set
is accepted only if every panel encounter keeps the executed minimum separation
≥ config.d_col_m (1.5 m, SPEC.md §2 "Success") with both UAVs in control; otherwise
``ValueError`` with one line naming the directory, the worst encounter and its separation,
and nothing is written.

The schema's checks of the loaded set (:func:`trace_ocp.learn.schema.check_contents`: the
classifier knows the strategies, the margin is the residuals') run first, so a one-class set
is refused for what it is, not for the collision it would fly. The panel is a smoke test of
the closed loop, not the evaluation (``python -m trace_ocp evaluate`` flies the whole test
split): 24 encounters fly in one batch in well under a second once the simulator is compiled.

First sight. A data set whose first sight varies (its ``t_col_s`` column, campaign
``--t-col-range``) was labelled on the horizon :meth:`TraceConfig.for_t_col` gives each
encounter; the panel flies in one batch, so it flies on the horizon of the latest first sight
of the test split, long enough for every panel maneuver to end before it, and the models clip t2
to that horizon's window (:meth:`trace_ocp.learn.DecisionModels.with_config`). For the
fixed-t_col DoE that is ``config`` itself.

This module lives in decide/ because learn/ neither imports the decision's flight nor the
simulator (LAYOUT.md); learn/ takes the check as a callable.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.decide.evaluate.closed_loop import closed_loop
from trace_ocp.decide.evaluate.tables import Encounters, encounters

# 16–32 encounters: enough to meet every strategy of a two- or three-strategy set on the
# committed data sets' test splits, few enough to add about a second to `train`.
PANEL_SIZE = 24


def acceptance_panel(columns: Mapping[str, np.ndarray], config: TraceConfig = DEFAULT_CONFIG,
                     n: int = PANEL_SIZE) -> Encounters:
    """Up to ``n`` test encounters of a loaded data set, evenly spread (in file order) over
    those with a feasible strategy; ``ValueError`` if there is none."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n: must be a positive integer, got {n!r}")
    table = encounters(dict(columns), "test", config)
    feasible = np.zeros(len(table), dtype=bool)
    for s in table.strategies:
        feasible |= np.asarray(table.feasible[s], dtype=bool)
    rows = np.flatnonzero(feasible)
    if rows.size == 0:
        raise ValueError("acceptance panel: the test split has no encounter with a feasible "
                         "strategy to fly")
    pick = np.unique(np.round(np.linspace(0, rows.size - 1, min(n, rows.size))).astype(int))
    return table.subset(rows[pick])


def panel_config(columns: Mapping[str, np.ndarray], config: TraceConfig = DEFAULT_CONFIG
                 ) -> TraceConfig:
    """The config the panel flies on (module docstring, "First sight"): ``config`` on the
    horizon of the test split's latest ``t_col_s`` (``config`` for columns without one)."""
    t_col = columns.get("t_col_s")
    if t_col is None:
        return config
    test = np.asarray(t_col, dtype=float)[np.asarray(columns["split"]) == "test"]
    return config.for_t_col(float(test.max())) if test.size else config


def check_acceptance(models: Any, columns: Mapping[str, np.ndarray],
                     config: TraceConfig = DEFAULT_CONFIG, *, n: int = PANEL_SIZE
                     ) -> dict[str, Any]:
    """Fly ``models`` (a :class:`trace_ocp.learn.DecisionModels`) on the panel of
    ``columns`` (module docstring); the record of a pass (JSON-ready: panel ids, smallest
    separation), ``ValueError`` naming the worst encounter otherwise."""
    models.validate()
    table = acceptance_panel(columns, config, n)
    fly = panel_config(columns, config)
    if fly is not config:
        models = models.with_config(fly)
    loop = closed_loop(table, models, fly)
    sep = np.asarray(loop.min_separation_m, dtype=float)
    # NaN (a flight that diverged) compares False: it fails like a collision.
    ok = (sep >= config.d_col_m) & ~np.asarray(loop.lost_control, dtype=bool)
    if not ok.all():
        bad = np.flatnonzero(~ok)
        worst = int(bad[np.argmin(np.nan_to_num(sep[bad], nan=-np.inf))])
        lost = " with a loss of control" if loop.lost_control[worst] else ""
        raise ValueError(f"acceptance panel: {bad.size} of {len(table)} test encounters fly "
                         f"closer than d_col = {config.d_col_m} m (encounter "
                         f"{int(table.ids[worst])}: {sep[worst]:.3f} m{lost})")
    return {"split": "test", "n": len(table), "ids": [int(i) for i in table.ids],
            "d_col_m": config.d_col_m, "min_separation_m": float(sep.min())}


def acceptance_hook(out: str | os.PathLike, config: TraceConfig = DEFAULT_CONFIG,
                    n: int = PANEL_SIZE
                    ) -> Callable[[Any, Mapping[str, np.ndarray]], dict[str, Any]]:
    """The ``accept`` callable of :func:`trace_ocp.learn.train.run_train` for a set bound for
    ``out``: :func:`check_acceptance`, its refusal naming the directory."""
    def accept(models: Any, columns: Mapping[str, np.ndarray]) -> dict[str, Any]:
        try:
            return check_acceptance(models, columns, config, n=n)
        except ValueError as exc:
            raise ValueError(f"--out: {out} not written: {exc}") from None
    return accept
