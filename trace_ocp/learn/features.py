"""Model inputs of the decision (§3.5.1–3.5.2): the paper's 8, a frame-invariant set, and the
invariant set with the first-sight time to collision.

Every feature set is a pure function of the two states at t1 in designation order (UAV-A
first, :func:`trace_ocp.encounter.designate`), and for ``relative_tcol`` of the predicted
t_col (eqs. 2–4, a function of the same states). The designation is symmetric in the two UAVs
(with an exact tie-break), so both UAVs feed the same designated arrays into the same
arithmetic and obtain bit-identical features: that is the reciprocity of the decision. The
formulas below use only +, −, ×, ÷, sqrt and atan2 in a fixed order, so the generated C helper
reproduces them exactly (IEEE-754 double, no fused multiply-add).

Only the horizontal components (x, y) are used: the DoE and the SC/DC maneuvers are planar.

``paper`` (8): P_A, V_A, P_B, V_B as given (§3.5.2):
    [p_Ax, p_Ay, v_Ax, v_Ay, p_Bx, p_By, v_Bx, v_By].
    They are tied to the DoE's frame, whose predicted collision point is the origin; a rotated
    or translated copy of an encounter gets different inputs.

``relative`` (13): B's state in A's heading frame and the speed pair, invariant under
rotations and translations of the plane. With s_A = sqrt(v_Ax² + v_Ay²), ê = V_A / s_A,
n̂ = (−ê_y, ê_x) (ê rotated 90° counter-clockwise), r = P_B − P_A, w = V_A − V_B:
    0 r_e   = r_x·ê_x + r_y·ê_y                 (m)    B ahead of A along A's heading
    1 r_n   = r_y·ê_x − r_x·ê_y                 (m)    B to A's left
    2 vb_e  = v_Bx·ê_x + v_By·ê_y               (m/s)
    3 vb_n  = v_By·ê_x − v_Bx·ê_y               (m/s)
    4 s_A                                       (m/s)
    5 s_B   = sqrt(v_Bx² + v_By²)               (m/s)
    6 angle = atan2(|v_Ax·v_By − v_Ay·v_Bx|, v_Ax·v_Bx + v_Ay·v_By)   (rad, eq. 1)
    7 s_rel = sqrt(w_x² + w_y²)                 (m/s)  closing speed
    8 d_perp = |r_x·w_y − r_y·w_x| / s_rel      (m)    miss distance of the straight paths
    (0 when s_rel = 0).
    9 s_min = min(s_A, s_B)                     (m/s)
    10 s_max = max(s_A, s_B)                    (m/s)
    11 ratio = s_min / s_max                    (−)    (s_max ≥ s_A > 0)
    12 headroom = min(s_min, V_max − s_max)     (m/s)  SC's largest δV (eq. 15), V_max from
                                                       the config (SPEC.md: 15 m/s)
    The designation already fixes the handedness (A is counter-clockwise of B), so the set is
    not, and need not be, invariant under mirror images. The speed-pair features 9–12 are
    functions of 4–5 that the trees and small MLPs would otherwise have to approximate; they
    raise the classifier's CV accuracy by about 0.5 points.

``relative_tcol`` (14): the 13 ``relative`` features, then
    13 t_col                                    (s)    the predicted time to collision at
                                                       first sight (the data set's ``t_col_s``)
    For a DoE whose first sight varies (campaign ``--t-col-range``, docs/learning.md): t_col
    is a function of the states (the root of |r + w t| = d_col), but one the models would
    have to learn; with the fixed-t_col DoE of §3.2 it is a constant column. The generated C
    library computes it from the decision's pivot t3 (trace__features).
"""

from __future__ import annotations

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.utils.validation import check_is_fitted, validate_data

from trace_ocp.config import DEFAULT_CONFIG

