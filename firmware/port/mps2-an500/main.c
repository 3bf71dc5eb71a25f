/* hil-fw-pil: the firmware node on the mps2-an500 (processor in the loop), an SLCAN device on
 * UART0, which QEMU makes a TCP socket that python-can's slcan interface reaches as
 * socket://127.0.0.1:PORT.
 *
 * Options come from the semihosting command line (QEMU: -semihosting-config ...,arg=...):
 *   hil-fw-pil [--scenario NAME] [--lockstep] [--icount-shift N]
 * --icount-shift N says QEMU runs with -icount shift=N: SysTick then counts instructions, and
 * each controller step's count (min, median, max) is in the summary line. Instructions, not
 * cycles: QEMU models no pipeline, cache or FPU latency.
 *
 * Says "hil-fw-pil: slcan device on UART0" on QEMU's standard output once it listens; runs the
 * node until the host closes the SLCAN channel ("C" after "O": python-can's shutdown), then
 * prints its summary line and exits 0 through semihosting. Exit 2: bad options or scenario;
 * 3: a fault (startup.c names the exception). The plant is the clock master: the node steps on
 * each state that arrives; TIMER0 is only the node's time base (arrival stamps, the real-time
 * watchdog), TIMER1 wakes the watchdog, WFI when there is nothing to do. */
#include <string.h>

#include "../../core/fw_core.h"
#include "../../node/fw_device.h"
#include "../../node/fw_node.h"
#include "../../node/fw_report.h"
#include "../../node/fw_slcan.h"
#include "board.h"

#define PROG "hil-fw-pil"
#define RX_RING 4096u /* a power of two; QEMU's UART model holds one byte, so the ISR empties it at once */
#define METER_SAMPLES 8192u /* per-step counts kept for the median (min and max cover every step) */

/* ---- interrupts ----------------------------------------------------------------------------- */

static volatile uint8_t rx_ring[RX_RING];
static volatile uint32_t rx_head, rx_tail, rx_overruns;
static volatile uint32_t t0_wraps;

void uart0_rx_irq(void)
{
    UART_INTSTATUS(UART0_BASE) = UART_INT_RX; /* clear before draining: a byte after it raises it again */
    while (UART_STATE(UART0_BASE) & UART_STATE_RX_FULL) {
        uint8_t b = (uint8_t)UART_DATA(UART0_BASE);
        uint32_t next = (rx_head + 1u) & (RX_RING - 1u);
        if (next == rx_tail) {
            rx_overruns++;
        } else {
            rx_ring[rx_head] = b;
            rx_head = next;
        }
    }
}

void timer0_irq(void)
{
    TIMER_INTCLEAR(TIMER0_BASE) = 1u;
    t0_wraps++;
}

void timer1_irq(void)
{
    TIMER_INTCLEAR(TIMER1_BASE) = 1u;
    TIMER_CTRL(TIMER1_BASE) = 0u; /* one shot: the loop looks at the watchdog, then sets it again */
}

static void irq_enable(int irq)
{
    NVIC_ISER0 = 1u << irq;
}

/* ---- time ------------------------------------------------------------------------------------- */

/* Seconds since reset on TIMER0 (25 MHz, 32 bits, extended by its wrap interrupt). Under -icount
 * it follows the instructions executed and, while the core sleeps, the host's clock. */
static double now_s(void)
{
    uint32_t w, v;
    do {
        w = t0_wraps;
        v = TIMER_VALUE(TIMER0_BASE);
    } while (w != t0_wraps);
    uint64_t ticks = ((uint64_t)w << 32) | (uint64_t)(0xFFFFFFFFu - v);
    return (double)ticks / (double)TIMER_HZ;
}

static void wake_at(double when, double now)
{
    double dt = when - now;
    uint32_t ticks = dt <= 0.0 ? 1u : dt >= 100.0 ? 100u * TIMER_HZ : (uint32_t)(dt * (double)TIMER_HZ) + 1u;
    TIMER_CTRL(TIMER1_BASE) = 0u;
    TIMER_RELOAD(TIMER1_BASE) = ticks;
    TIMER_VALUE(TIMER1_BASE) = ticks;
    TIMER_CTRL(TIMER1_BASE) = TIMER_CTRL_EN | TIMER_CTRL_INT;
}

/* ---- the step meter --------------------------------------------------------------------------- */

typedef struct {
    int32_t shift; /* -icount shift; < 0: not counting */
    uint32_t start, primask;
    uint32_t n, min, max;
    uint32_t calibration; /* what it counted for the CALIBRATION loop */
    uint32_t samples[METER_SAMPLES];
} meter;

