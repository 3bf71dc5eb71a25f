/* E2E protection of hil's frames: the CRC and the receive side of the alive counter.
 *
 * What cantools cannot generate from the DBC (its comment says it, docs/ecu.md "The CRC" and
 * "The alive counter and its window" give it in full): CRC-8 SAE J1850 over the data id and
 * payload bytes 1..7, and the alive-counter check with its window and synchronisation, a
 * port of hil/links/checks/e2e.py (SequenceCheck) with the same statuses in the same order of
 * decisions, so that this receiver refuses exactly what hil's does.
 *
 * No heap, no I/O, no clock: times are given by the caller, in seconds of any monotonic base.
 */
#ifndef FW_E2E_H
#define FW_E2E_H

#include <stddef.h>
#include <stdint.h>

/* ---- CRC ------------------------------------------------------------------------------- */

/* CRC-8 SAE J1850: poly 0x1D, no reflection; the register after feeding p[0..n-1]. */
uint8_t fw_crc8_j1850_update(uint8_t crc, const uint8_t *p, size_t n);
/* The CRC of an 8-byte frame sent with `data_id` (the DBC id, whatever CAN id carries it):
 * register 0xFF, the id low byte then high byte, payload bytes 1..7, final XOR 0xFF.
 * fw_crc8_j1850_update(0xFF, "123456789", 9) ^ 0xFF is 0x4B. */
uint8_t fw_e2e_crc(uint16_t data_id, const uint8_t frame[8]);

/* ---- the alive counter, receiving ---------------------------------------------------------- */

#define FW_ALIVE_MODULO 16

/* hil.links.checks.e2e.SequenceSettings: how one receiver judges one frame kind's counter. */
typedef struct {
    int32_t max_delta;    /* largest accepted counter step */
    int32_t sync_frames;  /* frames of a new sequence before it is used */
    int32_t initial_sync; /* frames of the very first sequence */
    int32_t by_repeat;    /* only a byte-identical copy confirms a candidate (lockstep) */
    double silence;       /* s the reference must be silent before another sequence is adopted */
} fw_seq_settings;

/* AUTOSAR's statuses, as hil names them. */
typedef enum {
    FW_SEQ_OK = 0,        /* delta 1 */
    FW_SEQ_OKSOMELOST,    /* 1 < delta <= max_delta: delta - 1 lost */
    FW_SEQ_REPEATED,      /* delta 0, the same bytes: a re-send of the reference */
    FW_SEQ_WRONGSEQUENCE, /* anything else, while a reference lives */
    FW_SEQ_SYNC,          /* building the first sequence (no reference yet) */
    FW_SEQ_ADOPTED        /* a confirmed candidate becomes the reference */
} fw_seq_status;

#define FW_SEQ_ACCEPTING(st) ((st) == FW_SEQ_OK || (st) == FW_SEQ_OKSOMELOST || (st) == FW_SEQ_ADOPTED)

/* hil.links.checks.e2e.SequenceCheck: the reference (last accepted frame) and the candidate. */
typedef struct {
    fw_seq_settings set;
    int32_t has_ref;
    uint8_t ref_alive;
    uint8_t ref_data[8];
    double ref_time;
    int32_t has_cand;
    uint8_t cand_alive;
    uint8_t cand_data[8];
    int32_t cand_len;
} fw_seq;

void fw_seq_init(fw_seq *s, const fw_seq_settings *set);
/* Classify a frame with counter `alive` and payload `data` arriving at `now` (and advance the
 * candidate sequence); *lost gets the frames an OKSOMELOST skipped (0 otherwise). */
fw_seq_status fw_seq_check(fw_seq *s, uint8_t alive, const uint8_t data[8], double now, int32_t *lost);
/* Make this frame (checked and plausible) the reference; drop any candidate. */
void fw_seq_accept(fw_seq *s, uint8_t alive, const uint8_t data[8], double now);

#endif /* FW_E2E_H */
