/* The firmware node: hil's controller node (hil/nodes/controller.py, supervisor.py) around the
 * controller core (firmware/core), driven by the frames it receives.
 *
 * The plant is the clock master: the node runs one cycle per accepted PlantState, at once (an
 * event-driven ECU; docs/ecu.md "The controller node around the firmware"):
 *
 *   mode     INIT -> RUN on the first state; RUN -> SAFE when the newest state is older than
 *            max_state_age (the watchdog, fw_node_tick: real time only; in lockstep the age is
 *            the plant's logical time, 0 for the state a cycle answers) or a computed command
 *            is unusable; SAFE -> RUN after recover_cycles consecutive fresh cycles.
 *   step     the core with adapt = (mode is RUN) and the plant periods since the state it last
 *            stepped on (the alive-counter delta, 2..max_periods differenced, else the history
 *            restarted: _periods in controller.py); a step whose u is not finite or outside
 *            [u_min, u_max], or a model error, is undone and puts the node in SAFE.
 *   send     ActuatorCommand (u, or the safe command with the Safe bit in SAFE; AckAlive = the
 *            Alive of the state stepped on; Cycle = the cycle number), the very first one twice,
 *            then ControllerStatus (mode, d_hat, s, overruns 0: an event-driven node never
 *            overruns).
 *   lockstep a byte-identical repeat of the last accepted state (the plant re-sends when an
 *            answer is late or lost) gets the last command again, byte for byte, and no cycle.
 *
 * No heap, no I/O, no clock: the port gives each frame with its arrival time and calls
 * fw_node_tick when fw_node_next_tick says; frames go out through the port's send function.
 */
#ifndef FW_NODE_H
#define FW_NODE_H

#include <stddef.h>
#include <stdint.h>

#include "../core/fw_core.h"
#include "fw_frames.h"
#include "fw_rx.h"

/* Everything the node takes from the scenario, for one mode (real time or lockstep): generated
 * into generated/node_params.h from hil's own settings (hil.nodes.runner.controller_options,
 * hil.links.open.receive_settings), so the firmware and hil's controller read one source. */
typedef struct {
    double ts;
    int32_t lockstep;
    fw_rx_params rx;
    double max_state_age;   /* s: an older newest state puts RUN into SAFE (real time) */
    int32_t recover_cycles; /* fresh cycles in SAFE before RUN again */
    double safe_command;
    double u_min, u_max;    /* [hil.plausibility] u: a computed u outside is a command fault */
    int32_t max_periods;    /* largest alive-counter gap differenced over */
} fw_node_params;

/* A scenario's node settings, by name (generated/node_params.h). */
typedef struct {
    const char *name;
    const fw_node_params *realtime;
    const fw_node_params *lockstep;
} fw_node_scenario;

const fw_node_params *fw_node_params_find(const char *scenario, int32_t lockstep); /* NULL: unknown */

/* The port's meter around each controller step (begin 1 before, 0 after), for a target that counts
 * what a step costs (the PIL board counts instructions); NULL: none. */
typedef void (*fw_meter_fn)(void *ctx, int32_t begin);

/* Sends one classic frame, standard id, 8 bytes (the port formats it for its bus). */
typedef void (*fw_send_fn)(void *ctx, uint32_t id, const uint8_t data[8]);

/* What the node counted, for its summary line. */
typedef struct {
    uint32_t cycles;           /* cycles run: one per fresh state, one per watchdog tick */
    uint32_t steps;            /* core steps (one per fresh state in RUN or SAFE) */
    uint32_t restarts;         /* steps that restarted the history (first, gaps, after SAFE or a fault) */
    uint32_t gaps_differenced; /* steps over 2..max_periods periods */
    uint32_t commands;         /* ActuatorCommand frames sent, copies included */
    uint32_t safe_commands;    /* of which with the Safe bit */
    uint32_t resent;           /* copies: the first command's, and lockstep answers to a repeated state */
    uint32_t statuses;         /* ControllerStatus frames sent */
    uint32_t safe_entries;     /* RUN -> SAFE */
    uint32_t command_faults;   /* steps undone: u unusable or a model error */
    uint32_t watchdog_cycles;  /* cycles without a fresh state (real time) */
    uint32_t plant_safe_flags; /* accepted states with the plant's Safe flag (informative) */
} fw_node_counts;

typedef struct {
    const fw_node_params *p;
    const fw_scenario *sc; /* the controller's parameters (generated/params.h) */
    fw_send_fn send;
    void *send_ctx;
    int32_t sending;       /* 0: the channel is closed or listen-only; nothing goes out */
    fw_meter_fn meter;
    void *meter_ctx;

    fw_rx rx;
    fw_anneftcs_state ann;
    fw_ismc_state ismc;
    fw_diagnostics diag;   /* of the last step (ControllerStatus carries d_hat and s) */

    fw_mode mode;
    int32_t fresh_count;   /* the supervisor's consecutive fresh cycles in SAFE */
    int32_t has_state;     /* a state was accepted: its arrival is state_time */
    double state_time;
    int32_t has_used;      /* the state the core last stepped on (its counter, its arrival) */
    uint8_t used_alive;
    double used_time;
    int32_t safe_since_used;
    uint8_t answered;      /* AckAlive: the counter of the state last stepped on */
    uint32_t cycle;        /* the cycle number k; Cycle = k mod 65536 */
    double last_u;         /* the last u computed in RUN */
    int32_t has_last_cmd;
    uint8_t last_cmd[8];
    uint8_t cmd_alive, status_alive;
    double next_tick;      /* real time: when the watchdog looks next (valid when has_state) */

    fw_node_counts n;
} fw_node;

/* 0, or -1 for a scenario whose controller has no parameters in generated/params.h. */
int fw_node_init(fw_node *nd, const fw_node_params *p, const fw_scenario *sc, fw_send_fn send, void *ctx);
/* The port's meter around each controller step (fw_meter_fn). */
void fw_node_set_meter(fw_node *nd, fw_meter_fn meter, void *ctx);
/* The channel opened (1) or closed / listen-only (0): frames go out only while it is open. */
void fw_node_set_sending(fw_node *nd, int32_t sending);
/* One frame received at `now` (s); runs a cycle for a fresh state. Returns the verdict. */
fw_rx_verdict fw_node_frame(fw_node *nd, uint32_t id, int32_t extended, const uint8_t *data, size_t len, double now);
/* Real time: whether the watchdog needs a call, and when (s, the frames' time base). */
int fw_node_next_tick(const fw_node *nd, double *when);
/* Real time: the watchdog at `now`: a cycle without a fresh state once the newest state is
 * older than max_state_age (SAFE, the safe command), then one per Ts while none comes. */
void fw_node_tick(fw_node *nd, double now);
/* The end (the host asked the node to stop): the safe command with the Safe bit, Cycle + 1, then
 * ControllerStatus STOPPED, as hil's controller ends a run; nothing when nothing was ever sent. */
void fw_node_stop(fw_node *nd);

size_t fw_node_size(void);

#endif /* FW_NODE_H */
