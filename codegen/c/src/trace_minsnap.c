/*
 * trace_minsnap.c - minimum-snap coefficients through the five waypoints (eqs. 22-23).
 *
 * The same system as trace_ocp/minsnap.py (SPEC.md 2): per axis, 4 segments of 7th-degree
 * polynomials in normalized time; position at both ends of every segment, the original velocity
 * at t1 and t5, zero acceleration and jerk at t1 and t5, continuity of derivatives 1-6 at the
 * interior knots. Rows are in physical units (the k-th derivative of segment i carries
 * h_i^-k), so the right-hand side is independent of the durations.
 *
 * Numerics (SPEC.md 2 warns of ill-conditioning: ~6e15 unscaled at t2 = 0.1 s):
 *  - the rows are ordered knot by knot (conditions at t1; for each interior knot the end
 *    position of the segment before, the six continuity rows, the start position of the
 *    segment after; conditions at t5), which makes the 32 x 32 matrix banded with 4 sub- and
 *    4 super-diagonals;
 *  - the matrix is equilibrated by one Ruiz sweep (rows, then columns) of power-of-two
 *    factors, as minsnap.equilibrate computes them, so the scaling itself is exact. minsnap.py
 *    makes three sweeps; on the DoE's worst cases the coefficients' error against an exact
 *    rational solve is 6.5e-11 of their size after one sweep and after three (1.1e-10 with
 *    none), while each sweep costs a third of this solve (docs/onboard.md);
 *  - it is solved by banded Gaussian elimination with partial pivoting (LAPACK's gbtf2
 *    scheme: pivoting widens the upper band to 8) in fixed-size arrays on the stack, the three
 *    axes as three right-hand sides of one factorization;
 *  - the relative residual of the scaled system is checked as minsnap._solve checks its own.
 */
#include <string.h>

#include "trace_internal.h"

#define NSEG TRACE_N_SEGMENTS
#define NC TRACE_N_COEF
#define NS (NSEG * NC)        /* 32 unknowns per axis */
#define KL 4                  /* sub-diagonals */
#define KU 4                  /* super-diagonals before pivoting */
#define BW (2 * KL + KU + 1)  /* stored width of a row, with room for the pivoting fill */

#ifdef TRACE_FLOAT
#define TRACE_LINE 1 /* solve for the deviation from the straight path (see trace__minsnap) */
/* Longest / shortest segment duration the float solve accepts. Measured against the double
 * build on 8000 random encounters: up to a ratio of 70 the float trajectory stays within
 * 3 mm of the double one (the data set's t_col = 5 s gives 49: 0.2 mm); beyond, single
 * precision cannot hold the h^-7 spread of the rows and errors reach metres, so the call
 * returns TRACE_ERR_NUMERIC (t_col below ~1.5 s or above ~8.4 s; the double build has no
 * such limit). */
#define TRACE_MAX_DURATION_RATIO 64.0f
#else
#define TRACE_LINE 0
#define TRACE_MAX_DURATION_RATIO 1e300
#endif

/* Entry (i, j) of row-window storage: row i holds columns i - KL ... i + KL + KU. */
#define AB(a, i, j) ((a)[(i)][(j) - (i) + KL])

/* FALLING[k][j] = j! / (j - k)!: the k-th derivative of tau^j at tau = 1 (at tau = 0 only the
 * diagonal k! survives). */
static const trace_real FALLING[7][NC] = {
    {1, 1, 1, 1, 1, 1, 1, 1},
    {0, 1, 2, 3, 4, 5, 6, 7},
    {0, 0, 2, 6, 12, 20, 30, 42},
    {0, 0, 0, 6, 24, 60, 120, 210},
    {0, 0, 0, 0, 24, 120, 360, 840},
    {0, 0, 0, 0, 0, 120, 720, 2520},
    {0, 0, 0, 0, 0, 0, 720, 5040},
};

/* A power of two within a factor 2 of 1/sqrt(x): with x = f 2^e, f in [1/2, 1), 2^-floor(e/2)
 * (minsnap._pow2_inv_sqrt). Normal numbers read e from the IEEE-754 exponent field (libm's
 * frexp/ldexp cost more than the rest of the equilibration); others go through frexp. */
