"""``python -m trace_ocp decide --backend c``: the C library inside the CLI's pipeline."""

from __future__ import annotations

import json

import numpy as np

from trace_ocp.cli import main
from trace_ocp.learn.persist import SCDC_MODEL_DIR


def _run(tmp_path, *extra: str) -> dict:
    out = tmp_path / f"decide{len(extra)}.json"
    assert main(["decide", "--json", str(out), *extra]) == 0
    return json.loads(out.read_text())


def test_decide_backend_c_matches_python(tmp_path) -> None:
    """The default decision (the bump on the built-in head-on encounter) through the C and
    through Python: the same strategy, roles and parameters within 1e-9 relative."""
    py = _run(tmp_path)
    c = _run(tmp_path, "--backend", "c")
    assert c["roles"] == py["roles"] and c["reciprocal"] and c["strategy"] == py["strategy"]
    assert py["strategy"] == "BP"
    for u_c, u_py in zip(c["uavs"], py["uavs"], strict=True):
        assert u_c["strategy"] == u_py["strategy"]
        for key in ("t2_s", "t_peak_s", "t_end_s", "lateral_m", "share"):
            np.testing.assert_allclose(u_c[key], u_py[key], rtol=1e-9, err_msg=key)
        for key in ("offset_m", "other_offset_m"):
            np.testing.assert_allclose(u_c[key], u_py[key], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(c["min_separation_m"], py["min_separation_m"], rtol=1e-6)


def test_decide_backend_c_any_set(tmp_path) -> None:
    """`--backend c --models DIR --policy paper`: the SC/DC set's library, generated and built
    for the call (codegen.library), takes the Python decision's waypoint maneuver within 1e-9;
    a second call reuses the same sources."""
    from codegen.library import sources_for
    from trace_ocp.decide.policy import PAPER_POLICY
    from trace_ocp.learn.models import DecisionModels

    extra = ("--models", str(SCDC_MODEL_DIR), "--policy", "paper")
    py = _run(tmp_path, *extra)
    c = _run(tmp_path, "--backend", "c", *extra)
    assert py["strategy"] in ("SC", "DC") and c["strategy"] == py["strategy"]
    assert c["roles"] == py["roles"] and c["reciprocal"]
    for u_c, u_py in zip(c["uavs"], py["uavs"], strict=True):
        np.testing.assert_allclose(u_c["t2_s"], u_py["t2_s"], rtol=1e-9)
        np.testing.assert_allclose(u_c["waypoints_m"], u_py["waypoints_m"], rtol=1e-9,
                                   atol=1e-9)
        coef_c = np.array(u_c["minimum_snap"]["coefficients"])
        coef_py = np.array(u_py["minimum_snap"]["coefficients"])
        assert np.abs(coef_c - coef_py).max() <= 1e-9 * np.abs(coef_py).max()
    models = DecisionModels.load(SCDC_MODEL_DIR)
    first = sources_for(models, PAPER_POLICY, "a")
    assert sources_for(models, PAPER_POLICY, "a") == first
    assert (first / "src" / "trace_data.c").is_file()


def test_decide_backend_c_refuses_bad_models(capsys, tmp_path) -> None:
    assert main(["decide", "--backend", "c", "--models", str(tmp_path / "none")]) == 2
    assert "--models" in capsys.readouterr().err


def test_decide_backend_c_ac_set(tmp_path) -> None:
    """`--backend c --models models-ac-tcol`: the SC/DC/AC set's library (generated and built
    for the call) decides AC on the built-in head-on encounter as Python does, on the lifted
    3-D states: A climbs, B descends; ψ, t2 and the 3-D waypoints within 1e-9, the flown
    separation within 1e-6 m."""
    from trace_ocp.learn.persist import DEFAULT_MODEL_DIR

    extra = ("--models", str(DEFAULT_MODEL_DIR.parent / "models-ac-tcol"))
    py = _run(tmp_path, *extra)
    c = _run(tmp_path, "--backend", "c", *extra)
    assert py["strategy"] == "AC" and c["strategy"] == "AC"
    assert c["roles"] == py["roles"] and c["reciprocal"]
    for u_c, u_py in zip(c["uavs"], py["uavs"], strict=True):
        for key in ("t2_s", "psi_rad"):
            np.testing.assert_allclose(u_c[key], u_py[key], rtol=1e-9, err_msg=key)
        np.testing.assert_allclose(u_c["waypoints_m"], u_py["waypoints_m"], rtol=1e-9,
                                   atol=1e-9)
        assert np.shape(u_c["waypoints_m"]) == (5, 3)
    for role, u in zip(c["roles"], c["uavs"], strict=True):  # P3 above P2 for A only
        assert (u["waypoints_m"][2][2] > u["waypoints_m"][1][2]) == (role == "A")
    np.testing.assert_allclose(c["min_separation_m"], py["min_separation_m"], atol=1e-6)
