"""The BP (minimum-snap lateral bump) decision of the generated C library against Python.

A small SC/DC/BP model set is fitted here on a synthetic data set (the committed data set's
encounters, a made-up BP class and made-up bump parameters, smooth in the geometry), generated
into a temporary library and compared, on both views of data-set and random 2-D / 3-D
encounters, with the Python reference:

(a) parity: the strategy of every row and the bump's parameters (clipped to the box, the
    lateral offset raised by its margin) as ``DecisionModels.predict``; the own offset
    direction and share as ``bump.offset_directions``; the C trajectory (knots and
    7th-degree coefficients in normalized time) at many times against ``bump.bump_reference``:
    positions within 1e-9 m and velocities within 1e-9 m/s in double, and in float within
    :data:`FLOAT_POS_TOL_M` / :data:`FLOAT_VEL_TOL_MPS` of the double reference;
(b) reciprocity: the other UAV's call with the arguments swapped gives the same parameters, t2
    and attribute bit for bit and the opposite direction, Δ_A − Δ_B = lateral·n̂;
(c) the SC/DC rows of the same library agree with ``decide.decide_batch`` as before.

Skipped without a C compiler ($CC, default cc).
"""

from __future__ import annotations

import os
import shlex
import shutil

import numpy as np
import pytest
from onboard_cases import both_views, dataset_pairs, random_pairs, scdc_library
from sklearn.ensemble import GradientBoostingClassifier, RandomForestClassifier
from sklearn.linear_model import Ridge
from sklearn.neural_network import MLPClassifier, MLPRegressor
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from codegen.generate import DecisionSpec, generate
from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.dataset import LABEL_CODES
from trace_ocp.decide import onboard
from trace_ocp.decide.decide import NO_MANEUVER, decide_batch
from trace_ocp.encounter import designate_batch, detect_batch
from trace_ocp.learn.features import FEATURE_NAMES, pair_features
from trace_ocp.learn.models import DecisionModels
from trace_ocp.learn.zoo import BP_OUTPUTS, ConstantRegressor
from trace_ocp.maneuvers.bump import (
    PARAM_NAMES,
    BumpProblem,
    bump_bounds,
    bump_reference,
    offset_directions,
)
from trace_ocp.maneuvers.waypoints import t2_bounds

_CC = shlex.split(os.environ.get("CC", "cc"))
pytestmark = pytest.mark.skipif(not _CC or shutil.which(_CC[0]) is None,
                                reason="no C compiler ($CC, default cc)")

SC, DC, BP = (LABEL_CODES[s] for s in ("SC", "DC", "BP"))
N_FIT = 600          # data-set rows the synthetic models are fitted on
N_DATA, N_2D, N_3D = 300, 300, 150  # encounters compared (each seen by both UAVs)
BP_FRACTION = 0.35   # the synthetic BP class: the encounters closing fastest
MARGIN_QUANTILE = 0.9
N_TIMES = 241        # sample times per trajectory (plus the knots)
POS_TOL_M, VEL_TOL_MPS = 1e-9, 1e-9   # double build against bump.bump_reference
# Float build against the double reference of the Python parameters (measured on these
# encounters and model sets: positions 2.9e-5 m, velocities 3.0e-5 m/s, parameters 1.2e-6 of
# their box width).
FLOAT_POS_TOL_M, FLOAT_VEL_TOL_MPS, FLOAT_PARAM_TOL = 1e-4, 1e-4, 1e-5
PARAM_RTOL = 1e-9    # the existing parity tolerance of the attributes (tests/test_onboard.py)


# ----------------------------------------------------------------------------------------------
# The synthetic SC/DC/BP model sets
# ----------------------------------------------------------------------------------------------

