/*
 * trace_decide.c - the online decision of one UAV (trace_ocp/decide.py, paper Fig. 3).
 *
 * detection -> designation -> features -> strategy and attributes (the learned models) ->
 * clipping to the bounds -> waypoints of the reciprocal maneuver (trace_ocp/maneuvers.py: plan)
 * -> the own minimum-snap coefficients. With models that can choose the bump (BP,
 * trace_ocp/bump.py) the BP decision instead gives the bump's four parameters, the offset
 * directions and shares (bump.offset_directions) and the own reference p + v t + Delta beta(t)
 * written exactly as the piecewise polynomial of the other strategies. With models that can
 * choose AC (TRACE_HAS_AC) the decision is made in 3-D (planar states lifted as
 * scenario.lift_states lifts them) and AC tilts both UAVs' velocity in its vertical plane,
 * UAV-A up and UAV-B down (eqs. 26-28, waypoints.ac_velocity). Everything after the
 * designation is computed from the designation-ordered pair (UAV-A first), which both UAVs
 * form identically from the unordered pair of states: that makes the decision reciprocal bit
 * for bit.
 */
#include <string.h>

#include "trace_internal.h"

/* maneuvers.t2_bounds: 1 and the interval when a maneuver fits before t_col, else 0. */
static int t2_bounds(trace_real t_col, const trace_params *prm, trace_real *lo, trace_real *hi)
{
    trace_real late;
    if (!(t_col > TR(0.0))) {
        return 0; /* already inside d_col */
    }
    *lo = TR(0.0) + prm->t2_min_s;
    *hi = TR(0.0) + prm->mu * (t_col - TR(0.0));
    if (*hi < *lo) {
        return 0;
    }
    if (TR(2.0) * t_col - *hi > prm->horizon_s - prm->t2_min_s) {
        return 0;
    }
    late = TR(2.0) * t_col - (prm->horizon_s - prm->t2_min_s);
    *lo = late > *lo ? late : *lo;
    return 1;
}

enum { BUMP_T_PEAK = 0, BUMP_T_END = 1, BUMP_LATERAL = 2, BUMP_SPLIT = 3 }; /* PARAM_NAMES */

static trace_real clip(trace_real x, trace_real lo, trace_real hi)
{
    x = x < lo ? lo : x;
    return x > hi ? hi : x;
}

static trace_real speed(const trace_real *s, int dim)
{
    trace_real q = s[dim] * s[dim] + s[dim + 1] * s[dim + 1];
    if (dim == 3) {
        q += s[dim + 2] * s[dim + 2];
    }
    return T_SQRT(q);
}

/* The classifier's strategy code and its probability of DC: SC/DC models by their binary
 * rule; with AC or the bump by the strategy codes of the classifier's classes. */
static int classify(const trace_decision_models *m, const trace_real *x, trace_real *p_dc)
{
    trace_real proba[TRACE_MAX_CLASSES];
#if TRACE_HAS_AC
    const int n_classes = m->ac->n_classes;
    const int8_t *codes = m->ac->class_codes;
#else
    const trace_bump_models *bump = m->bump;
    int n_classes;
    const int8_t *codes;
#endif
    int index, k;
#if !TRACE_HAS_AC
    if (bump == NULL) {
        return trace__model_class(m->strategy, x, p_dc) ? TRACE_STRATEGY_DC
                                                         : TRACE_STRATEGY_SC;
    }
    n_classes = bump->n_classes;
    codes = bump->class_codes;
#endif
    index = trace__model_class_index(m->strategy, x, proba);
    *p_dc = TR(0.0); /* learn.models.class_probabilities: 0 for a class never seen */
    for (k = 0; k < n_classes; ++k) {
        if (codes[k] == TRACE_STRATEGY_DC) {
            *p_dc = proba[k];
        }
    }
    return codes[index];
}

/* The learned decision on the designated pair: learn.DecisionModels.predict (features, the
 * models, margins, clipping to the bounds; DecisionModels.bump_params for BP, which has a
 * fixed t2 and bump[] its four parameters), the in-flight rule (rule, NULL: none;
 * trace_compat.c) and DecisionPolicy.prefer_dc. */
