"""Design of experiments: the collision scenarios of §3.2 (Table 1, eqs. 5–10; SPEC.md §2).

Sampling
--------
An optimized Latin hypercube over the five Table 1 inputs, in this column order:
θ_col ∈ [0°, 360°), θ_A ∈ [θ_col − 90°, θ_col + 90°], θ_B ∈ [θ_col + 90°, θ_col + 270°],
|V_A|, |V_B| ∈ [doe_speed_min_mps, v_max_mps]; with a first-sight range
``t_col_range_s = (lo, hi)``, lo < hi, a sixth column t_col = lo + (hi − lo)·u (the time
from first sight to the collision, which §3.2 fixes at 5 s and an in-flight UAV meets at any
value; :func:`check_t_col_range`). It is ``scipy.stats.qmc.LatinHypercube`` with
``scramble=True`` (each point uniform inside its cell) and ``optimization="random-cd"``, seeded
through ``rng=numpy.random.default_rng(seed)``. "random-cd" lowers the centered discrepancy by
swapping coordinates between points, so every marginal keeps exactly one point per 1/n stratum;
"lloyd" moves the points and would break that Latin property, so it is not used. The same seed
gives the same set with the same scipy version (scipy does not promise identical streams across
versions). scipy's scrambled LHS values lie in (0, 1]; θ_col is wrapped into [0°, 360°).

Scale. scipy's "random-cd" tries up to 10 000 coordinate swaps (stopping after 100 without
improvement), each an O(n) update of the discrepancy written as interpreted numpy code, after an
O(n²) discrepancy of the start design: 6 s at n = 4271, 15 s at 10⁴, ~150 s at 10⁵.
:func:`_random_cd` runs the same swaps with the same arithmetic compiled (the same random draws
and the same floating-point operations in the same order, so the same points bit for bit: a test
compares it with scipy's), which leaves mostly the O(n²) start: 1.3 s in all at 4271, 6 s at
2·10⁴, 24 s at :data:`MAX_ENCOUNTERS` = 5·10⁴, the largest DoE served (a larger ``n`` is refused
by name).

Inverse construction (eqs. 5–10)
--------------------------------
With ê = (cos θ_col, sin θ_col), the positions at t_col (= ``config.t_col_doe_s``, or each
row's own t_col with a first-sight range) are P_A,col = −(d_col/2) ê and P_B,col = +(d_col/2) ê
(eqs. 5–6), so P_AB = P_B − P_A = d_col ê has angle θ_col. Velocities follow eqs. 9–10 and the
initial positions eqs. 7–8, P_0 = P_col − V t_col.

Reading of the θ ranges (checked, SPEC.md §2). Let τ = t − t_col, r_col = P_A,col − P_B,col =
−d_col ê and w = V_A − V_B. Then d(t)² − d_col² = τ (|w|² τ + 2 r_col·w), so d(t) > d_col for
all t < t_col iff r_col·w ≤ 0 and w ≠ 0, i.e. iff ê·w ≥ 0: A must move towards +ê (towards B)
at least as fast as B does. With θ_A = θ_col + α and θ_B = θ_col + β,

    ê·w = |V_A| cos α − |V_B| cos β,

and Table 1 gives α ∈ [−90°, 90°] (cos α ≥ 0: A heads into B's half-plane) and
β ∈ [90°, 270°] (cos β ≤ 0: B heads into A's half-plane), so ê·w ≥ 0 for every sample: the
reading "A at −P_AB/2" is the right one (with A at +P_AB/2 every pair would be diverging at
t_col). Equality ê·w = 0 needs both headings on their range boundary:
* w ⊥ ê, w ≠ 0 (e.g. α = 90°, β = 270°): a tangential graze, d(t) > d_col for t ≠ t_col and
  d(t_col) = d_col. Valid; the detector counts touching as a collision (encounter.py).
* w = 0 (α = β = 90°, or α = −90° and β = 270°, with equal speeds): d(t) ≡ d_col, no approach
  at all. Not a collision scenario. From the LHS it cannot occur (its values are in (0, 1], so
  α = −90° and β = 90° are never drawn); through :func:`encounters_from_inputs` it raises.
Every constructed set is checked with :func:`trace_ocp.encounter.detect_batch`: each pair must be
outside d_col at t = 0 and be detected with |t_col − its row's t_col| ≤ ``T_COL_CHECK_TOL_S``
(on a detection horizon that covers the latest row, :meth:`TraceConfig.for_t_col`), which is
exactly "reaches d_col at t_col and is farther before". A pair failing it raises, it is never
dropped. Near-grazing pairs make t_col ill-conditioned (~rounding / closing speed), hence the
check's tolerance is looser than what the tests measure (~1e-12 s).

Designation (§3.3.2, §3.5.2)
----------------------------
The sampled labels do not always satisfy the designation rule: with headings θ_col + α and
θ_col + β the rotation from B's heading to A's is α − β + 360° ∈ [0°, 360°], which is in
(0°, 180°] iff β − α ≥ 180°, about half the samples. The others have a reflex relative angle
and are relabelled ("swapping the names", §3.5.2): A and B exchange their states, and the
descriptive angles are re-expressed for the new labels, θ_col' = θ_col + 180° (mod 360°),
θ_A' = θ_col' + (β − 180°), θ_B' = θ_col' + (α + 180°), which again satisfy Table 1 (A at
−P_AB/2). The rule is :func:`trace_ocp.encounter.designate_batch`, including its exact-tie
break, so the stored arrays are in designation order (index A first) and ``swapped`` tells which
samples were relabelled. The states (positions and velocities) are exchanged, not recomputed,
so :func:`designate_batch` on the stored arrays returns A for every sample, bit for bit; the
angle arrays agree with the states to rounding (~1e-13°). ``lhs_unit`` keeps the raw LHS points
in the sampled labelling, which is where the Latin stratification holds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, DOE_T_COL_MAX_S, TraceConfig
from trace_ocp.encounter import approach_angle_deg, designate_batch, detect_batch
from trace_ocp.jitcache import tolerate_cache_write_errors
from trace_ocp.maneuvers.waypoints import t2_bounds

# The kernels compile (and write numba's cache) at their first call: a full disk must not
# turn that cache write into a traceback (trace_ocp.jitcache).
tolerate_cache_write_errors()

# LHS optimizer (module docstring): the Latin-preserving one of scipy's two choices.
LHS_OPTIMIZATION = "random-cd"
# Tolerance of the construction self-check on the detected t_col (s). Numerical: the tests
# measure ~1e-12 s; this only has to reject a wrong reading, never a near-grazing valid pair.
T_COL_CHECK_TOL_S = 1e-6
N_INPUTS = 5  # (θ_col, θ_A, θ_B, |V_A|, |V_B|), Table 1
T_COL_INPUT = N_INPUTS  # the sixth LHS column, the first-sight t_col, with a t_col range
# scipy's random-cd settings (scipy.stats.qmc: n_iters, n_nochange); _random_cd reproduces it.
LHS_CD_MAX_SWAPS = 10_000
LHS_CD_STALL = 100
# The largest DoE sample_encounters serves (module docstring, "Scale"): its O(n²) start
# discrepancy takes most of the ~25 s there.
MAX_ENCOUNTERS = 50_000


@dataclass(frozen=True, eq=False)
class EncounterSet:
    """n two-UAV collision scenarios in designation order (UAV-A first), 2-D, at t1 = 0.

    Arrays are read-only. ``p_*``/``v_*`` have shape (n, 2) (m, m/s); the rest (n,).
    ``theta_col_deg`` ∈ [0, 360) is the angle of P_AB = P_B − P_A at t_col; ``theta_a_deg`` and
    ``theta_b_deg`` are the headings in the Table 1 form θ_col + offset (not wrapped);
    ``approach_angle_deg`` is eq. 1; ``closing_speed_mps`` = −ḋ(t_col) ≥ 0 up to rounding
    (0: tangential graze); ``swapped`` marks samples relabelled by the designation rule;
    ``tie_broken`` marks designations decided by the exact-tie rule; ``lhs_unit`` (n, 5) holds
    the inputs in the sampled labelling scaled to the unit cube (for :func:`sample_encounters`,
    the LHS points themselves; (n, 6) with a first-sight range, t_col last). ``seed`` is None
    for sets built by :func:`encounters_from_inputs`. ``row_t_col_s`` (n,) is each pair's time
    from t1 = 0 to d_col (its first-sight time to collision); ``t_col_range_s`` the (lo, hi)
    it was drawn from, (t_col, t_col) for the fixed DoE, where :attr:`t_col_s` is that float.
    """

    p_a: np.ndarray
    v_a: np.ndarray
    p_b: np.ndarray
    v_b: np.ndarray
    theta_col_deg: np.ndarray
    theta_a_deg: np.ndarray
    theta_b_deg: np.ndarray
    speed_a_mps: np.ndarray
    speed_b_mps: np.ndarray
    approach_angle_deg: np.ndarray
    closing_speed_mps: np.ndarray
    swapped: np.ndarray
    tie_broken: np.ndarray
    lhs_unit: np.ndarray
    row_t_col_s: np.ndarray
    seed: int | None
    t_col_range_s: tuple[float, float]
    d_col_m: float

    def __post_init__(self) -> None:
        for name in _ARRAY_FIELDS:
            getattr(self, name).flags.writeable = False

    def __len__(self) -> int:
        return int(self.p_a.shape[0])

    @property
    def t_col_s(self) -> float:
        """The DoE's one t_col (s), for a set without a first-sight range (``lo == hi``);
        ``ValueError`` when the rows' t_col varies (read :attr:`row_t_col_s` then)."""
        lo, hi = self.t_col_range_s
        if lo != hi:
            raise ValueError(f"t_col_s: the rows' t_col varies over t_col_range_s = "
                             f"({lo}, {hi}) s; read row_t_col_s")
        return lo

    def model_inputs(self) -> np.ndarray:
        """(n, 8) array (P_A, V_A, P_B, V_B): the 8 model inputs of §3.5.1–3.5.2."""
        return np.concatenate([self.p_a, self.v_a, self.p_b, self.v_b], axis=1)

    def subset(self, indices: object) -> EncounterSet:
        """The scenarios at ``indices`` (e.g. a train/test split); ``lhs_unit`` rows follow,
        but a subset is no longer a Latin hypercube."""
        idx = np.asarray(indices)
        if idx.dtype == bool or not np.issubdtype(idx.dtype, np.integer) or idx.ndim != 1:
            raise ValueError("indices: must be a 1-D array of integers")
        if idx.size and (idx.min() < -len(self) or idx.max() >= len(self)):
            raise ValueError(f"indices: out of range for {len(self)} scenarios")
        parts = {name: np.array(getattr(self, name)[idx]) for name in _ARRAY_FIELDS}
        return EncounterSet(**parts, seed=self.seed, t_col_range_s=self.t_col_range_s,
                            d_col_m=self.d_col_m)


