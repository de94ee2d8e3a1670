"""The IPOPT-vs-PSO comparison script runs end to end and summarizes what it measured."""

import json

import pytest

from trace_ocp.compare import IPOPT_METHODS, METHODS, main, run, summarize


def test_compare_small_run(tmp_path):
    rows, build_s = run(2, seed=5, strategies=("DC",), progress=False)
    assert {(r["encounter"], r["solver"]) for r in rows} == {(i, m) for i in (0, 1)
                                                            for m in METHODS}
    for r in rows:
        assert r["wall_s"] > 0 and r["energy_J"] > 0
    assert build_s["pso"] == 0.0
    assert all(build_s[m] >= 0.0 for m in IPOPT_METHODS)
    s = summarize(rows)["problems"]["DC"]
    assert s["n"] == 2
    for m in IPOPT_METHODS:
        assert s[m]["both_feasible"] <= 2 and s[m]["time_ratio_pso_over_ipopt"] > 0
        # The model's energy is the flown one to well under a percent (both transcriptions).
        assert abs(s[m]["model_minus_sim_energy_pct_median"]) < 0.1


def test_compare_refuses_unknown_method():
    with pytest.raises(ValueError, match="methods"):
        run(1, seed=5, methods=("newton",), progress=False)


def test_compare_cli_writes_outputs(tmp_path):
    assert main(["--n", "1", "--seed", "3", "--out", str(tmp_path), "--no-progress"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary["problems"]) == {"SC", "DC"} and summary["n"] == 1
    assert set(summary["build_s"]) == set(METHODS)
    for name in ("results.csv", "energy_gap.png", "feasibility.png", "wall_time.png"):
        assert (tmp_path / name).stat().st_size > 0
