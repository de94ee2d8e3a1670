/*
 * trace_detect.c - input checks, closed-form detection (eqs. 2-4) and A/B designation.
 *
 * A line-by-line port of trace_ocp/encounter.py (detect, designate, faster_uav, near): the
 * same operations in the same order, so that the double build reproduces the Python results bit for
 * bit on the same libm, and swapping the two UAVs gives the mirrored result exactly.
 */
#include "trace_internal.h"

static trace_real sq_norm(const trace_real *x, int dim)
{
    trace_real s = x[0] * x[0] + x[1] * x[1];
    if (dim == 3) {
        s += x[2] * x[2];
    }
    return s;
}

static trace_real dot(const trace_real *x, const trace_real *y, int dim)
{
    trace_real s = x[0] * y[0] + x[1] * y[1];
    if (dim == 3) {
        s += x[2] * y[2];
    }
    return s;
}

int trace__check_states(const trace_real *a, const trace_real *b, size_t state_len,
                        const trace_params *prm, int *dim)
{
    size_t k;
    int d, same_position = 1;
    if (a == NULL || b == NULL) {
        return TRACE_ERR_NULL;
    }
    if (state_len != 4 && state_len != 6) {
        return TRACE_ERR_DIM;
    }
    d = (int)(state_len / 2);
    for (k = 0; k < state_len; ++k) {
        if (!T_ISFINITE(a[k]) || !T_ISFINITE(b[k])) {
            return TRACE_ERR_NONFINITE;
        }
    }
    /* |v| <= V_max compared squared: no sqrt, and exact for the boundary value itself. */
    if (sq_norm(a + d, d) > prm->v_max_mps * prm->v_max_mps
        || sq_norm(b + d, d) > prm->v_max_mps * prm->v_max_mps) {
        return TRACE_ERR_SPEED;
    }
    for (k = 0; k < (size_t)d; ++k) {
        same_position = same_position && (a[k] == b[k]);
    }
    if (same_position) {
        return TRACE_ERR_COINCIDENT;
    }
    *dim = d;
    return TRACE_OK;
}

/* encounter._detect_arrays for one pair: r = P_A - P_B, w = V_A - V_B. */
void trace__detect(const trace_real *a, const trace_real *b, int dim, const trace_params *prm,
                   trace_detection *out)
{
    trace_real r[3] = {0, 0, 0}, w[3] = {0, 0, 0}, rm[3] = {0, 0, 0};
    trace_real aa, rw, t_min, d_min, r_norm, thr = prm->d_col_m * (TR(1.0) + prm->detection_rel_tol);
    trace_real d_col = prm->d_col_m;
    int k, inside, collision;
    for (k = 0; k < dim; ++k) {
        r[k] = a[k] - b[k];
        w[k] = a[dim + k] - b[dim + k];
    }
    aa = sq_norm(w, dim);
    rw = dot(r, w, dim);
    t_min = aa > TR(0.0) ? -rw / aa : TR(0.0);
    if (t_min < TR(0.0)) {
        t_min = TR(0.0);
    }
    if (t_min > prm->horizon_s) {
        t_min = prm->horizon_s;
    }
    for (k = 0; k < dim; ++k) {
        rm[k] = r[k] + w[k] * t_min;
    }
    d_min = T_SQRT(sq_norm(rm, dim));
    r_norm = T_SQRT(sq_norm(r, dim));
    inside = r_norm <= thr;
    collision = inside || d_min <= thr;
    out->conflict = collision;
    out->t_min_s = t_min;
    out->d_min_m = d_min;
    out->t_col_s = TR(0.0);
    if (collision && !inside) {
        /* Entering: outside at t = 0 but not at t_min, so t_min > 0 and r.w < 0 strictly.
         * Cancellation-free root with the miss distance from Lagrange's identity. */
        trace_real cross, d_perp, disc, c, root;
        if (dim == 2) {
            cross = T_FABS(r[0] * w[1] - r[1] * w[0]);
        } else {
            trace_real cx = r[1] * w[2] - r[2] * w[1];
            trace_real cy = r[2] * w[0] - r[0] * w[2];
            trace_real cz = r[0] * w[1] - r[1] * w[0];
            cross = T_SQRT(cx * cx + cy * cy + cz * cz);
        }
        d_perp = cross / T_SQRT(aa);
        disc = aa * (d_col - d_perp) * (d_col + d_perp);
        if (disc < TR(0.0)) {
            disc = TR(0.0);
        }
        c = (r_norm - d_col) * (r_norm + d_col);
        root = c / (-rw + T_SQRT(disc));
        if (root < TR(0.0)) {
            root = TR(0.0);
        }
        if (root > t_min) {
            root = t_min;
        }
        out->t_col_s = root;
    }
}

