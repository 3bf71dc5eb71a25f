#include "node.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

void node_init(struct node *nd, const struct node_settings *set, const struct ann_params *prm,
               const struct rx_settings *rxs, send_fn send, void *ctx)
{
    memset(nd, 0, sizeof *nd);
    nd->set = *set;
    nd->prm = *prm;
    ann_reset(&nd->fw, prm);
    rx_init(&nd->rx, rxs);
    nd->send = send;
    nd->send_ctx = ctx;
    nd->mode = MODE_INIT;
}

static void enter_safe(struct node *nd)
{
    if (nd->mode != MODE_SAFE) nd->safe_entries++;
    nd->mode = MODE_SAFE;
    nd->safe_since_step = 1;
    nd->recover_count = 0;
}

/* one ActuatorCommand (the first twice) and its ControllerStatus */
static void send_command(struct node *nd, double u, int safe, unsigned ack_alive, enum mode status_mode)
{
    uint8_t f[8];
    if (!safe && nd->sent_any && !nd->last_sent_safe) {
        /* the plant refuses a change beyond c x du_rate x Ts, c the Cycle advance; keep one
         * resolution step (1e-4) inside it, as the value is rounded on the bus */
        uint32_t c = nd->cycle - nd->last_sent_cycle;
        double lim = (double)c * (nd->set.du_rate * nd->set.ts) - 2e-4;
        if (u > nd->last_u_sent + lim) { u = nd->last_u_sent + lim; nd->rate_limited++; }
        if (u < nd->last_u_sent - lim) { u = nd->last_u_sent - lim; nd->rate_limited++; }
    }
    encode_actuator_command(f, nd->cmd_alive, u, safe, ack_alive, nd->cycle & 0xFFFF);
    nd->send(nd->send_ctx, ID_ACTUATOR_COMMAND, f);
    if (!nd->sent_any) nd->send(nd->send_ctx, ID_ACTUATOR_COMMAND, f); /* the very first: twice, same bytes */
    nd->cmd_alive = (nd->cmd_alive + 1) & 0xF;
    nd->commands++;
    if (safe) nd->safe_commands++;
    nd->sent_any = 1;
    nd->last_u_sent = u;
    nd->last_sent_safe = safe;
    nd->last_sent_cycle = nd->cycle;
    memcpy(nd->last_cmd, f, 8);

    encode_controller_status(f, nd->st_alive, status_mode, nd->last_dh, nd->last_s, (unsigned)nd->overruns);
    nd->send(nd->send_ctx, ID_CONTROLLER_STATUS, f);
    nd->st_alive = (nd->st_alive + 1) & 0xF;
    nd->statuses++;
}

/* step the firmware on one accepted state; answer it when `answer` */
static void on_state(struct node *nd, const struct rx_result *r, double arrival, int answer)
{
    if (!nd->silent && nd->set.stop_after >= 0 && (long)nd->steps >= nd->set.stop_after) nd->silent = 1;
    if (nd->silent) { /* --stop-after: received, never answered (the idle timer still sees it) */
        nd->ignored_after_stop++;
        nd->last_state_arrival = arrival;
        return;
    }
    if (r->ps.flags & FLAG_SAFE) nd->plant_safe_flags++;
    if (!nd->started) {
        nd->started = 1;
        nd->cycle = 0;
    } else {
        nd->cycle++;
    }
    /* mode: INIT -> RUN on the first fresh state; SAFE -> RUN after recover_cycles consecutive
     * cycles with a fresh state (this one is fresh: its age is its processing time) */
    if (nd->mode == MODE_INIT) nd->mode = MODE_RUN;
    else if (nd->mode == MODE_SAFE && nd->recover_count >= nd->set.recover_cycles) nd->mode = MODE_RUN;

    /* the periods since the state stepped on last */
    int n = 1, restart = 1;
    if (nd->have_stepped && !nd->restart_next) {
        int d = (int)((r->ps.alive - nd->last_step_alive) & 0xF);
        if (d == 1) {
            restart = 0;
        } else if (d >= 2 && d <= nd->rx.set.max_delta && !nd->safe_since_step &&
                   arrival - nd->last_step_arrival <= (d + 0.5) * nd->set.ts) {
            n = d;
            restart = 0;
            nd->gaps_differenced++;
        }
    }
    if (restart) {
        if (nd->have_stepped) nd->restarts++;
        ann_forget_history(&nd->fw);
        n = 1;
    }
    nd->restart_next = 0;

    struct ann_state saved = nd->fw;
    struct ann_out o;
    int adapt = nd->mode == MODE_RUN;
    ann_step(&nd->fw, &nd->prm, r->ps.x1, r->ps.x2, adapt, n, &o);
    nd->steps++;
    nd->have_stepped = 1;
    nd->last_step_alive = r->ps.alive;
    nd->last_step_arrival = arrival;
    nd->safe_since_step = 0;
    double u = o.u;
    if (!isfinite(u) || fabs(u) > nd->set.u_lim) { /* withheld: undo the step, SAFE */
        nd->fw = saved;
        nd->command_faults++;
        nd->restart_next = 1;
        enter_safe(nd);
    } else {
        nd->last_dh = o.d_hat;
        nd->last_s = o.s;
    }
    if (nd->mode == MODE_SAFE) nd->recover_count++;
    nd->last_state_arrival = arrival;
    nd->next_tick = arrival + nd->set.max_state_age + 0.5 * nd->set.ts;

    if (!answer) {
        nd->overruns++;
        return;
    }
    if (nd->mode == MODE_SAFE) send_command(nd, nd->set.safe_command, 1, r->ps.alive, MODE_SAFE);
    else send_command(nd, u, 0, r->ps.alive, MODE_RUN);
}

