/* The firmware node: hil's controller node around the core, one cycle per fresh state (see fw_node.h). */
#include "fw_node.h"

#include <math.h>
#include <string.h>

size_t fw_node_size(void)
{
    return sizeof(fw_node);
}

int fw_node_init(fw_node *nd, const fw_node_params *p, const fw_scenario *sc, fw_send_fn send, void *ctx)
{
    memset(nd, 0, sizeof *nd);
    if ((sc->controller == FW_CONTROLLER_ANNEFTCS && sc->anneftcs == NULL) ||
        (sc->controller == FW_CONTROLLER_ISMC && sc->ismc == NULL))
        return -1;
    nd->p = p;
    nd->sc = sc;
    nd->send = send;
    nd->send_ctx = ctx;
    nd->sending = 1;
    fw_rx_init(&nd->rx, &p->rx);
    if (sc->controller == FW_CONTROLLER_ANNEFTCS)
        fw_anneftcs_reset(sc->anneftcs, &nd->ann);
    else
        fw_ismc_reset(sc->ismc, &nd->ismc);
    nd->mode = FW_MODE_INIT;
    nd->last_u = p->safe_command;
    return 0;
}

void fw_node_set_meter(fw_node *nd, fw_meter_fn meter, void *ctx)
{
    nd->meter = meter;
    nd->meter_ctx = ctx;
}

void fw_node_set_sending(fw_node *nd, int32_t sending)
{
    nd->sending = sending;
}

static void put(fw_node *nd, uint32_t id, const uint8_t data[8])
{
    if (nd->sending)
        nd->send(nd->send_ctx, id, data);
}

/* ---- the supervisor (hil/nodes/supervisor.py): the mode is decided at the start of a cycle -- */

static void enter(fw_node *nd, fw_mode mode)
{
    if (mode == FW_MODE_SAFE && nd->mode != FW_MODE_SAFE)
        nd->n.safe_entries++;
    nd->mode = mode;
}

static void supervise(fw_node *nd, int fresh, int has_age, double age)
{
    int stale = !has_age || age > nd->p->max_state_age;
    if (nd->mode == FW_MODE_INIT) {
        if (fresh)
            enter(nd, FW_MODE_RUN);
    } else if (nd->mode == FW_MODE_RUN && stale) {
        nd->fresh_count = 0;
        enter(nd, FW_MODE_SAFE);
    } else if (nd->mode == FW_MODE_SAFE) {
        nd->fresh_count = (fresh && !stale) ? nd->fresh_count + 1 : 0;
        if (nd->fresh_count >= nd->p->recover_cycles)
            enter(nd, FW_MODE_RUN);
    }
}

static void command_fault(fw_node *nd)
{
    nd->fresh_count = 0; /* recovery starts over */
    enter(nd, FW_MODE_SAFE);
}

/* ---- the core ------------------------------------------------------------------------------- */

/* controller.py _periods: plant periods since the state the core last stepped on; 0 restarts
 * its history (none yet, a gap beyond the window, SAFE entered since, or the arrival times say
 * the 4-bit counter wrapped). */
static int periods_of(const fw_node *nd, uint8_t alive, double arrival)
{
    if (!nd->has_used)
        return 0;
    int delta = (int)((alive - nd->used_alive) & 0xFu);
    if (delta == 1)
        return 1;
    if (delta < 2 || delta > nd->p->max_periods || nd->safe_since_used)
        return 0;
    if (arrival - nd->used_time > ((double)delta + 0.5) * nd->p->ts)
        return 0;
    return delta;
}

/* One core step; the state is restored and the node enters SAFE when the command is unusable. */
static void step(fw_node *nd, const fw_plant_state *s, double arrival)
{
    int periods = periods_of(nd, s->alive, arrival);
    int adapt = nd->mode == FW_MODE_RUN;
    int is_ann = nd->sc->controller == FW_CONTROLLER_ANNEFTCS;
    nd->answered = s->alive;
    if (periods == 0) {
        if (is_ann)
            fw_anneftcs_restart_history(&nd->ann);
        else
            fw_ismc_restart_history(&nd->ismc);
        nd->n.restarts++;
        periods = 1;
    } else if (periods > 1) {
        nd->n.gaps_differenced++;
    }
    /* Saved after the restart, as hil saves it: an undone step leaves the history restarted. */
    fw_anneftcs_state ann_before = nd->ann;
    fw_ismc_state ismc_before = nd->ismc;
    double u = 0.0;
    if (nd->meter != NULL)
        nd->meter(nd->meter_ctx, 1);
    fw_status rc = is_ann ? fw_anneftcs_step(nd->sc->anneftcs, &nd->ann, s->x1, s->x2, adapt, periods, &u, &nd->diag)
                          : fw_ismc_step(nd->sc->ismc, &nd->ismc, s->x1, s->x2, adapt, periods, &u, &nd->diag);
    if (nd->meter != NULL)
        nd->meter(nd->meter_ctx, 0);
    nd->n.steps++;
#ifdef FW_FAULT_AFTER_STEPS
    /* A test build's crash (tests/test_firmware_*: a firmware that dies mid-run): a store to an
     * address nothing is mapped at, a SIGSEGV on the host and a bus fault on the board. */
    if (nd->n.steps == (uint32_t)(FW_FAULT_AFTER_STEPS))
        *(volatile uint32_t *)(uintptr_t)0xFFFFFFF0u = 0u;
#endif
    /* "!(lo <= u && u <= hi)" refuses a NaN as well. The diagnostics of a step that computed an
     * unusable u stay (its ControllerStatus tells what went wrong), as firmware_model's do. */
    if (rc != FW_OK || !isfinite(u) || !(nd->p->u_min <= u && u <= nd->p->u_max)) {
        nd->ann = ann_before;
        nd->ismc = ismc_before;
        nd->has_used = 0; /* the next step restarts the history */
        nd->n.command_faults++;
        command_fault(nd);
        return;
    }
    nd->has_used = 1;
    nd->used_alive = s->alive;
    nd->used_time = arrival;
    nd->safe_since_used = 0;
    if (adapt)
        nd->last_u = u;
}

