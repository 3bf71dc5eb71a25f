/* The controller's receiver of PlantState frames, with the checks docs/ecu.md and
 * docs/hostile-bus.md describe (order: length, CRC, values, limits, counter, change). */
#ifndef ECU_RECEIVER_H
#define ECU_RECEIVER_H

#include <stdint.h>

#include "frames.h"

enum verdict {
    V_ACCEPTED = 0, /* OK, OKSOMELOST or ADOPTED */
    V_SYNC,         /* held back while synchronising (not a rejection) */
    V_WRONG_LENGTH,
    V_BAD_CRC,
    V_NON_FINITE,
    V_IMPLAUSIBLE_LIMIT,
    V_STALE,
    V_WRONG_SEQUENCE,
    V_IMPLAUSIBLE_CHANGE,
    V_COUNT
};

extern const char *const verdict_names[V_COUNT];

struct rx_settings {
    double ts;
    int max_delta;     /* 3 in real time */
    int sync_frames;   /* 2 */
    double x_lim[2];   /* |x1|, |x2| <= 50 */
    double dx_rate[2]; /* per second, 100 */
    int lockstep;      /* a candidate is confirmed only by a byte-identical copy */
    double silence;    /* how long the old reference must be silent before a candidate is adopted */
};

struct receiver {
    struct rx_settings set;
    int have_ref;
    unsigned ref_alive;
    uint8_t ref_bytes[8];
    double ref_x1, ref_x2;
    double ref_heard; /* last time the reference's sender spoke (accepted frame or its repeat) */
    int have_cand;
    unsigned cand_alive;
    uint8_t cand_bytes[8];
    int cand_count;
    unsigned long counts[V_COUNT];
    unsigned long lost;
    unsigned long adopted; /* sequences adopted (the start's included) */
};

struct rx_result {
    enum verdict v;
    struct plant_state ps;
    int delta;   /* counter step from the previous reference (1..max_delta), 0 for an adoption */
    int adopted; /* this frame confirmed a new sequence */
};

void rx_init(struct receiver *rx, const struct rx_settings *set);
/* one received PlantState frame (id already matched), arrival on the monotonic clock */
struct rx_result rx_frame(struct receiver *rx, const uint8_t *data, int dlc, double arrival);

#endif