static int predict(const trace_decision_models *m, const trace_params *prm,
                   const trace_real *sa, const trace_real *sb, int dim, trace_real t3,
                   trace_real t2_lo, trace_real t2_hi, const trace_compat *rule,
                   trace_compat_flags *flags, int *strategy, trace_real *t2,
                   trace_real *attribute, trace_real *bump)
{
    const trace_model *all[5 + TRACE_BUMP_N_PARAMS + 2 * TRACE_HAS_AC];
    trace_real x[TRACE_N_FEATURE_KINDS][TRACE_MAX_FEATURES], y[2], p_dc = TR(0.0);
    trace_real v_a = speed(sa, dim), v_b = speed(sb, dim);
    const trace_policy *policy = &m->policy;
    int have[TRACE_N_FEATURE_KINDS] = {0, 0, 0}, k, switch_dc, n_models = 5;
    all[0] = m->strategy;
    all[1] = m->sc_t2_s;
    all[2] = m->sc_delta_v_mps;
    all[3] = m->dc_t2_s;
    all[4] = m->dc_phi_rad;
    if (m->bump != NULL) {
        for (k = 0; k < TRACE_BUMP_N_PARAMS; ++k) {
            all[n_models++] = m->bump->params[k];
        }
    }
#if TRACE_HAS_AC
    all[n_models++] = m->ac->ac_t2_s;
    all[n_models++] = m->ac->ac_psi_rad;
#endif
    for (k = 0; k < n_models; ++k) { /* every feature set in use, as DecisionModels.features */
        int kind = all[k] != NULL ? all[k]->feature_kind : m->strategy->feature_kind;
        int twin = kind == TRACE_FEATURES_RELATIVE ? TRACE_FEATURES_RELATIVE_TCOL
                   : kind == TRACE_FEATURES_RELATIVE_TCOL ? TRACE_FEATURES_RELATIVE : kind;
        if (have[kind]) {
            continue;
        }
        if (twin != kind && have[twin]) {
            /* relative and relative_tcol share their first 13 features (the atan2 and square
             * roots of trace__features once: the SC/DC/AC sets use both sets) */
            memcpy(x[kind], x[twin], TRACE_N_RELATIVE_FEATURES * sizeof(trace_real));
            x[kind][TRACE_N_RELATIVE_FEATURES] = t3;
        } else {
            int status = trace__features(kind, sa, sb, dim, prm->v_max_mps, t3, x[kind]);
            if (status != TRACE_OK) {
                return status;
            }
        }
        have[kind] = 1;
    }
    *strategy = classify(m, x[m->strategy->feature_kind], &p_dc);
    if (rule != NULL) {
        *strategy = trace__compat_strategy(rule, sa, sb, dim, t3, *strategy, m->bump != NULL,
                                           flags);
    }
    /* Without SC's regressors (left out of the data when the policy never flies SC) SC is
     * flown as DC too. */
    switch_dc = !policy->allow_sc || m->sc_t2_s == NULL || m->sc_delta_v_mps == NULL;
    if (policy->sc_min_speed_gap_mps > TR(0.0)) {
        switch_dc = switch_dc || T_FABS(v_a - v_b) < policy->sc_min_speed_gap_mps;
    }
    if (policy->sc_max_p_dc <= TR(1.0)) {
        switch_dc = switch_dc || p_dc > policy->sc_max_p_dc;
    }
    if (*strategy == TRACE_STRATEGY_SC && switch_dc) {
        *strategy = TRACE_STRATEGY_DC;
    }
    if (*strategy == TRACE_STRATEGY_SC) {
        trace_real lo = v_a < v_b ? v_a : v_b, hi = v_a > v_b ? v_a : v_b;
        trace_real dv_max = lo < prm->v_max_mps - hi ? lo : prm->v_max_mps - hi;
        trace__model_eval(m->sc_t2_s, x[m->sc_t2_s->feature_kind], y);
        *t2 = y[0];
        trace__model_eval(m->sc_delta_v_mps, x[m->sc_delta_v_mps->feature_kind], y);
        *attribute = clip(y[0] + m->sc_delta_v_margin_mps, TR(0.0),
                          dv_max > TR(0.0) ? dv_max : TR(0.0));
    } else if (*strategy == TRACE_STRATEGY_DC) {
        trace__model_eval(m->dc_t2_s, x[m->dc_t2_s->feature_kind], y);
        *t2 = y[0];
        trace__model_eval(m->dc_phi_rad, x[m->dc_phi_rad->feature_kind], y);
        *attribute = clip(y[0] + m->dc_phi_margin_rad, TR(0.0), prm->phi_max_rad);
        if (rule != NULL) {
            trace__compat_attributes(rule, prm, m->bump, *strategy, flags, attribute, bump);
        }
    } else if (*strategy == TRACE_STRATEGY_BP && m->bump != NULL) {
        const trace_bump_models *b = m->bump;
        for (k = 0; k < TRACE_BUMP_N_PARAMS; ++k) {
            trace__model_eval(b->params[k], x[b->params[k]->feature_kind], y);
            bump[k] = clip(y[0] + b->margin[k], b->lower[k], b->upper[k]);
            if (!T_ISFINITE(bump[k])) {
                return TRACE_ERR_NUMERIC;
            }
        }
        *t2 = b->t2_s; /* fixed: not clipped to t2_bounds (DecisionModels.finish) */
        *attribute = bump[BUMP_LATERAL];
        if (rule != NULL) {
            trace__compat_attributes(rule, prm, b, *strategy, flags, attribute, bump);
        }
        return TRACE_OK;
#if TRACE_HAS_AC
    } else if (*strategy == TRACE_STRATEGY_AC) {
        const trace_ac_models *ac = m->ac;
        trace__model_eval(ac->ac_t2_s, x[ac->ac_t2_s->feature_kind], y);
        *t2 = y[0];
        trace__model_eval(ac->ac_psi_rad, x[ac->ac_psi_rad->feature_kind], y);
        *attribute = clip(y[0] + ac->psi_margin_rad, TR(0.0), ac->psi_max_rad); /* eq. 28 */
        if (rule != NULL) {
            trace__compat_attributes(rule, prm, m->bump, *strategy, flags, attribute, bump);
        }
#endif
    } else {
        return TRACE_ERR_NUMERIC; /* a class code the library cannot fly (not generated) */
    }
    *t2 = clip(*t2, t2_lo, t2_hi);
    return TRACE_OK;
}

