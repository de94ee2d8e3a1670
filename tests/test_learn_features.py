"""Features of a designated pair: formulas against an independent reference, invariance, and
reciprocity (both UAVs compute bit-identical features and decisions from the unordered pair)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from trace_ocp.dataset import load_dataset
from trace_ocp.encounter import designate_batch, detect_batch
from trace_ocp.learn import FEATURE_NAMES, FEATURE_SETS, DecisionModels, pair_features
from trace_ocp.learn.features import PairFeatures, dataset_pairs
from trace_ocp.learn.persist import SCDC_MODEL_DIR

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data" / "trace-doe-4271-seed0.npz"


@pytest.fixture(scope="module")
def test_pairs() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cols, _ = load_dataset(DATA)
    te = cols["split"] == "test"
    p, v = dataset_pairs(cols)
    return p[te], v[te], np.full(int(te.sum()), 5.0)


def _relative_reference(p: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The relative set through complex arithmetic (independent of the module's formulas)."""
    pa, pb = p[:, 0, 0] + 1j * p[:, 0, 1], p[:, 1, 0] + 1j * p[:, 1, 1]
    va, vb = v[:, 0, 0] + 1j * v[:, 0, 1], v[:, 1, 0] + 1j * v[:, 1, 1]
    frame = np.conj(va / np.abs(va))  # rotates A's heading onto +x
    r, w = (pb - pa) * frame, (va - vb)
    vb_a = vb * frame
    angle = np.abs(np.angle(vb / va))
    miss = np.abs(((pb - pa) * np.conj(w)).imag) / np.abs(w)
    s_min, s_max = np.minimum(np.abs(va), np.abs(vb)), np.maximum(np.abs(va), np.abs(vb))
    return np.stack([r.real, r.imag, vb_a.real, vb_a.imag, np.abs(va), np.abs(vb), angle,
                     np.abs(w), miss, s_min, s_max, s_min / s_max,
                     np.minimum(s_min, 15.0 - s_max)], axis=1)


def _designated(p1, v1, p2, v2) -> tuple[np.ndarray, np.ndarray]:
    """Stack two listed UAVs into designation order (what each UAV does onboard)."""
    des = designate_batch(p1, v1, p2, v2)
    swap = des.swapped[:, None]
    pa, pb = np.where(swap, p2, p1), np.where(swap, p1, p2)
    va, vb = np.where(swap, v2, v1), np.where(swap, v1, v2)
    return np.stack([pa, pb], axis=1), np.stack([va, vb], axis=1)


def _rotate(x: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c * x[..., 0] - s * x[..., 1], s * x[..., 0] + c * x[..., 1]], axis=-1)


def test_shapes_names_and_paper_order(test_pairs) -> None:
    p, v, t_col = test_pairs
    for kind in FEATURE_SETS:
        x = pair_features(p, v, kind, t_col_s=t_col)
        assert x.shape == (p.shape[0], len(FEATURE_NAMES[kind])) and x.dtype == np.float64
    x = pair_features(p, v, "paper")
    assert np.array_equal(x, np.concatenate([p[:, 0], v[:, 0], p[:, 1], v[:, 1]], axis=1))
    # 3-D states: only the horizontal components count.
    p3, v3 = np.pad(p, ((0, 0), (0, 0), (0, 1)), constant_values=7.0), np.pad(
        v, ((0, 0), (0, 0), (0, 1)), constant_values=0.5)
    assert np.array_equal(pair_features(p3, v3, "relative"), pair_features(p, v, "relative"))


def test_relative_matches_independent_reference(test_pairs) -> None:
    p, v, _ = test_pairs
    np.testing.assert_allclose(pair_features(p, v, "relative"), _relative_reference(p, v),
                               rtol=1e-12, atol=1e-12)


