"""Timing the maneuver on the closest approach (maneuvers.apex_time, solve/campaign --timing)."""

from __future__ import annotations

import math
import sqlite3

import numpy as np
import pytest

from trace_ocp import cli
from trace_ocp.campaign import runner
from trace_ocp.campaign.runner import CampaignError
from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.maneuvers.waypoints import TIMINGS, apex_time, plan
from trace_ocp.scenario import Scenario
from trace_ocp.sim.flight import fly_plan
from trace_ocp.solve.pair import prepare, solve_encounter

# A 0.5 m/s head-on with 0.1 m of lateral offset (issue #12's example): the pair closes at
# 1 m/s from 6.5 m, so by hand d(t) = sqrt((6.5 − t)² + 0.1²): within d_col = 1.5 m at
# t_col = 6.5 − sqrt(1.5² − 0.1²) and closest at t_min = 6.5 s.
SLOW = Scenario(np.array([[-3.25, 0.0], [3.25, 0.1]]), np.array([[0.5, 0.0], [-0.5, 0.0]]))
SLOW_T_COL_S = 6.5 - math.sqrt(1.5**2 - 0.1**2)
SLOW_T_MIN_S = 6.5


def test_apex_by_hand():
    cfg = DEFAULT_CONFIG
    assert apex_time(5.0, 6.5, "paper") == 5.0
    assert apex_time(5.0, 6.5, "closest") == 6.5
    # A later closest approach is capped where the earliest start still lies in μ·t_col:
    # t3_max = (t5 − t2_min + μ·t_col)/2 = (12 − 0.1 + 3)/2 = 7.45 s.
    cap = 0.5 * (cfg.horizon_s - cfg.t2_min_s + cfg.mu * 5.0)
    assert cap == pytest.approx(7.45)
    assert apex_time(5.0, 11.0, "closest") == pytest.approx(cap)
    # Never before t_col (a closest approach at t_col itself: the rules agree).
    assert apex_time(5.0, 5.0, "closest") == 5.0
    assert TIMINGS == ("paper", "closest")


@pytest.mark.parametrize(("args", "name"), [
    ((5.0, 6.5, "late"), "timing"), ((math.nan, 6.5, "closest"), "t_col_s"),
    ((5.0, -1.0, "closest"), "t_min_s"), ((5.0, math.inf, "paper"), "t_min_s"),
])
def test_apex_refuses_bad_input_by_name(args, name):
    with pytest.raises(ValueError, match=name):
        apex_time(*args)


def test_prepare_times_the_slow_head_on_on_its_closest_approach():
    paper, closest = prepare(SLOW), prepare(SLOW, timing="closest")
    assert paper.detection.t_col == pytest.approx(SLOW_T_COL_S, abs=1e-12)
    assert paper.apex_s == paper.detection.t_col
    assert closest.apex_s == pytest.approx(SLOW_T_MIN_S, abs=1e-12)
    with pytest.raises(ValueError, match="--timing"):
        prepare(SLOW, timing="soon")


def test_closest_timing_separates_the_slow_pair_further():
    """DC with the paper's apex cannot open 3 m at 0.5 m/s; placed on the closest approach the
    same φ bound opens more. Each reported row is re-flown from its own (t2, φ, t3)."""
    paper = solve_encounter(SLOW, ("DC",), ("boundary",), with_trajectories=False)
    closest = solve_encounter(SLOW, ("DC",), ("boundary",), with_trajectories=False,
                              timing="closest")
    assert paper["timing"] == "paper" and paper["apex_s"] == paper["detection"]["t_col_s"]
    assert closest["timing"] == "closest"
    assert closest["apex_s"] == pytest.approx(SLOW_T_MIN_S, abs=1e-12)
    d_paper = paper["maneuvers"][0]["min_separation_m"]
    d_closest = closest["maneuvers"][0]["min_separation_m"]
    assert d_closest > d_paper + 0.5
    enc = prepare(SLOW)
    for result in (paper, closest):
        m = result["maneuvers"][0]
        flight = fly_plan(plan("DC", enc.positions_m, enc.velocities_mps, result["apex_s"],
                               m["t2_s"], math.radians(m["phi_deg"])), record=False)
        assert flight.min_separation_m[0] == pytest.approx(m["min_separation_m"], abs=1e-9)


def test_mixed_maneuver_refuses_closest_timing():
    from trace_ocp.scenario import BUILTIN

    with pytest.raises(ValueError, match="--timing"):
        solve_encounter(BUILTIN["paper-4uav"], timing="closest")


def test_cli_reports_the_apex(capsys, tmp_path):
    path = tmp_path / "slow.json"
    path.write_text('{"uavs": [{"position": [-3.25, 0.0], "velocity": [0.5, 0.0]},'
                    ' {"position": [3.25, 0.1], "velocity": [-0.5, 0.0]}]}')
    assert cli.main(["fly", "--scenario", str(path), "--strategy", "dc", "--phi-deg", "30",
                     "--timing", "closest"]) == 0
    assert "apex t3=6.500 s (closest timing)" in capsys.readouterr().out
    assert cli.main(["solve", "--scenario", str(path), "--timing", "late"]) == cli.EXIT_USAGE


N, SEED = 3, 5


@pytest.fixture(scope="module")
def closest_db(dask_cluster, tmp_path_factory):
    """The closest-approach timing's campaign, on the session's cluster (tests/conftest.py)."""
    db = tmp_path_factory.mktemp("timing") / "closest.sqlite"
    result = runner.run_campaign(N, SEED, db, solver="boundary",
                                 scheduler=dask_cluster.address, progress=False,
                                 timing="closest")
    assert result["done"] == N and result["failed_pending"] == 0
    return db


