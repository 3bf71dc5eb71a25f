/* The controller firmware: ANNEFTCS and the ISMC baseline, in C99.
 *
 * A line-for-line port of firmware_model/ (anneftcs.py, ismc.py, rbf.py, sign.py,
 * plant_models.py, diagnostics.py): the same discretisation, options and RBF layout, and the
 * same floating-point operations in the same order, so that on a host with glibc the
 * commands are bit-identical to the Python model's (tests/test_firmware_c.py checks it).
 * Build with -ffp-contract=off: a fused multiply-add rounds once where Python rounds twice.
 *
 * No heap, no recursion, no I/O, no clock: every struct has a fixed size, set by
 * FW_MAX_CENTRES at compile time. Parameters (read only, generated from firmware_model's own
 * tables into generated/params.h) are kept apart from the state (what carries over from one
 * sample to the next); saving and restoring a controller is a plain struct copy:
 *
 *     fw_anneftcs_state saved = st;   ...   st = saved;   (continues bit-identically)
 */
#ifndef FW_CORE_H
#define FW_CORE_H

#include <stddef.h>
#include <stdint.h>

/* Most RBF centres a parameter set may have. firmware_model allows 1000 (rbf.MAX_CENTRES);
 * a target with little RAM overrides this (-DFW_MAX_CENTRES=16) and then every generated
 * table beyond it fails to compile, by a static check in generated/params.h. */
#ifndef FW_MAX_CENTRES
#define FW_MAX_CENTRES 64
#endif
/* The network input of eq. (23), z = [x1, x2, d_hat(k-1)]. */
#define FW_RBF_INPUTS 3

/* A compile-time check in C99 (no _Static_assert before C11): the array size is -1, and so
 * an error naming `tag`, when `cond` is false. */
#define FW_STATIC_ASSERT(cond, tag) typedef char fw_static_assert_##tag[(cond) ? 1 : -1]

/* What a step returns. Every error leaves the state (and the caller's u and diagnostics) as
 * they were, as firmware_model's step does when it raises: the caller can go to its safe
 * state with the controller untouched. 1 to 3 are firmware_model's ModelError. */
typedef enum {
    FW_OK = 0,
    FW_ERR_G_NOT_FINITE = 1, /* ModelError, function 'G': the drift is inf or nan */
    FW_ERR_Q_NOT_FINITE = 2, /* ModelError, function 'Q': the input gain is inf or nan */
    FW_ERR_Q_ZERO = 3,       /* ModelError, function 'Q': the input gain is zero */
    FW_ERR_PERIODS = 4,      /* periods < 1 (firmware_model: ValueError) */
    FW_ERR_PARAMS = 5        /* a parameter set firmware_model would never build (fw_*_check_params) */
} fw_status;

#define FW_IS_MODEL_ERROR(status) ((status) >= FW_ERR_G_NOT_FINITE && (status) <= FW_ERR_Q_ZERO)

/* The built-in nominal models of firmware_model/plant_models.py; the id is the paper's
 * equation number. A user model (Python callables) has no firmware counterpart. */
typedef enum { FW_MODEL_SYSTEM17 = 17, FW_MODEL_SYSTEM21 = 21 } fw_model_id;

typedef enum { FW_SIGN_SMOOTH = 0, FW_SIGN_TRUE = 1 } fw_sign_kind;           /* eq. (24), eq. (11) */
typedef enum { FW_LEAK_NONE = 0, FW_LEAK_SIGMA = 1, FW_LEAK_E = 2 } fw_leakage;
typedef enum { FW_AW_NONE = 0, FW_AW_CONDITIONAL = 1, FW_AW_BACK_CALCULATION = 2 } fw_anti_windup;
typedef enum { FW_CONTROLLER_ANNEFTCS = 0, FW_CONTROLLER_ISMC = 1 } fw_controller;

/* firmware_model.rbf.RbfLayout: centres and widths in the scaled input space (the unit box);
 * z_min/z_max define the scaling (z - z_min) / (z_max - z_min). Entries past n_centres are 0. */
