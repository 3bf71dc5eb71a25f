/* Frame layer from docs/ecu.md ("The frames", "Encoding a value", "The CRC") and hil.dbc. */
#include "frames.h"

#include <math.h>

uint8_t crc8_j1850_update(uint8_t crc, const uint8_t *p, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        crc ^= p[i];
        for (int b = 0; b < 8; b++) crc = (crc & 0x80) ? (uint8_t)((crc << 1) ^ 0x1D) : (uint8_t)(crc << 1);
    }
    return crc;
}

uint8_t hil_e2e_crc(uint16_t data_id, const uint8_t frame[8])
{
    const uint8_t id[2] = {(uint8_t)(data_id & 0xFF), (uint8_t)(data_id >> 8)};
    uint8_t crc = crc8_j1850_update(0xFF, id, 2);
    crc = crc8_j1850_update(crc, &frame[1], 7);
    return crc ^ 0xFF;
}

void put_bits(uint8_t f[8], int start, int len, uint32_t raw)
{
    for (int i = 0; i < len; i++) {
        int bit = start + i;
        uint8_t m = (uint8_t)(1u << (bit & 7));
        if ((raw >> i) & 1u) f[bit >> 3] |= m;
        else f[bit >> 3] &= (uint8_t)~m;
    }
}

uint32_t get_bits(const uint8_t f[8], int start, int len)
{
    uint32_t v = 0;
    for (int i = 0; i < len; i++) {
        int bit = start + i;
        if ((f[bit >> 3] >> (bit & 7)) & 1u) v |= 1u << i;
    }
    return v;
}

uint32_t encode_signed(double value, double scale, int n, int *sat)
{
    const int64_t max = ((int64_t)1 << (n - 1)) - 1;
    const uint32_t mask = (n == 32) ? 0xFFFFFFFFu : ((1u << n) - 1u);
    int64_t raw;
    if (!isfinite(value)) {
        raw = -max - 1; /* the not-a-number marker */
    } else {
        double q = value / scale;
        if (q >= (double)max + 0.5) {
            raw = max;
            *sat = 1;
        } else if (q <= -(double)max - 0.5) {
            raw = -max;
            *sat = 1;
        } else {
            raw = (int64_t)nearbyint(q); /* ties to even in the default rounding mode */
        }
    }
    return (uint32_t)raw & mask;
}

int decode_signed(uint32_t raw, double scale, int n, double *value)
{
    int64_t v = (int64_t)raw;
    if (raw & (1u << (n - 1))) v -= (int64_t)1 << n;
    if (v == -((int64_t)1 << (n - 1))) {
        *value = NAN;
        return 0;
    }
    *value = (double)v * scale;
    return 1;
}

int decode_plant_state(const uint8_t f[8], struct plant_state *ps)
{
    ps->alive = get_bits(f, 8, 4);
    ps->flags = get_bits(f, 12, 4);
    int ok1 = decode_signed(get_bits(f, 16, 24), 1e-05, 24, &ps->x1);
    int ok2 = decode_signed(get_bits(f, 40, 24), 1e-05, 24, &ps->x2);
    return ok1 && ok2;
}

void encode_plant_state(uint8_t f[8], unsigned alive, double x1, double x2, int safe)
{
    int sat = 0;
    for (int i = 0; i < 8; i++) f[i] = 0;
    uint32_t r1 = encode_signed(x1, 1e-05, 24, &sat);
    uint32_t r2 = encode_signed(x2, 1e-05, 24, &sat);
    put_bits(f, 8, 4, alive & 0xF);
    put_bits(f, 12, 4, (unsigned)(sat ? FLAG_SATURATED : 0) | (unsigned)(safe ? FLAG_SAFE : 0));
    put_bits(f, 16, 24, r1);
    put_bits(f, 40, 24, r2);
    f[0] = hil_e2e_crc(ID_PLANT_STATE, f);
}

void encode_actuator_command(uint8_t f[8], unsigned alive, double u, int safe, unsigned ack_alive, unsigned cycle)
{
    int sat = 0;
    for (int i = 0; i < 8; i++) f[i] = 0;
    uint32_t ru = encode_signed(u, 1e-4, 24, &sat);
    put_bits(f, 8, 4, alive & 0xF);
    put_bits(f, 12, 4, (unsigned)(sat ? FLAG_SATURATED : 0) | (unsigned)(safe ? FLAG_SAFE : 0));
    put_bits(f, 16, 24, ru);
    put_bits(f, 40, 4, ack_alive & 0xF);
    put_bits(f, 44, 4, 0); /* reserved */
    put_bits(f, 48, 16, cycle & 0xFFFF);
    f[0] = hil_e2e_crc(ID_ACTUATOR_COMMAND, f);
}

void encode_controller_status(uint8_t f[8], unsigned alive, enum mode mode, double fault_estimate, double s,
                              unsigned overruns)
{
    int sat = 0; /* ControllerStatus has no Flags: its saturation is not reported */
    for (int i = 0; i < 8; i++) f[i] = 0;
    put_bits(f, 8, 4, alive & 0xF);
    put_bits(f, 12, 4, (unsigned)mode & 0xF);
    put_bits(f, 16, 16, encode_signed(fault_estimate, 0.001, 16, &sat));
    put_bits(f, 32, 16, encode_signed(s, 0.01, 16, &sat));
    put_bits(f, 48, 16, overruns > 65535u ? 65535u : overruns);
    f[0] = hil_e2e_crc(ID_CONTROLLER_STATUS, f);
}

int decode_actuator_command(const uint8_t f[8], double *u, unsigned *alive, unsigned *flags, unsigned *ack,
                            unsigned *cycle)
{
    *alive = get_bits(f, 8, 4);
    *flags = get_bits(f, 12, 4);
    *ack = get_bits(f, 40, 4);
    *cycle = get_bits(f, 48, 16);
    return decode_signed(get_bits(f, 16, 24), 1e-4, 24, u);
}
