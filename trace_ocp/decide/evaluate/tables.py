"""The test encounters of a data set and its optimum as a decision (the reference row of the
closed loop, :class:`DatasetOptimum`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.dataset import BUMP, DEFAULT_STRATEGIES, LABEL_CODES
from trace_ocp.decide.decide import BUMP_PARAMS
from trace_ocp.maneuvers.waypoints import bump_bounds

# The bump (BP): its data-set parameter columns are bp_<name>, in
# trace_ocp.maneuvers.bump.PARAM_NAMES order.
BP = BUMP

BP_PARAM_NAMES = BUMP_PARAMS


@dataclass(frozen=True, eq=False)
class Encounters:
    """Encounters of a data-set split in designation order: positions, velocities (N, 2, 2);
    the label and the optimum of each labelled strategy (``strategies``: SC/DC, SC/DC/AC, with
    or without BP; attributes in SI) with its energy increase.

    The bump (BP among ``strategies``): ``bump_params`` (N, 4) its optimum
    (:data:`BP_PARAM_NAMES`, NaN where the data set has none); its ``t2_s`` entry is the
    bump's fixed start, its ``attribute`` entry the lateral offset (m). None without BP.

    ``t_col_s`` (N,): the time to collision at first sight of a data set whose first sight
    varies (its column of that name), which sets each encounter's horizon
    (:mod:`trace_ocp.decide.evaluate.horizons`); None for a data set without the column."""

    ids: np.ndarray
    positions_m: np.ndarray
    velocities_mps: np.ndarray
    label: np.ndarray
    t2_s: dict[str, np.ndarray]
    attribute: dict[str, np.ndarray]
    feasible: dict[str, np.ndarray]
    energy_increase_pct: dict[str, np.ndarray]
    approach_angle_deg: np.ndarray
    strategies: tuple[str, ...] = DEFAULT_STRATEGIES
    bump_params: np.ndarray | None = None
    t_col_s: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.t_col_s is not None and np.shape(self.t_col_s) != (len(self),):
            raise ValueError(f"t_col_s: expected shape {(len(self),)}, got "
                             f"{np.shape(self.t_col_s)}")
        has_bp = BP in self.strategies
        if has_bp != (self.bump_params is not None):
            raise ValueError("bump_params: needed exactly when BP is among the strategies "
                             f"{list(self.strategies)}")
        if has_bp and np.shape(self.bump_params) != (len(self), len(BP_PARAM_NAMES)):
            raise ValueError(f"bump_params: expected shape {(len(self), len(BP_PARAM_NAMES))}, "
                             f"got {np.shape(self.bump_params)}")

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def of_label(self, values: dict[str, np.ndarray]) -> np.ndarray:
        """Per row, the entry of ``values`` (per strategy) of the labelled strategy."""
        out = np.full(len(self), np.nan)
        for s in self.strategies:
            rows = self.label == LABEL_CODES[s]
            out[rows] = values[s][rows]
        return out

    @property
    def optimum_energy_increase_pct(self) -> np.ndarray:
        """The label strategy's energy increase: the data set's optimum."""
        return self.of_label(self.energy_increase_pct)

    def subset(self, rows: np.ndarray) -> Encounters:
        return Encounters(self.ids[rows], self.positions_m[rows], self.velocities_mps[rows],
                          self.label[rows], {k: v[rows] for k, v in self.t2_s.items()},
                          {k: v[rows] for k, v in self.attribute.items()},
                          {k: v[rows] for k, v in self.feasible.items()},
                          {k: v[rows] for k, v in self.energy_increase_pct.items()},
                          self.approach_angle_deg[rows], self.strategies,
                          None if self.bump_params is None else self.bump_params[rows],
                          None if self.t_col_s is None else self.t_col_s[rows])


def encounters(columns: dict[str, np.ndarray], split: str = "test",
               config: TraceConfig = DEFAULT_CONFIG) -> Encounters:
    """The rows of ``split`` ('train' / 'test') of a loaded data set (its strategies: those
    whose columns it holds, SC/DC or SC/DC/AC, and BP with its four parameter columns; the
    bump's start is :func:`trace_ocp.maneuvers.bump.bump_bounds`' for ``config``)."""
    from trace_ocp.learn.features import dataset_pairs
    from trace_ocp.learn.train import attribute_target
    from trace_ocp.learn.zoo import STRATEGY_OUTPUTS

    rows = np.flatnonzero(columns["split"] == split)
    if rows.size == 0:
        raise ValueError(f"split: the data set has no {split!r} rows")
    strategies = tuple(s for s in LABEL_CODES if f"{s.lower()}_feasible" in columns)
    waypoint = tuple(s for s in strategies if s != BP)
    p, v = dataset_pairs(columns)
    t2 = {s: columns[f"{s.lower()}_t2_s"][rows] for s in waypoint}
    attribute = {s: attribute_target(columns, STRATEGY_OUTPUTS[s][1])[rows] for s in waypoint}
    bump_params = None
    if BP in strategies:
        bump_params = np.stack([np.asarray(columns[f"bp_{name}"], dtype=float)[rows]
                                for name in BP_PARAM_NAMES], axis=1)
        t2[BP] = np.full(rows.size, bump_bounds(config)[0])
        attribute[BP] = bump_params[:, BP_PARAM_NAMES.index("lateral_m")].copy()
    return Encounters(
        ids=columns["id"][rows], positions_m=p[rows], velocities_mps=v[rows],
        label=columns["label_code"][rows], t2_s=t2, attribute=attribute,
        feasible={s: columns[f"{s.lower()}_feasible"][rows] for s in strategies},
        energy_increase_pct={s: columns[f"{s.lower()}_energy_increase_pct"][rows]
                             for s in strategies},
        approach_angle_deg=columns["approach_angle_deg"][rows], strategies=strategies,
        bump_params=bump_params,
        t_col_s=(np.asarray(columns["t_col_s"], dtype=float)[rows] if "t_col_s" in columns
                 else None))


@dataclass(frozen=True)
class TablePrediction:
    """A decision read from a table: (N,) strategy codes, t2 (s), attribute (SI); with BP, the
    bump's parameters ``bp_params`` (N, 4) (read on the BP rows)."""

    strategy: np.ndarray
    t2_s: np.ndarray
    attribute: np.ndarray
    bp_params: np.ndarray | None = None


