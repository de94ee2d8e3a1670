/*
 * trace_internal.h - types shared by the fixed sources and the generated trace_data.c.
 *
 * The models are described by plain const structs pointing at static const arrays, so that the
 * evaluators (trace_models.c) are fixed code and only trace_data.c changes when the models do.
 */
#ifndef TRACE_INTERNAL_H
#define TRACE_INTERNAL_H

#include <math.h>
#include <stddef.h>
#include <stdint.h>

#include "trace.h"

/* 1 when the compiled-in models can choose AC (altitude change, paper eqs. 26-28): the AC code
 * of trace_decide.c, trace_compat.c and trace_loop.c is compiled only then, so that a library
 * whose models never choose AC carries none of it. The generator writes this one line of the
 * copy in generated/src (codegen/generate.py: AC_MACRO); every other byte of this file is
 * copied verbatim. */
#define TRACE_HAS_AC 0

/* Literals and libm calls in the precision of trace_real, so that the float build never
 * promotes to double (a float build on a Cortex-M4 has no double FPU). */
#define TR(x) ((trace_real)(x))
#ifdef TRACE_FLOAT
#define T_SQRT sqrtf
#define T_FABS fabsf
#define T_EXP expf
#define T_COS cosf
#define T_SIN sinf
#define T_POW powf
#define T_FREXP frexpf
#define T_LDEXP ldexpf
#define T_ISFINITE(x) (isfinite(x))
#else
#define T_SQRT sqrt
#define T_FABS fabs
#define T_EXP exp
#define T_COS cos
#define T_SIN sin
#define T_POW pow
#define T_FREXP frexp
#define T_LDEXP ldexp
#define T_ISFINITE(x) (isfinite(x))
#endif

/* Fixed parameters (TraceConfig, SPEC.md 1) and numerical tolerances, from trace_data.c. */
typedef struct {
    trace_real d_col_m;            /* collision threshold */
    trace_real detection_rel_tol;  /* encounter.DETECTION_REL_TOL: collision if d_min <= d_col
                                      (1 + tol) */
    trace_real horizon_s;          /* t_H = t5 */
    trace_real v_max_mps;
    trace_real mu;                 /* decision-time factor: t2 <= mu t_col */
    trace_real t2_min_s;           /* earliest maneuver start */
    trace_real phi_max_rad;        /* DC bound (eq. 19) */
    trace_real residual_tol;       /* minimum-snap relative residual limit */
} trace_params;

/* ---- models ---------------------------------------------------------------------------- */

enum trace_model_kind {
    TRACE_MODEL_CONSTANT = 0,
    TRACE_MODEL_LINEAR = 1,   /* y = w . x + b */
    TRACE_MODEL_MLP = 2,      /* dense layers */
    TRACE_MODEL_TREES = 3,    /* sum or mean of regression/classification trees */
    TRACE_MODEL_KERNEL = 4    /* y = sum_i alpha_i k(x, x_i) (GP mean, kernel ridge) */
};

enum trace_activation {
    TRACE_ACT_IDENTITY = 0, TRACE_ACT_RELU = 1, TRACE_ACT_TANH = 2, TRACE_ACT_LOGISTIC = 3,
    TRACE_ACT_SOFTMAX = 4          /* the layer's outputs together (multi-class output) */
};

/* How a classifier turns its output into a class index (classes_ order): binary rules give
 * class 1 (DC in an SC/DC model) or class 0; the multi-class rules the first largest of
 * n_out outputs, as numpy's argmax. */
enum trace_decision_rule {
    TRACE_RULE_NONE = 0,          /* regressor: the output is the value */
    TRACE_RULE_GT_HALF = 1,       /* class 1 if output > 0.5 (MLP logistic output) */
    TRACE_RULE_GT_ZERO = 2,       /* class 1 if output > 0 (decision function, log-odds) */
    TRACE_RULE_ARGMAX2 = 3,       /* class 1 if output[1] > output[0] (tree probabilities) */
    TRACE_RULE_GE_ZERO = 4,       /* class 1 if output >= 0 (gradient boosting log-odds) */
    TRACE_RULE_ARGMAX = 5,        /* argmax of n_out probabilities (softmax MLP, trees) */
    TRACE_RULE_ARGMAX_LOGIT = 6   /* argmax of n_out raw scores (multi-class gradient
                                     boosting); probabilities by softmax */
};

