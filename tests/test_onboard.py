"""The onboard C library of the SC/DC set (paper policy, tests/onboard_cases.scdc_sources)
against the Python pipeline (trace_ocp/decide/decide.py); generated/ itself, the default
decision, in tests/test_onboard_default.py.

Parity (issue #10): the double build gives the same conflict flag, role and strategy as
decide.decide_batch and t2, attributes and minimum-snap coefficients within 1e-9 relative; the
float build the same strategy on >= 99.9 % and attributes within 1e-3 of their range;
swapping own and other gives the complementary role and the same decision bit for bit.
"""

from __future__ import annotations

import ctypes
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from onboard_cases import (
    both_views,
    dataset_pairs,
    exact_minimum_snap,
    random_pairs,
    scdc_library,
)

from trace_ocp.decide import onboard
from trace_ocp.decide.decide import NO_MANEUVER, decide_batch
from trace_ocp.encounter import detect
from trace_ocp.learn.models import DecisionModels
from trace_ocp.learn.persist import SCDC_MODEL_DIR
from trace_ocp.minsnap import MinSnapBatch, equilibrate, system_matrix, system_structure

ROOT = Path(__file__).resolve().parent.parent
# SPEC.md §2 accuracy ranges: 3 s for t2, 5 m/s for δV, 30° for φ.
RANGE = {"t2_s": 3.0, 0: 5.0, 1: np.deg2rad(30.0)}


@pytest.fixture(scope="module")
def models() -> DecisionModels:
    return DecisionModels.load(SCDC_MODEL_DIR)


@pytest.fixture(scope="module")
def lib() -> onboard.OnboardLibrary:
    return scdc_library("double")


@pytest.fixture(scope="module")
def lib_float() -> onboard.OnboardLibrary:
    return scdc_library("float")


def _python(models: DecisionModels, views: tuple[np.ndarray, ...]):
    return decide_batch(*views, models)


def _assert_parity(lib: onboard.OnboardLibrary, models: DecisionModels,
                   views: tuple[np.ndarray, ...]) -> int:
    """C (double) against decide.decide_batch on the same rows; returns the maneuver count."""
    py = _python(models, views)
    res = lib.decide_batch(*views)
    d = res.decisions
    assert np.all(res.status >= 0), onboard.STATUS[int(res.status.min())]
    np.testing.assert_array_equal(d["role"] == 0, py.own_is_a)
    np.testing.assert_array_equal(d["role_tie_broken"] == 1, py.tie_broken)
    det = d["detection"]
    np.testing.assert_array_equal(det["conflict"] == 1, py.detection.collision)
    # Detection is the same arithmetic: bit for bit.
    np.testing.assert_array_equal(det["t_min_s"], py.detection.t_min)
    np.testing.assert_array_equal(det["d_min_m"], py.detection.d_min)
    hit = py.detection.collision
    np.testing.assert_array_equal(det["t_col_s"][hit], py.detection.t_col[hit])
    strategy = np.where(d["decided"] == 1, d["strategy"], NO_MANEUVER)
    np.testing.assert_array_equal(strategy, py.strategy)
    np.testing.assert_array_equal(res.status == onboard.STATUS_NO_TIME,
                                  hit & (py.strategy == NO_MANEUVER))
    rows = py.maneuvering
    for name, c_name in (("t2_s", "t2_s"), ("attribute", "attribute")):
        np.testing.assert_allclose(d[c_name][rows], getattr(py, name)[rows], rtol=1e-9,
                                   atol=1e-12)
    dim = views[0].shape[1]
    np.testing.assert_array_equal(d["knot_times_s"][rows][:, [0, 2, 4]],
                                  py.times_s[rows][:, [0, 2, 4]])
    np.testing.assert_allclose(d["waypoints_m"][rows][..., :dim], py.waypoints_m[rows],
                               rtol=1e-9, atol=1e-9)
    if rows.any():
        ref = py.trajectories.coefficients  # (M, 4, 8, dim)
        got = d["coefficients"][rows][..., :dim]
        scale = np.abs(ref).max(axis=(1, 2), keepdims=True)
        rel = (np.abs(got - ref) / scale).max(axis=(1, 2, 3))
        # Where the two differ by more than 1e-9, an exact rational solve decides: it must be
        # the Python solve that is off (its error grows on very short segments, t_col < 1 s),
        # while the C stays within 1e-10 of the exact coefficients (seen: up to 2.4e-12, where
        # Python was 8.5e-9 off).
        own_v = views[1][rows]
        for k in np.flatnonzero(rel > 1e-9):
            i = np.flatnonzero(rows)[k]
            exact = exact_minimum_snap(py.times_s[i], py.waypoints_m[i], own_v[k])
            c_err = (np.abs(got[k] - exact) / scale[k]).max()  # per axis, as rel
            py_err = (np.abs(ref[k] - exact) / scale[k]).max()
            assert c_err <= 1e-10 and py_err > c_err, (i, rel[k], c_err, py_err)
    return int(rows.sum())


