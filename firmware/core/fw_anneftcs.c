/* ANNEFTCS, as firmware_model/anneftcs.py runs it (see that module's docstring for the
 * discretisation: backward differences, the trapezoidal fault estimate, s from its closed-loop
 * identity without a previous sample, forward-Euler integrators, leakage, anti-windup).
 *
 * Every expression keeps the Python source's operand order and association (a + b + c is
 * (a + b) + c, -a * b is (-a) * b), and nothing is precomputed that Python computes each step
 * or the other way round unless the bits cannot differ: that is what makes the commands
 * bit-identical. */
#include "fw_core.h"

#include <math.h>

fw_status fw_anneftcs_check_params(const fw_anneftcs_params *p)
{
    int32_t i;
    double g, q;
    /* Written so that a nan fails each test, as AnneftcsParams's `not x > 0` does. */
    if (!(p->ts > 0.0) || !(p->c1 > 0.0) || !(p->c2 > 0.0) || !(p->k > 0.0) || !(p->learning_rate > 0.0)
        || !(p->delta > 0.0))
        return FW_ERR_PARAMS;
    if (fw_model_eval(p->model, 0.0, 0.0, &g, &q) != FW_OK)
        return FW_ERR_PARAMS;
    if (p->sign != FW_SIGN_SMOOTH && p->sign != FW_SIGN_TRUE)
        return FW_ERR_PARAMS;
    if (p->rbf.n_centres < 1 || p->rbf.n_centres > FW_MAX_CENTRES)
        return FW_ERR_PARAMS;
    for (i = 0; i < FW_RBF_INPUTS; i++)
        if (!(p->rbf.z_max[i] > p->rbf.z_min[i]))
            return FW_ERR_PARAMS;
    if (p->has_weight_bound && !(p->weight_bound > 0.0))
        return FW_ERR_PARAMS;
    if (p->has_u_max && !(p->u_max > 0.0))
        return FW_ERR_PARAMS;
    /* AnneftcsParams.__post_init__: the option combinations it refuses. */
    switch (p->leakage) {
    case FW_LEAK_NONE:
        break;
    case FW_LEAK_SIGMA:
        if (!(p->leakage_gain > 0.0) || !(p->ts * p->learning_rate * p->leakage_gain < 1.0))
            return FW_ERR_PARAMS;
        break;
    case FW_LEAK_E:
        if (!(p->leakage_gain > 0.0))
            return FW_ERR_PARAMS;
        break;
    default:
        return FW_ERR_PARAMS;
    }
    switch (p->anti_windup) {
    case FW_AW_NONE:
        break;
    case FW_AW_CONDITIONAL:
        if (!p->has_u_max)
            return FW_ERR_PARAMS;
        break;
    case FW_AW_BACK_CALCULATION:
        if (!p->has_u_max || !(p->anti_windup_time >= p->ts))
            return FW_ERR_PARAMS;
        break;
    default:
        return FW_ERR_PARAMS;
    }
    return FW_OK;
}

void fw_anneftcs_reset(const fw_anneftcs_params *p, fw_anneftcs_state *st)
{
    int32_t i;
    for (i = 0; i < FW_MAX_CENTRES; i++)
        st->weights[i] = i < p->rbf.n_centres ? p->initial_weights[i] : 0.0;
    st->u2 = 0.0;
    st->d_hat = 0.0;
    st->prev_x1 = 0.0;
    st->prev_x2 = 0.0;
    st->has_prev = 0;
}

void fw_anneftcs_restart_history(fw_anneftcs_state *st)
{
    st->prev_x1 = 0.0;
    st->prev_x2 = 0.0;
    st->has_prev = 0;
}

