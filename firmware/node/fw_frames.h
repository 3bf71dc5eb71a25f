/* The controller's frames, over the generated frame layer (generated/hil.h, cantools).
 *
 * cantools packs and unpacks the raw signals at the DBC's bits; this adds what the DBC cannot
 * say and hil's codec does (hil/links/can/layout.py, ValueSignal; docs/ecu.md "The frames"):
 * a value goes out as round-half-even(value / scale), saturated at +-raw_max with Flags bit 0
 * set, NaN and +-inf as the not-a-number marker (the most negative raw value); a received raw
 * value is raw * scale, the marker refused. Then the CRC in byte 0. The same doubles, the same
 * rounding, so the bytes equal hil's encoder's for every value.
 */
#ifndef FW_FRAMES_H
#define FW_FRAMES_H

#include <stdint.h>

#include "../generated/hil.h"
#include "../generated/hil_signals.h"

/* Flags (byte 1, bits 4-7) of PlantState, ActuatorCommand, FaultTruth: the DBC comments. */
#define FW_FLAG_SATURATED 0x1u
#define FW_FLAG_SAFE 0x2u

/* The modes of ControllerStatus (the DBC's value table; hil.values.MODES in that order). */
typedef enum {
    FW_MODE_INIT = HIL_CONTROLLER_STATUS_MODE_INIT_CHOICE,
    FW_MODE_RUN = HIL_CONTROLLER_STATUS_MODE_RUN_CHOICE,
    FW_MODE_SAFE = HIL_CONTROLLER_STATUS_MODE_SAFE_CHOICE,
    FW_MODE_STOPPED = HIL_CONTROLLER_STATUS_MODE_STOPPED_CHOICE
} fw_mode;

/* A value signal's conversion constants (generated/hil_signals.h). */
typedef struct {
    double scale;
    int32_t raw_max; /* +-raw_max is the representable range */
    int32_t nan_raw; /* -(raw_max + 1): the not-a-number marker */
} fw_value_signal;

extern const fw_value_signal FW_SIG_X1, FW_SIG_X2, FW_SIG_U, FW_SIG_FAULT_ESTIMATE, FW_SIG_S;

/* value -> raw; *saturated set to 1 when the value was clamped (0 otherwise, and for NaN). */
int32_t fw_value_to_raw(const fw_value_signal *sig, double value, int *saturated);
/* raw -> value; 0 for the not-a-number marker (*value untouched), 1 otherwise. */
int fw_raw_to_value(const fw_value_signal *sig, int32_t raw, double *value);

/* A decoded PlantState (only its CRC checked before: see fw_rx.h for the rest). */
typedef struct {
    uint8_t alive;
    uint8_t flags;
    double x1;
    double x2;
} fw_plant_state;

/* 0 when X1 or X2 carries the not-a-number marker (non_finite), 1 otherwise. */
int fw_decode_plant_state(const uint8_t data[8], fw_plant_state *out);

/* The frames the controller sends, CRC stamped; return whether a value saturated. */
int fw_encode_actuator_command(uint8_t out[8], uint8_t alive, double u, int safe, uint8_t ack_alive,
                               uint16_t cycle);
int fw_encode_controller_status(uint8_t out[8], uint8_t alive, fw_mode mode, double fault_estimate, double s,
                                uint32_t overruns);

#endif /* FW_FRAMES_H */
