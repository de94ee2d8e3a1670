"""The compatibility rule and the plan check of the decision in flight (docs/inflight.md).

Two UAVs decide alone, each from its own noisy view; the discrete choices must match or the
maneuvers fight. What each family's choice depends on, and the rule that keeps it common:

* **DC** veers both UAVs left by the same φ ≥ 0 (eq. 16; every optimum of the data sets has
  φ ≥ 0): no role, no side, compatible under any views.
* **SC** speeds up the faster UAV (eqs. 11–12): the speed order must match. SC only when the
  two estimated speeds differ by ``ambiguity_sigmas`` standard deviations of their difference,
  else DC.
* **BP** pushes the pair apart along the side of the predicted miss (trace_ocp.maneuvers.bump
  "miss" rule): with r = P_A − P_B and w = V_A − V_B, along +left(w) when r lies on that side,
  along −left(w) when not. DC pushes r along +left(w) whatever the miss (both veer left: the
  relative displacement is φ·left(w) per unit time). Under noise BP is flown only where the
  view puts r on the +left(w) side, and DC elsewhere: then every maneuver either UAV can pick
  pushes the pair the same way, +left(w), which depends on the velocities alone (a few
  degrees of error under noise), so two views that disagree on the side of a small miss pick
  BP and DC and still push together. Its split σ shares the offset by role (A σ, B 1 − σ),
  and the role follows the designation (the sign of the heading cross product), which noise
  flips for near-parallel headings: under noise every UAV takes the half share (σ = ½), which
  keeps the pair's full offset whatever roles the two views assign. Where the view's miss is
  within ``ambiguity_sigmas`` σ of zero the other may see it on the other side and fly DC,
  whose push is weak at small approach angles (|w| small): the bump is then flown as if alone,
  its half share of twice the offset being the pair's whole offset.
* **Overtaking** (:meth:`CompatibleModels.bumps_for_dc`): DC pushes r along +left(w) only when
  both UAVs fly it. Flown by one UAV alone, beside the other's bump, A's veer moves r along
  left(V_A), whose component on left(w) has the sign of V_A·w, and B's along −left(V_B), sign
  −V_B·w. For near-parallel headings (one UAV overtaking the other) one of them is ≤ 0: the
  slower UAV's veer pushes the pair together and undoes the other's bump (measured: 1.09 m on
  one of 1 275 noisy flights of the first-sight test split). There, under noise, every SC, DC
  or BP choice becomes BP along DC's side, +left(w) whatever the miss (BumpSettings direction
  "dc", the prediction's ``bp_dc_side``): both UAVs' choices then push the same way, and where
  the view's miss is on the other side the bump crosses it (flown as if alone, and the plan
  check repairs its size). The test on V_A·w and V_B·w is invariant to the designation, so two
  views that swap the roles agree.

Exact views keep the models' choices (thresholds 0, the learned σ): both UAVs then compute the
same decision from the same pair.

The plan check: a decision (either UAV's, from its own view) is flown only when its two planned
references, its own and the one it planned for the other (the other's decision computed from
this UAV's view: :func:`planned_separation_m`), stay ``d_safe + plan_margin_m`` apart; else the
attribute (φ, δV as DC, ψ, BP's lateral offset) is scaled by the repair factors in turn, within
its bounds. Off the models' training manifold (a neighbour first seen close, t_col < 5 s) this
catches the models' extrapolation; both UAVs run the same check on nearly the same views.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from trace_ocp.config import (
    DEFAULT_BUMP_SETTINGS,
    DEFAULT_CONFIG,
    BumpSettings,
    InFlightSettings,
    TraceConfig,
)
from trace_ocp.dataset import LABEL_CODES
from trace_ocp.decide.decide import DecisionBatch, DecisionPolicy, decide_batch
from trace_ocp.decide.loop.sensing import Sensing
from trace_ocp.maneuvers.waypoints import bump_bounds

__all__ = ["CompatibleModels", "Planned", "compatible_models", "planned_separation_m"]

_SC, _DC, _AC, _BP = (LABEL_CODES.get(s, -9) for s in ("SC", "DC", "AC", "BP"))
SPLIT_HALF = 0.5


class CompatibleModels:
    """The learned models with the compatibility rule (module docstring) and an attribute
    scale (the plan check's repair), as a :class:`~trace_ocp.decide.decide.DecisionModel`.

    A repair by scale s > 1 sets an attribute a to min(max(s·a, a + (s − 1)·floor), bound),
    with the floor :attr:`floor_rad` for angles and :attr:`floor_m` for the bump's offset, so
    that a predicted φ of 0 grows too."""

    # One repair step's least growth, per unit of scale: 0.1 rad (5.7°) of φ or ψ, 1 m of the
    # bump's offset (of the ~3 m a pair needs).
    floor_rad = 0.1
    floor_m = 1.0

    def __init__(self, models: Any, *, sigma_position_m: float, sigma_velocity_mps: float,
                 ambiguity_sigmas: float, half_split: bool, scale: float = 1.0,
                 alone_factor: float = 2.0,
                 config: TraceConfig = DEFAULT_CONFIG,
                 bump_settings: BumpSettings = DEFAULT_BUMP_SETTINGS) -> None:
        self.models = models
        self.strategies = tuple(getattr(models, "strategies", ("SC", "DC")))
        self.sigma_position_m = float(sigma_position_m)
        self.sigma_velocity_mps = float(sigma_velocity_mps)
        self.ambiguity_sigmas = float(ambiguity_sigmas)
        self.half_split = bool(half_split)
        self.scale = float(scale)
        self.alone_factor = float(alone_factor)
        self.config = config
        self.bump_settings = bump_settings

    def scaled(self, scale: float) -> CompatibleModels:
        return CompatibleModels(self.models, sigma_position_m=self.sigma_position_m,
                                sigma_velocity_mps=self.sigma_velocity_mps,
                                ambiguity_sigmas=self.ambiguity_sigmas,
                                half_split=self.half_split, scale=scale,
                                alone_factor=self.alone_factor, config=self.config,
                                bump_settings=self.bump_settings)

    def min_speed_gap_mps(self) -> float:
        """SC's trusted speed difference: k·√2·σ_v (two independent speed estimates)."""
        return self.ambiguity_sigmas * math.sqrt(2.0) * self.sigma_velocity_mps

    def miss_sigma_m(self, t_col_s: np.ndarray) -> np.ndarray:
        """σ of one view's predicted miss distance: σ_p + σ_v·t_col."""
        return self.sigma_position_m + self.sigma_velocity_mps * np.asarray(t_col_s)

    def predict(self, positions_m: np.ndarray, velocities_mps: np.ndarray,
                t_col_s: np.ndarray) -> Any:
        pred = self.models.predict(positions_m, velocities_mps, t_col_s)
        codes = np.array(pred.strategy, dtype=int)
        t2 = np.array(pred.t2_s, dtype=float)
        attribute = np.array(pred.attribute, dtype=float)
        p = np.asarray(positions_m, dtype=float)[..., :2]
        v = np.asarray(velocities_mps, dtype=float)[..., :2]
        speeds = np.sqrt(np.sum(v * v, axis=-1))
        # The designation-ordered pair: r = P_A − P_B, w = V_A − V_B; DC pushes r along
        # left(w) = (−w_y, w_x), BP along the side of r on left(w) (trace_ocp.maneuvers.bump).
        r, w = p[:, 0] - p[:, 1], v[:, 0] - v[:, 1]
        side = r[:, 1] * w[:, 0] - r[:, 0] * w[:, 1]
        to_dc = (codes == _SC) & (np.abs(speeds[:, 0] - speeds[:, 1])
                                  < self.min_speed_gap_mps())
        alone = np.zeros(codes.shape, dtype=bool)
        along_dc = np.zeros(codes.shape, dtype=bool)
        if self.half_split:
            bp_first = self.bumps_for_dc(v)
            if pred.bp_params is not None:
                # Every family that could fly DC (SC does under the robust policy) or BP.
                along_dc = bp_first & ((codes == _BP) & ~(side > 0.0) | (codes == _DC)
                                       | (codes == _SC))
                codes = np.where(along_dc, _BP, codes)
                to_dc &= ~along_dc
            to_dc |= (codes == _BP) & ~(side > 0.0) & ~along_dc
            closing = np.sqrt(np.sum(w * w, axis=-1))
            with np.errstate(invalid="ignore", divide="ignore"):
                miss = np.where(closing > 0.0, side / closing, 0.0)
            alone = (codes == _BP) & ~to_dc & (
                miss < self.ambiguity_sigmas * self.miss_sigma_m(t_col_s))
        if self.scale > 1.0:
            to_dc |= codes == _SC  # SC's δV has speed bounds of its own; the repair veers
        codes = np.where(to_dc, _DC, codes)
        t2 = np.where(to_dc, pred.dc_t2_s, t2)
        attribute = np.where(to_dc, pred.dc_phi_rad, attribute)
        bp = None if pred.bp_params is None else np.array(pred.bp_params, dtype=float)
        if bp is not None and self.half_split:
            bp[:, 3] = SPLIT_HALF
            _, _, upper = bump_bounds(self.config, self.bump_settings)
            bp[:, 2] = np.where(alone, np.minimum(self.alone_factor * bp[:, 2], upper[2]),
                                bp[:, 2])
            attribute = np.where(alone, bp[:, 2], attribute)
        if self.scale > 1.0:
            # Scaled, and at least scale × a floor step: a predicted φ of 0 grows too.
            grow = self.scale - 1.0
            for code, limit, floor in (
                    (_DC, math.radians(self.config.phi_max_deg), self.floor_rad),
                    (_AC, math.radians(self.config.psi_max_deg), self.floor_rad)):
                attribute = np.where(codes == code, np.minimum(np.maximum(
                    attribute * self.scale, attribute + grow * floor), limit), attribute)
            if bp is not None:
                _, _, upper = bump_bounds(self.config, self.bump_settings)
                bp[:, 2] = np.minimum(np.maximum(bp[:, 2] * self.scale,
                                                 bp[:, 2] + grow * self.floor_m), upper[2])
                attribute = np.where(codes == _BP, bp[:, 2], attribute)
        # (decide_batch sets a bump row's t2 and attribute from its parameters.)
        return dataclasses.replace(pred, strategy=codes, t2_s=t2, attribute=attribute,
                                   bp_params=bp, bp_dc_side=along_dc)

    @staticmethod
    def bumps_for_dc(velocities_mps: np.ndarray) -> np.ndarray:
        """Pairs (N, 2, 2) where DC flown by one UAV alone pushes the pair together (module
        docstring, "overtaking"): A's veer moves r = P_A − P_B along left(w) by the sign of
        V_A·w, B's by that of −V_B·w; where either is ≤ 0 (near-parallel headings, the slower
        UAV's veer) the pair flies BP along DC's side instead of DC."""
        v = np.asarray(velocities_mps, dtype=float)[..., :2]
        w = v[:, 0] - v[:, 1]
        return ~(np.minimum(np.sum(v[:, 0] * w, axis=-1), -np.sum(v[:, 1] * w, axis=-1)) > 0.0)


def compatible_models(models: Any, sensing: Sensing, settings: InFlightSettings,
                      config: TraceConfig = DEFAULT_CONFIG) -> CompatibleModels:
    """The models under the rule for a sensor: the σ of its window estimate."""
    sigma_p, sigma_v = sensing.estimate_sigmas(settings.window_samples)
    return CompatibleModels(models, sigma_position_m=sigma_p, sigma_velocity_mps=sigma_v,
                            ambiguity_sigmas=settings.ambiguity_sigmas,
                            half_split=not sensing.exact, alone_factor=settings.alone_factor,
                            config=config)


@dataclass(frozen=True, eq=False)
class Planned:
    """Decisions of N rows with their plan check: ``separation_m`` (N,) (+inf on rows that do
    not maneuver), each row's own reference ``own`` (pos, vel, acc) and the other's planned
    position and velocity ``other`` (pos, vel), (N, T, 3) at the position-loop ticks over the
    horizon."""

    batch: DecisionBatch
    separation_m: np.ndarray
    own: tuple[np.ndarray, np.ndarray, np.ndarray]
    other: tuple[np.ndarray, np.ndarray]


def planned_separation_m(own_p: np.ndarray, own_v: np.ndarray, other_p: np.ndarray,
                         other_v: np.ndarray, models: Any, policy: DecisionPolicy,
                         config: TraceConfig = DEFAULT_CONFIG) -> Planned:
    """This UAV's decisions and their planned separation: the smallest distance over the
    horizon between its own planned reference and the one its view plans for the other (the
    other's decision from the swapped view: the same designation-ordered pair, so the same plan
    the decision holds for it)."""
    mine = decide_batch(own_p, own_v, other_p, other_v, models, config, policy)
    theirs = decide_batch(other_p, other_v, own_p, own_v, models, config, policy)
    t = np.arange(config.n_outer_steps + 1) * config.outer_dt_s
    own = mine.reference(t)
    b, b_vel, _ = theirs.reference(t)
    gap = np.sqrt(np.sum((own[0] - b) ** 2, axis=-1)).min(axis=1)
    return Planned(mine, np.where(mine.maneuvering, gap, np.inf), own, (b, b_vel))