#ifdef TRACE_FLOAT
/* sqrt(x^2 + y^2) for the bump's normal, with both operands scaled by the power of two that
 * brings the larger into [0.5, 1), so that the squares of tiny velocity differences do not
 * underflow (the fuzzer found a unit normal of length 1.1 without the scaling). */
static float norm2(float x, float y)
{
    float ax = fabsf(x), ay = fabsf(y), big = ax > ay ? ax : ay;
    int e;
    if (big == 0.0f || !isfinite(big)) {
        return ax + ay; /* 0, or inf / NaN (not reached: the states are finite) */
    }
    (void)frexpf(big, &e);
    ax = ldexpf(ax, -e);
    ay = ldexpf(ay, -e);
    return ldexpf(sqrtf(ax * ax + ay * ay), e);
}
#else
/* sqrt(x^2 + y^2) as Python's math.hypot gives it (bump._left): correctly rounded in all but
 * rare cases, where libm's hypot is off by an ulp in ~0.2 % of them (glibc 2.36). Both operands
 * are scaled by the power of two that brings the larger into [0.5, 1); the sum of squares is
 * formed exactly as a double plus a small remainder (Dekker's products, Knuth's TwoSum), and
 * the rounded square root is corrected once by Newton's step on the exact residual. */
#define NORM2_SPLIT 134217729.0 /* Veltkamp's split of a double in two halves: 2^27 + 1 */

static double two_sum_error(double a, double b, double s)
{
    double bv = s - a;
    return (a - (s - bv)) + (b - bv);
}

static double two_product_error(double a, double b, double p)
{
    double ta = NORM2_SPLIT * a, tb = NORM2_SPLIT * b;
    double ah = ta - (ta - a), bh = tb - (tb - b);
    double al = a - ah, bl = b - bh;
    return ((ah * bh - p) + ah * bl + al * bh) + al * bl;
}

static double norm2(double x, double y)
{
    double ax = fabs(x), ay = fabs(y), big = ax > ay ? ax : ay, px, py, s, lo, h, hh, r;
    int e;
    if (big == 0.0 || !isfinite(big)) {
        return ax + ay; /* 0, or inf / NaN (not reached: the states are finite) */
    }
    (void)frexp(big, &e);
    ax = ldexp(ax, -e);
    ay = ldexp(ay, -e);
    px = ax * ax;
    py = ay * ay;
    s = px + py;
    lo = two_sum_error(px, py, s) + (two_product_error(ax, ax, px)
                                     + two_product_error(ay, ay, py));
    h = sqrt(s);
    hh = h * h;
    r = ((s - hh) - two_product_error(h, h, hh)) + lo; /* s - hh is exact (Sterbenz) */
    return ldexp(h + r / (2.0 * h), e);
}
#endif

/* bump._left: the horizontal unit left normal of (x, y); zero if (x, y) is zero. */
static void left_normal(trace_real x, trace_real y, trace_real *n)
{
    trace_real norm;
    n[0] = -y;
    n[1] = x;
    norm = norm2(n[0], n[1]);
    if (norm > TR(0.0)) {
        n[0] /= norm;
        n[1] /= norm;
    }
}

/* bump._zero_miss: the horizontal w x r (w = v_A - v_B, r = p_A - p_B) is zero up to a tie,
 * |sum| <= TRACE_TIE_REL_TOL sum |.| of its eight products of the states. Expanded in the
 * states, not formed from the differences, whose cancellation in float (r_y = 0.02 m between
 * positions of tens of metres) would leave ~1e-4 relative, beyond the tie band. */
