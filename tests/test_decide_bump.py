"""The bump (BP) in the online decision (trace_ocp.decide.decide) and its evaluation
(trace_ocp.decide.evaluate).

Checked against facts that do not come from the decision pipeline itself: the geometry of the
reciprocal rule (computed here from the relative velocity and the miss, not by
bump.offset_directions), the campaign's own flight of a bump optimum (sim.bump.fly_bump, the
path that labels the data set; the decision must reproduce it bit for bit), the original
straight path at the horizon, and the SC/DC rows of a batch without any bump.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.dataset import LABEL_CODES, load_dataset
from trace_ocp.decide.decide import (
    BP_CODE,
    CODE_NAME,
    N_BUMP_PARAMS,
    NO_MANEUVER,
    decide_batch,
    fly_decisions,
)
from trace_ocp.decide.evaluate import (
    BP_PARAM_NAMES,
    DatasetOptimum,
    Encounters,
    accuracy_tables,
    agreement,
    baseline_comparison,
    closed_loop,
    decide_views,
    encounters,
    exact_views,
    failures,
    loop_summary,
    plot_closed_loop,
    reciprocity,
    transformed,
)
from trace_ocp.maneuvers import bump
from trace_ocp.optimize.flown.bump import solve_bump_ipopt
from trace_ocp.sim import bump as sim_bump
from trace_ocp.sim.flight import inner_times_s, outer_times_s

DATA = "data/trace-doe-4271-seed0.npz"
N_BP = 2        # encounters of the test split given a solved bump optimum (~1 s of IPOPT each)
N_PER_LABEL = 2  # SC- and DC-labelled encounters next to them
# Largest distance from the original path and schedule at the horizon (task: 5 cm).
BACK_ON_PATH_M = 0.05
# Float tolerance of the independent geometry (a few ulps of metre-sized numbers).
GEOMETRY_TOL_M = 1e-12
# Two code paths that fly the same maneuver (the decision's batch against the campaign's own
# flight of one encounter, or against the data set, written on another machine) agree to
# rounding, not bit for bit: another CPU or numpy build (and the committed data sets, flown
# before the kernels dropped fastmath) may round differently. Tolerances from the physics:
ENERGY_RTOL = 1e-9  # relative, on rotor energies of 10^2-10^3 J
SPEED_RTOL = 1e-9  # relative, on peak speeds of a few m/s
SEPARATION_TOL_M = 1e-6  # a micrometre, far below labels.py's feasibility tolerance at d_safe
# Eq. 25, 100 (E/E0 - 1) with E/E0 ~ 1: both energies off by ENERGY_RTOL move the increase
# (and the regret) by at most 2 * 100 * ENERGY_RTOL percentage points.
INCREASE_TOL_PP = 200.0 * ENERGY_RTOL

BP = "BP"


def _bits(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float64).view(np.uint64)


def assert_bits(a: np.ndarray, b: np.ndarray) -> None:
    """Bit-for-bit equality (NaN equals NaN; -0.0 differs from 0.0): only where the same code
    runs twice on the same numbers (reciprocity, a copy, the shared reference arithmetic)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape
    np.testing.assert_array_equal(_bits(a), _bits(b))


def assert_flown_alike(a, b, *, rtol: float = 0.0, atol: float = 0.0) -> None:
    """Two flights of one maneuver by two code paths: equal within the stated tolerance."""
    np.testing.assert_allclose(np.asarray(a, dtype=float), np.asarray(b, dtype=float),
                               rtol=rtol, atol=atol)


# ----------------------------------------------------------------------------------------------
# Data: real encounters, real bump optima, a BP-labelled table and a fake learned model
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Solved:
    """The bump optima of the BP rows, as the campaign finds and flies them."""

    rows: np.ndarray          # rows of the table
    params: np.ndarray        # (N_BP, 4)
    energy_increase_pct: np.ndarray
    feasible: np.ndarray
    min_separation_m: np.ndarray


