/* The generated node settings by name (generated/node_params.h, from hil's own settings). */
#include <string.h>

#include "../generated/node_params.h"
#include "fw_node.h"

const fw_node_params *fw_node_params_find(const char *scenario, int32_t lockstep)
{
    for (size_t i = 0; i < FW_NODE_SCENARIO_COUNT; i++)
        if (strcmp(FW_NODE_SCENARIOS[i].name, scenario) == 0)
            return lockstep ? FW_NODE_SCENARIOS[i].lockstep : FW_NODE_SCENARIOS[i].realtime;
    return NULL;
}
