/* The integral sliding mode baseline of firmware_model/ismc.py (Yang et al. 2013, Sec. 5.1):
 * s = x2 + c1 x1 + c2 eta (19), u = -Q^-1 (G + c1 x2 + c2 x1 + k sgn(s)) (20), with the
 * integral eta of x1 by forward Euler from zero. */
#include "fw_core.h"

#include <math.h>

fw_status fw_ismc_check_params(const fw_ismc_params *p)
{
    double g, q;
    if (!(p->ts > 0.0) || !(p->c1 > 0.0) || !(p->c2 > 0.0) || !(p->k > 0.0) || !(p->delta > 0.0))
        return FW_ERR_PARAMS;
    if (fw_model_eval(p->model, 0.0, 0.0, &g, &q) != FW_OK)
        return FW_ERR_PARAMS;
    if (p->sign != FW_SIGN_SMOOTH && p->sign != FW_SIGN_TRUE)
        return FW_ERR_PARAMS;
    if (p->has_u_max && !(p->u_max > 0.0))
        return FW_ERR_PARAMS;
    return FW_OK;
}

void fw_ismc_reset(const fw_ismc_params *p, fw_ismc_state *st)
{
    (void)p;
    st->integral_x1 = 0.0;
}

void fw_ismc_restart_history(fw_ismc_state *st) { (void)st; }

fw_status fw_ismc_step(const fw_ismc_params *p, fw_ismc_state *st, double x1, double x2, int adapt,
                       int periods, double *u_out, fw_diagnostics *diag)
{
    const double eta = st->integral_x1;
    double s, g, q, u1, u2, u;
    int32_t saturated = 0;
    fw_status status;

    /* Checked, then unused: ISMC differences nothing, and its integral advances one period per
     * step also after a gap (the lost samples' x1 is unknown). */
    if (periods < 1)
        return FW_ERR_PERIODS;
    s = x2 + p->c1 * x1 + p->c2 * eta;
    status = fw_model_eval(p->model, x1, x2, &g, &q);
    if (status != FW_OK)
        return status;
    status = fw_model_check(g, q);
    if (status != FW_OK)
        return status;
    u1 = -(g + p->c1 * x2 + p->c2 * x1);
    u2 = -p->k * (p->sign == FW_SIGN_TRUE ? fw_true_sign(s) : fw_smooth_sign(s, p->delta));
    u = (u1 + u2) / q;
    if (p->has_u_max && fabs(u) > p->u_max) {
        u = copysign(p->u_max, u);
        saturated = 1;
    }
    if (adapt)
        st->integral_x1 = eta + p->ts * x1;

    *u_out = u;
    if (diag != NULL) {
        diag->s = s;
        diag->fhat = 0.0; /* no fault estimator: one log layout for both controllers */
        diag->fault_estimate = 0.0;
        diag->u1 = u1;
        diag->u2 = u2;
        diag->u = u;
        diag->saturated = saturated;
    }
    return FW_OK;
}
