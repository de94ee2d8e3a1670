/*
 * trace_models.c - the model inputs (trace_ocp/learn/features.py) and the evaluators of the
 * exported model families (dense MLPs, tree ensembles, kernel models, linear models,
 * constants), each following scikit-learn's predict arithmetic.
 */
#include <float.h>
#include <string.h>

#include "trace_internal.h"

/* learn.features.pair_features for one designated pair (UAV-A first); horizontal components
 * only. Same operations in the same order as the numpy code, no fused multiply-add.
 * paper (8): p_A, v_A, p_B, v_B. relative (13): B in A's heading frame (r_e, r_n, vb_e, vb_n),
 * s_A, s_B, approach angle, closing speed, miss distance, s_min, s_max, s_min / s_max,
 * min(s_min, V_max - s_max). relative_tcol (14): relative, then t_col_s (the decision's
 * predicted time to collision, its pivot t3). */
int trace__features(int kind, const trace_real *sa, const trace_real *sb, int dim,
                    trace_real v_max_mps, trace_real t_col_s, trace_real *out)
{
    trace_real pax = sa[0], pay = sa[1], vax = sa[dim], vay = sa[dim + 1];
    trace_real pbx = sb[0], pby = sb[1], vbx = sb[dim], vby = sb[dim + 1];
    if (kind == TRACE_FEATURES_PAPER) {
        out[0] = pax;
        out[1] = pay;
        out[2] = vax;
        out[3] = vay;
        out[4] = pbx;
        out[5] = pby;
        out[6] = vbx;
        out[7] = vby;
        return TRACE_OK;
    } else {
        trace_real s_a = T_SQRT(vax * vax + vay * vay), ex, ey, rx, ry, wx, wy, s_rel, s_b;
        trace_real s_min, s_max;
        if (s_a == TR(0.0)) {
            return TRACE_ERR_SPEED; /* UAV-A has no horizontal heading */
        }
        ex = vax / s_a;
        ey = vay / s_a;
        rx = pbx - pax;
        ry = pby - pay;
        wx = vax - vbx;
        wy = vay - vby;
        s_rel = T_SQRT(wx * wx + wy * wy);
        out[0] = rx * ex + ry * ey;
        out[1] = ry * ex - rx * ey;
        out[2] = vbx * ex + vby * ey;
        out[3] = vby * ex - vbx * ey;
        out[4] = s_a;
        s_b = T_SQRT(vbx * vbx + vby * vby);
        s_min = s_a < s_b ? s_a : s_b; /* np.minimum / np.maximum (no NaN here) */
        s_max = s_a > s_b ? s_a : s_b;
        out[5] = s_b;
#ifdef TRACE_FLOAT
        out[6] = atan2f(fabsf(vax * vby - vay * vbx), vax * vbx + vay * vby);
#else
        out[6] = atan2(fabs(vax * vby - vay * vbx), vax * vbx + vay * vby);
#endif
        out[7] = s_rel;
        out[8] = s_rel > TR(0.0) ? T_FABS(rx * wy - ry * wx) / s_rel : TR(0.0);
        out[9] = s_min;
        out[10] = s_max;
        out[11] = s_min / s_max; /* s_max >= s_A > 0 */
        out[12] = s_min < v_max_mps - s_max ? s_min : v_max_mps - s_max;
        if (kind == TRACE_FEATURES_RELATIVE_TCOL) {
            out[13] = t_col_s;
        }
        return TRACE_OK;
    }
}

/* tanh without libm, in a form the compiler vectorizes over a layer (libm's tanh, 64 calls,
 * took half of the decision's time). Below |x| = 0.625 Cephes' approximation (S. Moshier):
 * x + x^3 P(x^2) / Q(x^2) in double (relative error 8e-19), x + x^3 P(x^2) in float (4e-9);
 * above, 1 - 2 / (e^{2|x|} + 1) with e^y = 2^k e^r, k = round(y / ln 2), |r| <= ln 2 / 2:
 * e^r by its Taylor polynomial (degree 13 in double, error 4e-18; degree 7 in float, 5e-9),
 * 2^k from the exponent bits; beyond |x| = 19.5 (double) or 9.5 (float), where tanh rounds
 * to 1, the result is +-1 (and the large branch's garbage for |x| > 354 is never used). NaN
 * propagates, the sign of zero is kept. Measured against long double tanhl on 2e7 points:
 * within 1.3 ulp (libm's tanh: 2.2 ulp), never more than 2 ulp from libm (docs/onboard.md).
 * Needs IEEE arithmetic rounding to nearest in the precision of trace_real (FLT_EVAL_METHOD
 * 0). */
