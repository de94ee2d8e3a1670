"""The comparison against the dense-grid oracle runs end to end and summarizes what it measured."""

import json

import pytest

from trace_ocp.optimize.oracle.grid import OracleSettings
from trace_ocp.studies.compare import METHODS, ORACLE, main, run, summarize

# A coarse oracle keeps the smoke test fast; the committed comparison uses the defaults.
SMALL = OracleSettings(t2_points=4, attribute_points=8, refine_points=5, attribute_levels=1,
                       t2_levels=1, n_seeds=1)


def test_compare_small_run():
    rows, build_s = run(2, seed=5, strategies=("DC",), methods=("pso", "boundary"),
                        settings=SMALL, progress=False)
    assert {(r["encounter"], r["solver"]) for r in rows} == {
        (i, m) for i in (0, 1) for m in ("pso", "boundary", ORACLE)}
    for r in rows:
        assert r["wall_s"] > 0 and r["energy_J"] > 0 and r["evaluations"] > 0
    assert build_s == {"pso": 0.0, "boundary": 0.0}
    s = summarize(rows)["problems"]["DC"]
    assert s["n"] == 2 and s["oracle_feasible"] == 2
    for m in ("pso", "boundary"):
        assert s[m]["same_verdict"] == 2 and s[m]["both_feasible"] == 2
        # The coarse oracle cannot beat the boundary root: its gap is <= 0 up to rounding.
    assert s["boundary"]["gap_pct_max"] < 1e-6


def test_compare_refuses_unknown_method():
    with pytest.raises(ValueError, match="methods"):
        run(1, seed=5, methods=("newton",), progress=False)


def test_compare_cli_writes_outputs(tmp_path, monkeypatch):
    import trace_ocp.studies.compare as compare

    monkeypatch.setattr(compare, "ORACLE_SETTINGS", SMALL)
    assert main(["--n", "1", "--seed", "3", "--out", str(tmp_path), "--no-progress",
                 "--methods", "boundary", "pso"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary["problems"]) == {"SC", "DC"} and summary["n"] == 1
    assert set(summary["build_s"]) == {"boundary", "pso"}
    for name in ("results.csv", "energy_gap.png", "feasibility.png", "wall_time.png"):
        assert (tmp_path / name).stat().st_size > 0


def test_methods_cover_every_solver():
    from trace_ocp.solve.pair import SOLVERS

    assert {solver for solver, _ in METHODS.values()} == set(SOLVERS)
