/* The controller node around the firmware: mode (INIT / RUN / SAFE), the history rule after
 * gaps, the command and status frames (docs/ecu.md "The controller node around the firmware"). */
#ifndef ECU_NODE_H
#define ECU_NODE_H

#include <stdint.h>

#include "anneftcs.h"
#include "frames.h"
#include "receiver.h"

typedef void (*send_fn)(void *ctx, uint16_t id, const uint8_t data[8]);

struct node_settings {
    double ts;
    double max_state_age;  /* 3 Ts */
    int recover_cycles;    /* 5 */
    double safe_command;   /* 0 */
    double u_lim;          /* [hil.plausibility] u: |u| <= 500 */
    double du_rate;        /* per second: 2000 */
    long stop_after;       /* answer at most this many states (< 0: no limit) */
    int lockstep;          /* no wall-clock watchdog; a repeated state gets the last command again */
};

struct node {
    struct node_settings set;
    struct ann_params prm;
    struct ann_state fw;
    struct receiver rx;
    send_fn send;
    void *send_ctx;

    enum mode mode;
    int started;            /* a first state was accepted */
    int silent;             /* --stop-after reached: the node sends nothing any more */
    int have_stepped;
    unsigned last_step_alive;
    double last_step_arrival;
    int safe_since_step;    /* the node entered SAFE after the state it last stepped on */
    int restart_next;       /* a command fault: the next step restarts the history */
    int recover_count;
    double last_state_arrival;
    double next_tick;

    unsigned cmd_alive, st_alive;
    uint32_t cycle;         /* the cycle number k; Cycle = k mod 65536 */
    int sent_any;
    double last_u_sent;
    int last_sent_safe;
    uint32_t last_sent_cycle;
    uint8_t last_cmd[8];
    double last_dh, last_s;

    /* counts */
    unsigned long states_rx, other_rx, fault_truth_rx;
    unsigned long steps, commands, statuses, safe_commands, rate_limited, overruns, safe_entries;
    unsigned long command_faults, restarts, plant_safe_flags, ignored_after_stop, gaps_differenced, resent;
};

void node_init(struct node *nd, const struct node_settings *set, const struct ann_params *prm,
               const struct rx_settings *rxs, send_fn send, void *ctx);
/* a batch of frames read at once: each PlantState goes through the receiver; the firmware steps
 * on every accepted state in order, and only the newest is answered (the older ones are overruns). */
struct rx_frame_in {
    uint16_t id;
    int ext, rtr, dlc;
    uint8_t data[8];
};
void node_batch(struct node *nd, const struct rx_frame_in *frames, int n, double now);
/* the watchdog: call at nd->next_tick (when nd->started and !nd->silent) */
void node_tick(struct node *nd, double now);
/* the end: one safe command, then ControllerStatus STOPPED */
void node_stop(struct node *nd);
void node_summary(const struct node *nd, const char *how);

#endif
