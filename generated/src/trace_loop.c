/*
 * trace_loop.c - the decision in flight, one UAV per state (trace_ocp/decide/loop: sensing.py
 * WindowEstimate, machine.py LoopMachine, compat.py planned_separation_m; docs/inflight.md).
 *
 * At every sensor sample (trace_loop_step):
 *   1. the window estimate of the neighbour, its speed limited to the sensed envelope;
 *   2. return: a plan back on the path ends (MANEUVER -> CRUISE);
 *   3. eq. 4 from the own mission path against the estimate, within the policy's radius, and
 *      the pivot (t_col at d_col, else t_min); the conflict counts when the pivot is at most
 *      act_t_col_s and the window is full (or the conflict urgent);
 *   4. a decision on confirm_samples consecutive conflicts in CRUISE, or on every conflict
 *      before a committed maneuver begins (a switch needs switch_samples disagreements):
 *      trace_decide under the compatibility rule (trace_compat.c), with the plan check: the
 *      own plan and the one it plans for the neighbour (its decision from the swapped view)
 *      must stay d_safe + plan_margin_m + plan_margin_sigmas sigma_miss apart over the
 *      horizon, else the attribute is scaled by the repair factors in turn;
 *   5. the monitor: the neighbour predicted on its planned reference corrected by the
 *      estimate (or at constant velocity), against the own reference as it stood before the
 *      step (a new plan of step 4 is installed after it); closer than d_safe -
 *      escalate_margin_m on confirm_samples samples, an escape bump of the shortfall.
 * The arithmetic follows the Python's order, so that the double build flies the same loop.
 */
#include <string.h>

#include "trace_internal.h"

/* An offset below this (m) has no direction: the escape goes to the own left (machine.py). */
#define ESCAPE_MIN_NORM_M TR(1e-9)
/* A time this close past a knot or the escape's end still reads it (s; machine.py's grid). */
#define TIME_TOL_S TR(1e-9)

enum { BUMP_T_END = 1 }; /* bump.PARAM_NAMES: t_peak_s, t_end_s, lateral_m, split */

static trace_real min_real(trace_real a, trace_real b) { return a < b ? a : b; }
static trace_real max_real(trace_real a, trace_real b) { return a > b ? a : b; }

static int finite_positive(trace_real x) { return T_ISFINITE(x) && x > TR(0.0); }
static int finite_nonnegative(trace_real x) { return T_ISFINITE(x) && x >= TR(0.0); }

/* Round to the nearest integer (half away from zero), for tick counts. */
static long round_ticks(trace_real x)
{
    return x >= TR(0.0) ? (long)(x + TR(0.5)) : -(long)(-x + TR(0.5));
}

void trace_loop_default_settings(trace_loop_settings *s)
{
    static const trace_real repair[] = {TR(1.25), TR(1.5), TR(2.0), TR(3.0)};
    size_t k;
    if (s == NULL) {
        return;
    }
    memset(s, 0, sizeof(*s));
    /* InFlightSettings() */
    s->sensor_rate_hz = TR(10.0);
    s->act_t_col_s = TR(5.0);
    s->window_samples = 5;
    s->confirm_samples = 2;
    s->switch_samples = 3;
    s->ambiguity_sigmas = TR(3.0);
    s->alone_factor = TR(2.0);
    s->plan_margin_m = TR(0.0);
    s->plan_margin_sigmas = TR(2.0);
    s->n_repair_factors = (int)(sizeof(repair) / sizeof(repair[0]));
    for (k = 0; k < sizeof(repair) / sizeof(repair[0]); ++k) {
        s->repair_factors[k] = repair[k];
    }
    s->look_ahead_s = TR(3.0);
    s->escalate_margin_m = TR(0.5);
    s->escape_max_m = TR(3.0);
    s->escape_rise_s = TR(1.0);
    s->escape_hold_s = TR(2.0);
    /* CompatibleModels.floor_rad, floor_m */
    s->repair_floor_rad = TR(0.1);
    s->repair_floor_m = TR(1.0);
    /* DEFAULT_CONFIG: outer_dt_s, d_safe_m, sensed_speed_limit_mps (V_max + its feasibility
     * tolerance + the sensed margin) */
    s->tick_s = TR(0.05);
    s->d_safe_m = TR(3.0);
    s->sensed_speed_limit_mps = TR(20.000001);
    /* exact views, no end */
    s->sigma_position_m = TR(0.0);
    s->sigma_velocity_mps = TR(0.0);
    s->reference_end_s = TR(1e30);
}

