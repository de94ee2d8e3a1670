"""`python -m trace_ocp fly`: output contract, plots, and one-line errors with exit status 2."""

import json
import subprocess
import sys

import numpy as np
import pytest

from trace_ocp.cli import main
from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.scenario import BUILTIN


def _fly(tmp_path, *args):
    out = tmp_path / "out.json"
    code = main(["fly", *args, "--json", str(out)])
    assert code == 0
    return json.loads(out.read_text())


def test_default_is_head_on_no_maneuver(tmp_path, capsys):
    result = _fly(tmp_path)
    assert "detection: collision=True" in capsys.readouterr().out
    assert result["scenario"] == BUILTIN["head-on"].to_dict()
    det = result["detection"]
    assert det["collision"] and 0 < det["t_col_s"] < 5.0
    assert result["min_separation_m"] == pytest.approx(0.5, abs=0.01)
    assert result["energy_J"] == pytest.approx(sum(u["energy_J"] for u in result["uavs"]))
    assert result["energy_increase_pct"] == pytest.approx(0.0, abs=1e-9)
    traj = result["trajectory"]
    t = np.asarray(traj["t"])
    assert t[0] == 0.0 and t[-1] == pytest.approx(12.0) and t.size == 1201
    assert np.asarray(traj["positions"]).shape == (2, 1201, 3)


def test_dc_maneuver_contract(tmp_path):
    scenario = tmp_path / "s.json"
    # UAVs listed B first: the output keeps the file's order and says who is A.
    data = BUILTIN["head-on"].to_dict()
    data["uavs"].reverse()
    scenario.write_text(json.dumps(data))
    png = tmp_path / "dc.png"
    result = _fly(tmp_path, "--scenario", str(scenario), "--strategy", "dc", "--t2", "0.5",
                  "--phi-deg", "10", "--plot", str(png))
    assert result["strategy"] == "DC" and result["phi_deg"] == pytest.approx(10.0)
    assert sorted(result["roles"]) == ["A", "B"]
    assert [u["role"] for u in result["uavs"]] == result["roles"]
    assert result["min_separation_m"] > result["baseline"]["min_separation_m"] + 2.0
    assert result["energy_J"] > result["baseline"]["energy_J"]
    positions = np.asarray(result["trajectory"]["positions"])
    for k, uav in enumerate(data["uavs"]):
        np.testing.assert_allclose(positions[k, 0, :2], uav["position"], atol=1e-9)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_json_energy_matches_library(tmp_path):
    from trace_ocp.maneuvers.waypoints import plan
    from trace_ocp.sim.flight import fly_plan

    s = BUILTIN["crossing"]
    scenario = tmp_path / "s.json"
    scenario.write_text(json.dumps(s.to_dict()))
    result = _fly(tmp_path, "--scenario", str(scenario), "--strategy", "sc", "--t2", "1.0",
                  "--delta-v", "1.2")
    a = result["roles"].index("A")
    order = [a, 1 - a]
    p = plan("sc", s.positions_m[order], s.velocities_mps[order], result["detection"]["t_col_s"],
             1.0, 1.2)
    assert result["energy_J"] == pytest.approx(float(fly_plan(p).energy_J[0].sum()), rel=1e-12)


def test_ac_on_3d_scenario(tmp_path):
    scenario = tmp_path / "s.json"
    scenario.write_text(json.dumps({"uavs": [
        {"position": [-20, 0, 10], "velocity": [4, 0, 0]},
        {"position": [20, 0.5, 10], "velocity": [-4, 0, 0]}]}))
    result = _fly(tmp_path, "--scenario", str(scenario), "--strategy", "ac", "--psi-deg", "8",
                  "--plot", str(tmp_path / "ac.png"))
    z = np.asarray(result["trajectory"]["positions"])[:, :, 2]
    a = result["roles"].index("A")
    assert z[a].max() > 12.0 and z[1 - a].min() < 8.0
    assert result["min_separation_m"] > DEFAULT_CONFIG.d_col_m


