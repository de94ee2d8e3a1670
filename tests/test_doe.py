"""Design of experiments (§3.2, Table 1, eqs. 5–10): sampling, inverse construction, labels."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.doe import EncounterSet, encounters_from_inputs, sample_encounters
from trace_ocp.encounter import designate_batch, detect_batch

T_COL = DEFAULT_CONFIG.t_col_doe_s
D_COL = DEFAULT_CONFIG.d_col_m
V_LO, V_HI = DEFAULT_CONFIG.doe_speed_min_mps, DEFAULT_CONFIG.v_max_mps
N = 400
SEEDS = (0, 1, 2)
ARRAYS = ("p_a", "v_a", "p_b", "v_b", "theta_col_deg", "theta_a_deg", "theta_b_deg",
          "speed_a_mps", "speed_b_mps", "approach_angle_deg", "closing_speed_mps", "swapped",
          "tie_broken", "lhs_unit")


@functools.cache
def encounter_set(seed: int) -> EncounterSet:
    """The N-encounter DoE of ``seed``, built on first use (not while the suite is collected)."""
    return sample_encounters(N, seed=seed)


@pytest.fixture
def enc(request: pytest.FixtureRequest) -> EncounterSet:
    return encounter_set(request.param)


def all_sets():
    return pytest.mark.parametrize("enc", SEEDS, ids=[f"seed{s}" for s in SEEDS], indirect=True)


def unit_to_inputs(u, v_lo=V_LO, v_hi=V_HI):
    """The Table 1 map of the unit-cube LHS points, written independently of doe.py."""
    theta_col = (360.0 * u[:, 0]) % 360.0
    return (theta_col, theta_col - 90.0 + 180.0 * u[:, 1], theta_col + 90.0 + 180.0 * u[:, 2],
            v_lo + (v_hi - v_lo) * u[:, 3], v_lo + (v_hi - v_lo) * u[:, 4])


def separation(enc, t):
    r = enc.p_a - enc.p_b
    w = enc.v_a - enc.v_b
    return np.linalg.norm(r[:, None, :] + w[:, None, :] * np.asarray(t)[None, :, None], axis=2)


def test_reproducible_per_seed_and_seeds_differ():
    again = sample_encounters(N, seed=1)
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(again, name), getattr(encounter_set(1), name),
                                      err_msg=name)
    assert again.seed == 1 and len(again) == N
    assert not np.allclose(encounter_set(0).lhs_unit, encounter_set(1).lhs_unit)
    assert not np.allclose(encounter_set(0).p_a, encounter_set(1).p_a)


@all_sets()
def test_latin_hypercube_stratification(enc):
    # every one of the five inputs has exactly one sample in each 1/n stratum
    u = enc.lhs_unit
    assert u.shape == (N, 5)
    k = np.arange(N)
    for j in range(5):
        s = np.sort(u[:, j])
        assert np.all(s >= k / N) and np.all(s <= (k + 1) / N), f"input {j}"


def test_optimized_lhs_beats_plain_lhs_on_discrepancy():
    from scipy.stats import qmc
    plain = qmc.LatinHypercube(5, rng=np.random.default_rng(0)).random(N)
    assert qmc.discrepancy(encounter_set(0).lhs_unit) < qmc.discrepancy(plain)


@all_sets()
def test_every_pair_collides_exactly_at_t_col_from_farther(enc):
    det = detect_batch(enc.p_a, enc.v_a, enc.p_b, enc.v_b)
    assert det.collision.all()
    np.testing.assert_allclose(det.t_col, T_COL, atol=1e-9, rtol=0)
    np.testing.assert_allclose(separation(enc, [T_COL])[:, 0], D_COL, atol=1e-12, rtol=0)
    before = np.linspace(0.0, T_COL - 1e-3, 2001)
    assert np.all(separation(enc, before) > D_COL)
    # the analytic criterion: approaching at t_col, never inside before
    assert np.all(enc.closing_speed_mps > 0.0)
    r_col = (enc.p_a - enc.p_b) + (enc.v_a - enc.v_b) * T_COL
    assert np.all(np.sum(r_col * (enc.v_a - enc.v_b), axis=1) < 0.0)


@all_sets()
def test_positions_at_t_col_follow_eqs_5_6(enc):
    th = np.deg2rad(enc.theta_col_deg)
    e = np.stack([np.cos(th), np.sin(th)], axis=1)
    np.testing.assert_allclose(enc.p_a + enc.v_a * T_COL, -0.5 * D_COL * e, atol=1e-12)
    np.testing.assert_allclose(enc.p_b + enc.v_b * T_COL, 0.5 * D_COL * e, atol=1e-12)


@all_sets()
def test_ranges_and_velocities_follow_table_1(enc):
    assert np.all((enc.theta_col_deg >= 0.0) & (enc.theta_col_deg < 360.0))
    alpha = enc.theta_a_deg - enc.theta_col_deg
    beta = enc.theta_b_deg - enc.theta_col_deg
    tol = 1e-9
    assert np.all((alpha >= -90.0 - tol) & (alpha <= 90.0 + tol))
    assert np.all((beta >= 90.0 - tol) & (beta <= 270.0 + tol))
    for s in (enc.speed_a_mps, enc.speed_b_mps):
        assert np.all((s >= V_LO) & (s <= V_HI))
    for v, speed, theta in ((enc.v_a, enc.speed_a_mps, enc.theta_a_deg),
                            (enc.v_b, enc.speed_b_mps, enc.theta_b_deg)):
        np.testing.assert_allclose(np.linalg.norm(v, axis=1), speed, rtol=1e-12)
        heading = np.rad2deg(np.arctan2(v[:, 1], v[:, 0]))
        diff = (heading - theta + 180.0) % 360.0 - 180.0
        np.testing.assert_allclose(diff, 0.0, atol=1e-9)
    np.testing.assert_allclose(
        enc.closing_speed_mps,
        enc.speed_a_mps * np.cos(np.deg2rad(alpha)) - enc.speed_b_mps * np.cos(np.deg2rad(beta)),
        atol=1e-12)


@all_sets()
def test_approach_angle_matches_headings(enc):
    d = (enc.theta_a_deg - enc.theta_b_deg) % 360.0
    expected = 180.0 - np.abs(d - 180.0)
    np.testing.assert_allclose(enc.approach_angle_deg, expected, atol=1e-9)
    u_a = enc.v_a / np.linalg.norm(enc.v_a, axis=1)[:, None]
    u_b = enc.v_b / np.linalg.norm(enc.v_b, axis=1)[:, None]
    cos = np.clip(np.sum(u_a * u_b, axis=1), -1.0, 1.0)
    np.testing.assert_allclose(enc.approach_angle_deg, np.rad2deg(np.arccos(cos)), atol=1e-5)
    # the design covers the whole approach-angle range of Fig. 10
    assert enc.approach_angle_deg.min() < 10.0 and enc.approach_angle_deg.max() > 170.0


@all_sets()
def test_designation_holds_and_reflex_samples_were_relabelled(enc):
    des = designate_batch(enc.p_a, enc.v_a, enc.p_b, enc.v_b)
    np.testing.assert_array_equal(des.a_index, 0)
    np.testing.assert_array_equal(des.tie_broken, enc.tie_broken)
    ccw = (enc.theta_a_deg - enc.theta_b_deg) % 360.0  # B's heading → A's heading
    assert np.all((ccw > 0.0) & (ccw <= 180.0))
    # In the sampled labelling, exactly the reflex samples were swapped.
    th_col, th_a, th_b, _, _ = unit_to_inputs(enc.lhs_unit)
    ccw_sampled = (th_a - th_b) % 360.0
    reflex = ccw_sampled > 180.0
    np.testing.assert_array_equal(enc.swapped, reflex)
    assert 0.3 < enc.swapped.mean() < 0.7  # β − α ≥ 180° for about half of the draws
    np.testing.assert_allclose(enc.theta_col_deg[reflex], (th_col[reflex] + 180.0) % 360.0,
                               atol=1e-9)


@all_sets()
def test_arrays_reconstruct_from_lhs_points(enc):
    th_col, th_a, th_b, s_a, s_b = unit_to_inputs(enc.lhs_unit)
    sw = enc.swapped
    np.testing.assert_allclose(np.where(sw, s_b, s_a), enc.speed_a_mps, rtol=1e-12)
    np.testing.assert_allclose(np.where(sw, s_a, s_b), enc.speed_b_mps, rtol=1e-12)
    keep = ~sw
    np.testing.assert_allclose(enc.theta_col_deg[keep], th_col[keep], atol=1e-9)
    np.testing.assert_allclose(enc.theta_a_deg[keep], th_a[keep], atol=1e-9)
    np.testing.assert_allclose(enc.theta_b_deg[keep], th_b[keep], atol=1e-9)
    # eqs. 7–10 written out for the sampled labelling; swapped rows exchange A and B
    def state(theta_pos_sign, theta, speed):
        e = np.stack([np.cos(np.deg2rad(th_col)), np.sin(np.deg2rad(th_col))], axis=1)
        v = speed[:, None] * np.stack([np.cos(np.deg2rad(theta)), np.sin(np.deg2rad(theta))], 1)
        return theta_pos_sign * 0.5 * D_COL * e - v * T_COL, v
    pa, va = state(-1.0, th_a, s_a)
    pb, vb = state(1.0, th_b, s_b)
    s = sw[:, None]
    np.testing.assert_allclose(enc.p_a, np.where(s, pb, pa), atol=1e-12)
    np.testing.assert_allclose(enc.v_a, np.where(s, vb, va), atol=1e-12)
    np.testing.assert_allclose(enc.p_b, np.where(s, pa, pb), atol=1e-12)
    np.testing.assert_allclose(enc.v_b, np.where(s, va, vb), atol=1e-12)


def test_encounters_from_inputs_reproduces_the_sample():
    enc = encounter_set(2)
    built = encounters_from_inputs(*unit_to_inputs(enc.lhs_unit))
    for name in ("p_a", "v_a", "p_b", "v_b", "theta_col_deg", "approach_angle_deg",
                 "lhs_unit"):
        np.testing.assert_allclose(getattr(built, name), getattr(enc, name), atol=1e-9,
                                   err_msg=name)
    np.testing.assert_array_equal(built.swapped, enc.swapped)
    assert built.seed is None


@pytest.mark.parametrize(("theta_a", "theta_b"), [(120.0, 300.0), (-60.0, 120.0),
                                                  (120.0, 210.0), (30.0, 300.0)])
def test_boundary_headings_still_collide_at_t_col(theta_a, theta_b):
    # θ_col = 30°: headings on the Table 1 boundary (tangential grazes for the first two)
    enc = encounters_from_inputs([30.0], [theta_a], [theta_b], [5.0], [7.0])
    det = detect_batch(enc.p_a, enc.v_a, enc.p_b, enc.v_b)
    assert det.collision[0]
    assert det.t_col[0] == pytest.approx(T_COL, abs=1e-9)
    assert np.all(separation(enc, np.linspace(0.0, T_COL - 1e-3, 501)) > D_COL)
    assert enc.closing_speed_mps[0] >= -1e-12


@pytest.mark.parametrize(("theta_a", "theta_b"), [(120.0, 120.0), (-60.0, 300.0)])
def test_zero_relative_velocity_boundary_raises(theta_a, theta_b):
    # equal headings on the boundary and equal speeds: d(t) ≡ d_col, not a collision scenario
    with pytest.raises(ValueError, match="theta_a_deg"):
        encounters_from_inputs([30.0], [theta_a], [theta_b], [5.0], [5.0])
    # a slightly different speed makes it a (slow, grazing) encounter again
    enc = encounters_from_inputs([30.0], [theta_a], [theta_b], [5.0], [5.5])
    assert detect_batch(enc.p_a, enc.v_a, enc.p_b, enc.v_b).t_col[0] == pytest.approx(T_COL)


def test_config_overrides_the_construction():
    cfg = DEFAULT_CONFIG.replace(d_col_m=2.0, t_col_doe_s=4.0, v_max_mps=10.0)
    enc = sample_encounters(50, seed=5, config=cfg)
    det = detect_batch(enc.p_a, enc.v_a, enc.p_b, enc.v_b, config=cfg)
    np.testing.assert_allclose(det.t_col, 4.0, atol=1e-9)
    np.testing.assert_allclose(separation(enc, [4.0])[:, 0], 2.0, atol=1e-12)
    assert enc.speed_a_mps.max() <= 10.0 and enc.speed_b_mps.max() <= 10.0
    assert (enc.t_col_s, enc.d_col_m) == (4.0, 2.0)


def test_set_api():
    enc = encounter_set(0)
    x = enc.model_inputs()
    assert x.shape == (N, 8)
    np.testing.assert_array_equal(x[:, 2:4], enc.v_a)
    np.testing.assert_array_equal(x[:, 4:6], enc.p_b)
    with pytest.raises(ValueError):
        enc.p_a[0, 0] = 1.0  # read-only
    part = enc.subset(np.arange(10, 20))
    assert isinstance(part, EncounterSet) and len(part) == 10
    np.testing.assert_array_equal(part.v_b, enc.v_b[10:20])
    with pytest.raises(ValueError, match="indices"):
        enc.subset(np.array([N]))
    with pytest.raises(ValueError, match="indices"):
        enc.subset(np.ones(N, dtype=bool))


def test_single_sample():
    enc = sample_encounters(1, seed=0)
    assert len(enc) == 1
    assert detect_batch(enc.p_a, enc.v_a, enc.p_b, enc.v_b).t_col[0] == pytest.approx(T_COL)


@pytest.mark.parametrize(("kwargs", "name"), [
    ({"n": 0}, "n"), ({"n": -3}, "n"), ({"n": 2.0}, "n"), ({"n": "4"}, "n"), ({"n": True}, "n"),
    ({"seed": -1}, "seed"), ({"seed": 1.5}, "seed"), ({"seed": None}, "seed"),
    ({"seed": "0"}, "seed"), ({"config": None}, "config"),
])
def test_sample_rejects_bad_arguments(kwargs, name):
    args = {"n": 4, "seed": 0} | kwargs
    with pytest.raises(ValueError, match=name):
        sample_encounters(**args)


@pytest.mark.parametrize(("inputs", "name"), [
    (([360.0], [360.0], [540.0], [5.0], [5.0]), "theta_col_deg"),
    (([-1.0], [0.0], [180.0], [5.0], [5.0]), "theta_col_deg"),
    (([10.0], [101.0], [190.0], [5.0], [5.0]), "theta_a_deg"),
    (([10.0], [-81.0], [190.0], [5.0], [5.0]), "theta_a_deg"),
    (([10.0], [10.0], [99.0], [5.0], [5.0]), "theta_b_deg"),
    (([10.0], [10.0], [281.0], [5.0], [5.0]), "theta_b_deg"),
    (([10.0], [10.0], [190.0], [0.05], [5.0]), "speed_a_mps"),
    (([10.0], [10.0], [190.0], [5.0], [15.5]), "speed_b_mps"),
    (([10.0], [10.0], [190.0], [math.nan], [5.0]), "speed_a_mps"),
    (([10.0, 20.0], [10.0], [190.0], [5.0], [5.0]), "theta_a_deg"),
    (([], [], [], [], []), "theta_col_deg"),
])
def test_inputs_reject_out_of_range(inputs, name):
    with pytest.raises(ValueError, match=name):
        encounters_from_inputs(*inputs)


@pytest.mark.parametrize(("n", "seed"), [(2, 0), (3, 7), (40, 1), (400, 2)])
def test_compiled_random_cd_is_scipys_bit_for_bit(n, seed):
    """doe._random_cd runs scipy's random-cd swaps compiled: the same points, bit for bit."""
    from scipy.stats import qmc

    from trace_ocp import doe

    ref = qmc.LatinHypercube(5, scramble=True, optimization=doe.LHS_OPTIMIZATION,
                             rng=np.random.default_rng(seed)).random(n)
    np.testing.assert_array_equal(doe.optimized_lhs(n, seed), ref)


