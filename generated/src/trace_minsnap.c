/*
 * trace_minsnap.c - minimum-snap coefficients through the five waypoints (eqs. 22-23).
 *
 * The same interpolant as trace_ocp/minsnap.py (SPEC.md 2): per axis, 4 segments of
 * 7th-degree polynomials in normalized time; position at both ends of every segment, the
 * original velocity at t1 and t5, zero acceleration and jerk at t1 and t5, continuity of
 * derivatives 1-6 at the interior knots. It minimizes the integrated squared snap under the
 * positions, C3 continuity and those end conditions, and continuity of derivatives 4-6 at an
 * interior knot is the stationarity of the snap in that knot's velocity, acceleration and jerk
 * (integration by parts). So instead of the 32 x 32 coefficient system of eq. 23 (condition
 * number ~6e15 at t2 = 0.1 s), which minsnap.py solves densely, this file solves for those
 * 9 free knot derivatives (the unconstrained QP of Richter et al.):
 *
 *  - segment i in Hermite form: X = (q(0), q'(0), q''(0)/2, q'''(0)/6, q(1), ..., q'''(1)/6)
 *    in normalized time, q(tau) = p(t_i + h_i tau); its snap cost is h_i^-7 X^T K X with the
 *    constant integer matrix K below, and its coefficients are alpha_0..3 = X_0..3 and
 *    alpha_4..7 = integer combinations of X (the last loop below);
 *  - the interpolant is linear in the data and the straight line L(t) = w_0 + v_start t meets
 *    every condition with its own data, so the solve sees only the deviation from it: per
 *    segment de_i = (w_{i+1} - w_i) - h_i v_start (the waypoints of eq. 20 are on the line but
 *    for P3, so de is metres at most) and h_3 (v_end - v_start). The double build computes de
 *    from the data as given with error-free transformations (TwoSum, Dekker's product): at
 *    t_col ~ 0.2 s the exact solution turns a 1e-15 m change of a waypoint into 1e-9 of the
 *    coefficients, and plain subtractions left 2.6e-11 where these leave 1.3e-12. The float
 *    build takes de relative to the line as its float waypoints are computed (see
 *    deviations());
 *  - the unknowns of the knot between segments h and h' are scaled by s = min(h, h') (v s,
 *    a s^2 / 2, j s^3 / 6) and each segment's cost is weighted by (h_min / h_i)^7, so that no
 *    entry of the 9 x 9 symmetric positive definite Hessian exceeds twice K's; the Hessian
 *    is block tridiagonal (3 x 3 blocks, one per knot), factorized as block LDL^T without
 *    pivoting (positive definite; LDL^T's accuracy does not depend on the diagonal scaling),
 *    the three axes as three right-hand sides;
 *  - the relative residual of that system is checked as minsnap._solve checks its own; the
 *    other conditions of eq. 23 hold by construction of the Hermite form, up to rounding.
 *
 * Against an exact rational solve of eq. 23 (tests/onboard_cases.py) the double build's
 * coefficients are within 1.3e-12 of each axis' size, also at t_col ~ 0.2 s where
 * minsnap.py's error reaches 4e-9 (docs/onboard.md). The error-free transformations need IEEE
 * arithmetic rounding to nearest in double (FLT_EVAL_METHOD 0) without contraction into fused
 * multiply-adds (-ffp-contract=off, no -ffast-math); otherwise the results stay close but lose
 * that last digit.
 */
#include <string.h>

#include "trace_internal.h"

#define NSEG TRACE_N_SEGMENTS
#define NC TRACE_N_COEF
#define ND TRACE_MAX_DIM
#define NA 4 /* axes in the working arrays: three and a zero one (whole SIMD registers) */

