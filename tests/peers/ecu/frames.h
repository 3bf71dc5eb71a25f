/* The hil frame layout (hil/configs/hil.dbc, E2E profile crc8), from docs/ecu.md "The frames". */
#ifndef ECU_FRAMES_H
#define ECU_FRAMES_H

#include <stddef.h>
#include <stdint.h>

#define ID_PLANT_STATE 0x120
#define ID_ACTUATOR_COMMAND 0x121
#define ID_FAULT_TRUTH 0x122
#define ID_CONTROLLER_STATUS 0x123

#define FLAG_SATURATED 0x1
#define FLAG_SAFE 0x2

enum mode { MODE_INIT = 0, MODE_RUN = 1, MODE_SAFE = 2, MODE_STOPPED = 3 };

uint8_t crc8_j1850_update(uint8_t crc, const uint8_t *p, size_t n);
uint8_t hil_e2e_crc(uint16_t data_id, const uint8_t frame[8]);

/* Intel (little-endian) bit fields */
void put_bits(uint8_t f[8], int start, int len, uint32_t raw);
uint32_t get_bits(const uint8_t f[8], int start, int len);

/* value -> raw (two's complement, n bits, masked); *sat set to 1 when saturated */
uint32_t encode_signed(double value, double scale, int n, int *sat);
/* raw -> value; returns 0 for the not-a-number marker, 1 otherwise */
int decode_signed(uint32_t raw, double scale, int n, double *value);

struct plant_state {
    unsigned alive, flags;
    double x1, x2;
};

/* PlantState decode without checks except the NaN marker; returns 0 on a marker (non_finite) */
int decode_plant_state(const uint8_t f[8], struct plant_state *ps);
void encode_plant_state(uint8_t f[8], unsigned alive, double x1, double x2, int safe);

void encode_actuator_command(uint8_t f[8], unsigned alive, double u, int safe, unsigned ack_alive, unsigned cycle);
void encode_controller_status(uint8_t f[8], unsigned alive, enum mode mode, double fault_estimate, double s,
                              unsigned overruns);
/* ActuatorCommand decode (tests): returns 0 on a NaN marker */
int decode_actuator_command(const uint8_t f[8], double *u, unsigned *alive, unsigned *flags, unsigned *ack,
                            unsigned *cycle);

#endif
