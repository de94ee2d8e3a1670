"""generated/ is the default decision: the default model set (SC, DC and the bump trained on
the first-sight data set, trace_ocp.learn.persist.DEFAULT_MODEL_DIR) with the default policy
(trace_ocp.decide.policy.DEFAULT_POLICY: maneuver within d_safe, DC where the models choose
SC), what `decide` runs in Python (README "The default decision").

Against ``decide.decide_batch`` with those models and that policy, on both views of every
first-sight data-set encounter and of seeded random ones: the same conflict flags, roles and
strategies; t2 and the attributes within 1e-9 relative, the bump's parameters, share and
offsets too (the tolerance of tests/test_onboard.py and test_onboard_bump.py); the float build
every discrete choice of the double build. Skipped without a C compiler ($CC, default cc).
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
from pathlib import Path

import numpy as np
import pytest
from onboard_cases import (
    assert_float_matches_double,
    both_views,
    dataset_pairs,
    inflight_pairs,
    random_pairs,
    tie_pairs,
)

from codegen.generate import SC_REGRESSOR_SLOTS, DecisionSpec, data_c
from trace_ocp.decide import onboard
from trace_ocp.decide.decide import decide_batch
from trace_ocp.decide.policy import DEFAULT_POLICY, PAPER_POLICY
from trace_ocp.learn.models import DecisionModels

_CC = shlex.split(os.environ.get("CC", "cc"))
pytestmark = pytest.mark.skipif(not _CC or shutil.which(_CC[0]) is None,
                                reason="no C compiler ($CC, default cc)")

DATA = Path(__file__).resolve().parents[1] / "data" / "trace-doe-4271-seed0-bp-tcol.npz"
RTOL = 1e-9  # the attribute parity of tests/test_onboard.py


@pytest.fixture(scope="module")
def models() -> DecisionModels:
    return DecisionModels.load()


@pytest.fixture(scope="module")
def views() -> tuple[np.ndarray, ...]:
    p, v = dataset_pairs(DATA)
    rp, rv = random_pairs(1500, seed=21)
    return both_views(np.concatenate([p, rp]), np.concatenate([v, rv]))


def test_generated_holds_the_default(models: DecisionModels) -> None:
    lib = onboard.load(precision="double")
    assert lib.has_bump and set(models.strategies) == {"SC", "DC", "BP"}
    assert lib.dataset_sha256 == models.manifest["data_sha256"]
    assert lib.feature_kind == ",".join(sorted(set(models.feature_sets.values())))


def test_data_leaves_out_what_the_policy_never_reads(models: DecisionModels) -> None:
    """The default policy never flies SC: SC's regressors are not in the data (NULL), the
    paper's policy keeps them; no two real arrays of the data hold the same values."""
    robust = data_c(DecisionSpec.from_models(models, "default", DEFAULT_POLICY))
    paper = data_c(DecisionSpec.from_models(models, "paper", PAPER_POLICY))
    assert not DEFAULT_POLICY.allow_sc and PAPER_POLICY.allow_sc
    for slot in SC_REGRESSOR_SLOTS:
        assert f"m_{slot}" not in robust and f"NULL, /* {slot} (NULL:" in robust
        assert f"&m_{slot}, /* {slot} */" in paper
    for text in (robust, paper):
        arrays = re.findall(r"static const trace_real \w+\[\d+\] = \{(.*?)\};", text, re.S)
        assert len(arrays) == len(set(arrays))


def test_parity_with_python(models: DecisionModels, views: tuple[np.ndarray, ...]) -> None:
    c = onboard.decide_batch_c(*views)
    py = decide_batch(*views, models, policy=DEFAULT_POLICY)
    np.testing.assert_array_equal(c.detection.collision, py.detection.collision)
    np.testing.assert_array_equal(c.own_is_a, py.own_is_a)
    np.testing.assert_array_equal(c.strategy, py.strategy)
    bp, way = py.bumping, py.waypoint_rows
    # The data set's first sights (t_col 2.5-10 s, d_safe radius) give every kind of row.
    assert bp.sum() > 4000 and way.sum() > 200 and (~py.maneuvering).sum() > 500
    rows = py.maneuvering
    for name in ("t2_s", "attribute", "t3_s"):
        np.testing.assert_allclose(getattr(c, name)[rows], getattr(py, name)[rows], rtol=RTOL,
                                   atol=1e-12, err_msg=name)
    for name in ("bump_params", "bump_share", "bump_offset_m", "other_bump_offset_m"):
        np.testing.assert_allclose(getattr(c, name)[bp], getattr(py, name)[bp], rtol=RTOL,
                                   atol=1e-12, err_msg=name)
    np.testing.assert_allclose(c.waypoints_m[way], py.waypoints_m[way], rtol=RTOL, atol=1e-9)
    np.testing.assert_allclose(c.other_waypoints_m[way], py.other_waypoints_m[way],
                               rtol=RTOL, atol=1e-9)


def test_float_same_choices(views: tuple[np.ndarray, ...]) -> None:
    """The float build makes every discrete choice of the double one (status, role, strategy,
    the bump's side, ...; onboard_cases.assert_float_matches_double), also on first sights at
    any t_col of the in-flight range and on constructed ties."""
    d64 = onboard.load(precision="double").decide_batch(*views)
    d32 = onboard.load(precision="float").decide_batch(*views)
    assert assert_float_matches_double(d64, d32, views) > 4000
    for dim in (2, 3):
        p, v = inflight_pairs(2000, seed=60 + dim, dim=dim)
        tp, tv = tie_pairs(1000, seed=70 + dim, dim=dim)
        more = both_views(np.concatenate([p, tp]), np.concatenate([v, tv]))
        assert_float_matches_double(onboard.load(precision="double").decide_batch(*more),
                                    onboard.load(precision="float").decide_batch(*more), more)


@pytest.mark.parametrize("precision", ["double", "float"])
def test_half_weights_build_decides_bit_for_bit(precision: str,
                                                views: tuple[np.ndarray, ...]) -> None:
    """The default set's MLP weights are IEEE half values: the build that stores their 16-bit
    patterns and converts them on use (-DTRACE_HALF_WEIGHTS, the Cortex-M4 build) and the one
    whose initialisers hold their values give the same bytes for every decision."""
    real = onboard.load(precision=precision).decide_batch(*views)
    half = onboard.load(precision=precision, half_weights=True).decide_batch(*views)
    np.testing.assert_array_equal(half.status, real.status)
    assert half.decisions.tobytes() == real.decisions.tobytes()
    assert (real.decisions["strategy"] == onboard.STRATEGY_BP).sum() > 4000


def test_half_weights_need_a_half_set() -> None:
    """A set whose MLP weights are not all half values keeps trace_real arrays, and its data
    file stops a build with -DTRACE_HALF_WEIGHTS (#error) instead of compiling it."""
    scdc = DecisionModels.load(Path(__file__).resolve().parents[1] / "trace_ocp" / "learn"
                               / "models")
    text = data_c(DecisionSpec.from_models(scdc, "models", PAPER_POLICY))
    assert "#ifdef TRACE_HALF_WEIGHTS\n#error" in text and "TRACE_HALF(0x" not in text
    default = data_c(DecisionSpec.from_models(DecisionModels.load(), "default", DEFAULT_POLICY))
    assert "#error" not in default and "static const trace_weight m_strategy_w0" in default
