/*
 * trace.h - onboard collision detection and reciprocal avoidance decision (TRACE).
 *
 * One call takes the own UAV's state and the other UAV's state and returns the whole decision
 * of the TRACE pipeline (paper Fig. 3): closed-form detection (eqs. 2-4), the A/B designation
 * with its deterministic tie-break (paper 3.3.2, SPEC.md 2), the learned strategy (SC or DC;
 * with models trained on SC/DC/AC data also AC, the altitude change of eqs. 26-28; with models
 * trained on SC/DC/BP data also BP, the minimum-snap lateral bump of trace_ocp/bump.py) and its
 * attributes, clipped to their bounds (eqs. 15, 19, 28; the bump's box),
 * the own waypoints (eq. 20) and the own polynomial coefficients (minimum snap, eqs. 22-23; for
 * BP the exact piecewise polynomial of the bump), ready to fly.
 *
 * Properties: C99, libm only, no dynamic memory, no global or static mutable state: every
 * function is reentrant and thread-safe. All model parameters are static const data in
 * trace_data.c (generated from the committed models; see docs/onboard.md).
 *
 * Precision: trace_real is double, or float when the library and its callers are compiled with
 * -DTRACE_FLOAT. Every translation unit that includes this header must agree on the macro;
 * trace_real_size() lets a caller check at run time.
 *
 * Units: SI throughout (m, m/s, s, rad). States are arrays {p_x, p_y, v_x, v_y} (2-D,
 * state_len 4) or {p_x, p_y, p_z, v_x, v_y, v_z} (3-D, state_len 6), at the decision time
 * t1 = 0. Both states of a call must have the same dimension. A library whose models can
 * choose AC decides in 3-D: it lifts 2-D states to level 3-D ones (z the level altitude of
 * trace_ocp.scenario.lift_states, no vertical speed), and its decisions have dim 3.
 */
#ifndef TRACE_H
#define TRACE_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

#ifdef TRACE_FLOAT
typedef float trace_real;
#else
typedef double trace_real;
#endif

/* Status codes. Zero and positive: a valid result was written. Negative: an error, the result
 * is zeroed where a result buffer was given and usable, and nothing else is written. */
enum trace_status {
    TRACE_OK = 0,              /* detection done; decision made where a conflict exists */
    TRACE_NO_TIME = 1,         /* conflict, but no admissible maneuver: t_col is too early
                                  (mu * t_col < t2_min, or already inside d_col) or too late
                                  for the horizon (the maneuver would end after t_H) */
    TRACE_ERR_NULL = -1,       /* a required pointer is NULL */
    TRACE_ERR_BUFFER = -2,     /* a result buffer is smaller than required */
    TRACE_ERR_DIM = -3,        /* state_len is not 4 (2-D) or 6 (3-D) */
    TRACE_ERR_NONFINITE = -4,  /* a state component is NaN or infinite */
    TRACE_ERR_SPEED = -5,      /* a speed is above V_max; trace_decide also refuses a zero
                                  speed (a hovering UAV has no path to return to), with the
                                  relative features a UAV-A without horizontal heading, and
                                  AC where a UAV flies vertically (no vertical plane to tilt
                                  in, waypoints.ac_velocity) */
    TRACE_ERR_COINCIDENT = -6, /* the two UAVs are at the same position */
    TRACE_ERR_NUMERIC = -7,    /* the minimum-snap solve failed its residual check; float
                                  build: also segment durations more than 64 times apart */
    TRACE_ERR_SETTINGS = -8    /* trace_loop_init: a setting out of its range (trace_loop.c) */
};

enum trace_role { TRACE_ROLE_A = 0, TRACE_ROLE_B = 1 };

/* The data set's LABEL_CODES (trace_ocp/dataset.py). */
enum trace_strategy {
    TRACE_STRATEGY_NONE = -1, TRACE_STRATEGY_SC = 0, TRACE_STRATEGY_DC = 1,
    TRACE_STRATEGY_AC = 2, TRACE_STRATEGY_BP = 3
};

/* Version of the binary interface: the layout of trace_decision and the meaning of its fields.
 * 2: the bump fields at the end of trace_decision and TRACE_STRATEGY_BP. 3: TRACE_STRATEGY_AC,
 * and a library that can choose AC returns 3-D decisions for 2-D states (the same layout). */