def test_table_3_doe_reproduces_the_committed_data_set():
    """The 4271 encounters of seed 0 are the committed data set's, bit for bit (~1 s now; scipy's
    interpreted swaps took 6 s)."""
    from pathlib import Path

    from trace_ocp.dataset import FEATURE_COLUMNS

    n = DEFAULT_CONFIG.doe_n_train + DEFAULT_CONFIG.doe_n_test
    path = Path(__file__).resolve().parents[1] / "data" / "trace-doe-4271-seed0.npz"
    with np.load(path) as data:
        committed = np.stack([data[c] for c in FEATURE_COLUMNS], axis=1)
    np.testing.assert_array_equal(sample_encounters(n, seed=0).model_inputs(), committed)


def test_sizes_beyond_the_maximum_are_refused_by_name():
    from trace_ocp.doe import MAX_ENCOUNTERS

    for n in (MAX_ENCOUNTERS + 1, 2**63):
        with pytest.raises(ValueError, match=f"n: at most {MAX_ENCOUNTERS} encounters"):
            sample_encounters(n, seed=0)


@pytest.mark.slow
def test_full_doe_of_table_3():
    n = DEFAULT_CONFIG.doe_n_train + DEFAULT_CONFIG.doe_n_test
    enc = sample_encounters(n, seed=2024)
    det = detect_batch(enc.p_a, enc.v_a, enc.p_b, enc.v_b)
    assert len(enc) == 4271 and det.collision.all()
    np.testing.assert_allclose(det.t_col, T_COL, atol=1e-9)
    np.testing.assert_array_equal(designate_batch(enc.p_a, enc.v_a, enc.p_b, enc.v_b).a_index, 0)


