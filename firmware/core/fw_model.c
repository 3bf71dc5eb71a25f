/* The nominal models of firmware_model/plant_models.py: x2' = G(x) + Q(x) u. */
#include "fw_core.h"

#include <math.h>

/* System (17): G = -2 x1 - x2 + e^x1, Q = 1 (Yang et al. 2013, paper Sec. 5.1). Written in the
 * Python source's order: ((-2 x1) - x2) + e^x1. */
static double g17(double x1, double x2) { return -2.0 * x1 - x2 + exp(x1); }

/* System (21): G = -x1 - 3 x2 + e^(0.8 x1), Q = 1 (paper Sec. 5.2). */
static double g21(double x1, double x2) { return -x1 - 3.0 * x2 + exp(0.8 * x1); }

fw_status fw_model_eval(int32_t model, double x1, double x2, double *g, double *q)
{
    /* Python's math.exp raises OverflowError where glibc's exp returns inf; both end as a
     * ModelError on G (here: G not finite), so the status agrees although the cause differs. */
    switch (model) {
    case FW_MODEL_SYSTEM17:
        *g = g17(x1, x2);
        *q = 1.0;
        return FW_OK;
    case FW_MODEL_SYSTEM21:
        *g = g21(x1, x2);
        *q = 1.0;
        return FW_OK;
    default:
        return FW_ERR_PARAMS;
    }
}

fw_status fw_model_check(double g, double q)
{
    /* The Python model's one test, `g * 0 == q * 0 != q`: g * 0 and q * 0 are both zero exactly
     * when g and q are finite (inf * 0 and nan * 0 are nan), and then q != 0. Kept as is: it is
     * the same predicate and costs no more than isfinite. */
    if (g * 0.0 == q * 0.0 && q * 0.0 != q)
        return FW_OK;
    /* ModelError.unusable: the first bad one is named. */
    if (!isfinite(g))
        return FW_ERR_G_NOT_FINITE;
    if (!isfinite(q))
        return FW_ERR_Q_NOT_FINITE;
    return FW_ERR_Q_ZERO;
}
