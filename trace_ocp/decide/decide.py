"""The online decision of one UAV, from its own view (paper Fig. 3, §2.2, §3.5).

Each UAV runs this on its own, with no message exchanged: it knows its own state exactly and
sees the other's state (as sensed, possibly noisy), and computes

    detection (eqs. 2–4) → designation A/B (§3.3.2, §3.5.2) → features → strategy (SC or DC,
    or AC with three-strategy models) and attributes t2, δV, φ or ψ (the learned models,
    §3.5) → waypoints of both UAVs (eq. 20, the reciprocal rules of eqs. 11–12 and 16) → the
    minimum-snap trajectory of its own UAV
    (eqs. 22–23), which its position controller then tracks.

The bump (BP, models whose ``strategies`` hold "BP"). BP is not a waypoint strategy: a BP row
has no waypoints and no minimum-snap trajectory. The models give its four parameters
(t_peak, t_end, lateral, σ: :data:`trace_ocp.maneuvers.bump.PARAM_NAMES`), and the UAV flies its own
offset of the minimum-snap bump (:mod:`trace_ocp.maneuvers.bump`, docs/maneuvers.md),

    p_ref(t) = p + v·t + Δ_own·β(t),   Δ_own = share_own · lateral · n̂_own,

with n̂ from :func:`trace_ocp.maneuvers.bump.offset_directions` and the share rule
(:func:`trace_ocp.maneuvers.bump.uav_share`: A σ, B 1 − σ), both evaluated on the
designation-ordered
pair lifted to 3-D, and β from :func:`trace_ocp.maneuvers.bump.bump_profiles` starting at
t2 = :func:`trace_ocp.maneuvers.bump.bump_bounds`' start. The reference is
:func:`trace_ocp.maneuvers.bump.offset_path`, the very function the campaign's
:func:`trace_ocp.sim.bump.fly_bump` flies, so the data set's BP optimum flown here is the
campaign's flight bit for bit.

Reciprocity. Everything after the designation is computed from the *designation-ordered* pair
(UAV-A first), which the two UAVs form identically from the unordered pair of states: detection
is evaluated as A against B (not own against other), the models see (A, B), and the reciprocal
sign rules of :func:`trace_ocp.maneuvers.waypoints.plan` (which UAV speeds up in SC) are functions
of
that ordered pair. With equal views, both UAVs therefore compute bit-identical strategy,
attributes and waypoints and take complementary roles; each keeps its own row.

Altitude change. Models that can choose AC (``models.strategies`` holds "AC") decide on 3-D
states: planar views are lifted to a level 3-D encounter (:func:`trace_ocp.scenario.lift_states`,
the campaign's lift of the DoE) before anything else, so AC climbs UAV-A and descends UAV-B
(eqs. 26–28) and every row of the batch, whatever its strategy, is 3-D. The lift appends an
exact z and a zero vertical speed, so the two views stay bit-identical.

No maneuver. A UAV that predicts no collision within the horizon keeps its straight path. One
that predicts a collision too early or too late for a maneuver window (t2_bounds: μ·t_col <
t2_min, or the maneuver would end after t5) keeps its straight path too and says why; the DoE's
encounters (t_col = 5 s) always have a window.

This module computes the decision from the config, detection, the models, the maneuvers and
minimum snap only, with the policy (:mod:`trace_ocp.decide.policy`) and the bump rows
(:mod:`trace_ocp.decide.bump_rows`); :func:`fly_decisions` (the executed check) and the bump's
offsets (:mod:`trace_ocp.maneuvers.bump` flies, so it imports the simulator) load it lazily.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from trace_ocp.config import DEFAULT_BUMP_SETTINGS, DEFAULT_CONFIG, BumpSettings, TraceConfig
from trace_ocp.dataset import BUMP, LABEL_CODES
from trace_ocp.decide.bump_rows import BUMP_PARAMS, N_BUMP_PARAMS, bump_plans, bump_prediction
from trace_ocp.decide.policy import (
    DEFAULT_POLICY,
    PAPER_POLICY,
    POLICIES,
    ROBUST_POLICY,
    DecisionPolicy,
)
from trace_ocp.encounter import Detection, DetectionBatch, designate_batch, detect_batch
from trace_ocp.envelope import check_positions, check_velocities
from trace_ocp.maneuvers.waypoints import ATTRIBUTE_NAME, Strategy, plan, t2_bounds
from trace_ocp.minsnap import MinSnapBatch, MinSnapTrajectory, minimum_snap_batch
from trace_ocp.scenario import lift_states

if TYPE_CHECKING:
    from trace_ocp.maneuvers.bump import BumpParams

# The decision's names, with those of the policy (decide/policy.py) and of the bump rows
# (decide/bump_rows.py) at their historical path trace_ocp.decide.decide.X.
__all__ = [
    "BP_CODE",
    "BUMP_PARAMS",
    "CODE_NAME",
    "CODE_STRATEGY",
    "DEFAULT_POLICY",
    "NO_MANEUVER",
    "N_BUMP_PARAMS",
    "N_KNOTS",
    "PAPER_POLICY",
    "POLICIES",
    "ROBUST_POLICY",
    "ROLES",
    "SPACE_DIM",
    "Decision",
    "DecisionBatch",
    "DecisionModel",
    "DecisionPolicy",
    "bump_prediction",
    "decide",
    "decide_batch",
    "decide_both",
    "decides_in_3d",
    "fly_decisions",
]

# Strategy code of a UAV that keeps its straight path (no collision, or no maneuver window).
NO_MANEUVER = -1
# The waypoint strategies' codes (the bump, BP, is not a waypoint strategy).
CODE_STRATEGY = {code: Strategy(name) for name, code in LABEL_CODES.items()
                 if name in Strategy.__members__}
# The bump's code: no maneuvers.Strategy member, decided and flown by its own branch.
BP_CODE = LABEL_CODES[BUMP]
# The name of every strategy a decision can hold (the waypoint strategies and the bump).
CODE_NAME = {**{code: s.value for code, s in CODE_STRATEGY.items()}, BP_CODE: BUMP}
ROLES = ("A", "B")
N_KNOTS = 5  # t1…t5 (eq. 20)
# Bump offsets are 3-D (trace_ocp.maneuvers.bump.offset_directions lifts planar states with z = 0).
SPACE_DIM = 3


class DecisionModel(Protocol):
    """What the pipeline needs from the learned models (:class:`trace_ocp.learn.DecisionModels`).

    ``predict`` takes designation-ordered states (N, 2, dim) and t_col (N,) and returns an
    object with (N,) arrays ``strategy`` (codes of :data:`trace_ocp.dataset.LABEL_CODES`),
    ``t2_s`` and ``attribute`` (SI: δV in m/s for SC, φ in rad for DC, ψ in rad for AC),
    within their bounds. ``strategies`` (optional, default SC/DC) names the strategies it can
    choose; with AC the decision is made on lifted 3-D states. With BP, ``bp_params``
    ((N, 4), physical, :data:`trace_ocp.maneuvers.bump.PARAM_NAMES` order, inside the box of
    :func:`trace_ocp.maneuvers.bump.bump_bounds`) holds the bump of the BP rows (read there only).
    The :class:`DecisionPolicy` rules that replace SC by DC also read ``p_dc`` (the
    classifier's probability of DC) and the DC maneuver ``dc_t2_s`` and ``dc_phi_rad``.
    """

    def predict(self, positions_m: np.ndarray, velocities_mps: np.ndarray,
                t_col_s: np.ndarray) -> Any: ...






def _states(name: str, value: object) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be an array of numbers") from None
    if arr.ndim != 2 or arr.shape[1] not in (2, 3):
        raise ValueError(f"{name}: must have shape (n, 2) or (n, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite (no NaN or inf)")
    return arr


@dataclass(frozen=True)
class Decision:
    """One UAV's decision (one row of a :class:`DecisionBatch`); attributes in SI units.

    ``strategy`` is the waypoint strategy (SC, DC, AC); None when the UAV keeps its straight
    path (``note`` says why) and for the bump. :attr:`strategy_name` names every case ("SC",
    "DC", "AC", "BP", None). Waypoints, knot times and ``trajectory`` (the own UAV's minimum
    snap) are None without a waypoint strategy. ``t3_s`` is the maneuver's pivot time (t_col,
    see :class:`DecisionPolicy`).

    The bump (BP): ``bump_params`` (:class:`trace_ocp.maneuvers.bump.BumpParams`), ``bump_share``
    (the
    own UAV's share of the lateral offset: σ for UAV-A, 1 − σ for UAV-B), ``bump_offset_m``
    (the own offset Δ, (3,)) and ``other_bump_offset_m`` (the other UAV's, as this UAV planned
    it); ``t2_s`` is the bump's start and ``attribute`` its lateral offset (m). None otherwise.
    """

    role: str
    tie_broken: bool
    detection: Detection
    t3_s: float | None
    strategy: Strategy | None
    t2_s: float | None
    attribute: float | None
    times_s: np.ndarray | None
    waypoints_m: np.ndarray | None
    other_waypoints_m: np.ndarray | None
    trajectory: MinSnapTrajectory | None
    note: str
    bump_params: BumpParams | None = None
    bump_share: float | None = None
    bump_offset_m: np.ndarray | None = None
    other_bump_offset_m: np.ndarray | None = None

    @property
    def strategy_name(self) -> str | None:
        """'SC', 'DC', 'AC', 'BP', or None for no maneuver."""
        if self.bump_params is not None:
            return CODE_NAME[BP_CODE]
        return None if self.strategy is None else self.strategy.value

    def to_dict(self) -> dict:
        """JSON-ready: role, detection, strategy, attribute (SI, and degrees for angles), the
        waypoints of both UAVs as this UAV planned them, and its own minimum-snap trajectory
        (``minimum_snap``: knot ``times_s`` and ``coefficients`` [segment][power][axis] of the
        7th-degree polynomials in the normalized time τ = (t − t_i)/(t_{i+1} − t_i), eq. 22).
        The bump instead: its start ``t2_s``, ``t_peak_s``, ``t_end_s``, ``lateral_m``,
        ``split``, the own ``share``, and the own and the other UAV's offsets Δ (m)."""
        out: dict[str, Any] = {"role": self.role, "tie_broken": self.tie_broken,
                               "detection": self.detection.to_dict(), "t3_s": self.t3_s,
                               "strategy": self.strategy_name, "note": self.note}
        if self.bump_params is not None:
            return out | {"t2_s": self.t2_s, **self.bump_params.to_dict(),
                          "share": self.bump_share, "offset_m": self.bump_offset_m.tolist(),
                          "other_offset_m": self.other_bump_offset_m.tolist()}
        if self.strategy is None:
            return out
        name = ATTRIBUTE_NAME[self.strategy]
        out |= {"t2_s": self.t2_s, name: self.attribute}
        if name.endswith("_rad"):
            out[name.removesuffix("_rad") + "_deg"] = float(np.rad2deg(self.attribute))
        out |= {"times_s": self.times_s.tolist(), "waypoints_m": self.waypoints_m.tolist(),
                "other_waypoints_m": self.other_waypoints_m.tolist(),
                "minimum_snap": {"times_s": self.trajectory.times.tolist(),
                                 "coefficients": self.trajectory.coefficients.tolist(),
                                 "residual": float(self.trajectory.residual)}}
        return out


@dataclass(frozen=True, eq=False)
class DecisionBatch:
    """The decisions of N UAVs, each from its own view; arrays have a leading axis N.

    ``own_*`` are the deciding UAVs' own states (N, dim); ``own_is_a`` its role (True = UAV-A).
    ``detection`` is eq. 4 for A against B as this UAV sees the pair; ``t3_s`` the maneuver's
    pivot time (NaN without a maneuver). ``strategy`` holds the codes of
    :data:`trace_ocp.dataset.LABEL_CODES` or :data:`NO_MANEUVER`; ``t2_s``, ``attribute``,
    ``times_s`` (N, 5), ``waypoints_m`` and ``other_waypoints_m`` (N, 5, dim) are NaN where there
    is no maneuver (and on the bump rows). ``trajectories`` holds the minimum-snap trajectories
    of the waypoint rows only, in row order (:attr:`waypoint_rows` selects them).

    The bump rows (``strategy`` = :data:`BP_CODE`, :attr:`bumping`): ``bump_params`` (N, 4)
    (:data:`trace_ocp.maneuvers.bump.PARAM_NAMES`), ``bump_share`` (N,) the own share of the lateral
    offset, ``bump_offset_m`` and ``other_bump_offset_m`` (N, 3) the own and the other UAV's
    offsets Δ (3-D, as :func:`trace_ocp.maneuvers.bump.offset_directions` gives them, so the
    reference
    is the campaign's bit for bit); NaN on the other rows. ``t2_s`` holds the bump's start,
    ``attribute`` its lateral offset (m). Left out (None), they are NaN: a batch without bumps.
    """

    own_positions_m: np.ndarray
    own_velocities_mps: np.ndarray
    own_is_a: np.ndarray
    tie_broken: np.ndarray
    detection: DetectionBatch
    t3_s: np.ndarray
    strategy: np.ndarray
    t2_s: np.ndarray
    attribute: np.ndarray
    times_s: np.ndarray
    waypoints_m: np.ndarray
    other_waypoints_m: np.ndarray
    trajectories: MinSnapBatch | None
    notes: tuple[str, ...]
    bump_params: np.ndarray | None = None
    bump_share: np.ndarray | None = None
    bump_offset_m: np.ndarray | None = None
    other_bump_offset_m: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self)
        for name, shape in (("bump_params", (n, N_BUMP_PARAMS)), ("bump_share", (n,)),
                            ("bump_offset_m", (n, SPACE_DIM)),
                            ("other_bump_offset_m", (n, SPACE_DIM))):
            value = getattr(self, name)
            if value is None:
                object.__setattr__(self, name, np.full(shape, np.nan))
            elif np.shape(value) != shape:
                raise ValueError(f"{name}: expected shape {shape}, got {np.shape(value)}")
        if np.any(~np.isfinite(self.bump_params[self.bumping])):
            raise ValueError("bump_params: a bump row needs finite parameters")

    def __len__(self) -> int:
        return int(self.strategy.shape[0])

    @property
    def maneuvering(self) -> np.ndarray:
        """Rows that maneuver (a waypoint strategy or the bump)."""
        return self.strategy != NO_MANEUVER

    @property
    def bumping(self) -> np.ndarray:
        """Rows that fly the bump (BP)."""
        return self.strategy == BP_CODE

    @property
    def waypoint_rows(self) -> np.ndarray:
        """Rows with waypoints and a minimum-snap trajectory (SC, DC, AC)."""
        return self.maneuvering & ~self.bumping

    @property
    def roles(self) -> np.ndarray:
        """'A' or 'B' per row."""
        return np.where(self.own_is_a, ROLES[0], ROLES[1])

    def __getitem__(self, i: int) -> Decision:
        n = len(self)
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not -n <= i < n:
            raise IndexError(f"index: {i!r} out of range for {n} decisions")
        i = int(i) % n
        head = (str(self.roles[i]), bool(self.tie_broken[i]), self.detection[i])
        code = int(self.strategy[i])
        if code == NO_MANEUVER:
            return Decision(*head, None, None, None, None, None, None, None, None, self.notes[i])
        if code == BP_CODE:
            from trace_ocp.maneuvers.bump import BumpParams

            return Decision(*head, float(self.t3_s[i]), None, float(self.t2_s[i]),
                            float(self.attribute[i]), None, None, None, None, self.notes[i],
                            BumpParams.from_array(self.bump_params[i]),
                            float(self.bump_share[i]), self.bump_offset_m[i].copy(),
                            self.other_bump_offset_m[i].copy())
        k = int(np.count_nonzero(self.waypoint_rows[:i]))
        return Decision(*head, float(self.t3_s[i]), CODE_STRATEGY[code], float(self.t2_s[i]),
                        float(self.attribute[i]), self.times_s[i].copy(),
                        self.waypoints_m[i].copy(), self.other_waypoints_m[i].copy(),
                        self.trajectories[k], self.notes[i])

    def reference(self, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each own UAV's reference position, velocity, acceleration at ``times_s``, in 3-D:
        (N, T, 3) each; the straight path (eq. 2) where it does not maneuver, the minimum snap
        on the waypoint rows, and on the bump rows (p + v·t + Δ·β, v + Δ·β', Δ·β'') by
        :func:`trace_ocp.maneuvers.bump.offset_path` with
        :func:`trace_ocp.maneuvers.bump.bump_profiles`, row by
        row as the campaign's :func:`trace_ocp.sim.bump.fly_bump` evaluates one maneuver."""
        t = np.asarray(times_s, dtype=float)
        p0, v0 = self.own_positions_m, self.own_velocities_mps
        pos = p0[:, None, :] + v0[:, None, :] * t[None, :, None]
        vel = np.broadcast_to(v0[:, None, :], pos.shape).copy()
        acc = np.zeros_like(pos)
        if self.trajectories is not None:
            rows = self.waypoint_rows
            pos[rows], vel[rows], acc[rows] = self.trajectories.evaluate(t, (0, 1, 2))
        pad = [(0, 0), (0, 0), (0, SPACE_DIM - pos.shape[-1])]
        pos, vel, acc = np.pad(pos, pad), np.pad(vel, pad), np.pad(acc, pad)
        bumps = np.flatnonzero(self.bumping)
        if bumps.size:
            from trace_ocp.maneuvers.bump import bump_profiles, lift_planar, offset_path

            p3, v3 = lift_planar(p0), lift_planar(v0)
            for i in bumps:
                beta = [b[0][:, None] for b in
                        bump_profiles(t, float(self.t2_s[i]), self.bump_params[i:i + 1])]
                pos[i], vel[i], acc[i] = offset_path(t[:, None], p3[i], v3[i],
                                                     self.bump_offset_m[i], beta)
        return pos, vel, acc

    def take(self, rows: np.ndarray) -> DecisionBatch:
        """The decisions of ``rows`` (integer indices, any order), trajectories following."""
        rows = np.asarray(rows, dtype=np.intp)
        trajectories = None
        if self.trajectories is not None:
            k = (np.cumsum(self.waypoint_rows) - 1)[rows[self.waypoint_rows[rows]]]
            if k.size:
                t = self.trajectories
                trajectories = MinSnapBatch(t.times[k], t.coefficients[k], t.residuals[k])
        d = self.detection
        return DecisionBatch(
            self.own_positions_m[rows], self.own_velocities_mps[rows], self.own_is_a[rows],
            self.tie_broken[rows],
            DetectionBatch(d.collision[rows], d.t_col[rows], d.t_min[rows], d.d_min[rows]),
            self.t3_s[rows], self.strategy[rows], self.t2_s[rows], self.attribute[rows],
            self.times_s[rows], self.waypoints_m[rows], self.other_waypoints_m[rows],
            trajectories, tuple(self.notes[i] for i in rows), self.bump_params[rows],
            self.bump_share[rows], self.bump_offset_m[rows], self.other_bump_offset_m[rows])


def concat_decisions(batches: list[DecisionBatch]) -> DecisionBatch:
    """The decisions of ``batches`` one after the other (one state dimension: all planar or
    all 3-D), e.g. groups decided on their own horizons and merged."""
    if not batches:
        raise ValueError("batches: nothing to concatenate")
    dims = {b.own_positions_m.shape[-1] for b in batches}
    if len(dims) != 1:
        raise ValueError(f"batches: mixed state dimensions {sorted(dims)}")

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(b, name) for b in batches])

    def det(name: str) -> np.ndarray:
        return np.concatenate([getattr(b.detection, name) for b in batches])

    trajs = [b.trajectories for b in batches if b.trajectories is not None]
    trajectories = (MinSnapBatch(*(np.concatenate([getattr(t, k) for t in trajs])
                                   for k in ("times", "coefficients", "residuals")))
                    if trajs else None)
    return DecisionBatch(
        cat("own_positions_m"), cat("own_velocities_mps"), cat("own_is_a"), cat("tie_broken"),
        DetectionBatch(det("collision"), det("t_col"), det("t_min"), det("d_min")),
        cat("t3_s"), cat("strategy"), cat("t2_s"), cat("attribute"), cat("times_s"),
        cat("waypoints_m"), cat("other_waypoints_m"), trajectories,
        tuple(n for b in batches for n in b.notes), cat("bump_params"), cat("bump_share"),
        cat("bump_offset_m"), cat("other_bump_offset_m"))


