/**
 * @file fw_slcan.h
 * @brief CAN over a serial line as the Lawicel (slcan) ASCII protocol: a board without a CAN
 * controller, on a UART, looks to the PC exactly like a node behind an slcan adapter.
 *
 * The PC (python-can's `slcan` interface, `-i slcan -c socket://127.0.0.1:PORT` for the
 * emulated MCU, `-c /dev/ttyACM0` for a real adapter) sends command lines ending in CR:
 *
 *   tIIILDD..   a classic data frame, 11-bit id IIII in hex, L = 0..8 bytes, 2 hex digits each
 *   O / L / C   open the channel (L: listen only) / close it
 *   Sn / sXXYY  bit rate (accepted while closed; this line has no bit rate of its own)
 *   V / N / F   version, serial number, status flags
 *
 * and reads back "z\r" for each transmitted frame, "\r" for another command done, BEL (0x07)
 * for one refused, and the frames the node sends, "tIIILDD..\r". A frame of any other kind
 * (T extended id, r/R remote, d/D/b/B CAN FD) is answered as sent but never reaches the
 * node: it is counted by kind, as the bench's driver counts what a classic controller
 * would not deliver. A line longer than FW_SLCAN_LINE_MAX (a CAN FD payload) is dropped
 * whole. While the channel is closed the node's frames are dropped (and counted), as a
 * controller with no one on the bus to acknowledge them would give them up.
 *
 * Portable C99: the board feeds received bytes in and takes the bytes to send out.
 */
#ifndef FW_SLCAN_H
#define FW_SLCAN_H

#include <stdbool.h>
#include <stdint.h>

#include "fw_hal.h"

#define FW_SLCAN_LINE_MAX (32u)  /**< "T" + 8 + 1 + 16 = 26 characters, with room */
#define FW_SLCAN_REPLY_MAX (8u)  /**< the longest answer to a command, "V0101\r" */
#define FW_SLCAN_FRAME_MAX (22u) /**< "t" + 3 + 1 + 16 + "\r" */

/* kinds of frames the node never sees: index into fw_slcan_t.dropped */
#define FW_SLCAN_DROP_EXTENDED (0u)
#define FW_SLCAN_DROP_REMOTE (1u)
#define FW_SLCAN_DROP_FD (2u)
#define FW_SLCAN_DROP_MALFORMED (3u)
#define FW_SLCAN_DROP_CLOSED (4u) /**< a data frame sent to a closed channel */
#define FW_SLCAN_DROP_KINDS (5u)

/** The line's state; its counters come first, nine 32-bit words that the bench reads from
 * the emulated MCU's memory in this order (host/nodes/qemu.py, SLCAN_COUNTERS). */
typedef struct {
    uint32_t frames_in;  /**< frames handed to the node */
    uint32_t frames_out; /**< frames of the node put on the line */
    uint32_t tx_closed;  /**< frames of the node dropped while the channel was closed */
    uint32_t refused;    /**< commands answered with BEL */
    uint32_t dropped[FW_SLCAN_DROP_KINDS];
    char line[FW_SLCAN_LINE_MAX];
    uint8_t len;
    bool too_long;
    bool open;
    bool listen_only;
} fw_slcan_t;

void fw_slcan_init(fw_slcan_t *s);

/**
 * Take one received byte. When it ends a line, the answer is written to `reply` (at most
 * FW_SLCAN_REPLY_MAX bytes, `*reply_len` of them, 0: none) and, if the line was a classic
 * data frame for an open channel, `frame` is filled and true returned: hand it to the node.
 */
bool fw_slcan_feed(fw_slcan_t *s, uint8_t byte, fw_can_frame_t *frame, uint8_t *reply,
                   uint8_t *reply_len);

/**
 * The line of one frame the node sends, into `out` (FW_SLCAN_FRAME_MAX bytes); its length,
 * 0 if the channel is closed (the frame is dropped and counted) or the frame is not a classic
 * one (len > 8).
 */
uint8_t fw_slcan_encode(fw_slcan_t *s, const fw_can_frame_t *frame, uint8_t *out);

#endif /* FW_SLCAN_H */
