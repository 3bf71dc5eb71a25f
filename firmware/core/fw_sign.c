/* Sign functions of firmware_model/sign.py. */
#include "fw_core.h"

#include <math.h>

double fw_true_sign(double s)
{
    /* Two comparisons, as in Python: a nan falls through both and gives 0. */
    if (s > 0.0)
        return 1.0;
    if (s < 0.0)
        return -1.0;
    return 0.0;
}

double fw_smooth_sign(double s, double delta) { return s / (fabs(s) + delta); }
