"""The rules around the learned models that make two independent decisions agree
(docs/learning.md "Closed loop"): the detection radius, "DC when unsure", the speed gap of SC;
:data:`PAPER_POLICY` is the paper's pipeline (eq. 4 with d_col, the classifier's own choice)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.dataset import LABEL_CODES


@dataclass(frozen=True)
class DecisionPolicy:
    """The rules around the models that make two independent decisions agree (docs/learning.md
    "Closed loop"). The defaults are the paper's pipeline as it stands.

    ``detection_radius_m``: maneuver when the predicted closest approach is at most this (None:
    d_col, eq. 4). A UAV that sees the other with noise misjudges the miss distance by about
    σ_p + σ_v·t_col, and the DoE's encounters miss by up to d_col, so with the paper's threshold
    one UAV often maneuvers while the other does not. A radius above d_col (d_safe, say) makes
    both maneuver; the maneuver then pivots on t3 = t_col where the paths come within d_col, and
    on the time of closest approach t_min where they only come within the radius (the two
    coincide when d_min = d_col, so t3 is continuous in the states).

    ``sc_min_speed_gap_mps``: choose SC only when the two speeds differ by at least this; DC
    otherwise. SC speeds up the faster UAV (eqs. 11–12); with nearly equal speeds the two views
    can disagree on which is faster, and both speed up (or both slow down) into the collision.

    ``sc_max_p_dc``: choose SC only when the classifier's probability of DC is at most this
    (None: the classifier's own choice), "DC when unsure". ``allow_sc=False``: always DC. Two
    views that straddle the classifier's boundary fly SC against DC, which loses most of the
    separation; DC is feasible on 99 % of the data set (4224 of 4271), so DC alone trades a
    little energy for agreement.
    """

    detection_radius_m: float | None = None
    sc_min_speed_gap_mps: float = 0.0
    sc_max_p_dc: float | None = None
    allow_sc: bool = True

    def __post_init__(self) -> None:
        r = self.detection_radius_m
        if r is not None and not (isinstance(r, (int, float)) and np.isfinite(r) and r > 0):
            raise ValueError(f"detection_radius_m: must be finite and > 0, got {r!r}")
        g = self.sc_min_speed_gap_mps
        if not (isinstance(g, (int, float)) and np.isfinite(g) and g >= 0):
            raise ValueError(f"sc_min_speed_gap_mps: must be finite and >= 0, got {g!r}")
        p = self.sc_max_p_dc
        if p is not None and not (isinstance(p, (int, float)) and 0.0 <= p <= 1.0):
            raise ValueError(f"sc_max_p_dc: must be None or in [0, 1], got {p!r}")
        if not isinstance(self.allow_sc, bool):
            raise ValueError(f"allow_sc: must be True or False, got {self.allow_sc!r}")

    def radius_m(self, config: TraceConfig) -> float:
        r = config.d_col_m if self.detection_radius_m is None else self.detection_radius_m
        if r < config.d_col_m:
            raise ValueError(f"detection_radius_m: must be >= d_col = {config.d_col_m} m, got {r}")
        return r

    def prefer_dc(self, codes: np.ndarray, velocities_mps: np.ndarray, pred: Any) -> np.ndarray:
        """Rows (N,) where the policy replaces the models' SC by their DC maneuver;
        ``velocities_mps`` (N, 2, dim) designation-ordered."""
        switch = np.full(codes.shape, not self.allow_sc)
        if self.sc_min_speed_gap_mps > 0:
            s = np.sqrt(np.sum(velocities_mps * velocities_mps, axis=2))
            switch |= np.abs(s[:, 0] - s[:, 1]) < self.sc_min_speed_gap_mps
        if self.sc_max_p_dc is not None:
            switch |= np.asarray(pred.p_dc) > self.sc_max_p_dc
        return switch & (codes == LABEL_CODES["SC"])

    def to_dict(self) -> dict:
        return {"detection_radius_m": self.detection_radius_m,
                "sc_min_speed_gap_mps": self.sc_min_speed_gap_mps,
                "sc_max_p_dc": self.sc_max_p_dc, "allow_sc": self.allow_sc}


PAPER_POLICY = DecisionPolicy()
# The decision made robust to each UAV's own view of the other (docs/learning.md "Closed
# loop"): maneuver whenever the paths come within d_safe, and always DC.
ROBUST_POLICY = DecisionPolicy(detection_radius_m=DEFAULT_CONFIG.d_safe_m, allow_sc=False)
# The default of `decide`, the decision in flight and the generated C, with the default model
# set (trace_ocp.learn.persist.DEFAULT_MODEL_DIR; README "The default decision").
DEFAULT_POLICY = ROBUST_POLICY
POLICIES = {"paper": PAPER_POLICY, "robust": ROBUST_POLICY}
DEFAULT_POLICY_NAME = next(k for k, v in POLICIES.items() if v == DEFAULT_POLICY)