/* MLP weights stored as IEEE half values (docs/onboard.md "Half-precision weights"). A set
 * whose MLP weights are all binary16 values (`python -m trace_ocp half`) has them written in
 * trace_data.c as TRACE_HALF(bit pattern). Built with -DTRACE_HALF_WEIGHTS the arrays hold the
 * 16-bit patterns (2 bytes a weight: the Cortex-M4 build) and the MLP converts each weight as
 * it reads it (trace_models.c); otherwise TRACE_HALF computes the value at compile time and the
 * weights are trace_real as any other set's, read as they are (no cost on a host). The values
 * are the same either way, exactly (every binary16 value is a float and a double), so both
 * builds decide bit for bit alike. A set with other weights has trace_real arrays and refuses
 * -DTRACE_HALF_WEIGHTS (an #error in its trace_data.c). */
/* The value of a finite binary16 pattern as an arithmetic constant expression, exact in double:
 * sign * (mantissa | implicit bit of a normal number) * 2^(max(exponent, 1) - 25). */
#define TRACE_HALF_EXPONENT(bits) (((bits) >> 10) & 31)
#define TRACE_HALF_POW2(e)                                                                   \
    (((e) & 1 ? 2.0 : 1.0) * ((e) & 2 ? 4.0 : 1.0) * ((e) & 4 ? 16.0 : 1.0)                  \
     * ((e) & 8 ? 256.0 : 1.0) * ((e) & 16 ? 65536.0 : 1.0))
#define TRACE_HALF_CONSTANT(bits)                                                            \
    (((bits) & 0x8000 ? -1.0 : 1.0)                                                          \
     * (double)(((bits) & 1023) | (TRACE_HALF_EXPONENT(bits) ? 1024 : 0))                     \
     * TRACE_HALF_POW2(TRACE_HALF_EXPONENT(bits) ? TRACE_HALF_EXPONENT(bits) : 1)             \
     * 2.98023223876953125e-8 /* 2^-25 */)
#ifdef TRACE_HALF_WEIGHTS
typedef uint16_t trace_weight;
#define TRACE_HALF(bits) (bits)
#else
typedef trace_real trace_weight;
#define TRACE_HALF(bits) ((trace_real)TRACE_HALF_CONSTANT(bits))
#endif

typedef struct {
    int n_in, n_out, activation;   /* activation applied to this layer's output */
    const trace_weight *weights;   /* n_in x n_out, row-major (scikit-learn's coefs_) */
    const trace_real *bias;        /* n_out */
} trace_layer;

typedef struct {
    int n_layers;
    const trace_layer *layers;
} trace_mlp;

/* Trees in one node table. Node k: feature[k] < 0 is a leaf whose values start at
 * values[left[k] * n_values]; otherwise go to left[k] if (float)x[feature[k]] <= threshold[k]
 * else right[k] (indices relative to the tree's first node). Thresholds are scikit-learn's
 * float64 thresholds rounded down to float32: for a float32 feature f, f <= t exactly when
 * f <= round_down_f32(t), which reproduces scikit-learn's float32 comparison bit for bit. */
typedef struct {
    int n_trees, n_values;
    const int32_t *tree_start;     /* first node of each tree */
    const int8_t *feature;
    const float *threshold;
    const uint16_t *left;
    const uint16_t *right;
    const trace_real *values;      /* n_leaves x n_values */
    const uint8_t *tree_features;  /* per tree, the model input each tree feature reads
                                      (feature subsets of bagging), n_trees x n_tree_features;
                                      NULL: identity */
    int n_tree_features;
    int average;                   /* 1: divide the sum by n_trees (forests, bagging) */
    trace_real scale;              /* multiplier of each tree's value (boosting rate) */
    const trace_real *init;        /* n_values added first (boosting prior), or NULL */
} trace_trees;