static int exact_views(const trace_loop_settings *s)
{
    return s->sigma_position_m == TR(0.0) && s->sigma_velocity_mps == TR(0.0);
}

/* The settings' ranges (InFlightSettings.__post_init__, and what the fixed sizes hold). */
static int check_settings(const trace_loop_settings *s, const trace_params *prm)
{
    int k;
    trace_real ticks;
    if (!(finite_positive(s->sensor_rate_hz) && finite_positive(s->tick_s)
          && finite_positive(s->act_t_col_s) && finite_positive(s->ambiguity_sigmas)
          && finite_positive(s->alone_factor) && finite_positive(s->look_ahead_s)
          && finite_positive(s->escape_max_m) && finite_positive(s->escape_rise_s)
          && finite_positive(s->escape_hold_s) && finite_positive(s->sensed_speed_limit_mps)
          && finite_nonnegative(s->plan_margin_m) && finite_nonnegative(s->plan_margin_sigmas)
          && finite_nonnegative(s->escalate_margin_m) && finite_nonnegative(s->repair_floor_rad)
          && finite_nonnegative(s->repair_floor_m) && finite_nonnegative(s->sigma_position_m)
          && finite_nonnegative(s->sigma_velocity_mps)
          && !(s->reference_end_s != s->reference_end_s) /* not NaN; +inf: no end */
          && T_ISFINITE(s->d_safe_m) && s->d_safe_m >= prm->d_col_m)) {
        return TRACE_ERR_SETTINGS;
    }
    if (s->window_samples < 1 || s->window_samples > TRACE_LOOP_MAX_WINDOW
        || s->confirm_samples < 1 || s->switch_samples < 1 || s->n_repair_factors < 0
        || s->n_repair_factors > TRACE_LOOP_MAX_REPAIRS) {
        return TRACE_ERR_SETTINGS;
    }
    for (k = 0; k < s->n_repair_factors; ++k) {
        if (!(T_ISFINITE(s->repair_factors[k]) && s->repair_factors[k] > TR(1.0))) {
            return TRACE_ERR_SETTINGS;
        }
    }
    /* Tick counts that fit an int; the escapes that can overlap (one per rise) within
     * TRACE_LOOP_MAX_ESCAPES; an escape ends within a plan's horizon (a new plan replaces the
     * reference and its escapes). */
    ticks = s->look_ahead_s / s->tick_s;
    if (!(ticks < TR(1e6))
        || !(s->escape_hold_s <= s->escape_rise_s * TR(TRACE_LOOP_MAX_ESCAPES - 1))
        || !(s->look_ahead_s + s->escape_hold_s <= prm->horizon_s)
        || !(prm->horizon_s / s->tick_s < TR(1e6))) {
        return TRACE_ERR_SETTINGS;
    }
    return TRACE_OK;
}

int trace_loop_init(trace_loop_state *state, size_t state_size,
                    const trace_loop_settings *settings, const trace_real *path_state,
                    size_t state_len)
{
    const trace_params *prm = &trace_default_params;
    trace_real q = TR(0.0);
    int d, k, status;
    if (state == NULL || settings == NULL || path_state == NULL) {
        return TRACE_ERR_NULL;
    }
    if (state_size < sizeof(trace_loop_state)) {
        return TRACE_ERR_BUFFER;
    }
    memset(state, 0, sizeof(*state));
    if (state_len != 4 && state_len != 6) {
        return TRACE_ERR_DIM;
    }
#if TRACE_HAS_AC
    if (state_len != 6) {
        /* The decisions are 3-D (AC climbs and descends): the loop flies a 3-D path, as the
         * Python machine decides on the flown 3-D states of a planar flight. */
        return TRACE_ERR_DIM;
    }
#endif
    d = (int)(state_len / 2);
    for (k = 0; k < (int)state_len; ++k) {
        if (!T_ISFINITE(path_state[k])) {
            return TRACE_ERR_NONFINITE;
        }
    }
    for (k = 0; k < d; ++k) {
        q += path_state[d + k] * path_state[d + k];
    }
    if (q == TR(0.0) || q > prm->v_max_mps * prm->v_max_mps) {
        return TRACE_ERR_SPEED;
    }
    status = check_settings(settings, prm);
    if (status != TRACE_OK) {
        return status;
    }
    state->settings = *settings;
    state->dim = d;
    for (k = 0; k < d; ++k) {
        state->path[k] = path_state[k];
        state->path[TRACE_MAX_DIM + k] = path_state[d + k];
    }
    state->window = exact_views(settings) ? 1 : settings->window_samples;
    /* Exact views need no confirmation: a conflict seen once is there. */
    state->confirm = state->window == 1 ? 1 : settings->confirm_samples;
    state->n_look = (int)round_ticks(settings->look_ahead_s / settings->tick_s) + 1;
    state->n_plan = (int)round_ticks(prm->horizon_s / settings->tick_s) + 1;
    state->mode = TRACE_LOOP_CRUISE;
    state->strategy = TRACE_STRATEGY_NONE;
    state->begins_s = state->back_s = TR(HUGE_VAL);
    state->escape_ready_s = state->escaped_s = -TR(HUGE_VAL);
    return TRACE_OK;
}