#ifdef TRACE_FLOAT
#define TRACE_TANH_ONE 9.5f
static float tanh_small(float x)
{
    float s = x * x;
    return ((((-5.70498872745e-3f * s + 2.06390887954e-2f) * s - 5.37397155531e-2f) * s
             + 1.33314422036e-1f) * s - 3.33332819422e-1f) * s * x + x;
}

static float tanh_large(float ax)
{
    const float shifter = 12582912.0f; /* 1.5 2^23: adding it rounds to an integer */
    float y = 2.0f * ax, t = y * 1.44269504088896341f + shifter, k, r, p, scale;
    uint32_t bits;
    memcpy(&bits, &t, sizeof bits); /* k in the low mantissa bits */
    k = t - shifter;
    r = (y - k * 6.93145751953125e-1f) - k * 1.42860676533018704e-6f;
    p = 1.0f + r * (1.0f + r * (0.5f + r * (1.66666667e-1f + r * (4.16666667e-2f
        + r * (8.33333333e-3f + r * (1.38888889e-3f + r * 1.98412698e-4f))))));
    bits = (bits + 127u) << 23; /* 2^k */
    memcpy(&scale, &bits, sizeof scale);
    return 1.0f - 2.0f / (p * scale + 1.0f);
}
#else
#define TRACE_TANH_ONE 19.5
static double tanh_small(double x)
{
    double s = x * x;
    return x + x * s * (((-9.64399179425052238628e-1 * s - 9.92877231001918586564e1) * s
                         - 1.61468768441708447952e3)
                        / (((s + 1.12811678491632931402e2) * s + 2.23548839060100448583e3) * s
                           + 4.84406305325125486048e3));
}

static double tanh_large(double ax)
{
    const double shifter = 6755399441055744.0; /* 1.5 2^52: adding it rounds to an integer */
    double y = 2.0 * ax, t = y * 1.44269504088896340736 + shifter, k, r, p, scale;
    uint64_t bits;
    memcpy(&bits, &t, sizeof bits); /* k in the low mantissa bits */
    k = t - shifter;
    r = (y - k * 6.93147180369123816490e-1) - k * 1.90821492927058770002e-10;
    p = 1.0 + r * (1.0 + r * (0.5 + r * (1.66666666666666666667e-1
        + r * (4.16666666666666666667e-2 + r * (8.33333333333333333333e-3
        + r * (1.38888888888888888889e-3 + r * (1.98412698412698412698e-4
        + r * (2.48015873015873015873e-5 + r * (2.75573192239858906526e-6
        + r * (2.75573192239858906526e-7 + r * (2.50521083854417187751e-8
        + r * (2.08767569878680989792e-9 + r * 1.60590438368216145994e-10))))))))))));
    bits = (bits + 1023u) << 52; /* 2^k */
    memcpy(&scale, &bits, sizeof scale);
    return 1.0 - 2.0 / (p * scale + 1.0);
}
#endif

/* tanh(x) from the two branches above. */
static trace_real tanh_pick(trace_real x, trace_real small, trace_real large)
{
    trace_real ax = T_FABS(x);
    small = x == TR(0.0) ? x : small; /* the sign of zero */
    large = ax > TRACE_TANH_ONE ? TR(1.0) : large;
    return ax < TR(0.625) ? small : (x < TR(0.0) ? -large : large);
}