def test_campaign_records_its_timing_and_rows_fly_from_it(closest_db, tmp_path):
    out = tmp_path / "d.npz"
    assert cli.main(["dataset", "--db", str(closest_db), "--out", str(out)]) == 0
    from trace_ocp.dataset import load_dataset

    _, prov = load_dataset(out)
    assert prov["campaign"]["timing"] == "closest"
    con = sqlite3.connect(closest_db)
    con.row_factory = sqlite3.Row
    enc = {r["id"]: r for r in con.execute("SELECT * FROM encounters")}
    for m in con.execute("SELECT * FROM maneuvers WHERE strategy = 'DC'"):
        e = d = enc[m["encounter_id"]]
        t3 = apex_time(e["t_col_s"], e["t_min_s"], "closest")
        assert t3 >= e["t_col_s"]
        p = np.array([[d["p_a_x_m"], d["p_a_y_m"]], [d["p_b_x_m"], d["p_b_y_m"]]])
        v = np.array([[d["v_a_x_mps"], d["v_a_y_mps"]], [d["v_b_x_mps"], d["v_b_y_mps"]]])
        flight = fly_plan(plan("DC", p, v, t3, m["t2_s"], math.radians(m["phi_deg"])),
                          record=False)
        assert flight.energy_J[0].sum() == pytest.approx(m["energy_J"], rel=1e-12)
    con.close()


def test_campaign_timing_is_part_of_its_identity(closest_db, tmp_path):
    from tests.test_campaign import copy_db

    db = copy_db(closest_db, tmp_path / "c.sqlite")
    with pytest.raises(CampaignError, match="timing='closest', not 'paper'"):
        runner.run_campaign(N, SEED, db, solver="boundary", workers=1, progress=False)
    # A database written before the timing existed is the paper's timing.
    con = sqlite3.connect(db)
    con.execute("DELETE FROM campaign WHERE key = 'timing'")
    con.commit()
    con.close()
    with pytest.raises(CampaignError, match="timing='paper', not 'closest'"):
        runner.run_campaign(N, SEED, db, solver="boundary", workers=1, progress=False,
                            timing="closest")
    with pytest.raises(ValueError, match="--timing"):
        runner.run_campaign(N, SEED, tmp_path / "x.sqlite", progress=False, timing="late")


# ----------------------------------------------------------------------------------------------
# The comparison of the two timings (trace_ocp.campaign.timing)
# ----------------------------------------------------------------------------------------------

def test_compare_timings_by_hand():
    from trace_ocp.campaign.timing import compare_timings

    inf = math.inf
    # Four encounters, one per angle range: SC/DC feasibility and energy increases (%).
    paper = {"approach_angle_deg": np.array([10.0, 60.0, 100.0, 170.0]),
             "sc_feasible": np.array([True, False, False, False]),
             "sc_energy_increase_pct": np.array([0.05, inf, inf, inf]),
             "dc_feasible": np.array([True, True, False, False]),
             "dc_energy_increase_pct": np.array([0.04, 0.06, 0.9, inf])}
    closest = {"approach_angle_deg": paper["approach_angle_deg"],
               "sc_feasible": np.array([True, False, False, False]),
               "sc_energy_increase_pct": np.array([0.03, inf, inf, inf]),
               "dc_feasible": np.array([True, False, True, False]),
               "dc_energy_increase_pct": np.array([0.035, 0.07, 0.02, inf])}
    out = compare_timings(paper, closest, ("SC", "DC"))
    f = out["all"]
    assert f["feasible_pct"] == {"paper": 50.0, "closest": 50.0, "better of both": 75.0}
    assert f["infeasible"] == {"paper": 2, "closest": 2, "better of both": 1}
    assert f["gained_by_closest"] == 1 and f["lost_by_closest"] == 1
    # Feasible under both: encounter 0 only; cheapest 0.04 (paper DC) and 0.03 (closest SC).
    assert f["median_increase_pct"] == {"paper": 0.04, "closest": 0.03,
                                        "better of both": 0.03}
    assert f["closest_cheaper_pct"] == 100.0
    assert out["by_angle"]["90-135°"]["feasible_pct"]["closest"] == 100.0
    assert out["by_angle"]["135-180°"]["median_increase_pct"]["paper"] is None


def test_timing_cli_on_two_campaigns(closest_db, dask_cluster, tmp_path, capsys):
    from trace_ocp.campaign import timing

    paper_db = tmp_path / "paper.sqlite"
    runner.run_campaign(N, SEED, paper_db, solver="boundary", scheduler=dask_cluster.address,
                        progress=False)
    paper, closest = tmp_path / "paper.npz", tmp_path / "closest.npz"
    for db, out in ((paper_db, paper), (closest_db, closest)):
        assert cli.main(["dataset", "--db", str(db), "--out", str(out)]) == 0
    capsys.readouterr()
    assert timing.main(["--paper", str(paper), "--closest", str(closest),
                        "--out", str(tmp_path / "t")]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith("| approach angle") and "| all | 3 |" in printed
    assert {p.name for p in (tmp_path / "t").iterdir()} == {"timing.json", "timing.md",
                                                           "timing.png"}
    # Swapped, the data sets are refused by what they are, in one line.
    assert timing.main(["--paper", str(closest), "--closest", str(paper),
                        "--out", str(tmp_path / "u")]) == 2
    assert "--paper: is a campaign with timing 'closest'" in capsys.readouterr().err
    assert timing.main(["--paper", str(paper), "--closest", str(closest), "--out",
                        str(tmp_path / "v"), "--strategies", "AC"]) == 2
    assert "--strategies" in capsys.readouterr().err