static int zero_miss(const trace_real *pa, const trace_real *pb, const trace_real *va,
                     const trace_real *vb)
{
    trace_real pos = ((va[0] * pa[1] + vb[0] * pb[1]) + va[1] * pb[0]) + vb[1] * pa[0];
    trace_real neg = ((va[0] * pb[1] + vb[0] * pa[1]) + va[1] * pa[0]) + vb[1] * pb[0];
    trace_real size = ((T_FABS(va[0] * pa[1]) + T_FABS(vb[0] * pb[1])) + T_FABS(va[1] * pb[0]))
                      + T_FABS(vb[1] * pa[0]);
    size = (((size + T_FABS(va[0] * pb[1])) + T_FABS(vb[0] * pa[1])) + T_FABS(va[1] * pa[0]))
           + T_FABS(vb[1] * pb[0]);
    return T_FABS(pos - neg) <= TRACE_TIE_REL_TOL * size;
}

/* bump.offset_directions for the own UAV: its unit offset direction (horizontal) and share of
 * the lateral offset. As the Python, the roles come from the designation of the horizontal
 * states, and the arithmetic runs on that (A, B) pair, so both UAVs compute the same n. Two
 * 3-D states with the same horizontal position and velocity (stacked UAVs in the same
 * horizontal motion) have no horizontal order: there the decision's designation of the full
 * states (own_is_a_3d) decides; bump.offset_directions refuses that pair (encounter.designate:
 * "the two UAVs cannot be told apart"), the fuzzer found it. */
static void bump_direction(int rule, const trace_real *own, const trace_real *other, int dim,
                           int own_is_a_3d, trace_real split, trace_real *direction,
                           trace_real *share)
{
    trace_real own_h[4], other_h[4], n[2];
    const trace_real *pa, *pb, *va, *vb;
    int a_index, tie = 0, own_is_a, k, same = 1;
    own_h[0] = own[0];
    own_h[1] = own[1];
    own_h[2] = own[dim];
    own_h[3] = own[dim + 1];
    other_h[0] = other[0];
    other_h[1] = other[1];
    other_h[2] = other[dim];
    other_h[3] = other[dim + 1];
    a_index = trace__designate(own_h, other_h, 2, &tie);
    for (k = 0; k < 4; ++k) {
        same = same && own_h[k] == other_h[k];
    }
    own_is_a = same ? own_is_a_3d : a_index == 0;
    pa = own_is_a ? own_h : other_h;
    pb = own_is_a ? other_h : own_h;
    va = pa + 2;
    vb = pb + 2;
    *share = own_is_a ? split : TR(1.0) - split;
    direction[0] = direction[1] = direction[2] = TR(0.0);
    if (rule == TRACE_BUMP_LEFT) {
        left_normal(own_h[2], own_h[3], direction);
        return;
    } else {
        trace_real wx = va[0] - vb[0], wy = va[1] - vb[1];
        trace_real rx = pa[0] - pb[0], ry = pa[1] - pb[1];
        if (trace__near(va[0], vb[0]) && trace__near(va[1], vb[1])) {
            left_normal(va[0], va[1], n); /* no horizontal relative motion: A's left */
        } else {
            trace_real miss;
            int head_on = zero_miss(pa, pb, va, vb);
            left_normal(wx, wy, n);
            miss = rx * n[0] + ry * n[1];
            /* The side of the predicted miss ("miss"; a zero miss: w's left), or w's left
             * whatever the miss ("dc"). */
            if (miss < TR(0.0) && rule == TRACE_BUMP_MISS && !head_on) {
                n[0] = -n[0];
                n[1] = -n[1];
            }
        }
    }
    direction[0] = own_is_a ? n[0] : -n[0];
    direction[1] = own_is_a ? n[1] : -n[1];
}

/* Coefficients by power of the septic smoothstep s(tau) = 35 tau^4 - 84 tau^5 + 70 tau^6 -
 * 20 tau^7 (bump.smoothstep7): the definition of the bump's rise. */
static const trace_real SMOOTHSTEP7[TRACE_N_COEF] = {
    TR(0.0), TR(0.0), TR(0.0), TR(0.0), TR(35.0), TR(-84.0), TR(70.0), TR(-20.0)
};

/* The coefficients of s(1 - tau) by power of tau (the fall): 1 - s(tau), by the smoothstep's
 * symmetry s(tau) + s(1 - tau) = 1. */
static const trace_real SMOOTHSTEP7_FALL[TRACE_N_COEF] = {
    TR(1.0), TR(0.0), TR(0.0), TR(0.0), TR(-35.0), TR(84.0), TR(-70.0), TR(20.0)
};

