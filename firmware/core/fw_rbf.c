/* The Gaussian RBF layer of firmware_model/rbf.py, eqs. (3), (4) and (9). */
#include "fw_core.h"

#include <math.h>

void fw_rbf_basis(const fw_rbf_layout *rbf, const double z[FW_RBF_INPUTS], double phi[FW_MAX_CENTRES])
{
    /* RbfLayout.scale: the range z_max - z_min is worked out each time and divided by, as in
     * Python (a stored reciprocal would round differently). */
    const double a0 = (z[0] - rbf->z_min[0]) / (rbf->z_max[0] - rbf->z_min[0]);
    const double a1 = (z[1] - rbf->z_min[1]) / (rbf->z_max[1] - rbf->z_min[1]);
    const double a2 = (z[2] - rbf->z_min[2]) / (rbf->z_max[2] - rbf->z_min[2]);
    int32_t i;
    for (i = 0; i < rbf->n_centres; i++) {
        const double d0 = a0 - rbf->centres[i][0];
        const double d1 = a1 - rbf->centres[i][1];
        const double d2 = a2 - rbf->centres[i][2];
        /* ((d0 d0 + d1 d1) + d2 d2), negated, times 1/sigma^2: RbfLayout.basis's 3-D branch
         * (whose general loop starts from 0.0 and so gives the same bits). */
        phi[i] = exp(-(d0 * d0 + d1 * d1 + d2 * d2) * rbf->inv_sigma2[i]);
    }
}