@pytest.fixture(scope="module")
def data():
    """(table with a BP label on N_BP encounters, the solved optima). The BP rows are given a
    BP label and optimum as a BP campaign would write them (format 3's bp_* columns)."""
    cols, _ = load_dataset(DATA)
    test = np.flatnonzero(cols["split"] == "test")
    label = cols["label_code"][test]
    sc = test[label == LABEL_CODES["SC"]][:N_PER_LABEL]
    dc = test[label == LABEL_CODES["DC"]][:N_PER_LABEL + N_BP]
    bp, dc = dc[:N_BP], dc[N_BP:]
    results = []
    for i in bp:
        p = np.array([[cols["p_a_x_m"][i], cols["p_a_y_m"][i]],
                      [cols["p_b_x_m"][i], cols["p_b_y_m"][i]]])
        v = np.array([[cols["v_a_x_mps"][i], cols["v_a_y_mps"][i]],
                      [cols["v_b_x_mps"][i], cols["v_b_y_mps"][i]]])
        results.append(solve_bump_ipopt(sim_bump.bump_problem(p, v)))
    n = cols["id"].size
    cols = dict(cols)
    for name in BP_PARAM_NAMES:
        cols[f"bp_{name}"] = np.full(n, np.nan)
    cols["bp_feasible"] = np.zeros(n, dtype=bool)
    cols["bp_energy_increase_pct"] = np.full(n, np.nan)
    cols["bp_min_separation_m"] = np.full(n, np.nan)
    cols["label_code"] = cols["label_code"].copy()
    for i, r in zip(bp, results, strict=True):
        for name in BP_PARAM_NAMES:
            cols[f"bp_{name}"][i] = getattr(r.params, name)
        cols["bp_feasible"][i] = r.feasible()
        cols["bp_energy_increase_pct"][i] = r.energy_increase_pct
        cols["bp_min_separation_m"][i] = r.min_separation_m
        cols["label_code"][i] = BP_CODE
    full = encounters(cols, "test")
    keep = np.searchsorted(test, np.concatenate([bp, sc, dc]))
    table = full.subset(keep)
    rows = np.arange(N_BP)
    assert np.all(table.label[rows] == BP_CODE)
    solved = Solved(rows, np.stack([r.params.array() for r in results]),
                    np.array([r.energy_increase_pct for r in results]),
                    np.array([r.feasible() for r in results]),
                    np.array([r.min_separation_m for r in results]))
    return table, solved


@dataclass(frozen=True)
class FakePrediction:
    """What trace_ocp.learn's Prediction gives (duck typing): codes, t2, attribute, the bump's
    parameters of every row, the classifier's probabilities and the per-strategy outputs."""

    strategy: np.ndarray
    t2_s: np.ndarray
    attribute: np.ndarray
    bp_params: np.ndarray
    p_dc: np.ndarray
    p_bp: np.ndarray
    sc_t2_s: np.ndarray
    sc_delta_v_mps: np.ndarray
    dc_t2_s: np.ndarray
    dc_phi_rad: np.ndarray


class FakeModel:
    """A learned model that is right: the table's label and optimum, looked up by the exact
    designation-ordered states; ``bp_params`` of rows without a bump optimum sit at the box's
    centre (a real model predicts them on every row)."""

    strategies = ("SC", "DC", BP)

    def __init__(self, table: Encounters) -> None:
        self.manifest: dict = {}
        self._rows = {self._key(p, v): i for i, (p, v) in
                      enumerate(zip(table.positions_m, table.velocities_mps, strict=True))}
        _, lower, upper = bump.bump_bounds(DEFAULT_CONFIG)
        bp = table.bump_params.copy()
        missing = ~np.isfinite(bp).all(axis=1)
        bp[missing] = 0.5 * (lower + upper)
        self.pred = FakePrediction(
            table.label, table.of_label(table.t2_s), table.of_label(table.attribute), bp,
            (table.label == LABEL_CODES["DC"]).astype(float), (table.label == BP_CODE) * 1.0,
            table.t2_s["SC"], table.attribute["SC"], table.t2_s["DC"], table.attribute["DC"])

    @staticmethod
    def _key(p: np.ndarray, v: np.ndarray) -> bytes:
        return np.ascontiguousarray(p[:, :2]).tobytes() + np.ascontiguousarray(v[:, :2]).tobytes()

    def with_margin(self, quantile: object) -> FakeModel:
        return self

    def predict(self, positions_m, velocities_mps, t_col_s) -> FakePrediction:
        rows = np.array([self._rows[self._key(p, v)]
                         for p, v in zip(positions_m, velocities_mps, strict=True)], dtype=int)
        return FakePrediction(*(getattr(self.pred, f)[rows]
                                for f in FakePrediction.__dataclass_fields__))


