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
 * opposite offset direction and the shares sigma and 1 - sigma; for the altitude change AC
 * 3-D decisions and the opposite signed psi, A climbing and B descending).
 *
 * The strategies come from the library's models: build against a directory generated from
 * SC/DC/BP models (`python -m codegen --models DIR --out OUT`) to fuzz the BP decision too, or
 * from SC/DC/AC models (e.g. trace_ocp/learn/models-ac-tcol) for AC.
 *
 * The loop in flight (trace_loop.c): the two states are also two mission paths, each UAV's
 * loop stepped LOOP_SAMPLES times at 10 Hz seeing the other on its reference, exactly or with
 * noise from the bytes after the states (and, by a selector bit, noisy settings or a NaN
 * observation; a library that can choose AC refuses planar paths, and its loops then fly
 * the states lifted to z = 0). Invariants: every status in the enum, a refused step leaves
 * the state as it was, outputs in range, references finite; with exact views both UAVs take
 * their first decision at the same sample with the same strategy, t2 and attribute bit for
 * bit (both see the same pair).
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
          || d->strategy == TRACE_STRATEGY_AC || d->strategy == TRACE_STRATEGY_BP);
    check(d->dim == 2 || d->dim == 3);
    if (d->strategy == TRACE_STRATEGY_AC) { /* 3-D, +psi for A, -psi for B (eq. 28) */
        check(d->dim == 3);
        check(d->own_attribute == (d->role == TRACE_ROLE_A ? d->attribute : -d->attribute));
    }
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

/* Samples per loop run: past a decision and its plan check, short enough to fuzz fast. */
#define LOOP_SAMPLES 6
#define LOOP_RATE_HZ 10.0

static void check_loop_output(int status, const trace_loop_output *o)
{
    check(status == TRACE_OK || status == TRACE_ERR_NONFINITE);
    if (status != TRACE_OK) {
        return;
    }
    check(o->events >= 0 && o->events < 32);
    check(o->mode == TRACE_LOOP_CRUISE || o->mode == TRACE_LOOP_MANEUVER);
    check(o->status >= TRACE_ERR_SETTINGS && o->status <= TRACE_NO_TIME);
    check(o->mode == TRACE_LOOP_MANEUVER ? o->strategy == TRACE_STRATEGY_SC
          || o->strategy == TRACE_STRATEGY_DC || o->strategy == TRACE_STRATEGY_AC
          || o->strategy == TRACE_STRATEGY_BP
          : o->strategy == TRACE_STRATEGY_NONE);
    check(o->count >= 1 && o->count <= TRACE_LOOP_MAX_WINDOW);
    if (o->events & (TRACE_EVENT_DECIDE | TRACE_EVENT_SWITCH)) {
        check(o->reference_changed && isfinite(o->t2_s) && isfinite(o->attribute)
              && o->repair_scale >= 1);
    }
    if (o->events & TRACE_EVENT_ESCAPE) {
        check(o->reference_changed && isfinite(o->escape_offset_m)
              && o->escape_t_peak_s > 0);
    }
}

static void check_reference(const trace_loop_state *s, trace_real t)
{
    trace_real pos[3], vel[3], acc[3];
    int k;
    check(trace_loop_reference(s, t, 1, pos, vel, acc) == TRACE_OK);
    for (k = 0; k < 3; ++k) {
        check(isfinite(pos[k]) && isfinite(vel[k]) && isfinite(acc[k]));
    }
}

