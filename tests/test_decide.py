"""The online decision of one UAV (trace_ocp.decide.decide) and `python -m trace_ocp decide`.

Checked against facts that do not come from the pipeline itself: the geometry of eq. 20 and
eq. 16 (P1 is the own position, P4/P5 on the straight path, DC veers left by φ), the
minimum-snap end conditions, the data set's own flights (the campaign flew the optimum of every
encounter; flying it again through the pipeline must reproduce its energy), and the symmetry of
the two views (reciprocity, bit for bit, including adversarial ties).
"""

import json

import numpy as np
import pytest

from trace_ocp import labels
from trace_ocp.cli import main
from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.dataset import LABEL_CODES, load_dataset
from trace_ocp.decide.decide import (
    NO_MANEUVER,
    PAPER_POLICY,
    ROBUST_POLICY,
    DecisionPolicy,
    decide,
    decide_batch,
    decide_both,
    fly_decisions,
)
from trace_ocp.decide.evaluate import (
    DatasetOptimum,
    decide_views,
    encounters,
    exact_views,
    reciprocity,
    tie_encounters,
    transformed,
)
from trace_ocp.decide.policy import DEFAULT_POLICY
from trace_ocp.learn import DecisionModels
from trace_ocp.learn.persist import SCDC_MODEL_DIR
from trace_ocp.maneuvers.waypoints import t2_bounds
from trace_ocp.scenario import BUILTIN

DATA = "data/trace-doe-4271-seed0.npz"
N_TEST = 12  # encounters of the test split used here (the full 425 run in test_evaluate, slow)


@pytest.fixture(scope="module")
def models():
    return DecisionModels.load(SCDC_MODEL_DIR)