def decides_in_3d(models: object) -> bool:
    """True when ``models`` can choose AC, which needs 3-D states (the module docstring)."""
    return Strategy.AC.value in tuple(getattr(models, "strategies", ()))


def _window(t3_s: float, config: TraceConfig) -> str:
    """'' when a maneuver pivoting on t3 fits in the horizon, else the reason it does not."""
    if not t3_s > 0.0:
        return "no maneuver window: the UAVs are already within d_col"
    try:
        t2_bounds(t3_s, config)
    except ValueError as exc:
        return "no maneuver window: " + str(exc).removeprefix("t_col_s: ")
    return ""


def _pairs(own_p: np.ndarray, own_v: np.ndarray, other_p: np.ndarray, other_v: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Designation (§3.3.2) and the designation-ordered pair (N, 2, dim): identical for the
    two UAVs when their views agree."""
    designation = designate_batch(own_p, own_v, other_p, other_v)
    own_is_a = designation.a_index == 0
    a_first = own_is_a[:, None]
    positions = np.stack([np.where(a_first, own_p, other_p), np.where(a_first, other_p, own_p)],
                         axis=1)
    velocities = np.stack([np.where(a_first, own_v, other_v), np.where(a_first, other_v, own_v)],
                          axis=1)
    return own_is_a, designation.tie_broken, positions, velocities


def _checked_states(own_positions_m: object, own_velocities_mps: object,
                    other_positions_m: object, other_velocities_mps: object,
                    config: TraceConfig) -> list[np.ndarray]:
    """The four (N, dim) state arrays, checked: numbers, one shape, finite, inside the physical
    envelope, every UAV moving (``ValueError`` naming the argument)."""
    names = ("own_positions_m", "own_velocities_mps", "other_positions_m",
             "other_velocities_mps")
    arrays = [_states(name, value) for name, value in zip(
        names, (own_positions_m, own_velocities_mps, other_positions_m, other_velocities_mps),
        strict=True)]
    for name, arr in zip(names[1:], arrays[1:], strict=True):
        if arr.shape != arrays[0].shape:
            raise ValueError(f"{name}: shape {arr.shape} does not match own_positions_m "
                             f"{arrays[0].shape}")
    # The physical envelope (trace_ocp.envelope); states here are sensed, so their speeds may
    # exceed V_max by the config's estimation margin.
    for name, arr in zip(names[::2], arrays[::2], strict=True):
        check_positions(name, arr, config)
    for name, arr in zip(names[1::2], arrays[1::2], strict=True):
        check_velocities(name, arr, config, moving=True,
                         speed_limit_mps=config.sensed_speed_limit_mps)
        if np.any(np.sum(arr * arr, axis=1) == 0.0):
            raise ValueError(f"{name}: every UAV needs a non-zero speed to define its path")
    return arrays


def _maneuver_rows(positions: np.ndarray, velocities: np.ndarray, config: TraceConfig,
                   policy: DecisionPolicy
                   ) -> tuple[DetectionBatch, np.ndarray, np.ndarray, list[str]]:
    """Detection (eq. 4) of A against B on the designation-ordered pairs (N, 2, dim), the pivot
    t3 (NaN where no maneuver), the rows that maneuver and every row's note."""
    pa, va, pb, vb = positions[:, 0], velocities[:, 0], positions[:, 1], velocities[:, 1]
    sensed = config.sensed_speed_limit_mps
    detection = detect_batch(pa, va, pb, vb, d_col=config.d_col_m, horizon_s=config.horizon_s,
                             config=config, speed_limit_mps=sensed)
    radius = policy.radius_m(config)
    if radius > config.d_col_m:
        # Triggered within the policy's radius; the pivot t_min where eq. 4 sees no collision
        # (DecisionPolicy: continuous in the states at d_min = d_col).
        trigger = detect_batch(pa, va, pb, vb, d_col=radius, horizon_s=config.horizon_s,
                               config=config, speed_limit_mps=sensed).collision
        t3 = np.where(detection.collision, detection.t_col, detection.t_min)
    else:
        trigger, t3 = detection.collision, detection.t_col
    n = positions.shape[0]
    notes = ["no collision predicted within the horizon"] * n
    rows = []
    for i in np.flatnonzero(trigger):
        reason = _window(float(t3[i]), config)
        notes[i] = reason or "maneuver"
        if not reason:
            rows.append(i)
    rows = np.array(rows, dtype=int)
    t3 = np.where(np.isin(np.arange(n), rows), t3, np.nan)
    return detection, t3, rows, notes


def _predicted(models: DecisionModel, positions: np.ndarray, velocities: np.ndarray,
               t3: np.ndarray, policy: DecisionPolicy
               ) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray]:
    """The models on M maneuvering pairs (M, 2, dim) with the policy's SC → DC rule: (the raw
    prediction, strategy codes, t2 (s), attribute (SI)), (M,) each."""
    pred = models.predict(positions, velocities, t3)
    codes = np.asarray(pred.strategy, dtype=int)
    unknown = ~np.isin(codes, list(CODE_NAME))
    if np.any(unknown):
        raise ValueError(f"models: predicted an unknown strategy code {codes[unknown][0]}")
    t2 = np.array(pred.t2_s, dtype=float)
    attribute = np.array(pred.attribute, dtype=float)
    switch = policy.prefer_dc(codes, velocities, pred)
    if np.any(switch):
        codes = np.where(switch, LABEL_CODES["DC"], codes)
        t2 = np.where(switch, pred.dc_t2_s, t2)
        attribute = np.where(switch, pred.dc_phi_rad, attribute)
    return pred, codes, t2, attribute