class DatasetOptimum:
    """The data set's label and optimum as a decision model: looks an encounter up by its exact
    designation-ordered states (so it only answers for the encounters it holds, seen without
    noise). The reference of the closed loop: what a perfect learner would fly. With AC among
    the table's strategies it decides on lifted 3-D states, as the learned decision does; its
    BP-labelled rows fly the table's bump optimum (``bp_params``)."""

    def __init__(self, table: Encounters) -> None:
        self._rows = {self._key(p, v): i for i, (p, v) in
                      enumerate(zip(table.positions_m, table.velocities_mps, strict=True))}
        self.strategies = table.strategies
        self._pred = TablePrediction(table.label, table.of_label(table.t2_s),
                                     table.of_label(table.attribute), table.bump_params)

    @staticmethod
    def _key(p: np.ndarray, v: np.ndarray) -> bytes:
        return np.ascontiguousarray(p[:, :2]).tobytes() + np.ascontiguousarray(v[:, :2]).tobytes()

    def predict(self, positions_m: np.ndarray, velocities_mps: np.ndarray,
                t_col_s: np.ndarray) -> TablePrediction:
        try:
            rows = np.array([self._rows[self._key(p, v)]
                             for p, v in zip(positions_m, velocities_mps, strict=True)], int)
        except KeyError:
            raise ValueError("positions_m: an encounter that is not in the data set (the "
                             "optimum is only known for its exact states)") from None
        bp = self._pred.bp_params
        return TablePrediction(*(x[rows] for x in (self._pred.strategy, self._pred.t2_s,
                                                   self._pred.attribute)),
                               None if bp is None else bp[rows])


def same_encounters(table: Encounters, other: Encounters) -> bool:
    """True when two tables hold the same encounters (ids and states, bit for bit), so that
    models trained on either data set see ``table`` as unseen test rows."""
    return (len(table) == len(other) and np.array_equal(table.ids, other.ids)
            and np.array_equal(table.positions_m, other.positions_m)
            and np.array_equal(table.velocities_mps, other.velocities_mps))