FEATURE_SETS: tuple[str, ...] = ("paper", "relative", "relative_tcol")
# The sets training compares when none are named (train --features): the two of the committed
# models, which a data set of the fixed-t_col DoE gives no reason to extend.
DEFAULT_FEATURE_SETS: tuple[str, ...] = ("paper", "relative")
# The sets that read the predicted t_col besides the states.
T_COL_FEATURE_SETS = frozenset({"relative_tcol"})
# The frame-invariant sets (the zoo gives them its wider candidate list).
INVARIANT_FEATURE_SETS = frozenset({"relative", "relative_tcol"})
# Bumped whenever a formula below changes: saved models record it and refuse another one.
# (Adding a set changes no formula: models of version 1 read "paper" and "relative" as before.)
FEATURES_VERSION = 1
_RELATIVE = ("r_e_m", "r_n_m", "vb_e_mps", "vb_n_mps", "speed_a_mps", "speed_b_mps",
             "approach_angle_rad", "closing_speed_mps", "miss_distance_m", "speed_min_mps",
             "speed_max_mps", "speed_ratio", "sc_headroom_mps")
FEATURE_NAMES: dict[str, tuple[str, ...]] = {
    "paper": ("p_a_x_m", "p_a_y_m", "v_a_x_mps", "v_a_y_mps", "p_b_x_m", "p_b_y_m",
              "v_b_x_mps", "v_b_y_mps"),
    "relative": _RELATIVE,
    "relative_tcol": (*_RELATIVE, "t_col_s"),
}