@pytest.mark.parametrize(("args", "needle"), [
    (["--scenario", "/nonexistent.json"], "--scenario"),
    (["--strategy", "dc"], "--phi-deg"),
    (["--strategy", "dc", "--phi-deg", "10", "--delta-v", "1"], "--delta-v"),
    (["--strategy", "dc", "--phi-deg", "45"], "phi"),
    (["--strategy", "sc", "--delta-v", "1", "--t2", "4"], "t2"),
    (["--phi-deg", "5"], "--phi-deg"),
    (["--strategy", "xx"], "strategy"),
    (["--t2", "nan", "--strategy", "dc", "--phi-deg", "5"], "t2"),
])
def test_bad_arguments_one_line_exit_2(args, needle, capsys):
    assert main(["fly", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err


@pytest.mark.parametrize(("content", "needle"), [
    ("not json", "not valid JSON"),
    ('{"uavs": []}', "uavs"),
    ('{"uavs": [{"position": [0, 0]}, {"position": [1, 0], "velocity": [1, 0]}]}',
     "uavs[0].velocity"),
    ('{"uavs": [{"position": [0, 0], "velocity": [1, "a"]}, '
     '{"position": [1, 0], "velocity": [1, 0]}]}', "uavs[0].velocity"),
    ('{"uavs": [{"position": [0, 0, 0], "velocity": [1, 0]}, '
     '{"position": [1, 0], "velocity": [1, 0]}]}', "dimension"),
])
def test_bad_files_one_line_exit_2(tmp_path, content, needle, capsys):
    f = tmp_path / "bad.json"
    f.write_text(content)
    assert main(["fly", "--scenario", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err


def test_no_collision_refuses_maneuver(tmp_path, capsys):
    f = tmp_path / "apart.json"
    f.write_text(json.dumps({"uavs": [{"position": [0, 0], "velocity": [1, 0]},
                                      {"position": [0, 50], "velocity": [1, 0]}]}))
    assert main(["fly", "--scenario", str(f), "--strategy", "dc", "--phi-deg", "5"]) == 2
    assert "no collision" in capsys.readouterr().err
    result = _fly(tmp_path, "--scenario", str(f))
    assert result["detection"]["collision"] is False and result["detection"]["t_col_s"] is None


def test_module_entry_point_no_traceback(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "trace_ocp", "fly", "--scenario",
                           str(tmp_path / "missing.json")], capture_output=True, text=True,
                          check=False)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1


def test_json_output_never_holds_a_bare_infinity():
    from trace_ocp.cli import json_safe

    raw = {"a": float("inf"), "b": [float("nan"), 1.5, {"c": -float("inf")}], "d": "x", "e": 2}
    assert json_safe(raw) == {"a": None, "b": [None, 1.5, {"c": None}], "d": "x", "e": 2}
    json.dumps(json_safe(raw), allow_nan=False)  # strict JSON: raises on inf or NaN


def test_ctrl_c_ends_with_one_line(monkeypatch, capsys):
    import trace_ocp.cli as cli

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "run_fly", interrupted)
    assert cli.main(["fly"]) == cli.EXIT_INTERRUPTED
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("interrupted")


def test_closed_stdout_ends_quietly():
    """`python -m trace_ocp fly | head -1`: the reader leaves, the command ends without a
    traceback."""
    proc = subprocess.Popen([sys.executable, "-m", "trace_ocp", "fly", "--strategy", "dc",
                             "--phi-deg", "5"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()
    _, err = proc.communicate(timeout=300)
    assert err == b"" and proc.returncode == 0


@pytest.mark.parametrize(("flags", "message"), [
    (["--strategy", "dc", "--phi-deg", "90"], "--phi-deg: must lie in [0, 30] deg"),
    (["--strategy", "sc", "--delta-v", "9"], "--delta-v: must lie in [0, 4] m/s"),
    (["--strategy", "dc", "--phi-deg", "5", "--t2", "4"], "--t2: must lie in [0.1, "),
])
def test_fly_refuses_out_of_bounds_in_the_unit_written(flags, message, capsys):
    assert main(["fly", *flags]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


@pytest.mark.parametrize(("content", "message"), [
    ('{"uavs": [{"position": [' + "9" * 400 + ', 0], "velocity": [1, 0]}, '
     '{"position": [0, 0], "velocity": [-1, 0]}]}', "float range"),
    ("[" * 100000 + "]" * 100000, "nested too deeply"),
    ('{"uavs": [{"position": [-20, 0], "velocity": [4, 0], "velocity_units": "km/h"}, '
     '{"position": [20, 0.5], "velocity": [-4, 0]}]}', "uavs[0].velocity_units: is not a UAV key"),
    ('{"uavs": [{"position": [-20, 0], "velocity": [4, 0]}, '
     '{"position": [20, 0.5], "velocity": [-4, 0]}], "units": "ft"}', "units: is not a scenario"),
    (b"\xe9t\xe9", "is not UTF-8 text"),
    (b"\x00" * ((1 << 20) + 1), "larger than"),
])
def test_bad_scenario_files_get_one_line_naming_the_file(tmp_path, capsys, content, message):
    path = tmp_path / "bad.json"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    assert main(["fly", "--scenario", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "bad.json" in err


def test_scenario_with_a_byte_order_mark_is_read(tmp_path):
    path = tmp_path / "bom.json"
    path.write_bytes(b"\xef\xbb\xbf" + json.dumps(BUILTIN["head-on"].to_dict()).encode())
    out = tmp_path / "out.json"
    assert main(["fly", "--scenario", str(path), "--json", str(out)]) == 0
    assert json.loads(out.read_text())["scenario"] == BUILTIN["head-on"].to_dict()


@pytest.mark.parametrize(("flags", "message"), [
    (["--strategy", "dc", "--phi-deg", "-1e9"], "--phi-deg: must lie in [0, 30] deg for this "
     "encounter, got -1e+09"),
    (["--strategy", "dc", "--phi-deg", "-.5"], "--phi-deg: must lie in [0, 30] deg"),
    (["--strategy", "sc", "--delta-v", "-1E-3"], "--delta-v: must lie in [0, 4] m/s"),
    (["--strategy", "dc", "--phi-deg", "5", "--t2", "-2"], "--t2: must lie in [0.1, "),
    (["--strategy", "dc", "--phi-deg", "-inf"], "--phi-deg: must be finite: '-inf'"),
    (["--strategy", "dc", "--phi-deg", "-nan"], "--phi-deg: must be finite"),
])
def test_negative_numbers_parse_and_meet_the_bounds(flags, message, capsys):
    assert main(["fly", *flags]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert message in err and "expected one argument" not in err


def test_a_flag_after_a_negative_number_is_still_a_flag(capsys):
    assert main(["fly", "--strategy", "dc", "--t2", "-2e0", "--phi-deg", "5"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--t2: must lie in [0.1, " in err, err


def test_fly_reports_whether_the_vehicle_followed_its_reference(tmp_path, capsys):
    scenario = tmp_path / "ac15.json"
    scenario.write_text(json.dumps({"uavs": [
        {"position": [-75, 0, 10], "velocity": [15, 0, 0]},
        {"position": [75, 0.5, 10], "velocity": [-15, 0, 0]}]}))
    result = _fly(tmp_path, "--scenario", str(scenario), "--strategy", "ac", "--psi-deg", "30")
    assert result["followed_reference"] is False and result["tracking_error_m"] > 10.0
    assert max(u["tracking_error_m"] for u in result["uavs"]) == result["tracking_error_m"]
    assert "did NOT follow its reference" in capsys.readouterr().out
    result = _fly(tmp_path, "--strategy", "dc", "--phi-deg", "10")
    assert result["followed_reference"] is True and result["tracking_error_m"] < 0.1
    assert "tracking: within" in capsys.readouterr().out