static trace_real pow2_inv_sqrt(trace_real x)
{
    int e = 0, half;
#ifdef TRACE_FLOAT
    uint32_t bits;
    memcpy(&bits, &x, sizeof bits);
    if (((bits >> 23) & 0xFFu) != 0 && ((bits >> 23) & 0xFFu) != 0xFFu) {
        e = (int)((bits >> 23) & 0xFFu) - 126;
        half = e >= 0 ? e / 2 : -((1 - e) / 2);
        bits = (uint32_t)(127 - half) << 23;
        memcpy(&x, &bits, sizeof x);
        return x;
    }
#else
    uint64_t bits;
    memcpy(&bits, &x, sizeof bits);
    if (((bits >> 52) & 0x7FFu) != 0 && ((bits >> 52) & 0x7FFu) != 0x7FFu) {
        e = (int)((bits >> 52) & 0x7FFu) - 1022;
        half = e >= 0 ? e / 2 : -((1 - e) / 2);
        bits = (uint64_t)(1023 - half) << 52;
        memcpy(&x, &bits, sizeof x);
        return x;
    }
#endif
    (void)T_FREXP(x, &e);
    half = e >= 0 ? e / 2 : -((1 - e) / 2);
    return T_LDEXP(TR(1.0), -half);
}

/* Assemble the rows in knot order into a (zeroed) band; src[i] says which datum feeds row i:
 * 0..4 a waypoint, 5 v_start, 6 v_end, -1 zero. */
static void assemble(const trace_real *h, trace_real a[NS][BW], int src[NS])
{
    trace_real ip[NSEG][NC];
    int i, j, k, m, row;
    for (i = 0; i < NSEG; ++i) { /* h_i^-k */
        trace_real inv_h = TR(1.0) / h[i];
        ip[i][0] = TR(1.0);
        for (k = 1; k < 7; ++k) {
            ip[i][k] = ip[i][k - 1] * inv_h;
        }
    }
    for (k = 0; k < 4; ++k) { /* t1: position, velocity, acceleration, jerk of segment 0 */
        AB(a, k, k) = FALLING[k][k] * ip[0][k];
    }
    src[0] = 0;
    src[1] = 5;
    src[2] = src[3] = -1;
    for (m = 1; m < NSEG; ++m) {
        int prev = NC * (m - 1), next = NC * m;
        row = 4 + NC * (m - 1);
        for (j = 0; j < NC; ++j) { /* position at the end of segment m - 1 */
            AB(a, row, prev + j) = TR(1.0);
        }
        src[row] = m;
        for (k = 1; k <= 6; ++k) { /* continuity of the k-th derivative at knot m */
            for (j = k; j < NC; ++j) {
                AB(a, row + k, prev + j) = FALLING[k][j] * ip[m - 1][k];
            }
            AB(a, row + k, next + k) = -FALLING[k][k] * ip[m][k];
            src[row + k] = -1;
        }
        AB(a, row + 7, next) = TR(1.0); /* position at the start of segment m */
        src[row + 7] = m;
    }
    row = NS - 4; /* t5: position, velocity, acceleration, jerk of the last segment */
    for (k = 0; k < 4; ++k) {
        for (j = k; j < NC; ++j) {
            AB(a, row + k, NC * (NSEG - 1) + j) = FALLING[k][j] * ip[NSEG - 1][k];
        }
    }
    src[row] = NSEG;
    src[row + 1] = 6;
    src[row + 2] = src[row + 3] = -1;
}