@dataclass(frozen=True, eq=False)
class _Rows:
    """The per-row arrays of a :class:`DecisionBatch` being filled (NaN where unset)."""

    strategy: np.ndarray
    t2_s: np.ndarray
    attribute: np.ndarray
    times_s: np.ndarray
    waypoints_m: np.ndarray
    other_waypoints_m: np.ndarray
    bump_params: np.ndarray
    bump_share: np.ndarray
    bump_offset_m: np.ndarray
    other_bump_offset_m: np.ndarray

    @classmethod
    def empty(cls, n: int, dim: int) -> _Rows:
        return cls(np.full(n, NO_MANEUVER), np.full(n, np.nan), np.full(n, np.nan),
                   np.full((n, N_KNOTS), np.nan), np.full((n, N_KNOTS, dim), np.nan),
                   np.full((n, N_KNOTS, dim), np.nan), np.full((n, N_BUMP_PARAMS), np.nan),
                   np.full(n, np.nan), np.full((n, SPACE_DIM), np.nan),
                   np.full((n, SPACE_DIM), np.nan))


def _fill_waypoints(out: _Rows, rows: np.ndarray, positions: np.ndarray,
                    velocities: np.ndarray, t3: np.ndarray, own_is_a: np.ndarray,
                    config: TraceConfig) -> None:
    """The waypoint rows (SC, DC, AC): knot times and both UAVs' waypoints (eq. 20) of the
    designation-ordered pair, the own UAV's and the other's by role."""
    for i in rows:
        maneuver = plan(CODE_STRATEGY[int(out.strategy[i])], positions[i], velocities[i],
                        float(t3[i]), out.t2_s[i], out.attribute[i], config,
                        speed_limit_mps=config.sensed_speed_limit_mps)
        mine = 0 if own_is_a[i] else 1
        out.times_s[i] = maneuver.times_s[0, mine]
        out.waypoints_m[i] = maneuver.waypoints_m[0, mine]
        out.other_waypoints_m[i] = maneuver.waypoints_m[0, 1 - mine]