/* ---- one cycle ------------------------------------------------------------------------------ */

static void send_command(fw_node *nd, double u, int safe, uint16_t cycle)
{
    fw_encode_actuator_command(nd->last_cmd, nd->cmd_alive, u, safe, nd->answered, cycle);
    nd->cmd_alive = (uint8_t)((nd->cmd_alive + 1u) & 0xFu);
    nd->has_last_cmd = 1;
    put(nd, HIL_ACTUATOR_COMMAND_FRAME_ID, nd->last_cmd);
    nd->n.commands++;
    if (safe)
        nd->n.safe_commands++;
}

static void send_status(fw_node *nd, fw_mode mode, double fault_estimate, double s)
{
    uint8_t f[8];
    fw_encode_controller_status(f, nd->status_alive, mode, fault_estimate, s, 0u);
    nd->status_alive = (uint8_t)((nd->status_alive + 1u) & 0xFu);
    put(nd, HIL_CONTROLLER_STATUS_FRAME_ID, f);
    nd->n.statuses++;
}

/* controller.py ControllerNode.cycle: mode, step on a fresh state, command and status. */
static void cycle(fw_node *nd, const fw_rx_state *fresh, double now)
{
    double age = now - nd->state_time;
    if (nd->p->lockstep && fresh != NULL)
        age = 0.0; /* the plant's logical time: the state this cycle answers is the newest */
    int was_safe = nd->mode == FW_MODE_SAFE;
    supervise(nd, fresh != NULL, nd->has_state, age);
    if (nd->mode == FW_MODE_SAFE && !was_safe)
        nd->safe_since_used = 1;
    if (fresh != NULL && (nd->mode == FW_MODE_RUN || nd->mode == FW_MODE_SAFE))
        step(nd, &fresh->state, now);
    int safe = nd->mode == FW_MODE_SAFE;
    double u = safe ? nd->p->safe_command : nd->last_u;
    if (nd->mode != FW_MODE_INIT) {
        int first = !nd->has_last_cmd;
        send_command(nd, u, safe, (uint16_t)(nd->cycle & 0xFFFFu));
        if (first) {
            /* Its copy confirms the new sequence at the plant's receiver, so the plant uses this
             * first answer (a waiting plant starts its clock on it). */
            put(nd, HIL_ACTUATOR_COMMAND_FRAME_ID, nd->last_cmd);
            nd->n.commands++;
            nd->n.resent++;
            if (safe)
                nd->n.safe_commands++;
        }
        send_status(nd, nd->mode, nd->diag.fault_estimate, nd->diag.s);
    }
    nd->cycle++;
    nd->n.cycles++;
}

fw_rx_verdict fw_node_frame(fw_node *nd, uint32_t id, int32_t extended, const uint8_t *data, size_t len, double now)
{
    fw_rx_state st;
    fw_rx_verdict v = fw_rx_frame(&nd->rx, id, extended, data, len, now, &st);
    if (nd->mode == FW_MODE_STOPPED)
        return v;
    if (v == FW_RX_STALE && nd->p->lockstep && nd->has_last_cmd) {
        /* The plant re-sent the state it waits on: its answer was lost or is late. The same
         * bytes again; a new frame would use up an Alive value and put the next one out of
         * sequence at the plant. */
        put(nd, HIL_ACTUATOR_COMMAND_FRAME_ID, nd->last_cmd);
        nd->n.commands++;
        nd->n.resent++;
        if (nd->last_cmd[1] & (FW_FLAG_SAFE << 4))
            nd->n.safe_commands++;
        return v;
    }
    if (v != FW_RX_ACCEPTED)
        return v;
    if (st.state.flags & FW_FLAG_SAFE)
        nd->n.plant_safe_flags++;
    /* The newest valid state, arrived now: its age at this cycle is 0. */
    nd->has_state = 1;
    nd->state_time = now;
    nd->next_tick = now + nd->p->max_state_age;
    cycle(nd, &st, now);
    return v;
}

int fw_node_next_tick(const fw_node *nd, double *when)
{
    if (nd->p->lockstep || !nd->has_state || nd->mode == FW_MODE_STOPPED || !nd->sending)
        return 0;
    *when = nd->next_tick;
    return 1;
}

void fw_node_tick(fw_node *nd, double now)
{
    double when;
    if (!fw_node_next_tick(nd, &when) || now < when)
        return;
    if (now - nd->state_time <= nd->p->max_state_age)
        return; /* not older than the limit yet (the supervisor's test is "older than") */
    cycle(nd, NULL, now);
    nd->n.watchdog_cycles++;
    nd->next_tick = now + nd->p->ts; /* a cycle per period while no state comes, as hil's loop */
}

void fw_node_stop(fw_node *nd)
{
    if (nd->mode == FW_MODE_STOPPED)
        return;
    int sent = nd->has_last_cmd;
    nd->mode = FW_MODE_STOPPED;
    if (!sent)
        return;
    send_command(nd, nd->p->safe_command, 1, (uint16_t)(nd->cycle & 0xFFFFu));
    send_status(nd, FW_MODE_STOPPED, 0.0, 0.0);
}
