/*
 * trace_compat.c - the compatibility rule of the decision in flight
 * (trace_ocp/decide/loop/compat.py: CompatibleModels; docs/inflight.md "The compatibility
 * rule").
 *
 * Each UAV decides alone from its own noisy view; the rule keeps the two discrete choices from
 * fighting. On the designation-ordered pair, r = P_A - P_B and w = V_A - V_B (horizontal):
 *
 *   SC   only when the two estimated speeds differ by ambiguity_sigmas * sqrt(2) * sigma_v,
 *        else DC;
 *   BP   (under noise) only where r lies on the +left(w) side, else DC; its split is 1/2, and
 *        where the miss is within ambiguity_sigmas * (sigma_p + sigma_v t3) of zero it is
 *        flown as if alone (alone_factor times the offset);
 *   overtaking: where V_A . w or -V_B . w is <= 0, every SC, DC or BP choice becomes BP along
 *        DC's side (+left(w) whatever the miss: TRACE_BUMP_DC), flown as if alone where the
 *        view's miss is not clearly on that side;
 *   repair (scale > 1, the plan check): SC becomes DC, and phi, psi (AC) and the bump's offset
 *        a become min(max(s a, a + (s - 1) floor), bound).
 * AC is kept as the models choose it (its sides are the roles: A climbs, B descends).
 *
 * Exact views (half_split 0, sigma 0) keep the models' choices: both UAVs then compute the
 * same decision from the same pair. The arithmetic follows the Python's order, so the double
 * build takes the same branches on the same inputs.
 */
#include "trace_internal.h"

static trace_real min_real(trace_real a, trace_real b) { return a < b ? a : b; }
static trace_real max_real(trace_real a, trace_real b) { return a > b ? a : b; }

/* CompatibleModels.bumps_for_dc: DC flown by one UAV alone pushes the pair together. */
static int bumps_for_dc(const trace_real *va, const trace_real *vb)
{
    trace_real wx = va[0] - vb[0], wy = va[1] - vb[1];
    trace_real a_push = va[0] * wx + va[1] * wy, b_push = -(vb[0] * wx + vb[1] * wy);
    return !(min_real(a_push, b_push) > TR(0.0));
}

int trace__compat_strategy(const trace_compat *rule, const trace_real *sa,
                           const trace_real *sb, int dim, trace_real t3, int strategy,
                           int has_bump, trace_compat_flags *flags)
{
    const trace_real *va = sa + dim, *vb = sb + dim;
    trace_real rx = sa[0] - sb[0], ry = sa[1] - sb[1];
    trace_real wx = va[0] - vb[0], wy = va[1] - vb[1];
    trace_real side = ry * wx - rx * wy;
    trace_real speed_a = T_SQRT(va[0] * va[0] + va[1] * va[1]);
    trace_real speed_b = T_SQRT(vb[0] * vb[0] + vb[1] * vb[1]);
    trace_real gap = rule->ambiguity_sigmas * T_SQRT(TR(2.0)) * rule->sigma_velocity_mps;
    int to_dc = strategy == TRACE_STRATEGY_SC && T_FABS(speed_a - speed_b) < gap;
    flags->along_dc = 0;
    flags->alone = 0;
    if (rule->half_split) {
        trace_real closing = T_SQRT(wx * wx + wy * wy), miss;
        if (has_bump && bumps_for_dc(va, vb)
            && ((strategy == TRACE_STRATEGY_BP && !(side > TR(0.0)))
                || strategy == TRACE_STRATEGY_DC || strategy == TRACE_STRATEGY_SC)) {
            flags->along_dc = 1;
            strategy = TRACE_STRATEGY_BP;
            to_dc = 0;
        }
        to_dc = to_dc || (strategy == TRACE_STRATEGY_BP && !(side > TR(0.0))
                          && !flags->along_dc);
        miss = closing > TR(0.0) ? side / closing : TR(0.0);
        flags->alone = strategy == TRACE_STRATEGY_BP && !to_dc
            && miss < rule->ambiguity_sigmas * (rule->sigma_position_m
                                                + rule->sigma_velocity_mps * t3);
    }
    if (rule->scale > TR(1.0)) {
        /* SC's delta V has speed bounds of its own; the repair veers. */
        to_dc = to_dc || strategy == TRACE_STRATEGY_SC;
    }
    return to_dc ? TRACE_STRATEGY_DC : strategy;
}

/* min(max(s a, a + (s - 1) floor), bound): the repair of one attribute. */
static trace_real repaired(trace_real a, trace_real scale, trace_real floor, trace_real bound)
{
    return min_real(max_real(a * scale, a + (scale - TR(1.0)) * floor), bound);
}

void trace__compat_attributes(const trace_compat *rule, const trace_params *prm,
                              const trace_bump_models *bump_models, int strategy,
                              const trace_compat_flags *flags, trace_real *attribute,
                              trace_real *bump)
{
    enum { LATERAL = 2, SPLIT = 3 }; /* bump.PARAM_NAMES */
    if (strategy == TRACE_STRATEGY_DC) {
        if (rule->scale > TR(1.0)) {
            *attribute = repaired(*attribute, rule->scale, rule->floor_rad, prm->phi_max_rad);
        }
        return;
    }
#if TRACE_HAS_AC
    if (strategy == TRACE_STRATEGY_AC) {
        if (rule->scale > TR(1.0)) { /* psi by the angle's floor, within eq. 28 */
            *attribute = repaired(*attribute, rule->scale, rule->floor_rad,
                                  trace_default_models.ac->psi_max_rad);
        }
        return;
    }
#endif
    if (strategy != TRACE_STRATEGY_BP || bump_models == NULL) {
        return;
    }
    if (rule->half_split) {
        bump[SPLIT] = TR(0.5); /* each view takes the half share: the roles may differ */
        if (flags->alone) {
            bump[LATERAL] = min_real(rule->alone_factor * bump[LATERAL],
                                     bump_models->upper[LATERAL]);
        }
    }
    if (rule->scale > TR(1.0)) {
        bump[LATERAL] = repaired(bump[LATERAL], rule->scale, rule->floor_m,
                                 bump_models->upper[LATERAL]);
    }
    *attribute = bump[LATERAL];
}
