/**
 * @file fw_board.h
 * @brief What a board gives the firmware's runtime (mcu/main.c), and what it calls in it.
 *
 * The runtime (main.c) owns the node, its calibration pages and XCP slave, the receive
 * FIFO and the control task; a board provides its CAN controller, clocks, NVM page and
 * interrupt plumbing through the fw_board_* functions below and calls the three entry
 * points from its interrupts. mcu/mps2_an386/ is one board: the Cortex-M4 that QEMU
 * emulates, whose "CAN controller" is its UART speaking slcan.
 */
#ifndef FW_BOARD_H
#define FW_BOARD_H

#include <stdbool.h>
#include <stdint.h>

#include "fw_hal.h"

/* ---- provided by the board */

/** Queue a frame for transmission (no wait); false if the controller has no room. */
bool fw_board_can_send(const fw_can_frame_t *frame);
/** Start transmitting what fw_board_can_send queued (the control task calls it after its
 * tick, so the tick is measured without the wire; the XCP answer calls it at once). */
void fw_board_can_flush(void);
/** Microseconds on a free-running clock (wraps at 2^32). */
uint32_t fw_board_time_us(void);
/** A free-running up-counter for the tick probe (its unit is the board's to say). */
uint32_t fw_board_cycles(void);
/** Bytes of the stored NVM image read into dst (at most capacity), 0: none stored. */
uint32_t fw_board_nvm_read(uint8_t *dst, uint32_t capacity);
/** Store the NVM image; false if it could not be written whole. */
bool fw_board_nvm_write(const uint8_t *src, uint32_t length);
/** True: lock-step, the control task runs on each PLANT_FEEDBACK and never on the timer. */
bool fw_board_frame_trigger(void);
/** Run fw_board_tick_isr soon, at the control task's priority (below the CAN receive's). */
void fw_board_pend_tick(void);
/** The 100 Hz timer's next interrupt in `in_us`, then every 10 ms from that one. */
void fw_board_timer_align(uint32_t in_us);
/** Start the 100 Hz timer (fw_board_timer_isr every 10 ms). */
void fw_board_timer_start(void);
/** Enable the CAN controller's receive interrupt (the runtime is set up by then). */
void fw_board_can_start(void);
/** Sleep until an interrupt. */
void fw_board_wait_for_interrupt(void);

/* ---- called by the board */

/** A classic 11-bit data frame received (the controller delivers no other kind). */
void fw_board_can_rx_isr(const fw_can_frame_t *frame);
/** The 100 Hz timer interrupt. */
void fw_board_timer_isr(void);
/** The control task pended by fw_board_pend_tick. */
void fw_board_tick_isr(void);

/**
 * The control task's cost, in fw_board_cycles() units, over every tick since boot: what
 * `pneubench` reads from the emulated MCU's memory after a run (host/nodes/qemu.py).
 * Only fw_node_tick itself is counted (the HAL's queueing of its frames included, their
 * transmission not).
 */
typedef struct {
    uint32_t magic; /**< FW_TICK_PROBE_MAGIC once initialised */
    uint32_t ticks;
    uint32_t last;
    uint32_t min;
    uint32_t max;
    uint32_t max_tick; /**< index (from 0) of the first tick that took max */
    uint32_t sum_lo;   /**< the sum over every tick, 64 bits in two words */
    uint32_t sum_hi;
    uint32_t rx_overflows; /**< frames lost to a full receive FIFO */
} fw_tick_probe_t;

#define FW_TICK_PROBE_MAGIC (0x50524F42u) /* "PROB" */

extern volatile fw_tick_probe_t fw_tick_probe;

#endif /* FW_BOARD_H */
