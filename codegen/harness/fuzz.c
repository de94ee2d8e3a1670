/*
 * fuzz.c - libFuzzer harness for the public API (docs/onboard.md "Fuzzing").
 *
 *   clang -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all \
 *         -I generated/include -I generated/src codegen/harness/fuzz.c generated/src/[all .c] -lm
 *
 * The input bytes are read as: one selector byte (state length, buffer size, batch size), then
 * up to 12 raw IEEE doubles for the two states, any bit pattern (NaN, inf, subnormals, huge).
 * Besides the sanitizers' checks, the harness aborts when an invariant of trace.h breaks: a
 * status outside the enum, a non-finite or out-of-range output of a decided call, or a
 * decision that is not reciprocal (swapping the UAVs must give the same status, unless one of
 * the two own-trajectory solves fails its check, and then the complementary role and the same
 * strategy, t2 and attribute bit for bit; for the bump BP also the same four parameters, the
 * opposite offset direction and the shares sigma and 1 - sigma).
 *
 * The strategies come from the library's models: build against a directory generated from
 * SC/DC/BP models (`python -m codegen --models DIR --out OUT`) to fuzz the BP decision too.
 */
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "trace.h"

static void check_at(int ok, int line)
{
    if (!ok) {
        fprintf(stderr, "fuzz.c:%d: invariant violated\n", line);
        abort();
    }
}
#define check(ok) check_at((ok), __LINE__)

static void check_decision(int status, const trace_decision *d)
{
    int i, j, k;
    check(status >= TRACE_ERR_NUMERIC && status <= TRACE_NO_TIME);
    if (status == TRACE_ERR_BUFFER || status == TRACE_ERR_NULL) {
        return; /* nothing written, by contract */
    }
    if (status < 0) {
        check(d->decided == 0 && d->strategy == TRACE_STRATEGY_NONE);
        return;
    }
    check(d->role == TRACE_ROLE_A || d->role == TRACE_ROLE_B);
    check(d->detection.conflict == 0 || d->detection.conflict == 1);
    check(d->detection.t_min_s >= 0 && isfinite(d->detection.d_min_m)
          ? 1 : !d->detection.conflict);
    if (!d->decided) {
        check(d->strategy == TRACE_STRATEGY_NONE);
        return;
    }
    check(status == TRACE_OK);
    check(d->strategy == TRACE_STRATEGY_SC || d->strategy == TRACE_STRATEGY_DC
          || d->strategy == TRACE_STRATEGY_BP);
    check(isfinite(d->t2_s) && d->t2_s > 0 && isfinite(d->attribute) && d->attribute >= 0);
    for (i = 0; i + 1 < TRACE_N_KNOTS; ++i) {
        /* The bump's last segment is empty when it ends at the horizon. */
        check(d->knot_times_s[i] < d->knot_times_s[i + 1]
              || (d->strategy == TRACE_STRATEGY_BP && i + 2 == TRACE_N_KNOTS
                  && d->knot_times_s[i] == d->knot_times_s[i + 1]));
    }
    if (d->strategy == TRACE_STRATEGY_BP) {
        trace_real n2 = 0;
        check(d->bump_params[2] == d->attribute && d->bump_params[3] >= 0
              && d->bump_params[3] <= 1);
        check(d->bump_own_share >= 0 && d->bump_own_share <= 1);
        for (k = 0; k < TRACE_MAX_DIM; ++k) {
            check(isfinite(d->bump_own_direction[k]) && isfinite(d->bump_own_offset_m[k]));
            n2 += d->bump_own_direction[k] * d->bump_own_direction[k];
        }
        check(n2 <= 1 + 8 * (sizeof(trace_real) == sizeof(float) ? FLT_EPSILON : DBL_EPSILON));
        check(d->bump_own_direction[2] == 0);
    } else {
        for (k = 0; k < TRACE_BUMP_N_PARAMS; ++k) {
            check(d->bump_params[k] == 0);
        }
    }
    for (i = 0; i < TRACE_N_SEGMENTS; ++i) {
        for (j = 0; j < TRACE_N_COEF; ++j) {
            for (k = 0; k < TRACE_MAX_DIM; ++k) {
                check(isfinite(d->coefficients[i][j][k]));
            }
        }
    }
}