#define TRACE_ABI_VERSION 3

#define TRACE_N_KNOTS 5     /* t1 ... t5 (eq. 20) */
#define TRACE_N_SEGMENTS 4  /* polynomial segments between the knots (eq. 22) */
#define TRACE_N_COEF 8      /* 7th-degree polynomials */
#define TRACE_MAX_DIM 3
#define TRACE_BUMP_N_PARAMS 4 /* t_peak_s, t_end_s, lateral_m, split (trace_ocp.bump) */

/* Detection (eqs. 2-4): both UAVs keep their velocity. */
typedef struct {
    int conflict;       /* 1: the separation reaches d_col within [0, t_H] */
    trace_real t_col_s; /* first time the separation is d_col (0 if already inside); 0 when
                           conflict is 0 */
    trace_real t_min_s; /* time of closest approach, clipped to [0, t_H] */
    trace_real d_min_m; /* separation at t_min_s */
} trace_detection;

/* The decision of one UAV. Fields after `decided` are meaningful only when decided is 1; they
 * are zero otherwise (strategy TRACE_STRATEGY_NONE). The bump_* fields are meaningful only for
 * strategy TRACE_STRATEGY_BP and zero otherwise. */
typedef struct {
    trace_detection detection;
    int dim;            /* 2 or 3 */
    int role;           /* trace_role of the own UAV (designation, paper 3.3.2) */
    int role_tie_broken;/* 1: headings tied exactly, the state order decided the role */
    int decided;        /* 1: a maneuver was planned (status TRACE_OK and a conflict) */
    int strategy;       /* trace_strategy */
    trace_real t2_s;    /* maneuver start, clipped to its bounds (eqs. 15, 19, 28); BP: the
                           bump's fixed start (config.t2_min_s) */
    trace_real attribute; /* unsigned attribute, clipped: delta_V (m/s) for SC, phi (rad) DC,
                             psi (rad) AC, the relative lateral offset lateral_m (m) for BP */
    trace_real own_attribute; /* the attribute as applied to the own UAV: SC +delta_V for the
                                 faster UAV and -delta_V for the slower one; DC +phi (both
                                 veer left); AC +psi for UAV-A (climbs), -psi for UAV-B
                                 (descends); BP the own share of the lateral offset,
                                 bump_own_share * lateral_m (m) */
    trace_real knot_times_s[TRACE_N_KNOTS];            /* 0, t2, t_col, 2 t_col - t2, t_H;
                                                          BP: 0, t2, t_peak, t_end, t_H (the last
                                                          segment is empty when t_end = t_H) */
    trace_real waypoints_m[TRACE_N_KNOTS][TRACE_MAX_DIM]; /* own P1...P5 (BP: the own reference
                                                             at the knots); unused axis 0 */
    /* Own polynomials (eq. 22): on segment i, with tau = (t - t_i) / (t_{i+1} - t_i) in [0, 1],
     * axis d is sum_j coefficients[i][j][d] * tau^j. Unused axis 0. SC, DC, AC: the minimum-snap
     * interpolant of the waypoints. BP: p + v t + Delta beta(t) exactly (linear on [0, t2] and
     * [t_end, t_H], plus Delta s(tau) on the rise and Delta s(1 - tau) on the fall). */
    trace_real coefficients[TRACE_N_SEGMENTS][TRACE_N_COEF][TRACE_MAX_DIM];
    trace_real minsnap_residual; /* relative residual of the scaled minimum-snap solve; BP: 0
                                    (no solve) */
    /* ---- ABI 2: the bump (BP) ---- */
    trace_real bump_params[TRACE_BUMP_N_PARAMS]; /* t_peak_s, t_end_s, lateral_m (the pair's
                                                    relative offset, with its safety margin),
                                                    split (UAV-A's share sigma), each clipped
                                                    to the bump's box; the same for both UAVs */
    trace_real bump_own_share;   /* sigma for the bump's UAV-A, 1 - sigma for its UAV-B */
    trace_real bump_own_direction[TRACE_MAX_DIM]; /* unit horizontal offset direction of the
                                                     own UAV: +n for the bump's UAV-A, -n for
                                                     its UAV-B (bump.offset_directions) */
    trace_real bump_own_offset_m[TRACE_MAX_DIM];  /* Delta = (share * lateral_m) * direction:
                                                     the own largest displacement, at t_peak */
} trace_decision;