/* The MLP's loops over a layer's outputs run by blocks of TRACE_MLP_BLOCK outputs with a loop
 * of that fixed trip count inside, so that GCC's -O2 vectorizes them as -O3 does: -O2
 * vectorizes only loops that need no scalar remainder (its "very cheap" cost model), and the
 * loops over n outputs stayed scalar there, the ReLU and the tanh's choice data-dependent
 * branches (-O2 took 2.2 times -O3's time per decision; docs/onboard.md). Sixteen outputs are
 * four 128-bit vectors of floats, eight of doubles. For the activations, a layer's outputs are
 * padded with zeros to whole blocks (TRACE_MAX_HIDDEN is a multiple of the block); the sums
 * take the outputs beyond the blocks one by one (mlp_layer). */
#define TRACE_MLP_BLOCK 16
/* C99 has no static_assert: an array of negative size if the padding could overflow. */
typedef char trace_mlp_block_divides_max_hidden[TRACE_MAX_HIDDEN % TRACE_MLP_BLOCK == 0 ? 1
                                                                                         : -1];

/* x[0 .. n) = tanh(x), n a multiple of TRACE_MLP_BLOCK: per block three loops (the large
 * branch, the small branch, the choice), each of which the compiler vectorizes: in one loop it
 * would turn the choice between two divisions into branches. */
static void tanh_blocks(trace_real *x, int n)
{
    trace_real small[TRACE_MLP_BLOCK], large[TRACE_MLP_BLOCK];
    int c0, i;
    for (c0 = 0; c0 < n; c0 += TRACE_MLP_BLOCK) {
        trace_real *xb = x + c0;
        for (i = 0; i < TRACE_MLP_BLOCK; ++i) {
            large[i] = tanh_large(T_FABS(xb[i]));
        }
        for (i = 0; i < TRACE_MLP_BLOCK; ++i) {
            small[i] = tanh_small(xb[i]);
        }
        for (i = 0; i < TRACE_MLP_BLOCK; ++i) {
            xb[i] = tanh_pick(xb[i], small[i], large[i]);
        }
    }
}

/* x[0 .. n) = max(x, 0) as x > 0 ? x : 0 (NaN and -0 give +0), n a multiple of the block. */
static void relu_blocks(trace_real *x, int n)
{
    int c0, i;
    for (c0 = 0; c0 < n; c0 += TRACE_MLP_BLOCK) {
        trace_real *xb = x + c0;
        for (i = 0; i < TRACE_MLP_BLOCK; ++i) {
            xb[i] = xb[i] > TR(0.0) ? xb[i] : TR(0.0);
        }
    }
}

/* The logistic function (scipy.special.expit), written so that exp never overflows. */
static trace_real expit(trace_real x)
{
    if (x >= TR(0.0)) {
        return TR(1.0) / (TR(1.0) + T_EXP(-x));
    } else {
        trace_real e = T_EXP(x);
        return e / (TR(1.0) + e);
    }
}

/* One pass over the outputs for a group of inputs: the blocks, then the outputs beyond them one
 * by one, each output updated by TERM(i) (its next terms in input order). */
#define TRACE_MLP_PASS(TERM)                                                  \
    do {                                                                      \
        for (i0 = 0; i0 < n_blocks; i0 += TRACE_MLP_BLOCK) {                  \
            for (i = i0; i < i0 + TRACE_MLP_BLOCK; ++i) {                     \
                TERM(i);                                                      \
            }                                                                 \
        }                                                                     \
        for (i = n_blocks; i < n_out; ++i) {                                  \
            TERM(i);                                                          \
        }                                                                     \
    } while (0)
#define TRACE_MAC8(i)                                                                   \
    acc[i] = (((((((acc[i] + a0 * w0[i]) + a1 * w1[i]) + a2 * w2[i]) + a3 * w3[i])     \
                + a4 * w4[i]) + a5 * w5[i]) + a6 * w6[i]) + a7 * w7[i]
#define TRACE_MAC1(i) acc[i] += a0 * w0[i]

/* acc = in . W for one dense layer, W stored n_in x n_out (scikit-learn's coefs_); every
 * output sums its terms in input order from 0. Eight inputs per pass over the outputs, then
 * one, so that each sum is loaded and stored once per eight terms; each pass runs over blocks
 * of TRACE_MLP_BLOCK outputs (above), then single outputs. A layer narrower than a block (the
 * 3-unit layers, the output layers) is a dot product per output. */