_ARRAY_FIELDS = ("p_a", "v_a", "p_b", "v_b", "theta_col_deg", "theta_a_deg", "theta_b_deg",
                 "speed_a_mps", "speed_b_mps", "approach_angle_deg", "closing_speed_mps",
                 "swapped", "tie_broken", "lhs_unit", "row_t_col_s")


def _int_arg(name: str, value: object, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name}: must be an integer, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name}: must be >= {minimum}, got {value!r}")
    return int(value)


def _column(name: str, value: object) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: must be an array of numbers ({exc})") from None
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name}: must be a non-empty 1-D array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite (no NaN or inf)")
    return arr


def _check_range(name: str, ok: np.ndarray, what: str) -> None:
    if not np.all(ok):
        i = int(np.flatnonzero(~ok)[0])
        raise ValueError(f"{name}: must lie in {what} (Table 1); sample {i} does not")


def _heading(angle_deg: np.ndarray, speed: np.ndarray) -> np.ndarray:
    rad = np.deg2rad(angle_deg)
    return speed[:, None] * np.stack([np.cos(rad), np.sin(rad)], axis=1)  # eqs. 9–10


def check_t_col_range(t_col_range_s: object, config: TraceConfig = DEFAULT_CONFIG, *,
                      name: str = "t_col_range_s") -> tuple[float, float]:
    """The first-sight range (lo, hi) in s, validated (module docstring, "Sampling").

    None is the fixed DoE, (``config.t_col_doe_s``, ``config.t_col_doe_s``), not checked
    further (the config is). Otherwise two finite numbers with lo ≤ hi ≤
    :data:`~trace_ocp.config.DOE_T_COL_MAX_S`, and lo must leave a maneuver window of
    positive length: :func:`trace_ocp.maneuvers.waypoints.t2_bounds` on the horizon of
    :meth:`TraceConfig.for_t_col`, i.e. μ·lo > t2_min (lo > 0.17 s with Table 2's values).
    ``ValueError`` naming ``name`` (the CLI passes its flag).
    """
    if t_col_range_s is None:
        return float(config.t_col_doe_s), float(config.t_col_doe_s)
    if isinstance(t_col_range_s, (str, bytes)) or not hasattr(t_col_range_s, "__len__") \
            or len(t_col_range_s) != 2:
        raise ValueError(f"{name}: must be two times (lo, hi) in s, got {t_col_range_s!r}")
    values = []
    for x in t_col_range_s:
        if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)) \
                or not np.isfinite(x):
            raise ValueError(f"{name}: must be two finite times (lo, hi) in s, got "
                             f"{list(t_col_range_s)!r}")
        values.append(float(x))
    lo, hi = values
    if lo > hi:
        raise ValueError(f"{name}: lo must be <= hi, got ({lo}, {hi})")
    if hi > DOE_T_COL_MAX_S:
        raise ValueError(f"{name}: at most {DOE_T_COL_MAX_S} s (trace_ocp.config."
                         f"DOE_T_COL_MAX_S), got hi = {hi}")
    for label, t_col in (("lo", lo), ("hi", hi)):
        try:
            t2_lo, t2_hi = t2_bounds(t_col, config.for_t_col(t_col))
        except ValueError:  # t_col <= 0, or mu * t_col < t2_min
            t2_lo, t2_hi = 0.0, -1.0
        if not t2_hi > t2_lo:
            raise ValueError(f"{name}: {label} = {t_col} s leaves no maneuver window (t2 <= "
                             f"mu * t_col must exceed t2_min = {config.t2_min_s} s: t_col > "
                             f"{config.t2_min_s / config.mu:.4g} s)")
    return lo, hi