@pytest.fixture(scope="module")
def table():
    cols, _ = load_dataset(DATA)
    t = encounters(cols, "test")
    # A few of each strategy, so both branches of the pipeline are exercised.
    sc = np.flatnonzero(t.label == LABEL_CODES["SC"])[: N_TEST // 2]
    dc = np.flatnonzero(t.label == LABEL_CODES["DC"])[: N_TEST - sc.size]
    return t.subset(np.concatenate([sc, dc]))


def _views(p, v, models, policy=PAPER_POLICY):
    return decide_views(p, v, exact_views(p, v), models, DEFAULT_CONFIG, policy)


def test_geometry_of_a_decision(models):
    s = BUILTIN["head-on"]
    p, v = s.positions_m, s.velocities_mps
    d = decide(p[0], v[0], p[1], v[1], models)
    assert d.detection.collision and d.strategy is not None
    assert d.t3_s == d.detection.t_col
    lo, hi = t2_bounds(d.t3_s)
    assert lo <= d.t2_s <= hi
    t = d.times_s
    assert t[0] == 0.0 and t[2] == d.t3_s and t[3] == pytest.approx(2 * d.t3_s - d.t2_s)
    assert t[4] == DEFAULT_CONFIG.horizon_s
    wp = d.waypoints_m
    np.testing.assert_array_equal(wp[0], p[0])
    for k in (1, 3, 4):  # P2, P4, P5 on the original straight path (eq. 20)
        np.testing.assert_allclose(wp[k], p[0] + v[0] * t[k], atol=1e-12)
    leg = wp[2] - wp[1]
    if d.strategy.value == "DC":  # eq. 16: veer left by φ
        angle = np.arctan2(v[0][0] * leg[1] - v[0][1] * leg[0], v[0] @ leg)
        assert angle == pytest.approx(d.attribute, abs=1e-12)
    # The own minimum-snap trajectory interpolates the waypoints and starts at the own velocity.
    traj = d.trajectory
    np.testing.assert_allclose(traj(t), wp, atol=1e-9)
    np.testing.assert_allclose(traj(np.array([0.0]), 1)[0], v[0], atol=1e-9)
    assert traj.residual < 1e-9


def test_no_collision_keeps_the_straight_path(models):
    d = decide([0.0, 0.0], [3.0, 0.0], [0.0, 20.0], [3.0, 0.0], models)
    assert not d.detection.collision and d.strategy is None and d.trajectory is None
    assert "no collision" in d.note


def test_no_maneuver_window_is_reported(models):
    # Already inside d_col: t_col = 0, no maneuver fits before it.
    d = decide([0.0, 0.0], [3.0, 0.0], [1.0, 0.0], [-3.0, 0.0], models)
    assert d.detection.collision and d.detection.t_col == 0.0
    assert d.strategy is None and "no maneuver window" in d.note


def test_dataset_optimum_flown_reproduces_the_campaign(table):
    """The campaign flew every optimum in the same simulator: our loop must give the same
    energy increase and separation (an independent run of the same physics)."""
    first, second = _views(table.positions_m, table.velocities_mps, DatasetOptimum(table))
    flight, base = fly_decisions(first, second)
    energy = flight.energy_J.sum(axis=1)
    increase = 100 * (energy - base.energy_J.sum(axis=1)) / base.energy_J.sum(axis=1)
    np.testing.assert_allclose(increase, table.optimum_energy_increase_pct, rtol=0, atol=1e-9)
    sep = np.where(table.label == LABEL_CODES["SC"], 0, 1)
    want = np.array([[table.feasible["SC"][i], table.feasible["DC"][i]][sep[i]]
                     for i in range(len(table))])
    # Feasible as labels.py counts it (separation and speed, up to the config's tolerances):
    # the data set's optima fly at d_safe to a micrometre.
    assert np.all(labels.feasible(*labels.outcome_arrays(flight)) == want)


@pytest.mark.parametrize("policy", [PAPER_POLICY, ROBUST_POLICY], ids=["paper", "robust"])
def test_reciprocity_on_test_encounters_and_copies(models, table, policy):
    p, v = table.positions_m, table.velocities_mps
    for kind in (None, "swapped", "rotated", "rotated90", "mirrored"):
        pp, vv = (p, v) if kind is None else transformed(p, v, kind, seed=3)
        first, second = _views(pp, vv, models, policy)
        checks = reciprocity(first, second)
        assert checks["all"].all(), (kind, {k: c.sum() for k, c in checks.items()})
        assert first.maneuvering.all()


def test_reciprocity_on_adversarial_ties(models):
    p, v = tie_encounters()
    first, second = _views(p, v, models)
    checks = reciprocity(first, second)
    assert checks["all"].all(), {k: int((~c).sum()) for k, c in checks.items()}
    assert first.maneuvering.all()
    # Exactly opposite and equal headings are ties of the designation rule.
    assert first.tie_broken.sum() >= 5 * 8 * 2 // 2


def test_single_and_batched_decisions_agree(models, table):
    """Equal to rounding only: BLAS sums a matrix product of one row in another order than of
    many, so bit-for-bit reciprocity needs both UAVs to compute with the same shapes (onboard:
    one decision each; in evaluation: two batches of equal shape)."""
    p, v = table.positions_m, table.velocities_mps
    batch = decide_both(p, v, models)
    n = len(table)
    for i in (0, n - 1):
        d = decide(p[i, 1], v[i, 1], p[i, 0], v[i, 0], models)
        assert d.strategy is not None and d.role == batch.roles[n + i]
        assert d.t2_s == pytest.approx(batch.t2_s[n + i], rel=1e-12)
        assert d.attribute == pytest.approx(batch.attribute[n + i], rel=1e-12)


def test_reciprocity_of_single_decisions(models, table):
    """Onboard, each UAV decides alone: the two single decisions agree bit for bit."""
    p, v = table.positions_m, table.velocities_mps
    for i in range(len(table)):
        a = decide(p[i, 0], v[i, 0], p[i, 1], v[i, 1], models)
        b = decide(p[i, 1], v[i, 1], p[i, 0], v[i, 0], models)
        assert {a.role, b.role} == {"A", "B"} and a.strategy == b.strategy
        assert a.t2_s == b.t2_s and a.attribute == b.attribute and a.t3_s == b.t3_s
        np.testing.assert_array_equal(a.other_waypoints_m, b.waypoints_m)


def test_reciprocity_check_can_fail(models, table):
    first, second = _views(table.positions_m, table.velocities_mps, models)
    attr = second.attribute.copy()
    attr[0] = np.nextafter(attr[0], np.inf)  # one ulp
    broken = type(second)(**{**second.__dict__, "attribute": attr})
    checks = reciprocity(first, broken)
    assert not checks["attribute"][0] and not checks["all"][0] and checks["all"][1:].all()


def test_robust_policy(models, table):
    p, v = table.positions_m, table.velocities_mps
    first, _ = _views(p, v, models, ROBUST_POLICY)
    assert np.all(first.strategy == LABEL_CODES["DC"])
    # A pair that passes 2 m apart: no collision by eq. 4, but inside d_safe.
    own_p, own_v, oth_p, oth_v = [-20.0, 0.0], [4.0, 0.0], [20.0, 2.0], [-4.0, 0.0]
    paper = decide(own_p, own_v, oth_p, oth_v, models)
    assert not paper.detection.collision and paper.strategy is None
    robust = decide(own_p, own_v, oth_p, oth_v, models, policy=ROBUST_POLICY)
    assert robust.strategy is not None and robust.strategy.value == "DC"
    assert robust.t3_s == pytest.approx(robust.detection.t_min) and robust.t3_s == 5.0


def test_speed_gap_rule_replaces_sc(models, table):
    p, v = table.positions_m, table.velocities_mps
    first, _ = _views(p, v, models)
    gap = DecisionPolicy(sc_min_speed_gap_mps=100.0)
    forced, _ = _views(p, v, models, gap)
    assert np.any(first.strategy == LABEL_CODES["SC"])
    assert np.all(forced.strategy == LABEL_CODES["DC"])
    keep = first.strategy == LABEL_CODES["DC"]
    np.testing.assert_array_equal(forced.attribute[keep], first.attribute[keep])


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"own_positions_m": np.zeros((2, 4))}, "own_positions_m"),
    ({"own_velocities_mps": np.zeros((2, 2))}, "own_velocities_mps"),
    ({"other_positions_m": np.full((2, 2), np.nan)}, "other_positions_m"),
    ({"other_velocities_mps": np.ones((3, 2))}, "other_velocities_mps"),
])
def test_bad_input_names_the_field(models, kwargs, field):
    args = {"own_positions_m": [[0.0, 0.0], [1.0, 1.0]],
            "own_velocities_mps": [[1.0, 0.0], [1.0, 0.0]],
            "other_positions_m": [[10.0, 0.0], [11.0, 1.0]],
            "other_velocities_mps": [[-1.0, 0.0], [-1.0, 0.0]]} | kwargs
    with pytest.raises(ValueError, match=field):
        decide_batch(**args, models=models)