static void mlp_layer(const trace_real *restrict in, const trace_real *restrict weights,
                      int n_in, int n_out, trace_real *restrict acc)
{
    const int n_blocks = n_out - n_out % TRACE_MLP_BLOCK;
    int i, i0, j = 0;
    if (n_out < TRACE_MLP_BLOCK) {
        for (i = 0; i < n_out; ++i) {
            trace_real s = TR(0.0);
            for (j = 0; j < n_in; ++j) {
                s += in[j] * weights[(size_t)j * (size_t)n_out + (size_t)i];
            }
            acc[i] = s;
        }
        return;
    }
    for (i = 0; i < n_out; ++i) {
        acc[i] = TR(0.0);
    }
    for (; j + 8 <= n_in; j += 8) {
        const trace_real a0 = in[j], a1 = in[j + 1], a2 = in[j + 2], a3 = in[j + 3];
        const trace_real a4 = in[j + 4], a5 = in[j + 5], a6 = in[j + 6], a7 = in[j + 7];
        const trace_real *w0 = weights + (size_t)j * (size_t)n_out, *w1 = w0 + n_out;
        const trace_real *w2 = w1 + n_out, *w3 = w2 + n_out, *w4 = w3 + n_out;
        const trace_real *w5 = w4 + n_out, *w6 = w5 + n_out, *w7 = w6 + n_out;
        TRACE_MLP_PASS(TRACE_MAC8);
    }
    for (; j < n_in; ++j) {
        const trace_real a0 = in[j], *w0 = weights + (size_t)j * (size_t)n_out;
        TRACE_MLP_PASS(TRACE_MAC1);
    }
}

/* neural_network._base.inplace_softmax of n values in place: exp(x - max) / their sum. */
static void softmax(trace_real *x, int n)
{
    trace_real top = x[0], sum = TR(0.0);
    int i;
    for (i = 1; i < n; ++i) {
        top = x[i] > top ? x[i] : top;
    }
    for (i = 0; i < n; ++i) {
        x[i] = T_EXP(x[i] - top);
    }
    for (i = 0; i < n; ++i) {
        sum += x[i];
    }
    for (i = 0; i < n; ++i) {
        x[i] /= sum;
    }
}

/* x = activation(x) over a layer's n outputs, padded to n_padded (a multiple of the block)
 * for the activations that run by blocks. */
static void mlp_activate(int activation, trace_real *x, int n, int n_padded)
{
    int i;
    switch (activation) {
    case TRACE_ACT_RELU:
        relu_blocks(x, n_padded);
        break;
    case TRACE_ACT_TANH:
        tanh_blocks(x, n_padded);
        break;
    case TRACE_ACT_SOFTMAX:
        softmax(x, n);
        break;
    case TRACE_ACT_LOGISTIC:
        for (i = 0; i < n; ++i) {
            x[i] = expit(x[i]);
        }
        break;
    default: /* TRACE_ACT_IDENTITY */
        break;
    }
}

/* out = acc + bias over n outputs, by blocks (above), then one by one. */
static void add_bias(const trace_real *restrict acc, const trace_real *restrict bias, int n,
                     trace_real *restrict out)
{
    const int n_blocks = n - n % TRACE_MLP_BLOCK;
    int i, i0;
    for (i0 = 0; i0 < n_blocks; i0 += TRACE_MLP_BLOCK) {
        for (i = i0; i < i0 + TRACE_MLP_BLOCK; ++i) {
            out[i] = acc[i] + bias[i];
        }
    }
    for (i = n_blocks; i < n; ++i) {
        out[i] = acc[i] + bias[i];
    }
}