enum trace_kernel_kind {
    TRACE_KERNEL_RBF = 0,          /* exp(-d^2 / 2) */
    TRACE_KERNEL_MATERN05 = 1,     /* exp(-d) */
    TRACE_KERNEL_MATERN15 = 2,     /* (1 + sqrt3 d) exp(-sqrt3 d) */
    TRACE_KERNEL_MATERN25 = 3,     /* (1 + sqrt5 d + 5 d^2 / 3) exp(-sqrt5 d) */
    TRACE_KERNEL_DOT = 4,          /* sigma0^2 + x . x_i */
    TRACE_KERNEL_CONSTANT = 5      /* 1 */
};

/* One term amplitude * k(x / length_scale, x_i / length_scale); support vectors are stored
 * already divided by the length scales (as scikit-learn divides them before the distance). */
typedef struct {
    int kind;
    trace_real amplitude;
    trace_real sigma0_sq;          /* DOT only */
    const trace_real *length_scale; /* n_in (RBF, Matern); NULL otherwise */
    const trace_real *support;     /* n_support x n_in, divided by the length scales (RBF,
                                      Matern); NULL for DOT and CONSTANT */
} trace_kernel_term;

typedef struct {
    int n_support, n_terms;
    const trace_kernel_term *terms;
    const trace_real *raw_support; /* n_support x n_in, unscaled (DOT terms) */
    const trace_real *alpha;       /* n_support */
} trace_kernel;

typedef struct {
    const char *name;              /* e.g. "strategy", "sc_t2_s" */
    int feature_kind;              /* which feature map it reads (trace_features.c) */
    int kind;                      /* trace_model_kind */
    int n_in, n_out, rule;         /* n_out: outputs of a multi-class classifier, else 1 */
    int class1_is_dc;              /* SC/DC classifier: 1 if class index 1 is DC, 0 if SC */
    /* Input standardisation x' = (x - in_offset) / in_scale (NULL: none), output y * out_scale
     * + out_offset (target normalisation). */
    const trace_real *in_offset;
    const trace_real *in_scale;
    trace_real out_scale, out_offset;
    trace_real constant;           /* CONSTANT */
    const trace_real *linear_w;    /* LINEAR: n_in */
    trace_real linear_b;
    const trace_mlp *mlp;
    const trace_trees *trees;
    const trace_kernel *kernel;
} trace_model;

enum { TRACE_MAX_FEATURES = 16, TRACE_MAX_HIDDEN = 128, TRACE_MAX_KERNEL_TERMS = 4,
       TRACE_MAX_CLASSES = 4 };

/* The rules around the models (trace_ocp/decide.py: DecisionPolicy). */
typedef struct {
    trace_real detection_radius_m; /* maneuver when d_min <= this; d_col: the paper (eq. 4) */
    trace_real sc_min_speed_gap_mps; /* SC only when the speeds differ by at least this */
    trace_real sc_max_p_dc;        /* SC only when p(DC) <= this; > 1: no such rule */
    int allow_sc;                  /* 0: always DC */
} trace_policy;

/* How the bump's offset direction is chosen (BumpSettings.direction, bump.offset_directions). */
enum trace_bump_direction {
    TRACE_BUMP_MISS = 0,           /* "miss": +-n, n the horizontal unit normal of v_A - v_B on
                                      the side of the predicted miss */
    TRACE_BUMP_LEFT = 1,           /* "left": each UAV to its own left */
    TRACE_BUMP_DC = 2              /* "dc": +n, the left normal of v_A - v_B whatever the miss
                                      (DC's side; the in-flight rule, trace_compat.c) */
};

/* The bump (BP, trace_ocp/bump.py) of a decision among SC/DC/BP: its four regressors in
 * bump.PARAM_NAMES order, what DecisionModels.bump_params adds to them (the lateral offset's
 * safety margin, 0 for the others) and the box they are clipped to (bump.bump_bounds), the
 * fixed start, the direction rule, and the strategy codes of the classifier's classes. */