/* One value per axis: the three axes and a zero lane (NA), so that every step below runs the
 * axes as one SIMD register of floats (two of doubles) at -O2: a loop over the lanes has the
 * fixed trip count NA and needs no scalar remainder, which is what GCC's -O2 cost model
 * vectorizes. A 3 x 3 block is stored by rows padded the same way (lane 3 zero), so that a
 * block's rows and a right-hand side's rows share the layout. */
typedef trace_real lanes[NA];

/* K, the snap cost int_0^1 q''''(tau)^2 dtau = X^T K X of one segment in the Hermite data X
 * above, by blocks: the start derivatives (L), the end derivatives (R), and the coupling of
 * each with q(1) - q(0) (K's q(0) column is minus its q(1) column). */
static const lanes K_LL[3] = {{25920, 10800, 2880, 0}, {10800, 4800, 1440, 0},
                              {2880, 1440, 576, 0}};
static const lanes K_RR[3] = {{25920, -10800, 2880, 0}, {-10800, 4800, -1440, 0},
                              {2880, -1440, 576, 0}};
static const lanes K_LR[3] = {{24480, -9360, 2160, 0}, {9360, -3360, 720, 0},
                              {2160, -720, 144, 0}};
static const trace_real K_LY[3] = {-50400, -20160, -5040};
static const trace_real K_RY[3] = {-50400, 20160, -5040};

/* de[i] = (w_{i+1} - w_i) - h_i v_start per segment (unused axes zero). Given the caller's
 * deviations of the waypoints from the line (line_dev, TRACE_MAX_DIM per waypoint), from
 * those: de[i] = line_dev_{i+1} - line_dev_i. */
static void given_deviations(const trace_real *line_dev, trace_real de[NSEG][NA])
{
    int i, d;
    for (i = 0; i < NSEG; ++i) {
        for (d = 0; d < ND; ++d) {
            de[i][d] = line_dev[(i + 1) * ND + d] - line_dev[i * ND + d];
        }
        for (d = ND; d < NA; ++d) {
            de[i][d] = TR(0.0);
        }
    }
}

#ifdef TRACE_FLOAT
/* Float without line_dev: relative to the line as the float waypoints of eq. 20 are computed
 * (w_0 + v t_k, t_0 = 0), so that P2, P4 and P5 deviate by exactly 0 and only P3 deviates.
 * Solving the float data exactly would turn the rounding of P2 (~1e-6 m, 0.1 s after P1) into
 * decimetres of excursion; the double build sees that rounding at ~1e-15 m. P3's own deviation
 * still carries the rounding of its position (~1e-6 m at tens of metres), which the short
 * encounters amplify by up to 1e5: trace_decide.c passes P3's deviation computed from the
 * maneuver velocity instead (line_dev). */
static void deviations(const trace_real *times, const trace_real *w, const trace_real *h,
                       const trace_real *v0, trace_real de[NSEG][NA])
{
    trace_real e[NSEG + 1][NA];
    int i, d;
    (void)h;
    for (i = 0; i <= NSEG; ++i) {
        for (d = 0; d < NA; ++d) {
            e[i][d] = d < ND ? w[i * ND + d] - (w[d] + v0[d] * (times[i] - times[0]))
                             : TR(0.0);
        }
    }
    for (i = 0; i < NSEG; ++i) {
        for (d = 0; d < NA; ++d) {
            de[i][d] = e[i + 1][d] - e[i][d];
        }
    }
}
#else
/* Double: the data as given, as minsnap.py and the exact solve take them, with error-free
 * transformations: a + b = s + sum_error exactly (Knuth's TwoSum), a * b = p + product_error
 * exactly (Dekker's product with Veltkamp's split by 2^27 + 1; no FMA). */
static double sum_error(double a, double b, double s)
{
    double bv = s - a;
    return (a - (s - bv)) + (b - bv);
}

static double product_error(double a, double b, double p)
{
    double ta = 134217729.0 * a, tb = 134217729.0 * b;
    double ah = ta - (ta - a), bh = tb - (tb - b);
    double al = a - ah, bl = b - bh;
    return ((ah * bh - p) + ah * bl + al * bh) + al * bl;
}

