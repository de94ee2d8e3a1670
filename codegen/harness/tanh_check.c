/*
 * tanh_check.c - the MLPs' tanh (trace_models.c: tanh_blocks, no libm) and libm's tanh on the
 * same inputs, for tests/test_onboard_build.py (which compares both with a long double
 * reference).
 *
 *   cc -O3 -std=c99 -ffp-contract=off [-DTRACE_FLOAT] -Igenerated/include -Igenerated/src \
 *      codegen/harness/tanh_check.c -lm -o tanh_check
 *   tanh_check IN OUT
 *
 * IN: an int32 n, then n trace_real inputs; OUT: n results of tanh_blocks, then n of libm.
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

#include "trace_models.c"

int main(int argc, char **argv)
{
    FILE *f;
    int32_t n, n_padded, i;
    trace_real *x, *mine, *ref;
    if (argc != 3 || (f = fopen(argv[1], "rb")) == NULL || fread(&n, sizeof n, 1, f) != 1
        || n <= 0) {
        fprintf(stderr, "usage: tanh_check IN OUT\n");
        return 2;
    }
    /* tanh_blocks takes whole blocks: the inputs padded with zeros */
    n_padded = (n + TRACE_MLP_BLOCK - 1) / TRACE_MLP_BLOCK * TRACE_MLP_BLOCK;
    x = malloc((size_t)n * sizeof *x);
    mine = calloc((size_t)n_padded, sizeof *mine);
    ref = malloc((size_t)n * sizeof *ref);
    if (x == NULL || mine == NULL || ref == NULL
        || fread(x, sizeof *x, (size_t)n, f) != (size_t)n) {
        fprintf(stderr, "tanh_check: cannot read %s\n", argv[1]);
        return 2;
    }
    fclose(f);
    for (i = 0; i < n; ++i) {
        mine[i] = x[i];
#ifdef TRACE_FLOAT
        ref[i] = tanhf(x[i]);
#else
        ref[i] = tanh(x[i]);
#endif
    }
    tanh_blocks(mine, (int)n_padded);
    f = fopen(argv[2], "wb");
    if (f == NULL || fwrite(mine, sizeof *mine, (size_t)n, f) != (size_t)n
        || fwrite(ref, sizeof *ref, (size_t)n, f) != (size_t)n || fclose(f) != 0) {
        fprintf(stderr, "tanh_check: cannot write %s\n", argv[2]);
        return 2;
    }
    free(x);
    free(mine);
    free(ref);
    return 0;
}
