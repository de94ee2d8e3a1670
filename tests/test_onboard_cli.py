"""``python -m trace_ocp decide --backend c``: the C library inside the CLI's pipeline."""

from __future__ import annotations

import json

import numpy as np

from trace_ocp.cli import main


def _run(tmp_path, *extra: str) -> dict:
    out = tmp_path / f"decide{len(extra)}.json"
    assert main(["decide", "--json", str(out), *extra]) == 0
    return json.loads(out.read_text())


def test_decide_backend_c_matches_python(tmp_path) -> None:
    py = _run(tmp_path)
    c = _run(tmp_path, "--backend", "c")
    assert c["roles"] == py["roles"] and c["reciprocal"] and c["strategy"] == py["strategy"]
    for u_c, u_py in zip(c["uavs"], py["uavs"], strict=True):
        assert u_c["strategy"] == u_py["strategy"]
        np.testing.assert_allclose(u_c["t2_s"], u_py["t2_s"], rtol=1e-9)
        key = "phi_rad" if u_c["strategy"] == "DC" else "delta_v_mps"
        np.testing.assert_allclose(u_c[key], u_py[key], rtol=1e-9)
        np.testing.assert_allclose(u_c["waypoints_m"], u_py["waypoints_m"], rtol=1e-9,
                                   atol=1e-9)
        np.testing.assert_allclose(u_c["other_waypoints_m"], u_py["other_waypoints_m"],
                                   rtol=1e-9, atol=1e-9)
        coef_c = np.array(u_c["minimum_snap"]["coefficients"])
        coef_py = np.array(u_py["minimum_snap"]["coefficients"])
        assert np.abs(coef_c - coef_py).max() <= 1e-9 * np.abs(coef_py).max()
    np.testing.assert_allclose(c["min_separation_m"], py["min_separation_m"], rtol=1e-6)


def test_decide_backend_c_refuses_other_models(capsys) -> None:
    assert main(["decide", "--backend", "c", "--policy", "robust"]) == 2
    assert "--backend" in capsys.readouterr().err