/* Two loops on the paths own and other, each seeing the other's reference (module comment). */
static void fuzz_loop(uint8_t sel, const trace_real *own, const trace_real *other,
                      size_t state_len, const uint8_t *noise, size_t n_noise)
{
    trace_loop_settings settings;
    trace_loop_state loops[2], before;
    trace_loop_output out[2];
    const trace_real *paths[2];
    trace_real lifted[2][6], first_t2[2] = {0, 0}, first_attr[2] = {0, 0};
    int status[2], first_at[2] = {-1, -1}, first_strategy[2] = {0, 0}, u, j, k, refused = 0;
    size_t used = 0;
    paths[0] = own;
    paths[1] = other;
    trace_loop_default_settings(&settings);
    if (sel & 16) {
        settings.sigma_position_m = (trace_real)0.1;
        settings.sigma_velocity_mps = (trace_real)0.1;
    }
    if (sel & 32) { /* a setting from the bytes: any value, checked by trace_loop_init */
        settings.window_samples = n_noise > 0 ? (int)noise[0] - 100 : 0;
        settings.look_ahead_s = n_noise > 1 ? (trace_real)noise[1] : (trace_real)0;
    }
    if (state_len == 4
        && trace_loop_init(&loops[0], sizeof loops[0], &settings, own, 4) == TRACE_ERR_DIM) {
        /* An AC library's loops fly 3-D paths: the planar states at z = 0. */
        for (u = 0; u < 2; ++u) {
            lifted[u][0] = paths[u][0];
            lifted[u][1] = paths[u][1];
            lifted[u][2] = 0;
            lifted[u][3] = paths[u][2];
            lifted[u][4] = paths[u][3];
            lifted[u][5] = 0;
            paths[u] = lifted[u];
        }
        own = lifted[0];
        state_len = 6;
    }
    for (u = 0; u < 2; ++u) {
        status[u] = trace_loop_init(&loops[u], sizeof loops[u], &settings, paths[u], state_len);
        check(status[u] <= TRACE_OK && status[u] >= TRACE_ERR_SETTINGS);
        check(status[u] != TRACE_ERR_BUFFER && status[u] != TRACE_ERR_NULL);
        if (status[u] != TRACE_OK) {
            return;
        }
    }
    check(trace_loop_init(&loops[0], sizeof loops[0] - 1, &settings, own, state_len)
          == TRACE_ERR_BUFFER);
    check(trace_loop_init(&loops[0], sizeof loops[0], &settings, own, state_len) == TRACE_OK);
    for (j = 0; j < LOOP_SAMPLES; ++j) {
        trace_real t = (trace_real)((double)j / LOOP_RATE_HZ), obs[2][6], acc[3];
        for (u = 0; u < 2; ++u) {
            check(trace_loop_reference(&loops[1 - u], t, 1, obs[u], obs[u] + 3, acc)
                  == TRACE_OK);
            for (k = 0; k < 6 && (sel & 16); ++k) { /* noise: the bytes as small offsets */
                obs[u][k] += (trace_real)((int)(used < n_noise ? noise[used++] : 0) - 128)
                    / (trace_real)640;
            }
        }
        if ((sel & 64) && j == LOOP_SAMPLES / 2) { /* a refused step changes nothing */
            trace_real bad[6];
            memcpy(bad, obs[0], sizeof bad);
            bad[j % 6] = (trace_real)NAN;
            before = loops[0];
            check(trace_loop_step(&loops[0], t, bad, &out[0]) == TRACE_ERR_NONFINITE);
            check(memcmp(&before, &loops[0], sizeof before) == 0);
        }
        for (u = 0; u < 2; ++u) {
            int st = trace_loop_step(&loops[u], t, obs[u], &out[u]);
            check_loop_output(st, &out[u]);
            if (st != TRACE_OK) {
                continue;
            }
            check_reference(&loops[u], t);
            /* Each UAV solves its own trajectory: one solve may fail alone (see above). */
            refused = refused || out[u].status < 0;
            if (first_at[u] < 0 && (out[u].events & TRACE_EVENT_DECIDE)) {
                first_at[u] = j;
                first_strategy[u] = out[u].strategy;
                first_t2[u] = out[u].t2_s;
                first_attr[u] = out[u].attribute;
            }
        }
    }
    if (!(sel & 16) && !refused) { /* exact views: the same pair, the same first decision */
        check(first_at[0] == first_at[1]);
        if (first_at[0] >= 0) {
            check(first_strategy[0] == first_strategy[1]);
            check(memcmp(&first_t2[0], &first_t2[1], sizeof first_t2[0]) == 0);
            check(memcmp(&first_attr[0], &first_attr[1], sizeof first_attr[0]) == 0);
        }
    }
    check(trace_loop_step(NULL, 0, own, &out[0]) == TRACE_ERR_NULL);
    check(trace_loop_step_batch(loops, 2, 0, NULL, out, 2) == TRACE_ERR_NULL);
    check(trace_loop_step_batch(loops, 2, 0, own, out, 1) == TRACE_ERR_BUFFER);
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
            if (d1.decided && d1.strategy == TRACE_STRATEGY_AC) {
                check(d1.own_attribute == -d2.own_attribute && d1.dim == d2.dim);
            }
        }
    }
    (void)trace_detect(own, other, state_len, &det);
    (void)trace_detect(NULL, other, state_len, &det);
    (void)trace_decide(own, NULL, state_len, &d1, sizeof d1);
    fuzz_loop(sel, own, other, state_len, data + 1 + n_raw * sizeof(double),
              size - 1 - n_raw * sizeof(double));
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