def _construct(theta_col: np.ndarray, theta_a: np.ndarray, theta_b: np.ndarray,
               speed_a: np.ndarray, speed_b: np.ndarray, lhs_unit: np.ndarray,
               seed: int | None, config: TraceConfig, t_col: np.ndarray,
               t_col_range_s: tuple[float, float]) -> EncounterSet:
    """Eqs. 5–10 with each row's ``t_col`` (n,), then the designation relabelling and the
    self-check (module docstring)."""
    d_col = config.d_col_m
    rad_col = np.deg2rad(theta_col)
    e = np.stack([np.cos(rad_col), np.sin(rad_col)], axis=1)
    v_a, v_b = _heading(theta_a, speed_a), _heading(theta_b, speed_b)
    p_a = -0.5 * d_col * e - v_a * t_col[:, None]  # eqs. 5, 7
    p_b = 0.5 * d_col * e - v_b * t_col[:, None]  # eqs. 6, 8

    des = designate_batch(p_a, v_a, p_b, v_b)
    sw = des.swapped
    # Relabel reflex samples by exchanging the states (§3.5.2); angles re-expressed to match.
    alpha, beta = theta_a - theta_col, theta_b - theta_col
    theta_col_d = np.where(sw, np.mod(theta_col + 180.0, 360.0), theta_col)
    theta_a_d = np.where(sw, theta_col_d + (beta - 180.0), theta_a)
    theta_b_d = np.where(sw, theta_col_d + (alpha + 180.0), theta_b)
    s = sw[:, None]
    p_a, p_b = np.where(s, p_b, p_a), np.where(s, p_a, p_b)
    v_a, v_b = np.where(s, v_b, v_a), np.where(s, v_a, v_b)
    speed_a, speed_b = np.where(sw, speed_b, speed_a), np.where(sw, speed_a, speed_b)

    # Detected on the horizon of the latest row, so that every row's collision is inside it.
    horizon_s = config.for_t_col(float(np.max(t_col))).horizon_s
    det = detect_batch(p_a, v_a, p_b, v_b, config=config, horizon_s=horizon_s)
    outside_at_0 = np.sqrt(np.sum((p_a - p_b) ** 2, axis=1)) > d_col
    ok = det.collision & outside_at_0 & (np.abs(det.t_col - t_col) <= T_COL_CHECK_TOL_S)
    if not np.all(ok):
        i = int(np.flatnonzero(~ok)[0])
        raise ValueError(
            f"theta_a_deg, theta_b_deg, speed_a_mps, speed_b_mps: sample {i} does not close to "
            f"d_col at t_col = {t_col[i]} s from farther away (detected {det[i]}); within Table 1 "
            "this happens only on the degenerate boundary w = V_A - V_B ~ 0 (equal headings on "
            "the range boundary and equal speeds), where the separation stays ~ d_col")
    rad_col_d = np.deg2rad(theta_col_d)
    e_d = np.stack([np.cos(rad_col_d), np.sin(rad_col_d)], axis=1)
    closing = np.sum(e_d * (v_a - v_b), axis=1)
    return EncounterSet(
        p_a=p_a, v_a=v_a, p_b=p_b, v_b=v_b, theta_col_deg=theta_col_d, theta_a_deg=theta_a_d,
        theta_b_deg=theta_b_d, speed_a_mps=speed_a, speed_b_mps=speed_b,
        approach_angle_deg=np.asarray(approach_angle_deg(v_a, v_b)),
        closing_speed_mps=closing, swapped=sw.copy(), tie_broken=des.tie_broken.copy(),
        lhs_unit=lhs_unit, row_t_col_s=np.array(t_col, dtype=float), seed=seed,
        t_col_range_s=t_col_range_s, d_col_m=float(d_col))