int trace__minsnap(const trace_real *times, const trace_real *waypoints, int dim,
                   const trace_real *v_start, const trace_real *v_end, trace_real residual_tol,
                   trace_real *coefficients, trace_real *residual)
{
    /* KL zero rows and columns of padding: every loop below has a fixed trip count (the
     * compiler unrolls them), and the padding stays exactly zero. */
    trace_real h[NSEG], m[NS + KL][BW], a[NS + KL][BW], r[NS], cp[NS + 2 * KL];
    trace_real rb[NS + KL][TRACE_MAX_DIM], zp[KL + NS + KL + KU][TRACE_MAX_DIM], prow[KL + KU + 1];
    trace_real(*z)[TRACE_MAX_DIM] = zp + KL; /* z[-KL .. NS + KL + KU - 1] */
    trace_real resid = TR(0.0), m_norm = TR(0.0), z_max = TR(0.0), rb_max = TR(0.0), scale;
    trace_real *c = cp + KL; /* column factors, c[-KL .. NS + KL - 1] */
    trace_real line[NSEG][TRACE_MAX_DIM], dev[NSEG + 1][TRACE_MAX_DIM], line_v[TRACE_MAX_DIM];
    int src[NS];
    int i, j, k, d, o;
    for (i = 0; i < NSEG; ++i) {
        h[i] = times[i + 1] - times[i];
        if (!(h[i] > TR(0.0))) {
            return TRACE_ERR_NUMERIC;
        }
    }
    {
        trace_real h_min = h[0], h_max = h[0];
        for (i = 1; i < NSEG; ++i) {
            h_min = h[i] < h_min ? h[i] : h_min;
            h_max = h[i] > h_max ? h[i] : h_max;
        }
        if (!(h_max <= TRACE_MAX_DURATION_RATIO * h_min)) {
            return TRACE_ERR_NUMERIC;
        }
    }
    /* Float build: the interpolant is linear in the data, and the straight line
     * L(t) = w_0 + v_start (t - t_0) meets every condition with its own data; so solve for the
     * deviation from it (zero at the waypoints on the original path: all but P3) and add L
     * back. The ill-conditioned solve then sees metres of deviation instead of tens of metres
     * of position, which takes the float coefficients' error from ~1e-3 to ~1e-6 of their
     * size. In double the subtraction itself (rounding P3 - L(t3)) would cost more than it
     * saves (the solve is already at ~1e-11), so the double build solves the data as given
     * (TRACE_LINE = 0), as minsnap.py does. */
    for (d = 0; d < dim; ++d) {
        line_v[d] = TRACE_LINE ? v_start[d] : TR(0.0);
    }
    for (k = 0; k <= NSEG; ++k) {
        for (d = 0; d < dim; ++d) {
            trace_real l = TRACE_LINE ? waypoints[d] + v_start[d] * (times[k] - times[0])
                                      : TR(0.0);
            if (k < NSEG) {
                line[k][d] = l;
            }
            dev[k][d] = waypoints[k * TRACE_MAX_DIM + d] - l;
        }
    }
    memset(m, 0, sizeof m);
    memset(cp, 0, sizeof cp);
    memset(zp, 0, sizeof zp);
    memset(rb, 0, sizeof rb);
    assemble(h, m, src);
    /* One Ruiz sweep: rows, then columns, over the structural band (window offsets 0..2 KL). */
    for (i = 0; i < NS; ++i) {
        trace_real mx = TR(0.0);
        for (o = 0; o <= 2 * KL; ++o) {
            mx = T_FABS(m[i][o]) > mx ? T_FABS(m[i][o]) : mx;
        }
        r[i] = pow2_inv_sqrt(mx);
        for (o = 0; o <= 2 * KL; ++o) {
            m[i][o] *= r[i];
            j = i - KL + o;
            c[j] = T_FABS(m[i][o]) > c[j] ? T_FABS(m[i][o]) : c[j];
        }
    }
    for (j = 0; j < NS; ++j) {
        c[j] = pow2_inv_sqrt(c[j]);
    }
    /* m: the scaled matrix (kept for the residual); a: its factorization; z: the scaled
     * right-hand sides, then the solution (unused axes stay 0). */
    for (i = 0; i < NS; ++i) {
        trace_real row_sum = TR(0.0);
        for (o = 0; o <= 2 * KL; ++o) {
            m[i][o] *= c[i - KL + o];
            row_sum += T_FABS(m[i][o]);
        }
        m_norm = row_sum > m_norm ? row_sum : m_norm;
        for (d = 0; d < dim; ++d) {
            trace_real datum = src[i] < 0 ? TR(0.0)
                               : src[i] <= NSEG ? dev[src[i]][d]
                               : src[i] == 5 ? v_start[d] - line_v[d]
                                             : v_end[d] - line_v[d];
            rb[i][d] = z[i][d] = r[i] * datum;
            rb_max = T_FABS(rb[i][d]) > rb_max ? T_FABS(rb[i][d]) : rb_max;
        }
    }
    memcpy(a, m, sizeof a);
    /* Row k's window offset KL is column k; row k + s holds column k at offset KL - s. */
    for (k = 0; k < NS; ++k) {
        int p = 0, s;
        trace_real best = T_FABS(a[k][KL]), pivot;
        for (s = 1; s <= KL; ++s) {
            if (T_FABS(a[k + s][KL - s]) > best) {
                best = T_FABS(a[k + s][KL - s]);
                p = s;
            }
        }
        if (!(best > TR(0.0))) {
            return TRACE_ERR_NUMERIC;
        }
        if (p != 0) {
            for (o = 0; o <= KL + KU; ++o) {
                trace_real t = a[k][KL + o];
                a[k][KL + o] = a[k + p][KL - p + o];
                a[k + p][KL - p + o] = t;
            }
            for (d = 0; d < TRACE_MAX_DIM; ++d) {
                trace_real t = z[k][d];
                z[k][d] = z[k + p][d];
                z[k + p][d] = t;
            }
        }
        pivot = a[k][KL];
        for (o = 0; o <= KL + KU; ++o) { /* a private copy: the updates below vectorize */
            prow[o] = a[k][KL + o];
        }
        for (s = 1; s <= KL; ++s) {
            trace_real *row = &a[k + s][KL - s];
            trace_real l = row[0];
            if (l == TR(0.0)) {
                continue; /* structural zero, or padding */
            }
            l /= pivot;
            row[0] = TR(0.0);
            for (o = 1; o <= KL + KU; ++o) {
                row[o] -= l * prow[o];
            }
            z[k + s][0] -= l * z[k][0];
            z[k + s][1] -= l * z[k][1];
            z[k + s][2] -= l * z[k][2];
        }
    }
    /* Back substitution, the three axes at once (unused axes are zero throughout). */
    for (i = NS - 1; i >= 0; --i) {
        trace_real s0 = z[i][0], s1 = z[i][1], s2 = z[i][2];
        for (o = 1; o <= KL + KU; ++o) {
            trace_real aij = a[i][KL + o];
            s0 -= aij * z[i + o][0];
            s1 -= aij * z[i + o][1];
            s2 -= aij * z[i + o][2];
        }
        z[i][0] = s0 / a[i][KL];
        z[i][1] = s1 / a[i][KL];
        z[i][2] = s2 / a[i][KL];
        for (d = 0; d < TRACE_MAX_DIM; ++d) {
            z_max = T_FABS(z[i][d]) > z_max ? T_FABS(z[i][d]) : z_max;
        }
    }
    /* Relative residual of the scaled system, as minsnap._solve defines it. zp is z shifted
     * by KL rows so that the window of every row stays inside it. */
    for (i = 0; i < NS; ++i) {
        trace_real(*zw)[TRACE_MAX_DIM] = &zp[i];
        trace_real s0 = TR(0.0), s1 = TR(0.0), s2 = TR(0.0);
        for (o = 0; o <= 2 * KL; ++o) {
            trace_real mij = m[i][o];
            s0 += mij * zw[o][0];
            s1 += mij * zw[o][1];
            s2 += mij * zw[o][2];
        }
        s0 = T_FABS(s0 - rb[i][0]);
        s1 = T_FABS(s1 - rb[i][1]);
        s2 = T_FABS(s2 - rb[i][2]);
        s0 = s0 > s1 ? s0 : s1;
        s0 = s0 > s2 ? s0 : s2;
        resid = s0 > resid ? s0 : resid;
    }
    scale = m_norm * z_max + rb_max;
    *residual = scale > TR(0.0) ? resid / scale : resid;
    if (!(*residual <= residual_tol)) {
        return TRACE_ERR_NUMERIC;
    }
    for (i = 0; i < NS; ++i) {
        for (d = 0; d < TRACE_MAX_DIM; ++d) {
            coefficients[i * TRACE_MAX_DIM + d] = c[i] * z[i][d];
        }
    }
    for (i = 0; i < NSEG; ++i) { /* add the straight line back: alpha_0 = L(t_i), alpha_1 */
        for (d = 0; d < dim; ++d) {
            coefficients[(i * NC + 0) * TRACE_MAX_DIM + d] += line[i][d];
            coefficients[(i * NC + 1) * TRACE_MAX_DIM + d] += line_v[d] * h[i];
        }
    }
    return TRACE_OK;
}