/* The own bump reference p + v t + Delta beta(t) (bump.bump_reference) as the piecewise
 * polynomial of trace_decision: knots 0, t2, t_peak, t_end, t_H; on segment i with h its
 * duration, p + v t_i + (v h) tau, plus Delta s(tau) on the rise and Delta s(1 - tau) on the
 * fall. The waypoints are the reference at the knots. */
static void bump_trajectory(const trace_real *own, int dim, const trace_real *offset,
                            trace_decision *out)
{
    const trace_real *t = out->knot_times_s;
    int i, j, k;
    for (i = 0; i < TRACE_N_SEGMENTS; ++i) {
        const trace_real *shape = i == 1 ? SMOOTHSTEP7 : i == 2 ? SMOOTHSTEP7_FALL : NULL;
        trace_real h = t[i + 1] - t[i];
        for (k = 0; k < dim; ++k) {
            trace_real base = own[k] + own[dim + k] * t[i];
            out->coefficients[i][0][k] = base;
            out->coefficients[i][1][k] = own[dim + k] * h;
            if (shape != NULL) {
                for (j = 0; j < TRACE_N_COEF; ++j) {
                    out->coefficients[i][j][k] += offset[k] * shape[j];
                }
            }
            out->waypoints_m[i][k] = out->coefficients[i][0][k];
        }
    }
    for (k = 0; k < dim; ++k) {
        out->waypoints_m[TRACE_N_SEGMENTS][k] = own[k] + own[dim + k] * t[TRACE_N_SEGMENTS];
    }
}

#if TRACE_HAS_AC
/* AC's tilt axis k = (V1 x z) / |V1 x z|: horizontal, to the right of V1 (numpy's cross and
 * norm, as waypoints.ac_velocity forms it). */
static void ac_axis(const trace_real *v, trace_real *k)
{
    trace_real h = T_SQRT(v[1] * v[1] + v[0] * v[0]);
    k[0] = v[1] / h;
    k[1] = -v[0] / h;
    k[2] = TR(0.0);
}

/* waypoints.ac_velocity: the average velocity of AC on [t2, t3], V1 tilted by psi (> 0 climbs)
 * about k (Rodrigues: V1 c + (k x V1) s + k (k . V1)(1 - c)), then / cos(psi); the compass
 * direction is unchanged. In the Python's order of operations, so that the double build gives
 * its waypoints. */
static void ac_velocity(trace_real psi, const trace_real *v, trace_real *v23)
{
    trace_real c = T_COS(psi), s = T_SIN(psi), k[3], kv, cross[3];
    int i;
    ac_axis(v, k);
    kv = (k[0] * v[0] + k[1] * v[1]) + k[2] * v[2];
    cross[0] = k[1] * v[2] - k[2] * v[1];
    cross[1] = k[2] * v[0] - k[0] * v[2];
    cross[2] = k[0] * v[1] - k[1] * v[0];
    for (i = 0; i < 3; ++i) {
        v23[i] = ((v[i] * c + cross[i] * s) + (k[i] * kv) * (TR(1.0) - c)) / c;
    }
}

/* waypoints.ac_velocity's refusal: AC needs a vertical plane, so neither UAV may fly (nearly)
 * vertically, |V1 x z| <= 1e-12 |V1|. Both UAVs test both states: the same status for both. */
static int ac_vertical(const trace_real *sa, const trace_real *sb)
{
    int u;
    for (u = 0; u < 2; ++u) {
        const trace_real *s = u == 0 ? sa : sb, *v = s + 3;
        if (T_SQRT(v[1] * v[1] + v[0] * v[0]) <= TR(1e-12) * speed(s, 3)) {
            return 1;
        }
    }
    return 0;
}

/* scenario.lift_states: a planar state {p_x, p_y, v_x, v_y} as the level 3-D one {p_x, p_y,
 * z, v_x, v_y, 0}, z the models' level altitude. */
static void lift(const trace_real *planar, trace_real z, trace_real *out)
{
    out[0] = planar[0];
    out[1] = planar[1];
    out[2] = z;
    out[3] = planar[2];
    out[4] = planar[3];
    out[5] = TR(0.0);
}
#endif

/* waypoints.sc_velocity / dc_velocity / ac_velocity: the average velocity on [t2, t3] of one
 * UAV. */
