"""The horizon study (trace_ocp.horizon): rows, baselines per horizon, refusals."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from trace_ocp import horizon
from trace_ocp.boundary import solve_boundary
from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.doe import sample_encounters
from trace_ocp.encounter import detect
from trace_ocp.flight import fly_plan, fly_straight
from trace_ocp.maneuvers import plan


def lift(p: np.ndarray) -> np.ndarray:
    """Planar positions as the simulator's 3-D ones (z = 0)."""
    return np.pad(p, ((0, 0), (0, 3 - p.shape[1])))


@pytest.fixture(scope="module")
def rows() -> list[dict]:
    return horizon.run(2, 7, horizons=(12.0, 16.0), strategies=("DC", "AC"), progress=False)


def test_rows_are_each_horizons_own_optimum(rows: list[dict]) -> None:
    assert len(rows) == 2 * 2 * 2
    enc = sample_encounters(2, 7)
    for r in rows:
        cfg = dataclasses.replace(DEFAULT_CONFIG, horizon_s=r["horizon_s"])
        p, v = horizon._states(enc, r["encounter"], r["strategy"])
        assert p.shape[1] == (3 if r["strategy"] == "AC" else 2)
        # The baseline is the straight flight over this horizon, flown independently here.
        base = float(fly_straight(p, v, cfg).energy_J[0].sum())
        assert r["baseline_energy_J"] == pytest.approx(base, rel=1e-12)
        assert r["energy_increase_J"] == pytest.approx(r["energy_J"] - base, abs=1e-9)
        t_col = detect(p[0], v[0], p[1], v[1], d_col=cfg.d_col_m, horizon_s=cfg.horizon_s).t_col
        direct = solve_boundary(p, v, t_col, r["strategy"], cfg, baseline_energy_J=base)
        assert (r["t2_s"], r["attribute"], r["energy_J"]) == (direct.t2_s, direct.attribute,
                                                             direct.energy_J)
        # Back on the original path and schedule well before t5.
        assert r["feasible"] and r["off_path_m"] < 0.01
        # Against the closed form of the original schedule, p + v·t5, and a flight of its own.
        flight = fly_plan(plan(r["strategy"], p, v, t_col, r["t2_s"], r["attribute"], cfg), cfg)
        at_t5 = np.linalg.norm(flight.positions[0][:, -1] - lift(p + v * cfg.horizon_s), axis=1)
        assert r["off_path_m"] == pytest.approx(float(at_t5.max()), abs=1e-9)
        assert r["planned_off_path_after_t4_m"] >= 0.0
    # A longer horizon flies longer: a larger baseline, so a smaller percentage for a
    # maneuver that costs about as many joules.
    by = {(r["horizon_s"], r["encounter"], r["strategy"]): r for r in rows}
    for (h, i, s), r in by.items():
        if h == 16.0:
            short = by[(12.0, i, s)]
            assert r["baseline_energy_J"] > 1.3 * short["baseline_energy_J"]
            assert r["energy_increase_pct"] < short["energy_increase_pct"]


def test_summary_and_cli(rows: list[dict], tmp_path: Path) -> None:
    summary = horizon.summarize(rows)
    assert set(summary) == {"12s/DC", "12s/AC", "16s/DC", "16s/AC"}
    assert summary["12s/DC"]["median_attribute_move"] == 0.0
    dc16 = [r["energy_increase_J"] for r in rows if r["horizon_s"] == 16.0
            and r["strategy"] == "DC"]
    assert summary["16s/DC"]["median_energy_increase_J"] == pytest.approx(np.median(dc16))
    assert horizon.main(["--n", "1", "--horizons", "12", "--strategies", "dc", "--out",
                         str(tmp_path), "--no-progress"]) == 0
    data = json.loads((tmp_path / "summary.json").read_text())
    assert data["by_horizon"]["12s/DC"]["n"] == 1
    assert (tmp_path / "horizon.png").stat().st_size > 0
    assert len((tmp_path / "results.csv").read_text().splitlines()) == 2


@pytest.mark.parametrize("argv, name", [(["--horizons", "9"], "horizon_s"),
                                        (["--n", "0"], "--n"), (["--seed", "-1"], "--seed"),
                                        (["--strategies", "XX"], "strategies")])
def test_bad_arguments_are_refused_by_name(argv: list[str], name: str, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    assert horizon.main([*argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert name in err and err.count("\n") == 1