/* Detection only (eqs. 2-4). Symmetric: swapping own and other gives the same result bit for
 * bit. Errors: NULL, DIM, NONFINITE, SPEED, COINCIDENT. */
int trace_detect(const trace_real *own_state, const trace_real *other_state, size_t state_len,
                 trace_detection *out);

/* The full decision of the own UAV. out_size is sizeof(trace_decision) as the caller sees it
 * (guards against a header/library mismatch: TRACE_ERR_BUFFER if smaller). Returns TRACE_OK
 * (with out->decided 1 if there is a conflict), TRACE_NO_TIME, or an error. Reciprocal: the
 * other UAV calling with the arguments swapped gets the complementary role and the same
 * strategy, t2 and attribute, bit for bit. */
int trace_decide(const trace_real *own_state, const trace_real *other_state, size_t state_len,
                 trace_decision *out, size_t out_size);

/* n decisions: row k uses own_states[k * state_len ...] and other_states[k * state_len ...],
 * writes out[k] and status[k] (the return value of trace_decide). Returns TRACE_ERR_NULL or
 * TRACE_ERR_BUFFER (out_len < n, status_len < n) without writing, else the number of rows whose
 * status is negative. For bindings (one call per batch). */
int trace_decide_batch(const trace_real *own_states, const trace_real *other_states, size_t n,
                       size_t state_len, trace_decision *out, size_t out_len, int *status,
                       size_t status_len);

/* Provenance compiled into the library. */
size_t trace_real_size(void);            /* sizeof(trace_real): 8 or 4 */
size_t trace_decision_size(void);        /* sizeof(trace_decision) */
int trace_abi_version(void);             /* TRACE_ABI_VERSION the library was built with */
int trace_model_format_version(void);    /* format version of the exported models */
int trace_has_bump(void);                /* 1 if the models can choose BP, else 0 */
const char *trace_dataset_sha256(void);  /* hash of the data set the models were trained on */
const char *trace_models_sha256(void);   /* hash of the committed model files */
const char *trace_feature_kind(void);    /* feature definition the models read */
const char *trace_status_name(int status); /* "TRACE_OK", ... ("unknown" otherwise) */

/* ---- The decision in flight (trace_loop.c; docs/onboard.md "In flight") --------------------
 *
 * The per-sample loop of trace_ocp/decide/loop (docs/inflight.md) for one UAV against one
 * neighbour. At every sensor sample trace_loop_step takes the neighbour's observed state,
 * forms the window estimate (a constant-velocity fit over the last W samples), predicts the
 * conflict of the own mission path (eq. 4 with the policy's radius) and runs the state machine:
 * CRUISE -> MANEUVER (decide, confirmed on confirm_samples samples), another plan before the
 * maneuver begins (switch, on switch_samples samples), hold (no maneuver window), the monitor's
 * escape bump, MANEUVER -> CRUISE (return). A decision is trace_decide's under the
 * compatibility rule of noisy views, checked against both planned references and repaired
 * (the plan check). trace_loop_reference gives the UAV's reference at any time: its mission
 * path, its committed plan and its escapes, to be written into the position controller's
 * reference. A library that can choose AC decides in 3-D: its loops need 3-D mission paths
 * (trace_loop_init refuses a 2-D one with TRACE_ERR_DIM), as the Python machine decides on the
 * flown 3-D states.
 *
 * The caller owns the state: a plain struct of fixed size without pointers (it may be copied
 * or stored); the library keeps nothing. Times are the caller's clock (s) on which the mission
 * path is p0 + v0 t; in the float build keep it mission-relative (its resolution falls with
 * its size). The loop decides against one neighbour. */

#define TRACE_LOOP_MAX_WINDOW 16  /* largest window_samples */
#define TRACE_LOOP_MAX_REPAIRS 8  /* most repair factors */
#define TRACE_LOOP_MAX_ESCAPES 4  /* escapes that may overlap: 1 + escape_hold_s / escape_rise_s */
#define TRACE_LOOP_OBS_LEN 6      /* an observation {p_x, p_y, p_z, v_x, v_y, v_z} */