static void maneuver_velocity(int strategy, trace_real signed_attribute, const trace_real *v,
                              int dim, trace_real *v23)
{
    int k;
    if (strategy == TRACE_STRATEGY_SC) {
        trace_real sp = speed(v - dim, dim); /* speed() reads s[dim...] */
        trace_real f = (sp + signed_attribute) / sp;
        for (k = 0; k < dim; ++k) {
            v23[k] = v[k] * f;
        }
#if TRACE_HAS_AC
    } else if (strategy == TRACE_STRATEGY_AC) {
        ac_velocity(signed_attribute, v, v23);
#endif
    } else {
        /* Rotation about the vertical axis (Rodrigues in 3-D, whose z row reduces to
         * v_z c + v_z (1 - c)), then / cos(phi): eq. 16. */
        trace_real c = T_COS(signed_attribute), s = T_SIN(signed_attribute);
        v23[0] = (v[0] * c - v[1] * s) / c;
        v23[1] = (v[1] * c + v[0] * s) / c;
        if (dim == 3) {
            v23[2] = (v[2] * c + v[2] * (TR(1.0) - c)) / c;
        }
    }
}

#ifdef TRACE_FLOAT
#if TRACE_HAS_AC
/* v23 - v of ac_velocity without the difference: (k x V1) tan(psi) + k (k . V1) 2 sin^2(psi /
 * 2) / cos(psi), k its axis (k . V1 is 0 but for rounding). */
static void ac_velocity_change(trace_real psi, const trace_real *v, trace_real *dv)
{
    trace_real c = T_COS(psi), tn = T_SIN(psi) / c, sh = T_SIN(TR(0.5) * psi), k[3], kv;
    trace_real versine = TR(2.0) * sh * sh / c;
    ac_axis(v, k);
    kv = (k[0] * v[0] + k[1] * v[1]) + k[2] * v[2];
    dv[0] = (k[1] * v[2] - k[2] * v[1]) * tn + k[0] * kv * versine;
    dv[1] = (k[2] * v[0] - k[0] * v[2]) * tn + k[1] * kv * versine;
    dv[2] = (k[0] * v[1] - k[1] * v[0]) * tn + k[2] * kv * versine;
}
#endif

/* v23 - v of maneuver_velocity without forming the difference, for the float build's
 * deviation of P3 from the straight line (trace__minsnap's line_dev): the subtraction of two
 * rounded waypoints leaves ~1e-6 m of P3's position in its deviation, which the interpolant of
 * a short encounter amplifies up to 1e5-fold (docs/onboard.md, "The minimum-snap solve"). SC:
 * v dV / |v|; DC: (-v_y, v_x) tan(phi), and in 3-D v_z (1 / cos(phi) - 1) =
 * v_z 2 sin^2(phi / 2) / cos(phi). */
static void maneuver_velocity_change(int strategy, trace_real signed_attribute,
                                     const trace_real *v, int dim, trace_real *dv)
{
    int k;
    if (strategy == TRACE_STRATEGY_SC) {
        trace_real f = signed_attribute / speed(v - dim, dim);
        for (k = 0; k < dim; ++k) {
            dv[k] = v[k] * f;
        }
#if TRACE_HAS_AC
    } else if (strategy == TRACE_STRATEGY_AC) {
        ac_velocity_change(signed_attribute, v, dv);
#endif
    } else {
        trace_real c = T_COS(signed_attribute), tn = T_SIN(signed_attribute) / c;
        trace_real sh = T_SIN(TR(0.5) * signed_attribute);
        dv[0] = -v[1] * tn;
        dv[1] = v[0] * tn;
        if (dim == 3) {
            dv[2] = v[2] * (TR(2.0) * sh * sh) / c;
        }
    }
}
#endif

int trace_decide(const trace_real *own_state, const trace_real *other_state, size_t state_len,
                 trace_decision *out, size_t out_size)
{
    return trace__decide_with(own_state, other_state, state_len, NULL, out, out_size, NULL);
}