def test_relative_is_rotation_and_translation_invariant(test_pairs) -> None:
    p, v, _ = test_pairs
    rng = np.random.default_rng(4)
    base = pair_features(p, v, "relative")
    for _ in range(3):
        angle, shift = rng.uniform(-np.pi, np.pi), rng.uniform(-500, 500, 2)
        p2, v2 = _rotate(p, angle) + shift, _rotate(v, angle)
        np.testing.assert_allclose(pair_features(p2, v2, "relative"), base, atol=1e-9)
        assert not np.allclose(pair_features(p2, v2, "paper"), pair_features(p, v, "paper"))


def test_bad_inputs_are_refused() -> None:
    p = np.zeros((3, 2, 2))
    v = np.ones((3, 2, 2))
    with pytest.raises(ValueError, match="kind"):
        pair_features(p, v, "polar")
    with pytest.raises(ValueError, match="positions_m"):
        pair_features(np.zeros((3, 3, 2)), v, "paper")
    with pytest.raises(ValueError, match="velocities_mps"):
        pair_features(p, np.ones((2, 2, 2)), "paper")
    with pytest.raises(ValueError, match="finite"):
        pair_features(p, np.full((3, 2, 2), np.nan), "paper")
    with pytest.raises(ValueError, match="UAV-A"):
        pair_features(p, np.zeros((3, 2, 2)), "relative")


def _adversarial() -> tuple[np.ndarray, ...]:
    """Exact ties: head-on on one line, equal headings side by side, equal speeds crossing,
    and the mirror image of a crossing; listed as (UAV 1, UAV 2)."""
    p1 = np.array([[-10.0, 0.0], [0.0, -1.0], [-8.0, 0.0], [-8.0, 0.0], [3.0, 4.0]])
    v1 = np.array([[2.0, 0.0], [3.0, 0.0], [2.0, 0.0], [2.0, 0.0], [-1.0, 1.0]])
    p2 = np.array([[10.0, 0.0], [0.0, 1.0], [0.0, -8.0], [0.0, 8.0], [-3.0, 4.0]])
    v2 = np.array([[-2.0, 0.0], [3.0, 0.0], [0.0, 2.0], [0.0, -2.0], [1.0, 1.0]])
    return p1, v1, p2, v2


def _views(p1, v1, p2, v2):
    """The designated pair as UAV 1 sees it (itself first) and as UAV 2 sees it."""
    return _designated(p1, v1, p2, v2), _designated(p2, v2, p1, v1)


@pytest.mark.parametrize("kind", FEATURE_SETS)
def test_reciprocity_of_features_bit_for_bit(test_pairs, kind: str) -> None:
    p, v, _ = test_pairs
    cases = [(p[:, 0], v[:, 0], p[:, 1], v[:, 1]), _adversarial()]
    # Mirrored (y → −y) and rotated copies of the test encounters.
    mirror = np.array([1.0, -1.0])
    cases.append((p[:, 0] * mirror, v[:, 0] * mirror, p[:, 1] * mirror, v[:, 1] * mirror))
    cases.append(tuple(_rotate(x, 0.7) for x in (p[:, 0], v[:, 0], p[:, 1], v[:, 1])))
    for case in cases:
        (pa, va), (pb, vb) = _views(*case)
        assert np.array_equal(pa, pb) and np.array_equal(va, vb)
        # Both UAVs predict the same t_col from the designated pair (eqs. 2–4); a pair with
        # no collision ahead (NaN) is given one.
        t_col = np.nan_to_num(detect_batch(pa[:, 0], va[:, 0], pa[:, 1], va[:, 1]).t_col,
                              nan=5.0)
        assert np.array_equal(pair_features(pa, va, kind, t_col_s=t_col),
                              pair_features(pb, vb, kind, t_col_s=t_col))