def decide_batch(own_positions_m: object, own_velocities_mps: object,
                 other_positions_m: object, other_velocities_mps: object,
                 models: DecisionModel, config: TraceConfig = DEFAULT_CONFIG,
                 policy: DecisionPolicy = PAPER_POLICY, *,
                 bump_settings: BumpSettings = DEFAULT_BUMP_SETTINGS) -> DecisionBatch:
    """N decisions, row i by a UAV in state (own_positions_m[i], own_velocities_mps[i]) that
    sees the other at (other_positions_m[i], other_velocities_mps[i]); (N, dim) arrays.

    The steps of the module docstring: checked states, (lifted to 3-D for AC models),
    designation, detection and the maneuver window, the models (called once, for all the rows
    that need a maneuver) with the policy, then the bump rows and the waypoint rows with the
    own UAV's minimum snap. ``bump_settings`` (the offset-direction rule and the box) must be
    the campaign's for a BP decision.
    """
    p_own, v_own, p_oth, v_oth = _checked_states(own_positions_m, own_velocities_mps,
                                                  other_positions_m, other_velocities_mps,
                                                  config)
    if not isinstance(policy, DecisionPolicy):
        raise ValueError(f"policy: must be a DecisionPolicy, got {type(policy).__name__}")
    if not isinstance(bump_settings, BumpSettings):
        raise ValueError(f"bump_settings: must be a BumpSettings, got "
                         f"{type(bump_settings).__name__}")
    if decides_in_3d(models) and p_own.shape[1] == 2:
        p_own, v_own = lift_states(p_own, v_own)
        p_oth, v_oth = lift_states(p_oth, v_oth)
    n, dim = p_own.shape
    own_is_a, tie_broken, positions, velocities = _pairs(p_own, v_own, p_oth, v_oth)
    detection, t3, rows, notes = _maneuver_rows(positions, velocities, config, policy)
    out = _Rows.empty(n, dim)
    trajectories = None
    if rows.size:
        pred, codes, out.t2_s[rows], out.attribute[rows] = _predicted(
            models, positions[rows], velocities[rows], t3[rows], policy)
        out.strategy[rows] = codes
        bp = codes == BP_CODE
        if np.any(bp):
            i = rows[bp]
            t_start, x, *offsets = bump_plans(pred, bp, positions[i], velocities[i],
                                              own_is_a[i], config, bump_settings)
            out.bump_params[i], out.t2_s[i], out.attribute[i] = x, t_start, x[:, 2]
            out.bump_share[i], out.bump_offset_m[i], out.other_bump_offset_m[i] = offsets
        waypoint = rows[~bp]
        _fill_waypoints(out, waypoint, positions, velocities, t3, own_is_a, config)
        if waypoint.size:
            own_v = v_own[waypoint]
            trajectories = minimum_snap_batch(out.times_s[waypoint], out.waypoints_m[waypoint],
                                              own_v, own_v)
    return DecisionBatch(p_own, v_own, own_is_a, tie_broken, detection, t3, out.strategy,
                         out.t2_s, out.attribute, out.times_s, out.waypoints_m,
                         out.other_waypoints_m, trajectories, tuple(notes), out.bump_params,
                         out.bump_share, out.bump_offset_m, out.other_bump_offset_m)


