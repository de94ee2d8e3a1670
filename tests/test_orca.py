"""The ORCA baseline (trace_ocp/decide/orca.py) and its place in `evaluate` (docs/orca.md).

Independent checks: the closest approach of a constant relative velocity in closed form (ORCA's
guarantee that the chosen velocities are collision-free for τ), the equal-and-opposite change of
two reciprocal agents, RVO2's own half-planes, and a stall counter written out by hand.
"""

import sys

import numpy as np
import pytest

pytest.importorskip("pyrvo", reason="ORCA tests need the optional extra: pip install -e '.[orca]'")

from trace_ocp.cli import main
from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.dataset import load_dataset
from trace_ocp.decide import orca
from trace_ocp.decide.evaluate import (
    baseline_comparison,
    baselines_text,
    check_baselines,
    encounters,
    plot_baselines,
)
from trace_ocp.decide.orca import OrcaSettings, fly_orca, orca_plan, symmetric_encounters
from trace_ocp.learn import DecisionModels
from trace_ocp.learn.persist import SCDC_MODEL_DIR

DATA = "data/trace-doe-4271-seed0.npz"


@pytest.fixture(scope="module")
def table():
    t = encounters(load_dataset(DATA)[0], "test")
    # One encounter per 30° range, in data-set order: fixed, spread over the geometry.
    bins = np.minimum(t.approach_angle_deg // 30, 5).astype(int)
    return t.subset(np.array([np.flatnonzero(bins == b)[0] for b in range(6)]))


@pytest.fixture(scope="module")
def flown(table):
    return fly_orca(table.positions_m, table.velocities_mps)


def _closest_approach_m(p_rel, v_rel, horizon_s):
    """min over t in [0, τ] of |p_rel + t v_rel|, closed form."""
    t = np.clip(-np.dot(p_rel, v_rel) / np.dot(v_rel, v_rel), 0.0, horizon_s)
    return float(np.linalg.norm(p_rel + t * v_rel))


def test_keeps_d_safe_flown_and_in_the_plan(flown):
    s = orca.DEFAULT_SETTINGS
    assert np.all(flown.min_separation_m >= DEFAULT_CONFIG.d_safe_m)
    # RVO2 keeps 2r in its plan, up to single precision.
    assert np.all(flown.planned_min_separation_m >= 2 * s.radius_m() - 1e-4)
    assert np.all(flown.feasible) and not flown.lost_control.any()
    assert np.all(flown.max_speed_mps <= DEFAULT_CONFIG.v_max_mps)
    assert np.all(flown.energy_increase_pct > 0)
    assert not flown.deadlocked.any()


def test_returns_toward_the_path(table, flown):
    # Largest deviation from the schedule during the plan, against the end of the plan.
    peak = []
    for plan, p0, v0 in zip(flown.plans, table.positions_m, table.velocities_mps, strict=True):
        t = np.arange(plan.positions_m.shape[1]) * DEFAULT_CONFIG.outer_dt_s
        sched = p0[:, None] + v0[:, None] * t[None, :, None]
        peak.append(np.linalg.norm(plan.positions_m - sched, axis=-1).max())
    assert np.all(flown.off_schedule_m < 0.5 * np.asarray(peak))
    # Without the return-to-path preference, the sidestep stays.
    stay = fly_orca(table.positions_m, table.velocities_mps,
                    settings=OrcaSettings(return_gain_per_s=0.0))
    assert np.all(flown.off_path_m < stay.off_path_m)
    assert np.median(stay.off_path_m) > 3 * np.median(flown.off_path_m)


def test_one_step_is_collision_free_and_reciprocal():
    import pyrvo

    s = OrcaSettings()
    r = s.radius_m()
    # Converging, offset, both preferring their current velocity; not symmetric.
    p = np.array([[0.0, 0.0], [14.0, 1.0]])
    v = np.array([[3.0, 0.0], [-2.0, 0.3]])
    sim = pyrvo.RVOSimulator()
    sim.set_time_step(DEFAULT_CONFIG.outer_dt_s)
    for u in range(2):
        sim.add_agent(tuple(p[u]), s.neighbor_distance_m, 1, s.time_horizon_s,
                      s.time_horizon_s, r, DEFAULT_CONFIG.v_max_mps, tuple(v[u]))
        sim.set_agent_pref_velocity(u, tuple(v[u]))
    assert _closest_approach_m(p[1] - p[0], v[1] - v[0], s.time_horizon_s) < 2 * r
    sim.do_step()
    new = np.array([sim.get_agent_velocity(u).to_tuple() for u in range(2)])
    # ORCA's guarantee, checked in closed form: the new relative velocity keeps 2r for τ.
    d = _closest_approach_m(p[1] - p[0], new[1] - new[0], s.time_horizon_s)
    assert d == pytest.approx(2 * r, abs=1e-3)
    # Reciprocity: each takes half of the smallest change, in opposite directions.
    np.testing.assert_allclose(new[0] - v[0], -(new[1] - v[1]), atol=1e-5)
    assert np.linalg.norm(new[0] - v[0]) > 0.1
    # And each new velocity lies in its own half-plane (left of RVO2's line).
    for u in range(2):
        for k in range(sim.get_agent_num_orca_lines(u)):
            direction, point = (np.array(x) for x in sim.get_agent_orca_line(u, k))
            det = direction[0] * (point[1] - new[u, 1]) - direction[1] * (point[0] - new[u, 0])
            assert det <= 1e-5


def test_free_encounter_keeps_the_straight_path():
    p = np.array([[0.0, 0.0], [0.0, 40.0]])
    v = np.array([[5.0, 0.0], [5.0, 0.0]])  # side by side, 40 m apart
    plan = orca_plan(p, v)
    t = np.arange(plan.positions_m.shape[1]) * DEFAULT_CONFIG.outer_dt_s
    np.testing.assert_allclose(plan.positions_m, p[:, None] + v[:, None] * t[None, :, None],
                               atol=1e-3)


def test_exact_head_on_deadlocks_with_a_short_horizon():
    p, v = symmetric_encounters()["exact head-on"]
    short = fly_orca(p[None], v[None], settings=OrcaSettings(time_horizon_s=3.0))
    assert short.deadlocked[0] and short.stalled[0].all()
    # Stopped nose to nose, far behind the schedule, still apart.
    assert short.off_schedule_m[0] > 20.0
    assert short.min_separation_m[0] >= DEFAULT_CONFIG.d_safe_m
    # τ = t_col: RVO2's tie-break turns both the same way (each to its right), no deadlock.
    default = fly_orca(p[None], v[None])
    assert not default.deadlocked[0] and default.off_schedule_m[0] < 1.0


def test_stall_counter_by_hand():
    s = OrcaSettings(stall_duration_s=0.15)  # three outer ticks
    v0 = np.array([[4.0, 0.0], [4.0, 0.0]])
    speeds = np.full((2, 10), 4.0)
    speeds[0, 2:4] = 0.1   # two slow ticks: not a stall
    speeds[1, 5:8] = 0.1   # three: a stall
    vel = np.stack([speeds, np.zeros_like(speeds)], axis=-1)
    assert orca._stalled(vel, v0, s, DEFAULT_CONFIG).tolist() == [False, True]


@pytest.mark.parametrize("field, value", [
    ("safety_margin_m", -0.1), ("time_horizon_s", 0.0), ("neighbor_distance_m", float("nan")),
    ("return_gain_per_s", -1.0), ("waypoint_interval_s", True), ("stall_speed_fraction", 1.5),
    ("stall_duration_s", "1"),
])
def test_bad_settings_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        OrcaSettings(**{field: value})


@pytest.mark.parametrize("field, value", [("waypoint_interval_s", 0.07),
                                          ("waypoint_interval_s", 13.0),
                                          ("stall_duration_s", 0.01)])
def test_settings_off_the_time_grid_name_the_field(field, value):
    p, v = symmetric_encounters()["exact head-on"]
    with pytest.raises(ValueError, match=field):
        orca_plan(p, v, settings=OrcaSettings(**{field: value}))


def test_bad_states_name_the_argument():
    p, v = symmetric_encounters()["exact head-on"]
    with pytest.raises(ValueError, match="positions_m"):
        orca_plan(np.zeros((2, 3)), v)
    with pytest.raises(ValueError, match="velocities_mps"):
        orca_plan(p, v[:1].repeat(3, axis=0))


def test_missing_extra_is_named(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrvo", None)
    assert not orca.available()
    with pytest.raises(ImportError, match=r"\.\[orca\]"):
        orca_plan(*symmetric_encounters()["exact head-on"])
    with pytest.raises(ValueError, match="--baselines"):
        check_baselines(("orca",))


def test_evaluate_side_by_side(table, tmp_path):
    comp = baseline_comparison(table.subset(np.arange(3)), DecisionModels.load(SCDC_MODEL_DIR))
    assert list(comp["methods"]) == ["TRACE (learned)", "data-set optimum", "ORCA"]
    orca_row = comp["methods"]["ORCA"]
    assert orca_row["n"] == 3 and orca_row["safe_pct"] == 100.0
    assert sum(b["ORCA"]["n"] for b in comp["by_angle"]) == 3
    cases = {(c["case"], c["method"]): c for c in comp["symmetric_cases"]}
    assert cases[("exact head-on", "ORCA tau 3 s")]["deadlocked"]
    assert not cases[("exact head-on", "TRACE (learned)")]["deadlocked"]
    text = "\n".join(baselines_text(comp))
    assert "ORCA" in text and "exact 90° crossing" in text
    assert plot_baselines(comp, tmp_path / "b.png").stat().st_size > 0
    with pytest.raises(ValueError, match="--baselines"):
        check_baselines(("rvo3",))


def test_cli_refuses_an_unknown_baseline(capsys):
    assert main(["evaluate", "--baselines", "rvo3"]) == 2
    assert "--baselines" in capsys.readouterr().err


def test_states_outside_the_envelope_are_refused():
    """ORCA applies the same physical envelope as every other entry (envelope.py)."""
    p = np.array([[-20.0, 0.0], [20.0, 0.5]])
    with pytest.raises(ValueError, match=r"velocities_mps.*V_max"):
        orca.orca_plan(p, np.array([[20.0, 0.0], [-4.0, 0.0]]))
    with pytest.raises(ValueError, match="coincides"):
        orca.orca_plan(np.zeros((2, 2)), np.array([[4.0, 0.0], [-4.0, 0.0]]))