def test_reciprocity_of_decisions_bit_for_bit(test_pairs) -> None:
    p, v, t_col = test_pairs
    models = DecisionModels.load(SCDC_MODEL_DIR)
    p1, v1, p2, v2 = _adversarial()
    cases = [(p[:, 0], v[:, 0], p[:, 1], v[:, 1], t_col),
             (p1, v1, p2, v2, np.full(p1.shape[0], 4.0))]
    mirror = np.array([1.0, -1.0])
    cases.append((p[:, 0] * mirror, v[:, 0] * mirror, p[:, 1] * mirror, v[:, 1] * mirror,
                  t_col))
    for *case, tc in cases:
        (pa, va), (pb, vb) = _views(*case)
        # Each UAV decides alone, one encounter at a time, as it would onboard (the first 60
        # of each case: the batched call below covers all rows).
        for i in range(min(pa.shape[0], 60)):
            da = models.predict(pa[i], va[i], tc[i])
            db = models.predict(pb[i], vb[i], tc[i])
            for field in ("strategy", "t2_s", "attribute"):
                assert np.array_equal(getattr(da, field), getattr(db, field)), (i, field)
        da, db = models.predict(pa, va, tc), models.predict(pb, vb, tc)
        for field in ("strategy", "t2_s", "attribute"):
            assert np.array_equal(getattr(da, field), getattr(db, field)), field


def test_identical_states_cannot_be_designated() -> None:
    x = np.array([[1.0, 2.0]])
    with pytest.raises(ValueError, match="identical"):
        designate_batch(x, x, x.copy(), x.copy())


def test_transformer_matches_pair_features_and_fits_a_pipeline(test_pairs) -> None:
    from sklearn.base import clone
    from sklearn.linear_model import Ridge
    from sklearn.pipeline import make_pipeline

    p, v, t_col = test_pairs
    x8 = np.concatenate([p[:, 0], v[:, 0], p[:, 1], v[:, 1]], axis=1)
    for kind in FEATURE_SETS:
        x = np.column_stack([x8, t_col]) if kind == "relative_tcol" else x8
        t = PairFeatures(kind).fit(x)
        assert np.array_equal(t.transform(x), pair_features(p, v, kind, t_col_s=t_col))
        assert tuple(t.get_feature_names_out()) == FEATURE_NAMES[kind]
    # The closing speed is nonlinear in the 8 inputs but a column of the relative set.
    target = pair_features(p, v, "relative")[:, 7]
    pipe = clone(make_pipeline(PairFeatures("relative"), Ridge(alpha=1e-9))).fit(x8, target)
    np.testing.assert_allclose(pipe.predict(x8), target, atol=1e-6)
    with pytest.raises(ValueError, match="kind"):
        PairFeatures("polar").fit(x8)
    with pytest.raises(ValueError, match="8 columns"):
        PairFeatures().fit(x8[:, :5])
    with pytest.raises(ValueError, match="9 columns"):
        PairFeatures("relative_tcol").fit(x8)


def test_relative_tcol_is_relative_and_the_first_sight_t_col(test_pairs) -> None:
    from trace_ocp.learn.features import DEFAULT_FEATURE_SETS, FEATURES_VERSION

    p, v, _ = test_pairs
    t_col = np.linspace(2.5, 10.0, p.shape[0])
    x = pair_features(p, v, "relative_tcol", t_col_s=t_col)
    assert FEATURE_NAMES["relative_tcol"] == (*FEATURE_NAMES["relative"], "t_col_s")
    assert x.shape == (p.shape[0], 14)
    assert np.array_equal(x[:, :13], pair_features(p, v, "relative"))
    assert np.array_equal(x[:, 13], t_col)
    assert np.array_equal(pair_features(p[:3], v[:3], "relative_tcol", t_col_s=4.0)[:, 13],
                          np.full(3, 4.0))
    # The committed models' sets and their version are as before.
    assert DEFAULT_FEATURE_SETS == ("paper", "relative") and FEATURES_VERSION == 1
    for bad, match in ((None, "need each pair's predicted time"), (t_col[:-1], "shape"),
                       (-t_col, ">= 0"), (np.full(p.shape[0], np.nan), "finite")):
        with pytest.raises(ValueError, match=f"t_col_s: .*{match}"):
            pair_features(p, v, "relative_tcol", t_col_s=bad)