/* ---- references ------------------------------------------------------------------------- */

trace_real trace__smoothstep7(trace_real tau, int order)
{
    trace_real u = tau * (TR(1.0) - tau);
    if (order == 0) {
        return tau * tau * tau * tau
            * (TR(35.0) + tau * (TR(-84.0) + tau * (TR(70.0) - TR(20.0) * tau)));
    }
    if (order == 1) {
        return TR(140.0) * u * u * u;
    }
    return TR(420.0) * u * u * (TR(1.0) - TR(2.0) * tau);
}

/* bump.profile(t, 0, t_peak, t_end, order) for order 0, 1, 2 into beta[3]. */
static void escape_profile(trace_real t, trace_real t_peak, trace_real t_end, trace_real *beta)
{
    int order;
    for (order = 0; order < 3; ++order) {
        beta[order] = TR(0.0);
    }
    if (t >= TR(0.0) && t <= t_peak) {
        trace_real tau = min_real(max_real(t / t_peak, TR(0.0)), TR(1.0));
        beta[0] = trace__smoothstep7(tau, 0);
        beta[1] = trace__smoothstep7(tau, 1) / t_peak;
        beta[2] = trace__smoothstep7(tau, 2) / (t_peak * t_peak);
    } else if (t > t_peak && t <= t_end) {
        trace_real h = t_end - t_peak;
        trace_real tau = min_real(max_real((t_end - t) / h, TR(0.0)), TR(1.0));
        trace_real m = -TR(1.0) / h;
        beta[0] = trace__smoothstep7(tau, 0);
        beta[1] = trace__smoothstep7(tau, 1) * m;
        beta[2] = trace__smoothstep7(tau, 2) * (m * m);
    }
}

/* A plan's reference at tau = t - t0 (3 components each, z = 0 in 2-D): the polynomial of its
 * segment, the straight path of its state outside [0, t_H] or when it is not decided. vel and
 * acc NULL: the position alone (the plan check and the monitor). */
static void plan_reference(const trace_loop_plan *plan, int dim, trace_real tau,
                           trace_real *pos, trace_real *vel, trace_real *acc)
{
    const trace_real *t = plan->knot_times_s;
    int i, j, k, derivatives = vel != NULL && acc != NULL;
    for (k = 0; k < TRACE_MAX_DIM; ++k) {
        pos[k] = TR(0.0);
        if (derivatives) {
            vel[k] = acc[k] = TR(0.0);
        }
    }
    if (!plan->decided || tau < TR(0.0) || tau > t[TRACE_N_KNOTS - 1] + TIME_TOL_S) {
        for (k = 0; k < dim; ++k) {
            pos[k] = plan->state[k] + plan->state[dim + k] * tau;
            if (derivatives) {
                vel[k] = plan->state[dim + k];
            }
        }
        return;
    }
    for (i = 0; i < TRACE_N_SEGMENTS - 1; ++i) { /* the last segment that starts by tau */
        if (tau < t[i + 1] || !(t[i + 2] > t[i + 1])) {
            break;
        }
    }
    {
        trace_real h = t[i + 1] - t[i];
        trace_real x = h > TR(0.0) ? min_real(max_real((tau - t[i]) / h, TR(0.0)), TR(1.0))
                                   : TR(0.0);
        for (k = 0; k < dim; ++k) {
            trace_real p = TR(0.0), v = TR(0.0), a = TR(0.0);
            if (!derivatives) {
                for (j = TRACE_N_COEF - 1; j >= 0; --j) { /* Horner */
                    p = p * x + plan->coefficients[i][j][k];
                }
                pos[k] = p;
                continue;
            }
            for (j = TRACE_N_COEF - 1; j >= 0; --j) { /* Horner, with both derivatives */
                a = a * x + TR(2.0) * v;
                v = v * x + p;
                p = p * x + plan->coefficients[i][j][k];
            }
            pos[k] = p;
            vel[k] = h > TR(0.0) ? v / h : TR(0.0);
            acc[k] = h > TR(0.0) ? a / (h * h) : TR(0.0);
        }
    }
}

