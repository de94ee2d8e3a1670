"""The horizon study (trace_ocp.studies.horizon): rows, baselines per horizon, the bump,
refusals."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from trace_ocp.config import DEFAULT_BUMP_SETTINGS, DEFAULT_CONFIG
from trace_ocp.doe import sample_encounters
from trace_ocp.encounter import detect
from trace_ocp.maneuvers import bump
from trace_ocp.maneuvers.waypoints import plan
from trace_ocp.optimize.boundary import solve_boundary
from trace_ocp.optimize.flown.bump import solve_bump_ipopt
from trace_ocp.sim import bump as sim_bump
from trace_ocp.sim.flight import fly_plan, fly_straight
from trace_ocp.studies import horizon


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
    # The first horizon's move is against its own rows (x − x): zero exactly on any machine.
    assert summary["12s/DC"]["median_attribute_move"] == 0.0
    dc16 = [r["energy_increase_J"] for r in rows if r["horizon_s"] == 16.0
            and r["strategy"] == "DC"]
    assert summary["16s/DC"]["median_energy_increase_J"] == pytest.approx(np.median(dc16))
    assert horizon.main(["--n", "1", "--horizons", "12", "--strategies", "dc", "Bump",
                         "--out", str(tmp_path), "--no-progress"]) == 0
    data = json.loads((tmp_path / "summary.json").read_text())
    assert data["by_horizon"]["12s/DC"]["n"] == 1
    assert data["by_horizon"]["12s/bump"]["n"] == 1
    assert (tmp_path / "horizon.png").stat().st_size > 0
    lines = (tmp_path / "results.csv").read_text().splitlines()
    assert len(lines) == 3 and lines[0].split(",") == list(horizon.FIELDS)
    # SC/DC/AC rows keep their columns; the bump's own ones are NaN there, and vice versa.
    dc, bp = (dict(zip(lines[0].split(","), line.split(","), strict=True)) for line in lines[1:])
    assert dc["strategy"] == "DC" and all(dc[k] == "nan" for k in horizon.BUMP_ONLY)
    assert bp["strategy"] == "bump" and bp["attribute"] == "nan"
    assert bp["planned_off_path_after_t4_m"] == "nan" and float(bp["t_end_s"]) > 9.0


# --------------------------------------------------------------------------------------------
# The bump
# --------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def bump_rows() -> list[dict]:
    return horizon.run(2, 7, horizons=(16.0,), strategies=("bump",), progress=False)


def test_bump_rows_are_direct_solves_at_a_changed_horizon(bump_rows: list[dict]) -> None:
    cfg = dataclasses.replace(DEFAULT_CONFIG, horizon_s=16.0)
    enc = sample_encounters(2, 7)
    assert [(r["horizon_s"], r["encounter"], r["strategy"]) for r in bump_rows] == [
        (16.0, 0, "bump"), (16.0, 1, "bump")]
    for r in bump_rows:
        p, v = horizon._states(enc, r["encounter"], "bump")
        problem = sim_bump.bump_problem(p, v, cfg)
        # The box follows the horizon by bump_bounds' rule: the end in the last
        # end_window_s, the peak a fall_min_s before that window.
        s = DEFAULT_BUMP_SETTINGS
        assert r["t_end_min_s"] == 16.0 - s.end_window_s == problem.lower[1]
        assert r["t_peak_max_s"] == 16.0 - s.end_window_s - s.fall_min_s == problem.upper[0]
        assert problem.upper[1] == 16.0
        # The same baseline as SC/DC/AC's (the straight flight over 16 s), and the problem's.
        base = float(fly_straight(p, v, cfg).energy_J[0].sum())
        assert r["baseline_energy_J"] == pytest.approx(base, rel=1e-12)
        assert problem.baseline_energy_J == pytest.approx(base, rel=1e-12)
        # IPOPT's optimum, solved directly: the same point and flight, bit for bit.
        direct = solve_bump_ipopt(problem)
        assert [r[k] for k in bump.PARAM_NAMES] == list(direct.params.array())
        assert (r["energy_J"], r["min_separation_m"], r["feasible"]) == (
            direct.energy_J, direct.min_separation_m, direct.feasible(cfg))
        assert r["energy_increase_J"] == pytest.approx(r["energy_J"] - base, abs=1e-9)
        assert r["t2_s"] == problem.t_start_s
        assert np.isnan(r["attribute"]) and np.isnan(r["planned_off_path_after_t4_m"])
        # Off the path at t5 = 16 s, against the closed form p + v·t5 of a flight of its own.
        flight = sim_bump.fly_bump(problem, direct.params.array(), record=True)
        at_t5 = np.linalg.norm(flight.positions[0][:, -1] - lift(p + v * 16.0), axis=1)
        assert r["off_path_m"] == pytest.approx(float(at_t5.max()), abs=1e-12)
        assert r["feasible"] and r["off_path_m"] < 0.01
        # Still off the path at the paper's 12 s: the larger share times β(12), closed form.
        shares = np.array([r["split"], 1.0 - r["split"]])
        beta = bump.profile(np.array(12.0), problem.t_start_s, r["t_peak_s"], r["t_end_s"])
        assert r["planned_off_path_at_12s_m"] == pytest.approx(
            float(r["lateral_m"] * shares.max() * beta), rel=1e-9)
        assert r["planned_off_path_at_12s_m"] > 0.1
    summary = horizon.summarize(bump_rows)
    assert set(summary) == {"16s/bump"}
    b = summary["16s/bump"]
    assert b["median_t_end_s"] == pytest.approx(np.median([r["t_end_s"] for r in bump_rows]))
    assert b["t_end_min_s"] == 13.0 and b["t_peak_max_s"] == 12.0
    assert not {"vs_best_sc_dc_ac", "vs_best_sc_dc", "vs_ac"} & set(b)  # no SC/DC/AC run


def _row(h: float, i: int, s: str, de: float, feasible: bool = True, **kw: float) -> dict:
    base = {k: float("nan") for k in horizon.FIELDS}
    base.update({"horizon_s": h, "encounter": i, "strategy": s, "feasible": feasible,
                 "energy_increase_J": de, "energy_increase_pct": de / 10.0,
                 "baseline_energy_J": 1000.0, "attribute": 1.0, "t2_s": 0.1,
                 "off_path_m": 0.001, "planned_off_path_after_t4_m": 0.01})
    if s == "bump":
        base.update({"t_peak_s": 6.0, "t_end_s": h, "lateral_m": 2.0, "split": 0.5,
                     "t_peak_max_s": h - 4.0, "t_end_min_s": h - 3.0,
                     "planned_off_path_at_12s_m": 0.0, "attribute": float("nan"),
                     "planned_off_path_after_t4_m": float("nan")})
    base.update(kw)
    return base


def test_bump_against_the_best_of_sc_dc_ac() -> None:
    rows = [_row(12.0, 0, "SC", 3.0), _row(12.0, 0, "DC", 2.0), _row(12.0, 0, "AC", 0.5),
            _row(12.0, 0, "bump", 1.0),                          # AC is best, bump loses
            _row(12.0, 1, "SC", 1.0, feasible=False), _row(12.0, 1, "DC", 4.0),
            _row(12.0, 1, "AC", 2.0, feasible=False), _row(12.0, 1, "bump", 1.0),  # beats DC
            _row(12.0, 2, "SC", 1.0, feasible=False), _row(12.0, 2, "bump", 1.0),  # alone
            _row(12.0, 3, "DC", 1.0), _row(12.0, 3, "bump", 0.1, feasible=False,
                                            t_end_s=9.0)]
    b = horizon.summarize(rows)["12s/bump"]
    assert b["n"] == 4 and b["feasible_pct"] == 75.0
    vs = b["vs_best_sc_dc_ac"]
    assert vs["n_both_feasible"] == 2 and vs["bump_feasible_only"] == 1
    assert vs["bump_beats"] == 1
    assert vs["best_strategy_counts"] == {"SC": 0, "DC": 1, "AC": 1}
    assert vs["median_ratio_bump_to_best"] == pytest.approx(np.median([2.0, 0.25]))
    assert vs["median_best_energy_increase_J"] == pytest.approx(2.25)
    sd, ac = b["vs_best_sc_dc"], b["vs_ac"]
    assert (sd["n_both_feasible"], sd["bump_beats"], sd["bump_feasible_only"]) == (2, 2, 1)
    assert sd["best_strategy_counts"] == {"SC": 0, "DC": 2}
    assert sd["median_ratio_bump_to_best"] == pytest.approx(0.375)  # 1/2 and 1/4
    assert (ac["n_both_feasible"], ac["bump_beats"], ac["bump_feasible_only"]) == (1, 0, 2)
    assert ac["median_ratio_bump_to_best"] == pytest.approx(2.0)
    # Bounds: the feasible optima all end at t5; the infeasible one on t_end's lower bound
    # is not counted.
    assert (b["t_end_at_horizon"], b["t_end_at_lower_bound"], b["t_peak_at_upper_bound"]) == (
        3, 0, 0)
    # One horizon only: each bump's move is against its own row (x − x), zero exactly.
    assert b["median_t_peak_s_move"] == 0.0


def test_bump_refusals_before_any_solve() -> None:
    with pytest.raises(ValueError, match="strategies"):
        horizon.run(1, 7, horizons=(12.0,), strategies=("sc",), progress=False)
    # A box the horizon cannot hold (no room for a rise and a fall before the end window)
    # is refused for every horizon up front, naming the setting.
    tight = dataclasses.replace(DEFAULT_BUMP_SETTINGS, end_window_s=11.0)
    with pytest.raises(ValueError, match="end_window_s"):
        horizon.run(1, 7, horizons=(20.0, 12.0), strategies=("DC", "bump"), progress=False,
                    bump_settings=tight)
    with pytest.raises(ValueError, match="end_window_s"):  # t_end_min at or past a horizon
        horizon.run(1, 7, horizons=(16.0, 12.0), strategies=("bump",), progress=False,
                    bump_t_end_min_s=12.0)


def test_nested_bump_boxes() -> None:
    """With t_end_min_s the box of every horizon holds that of the shorter ones."""
    for h in (12.0, 16.0, 20.0):
        s = horizon.bump_settings_at(h, t_end_min_s=9.0)
        _, lower, upper = bump.bump_bounds(dataclasses.replace(DEFAULT_CONFIG, horizon_s=h), s)
        assert (lower[1], upper[0], upper[1]) == (9.0, 8.0, h)
    assert horizon.bump_settings_at(20.0) is DEFAULT_BUMP_SETTINGS
    (r,) = horizon.run(1, 7, horizons=(20.0,), strategies=("bump",), progress=False,
                       bump_t_end_min_s=9.0)
    assert (r["t_end_min_s"], r["t_peak_max_s"]) == (9.0, 8.0)
    assert r["feasible"] and r["t_peak_s"] <= 8.0 and r["t_end_s"] <= 20.0


@pytest.mark.parametrize("argv, name", [(["--horizons", "9"], "horizon_s"),
                                        (["--n", "0"], "--n"), (["--seed", "-1"], "--seed"),
                                        (["--strategies", "XX"], "strategies"),
                                        (["--strategies", "bumps"], "strategies"),
                                        (["--bump-t-end-min", "12"], "--bump-t-end-min"),
                                        (["--bump-t-end-min", "1"], "--bump-t-end-min")])
def test_bad_arguments_are_refused_by_name(argv: list[str], name: str, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    assert horizon.main([*argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert name in err and err.count("\n") == 1