def decide(own_position_m: object, own_velocity_mps: object, other_position_m: object,
           other_velocity_mps: object, models: DecisionModel,
           config: TraceConfig = DEFAULT_CONFIG, policy: DecisionPolicy = PAPER_POLICY, *,
           bump_settings: BumpSettings = DEFAULT_BUMP_SETTINGS) -> Decision:
    """One UAV's decision from its own view (module docstring); 2-D or 3-D state vectors."""
    arrays = []
    for name, value in (("own_position_m", own_position_m),
                        ("own_velocity_mps", own_velocity_mps),
                        ("other_position_m", other_position_m),
                        ("other_velocity_mps", other_velocity_mps)):
        arr = np.asarray(value, dtype=float)
        if arr.ndim != 1:
            raise ValueError(f"{name}: must be a 2- or 3-vector, got shape {arr.shape}")
        arrays.append(arr[None])
    return decide_batch(*arrays, models, config, policy, bump_settings=bump_settings)[0]


def decide_both(positions_m: object, velocities_mps: object, models: DecisionModel,
                config: TraceConfig = DEFAULT_CONFIG, policy: DecisionPolicy = PAPER_POLICY, *,
                bump_settings: BumpSettings = DEFAULT_BUMP_SETTINGS) -> DecisionBatch:
    """Both UAVs of N encounters (N, 2, dim) decide from their own exact views, in one call:
    rows 0…N−1 are the first UAVs' decisions, N…2N−1 the second UAVs'."""
    p = np.asarray(positions_m, dtype=float)
    v = np.asarray(velocities_mps, dtype=float)
    if p.ndim != 3 or p.shape[1] != 2 or v.shape != p.shape:
        raise ValueError(f"positions_m: expected (n, 2, dim) with matching velocities, got "
                         f"{p.shape} and {v.shape}")
    own_p = np.concatenate([p[:, 0], p[:, 1]])
    own_v = np.concatenate([v[:, 0], v[:, 1]])
    other_p = np.concatenate([p[:, 1], p[:, 0]])
    other_v = np.concatenate([v[:, 1], v[:, 0]])
    return decide_batch(own_p, own_v, other_p, other_v, models, config, policy,
                        bump_settings=bump_settings)


