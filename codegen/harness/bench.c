/*
 * bench.c - times trace_decide (and trace_detect) call by call.
 *
 *   bench STATES_FILE [N_CALLS]
 *
 * STATES_FILE holds rows of 2 * state_len trace_real values (own state, other state), preceded
 * by one int32 state_len; the rows are cycled until N_CALLS (default 200000) calls are made.
 * Each call is timed with CLOCK_MONOTONIC; prints one JSON line with the median and the 99th
 * percentile in microseconds, for the decision and for detection only.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "trace.h"

static double now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

static int cmp(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double quantile(double *v, size_t n, double q)
{
    size_t k = (size_t)(q * (double)(n - 1) + 0.5);
    return v[k];
}

int main(int argc, char **argv)
{
    FILE *f;
    int32_t state_len;
    size_t n_rows = 0, cap = 1024, n_calls = 200000, k, decided = 0;
    trace_real *rows;
    double *t_dec, *t_det, overhead;
    volatile int sink = 0;
    if (argc < 2) {
        fprintf(stderr, "usage: bench STATES_FILE [N_CALLS]\n");
        return 2;
    }
    if (argc > 2) {
        n_calls = (size_t)strtoul(argv[2], NULL, 10);
    }
    f = fopen(argv[1], "rb");
    if (f == NULL || fread(&state_len, sizeof state_len, 1, f) != 1
        || (state_len != 4 && state_len != 6)) {
        fprintf(stderr, "bench: cannot read %s\n", argv[1]);
        return 2;
    }
    rows = malloc(cap * 2 * (size_t)state_len * sizeof *rows);
    while (rows != NULL
           && fread(rows + n_rows * 2 * (size_t)state_len, sizeof *rows, 2 * (size_t)state_len, f)
                  == 2 * (size_t)state_len) {
        if (++n_rows == cap) {
            cap *= 2;
            rows = realloc(rows, cap * 2 * (size_t)state_len * sizeof *rows);
        }
    }
    fclose(f);
    t_dec = malloc(n_calls * sizeof *t_dec);
    t_det = malloc(n_calls * sizeof *t_det);
    if (rows == NULL || n_rows == 0 || t_dec == NULL || t_det == NULL) {
        fprintf(stderr, "bench: no rows\n");
        return 2;
    }
    {   /* cost of the timer itself, subtracted from every sample */
        double a = now_ns(), b;
        for (k = 0; k < 1000; ++k) {
            b = now_ns();
        }
        b = now_ns();
        overhead = (b - a) / 1001.0;
    }
    for (k = 0; k < n_calls; ++k) {
        const trace_real *own = rows + (k % n_rows) * 2 * (size_t)state_len;
        trace_decision d;
        trace_detection det;
        double t0 = now_ns(), t1, t2;
        int s = trace_decide(own, own + state_len, (size_t)state_len, &d, sizeof d);
        t1 = now_ns();
        s += trace_detect(own, own + state_len, (size_t)state_len, &det);
        t2 = now_ns();
        sink += s;
        decided += (size_t)d.decided;
        t_dec[k] = (t1 - t0 - overhead) * 1e-3;
        t_det[k] = (t2 - t1 - overhead) * 1e-3;
    }
    qsort(t_dec, n_calls, sizeof *t_dec, cmp);
    qsort(t_det, n_calls, sizeof *t_det, cmp);
    printf("{\"precision\": \"%s\", \"calls\": %lu, \"rows\": %lu, \"decided\": %lu, "
           "\"decide_median_us\": %.4f, \"decide_p99_us\": %.4f, \"decide_max_us\": %.4f, "
           "\"detect_median_us\": %.4f, \"detect_p99_us\": %.4f, \"timer_overhead_ns\": %.1f}\n",
           trace_real_size() == 8 ? "double" : "float", (unsigned long)n_calls,
           (unsigned long)n_rows, (unsigned long)decided, quantile(t_dec, n_calls, 0.5),
           quantile(t_dec, n_calls, 0.99), t_dec[n_calls - 1], quantile(t_det, n_calls, 0.5),
           quantile(t_det, n_calls, 0.99), overhead);
    free(rows);
    free(t_dec);
    free(t_det);
    return sink == -1;
}
