/*
 * main.c - example: two UAVs on a head-on course each decide on their own.
 *
 * Build and run (from generated/):  make example && ./build/example
 * Each UAV calls trace_decide with its own state first; the decisions agree (same strategy,
 * t2 and attribute) and the roles are complementary, without any message exchanged. Then the
 * same UAVs in flight: each runs its loop (trace_loop_step) at 10 Hz on what it sees of the
 * other, here the other's reference (perfect tracking, exact views), and tracks its own
 * reference (trace_loop_reference), which keeps them d_safe apart. The loops fly the planar
 * states as 3-D paths at one altitude, which every library takes (one whose models can choose
 * AC decides in 3-D and needs them).
 */
#include <math.h>
#include <stdio.h>

#include "trace.h"

static const char *strategy_name(int strategy)
{
    switch (strategy) {
    case TRACE_STRATEGY_SC: return "SC";
    case TRACE_STRATEGY_DC: return "DC";
    case TRACE_STRATEGY_AC: return "AC";
    case TRACE_STRATEGY_BP: return "BP";
    default: return "none";
    }
}

static void print_decision(const char *who, int status, const trace_decision *d)
{
    int i;
    printf("%s: status %s, conflict %d, t_col %.3f s, t_min %.3f s, d_min %.3f m\n", who,
           trace_status_name(status), d->detection.conflict, (double)d->detection.t_col_s,
           (double)d->detection.t_min_s, (double)d->detection.d_min_m);
    if (!d->decided) {
        return;
    }
    printf("  role %c, strategy %s, t2 %.4f s, attribute %.6f (own %.6f)\n",
           d->role == TRACE_ROLE_A ? 'A' : 'B', strategy_name(d->strategy),
           (double)d->t2_s, (double)d->attribute, (double)d->own_attribute);
    for (i = 0; i < TRACE_N_KNOTS; ++i) {
        printf("  t %6.3f s  waypoint (%8.3f, %8.3f", (double)d->knot_times_s[i],
               (double)d->waypoints_m[i][0], (double)d->waypoints_m[i][1]);
        if (d->dim == 3) { /* a library that can choose AC decides in 3-D */
            printf(", %8.3f", (double)d->waypoints_m[i][2]);
        }
        printf(")\n");
    }
    if (d->strategy == TRACE_STRATEGY_BP) {
        printf("  bump: t_peak %.3f s, t_end %.3f s, lateral %.4f m, split %.4f; own share "
               "%.4f, offset (%.4f, %.4f) m\n", (double)d->bump_params[0],
               (double)d->bump_params[1], (double)d->bump_params[2], (double)d->bump_params[3],
               (double)d->bump_own_share, (double)d->bump_own_offset_m[0],
               (double)d->bump_own_offset_m[1]);
    }
    printf("  segment 1, x: %.6g + %.6g tau + ... + %.6g tau^7 (residual %.2g)\n",
           (double)d->coefficients[1][0][0], (double)d->coefficients[1][1][0],
           (double)d->coefficients[1][7][0], (double)d->minsnap_residual);
}

/* Both loops from t = 0 to FLIGHT_S: the events, and the closest approach of the references. */
#define FLIGHT_S 15.0f
#define RATE_HZ 10.0f

static int fly_in_flight(const trace_real *uav1, const trace_real *uav2)
{
    trace_loop_settings settings;
    trace_loop_state loops[2];
    trace_loop_output out;
    trace_real paths[2][6];
    trace_real closest_sq = (trace_real)1e30f, pos[2][3], vel[2][3], acc[3];
    int u, j, k, n = (int)(FLIGHT_S * RATE_HZ);
    for (u = 0; u < 2; ++u) { /* {p_x, p_y, z, v_x, v_y, 0}: the planar state at z = 0 */
        const trace_real *planar = u == 0 ? uav1 : uav2;
        paths[u][0] = planar[0];
        paths[u][1] = planar[1];
        paths[u][2] = 0.0f;
        paths[u][3] = planar[2];
        paths[u][4] = planar[3];
        paths[u][5] = 0.0f;
    }
    trace_loop_default_settings(&settings); /* exact views; set the sigma for a sensor */
    for (u = 0; u < 2; ++u) {
        if (trace_loop_init(&loops[u], sizeof loops[u], &settings, paths[u], 6) != TRACE_OK) {
            return 1;
        }
    }
    for (j = 0; j <= n; ++j) {
        trace_real t = (trace_real)j / RATE_HZ, dist = 0; /* squared */
        for (u = 0; u < 2; ++u) { /* what each sees: the other where it flies now */
            trace_loop_reference(&loops[u], t, 1, pos[u], vel[u], acc);
        }
        for (u = 0; u < 2; ++u) {
            trace_real seen[6];
            for (k = 0; k < 3; ++k) {
                seen[k] = pos[1 - u][k];
                seen[3 + k] = vel[1 - u][k];
            }
            if (trace_loop_step(&loops[u], t, seen, &out) != TRACE_OK) {
                return 1;
            }
            if (out.events & (TRACE_EVENT_DECIDE | TRACE_EVENT_SWITCH)) {
                printf("in flight: UAV %d at t %.1f s decides %s (t_col %.3f s, attribute "
                       "%.4f, repair scale %.2f)\n", u + 1, (double)t,
                       strategy_name(out.strategy), (double)out.t_col_s,
                       (double)out.attribute, (double)out.repair_scale);
            }
            if (out.events & TRACE_EVENT_ESCAPE) {
                printf("in flight: UAV %d at t %.1f s escapes by %.3f m\n", u + 1, (double)t,
                       (double)out.escape_offset_m);
            }
            if (out.events & TRACE_EVENT_RETURN) {
                printf("in flight: UAV %d at t %.1f s is back on its path\n", u + 1, (double)t);
            }
        }
        for (k = 0; k < 3; ++k) {
            dist += (pos[0][k] - pos[1][k]) * (pos[0][k] - pos[1][k]);
        }
        closest_sq = dist < closest_sq ? dist : closest_sq;
    }
    printf("in flight: closest approach of the references %.3f m\n", sqrt((double)closest_sq));
    return 0;
}

int main(void)
{
    /* {p_x, p_y, v_x, v_y}: 40 m apart, closing at 8 m/s, 0.5 m lateral offset. */
    const trace_real uav1[4] = {-20.0f, 0.0f, 4.0f, 0.0f};
    const trace_real uav2[4] = {20.0f, 0.5f, -4.0f, 0.0f};
    trace_decision d1, d2;
    int s1, s2;

    printf("trace library: %s build, model format %d, features \"%s\"\n",
           trace_real_size() == sizeof(double) ? "double" : "float",
           trace_model_format_version(), trace_feature_kind());
    printf("trained on data set sha256 %s\n", trace_dataset_sha256());
    s1 = trace_decide(uav1, uav2, 4, &d1, sizeof d1);
    s2 = trace_decide(uav2, uav1, 4, &d2, sizeof d2);
    print_decision("UAV 1", s1, &d1);
    print_decision("UAV 2", s2, &d2);
    if (s1 < 0 || s2 < 0) {
        return 1;
    }
    /* Reciprocity: the same decision and complementary roles, bit for bit. */
    if (d1.decided != d2.decided || d1.strategy != d2.strategy || d1.t2_s != d2.t2_s
        || d1.attribute != d2.attribute || d1.role == d2.role) {
        printf("decisions disagree\n");
        return 1;
    }
    printf("reciprocal: yes\n");
    return fly_in_flight(uav1, uav2);
}