/* A double as trace_real without the undefined behaviour of casting beyond FLT_MAX. */
static trace_real to_real(double x)
{
#ifdef TRACE_FLOAT
    if (x > FLT_MAX) {
        return HUGE_VALF;
    }
    if (x < -FLT_MAX) {
        return -HUGE_VALF;
    }
#endif
    return (trace_real)x;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    trace_real own[6] = {0, 0, 0, 0, 0, 0}, other[6] = {0, 0, 0, 0, 0, 0};
    trace_real batch_own[12], batch_other[12];
    trace_decision d1, d2, batch[2];
    trace_detection det;
    double raw[12];
    int s1, s2, statuses[2];
    size_t state_len, k, n_raw;
    uint8_t sel;
    if (size < 1) {
        return 0;
    }
    sel = data[0];
    memset(raw, 0, sizeof raw);
    n_raw = (size - 1) / sizeof(double);
    if (n_raw > 12) {
        n_raw = 12;
    }
    memcpy(raw, data + 1, n_raw * sizeof(double));
    state_len = (sel & 3) == 0 ? 4 : (sel & 3) == 1 ? 6 : (sel & 3) == 2 ? 4 : (size_t)(sel >> 4);
    for (k = 0; k < 6; ++k) {
        own[k] = to_real(raw[k]);
        other[k] = to_real(raw[6 + k]);
    }
    if (sel & 4) { /* keep speeds plausible so that deeper code is reached more often */
        for (k = 0; k < 6; ++k) {
            if (isfinite(own[k])) {
                own[k] = (trace_real)fmod((double)own[k], k % 3 == 2 || k >= 2 ? 8.0 : 60.0);
            }
            if (isfinite(other[k])) {
                other[k] = (trace_real)fmod((double)other[k], k >= 2 ? 8.0 : 60.0);
            }
        }
    }
    memset(&d1, 0xA5, sizeof d1);
    memset(&d2, 0x5A, sizeof d2);
    s1 = trace_decide(own, other, state_len, &d1, (sel & 8) ? sizeof d1 - 1 : sizeof d1);
    check_decision(s1, &d1);
    if (sel & 8) {
        check(s1 == TRACE_ERR_BUFFER);
    }
    s2 = trace_decide(other, own, state_len, &d2, sizeof d2);
    if (!(sel & 8)) {
        check_decision(s2, &d2);
        /* Each UAV solves its own trajectory: one solve may fail its check (a UAV crawling at
         * 1e-8 m/s in the float build) while the other's passes; otherwise the same status. */
        check(s1 == s2 || s1 == TRACE_ERR_NUMERIC || s2 == TRACE_ERR_NUMERIC);
        if (s1 >= 0 && s2 >= 0) {
            check(d1.role != d2.role && d1.decided == d2.decided);
            check(d1.strategy == d2.strategy);
            check(memcmp(&d1.t2_s, &d2.t2_s, sizeof d1.t2_s) == 0);
            check(memcmp(&d1.attribute, &d2.attribute, sizeof d1.attribute) == 0);
            check(memcmp(&d1.detection.t_col_s, &d2.detection.t_col_s, sizeof(trace_real))
                  == 0);
            if (d1.decided && d1.strategy == TRACE_STRATEGY_BP) {
                trace_real sigma = d1.bump_params[3], rest = 1 - d1.bump_params[3];
                check(memcmp(d1.bump_params, d2.bump_params, sizeof d1.bump_params) == 0);
                for (k = 0; k < TRACE_MAX_DIM; ++k) {
                    check(d1.bump_own_direction[k] == -d2.bump_own_direction[k]);
                }
                check((d1.bump_own_share == sigma && d2.bump_own_share == rest)
                      || (d1.bump_own_share == rest && d2.bump_own_share == sigma));
            }
        }
    }
    (void)trace_detect(own, other, state_len, &det);
    (void)trace_detect(NULL, other, state_len, &det);
    (void)trace_decide(own, NULL, state_len, &d1, sizeof d1);
    if (state_len <= 6) {
        memcpy(batch_own, own, sizeof own);
        memcpy(batch_own + 6, other, sizeof other);
        memcpy(batch_other, other, sizeof other);
        memcpy(batch_other + 6, own, sizeof own);
        (void)trace_decide_batch(batch_own, batch_other, state_len == 6 ? 2 : 1, state_len,
                                 batch, 2, statuses, 2);
    }
    return 0;
}
