/* The node's summary line (fw_report.h). */
#include "fw_report.h"

void fw_text_init(fw_text *t, char *buf, size_t cap)
{
    t->buf = buf;
    t->cap = cap;
    t->len = 0;
    if (cap > 0)
        buf[0] = '\0';
}

void fw_text_str(fw_text *t, const char *s)
{
    while (*s != '\0' && t->len + 1 < t->cap)
        t->buf[t->len++] = *s++;
    if (t->cap > 0)
        t->buf[t->len] = '\0';
}

void fw_text_u32(fw_text *t, uint32_t v)
{
    char digits[11];
    size_t n = 0;
    do {
        digits[n++] = (char)('0' + v % 10u);
        v /= 10u;
    } while (v != 0u);
    char out[12];
    for (size_t i = 0; i < n; i++)
        out[i] = digits[n - 1 - i];
    out[n] = '\0';
    fw_text_str(t, out);
}

void fw_text_fixed(fw_text *t, uint32_t v, uint32_t decimals)
{
    uint32_t scale = 1u;
    for (uint32_t i = 0; i < decimals; i++)
        scale *= 10u;
    fw_text_u32(t, v / scale);
    if (decimals == 0u)
        return;
    fw_text_str(t, ".");
    uint32_t frac = v % scale;
    for (uint32_t s = scale / 10u; s > 0u; s /= 10u) {
        char d[2] = {(char)('0' + (frac / s) % 10u), '\0'};
        fw_text_str(t, d);
    }
}

/* ", name n" items; the first without its comma. */
static void item(fw_text *t, int32_t *first, const char *name, uint32_t n)
{
    fw_text_str(t, *first ? "" : ", ");
    *first = 0;
    fw_text_str(t, name);
    fw_text_str(t, " ");
    fw_text_u32(t, n);
}

static void counted(fw_text *t, const char *before, uint32_t n)
{
    fw_text_str(t, before);
    fw_text_u32(t, n);
}

void fw_report(fw_text *t, const char *prog, const char *scenario, int32_t lockstep, const fw_node *nd,
               const fw_slcan *s, const char *how)
{
    const fw_rx *rx = &nd->rx;
    const fw_node_counts *n = &nd->n;
    uint32_t received = 0, refused = 0;
    for (int32_t v = 0; v < FW_RX_VERDICTS; v++) {
        received += rx->counts[v];
        if (fw_rx_refused(v))
            refused += rx->counts[v];
    }
    fw_text_str(t, prog);
    fw_text_str(t, ": ");
    fw_text_str(t, scenario);
    fw_text_str(t, nd->sc->controller == FW_CONTROLLER_ANNEFTCS ? " (anneftcs, " : " (ismc, ");
    fw_text_str(t, lockstep ? "lockstep" : "real time");
    counted(t, "): frames received ", received);
    counted(t, " (states accepted ", rx->counts[FW_RX_ACCEPTED]);
    counted(t, ", held back for sync ", rx->counts[FW_RX_SYNC]);
    counted(t, ", lost ", rx->lost);
    counted(t, "; fault_truth ignored ", rx->counts[FW_RX_IGNORED]);
    counted(t, "; refused ", refused);
    fw_text_str(t, ": ");
    int32_t first = 1;
    for (int32_t v = 0; v < FW_RX_VERDICTS; v++)
        if (fw_rx_refused(v))
            item(t, &first, fw_rx_verdict_name(v), rx->counts[v]);
    counted(t, "); cycles ", n->cycles);
    counted(t, " (watchdog ", n->watchdog_cycles);
    counted(t, "), steps ", n->steps);
    counted(t, " (restarts ", n->restarts);
    counted(t, ", gaps differenced ", n->gaps_differenced);
    counted(t, "), commands sent ", n->commands);
    counted(t, " (safe ", n->safe_commands);
    counted(t, ", re-sent ", n->resent);
    counted(t, "), status ", n->statuses);
    counted(t, "; SAFE entries ", n->safe_entries);
    counted(t, ", command faults ", n->command_faults);
    counted(t, ", plant safe flags ", n->plant_safe_flags);
    if (s == NULL) { /* no SLCAN device: the node is on a CAN bus */
        fw_text_str(t, "; end: ");
        fw_text_str(t, how);
        return;
    }
    counted(t, "; slcan lines ", s->lines);
    counted(t, " (commands ", s->commands);
    counted(t, ", frames in ", s->frames_in);
    counted(t, ", out ", s->frames_out);
    counted(t, ", dropped ", s->frames_dropped);
    counted(t, "; refused ", fw_slcan_refused_total(s));
    fw_text_str(t, ": ");
    first = 1;
    for (int32_t r = 0; r < FW_SLCAN_REFUSALS; r++)
        item(t, &first, fw_slcan_refusal_name(r), s->refused[r]);
    fw_text_str(t, "); end: ");
    fw_text_str(t, how);
}