int trace__decide_with(const trace_real *own_state, const trace_real *other_state,
                       size_t state_len, const trace_compat *rule, trace_decision *out,
                       size_t out_size, trace_compat_flags *flags)
{
    const trace_params *prm = &trace_default_params;
    const trace_decision_models *models = &trace_default_models;
    const trace_real *sa, *sb, *own;
    trace_real t2_lo = TR(0.0), t2_hi = TR(0.0), v23[TRACE_MAX_DIM] = {0, 0, 0};
    trace_real *t;
    int dim = 0, status, a_index, tie = 0, strategy = TRACE_STRATEGY_NONE, k, trigger;
    trace_real t2 = TR(0.0), attribute = TR(0.0), signed_attribute, t3;
    trace_real bump[TRACE_BUMP_N_PARAMS] = {0, 0, 0, 0};
    const trace_real *deviation = NULL; /* double: the waypoints as given (trace_minsnap.c) */
#ifdef TRACE_FLOAT
    trace_real line_dev[TRACE_N_SEGMENTS + 1][TRACE_MAX_DIM], dv[TRACE_MAX_DIM] = {0, 0, 0};
#endif
    trace_params sensed = *prm;
    trace_compat_flags applied = {0, 0};
#if TRACE_HAS_AC
    trace_real own_lifted[2 * TRACE_MAX_DIM], other_lifted[2 * TRACE_MAX_DIM];
#endif
    if (flags != NULL) {
        *flags = applied;
    }
    if (out == NULL) {
        return TRACE_ERR_NULL;
    }
    if (out_size < sizeof(trace_decision)) {
        return TRACE_ERR_BUFFER;
    }
    memset(out, 0, sizeof(*out));
    out->strategy = TRACE_STRATEGY_NONE;
    if (rule != NULL) {
        sensed.v_max_mps = rule->speed_limit_mps; /* a sensed state: its own speed limit */
    }
    status = trace__check_states(own_state, other_state, state_len, &sensed, &dim);
    if (status == TRACE_OK && (speed(own_state, dim) == TR(0.0)
                               || speed(other_state, dim) == TR(0.0))) {
        status = TRACE_ERR_SPEED; /* a hovering UAV has no path to return to */
    }
    if (status != TRACE_OK) {
        return status;
    }
#if TRACE_HAS_AC
    if (dim == 2) { /* AC needs the third axis: decide on the lifted pair (decide_batch) */
        lift(own_state, models->ac->level_altitude_m, own_lifted);
        lift(other_state, models->ac->level_altitude_m, other_lifted);
        own_state = own_lifted;
        other_state = other_lifted;
        dim = 3;
    }
#endif
    out->dim = dim;
    a_index = trace__designate(own_state, other_state, dim, &tie);
    out->role = a_index == 0 ? TRACE_ROLE_A : TRACE_ROLE_B;
    out->role_tie_broken = tie;
    sa = a_index == 0 ? own_state : other_state;
    sb = a_index == 0 ? other_state : own_state;
    trace__detect(sa, sb, dim, prm, &out->detection);
    trigger = out->detection.conflict;
    t3 = out->detection.t_col_s;
    if (models->policy.detection_radius_m > prm->d_col_m) {
        /* DecisionPolicy.detection_radius_m: maneuver when the paths come within the radius;
         * t3 is t_col where they come within d_col, else the time of closest approach. */
        trigger = trace__within(sa, sb, dim, models->policy.detection_radius_m, prm,
                                &out->detection);
        t3 = out->detection.conflict ? out->detection.t_col_s : out->detection.t_min_s;
    }
    if (!trigger) {
        return TRACE_OK;
    }
    if (!t2_bounds(t3, prm, &t2_lo, &t2_hi)) {
        return TRACE_NO_TIME;
    }
    status = predict(models, prm, sa, sb, dim, t3, t2_lo, t2_hi, rule, &applied, &strategy, &t2,
                     &attribute, bump);
    if (flags != NULL) {
        *flags = applied;
    }
    if (status != TRACE_OK) {
        memset(out, 0, sizeof(*out));
        out->strategy = TRACE_STRATEGY_NONE;
        return status;
    }
    own = own_state;
    if (strategy == TRACE_STRATEGY_BP) {
        trace_real share, direction[TRACE_MAX_DIM];
        bump_direction(applied.along_dc ? TRACE_BUMP_DC : models->bump->direction, own_state,
                       other_state, dim, a_index == 0, bump[BUMP_SPLIT], direction, &share);
        for (k = 0; k < TRACE_MAX_DIM; ++k) { /* bump.offsets_m: share * lateral * direction */
            out->bump_own_direction[k] = direction[k];
            out->bump_own_offset_m[k] = (share * bump[BUMP_LATERAL]) * direction[k];
        }
        for (k = 0; k < TRACE_BUMP_N_PARAMS; ++k) {
            out->bump_params[k] = bump[k];
        }
        out->bump_own_share = share;
        t = out->knot_times_s;
        t[0] = TR(0.0);
        t[1] = t2;
        t[2] = bump[BUMP_T_PEAK];
        t[3] = bump[BUMP_T_END];
        t[4] = prm->horizon_s;
        bump_trajectory(own, dim, out->bump_own_offset_m, out);
        out->decided = 1;
        out->strategy = strategy;
        out->t2_s = t2;
        out->attribute = attribute;
        out->own_attribute = share * bump[BUMP_LATERAL];
        return TRACE_OK;
    }
    if (strategy == TRACE_STRATEGY_SC) {
        /* The faster UAV speeds up first (eqs. 11-12); ties (trace__near) by the state
         * order. */
        int own_faster = trace__faster(sa, sb, dim) == a_index;
        signed_attribute = own_faster ? attribute : -attribute;
#if TRACE_HAS_AC
    } else if (strategy == TRACE_STRATEGY_AC) {
        if (ac_vertical(sa, sb)) {
            memset(out, 0, sizeof(*out));
            out->strategy = TRACE_STRATEGY_NONE;
            return TRACE_ERR_SPEED;
        }
        signed_attribute = a_index == 0 ? attribute : -attribute; /* A climbs, B descends */
#endif
    } else {
        signed_attribute = attribute; /* both veer left */
    }
    t = out->knot_times_s;
    t[0] = TR(0.0);
    t[1] = t2;
    t[2] = t3;
    t[3] = TR(2.0) * t[2] - t2;
    t[4] = prm->horizon_s;
    maneuver_velocity(strategy, signed_attribute, own + dim, dim, v23);
    for (k = 0; k < dim; ++k) { /* eq. 20; t1 = 0 */
        trace_real p1 = own[k], v1 = own[dim + k];
        trace_real p2 = p1 + v1 * (t[1] - TR(0.0));
        out->waypoints_m[0][k] = p1;
        out->waypoints_m[1][k] = p2;
        out->waypoints_m[2][k] = p2 + v23[k] * (t[2] - t[1]);
        out->waypoints_m[3][k] = p1 + v1 * (t[3] - TR(0.0));
        out->waypoints_m[4][k] = p1 + v1 * (t[4] - TR(0.0));
    }
#ifdef TRACE_FLOAT
    /* Only P3 leaves the straight line (eq. 20), by (v23 - v)(t3 - t2). */
    memset(line_dev, 0, sizeof(line_dev));
    maneuver_velocity_change(strategy, signed_attribute, own + dim, dim, dv);
    for (k = 0; k < dim; ++k) {
        line_dev[2][k] = dv[k] * (t[2] - t[1]);
    }
    deviation = &line_dev[0][0];
#endif
    status = trace__minsnap(t, &out->waypoints_m[0][0], deviation, dim, own + dim, own + dim,
                            prm->residual_tol, &out->coefficients[0][0][0],
                            &out->minsnap_residual);
    if (status != TRACE_OK) {
        memset(out, 0, sizeof(*out));
        out->strategy = TRACE_STRATEGY_NONE;
        return status;
    }
    out->decided = 1;
    out->strategy = strategy;
    out->t2_s = t2;
    out->attribute = attribute;
    out->own_attribute = signed_attribute;
    return TRACE_OK;
}

