"""Detection (eqs. 2–4), approach angle (eq. 1) and A/B designation (§3.3.2, §3.5.2)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.encounter import (
    DETECTION_REL_TOL,
    Detection,
    approach_angle_deg,
    designate,
    designate_batch,
    detect,
    detect_batch,
    faster_uav,
    faster_uav_batch,
)

D_COL = DEFAULT_CONFIG.d_col_m
T_H = DEFAULT_CONFIG.horizon_s
GRID_T = np.linspace(0.0, T_H, 24001)  # 0.5 ms: brute-force reference only

pos = st.floats(-200.0, 200.0, allow_nan=False, allow_infinity=False)
# Components of at most V_max/√3 keep every speed inside the envelope (|V| ≤ V_max), and half of
# that for the two terms of a colliding pair's v_a = v_b + w.
VEL_MAX = DEFAULT_CONFIG.v_max_mps / math.sqrt(3.0)
vel = st.floats(-VEL_MAX, VEL_MAX, allow_nan=False, allow_infinity=False)
half_vel = st.floats(-VEL_MAX / 2, VEL_MAX / 2, allow_nan=False, allow_infinity=False)


def vectors(elements: st.SearchStrategy, dim: int) -> st.SearchStrategy:
    return st.lists(elements, min_size=dim, max_size=dim).map(np.array)


@st.composite
def pairs(draw: st.DrawFn, dim: int | None = None) -> tuple[np.ndarray, ...]:
    dim = draw(st.sampled_from([2, 3])) if dim is None else dim
    return tuple(draw(vectors(e, dim)) for e in (pos, vel, pos, vel))


@st.composite
def colliding_pairs(draw: st.DrawFn, dim: int | None = None) -> tuple[np.ndarray, ...]:
    """Pairs that are inside d_col at some t_in ∈ (0, t_H]: enter from outside, generically."""
    dim = draw(st.sampled_from([2, 3])) if dim is None else dim
    t_in = draw(st.floats(0.05, T_H))
    inside = draw(vectors(st.floats(-1.0, 1.0), dim))
    assume(np.linalg.norm(inside) > 1e-3)
    inside = inside / np.linalg.norm(inside) * draw(st.floats(0.0, 0.999)) * D_COL
    w = draw(vectors(half_vel, dim))
    p_b, v_b = draw(vectors(pos, dim)), draw(vectors(half_vel, dim))
    r0 = inside - w * t_in
    return p_b + r0, v_b + w, p_b, v_b


def distances(p_a, v_a, p_b, v_b, t):
    r, w = np.asarray(p_a) - p_b, np.asarray(v_a) - v_b
    return np.linalg.norm(r[None, :] + w[None, :] * np.asarray(t)[:, None], axis=1)


# ------------------------------------------------------------------------------------- detection

@settings(max_examples=300, deadline=None)
@given(pairs())
def test_detect_agrees_with_dense_grid(pair):
    p_a, v_a, p_b, v_b = pair
    det = detect(p_a, v_a, p_b, v_b)
    d_grid = distances(p_a, v_a, p_b, v_b, GRID_T)
    speed_rel = np.linalg.norm(v_a - v_b)
    scale = 1.0 + np.linalg.norm(p_a - p_b) + speed_rel * T_H
    assert 0.0 <= det.t_min <= T_H
    assert det.d_min == pytest.approx(distances(p_a, v_a, p_b, v_b, [det.t_min])[0],
                                      abs=1e-12 * scale)
    # d_min is the minimum: below every grid sample, and the grid gets within one step of it.
    assert np.all(d_grid >= det.d_min - 1e-12 * scale)
    assert d_grid.min() <= det.d_min + speed_rel * (GRID_T[1] - GRID_T[0]) + 1e-12 * scale
    assert det.collision == (det.d_min <= D_COL * (1 + DETECTION_REL_TOL))
    assert (det.t_col is None) == (not det.collision)


@settings(max_examples=300, deadline=None)
@given(colliding_pairs())
def test_t_col_is_first_root(pair):
    p_a, v_a, p_b, v_b = pair
    det = detect(p_a, v_a, p_b, v_b)
    assert det.collision
    scale = 1.0 + np.linalg.norm(p_a - p_b) + np.linalg.norm(v_a - v_b) * T_H
    d0 = np.linalg.norm(p_a - p_b)
    if d0 <= D_COL * (1 + DETECTION_REL_TOL):
        assert det.t_col == 0.0
        return
    assert 0.0 < det.t_col <= det.t_min
    assert distances(p_a, v_a, p_b, v_b, [det.t_col])[0] == pytest.approx(D_COL,
                                                                         abs=1e-11 * scale)
    before = GRID_T[GRID_T < det.t_col]
    assert np.all(distances(p_a, v_a, p_b, v_b, before) > D_COL - 1e-11 * scale)
    # The brute-force first entry lies within one grid step after t_col.
    d_grid = distances(p_a, v_a, p_b, v_b, GRID_T)
    first = GRID_T[np.argmax(d_grid < D_COL)]
    assert det.t_col <= first + 1e-9 <= det.t_col + (GRID_T[1] - GRID_T[0]) + 2e-9


@pytest.mark.parametrize(("p_a", "v_a", "p_b", "v_b", "expected"), [
    # head-on: closes 8.5 m at 2 m/s; closest approach 0 at t = 5 s
    ([-10, 0], [1, 0], [0, 0], [-1, 0], (True, 4.25, 5.0, 0.0)),
    # zero relative velocity, outside: never closer than now
    ([0, 0], [3, 4], [0, 5], [3, 4], (False, None, 0.0, 5.0)),
    # zero relative velocity, inside: collision now
    ([0, 0, 0], [1, 2, 3], [1, 0, 0], [1, 2, 3], (True, 0.0, 0.0, 1.0)),
    # already inside and diverging
    ([0, 0], [-1, 0], [1, 0], [1, 0], (True, 0.0, 0.0, 1.0)),
    # diverging from outside: t_min = 0
    ([-5, 0], [-1, 0], [0, 0], [1, 0], (False, None, 0.0, 5.0)),
    # tangent: touches d_col exactly at t = 10 s; touching counts as collision
    ([-10, 1.5], [1, 0], [0, 0], [0, 0], (True, 10.0, 10.0, 1.5)),
    # reaches d_col exactly at the horizon
    ([-13.5, 0], [1, 0], [0, 0], [0, 0], (True, 12.0, 12.0, 1.5)),
    # enters before the horizon, closest approach after it (t_min clipped to t_H)
    ([-10, 0], [0.8, 0], [0, 0], [0, 0], (True, 8.5 / 0.8, 12.0, 0.4)),
    # would collide, but after the horizon
    ([-100, 0], [1, 0], [0, 0], [0, 0], (False, None, 12.0, 88.0)),
    # 3-D: B above A's path, descending
    ([0, 0, 0], [2, 0, 0], [10, 0, 10], [0, 0, -2], (True, None, 5.0, 0.0)),
])
def test_detect_special_cases(p_a, v_a, p_b, v_b, expected):
    collision, t_col, t_min, d_min = expected
    det = detect(p_a, v_a, p_b, v_b)
    assert det.collision is collision
    assert det.t_min == pytest.approx(t_min, abs=1e-12)
    assert det.d_min == pytest.approx(d_min, abs=1e-12)
    if not collision:
        assert det.t_col is None
    elif t_col is not None:
        assert det.t_col == pytest.approx(t_col, abs=1e-12)
    else:  # 3-D case: |(-10 + 2t, 0, -10 + 2t)| = 1.5 → t = 5 − 1.5 / (2√2)
        assert det.t_col == pytest.approx(5.0 - 1.5 / (2.0 * math.sqrt(2.0)), abs=1e-12)


def test_tangent_just_outside_is_no_collision():
    det = detect([-10, 1.5 * (1 + 1e-6)], [1, 0], [0, 0], [0, 0])
    assert not det.collision and det.t_col is None
    assert det.d_min == pytest.approx(1.5 * (1 + 1e-6), rel=1e-12)


def test_head_on_far_apart_keeps_precision():
    # r nearly parallel to w: the naive (r·w)² − |r|²|w|² discriminant would cancel.
    det = detect([-150.0, 1e-3], [15.0, 0.0], [0.0, 0.0], [-15.0, 0.0])
    assert det.t_col == pytest.approx((150.0 - math.sqrt(1.5**2 - 1e-6)) / 30.0, rel=1e-14)


def test_defaults_come_from_config():
    args = ([-10, 0], [0.5, 0], [0, 0], [0, 0])
    assert detect(*args) == detect(*args, d_col=D_COL, horizon_s=T_H)
    assert not detect(*args).collision  # would reach d_col at t = 17 s > 12 s
    assert detect(*args, horizon_s=20.0).t_col == pytest.approx(17.0)
    assert detect(*args, horizon_s=20.0, d_col=3.0).t_col == pytest.approx(14.0)
    cfg = DEFAULT_CONFIG.replace(horizon_s=20.0, d_col_m=3.0, d_safe_m=3.0)
    assert detect(*args, config=cfg) == detect(*args, horizon_s=20.0, d_col=3.0)


@pytest.mark.parametrize("dim", [2, 3])
@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_batch_equals_scalar(dim, data):
    items = data.draw(st.lists(st.one_of(pairs(dim=dim), colliding_pairs(dim=dim)),
                               min_size=1, max_size=8))
    _check_batch(items)


def _check_batch(items):
    stacked = [np.stack([it[k] for it in items]) for k in range(4)]
    batch = detect_batch(*stacked)
    assert len(batch) == len(items)
    assert batch.collision.dtype == bool
    for i, it in enumerate(items):
        one = detect(*it)
        assert batch[i] == one
        if one.collision:
            assert batch.t_col[i] == one.t_col
        else:
            assert np.isnan(batch.t_col[i])


@settings(max_examples=100, deadline=None)
@given(pairs(dim=2), st.floats(0.0, 2 * math.pi))
def test_2d_embeds_in_3d_and_is_rotation_invariant(pair, angle):
    det2 = detect(*pair)
    det3 = detect(*(np.append(x, 0.0) for x in pair))
    assert det3 == det2
    # Rotating rounds the inputs; t_min is ill-conditioned for a vanishing relative velocity.
    assume(np.linalg.norm(pair[1] - pair[3]) > 1e-3)
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    det_r = detect(*(rot @ x for x in pair))
    assert det_r.t_min == pytest.approx(det2.t_min, abs=1e-9)
    assert det_r.d_min == pytest.approx(det2.d_min, abs=1e-9)
    if det_r.collision and det2.collision:
        assert det_r.t_col == pytest.approx(det2.t_col, abs=1e-6)
    else:  # only a pair at the tolerance edge can change class under rotation
        assert det_r.collision == det2.collision or abs(det2.d_min - D_COL) < 1e-9


def test_to_dict_is_json_ready():
    hit = detect([-10, 0], [1, 0], [0, 0], [-1, 0]).to_dict()
    assert hit == {"collision": True, "t_col_s": 4.25, "t_min_s": 5.0, "d_min_m": 0.0}
    miss = detect([-10, 5], [1, 0], [0, 0], [-1, 0]).to_dict()
    assert miss["t_col_s"] is None and miss["collision"] is False
    assert json.loads(json.dumps(miss)) == miss
    assert isinstance(Detection(True, 1.0, 2.0, 0.5).to_dict()["t_col_s"], float)


@pytest.mark.parametrize(("kwargs", "name"), [
    ({"p_a": [np.nan, 0]}, "p_a"),
    ({"v_b": [0, np.inf]}, "v_b"),
    ({"v_a": [1, 0, 0]}, "v_a"),
    ({"p_b": [0, 0, 0, 0]}, "p_b"),
    ({"p_a": [0]}, "p_a"),
    ({"p_a": [[0, 0]]}, "p_a"),
    ({"v_a": ["x", 1]}, "v_a"),
    ({"d_col": 0.0}, "d_col"),
    ({"d_col": -1.5}, "d_col"),
    ({"d_col": math.nan}, "d_col"),
    ({"d_col": True}, "d_col"),
    ({"horizon_s": 0}, "horizon_s"),
    ({"horizon_s": math.inf}, "horizon_s"),
    ({"horizon_s": "12"}, "horizon_s"),
    ({"config": {"d_col_m": 1.5}}, "config"),
])
def test_detect_rejects_bad_input(kwargs, name):
    args = {"p_a": [-10, 0], "v_a": [1, 0], "p_b": [0, 0], "v_b": [-1, 0]} | kwargs
    with pytest.raises(ValueError, match=name):
        detect(**args)


def test_detect_batch_rejects_bad_input():
    good = np.zeros((3, 2))
    with pytest.raises(ValueError, match="p_a"):
        detect_batch(np.zeros(2), good, good, good)
    with pytest.raises(ValueError, match="v_b"):
        detect_batch(good, good, good, np.zeros((4, 2)))
    with pytest.raises(ValueError, match="p_b"):
        detect_batch(good, good, np.zeros((3, 4)), good)
    bad = good.copy()
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="v_a"):
        detect_batch(good, bad, good, good)
    with pytest.raises(ValueError, match="horizon_s"):
        detect_batch(good, good, good, good, horizon_s=-1.0)


# -------------------------------------------------------------------------------- approach angle

@pytest.mark.parametrize(("v_a", "v_b", "deg"), [
    ([1, 0], [-1, 0], 180.0), ([1, 0], [2, 0], 0.0), ([1, 0], [0, 3], 90.0),
    ([1, 1], [-1, 0], 135.0), ([0, 0, 1], [1, 0, 0], 90.0), ([1, 0, 0], [-1, 0, 1], 135.0),
])
def test_approach_angle_cases(v_a, v_b, deg):
    assert approach_angle_deg(v_a, v_b) == pytest.approx(deg, abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from([2, 3]).flatmap(lambda d: st.tuples(vectors(vel, d), vectors(vel, d))))
def test_approach_angle_matches_arccos(vs):
    v_a, v_b = vs
    na, nb = np.linalg.norm(v_a), np.linalg.norm(v_b)
    assume(na > 1e-3 and nb > 1e-3)
    ref = math.degrees(math.acos(np.clip(v_a @ v_b / (na * nb), -1.0, 1.0)))
    got = approach_angle_deg(v_a, v_b)
    assert 0.0 <= got <= 180.0
    assert got == pytest.approx(ref, abs=1e-5)  # arccos itself loses ~1e-6 deg near 0/180
    assert approach_angle_deg(v_b, v_a) == got
    assert approach_angle_deg(3.0 * v_a, v_b) == pytest.approx(got, abs=1e-12)


def test_approach_angle_batched_and_errors():
    va = np.array([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]])
    vb = np.array([[-1.0, 0.0], [2.0, 0.0], [1.0, 1.0]])
    np.testing.assert_allclose(approach_angle_deg(va, vb), [180.0, 90.0, 0.0], atol=1e-12)
    with pytest.raises(ValueError, match="v_a"):
        approach_angle_deg([0, 0], [1, 0])
    with pytest.raises(ValueError, match="v_b"):
        approach_angle_deg(va, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="v_b"):
        approach_angle_deg(va, vb[:2])
    with pytest.raises(ValueError, match="v_a"):
        approach_angle_deg([np.nan, 1], [1, 0])


# ----------------------------------------------------------------------------------- designation

def ccw_deg(v_from, v_to):
    """CCW rotation from one horizontal heading to the other, in [0, 360)."""
    return math.degrees(math.atan2(v_to[1], v_to[0]) - math.atan2(v_from[1], v_from[0])) % 360.0


def test_designation_cases():
    # heading 90° is CCW by 90° from heading 0°: the second UAV is A
    d = designate([0, 0], [1, 0], [9, 9], [0, 1])
    assert (d.a_index, d.b_index, d.swapped, d.tie_broken) == (1, 0, True, False)
    # heading 0° from 270°: CCW by 90°, the first is A
    assert designate([0, 0], [1, 0], [9, 9], [0, -1]).a_index == 0
    # 3-D: the horizontal projection decides, vertical speed is irrelevant
    assert designate([0, 0, 0], [1, 0, 5], [9, 9, 0], [0, 1, -5]).a_index == 1
    # 179° CCW vs 181° CCW
    v = [math.cos(math.radians(179.0)), math.sin(math.radians(179.0))]
    assert designate([0, 0], v, [1, 1], [1, 0]).a_index == 0
    assert designate([0, 0], [-v[0], -v[1]], [1, 1], [-1, 0]).a_index == 0
    w = [math.cos(math.radians(181.0)), math.sin(math.radians(181.0))]
    assert designate([0, 0], w, [1, 1], [1, 0]).a_index == 1


@pytest.mark.parametrize(("p_1", "v_1", "p_2", "v_2", "a_index"), [
    # exactly head-on: both see the other at +180°; the smaller (x, y, ...) tuple is A
    ([-5, 0], [1, 0], [5, 0], [-1, 0], 0),
    ([5, 0], [-1, 0], [-5, 0], [1, 0], 1),
    # equal headings: same x, decided by y
    ([0, 1], [1, 1], [0, -1], [2, 2], 1),
    # same position (already collided), decided by velocity
    ([0, 0], [1, 0], [0, 0], [3, 0], 0),
    # purely vertical flight: no horizontal heading
    ([0, 0, 5], [0, 0, 1], [0, 0, -5], [1, 0, 0], 1),
])
def test_designation_ties(p_1, v_1, p_2, v_2, a_index):
    d = designate(p_1, v_1, p_2, v_2)
    assert d.tie_broken and d.a_index == a_index
    assert designate(p_2, v_2, p_1, v_1).a_index == 1 - a_index


@settings(max_examples=300, deadline=None)
@given(pairs())
def test_designation_is_symmetric_and_follows_rule(pair):
    p_1, v_1, p_2, v_2 = pair
    assume(not (np.array_equal(p_1, p_2) and np.array_equal(v_1, v_2)))
    d12, d21 = designate(p_1, v_1, p_2, v_2), designate(p_2, v_2, p_1, v_1)
    assert d12.a_index == 1 - d21.a_index  # the same physical UAV
    assert d12.tie_broken == d21.tie_broken
    va, vb = (v_1, v_2) if d12.a_index == 0 else (v_2, v_1)
    cross = vb[0] * va[1] - vb[1] * va[0]
    if abs(cross) > 1e-9 * (1 + np.linalg.norm(va[:2]) * np.linalg.norm(vb[:2])):
        assert not d12.tie_broken
        assert 0.0 < ccw_deg(vb, va) <= 180.0


# Scaling up by a power of two is exact (scaling down is not, for subnormals).
tie_scale = st.sampled_from([1.0, 2.0, 4.0, -1.0, -2.0, -4.0, 0.0])


@settings(max_examples=300, deadline=None)
@given(pairs(), tie_scale)
def test_designation_ties_are_symmetric(pair, scale):
    # v_2 = scale · v_1 with a power-of-two scale: an exactly parallel/antiparallel/zero pair
    p_1, v_1, p_2, _ = pair
    v_2 = scale * v_1
    assume(not (np.array_equal(p_1, p_2) and np.array_equal(v_1, v_2)))
    d12, d21 = designate(p_1, v_1, p_2, v_2), designate(p_2, v_2, p_1, v_1)
    assert d12.tie_broken and d21.tie_broken
    assert d12.a_index == 1 - d21.a_index
    key_1, key_2 = (*p_1, *v_1), (*p_2, *v_2)
    assert d12.a_index == (0 if key_1 < key_2 else 1)


@settings(max_examples=100, deadline=None)
@given(st.lists(pairs(dim=3), min_size=1, max_size=8))
def test_designation_batch_equals_scalar(items):
    items = [it for it in items if not (np.array_equal(it[0], it[2])
                                        and np.array_equal(it[1], it[3]))]
    assume(items)
    stacked = [np.stack([it[k] for it in items]) for k in range(4)]
    des, fast = designate_batch(*stacked), faster_uav_batch(*stacked)
    assert len(des) == len(fast) == len(items)
    for i, it in enumerate(items):
        assert des[i] == designate(*it)
        assert fast[i] == faster_uav(*it)
    np.testing.assert_array_equal(des.swapped, des.a_index == 1)


def test_identical_states_cannot_be_designated():
    with pytest.raises(ValueError, match="p_2"):
        designate([1, 2], [3, 4], [1, 2], [3, 4])
    with pytest.raises(ValueError, match="p_2"):
        faster_uav([1, 2, 0], [3, 4, 0], [1, 2, 0], [3, 4, 0])


def test_designation_rejects_bad_input():
    with pytest.raises(ValueError, match="v_2"):
        designate([0, 0], [1, 0], [1, 1], [1, 0, 0])
    with pytest.raises(ValueError, match="p_1"):
        designate([np.nan, 0], [1, 0], [1, 1], [0, 1])
    with pytest.raises(ValueError, match="p_1"):
        designate_batch([0, 0], [1, 0], [1, 1], [0, 1])


# ----------------------------------------------------------------------------- SC faster UAV

def test_faster_uav_cases():
    f = faster_uav([0, 0], [1, 0], [5, 5], [0, 2])
    assert (f.faster_index, f.slower_index, f.tie_broken) == (1, 0, False)
    assert faster_uav([0, 0, 0], [0, 0, 3], [5, 5, 0], [2, 0, 0]).faster_index == 0  # full |V|
    tie = faster_uav([1, 0], [3, 4], [0, 7], [5, 0])  # both 5 m/s: smaller x is faster
    assert tie.tie_broken and tie.faster_index == 1


@settings(max_examples=300, deadline=None)
@given(pairs(), st.booleans())
def test_faster_uav_is_symmetric(pair, equal_speed):
    p_1, v_1, p_2, v_2 = pair
    if equal_speed:  # exactly the same speed: opposite, or turned by 90° horizontally
        v_2 = -v_1 if v_1.size == 3 else np.array([-v_1[1], v_1[0]])
    assume(not (np.array_equal(p_1, p_2) and np.array_equal(v_1, v_2)))
    f12, f21 = faster_uav(p_1, v_1, p_2, v_2), faster_uav(p_2, v_2, p_1, v_1)
    assert f12.faster_index == 1 - f21.faster_index
    assert f12.tie_broken == f21.tie_broken
    assert f12.tie_broken or not equal_speed
    s = (np.linalg.norm(v_1), np.linalg.norm(v_2))
    if not f12.tie_broken:  # the reference norm may round differently by an ulp
        assert s[f12.faster_index] >= s[f12.slower_index] * (1 - 1e-15)
    else:
        assert f12.faster_index == (0 if (*p_1, *v_1) < (*p_2, *v_2) else 1)