/* The loop's settings: InFlightSettings (trace_ocp/config.py), the sensor's noise, the
 * TraceConfig values the loop reads and the repair's floors (compat.CompatibleModels).
 * trace_loop_default_settings writes the defaults (exact views). */
typedef struct {
    trace_real sensor_rate_hz;       /* samples per second: the rate of trace_loop_step */
    trace_real tick_s;               /* position-loop period (outer_dt_s): the time grid of the
                                        plan check, of the monitor and of the references */
    trace_real d_safe_m;             /* the separation plans keep (TraceConfig.d_safe_m) */
    trace_real sensed_speed_limit_mps; /* a neighbour seen faster is taken at this speed */
    trace_real sigma_position_m;     /* the sensor's noise per axis (m); 0 and 0: exact views */
    trace_real sigma_velocity_mps;   /* ... (m/s) */
    int window_samples;              /* the estimate's window under noise (exact views: 1) */
    int confirm_samples;             /* samples confirming a conflict or an alarm (exact: 1) */
    int switch_samples;              /* samples agreeing on another strategy before a switch */
    trace_real act_t_col_s;          /* act when the conflict's pivot is at most this */
    trace_real ambiguity_sigmas;     /* the compatibility rule's threshold, in sigma */
    trace_real alone_factor;         /* a bump flown as if alone: this times its offset */
    trace_real plan_margin_m;        /* the plan check keeps d_safe + this ... */
    trace_real plan_margin_sigmas;   /* ... + this many sigma of the view's miss */
    int n_repair_factors;            /* the repair scales the attribute by these in turn */
    trace_real repair_factors[TRACE_LOOP_MAX_REPAIRS];
    trace_real repair_floor_rad;     /* a repair by s grows phi by at least (s - 1) this ... */
    trace_real repair_floor_m;       /* ... and the bump's offset by (s - 1) this */
    trace_real look_ahead_s;         /* the monitor's prediction */
    trace_real escalate_margin_m;    /* it escapes below d_safe - this ... */
    trace_real escape_max_m;         /* ... by at most this */
    trace_real escape_rise_s;        /* an escape peaks at least this late ... */
    trace_real escape_hold_s;        /* ... and ends this after its peak */
    trace_real reference_end_s;      /* the monitor reads the own reference at no later time
                                        (the end of the flight; a huge value: none) */
} trace_loop_settings;

enum trace_loop_mode { TRACE_LOOP_CRUISE = 0, TRACE_LOOP_MANEUVER = 1 };

/* What a step did: bits of trace_loop_output.events. */
enum trace_loop_event {
    TRACE_EVENT_RETURN = 1,  /* the plan is back on the path: CRUISE */
    TRACE_EVENT_DECIDE = 2,  /* CRUISE -> MANEUVER: a new plan from now on */
    TRACE_EVENT_SWITCH = 4,  /* another plan, before the maneuver began */
    TRACE_EVENT_HOLD = 8,    /* a confirmed conflict without a maneuver window (once) */
    TRACE_EVENT_ESCAPE = 16  /* an escape bump added to the reference from now on */
};

/* A plan: the own (or the neighbour's planned) reference of a trace_decision, decided at
 * t0_s; decided 0: the straight path of state[] from t0_s. */
typedef struct {
    trace_real t0_s;
    int decided, strategy;
    trace_real state[2 * TRACE_MAX_DIM];  /* {p, v} at t0_s (dim components each) */
    trace_real knot_times_s[TRACE_N_KNOTS]; /* relative to t0_s */
    trace_real coefficients[TRACE_N_SEGMENTS][TRACE_N_COEF][TRACE_MAX_DIM];
} trace_loop_plan;

/* An escape: delta_m beta(t - t0_s), beta rising to 1 at t_peak_s and back to 0 at t_end_s. */
typedef struct {
    trace_real t0_s, t_peak_s, t_end_s;
    trace_real delta_m[TRACE_MAX_DIM];
} trace_loop_escape;