def _synthetic() -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Features and targets of the first N_FIT data-set encounters with a BP class and bump
    parameters made up from the geometry."""
    d = np.load(onboard.GENERATED_DIR.parent / "data" / "trace-doe-4271-seed0.npz")
    p, v = dataset_pairs()
    rows = slice(0, N_FIT)
    feats = {k: pair_features(p[rows], v[rows], k) for k in ("paper", "relative")}
    # relative_tcol with a spread t_col column (the DoE's is 5 s), so that the models weigh it.
    t_col = np.random.default_rng(3).uniform(2.5, 10.0, p[rows].shape[0])
    feats["relative_tcol"] = pair_features(p[rows], v[rows], "relative_tcol", t_col_s=t_col)
    rel = dict(zip(FEATURE_NAMES["relative"], feats["relative"].T, strict=True))
    closing, miss = rel["closing_speed_mps"], rel["miss_distance_m"]
    label = d["label_code"][rows].copy()
    label[closing > np.quantile(closing, 1.0 - BP_FRACTION)] = BP
    _, lower, upper = bump_bounds(DEFAULT_CONFIG)
    u = np.tanh(closing / np.median(closing) - 1.0)
    frac = {"t_peak_s": 0.5 + 0.4 * u, "t_end_s": 0.8 + 0.25 * np.tanh(miss),
            "lateral_m": 0.4 + 0.3 * u - 0.1 * np.tanh(miss),
            "split": 0.5 + 0.4 * np.tanh(rel["speed_b_mps"] - rel["speed_a_mps"])}
    targets = {"strategy": label, "sc_t2_s": d["sc_t2_s"][rows],
               "sc_delta_v_mps": d["sc_delta_v_mps"][rows], "dc_t2_s": d["dc_t2_s"][rows],
               "dc_phi_rad": np.deg2rad(d["dc_phi_deg"][rows])}
    # Targets beyond the box on both sides of t_end and split, so that the clip is exercised.
    for k, name in enumerate(PARAM_NAMES):
        targets[f"bp_{name}"] = lower[k] + (upper[k] - lower[k]) * frac[name]
    return feats, targets


def _mlp_set() -> dict:
    """A softmax MLP classifier, tanh MLP, ridge and constant regressors."""
    return {
        "strategy": make_pipeline(StandardScaler(), MLPClassifier(
            hidden_layer_sizes=(16,), solver="lbfgs", max_iter=400, random_state=0)),
        "sc_t2_s": ConstantRegressor(),
        "sc_delta_v_mps": make_pipeline(StandardScaler(), Ridge(alpha=0.1)),
        "dc_t2_s": ConstantRegressor(),
        "dc_phi_rad": make_pipeline(StandardScaler(), Ridge(alpha=0.1)),
        "bp_t_peak_s": make_pipeline(StandardScaler(), MLPRegressor(
            hidden_layer_sizes=(6,), activation="tanh", solver="lbfgs", max_iter=300,
            random_state=0)),
        "bp_t_end_s": make_pipeline(StandardScaler(), Ridge(alpha=0.1)),
        "bp_lateral_m": make_pipeline(StandardScaler(), MLPRegressor(
            hidden_layer_sizes=(8,), solver="lbfgs", max_iter=300, random_state=0)),
        "bp_split": make_pipeline(StandardScaler(), Ridge(alpha=0.1)),
    }


def _forest_set() -> dict:
    """A three-class random forest (per-class leaf probabilities) and constant t_end."""
    est = _mlp_set()
    est["strategy"] = RandomForestClassifier(8, max_depth=6, random_state=0)
    est["bp_t_end_s"] = ConstantRegressor()
    return est


def _boosting_set() -> dict:
    """A three-class gradient boosting classifier (one tree per class and stage)."""
    est = _mlp_set()
    est["strategy"] = GradientBoostingClassifier(n_estimators=10, max_depth=3, random_state=0)
    return est


SETS = {"mlp": _mlp_set, "forest": _forest_set, "boosting": _boosting_set, "tcol": _mlp_set}
# Outputs that read the relative_tcol map in the "tcol" set (the C computes its t_col from the
# decision's pivot t3, Python from predict's t_col argument).
TCOL_OUTPUTS = ("strategy", "dc_phi_rad", "bp_lateral_m", "bp_t_peak_s")


def _fit(name: str) -> DecisionModels:
    feats, targets = _synthetic()
    estimators = SETS[name]()
    feature_sets = {k: "relative" for k in estimators}
    feature_sets["bp_split"] = "paper"  # both feature maps in one decision
    if name == "tcol":
        feature_sets |= dict.fromkeys(TCOL_OUTPUTS, "relative_tcol")
    for out, est in estimators.items():
        est.fit(feats[feature_sets[out]], targets[out])
    rng = np.random.default_rng(7)
    residuals = {out: rng.normal(0.0, 0.05, 200) for out in
                 ("sc_delta_v_mps", "dc_phi_rad", "bp_lateral_m")}
    manifest = {"format_version": 1, "data_sha256": "0" * 64,
                "strategies": ["SC", "DC", "BP"]}
    return DecisionModels(estimators, feature_sets, residuals, manifest, MARGIN_QUANTILE)


@pytest.fixture(scope="module", params=sorted(SETS))
def bump_case(request, tmp_path_factory):
    """(models, double library, float library) of one synthetic model set."""
    models = _fit(request.param)
    assert models.margins["bp_lateral_m"] > 0.0
    spec = DecisionSpec.from_models(models, f"tests/test_onboard_bump.py {request.param}")
    out = tmp_path_factory.mktemp(f"bp-{request.param}") / "generated"
    generate(spec, out)
    return (models, onboard.load(out, precision="double"),
            onboard.load(out, precision="float"))


@pytest.fixture(scope="module")
def views() -> tuple[np.ndarray, ...]:
    p, v = dataset_pairs()
    rp, rv = random_pairs(N_2D, seed=31)
    two_d = both_views(np.concatenate([p[N_FIT:N_FIT + N_DATA], rp]),
                       np.concatenate([v[N_FIT:N_FIT + N_DATA], rv]))
    return two_d


@pytest.fixture(scope="module")
def views_3d() -> tuple[np.ndarray, ...]:
    return both_views(*random_pairs(N_3D, seed=32, dim=3))


# ----------------------------------------------------------------------------------------------
# The Python reference
# ----------------------------------------------------------------------------------------------

def _python(models: DecisionModels, views: tuple[np.ndarray, ...]):
    """(rows with a maneuver, own-is-A, the designated pairs of those rows, Prediction)."""
    own_p, own_v, oth_p, oth_v = views
    a_first = (designate_batch(own_p, own_v, oth_p, oth_v).a_index == 0)[:, None]
    pa, pb = np.where(a_first, own_p, oth_p), np.where(a_first, oth_p, own_p)
    va, vb = np.where(a_first, own_v, oth_v), np.where(a_first, oth_v, own_v)
    det = detect_batch(pa, va, pb, vb, config=DEFAULT_CONFIG,
                       speed_limit_mps=DEFAULT_CONFIG.sensed_speed_limit_mps)
    rows = []
    for i in np.flatnonzero(det.collision):
        try:
            t2_bounds(float(det.t_col[i]), DEFAULT_CONFIG)
        except ValueError:
            continue
        rows.append(i)
    rows = np.array(rows, dtype=int)
    pred = models.predict(np.stack([pa, pb], 1)[rows], np.stack([va, vb], 1)[rows],
                          det.t_col[rows])
    return rows, pred


def _lift(x: np.ndarray) -> np.ndarray:
    return np.pad(x, ((0, 0), (0, 3 - x.shape[1])))


def _problem(own_p, own_v, oth_p, oth_v) -> BumpProblem:
    """The bump problem of one view, in the caller's order (own UAV first), without the
    straight-flight baseline (bump_reference does not need it)."""
    p, v = _lift(np.stack([own_p, oth_p])), _lift(np.stack([own_v, oth_v]))
    a, dirs = offset_directions(p, v)
    t2, lower, upper = bump_bounds(DEFAULT_CONFIG)
    return BumpProblem(p, v, a, dirs, t2, lower, upper, None, DEFAULT_CONFIG)


def _evaluate(d: np.ndarray, times: np.ndarray, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """Position and velocity (T, dim) of one C decision's polynomials at ``times``; a time on
    a knot is evaluated at the end of the segment before it (the last segment is empty when
    t_end = t_H)."""
    knots = d["knot_times_s"].astype(np.float64)
    seg = np.clip(np.searchsorted(knots, times, side="left") - 1, 0, 3)
    h = knots[seg + 1] - knots[seg]
    tau = np.where(h > 0.0, (times - knots[seg]) / np.where(h > 0.0, h, 1.0), 0.0)
    c = d["coefficients"][seg][..., :dim].astype(np.float64)  # (T, 8, dim)
    powers = tau[:, None] ** np.arange(8)
    dpowers = np.arange(8) * np.concatenate([np.zeros((tau.size, 1)), powers[:, :-1]], 1)
    pos = np.einsum("tj,tjd->td", powers, c)
    vel = np.einsum("tj,tjd->td", dpowers, c) / np.where(h > 0.0, h, 1.0)[:, None]
    return pos, vel


def _times(d: np.ndarray) -> np.ndarray:
    t_h = DEFAULT_CONFIG.horizon_s
    return np.unique(np.concatenate([np.linspace(0.0, t_h, N_TIMES), d["knot_times_s"]]))


# ----------------------------------------------------------------------------------------------
# Tests
# ----------------------------------------------------------------------------------------------

def _check_views(models, lib, lib_float, views) -> dict[str, float]:
    res = lib.decide_batch(*views)
    d = res.decisions
    assert np.all(res.status >= 0), onboard.STATUS[int(res.status.min())]
    rows, pred = _python(models, views)
    np.testing.assert_array_equal(np.flatnonzero(d["decided"] == 1), rows)
    strategy = d["strategy"][rows]
    np.testing.assert_array_equal(strategy, pred.strategy)
    bp = strategy == BP
    assert bp.sum() >= 20 and (strategy == SC).sum() >= 5 and (strategy == DC).sum() >= 5
    # Parameters: DecisionModels.predict (box, margin on the lateral offset); t2 and attribute.
    _, lower, upper = bump_bounds(DEFAULT_CONFIG)
    params = d["bump_params"][rows][bp]
    np.testing.assert_allclose(params, pred.bp_params[bp], rtol=PARAM_RTOL, atol=1e-12)
    assert np.all((params >= lower) & (params <= upper))
    np.testing.assert_array_equal(d["t2_s"][rows][bp], pred.t2_s[bp])
    np.testing.assert_allclose(d["attribute"][rows][bp], pred.attribute[bp], rtol=PARAM_RTOL)
    assert np.all(d["bump_params"][rows][~bp] == 0.0)
    figures = {"params": float(np.max(np.abs(params - pred.bp_params[bp])
                                      / (upper - lower))),
               "params_exact": float(np.mean(params == pred.bp_params[bp]))}
    # Directions, shares, offsets and the trajectory: bump.offset_directions, bump_reference.
    dim = views[0].shape[1]
    own_p, own_v, oth_p, oth_v = views
    res_f = lib_float.decide_batch(*views)
    df = res_f.decisions
    pos_err = vel_err = f_pos = f_vel = f_par = 0.0
    for i in rows[bp]:
        # The direction, share and offset of the C parameters: bit for bit (the C's hypot is
        # Python's math.hypot, not libm's).
        problem = _problem(own_p[i], own_v[i], oth_p[i], oth_v[i])
        own_dir = problem.directions[0]
        share = problem.shares(d["bump_params"][i][3])[0, 0]
        np.testing.assert_array_equal(d["bump_own_direction"][i], own_dir)
        assert d["bump_own_share"][i] == share
        np.testing.assert_array_equal(d["bump_own_offset_m"][i],
                                      share * d["bump_params"][i][2] * own_dir)
        assert d["own_attribute"][i] == share * d["bump_params"][i][2]
        assert d["minsnap_residual"][i] == 0.0
        t = _times(d[i])
        ref = bump_reference(problem, d["bump_params"][i], t)
        pos, vel = _evaluate(d[i], t, dim)
        pos_err = max(pos_err, float(np.abs(pos - ref.pos_m[0, 0, :, :dim]).max()))
        vel_err = max(vel_err, float(np.abs(vel - ref.vel_mps[0, 0, :, :dim]).max()))
        np.testing.assert_allclose(d["waypoints_m"][i][:, :dim],
                                   bump_reference(problem, d["bump_params"][i],
                                                  d["knot_times_s"][i]).pos_m[0, 0, :, :dim],
                                   rtol=0, atol=POS_TOL_M)
        if res_f.status[i] == 0 and df["strategy"][i] == BP:
            f_par = max(f_par, float(np.max(np.abs(df["bump_params"][i] - pred.bp_params[
                np.flatnonzero(rows == i)[0]]) / (upper - lower))))
            ref_f = bump_reference(problem, pred.bp_params[np.flatnonzero(rows == i)[0]], t)
            pos_f, vel_f = _evaluate(df[i], t, dim)
            f_pos = max(f_pos, float(np.abs(pos_f - ref_f.pos_m[0, 0, :, :dim]).max()))
            f_vel = max(f_vel, float(np.abs(vel_f - ref_f.vel_mps[0, 0, :, :dim]).max()))
    assert pos_err <= POS_TOL_M and vel_err <= VEL_TOL_MPS, (pos_err, vel_err)
    float_bp = (df["strategy"][rows] == BP)
    assert np.mean(float_bp == bp) >= 0.99
    assert f_pos <= FLOAT_POS_TOL_M and f_vel <= FLOAT_VEL_TOL_MPS and f_par <= FLOAT_PARAM_TOL
    figures.update(pos=pos_err, vel=vel_err, float_pos=f_pos, float_vel=f_vel,
                   float_params=f_par, n_bp=int(bp.sum()))
    return figures


def test_bump_parity(bump_case, views, views_3d) -> None:
    models, lib, lib_float = bump_case
    assert lib.has_bump and lib.abi_version == onboard.ABI_VERSION
    for v in (views, views_3d):
        figures = _check_views(models, lib, lib_float, v)
        print("bump parity", figures)


def test_bump_reciprocity(bump_case, views, views_3d) -> None:
    _, lib, lib_float = bump_case
    for library in (lib, lib_float):
        for v in (views, views_3d):
            n = v[0].shape[0] // 2
            d = library.decide_batch(*v).decisions
            first, second = d[:n], d[n:]
            bp = (first["strategy"] == BP) & (first["decided"] == 1)
            assert bp.sum() >= 5
            np.testing.assert_array_equal(second["strategy"], first["strategy"])
            a, b = first[bp], second[bp]
            assert np.all(a["role"] != b["role"])
            for name in ("bump_params", "t2_s", "attribute", "knot_times_s"):
                np.testing.assert_array_equal(a[name], b[name])
            np.testing.assert_array_equal(a["bump_own_direction"], -b["bump_own_direction"])
            sigma = a["bump_params"][:, 3]
            rest = (1.0 - sigma).astype(library.real)
            assert np.all(((a["bump_own_share"] == sigma) & (b["bump_own_share"] == rest))
                          | ((a["bump_own_share"] == rest) & (b["bump_own_share"] == sigma)))
            # Δ_A − Δ_B = lateral · n̂ (n̂ the bump's UAV-A direction).
            own_a = np.isclose(a["bump_own_share"], a["bump_params"][:, 3], rtol=0, atol=0)
            n_hat = np.where(own_a[:, None], a["bump_own_direction"], b["bump_own_direction"])
            delta_a = np.where(own_a[:, None], a["bump_own_offset_m"], b["bump_own_offset_m"])
            delta_b = np.where(own_a[:, None], b["bump_own_offset_m"], a["bump_own_offset_m"])
            eps = np.finfo(library.real).eps
            np.testing.assert_allclose(delta_a - delta_b, a["bump_params"][:, 2:3] * n_hat,
                                       rtol=0, atol=8 * eps * DEFAULT_CONFIG.horizon_s)


def test_sc_dc_rows_as_before(bump_case, views, views_3d) -> None:
    models, lib, _ = bump_case
    for v in (views, views_3d):
        d = lib.decide_batch(*v).decisions
        rows = np.flatnonzero((d["decided"] == 1) & (d["strategy"] != BP))
        assert rows.size >= 20
        sub = tuple(x[rows] for x in v)
        py = decide_batch(*sub, models)
        c = d[rows]
        np.testing.assert_array_equal(c["strategy"], py.strategy)
        assert np.all(py.strategy != NO_MANEUVER)
        np.testing.assert_allclose(c["t2_s"], py.t2_s, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(c["attribute"], py.attribute, rtol=1e-9, atol=1e-12)
        dim = v[0].shape[1]
        np.testing.assert_allclose(c["waypoints_m"][..., :dim], py.waypoints_m, rtol=1e-9,
                                   atol=1e-9)
        assert np.all(c["bump_params"] == 0.0) and np.all(c["bump_own_offset_m"] == 0.0)


def test_bp_fields_unused_by_sc_dc_library() -> None:
    """The SC/DC library (tests/onboard_cases.scdc_sources): no bump, the ABI version of the
    binding."""
    lib = scdc_library("double")
    assert not lib.has_bump and lib.abi_version == onboard.ABI_VERSION
    assert BP_OUTPUTS == tuple(f"bp_{n}" for n in PARAM_NAMES)


def test_decide_batch_c_carries_the_bump(bump_case, views) -> None:
    """decide_batch_c (the C behind `decide --backend c`) gives decide_batch's DecisionBatch,
    bump rows included: the same strategies and roles, and on the bump rows its parameters,
    own share and both offsets within the attributes' parity tolerance, no waypoints."""
    models, lib, _ = bump_case
    c = onboard.decide_batch_c(*views, library=lib)
    py = decide_batch(*views, models)
    np.testing.assert_array_equal(c.strategy, py.strategy)
    np.testing.assert_array_equal(c.own_is_a, py.own_is_a)
    bp = py.bumping
    assert bp.sum() >= 20 and np.array_equal(c.bumping, bp)
    for name in ("bump_params", "bump_share", "bump_offset_m", "other_bump_offset_m",
                 "t2_s", "attribute", "t3_s"):
        np.testing.assert_allclose(getattr(c, name)[bp], getattr(py, name)[bp],
                                   rtol=PARAM_RTOL, atol=1e-12, err_msg=name)
    assert np.all(np.isnan(c.waypoints_m[bp])) and np.all(np.isnan(c.times_s[bp]))
    way = py.waypoint_rows
    np.testing.assert_allclose(c.waypoints_m[way], py.waypoints_m[way], rtol=1e-9, atol=1e-9)