def encounters_from_inputs(theta_col_deg: object, theta_a_deg: object, theta_b_deg: object,
                           speed_a_mps: object, speed_b_mps: object, *,
                           config: TraceConfig = DEFAULT_CONFIG) -> EncounterSet:
    """Scenarios from given Table 1 inputs (eqs. 5–10), in the labelling of the inputs.

    The inputs must lie in the Table 1 ranges (boundaries included); the result is relabelled
    into designation order like :func:`sample_encounters`. ``lhs_unit`` is the inputs scaled to
    the unit cube and ``seed`` is None.
    """
    if not isinstance(config, TraceConfig):
        raise ValueError(f"config: must be a TraceConfig, got {type(config).__name__}")
    names = ("theta_col_deg", "theta_a_deg", "theta_b_deg", "speed_a_mps", "speed_b_mps")
    cols = [_column(n, x) for n, x in zip(names, (theta_col_deg, theta_a_deg, theta_b_deg,
                                                  speed_a_mps, speed_b_mps), strict=True)]
    for n, c in zip(names[1:], cols[1:], strict=True):
        if c.shape != cols[0].shape:
            raise ValueError(f"{n}: length {c.size} does not match theta_col_deg ({cols[0].size})")
    th_col, th_a, th_b, s_a, s_b = cols
    v_lo, v_hi = config.doe_speed_min_mps, config.v_max_mps
    _check_range("theta_col_deg", (th_col >= 0.0) & (th_col < 360.0), "[0, 360)")
    _check_range("theta_a_deg", (th_a >= th_col - 90.0) & (th_a <= th_col + 90.0),
                 "[theta_col - 90, theta_col + 90]")
    _check_range("theta_b_deg", (th_b >= th_col + 90.0) & (th_b <= th_col + 270.0),
                 "[theta_col + 90, theta_col + 270]")
    for n, s in (("speed_a_mps", s_a), ("speed_b_mps", s_b)):
        _check_range(n, (s >= v_lo) & (s <= v_hi), f"[{v_lo}, {v_hi}]")
    span_v = v_hi - v_lo
    unit = np.stack([th_col / 360.0, (th_a - th_col + 90.0) / 180.0,
                     (th_b - th_col - 90.0) / 180.0, (s_a - v_lo) / span_v,
                     (s_b - v_lo) / span_v], axis=1)
    t_col = float(config.t_col_doe_s)
    return _construct(th_col, th_a, th_b, s_a, s_b, unit, None, config,
                      np.full(th_col.size, t_col), (t_col, t_col))