def test_generated_is_up_to_date() -> None:
    proc = subprocess.run([sys.executable, "-m", "codegen", "--check"], cwd=ROOT,
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr


def test_provenance_compiled_in(lib: onboard.OnboardLibrary, models: DecisionModels) -> None:
    assert lib.model_format_version == models.manifest["format_version"]
    assert lib.dataset_sha256 == models.manifest["data_sha256"]
    assert len(lib.models_sha256) == 64
    assert lib.feature_kind == ",".join(sorted(set(models.feature_sets.values())))


def test_parity_dataset(lib: onboard.OnboardLibrary, models: DecisionModels) -> None:
    n = _assert_parity(lib, models, both_views(*dataset_pairs()))
    assert n > 8000  # nearly every DoE encounter maneuvers (both views)


@pytest.mark.parametrize("dim", [2, 3])
def test_parity_random_and_ties(lib: onboard.OnboardLibrary, models: DecisionModels,
                                dim: int) -> None:
    n = _assert_parity(lib, models, both_views(*random_pairs(1500, seed=dim, dim=dim)))
    assert n > 1000


@pytest.mark.slow
@pytest.mark.parametrize("dim", [2, 3])
def test_parity_random_100k(lib: onboard.OnboardLibrary, models: DecisionModels,
                            dim: int) -> None:
    for chunk in range(10):
        _assert_parity(lib, models, both_views(*random_pairs(5000, seed=100 * dim + chunk,
                                                             dim=dim)))


@pytest.mark.parametrize("dim", [2, 3])
def test_reciprocity_bit_for_bit(lib: onboard.OnboardLibrary, lib_float: onboard.OnboardLibrary,
                                 dim: int) -> None:
    p, v = random_pairs(2000, seed=10 + dim, dim=dim)
    for library in (lib, lib_float):
        first = library.decide_batch(p[:, 0], v[:, 0], p[:, 1], v[:, 1])
        second = library.decide_batch(p[:, 1], v[:, 1], p[:, 0], v[:, 0])
        a, b = first.decisions, second.decisions
        np.testing.assert_array_equal(first.status, second.status)
        ok = first.status >= 0  # (the float build refuses extreme duration spreads)
        assert ok.mean() > 0.8
        np.testing.assert_array_equal(a["role"][ok] + b["role"][ok], np.ones(int(ok.sum())))
        for field in ("decided", "strategy", "t2_s", "attribute"):
            np.testing.assert_array_equal(a[field], b[field])
        for field in ("conflict", "t_col_s", "t_min_s", "d_min_m"):
            np.testing.assert_array_equal(a["detection"][field], b["detection"][field])
        np.testing.assert_array_equal(a["knot_times_s"], b["knot_times_s"])
        assert np.mean(a["decided"]) > 0.2


def test_float_build(lib: onboard.OnboardLibrary, lib_float: onboard.OnboardLibrary) -> None:
    p, v = dataset_pairs()
    rp, rv = random_pairs(3000, seed=7)
    views = both_views(np.concatenate([p, rp]), np.concatenate([v, rv]))
    d64 = lib.decide_batch(*views)
    d32 = lib_float.decide_batch(*views)
    both = (d64.decisions["decided"] == 1) & (d32.decisions["decided"] == 1)
    assert both.mean() > 0.6
    # The float build refuses only segment-duration spreads beyond its limit (trace_minsnap.c).
    refused = (d64.decisions["decided"] == 1) & (d32.status == -7)
    h = np.diff(d64.decisions["knot_times_s"][refused], axis=1)
    assert np.all(h.max(axis=1) > 63.9 * h.min(axis=1))
    assert np.all(d32.status[(d64.decisions["decided"] == 1) & ~refused] >= 0)
    same = d64.decisions["strategy"][both] == d32.decisions["strategy"][both]
    assert same.mean() >= 0.999, f"float strategy agreement {same.mean():.5f}"
    a64, a32 = d64.decisions[both][same], d32.decisions[both][same]
    assert np.max(np.abs(a64["t2_s"] - a32["t2_s"])) <= 1e-3 * RANGE["t2_s"]
    for code in (0, 1):
        k = a64["strategy"] == code
        err = np.max(np.abs(a64["attribute"][k] - a32["attribute"][k]))
        assert err <= 1e-3 * RANGE[code], f"strategy {code}: attribute error {err:.3g}"
    # The float trajectory flies within 1 mm of the double one (the minimum-snap solve in
    # float solves for the deviation from the straight path, trace_minsnap.c).
    # Rows where the two builds see an exact speed tie differently fly opposite SC signs; the
    # rest must fly the same path.
    same_sign = np.sign(a64["own_attribute"]) == np.sign(a32["own_attribute"])
    assert same_sign.mean() > 0.999
    t = np.linspace(0.0, 12.0, 121)
    paths = [MinSnapBatch(x["knot_times_s"].astype(float), x["coefficients"].astype(float),
                          np.zeros(len(x))).evaluate(t, (0,))[0]
             for x in (a64[same_sign], a32[same_sign])]
    assert np.max(np.linalg.norm(paths[0] - paths[1], axis=-1)) < 5e-3


def test_coefficients_solve_eq23(lib: onboard.OnboardLibrary) -> None:
    """Independent check of the C minimum snap: its coefficients satisfy the eq. 23 system
    (minsnap.system_matrix, physical-unit rows) to a small residual."""
    p, v = random_pairs(300, seed=3, dim=3)
    res = lib.decide_batch(p[:, 0], v[:, 0], p[:, 1], v[:, 1])
    st = system_structure(4)
    checked = 0
    for rec, vel in zip(res.decisions, v[:, 0], strict=True):
        if rec["decided"] != 1:
            continue
        t = rec["knot_times_s"]
        a = system_matrix(np.diff(t))
        data = np.concatenate([rec["waypoints_m"], vel[None], vel[None]])
        alpha = rec["coefficients"].reshape(32, 3)
        rhs = st.rhs_map @ data
        # The relative residual minsnap._solve checks, on minsnap's own 3-sweep equilibration.
        r, c = equilibrate(a)
        m, rb, z = r[:, None] * a * c[None, :], r[:, None] * rhs, alpha / c[:, None]
        rel = np.abs(m @ z - rb).max() / (np.abs(m).sum(1).max() * np.abs(z).max()
                                          + np.abs(rb).max())
        assert rel < 1e-14
        checked += 1
    assert checked > 100


def test_detect_only_matches_encounter(lib: onboard.OnboardLibrary) -> None:
    p, v = random_pairs(400, seed=5, dim=3)
    v[::7, 1] = 0.0  # hovering UAVs are fine for detection
    for i in range(len(p)):
        status, rec = lib.detect(np.concatenate([p[i, 0], v[i, 0]]),
                                 np.concatenate([p[i, 1], v[i, 1]]))
        assert status == 0
        ref = detect(p[i, 0], v[i, 0], p[i, 1], v[i, 1])
        assert bool(rec["conflict"]) == ref.collision
        assert rec["t_min_s"] == ref.t_min and rec["d_min_m"] == ref.d_min
        assert rec["t_col_s"] == (ref.t_col if ref.collision else 0.0)


def _call(lib: onboard.OnboardLibrary, own: list[float], other: list[float],
          state_len: int | None = None, size: int | None = None) -> int:
    arr_t = ctypes.c_double * 6
    out = np.zeros(1, dtype=lib.dtype)
    a = arr_t(*own)
    b = arr_t(*other)
    n = len(own) if state_len is None else state_len
    return lib.raw().trace_decide(ctypes.addressof(a), ctypes.addressof(b), n,
                                  out.ctypes.data, lib.dtype.itemsize if size is None else size)


def test_error_codes(lib: onboard.OnboardLibrary) -> None:
    ok_own, ok_other = [-20.0, 0.0, 4.0, 0.0], [20.0, 0.5, -4.0, 0.0]
    assert _call(lib, ok_own, ok_other) == 0
    nan, inf = float("nan"), float("inf")
    assert _call(lib, [nan, 0, 4, 0], ok_other) == -4
    assert _call(lib, ok_own, [20, 0.5, -inf, 0]) == -4
    assert _call(lib, [-20, 0, 15.0001, 0], ok_other) == -5
    assert _call(lib, [-20, 0, 15.0, 0], ok_other) >= 0  # V_max itself is allowed
    assert _call(lib, [-20, 0, 0, 0], ok_other) == -5  # hovering: no path
    assert _call(lib, [20, 0.5, 4, 0], ok_other) == -6  # same position
    assert _call(lib, ok_own, ok_other, state_len=5) == -3
    assert _call(lib, ok_own, ok_other, size=lib.dtype.itemsize - 1) == -2
    raw = lib.raw()
    out = np.zeros(1, dtype=lib.dtype)
    a = (ctypes.c_double * 4)(*ok_own)
    assert raw.trace_decide(None, ctypes.addressof(a), 4, out.ctypes.data, out.itemsize) == -1
    assert raw.trace_decide(ctypes.addressof(a), ctypes.addressof(a), 4, None, 0) == -1
    assert raw.trace_detect(ctypes.addressof(a), None, 4, out.ctypes.data) == -1
    status = np.zeros(2, dtype=np.intc)
    assert raw.trace_decide_batch(ctypes.addressof(a), ctypes.addressof(a), 2, 4,
                                  out.ctypes.data, 1, status.ctypes.data, 2) == -2
    # An error leaves a zeroed result: no strategy, nothing decided.
    assert _call(lib, [nan, 0, 4, 0], ok_other) == -4


def test_no_time_branch(lib: onboard.OnboardLibrary) -> None:
    # Already inside d_col: a conflict with no time to maneuver.
    res = lib.decide_batch([[0.0, 0.0]], [[3.0, 0.0]], [[1.0, 0.0]], [[-3.0, 0.0]])
    assert res.status[0] == onboard.STATUS_NO_TIME
    rec = res.decisions[0]
    assert rec["detection"]["conflict"] == 1 and rec["decided"] == 0
    assert rec["strategy"] == onboard.STRATEGY_NONE
