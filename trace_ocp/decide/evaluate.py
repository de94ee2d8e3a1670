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
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.dataset import BUMP, DEFAULT_STRATEGIES, LABEL_CODES
from trace_ocp.decide.decide import (
    BUMP_PARAMS,
    CODE_NAME,
    NO_MANEUVER,
    DecisionBatch,
    DecisionModel,
    bump_prediction,
    decide_batch,
)
from trace_ocp.encounter import ANGLE_EDGES_DEG, angle_bin
from trace_ocp.files import save_figure
from trace_ocp.maneuvers.waypoints import bump_bounds

# The paper's numbers (Tables 5 and 6, §5.4); Table 7's entries are not in the converted text.
PAPER_CV_ACCURACY_PCT = {"classifier": 87.6, "sc_t2": 91.6, "sc_delta_v": 96.4, "dc_t2": 94.9,
                         "dc_phi": 97.4}
PAPER_TEST_ACCURACY_PCT = {"classifier": 87.5, "sc_t2": 90.7, "sc_delta_v": 97.6,
                           "dc_t2": 96.2, "dc_phi": 94.7}
PAPER_MODELS = {"classifier": "ensemble bagged tree", "sc_t2": "NN, 3 hidden neurons",
                "sc_delta_v": "Kriging, exp. kernel", "dc_t2": "NN, 20 hidden neurons",
                "dc_phi": "Kriging, linear kernel"}
# §5.4: 20 of the 425 test encounters failed (min separation < 1.5 m).
PAPER_CLOSED_LOOP = {"success_pct": 100.0 * (425 - 20) / 425, "median_energy_increase_pct": "< 1"}
# Issue #9's targets for the closed loop.
TARGETS = {"success_pct": 99.5, "safe_pct": 97.0, "median_energy_increase_pct": 0.1,
           "p90_regret_pp": 0.05}
# σ of the position (m) and velocity (m/s) noise levels of the robustness study (issue #9).
NOISE_LEVELS = ((0.1, 0.1), (0.3, 0.3))


# ----------------------------------------------------------------------------------------------
# Test encounters and the data set's optimum as a decision
# ----------------------------------------------------------------------------------------------

# The bump (BP): its data-set parameter columns are bp_<name>, in
# trace_ocp.maneuvers.bump.PARAM_NAMES
# order.
BP = BUMP
BP_PARAM_NAMES = BUMP_PARAMS


@dataclass(frozen=True, eq=False)
class Encounters:
    """Encounters of a data-set split in designation order: positions, velocities (N, 2, 2);
    the label and the optimum of each labelled strategy (``strategies``: SC/DC, SC/DC/AC, with
    or without BP; attributes in SI) with its energy increase.

    The bump (BP among ``strategies``): ``bump_params`` (N, 4) its optimum
    (:data:`BP_PARAM_NAMES`, NaN where the data set has none); its ``t2_s`` entry is the
    bump's fixed start, its ``attribute`` entry the lateral offset (m). None without BP."""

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

    def __post_init__(self) -> None:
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
                          None if self.bump_params is None else self.bump_params[rows])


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
        bump_params=bump_params)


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


# ----------------------------------------------------------------------------------------------
# Accuracy (Tables 5–7)
# ----------------------------------------------------------------------------------------------

# Table rows: our output name, the paper's key, the strategy whose feasible rows are scored.
ACCURACY_ROWS = (("strategy", "classifier", None), ("sc_t2_s", "sc_t2", "SC"),
                 ("sc_delta_v_mps", "sc_delta_v", "SC"), ("dc_t2_s", "dc_t2", "DC"),
                 ("dc_phi_rad", "dc_phi", "DC"))
# The AC rows of a three-strategy model set (the paper has no AC models).
AC_ACCURACY_ROWS = (("ac_t2_s", "ac_t2", "AC"), ("ac_psi_rad", "ac_psi", "AC"))
# The bump's rows (the paper has no bump): bp_<parameter>, scored against its box width.
BP_ACCURACY_ROWS = tuple((f"bp_{name}", f"bp_{name}", BP) for name in BP_PARAM_NAMES)


def _bump_prediction(pred: Any, n: int) -> np.ndarray:
    """The models' ``bp_params`` (n, 4) (:func:`trace_ocp.decide.decide.bump_prediction`), finite
    on every row (``ValueError`` naming the field)."""
    x = bump_prediction(pred, n)
    if not np.all(np.isfinite(x)):
        raise ValueError("models: bp_params must be finite")
    return x


def accuracy_tables(table: Encounters, models: Any,
                    config: TraceConfig = DEFAULT_CONFIG) -> dict[str, Any]:
    """Tables 5–7 on ``table``: per output the selected model, its CV score (from the models'
    manifest), its test accuracy (measured here, SPEC.md §2, margin off, clipped to the
    bounds as flown) and the paper's numbers; the confusion matrix; what the wrong classes
    cost."""
    from trace_ocp.encounter import detect_batch
    from trace_ocp.learn.selection import confusion, spec_accuracy, strategy_costs
    from trace_ocp.learn.zoo import ATTRIBUTE_OUTPUT

    p, v = table.positions_m, table.velocities_mps
    det = detect_batch(p[:, 0], v[:, 0], p[:, 1], v[:, 1], d_col=config.d_col_m,
                       horizon_s=config.horizon_s)
    strategies = tuple(getattr(models, "strategies", DEFAULT_STRATEGIES))
    if "AC" in strategies:
        from trace_ocp.scenario import lift_states

        p, v = lift_states(p, v)
    missing = [s for s in strategies if s not in table.strategies]
    if missing:
        raise ValueError(f"models: choose {missing}, which the data set does not label "
                         f"(its strategies: {list(table.strategies)})")
    pred = models.with_margin(None).predict(p, v, det.t_col)
    waypoint = tuple(s for s in strategies if s != BP)
    target = {f"{s.lower()}_t2_s": table.t2_s[s] for s in waypoint}
    target |= {ATTRIBUTE_OUTPUT[s]: table.attribute[s] for s in waypoint}
    predicted = {name: getattr(pred, name) for name in target}
    # The bump's parameters: the columns of bp_params, scored as the outputs of those names
    # (their ACCURACY_RANGE is the width of the box).
    if BP in strategies:
        bp_pred = _bump_prediction(pred, len(table))
        for k, (name, _, _) in enumerate(BP_ACCURACY_ROWS):
            target[name], predicted[name] = table.bump_params[:, k], bp_pred[:, k]
    outputs = models.manifest.get("outputs", {})
    rows = []
    for name, paper_key, strategy in (ACCURACY_ROWS
                                      + (AC_ACCURACY_ROWS if "AC" in strategies else ())
                                      + (BP_ACCURACY_ROWS if BP in strategies else ())):
        sel = outputs.get(name, {})
        if strategy is None:
            test = 100.0 * float(np.mean(pred.strategy == table.label))
            cv = sel.get("cv_accuracy_pct", sel.get("cv_score_pct"))
            n = len(table)
        else:
            ok = table.feasible[strategy]
            # None (not NaN) where no test encounter has that strategy feasible to score.
            test = (spec_accuracy(name, target[name][ok], predicted[name][ok]) if ok.any()
                    else None)
            cv = sel.get("cv_score_pct")
            n = int(ok.sum())
        rows.append({"output": name, "model": sel.get("candidate"), "family": sel.get("family"),
                     "feature_set": sel.get("feature_set"), "cv_accuracy_pct": cv,
                     "test_accuracy_pct": test, "n_test": n,
                     "paper_model": PAPER_MODELS.get(paper_key),
                     "paper_cv_accuracy_pct": PAPER_CV_ACCURACY_PCT.get(paper_key),
                     "paper_test_accuracy_pct": PAPER_TEST_ACCURACY_PCT.get(paper_key)})
    cols = {"label_code": table.label}
    for s in strategies:
        cols[f"{s.lower()}_feasible"] = table.feasible[s]
        cols[f"{s.lower()}_energy_increase_pct"] = table.energy_increase_pct[s]
    names = ", ".join(strategies)
    return {"rows": rows, "confusion": confusion(pred.strategy, table.label, strategies),
            "confusion_layout": f"rows: data-set label ({names}); columns: prediction ({names})",
            "strategies": list(strategies),
            "strategy_costs": strategy_costs(np.asarray(pred.strategy, dtype=np.int64), cols,
                                             strategies)}


