"""Altitude change (AC, eqs. 26–28) on the paper's case (§5.2.1, Fig. 16), in 3-D."""

from __future__ import annotations

import numpy as np
import pytest

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.encounter import approach_angle_deg
from trace_ocp.maneuvers.waypoints import Strategy, attribute_bounds, plan, t2_bounds
from trace_ocp.optimize.ocp import solve_maneuver
from trace_ocp.scenario import BUILTIN
from trace_ocp.sim.flight import fly_outcomes, fly_plan
from trace_ocp.solve.pair import baseline, prepare

D_SAFE = DEFAULT_CONFIG.d_safe_m


@pytest.fixture(scope="module")
def paper_ac():
    enc = prepare(BUILTIN["paper-ac"])
    sol = solve_maneuver(enc.positions_m, enc.velocities_mps, enc.detection.t_col, "AC")
    return enc, sol


def test_paper_case_geometry():
    """The paper gives the approach angle, both speeds and the original closest pass."""
    enc = prepare(BUILTIN["paper-ac"])
    v = enc.velocities_mps
    assert sorted(np.round(np.linalg.norm(v, axis=1), 12)) == [1.07, 1.29]
    assert approach_angle_deg(v[0], v[1]) == pytest.approx(146.3, abs=1e-9)
    assert enc.detection.collision
    assert enc.detection.d_min == pytest.approx(0.56, abs=1e-12)
    assert enc.detection.t_col == pytest.approx(5.0, abs=1e-12)


def test_ac_separates_the_paper_case(paper_ac):
    """Optimized AC flies ≥ 3.0 m (the paper: 3.06 m), A climbs and B descends, and both are
    back at their altitude by the horizon."""
    enc, sol = paper_ac
    assert sol.success and sol.flown_feasible
    assert sol.flown_separation_m >= D_SAFE - DEFAULT_CONFIG.feasibility_tol_m
    assert sol.attribute > 0.0
    res = fly_plan(plan("AC", enc.positions_m, enc.velocities_mps, enc.detection.t_col,
                        sol.t2_s, sol.attribute), record=True)
    z = res.positions[0][..., 2]  # (uav, time)
    altitude = enc.positions_m[:, 2]
    apex = int(np.argmin(np.abs(res.t_s - enc.detection.t_col)))
    assert z[0, apex] > altitude[0] + 1.0 and z[1, apex] < altitude[1] - 1.0
    assert np.all(np.abs(z[:, -1] - altitude) < 0.05)


def test_ac_beats_a_grid_of_flights(paper_ac):
    """No feasible flight of a 12 × 60 (t2, ψ) grid is cheaper than the optimum by > 0.01 %."""
    enc, sol = paper_ac
    p, v, t_col = enc.positions_m, enc.velocities_mps, enc.detection.t_col
    tt, aa = (x.ravel() for x in np.meshgrid(np.linspace(*t2_bounds(t_col), 12),
                                             np.linspace(*attribute_bounds(Strategy.AC, v), 61)[1:],
                                             indexing="ij"))
    energy, sep, speed = fly_outcomes("AC", p, v, t_col, tt, aa)
    ok = (sep >= D_SAFE) & (speed <= DEFAULT_CONFIG.v_max_mps)
    assert ok.any()
    assert sol.flown_energy_J <= energy[ok].min() * (1 + 1e-4)
    # AC costs little here: within 0.1 % of the straight flights.
    straight_J = float(baseline(enc).energy_J[0].sum())
    assert sol.flown_energy_J < straight_J * 1.001


def test_committed_scenario_file_is_the_builtin():
    """docs/altitude/paper-ac.json (the `fly` command of docs/altitude.md) is the built-in."""
    from pathlib import Path

    from trace_ocp.scenario import load_scenario

    path = Path(__file__).parents[1] / "docs" / "altitude" / "paper-ac.json"
    loaded = load_scenario(path)
    np.testing.assert_array_equal(loaded.positions_m, BUILTIN["paper-ac"].positions_m)
    np.testing.assert_array_equal(loaded.velocities_mps, BUILTIN["paper-ac"].velocities_mps)
