"""`python -m trace_ocp solve`: contract, paper §5.1 behaviour, and fly/solve consistency."""

import json

import pytest

from trace_ocp.cli import main
from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.scenario import BUILTIN

MANEUVER_KEYS = {"strategy", "solver", "t2_s", "energy_J", "energy_increase_pct",
                 "min_separation_m", "max_speed_mps", "feasible", "status", "wall_s",
                 "trajectory"}


def _solve(tmp_path, *args):
    out = tmp_path / "solve.json"
    assert main(["solve", *args, "--json", str(out)]) == 0
    return json.loads(out.read_text())


@pytest.fixture(scope="module")
def head_on(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("head_on")
    return _solve(tmp, "--demo", "head-on", "--solver", "both", "--plot", str(tmp / "h.png")), tmp


def test_head_on_dc_chosen_sc_infeasible(head_on):
    """Paper §5.1: near head-on, SC cannot separate the UAVs; DC can and is chosen."""
    result, tmp = head_on
    assert result["detection"]["collision"]
    entries = {(m["strategy"], m["solver"]): m for m in result["maneuvers"]}
    assert set(entries) == {("SC", "ipopt"), ("SC", "pso"), ("DC", "ipopt"), ("DC", "pso")}
    for m in entries.values():
        assert MANEUVER_KEYS <= set(m)
    dc, sc = entries[("DC", "ipopt")], entries[("SC", "ipopt")]
    assert dc["feasible"] and dc["min_separation_m"] >= DEFAULT_CONFIG.d_safe_m
    assert not sc["feasible"]
    assert result["chosen"] == "DC"
    assert {"iterations", "model_energy_J", "model_separation_m"} <= set(dc) and "phi_deg" in dc
    assert dc["phase"] == "energy"
    assert "delta_v_mps" in sc
    # Collinear head-on: no speed change separates them, and the feasibility phase says so.
    assert sc["status"] == "Separation_Out_Of_Reach" and sc["phase"] == "separation"
    assert sc["model_separation_m"] < DEFAULT_CONFIG.d_safe_m
    assert 0 <= dc["energy_increase_pct"] < 2.5
    assert (tmp / "h.png").read_bytes()[:4] == b"\x89PNG"


def test_fly_reproduces_solve_energy(head_on, tmp_path):
    """The same attributes given to `fly` give the same energy."""
    result, _ = head_on
    dc = next(m for m in result["maneuvers"] if m["strategy"] == "DC" and m["solver"] == "ipopt")
    out = tmp_path / "fly.json"
    assert main(["fly", "--strategy", "dc", "--t2", repr(dc["t2_s"]), "--phi-deg",
                 repr(dc["phi_deg"]), "--json", str(out)]) == 0
    flown = json.loads(out.read_text())
    assert flown["energy_J"] == pytest.approx(dc["energy_J"], rel=1e-9)
    assert flown["min_separation_m"] == pytest.approx(dc["min_separation_m"], abs=1e-6)


def test_overtaking_sc_feasible(tmp_path):
    result = _solve(tmp_path, "--demo", "overtaking", "--strategy", "sc")
    (sc,) = result["maneuvers"]
    assert sc["strategy"] == "SC" and sc["solver"] == "ipopt"
    assert sc["feasible"], sc
    assert result["chosen"] == "SC"


def test_shooting_transcription(tmp_path):
    """--transcription shooting solves the same NLP by single shooting; the entry says so."""
    result = _solve(tmp_path, "--demo", "head-on", "--strategy", "dc", "--transcription",
                    "shooting")
    (dc,) = result["maneuvers"]
    assert dc["solver"] == "ipopt" and dc["transcription"] == "shooting"
    assert dc["feasible"] and result["chosen"] == "DC"
    assert abs(dc["model_energy_J"] - dc["energy_J"]) / dc["energy_J"] < 1e-4


def test_transcription_names_agree_with_the_driver():
    from trace_ocp.optimize.ocp import driver
    from trace_ocp.solve.pair import TRANSCRIPTIONS

    assert TRANSCRIPTIONS == driver.TRANSCRIPTIONS


def test_deterministic(tmp_path):
    a = _solve(tmp_path, "--demo", "crossing", "--strategy", "dc", "--solver", "both")
    b = _solve(tmp_path, "--demo", "crossing", "--strategy", "dc", "--solver", "both")
    for m, n in zip(a["maneuvers"], b["maneuvers"], strict=True):
        m.pop("wall_s")
        n.pop("wall_s")
        assert m == n


def test_no_collision_is_not_an_error(tmp_path, capsys):
    f = tmp_path / "apart.json"
    f.write_text(json.dumps({"uavs": [{"position": [0, 0], "velocity": [1, 0]},
                                      {"position": [0, 50], "velocity": [1, 0]}]}))
    result = _solve(tmp_path, "--scenario", str(f))
    assert result["maneuvers"] == [] and result["chosen"] is None
    assert "no collision predicted" in capsys.readouterr().out


@pytest.mark.parametrize(("args", "needle"), [
    (["--demo", "nowhere"], "--demo"),
    (["--solver", "cplex"], "--solver"),
    (["--transcription", "multiple-shooting"], "--transcription"),
    (["--strategy", "ac"], "AC needs a 3-D scenario"),
    (["--scenario", "/nonexistent.json"], "--scenario"),
    (["--demo", "head-on", "--scenario", "x.json"], "--scenario"),
])
def test_bad_input_one_line_exit_2(args, needle, capsys):
    assert main(["solve", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err


def test_builtin_demos_collide():
    from trace_ocp.encounter import detect_all
    from trace_ocp.solve.pair import prepare

    for name, scenario in BUILTIN.items():
        if scenario.n_uavs > 2:
            det = detect_all(scenario.positions_m, scenario.velocities_mps)
            assert det.detections.collision.all(), name
        else:
            assert prepare(scenario).detection.collision, name


def test_each_uav_reports_its_own_assignment():
    """The two-UAV result lists every UAV's strategy, t2 and signed attribute, as the mixed
    maneuver does; by the reciprocal rule (checked from the file's states, not the code's
    roles): SC the faster UAV +δV and the other −δV, DC both +φ."""
    import numpy as np

    from trace_ocp.solve.pair import solve_encounter

    scenario = BUILTIN["overtaking"]
    speeds = np.linalg.norm(scenario.velocities_mps, axis=1)
    result = solve_encounter(scenario, ("SC", "DC"), ("boundary",), with_trajectories=False)
    for m in result["maneuvers"]:
        name = "delta_v_mps" if m["strategy"] == "SC" else "phi_deg"
        for i, uav in enumerate(m["uavs"]):
            assert uav["strategy"] == m["strategy"] and uav["t2_s"] == m["t2_s"]
            assert uav["role"] == result["roles"][i]
            sign = (1.0 if m["strategy"] == "DC" or speeds[i] == speeds.max() else -1.0)
            assert uav[name] == pytest.approx(sign * m[name], rel=1e-15)


def test_bump_solve_reports_both_uavs_shares_and_beats_dc(head_on, tmp_path):
    """`solve --strategy bp`: the bump on the head-on demo, checked against an independent
    flight of its parameters, each UAV's share and offset, and DC's optimum of the same
    encounter (the bump returns to the path, so it costs less than DC, issue #14's table)."""
    import numpy as np

    from trace_ocp.maneuvers.bump import BumpParams
    from trace_ocp.scenario import BUILTIN
    from trace_ocp.sim.bump import bump_problem, fly_bump

    result, _ = head_on
    dc = next(m for m in result["maneuvers"] if m["strategy"] == "DC" and m["solver"] == "ipopt")
    bump = _solve(tmp_path, "--demo", "head-on", "--strategy", "bp", "--plot",
                  str(tmp_path / "bp.png"))
    (bp,) = bump["maneuvers"]
    assert bp["strategy"] == bump["chosen"] == "BP" and bp["solver"] == "ipopt-bump"
    assert MANEUVER_KEYS <= set(bp)
    assert bp["feasible"] and bp["min_separation_m"] >= DEFAULT_CONFIG.d_safe_m
    assert 0 < bp["energy_increase_pct"] < dc["energy_increase_pct"]
    assert bp["off_path_m"] < 0.05 and bp["followed_reference"]
    scenario = BUILTIN["head-on"]
    problem = bump_problem(scenario.positions_m, scenario.velocities_mps)
    params = BumpParams(*(bp[k] for k in ("t_peak_s", "t_end_s", "lateral_m", "split")))
    flight = fly_bump(problem, params.array())
    assert float(flight.energy_J[0].sum()) == pytest.approx(bp["energy_J"], rel=1e-12)
    shares = [u["share"] for u in bp["uavs"]]
    offsets = np.array([u["offset_m"] for u in bp["uavs"]])
    assert sum(shares) == pytest.approx(1.0)
    assert {u["role"]: u["share"] for u in bp["uavs"]}["A"] == pytest.approx(params.split)
    # The two offsets are opposite, and together the pair's lateral offset.
    assert np.linalg.norm(offsets[0] - offsets[1]) == pytest.approx(params.lateral_m)
    assert float(offsets[0] @ offsets[1]) <= 0.0
    assert (tmp_path / "bp.png").read_bytes()[:4] == b"\x89PNG"
