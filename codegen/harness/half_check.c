/*
 * half_check.c - the MLP weights' binary16 conversions (trace_internal.h TRACE_HALF_CONSTANT,
 * the initialisers of a build without TRACE_HALF_WEIGHTS; trace_models.c half_value, the
 * conversion on use of a build with it) on every one of the 65 536 bit patterns, for
 * tests/test_onboard_build.py (which compares both with numpy's float16).
 *
 *   cc -O2 -std=c99 -ffp-contract=off -DTRACE_HALF_WEIGHTS [-DTRACE_FLOAT] \
 *      -Igenerated/include -Igenerated/src codegen/harness/half_check.c -lm -o half_check
 *   half_check OUT
 *
 * OUT: 65 536 floats of half_value, then 65 536 doubles of TRACE_HALF_CONSTANT, pattern order.
 */
#include <stdint.h>
#include <stdio.h>

#include "trace_models.c"

int main(int argc, char **argv)
{
    FILE *f;
    uint32_t b;
    if (argc != 2 || (f = fopen(argv[1], "wb")) == NULL) {
        fprintf(stderr, "usage: half_check OUT\n");
        return 2;
    }
    for (b = 0; b < 65536u; ++b) {
        const float x = half_value((uint16_t)b);
        fwrite(&x, sizeof x, 1, f);
    }
    for (b = 0; b < 65536u; ++b) {
        const double x = TRACE_HALF_CONSTANT(b);
        fwrite(&x, sizeof x, 1, f);
    }
    return fclose(f) == 0 ? 0 : 1;
}
