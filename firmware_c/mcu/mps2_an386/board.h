/**
 * @file board.h
 * @brief The MPS2 AN386 board's own pieces: its set-up and interrupt handlers.
 *
 * The board (board.c) implements fw_board.h for the runtime (mcu/main.c): its "CAN
 * controller" is UART0 speaking slcan (fw_slcan.h) on a 1-byte receive buffer, its
 * clocks are the 25 MHz CMSDK timers 0 (free-running: microseconds) and 1 (the tick probe's
 * cycles, restarted as each control task starts) and SysTick (100 Hz, from the 25 MHz processor clock), the control task in
 * lock-step is PendSV, and its NVM page a host file through semihosting.
 */
#ifndef BOARD_H
#define BOARD_H

#include <stdint.h>

#define STACK_PAINT (0xA5A5A5A5u) /**< the stack's fill at reset, for its high-water mark */

void board_init(void);
void SysTick_Handler(void);
void PendSV_Handler(void);
void Uart0Rx_Handler(void);
void Uart0Tx_Handler(void);

#endif /* BOARD_H */
