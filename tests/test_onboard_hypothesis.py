"""Property tests that drive the C library through Python with hypothesis: any input gives a
valid status and never a crash; valid inputs give the Python pipeline's decision. The library
is the SC/DC set's with the paper policy (tests/onboard_cases.scdc_sources)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from onboard_cases import scdc_library

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.decide import onboard
from trace_ocp.decide.decide import NO_MANEUVER, decide_batch
from trace_ocp.learn.models import DecisionModels
from trace_ocp.learn.persist import SCDC_MODEL_DIR

VALID_STATUS = set(onboard.STATUS)


@pytest.fixture(scope="module")
def lib() -> onboard.OnboardLibrary:
    return scdc_library("double")


@pytest.fixture(scope="module")
def models() -> DecisionModels:
    return DecisionModels.load(SCDC_MODEL_DIR)


any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
coordinate = st.floats(-200.0, 200.0, allow_nan=False)
velocity = st.floats(-10.0, 10.0, allow_nan=False)


@settings(max_examples=300, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.integers(2, 3).flatmap(lambda d: st.lists(any_float, min_size=4 * d,
                                                      max_size=4 * d)))
def test_any_input_gives_a_status(lib: onboard.OnboardLibrary, values: list[float]) -> None:
    x = np.array(values).reshape(4, -1)
    res = lib.decide_batch(x[0:1], x[1:2], x[2:3], x[3:4])
    status = int(res.status[0])
    assert status in VALID_STATUS
    rec = res.decisions[0]
    if status < 0 or rec["decided"] == 0:
        assert rec["strategy"] == onboard.STRATEGY_NONE
    else:
        assert rec["strategy"] in (onboard.STRATEGY_SC, onboard.STRATEGY_DC)
        assert np.all(np.isfinite(rec["coefficients"])) and rec["t2_s"] > 0


@settings(max_examples=200, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.integers(2, 3).flatmap(lambda d: st.tuples(
    st.lists(coordinate, min_size=d, max_size=d), st.lists(velocity, min_size=d, max_size=d),
    st.lists(coordinate, min_size=d, max_size=d), st.lists(velocity, min_size=d, max_size=d))))
def test_valid_input_matches_python(lib: onboard.OnboardLibrary, models: DecisionModels,
                                    state: tuple[list[float], ...]) -> None:
    p1, v1, p2, v2 = (np.array(s)[None] for s in state)
    res = lib.decide_batch(p1, v1, p2, v2)
    status = int(res.status[0])
    # The C checks in this order: speed above V_max (which Python does not check), same
    # position, zero speed (Python: ValueError).
    speeds = np.sqrt([np.sum(v1 * v1), np.sum(v2 * v2)])
    if np.any(speeds > DEFAULT_CONFIG.v_max_mps):
        assert status == -5
        return
    if np.array_equal(p1, p2):
        assert status == -6
        return
    try:
        py = decide_batch(p1, v1, p2, v2, models)
    except ValueError:
        # Python refuses (hovering UAV, no horizontal heading): the C returns an error too.
        assert status == -5
        return
    assert status >= 0
    rec = res.decisions[0]
    assert bool(rec["role"] == 0) == bool(py.own_is_a[0])
    assert bool(rec["detection"]["conflict"]) == bool(py.detection.collision[0])
    strategy = rec["strategy"] if rec["decided"] else NO_MANEUVER
    assert strategy == py.strategy[0]
    if rec["decided"]:
        np.testing.assert_allclose(rec["attribute"], py.attribute[0], rtol=1e-9, atol=1e-12)


@settings(max_examples=200, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(velocity, min_size=4, max_size=4), st.lists(coordinate, min_size=2, max_size=2),
       st.floats(0.2, 9.0), st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=2))
def test_conflicts_match_python(lib: onboard.OnboardLibrary, models: DecisionModels,
                                v: list[float], meet: list[float], t_col: float,
                                miss: list[float]) -> None:
    """Pairs built to come within d_col at t_col: C and Python decide the same."""
    v1, v2 = np.array(v[:2])[None], np.array(v[2:])[None]
    if np.any(np.sum(v1 * v1) == 0) or np.any(np.sum(v2 * v2) == 0):
        return
    p1 = np.array(meet)[None] - v1 * t_col
    p2 = np.array(meet)[None] + np.array(miss)[None] - v2 * t_col
    res = lib.decide_batch(p1, v1, p2, v2)
    if np.array_equal(p1, p2):  # one point: the C refuses it, Python cannot designate
        assert int(res.status[0]) == -6
        return
    py = decide_batch(p1, v1, p2, v2, models)
    rec = res.decisions[0]
    assert int(res.status[0]) >= 0
    assert bool(rec["detection"]["conflict"]) == bool(py.detection.collision[0])
    assert (rec["strategy"] if rec["decided"] else NO_MANEUVER) == py.strategy[0]
    if rec["decided"]:
        np.testing.assert_allclose([rec["t2_s"], rec["attribute"]],
                                   [py.t2_s[0], py.attribute[0]], rtol=1e-9, atol=1e-12)