static void deviations(const trace_real *times, const trace_real *w, const trace_real *h,
                       const trace_real *v0, trace_real de[NSEG][NA])
{
    int i, d;
    (void)times;
    for (i = 0; i < NSEG; ++i) {
        for (d = 0; d < NA; ++d) {
            double a = d < ND ? w[(i + 1) * ND + d] : 0.0, b = d < ND ? -w[i * ND + d] : 0.0;
            double s = a + b, p = h[i] * v0[d];
            de[i][d] = (s - p) + (sum_error(a, b, s) - product_error(h[i], v0[d], p));
        }
    }
}
#endif

/* LDL^T of a symmetric 3 x 3 block (its lower triangle): l[1][0], l[2][0], l[2][1] and the
 * inverse pivots; 0 unless every pivot is positive (and finite). */
static inline int ldl3(lanes s[3], trace_real l[3][3], trace_real dinv[3])
{
    trace_real d0 = s[0][0], d1, d2, a21;
    if (!(d0 > TR(0.0))) {
        return 0;
    }
    dinv[0] = TR(1.0) / d0;
    l[1][0] = s[1][0] * dinv[0];
    l[2][0] = s[2][0] * dinv[0];
    d1 = s[1][1] - l[1][0] * s[1][0];
    if (!(d1 > TR(0.0))) {
        return 0;
    }
    dinv[1] = TR(1.0) / d1;
    a21 = s[2][1] - l[2][0] * s[1][0];
    l[2][1] = a21 * dinv[1];
    d2 = (s[2][2] - l[2][0] * s[2][0]) - l[2][1] * a21;
    if (!(d2 > TR(0.0))) {
        return 0;
    }
    dinv[2] = TR(1.0) / d2;
    return 1;
}

/* x <- S^-1 x for the NA columns of x, with S's factors from ldl3 (x overlaps neither:
 * restrict lets -O2 run the columns as vectors). */
static inline void solve3(trace_real l[3][3], const trace_real dinv[3], lanes x[restrict 3])
{
    int d;
    for (d = 0; d < NA; ++d) {
        trace_real x0 = x[0][d], x1 = x[1][d] - l[1][0] * x0;
        trace_real x2 = (x[2][d] - l[2][0] * x0) - l[2][1] * x1;
        x2 *= dinv[2];
        x1 = x1 * dinv[1] - l[2][1] * x2;
        x0 = (x0 * dinv[0] - l[1][0] * x1) - l[2][0] * x2;
        x[0][d] = x0;
        x[1][d] = x1;
        x[2][d] = x2;
    }
}

/* y <- y - m x: a 3 x 3 block (rows padded to NA) times NA columns, each entry of y losing its
 * three terms in column order. One loop over the lanes with the whole block inside: -O2 runs
 * it as straight-line vector code (the loops over rows and columns of a 3 x 3 block it would
 * neither unroll nor vectorize). x and y never overlap (restrict). */
static inline void mul_sub(lanes m[restrict 3], lanes x[restrict 3], lanes y[restrict 3])
{
    int d;
    for (d = 0; d < NA; ++d) {
        y[0][d] = ((y[0][d] - m[0][0] * x[0][d]) - m[0][1] * x[1][d]) - m[0][2] * x[2][d];
        y[1][d] = ((y[1][d] - m[1][0] * x[0][d]) - m[1][1] * x[1][d]) - m[1][2] * x[2][d];
        y[2][d] = ((y[2][d] - m[2][0] * x[0][d]) - m[2][1] * x[1][d]) - m[2][2] * x[2][d];
    }
}

/* y = x, three rows. */
static inline void copy3(lanes x[restrict 3], lanes y[restrict 3])
{
    int n, d;
    for (n = 0; n < 3; ++n) {
        for (d = 0; d < NA; ++d) {
            y[n][d] = x[n][d];
        }
    }
}

