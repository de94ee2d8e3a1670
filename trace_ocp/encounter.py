"""Collision detection (paper eqs. 1–4) and A/B designation (§3.3.2, §3.5.2; SPEC.md §2).

Detection
---------
Both UAVs are assumed to keep their current velocity. With r = P_A − P_B and w = V_A − V_B
(eq. 2) the separation is d(t) = |r + w t|, and d(t)² is a quadratic in t, so everything is in
closed form (SPEC.md §2: no grid search):

* t_min = clip(−r·w / |w|², 0, t_H) (eq. 3): the minimiser of d on [0, t_H]; diverging pairs give
  t_min = 0, zero relative velocity gives t_min = 0.
* d_min = d(t_min).
* collision ⇔ d_min ≤ d_col · (1 + DETECTION_REL_TOL). The paper writes d(t_min) < d_col in the
  text but d(t) ≤ d_col in eq. 4; we use ≤ so that the DoE pairs, which by construction touch
  d_col exactly at t_col (eqs. 5–10), are collisions, and the tiny relative tolerance makes that
  robust to rounding (a pair grazing d_col tangentially is a collision too).
* t_col = the smallest t ≥ 0 with d(t) = d_col (eq. 4). Already inside d_col at t = 0 gives
  t_col = 0. Otherwise it is the entry root of |w|² t² + 2 r·w t + (|r|² − d_col²) = 0, taken in
  the cancellation-free form t = c / (−r·w + √D) with c = (|r| − d_col)(|r| + d_col) and
  D = |w|² (d_col − d_⊥)(d_col + d_⊥), d_⊥ = |r × w| / |w| the miss distance of the infinite lines
  (Lagrange's identity; avoids forming (r·w)² − |r|²|w|², which cancels catastrophically head-on).
  D is clamped at 0 for pairs accepted only through the tolerance, and t_col ≤ t_min is enforced.

Near-tangent pairs have a nearly double root, so t_col is intrinsically ill-conditioned there:
a perturbation δ of the inputs moves it by ~δ / (closing speed at t_col). That is physics, not
the formula.

Approach angle (eq. 1, SPEC.md §2): arccos(v̂_A·v̂_B) ∈ [0°, 180°], 180° head-on. Computed as
atan2(|v_A × v_B|, v_A·v_B), which is the same angle but accurate near 0° and 180°.

Designation
-----------
UAV-A is the UAV whose heading is rotated counter-clockwise by an angle in (0°, 180°] from the
other's heading (§3.3.2); a reflex relative angle means swapping the names (§3.5.2). Headings are
horizontal: 3-D velocities are projected on the x–y plane. The decision is the sign of the
horizontal cross product v_B × v_A, evaluated as the comparison of the two products
v_Bx·v_Ay and v_By·v_Ax, so swapping the two UAVs flips the answer exactly, bit for bit.

Ties are the pairs where that cross product is zero up to rounding: equal headings (neither is
rotated by (0°, 180°] from the other), exactly opposite headings (each sees the other at +180°),
and a zero horizontal velocity (heading undefined, e.g. purely vertical flight). "Up to
rounding" is :func:`near`: the two products differ by at most :data:`TIE_REL_TOL` of their
magnitudes, so that headings made equal or opposite by arithmetic (a velocity scaled by 1.5, a
rotated copy) are ties whatever the last bits, in double and in the generated C's float build
alike (docs/onboard.md, "Float and double"). Ties are broken by the lexicographic order of the
state tuples (x, y[, z], v_x, v_y[, v_z]), compared the same way: the first component in which
the two states are not :func:`near` decides, the smaller one's UAV is UAV-A; when every
component is near, the first one that differs at all. Both UAVs compute this identically from
the unordered pair. Two identical states cannot be told apart and raise ``ValueError``.

For SC (eqs. 11–12) the faster UAV speeds up first; :func:`faster_uav` compares full speeds |V|
and breaks ties (speeds :func:`near`) by the same lexicographic rule (smaller tuple = "faster").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.envelope import check_positions, check_velocities

# Relative tolerance on d_col in the collision test: a pair whose closest approach is within
# this fraction above d_col counts as a collision. Numerical, not physical: it only absorbs the
# rounding of pairs constructed to touch d_col exactly (the DoE). Candidate for TraceConfig.
DETECTION_REL_TOL = 1e-9

# Relative tolerance of a tie (:func:`near`): two products, speeds or state components closer
# than this fraction of their magnitudes count as equal. It must exceed the rounding of those
# quantities in single precision (a few 1e-7 relative: the generated C's float build rounds
# the states to float, docs/onboard.md) by a wide margin, so that an equality made by
# arithmetic (equal speeds by scaling, opposite headings by negation) is a tie in both
# precisions; 2^-16 ~ 1.5e-5 (0.15 mm/s at 10 m/s, 1.5e-5 rad of heading, far below any
# sensing), a power of two so that the band is the same number in float and double.
TIE_REL_TOL = 2.0**-16

_DIMS = (2, 3)


# ----------------------------------------------------------------------------------------------
# Validation helpers
# ----------------------------------------------------------------------------------------------

def _vectors(name: str, value: object, batched: bool) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: must be an array of numbers ({exc})") from None
    want_ndim = 2 if batched else 1
    shape_txt = "(n, 2) or (n, 3)" if batched else "(2,) or (3,)"
    if arr.ndim != want_ndim or arr.shape[-1] not in _DIMS:
        raise ValueError(f"{name}: must have shape {shape_txt}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite (no NaN or inf)")
    return arr


def _four(p_a: object, v_a: object, p_b: object, v_b: object, batched: bool,
          names: tuple[str, str, str, str]) -> tuple[np.ndarray, ...]:
    arrays = tuple(_vectors(n, x, batched) for n, x in zip(names, (p_a, v_a, p_b, v_b),
                                                           strict=True))
    for n, x in zip(names[1:], arrays[1:], strict=True):
        if x.shape != arrays[0].shape:
            raise ValueError(f"{n}: shape {x.shape} does not match {names[0]} {arrays[0].shape}")
    return arrays


def _positive(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}: must be a real number, got {value!r}")
    value = float(value)
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name}: must be finite and > 0, got {value!r}")
    return value


def _norm(x: np.ndarray) -> np.ndarray:
    # One routine for every norm here, so that equal inputs give bit-identical norms.
    return np.sqrt(np.sum(x * x, axis=-1))


def _cross_norm(r: np.ndarray, w: np.ndarray) -> np.ndarray:
    if r.shape[-1] == 2:
        return np.abs(r[..., 0] * w[..., 1] - r[..., 1] * w[..., 0])
    return _norm(np.cross(r, w))


# ----------------------------------------------------------------------------------------------
# Detection (eqs. 2–4)
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Detection:
    """Outcome of :func:`detect` for one pair (eqs. 3–4).

    ``t_col`` is ``None`` when no collision is predicted within [0, t_H].
    """

    collision: bool
    t_col: float | None
    t_min: float
    d_min: float

    def to_dict(self) -> dict:
        """JSON-ready dict: ``collision``, ``t_col_s`` (null if none), ``t_min_s``, ``d_min_m``."""
        return {"collision": bool(self.collision),
                "t_col_s": None if self.t_col is None else float(self.t_col),
                "t_min_s": float(self.t_min), "d_min_m": float(self.d_min)}


@dataclass(frozen=True, eq=False)
class DetectionBatch:
    """Outcome of :func:`detect_batch`: arrays of shape (n,); ``t_col`` is NaN where
    ``collision`` is False (the only NaN this module ever returns, and only there)."""

    collision: np.ndarray
    t_col: np.ndarray
    t_min: np.ndarray
    d_min: np.ndarray

    def __len__(self) -> int:
        return int(self.collision.shape[0])

    def __getitem__(self, i: int) -> Detection:
        hit = bool(self.collision[i])
        return Detection(collision=hit, t_col=float(self.t_col[i]) if hit else None,
                         t_min=float(self.t_min[i]), d_min=float(self.d_min[i]))


def _resolve(d_col: float | None, horizon_s: float | None,
             config: TraceConfig) -> tuple[float, float]:
    if not isinstance(config, TraceConfig):
        raise ValueError(f"config: must be a TraceConfig, got {type(config).__name__}")
    d = config.d_col_m if d_col is None else _positive("d_col", d_col)
    h = config.horizon_s if horizon_s is None else _positive("horizon_s", horizon_s)
    return d, h


def _detect_arrays(r: np.ndarray, w: np.ndarray, d_col: float,
                   t_h: float) -> tuple[np.ndarray, ...]:
    """Closed-form eqs. 3–4 on (n, dim) arrays of relative position r and velocity w."""
    a = np.sum(w * w, axis=-1)
    rw = np.sum(r * w, axis=-1)
    moving = a > 0.0
    t_star = np.where(moving, -rw / np.where(moving, a, 1.0), 0.0)
    t_min = np.clip(t_star, 0.0, t_h)
    d_min = _norm(r + w * t_min[:, None])
    r_norm = _norm(r)  # same routine: at t_min = 0, d_min == r_norm bit for bit
    threshold = d_col * (1.0 + DETECTION_REL_TOL)
    inside = r_norm <= threshold
    collision = inside | (d_min <= threshold)
    t_col = np.full(r.shape[0], np.nan)
    t_col[inside] = 0.0
    # Entering pairs: outside at t = 0 but not at t_min, hence t_min > 0 and r·w < 0 strictly,
    # so the denominator below is positive.
    enter = collision & ~inside
    if np.any(enter):
        re, we, ae, rwe, rn = r[enter], w[enter], a[enter], rw[enter], r_norm[enter]
        d_perp = _cross_norm(re, we) / np.sqrt(ae)
        disc = np.maximum(ae * (d_col - d_perp) * (d_col + d_perp), 0.0)
        c = (rn - d_col) * (rn + d_col)
        root = c / (-rwe + np.sqrt(disc))
        t_col[enter] = np.clip(root, 0.0, t_min[enter])
    return collision, t_col, t_min, d_min


def _in_envelope(arrays: tuple[np.ndarray, ...], config: TraceConfig,
                 speed_limit_mps: float | None) -> None:
    """The physical envelope (:mod:`trace_ocp.envelope`) on (p_a, v_a, p_b, v_b)."""
    if speed_limit_mps is not None:
        speed_limit_mps = _positive("speed_limit_mps", speed_limit_mps)
    for name, p in (("p_a", arrays[0]), ("p_b", arrays[2])):
        check_positions(name, p, config)
    for name, v in (("v_a", arrays[1]), ("v_b", arrays[3])):
        check_velocities(name, v, config, speed_limit_mps=speed_limit_mps)


def detect(p_a: object, v_a: object, p_b: object, v_b: object, *, d_col: float | None = None,
           horizon_s: float | None = None, config: TraceConfig = DEFAULT_CONFIG,
           speed_limit_mps: float | None = None) -> Detection:
    """Predict a collision of two constant-velocity UAVs within [0, t_H] (eqs. 2–4).

    Positions (m) and velocities (m/s) are 2-D or 3-D vectors of equal shape, inside the
    physical envelope of ``config`` (:mod:`trace_ocp.envelope`: coordinates within
    ±``position_max_m``, speeds at most V_max), so that no intermediate overflows and the
    result is never NaN; ``speed_limit_mps`` overrides the speed limit (the decision's sensed
    states, :attr:`~trace_ocp.config.TraceConfig.sensed_speed_limit_mps`). ``d_col`` and
    ``horizon_s`` default to ``config.d_col_m`` and ``config.horizon_s``.
    """
    arrays = _four(p_a, v_a, p_b, v_b, False, ("p_a", "v_a", "p_b", "v_b"))
    d, h = _resolve(d_col, horizon_s, config)
    _in_envelope(arrays, config, speed_limit_mps)
    p_a, v_a, p_b, v_b = arrays
    return DetectionBatch(*_detect_arrays((p_a - p_b)[None], (v_a - v_b)[None], d, h))[0]


def detect_batch(p_a: object, v_a: object, p_b: object, v_b: object, *,
                 d_col: float | None = None, horizon_s: float | None = None,
                 config: TraceConfig = DEFAULT_CONFIG,
                 speed_limit_mps: float | None = None) -> DetectionBatch:
    """:func:`detect` on n pairs at once; inputs have shape (n, 2) or (n, 3); a refusal names
    the first pair outside the envelope (``v_a[3]: speed …``)."""
    arrays = _four(p_a, v_a, p_b, v_b, True, ("p_a", "v_a", "p_b", "v_b"))
    d, h = _resolve(d_col, horizon_s, config)
    _in_envelope(arrays, config, speed_limit_mps)
    p_a, v_a, p_b, v_b = arrays
    return DetectionBatch(*_detect_arrays(p_a - p_b, v_a - v_b, d, h))


# ----------------------------------------------------------------------------------------------
# Approach angle (eq. 1)
# ----------------------------------------------------------------------------------------------

# Approach-angle ranges of the paper's Fig. 10 (deg); the last one includes 180° (head-on).
ANGLE_EDGES_DEG = (0.0, 45.0, 90.0, 135.0, 180.0)


def angle_bin(angle_deg: np.ndarray) -> np.ndarray:
    """Index of the Fig. 10 range (0…3) of each approach angle."""
    edges = np.asarray(ANGLE_EDGES_DEG)
    return np.clip(np.searchsorted(edges, angle_deg, side="right") - 1, 0, len(edges) - 2)


def approach_angle_deg(v_a: object, v_b: object) -> float | np.ndarray:
    """Angle between the two headings, arccos(v̂_A·v̂_B) ∈ [0°, 180°] (eq. 1, SPEC.md §2).

    180° is head-on. Takes (dim,) vectors (returns a float) or (n, dim) arrays (returns (n,)).
    A zero velocity has no heading and raises ``ValueError``.
    """
    batched = np.ndim(v_a) == 2
    va = _vectors("v_a", v_a, batched)
    vb = _vectors("v_b", v_b, batched)
    if va.shape != vb.shape:
        raise ValueError(f"v_b: shape {vb.shape} does not match v_a {va.shape}")
    for name, v in (("v_a", va), ("v_b", vb)):
        if np.any(_norm(v) == 0.0):
            raise ValueError(f"{name}: zero velocity has no heading")
    angle = np.rad2deg(np.arctan2(_cross_norm(va, vb), np.sum(va * vb, axis=-1)))
    return angle if batched else float(angle)


# ----------------------------------------------------------------------------------------------
# Designation (§3.3.2, §3.5.2) and the SC speed order (eqs. 11–12)
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Designation:
    """Which of the two given UAVs is UAV-A (index 0 or 1)."""

    a_index: int
    tie_broken: bool  # True when the heading rule tied (near) and the state order decided

    @property
    def b_index(self) -> int:
        return 1 - self.a_index

    @property
    def swapped(self) -> bool:
        """True when the second given UAV is UAV-A, i.e. the given order must be reversed."""
        return self.a_index == 1


@dataclass(frozen=True, eq=False)
class DesignationBatch:
    """:class:`Designation` for n pairs: ``a_index`` (n,) int, ``tie_broken`` (n,) bool."""

    a_index: np.ndarray
    tie_broken: np.ndarray

    @property
    def swapped(self) -> np.ndarray:
        return self.a_index == 1

    def __len__(self) -> int:
        return int(self.a_index.shape[0])

    def __getitem__(self, i: int) -> Designation:
        return Designation(a_index=int(self.a_index[i]), tie_broken=bool(self.tie_broken[i]))


@dataclass(frozen=True)
class FasterChoice:
    """Which of the two given UAVs is the faster one for SC (index 0 or 1)."""

    faster_index: int
    tie_broken: bool  # True when the speeds tie (near) and the state order decided

    @property
    def slower_index(self) -> int:
        return 1 - self.faster_index


@dataclass(frozen=True, eq=False)
class FasterChoiceBatch:
    """:class:`FasterChoice` for n pairs: ``faster_index`` (n,) int, ``tie_broken`` (n,)."""

    faster_index: np.ndarray
    tie_broken: np.ndarray

    def __len__(self) -> int:
        return int(self.faster_index.shape[0])

    def __getitem__(self, i: int) -> FasterChoice:
        return FasterChoice(faster_index=int(self.faster_index[i]),
                            tie_broken=bool(self.tie_broken[i]))


_PAIR_NAMES = ("p_1", "v_1", "p_2", "v_2")


def near(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Tie test of the designation, the faster UAV and the bump's side: |a − b| ≤
    TIE_REL_TOL·(|a| + |b|), elementwise (the generated C's ``trace__near``, the same
    operations). Symmetric in (a, b) bit for bit; 0 and 0 are near, 0 and anything else not."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return np.abs(a - b) <= TIE_REL_TOL * (np.abs(a) + np.abs(b))


def _lexicographic_first(p_1: np.ndarray, v_1: np.ndarray, p_2: np.ndarray,
                         v_2: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """0 where (p_1, v_1) < (p_2, v_2) lexicographically, else 1, on the selected rows: the
    first component that is not :func:`near` decides, else the first that differs at all."""
    k1 = np.concatenate([p_1[rows], v_1[rows]], axis=1)
    k2 = np.concatenate([p_2[rows], v_2[rows]], axis=1)
    differ = k1 != k2
    same = ~differ.any(axis=1)
    if np.any(same):
        i = int(np.flatnonzero(rows)[np.flatnonzero(same)[0]])
        raise ValueError(f"p_2, v_2: identical to p_1, v_1 (pair {i}); the two UAVs cannot be "
                         "told apart")
    apart = ~near(k1, k2)
    first = np.where(apart.any(axis=1), np.argmax(apart, axis=1), np.argmax(differ, axis=1))
    idx = np.arange(k1.shape[0])
    return np.where(k1[idx, first] < k2[idx, first], 0, 1)


def designate_batch(p_1: object, v_1: object, p_2: object, v_2: object) -> DesignationBatch:
    """UAV-A of n pairs: the one whose horizontal heading is rotated counter-clockwise by
    (0°, 180°] from the other's (§3.3.2); ties (:func:`near`) broken by state order (module
    docstring)."""
    p_1, v_1, p_2, v_2 = _four(p_1, v_1, p_2, v_2, True, _PAIR_NAMES)
    # sign of (v_2 × v_1)_z, as a comparison of products: exactly antisymmetric in (1, 2).
    lhs = v_2[:, 0] * v_1[:, 1]
    rhs = v_2[:, 1] * v_1[:, 0]
    a_index = np.where(lhs > rhs, 0, 1)
    tie = near(lhs, rhs)
    if np.any(tie):
        a_index[tie] = _lexicographic_first(p_1, v_1, p_2, v_2, tie)
    return DesignationBatch(a_index=a_index, tie_broken=tie)


def designate(p_1: object, v_1: object, p_2: object, v_2: object) -> Designation:
    """UAV-A of one pair (see :func:`designate_batch`); 2-D or 3-D states of equal shape."""
    p_1, v_1, p_2, v_2 = _four(p_1, v_1, p_2, v_2, False, _PAIR_NAMES)
    return designate_batch(p_1[None], v_1[None], p_2[None], v_2[None])[0]


def faster_uav_batch(p_1: object, v_1: object, p_2: object, v_2: object) -> FasterChoiceBatch:
    """The faster UAV of n pairs (full speed |V|), ties (:func:`near`) broken by state order."""
    p_1, v_1, p_2, v_2 = _four(p_1, v_1, p_2, v_2, True, _PAIR_NAMES)
    s_1, s_2 = _norm(v_1), _norm(v_2)
    faster = np.where(s_1 > s_2, 0, 1)
    tie = near(s_1, s_2)
    if np.any(tie):
        faster[tie] = _lexicographic_first(p_1, v_1, p_2, v_2, tie)
    return FasterChoiceBatch(faster_index=faster, tie_broken=tie)


def faster_uav(p_1: object, v_1: object, p_2: object, v_2: object) -> FasterChoice:
    """The faster UAV of one pair, for SC (eqs. 11–12); see :func:`faster_uav_batch`."""
    p_1, v_1, p_2, v_2 = _four(p_1, v_1, p_2, v_2, False, _PAIR_NAMES)
    return faster_uav_batch(p_1[None], v_1[None], p_2[None], v_2[None])[0]


# ----------------------------------------------------------------------------------------------
# Detection over all pairs of N UAVs (§5.2.2)
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class PairDetections:
    """:func:`detect_all`'s outcome: ``pairs`` (P, 2) the index pairs (i < j, row-major order)
    and ``detections`` the :class:`DetectionBatch` of those pairs (r = P_i − P_j)."""

    n_uavs: int
    pairs: np.ndarray
    detections: DetectionBatch

    def t_col_per_uav(self) -> np.ndarray:
        """(N,) earliest predicted collision time involving each UAV (eq. 4); NaN for a UAV in
        no predicted conflict."""
        t = np.full(self.n_uavs, np.inf)
        hit = self.detections.collision
        for column in (0, 1):
            np.minimum.at(t, self.pairs[hit, column], self.detections.t_col[hit])
        return np.where(np.isfinite(t), t, np.nan)

    def in_conflict(self) -> np.ndarray:
        """(N,) bool: the UAV is in at least one predicted collision."""
        return ~np.isnan(self.t_col_per_uav())

    def pair_index(self, i: int, j: int) -> int:
        """Row of the unordered pair {i, j} in ``pairs``."""
        lo, hi = (i, j) if i < j else (j, i)
        if not 0 <= lo < hi < self.n_uavs:
            raise ValueError(f"j: pair ({i}, {j}) is not a pair of {self.n_uavs} UAVs")
        return lo * self.n_uavs - lo * (lo + 1) // 2 + (hi - lo - 1)


def detect_all(positions_m: object, velocities_mps: object, *, d_col: float | None = None,
               horizon_s: float | None = None, config: TraceConfig = DEFAULT_CONFIG,
               speed_limit_mps: float | None = None) -> PairDetections:
    """:func:`detect` on every pair of N ≥ 2 constant-velocity UAVs (eqs. 2–4), in one call of
    :func:`detect_batch` over the N(N−1)/2 pairs. States (N, 2) or (N, 3); a refusal names
    the UAV (``velocities_mps[2]: …``). Each pair's result is symmetric in (i, j) bit for bit,
    so it equals :func:`detect` of the two UAVs in either order."""
    p = _vectors("positions_m", positions_m, True)
    v = _vectors("velocities_mps", velocities_mps, True)
    if v.shape != p.shape:
        raise ValueError(f"velocities_mps: shape {v.shape} does not match positions_m {p.shape}")
    n = p.shape[0]
    if n < 2:
        raise ValueError(f"positions_m: detection needs at least 2 UAVs, got {n}")
    d, h = _resolve(d_col, horizon_s, config)
    if speed_limit_mps is not None:
        speed_limit_mps = _positive("speed_limit_mps", speed_limit_mps)
    check_positions("positions_m", p, config)
    check_velocities("velocities_mps", v, config, speed_limit_mps=speed_limit_mps)
    i, j = np.triu_indices(n, k=1)
    batch = DetectionBatch(*_detect_arrays(p[i] - p[j], v[i] - v[j], d, h))
    return PairDetections(n, np.stack([i, j], axis=1), batch)
