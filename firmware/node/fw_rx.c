/* The controller's receiver (see fw_rx.h): hil's Decoder.decode for PlantState, step by step. */
#include "fw_rx.h"

#include <math.h>
#include <string.h>

static const char *const NAMES[FW_RX_VERDICTS] = {
    "accepted", "unknown_id", "wrong_length", "bad_crc", "non_finite", "implausible",
    "stale",    "wrong_sequence", "sync", "ignored",
};

const char *fw_rx_verdict_name(int32_t verdict)
{
    return verdict >= 0 && verdict < FW_RX_VERDICTS ? NAMES[verdict] : "?";
}

int fw_rx_refused(int32_t verdict)
{
    return verdict != FW_RX_ACCEPTED && verdict != FW_RX_SYNC && verdict != FW_RX_IGNORED;
}

void fw_rx_init(fw_rx *rx, const fw_rx_params *p)
{
    memset(rx, 0, sizeof *rx);
    rx->p = *p;
    fw_seq_init(&rx->seq, &p->seq);
}

size_t fw_rx_size(void)
{
    return sizeof(fw_rx);
}

static fw_rx_verdict counted(fw_rx *rx, fw_rx_verdict v)
{
    rx->counts[v]++;
    return v;
}

/* plausibility.limits_violation: x1 then x2 inside [min, max] (a NaN never is). */
static int within_limits(const fw_rx_params *p, const fw_plant_state *s)
{
    return p->x1_min <= s->x1 && s->x1 <= p->x1_max && p->x2_min <= s->x2 && s->x2 <= p->x2_max;
}

/* plausibility.step_violation for PlantState: |change| <= samples * (rate * Ts), x1 then x2.
 * The limit is computed as hil computes it, samples times the per-sample figure. */
static int plausible_change(const fw_rx *rx, const fw_plant_state *s, int32_t samples)
{
    double n = (double)samples;
    return fabs(s->x1 - rx->prev_x1) <= n * rx->p.dx1_per_sample &&
           fabs(s->x2 - rx->prev_x2) <= n * rx->p.dx2_per_sample;
}

fw_rx_verdict fw_rx_frame(fw_rx *rx, uint32_t id, int32_t extended, const uint8_t *data, size_t len, double now,
                          fw_rx_state *out)
{
    if (extended || (id != HIL_PLANT_STATE_FRAME_ID && id != HIL_FAULT_TRUTH_FRAME_ID))
        return counted(rx, FW_RX_UNKNOWN_ID);
    if (id == HIL_FAULT_TRUTH_FRAME_ID)
        return counted(rx, FW_RX_IGNORED);
    if (len != HIL_PLANT_STATE_LENGTH)
        return counted(rx, FW_RX_WRONG_LENGTH);
    if (data[0] != fw_e2e_crc(HIL_PLANT_STATE_FRAME_ID, data))
        return counted(rx, FW_RX_BAD_CRC);
    fw_plant_state s;
    if (!fw_decode_plant_state(data, &s))
        return counted(rx, FW_RX_NON_FINITE);
    if (!within_limits(&rx->p, &s))
        return counted(rx, FW_RX_IMPLAUSIBLE);
    int32_t lost;
    fw_seq_status st = fw_seq_check(&rx->seq, s.alive, data, now, &lost);
    if (st == FW_SEQ_REPEATED)
        return counted(rx, FW_RX_STALE);
    if (st == FW_SEQ_WRONGSEQUENCE)
        return counted(rx, FW_RX_WRONG_SEQUENCE);
    if (st == FW_SEQ_SYNC)
        return counted(rx, FW_RX_SYNC);
    /* The first frame of an adopted sequence is checked against the limits only: after a gap
     * the previous value says little. */
    if (st != FW_SEQ_ADOPTED && rx->has_prev && !plausible_change(rx, &s, lost + 1))
        return counted(rx, FW_RX_IMPLAUSIBLE);
    fw_seq_accept(&rx->seq, s.alive, data, now);
    rx->has_prev = 1;
    rx->prev_x1 = s.x1;
    rx->prev_x2 = s.x2;
    rx->lost += (uint32_t)lost;
    if (st == FW_SEQ_ADOPTED)
        rx->adopted++;
    out->state = s;
    out->lost = lost;
    out->adopted = st == FW_SEQ_ADOPTED;
    return counted(rx, FW_RX_ACCEPTED);
}
