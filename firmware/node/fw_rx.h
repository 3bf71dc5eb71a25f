/* The controller's receiver: every frame from the bus, PlantState checked as hil's controller
 * port checks it (hil/links/can/codec.py Decoder.decode with the settings hil.links.open.
 * receive_settings gives the controller), in the same order, with hil's reason names:
 *
 *   unknown_id, wrong_length, bad_crc, non_finite, implausible (limits), stale (REPEATED),
 *   wrong_sequence, sync (held back while synchronising: not a rejection), implausible (the
 *   change per sample since the last accepted state).
 *
 * FaultTruth is for logs and evaluation only: it is recognised by its id and ignored (never
 * decoded, never a refusal). A refused frame never moves the counter reference.
 */
#ifndef FW_RX_H
#define FW_RX_H

#include <stddef.h>
#include <stdint.h>

#include "fw_e2e.h"
#include "fw_frames.h"

/* What the receiver refuses, from the scenario (generated/node_params.h): the counter rules of
 * PlantState and [hil.plausibility]'s limits and rates (per sample: rate x Ts, as hil computes
 * it, so that n samples allow exactly n * per_sample). */
typedef struct {
    fw_seq_settings seq;
    double x1_min, x1_max;
    double x2_min, x2_max;
    double dx1_per_sample;
    double dx2_per_sample;
} fw_rx_params;

typedef enum {
    FW_RX_ACCEPTED = 0, /* OK, OKSOMELOST or ADOPTED: a fresh state */
    FW_RX_UNKNOWN_ID,
    FW_RX_WRONG_LENGTH,
    FW_RX_BAD_CRC,
    FW_RX_NON_FINITE,
    FW_RX_IMPLAUSIBLE,
    FW_RX_STALE,          /* a byte-identical repeat of the last accepted state (lockstep: answer it again) */
    FW_RX_WRONG_SEQUENCE,
    FW_RX_SYNC,           /* held back while synchronising (not a rejection) */
    FW_RX_IGNORED,        /* FaultTruth: never used for control */
    FW_RX_VERDICTS
} fw_rx_verdict;

/* hil's reason name of a verdict ("accepted", "unknown_id", ..., "sync", "ignored"). */
const char *fw_rx_verdict_name(int32_t verdict);
/* Whether a verdict is a refusal (counted as rejected: not accepted, sync or ignored). */
int fw_rx_refused(int32_t verdict);

typedef struct {
    fw_rx_params p;
    fw_seq seq;
    int32_t has_prev;       /* the last accepted state, for the change check */
    double prev_x1, prev_x2;
    uint32_t counts[FW_RX_VERDICTS];
    uint32_t lost;          /* states skipped within the window (OKSOMELOST) */
    uint32_t adopted;       /* sequences adopted, the first included */
} fw_rx;

/* One accepted state, and how it came. */
typedef struct {
    fw_plant_state state;
    int32_t lost;    /* states skipped before it (0 unless OKSOMELOST) */
    int32_t adopted; /* it confirmed a new sequence */
} fw_rx_state;

void fw_rx_init(fw_rx *rx, const fw_rx_params *p);
/* One frame from the bus arriving at `now` (s). *out is written for FW_RX_ACCEPTED only. */
fw_rx_verdict fw_rx_frame(fw_rx *rx, uint32_t id, int32_t extended, const uint8_t *data, size_t len, double now,
                          fw_rx_state *out);

/* For a binding (ctypes): the struct's size. */
size_t fw_rx_size(void);

#endif /* FW_RX_H */
