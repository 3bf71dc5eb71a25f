/* E2E: CRC-8 SAE J1850 and the alive-counter receive check (see fw_e2e.h). */
#include "fw_e2e.h"

#include <string.h>

uint8_t fw_crc8_j1850_update(uint8_t crc, const uint8_t *p, size_t n)
{
    /* Bitwise, not a 256-byte table: 9 bytes per frame, and a small target keeps its flash. */
    for (size_t i = 0; i < n; i++) {
        crc ^= p[i];
        for (int b = 0; b < 8; b++)
            crc = (crc & 0x80u) ? (uint8_t)((uint8_t)(crc << 1) ^ 0x1Du) : (uint8_t)(crc << 1);
    }
    return crc;
}

uint8_t fw_e2e_crc(uint16_t data_id, const uint8_t frame[8])
{
    const uint8_t id[2] = {(uint8_t)(data_id & 0xFFu), (uint8_t)(data_id >> 8)};
    uint8_t crc = fw_crc8_j1850_update(0xFFu, id, 2);
    crc = fw_crc8_j1850_update(crc, &frame[1], 7);
    return (uint8_t)(crc ^ 0xFFu);
}

void fw_seq_init(fw_seq *s, const fw_seq_settings *set)
{
    memset(s, 0, sizeof *s);
    s->set = *set;
}

static int32_t delta_of(uint8_t alive, uint8_t ref)
{
    return (int32_t)((alive - ref) & (FW_ALIVE_MODULO - 1));
}

fw_seq_status fw_seq_check(fw_seq *s, uint8_t alive, const uint8_t data[8], double now, int32_t *lost)
{
    *lost = 0;
    if (s->has_ref) {
        int32_t delta = delta_of(alive, s->ref_alive);
        if (delta == 0 && memcmp(data, s->ref_data, 8) == 0) {
            s->ref_time = now; /* the reference's sender is alive (a lockstep sender re-sends) */
            return FW_SEQ_REPEATED;
        }
        if (delta >= 1 && delta <= s->set.max_delta) {
            *lost = delta - 1;
            return delta == 1 ? FW_SEQ_OK : FW_SEQ_OKSOMELOST;
        }
    }
    /* Out of sequence with the reference (or none yet): build or restart a candidate. */
    int32_t confirms = 0;
    if (s->has_cand) {
        int32_t repeat = alive == s->cand_alive && memcmp(data, s->cand_data, 8) == 0;
        int32_t d = delta_of(alive, s->cand_alive);
        confirms = repeat || (!s->set.by_repeat && d >= 1 && d <= s->set.max_delta);
    }
    s->cand_len = confirms ? s->cand_len + 1 : 1;
    s->has_cand = 1;
    s->cand_alive = alive;
    memcpy(s->cand_data, data, 8);
    int32_t needed;
    int32_t silent;
    if (!s->has_ref) {
        needed = s->set.initial_sync;
        silent = 1;
    } else {
        needed = s->set.sync_frames;
        silent = now - s->ref_time >= s->set.silence;
    }
    if (s->cand_len >= needed && silent)
        return FW_SEQ_ADOPTED;
    return s->has_ref ? FW_SEQ_WRONGSEQUENCE : FW_SEQ_SYNC;
}

void fw_seq_accept(fw_seq *s, uint8_t alive, const uint8_t data[8], double now)
{
    s->has_ref = 1;
    s->ref_alive = alive;
    memcpy(s->ref_data, data, 8);
    s->ref_time = now;
    s->has_cand = 0;
    s->cand_len = 0;
}
