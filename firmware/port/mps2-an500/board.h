/* The one file that knows the chip: the mps2-an500 (Cortex-M7, double-precision FPU) as QEMU
 * emulates it (../shared facts in docs/firmware.md, "PIL"): its UART, timers, SysTick, NVIC and
 * semihosting. Everything above it (firmware/node, firmware/core) is portable C. */
#ifndef BOARD_H
#define BOARD_H

#include <stdint.h>

#define REG(addr) (*(volatile uint32_t *)(uintptr_t)(addr))

/* CMSDK APB UART0: the SLCAN link (QEMU: -serial chardev:..., a TCP socket on the host). */
#define UART0_BASE 0x40004000u
#define UART_DATA(b) REG((b) + 0x00u)
#define UART_STATE(b) REG((b) + 0x04u)
#define UART_CTRL(b) REG((b) + 0x08u)
#define UART_INTSTATUS(b) REG((b) + 0x0Cu) /* write 1s to clear */
#define UART_BAUDDIV(b) REG((b) + 0x10u)
#define UART_STATE_TX_FULL 0x1u
#define UART_STATE_RX_FULL 0x2u
#define UART_CTRL_TX_EN 0x1u
#define UART_CTRL_RX_EN 0x2u
#define UART_CTRL_RX_INT 0x8u
#define UART_INT_RX 0x2u
#define UART0_RX_IRQ 0

/* CMSDK APB timers, clocked at 25 MHz: TIMER0 the free-running time base, TIMER1 the
 * watchdog's one-shot wake-up. */
#define TIMER0_BASE 0x40000000u
#define TIMER1_BASE 0x40001000u
#define TIMER_CTRL(b) REG((b) + 0x00u)
#define TIMER_VALUE(b) REG((b) + 0x04u)
#define TIMER_RELOAD(b) REG((b) + 0x08u)
#define TIMER_INTCLEAR(b) REG((b) + 0x0Cu)
#define TIMER_CTRL_EN 0x1u
#define TIMER_CTRL_INT 0x8u
#define TIMER0_IRQ 8
#define TIMER1_IRQ 9
#define TIMER_HZ 25000000u

/* SysTick on the processor clock (25 MHz): the step meter. Under QEMU's -icount shift=N it
 * counts executed instructions: one instruction is 2^N ns, one tick 40 ns. */
#define SYST_CSR REG(0xE000E010u)
#define SYST_RVR REG(0xE000E014u)
#define SYST_CVR REG(0xE000E018u)
#define SYST_CSR_ENABLE 0x1u
#define SYST_CSR_CLKSOURCE 0x4u
#define SYST_MASK 0x00FFFFFFu
#define SYST_TICK_NS 40u

#define NVIC_ISER0 REG(0xE000E100u)
#define SCB_CPACR REG(0xE000ED88u)
#define SCB_CFSR REG(0xE000ED28u)

/* ARM semihosting (QEMU: -semihosting-config enable=on,target=native,arg=...). */
#define SYS_WRITE0 0x04
#define SYS_GET_CMDLINE 0x15
#define SYS_EXIT_EXTENDED 0x20
#define ADP_STOPPED_APPLICATION_EXIT 0x20026u

int32_t semihost(int32_t op, void *arg);
/* The program's exit code to QEMU's (SYS_EXIT_EXTENDED); never returns. */
void board_exit(uint32_t code) __attribute__((noreturn));
/* A line on QEMU's standard output. */
void board_puts(const char *s);

/* The handlers main.c gives the vector table (startup.c). */
int main(void);
void reset_handler(void);
void uart0_rx_irq(void);
void timer0_irq(void);
void timer1_irq(void);

/* Linker script symbols. */
extern uint32_t __data_load, __data_start, __data_end, __bss_start, __bss_end, __stack_bottom, __stack_top;

#define STACK_PAINT 0xC0FFEE5Au
/* The bytes of the stack ever used: the painted stack's high-water mark. */
uint32_t board_stack_used(void);
uint32_t board_stack_size(void);

#endif /* BOARD_H */