/* One UAV's loop. Read it freely; change it through trace_loop_init and trace_loop_step. */
typedef struct {
    trace_loop_settings settings;
    int dim;                           /* 2 or 3: the decisions' dimension */
    trace_real path[2 * TRACE_MAX_DIM]; /* the mission path {p0, v0} (dim components each) */
    int window, confirm, n_look, n_plan; /* from the settings (exact views: window 1) */
    /* the window estimate: a ring of the last samples, the newest at index newest */
    int count, newest;
    trace_real sample_t[TRACE_LOOP_MAX_WINDOW];
    trace_real sample_p[TRACE_LOOP_MAX_WINDOW][TRACE_MAX_DIM];
    trace_real sample_v[TRACE_LOOP_MAX_WINDOW][TRACE_MAX_DIM];
    /* the state machine (trace_ocp/decide/loop/machine.py) */
    int mode;                          /* trace_loop_mode */
    int strategy;                      /* the plan's trace_strategy; NONE in CRUISE */
    int conflicts, alarms, disagreements, held;
    trace_real begins_s, back_s;       /* the maneuver begins; the plan is back on the path */
    trace_real escape_ready_s, escaped_s; /* the next escape no earlier; the last one's end */
    trace_loop_plan own, other;        /* the committed plan and the neighbour's, as planned */
    int n_escapes;
    trace_loop_escape escapes[TRACE_LOOP_MAX_ESCAPES];
} trace_loop_state;

/* One step's result. */
typedef struct {
    int events;              /* trace_loop_event bits */
    int status;              /* of the step's decision: TRACE_OK, TRACE_NO_TIME (hold), or
                                the decision's error (the state keeps its plan) */
    int mode, strategy;      /* after the step */
    int reference_changed;   /* 1: the reference changes from t_s on (decide, switch, escape) */
    int conflict;            /* a conflict within the radius, its pivot <= act_t_col_s, warm */
    int count;               /* samples in the estimate */
    trace_real estimate[TRACE_LOOP_OBS_LEN]; /* the window estimate {p, v} (speed-limited) */
    trace_real pivot_s;      /* the conflict's pivot: t_col at d_col, else t_min */
    trace_real t_col_s, t2_s, attribute, repair_scale; /* decide, switch: the plan's pivot
                                (t3), start t2 and attribute; hold: the pivot t3 */
    trace_real escape_offset_m, escape_t_peak_s; /* escape: its size and peak time (after
                                t_s) */
} trace_loop_output;

/* The defaults (InFlightSettings(), DEFAULT_CONFIG; exact views): set the sigma for a sensor. */
void trace_loop_default_settings(trace_loop_settings *settings);

/* Start a loop on the mission path path_state {p0, v0} (state_len 4: 2-D, 6: 3-D) at the
 * caller's t = 0. state_size is sizeof(trace_loop_state) as the caller sees it. Errors: NULL,
 * BUFFER, DIM (also a 2-D path in a library that can choose AC), NONFINITE, SPEED (zero or
 * above V_max), SETTINGS (a setting out of range). */
int trace_loop_init(trace_loop_state *state, size_t state_size,
                    const trace_loop_settings *settings, const trace_real *path_state,
                    size_t state_len);

/* One sensor sample at t_s (increasing): the neighbour observed at observed[] {p, v} in 3-D
 * (a planar loop reads z only in the speed; pass 0). Returns TRACE_OK, or NULL / NONFINITE
 * without touching the state. out->status holds the decision's own status. */
int trace_loop_step(trace_loop_state *state, trace_real t_s, const trace_real *observed,
                    trace_loop_output *out);

/* The own reference at n ticks t_s + i tick_s (i < n): position, velocity, acceleration,
 * 3 components each (z = 0 in 2-D) into pos[3 i ...], vel, acc. */
int trace_loop_reference(const trace_loop_state *state, trace_real t_s, size_t n,
                         trace_real *pos, trace_real *vel, trace_real *acc);

/* n loops stepped at one time (for bindings): observed n x 6, out[n]; returns NULL or BUFFER
 * without stepping, else the number of loops whose step failed. */
int trace_loop_step_batch(trace_loop_state *states, size_t n, trace_real t_s,
                          const trace_real *observed, trace_loop_output *out, size_t out_len);

size_t trace_loop_state_size(void);    /* sizeof(trace_loop_state) */
size_t trace_loop_output_size(void);   /* sizeof(trace_loop_output) */
size_t trace_loop_settings_size(void); /* sizeof(trace_loop_settings) */

#ifdef __cplusplus
}
#endif

#endif /* TRACE_H */