/* The own reference at time t: the committed plan (the mission path outside it) plus the
 * escapes added since. */
static void own_reference(const trace_loop_state *s, trace_real t, trace_real *pos,
                          trace_real *vel, trace_real *acc)
{
    int e, k;
    if (s->own.decided) {
        plan_reference(&s->own, s->dim, t - s->own.t0_s, pos, vel, acc);
    } else { /* the mission path */
        for (k = 0; k < TRACE_MAX_DIM; ++k) {
            pos[k] = s->path[k] + s->path[TRACE_MAX_DIM + k] * t;
            if (vel != NULL && acc != NULL) {
                vel[k] = s->path[TRACE_MAX_DIM + k];
                acc[k] = TR(0.0);
            }
        }
    }
    for (e = 0; e < s->n_escapes; ++e) {
        const trace_loop_escape *x = &s->escapes[e];
        trace_real beta[3];
        escape_profile(t - x->t0_s, x->t_peak_s, x->t_end_s, beta);
        for (k = 0; k < TRACE_MAX_DIM; ++k) {
            pos[k] += x->delta_m[k] * beta[0];
            if (vel != NULL && acc != NULL) {
                vel[k] += x->delta_m[k] * beta[1];
                acc[k] += x->delta_m[k] * beta[2];
            }
        }
    }
}

int trace_loop_reference(const trace_loop_state *state, trace_real t_s, size_t n,
                         trace_real *pos, trace_real *vel, trace_real *acc)
{
    size_t i;
    if (state == NULL || pos == NULL || vel == NULL || acc == NULL) {
        return TRACE_ERR_NULL;
    }
    if (!T_ISFINITE(t_s)) {
        return TRACE_ERR_NONFINITE;
    }
    for (i = 0; i < n; ++i) {
        own_reference(state, t_s + (trace_real)i * state->settings.tick_s, pos + 3 * i,
                      vel + 3 * i, acc + 3 * i);
    }
    return TRACE_OK;
}

/* ---- the estimate (sensing.WindowEstimate) ---------------------------------------------- */

static void estimate(trace_loop_state *s, trace_real t, const trace_real *obs, trace_real *est)
{
    const trace_real limit = s->settings.sensed_speed_limit_mps;
    trace_real sp;
    int i, k, n;
    if (s->window == 1) {
        s->count = 1;
        for (k = 0; k < TRACE_LOOP_OBS_LEN; ++k) {
            est[k] = obs[k];
        }
    } else {
        /* A ring of the last window samples; sums run from the newest, as the Python's. */
        int newest = s->newest = (s->newest + 1) % s->window;
        s->sample_t[newest] = t;
        for (k = 0; k < TRACE_MAX_DIM; ++k) {
            s->sample_p[newest][k] = obs[k];
            s->sample_v[newest][k] = obs[TRACE_MAX_DIM + k];
        }
        s->count = s->count + 1 < s->window ? s->count + 1 : s->window;
        n = s->count;
        for (k = 0; k < TRACE_MAX_DIM; ++k) { /* the mean velocity, the positions carried */
            trace_real v = TR(0.0), p = TR(0.0);
            for (i = 0; i < n; ++i) {
                v += s->sample_v[(newest - i + s->window) % s->window][k];
            }
            v /= (trace_real)n;
            for (i = 0; i < n; ++i) {
                int j = (newest - i + s->window) % s->window;
                p += s->sample_p[j][k] + v * (t - s->sample_t[j]);
            }
            est[k] = p / (trace_real)n;
            est[TRACE_MAX_DIM + k] = v;
        }
    }
    /* A neighbour seen faster than the sensed envelope is taken at its limit. */
    sp = T_SQRT(est[3] * est[3] + est[4] * est[4] + est[5] * est[5]);
    if (sp > limit) {
        trace_real f = limit / max_real(sp, limit);
        for (k = TRACE_MAX_DIM; k < TRACE_LOOP_OBS_LEN; ++k) {
            est[k] *= f;
        }
    }
}