def fly_decisions(first: DecisionBatch, second: DecisionBatch,
                  config: TraceConfig = DEFAULT_CONFIG, *, record: bool = False) -> tuple:
    """Fly N encounters, each UAV on its own decision: UAV 1 of encounter i follows
    ``first[i]``, UAV 2 ``second[i]`` (cascaded PID, 6-DoF, eqs. 24–25), in one compiled batch;
    and the no-maneuver baseline of the same true states.

    Returns (flight, baseline) :class:`trace_ocp.sim.quadrotor.FlightResult`; UAV order in both is
    (first, second).
    """
    from trace_ocp.sim.flight import Reference, fly_reference, outer_times_s, straight_reference

    if len(first) != len(second):
        raise ValueError(f"second: {len(second)} decisions for {len(first)} encounters")
    t = outer_times_s(config)
    refs = [first.reference(t), second.reference(t)]
    flight = fly_reference(Reference(*(np.stack([refs[0][k], refs[1][k]], axis=1)
                                       for k in range(3))), config, record=record)
    p = np.stack([first.own_positions_m, second.own_positions_m], axis=1)
    v = np.stack([first.own_velocities_mps, second.own_velocities_mps], axis=1)
    n, _, dim = p.shape
    straight = straight_reference(p.reshape(-1, dim), v.reshape(-1, dim), config)
    base = fly_reference(Reference(*(x.reshape(n, 2, *x.shape[2:])
                                     for x in (straight.pos_m, straight.vel_mps,
                                               straight.acc_mps2))), config, record=record)
    return flight, base
