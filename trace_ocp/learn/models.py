"""The learned decision of Fig. 3: strategy (SC/DC, SC/DC/AC, or with the bump BP), t2 and
the attribute, with a safety margin.

:class:`DecisionModels` holds the selected classifier and the regressors (SC t2, SC δV, DC t2,
DC φ; with AC also AC t2 and AC ψ; with BP, the minimum-snap lateral bump of
:mod:`trace_ocp.maneuvers.bump`, its peak time, end time, relative lateral offset and UAV-A's share
σ,
in :data:`trace_ocp.maneuvers.bump.PARAM_NAMES` order), the feature set each reads, and the
out-of-fold
CV residuals of the regressors. The strategies are the manifest's ``strategies`` entry; a
manifest without it (the committed two-strategy models) is SC/DC.
:meth:`DecisionModels.predict` is batched over designated pairs.

The bump starts at a fixed t2 (``bump_bounds(config)[0]``, config.t2_min_s after t1) and its
four parameters are clipped to its box (:func:`trace_ocp.maneuvers.waypoints.bump_bounds`, whose
peak-time
upper bound lies below the end-time lower bound, so t_peak < t_end after the clip).

Safety margin
-------------
The data set's optimal attribute is (nearly always) the smallest one whose flight keeps
3.0 m, so a prediction a little below it flies closer than 3.0 m. With ``margin_quantile`` q,
the attribute is raised by the q-quantile of the CV residuals (target − prediction, over the
training rows where that strategy is feasible), never lowered:

    δV = clip(δV̂ + max(Q_q(r_δV), 0), bounds),   φ = clip(φ̂ + max(Q_q(r_φ), 0), bounds),
    ψ = clip(ψ̂ + max(Q_q(r_ψ), 0), bounds)   (AC),
    a = clip(â + max(Q_q(r_a), 0), box)       (BP's lateral offset: the separation grows
                                                monotonically with it).

So q is (on the cross-validation rows) the fraction of encounters whose raised attribute
reaches the optimum; q = None means no margin. t2 gets no margin (an earlier start is not
safer for SC/DC in this data set, and the optimum sits at its lower bound), nor do the bump's
times and split (no direction of either is safer for every encounter).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.dataset import LABEL_CODES
from trace_ocp.encounter import designate_batch
from trace_ocp.learn.arrays import ArrayModel, as_ir
from trace_ocp.learn.features import FEATURE_NAMES, pair_features
from trace_ocp.learn.ir import ModelIR
from trace_ocp.learn.persist import DEFAULT_MODEL_DIR, load_models, save_models
from trace_ocp.learn.schema import check_contents, manifest_strategies, margin_value
from trace_ocp.learn.zoo import (
    ATTRIBUTE_OUTPUT,
    BP_OUTPUTS,
    STRATEGY_OUTPUTS,
    outputs_for,
)
from trace_ocp.maneuvers.waypoints import Strategy, attribute_bounds, bump_bounds, t2_bounds

MARGIN_OUTPUTS = ("sc_delta_v_mps", "dc_phi_rad")
# The classifier probabilities a Prediction carries: p_<s> of every strategy but SC (1 − the
# others' sum); DC always, AC and BP when they are strategies.
PROBABILITY_STRATEGIES = ("DC", "AC", "BP")


@dataclass(frozen=True, eq=False)
class Prediction:
    """Decisions of N designated pairs, arrays (N,). ``strategy`` holds LABEL_CODES (SC 0,
    DC 1, AC 2, BP 3); ``t2_s`` and ``attribute`` (SC: δV in m/s, DC: φ in rad, AC: ψ in rad,
    BP: the relative lateral offset in m, with t2 the bump's fixed start) are those of the
    chosen strategy, clipped to their bounds with the margin applied; the per-strategy values
    and the classifier's probability of DC (and of AC, of BP) come along for inspection.
    ``bp_params`` (N, 4) is the bump's (t_peak_s, t_end_s, lateral_m, split) in
    :data:`trace_ocp.maneuvers.bump.PARAM_NAMES` order, each clipped to the bump's box, the lateral
    offset raised by its margin. The AC fields are None without AC, the BP fields without BP."""

    strategy: np.ndarray
    t2_s: np.ndarray
    attribute: np.ndarray
    p_dc: np.ndarray
    sc_t2_s: np.ndarray
    sc_delta_v_mps: np.ndarray
    dc_t2_s: np.ndarray
    dc_phi_rad: np.ndarray
    ac_t2_s: np.ndarray | None = None
    ac_psi_rad: np.ndarray | None = None
    p_ac: np.ndarray | None = None
    bp_params: np.ndarray | None = None
    p_bp: np.ndarray | None = None
    # Rows whose bump pushes the pair along DC's side ("dc" of BumpSettings.direction) instead
    # of the miss's: set by the in-flight compatibility rule (trace_ocp.decide.loop.compat),
    # None from the models (the miss rule on every row).
    bp_dc_side: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.strategy.shape[0])

    def strategy_names(self) -> list[str]:
        names = {code: name for name, code in LABEL_CODES.items()}
        return [names[int(c)] for c in self.strategy]


def class_probabilities(proba: np.ndarray, classes: np.ndarray, strategies: tuple[str, ...]
                        ) -> dict[str, np.ndarray]:
    """``p_dc`` (and ``p_ac``, ``p_bp`` when AC, BP are strategies) from a classifier's
    ``predict_proba`` columns, ordered as its ``classes_``; a class the classifier never saw
    has probability 0."""
    out = {}
    for name in PROBABILITY_STRATEGIES:
        if name != "DC" and name not in strategies:
            continue
        col = np.flatnonzero(classes == LABEL_CODES[name])
        out[f"p_{name.lower()}"] = (proba[:, int(col[0])] if col.size
                                    else np.zeros(proba.shape[0]))
    return out


def _states(positions_m: object, velocities_mps: object) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(positions_m, dtype=np.float64)
    v = np.asarray(velocities_mps, dtype=np.float64)
    if p.ndim == 2:  # one pair
        p, v = p[None], v[None]
    if p.ndim == 3 and p.shape[0] == 0:
        raise ValueError("positions_m: needs at least one pair")
    return p, v


@dataclass(eq=False)
class DecisionModels:
    """Selected models (``estimators`` per output of :func:`~trace_ocp.learn.zoo.outputs_for`
    of the manifest's strategies; :data:`~trace_ocp.learn.zoo.OUTPUTS` for SC/DC), their
    feature sets, CV residuals, manifest and the safety margin (module docstring).

    A loaded set's models are :class:`~trace_ocp.learn.arrays.ArrayModel` (the saved arrays,
    evaluated with numpy); fresh from training they may be fitted scikit-learn estimators,
    which :meth:`as_arrays` turns into what :meth:`save` writes."""

    estimators: Mapping[str, Any]
    feature_sets: Mapping[str, str]
    residuals: Mapping[str, np.ndarray]
    manifest: dict[str, Any]
    margin_quantile: float | None = None
    config: TraceConfig = DEFAULT_CONFIG
    margins: dict[str, float] = field(init=False)

    def __post_init__(self) -> None:
        missing = [o for o in self.outputs
                   if o not in self.estimators or o not in self.feature_sets]
        if missing:
            raise ValueError(f"estimators: missing outputs {missing}")
        q = self.margin_quantile
        if q is not None and (isinstance(q, bool) or not isinstance(q, int | float)
                              or not 0.0 <= q <= 1.0):
            raise ValueError(f"margin_quantile: must be None or in [0, 1], got {q!r}")
        self.margins = {name: margin_value(self.residuals.get(name, np.zeros(0)), q)
                        for name in self.margin_outputs}
        self.manifest = {**self.manifest, "margin": {"quantile": q, **self.margins}}

    @property
    def strategies(self) -> tuple[str, ...]:
        """The strategies the classifier chooses among (manifest; SC/DC without the entry)."""
        return manifest_strategies(self.manifest)

    @property
    def outputs(self) -> tuple[str, ...]:
        """The classifier and every strategy's t2 and attribute regressor."""
        return outputs_for(self.strategies)

    @property
    def margin_outputs(self) -> tuple[str, ...]:
        """The attribute outputs a margin raises (δV, φ; ψ with AC; the lateral offset with
        BP)."""
        return tuple(ATTRIBUTE_OUTPUT[s] for s in STRATEGY_OUTPUTS if s in self.strategies)

    # -- persistence -----------------------------------------------------------------------
    @classmethod
    def load(cls, directory: str | os.PathLike | None = None, *,
             margin_quantile: float | str | None = "saved", data_sha256: str | None = None,
             config: TraceConfig = DEFAULT_CONFIG) -> DecisionModels:
        """Load a model directory (None: the committed default). ``margin_quantile`` defaults
        to the saved one; ``data_sha256`` (optional) must match the training data set.
        Mismatched format, features, data hash or arrays raise ``ValueError``; nothing is
        unpickled (:mod:`trace_ocp.learn.persist`)."""
        directory = DEFAULT_MODEL_DIR if directory is None else directory
        estimators, residuals, manifest = load_models(directory, data_sha256=data_sha256)
        v_max = manifest["features"].get("v_max_mps")
        if v_max != config.v_max_mps:
            raise ValueError(f"models: {directory} computes features with V_max {v_max} m/s, "
                             f"the config has {config.v_max_mps} m/s")
        # The schema (load_models) has checked the saved margin: present, in range, and the
        # one its residuals give; "saved" flies exactly that.
        q = manifest["margin"]["quantile"] if margin_quantile == "saved" else margin_quantile
        outputs = outputs_for(manifest_strategies(manifest))
        feature_sets = {o: manifest["outputs"][o]["feature_set"] for o in outputs}
        return cls(estimators, feature_sets, residuals, manifest, q, config)

    def validate(self) -> None:
        """The schema's checks of the loaded set (:func:`trace_ocp.learn.schema.
        check_contents`: the classifier knows the strategies, the residuals give the margin);
        ``ValueError`` naming the field."""
        check_contents(self.estimators, self.residuals, self.manifest)

    def irs(self) -> dict[str, ModelIR]:
        """The array description of every output (:mod:`trace_ocp.learn.ir`): a loaded
        model's own, a fitted estimator's exported (``ValueError`` naming the output if its
        family has no array form)."""
        return {name: as_ir(name, self.estimators[name],
                            len(FEATURE_NAMES[self.feature_sets[name]]),
                            classifier=name == "strategy") for name in self.outputs}

    def as_arrays(self) -> DecisionModels:
        """The same set with every model in its array form (what :meth:`save` writes and
        :meth:`load` gives back; predictions equal the estimators' to rounding)."""
        models = {name: ArrayModel(ir) for name, ir in self.irs().items()}
        return DecisionModels(models, self.feature_sets, self.residuals, self.manifest,
                              self.margin_quantile, self.config)

    def save(self, directory: str | os.PathLike, *, onnx: bool = False) -> None:
        """Write the set in the array format (:func:`trace_ocp.learn.persist.save_models`:
        schema-checked, every file or none); ``onnx`` also writes each output's ONNX graph
        (``<output>.onnx``, built from the arrays), hashed in the manifest with them."""
        irs = self.irs()
        extra = None
        if onnx:
            # Lazy: learn.onnx imports this module (and onnx, heavy).
            from trace_ocp.learn.onnx import onnx_bytes

            extra = {f"{name}.onnx": onnx_bytes(ir) for name, ir in irs.items()}
        save_models(directory, irs, self.residuals, self.manifest, extra_files=extra)

    def with_margin(self, margin_quantile: float | None) -> DecisionModels:
        """The same models with another safety margin (no retraining)."""
        return DecisionModels(self.estimators, self.feature_sets, self.residuals,
                              self.manifest, margin_quantile, self.config)

    def with_config(self, config: TraceConfig) -> DecisionModels:
        """The same models clipping to the bounds of ``config`` (the one the decision flies
        with: a first sight's horizon, :meth:`TraceConfig.for_t_col`, has a wider t2 window
        than 12 s beyond t_col = 6 s and one at all beyond 8.5 s)."""
        return DecisionModels(self.estimators, self.feature_sets, self.residuals,
                              self.manifest, self.margin_quantile, config)

    # -- prediction ------------------------------------------------------------------------
    def features(self, positions_m: object, velocities_mps: object, t_col_s: object = None
                 ) -> dict[str, np.ndarray]:
        """The feature matrices of every feature set the models read; ``t_col_s`` (the
        predicted collision times, (N,) or scalar) is needed by ``relative_tcol`` only."""
        p, v = _states(positions_m, velocities_mps)
        return {kind: pair_features(p, v, kind, v_max_mps=self.config.v_max_mps,
                                    t_col_s=t_col_s)
                for kind in sorted(set(self.feature_sets.values()))}

    def raw_outputs(self, feats: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Unclipped model outputs: ``strategy`` codes, ``p_dc`` (and ``p_ac``, ``p_bp`` with
        AC, BP) and the regressions."""
        clf = self.estimators["strategy"]
        x = feats[self.feature_sets["strategy"]]
        proba = clf.predict_proba(x)
        out = {"strategy": np.asarray(clf.predict(x), dtype=np.int64)}
        out.update(class_probabilities(proba, clf.classes_, self.strategies))
        for name in self.outputs[1:]:
            out[name] = np.asarray(self.estimators[name].predict(feats[self.feature_sets[name]]),
                                   dtype=np.float64).reshape(-1)
        return out

    def predict(self, positions_m: object, velocities_mps: object, t_col_s: object, *,
                check_designation: bool = True) -> Prediction:
        """Decide for N designated pairs ((N, 2, dim) states, UAV-A first; a single (2, dim)
        pair is accepted) with predicted collision times ``t_col_s`` (N,) or scalar (the
        t2 bounds, and the ``relative_tcol`` features)."""
        p, v = _states(positions_m, velocities_mps)
        feats = self.features(p, v, t_col_s)
        n = p.shape[0]
        if check_designation:
            des = designate_batch(p[:, 0], v[:, 0], p[:, 1], v[:, 1])
            if np.any(des.swapped):
                i = int(np.flatnonzero(des.swapped)[0])
                raise ValueError(f"positions_m: pair {i} is not in designation order "
                                 "(UAV-A first; see trace_ocp.encounter.designate)")
        return self.finish(self.raw_outputs(feats), v, t_col_s, n)

    def finish(self, raw: Mapping[str, np.ndarray], velocities: np.ndarray, t_col_s: object,
               n: int) -> Prediction:
        """Margin and clipping (t2_bounds, attribute_bounds; the bump's box) of raw model
        outputs."""
        t_col = np.broadcast_to(np.asarray(t_col_s, dtype=np.float64), (n,))
        lo_t2, hi_t2, hi_dv = np.empty(n), np.empty(n), np.empty(n)
        # t2 bounds once per distinct t_col (a batch of DoE encounters shares one), on the
        # horizon of the config the decision flies (with_config).
        values, inverse = np.unique(t_col, return_inverse=True)
        for k, value in enumerate(values):
            try:
                lo, hi = t2_bounds(float(value), self.config)
            except ValueError as exc:
                i = int(np.flatnonzero(inverse == k)[0])
                raise ValueError(f"t_col_s[{i}]: {exc}") from None
            lo_t2[inverse == k], hi_t2[inverse == k] = lo, hi
        for i in range(n):
            hi_dv[i] = attribute_bounds(Strategy.SC, velocities[i], self.config)[1]
        hi_phi = attribute_bounds(Strategy.DC, velocities[0], self.config)[1]
        sc_t2 = np.clip(raw["sc_t2_s"], lo_t2, hi_t2)
        dc_t2 = np.clip(raw["dc_t2_s"], lo_t2, hi_t2)
        dv = np.clip(raw["sc_delta_v_mps"] + self.margins["sc_delta_v_mps"], 0.0, hi_dv)
        phi = np.clip(raw["dc_phi_rad"] + self.margins["dc_phi_rad"], 0.0, hi_phi)
        code = np.asarray(raw["strategy"], dtype=np.int64)
        is_sc = code == LABEL_CODES["SC"]
        t2, attribute = np.where(is_sc, sc_t2, dc_t2), np.where(is_sc, dv, phi)
        ac_t2 = psi = None
        if "AC" in self.strategies:
            ac_t2 = np.clip(raw["ac_t2_s"], lo_t2, hi_t2)
            hi_psi = attribute_bounds(Strategy.AC, velocities[0], self.config)[1]
            psi = np.clip(raw["ac_psi_rad"] + self.margins["ac_psi_rad"], 0.0, hi_psi)
            is_ac = code == LABEL_CODES["AC"]
            t2, attribute = np.where(is_ac, ac_t2, t2), np.where(is_ac, psi, attribute)
        bp = None
        if "BP" in self.strategies:
            bp = self.bump_params(raw)
            is_bp = code == LABEL_CODES["BP"]
            t2 = np.where(is_bp, bump_bounds(self.config)[0], t2)
            attribute = np.where(is_bp, bp[:, BP_OUTPUTS.index(ATTRIBUTE_OUTPUT["BP"])],
                                 attribute)
        p_ac, p_bp = raw.get("p_ac"), raw.get("p_bp")
        return Prediction(strategy=code, t2_s=t2, attribute=attribute,
                          p_dc=np.asarray(raw["p_dc"]), sc_t2_s=sc_t2, sc_delta_v_mps=dv,
                          dc_t2_s=dc_t2, dc_phi_rad=phi, ac_t2_s=ac_t2, ac_psi_rad=psi,
                          p_ac=None if p_ac is None else np.asarray(p_ac), bp_params=bp,
                          p_bp=None if p_bp is None else np.asarray(p_bp))

    def bump_params(self, raw: Mapping[str, np.ndarray]) -> np.ndarray:
        """(N, 4) bump parameters of raw model outputs in
        :data:`trace_ocp.maneuvers.bump.PARAM_NAMES`
        order: the lateral offset raised by its margin, each clipped to the box of
        ``self.config``; ``ValueError`` naming ``config`` if that box does not keep the peak
        before the end."""
        _, lower, upper = bump_bounds(self.config)
        i_peak, i_end = BP_OUTPUTS.index("bp_t_peak_s"), BP_OUTPUTS.index("bp_t_end_s")
        if not upper[i_peak] < lower[i_end]:
            raise ValueError(f"config: the bump box has t_peak up to {upper[i_peak]} s and "
                             f"t_end from {lower[i_end]} s; the peak must come first")
        margin = {ATTRIBUTE_OUTPUT["BP"]: self.margins[ATTRIBUTE_OUTPUT["BP"]]}
        return np.stack([np.clip(np.asarray(raw[name], dtype=np.float64)
                                 + margin.get(name, 0.0), lower[k], upper[k])
                         for k, name in enumerate(BP_OUTPUTS)], axis=1)
