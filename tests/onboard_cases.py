"""Encounters for the onboard C tests: the data set's, seeded random ones, adversarial ties;
and the SC/DC library the paper-policy parity tests compare with.

``generated/`` holds the default decision (trace_ocp.learn.persist.DEFAULT_MODEL_DIR with
trace_ocp.decide.policy.DEFAULT_POLICY; tests/test_onboard_default.py). The SC/DC parity tests
(tests/test_onboard.py, test_onboard_hypothesis.py) run on a library that codegen generates from
the SC/DC set trained at t_col = 5 s with the paper's policy, in the session's onboard scratch
directory: the same fixed C sources, another trace_data.c.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.decide import onboard
from trace_ocp.minsnap import MinSnapBatch
from trace_ocp.scenario import lift_states

DATA = Path(__file__).resolve().parent.parent / "data" / "trace-doe-4271-seed0.npz"


@functools.cache
def scdc_sources() -> Path:
    """The C library of trace_ocp/learn/models (SC/DC) with the paper's policy, generated once
    per process into the onboard cache directory (the session's scratch under pytest) by
    codegen.library, the path of `decide --backend c --models DIR`."""
    from codegen.library import sources_for
    from trace_ocp.decide.policy import PAPER_POLICY
    from trace_ocp.learn.models import DecisionModels
    from trace_ocp.learn.persist import SCDC_MODEL_DIR

    return sources_for(DecisionModels.load(SCDC_MODEL_DIR), PAPER_POLICY,
                       "trace_ocp/learn/models")


def scdc_library(precision: str = "double"):
    """:func:`scdc_sources` built and loaded (``onboard.OnboardLibrary``)."""
    from trace_ocp.decide import onboard

    return onboard.load(scdc_sources(), precision=precision)


def dataset_pairs(path: Path = DATA) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2, 2) positions and velocities of a committed data set's encounters (default: the
    t_col = 5 s SC/DC set)."""
    from trace_ocp.learn.features import dataset_pairs as pairs

    return pairs(np.load(path))


def random_pairs(n: int, seed: int, dim: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """n seeded encounters (n, 2, dim): most close to within d_col at a random t_col in
    (0.2, 9) s (so that both the maneuver and the no-time branches are hit), a fifth are
    arbitrary pairs (mostly no conflict). Speeds in (0.1, V_max]; 3-D ones climb or descend
    a little. Adversarial ties are mixed in: exactly opposite and equal headings, equal
    speeds, mirrored and rotated copies."""
    rng = np.random.default_rng(seed)
    cfg = DEFAULT_CONFIG
    speed = rng.uniform(0.1, cfg.v_max_mps, (n, 2))
    heading = rng.uniform(-np.pi, np.pi, (n, 2))
    v = np.zeros((n, 2, dim))
    v[..., 0] = speed * np.cos(heading)
    v[..., 1] = speed * np.sin(heading)
    if dim == 3:
        v[..., 2] = rng.normal(0.0, 0.5, (n, 2))
    t_col = rng.uniform(0.2, 9.0, n)
    miss = rng.uniform(-1.0, 1.0, (n, dim)) * cfg.d_col_m / np.sqrt(dim)
    meet = rng.uniform(-50, 50, (n, dim))
    p = np.empty((n, 2, dim))
    p[:, 0] = meet - v[:, 0] * t_col[:, None]
    p[:, 1] = meet + miss - v[:, 1] * t_col[:, None]
    free = rng.random(n) < 0.2
    p[free] = rng.uniform(-80, 80, (int(free.sum()), 2, dim))
    kind = rng.integers(0, 6, n)
    # 1: exactly opposite headings (head-on), 2: equal headings, 3: equal speeds,
    # 4: mirrored copy (y -> -y), 5: rotated by 90 degrees exactly.
    opp = kind == 1
    v[opp, 1] = -v[opp, 0] * rng.choice([1.0, 0.5, 2.0], (int(opp.sum()), 1))
    same = kind == 2
    v[same, 1] = v[same, 0] * rng.choice([1.0, 0.5, 1.5], (int(same.sum()), 1))
    eq = kind == 3
    v[eq, 1] = v[eq, 1] * (np.linalg.norm(v[eq, 0], axis=-1)
                           / np.linalg.norm(v[eq, 1], axis=-1))[:, None]
    mir = kind == 4
    p[mir, :, 1] *= -1.0
    v[mir, :, 1] *= -1.0
    rot = kind == 5
    for x in (p, v):
        x[rot, :, 0], x[rot, :, 1] = -x[rot, :, 1].copy(), x[rot, :, 0].copy()
    # Keep speeds within V_max after the edits (the C refuses faster UAVs).
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    cap = 0.999 * cfg.v_max_mps
    v = np.where(s > cap, v * (cap / s), v)
    return p, v


# The in-flight range of t_col (docs/onboard.md, "Float and double"): a neighbour first seen
# close (0.6 s) up to one seen at the far end of the 12 s horizon's maneuver window.
INFLIGHT_T_COL_S = (0.6, 10.0)


def _colliding(v: np.ndarray, t_col: np.ndarray, miss: np.ndarray,
               rng: np.random.Generator) -> np.ndarray:
    """Positions (n, 2, dim) that bring velocities v (n, 2, dim) within ``miss`` of each other
    at t_col (n,), around a random meeting point."""
    meet = rng.uniform(-50, 50, (v.shape[0], v.shape[2]))
    p = np.empty_like(v)
    p[:, 0] = meet - v[:, 0] * t_col[:, None]
    p[:, 1] = meet + miss - v[:, 1] * t_col[:, None]
    return p


def inflight_pairs(n: int, seed: int, dim: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """n seeded encounters (n, 2, dim) that all collide at t_col uniform in
    :data:`INFLIGHT_T_COL_S` (the decision in flight meets every first sight), speeds in
    (0.5, V_max), miss distances up to d_col."""
    rng = np.random.default_rng(seed)
    cfg = DEFAULT_CONFIG
    speed = rng.uniform(0.5, 0.999 * cfg.v_max_mps, (n, 2))
    heading = rng.uniform(-np.pi, np.pi, (n, 2))
    v = np.zeros((n, 2, dim))
    v[..., 0] = speed * np.cos(heading)
    v[..., 1] = speed * np.sin(heading)
    if dim == 3:
        v[..., 2] = rng.normal(0.0, 0.3, (n, 2))
        v *= np.minimum(1.0, 0.999 * cfg.v_max_mps / np.linalg.norm(v, axis=-1, keepdims=True))
    t_col = rng.uniform(*INFLIGHT_T_COL_S, n)
    miss = rng.uniform(-1.0, 1.0, (n, dim)) * cfg.d_col_m / np.sqrt(dim)
    return _colliding(v, t_col, miss, rng), v


def tie_pairs(n: int, seed: int, dim: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """n seeded colliding encounters (n, 2, dim) built on ties that arithmetic leaves a few ulps
    off (encounter.near): equal speeds by scaling (kind 0), the same heading at another speed,
    overtaking (1), opposite headings on one line, a zero miss (2), the same at equal speeds
    (3); the velocities rotated by a random angle so that no tie is exact; t_col in
    :data:`INFLIGHT_T_COL_S`."""
    rng = np.random.default_rng(seed)
    cfg = DEFAULT_CONFIG
    kind = rng.integers(0, 4, n)
    s0 = rng.uniform(1.0, 0.6 * cfg.v_max_mps, n)
    theta = rng.uniform(-np.pi, np.pi, (n, 2))
    factor = np.select([kind == 1, kind == 2],
                       [rng.choice([0.5, 1.5], n), -rng.uniform(0.3, 1.6, n)], -1.0)
    v = np.zeros((n, 2, dim))
    v[:, 0, 0] = s0 * np.cos(theta[:, 0])
    v[:, 0, 1] = s0 * np.sin(theta[:, 0])
    v[:, 1, :2] = v[:, 0, :2] * factor[:, None]
    eq = kind == 0  # another heading, the same speed by scaling
    v[eq, 1, 0] = np.cos(theta[eq, 1])
    v[eq, 1, 1] = np.sin(theta[eq, 1])
    v[eq, 1] *= (np.linalg.norm(v[eq, 0], axis=-1)
                 / np.linalg.norm(v[eq, 1], axis=-1))[:, None]
    t_col = rng.uniform(*INFLIGHT_T_COL_S, n)
    miss = np.where((kind >= 2)[:, None], 0.0,
                    rng.uniform(-1.0, 1.0, (n, dim)) * cfg.d_col_m / np.sqrt(dim))
    return _colliding(v, t_col, miss, rng), v


def both_views(p: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, ...]:
    """Rows 0…N−1: the first UAV's view, N…2N−1: the second's (own p, own v, other p, v)."""
    own_p = np.concatenate([p[:, 0], p[:, 1]])
    own_v = np.concatenate([v[:, 0], v[:, 1]])
    oth_p = np.concatenate([p[:, 1], p[:, 0]])
    oth_v = np.concatenate([v[:, 1], v[:, 0]])
    return own_p, own_v, oth_p, oth_v


def exact_minimum_snap(times_s: np.ndarray, waypoints_m: np.ndarray,
                       velocity_mps: np.ndarray) -> np.ndarray:
    """Exact rational solution (4, 8, dim) of the eq. 23 system (minsnap.system_structure) for
    float inputs, rounded to float at the end: the independent reference where two float
    solvers disagree. Sparse fraction-free-enough Gaussian elimination on exact fractions."""
    from fractions import Fraction

    from trace_ocp.minsnap import system_structure

    st = system_structure(4)
    h = [Fraction(float(times_s[i + 1])) - Fraction(float(times_s[i])) for i in range(4)]
    data = np.concatenate([waypoints_m, velocity_mps[None], velocity_mps[None]])
    out = np.empty((32, data.shape[1]))
    for d in range(data.shape[1]):
        rows = []
        for r in range(32):
            k = int(st.row_order[r])
            row = {int(c): Fraction(float(st.coeff[r, c])) / h[int(st.col_segment[c])] ** k
                   for c in np.flatnonzero(st.coeff[r])}
            rhs = sum((Fraction(float(st.rhs_map[r, s])) * Fraction(float(data[s, d]))
                       for s in np.flatnonzero(st.rhs_map[r])), Fraction(0))
            rows.append((row, rhs))
        solved: dict[int, tuple[dict[int, Fraction], Fraction]] = {}
        pending = rows
        for col in range(32):
            pivot = min((i for i, (row, _) in enumerate(pending) if col in row),
                        key=lambda i: len(pending[i][0]))
            prow, prhs = pending.pop(pivot)
            pv = prow[col]
            prow = {c: x / pv for c, x in prow.items()}
            prhs = prhs / pv
            for i, (row, rhs) in enumerate(pending):
                f = row.get(col)
                if f:
                    new = dict(row)
                    for c, x in prow.items():
                        new[c] = new.get(c, Fraction(0)) - f * x
                    new.pop(col)
                    pending[i] = ({c: x for c, x in new.items() if x}, rhs - f * prhs)
            solved[col] = (prow, prhs)
        x: dict[int, Fraction] = {}
        for col in range(31, -1, -1):
            row, rhs = solved[col]
            x[col] = rhs - sum((a * x[c] for c, a in row.items() if c != col), Fraction(0))
        out[:, d] = [float(x[c]) for c in range(32)]
    return out.reshape(4, 8, -1)


# SPEC.md §2 accuracy ranges: 3 s for t2, 5 m/s for δV (strategy 0), 30° for φ (1), and ψ's
# own 30° (AC, 2; learn.zoo.ACCURACY_RANGE).
FLOAT_RANGE = {"t2_s": 3.0, 0: 5.0, 1: np.deg2rad(30.0), 2: np.deg2rad(30.0)}
# Float against double (docs/onboard.md, "Float and double"): the float path flies within
# FLOAT_PATH_ABS_M + FLOAT_PATH_REL x E of the double one, E the double path's largest
# excursion from the straight line (the minimum-snap interpolant of a first sight at
# t_col < 1 s swings out by hundreds of metres per metre of P3's deviation, and float holds
# ~1e-5 of that). Measured: 1.6e-5 x (1 m + E) on the data set, 2.3e-4 x (1 m + E) at most over
# the random and in-flight panels; the absolute part is a few ulps of tens of metres of position.
FLOAT_PATH_ABS_M = 1e-4
FLOAT_PATH_REL = 1e-3


def _paths(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    return MinSnapBatch(x["knot_times_s"].astype(float), x["coefficients"].astype(float),
                        np.zeros(len(x))).evaluate(t, (0,))[0]


def assert_float_matches_double(d64: onboard.OnboardResult, d32: onboard.OnboardResult,
                                views: tuple[np.ndarray, ...]) -> int:
    """Every discrete choice of the float build equals the double build's (status, conflict,
    role and its tie flag, decided, strategy, the SC speed-up side, the bump's side); t2 and
    attributes within 1e-3 of their range; the float path within the tolerance above.
    Returns the number of deciding rows."""
    a, b = d64.decisions, d32.decisions
    np.testing.assert_array_equal(d32.status, d64.status)  # no refusal double does not make
    np.testing.assert_array_equal(b["detection"]["conflict"], a["detection"]["conflict"])
    for field in ("role", "role_tie_broken", "decided", "strategy"):
        np.testing.assert_array_equal(b[field], a[field], err_msg=field)
    np.testing.assert_array_equal(np.sign(b["own_attribute"]), np.sign(a["own_attribute"]))
    bp = (a["decided"] == 1) & (a["strategy"] == onboard.STRATEGY_BP)
    side = np.sum(a["bump_own_direction"][bp] * b["bump_own_direction"][bp], axis=1)
    assert np.all(side > 0.99), "float and double bump to opposite sides"
    rows = a["decided"] == 1
    t2_err = np.max(np.abs(a["t2_s"][rows] - b["t2_s"][rows]), initial=0.0)
    assert t2_err <= 1e-3 * FLOAT_RANGE["t2_s"]
    for code in (0, 1, 2):
        k = rows & (a["strategy"] == code)
        err = np.max(np.abs(a["attribute"][k] - b["attribute"][k]), initial=0.0)
        assert err <= 1e-3 * FLOAT_RANGE[code], f"strategy {code}: attribute error {err:.3g}"
    way = rows & (a["strategy"] != onboard.STRATEGY_BP)
    if way.any():
        t = np.linspace(0.0, 12.0, 241)
        p64, p32 = _paths(a[way], t), _paths(b[way], t)
        p0, v0 = views[0][way], views[1][way]
        if p0.shape[1] == 2 and np.any(a["dim"][way] == 3):
            p0, v0 = lift_states(p0, v0)  # an AC library decides the lifted states
        dim = p0.shape[1]
        line = p0[:, None] + v0[:, None] * t[None, :, None]
        excursion = np.linalg.norm(p64[..., :dim] - line, axis=-1).max(axis=1)
        err = np.linalg.norm(p64 - p32, axis=-1).max(axis=1)
        bad = err > FLOAT_PATH_ABS_M + FLOAT_PATH_REL * excursion
        assert not bad.any(), (err[bad], excursion[bad])
    return int(rows.sum())