@numba.njit(cache=True)
def _swap_sum(z: np.ndarray, a: np.ndarray, i1: int, i2: int, k: int
              ) -> float:  # pragma: no cover - compiled
    """Σ_{j ∉ {i1, i2}} of the cross terms of scipy's ``_perturb_discrepancy`` (Jin et al.
    2005, eqs. 19, 22–24), summed left to right as scipy's builtin ``sum`` does."""
    n, d = z.shape
    inv_n2 = 1.0 / n ** 2.0
    a1k, a2k = abs(z[i1, k]), abs(z[i2, k])
    total = 0.0
    first = True
    for j in range(n):
        p1 = 1.0
        p2 = 1.0
        for m in range(d):
            p1 *= 0.5 * (2.0 + a[i1, m] + a[j, m] - abs(z[i1, m] - z[j, m]))
            p2 *= 0.5 * (2.0 + a[i2, m] + a[j, m] - abs(z[i2, m] - z[j, m]))
        c1 = inv_n2 * p1
        c2 = inv_n2 * p2
        gamma = ((2 + a2k + a[j, k] - abs(z[i2, k] - z[j, k]))
                 / (2 + a1k + a[j, k] - abs(z[i1, k] - z[j, k])))
        term = gamma * c1 - c1 + c2 / gamma - c2
        if j != i1 and j != i2:
            if first:
                total = term
                first = False
            else:
                total += term
    return total


