/**
 * @file fw_host.h
 * @brief The host build's CAN driver: the period's received frames from the binding's
 * buffer, the sent frames into a small transmit mailbox the binding drains.
 *
 * The software-in-the-loop side of fw_hal.h, used by the Python binding
 * (firmware_c/binding.py) and by the replay harness (firmware_c/test/replay.c). Frames
 * cross as packed records of FW_HOST_FRAME_BYTES bytes: id (u16 little-endian),
 * length, 8 data bytes.
 */
#ifndef FW_HOST_H
#define FW_HOST_H

#include <stdbool.h>
#include <stdint.h>

#include "fw_hal.h"
#include "fw_node.h"

#define FW_HOST_FRAME_BYTES (11u)
#define FW_HOST_TX_MAX (4u) /**< transmit mailboxes: a tick sends at most 3 frames */

typedef struct {
    const uint8_t *rx; /**< the period's frames, packed */
    uint32_t rx_count;
    uint32_t rx_next;
    uint8_t tx[FW_HOST_TX_MAX * FW_HOST_FRAME_BYTES];
    uint32_t tx_count;
    fw_can_driver_t driver;
} fw_host_driver_t;

void fw_host_driver_init(fw_host_driver_t *d);

/**
 * Hand the node `rx_count` packed frames, tick it once (`new_period` false: a second tick in
 * the period, fw_node_tick_same_period); the number of frames it sent.
 */
uint32_t fw_host_tick(fw_node_t *n, fw_host_driver_t *d, const uint8_t *rx, uint32_t rx_count,
                      bool new_period);

/**
 * `ticks` ticks, each fed the same `rx_count` packed frames with their alive counters
 * advanced and CRCs renewed (a benchmark of the tick alone, no binding in the loop).
 * Returns a checksum of every frame sent, so that no work can be skipped.
 */
uint32_t fw_host_run(fw_node_t *n, fw_host_driver_t *d, uint8_t *rx, uint32_t rx_count,
                     uint32_t ticks);

/* The fixed-point primitives (static inline in fw_fixedpoint.h), callable from the tests. */
int64_t fw_host_ssat(int64_t x, unsigned bits);
int64_t fw_host_div_round(int64_t a, int64_t b);
int64_t fw_host_rshift_round(int64_t x, unsigned n);

#endif /* FW_HOST_H */