/* ---- the decision and its plan check (compat.planned_separation_m, LoopMachine._decide) -- */

/* The decision's pivot t3 (DecisionPolicy): t_col at d_col, else t_min within the radius. */
static trace_real decision_pivot(const trace_decision *d)
{
    if (trace_default_models.policy.detection_radius_m > trace_default_params.d_col_m
        && !d->detection.conflict) {
        return d->detection.t_min_s;
    }
    return d->detection.t_col_s;
}

static void take_plan(trace_loop_plan *plan, trace_real t0, const trace_real *state, int dim,
                      const trace_decision *d)
{
    int k;
    memset(plan, 0, sizeof(*plan));
    plan->t0_s = t0;
    plan->decided = d->decided;
    plan->strategy = d->strategy;
    for (k = 0; k < 2 * dim; ++k) {
        plan->state[k] = state[k];
    }
    memcpy(plan->knot_times_s, d->knot_times_s, sizeof(plan->knot_times_s));
    memcpy(plan->coefficients, d->coefficients, sizeof(plan->coefficients));
}

/* The smallest distance over the horizon's ticks between the own plan and the neighbour's. */
static trace_real planned_separation(const trace_loop_plan *mine, const trace_loop_plan *theirs,
                                     int dim, int n_plan, trace_real tick)
{
    trace_real best = TR(HUGE_VAL);
    int j, k;
    for (j = 0; j < n_plan; ++j) {
        trace_real tau = (trace_real)j * tick, a[3], b[3], q;
        plan_reference(mine, dim, tau, a, NULL, NULL);
        plan_reference(theirs, dim, tau, b, NULL, NULL);
        q = TR(0.0);
        for (k = 0; k < TRACE_MAX_DIM; ++k) {
            q += (a[k] - b[k]) * (a[k] - b[k]);
        }
        q = T_SQRT(q);
        best = q < best ? q : best;
    }
    return best;
}

/* Both decisions of one rule (own from its view, the neighbour's from the swapped one) and
 * their planned separation (+inf when the own does not maneuver). */
static int decide_pair(const trace_loop_state *s, const trace_compat *rule,
                       const trace_real *own, const trace_real *other, trace_real t,
                       trace_decision *d, trace_loop_plan *mine, trace_loop_plan *theirs,
                       trace_real *separation)
{
    size_t len = (size_t)(2 * s->dim);
    int status = trace__decide_with(own, other, len, rule, d, sizeof(*d), NULL), other_status;
    trace_decision e;
    if (status < 0) {
        return status;
    }
    take_plan(mine, t, own, s->dim, d);
    other_status = trace__decide_with(other, own, len, rule, &e, sizeof(e), NULL);
    if (other_status < 0) {
        return other_status;
    }
    take_plan(theirs, t, other, s->dim, &e);
    *separation = d->decided ? planned_separation(mine, theirs, s->dim, s->n_plan,
                                                  s->settings.tick_s)
                             : TR(HUGE_VAL);
    return status;
}

/* LoopMachine._decide for one UAV: the decision, checked and repaired. */
static int checked_decision(const trace_loop_state *s, const trace_real *own,
                            const trace_real *other, trace_real t, trace_decision *d,
                            trace_loop_plan *mine, trace_loop_plan *theirs, trace_real *scale)
{
    const trace_loop_settings *st = &s->settings;
    trace_real root = T_SQRT((trace_real)s->window), separation, target;
    trace_compat rule;
    int status, k;
    rule.sigma_position_m = st->sigma_position_m / root;
    rule.sigma_velocity_mps = st->sigma_velocity_mps / root;
    rule.ambiguity_sigmas = st->ambiguity_sigmas;
    rule.alone_factor = st->alone_factor;
    rule.scale = TR(1.0);
    rule.floor_rad = st->repair_floor_rad;
    rule.floor_m = st->repair_floor_m;
    rule.speed_limit_mps = st->sensed_speed_limit_mps;
    rule.half_split = !exact_views(st);
    *scale = TR(1.0);
    status = decide_pair(s, &rule, own, other, t, d, mine, theirs, &separation);
    if (status < 0 || !d->decided) {
        return status;
    }
    /* d_safe, the margin, and the sigma of this view's miss at the decision's pivot. */
    target = st->d_safe_m + st->plan_margin_m
        + st->plan_margin_sigmas * (rule.sigma_position_m
                                    + rule.sigma_velocity_mps * decision_pivot(d));
    for (k = 0; k < st->n_repair_factors && !(d->decided && separation >= target); ++k) {
        rule.scale = st->repair_factors[k];
        *scale = rule.scale;
        status = decide_pair(s, &rule, own, other, t, d, mine, theirs, &separation);
        if (status < 0) {
            return status;
        }
    }
    return status;
}