int trace_decide_batch(const trace_real *own_states, const trace_real *other_states, size_t n,
                       size_t state_len, trace_decision *out, size_t out_len, int *status,
                       size_t status_len)
{
    size_t k;
    int failed = 0;
    if (own_states == NULL || other_states == NULL || out == NULL || status == NULL) {
        return TRACE_ERR_NULL;
    }
    if (out_len < n || status_len < n) {
        return TRACE_ERR_BUFFER;
    }
    for (k = 0; k < n; ++k) {
        status[k] = trace_decide(own_states + k * state_len, other_states + k * state_len,
                                 state_len, out + k, sizeof(trace_decision));
        failed += status[k] < 0;
    }
    return failed;
}

size_t trace_real_size(void) { return sizeof(trace_real); }
size_t trace_decision_size(void) { return sizeof(trace_decision); }
int trace_abi_version(void) { return TRACE_ABI_VERSION; }
int trace_has_bump(void) { return trace_default_models.bump != NULL; }
int trace_model_format_version(void) { return trace_default_models.format_version; }
const char *trace_dataset_sha256(void) { return trace_default_models.dataset_sha256; }
const char *trace_models_sha256(void) { return trace_default_models.models_sha256; }
const char *trace_feature_kind(void) { return trace_default_models.feature_kind_name; }

const char *trace_status_name(int status)
{
    switch (status) {
    case TRACE_OK: return "TRACE_OK";
    case TRACE_NO_TIME: return "TRACE_NO_TIME";
    case TRACE_ERR_NULL: return "TRACE_ERR_NULL";
    case TRACE_ERR_BUFFER: return "TRACE_ERR_BUFFER";
    case TRACE_ERR_DIM: return "TRACE_ERR_DIM";
    case TRACE_ERR_NONFINITE: return "TRACE_ERR_NONFINITE";
    case TRACE_ERR_SPEED: return "TRACE_ERR_SPEED";
    case TRACE_ERR_COINCIDENT: return "TRACE_ERR_COINCIDENT";
    case TRACE_ERR_NUMERIC: return "TRACE_ERR_NUMERIC";
    case TRACE_ERR_SETTINGS: return "TRACE_ERR_SETTINGS";
    default: return "unknown";
    }
}