int trace__within(const trace_real *a, const trace_real *b, int dim, trace_real radius_m,
                  const trace_params *prm, const trace_detection *det)
{
    /* trace__detect's conflict with d_col = radius_m: its closest approach (t_min, d_min)
     * does not depend on d_col, so only its two comparisons are made again. */
    trace_real r[3] = {0, 0, 0}, thr = radius_m * (TR(1.0) + prm->detection_rel_tol);
    int k;
    for (k = 0; k < dim; ++k) {
        r[k] = a[k] - b[k];
    }
    return T_SQRT(sq_norm(r, dim)) <= thr || det->d_min_m <= thr;
}

int trace__near(trace_real a, trace_real b)
{
    return T_FABS(a - b) <= TRACE_TIE_REL_TOL * (T_FABS(a) + T_FABS(b));
}

/* 0 if state s1 comes first in the lexicographic order of (p, v), else 1: the first component
 * that is not near (trace__near) decides, else the first that differs at all; the states are
 * never identical here (positions differ: trace__check_states). */
static int lexicographic_first(const trace_real *s1, const trace_real *s2, int dim)
{
    int k;
    for (k = 0; k < 2 * dim; ++k) {
        if (!trace__near(s1[k], s2[k])) {
            return s1[k] < s2[k] ? 0 : 1;
        }
    }
    for (k = 0; k < 2 * dim; ++k) {
        if (s1[k] != s2[k]) {
            return s1[k] < s2[k] ? 0 : 1;
        }
    }
    return 0;
}

int trace__designate(const trace_real *s1, const trace_real *s2, int dim, int *tie)
{
    /* Sign of the horizontal (v_2 x v_1)_z as a comparison of two products: swapping the
     * UAVs swaps the products, so the answer flips exactly; products that are near
     * (equal or opposite headings up to rounding, in either precision) are a tie. */
    trace_real lhs = s2[dim] * s1[dim + 1];
    trace_real rhs = s2[dim + 1] * s1[dim];
    *tie = trace__near(lhs, rhs);
    if (*tie) {
        return lexicographic_first(s1, s2, dim);
    }
    return lhs > rhs ? 0 : 1;
}

int trace__faster(const trace_real *s1, const trace_real *s2, int dim)
{
    trace_real sp1 = T_SQRT(sq_norm(s1 + dim, dim));
    trace_real sp2 = T_SQRT(sq_norm(s2 + dim, dim));
    if (trace__near(sp1, sp2)) {
        return lexicographic_first(s1, s2, dim);
    }
    return sp1 > sp2 ? 0 : 1;
}

int trace_detect(const trace_real *own_state, const trace_real *other_state, size_t state_len,
                 trace_detection *out)
{
    int dim = 0, tie = 0, status;
    if (out == NULL) {
        return TRACE_ERR_NULL;
    }
    out->conflict = 0;
    out->t_col_s = out->t_min_s = out->d_min_m = TR(0.0);
    status = trace__check_states(own_state, other_state, state_len, &trace_default_params,
                                 &dim);
    if (status != TRACE_OK) {
        return status;
    }
    /* In designation order, so that both UAVs compute the same numbers. */
    if (trace__designate(own_state, other_state, dim, &tie) == 0) {
        trace__detect(own_state, other_state, dim, &trace_default_params, out);
    } else {
        trace__detect(other_state, own_state, dim, &trace_default_params, out);
    }
    return TRACE_OK;
}