typedef struct {
    const trace_model *params[TRACE_BUMP_N_PARAMS]; /* t_peak_s, t_end_s, lateral_m, split */
    trace_real margin[TRACE_BUMP_N_PARAMS];
    trace_real lower[TRACE_BUMP_N_PARAMS];
    trace_real upper[TRACE_BUMP_N_PARAMS];
    trace_real t2_s;               /* bump_bounds()[0]: t1 + config.t2_min_s */
    int direction;                 /* trace_bump_direction */
    int n_classes;                 /* the classifier's classes ... */
    const int8_t *class_codes;     /* ... as trace_strategy codes, in its classes_ order */
} trace_bump_models;

/* The altitude change (AC, paper eqs. 26-28) of a decision among SC/DC/AC: its two regressors,
 * what DecisionModels.finish adds to psi (the safety margin) and its bound (eq. 28), the level
 * altitude a planar call is lifted to (scenario.lift_states: AC needs the third axis), and the
 * strategy codes of the classifier's classes. */
typedef struct {
    const trace_model *ac_t2_s;
    const trace_model *ac_psi_rad;
    trace_real psi_margin_rad;     /* added to the raw psi before clipping */
    trace_real psi_max_rad;        /* AC bound (eq. 28): np.deg2rad(config.psi_max_deg) */
    trace_real level_altitude_m;   /* z of a lifted planar state (vertical speed 0) */
    int n_classes;                 /* the classifier's classes ... */
    const int8_t *class_codes;     /* ... as trace_strategy codes, in its classes_ order */
} trace_ac_models;

/* The decision's models and how they are wired (trace_data.c). */
typedef struct {
    int format_version;
    const char *dataset_sha256;
    const char *models_sha256;
    const char *feature_kind_name; /* feature sets read, e.g. "relative" */
    const trace_model *strategy;   /* classifier: SC or DC */
    const trace_model *sc_t2_s;    /* SC's regressors: NULL when the policy never flies SC */
    const trace_model *sc_delta_v_mps; /* (allow_sc 0: codegen/generate.py leaves them out) */
    const trace_model *dc_t2_s;
    const trace_model *dc_phi_rad;
    trace_real sc_delta_v_margin_mps; /* safety margins added before clipping */
    trace_real dc_phi_margin_rad;
    trace_policy policy;
    const trace_bump_models *bump; /* the BP strategy; NULL: the classifier chooses SC or DC */
#if TRACE_HAS_AC
    const trace_ac_models *ac;     /* the AC strategy (only in a library that can choose it) */
#endif
} trace_decision_models;

extern const trace_params trace_default_params;
extern const trace_decision_models trace_default_models;

/* ---- internal functions ------------------------------------------------------------------ */

/* encounter.TIE_REL_TOL: two products, speeds or state components closer than this fraction
 * of their magnitudes are a tie (trace__near). It exceeds the single-precision rounding of
 * those quantities (a few 1e-7) by a wide margin, so that the float build breaks the same ties
 * as the double build and the Python (docs/onboard.md, "Float and double"). */
#define TRACE_TIE_REL_TOL TR(1.52587890625e-05) /* 2^-16, exact in both precisions */

/* encounter.near: |a - b| <= TRACE_TIE_REL_TOL (|a| + |b|); symmetric in (a, b). */
int trace__near(trace_real a, trace_real b);
int trace__check_states(const trace_real *a, const trace_real *b, size_t state_len,
                        const trace_params *prm, int *dim);
void trace__detect(const trace_real *a, const trace_real *b, int dim, const trace_params *prm,
                   trace_detection *out);
/* trace__detect(a, b, dim, prm with d_col_m = radius_m)'s conflict, given det from
 * trace__detect(a, b, dim, prm) (the same closest approach). */
int trace__within(const trace_real *a, const trace_real *b, int dim, trace_real radius_m,
                  const trace_params *prm, const trace_detection *det);
/* 0 if the first state is UAV-A, 1 if the second is; *tie set when the state order decided. */
int trace__designate(const trace_real *s1, const trace_real *s2, int dim, int *tie);
int trace__faster(const trace_real *s1, const trace_real *s2, int dim);
enum { TRACE_FEATURES_PAPER = 0, TRACE_FEATURES_RELATIVE = 1, TRACE_FEATURES_RELATIVE_TCOL = 2,
       TRACE_N_FEATURE_KINDS = 3 };