/* LoopMachine._decisions for one UAV: commit, switch, or hold. Returns 1 on a new plan, then
 * in *fresh: the caller installs it after the monitor, which reads the reference as it stood
 * before the step. */
static int decisions(trace_loop_state *s, trace_real t, const trace_real *own_p,
                     const trace_real *est, trace_loop_output *out, trace_loop_plan *fresh)
{
    trace_real own[2 * TRACE_MAX_DIM], other[2 * TRACE_MAX_DIM], scale;
    trace_loop_plan theirs;
    trace_decision d;
    int d_dim = s->dim, k, strategy, event;
    for (k = 0; k < d_dim; ++k) {
        own[k] = own_p[k];
        own[d_dim + k] = s->path[TRACE_MAX_DIM + k];
        other[k] = est[k];
        other[d_dim + k] = est[TRACE_MAX_DIM + k];
    }
    out->status = checked_decision(s, own, other, t, &d, fresh, &theirs, &scale);
    if (out->status < 0) {
        return 0; /* refused (the Python raises): the state keeps its plan */
    }
    if (!d.decided) {
        if (s->mode == TRACE_LOOP_CRUISE && !s->held) {
            /* Once: the conflict is there but no maneuver fits. */
            out->events |= TRACE_EVENT_HOLD;
            out->t_col_s = decision_pivot(&d);
            s->held = 1;
        }
        return 0;
    }
    strategy = d.strategy;
    if (s->mode == TRACE_LOOP_MANEUVER) {
        s->disagreements = strategy == s->strategy ? 0 : s->disagreements + 1;
        if (s->disagreements < s->settings.switch_samples) {
            return 0;
        }
        event = TRACE_EVENT_SWITCH;
    } else {
        event = TRACE_EVENT_DECIDE;
    }
    s->mode = TRACE_LOOP_MANEUVER;
    s->strategy = strategy;
    s->begins_s = t + d.t2_s;
    /* back on the path: t4 (P4 lies on it, eq. 20), the bump's end */
    s->back_s = t + (strategy == TRACE_STRATEGY_BP ? d.bump_params[BUMP_T_END]
                                                   : d.knot_times_s[3]);
    s->disagreements = 0;
    s->other = theirs;
    out->events |= event;
    out->reference_changed = 1;
    out->t_col_s = decision_pivot(&d);
    out->t2_s = d.t2_s;
    out->attribute = d.attribute;
    out->repair_scale = scale;
    return 1;
}

/* ---- the monitor (LoopMachine._monitor) --------------------------------------------------- */

static void add_escape(trace_loop_state *s, const trace_loop_escape *x)
{
    int e, kept = 0;
    for (e = 0; e < s->n_escapes; ++e) { /* drop the ended ones */
        if (x->t0_s - s->escapes[e].t0_s <= s->escapes[e].t_end_s + TIME_TOL_S) {
            s->escapes[kept++] = s->escapes[e];
        }
    }
    s->n_escapes = kept;
    if (s->n_escapes == TRACE_LOOP_MAX_ESCAPES) { /* not reached (check_settings): */
        s->escapes[0] = *x;                       /* the oldest goes */
        return;
    }
    s->escapes[s->n_escapes++] = *x;
}

