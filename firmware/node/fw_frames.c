/* The controller's frames: hil's value conversion over cantools' pack/unpack (see fw_frames.h). */
#include "fw_frames.h"

#include <math.h>

#include "fw_e2e.h"

const fw_value_signal FW_SIG_X1 = {HIL_PLANT_STATE_X1_SCALE, HIL_PLANT_STATE_X1_RAW_MAX, HIL_PLANT_STATE_X1_NAN_RAW};
const fw_value_signal FW_SIG_X2 = {HIL_PLANT_STATE_X2_SCALE, HIL_PLANT_STATE_X2_RAW_MAX, HIL_PLANT_STATE_X2_NAN_RAW};
const fw_value_signal FW_SIG_U = {HIL_ACTUATOR_COMMAND_U_SCALE, HIL_ACTUATOR_COMMAND_U_RAW_MAX,
                                  HIL_ACTUATOR_COMMAND_U_NAN_RAW};
const fw_value_signal FW_SIG_FAULT_ESTIMATE = {HIL_CONTROLLER_STATUS_FAULT_ESTIMATE_SCALE,
                                               HIL_CONTROLLER_STATUS_FAULT_ESTIMATE_RAW_MAX,
                                               HIL_CONTROLLER_STATUS_FAULT_ESTIMATE_NAN_RAW};
const fw_value_signal FW_SIG_S = {HIL_CONTROLLER_STATUS_S_SCALE, HIL_CONTROLLER_STATUS_S_RAW_MAX,
                                  HIL_CONTROLLER_STATUS_S_NAN_RAW};

int32_t fw_value_to_raw(const fw_value_signal *sig, double value, int *saturated)
{
    *saturated = 0;
    if (!isfinite(value))
        return sig->nan_raw;
    /* ValueSignal.to_raw: q = value / scale (a division, as Python's), compared with the
     * representable range widened by half a step before rounding; a huge value divides to +-inf
     * and saturates here too. */
    double q = value / sig->scale;
    if (q >= (double)sig->raw_max + 0.5) {
        *saturated = 1;
        return sig->raw_max;
    }
    if (q <= (double)(-sig->raw_max) - 0.5) {
        *saturated = 1;
        return -sig->raw_max; /* never the marker */
    }
    /* Python's round() rounds half to even; so does nearbyint in the default rounding mode
     * (nobody here changes it). Within +-raw_max + 0.5 the result fits an int32_t. */
    return (int32_t)nearbyint(q);
}

int fw_raw_to_value(const fw_value_signal *sig, int32_t raw, double *value)
{
    if (raw == sig->nan_raw)
        return 0;
    *value = (double)raw * sig->scale; /* cantools' raw * scale + 0: the same double */
    return 1;
}

int fw_decode_plant_state(const uint8_t data[8], fw_plant_state *out)
{
    struct hil_plant_state_t m;
    (void)hil_plant_state_unpack(&m, data, 8);
    out->alive = m.alive;
    out->flags = m.flags;
    /* X1 first, as hil's decoder reads it: either marker refuses the frame. */
    return fw_raw_to_value(&FW_SIG_X1, m.x1, &out->x1) && fw_raw_to_value(&FW_SIG_X2, m.x2, &out->x2);
}

int fw_encode_actuator_command(uint8_t out[8], uint8_t alive, double u, int safe, uint8_t ack_alive,
                               uint16_t cycle)
{
    struct hil_actuator_command_t m;
    int sat;
    (void)hil_actuator_command_init(&m);
    m.u = fw_value_to_raw(&FW_SIG_U, u, &sat);
    m.alive = (uint8_t)(alive & 0xFu);
    m.flags = (uint8_t)((sat ? FW_FLAG_SATURATED : 0u) | (safe ? FW_FLAG_SAFE : 0u));
    m.ack_alive = (uint8_t)(ack_alive & 0xFu);
    m.cycle = cycle;
    (void)hil_actuator_command_pack(out, &m, 8);
    out[0] = fw_e2e_crc(HIL_ACTUATOR_COMMAND_FRAME_ID, out);
    return sat;
}

int fw_encode_controller_status(uint8_t out[8], uint8_t alive, fw_mode mode, double fault_estimate, double s,
                                uint32_t overruns)
{
    struct hil_controller_status_t m;
    int sat1, sat2;
    (void)hil_controller_status_init(&m);
    m.alive = (uint8_t)(alive & 0xFu);
    m.mode = (uint8_t)mode;
    m.fault_estimate = (int16_t)fw_value_to_raw(&FW_SIG_FAULT_ESTIMATE, fault_estimate, &sat1);
    m.s = (int16_t)fw_value_to_raw(&FW_SIG_S, s, &sat2);
    m.overruns = (uint16_t)(overruns > HIL_CONTROLLER_STATUS_OVERRUNS_RAW_MAX ? HIL_CONTROLLER_STATUS_OVERRUNS_RAW_MAX
                                                                              : overruns);
    (void)hil_controller_status_pack(out, &m, 8);
    out[0] = fw_e2e_crc(HIL_CONTROLLER_STATUS_FRAME_ID, out);
    return sat1 || sat2;
}