def _perturbed_discrepancy(z: np.ndarray, a: np.ndarray, i1: int, i2: int, k: int,
                           disc: float) -> float:
    """Centered discrepancy after swapping ``sample[i1, k]`` and ``sample[i2, k]``
    (``z = sample − 0.5``, ``a = |z|``): scipy's ``_perturb_discrepancy``, same operations."""
    n = z.shape[0]
    z1, z2, a1, a2 = z[i1, :], z[i2, :], a[i1, :], a[i2, :]
    c_i1i1 = (1. / n ** 2 * np.prod(1 + a1) - 2. / n * np.prod(1. + 0.5 * a1 - 0.5 * z1 ** 2))
    c_i2i2 = (1. / n ** 2 * np.prod(1 + a2) - 2. / n * np.prod(1. + 0.5 * a2 - 0.5 * z2 ** 2))
    alpha = (1 + abs(z[i2, k])) / (1 + abs(z[i1, k]))
    beta = (2 - abs(z[i2, k])) / (2 - abs(z[i1, k]))
    g_i1, g_i2 = np.prod(1. + a1), np.prod(1. + a2)
    h_i1 = np.prod(1. + 0.5 * a1 - 0.5 * (z1 ** 2))
    h_i2 = np.prod(1. + 0.5 * a2 - 0.5 * (z2 ** 2))
    c_p_i1i1 = ((g_i1 * alpha) / (n ** 2) - 2. * alpha * beta * h_i1 / n)
    c_p_i2i2 = ((g_i2 / ((n ** 2) * alpha)) - (2. * h_i2 / (n * alpha * beta)))
    cross = _swap_sum(z, a, i1, i2, k) if n > 2 else 0
    return disc + c_p_i1i1 - c_i1i1 + c_p_i2i2 - c_i2i2 + 2 * cross