# ----------------------------------------------------------------------------------------------
# Views, reciprocity, agreement
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Views:
    """What each UAV sees of the other: (N, 2, dim) observed states of UAV 2 (as UAV 1 sees it)
    and of UAV 1 (as UAV 2 sees it), stacked [seen by 1, seen by 2]."""

    other_positions_m: np.ndarray
    other_velocities_mps: np.ndarray


def noisy_views(positions_m: np.ndarray, velocities_mps: np.ndarray, sigma_position_m: float,
                sigma_velocity_mps: float, seed: int) -> Views:
    """Each UAV sees the other's state with its own independent Gaussian noise (σ per axis);
    σ = 0 gives the exact states."""
    for name, s in (("sigma_position_m", sigma_position_m),
                    ("sigma_velocity_mps", sigma_velocity_mps)):
        if not (math.isfinite(s) and s >= 0):
            raise ValueError(f"{name}: must be finite and >= 0, got {s!r}")
    rng = np.random.default_rng(seed)
    seen_p = positions_m[:, ::-1].copy()
    seen_v = velocities_mps[:, ::-1].copy()
    noise_p = rng.standard_normal(seen_p.shape)
    noise_v = rng.standard_normal(seen_v.shape)
    if sigma_position_m > 0:
        seen_p = seen_p + sigma_position_m * noise_p
    if sigma_velocity_mps > 0:
        seen_v = seen_v + sigma_velocity_mps * noise_v
    return Views(seen_p, seen_v)


def decide_views(positions_m: np.ndarray, velocities_mps: np.ndarray, views: Views,
                 models: DecisionModel, config: TraceConfig = DEFAULT_CONFIG,
                 policy: Any = None) -> tuple[DecisionBatch, DecisionBatch]:
    """Both UAVs of N encounters decide from their own views: (UAV 1's, UAV 2's) decisions.

    Two calls of the same shape, so that a batched model computes each row the same way."""
    from trace_ocp.decide.decide import PAPER_POLICY

    policy = PAPER_POLICY if policy is None else policy
    first = decide_batch(positions_m[:, 0], velocities_mps[:, 0], views.other_positions_m[:, 0],
                         views.other_velocities_mps[:, 0], models, config, policy)
    second = decide_batch(positions_m[:, 1], velocities_mps[:, 1],
                          views.other_positions_m[:, 1], views.other_velocities_mps[:, 1],
                          models, config, policy)
    return first, second