def test_bad_policy_values():
    with pytest.raises(ValueError, match="detection_radius_m"):
        DecisionPolicy(detection_radius_m=-1.0)
    with pytest.raises(ValueError, match="sc_max_p_dc"):
        DecisionPolicy(sc_max_p_dc=2.0)
    with pytest.raises(ValueError, match="detection_radius_m"):
        DecisionPolicy(detection_radius_m=1.0).radius_m(DEFAULT_CONFIG)


def test_identical_states_are_refused(models):
    with pytest.raises(ValueError, match="identical"):
        decide([0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [1.0, 0.0], models)


# ----------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------

def test_cli_decide(tmp_path, capsys):
    out, png = tmp_path / "d.json", tmp_path / "d.png"
    assert main(["decide", "--scenario", _scenario(tmp_path), "--json", str(out),
                 "--plot", str(png), "--models", str(SCDC_MODEL_DIR), "--policy",
                 "paper"]) == 0
    text = capsys.readouterr().out
    assert "UAV 1: role" in text and "reciprocal" in text and "executed" in text
    r = json.loads(out.read_text())
    assert r["reciprocal"] and sorted(r["roles"]) == ["A", "B"]
    assert r["collision_free"] and r["min_separation_m"] >= DEFAULT_CONFIG.d_col_m
    for uav in r["uavs"]:
        ms = uav["minimum_snap"]
        assert np.asarray(ms["coefficients"]).shape == (4, 8, 2)
        assert ms["times_s"] == uav["times_s"]
    assert r["uavs"][0]["strategy"] == r["uavs"][1]["strategy"] == r["strategy"]
    assert png.stat().st_size > 10_000


def test_cli_decide_default(tmp_path, capsys):
    """The default decision (README "The default decision"): the default set and policy, the
    bump on this crossing, both UAVs with the same parameters and opposite offsets."""
    out = tmp_path / "d.json"
    assert main(["decide", "--scenario", _scenario(tmp_path), "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["policy"] == DEFAULT_POLICY.to_dict() and r["strategy"] == "BP"
    assert r["reciprocal"] and r["collision_free"]
    a, b = r["uavs"]
    # Reciprocity is bit for bit (the same designation-ordered pair in both views).
    assert a["t_peak_s"] == b["t_peak_s"] and a["lateral_m"] == b["lateral_m"]
    assert np.dot(a["offset_m"], b["offset_m"]) < 0.0  # pushed apart, opposite sides
    np.testing.assert_array_equal(a["other_offset_m"], b["offset_m"])


def _scenario(tmp_path):
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"uavs": [{"position": [-25, 0], "velocity": [5, 0]},
                                         {"position": [0, -25], "velocity": [0, 5]}]}))
    return str(path)


