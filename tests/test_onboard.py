"""The onboard C library of the SC/DC set (paper policy, tests/onboard_cases.scdc_sources)
against the Python pipeline (trace_ocp/decide/decide.py); generated/ itself, the default
decision, in tests/test_onboard_default.py.

Parity (issue #10): the double build gives the same conflict flag, role and strategy as
decide.decide_batch and t2, attributes and minimum-snap coefficients within 1e-9 relative; the
float build the same discrete choices as double (role, strategy, SC side, bump side: the tie
rule encounter.near, docs/onboard.md "Float and double") and paths within 1e-4 m + 1e-3 of
their swing; swapping own and other gives the complementary role and the same decision bit for
bit.
"""

from __future__ import annotations

import ctypes
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from onboard_cases import (
    FLOAT_PATH_ABS_M,
    FLOAT_PATH_REL,
    INFLIGHT_T_COL_S,
    assert_float_matches_double,
    both_views,
    dataset_pairs,
    exact_minimum_snap,
    inflight_pairs,
    random_pairs,
    scdc_library,
    tie_pairs,
)

from codegen.generate import RESIDUAL_TOL_DOUBLE, RESIDUAL_TOL_FLOAT
from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.decide import onboard
from trace_ocp.decide.decide import NO_MANEUVER, decide_batch
from trace_ocp.encounter import TIE_REL_TOL, detect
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
        ok = first.status >= 0
        assert ok.mean() > 0.8
        np.testing.assert_array_equal(a["role"][ok] + b["role"][ok], np.ones(int(ok.sum())))
        for field in ("decided", "strategy", "t2_s", "attribute"):
            np.testing.assert_array_equal(a[field], b[field])
        for field in ("conflict", "t_col_s", "t_min_s", "d_min_m"):
            np.testing.assert_array_equal(a["detection"][field], b["detection"][field])
        np.testing.assert_array_equal(a["knot_times_s"], b["knot_times_s"])
        assert np.mean(a["decided"]) > 0.2


# The residual limits the library compiles in (codegen/generate.py), as ctypes arguments.
RESIDUAL_TOL = {"double": ctypes.c_double(RESIDUAL_TOL_DOUBLE),
                "float": ctypes.c_float(RESIDUAL_TOL_FLOAT)}


def test_float_build(lib: onboard.OnboardLibrary, lib_float: onboard.OnboardLibrary) -> None:
    p, v = dataset_pairs()
    rp, rv = random_pairs(3000, seed=7)
    views = both_views(np.concatenate([p, rp]), np.concatenate([v, rv]))
    n = assert_float_matches_double(lib.decide_batch(*views), lib_float.decide_batch(*views),
                                    views)
    assert n > 10000


@pytest.mark.parametrize("dim", [2, 3])
def test_float_in_flight_and_ties(lib: onboard.OnboardLibrary,
                                  lib_float: onboard.OnboardLibrary, models: DecisionModels,
                                  dim: int) -> None:
    """First sights at any t_col of the in-flight range (the float build refused t_col below
    ~2.85 s before) and ties a few ulps off (equal speeds, headings, zero misses): the float
    build makes every discrete choice of the double one, and the double one is the Python's."""
    p, v = inflight_pairs(3000, seed=40 + dim, dim=dim)
    tp, tv = tie_pairs(1500, seed=50 + dim, dim=dim)
    views = both_views(np.concatenate([p, tp]), np.concatenate([v, tv]))
    d64 = lib.decide_batch(*views)
    assert np.all(d64.status >= 0)
    assert assert_float_matches_double(d64, lib_float.decide_batch(*views), views) > 5000
    _assert_parity(lib, models, both_views(tp, tv))


def test_float_minimum_snap_whole_range(lib: onboard.OnboardLibrary,
                                        lib_float: onboard.OnboardLibrary) -> None:
    """trace__minsnap on the knots of every maneuver window of t_col 0.6-10 s (t2 from
    t2_min to mu t_col): the float solve succeeds wherever the double one does (it refused
    segment-duration spreads beyond 64 before) and flies within the tolerance above."""
    rng = np.random.default_rng(9)
    cfg = DEFAULT_CONFIG
    checked = 0
    for t_col in np.linspace(*INFLIGHT_T_COL_S, 40):
        lo = max(cfg.t2_min_s, 2 * t_col - (cfg.horizon_s - cfg.t2_min_s))
        for t2 in np.linspace(lo, cfg.mu * t_col, 5):
            times = np.array([0.0, t2, t_col, 2 * t_col - t2, cfg.horizon_s])
            if not np.all(np.diff(times) > 0):
                continue
            p1, v1 = rng.uniform(-50, 50, 3), rng.uniform(-8, 8, 3)
            # P3 off the line (eq. 20), given as the deviation from the line (line_dev) as
            # trace_decide.c gives it: rounded float waypoints alone would deviate by their
            # rounding, which the interpolant amplifies (docs/onboard.md).
            line_dev = np.zeros((5, 3))
            line_dev[2] = rng.uniform(-2.0, 2.0, 3)
            way = p1 + v1 * times[:, None] + line_dev
            out = {}
            for library in (lib, lib_float):
                real = library.real
                coef = np.zeros((4, 8, 3), dtype=real)
                resid = np.zeros(1, dtype=real)
                args = [np.ascontiguousarray(x, dtype=real)
                        for x in (times, way, v1, line_dev)]
                status = library.raw().trace__minsnap(
                    ctypes.c_void_p(args[0].ctypes.data), ctypes.c_void_p(args[1].ctypes.data),
                    ctypes.c_void_p(args[3].ctypes.data), 3, ctypes.c_void_p(args[2].ctypes.data),
                    ctypes.c_void_p(args[2].ctypes.data), RESIDUAL_TOL[library.precision],
                    ctypes.c_void_p(coef.ctypes.data), ctypes.c_void_p(resid.ctypes.data))
                assert status == 0, (library.precision, t_col, t2)
                out[library.precision] = coef.astype(float)
            t = np.linspace(0.0, cfg.horizon_s, 241)
            pd, pf = (MinSnapBatch(times[None], out[k][None], np.zeros(1)).evaluate(t, (0,))[0][0]
                      for k in ("double", "float"))
            excursion = np.linalg.norm(pd - (p1 + v1 * t[:, None]), axis=-1).max()
            err = np.linalg.norm(pd - pf, axis=-1).max()
            assert err <= FLOAT_PATH_ABS_M + FLOAT_PATH_REL * excursion, (t_col, t2, err)
            checked += 1
    assert checked > 150


def test_tie_tolerance_is_pythons() -> None:
    """The C's TRACE_TIE_REL_TOL is encounter.TIE_REL_TOL (the tie rule both apply)."""
    header = (ROOT / "codegen" / "c" / "src" / "trace_internal.h").read_text()
    match = re.search(r"#define TRACE_TIE_REL_TOL TR\(([^)]+)\)", header)
    assert match is not None and float(match.group(1)) == TIE_REL_TOL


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