def _same(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Bitwise equality per row (NaN equals NaN; -0.0 differs from 0.0)."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    av = a.view(np.uint64).reshape(a.shape[0], -1)
    bv = b.view(np.uint64).reshape(b.shape[0], -1)
    return np.all(av == bv, axis=1)


def reciprocity(first: DecisionBatch, second: DecisionBatch) -> dict[str, np.ndarray]:
    """Per encounter, bit for bit: complementary roles, same strategy, t2, attribute, knot
    times, bump parameters, and each UAV's plan of the other (waypoints, bump offset) equal to
    the other's own plan. (N,) bools."""
    checks = {
        "roles_complementary": first.own_is_a != second.own_is_a,
        "strategy": first.strategy == second.strategy,
        "t2": _same(first.t2_s, second.t2_s),
        "attribute": _same(first.attribute, second.attribute),
        "t_col": _same(first.detection.t_col, second.detection.t_col),
        "times": _same(first.times_s, second.times_s),
        "plans": _same(first.waypoints_m, second.other_waypoints_m)
        & _same(second.waypoints_m, first.other_waypoints_m),
        "bump": _same(first.bump_params, second.bump_params),
        "bump_plans": _same(first.bump_offset_m, second.other_bump_offset_m)
        & _same(second.bump_offset_m, first.other_bump_offset_m),
    }
    checks["all"] = np.logical_and.reduce(list(checks.values()))
    return checks


def agreement(first: DecisionBatch, second: DecisionBatch) -> dict[str, Any]:
    """How the two UAVs' decisions differ: roles (both A or both B), maneuver or not, strategy,
    and for the same strategy the largest t2 and attribute differences."""
    same_role = first.own_is_a == second.own_is_a
    man = first.maneuvering != second.maneuvering
    both = first.maneuvering & second.maneuvering
    strat = both & (first.strategy != second.strategy)
    same = both & (first.strategy == second.strategy)
    d_t2 = np.abs(first.t2_s - second.t2_s)[same]
    d_attr = {name: np.abs(first.attribute - second.attribute)[same & (first.strategy == c)]
              for c, name in CODE_NAME.items()}
    both_bump = same & first.bumping
    d_bump = {name: np.abs(first.bump_params[:, k] - second.bump_params[:, k])[both_bump]
              for k, name in enumerate(BP_PARAM_NAMES)}
    n = len(first)
    differ = same_role | man | strat

    def pct(x: np.ndarray) -> float:
        return 100.0 * float(np.count_nonzero(x)) / n

    return {
        "n": n, "role_conflict_pct": pct(same_role), "maneuver_disagree_pct": pct(man),
        "strategy_disagree_pct": pct(strat), "any_discrete_disagree_pct": pct(differ),
        "t2_abs_diff_s": _quantiles(d_t2),
        "attribute_abs_diff": {k: _quantiles(v) for k, v in d_attr.items()},
        "bump_abs_diff": {k: _quantiles(v) for k, v in d_bump.items()},
        "rows": {"role_conflict": same_role, "maneuver": man, "strategy": strat},
    }


def _quantiles(x: np.ndarray) -> dict[str, float | None]:
    if x.size == 0:
        return {"median": None, "p90": None, "max": None}
    return {"median": float(np.median(x)), "p90": float(np.percentile(x, 90)),
            "max": float(np.max(x))}


def exact_views(positions_m: np.ndarray, velocities_mps: np.ndarray) -> Views:
    """Each UAV sees the other exactly."""
    return Views(positions_m[:, ::-1].copy(), velocities_mps[:, ::-1].copy())


def transformed(positions_m: np.ndarray, velocities_mps: np.ndarray, kind: str, seed: int = 0
                ) -> tuple[np.ndarray, np.ndarray]:
    """Copies of N encounters (N, 2, 2): 'swapped' (the two UAVs listed in the other order),
    'rotated' (each turned about the origin by its own random angle and shifted by up to
    100 m, seeded), 'rotated90' (turned by k·90°, exact in floating point, so exact ties stay
    exact), 'mirrored' (y → −y: the designation flips)."""
    p, v = np.array(positions_m, dtype=float), np.array(velocities_mps, dtype=float)
    if kind == "swapped":
        return p[:, ::-1].copy(), v[:, ::-1].copy()
    if kind == "mirrored":
        flip = np.array([1.0, -1.0])
        return p * flip + 0.0, v * flip + 0.0
    rng = np.random.default_rng(seed)
    if kind == "rotated90":
        k = rng.integers(1, 4, size=p.shape[0])
        for _ in range(3):
            turn = k > 0
            p[turn] = np.stack([-p[turn][..., 1], p[turn][..., 0]], axis=-1) + 0.0
            v[turn] = np.stack([-v[turn][..., 1], v[turn][..., 0]], axis=-1) + 0.0
            k = k - 1
        return p, v
    if kind == "rotated":
        angle = rng.uniform(0.0, 2.0 * np.pi, size=p.shape[0])
        shift = rng.uniform(-100.0, 100.0, size=(p.shape[0], 1, 2))
        c, s_ = np.cos(angle)[:, None], np.sin(angle)[:, None]

        def turn(x: np.ndarray) -> np.ndarray:
            return np.stack([c * x[..., 0] - s_ * x[..., 1], s_ * x[..., 0] + c * x[..., 1]], -1)

        return turn(p) + shift, turn(v)
    raise ValueError(f"kind: must be swapped, mirrored, rotated or rotated90, got {kind!r}")


def tie_encounters() -> tuple[np.ndarray, np.ndarray]:
    """Adversarial ties of the designation and SC rules (SPEC.md §2), all colliding at about
    t = 5 s: exactly opposite headings (head-on, offset or not), equal headings (overtaking),
    equal speeds (crossing, head-on), each also turned by 90°, 180° and 270° (exact) and
    mirrored, and listed in both orders. Returns (M, 2, 2) positions and velocities."""
    def meeting(v1: tuple[float, float], v2: tuple[float, float],
                offset: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        v = np.array([v1, v2], dtype=float)
        p = -5.0 * v + np.array([[0.0, 0.0], offset])
        return p, v

    base = [meeting((4.0, 0.0), (-4.0, 0.0), (0.0, 0.5)),      # head-on, equal speeds
            meeting((4.0, 0.0), (-4.0, 0.0), (0.0, 0.0)),      # head-on, on one line
            meeting((6.0, 0.0), (-2.5, 0.0), (0.0, -0.75)),    # head-on, unequal speeds
            meeting((6.0, 0.0), (3.0, 0.0), (0.0, 0.5)),       # overtaking, equal headings
            meeting((5.0, 0.0), (0.0, 5.0), (0.0, 0.0)),       # crossing, equal speeds
            meeting((3.0, 4.0), (-4.0, 3.0), (0.25, 0.0)),     # crossing, equal speeds (5 m/s)
            meeting((5.0, 0.0), (-3.0, 4.0), (0.0, 0.0))]      # 127°, equal speeds
    p = np.stack([b[0] for b in base])
    v = np.stack([b[1] for b in base])
    copies_p, copies_v = [p], [v]
    for _ in range(3):
        q, w = copies_p[-1], copies_v[-1]
        copies_p.append(np.stack([-q[..., 1], q[..., 0]], axis=-1) + 0.0)
        copies_v.append(np.stack([-w[..., 1], w[..., 0]], axis=-1) + 0.0)
    p, v = np.concatenate(copies_p), np.concatenate(copies_v)
    mp, mv = transformed(p, v, "mirrored")
    p, v = np.concatenate([p, mp]), np.concatenate([v, mv])
    return np.concatenate([p, p[:, ::-1]]), np.concatenate([v, v[:, ::-1]])


def reciprocity_report(positions_m: np.ndarray, velocities_mps: np.ndarray, models: DecisionModel,
                       config: TraceConfig = DEFAULT_CONFIG, policy: Any = None,
                       seed: int = 0) -> dict[str, Any]:
    """Reciprocity (bit for bit) of the encounters as given and of their swapped, rotated,
    rotated-by-90° and mirrored copies, and of :func:`tie_encounters`: the % of encounters
    that pass every check, per set, and the failing checks."""
    from trace_ocp.decide.decide import PAPER_POLICY

    policy = PAPER_POLICY if policy is None else policy
    sets = {"as given": (positions_m, velocities_mps)}
    for kind in ("swapped", "rotated", "rotated90", "mirrored"):
        sets[kind] = transformed(positions_m, velocities_mps, kind, seed)
    sets["ties"] = tie_encounters()
    out = {}
    for name, (p, v) in sets.items():
        first, second = decide_views(p, v, exact_views(p, v), models, config, policy)
        checks = reciprocity(first, second)
        out[name] = {"n": int(p.shape[0]), "pass_pct": 100.0 * float(checks["all"].mean()),
                     "maneuvering": int(first.maneuvering.sum()),
                     "failed_checks": {k: int((~c).sum()) for k, c in checks.items()
                                       if k != "all" and not c.all()}}
    return out


# ----------------------------------------------------------------------------------------------
# Closed loop
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class ClosedLoop:
    """Executed outcome of N encounters flown on the two UAVs' own decisions; (N,) arrays."""

    table: Encounters
    first: DecisionBatch
    second: DecisionBatch
    min_separation_m: np.ndarray
    energy_increase_pct: np.ndarray
    lost_control: np.ndarray
    max_speed_mps: np.ndarray

    @property
    def success(self) -> np.ndarray:
        """Executed separation ≥ d_col and both UAVs in control (SPEC.md §2 "Success")."""
        return (self.min_separation_m >= DEFAULT_CONFIG.d_col_m) & ~self.lost_control

    @property
    def regret_pp(self) -> np.ndarray:
        """Energy increase minus the data set's optimum, percentage points."""
        return self.energy_increase_pct - self.table.optimum_energy_increase_pct


def closed_loop(table: Encounters, models: DecisionModel, config: TraceConfig = DEFAULT_CONFIG,
                *, sigma_position_m: float = 0.0, sigma_velocity_mps: float = 0.0,
                seed: int = 0, policy: Any = None) -> ClosedLoop:
    """Decide (each UAV from its own, possibly noisy, view) and fly all encounters at once."""
    from trace_ocp.decide.decide import fly_decisions
    from trace_ocp.sim.flight import energy_increase_pct

    views = noisy_views(table.positions_m, table.velocities_mps, sigma_position_m,
                        sigma_velocity_mps, seed)
    first, second = decide_views(table.positions_m, table.velocities_mps, views, models, config,
                                 policy)
    flight, base = fly_decisions(first, second, config)
    energy = flight.energy_J.sum(axis=1)
    with np.errstate(invalid="ignore"):
        increase = energy_increase_pct(energy, base.energy_J.sum(axis=1))
    return ClosedLoop(table, first, second, flight.min_separation_m.copy(), increase,
                      flight.lost_control.any(axis=1), flight.max_speed_mps.max(axis=1))


def _decided_name(first: DecisionBatch, second: DecisionBatch, i: int) -> str:
    names = []
    for d in (first, second):
        code = int(d.strategy[i])
        names.append("none" if code == NO_MANEUVER else CODE_NAME[code])
    return names[0] if names[0] == names[1] else "/".join(names)


def failures(loop: ClosedLoop, config: TraceConfig = DEFAULT_CONFIG) -> list[dict[str, Any]]:
    """Every encounter with executed separation < d_col or a loss of control, with geometry."""
    t = loop.table
    out = []
    for i in np.flatnonzero(~loop.success):
        speeds = np.linalg.norm(t.velocities_mps[i], axis=1)
        out.append({
            "id": int(t.ids[i]), "approach_angle_deg": float(t.approach_angle_deg[i]),
            "speed_a_mps": float(speeds[0]), "speed_b_mps": float(speeds[1]),
            "label": CODE_NAME[int(t.label[i])],
            **{f"{s.lower()}_feasible": bool(t.feasible[s][i]) for s in t.strategies},
            "decided": _decided_name(loop.first, loop.second, i),
            "t2_s": [float(loop.first.t2_s[i]), float(loop.second.t2_s[i])],
            "attribute": [float(loop.first.attribute[i]), float(loop.second.attribute[i])],
            "optimum_attribute": float(t.attribute[CODE_NAME[int(t.label[i])]][i]),
            "min_separation_m": float(loop.min_separation_m[i]),
            "lost_control": bool(loop.lost_control[i]),
            "positions_m": t.positions_m[i].tolist(),
            "velocities_mps": t.velocities_mps[i].tolist(),
        })
    return out


def loop_summary(loop: ClosedLoop, config: TraceConfig = DEFAULT_CONFIG) -> dict[str, Any]:
    """The closed-loop figures against the targets; JSON-ready."""
    n = len(loop.table)
    # ≥ d_safe as labels.py counts it (up to feasibility_tol_m): the data set's optima fly at
    # d_safe to a micrometre, and a verdict must not flip on that.
    safe = (loop.min_separation_m >= config.separation_limit_m) & ~loop.lost_control
    inc = loop.energy_increase_pct
    regret = loop.regret_pp
    finite = np.isfinite(regret)
    by_strategy = {}
    for code, name in CODE_NAME.items():
        rows = (loop.first.strategy == code) & (loop.second.strategy == code)
        by_strategy[name] = {"n": int(rows.sum()),
                             "median_energy_increase_pct": _median(inc[rows])}
    return {
        "n": n,
        "success_pct": 100.0 * float(loop.success.mean()),
        "n_failures": int(n - loop.success.sum()),
        "safe_pct": 100.0 * float(safe.mean()),
        "lost_control": int(loop.lost_control.sum()),
        "median_min_separation_m": float(np.median(loop.min_separation_m)),
        "median_energy_increase_pct": _median(inc),
        "p90_energy_increase_pct": float(np.percentile(inc, 90)),
        "median_regret_pp": float(np.median(regret[finite])),
        "p90_regret_pp": float(np.percentile(regret[finite], 90)),
        "max_regret_pp": float(np.max(regret[finite])),
        "by_strategy": by_strategy,
        "strategy_disagreements": int(np.count_nonzero(loop.first.strategy
                                                       != loop.second.strategy)),
    }


def _median(x: np.ndarray) -> float | None:
    return float(np.median(x)) if x.size else None


def meets_targets(summary: dict[str, Any]) -> dict[str, bool]:
    return {"success_pct": summary["success_pct"] >= TARGETS["success_pct"],
            "safe_pct": summary["safe_pct"] >= TARGETS["safe_pct"],
            "median_energy_increase_pct":
                summary["median_energy_increase_pct"] < TARGETS["median_energy_increase_pct"],
            "p90_regret_pp": summary["p90_regret_pp"] < TARGETS["p90_regret_pp"]}


# ----------------------------------------------------------------------------------------------
# Plots
# ----------------------------------------------------------------------------------------------

def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_closed_loop(loop: ClosedLoop, reference: ClosedLoop | None, path: str | Path,
                     config: TraceConfig = DEFAULT_CONFIG) -> Path:
    """Fig. 18 of the paper, extended: energy increase by decided strategy and by approach-angle
    range (Fig. 10's bins), executed minimum separation, and the regret distribution."""
    plt = _plt()
    fig, axes = plt.subplots(1, 4, figsize=(18, 4.6))
    inc = loop.energy_increase_pct
    groups, names = [inc[np.isfinite(inc)]], ["all"]
    for code, name in CODE_NAME.items():
        rows = (loop.first.strategy == code) & (loop.second.strategy == code) & np.isfinite(inc)
        if name not in loop.table.strategies and not rows.any():
            continue  # a strategy neither labelled nor flown (AC, BP of an SC/DC data set)
        groups.append(inc[rows])
        names.append(f"{name} ({rows.sum()})")
    axes[0].boxplot(groups, tick_labels=names, showfliers=True)
    axes[0].set_ylabel("energy increase (%)")
    axes[0].set_yscale("symlog", linthresh=0.1)
    axes[0].set_title("energy increase by strategy")
    bins = angle_bin(loop.table.approach_angle_deg)
    edges = ANGLE_EDGES_DEG
    groups = [inc[(bins == b) & np.isfinite(inc)] for b in range(len(edges) - 1)]
    axes[1].boxplot(groups, tick_labels=[f"{edges[b]:.0f}-{edges[b + 1]:.0f}°"
                                         for b in range(len(edges) - 1)])
    axes[1].set_yscale("symlog", linthresh=0.1)
    axes[1].set_title("energy increase by approach angle")
    sep = [loop.min_separation_m]
    labels = ["learned"]
    if reference is not None:
        sep.append(reference.min_separation_m)
        labels.append("data-set optimum")
    axes[2].boxplot(sep, tick_labels=labels)
    axes[2].axhline(config.d_col_m, color="tab:purple", label=f"d_col {config.d_col_m} m")
    axes[2].axhline(config.d_safe_m, color="tab:orange", ls="--",
                    label=f"d_safe {config.d_safe_m} m")
    axes[2].set_ylabel("executed minimum separation (m)")
    axes[2].legend(fontsize=8)
    axes[2].set_title("minimum separation")
    regret = loop.regret_pp[np.isfinite(loop.regret_pp)]
    axes[3].hist(np.clip(regret, -0.5, 1.0), bins=60, color="tab:blue")
    axes[3].axvline(np.percentile(regret, 90), color="k", ls="--",
                    label=f"90th pct {np.percentile(regret, 90):.3f} pp")
    axes[3].set_yscale("log")
    axes[3].set_xlabel("energy regret vs the data set's optimum (pp, clipped to [-0.5, 1])")
    axes[3].legend(fontsize=8)
    axes[3].set_title("regret")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    s = loop_summary(loop, config)
    fig.suptitle(f"closed loop on {s['n']} test encounters: success {s['success_pct']:.1f} %, "
                 f"≥ {config.d_safe_m} m {s['safe_pct']:.1f} %, median energy increase "
                 f"{s['median_energy_increase_pct']:.3f} %")
    fig.tight_layout()
    try:
        return save_figure(fig, path, flag="--plots", dpi=110)
    finally:
        plt.close(fig)


def plot_margin_tradeoff(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Closed-loop success and ≥ 3 m rate against the median energy increase, one point per
    margin."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.6))
    x = [r["median_energy_increase_pct"] for r in rows]
    for key, label, marker in (("success_pct", "success (≥ 1.5 m)", "o"),
                               ("safe_pct", "≥ 3.0 m", "s")):
        ax.plot(x, [r[key] for r in rows], marker=marker, label=label)
    for r in rows:
        ax.annotate(f"{r['margin']:g}", (r["median_energy_increase_pct"], r["safe_pct"]),
                    textcoords="offset points", xytext=(4, -10), fontsize=7)
    ax.axhline(TARGETS["success_pct"], color="tab:blue", ls=":", lw=0.8)
    ax.axhline(TARGETS["safe_pct"], color="tab:orange", ls=":", lw=0.8)
    ax.axvline(TARGETS["median_energy_increase_pct"], color="0.5", ls=":", lw=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("median energy increase (%, log scale)")
    ax.set_ylabel("test encounters (%)")
    ax.set_title("safety margin trade-off (labels: margin)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    try:
        return save_figure(fig, path, flag="--plots", dpi=110)
    finally:
        plt.close(fig)


def plot_noise(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Closed-loop success and the two UAVs' disagreement against the sensing noise, per
    decision policy."""
    plt = _plt()
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    levels = list(dict.fromkeys(tuple(r["noise"]) for r in rows))
    fig, axes = plt.subplots(1, 2, figsize=(15, 5.0))
    width = 0.8 / len(policies)
    x = np.arange(len(levels))
    for k, name in enumerate(policies):
        mine = [next(r for r in rows if r["policy"] == name and tuple(r["noise"]) == lv)
                for lv in levels]
        axes[0].bar(x + k * width, [r["success_pct"] for r in mine], width, label=name)
        axes[1].bar(x + k * width, [r["any_discrete_disagree_pct"] for r in mine], width,
                    label=name)
    for ax, title in ((axes[0], "closed-loop success (≥ 1.5 m), %"),
                      (axes[1], "two UAVs decide differently (role, maneuver or strategy), %")):
        ax.set_xticks(x + width * (len(policies) - 1) / 2,
                      [f"sigma {lv[0]:g} m, {lv[1]:g} m/s" for lv in levels])
        ax.set_title(title, fontsize=10)
        ax.grid(True, axis="y", alpha=0.3)
    axes[0].set_ylim(min(r["success_pct"] for r in rows) - 5, 100.5)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    try:
        return save_figure(fig, path, flag="--plots", dpi=110)
    finally:
        plt.close(fig)


# ----------------------------------------------------------------------------------------------
# The whole evaluation (`python -m trace_ocp evaluate`)
# ----------------------------------------------------------------------------------------------

# Safety-margin quantiles of the trade-off sweep (None: no margin).
MARGIN_SWEEP = (None, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.96, 0.97, 0.98, 0.99, 1.0)
NOISE_SEEDS = (0, 1, 2)


SAVED_MARGIN = "saved"


def _policies() -> dict[str, tuple[Any, Any]]:
    """Decision policies of the noise study: name → (policy, margin quantile or the models'
    saved one)."""
    from trace_ocp.decide.decide import PAPER_POLICY, ROBUST_POLICY, DecisionPolicy

    d_safe = DEFAULT_CONFIG.d_safe_m
    wide = DecisionPolicy(detection_radius_m=2.0 * d_safe, allow_sc=False)
    return {"paper": (PAPER_POLICY, SAVED_MARGIN),
            "radius d_safe": (DecisionPolicy(detection_radius_m=d_safe), SAVED_MARGIN),
            "radius d_safe, SC only if p_dc <= 0.05": (
                DecisionPolicy(detection_radius_m=d_safe, sc_max_p_dc=0.05), SAVED_MARGIN),
            "robust (radius d_safe, DC only)": (ROBUST_POLICY, SAVED_MARGIN),
            "radius 2 d_safe, DC only": (wide, SAVED_MARGIN),
            "radius 2 d_safe, DC only, margin q 0.99": (wide, 0.99)}


def noise_study(table: Encounters, models: Any, config: TraceConfig = DEFAULT_CONFIG,
                seeds: Sequence[int] = NOISE_SEEDS, progress: Any = None) -> list[dict[str, Any]]:
    """Per decision policy and noise level: disagreement and closed loop, averaged over the
    seeds (each seed draws both UAVs' noise afresh)."""
    rows = []
    for name, (policy, q) in _policies().items():
        m = models if q == SAVED_MARGIN else models.with_margin(q)
        for level in ((0.0, 0.0), *NOISE_LEVELS):
            per_seed = []
            for seed in (seeds if level != (0.0, 0.0) else seeds[:1]):
                loop = closed_loop(table, m, config, sigma_position_m=level[0],
                                   sigma_velocity_mps=level[1], seed=seed, policy=policy)
                a = agreement(loop.first, loop.second)
                fail = ~loop.success
                split = a["rows"]["maneuver"] | a["rows"]["strategy"]
                per_seed.append(loop_summary(loop, config) | {
                    k: a[k] for k in ("role_conflict_pct", "maneuver_disagree_pct",
                                      "strategy_disagree_pct", "any_discrete_disagree_pct")} | {
                    "failures_maneuver_or_strategy_differ": int((fail & split).sum()),
                    "failures_same_strategy": int((fail & ~split).sum())})
                if progress is not None:
                    progress.update(1)
            keys = ("success_pct", "safe_pct", "median_energy_increase_pct", "p90_regret_pp",
                    "role_conflict_pct", "maneuver_disagree_pct", "strategy_disagree_pct",
                    "any_discrete_disagree_pct", "failures_maneuver_or_strategy_differ",
                    "failures_same_strategy")
            rows.append({"policy": name, "noise": level, "seeds": len(per_seed),
                         **{k: float(np.mean([r[k] for r in per_seed])) for k in keys},
                         "min_success_pct": float(min(r["success_pct"] for r in per_seed))})
    return rows


def margin_sweep(table: Encounters, models: Any, config: TraceConfig = DEFAULT_CONFIG,
                 quantiles: Sequence[float | None] = MARGIN_SWEEP, progress: Any = None
                 ) -> list[dict[str, Any]]:
    """The closed loop (exact views, paper policy) for each safety-margin quantile."""
    rows = []
    for q in quantiles:
        m = models.with_margin(q)
        s = loop_summary(closed_loop(table, m, config), config)
        rows.append({"margin": q if q is not None else 0.0, "quantile": q,
                     "margins": dict(m.margins), **{k: s[k] for k in (
                         "success_pct", "safe_pct", "median_energy_increase_pct",
                         "p90_regret_pp", "n_failures")}})
        if progress is not None:
            progress.update(1)
    return rows


def run_evaluation(models: Any, columns: dict[str, np.ndarray], provenance: dict[str, Any],
                   config: TraceConfig = DEFAULT_CONFIG, *, plots: str | Path | None = None,
                   seeds: Sequence[int] = NOISE_SEEDS, progress: bool = True,
                   baselines: Sequence[str] = (), against: Any = None) -> dict[str, Any]:
    """Everything of ``python -m trace_ocp evaluate`` on the test split; JSON-ready.
    ``baselines`` (e.g. ``("orca",)``) adds :func:`baseline_comparison` on the same split;
    ``against`` (other models, e.g. the SC/DC ones) adds :func:`strategy_comparison`."""
    from tqdm import tqdm

    table = encounters(columns, "test")
    check_baselines(baselines)
    n_steps = (5 if baselines else 4) + (1 if against is not None else 0) + len(MARGIN_SWEEP) \
        + len(_policies()) * (1 + len(NOISE_LEVELS) * len(seeds))
    bar = tqdm(total=n_steps, desc="evaluate", unit="step", disable=not progress)
    tables = accuracy_tables(table, models, config)
    bar.update(1)
    loop = closed_loop(table, models, config)
    reference = closed_loop(table, DatasetOptimum(table), config)
    bar.update(1)
    recip = reciprocity_report(table.positions_m, table.velocities_mps, models, config)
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
        "closed_loop_by_angle": _by_angle(loop),
        "dataset_optimum": loop_summary(reference, config),
        "failures": failures(loop, config),
        "reciprocity": recip,
        "margin_sweep": sweep,
        "noise": noise,
    }
    if baselines:
        result["baselines"] = baseline_comparison(table, models, config, baselines,
                                                  against=against)
        bar.update(1)
    if against is not None:
        result["comparison"] = strategy_comparison(table, models, against, config)
        bar.update(1)
    if plots is not None:
        out = Path(plots)
        try:
            out.mkdir(parents=True, exist_ok=True)
            result["plots"] = [str(plot_closed_loop(loop, reference, out / "closed_loop.png",
                                                    config)),
                               str(plot_margin_tradeoff(sweep, out / "margin_tradeoff.png")),
                               str(plot_noise(noise, out / "noise.png"))]
            if baselines:
                result["plots"].append(str(plot_baselines(result["baselines"],
                                                          out / "baselines.png")))
            if against is not None:
                result["plots"].append(str(plot_comparison(result["comparison"],
                                                           out / "three_vs_two.png")))
        except OSError as exc:
            raise ValueError(f"--plots: cannot write {out}: {exc.strerror}") from None
    bar.update(1)
    bar.close()
    return result


# ----------------------------------------------------------------------------------------------
# Three strategies against two (issue #12): what the third option buys
# ----------------------------------------------------------------------------------------------

def same_encounters(table: Encounters, other: Encounters) -> bool:
    """True when two tables hold the same encounters (ids and states, bit for bit), so that
    models trained on either data set see ``table`` as unseen test rows."""
    return (len(table) == len(other) and np.array_equal(table.ids, other.ids)
            and np.array_equal(table.positions_m, other.positions_m)
            and np.array_equal(table.velocities_mps, other.velocities_mps))


def comparison_row(loop: ClosedLoop, config: TraceConfig = DEFAULT_CONFIG,
                   rows: np.ndarray | None = None) -> dict[str, Any]:
    """One decision's figures in the comparison on ``rows`` (None: all): success = flown
    feasible (≥ d_safe and ≤ V_max, labels.py's rule, in control), the ≥ 3.0 m and
    collision-free rates, the energy increase and the regret against the table's optimum, and
    the strategies flown (both UAVs)."""
    from trace_ocp.labels import feasible

    rows = np.arange(len(loop.table)) if rows is None else rows
    n = int(rows.size)
    lost = loop.lost_control[rows]
    sep = loop.min_separation_m[rows]
    inc = loop.energy_increase_pct[rows]
    ok = feasible(inc, sep, loop.max_speed_mps[rows], config) & ~lost
    safe = (sep >= config.separation_limit_m) & ~lost
    regret = loop.regret_pp[rows]
    finite = np.isfinite(regret)
    first, second = loop.first.strategy[rows], loop.second.strategy[rows]
    flown = {name: int(np.sum((first == c) & (second == c))) for c, name in CODE_NAME.items()}
    return {"n": n, "success_pct": 100.0 * float(ok.mean()), "n_success": int(ok.sum()),
            "safe_pct": 100.0 * float(safe.mean()),
            "collision_free_pct": 100.0 * float(loop.success[rows].mean()),
            "median_energy_increase_pct": _median(inc[np.isfinite(inc)]),
            "p90_energy_increase_pct": float(np.percentile(inc[np.isfinite(inc)], 90)),
            "median_regret_pp": _median(regret[finite]),
            "p90_regret_pp": float(np.percentile(regret[finite], 90)),
            "flown": flown}


def strategy_comparison(table: Encounters, models: DecisionModel, against: DecisionModel,
                        config: TraceConfig = DEFAULT_CONFIG) -> dict[str, Any]:
    """The decision of ``models`` (e.g. SC/DC/AC) against that of ``against`` (e.g. the committed
    SC/DC models) and the data set's optimum, in closed loop on the same encounters (each UAV
    from its own exact view), overall and by approach angle (Fig. 10's ranges). Regret is
    against the optimum of ``table`` (all its strategies)."""
    loops = {"learned": closed_loop(table, models, config),
             "against": closed_loop(table, against, config),
             "dataset_optimum": closed_loop(table, DatasetOptimum(table), config)}
    bins = angle_bin(table.approach_angle_deg)
    by_angle = []
    for b in range(len(ANGLE_EDGES_DEG) - 1):
        rows = np.flatnonzero(bins == b)
        entry: dict[str, Any] = {"angle_deg": [ANGLE_EDGES_DEG[b], ANGLE_EDGES_DEG[b + 1]],
                                 "n": int(rows.size)}
        for name, loop in loops.items():
            entry[name] = comparison_row(loop, config, rows) if rows.size else None
        by_angle.append(entry)
    return {"strategies": {"learned": list(getattr(models, "strategies", DEFAULT_STRATEGIES)),
                           "against": list(getattr(against, "strategies", DEFAULT_STRATEGIES)),
                           "dataset_optimum": list(table.strategies)},
            "overall": {name: comparison_row(loop, config) for name, loop in loops.items()},
            "by_angle": by_angle}


def comparison_text(comparison: dict[str, Any]) -> list[str]:
    """Console lines of :func:`strategy_comparison`."""
    names = {k: "/".join(v) for k, v in comparison["strategies"].items()}
    label = {"learned": f"learned {names['learned']}", "against": f"learned {names['against']}",
             "dataset_optimum": f"optimum {names['dataset_optimum']}"}
    lines = ["three strategies against two (closed loop, exact views; success = flown >= "
             "d_safe and <= V_max):",
             f"{'':22}{'success %':>10}{'>=3.0 m %':>10}{'median dE %':>12}{'p90 dE %':>10}"
             f"{'p90 regret pp':>14}  flown"]
    for key, row in comparison["overall"].items():
        flown = " ".join(f"{s} {n}" for s, n in row["flown"].items() if n)
        lines.append(f"{label[key]:22}{row['success_pct']:10.2f}{row['safe_pct']:10.2f}"
                     f"{_f(row['median_energy_increase_pct'], '12.4f')}"
                     f"{row['p90_energy_increase_pct']:10.4f}{row['p90_regret_pp']:14.4f}  "
                     f"{flown}")
    lines.append("by approach angle (success % / median dE %):")
    for entry in comparison["by_angle"]:
        lo, hi = entry["angle_deg"]
        cells = []
        for key in comparison["overall"]:
            r = entry[key]
            cells.append("—" if r is None else
                         f"{label[key]} {r['success_pct']:.1f} / "
                         f"{_f(r['median_energy_increase_pct'], '.4f')}")
        lines.append(f"  {lo:.0f}-{hi:.0f} deg (n={entry['n']}): " + "; ".join(cells))
    return lines


# Room below the lowest success bar of the comparison plot (percentage points).
SUCCESS_AXIS_PAD_PCT = 5.0


def plot_comparison(comparison: dict[str, Any], path: str | Path) -> Path:
    """Success and median energy increase by approach angle for the compared decisions."""
    plt = _plt()
    keys = list(comparison["overall"])
    names = {k: "/".join(v) for k, v in comparison["strategies"].items()}
    label = {"learned": f"learned {names['learned']}", "against": f"learned {names['against']}",
             "dataset_optimum": f"data-set optimum {names['dataset_optimum']}"}
    bins = comparison["by_angle"]
    x = np.arange(len(bins))
    width = 0.8 / len(keys)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for j, key in enumerate(keys):
        succ = [np.nan if b[key] is None else b[key]["success_pct"] for b in bins]
        med = [np.nan if b[key] is None or b[key]["median_energy_increase_pct"] is None
               else b[key]["median_energy_increase_pct"] for b in bins]
        axes[0].bar(x + (j - (len(keys) - 1) / 2) * width, succ, width, label=label[key])
        axes[1].bar(x + (j - (len(keys) - 1) / 2) * width, med, width, label=label[key])
    ticks = [f"{b['angle_deg'][0]:.0f}-{b['angle_deg'][1]:.0f}°\n(n={b['n']})" for b in bins]
    for ax in axes:
        ax.set_xticks(x, ticks)
        ax.set_xlabel("approach angle")
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("success: flown ≥ 3.0 m and ≤ V_max (%)")
    lo = min(min(np.nan_to_num(b[k]["success_pct"], nan=100.0) for k in keys if b[k])
             for b in bins)
    axes[0].set_ylim(max(0.0, lo - SUCCESS_AXIS_PAD_PCT), 100.0 + SUCCESS_AXIS_PAD_PCT / 10)
    axes[1].set_ylabel("median energy increase (%)")
    axes[0].legend(fontsize=8, loc="lower right")
    fig.suptitle(f"What the third strategy buys: {len(comparison['by_angle'])} angle ranges, "
                 f"{comparison['overall']['learned']['n']} test encounters")
    fig.tight_layout()
    try:
        return save_figure(fig, path, flag="--plots", dpi=110)
    finally:
        plt.close(fig)


def _by_angle(loop: ClosedLoop) -> list[dict[str, Any]]:
    bins = angle_bin(loop.table.approach_angle_deg)
    edges = ANGLE_EDGES_DEG
    out = []
    for b in range(len(edges) - 1):
        rows = bins == b
        out.append({"angle_deg": [edges[b], edges[b + 1]], "n": int(rows.sum()),
                    "success_pct": 100.0 * float(loop.success[rows].mean()),
                    "median_energy_increase_pct": _median(loop.energy_increase_pct[rows])})
    return out


def _f(x: float | None, spec: str) -> str:
    return "—" if x is None else format(x, spec)


def evaluation_text(result: dict[str, Any]) -> str:
    """The console report of ``evaluate``: Tables 5–7, the closed loop and the studies."""
    lines = ["Tables 5-6: accuracy (SPEC.md: classifier % correct; attributes 100 - MAE as % "
             "of 3 s / 5 m/s / 30 deg (phi, psi); bump parameters of their box widths)",
             f"{'output':16}{'model':24}{'CV %':>8}{'test %':>8}   {'paper model':24}"
             f"{'CV %':>7}{'test %':>8}"]
    for r in result["accuracy"]["rows"]:
        lines.append(f"{r['output']:16}{(r['model'] or '?')[:23]:24}"
                     f"{_f(r['cv_accuracy_pct'], '8.2f')}{_f(r['test_accuracy_pct'], '8.2f')}   "
                     f"{r['paper_model'] or '—':24}{_f(r['paper_cv_accuracy_pct'], '7.1f'):>7}"
                     f"{_f(r['paper_test_accuracy_pct'], '8.1f'):>8}")
    c = result["accuracy"]["confusion"]
    cost = result["accuracy"]["strategy_costs"]
    names = result["accuracy"].get("strategies", list(DEFAULT_STRATEGIES))
    matrix = "  ".join(f"{s} [{' '.join(str(x) for x in row)}]"
                       for s, row in zip(names, c, strict=True))
    lines.append(f"Table 7: confusion (rows label {'/'.join(names)}, columns predicted "
                 f"{'/'.join(names)}): {matrix}; unsafe picks "
                 f"{cost['unsafe']}, picks of an infeasible strategy {cost['infeasible_picks']}")
    s = result["closed_loop"]
    ref = result["dataset_optimum"]
    lines.append(f"closed loop, {s['n']} test encounters, each UAV from its own view "
                 f"(margin q={result['models']['margin']['quantile']}):")
    lines.append(f"{'':18}{'success %':>10}{'>=3.0 m %':>10}{'median dE %':>12}"
                 f"{'p90 regret pp':>14}")
    for name, row in (("learned", s), ("data-set optimum", ref)):
        lines.append(f"{name:18}{row['success_pct']:10.2f}{row['safe_pct']:10.2f}"
                     f"{row['median_energy_increase_pct']:12.4f}{row['p90_regret_pp']:14.4f}")
    lines.append(f"{'target':18}{TARGETS['success_pct']:10.1f}{TARGETS['safe_pct']:10.1f}"
                 f"{TARGETS['median_energy_increase_pct']:>12}{TARGETS['p90_regret_pp']:>14}")
    lines.append(f"{'paper':18}{PAPER_CLOSED_LOOP['success_pct']:10.1f}{'':10}"
                 f"{PAPER_CLOSED_LOOP['median_energy_increase_pct']:>12}")
    met = [k for k, ok in s["meets"].items() if not ok]
    lines.append("targets met" if not met else f"targets missed: {', '.join(met)}")
    for f in result["failures"]:
        feasible = ", ".join(f"{k.removesuffix('_feasible').upper()} {f[k]}" for k in f
                             if k.endswith("_feasible"))
        lines.append(f"  failure id {f['id']}: angle {f['approach_angle_deg']:.1f} deg, speeds "
                     f"{f['speed_a_mps']:.2f}/{f['speed_b_mps']:.2f} m/s, label {f['label']} "
                     f"(feasible: {feasible}), flew "
                     f"{f['decided']}, min separation {f['min_separation_m']:.3f} m")
    rec = result["reciprocity"]
    lines.append("reciprocity (bit for bit): " + ", ".join(
        f"{k} {v['pass_pct']:.1f} % of {v['n']}" for k, v in rec.items()))
    lines.append("safety margin (quantile: success %, >=3.0 m %, median dE %):")
    lines.append("  " + "; ".join(f"{r['quantile']}: {r['success_pct']:.1f}, "
                                  f"{r['safe_pct']:.1f}, {r['median_energy_increase_pct']:.4f}"
                                  for r in result["margin_sweep"]))
    lines.append("noise, mean of the seeds (policy, sigma m/m/s: success %, >=3.0 m %, median "
                 "dE %, maneuver differs %, strategy differs %, failures where they differ / "
                 "agree):")
    for r in result["noise"]:
        lines.append(f"  {r['policy']:40} {r['noise'][0]:.1f}/{r['noise'][1]:.1f}: "
                     f"{r['success_pct']:6.2f} {r['safe_pct']:6.2f} "
                     f"{r['median_energy_increase_pct']:7.4f} {r['maneuver_disagree_pct']:6.2f} "
                     f"{r['strategy_disagree_pct']:6.2f} "
                     f"{r['failures_maneuver_or_strategy_differ']:5.1f} / "
                     f"{r['failures_same_strategy']:5.1f}")
    if "baselines" in result:
        lines.extend(baselines_text(result["baselines"]))
    if "comparison" in result:
        lines.extend(comparison_text(result["comparison"]))
    for p in result.get("plots", []):
        lines.append(f"plot: {p}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# Baselines: ORCA next to TRACE (issue #14, `evaluate --baselines orca`, docs/orca.md)
# ----------------------------------------------------------------------------------------------

BASELINES = ("orca",)
# The comparison's approach-angle ranges: 30° wide (issue #14), finer than Fig. 10's 45°.
COMPARISON_ANGLE_EDGES_DEG = (0.0, 30.0, 60.0, 90.0, 120.0, 150.0, 180.0)
# ORCA's time horizons τ flown on the exact symmetric encounters besides the settings' own:
# whether ORCA deadlocks there depends on τ against the time to collision (docs/orca.md).
DEADLOCK_TIME_HORIZONS_S = (3.0, 5.0, 8.0)


@dataclass(frozen=True, eq=False)
class MethodFlight:
    """One method flown on N encounters, (N,) arrays: what the comparison tabulates.
    ``off_path_m`` / ``off_schedule_m``: the largest over the UAVs, at the horizon, of the
    distance to the original straight line / to the original schedule's point."""

    energy_increase_pct: np.ndarray
    min_separation_m: np.ndarray
    max_speed_mps: np.ndarray
    lost_control: np.ndarray
    off_path_m: np.ndarray
    off_schedule_m: np.ndarray
    deadlocked: np.ndarray


def fly_decision_model(positions_m: np.ndarray, velocities_mps: np.ndarray, models: Any,
                       config: TraceConfig = DEFAULT_CONFIG) -> MethodFlight:
    """Both UAVs decide from exact views and fly their decisions, recorded so that the end of
    each path is known (the closed loop of :func:`closed_loop`, plus the distance off the path
    at the horizon)."""
    from trace_ocp.decide.decide import fly_decisions
    from trace_ocp.decide.orca import off_path_m
    from trace_ocp.sim.flight import energy_increase_pct

    first, second = decide_views(positions_m, velocities_mps,
                                 exact_views(positions_m, velocities_mps), models, config)
    flight, base = fly_decisions(first, second, config, record=True)
    with np.errstate(invalid="ignore"):
        increase = energy_increase_pct(flight.energy_J.sum(axis=1), base.energy_J.sum(axis=1))
    dim = positions_m.shape[-1]
    line, sched = off_path_m(flight.positions[:, :, -1, :dim], positions_m, velocities_mps,
                             config.horizon_s)
    return MethodFlight(increase, flight.min_separation_m.copy(),
                        flight.max_speed_mps.max(axis=1), flight.lost_control.any(axis=1),
                        line.max(axis=1), sched.max(axis=1),
                        np.zeros(positions_m.shape[0], dtype=bool))


def fly_orca_method(positions_m: np.ndarray, velocities_mps: np.ndarray,
                    config: TraceConfig = DEFAULT_CONFIG, settings: Any = None) -> MethodFlight:
    """ORCA (:mod:`trace_ocp.decide.orca`) flown on the same encounters."""
    from trace_ocp.decide.orca import DEFAULT_SETTINGS, fly_orca

    f = fly_orca(positions_m, velocities_mps, config,
                 DEFAULT_SETTINGS if settings is None else settings)
    return MethodFlight(f.energy_increase_pct, f.min_separation_m, f.max_speed_mps,
                        f.lost_control, f.off_path_m, f.off_schedule_m, f.deadlocked)


def _method_row(m: MethodFlight, rows: np.ndarray, config: TraceConfig) -> dict[str, Any]:
    from trace_ocp.labels import feasible

    inc = m.energy_increase_pct[rows]
    sep = m.min_separation_m[rows]
    lost = m.lost_control[rows]
    ok = feasible(np.where(lost, np.inf, 0.0), sep, m.max_speed_mps[rows], config)
    n = int(rows.sum())

    def pct(x: np.ndarray) -> float | None:
        return 100.0 * float(np.mean(x)) if n else None

    def q(x: np.ndarray, p: float) -> float | None:
        return float(np.percentile(x, p)) if n else None

    return {"n": n, "success_pct": pct((sep >= config.d_col_m) & ~lost),
            "safe_pct": pct((sep >= config.separation_limit_m) & ~lost),
            "feasible_pct": pct(ok),
            "min_separation_m": float(sep.min()) if n else None,
            "median_energy_increase_pct": q(inc, 50), "p90_energy_increase_pct": q(inc, 90),
            "median_off_path_m": q(m.off_path_m[rows], 50),
            "p90_off_path_m": q(m.off_path_m[rows], 90),
            "max_off_path_m": float(m.off_path_m[rows].max()) if n else None,
            "median_off_schedule_m": q(m.off_schedule_m[rows], 50),
            "deadlocks": int(m.deadlocked[rows].sum())}


def check_baselines(baselines: Sequence[str]) -> None:
    """``ValueError`` naming ``--baselines`` for an unknown baseline or a missing extra."""
    from trace_ocp.decide.orca import MISSING_EXTRA, available

    for b in baselines:
        if b not in BASELINES:
            raise ValueError(f"--baselines: unknown baseline {b!r} (known: "
                             f"{', '.join(BASELINES)})")
    if "orca" in baselines and not available():
        raise ValueError(f"--baselines: {MISSING_EXTRA}")


def comparison_bins(approach_angle_deg: np.ndarray) -> np.ndarray:
    """Index of the 30° range (0…5) of each approach angle."""
    edges = np.asarray(COMPARISON_ANGLE_EDGES_DEG)
    return np.clip(np.searchsorted(edges, approach_angle_deg, side="right") - 1, 0,
                   len(edges) - 2)


def symmetric_cases(models: Any, config: TraceConfig = DEFAULT_CONFIG, settings: Any = None,
                    time_horizons_s: Sequence[float] = DEADLOCK_TIME_HORIZONS_S,
                    against: Any = None) -> list[dict[str, Any]]:
    """The exact symmetric head-on and 90° crossing
    (:func:`trace_ocp.decide.orca.symmetric_encounters`)
    flown by TRACE's learned decision (and the ``against`` models' when given) and by ORCA at
    its settings and at each τ of ``time_horizons_s``: separation, energy, distance off the
    schedule, deadlock."""
    import dataclasses

    from trace_ocp.decide.orca import DEFAULT_SETTINGS, symmetric_encounters

    base = DEFAULT_SETTINGS if settings is None else settings
    cases = symmetric_encounters(config)
    p = np.stack([c[0] for c in cases.values()])
    v = np.stack([c[1] for c in cases.values()])
    methods = {"TRACE (learned)": fly_decision_model(p, v, models, config)}
    if against is not None:
        methods[_against_name(against)] = fly_decision_model(p, v, against, config)
    taus = [base.time_horizon_s, *(t for t in time_horizons_s if t != base.time_horizon_s)]
    for tau in taus:
        methods[f"ORCA tau {tau:g} s"] = fly_orca_method(
            p, v, config, dataclasses.replace(base, time_horizon_s=tau))
    out = []
    for i, name in enumerate(cases):
        for method, m in methods.items():
            out.append({"case": name, "method": method,
                        "min_separation_m": float(m.min_separation_m[i]),
                        "energy_increase_pct": float(m.energy_increase_pct[i]),
                        "off_schedule_m": float(m.off_schedule_m[i]),
                        "off_path_m": float(m.off_path_m[i]),
                        "deadlocked": bool(m.deadlocked[i])})
    return out


def _against_name(models: Any) -> str:
    """The comparison's name of other learned models: their strategies."""
    return f"TRACE {'/'.join(getattr(models, 'strategies', DEFAULT_STRATEGIES))} (learned)"


def baseline_comparison(table: Encounters, models: Any, config: TraceConfig = DEFAULT_CONFIG,
                        baselines: Sequence[str] = BASELINES, orca_settings: Any = None,
                        against: Any = None) -> dict[str, Any]:
    """TRACE's learned decision, the data set's optimum, the ``against`` models' learned
    decision (e.g. the SC/DC one beside the bump's) and each baseline flown on the same
    encounters: overall and per 30° approach-angle range, plus the exact symmetric cases."""
    check_baselines(baselines)
    p, v = table.positions_m, table.velocities_mps
    methods = {"TRACE (learned)": fly_decision_model(p, v, models, config),
               "data-set optimum": fly_decision_model(p, v, DatasetOptimum(table), config)}
    if against is not None:
        methods[_against_name(against)] = fly_decision_model(p, v, against, config)
    if "orca" in baselines:
        methods["ORCA"] = fly_orca_method(p, v, config, orca_settings)
    bins = comparison_bins(table.approach_angle_deg)
    edges = COMPARISON_ANGLE_EDGES_DEG
    everything = np.ones(len(table), dtype=bool)
    result: dict[str, Any] = {
        "methods": {name: _method_row(m, everything, config) for name, m in methods.items()},
        "by_angle": [{"angle_deg": [edges[b], edges[b + 1]],
                      **{name: _method_row(m, bins == b, config) for name, m in methods.items()}}
                     for b in range(len(edges) - 1)],
    }
    if "orca" in baselines:
        from dataclasses import asdict

        from trace_ocp.decide.orca import DEFAULT_SETTINGS

        s = DEFAULT_SETTINGS if orca_settings is None else orca_settings
        result["orca_settings"] = asdict(s)
        result["symmetric_cases"] = symmetric_cases(models, config, s, against=against)
    return result


def plot_baselines(comparison: dict[str, Any], path: str | Path) -> Path:
    """Median (bar) and 90th-percentile (marker) energy increase of every method by 30°
    approach-angle range."""
    plt = _plt()
    names = list(comparison["methods"])
    bins = comparison["by_angle"]
    fig, ax = plt.subplots(figsize=(10, 5.4))
    width = 0.8 / len(names)
    x = np.arange(len(bins))
    for k, name in enumerate(names):
        med, p90 = ([np.nan if b[name][key] is None else b[name][key] for b in bins]
                    for key in ("median_energy_increase_pct", "p90_energy_increase_pct"))
        bars = ax.bar(x + k * width, med, width, label=f"{name} (median)")
        ax.plot(x + k * width, p90, "v", color=bars.patches[0].get_facecolor(), ms=6,
                label=f"{name} (90th pct)")
    ax.set_xticks(x + width * (len(names) - 1) / 2,
                  [f"{b['angle_deg'][0]:.0f}-{b['angle_deg'][1]:.0f}° "
                   f"({b[names[0]]['n']})" for b in bins])
    ax.set_xlabel("approach angle (encounters)")
    ax.set_ylabel("energy increase vs straight flights (%)")
    ax.set_title("energy increase by approach angle, flown by the same quadrotor")
    ax.grid(True, axis="y", alpha=0.3)
    # Below the axes: inside, the legend covers the 90th-percentile markers.
    fig.legend(*ax.get_legend_handles_labels(), loc="lower center", ncol=len(names),
               fontsize=7, frameon=False)
    fig.tight_layout(rect=(0.0, 0.1, 1.0, 1.0))
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# Width of the method names in the baseline table ("TRACE SC/DC/BP (learned)").
METHOD_WIDTH = 26


def baselines_text(comparison: dict[str, Any]) -> list[str]:
    """Console lines of the baseline comparison."""
    lines = ["baselines on the same test encounters (success >= 1.5 m, >= 3.0 m, feasible, "
             "energy increase, distance off the path at the horizon):",
             f"{'':{METHOD_WIDTH}}{'success %':>10}{'>=3.0 m %':>10}{'feas. %':>9}"
             f"{'median dE %':>12}{'p90 dE %':>10}{'off path m':>11}{'p90':>7}{'max':>7}"
             f"{'deadlocks':>10}"]
    for name, r in comparison["methods"].items():
        lines.append(f"{name:{METHOD_WIDTH}}{r['success_pct']:10.2f}{r['safe_pct']:10.2f}"
                     f"{r['feasible_pct']:9.2f}{r['median_energy_increase_pct']:12.4f}"
                     f"{r['p90_energy_increase_pct']:10.4f}{r['median_off_path_m']:11.3f}"
                     f"{r['p90_off_path_m']:7.3f}{r['max_off_path_m']:7.3f}"
                     f"{r['deadlocks']:10d}")
    names = list(comparison["methods"])
    lines.append("median / p90 energy increase % by approach angle: "
                 + "; ".join(names))
    for b in comparison["by_angle"]:
        cells = "  ".join(f"{_f(b[n]['median_energy_increase_pct'], '.4f')}/"
                          f"{_f(b[n]['p90_energy_increase_pct'], '.4f')}" for n in names)
        lines.append(f"  {b['angle_deg'][0]:3.0f}-{b['angle_deg'][1]:3.0f} deg "
                     f"(n {b[names[0]]['n']:3d}): {cells}")
    for c in comparison.get("symmetric_cases", []):
        lines.append(f"  {c['case']:20} {c['method']:{METHOD_WIDTH}} min sep "
                     f"{c['min_separation_m']:6.3f} m,"
                     f" dE {c['energy_increase_pct']:8.4f} %, off schedule "
                     f"{c['off_schedule_m']:6.2f} m, deadlock {c['deadlocked']}")
    return lines