typedef struct {
    double z_min[FW_RBF_INPUTS];
    double z_max[FW_RBF_INPUTS];
    int32_t n_centres;
    double centres[FW_MAX_CENTRES][FW_RBF_INPUTS];
    double inv_sigma2[FW_MAX_CENTRES];
} fw_rbf_layout;

/* firmware_model.AnneftcsParams. An optional number (weight_bound, u_max: None in Python)
 * is a has_ flag beside the value. The seed is kept for the record only: the initial weights
 * it gives (Python's Mersenne Twister) are in initial_weights, worked out by the generator. */
typedef struct {
    double ts;
    int32_t model; /* fw_model_id */
    double c1;
    double c2;
    double k;
    double learning_rate; /* 1/gamma */
    double delta;
    int32_t sign; /* fw_sign_kind */
    fw_rbf_layout rbf;
    uint64_t seed;
    double weight_init_max;
    int32_t has_weight_bound;
    double weight_bound;
    int32_t has_u_max;
    double u_max;
    int32_t leakage; /* fw_leakage */
    double leakage_gain;
    int32_t anti_windup; /* fw_anti_windup */
    double anti_windup_time;
    int32_t integrator; /* 0: u2 stays 0 (the ablation switch) */
    double initial_weights[FW_MAX_CENTRES];
} fw_anneftcs_params;

/* firmware_model.AnneftcsState. prev_x1/prev_x2 are None in Python when has_prev is 0 (after
 * reset or restart_history); they are then 0.0 here, so that equal states are equal bytes. */
typedef struct {
    double weights[FW_MAX_CENTRES];
    double u2;
    double d_hat;
    double prev_x1;
    double prev_x2;
    int32_t has_prev;
} fw_anneftcs_state;

/* firmware_model.IsmcParams. */
typedef struct {
    double ts;
    int32_t model; /* fw_model_id */
    double c1;
    double c2;
    double k;
    int32_t sign; /* fw_sign_kind */
    double delta;
    int32_t has_u_max;
    double u_max;
} fw_ismc_params;

/* firmware_model.IsmcState. */
typedef struct {
    double integral_x1;
} fw_ismc_state;

/* firmware_model.Diagnostics: the internal signals of the last step. ISMC reports fhat and
 * fault_estimate as 0, u2 as its switching term. */
typedef struct {
    double s;
    double fhat;
    double fault_estimate;
    double u1;
    double u2;
    double u;
    int32_t saturated;
} fw_diagnostics;

/* One entry of generated/params.h's scenario table: a built-in scenario's parameter sets
 * (NULL where the scenario has no table for that controller). */
typedef struct {
    const char *name;                   /* the scenario's name, as `hil scenarios` lists it */
    int32_t controller;                 /* fw_controller: the scenario's [run] controller */
    const fw_anneftcs_params *anneftcs; /* [controller.anneftcs] */
    const fw_ismc_params *ismc;         /* [controller.ismc] */
} fw_scenario;

/* ---- nominal models (fw_model.c) ------------------------------------------------------ */

/* G(x1, x2) and Q(x1, x2) of a built-in model; FW_ERR_PARAMS for an unknown id. Values are
 * not checked here (see fw_model_check). */
fw_status fw_model_eval(int32_t model, double x1, double x2, double *g, double *q);
/* Whether g and q can be used: FW_OK, or the ModelError firmware_model would raise, the first
 * bad one named (G not finite, then Q not finite, then Q zero). */
fw_status fw_model_check(double g, double q);

/* ---- the RBF layer (fw_rbf.c) --------------------------------------------------------- */

/* phi(z) of eq. (4) for an unscaled input z, into phi[0 .. n_centres-1]. */
void fw_rbf_basis(const fw_rbf_layout *rbf, const double z[FW_RBF_INPUTS], double phi[FW_MAX_CENTRES]);

