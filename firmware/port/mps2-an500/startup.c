/* Reset, the vector table, faults and semihosting for the mps2-an500 (board.h). */
#include "board.h"

static void fault_handler(void);

/* The core reads the initial stack pointer and the reset vector from here: without a valid table
 * it locks up at once. IRQ 0 is UART0's receive, 8 and 9 the timers. */
typedef void (*vector)(void);
__attribute__((section(".vectors"), used)) static const vector vectors[16 + 16] = {
    (vector)(uintptr_t)&__stack_top,
    reset_handler,
    fault_handler, /* NMI */
    fault_handler, /* HardFault */
    fault_handler, /* MemManage */
    fault_handler, /* BusFault */
    fault_handler, /* UsageFault */
    0, 0, 0, 0,
    fault_handler, /* SVCall */
    fault_handler, /* DebugMon */
    0,
    fault_handler, /* PendSV */
    fault_handler, /* SysTick: never enabled with its interrupt */
    [16 + UART0_RX_IRQ] = uart0_rx_irq,
    [16 + 1] = fault_handler,
    [16 + 2] = fault_handler,
    [16 + 3] = fault_handler,
    [16 + 4] = fault_handler,
    [16 + 5] = fault_handler,
    [16 + 6] = fault_handler,
    [16 + 7] = fault_handler,
    [16 + TIMER0_IRQ] = timer0_irq,
    [16 + TIMER1_IRQ] = timer1_irq,
    [16 + 10] = fault_handler,
    [16 + 11] = fault_handler,
    [16 + 12] = fault_handler,
    [16 + 13] = fault_handler,
    [16 + 14] = fault_handler,
    [16 + 15] = fault_handler,
};

int32_t semihost(int32_t op, void *arg)
{
    register int32_t r0 __asm__("r0") = op;
    register void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

void board_exit(uint32_t code)
{
    uint32_t block[2] = {ADP_STOPPED_APPLICATION_EXIT, code};
    for (;;)
        (void)semihost(SYS_EXIT_EXTENDED, block);
}

void board_puts(const char *s)
{
    (void)semihost(SYS_WRITE0, (void *)(uintptr_t)s);
}

/* Exit code 3: the firmware faulted (hil says so, names the fault status). */
static void fault_handler(void)
{
    static char line[96] = "hil-fw-pil: fault (exception ";
    uint32_t ipsr;
    __asm__ volatile("mrs %0, ipsr" : "=r"(ipsr));
    char *p = line;
    while (*p != '\0')
        p++;
    static const char hex[] = "0123456789ABCDEF";
    *p++ = (char)('0' + (ipsr & 0x1FFu) / 10u % 10u);
    *p++ = (char)('0' + (ipsr & 0x1FFu) % 10u);
    const char *mid = ", CFSR 0x";
    while (*mid != '\0')
        *p++ = *mid++;
    uint32_t cfsr = SCB_CFSR;
    for (int i = 7; i >= 0; i--)
        *p++ = hex[(cfsr >> (4 * i)) & 0xFu];
    *p++ = ')';
    *p++ = '\n';
    *p = '\0';
    board_puts(line);
    board_exit(3);
}

uint32_t board_stack_size(void)
{
    return (uint32_t)((uintptr_t)&__stack_top - (uintptr_t)&__stack_bottom);
}

uint32_t board_stack_used(void)
{
    const uint32_t *w = &__stack_bottom;
    while (w < &__stack_top && *w == STACK_PAINT)
        w++;
    return (uint32_t)((uintptr_t)&__stack_top - (uintptr_t)w);
}

void reset_handler(void)
{
    /* The FPU before the first floating-point instruction (a UsageFault otherwise). */
    SCB_CPACR |= 0xFu << 20;
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    uint32_t *src = &__data_load;
    for (uint32_t *dst = &__data_start; dst < &__data_end;)
        *dst++ = *src++;
    for (uint32_t *dst = &__bss_start; dst < &__bss_end;)
        *dst++ = 0u;
    /* Paint the stack below this frame (64 bytes spare) for board_stack_used. */
    uint32_t *sp;
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    for (uint32_t *w = &__stack_bottom; w < sp - 16; w++)
        *w = STACK_PAINT;
    board_exit((uint32_t)main());
}