static void mlp_eval(const trace_mlp *net, const trace_real *x, trace_real *y)
{
    /* A layer's input is no longer needed once its sums are in acc: one buffer suffices. */
    trace_real buf[TRACE_MAX_HIDDEN], acc[TRACE_MAX_HIDDEN];
    const trace_real *in = x;
    int l, i, n = 0;
    for (l = 0; l < net->n_layers; ++l) {
        const trace_layer *layer = &net->layers[l];
        int n_padded;
        n = layer->n_out;
        n_padded = (n + TRACE_MLP_BLOCK - 1) / TRACE_MLP_BLOCK * TRACE_MLP_BLOCK;
        mlp_layer(in, layer->weights, layer->n_in, n, acc);
        add_bias(acc, layer->bias, n, buf);
        for (i = n; i < n_padded; ++i) {
            buf[i] = TR(0.0); /* the padding: tanh(0) and max(0, 0) are 0 */
        }
        mlp_activate(layer->activation, buf, n, n_padded);
        in = buf;
    }
    for (i = 0; i < n; ++i) {
        y[i] = buf[i];
    }
}

/* x rounded to float32 as numpy's astype does, without the undefined behaviour of a C cast
 * of a value beyond FLT_MAX (it becomes +-inf, which compares like numpy's rounding). */
static float to_float32(trace_real x)
{
    if (x > (trace_real)FLT_MAX) {
        return HUGE_VALF;
    }
    if (x < -(trace_real)FLT_MAX) {
        return -HUGE_VALF;
    }
    return (float)x;
}

static void trees_eval(const trace_trees *t, const trace_real *x, trace_real *y)
{
    int k, v;
    for (v = 0; v < t->n_values; ++v) {
        y[v] = t->init != NULL ? t->init[v] : TR(0.0);
    }
    for (k = 0; k < t->n_trees; ++k) {
        const int32_t base = t->tree_start[k];
        const uint8_t *map = t->tree_features != NULL
                                 ? t->tree_features + (size_t)k * (size_t)t->n_tree_features
                                 : NULL;
        int32_t node = base;
        const trace_real *leaf;
        while (t->feature[node] >= 0) {
            int f = t->feature[node];
            /* scikit-learn casts the inputs to float32 before the comparison. */
            float xf = to_float32(x[map != NULL ? map[f] : f]);
            node = base + (xf <= t->threshold[node] ? t->left[node] : t->right[node]);
        }
        leaf = t->values + (size_t)t->left[node] * (size_t)t->n_values;
        for (v = 0; v < t->n_values; ++v) {
            y[v] += t->scale * leaf[v];
        }
    }
    if (t->average) {
        for (v = 0; v < t->n_values; ++v) {
            y[v] /= (trace_real)t->n_trees;
        }
    }
}

static trace_real kernel_value(const trace_kernel_term *term, const trace_real *xs,
                               const trace_real *x, const trace_real *sv, const trace_real *raw,
                               int n_in)
{
    trace_real d2 = TR(0.0), d, k;
    int j;
    switch (term->kind) {
    case TRACE_KERNEL_CONSTANT:
        return term->amplitude;
    case TRACE_KERNEL_DOT:
        for (j = 0; j < n_in; ++j) {
            d2 += x[j] * raw[j];
        }
        return term->amplitude * (d2 + term->sigma0_sq);
    default:
        break;
    }
    for (j = 0; j < n_in; ++j) {
        trace_real diff = xs[j] - sv[j];
        d2 += diff * diff;
    }
    switch (term->kind) {
    case TRACE_KERNEL_RBF:
        return term->amplitude * T_EXP(TR(-0.5) * d2);
    case TRACE_KERNEL_MATERN05:
        return term->amplitude * T_EXP(-T_SQRT(d2));
    case TRACE_KERNEL_MATERN15:
        d = T_SQRT(d2) * T_SQRT(TR(3.0));
        return term->amplitude * ((TR(1.0) + d) * T_EXP(-d));
    default: /* TRACE_KERNEL_MATERN25 */
        d = T_SQRT(d2) * T_SQRT(TR(5.0));
        k = TR(1.0) + d + d * d / TR(3.0);
        return term->amplitude * (k * T_EXP(-d));
    }
}