fw_status fw_anneftcs_step(const fw_anneftcs_params *p, fw_anneftcs_state *st, double x1, double x2,
                           int adapt, int periods, double *u_out, fw_diagnostics *diag)
{
    const int32_t n = p->rbf.n_centres;
    const double ts = p->ts;
    double phi[FW_MAX_CENTRES];
    double z[FW_RBF_INPUTS];
    double span = ts;
    double fhat = 0.0;
    double d_hat, s, g, q, u1, v, u;
    const double u2_now = st->u2;
    int32_t saturated = 0;
    int32_t i;
    fw_status status;

    if (n < 1 || n > FW_MAX_CENTRES) /* never from a generated table; guards the arrays */
        return FW_ERR_PARAMS;
    /* Differences span the time between the two samples; the integrators advance one
     * controller period per step regardless (anneftcs.py says why). Python computes
     * ts * periods only for periods != 1: for 1 the product is ts anyway. */
    if (periods != 1) {
        if (periods < 1)
            return FW_ERR_PERIODS;
        span = ts * (double)periods;
    }
    z[0] = x1;
    z[1] = x2;
    z[2] = st->d_hat; /* d_hat(k-1), eq. (23) */
    fw_rbf_basis(&p->rbf, z, phi);
    for (i = 0; i < n; i++)
        fhat += st->weights[i] * phi[i];

    if (!st->has_prev) {
        /* No consecutive previous sample: s from its closed-loop identity (A3), s = c1 f + u2. */
        d_hat = st->d_hat;
        s = p->c1 * d_hat + u2_now;
    } else {
        const double dx1 = (x1 - st->prev_x1) / span;
        const double dx2 = (x2 - st->prev_x2) / span;
        d_hat = dx1 - 0.5 * (x2 + st->prev_x2);
        s = p->c1 * dx1 + dx2 + fhat + p->c2 * x1;
    }

    status = fw_model_eval(p->model, x1, x2, &g, &q);
    if (status != FW_OK)
        return status;
    status = fw_model_check(g, q);
    if (status != FW_OK)
        return status; /* before any state changes, as the Python model raises */
    u1 = -g - p->c1 * x2 - fhat - p->c2 * x1;
    v = u1 + u2_now;
    u = v / q;
    if (p->has_u_max && fabs(u) > p->u_max) {
        u = copysign(p->u_max, u);
        saturated = 1;
    }

    if (adapt) {
        const double gain = ts * p->learning_rate * s;
        double du2;
        if (p->leakage == FW_LEAK_SIGMA) { /* W' = (1/gamma)(s phi - sigma W) */
            /* Anneftcs.__init__'s _sigma_keep, 1 - (ts (1/gamma)) sigma: the same bits each time. */
            const double keep = 1.0 - ts * p->learning_rate * p->leakage_gain;
            for (i = 0; i < n; i++)
                st->weights[i] = keep * st->weights[i] + gain * phi[i];
        } else if (p->leakage == FW_LEAK_E) { /* W' = (1/gamma)(s phi - nu |s| W) */
            const double e_rate = ts * p->learning_rate * p->leakage_gain;
            double keep = 1.0 - e_rate * fabs(s);
            /* Python's max(0.0, keep): keep only when it is > 0 (a nan gives 0.0 there too). */
            if (!(keep > 0.0))
                keep = 0.0;
            for (i = 0; i < n; i++)
                st->weights[i] = keep * st->weights[i] + gain * phi[i];
        } else { /* the paper's (A6) */
            for (i = 0; i < n; i++)
                st->weights[i] = st->weights[i] + gain * phi[i];
        }
        if (p->has_weight_bound) {
            /* Projection onto ||W|| <= M. Python's sum() adds in order from 0 on CPython 3.11
             * (3.12 made it compensated; see firmware/README.md). */
            double norm2 = 0.0;
            double norm;
            for (i = 0; i < n; i++)
                norm2 += st->weights[i] * st->weights[i];
            norm = sqrt(norm2);
            if (norm > p->weight_bound) {
                const double factor = p->weight_bound / norm;
                for (i = 0; i < n; i++)
                    st->weights[i] = st->weights[i] * factor;
            }
        }
        du2 = -p->c1 * fhat
              - p->k * (p->sign == FW_SIGN_TRUE ? fw_true_sign(s) : fw_smooth_sign(s, p->delta));
        if (saturated) {
            /* v - q u is how far the unsaturated command lies beyond what the plant gets. */
            if (p->anti_windup == FW_AW_CONDITIONAL) {
                if (du2 * (v - q * u) > 0.0) /* integrating would wind further into the limit */
                    du2 = 0.0;
            } else if (p->anti_windup == FW_AW_BACK_CALCULATION) {
                /* Anneftcs.__init__'s _aw_back_gain = 1 / Tt, the same bits each time. */
                du2 += (q * u - v) * (1.0 / p->anti_windup_time);
            }
        }
        st->u2 = p->integrator ? u2_now + ts * du2 : 0.0;
    }
    st->d_hat = d_hat;
    st->prev_x1 = x1;
    st->prev_x2 = x2;
    st->has_prev = 1;

    *u_out = u;
    if (diag != NULL) {
        diag->s = s;
        diag->fhat = fhat;
        diag->fault_estimate = d_hat;
        diag->u1 = u1;
        diag->u2 = u2_now; /* the u2 that went into this command */
        diag->u = u;
        diag->saturated = saturated;
    }
    return FW_OK;
}
