"""Each test encounter on its own horizon: the evaluation of a first-sight data set.

A data set whose first sight varies (its ``t_col_s`` column, campaign ``--t-col-range``) was
labelled on the horizon :meth:`~trace_ocp.config.TraceConfig.for_t_col` gives each encounter
(12 s up to t_col = 5 s, then up to 17 s at 10 s, in whole seconds). The evaluation decides and
flies every encounter on that same horizon, so that its decision is scored against an optimum
of the same problem: on a shorter one a late first sight has no maneuver window, on a longer
one the bump's optimum ends outside the box. The encounters are grouped by horizon (at most
six groups), each group decided and flown in one batch with the models clipping to its bounds
(:meth:`trace_ocp.learn.DecisionModels.with_config`), and the results merged back in the
table's order. Without a ``t_col_s`` column, or with t_col ≤ 5 s throughout, there is one group
on ``config`` itself and nothing changes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from trace_ocp.config import TraceConfig
from trace_ocp.decide.decide import DecisionBatch, concat_decisions


def horizon_groups(t_col_s: np.ndarray | None, n: int, config: TraceConfig
                   ) -> list[tuple[TraceConfig, np.ndarray]]:
    """(config, rows) per distinct horizon of N encounters first seen ``t_col_s`` (N,) s
    before their collision, shortest horizon first; ``config`` itself (for all N rows when
    ``t_col_s`` is None) where :meth:`TraceConfig.for_t_col` keeps it."""
    if t_col_s is None:
        return [(config, np.arange(n))]
    t = np.asarray(t_col_s, dtype=float)
    if t.shape != (n,):
        raise ValueError(f"t_col_s: expected shape {(n,)}, got {t.shape}")
    configs: dict[float, TraceConfig] = {}
    values, inverse = np.unique(t, return_inverse=True)
    horizon = np.empty(values.size)
    for k, value in enumerate(values):
        cfg = config.for_t_col(float(value)) if np.isfinite(value) and value > 0 else config
        configs.setdefault(cfg.horizon_s, cfg)
        horizon[k] = cfg.horizon_s
    horizon = horizon[inverse.reshape(-1)]
    # The base config itself where it serves (so a fixed-t_col table is flown unchanged).
    configs[config.horizon_s] = config
    return [(configs[h], np.flatnonzero(horizon == h)) for h in sorted(set(horizon.tolist()))]


def on_horizon(models: Any, base: TraceConfig, config: TraceConfig) -> Any:
    """``models`` clipping to the bounds of ``config`` when it is not ``base`` (decision
    models that know a config: ``with_config``; others, e.g. a table lookup, as they are)."""
    with_config = getattr(models, "with_config", None)
    return models if config is base or with_config is None else with_config(config)


def merge_rows(parts: Sequence[Any], groups: Sequence[tuple[TraceConfig, np.ndarray]],
               n: int) -> Any:
    """One result of N rows from one per group (``groups``' rows): arrays with a leading axis,
    :class:`DecisionBatch` and dataclasses or dicts of those (fields merged alike; None stays
    None)."""
    if len(parts) != len(groups):
        raise ValueError(f"parts: {len(parts)} results for {len(groups)} groups")
    if len(parts) == 1 and np.array_equal(groups[0][1], np.arange(n)):
        return parts[0]
    rows = np.concatenate([r for _, r in groups])
    first = parts[0]
    if first is None:
        return None
    if isinstance(first, DecisionBatch):
        order = np.empty(n, dtype=np.intp)
        order[rows] = np.arange(rows.size)
        return concat_decisions(list(parts)).take(order)
    if isinstance(first, np.ndarray):
        out = np.empty((n, *first.shape[1:]), dtype=np.result_type(*parts))
        out[rows] = np.concatenate(parts)
        return out
    if isinstance(first, dict):
        return {k: merge_rows([p[k] for p in parts], groups, n) for k in first}
    if dataclasses.is_dataclass(first):
        return dataclasses.replace(first, **{
            f.name: merge_rows([getattr(p, f.name) for p in parts], groups, n)
            for f in dataclasses.fields(first) if f.init})
    raise TypeError(f"parts: cannot merge rows of {type(first).__name__}")


def per_horizon(t_col_s: np.ndarray | None, n: int, config: TraceConfig,
                fn: Callable[[np.ndarray, TraceConfig], Any]) -> Any:
    """``fn(rows, config_of_rows)`` on each horizon group of N encounters, merged
    (:func:`merge_rows`)."""
    groups = horizon_groups(t_col_s, n, config)
    return merge_rows([fn(rows, cfg) for cfg, rows in groups], groups, n)