void node_batch(struct node *nd, const struct rx_frame_in *frames, int n, double now)
{
    struct rx_result acc[256];
    int na = 0;
    for (int i = 0; i < n; i++) {
        const struct rx_frame_in *f = &frames[i];
        if (f->ext || f->rtr || (f->id != ID_PLANT_STATE && f->id != ID_FAULT_TRUTH)) {
            nd->other_rx++;
            continue;
        }
        if (f->id == ID_FAULT_TRUTH) { /* for logs and evaluation only: never used */
            nd->fault_truth_rx++;
            continue;
        }
        nd->states_rx++;
        struct rx_result r = rx_frame(&nd->rx, f->data, f->dlc, now);
        if (r.v == V_ACCEPTED && na < 256) acc[na++] = r;
        if (r.v == V_STALE && nd->set.lockstep && nd->sent_any && !nd->silent) {
            /* lockstep: a re-send of the state (its answer was lost or late): the last command again, same bytes */
            nd->send(nd->send_ctx, ID_ACTUATOR_COMMAND, nd->last_cmd);
            nd->resent++;
        }
    }
    for (int i = 0; i < na; i++) on_state(nd, &acc[i], now, i == na - 1);
}

void node_tick(struct node *nd, double now)
{
    if (!nd->started || nd->silent || nd->set.lockstep) return;
    if (now - nd->last_state_arrival > nd->set.max_state_age) {
        enter_safe(nd);
        nd->cycle++;
        nd->overruns += 0; /* a cycle without a state is no overrun */
        send_command(nd, nd->set.safe_command, 1, nd->last_step_alive, MODE_SAFE);
    }
    nd->next_tick += nd->set.ts;
}

void node_stop(struct node *nd)
{
    if (!nd->started || nd->silent) return;
    uint8_t f[8];
    nd->cycle++;
    encode_actuator_command(f, nd->cmd_alive, nd->set.safe_command, 1, nd->last_step_alive, nd->cycle & 0xFFFF);
    nd->send(nd->send_ctx, ID_ACTUATOR_COMMAND, f);
    nd->cmd_alive = (nd->cmd_alive + 1) & 0xF;
    nd->commands++;
    nd->safe_commands++;
    encode_controller_status(f, nd->st_alive, MODE_STOPPED, 0.0, 0.0, (unsigned)nd->overruns);
    nd->send(nd->send_ctx, ID_CONTROLLER_STATUS, f);
    nd->st_alive = (nd->st_alive + 1) & 0xF;
    nd->statuses++;
}

void node_summary(const struct node *nd, const char *how)
{
    const unsigned long *c = nd->rx.counts;
    unsigned long refused = 0;
    for (int v = V_WRONG_LENGTH; v < V_COUNT; v++) refused += c[v];
    fprintf(stderr,
            "ecu: %s: states received %lu (accepted %lu, held back for sync %lu, lost %lu), refused %lu "
            "(wrong_length %lu, bad_crc %lu, non_finite %lu, implausible %lu, stale %lu, wrong_sequence %lu, "
            "implausible_change %lu); steps %lu (history restarts %lu, gaps differenced %lu); commands sent %lu "
            "(safe %lu, rate-limited %lu), status %lu; overruns %lu, SAFE entries %lu, command faults %lu; "
            "plant safe flags %lu; fault_truth %lu, other frames %lu; ignored after --stop-after %lu; lockstep re-sends %lu\n",
            how, nd->states_rx, c[V_ACCEPTED], c[V_SYNC], nd->rx.lost, refused, c[V_WRONG_LENGTH], c[V_BAD_CRC],
            c[V_NON_FINITE], c[V_IMPLAUSIBLE_LIMIT], c[V_STALE], c[V_WRONG_SEQUENCE], c[V_IMPLAUSIBLE_CHANGE],
            nd->steps, nd->restarts, nd->gaps_differenced, nd->commands, nd->safe_commands, nd->rate_limited,
            nd->statuses, nd->overruns, nd->safe_entries, nd->command_faults, nd->plant_safe_flags,
            nd->fault_truth_rx, nd->other_rx, nd->ignored_after_stop, nd->resent);
}