@pytest.mark.parametrize(("args", "message"), [
    (["--scenario", "/nonexistent.json"], "--scenario"),
    (["--models", "/nonexistent-dir"], "--models"),
    (["--margin-quantile", "2"], "--margin-quantile"),
    (["--policy", "bold"], "--policy"),
])
def test_cli_decide_bad_input(capsys, args, message):
    assert main(["decide", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


def test_cli_decide_three_uavs_refused(tmp_path, capsys):
    path = tmp_path / "three.json"
    path.write_text(json.dumps({"uavs": [{"position": [0, k], "velocity": [1, 0]}
                                         for k in range(3)]}))
    assert main(["decide", "--scenario", str(path)]) == 2
    assert "uavs" in capsys.readouterr().err


def test_no_maneuver_codes_are_consistent(models):
    batch = decide_batch([[0.0, 0.0]], [[3.0, 0.0]], [[0.0, 20.0]], [[3.0, 0.0]], models)
    assert batch.strategy[0] == NO_MANEUVER and batch.trajectories is None
    assert np.isnan(batch.t2_s[0]) and np.isnan(batch.times_s[0]).all()
    pos, vel, acc = batch.reference(np.array([0.0, 1.0]))
    np.testing.assert_array_equal(vel[0, 0], [3.0, 0.0, 0.0])
    np.testing.assert_array_equal(pos[0, 1], [3.0, 0.0, 0.0])
    np.testing.assert_array_equal(acc, 0.0)


def test_decision_does_not_import_the_simulator_or_optimizers():
    """LAYOUT.md: the decision needs config, detection, models, maneuvers and minimum snap
    only; the simulator is imported lazily by the executed check (and by ORCA's and the
    evaluation's flights, so no module of decide/ loads it on import)."""
    import subprocess
    import sys

    code = ("import sys, trace_ocp.decide.decide, trace_ocp.learn, trace_ocp.decide.orca, "
            "trace_ocp.decide.evaluate, trace_ocp.decide.onboard; "
            "bad = [m for m in sys.modules if m.startswith(('trace_ocp.sim', "
            "'trace_ocp.optimize', 'trace_ocp.campaign', "
            "'casadi'))]; print(bad); sys.exit(bool(bad))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