/* top <- the largest |x| lane by lane over n rows of x (the lanes are combined at the end by
 * lane_max): the comparisons of a scalar scan, so a NaN, never larger, is passed over. */
static void abs_max_rows(lanes *restrict x, int n, lanes top)
{
    int k, d;
    for (k = 0; k < n; ++k) {
        for (d = 0; d < NA; ++d) {
            trace_real v = T_FABS(x[k][d]);
            top[d] = v > top[d] ? v : top[d];
        }
    }
}

static trace_real lane_max(const lanes x)
{
    trace_real t = x[0];
    int d;
    for (d = 1; d < NA; ++d) {
        t = x[d] > t ? x[d] : t;
    }
    return t;
}

int trace__minsnap(const trace_real *times, const trace_real *waypoints,
                   const trace_real *line_dev, int dim, const trace_real *v_start,
                   const trace_real *v_end, trace_real residual_tol,
                   trace_real *coefficients, trace_real *residual)
{
    /* Segment i runs from knot i to knot i + 1; knots 1, 2, 3 (t2, t3, t4) carry the
     * unknowns, block b = k - 1 of knot k. pl[i][n] = (h_i / s)^(n + 1) for the knot at the
     * start of segment i, pr[i] for the knot at its end (lane 3 zero); c[i] = (h_min /
     * h_i)^7. */
    trace_real h[NSEG], c[NSEG];
    lanes pl[NSEG], pr[NSEG];
    /* The Hessian by 3 x 3 blocks: a[b] on the diagonal, e[b] coupling blocks b (rows) and
     * b + 1, et[b] its transpose; g: minus the gradient at zero unknowns; sf, sd: the factors
     * of the Schur complements S_b; x[b] = S_b^-1 e[b]; u: the forward substitution, then in
     * place the unknowns. The lanes of g, x, u are the axes; those of a, e, et the columns. */
    lanes a[3][3], e[2][3], et[2][3], g[3][3], x[2][3], u[3][3], r[3][3], de[NSEG], v0, b_end;
    lanes top_r = {0, 0, 0, 0}, top_u = {0, 0, 0, 0}, top_g = {0, 0, 0, 0};
    lanes row_sums = {0, 0, 0, 0}, zero[3] = {{0, 0, 0, 0}, {0, 0, 0, 0}, {0, 0, 0, 0}};
    trace_real sf[3][3][3], sd[3][3];
    trace_real h_min, resid, m_norm, u_max, g_max, scale;
    int i, b, n, k, d;
    for (i = 0; i < NSEG; ++i) {
        h[i] = times[i + 1] - times[i];
        if (!(h[i] > TR(0.0))) {
            return TRACE_ERR_NUMERIC;
        }
    }
    h_min = h[0];
    for (i = 1; i < NSEG; ++i) {
        h_min = h[i] < h_min ? h[i] : h_min;
    }
    for (i = 0; i < NSEG; ++i) {
        trace_real r = h_min / h[i], r2 = r * r, sl, sr, rl, rr;
        c[i] = r2 * r2 * r2 * r;
        sl = i > 0 && h[i - 1] < h[i] ? h[i - 1] : h[i];
        sr = i < NSEG - 1 && h[i + 1] < h[i] ? h[i + 1] : h[i];
        rl = h[i] / sl;
        rr = h[i] / sr;
        pl[i][0] = rl;
        pl[i][1] = rl * rl;
        pl[i][2] = rl * rl * rl;
        pl[i][3] = TR(0.0);
        pr[i][0] = rr;
        pr[i][1] = rr * rr;
        pr[i][2] = rr * rr * rr;
        pr[i][3] = TR(0.0);
    }
    /* The data: the deviation from the straight line (unused axes zero). */
    for (d = 0; d < NA; ++d) {
        v0[d] = d < dim ? v_start[d] : TR(0.0);
        b_end[d] = d < dim ? h[NSEG - 1] * (v_end[d] - v_start[d]) : TR(0.0);
    }
    if (line_dev != NULL) {
        given_deviations(line_dev, de);
    } else {
        deviations(times, waypoints, h, v0, de);
    }
    /* Knot b + 1 ends segment b and starts segment b + 1. Block entries (n, m) by rows, the
     * columns m as lanes; a is symmetric entry by entry (the products of the scalings
     * commute). */
    for (b = 0; b < 3; ++b) {
        for (n = 0; n < 3; ++n) {
            const trace_real cr = c[b] * pr[b][n], cl = c[b + 1] * pl[b + 1][n];
            for (d = 0; d < NA; ++d) {
                a[b][n][d] = c[b] * (pr[b][n] * pr[b][d]) * K_RR[n][d]
                             + c[b + 1] * (pl[b + 1][n] * pl[b + 1][d]) * K_LL[n][d];
            }
            if (b < 2) { /* the branches outside the lane loops, which -O2 then vectorizes */
                for (d = 0; d < NA; ++d) {
                    e[b][n][d] = c[b + 1] * (pl[b + 1][n] * pr[b + 1][d]) * K_LR[n][d];
                }
                for (d = 0; d < NA; ++d) {
                    g[b][n][d] = -(cr * (K_RY[n] * de[b][d])) - cl * (K_LY[n] * de[b + 1][d]);
                }
            } else { /* the last knot: t5's velocity difference in g */
                for (d = 0; d < NA; ++d) {
                    trace_real y = K_LY[n] * de[b + 1][d] + K_LR[n][0] * b_end[d];
                    g[b][n][d] = -(cr * (K_RY[n] * de[b][d])) - cl * y;
                }
            }
        }
    }
    for (b = 0; b < 2; ++b) { /* et = e^T: the same products (they commute) */
        for (n = 0; n < 3; ++n) {
            for (k = 0; k < 3; ++k) {
                et[b][n][k] = e[b][k][n];
            }
            et[b][n][3] = TR(0.0);
        }
    }
    /* Block LDL^T of the block-tridiagonal Hessian (Schur complements S_0 = a_0, S_b = a_b -
     * e_b-1^T x_b-1) with the forward substitution u_b = S_b^-1 (g_b - e_b-1^T u_b-1), then
     * the back substitution u_b -= x_b u_b+1; the three axes at once. */
    for (b = 0; b < 3; ++b) {
        lanes s[3];
        copy3(a[b], s);
        copy3(g[b], u[b]);
        if (b > 0) {
            mul_sub(et[b - 1], x[b - 1], s);
            mul_sub(et[b - 1], u[b - 1], u[b]);
        }
        if (!ldl3(s, sf[b], sd[b])) {
            return TRACE_ERR_NUMERIC;
        }
        if (b < 2) {
            copy3(e[b], x[b]);
            solve3(sf[b], sd[b], x[b]);
        }
        solve3(sf[b], sd[b], u[b]);
    }
    mul_sub(x[1], u[2], u[1]);
    mul_sub(x[0], u[1], u[0]);
    /* Relative residual |H u - g| / (|H| |u| + |g|) (infinity norms), as minsnap._solve. The
     * row sums of |H| with the rows as lanes: row n of a block row b sums |a_b(n, m)|,
     * |e_b-1(m, n)|, |e_b(n, m)| over m, in that order (a is symmetric). */
    for (b = 0; b < 3; ++b) {
        /* the missing neighbours of the first and last block rows as zero blocks (adding +0
         * to a sum of absolute values changes nothing) */
        lanes sums = {0, 0, 0, 0}, *left = b > 0 ? e[b - 1] : zero, *right;
        right = b < 2 ? et[b] : zero;
        for (k = 0; k < 3; ++k) {
            for (d = 0; d < NA; ++d) {
                sums[d] += T_FABS(a[b][k][d]);
                sums[d] += T_FABS(left[k][d]);
                sums[d] += T_FABS(right[k][d]);
            }
        }
        for (d = 0; d < NA; ++d) {
            row_sums[d] = sums[d] > row_sums[d] ? sums[d] : row_sums[d];
        }
        copy3(g[b], r[b]);
        mul_sub(a[b], u[b], r[b]);
        if (b > 0) {
            mul_sub(et[b - 1], u[b - 1], r[b]);
        }
        if (b < 2) {
            mul_sub(e[b], u[b + 1], r[b]);
        }
    }
    for (b = 0; b < 3; ++b) { /* by block rows: each a 3-row array of its own */
        abs_max_rows(r[b], 3, top_r);
        abs_max_rows(u[b], 3, top_u);
        abs_max_rows(g[b], 3, top_g);
    }
    m_norm = lane_max(row_sums);
    resid = lane_max(top_r);
    u_max = lane_max(top_u);
    g_max = lane_max(top_g);
    scale = m_norm * u_max + g_max;
    *residual = scale > TR(0.0) ? resid / scale : resid;
    if (!(*residual <= residual_tol)) {
        return TRACE_ERR_NUMERIC;
    }
    /* The coefficients from each segment's Hermite data, plus the straight line; the axes as
     * lanes, then the first ND of them written out. ha, hb: the Hermite data at the segment's
     * start and end, X_1..3 and X_5..7 (zero at t1, (h_3 (v_end - v_start), 0, 0) at t5). */
    for (i = 0; i < NSEG; ++i) {
        lanes o[NC], ha[3] = {{0, 0, 0, 0}, {0, 0, 0, 0}, {0, 0, 0, 0}};
        lanes hb[3] = {{0, 0, 0, 0}, {0, 0, 0, 0}, {0, 0, 0, 0}};
        for (n = 0; n < 3 && i > 0; ++n) {
            for (d = 0; d < NA; ++d) {
                ha[n][d] = pl[i][n] * u[i - 1][n][d];
            }
        }
        for (n = 0; n < 3 && i < NSEG - 1; ++n) {
            for (d = 0; d < NA; ++d) {
                hb[n][d] = pr[i][n] * u[i][n][d];
            }
        }
        for (d = 0; d < NA && i == NSEG - 1; ++d) {
            hb[0][d] = b_end[d];
        }
        for (d = 0; d < NA; ++d) {
            trace_real q = de[i][d], a1 = ha[0][d], a2 = ha[1][d], a3 = ha[2][d];
            trace_real b1 = hb[0][d], b2 = hb[1][d], b3 = hb[2][d];
            o[1][d] = a1 + h[i] * v0[d];
            o[2][d] = a2;
            o[3][d] = a3;
            o[4][d] = TR(35.0) * q - TR(20.0) * a1 - TR(10.0) * a2 - TR(4.0) * a3
                      - TR(15.0) * b1 + TR(5.0) * b2 - b3;
            o[5][d] = TR(-84.0) * q + TR(45.0) * a1 + TR(20.0) * a2 + TR(6.0) * a3
                      + TR(39.0) * b1 - TR(14.0) * b2 + TR(3.0) * b3;
            o[6][d] = TR(70.0) * q - TR(36.0) * a1 - TR(15.0) * a2 - TR(4.0) * a3
                      - TR(34.0) * b1 + TR(13.0) * b2 - TR(3.0) * b3;
            o[7][d] = TR(-20.0) * q + TR(10.0) * a1 + TR(4.0) * a2 + a3 + TR(10.0) * b1
                      - TR(4.0) * b2 + b3;
        }
        memcpy(o[0], waypoints + i * ND, ND * sizeof(trace_real));
        for (k = 0; k < NC; ++k) { /* constant-size copies: a few moves each */
            memcpy(coefficients + (size_t)((i * NC + k) * ND), o[k], ND * sizeof(trace_real));
        }
    }
    return TRACE_OK;
}
