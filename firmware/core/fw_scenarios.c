/* The built-in scenarios' parameter sets, by name: generated/params.h (python -m
 * firmware.gen_params) is the only place they are written. */
#include "fw_core.h"

#include <string.h>

#include "../generated/params.h"

size_t fw_scenario_count(void) { return FW_SCENARIO_COUNT; }

const fw_scenario *fw_scenario_at(size_t i) { return i < FW_SCENARIO_COUNT ? &FW_SCENARIOS[i] : NULL; }

const fw_scenario *fw_scenario_find(const char *name)
{
    size_t i;
    if (name == NULL)
        return NULL;
    for (i = 0; i < FW_SCENARIO_COUNT; i++)
        if (strcmp(FW_SCENARIOS[i].name, name) == 0)
            return &FW_SCENARIOS[i];
    return NULL;
}