# ----------------------------------------------------------------------------------------------
# First sight: the time to collision as a sixth LHS dimension (t_col_range_s)
# ----------------------------------------------------------------------------------------------

T_RANGE = (2.5, 10.0)


@functools.cache
def ranged_set(seed: int) -> EncounterSet:
    """The N-encounter DoE of ``seed`` whose t_col spans :data:`T_RANGE`."""
    return sample_encounters(N, seed=seed, t_col_range_s=T_RANGE)


def test_a_fixed_range_is_todays_doe_bit_for_bit():
    # None is today's DoE (test_table_3_doe_reproduces_the_committed_data_set); (5, 5) is None.
    fixed = sample_encounters(N, seed=0, t_col_range_s=(T_COL, T_COL))
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(fixed, name), getattr(encounter_set(0), name),
                                      err_msg=name)
    for enc in (fixed, encounter_set(0)):
        assert enc.t_col_s == T_COL and enc.t_col_range_s == (T_COL, T_COL)
        np.testing.assert_array_equal(enc.row_t_col_s, np.full(N, T_COL))


def test_each_row_reaches_d_col_at_its_own_t_col_from_farther():
    enc = ranged_set(0)
    t = enc.row_t_col_s
    det = detect_batch(enc.p_a, enc.v_a, enc.p_b, enc.v_b,
                       horizon_s=DEFAULT_CONFIG.for_t_col(T_RANGE[1]).horizon_s)
    assert det.collision.all()
    np.testing.assert_allclose(det.t_col, t, atol=1e-9, rtol=0)
    r, w = enc.p_a - enc.p_b, enc.v_a - enc.v_b
    np.testing.assert_allclose(np.linalg.norm(r + w * t[:, None], axis=1), D_COL, atol=1e-12)
    # Eqs. 5–6 at each row's own t_col.
    th = np.deg2rad(enc.theta_col_deg)
    e = np.stack([np.cos(th), np.sin(th)], axis=1)
    np.testing.assert_allclose(enc.p_a + enc.v_a * t[:, None], -0.5 * D_COL * e, atol=1e-12)
    before = t[:, None] * np.linspace(0.0, 1.0 - 1e-4, 1001)[None, :]
    sep = np.linalg.norm(r[:, None, :] + w[:, None, :] * before[..., None], axis=2)
    assert np.all(sep > D_COL)


