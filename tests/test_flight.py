"""The whole evaluation chain: waypoints → minimum snap → simulator, on DoE encounters.

Tracking bound. The optimizer enforces 3.0 m of planned separation while a collision is 1.5 m
(SPEC.md §1), so the two UAVs' tracking errors together must stay well below the 1.5 m margin
for the plan to mean anything once flown. We require each UAV to stay within TRACK_TOL_M of its
planned trajectory over maneuvers of the size the optimizer actually picks (the paper's Fig. 15:
δV mostly below 1 m/s, φ mostly below 10°; we go to 2 m/s and 15°, and ψ to 15°): the pair then
loses at most 0.2 m of the 1.5 m margin, so a 3.0 m plan flies at ≥ 2.8 m.
"""

import numpy as np
import pytest

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.doe import sample_encounters
from trace_ocp.maneuvers.waypoints import attribute_bounds, plan
from trace_ocp.sim.flight import (
    energy_increase_pct,
    fly_plan,
    fly_straight,
    followed_reference,
    inner_times_s,
    maneuver_reference,
    straight_reference,
    tracking_error_m,
)

TRACK_TOL_M = 0.10
T_COL = DEFAULT_CONFIG.t_col_doe_s
ENC = sample_encounters(40, seed=3)


def _pair(i, dim=2):
    p = np.stack([ENC.p_a[i], ENC.p_b[i]])
    v = np.stack([ENC.v_a[i], ENC.v_b[i]])
    if dim == 3:
        p, v = np.pad(p, ((0, 0), (0, 1))), np.pad(v, ((0, 0), (0, 1)))
    return p, v


def _tracking_error_m(candidates):
    flight = fly_plan(candidates)
    planned = maneuver_reference(candidates, times_s=inner_times_s()).pos_m
    return np.linalg.norm(flight.positions - planned, axis=-1).max(axis=(1, 2)), flight


@pytest.mark.parametrize(("strategy", "max_value"), [
    ("sc", 2.0), ("dc", np.deg2rad(15.0)), ("ac", np.deg2rad(15.0))])
def test_maneuvers_are_tracked(strategy, max_value):
    rng = np.random.default_rng(11)
    worst = 0.0
    for i in range(len(ENC)):
        p, v = _pair(i, 3 if strategy == "ac" else 2)
        hi = min(attribute_bounds(strategy, v)[1], max_value)
        t2 = rng.uniform(0.1, 3.0, size=3)
        value = rng.uniform(0.0, hi, size=3)
        error, _ = _tracking_error_m(plan(strategy, p, v, T_COL, t2, value))
        worst = max(worst, float(error.max()))
    assert worst < TRACK_TOL_M, f"{strategy}: worst tracking error {worst:.3f} m"


def test_straight_flight_is_the_no_maneuver_limit():
    """A maneuver with a zero attribute is the straight path: same energy and separation."""
    p, v = _pair(0)
    straight = fly_straight(p, v)
    for strategy in ("sc", "dc"):
        zero = fly_plan(plan(strategy, p, v, T_COL, 1.0, 0.0))
        assert zero.energy_J.sum() == pytest.approx(straight.energy_J.sum(), rel=1e-9)
        assert zero.min_separation_m[0] == pytest.approx(straight.min_separation_m[0], abs=1e-6)
    # DoE encounters collide: the straight flight passes exactly at d_col at t_col = 5 s.
    assert straight.min_separation_m[0] < DEFAULT_CONFIG.d_col_m + 1e-6


def test_dc_separates_head_on_and_costs_energy():
    p = np.array([[-20.0, 0.0], [20.0, 0.5]])
    v = np.array([[4.0, 0.0], [-4.0, 0.0]])
    candidates = plan("dc", p, v, 4.9, [0.1, 0.1], np.deg2rad([5.0, 15.0]))
    flight = fly_plan(candidates)
    base = fly_straight(p, v).energy_J.sum()
    increase = energy_increase_pct(flight.energy_J.sum(axis=1), base)
    assert np.all(increase > 0) and increase[1] > increase[0]
    assert flight.min_separation_m[1] > flight.min_separation_m[0] > 1.5


def test_tracking_error_says_whether_the_vehicle_followed_its_reference():
    # A DoE-sized DC maneuver is followed within centimetres.
    p, v = _pair(0)
    dc = plan("dc", p, v, T_COL, 1.0, np.deg2rad(10.0))
    flight = fly_plan(dc)
    err = tracking_error_m(flight, maneuver_reference(dc, times_s=inner_times_s()).pos_m)
    assert err.shape == (1, 2) and err.max() < TRACK_TOL_M
    assert followed_reference(err).all()
    # The AC at 15 m/s and psi = 30 deg: the tilt limit acts on the set-point only,
    # so the vehicle flies far from its reference, and the result says so.
    p3 = np.array([[-75.0, 0.0, 10.0], [75.0, 0.5, 10.0]])
    v3 = np.array([[15.0, 0.0, 0.0], [-15.0, 0.0, 0.0]])
    ac = plan("ac", p3, v3, (150.0 - np.sqrt(1.5**2 - 0.25)) / 30.0, 0.1, np.deg2rad(30.0))
    flight = fly_plan(ac)
    err = tracking_error_m(flight, maneuver_reference(ac, times_s=inner_times_s()).pos_m)
    assert err.max() > 10.0 and not followed_reference(err).all()
    assert flight.max_speed_mps.max() > 25.0
    # Straight flight is its own reference; an unrecorded flight cannot be measured.
    straight = fly_straight(p, v)
    ref = straight_reference(p, v, times_s=inner_times_s()).pos_m
    assert tracking_error_m(straight, ref).max() < 1e-9
    with pytest.raises(ValueError, match="record=True"):
        tracking_error_m(fly_straight(p, v, record=False), ref)
    with pytest.raises(ValueError, match="reference_pos_m"):
        tracking_error_m(straight, ref[..., :10, :])
