"""Write ``generated/``: the fixed C sources copied verbatim plus the one data file.

Layout (TinyMPC's shape, STYLE.md):

    generated/include/trace.h         the documented API (copied)
    generated/src/*.c, trace_internal.h   the algorithm (copied)
    generated/src/trace_data.c        the models and the config (written here)
    generated/examples/main.c         an example (copied)
    generated/CMakeLists.txt, Makefile   build a static library (copied)

Only ``trace_data.c`` depends on the models (and the one :data:`AC_MACRO` line of
``trace_internal.h`` on whether they can choose AC); it carries the model format version, the
data set's hash and the models' hash, and no timestamp, so the directory regenerates byte for
byte.

A policy that never flies SC (``allow_sc`` False, the default robust policy) leaves SC's two
regressors out (NULL pointers); arrays with the same values (the input standardisation of the
models fitted on the same rows) are written once. The MLP weights of a half-precision set are
written as binary16 patterns (``codegen/emit.py``; ``-DTRACE_HALF_WEIGHTS`` stores them in two
bytes each), those of any other set as ``trace_real`` with an ``#error`` for that build.

Models of a decision among SC/DC/BP (the manifest's ``strategies``) add the bump's four
regressors, its lateral margin, box, fixed start and direction rule and the strategy codes of
the classifier's classes (``trace_bump_models``); SC/DC models leave that pointer NULL.

Models of a decision among SC/DC/AC add AC's two regressors, ψ's margin and bound (eq. 28), the
level altitude of a lifted planar state and the classifier's strategy codes
(``trace_ac_models``), and set the one generated line of the copied ``trace_internal.h``,
:data:`AC_MACRO`, to 1: the fixed sources compile their AC code only then, so a library whose
models never choose AC (the default set) carries none of it and its ``generated/`` is the
verbatim copies and ``trace_data.c`` as before.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from codegen.emit import ArrayPool, half_weights, ints, model, real, struct
from codegen.export import ModelIR, export_model
from trace_ocp.config import DEFAULT_BUMP_SETTINGS, DEFAULT_CONFIG, BumpSettings, TraceConfig
from trace_ocp.encounter import DETECTION_REL_TOL

C_DIR = Path(__file__).resolve().parent / "c"
# Files copied from codegen/c into generated/ (relative paths, sorted): verbatim, but for the
# AC_MACRO line of INTERNAL_HEADER in a library that can choose AC.
FIXED_FILES = ("CMakeLists.txt", "Makefile", "examples/main.c", "include/trace.h",
               "src/trace_decide.c", "src/trace_detect.c", "src/trace_internal.h",
               "src/trace_minsnap.c", "src/trace_models.c", "src/trace_compat.c",
               "src/trace_loop.c")
DATA_FILE = "src/trace_data.c"
# Feature maps that trace_models.c (trace__features) implements: C id and the feature names of
# learn/features.py version FEATURES_VERSION they were ported from. The generator refuses a
# model whose feature definition differs (a changed features.py must be ported first).
C_FEATURES_VERSION = 1
C_FEATURES = {
    "paper": (0, ("p_a_x_m", "p_a_y_m", "v_a_x_mps", "v_a_y_mps", "p_b_x_m", "p_b_y_m",
                  "v_b_x_mps", "v_b_y_mps")),
    "relative": (1, ("r_e_m", "r_n_m", "vb_e_mps", "vb_n_mps", "speed_a_mps", "speed_b_mps",
                     "approach_angle_rad", "closing_speed_mps", "miss_distance_m",
                     "speed_min_mps", "speed_max_mps", "speed_ratio", "sc_headroom_mps")),
    # relative and the decision's predicted t_col (its pivot t3, passed to trace__features).
    "relative_tcol": (2, ("r_e_m", "r_n_m", "vb_e_mps", "vb_n_mps", "speed_a_mps",
                          "speed_b_mps", "approach_angle_rad", "closing_speed_mps",
                          "miss_distance_m", "speed_min_mps", "speed_max_mps", "speed_ratio",
                          "sc_headroom_mps", "t_col_s")),
}
FEATURE_KINDS = {kind: (cid, len(names)) for kind, (cid, names) in C_FEATURES.items()}
MODEL_SLOTS = ("strategy", "sc_t2_s", "sc_delta_v_mps", "dc_t2_s", "dc_phi_rad")
# SC's regressors: left out of the data (NULL in trace_decision_models) for a policy that never
# flies SC (DecisionPolicy.allow_sc False, the robust policy: 2.0 kB of the default set's
# 23.4 kB on a Cortex-M4).
SC_REGRESSOR_SLOTS = ("sc_t2_s", "sc_delta_v_mps")
# The bump's regressors (learn.zoo.BP_OUTPUTS, bump.PARAM_NAMES order: trace_bump_models.params)
# and the strategy sets the C decides among (trace.h enum trace_strategy: the data set's codes).
BP_SLOTS = ("bp_t_peak_s", "bp_t_end_s", "bp_lateral_m", "bp_split")
# AC's regressors (learn.zoo.STRATEGY_OUTPUTS["AC"]: trace_ac_models' order).
AC_SLOTS = ("ac_t2_s", "ac_psi_rad")
SC_DC, SC_DC_BP, SC_DC_AC = ("SC", "DC"), ("SC", "DC", "BP"), ("SC", "DC", "AC")
STRATEGY_SETS = (SC_DC, SC_DC_BP, SC_DC_AC)
STRATEGY_CODES = {"SC": 0, "DC": 1, "AC": 2, "BP": 3}
AC_MARGIN_SLOT = "ac_psi_rad"  # the one AC output a margin raises (learn/models.py)
# The line of codegen/c/src/trace_internal.h that the generator sets for a set that can choose
# AC (its value 1 compiles the fixed sources' AC code in); every other byte is copied.
INTERNAL_HEADER = "src/trace_internal.h"
AC_MACRO = "#define TRACE_HAS_AC 0"
BUMP_DIRECTIONS = {"miss": 0, "left": 1}  # enum trace_bump_direction
BUMP_MARGIN_SLOT = "bp_lateral_m"  # the one bump output a margin raises (learn/models.py)
# Relative residual accepted from the scaled minimum-snap solve: minsnap.RESIDUAL_TOL (~5e6
# epsilons) in the double build; in the float build ~800 float epsilons (measured residuals,
# docs/onboard.md).
RESIDUAL_TOL_DOUBLE = 1e-9
RESIDUAL_TOL_FLOAT = 1e-4


@dataclass
class DecisionSpec:
    """What the generator needs to know about the decision models.

    ``models`` maps each slot of :data:`MODEL_SLOTS` to a fitted estimator or a number, and
    ``feature_sets`` each slot to the feature set it reads ('paper' or 'relative'). Margins
    (SI: m/s, rad) are added to the raw δV and φ predictions before clipping, as
    :meth:`trace_ocp.learn.DecisionModels.finish` does. ``policy`` holds the fields of
    :class:`trace_ocp.decide.decide.DecisionPolicy` (None: the paper's policy).
    """

    models: dict[str, Any]
    feature_sets: dict[str, str]
    format_version: int
    dataset_sha256: str
    models_sha256: str
    source: str
    sc_delta_v_margin_mps: float = 0.0
    dc_phi_margin_rad: float = 0.0
    policy: dict[str, Any] | None = None
    notes: list[str] = field(default_factory=list)
    strategies: tuple[str, ...] = SC_DC
    bp_lateral_margin_m: float = 0.0
    ac_psi_margin_rad: float = 0.0

    @property
    def slots(self) -> tuple[str, ...]:
        """The models of the decision: :data:`MODEL_SLOTS`, with BP also :data:`BP_SLOTS`,
        with AC also :data:`AC_SLOTS`."""
        return (MODEL_SLOTS + (BP_SLOTS if "BP" in self.strategies else ())
                + (AC_SLOTS if "AC" in self.strategies else ()))

    @property
    def has_ac(self) -> bool:
        """Whether the models can choose AC (the C compiles its AC code: :data:`AC_MACRO`)."""
        return "AC" in self.strategies

    @property
    def flies_sc(self) -> bool:
        """Whether the compiled-in policy can fly SC (``allow_sc``; the paper's policy does)."""
        return bool((self.policy or {}).get("allow_sc", True))

    @property
    def emitted_slots(self) -> tuple[str, ...]:
        """The models written into the C data: :attr:`slots` without the SC regressors
        (:data:`SC_REGRESSOR_SLOTS`) when the policy never flies SC. The classifier keeps its
        SC class (a policy that turns SC into DC still needs to know when SC was chosen)."""
        return tuple(s for s in self.slots if self.flies_sc or s not in SC_REGRESSOR_SLOTS)

    def __post_init__(self) -> None:
        self.strategies = tuple(self.strategies)
        if self.strategies not in STRATEGY_SETS:
            raise ValueError(f"strategies: the C library decides among "
                             f"{' or '.join(str(list(s)) for s in STRATEGY_SETS)}, got "
                             f"{list(self.strategies)}")
        missing = [s for s in self.slots if s not in self.models or s not in self.feature_sets]
        if missing:
            raise ValueError(f"models: missing {missing}")
        from trace_ocp.learn.features import FEATURE_NAMES, FEATURES_VERSION

        for slot, kind in self.feature_sets.items():
            if kind not in C_FEATURES:
                raise ValueError(f"feature_sets: {slot} reads {kind!r}, the C library computes "
                                 f"{sorted(C_FEATURES)} only")
            if (FEATURES_VERSION != C_FEATURES_VERSION
                    or tuple(FEATURE_NAMES[kind]) != C_FEATURES[kind][1]):
                raise ValueError(f"feature_sets: learn/features.py {kind!r} (version "
                                 f"{FEATURES_VERSION}) is not the definition trace_models.c "
                                 "implements; port it (codegen/c/src/trace_models.c, "
                                 "codegen/generate.py C_FEATURES)")

    @classmethod
    def from_models(cls, models: Any, source: str, policy: Any = None) -> DecisionSpec:
        """From a :class:`trace_ocp.learn.DecisionModels` (the committed ones: ``load()``)."""
        manifest = models.manifest
        digest = hashlib.sha256(json.dumps({k: v for k, v in manifest.items()
                                            if k != "margin"}, sort_keys=True).encode())
        return cls(models=dict(models.estimators), feature_sets=dict(models.feature_sets),
                   format_version=int(manifest["format_version"]),
                   dataset_sha256=str(manifest["data_sha256"]),
                   models_sha256=digest.hexdigest(), source=source,
                   sc_delta_v_margin_mps=float(models.margins["sc_delta_v_mps"]),
                   dc_phi_margin_rad=float(models.margins["dc_phi_rad"]),
                   policy=None if policy is None else policy.to_dict(),
                   notes=[f"Safety margin: quantile {manifest['margin']['quantile']} of the CV "
                          "residuals (learn/models.py)."],
                   strategies=tuple(models.strategies),
                   bp_lateral_margin_m=float(models.margins.get(BUMP_MARGIN_SLOT, 0.0)),
                   ac_psi_margin_rad=float(models.margins.get(AC_MARGIN_SLOT, 0.0)))


def export_spec(spec: DecisionSpec) -> list[ModelIR]:
    irs = []
    codes = None if spec.strategies == SC_DC else {s: STRATEGY_CODES[s] for s in spec.strategies}
    for slot in spec.emitted_slots:
        kind_id, n_in = FEATURE_KINDS[spec.feature_sets[slot]]
        ir = export_model(slot, spec.models[slot], n_in, classifier=slot == "strategy",
                          class_codes=codes if slot == "strategy" else None)
        ir.feature_kind = kind_id
        ir.source += f" on the {spec.feature_sets[slot]!r} features"
        irs.append(ir)
    return irs


def params_c(config: TraceConfig) -> str:
    fields = [
        ("d_col_m", real(config.d_col_m)),
        ("detection_rel_tol (encounter.DETECTION_REL_TOL)", real(DETECTION_REL_TOL)),
        ("horizon_s", real(config.horizon_s)),
        ("v_max_mps", real(config.v_max_mps)),
        ("mu", real(config.mu)),
        ("t2_min_s", real(config.t2_min_s)),
        ("phi_max_rad (np.deg2rad(phi_max_deg))", real(np.deg2rad(config.phi_max_deg))),
        ("residual_tol (minsnap.RESIDUAL_TOL in double; see codegen/generate.py)",
         "TRACE_RESIDUAL_TOL"),
    ]
    return struct("trace_params", "trace_default_params", fields, static=False,
                  comment="TraceConfig (SPEC.md 1): the fixed parameters the decision uses")


def policy_c(policy: dict[str, Any] | None, config: TraceConfig) -> str:
    p = {"detection_radius_m": None, "sc_min_speed_gap_mps": 0.0, "sc_max_p_dc": None,
         "allow_sc": True, **(policy or {})}
    radius = config.d_col_m if p["detection_radius_m"] is None else p["detection_radius_m"]
    if radius < config.d_col_m:
        raise ValueError(f"policy: detection_radius_m {radius} < d_col {config.d_col_m}")
    inner = [("detection_radius_m", real(radius)),
             ("sc_min_speed_gap_mps", real(p["sc_min_speed_gap_mps"])),
             ("sc_max_p_dc (2: no rule)", real(2.0 if p["sc_max_p_dc"] is None
                                              else p["sc_max_p_dc"])),
             ("allow_sc", str(int(bool(p["allow_sc"]))))]
    return "{" + ", ".join(f"{v} /* {k} */" for k, v in inner) + "}"


def bump_c(spec: DecisionSpec, names: dict[str, str], class_codes: list[int],
           config: TraceConfig, settings: BumpSettings) -> tuple[str, str]:
    """C text of the bump's ``trace_bump_models`` and its name: the box and start of
    bump.bump_bounds, the margins of DecisionModels.bump_params, the direction rule."""
    from trace_ocp.maneuvers.waypoints import bump_bounds

    t2, lower, upper = bump_bounds(config, settings)
    peak, end = BP_SLOTS.index("bp_t_peak_s"), BP_SLOTS.index("bp_t_end_s")
    if not upper[peak] < lower[end]:
        raise ValueError(f"config: the bump box has t_peak up to {upper[peak]} s and t_end "
                         f"from {lower[end]} s; the peak must come first")
    if settings.direction not in BUMP_DIRECTIONS:
        raise ValueError(f"settings: direction {settings.direction!r} is not one of "
                         f"{sorted(BUMP_DIRECTIONS)}")
    margin = [spec.bp_lateral_margin_m if slot == BUMP_MARGIN_SLOT else 0.0
              for slot in BP_SLOTS]

    def vec(values: Any) -> str:
        return "{" + ", ".join(real(v) for v in values) + "}"

    codes = "bump_class_codes"
    text = ints("int8_t", codes, np.asarray(class_codes),
                "strategy codes of the classifier's classes (classes_ order)")
    text += "\n" + struct("trace_bump_models", "bump_models", [
        (f"params ({', '.join(BP_SLOTS)})",
         "{" + ", ".join(f"&{names[slot]}" for slot in BP_SLOTS) + "}"),
        ("margin (the lateral offset's safety margin)", vec(margin)),
        ("lower (bump.bump_bounds)", vec(lower)),
        ("upper (bump.bump_bounds)", vec(upper)),
        ("t2_s (bump.bump_bounds: the fixed start)", real(t2)),
        (f"direction ({settings.direction!r})", str(BUMP_DIRECTIONS[settings.direction])),
        ("n_classes", str(len(class_codes))), ("class_codes", codes)],
        comment="the bump (BP): trace_ocp/maneuvers/bump.py, learn.DecisionModels.bump_params")
    return text, "bump_models"


def ac_c(spec: DecisionSpec, names: dict[str, str], class_codes: list[int],
         config: TraceConfig) -> tuple[str, str]:
    """C text of AC's ``trace_ac_models`` and its name: the two regressors, ψ's margin and
    bound (eq. 28, DecisionModels.finish), the level altitude of a lifted planar state
    (scenario.lift_states) and the classifier's strategy codes."""
    from trace_ocp.scenario import LEVEL_ALTITUDE_M

    codes = "ac_class_codes"
    text = ints("int8_t", codes, np.asarray(class_codes),
                "strategy codes of the classifier's classes (classes_ order)")
    text += "\n" + struct("trace_ac_models", "ac_models", [
        ("ac_t2_s", f"&{names['ac_t2_s']}"), ("ac_psi_rad", f"&{names['ac_psi_rad']}"),
        ("psi_margin_rad (the safety margin)", real(spec.ac_psi_margin_rad)),
        ("psi_max_rad (np.deg2rad(psi_max_deg), eq. 28)", real(np.deg2rad(config.psi_max_deg))),
        ("level_altitude_m (scenario.LEVEL_ALTITUDE_M)", real(LEVEL_ALTITUDE_M)),
        ("n_classes", str(len(class_codes))), ("class_codes", codes)],
        comment="the altitude change (AC): waypoints.ac_velocity, learn.DecisionModels.finish")
    return text, "ac_models"


def data_c(spec: DecisionSpec, config: TraceConfig = DEFAULT_CONFIG,
           bump_settings: BumpSettings = DEFAULT_BUMP_SETTINGS) -> str:
    """The text of trace_data.c."""
    irs = export_spec(spec)
    kinds = sorted({spec.feature_sets[s] for s in spec.slots})
    lines = [
        "/*",
        " * trace_data.c - GENERATED by `python -m codegen`; do not edit (docs/onboard.md).",
        f" * Models: {spec.source}",
        f" * Model format version {spec.format_version}; feature sets {', '.join(kinds)}.",
        f" * Data set sha256 {spec.dataset_sha256}",
        f" * Models sha256   {spec.models_sha256}",
    ]
    lines += [f" * {note}" for note in spec.notes]
    lines += [
        " */",
        '#include "trace_internal.h"',
        "",
        "#ifdef TRACE_FLOAT",
        f"#define TRACE_RESIDUAL_TOL {real(RESIDUAL_TOL_FLOAT)}f",
        "#else",
        f"#define TRACE_RESIDUAL_TOL {real(RESIDUAL_TOL_DOUBLE)}",
        "#endif",
        "",
    ]
    half = half_weights(irs)
    if not half and any(ir.kind == "mlp" for ir in irs):
        # The half storage needs binary16 weights (`python -m trace_ocp half`): a build asking
        # for it on other weights stops here rather than compile mistyped arrays.
        lines += ["#ifdef TRACE_HALF_WEIGHTS",
                  '#error "TRACE_HALF_WEIGHTS needs IEEE half MLP weights (python -m trace_ocp '
                  'half)"',
                  "#endif", ""]
    lines.append(params_c(config))
    names = {}
    pool = ArrayPool()
    for ir in irs:
        text, name = model(ir, pool, half)
        lines += [text]
        names[ir.name] = name
    bump = "NULL"
    if "BP" in spec.strategies:
        text, bump = bump_c(spec, names, irs[0].class_codes or [], config, bump_settings)
        lines.append(text)
        bump = f"&{bump}"
    ac: list[tuple[str, str]] = []
    if spec.has_ac:
        text, name = ac_c(spec, names, irs[0].class_codes or [], config)
        lines.append(text)
        ac = [("ac (TRACE_HAS_AC)", f"&{name}")]
    lines.append(struct("trace_decision_models", "trace_default_models", [
        ("format_version", str(int(spec.format_version))),
        ("dataset_sha256", f'"{spec.dataset_sha256}"'),
        ("models_sha256", f'"{spec.models_sha256}"'),
        ("feature_kind_name", f'"{",".join(kinds)}"'),
        *[(slot if slot in names else f"{slot} (NULL: the policy never flies SC)",
           f"&{names[slot]}" if slot in names else "NULL") for slot in MODEL_SLOTS],
        ("sc_delta_v_margin_mps", real(spec.sc_delta_v_margin_mps)),
        ("dc_phi_margin_rad", real(spec.dc_phi_margin_rad)),
        ("policy (decide.DecisionPolicy)", policy_c(spec.policy, config)),
        ("bump (NULL: SC/DC only)", bump),
        *ac,
    ], static=False, comment="the decision: the five models, margins and policy"))
    return "\n".join(lines)


def generate(spec: DecisionSpec, out_dir: str | Path,
             config: TraceConfig = DEFAULT_CONFIG,
             bump_settings: BumpSettings = DEFAULT_BUMP_SETTINGS) -> list[Path]:
    """Write the library into ``out_dir`` (created); returns the files written, sorted.

    Files of ``out_dir`` that the generator does not write are left alone (README.md).
    """
    out = Path(out_dir)
    written = []
    for rel in FIXED_FILES:
        dst = out / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        if rel == INTERNAL_HEADER and spec.has_ac:
            text = (C_DIR / rel).read_text(encoding="utf-8")
            if text.count(AC_MACRO) != 1:
                raise ValueError(f"{C_DIR / rel}: must hold the line {AC_MACRO!r} once")
            dst.write_text(text.replace(AC_MACRO, AC_MACRO[:-1] + "1"), encoding="utf-8")
        else:
            shutil.copyfile(C_DIR / rel, dst)
        written.append(dst)
    dst = out / DATA_FILE
    dst.write_text(data_c(spec, config, bump_settings), encoding="utf-8")
    written.append(dst)
    return sorted(written)