def test_the_range_is_respected_and_spread_one_sample_per_stratum():
    enc = ranged_set(0)
    lo, hi = T_RANGE
    u, t = enc.lhs_unit, enc.row_t_col_s
    assert u.shape == (N, 6) and enc.t_col_range_s == T_RANGE
    k = np.arange(N)
    for j in range(6):
        s = np.sort(u[:, j])
        assert np.all(s >= k / N) and np.all(s <= (k + 1) / N), f"input {j}"
    assert np.all((t >= lo) & (t <= hi))
    np.testing.assert_allclose(t, lo + (hi - lo) * u[:, 5], rtol=0, atol=1e-12)
    s = np.sort((t - lo) / (hi - lo))
    assert np.all(s >= k / N - 1e-12) and np.all(s <= (k + 1) / N + 1e-12)
    with pytest.raises(ValueError, match="t_col_s: the rows' t_col varies"):
        _ = enc.t_col_s
    part = enc.subset(np.arange(3, 9))
    np.testing.assert_array_equal(part.row_t_col_s, t[3:9])
    assert not np.allclose(ranged_set(0).p_a, sample_encounters(N, 1, t_col_range_s=T_RANGE).p_a)


@pytest.mark.parametrize("bad", [
    (5.0,), (6.0, 5.0), (0.1, 5.0), (-1.0, 5.0), (2.5, 10.5), (math.nan, 5.0),
    (2.5, math.inf), "2.5 10", (True, 5.0), 7.0,
])
def test_a_bad_range_is_refused_by_name(bad):
    with pytest.raises(ValueError, match="t_col_range_s"):
        sample_encounters(4, seed=0, t_col_range_s=bad)


def test_the_range_limits_are_the_maneuver_window_and_the_documented_maximum():
    from trace_ocp.config import DOE_T_COL_MAX_S
    from trace_ocp.doe import check_t_col_range

    assert DOE_T_COL_MAX_S >= 10.0
    assert check_t_col_range((2.5, DOE_T_COL_MAX_S)) == (2.5, DOE_T_COL_MAX_S)
    shortest = DEFAULT_CONFIG.t2_min_s / DEFAULT_CONFIG.mu  # μ·t_col = t2_min: no window
    assert check_t_col_range((shortest * 1.001, 1.0))[0] == shortest * 1.001
    with pytest.raises(ValueError, match=r"--t-col-range: lo = .* leaves no maneuver window"):
        check_t_col_range((shortest, 1.0), name="--t-col-range")
    enc = sample_encounters(8, seed=2, t_col_range_s=(2.5, 2.5))  # a fixed, other t_col
    assert enc.t_col_s == 2.5 and enc.lhs_unit.shape == (8, 5)
    det = detect_batch(enc.p_a, enc.v_a, enc.p_b, enc.v_b)
    np.testing.assert_allclose(det.t_col, 2.5, atol=1e-9)