static void meter_step(void *ctx, int32_t begin)
{
    meter *m = ctx;
    if (begin) {
        /* Interrupts masked: a byte arriving mid-step must not count as the step's. */
        __asm__ volatile("mrs %0, primask\n\tcpsid i" : "=r"(m->primask)::"memory");
        m->start = SYST_CVR;
        return;
    }
    uint32_t end = SYST_CVR;
    __asm__ volatile("msr primask, %0" ::"r"(m->primask) : "memory");
    if (m->shift < 0)
        return;
    uint64_t ticks = (uint64_t)((m->start - end) & SYST_MASK);
    /* A tick is 40 ns, an instruction 2^shift ns: rounded to the nearest instruction. */
    uint32_t insns = (uint32_t)((ticks * SYST_TICK_NS + ((uint64_t)1 << m->shift >> 1)) >> m->shift);
    if (m->n == 0u || insns < m->min)
        m->min = insns;
    if (m->n == 0u || insns > m->max)
        m->max = insns;
    if (m->n < METER_SAMPLES)
        m->samples[m->n] = insns;
    m->n++;
}

/* The meter's own check: a loop of CALIBRATION instructions (a MOV, then SUBS and BNE 5000 times)
 * metered as a step is; what it counts says how far a step's count can be off (the meter's own
 * few instructions, the rounding). */
#define CALIBRATION 10001u
static uint32_t calibrate(meter *m)
{
    meter_step(m, 1);
    __asm__ volatile("movw r0, #5000\n1:\n\tsubs r0, r0, #1\n\tbne 1b" ::: "r0", "cc");
    meter_step(m, 0);
    uint32_t counted = m->samples[0];
    m->n = 0u; /* not a step */
    return counted;
}

/* In-place heap sort (no recursion, no heap): the median of the kept samples. */
static void sift(uint32_t *a, uint32_t root, uint32_t n)
{
    for (uint32_t child; (child = 2u * root + 1u) < n; root = child) {
        if (child + 1u < n && a[child + 1u] > a[child])
            child++;
        if (a[root] >= a[child])
            return;
        uint32_t t = a[root];
        a[root] = a[child];
        a[child] = t;
    }
}

static uint32_t median(uint32_t *a, uint32_t n)
{
    for (uint32_t i = n / 2u; i-- > 0u;)
        sift(a, i, n);
    for (uint32_t end = n; end-- > 1u;) {
        uint32_t t = a[0];
        a[0] = a[end];
        a[end] = t;
        sift(a, 0u, end);
    }
    return n % 2u ? a[n / 2u] : (a[n / 2u - 1u] + a[n / 2u] + 1u) / 2u;
}

/* ---- the device ------------------------------------------------------------------------------- */

typedef struct {
    fw_device dev; /* the node behind its SLCAN device (firmware/node/fw_device.h) */
    int32_t opened;
} device;

static void uart_write(void *ctx, const uint8_t *bytes, size_t n)
{
    (void)ctx;
    for (size_t i = 0; i < n; i++) {
        while (UART_STATE(UART0_BASE) & UART_STATE_TX_FULL) {
        }
        UART_DATA(UART0_BASE) = bytes[i];
    }
}

/* ---- options ---------------------------------------------------------------------------------- */

typedef struct {
    const char *scenario;
    int32_t lockstep;
    int32_t shift;
} options;

static char cmdline[256];

static int32_t parse(options *o)
{
    o->scenario = "paper_sec5_2";
    o->lockstep = 0;
    o->shift = -1;
    struct {
        char *buf;
        int32_t len;
    } block = {cmdline, (int32_t)sizeof cmdline};
    if (semihost(SYS_GET_CMDLINE, &block) != 0)
        return 0; /* no command line: the defaults */
    char *words[16];
    int32_t n = 0;
    for (char *p = cmdline; *p != '\0' && n < 16;) {
        while (*p == ' ')
            *p++ = '\0';
        if (*p == '\0')
            break;
        words[n++] = p;
        while (*p != '\0' && *p != ' ')
            p++;
    }
    for (int32_t i = 1; i < n; i++) { /* words[0]: the program's name */
        if (strcmp(words[i], "--lockstep") == 0) {
            o->lockstep = 1;
        } else if (strcmp(words[i], "--scenario") == 0 && i + 1 < n) {
            o->scenario = words[++i];
        } else if (strcmp(words[i], "--icount-shift") == 0 && i + 1 < n) {
            const char *v = words[++i];
            if (v[0] < '0' || v[0] > '9' || (v[1] != '\0' && (v[1] < '0' || v[1] > '9' || v[2] != '\0')))
                return -1;
            o->shift = v[1] == '\0' ? v[0] - '0' : (v[0] - '0') * 10 + (v[1] - '0');
            if (o->shift > 10)
                return -1;
        } else {
            return -1;
        }
    }
    return 0;
}

