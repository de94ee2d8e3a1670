/*
 * trace_decide.c - the online decision of one UAV (trace_ocp/decide.py, paper Fig. 3).
 *
 * detection -> designation -> features -> strategy and attributes (the learned models) ->
 * clipping to the bounds -> waypoints of the reciprocal maneuver (trace_ocp/maneuvers.py: plan)
 * -> the own minimum-snap coefficients. Everything after the designation is computed from the
 * designation-ordered pair (UAV-A first), which both UAVs form identically from the unordered
 * pair of states: that makes the decision reciprocal bit for bit.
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

/* The learned decision on the designated pair: learn.DecisionModels.predict (features, the
 * five models, margins, clipping to the bounds) and DecisionPolicy.prefer_dc. */
static int predict(const trace_decision_models *m, const trace_params *prm,
                   const trace_real *sa, const trace_real *sb, int dim, trace_real t2_lo,
                   trace_real t2_hi, int *strategy, trace_real *t2, trace_real *attribute)
{
    const trace_model *all[5];
    trace_real x[TRACE_N_FEATURE_KINDS][TRACE_MAX_FEATURES], y[2], p_dc = TR(0.0);
    trace_real v_a = speed(sa, dim), v_b = speed(sb, dim);
    const trace_policy *policy = &m->policy;
    int have[TRACE_N_FEATURE_KINDS] = {0, 0}, k, switch_dc;
    all[0] = m->strategy;
    all[1] = m->sc_t2_s;
    all[2] = m->sc_delta_v_mps;
    all[3] = m->dc_t2_s;
    all[4] = m->dc_phi_rad;
    for (k = 0; k < 5; ++k) { /* every feature set in use, as DecisionModels.features */
        int kind = all[k]->feature_kind;
        if (!have[kind]) {
            int status = trace__features(kind, sa, sb, dim, prm->v_max_mps, x[kind]);
            if (status != TRACE_OK) {
                return status;
            }
            have[kind] = 1;
        }
    }
    *strategy = trace__model_class(m->strategy, x[m->strategy->feature_kind], &p_dc)
                    ? TRACE_STRATEGY_DC : TRACE_STRATEGY_SC;
    switch_dc = !policy->allow_sc;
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
    } else {
        trace__model_eval(m->dc_t2_s, x[m->dc_t2_s->feature_kind], y);
        *t2 = y[0];
        trace__model_eval(m->dc_phi_rad, x[m->dc_phi_rad->feature_kind], y);
        *attribute = clip(y[0] + m->dc_phi_margin_rad, TR(0.0), prm->phi_max_rad);
    }
    *t2 = clip(*t2, t2_lo, t2_hi);
    return TRACE_OK;
}

/* maneuvers.sc_velocity / dc_velocity: the average velocity on [t2, t3] of one UAV. */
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
    } else {
        /* Rotation about the vertical axis (Rodrigues in 3-D, whose z row reduces to
         * v_z c + v_z (1 - c)), then / cos(phi): eq. 16. */
        trace_real c = T_COS(signed_attribute), s = T_SIN(signed_attribute);
        trace_real cd = T_COS(signed_attribute);
        v23[0] = (v[0] * c - v[1] * s) / cd;
        v23[1] = (v[1] * c + v[0] * s) / cd;
        if (dim == 3) {
            v23[2] = (v[2] * c + v[2] * (TR(1.0) - c)) / cd;
        }
    }
}

int trace_decide(const trace_real *own_state, const trace_real *other_state, size_t state_len,
                 trace_decision *out, size_t out_size)
{
    const trace_params *prm = &trace_default_params;
    const trace_decision_models *models = &trace_default_models;
    const trace_real *sa, *sb, *own;
    trace_real t2_lo = TR(0.0), t2_hi = TR(0.0), v23[TRACE_MAX_DIM] = {0, 0, 0};
    trace_real *t;
    int dim = 0, status, a_index, tie = 0, strategy = TRACE_STRATEGY_NONE, k, trigger;
    trace_real t2 = TR(0.0), attribute = TR(0.0), signed_attribute, t3;
    if (out == NULL) {
        return TRACE_ERR_NULL;
    }
    if (out_size < sizeof(trace_decision)) {
        return TRACE_ERR_BUFFER;
    }
    memset(out, 0, sizeof(*out));
    out->strategy = TRACE_STRATEGY_NONE;
    status = trace__check_states(own_state, other_state, state_len, prm, &dim);
    if (status == TRACE_OK && (speed(own_state, dim) == TR(0.0)
                               || speed(other_state, dim) == TR(0.0))) {
        status = TRACE_ERR_SPEED; /* a hovering UAV has no path to return to */
    }
    if (status != TRACE_OK) {
        return status;
    }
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
        trace_params wide = *prm;
        trace_detection near_miss;
        wide.d_col_m = models->policy.detection_radius_m;
        trace__detect(sa, sb, dim, &wide, &near_miss);
        trigger = near_miss.conflict;
        t3 = out->detection.conflict ? out->detection.t_col_s : out->detection.t_min_s;
    }
    if (!trigger) {
        return TRACE_OK;
    }
    if (!t2_bounds(t3, prm, &t2_lo, &t2_hi)) {
        return TRACE_NO_TIME;
    }
    status = predict(models, prm, sa, sb, dim, t2_lo, t2_hi, &strategy, &t2, &attribute);
    if (status != TRACE_OK) {
        memset(out, 0, sizeof(*out));
        out->strategy = TRACE_STRATEGY_NONE;
        return status;
    }
    own = own_state;
    if (strategy == TRACE_STRATEGY_SC) {
        /* The faster UAV speeds up first (eqs. 11-12); exact ties by the state order. */
        int own_faster = trace__faster(sa, sb, dim) == a_index;
        signed_attribute = own_faster ? attribute : -attribute;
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
    status = trace__minsnap(t, &out->waypoints_m[0][0], dim, own + dim, own + dim,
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
    default: return "unknown";
    }
}