@pytest.fixture(scope="module")
def model(data):
    return FakeModel(data[0])


@pytest.fixture(scope="module")
def views(data, model):
    """Both UAVs' decisions of every encounter, each from its own exact view: (first, second),
    UAV 1 (A, the table is designation-ordered) and UAV 2."""
    table, _ = data
    return decide_views(table.positions_m, table.velocities_mps,
                        exact_views(table.positions_m, table.velocities_mps), model)


def _miss_normal(p: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Independent n̂ of the "miss" rule (docs/maneuvers.md), from the designation-ordered
    pair (A first): the horizontal unit normal of w = v_A − v_B on the side of the miss."""
    w = v[0, :2] - v[1, :2]
    r = p[0, :2] - p[1, :2]
    normal = np.array([-w[1], w[0]]) / np.hypot(w[0], w[1])
    n = normal if r @ normal >= 0.0 else -normal
    return np.array([n[0], n[1], 0.0])


# ----------------------------------------------------------------------------------------------
# (a) Reciprocity
# ----------------------------------------------------------------------------------------------

def _check_reciprocal_bumps(table, solved, first, second):
    rows = solved.rows
    assert np.all(first.strategy[rows] == BP_CODE) and np.all(second.strategy[rows] == BP_CODE)
    assert np.all(first.own_is_a[rows] != second.own_is_a[rows])
    assert_bits(first.bump_params[rows], second.bump_params[rows])
    assert_bits(first.bump_params[rows], solved.params)
    # Each UAV's plan of the other is the other's own offset, bit for bit.
    assert_bits(first.other_bump_offset_m[rows], second.bump_offset_m[rows])
    assert_bits(second.other_bump_offset_m[rows], first.bump_offset_m[rows])
    t_start = bump.bump_bounds(DEFAULT_CONFIG)[0]
    for j, i in enumerate(rows):
        a, b = (first, second) if first.own_is_a[i] else (second, first)
        _, _, lateral, split = solved.params[j]
        assert a.bump_share[i] == split and b.bump_share[i] == 1.0 - split
        for d in (a, b):
            assert d.t2_s[i] == t_start and d.attribute[i] == lateral
            # No waypoints and no minimum snap for a bump row.
            assert np.all(np.isnan(d.times_s[i])) and np.all(np.isnan(d.waypoints_m[i]))
        pa, va = (table.positions_m[i], table.velocities_mps[i])
        if not first.own_is_a[i]:  # the table lists A first; a swapped table lists B first
            pa, va = pa[::-1], va[::-1]
        n_hat = _miss_normal(pa, va)
        da, db = a.bump_offset_m[i], b.bump_offset_m[i]
        np.testing.assert_allclose(da - db, lateral * n_hat, rtol=0, atol=GEOMETRY_TOL_M)
        np.testing.assert_allclose(da, split * lateral * n_hat, rtol=0, atol=GEOMETRY_TOL_M)
        np.testing.assert_allclose(db, -(1.0 - split) * lateral * n_hat, rtol=0,
                                   atol=GEOMETRY_TOL_M)
    checks = reciprocity(first, second)
    assert all(bool(c.all()) for c in checks.values()), {k: c for k, c in checks.items()}


def test_both_views_give_the_same_bump_and_complementary_offsets(data, views):
    table, solved = data
    first, second = views
    assert np.all(first.own_is_a)  # the table is designation-ordered
    _check_reciprocal_bumps(table, solved, first, second)


def test_swapping_the_uavs_swaps_the_bump_rows_bit_for_bit(data, model, views):
    table, solved = data
    p, v = transformed(table.positions_m, table.velocities_mps, "swapped")
    first, second = decide_views(p, v, exact_views(p, v), model)
    swapped = Encounters(table.ids, p, v, table.label, table.t2_s, table.attribute,
                         table.feasible, table.energy_increase_pct, table.approach_angle_deg,
                         table.strategies, table.bump_params)
    _check_reciprocal_bumps(swapped, solved, first, second)
    for name in ("strategy", "own_is_a", "bump_params", "bump_share", "bump_offset_m",
                 "other_bump_offset_m", "t2_s", "attribute"):
        assert_bits(getattr(first, name) * 1.0, getattr(views[1], name) * 1.0)
        assert_bits(getattr(second, name) * 1.0, getattr(views[0], name) * 1.0)


def test_a_bump_decision_is_one_row_and_reports_itself(data, views):
    _, solved = data
    first, second = views
    i = int(solved.rows[0])
    d = first[i]
    assert d.strategy is None and d.strategy_name == "BP" and d.trajectory is None
    assert d.times_s is None and d.waypoints_m is None
    np.testing.assert_array_equal(d.bump_params.array(), solved.params[0])
    out = json.loads(json.dumps(d.to_dict()))
    assert out["strategy"] == "BP" and out["role"] == "A"
    for name in BP_PARAM_NAMES:
        assert out[name] == getattr(d.bump_params, name)
    assert out["share"] == d.bump_share == solved.params[0, 3]
    assert out["offset_m"] == first.bump_offset_m[i].tolist()
    assert out["other_offset_m"] == second.bump_offset_m[i].tolist()
    assert second[i].to_dict()["share"] == 1.0 - solved.params[0, 3]
    # The waypoint rows still index their own minimum-snap trajectories.
    for k in range(len(first)):
        dk = first[k]
        if first.strategy[k] != BP_CODE:
            assert dk.strategy_name == CODE_NAME[int(first.strategy[k])]
            assert_bits(dk.trajectory.times, first.times_s[k])


# ----------------------------------------------------------------------------------------------
# (b) The campaign's flight, bit for bit; (c) back on the path and schedule at the horizon
# ----------------------------------------------------------------------------------------------

def _campaign_flight(p: np.ndarray, v: np.ndarray, x: np.ndarray, record: bool = False):
    problem = sim_bump.bump_problem(p, v)
    return problem, sim_bump.fly_bump(problem, x, record=record)


@pytest.mark.parametrize("order", ["as given", "swapped"])
def test_a_flown_bump_decision_is_the_campaigns_flight(data, model, order):
    table, solved = data
    p, v = table.positions_m, table.velocities_mps
    if order == "swapped":
        p, v = transformed(p, v, "swapped")
    first, second = decide_views(p, v, exact_views(p, v), model)
    flight, base = fly_decisions(first, second)
    t = outer_times_s(DEFAULT_CONFIG)
    ref = [first.reference(t), second.reference(t)]
    for j, i in enumerate(solved.rows):
        problem, campaign = _campaign_flight(p[i], v[i], solved.params[j])
        expected = bump.bump_reference(problem, solved.params[j])
        # The reference: the same functions on arrays of the same shapes (bump.offset_path,
        # bump_profiles, offset_vectors_m, elementwise IEEE arithmetic), so bit for bit.
        for k, name in enumerate(("pos_m", "vel_mps", "acc_mps2")):
            for u in (0, 1):
                assert_bits(ref[u][k][i], getattr(expected, name)[0, u])
        # Its flight: the decision's batch against the campaign's flight of this encounter.
        assert_flown_alike(flight.energy_J[i], campaign.energy_J[0], rtol=ENERGY_RTOL)
        assert_flown_alike(flight.min_separation_m[i], campaign.min_separation_m[0],
                           atol=SEPARATION_TOL_M)
        assert_flown_alike(flight.max_speed_mps[i], campaign.max_speed_mps[0], rtol=SPEED_RTOL)
        assert_flown_alike(base.energy_J[i].sum(), problem.baseline_energy_J, rtol=ENERGY_RTOL)
    loop = closed_loop(Encounters(table.ids, p, v, table.label, table.t2_s, table.attribute,
                                  table.feasible, table.energy_increase_pct,
                                  table.approach_angle_deg, table.strategies,
                                  table.bump_params), model)
    # The data set's energy increase (the campaign's bump_result), reproduced to rounding.
    assert_flown_alike(loop.energy_increase_pct[solved.rows], solved.energy_increase_pct,
                       atol=INCREASE_TOL_PP)
    assert_flown_alike(loop.min_separation_m[solved.rows], solved.min_separation_m,
                       atol=SEPARATION_TOL_M)


def test_a_flown_bump_ends_on_its_original_path_and_schedule(data, views):
    table, solved = data
    first, second = views
    flight, _ = fly_decisions(first, second, record=True)
    t_h = inner_times_s(DEFAULT_CONFIG)[-1]
    assert t_h == DEFAULT_CONFIG.horizon_s
    for i in solved.rows:
        target = table.positions_m[i] + table.velocities_mps[i] * t_h
        off = np.linalg.norm(flight.positions[i, :, -1, :2] - target, axis=1)
        assert np.all(off <= BACK_ON_PATH_M), off
        # The reference itself is exactly back: the offset is zero from t_end on.
        for d in (first, second):
            pos, vel, acc = d.reference(np.array([t_h]))
            own_p, own_v = d.own_positions_m[i], d.own_velocities_mps[i]
            np.testing.assert_array_equal(pos[i, 0, :2], own_p + own_v * t_h)
            np.testing.assert_array_equal(vel[i, 0, :2], own_v)
            assert not np.any(acc[i])
        # And the bump did separate the pair (the optimum is feasible: >= d_safe).
        assert flight.min_separation_m[i] >= DEFAULT_CONFIG.separation_limit_m


# ----------------------------------------------------------------------------------------------
# (d) Bump rows next to SC/DC rows change nothing of them
# ----------------------------------------------------------------------------------------------

def test_bump_rows_leave_the_waypoint_rows_bit_identical(data, model, views):
    table, solved = data
    first, second = views
    keep = np.setdiff1d(np.arange(len(table)), solved.rows)
    p, v = table.positions_m[keep], table.velocities_mps[keep]
    alone = decide_views(p, v, exact_views(p, v), model)
    assert not np.any(alone[0].strategy == BP_CODE)
    assert np.all(np.isin(alone[0].strategy, [LABEL_CODES["SC"], LABEL_CODES["DC"]]))
    t = outer_times_s(DEFAULT_CONFIG)
    for mixed, only in zip((first, second), alone, strict=True):
        for name in ("strategy", "own_is_a", "t3_s", "t2_s", "attribute", "times_s",
                     "waypoints_m", "other_waypoints_m", "bump_params", "bump_offset_m"):
            assert_bits(getattr(mixed, name)[keep] * 1.0, getattr(only, name) * 1.0)
        for k, i in enumerate(keep):
            a, b = mixed[int(i)].trajectory, only[k].trajectory
            assert_bits(a.times, b.times)
            assert_bits(a.coefficients, b.coefficients)
        for x, y in zip(mixed.reference(t), only.reference(t), strict=True):
            assert_bits(x[keep], y)
    # The same compiled code flies each row on its own (rows do not interact, the loop over the
    # batch only repeats it), so the rows are bit-identical whatever else is in the batch.
    flight, _ = fly_decisions(first, second)
    flight_alone, _ = fly_decisions(*alone)
    assert_bits(flight.energy_J[keep], flight_alone.energy_J)
    assert_bits(flight.min_separation_m[keep], flight_alone.min_separation_m)


# ----------------------------------------------------------------------------------------------
# Refusals
# ----------------------------------------------------------------------------------------------

class _Broken(FakeModel):
    def __init__(self, table: Encounters, change) -> None:
        super().__init__(table)
        self._change = change

    def predict(self, positions_m, velocities_mps, t_col_s):
        return self._change(super().predict(positions_m, velocities_mps, t_col_s))


def _with_bp(pred: FakePrediction, bp) -> FakePrediction:
    return FakePrediction(**{**pred.__dict__, "bp_params": bp})


@pytest.mark.parametrize("change, match", [
    (lambda pr: _with_bp(pr, None), "bp_params"),
    (lambda pr: _with_bp(pr, np.full_like(pr.bp_params, np.nan)), "bp_params t_peak_s"),
    (lambda pr: _with_bp(pr, pr.bp_params * np.array([1.0, 1.0, 100.0, 1.0])),
     "bp_params lateral_m"),
    (lambda pr: _with_bp(pr, pr.bp_params[:, :3]), "bp_params must have shape"),
])
def test_a_bad_bump_prediction_is_refused_naming_the_field(data, change, match):
    table, solved = data
    i = int(solved.rows[0])
    p, v = table.positions_m[i:i + 1], table.velocities_mps[i:i + 1]
    with pytest.raises(ValueError, match=match):
        decide_batch(p[:, 0], v[:, 0], p[:, 1], v[:, 1], _Broken(table, change))


# ----------------------------------------------------------------------------------------------
# Evaluation with the bump
# ----------------------------------------------------------------------------------------------

def test_the_data_sets_bump_optimum_in_the_evaluation(data, model, tmp_path):
    table, solved = data
    assert BP_PARAM_NAMES == bump.PARAM_NAMES and N_BUMP_PARAMS == bump.N_PARAMS
    assert table.strategies == ("SC", "DC", BP)
    assert_bits(table.bump_params[solved.rows], solved.params)  # a copy
    opt = DatasetOptimum(table)
    loop = closed_loop(table, opt)
    # Flown here against the campaign's flight (BP rows) and the data set's (the others).
    assert_flown_alike(loop.energy_increase_pct[solved.rows], solved.energy_increase_pct,
                       atol=INCREASE_TOL_PP)
    assert_flown_alike(loop.regret_pp, 0.0, atol=INCREASE_TOL_PP)
    summary = loop_summary(loop)
    assert summary["by_strategy"]["BP"]["n"] == N_BP
    assert summary["strategy_disagreements"] == 0 and summary["success_pct"] == 100.0
    assert failures(loop) == []
    agree = agreement(loop.first, loop.second)
    assert agree["any_discrete_disagree_pct"] == 0.0
    # Both UAVs read one table entry (the designation-ordered lookup, no arithmetic): the
    # reciprocity claim, exact.
    assert agree["bump_abs_diff"]["lateral_m"]["max"] == 0.0
    tables = accuracy_tables(table, model)
    rows = {r["output"]: r for r in tables["rows"]}
    for name in BP_PARAM_NAMES:
        assert rows[f"bp_{name}"]["test_accuracy_pct"] == 100.0
        assert rows[f"bp_{name}"]["n_test"] == int(solved.feasible.sum())
    assert rows["strategy"]["test_accuracy_pct"] == 100.0
    assert tables["strategies"] == ["SC", "DC", BP]
    assert tables["confusion"][2] == [0, 0, N_BP]
    comparison = baseline_comparison(table, model, baselines=())
    for name in ("TRACE (learned)", "data-set optimum"):
        row = comparison["methods"][name]
        assert row["n"] == len(table) and row["success_pct"] == 100.0
    path = plot_closed_loop(loop, loop, tmp_path / "closed_loop.png")
    assert path.stat().st_size > 0
    # Without BP columns a table has no bump, and a model's BP is refused for accuracy.
    plain = table.subset(np.setdiff1d(np.arange(len(table)), solved.rows))
    no_bp = Encounters(plain.ids, plain.positions_m, plain.velocities_mps, plain.label,
                       {s: plain.t2_s[s] for s in ("SC", "DC")},
                       {s: plain.attribute[s] for s in ("SC", "DC")},
                       {s: plain.feasible[s] for s in ("SC", "DC")},
                       {s: plain.energy_increase_pct[s] for s in ("SC", "DC")},
                       plain.approach_angle_deg, ("SC", "DC"))
    with pytest.raises(ValueError, match="models: choose"):
        accuracy_tables(no_bp, model)
    with pytest.raises(ValueError, match="bump_params"):
        Encounters(plain.ids, plain.positions_m, plain.velocities_mps, plain.label,
                   plain.t2_s, plain.attribute, plain.feasible, plain.energy_increase_pct,
                   plain.approach_angle_deg, plain.strategies)
    assert NO_MANEUVER not in CODE_NAME
