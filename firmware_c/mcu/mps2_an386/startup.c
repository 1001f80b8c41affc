/**
 * @file startup.c
 * @brief Reset and the vector table of the Cortex-M4 on the MPS2 AN386 board.
 *
 * Reset copies the initialised data from flash, clears the rest, paints the stack with
 * STACK_PAINT (what is still painted after a run is stack never used: its high-water mark,
 * read from the emulator's memory by `pneubench`), sets the board up and calls main.
 * A fault or an interrupt that nothing handles stops the emulator with a one-line report.
 */
#include <stdint.h>

#include "board.h"
#include "semihost.h"

extern uint32_t _sidata[];
extern uint32_t _sdata[];
extern uint32_t _edata[];
extern uint32_t _sbss[];
extern uint32_t _ebss[];
extern uint32_t _stack_bottom[];
extern uint32_t _stack_top[];

extern int main(void);

void Reset_Handler(void) __attribute__((noreturn));
void HardFault_Handler(void);
void Default_Handler(void);

void Reset_Handler(void)
{
    const uint32_t *src = _sidata;
    uint32_t *dst = _sdata;
    volatile uint32_t *paint = _stack_bottom;
    uint32_t sp;
    while (dst < _edata) {
        *dst++ = *src++;
    }
    for (dst = _sbss; dst < _ebss; dst++) {
        *dst = 0u;
    }
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    while ((uint32_t)paint < sp - 64u) { /* below this function's own frame */
        *paint++ = STACK_PAINT;
    }
    board_init();
    (void)main();
    semihost_write0("pneubench-fw: main returned\n");
    semihost_fail();
}

void HardFault_Handler(void)
{
    semihost_write0("pneubench-fw: HardFault\n");
    semihost_fail();
}

void Default_Handler(void)
{
    semihost_write0("pneubench-fw: an exception or interrupt with no handler\n");
    semihost_fail();
}

typedef void (*vector_t)(void);

/* IRQ 0 and 1 are UART0's receive and transmit (AN386); the rest is not used */
__attribute__((section(".vectors"), used)) static const vector_t vectors[16 + 32] = {
    (vector_t)(uintptr_t)_stack_top,
    Reset_Handler,
    Default_Handler,   /* NMI */
    HardFault_Handler, /* HardFault */
    HardFault_Handler, /* MemManage */
    HardFault_Handler, /* BusFault */
    HardFault_Handler, /* UsageFault */
    0, 0, 0, 0,
    Default_Handler, /* SVCall */
    Default_Handler, /* DebugMonitor */
    0,
    PendSV_Handler,
    SysTick_Handler,
    Uart0Rx_Handler,
    Uart0Tx_Handler,
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, Default_Handler,
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, Default_Handler,
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, Default_Handler,
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, Default_Handler,
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, Default_Handler,
    Default_Handler, Default_Handler, Default_Handler, Default_Handler, Default_Handler,
};