def _random_cd(sample: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """scipy's "random-cd" LHS optimization (``scipy.stats.qmc._random_cd``): random coordinate
    swaps kept when they lower the centered discrepancy, at most :data:`LHS_CD_MAX_SWAPS`,
    stopping after :data:`LHS_CD_STALL` in a row without improvement; Latin-preserving. Same
    draws from ``rng``, same arithmetic, compiled inner sum (module docstring, "Scale")."""
    from scipy.stats import qmc

    n, d = sample.shape
    if d <= 1 or n <= 1:
        return sample
    best = qmc.discrepancy(sample)
    z = sample - 0.5
    a = np.abs(z)
    stall = swaps = 0
    while stall < LHS_CD_STALL and swaps < LHS_CD_MAX_SWAPS:
        swaps += 1
        k = int(rng.integers(0, d - 1, dtype=np.int64, endpoint=True))
        i1 = int(rng.integers(0, n - 1, dtype=np.int64, endpoint=True))
        i2 = int(rng.integers(0, n - 1, dtype=np.int64, endpoint=True))
        disc = _perturbed_discrepancy(z, a, i1, i2, k, best)
        if disc < best:
            for arr in (sample, z, a):
                arr[i1, k], arr[i2, k] = arr[i2, k], arr[i1, k]
            best = disc
            stall = 0
        else:
            stall += 1
    return sample


def optimized_lhs(n: int, seed: int, n_inputs: int = N_INPUTS) -> np.ndarray:
    """The (n, ``n_inputs``) optimized Latin hypercube of :func:`sample_encounters` in the unit
    cube (5 inputs, or 6 with a first-sight range):
    ``scipy.stats.qmc.LatinHypercube(n_inputs, scramble=True, optimization="random-cd",
    rng=default_rng(seed)).random(n)``, bit for bit, with the swaps of :func:`_random_cd`."""
    from scipy.stats import qmc

    engine = qmc.LatinHypercube(n_inputs, scramble=True, optimization=None,
                                rng=np.random.default_rng(seed))
    # The engine draws from its own child of the generator (scipy spawns one); the optimizer
    # continues on that child, as scipy's does.
    return _random_cd(engine.random(n), engine.rng)


def sample_encounters(n: int, seed: int, config: TraceConfig = DEFAULT_CONFIG, *,
                      t_col_range_s: tuple[float, float] | None = None) -> EncounterSet:
    """n collision scenarios from an optimized Latin hypercube over Table 1 (§3.2, eqs. 5–10).

    Reproducible per ``seed`` (a non-negative integer). The result is in designation order
    (module docstring); each pair reaches d_col exactly at its row's t_col
    (:attr:`EncounterSet.row_t_col_s`) and is farther apart before. ``t_col_range_s``: None
    or (lo, lo) is the fixed t_col of §3.2 (``config.t_col_doe_s``, or lo), the 5-D LHS bit
    for bit; (lo, hi) with lo < hi draws t_col as a sixth LHS input
    (:func:`check_t_col_range`). Table 3's DoE is ``config.doe_n_train + config.doe_n_test``
    = 4271 scenarios (about 1 s of LHS optimization); ``n`` is at most
    :data:`MAX_ENCOUNTERS`.
    """
    n = _int_arg("n", n, 1)
    if n > MAX_ENCOUNTERS:
        raise ValueError(f"n: at most {MAX_ENCOUNTERS} encounters are served (the optimized "
                         f"Latin hypercube's start costs O(n^2), ~25 s there), got {n}")
    seed = _int_arg("seed", seed, 0)
    if not isinstance(config, TraceConfig):
        raise ValueError(f"config: must be a TraceConfig, got {type(config).__name__}")
    lo, hi = check_t_col_range(t_col_range_s, config)
    u = optimized_lhs(n, seed, N_INPUTS if lo == hi else N_INPUTS + 1)
    v_lo, v_hi = config.doe_speed_min_mps, config.v_max_mps
    theta_col = np.mod(360.0 * u[:, 0], 360.0)
    theta_a = theta_col + (-90.0 + 180.0 * u[:, 1])
    theta_b = theta_col + (90.0 + 180.0 * u[:, 2])
    # The clips only absorb rounding of the affine maps at u = 1.
    speeds = np.clip(v_lo + (v_hi - v_lo) * u[:, 3:5], v_lo, v_hi)
    t_col = (np.full(n, lo) if lo == hi
             else np.clip(lo + (hi - lo) * u[:, T_COL_INPUT], lo, hi))
    try:
        return _construct(theta_col, theta_a, theta_b, speeds[:, 0], speeds[:, 1], u, seed,
                          config, t_col, (lo, hi))
    except ValueError as exc:  # cannot happen for LHS draws (module docstring); never silent
        raise RuntimeError(f"seed {seed}: {exc}") from exc
