"""The physical envelope (trace_ocp.envelope): one definition from the config, applied at every
entry — scenario files and flags (one line, exit 2, naming the file, field and unit), the
detection, maneuver, flight, solve and decision API (ValueError naming the argument)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trace_ocp.cli import main
from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.encounter import detect, detect_batch
from trace_ocp.maneuvers.waypoints import plan
from trace_ocp.scenario import BUILTIN, Scenario
from trace_ocp.sim.flight import fly_straight
from trace_ocp.solve.pair import prepare, solve_encounter

C = DEFAULT_CONFIG
HEAD_ON = BUILTIN["head-on"]


def _scenario_file(tmp_path, uavs: list[dict]) -> str:
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"uavs": uavs}))
    return str(path)


def _one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    return err


@pytest.mark.parametrize(("uavs", "message"), [
    ([{"position": [-20, 0], "velocity": [1e6, 0]}, {"position": [20, 0.5], "velocity": [-4, 0]}],
     "uavs[0].velocity: speed 1e+06 m/s exceeds V_max = 15 m/s"),
    ([{"position": [-20, 0], "velocity": [4, 0]}, {"position": [20, 0.5], "velocity": [-12, -12]}],
     "uavs[1].velocity: speed 16.9706 m/s exceeds V_max = 15 m/s"),
    ([{"position": [1e308, 0], "velocity": [4, 0]}, {"position": [-1e308, 0], "velocity": [-4, 0]}],
     "uavs[0].position: coordinates must lie within ±1e+06 m"),
    ([{"position": [0, 0, 0], "velocity": [4, 0, 0]},
      {"position": [0, 0, 0], "velocity": [0, 4, 0]}],
     "uavs[1].position: coincides with uavs[0].position"),
    ([{"position": [-20, 0], "velocity": [0, 0]}, {"position": [20, 0.5], "velocity": [-4, 0]}],
     "uavs[0].velocity: speed 0 m/s; every UAV needs a non-zero speed"),
    ([{"position": [-20, 0], "velocity": [4, 0]},
      {"position": [20, 0.5], "velocity": [-1e-200, 0]}],
     "uavs[1].velocity: speed 1e-200 m/s, zero to machine precision; every UAV needs"),
])
@pytest.mark.parametrize("command", ["fly", "solve", "decide"])
def test_scenario_outside_the_envelope_is_refused_naming_file_field_unit(
        tmp_path, capsys, uavs, message, command):
    path = _scenario_file(tmp_path, uavs)
    assert main([command, "--scenario", path]) == 2
    err = _one_line(capsys)
    assert message in err and "s.json" in err


def test_the_envelope_boundary_itself_is_accepted(tmp_path, capsys):
    """V_max exactly (as the DoE draws it) and coordinates at ±position_max_m fly."""
    far = C.position_max_m
    path = _scenario_file(tmp_path, [
        {"position": [-far, 0], "velocity": [C.v_max_mps, 0]},
        {"position": [far, 0], "velocity": [-C.v_max_mps * math.cos(0.3),
                                            C.v_max_mps * math.sin(0.3)]}])
    out = tmp_path / "out.json"
    assert main(["fly", "--scenario", path, "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["detection"]["collision"] is False
    # They close at under 2 V_max for the 12 s horizon.
    assert 2 * far - 2 * C.v_max_mps * C.horizon_s < result["min_separation_m"] < 2 * far
    assert result["energy_J"] is not None and result["feasible"] is True


def test_collision_that_has_begun_is_refused_for_maneuvers(tmp_path, capsys):
    path = _scenario_file(tmp_path, [{"position": [0, 0], "velocity": [4, 0]},
                                     {"position": [1, 0], "velocity": [-4, 0]}])
    for argv in (["fly", "--scenario", path, "--strategy", "dc", "--phi-deg", "5"],
                 ["solve", "--scenario", path, "--solver", "boundary"]):
        assert main(argv) == 2
        err = _one_line(capsys)
        assert "1 m apart at t = 0, already within d_col = 1.5 m" in err, err
        assert "t_col_s" not in err and "s.json" in err
    # Without a maneuver the flight itself is reported (they collide).
    out = tmp_path / "out.json"
    assert main(["fly", "--scenario", path, "--json", str(out)]) == 0
    assert json.loads(out.read_text())["collision_free"] is False


def test_ac_on_a_2d_scenario_is_refused_by_fly_like_solve(capsys):
    assert main(["fly", "--strategy", "ac", "--psi-deg", "5"]) == 2
    fly_err = _one_line(capsys)
    assert main(["solve", "--strategy", "ac"]) == 2
    assert fly_err == _one_line(capsys)
    assert "AC needs a 3-D scenario" in fly_err


# ------------------------------------------------------------------------------------------ API

def test_detect_refuses_speeds_beyond_v_max_instead_of_answering_wrong():
    # Head-on at 1e200 m/s: |w|² overflows; the answer used to be collision=False.
    with pytest.raises(ValueError, match=r"v_a: speed 1e\+200 m/s exceeds V_max = 15 m/s"):
        detect([-1e3, 0], [1e200, 0], [1e3, 0], [-1e200, 0])
    with pytest.raises(ValueError, match=r"p_b: coordinates must lie within ±1e\+06 m"):
        detect([0, 0], [1, 0], [1e307, 0], [-1, 0])
    with pytest.raises(ValueError, match=r"v_b\[1\]: speed"):
        detect_batch(np.zeros((2, 2)), np.ones((2, 2)), np.ones((2, 2)), [[1, 0], [16, 0]])
    # A sensed state may exceed V_max by the config's margin, through the explicit override.
    det = detect([-30, 0], [16, 0], [30, 0], [-4, 0], speed_limit_mps=C.sensed_speed_limit_mps)
    assert det.collision and det.t_col == pytest.approx((60 - 1.5) / 20)
    with pytest.raises(ValueError, match="speed_limit_mps"):
        detect([-30, 0], [16, 0], [30, 0], [-4, 0], speed_limit_mps=-1.0)


finite_position = st.floats(-C.position_max_m, C.position_max_m, allow_nan=False)
component = st.one_of(st.floats(-C.v_max_mps / math.sqrt(3), C.v_max_mps / math.sqrt(3),
                                allow_nan=False),
                      st.sampled_from([0.0, 5e-324, -5e-324, 1e-300, 1e-160]))


@settings(max_examples=300, deadline=None)
@given(dim=st.sampled_from([2, 3]), data=st.data(),
       d_col=st.one_of(st.none(), st.floats(1e-300, 1e300)),
       horizon=st.one_of(st.none(), st.floats(1e-300, 1e300)))
def test_detect_never_returns_nan_inside_the_envelope(dim, data, d_col, horizon):
    vec = {"p": st.lists(finite_position, min_size=dim, max_size=dim),
           "v": st.lists(component, min_size=dim, max_size=dim)}
    p_a, v_a, p_b, v_b = (data.draw(vec[k]) for k in "pvpv")
    det = detect(p_a, v_a, p_b, v_b, d_col=d_col, horizon_s=horizon)
    assert math.isfinite(det.t_min) and math.isfinite(det.d_min)
    assert det.t_col is None or math.isfinite(det.t_col)


def test_maneuver_and_flight_api_refuse_states_outside_the_envelope():
    p, v = HEAD_ON.positions_m, HEAD_ON.velocities_mps
    with pytest.raises(ValueError, match=r"velocities_mps\[1\]: speed 40 m/s exceeds V_max"):
        plan("dc", p, v * [[1.0], [10.0]], 4.8, 0.5, 0.1)
    with pytest.raises(ValueError, match=r"positions_m\[0\]: coordinates must lie within"):
        fly_straight(p - [[1e7, 0.0], [0.0, 0.0]], v)
    with pytest.raises(ValueError, match=r"uavs\[0\].velocity: speed 4e\+06 m/s"):
        prepare(Scenario(p, v * [[1e6], [1.0]]))
    with pytest.raises(ValueError, match=r"uavs\[1\].position: coordinates"):
        solve_encounter(Scenario(p * [[1.0], [1e300]], v), solvers=("boundary",))
    # Another config's envelope is the one applied.
    fast = C.replace(v_max_mps=50.0)
    enc = prepare(Scenario(p, v * 10.0), fast)
    assert enc.detection.collision


def test_envelope_fields_are_validated_by_name():
    for field, value in (("position_max_m", 0.0), ("position_max_m", 1e12),
                         ("sensed_speed_margin_mps", -1.0), ("tracking_tol_m", math.nan)):
        with pytest.raises(ValueError, match=field):
            C.replace(**{field: value})