/* ---- sign functions (fw_sign.c) ------------------------------------------------------- */

double fw_true_sign(double s);              /* eq. (11): 1, 0 or -1 (0 for nan) */
double fw_smooth_sign(double s, double delta); /* eq. (24): s / (|s| + delta) */

/* ---- ANNEFTCS (fw_anneftcs.c) --------------------------------------------------------- */

/* FW_OK, or FW_ERR_PARAMS when p could not have come from AnneftcsParams (centres outside
 * 1..FW_MAX_CENTRES, an unknown model or option, ts not > 0). The generated tables pass. */
fw_status fw_anneftcs_check_params(const fw_anneftcs_params *p);
/* Back to the initial state: the initial weights, zero integrator and fault estimate, no
 * previous sample. */
void fw_anneftcs_reset(const fw_anneftcs_params *p, fw_anneftcs_state *st);
/* Forget the previous sample (the next one is not consecutive); keep what was learnt. */
void fw_anneftcs_restart_history(fw_anneftcs_state *st);
/* One sample period: the command *u for the sampled state (x1, x2). adapt = 0 computes the
 * command without updating W and u2 (the safe state); periods is the number of plant periods
 * since the previous sample (1: consecutive). diag may be NULL. On an error nothing is
 * written: not *u, not *diag, not *st. */
fw_status fw_anneftcs_step(const fw_anneftcs_params *p, fw_anneftcs_state *st, double x1, double x2,
                           int adapt, int periods, double *u, fw_diagnostics *diag);

/* ---- ISMC (fw_ismc.c) ----------------------------------------------------------------- */

fw_status fw_ismc_check_params(const fw_ismc_params *p);
void fw_ismc_reset(const fw_ismc_params *p, fw_ismc_state *st);
/* ISMC keeps no previous sample: nothing to forget (there for the same interface). */
void fw_ismc_restart_history(fw_ismc_state *st);
/* As fw_anneftcs_step; periods is checked (>= 1) and otherwise not used, as in ismc.py. */
fw_status fw_ismc_step(const fw_ismc_params *p, fw_ismc_state *st, double x1, double x2, int adapt,
                       int periods, double *u, fw_diagnostics *diag);

/* ---- a sequence of steps (fw_run.c): for replays and the back-to-back test ---------------- */

/* One step's input: reset first when reset is non-zero (a new run from the initial state),
 * then restart_history when restart is non-zero, then the step. */
typedef struct {
    double x1;
    double x2;
    int32_t adapt;
    int32_t periods;
    int32_t restart;
    int32_t reset;
} fw_input;

/* One step's result: the status, and u and the diagnostics after an FW_OK step (all zero
 * after an error, when the controller wrote nothing). */
typedef struct {
    int32_t status;
    double u;
    fw_diagnostics diag;
} fw_output;

/* n steps from *st (which ends as the last step left it); out[i] for each, and when states is
 * not NULL the state after each step in states[i]. */
void fw_anneftcs_run(const fw_anneftcs_params *p, fw_anneftcs_state *st, size_t n, const fw_input *in,
                     fw_output *out, fw_anneftcs_state *states);
void fw_ismc_run(const fw_ismc_params *p, fw_ismc_state *st, size_t n, const fw_input *in, fw_output *out,
                 fw_ismc_state *states);

/* ---- the generated scenario table (fw_scenarios.c, from generated/params.h) --------------- */

size_t fw_scenario_count(void);
const fw_scenario *fw_scenario_at(size_t i);           /* NULL past the end */
const fw_scenario *fw_scenario_find(const char *name); /* NULL for an unknown name */

/* ---- the layout, for a binding that mirrors these structs (ctypes) ------------------------ */

int32_t fw_max_centres(void);
/* sizeof of each struct, in the order: anneftcs params, anneftcs state, ismc params, ismc
 * state, diagnostics, input, output, scenario. A binding compares them with its own. */
size_t fw_struct_size(int32_t which);

#endif /* FW_CORE_H */