static void monitor(trace_loop_state *s, trace_real t, const trace_real *est, int decided_now,
                    trace_loop_output *out)
{
    const trace_loop_settings *st = &s->settings;
    trace_real base_p[3], base_v[3], closest = TR(HUGE_VAL), gap_best[3] = {0, 0, 0};
    int i, k, i_best = 0, on_plan = 0, alarm;
    long k0 = 0;
    for (k = 0; k < TRACE_MAX_DIM; ++k) {
        base_p[k] = est[k];
        base_v[k] = est[TRACE_MAX_DIM + k];
    }
    if (s->mode == TRACE_LOOP_MANEUVER) {
        /* The neighbour's plan as this UAV planned it, corrected by what it is seen to do. */
        k0 = round_ticks((t - s->other.t0_s) / st->tick_s);
        if (k0 >= 0 && k0 + s->n_look <= s->n_plan) {
            trace_real p[3], v[3], a[3];
            on_plan = 1;
            plan_reference(&s->other, s->dim, (trace_real)k0 * st->tick_s, p, v, a);
            for (k = 0; k < TRACE_MAX_DIM; ++k) {
                base_p[k] = est[k] - p[k];
                base_v[k] = est[TRACE_MAX_DIM + k] - v[k];
            }
        }
    }
    for (i = 0; i < s->n_look; ++i) {
        trace_real tau = (trace_real)i * st->tick_s, other[3], gap[3], q = TR(0.0);
        trace_real own[3];
        /* The own reference ahead, read no later than its end. */
        own_reference(s, min_real(t + tau, st->reference_end_s), own, NULL, NULL);
        if (on_plan) {
            plan_reference(&s->other, s->dim, (trace_real)(k0 + i) * st->tick_s, other, NULL,
                           NULL);
            for (k = 0; k < TRACE_MAX_DIM; ++k) {
                other[k] = other[k] + base_p[k] + base_v[k] * tau;
            }
        } else {
            for (k = 0; k < TRACE_MAX_DIM; ++k) {
                other[k] = base_p[k] + base_v[k] * tau;
            }
        }
        for (k = 0; k < TRACE_MAX_DIM; ++k) {
            gap[k] = own[k] - other[k];
        }
        if (s->dim == 2) {
            gap[2] = TR(0.0);
        }
        for (k = 0; k < TRACE_MAX_DIM; ++k) {
            q += gap[k] * gap[k];
        }
        q = T_SQRT(q);
        if (q < closest) { /* the first closest, as argmin */
            closest = q;
            i_best = i;
            for (k = 0; k < TRACE_MAX_DIM; ++k) {
                gap_best[k] = gap[k];
            }
        }
    }
    alarm = closest < st->d_safe_m - st->escalate_margin_m && s->count >= s->confirm
        && (s->mode == TRACE_LOOP_MANEUVER || t <= s->escaped_s + st->look_ahead_s);
    s->alarms = alarm ? s->alarms + 1 : 0;
    if (s->alarms >= s->confirm && t >= s->escape_ready_s && !decided_now) {
        trace_loop_escape x;
        trace_real norm = T_SQRT(gap_best[0] * gap_best[0] + gap_best[1] * gap_best[1]
                                 + gap_best[2] * gap_best[2]);
        trace_real size = min_real(st->d_safe_m + st->plan_margin_m - closest, st->escape_max_m);
        if (norm < ESCAPE_MIN_NORM_M) { /* on top of each other: to the own left */
            gap_best[0] = -s->path[TRACE_MAX_DIM + 1];
            gap_best[1] = s->path[TRACE_MAX_DIM];
            gap_best[2] = TR(0.0);
            norm = T_SQRT(gap_best[0] * gap_best[0] + gap_best[1] * gap_best[1]);
        }
        x.t0_s = t;
        x.t_peak_s = max_real((trace_real)i_best * st->tick_s, st->escape_rise_s);
        x.t_end_s = x.t_peak_s + st->escape_hold_s;
        for (k = 0; k < TRACE_MAX_DIM; ++k) {
            x.delta_m[k] = gap_best[k] / norm * size;
        }
        add_escape(s, &x);
        s->escape_ready_s = t + x.t_peak_s;
        s->escaped_s = t + x.t_end_s;
        if (s->mode == TRACE_LOOP_MANEUVER) {
            s->back_s = max_real(s->back_s, t + x.t_end_s);
        }
        s->alarms = 0;
        out->events |= TRACE_EVENT_ESCAPE;
        out->reference_changed = 1;
        out->escape_offset_m = size;
        out->escape_t_peak_s = x.t_peak_s;
    }
}

/* ---- the step (LoopMachine.step) --------------------------------------------------------- */

