/* The struct layout as this build compiled it, so that a binding (firmware/binding.py, ctypes)
 * can refuse a library whose FW_MAX_CENTRES or struct sizes differ from its own. */
#include "fw_core.h"

int32_t fw_max_centres(void) { return FW_MAX_CENTRES; }

size_t fw_struct_size(int32_t which)
{
    switch (which) {
    case 0:
        return sizeof(fw_anneftcs_params);
    case 1:
        return sizeof(fw_anneftcs_state);
    case 2:
        return sizeof(fw_ismc_params);
    case 3:
        return sizeof(fw_ismc_state);
    case 4:
        return sizeof(fw_diagnostics);
    case 5:
        return sizeof(fw_input);
    case 6:
        return sizeof(fw_output);
    case 7:
        return sizeof(fw_scenario);
    default:
        return 0;
    }
}
