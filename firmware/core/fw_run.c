/* A sequence of steps in one call: what a replay of recorded inputs needs, and what lets the
 * back-to-back test run 100,000 steps without a foreign-function call per step. */
#include "fw_core.h"

#include <string.h>

void fw_anneftcs_run(const fw_anneftcs_params *p, fw_anneftcs_state *st, size_t n, const fw_input *in,
                     fw_output *out, fw_anneftcs_state *states)
{
    size_t i;
    for (i = 0; i < n; i++) {
        memset(&out[i], 0, sizeof out[i]);
        if (in[i].reset)
            fw_anneftcs_reset(p, st);
        if (in[i].restart)
            fw_anneftcs_restart_history(st);
        out[i].status = fw_anneftcs_step(p, st, in[i].x1, in[i].x2, in[i].adapt, in[i].periods, &out[i].u,
                                         &out[i].diag);
        if (states != NULL)
            states[i] = *st;
    }
}

void fw_ismc_run(const fw_ismc_params *p, fw_ismc_state *st, size_t n, const fw_input *in, fw_output *out,
                 fw_ismc_state *states)
{
    size_t i;
    for (i = 0; i < n; i++) {
        memset(&out[i], 0, sizeof out[i]);
        if (in[i].reset)
            fw_ismc_reset(p, st);
        if (in[i].restart)
            fw_ismc_restart_history(st);
        out[i].status = fw_ismc_step(p, st, in[i].x1, in[i].x2, in[i].adapt, in[i].periods, &out[i].u,
                                     &out[i].diag);
        if (states != NULL)
            states[i] = *st;
    }
}
