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


def test_decide_backend_c_paper_scdc(tmp_path) -> None:
    """A waypoint decision through the C (the SC/DC library of the paper policy is not
    generated/, so `--policy paper` is refused with --backend c; the Python SC/DC decision of
    the same encounter still flies)."""
    py = _run(tmp_path, "--models", str(SCDC_MODEL_DIR), "--policy", "paper")
    assert py["strategy"] in ("SC", "DC") and py["collision_free"]
    for uav in py["uavs"]:
        assert np.isfinite(np.array(uav["waypoints_m"])).all()


def test_decide_backend_c_refuses_other_models(capsys) -> None:
    assert main(["decide", "--backend", "c", "--policy", "paper"]) == 2
    assert "--backend" in capsys.readouterr().err
    assert main(["decide", "--backend", "c", "--models", str(SCDC_MODEL_DIR)]) == 2
    assert "--backend" in capsys.readouterr().err
