#include "receiver.h"

#include <math.h>
#include <string.h>

const char *const verdict_names[V_COUNT] = {
    "accepted", "sync", "wrong_length", "bad_crc", "non_finite", "implausible", "stale", "wrong_sequence",
    "implausible_change",
};

void rx_init(struct receiver *rx, const struct rx_settings *set)
{
    memset(rx, 0, sizeof *rx);
    rx->set = *set;
}

static int limits_ok(const struct receiver *rx, const struct plant_state *ps)
{
    return fabs(ps->x1) <= rx->set.x_lim[0] && fabs(ps->x2) <= rx->set.x_lim[1];
}

static void take_reference(struct receiver *rx, const uint8_t *d, const struct plant_state *ps, double arrival)
{
    rx->have_ref = 1;
    rx->ref_alive = ps->alive;
    memcpy(rx->ref_bytes, d, 8);
    rx->ref_x1 = ps->x1;
    rx->ref_x2 = ps->x2;
    rx->ref_heard = arrival;
    rx->have_cand = 0;
}

/* A frame out of sequence (or any frame before the first sequence): it starts or extends the
 * candidate. Returns 1 when the candidate now has sync_frames frames. */
static int extend_candidate(struct receiver *rx, const uint8_t *d, unsigned alive)
{
    if (rx->have_cand) {
        int delta = (int)((alive - rx->cand_alive) & 0xF);
        int repeat = delta == 0 && memcmp(d, rx->cand_bytes, 8) == 0;
        if (repeat || (!rx->set.lockstep && delta >= 1 && delta <= rx->set.max_delta)) {
            rx->cand_count++;
            rx->cand_alive = alive;
            memcpy(rx->cand_bytes, d, 8);
            return rx->cand_count >= rx->set.sync_frames;
        }
    }
    rx->have_cand = 1;
    rx->cand_alive = alive;
    memcpy(rx->cand_bytes, d, 8);
    rx->cand_count = 1;
    return rx->cand_count >= rx->set.sync_frames;
}

struct rx_result rx_frame(struct receiver *rx, const uint8_t *d, int dlc, double arrival)
{
    struct rx_result r;
    memset(&r, 0, sizeof r);
    if (dlc != 8) {
        r.v = V_WRONG_LENGTH;
        goto out;
    }
    if (d[0] != hil_e2e_crc(ID_PLANT_STATE, d)) {
        r.v = V_BAD_CRC;
        goto out;
    }
    if (!decode_plant_state(d, &r.ps)) {
        r.v = V_NON_FINITE;
        goto out;
    }
    if (!limits_ok(rx, &r.ps)) {
        r.v = V_IMPLAUSIBLE_LIMIT;
        goto out;
    }
    if (!rx->have_ref) { /* the start: the first sequence needs only its sync_frames frames */
        if (extend_candidate(rx, d, r.ps.alive)) {
            take_reference(rx, d, &r.ps, arrival);
            rx->adopted++;
            r.v = V_ACCEPTED;
            r.adopted = 1;
        } else {
            r.v = V_SYNC;
        }
        goto out;
    }
    int delta = (int)((r.ps.alive - rx->ref_alive) & 0xF);
    if (delta == 0 && memcmp(d, rx->ref_bytes, 8) == 0) {
        rx->ref_heard = arrival; /* a repeat of the reference counts as its sender speaking */
        r.v = V_STALE;
        goto out;
    }
    if (delta >= 1 && delta <= rx->set.max_delta) {
        double lim1 = delta * (rx->set.dx_rate[0] * rx->set.ts);
        double lim2 = delta * (rx->set.dx_rate[1] * rx->set.ts);
        if (fabs(r.ps.x1 - rx->ref_x1) > lim1 || fabs(r.ps.x2 - rx->ref_x2) > lim2) {
            r.v = V_IMPLAUSIBLE_CHANGE;
            goto out;
        }
        rx->lost += (unsigned long)(delta - 1);
        take_reference(rx, d, &r.ps, arrival);
        r.v = V_ACCEPTED;
        r.delta = delta;
        goto out;
    }
    /* WRONGSEQUENCE: a candidate, adopted once confirmed and the old reference silent for as
     * long as its window spans (max_delta sender periods) */
    if (extend_candidate(rx, d, r.ps.alive) && arrival - rx->ref_heard >= rx->set.silence) {
        take_reference(rx, d, &r.ps, arrival); /* checked against the limits only */
        rx->adopted++;
        r.v = V_ACCEPTED;
        r.adopted = 1;
        goto out;
    }
    r.v = V_WRONG_SEQUENCE;
out:
    rx->counts[r.v]++;
    return r;
}
