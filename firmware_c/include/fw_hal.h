/**
 * @file fw_hal.h
 * @brief The firmware's hardware abstraction: its CAN driver, and a critical section.
 *
 * The node only ever sends a frame and takes the frames received since its last tick
 * (firmware_model/hal.py's CanDriver). A board provides a fw_can_driver_t (CMSIS-Driver
 * style: function pointers and a context), the bench's host build one over the
 * Python binding's buffers (firmware_c/host/fw_host.c). Time is not read here: the
 * control task is ticked by its 100 Hz timer, and the runtime that owns the timer
 * reports its lateness and reply latency (fw_node_note_timing; firmware_c/mcu/main.c
 * reads them from the board's microsecond clock, fw_board_time_us).
 */
#ifndef FW_HAL_H
#define FW_HAL_H

#include <stdbool.h>
#include <stdint.h>

#define FW_CAN_MAX_DLEN (8u)

/**
 * One CAN data frame: 11-bit identifier and its payload. `len` is the received length;
 * a driver that can receive longer (CAN FD) payloads reports their length and the first
 * 8 bytes, and the node refuses them on the length check before it reads a byte.
 */
typedef struct {
    uint16_t id;
    uint8_t len;
    uint8_t data[FW_CAN_MAX_DLEN];
} fw_can_frame_t;

/** What the firmware needs from a CAN peripheral driver. */
typedef struct {
    /** Queue a frame for transmission; false if the driver could not take it. */
    bool (*send)(void *ctx, const fw_can_frame_t *frame);
    /** Take the oldest frame received and not yet taken; false when there is none. */
    bool (*receive)(void *ctx, fw_can_frame_t *frame);
    void *ctx;
} fw_can_driver_t;

/**
 * Critical section around the calibration pages, which the XCP handler (CAN receive
 * interrupt) and the control tick (timer interrupt) share: an MCU masks interrupts
 * (__disable_irq / __enable_irq, restoring PRIMASK). The host build serialises its
 * calls in the binding instead, so the default is empty. A board that defines
 * FW_BOARD_CRITICAL provides the two functions below (nestable; mcu/mps2_an386/board.c).
 */
#ifdef FW_BOARD_CRITICAL
void fw_board_critical_enter(void);
void fw_board_critical_exit(void);
#define FW_CRITICAL_ENTER() fw_board_critical_enter()
#define FW_CRITICAL_EXIT() fw_board_critical_exit()
#endif
#ifndef FW_CRITICAL_ENTER
#define FW_CRITICAL_ENTER() ((void)0)
#define FW_CRITICAL_EXIT() ((void)0)
#endif

#endif /* FW_HAL_H */