/* ---- the summary ------------------------------------------------------------------------------ */

static void summary(const device *d, const options *o, meter *m)
{
    static char line[1280];
    fw_text t;
    fw_text_init(&t, line, sizeof line);
    fw_report(&t, PROG, o->scenario, o->lockstep, &d->dev.node, &d->dev.slcan, "the host closed the channel");
    if (m->shift >= 0 && m->n > 0u) {
        uint32_t kept = m->n < METER_SAMPLES ? m->n : METER_SAMPLES;
        fw_text_str(&t, "; instructions per step: min ");
        fw_text_u32(&t, m->min);
        fw_text_str(&t, ", median ");
        fw_text_u32(&t, median(m->samples, kept));
        fw_text_str(&t, ", max ");
        fw_text_u32(&t, m->max);
        fw_text_str(&t, " over ");
        fw_text_u32(&t, m->n);
        fw_text_str(&t, " steps (-icount shift ");
        fw_text_u32(&t, (uint32_t)m->shift);
        fw_text_str(&t, ": instructions, not cycles; the meter counts a ");
        fw_text_u32(&t, CALIBRATION);
        fw_text_str(&t, "-instruction loop as ");
        fw_text_u32(&t, m->calibration);
        fw_text_str(&t, ")");
    } else {
        fw_text_str(&t, "; instructions per step: not counted (no -icount)");
    }
    fw_text_str(&t, "; stack used ");
    fw_text_u32(&t, board_stack_used());
    fw_text_str(&t, " of ");
    fw_text_u32(&t, board_stack_size());
    fw_text_str(&t, " bytes; uart overruns ");
    fw_text_u32(&t, rx_overruns);
    fw_text_str(&t, "\n");
    board_puts(line);
}

/* ---- the loop --------------------------------------------------------------------------------- */

static device dev;
static meter met;

int main(void)
{
    options o;
    if (parse(&o) != 0) {
        board_puts(PROG ": usage: " PROG " [--scenario NAME] [--lockstep] [--icount-shift N (0..10)]\n");
        return 2;
    }
    const fw_scenario *sc = fw_scenario_find(o.scenario);
    const fw_node_params *np = fw_node_params_find(o.scenario, o.lockstep);
    if (sc == NULL || np == NULL || fw_device_init(&dev.dev, np, sc, uart_write, NULL) != 0) {
        board_puts(PROG ": unknown scenario (the firmware carries the built-in scenarios' parameters)\n");
        return 2;
    }
    met.shift = o.shift;
    fw_node_set_meter(&dev.dev.node, meter_step, &met);

    SYST_RVR = SYST_MASK;
    SYST_CVR = 0u;
    SYST_CSR = SYST_CSR_ENABLE | SYST_CSR_CLKSOURCE; /* no interrupt: a meter only */
    if (met.shift >= 0)
        met.calibration = calibrate(&met);
    TIMER_RELOAD(TIMER0_BASE) = 0xFFFFFFFFu;
    TIMER_VALUE(TIMER0_BASE) = 0xFFFFFFFFu;
    TIMER_CTRL(TIMER0_BASE) = TIMER_CTRL_EN | TIMER_CTRL_INT;
    irq_enable(TIMER0_IRQ);
    irq_enable(TIMER1_IRQ);
    UART_BAUDDIV(UART0_BASE) = 16u; /* QEMU ignores the rate; below 16 the UART is disabled */
    UART_CTRL(UART0_BASE) = UART_CTRL_TX_EN | UART_CTRL_RX_EN | UART_CTRL_RX_INT;
    irq_enable(UART0_RX_IRQ);
    __asm__ volatile("cpsie i" ::: "memory");
    board_puts(PROG ": slcan device on UART0\n");

    static uint8_t batch[256];
    for (;;) {
        __asm__ volatile("cpsid i" ::: "memory");
        if (rx_head == rx_tail)
            __asm__ volatile("wfi" ::: "memory"); /* a pending interrupt wakes it, masked or not */
        __asm__ volatile("cpsie i" ::: "memory");
        uint32_t n = 0;
        while (rx_tail != rx_head && n < sizeof batch) {
            batch[n++] = rx_ring[rx_tail];
            rx_tail = (rx_tail + 1u) & (RX_RING - 1u);
        }
        double now = now_s();
        if (n > 0u) {
            fw_device_feed(&dev.dev, batch, n, now);
            if (dev.dev.slcan.open)
                dev.opened = 1;
            else if (dev.opened)
                break; /* "C": the host is done */
        }
        fw_node_tick(&dev.dev.node, now);
        double when;
        if (fw_node_next_tick(&dev.dev.node, &when))
            wake_at(when, now_s());
    }
    summary(&dev, &o, &met);
    return 0;
}