def _pair_arrays(positions_m: object, velocities_mps: object) -> tuple[np.ndarray, np.ndarray]:
    try:
        p = np.asarray(positions_m, dtype=np.float64)
        v = np.asarray(velocities_mps, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"positions_m: must be an array of numbers ({exc})") from None
    for name, x in (("positions_m", p), ("velocities_mps", v)):
        if x.ndim != 3 or x.shape[1] != 2 or x.shape[2] not in (2, 3):
            raise ValueError(f"{name}: must have shape (N, 2, 2) or (N, 2, 3) (pair, UAV-A "
                             f"first, dim), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"{name}: must be finite (no NaN or inf)")
    if p.shape != v.shape:
        raise ValueError(f"velocities_mps: shape {v.shape} does not match positions_m {p.shape}")
    return p[:, :, :2], v[:, :, :2]


def _t_col_column(t_col_s: object, n: int) -> np.ndarray:
    """The predicted t_col of each of ``n`` pairs, (n,) float64 (a scalar is broadcast)."""
    if t_col_s is None:
        raise ValueError("t_col_s: the relative_tcol features need each pair's predicted "
                         "time to collision")
    try:
        t = np.asarray(t_col_s, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"t_col_s: must be an array of numbers ({exc})") from None
    if t.ndim > 1 or (t.ndim == 1 and t.shape[0] != n):
        raise ValueError(f"t_col_s: must be a scalar or have shape ({n},), got {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(t < 0.0):
        raise ValueError("t_col_s: must be finite times >= 0 s")
    return np.broadcast_to(t, (n,))


def pair_features(positions_m: object, velocities_mps: object, kind: str, *,
                  v_max_mps: float = DEFAULT_CONFIG.v_max_mps,
                  t_col_s: object = None) -> np.ndarray:
    """Features of N designated pairs: (N, 2, dim) positions and velocities, UAV-A first.

    Returns (N, n_features) float64 in the order of :data:`FEATURE_NAMES` ``[kind]`` (formulas
    in the module docstring). UAV-A needs a non-zero horizontal speed for ``relative`` and
    ``relative_tcol``; ``t_col_s`` ((N,) or a scalar, s) is read by ``relative_tcol`` only
    (:data:`T_COL_FEATURE_SETS`) and required there.
    """
    if kind not in FEATURE_SETS:
        raise ValueError(f"kind: must be one of {FEATURE_SETS}, got {kind!r}")
    p, v = _pair_arrays(positions_m, velocities_mps)
    if kind in T_COL_FEATURE_SETS:
        t_col = _t_col_column(t_col_s, p.shape[0])
        relative = pair_features(p, v, "relative", v_max_mps=v_max_mps)
        return np.ascontiguousarray(np.column_stack([relative, t_col]))
    if kind == "paper":
        return np.ascontiguousarray(np.concatenate([p[:, 0], v[:, 0], p[:, 1], v[:, 1]],
                                                   axis=1))
    pax, pay, pbx, pby = p[:, 0, 0], p[:, 0, 1], p[:, 1, 0], p[:, 1, 1]
    vax, vay, vbx, vby = v[:, 0, 0], v[:, 0, 1], v[:, 1, 0], v[:, 1, 1]
    s_a = np.sqrt(vax * vax + vay * vay)
    if np.any(s_a == 0.0):
        raise ValueError("velocities_mps: UAV-A has no horizontal heading (zero speed)")
    ex, ey = vax / s_a, vay / s_a
    rx, ry = pbx - pax, pby - pay
    wx, wy = vax - vbx, vay - vby
    s_rel = np.sqrt(wx * wx + wy * wy)
    moving = s_rel > 0.0
    d_perp = np.where(moving, np.abs(rx * wy - ry * wx) / np.where(moving, s_rel, 1.0), 0.0)
    s_b = np.sqrt(vbx * vbx + vby * vby)
    s_min, s_max = np.minimum(s_a, s_b), np.maximum(s_a, s_b)
    cols = (rx * ex + ry * ey, ry * ex - rx * ey, vbx * ex + vby * ey, vby * ex - vbx * ey,
            s_a, s_b, np.arctan2(np.abs(vax * vby - vay * vbx), vax * vbx + vay * vby),
            s_rel, d_perp, s_min, s_max, s_min / s_max, np.minimum(s_min, v_max_mps - s_max))
    return np.ascontiguousarray(np.stack(cols, axis=1))


def dataset_pairs(columns: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2, 2) positions and velocities in designation order from data-set columns."""
    p = np.stack([np.stack([columns["p_a_x_m"], columns["p_a_y_m"]], axis=1),
                  np.stack([columns["p_b_x_m"], columns["p_b_y_m"]], axis=1)], axis=1)
    v = np.stack([np.stack([columns["v_a_x_mps"], columns["v_a_y_mps"]], axis=1),
                  np.stack([columns["v_b_x_mps"], columns["v_b_y_mps"]], axis=1)], axis=1)
    return p, v


def paper_to_pairs(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 8) rows [p_Ax, p_Ay, v_Ax, v_Ay, p_Bx, p_By, v_Bx, v_By] (the data set's
    ``features``) as (N, 2, 2) positions and velocities."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 8:
        raise ValueError(f"X: must have shape (N, 8) (the paper's inputs), got {x.shape}")
    p = np.stack([x[:, 0:2], x[:, 4:6]], axis=1)
    v = np.stack([x[:, 2:4], x[:, 6:8]], axis=1)
    return p, v


def n_inputs(kind: str) -> int:
    """Columns :class:`PairFeatures` reads for ``kind``: the paper's 8, and t_col for the sets
    of :data:`T_COL_FEATURE_SETS`."""
    paper = len(FEATURE_NAMES["paper"])
    return paper + 1 if kind in T_COL_FEATURE_SETS else paper


class PairFeatures(TransformerMixin, BaseEstimator):
    """scikit-learn transformer from the paper's 8 inputs (designation order; then t_col (s)
    as a ninth column for ``relative_tcol``) to the feature set ``kind``, so that a feature
    set can sit at the head of a Pipeline or a search."""

    def __init__(self, kind: str = "relative", v_max_mps: float = DEFAULT_CONFIG.v_max_mps
                 ) -> None:
        self.kind = kind
        self.v_max_mps = v_max_mps

    def fit(self, X: np.ndarray, y: object = None) -> PairFeatures:
        if self.kind not in FEATURE_SETS:
            raise ValueError(f"kind: must be one of {FEATURE_SETS}, got {self.kind!r}")
        validate_data(self, X)
        want = n_inputs(self.kind)
        if self.n_features_in_ != want:
            what = "the paper's inputs" + (" and t_col" if want > 8 else "")
            raise ValueError(f"X: must have {want} columns ({what}), got "
                             f"{self.n_features_in_}")
        self.feature_names_out_ = np.array(FEATURE_NAMES[self.kind], dtype=object)
        return self

    def transform(self, X: np.ndarray) -> np.ndarray:
        check_is_fitted(self)
        X = validate_data(self, X, reset=False)
        paper = len(FEATURE_NAMES["paper"])
        p, v = paper_to_pairs(X[:, :paper])
        t_col = X[:, paper] if self.kind in T_COL_FEATURE_SETS else None
        return pair_features(p, v, self.kind, v_max_mps=self.v_max_mps, t_col_s=t_col)

    def get_feature_names_out(self, input_features: object = None) -> np.ndarray:
        check_is_fitted(self)
        return self.feature_names_out_