static trace_real kernel_eval(const trace_kernel *kr, const trace_real *x, int n_in)
{
    trace_real xs[TRACE_MAX_KERNEL_TERMS][TRACE_MAX_FEATURES];
    trace_real acc = TR(0.0);
    int i, t, j;
    for (t = 0; t < kr->n_terms; ++t) {
        const trace_real *ls = kr->terms[t].length_scale;
        for (j = 0; j < n_in; ++j) {
            xs[t][j] = ls != NULL ? x[j] / ls[j] : x[j];
        }
    }
    for (i = 0; i < kr->n_support; ++i) {
        trace_real k = TR(0.0);
        for (t = 0; t < kr->n_terms; ++t) {
            const trace_kernel_term *term = &kr->terms[t];
            const trace_real *sv = term->support != NULL
                                       ? term->support + (size_t)i * (size_t)n_in : NULL;
            const trace_real *raw = kr->raw_support != NULL
                                        ? kr->raw_support + (size_t)i * (size_t)n_in : NULL;
            k += kernel_value(term, xs[t], x, sv, raw, n_in);
        }
        acc += k * kr->alpha[i];
    }
    return acc;
}

void trace__model_eval(const trace_model *m, const trace_real *x_raw, trace_real *y)
{
    trace_real x[TRACE_MAX_FEATURES];
    int j;
    if (m->in_offset != NULL) {
        for (j = 0; j < m->n_in; ++j) {
            x[j] = (x_raw[j] - m->in_offset[j]) / m->in_scale[j];
        }
    } else {
        for (j = 0; j < m->n_in; ++j) {
            x[j] = x_raw[j];
        }
    }
    switch (m->kind) {
    case TRACE_MODEL_CONSTANT:
        y[0] = m->constant;
        break;
    case TRACE_MODEL_LINEAR: {
        trace_real s = TR(0.0);
        for (j = 0; j < m->n_in; ++j) {
            s += x[j] * m->linear_w[j];
        }
        y[0] = s + m->linear_b;
        break;
    }
    case TRACE_MODEL_MLP:
        mlp_eval(m->mlp, x, y);
        break;
    case TRACE_MODEL_TREES:
        trees_eval(m->trees, x, y);
        break;
    default: /* TRACE_MODEL_KERNEL */
        y[0] = kernel_eval(m->kernel, x, m->n_in);
        break;
    }
    if (m->rule == TRACE_RULE_NONE) {
        y[0] = y[0] * m->out_scale + m->out_offset;
    }
}

/* numpy's argmax: the first largest of n values. */
static int argmax(const trace_real *y, int n)
{
    int i, best = 0;
    for (i = 1; i < n; ++i) {
        best = y[i] > y[best] ? i : best;
    }
    return best;
}

int trace__model_class_index(const trace_model *m, const trace_real *x, trace_real *proba)
{
    trace_real y[TRACE_MAX_CLASSES] = {TR(0.0), TR(0.0), TR(0.0), TR(0.0)}, p1;
    int index1, k;
    trace__model_eval(m, x, y);
    switch (m->rule) {
    case TRACE_RULE_ARGMAX:
    case TRACE_RULE_ARGMAX_LOGIT:
        index1 = argmax(y, m->n_out);
        if (m->rule == TRACE_RULE_ARGMAX_LOGIT) {
            softmax(y, m->n_out);
        }
        for (k = 0; k < m->n_out; ++k) {
            proba[k] = y[k];
        }
        return index1;
    case TRACE_RULE_GT_ZERO:
        index1 = y[0] > TR(0.0);
        p1 = expit(y[0]);
        break;
    case TRACE_RULE_GE_ZERO:
        index1 = y[0] >= TR(0.0);
        p1 = expit(y[0]);
        break;
    case TRACE_RULE_ARGMAX2:
        index1 = y[1] > y[0];
        p1 = y[1];
        break;
    default: /* TRACE_RULE_GT_HALF */
        index1 = y[0] > TR(0.5);
        p1 = y[0];
        break;
    }
    proba[0] = m->rule == TRACE_RULE_ARGMAX2 ? y[0] : TR(1.0) - p1;
    proba[1] = p1;
    return index1;
}

int trace__model_class(const trace_model *m, const trace_real *x, trace_real *p_dc)
{
    trace_real proba[TRACE_MAX_CLASSES];
    int index1 = trace__model_class_index(m, x, proba);
    *p_dc = proba[m->class1_is_dc ? 1 : 0];
    return m->class1_is_dc ? index1 : !index1;
}