/* relative has 13 features; relative_tcol is the same 13 (the same operations), then t_col */
enum { TRACE_N_RELATIVE_FEATURES = 13 };
int trace__features(int kind, const trace_real *sa, const trace_real *sb, int dim,
                    trace_real v_max_mps, trace_real t_col_s, trace_real *out);
void trace__model_eval(const trace_model *m, const trace_real *x, trace_real *y);
/* 1 for DC, 0 for SC; *p_dc the classifier's probability of DC (predict_proba). */
int trace__model_class(const trace_model *m, const trace_real *x, trace_real *p_dc);
/* The class index (classes_ order, predict) and proba[0 .. n_classes - 1] (predict_proba); a
 * binary classifier has 2 classes, a multi-class one n_out. */
int trace__model_class_index(const trace_model *m, const trace_real *x, trace_real *proba);
/* The own minimum-snap coefficients through the five waypoints (trace_minsnap.c); line_dev:
 * NULL, or the waypoints' deviations from the line waypoints[0] + v_start t_i as the caller
 * constructed them (TRACE_MAX_DIM per waypoint), which the solve then takes as its data. */
int trace__minsnap(const trace_real *times, const trace_real *waypoints,
                   const trace_real *line_dev, int dim, const trace_real *v_start,
                   const trace_real *v_end, trace_real residual_tol,
                   trace_real *coefficients, trace_real *residual);

/* ---- the decision in flight (trace_compat.c, trace_loop.c) -------------------------------- */

/* The compatibility rule around the models under noise and the plan check's repair scale
 * (trace_ocp/decide/loop/compat.py: CompatibleModels). trace__decide_with(..., NULL, ...) is
 * trace_decide. */
typedef struct {
    trace_real sigma_position_m;   /* sigma of the estimate per axis (the sensor's / sqrt(W)) */
    trace_real sigma_velocity_mps;
    trace_real ambiguity_sigmas;   /* a side or speed order is trusted beyond this many sigma */
    trace_real alone_factor;       /* the bump flown as if alone: this times its offset */
    trace_real scale;              /* the repair: attributes scaled by this (1: none) ... */
    trace_real floor_rad;          /* ... and grown by at least (scale - 1) times these */
    trace_real floor_m;
    trace_real speed_limit_mps;    /* the largest speed accepted in a state (a sensed one) */
    int half_split;                /* 1 under noise: the rule applies, the bump's split is 1/2 */
} trace_compat;

/* What the rule did to one decision (trace__compat_strategy). */
typedef struct {
    int along_dc;                  /* BP along DC's side (TRACE_BUMP_DC): the overtaking rule */
    int alone;                     /* BP flown as if alone (alone_factor times the offset) */
} trace_compat_flags;

/* The strategy under the rule (CompatibleModels.predict, before the policy) of the classifier's
 * strategy on the designation-ordered pair sa, sb with pivot t3; has_bump: the models can
 * choose BP. */
int trace__compat_strategy(const trace_compat *rule, const trace_real *sa,
                           const trace_real *sb, int dim, trace_real t3, int strategy,
                           int has_bump, trace_compat_flags *flags);
/* The attributes under the rule: DC's phi (*attribute) or BP's parameters bump[] (split,
 * alone, scale; *attribute its lateral offset), after the models' margins and clipping. */
void trace__compat_attributes(const trace_compat *rule, const trace_params *prm,
                              const trace_bump_models *bump_models, int strategy,
                              const trace_compat_flags *flags, trace_real *attribute,
                              trace_real *bump);
/* trace_decide with the rule (NULL: none); the flags it applied in *flags if not NULL. */
int trace__decide_with(const trace_real *own_state, const trace_real *other_state,
                       size_t state_len, const trace_compat *rule, trace_decision *out,
                       size_t out_size, trace_compat_flags *flags);
/* The septic smoothstep s(tau) (bump.smoothstep7) or its first or second derivative. */
trace_real trace__smoothstep7(trace_real tau, int order);

#endif /* TRACE_INTERNAL_H */