int trace_loop_step(trace_loop_state *state, trace_real t_s, const trace_real *observed,
                    trace_loop_output *out)
{
    trace_loop_state *s = state;
    const trace_params *prm = &trace_default_params;
    trace_real est[TRACE_LOOP_OBS_LEN], own_p[TRACE_MAX_DIM];
    trace_loop_plan fresh;
    trace_real a[2 * TRACE_MAX_DIM], b[2 * TRACE_MAX_DIM];
    trace_params at_radius = *prm;
    trace_detection det, at_d_col;
    int k, d, conflict, warm, decided_now = 0;
    if (s == NULL || observed == NULL || out == NULL) {
        return TRACE_ERR_NULL;
    }
    memset(out, 0, sizeof(*out));
    out->strategy = TRACE_STRATEGY_NONE;
    if (!T_ISFINITE(t_s)) {
        return TRACE_ERR_NONFINITE;
    }
    for (k = 0; k < TRACE_LOOP_OBS_LEN; ++k) {
        if (!T_ISFINITE(observed[k])) {
            return TRACE_ERR_NONFINITE;
        }
    }
    d = s->dim;
    /* 1. The estimate. */
    estimate(s, t_s, observed, est);
    for (k = 0; k < d; ++k) {
        own_p[k] = s->path[k] + s->path[TRACE_MAX_DIM + k] * t_s;
    }
    /* 2. Return. */
    if (s->mode == TRACE_LOOP_MANEUVER && t_s >= s->back_s) {
        out->events |= TRACE_EVENT_RETURN;
        s->mode = TRACE_LOOP_CRUISE;
        s->strategy = TRACE_STRATEGY_NONE;
        s->begins_s = s->back_s = TR(HUGE_VAL);
    }
    /* 3. The conflict of the own path against the estimate. */
    for (k = 0; k < d; ++k) {
        a[k] = own_p[k];
        a[d + k] = s->path[TRACE_MAX_DIM + k];
        b[k] = est[k];
        b[d + k] = est[TRACE_MAX_DIM + k];
    }
    at_radius.d_col_m = trace_default_models.policy.detection_radius_m > prm->d_col_m
        ? trace_default_models.policy.detection_radius_m : prm->d_col_m;
    trace__detect(a, b, d, &at_radius, &det);
    trace__detect(a, b, d, prm, &at_d_col);
    out->pivot_s = at_d_col.conflict ? at_d_col.t_col_s : at_d_col.t_min_s;
    /* A full window is awaited unless the conflict is closer than one first seen at
     * act_t_col_s would be once its window is full. */
    warm = s->count >= s->window
        || (s->count >= s->confirm
            && out->pivot_s <= s->settings.act_t_col_s
                                   - (trace_real)(s->window - 1) / s->settings.sensor_rate_hz);
    conflict = det.conflict && out->pivot_s <= s->settings.act_t_col_s && warm;
    s->conflicts = s->mode == TRACE_LOOP_CRUISE && conflict ? s->conflicts + 1 : 0;
    /* 4. Decide (CRUISE, confirmed) or re-decide (before the maneuver begins). */
    if ((s->mode == TRACE_LOOP_CRUISE && s->conflicts >= s->confirm)
        || (s->mode == TRACE_LOOP_MANEUVER && t_s < s->begins_s && conflict)) {
        decided_now = decisions(s, t_s, own_p, est, out, &fresh);
    }
    /* 5. The monitor, then the new plan replaces the reference and its escapes. */
    monitor(s, t_s, est, decided_now, out);
    if (decided_now) {
        s->own = fresh;
        s->n_escapes = 0;
    }
    out->mode = s->mode;
    out->strategy = s->strategy;
    out->conflict = conflict;
    out->count = s->count;
    for (k = 0; k < TRACE_LOOP_OBS_LEN; ++k) {
        out->estimate[k] = est[k];
    }
    return TRACE_OK;
}

int trace_loop_step_batch(trace_loop_state *states, size_t n, trace_real t_s,
                          const trace_real *observed, trace_loop_output *out, size_t out_len)
{
    size_t k;
    int failed = 0;
    if (states == NULL || observed == NULL || out == NULL) {
        return TRACE_ERR_NULL;
    }
    if (out_len < n) {
        return TRACE_ERR_BUFFER;
    }
    for (k = 0; k < n; ++k) {
        failed += trace_loop_step(states + k, t_s, observed + k * TRACE_LOOP_OBS_LEN,
                                  out + k) < 0;
    }
    return failed;
}

size_t trace_loop_state_size(void) { return sizeof(trace_loop_state); }
size_t trace_loop_output_size(void) { return sizeof(trace_loop_output); }
size_t trace_loop_settings_size(void) { return sizeof(trace_loop_settings); }
