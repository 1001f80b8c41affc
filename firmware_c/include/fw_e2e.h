/**
 * @file fw_e2e.h
 * @brief E2E protection of the cyclic frames: CRC-8 SAE J1850 over the data id and bytes
 * 1..DLC-1 in byte 0, a 4-bit alive counter in the low nibble of byte 1 (firmware_model/e2e.py).
 */
#ifndef FW_E2E_H
#define FW_E2E_H

#include <stdbool.h>
#include <stdint.h>

#define FW_CRC8_POLY (0x1Du)
#define FW_CRC8_INIT (0xFFu)
#define FW_CRC8_XOROUT (0xFFu)

/** CRC-8 SAE J1850 over [data_id & 0xFF, data_id >> 8] + data[1..len-1]; len >= 1. */
uint8_t fw_crc8(uint16_t data_id, const uint8_t *data, uint8_t len);

/** Write the alive counter (low nibble of byte 1, high nibble kept), then the CRC in byte 0. */
void fw_e2e_protect(uint16_t data_id, uint8_t *data, uint8_t len, uint8_t counter);

/* ------------------------------------------------------------------ the receiver */
/*
 * The alive-counter receiver of one message, checked once per period (firmware_model/e2e.py's
 * Receiver, the rule in dbc/e2e.py's docstring): each frame of the period in arrival order,
 * length, then CRC, then the counter against the reference (the last accepted frame's):
 * accepted when the period's frames advanced it by the periods elapsed since it was due, or
 * one less (the reference's age counts its own lateness: used exactly when at most one
 * period late); a repetition (delta 0) refused, and a different payload under the reference's
 * counter refuses every frame the period had accepted; a refused frame never moves the
 * reference. After power-on the first good frame is accepted as it is, with the frames after
 * it in its period that continue its sequence (the newest taken as on time); after a timeout
 * (fw_e2e_rx_lost) the first good frame only re-establishes the reference.
 *
 * Streamed, as an MCU takes frames: fw_e2e_rx_begin at the start of the period, then
 * fw_e2e_rx_frame per frame, then fw_e2e_rx_end; the accepted payloads are kept until the
 * next begin (the node uses them once the period's frames are all in, because a later
 * frame may still refuse them).
 */

/** Largest alive-counter step ever accepted (the step is bounded by the periods first). */
#define FW_E2E_COUNTER_MAX_DELTA (14)
/** The reference's age in periods saturates here (uint8). */
#define FW_E2E_COUNTER_AGE_MAX (255u)
/**
 * Frames one period can accept: in step with time, two at most (the first must reach the
 * periods elapsed, or one less, and only a step of one can follow); in the period of the
 * first frame after power-on, that frame and the ones continuing its sequence, the newest of
 * them up to this bound (an older one is refused; tests/firmware_c/test_firmware_c.py checks it).
 */
#define FW_E2E_ACCEPT_MAX (3u)
#define FW_E2E_MAX_LEN (8u)

/* receiver states (firmware_model/e2e.py's SYNC_*) */
#define FW_E2E_SYNC_POWER_ON (0u) /**< after reset: the first good frame accepted as it is */
#define FW_E2E_SYNC_NO_DATA (1u)  /**< after a timeout: a good frame only re-establishes */
#define FW_E2E_SYNC_OK (2u)       /**< in sequence */

/* what fw_e2e_rx_frame says of a frame: accepted, or the node's rejection reason */
#define FW_E2E_ACCEPTED (0xFFu)
#define FW_E2E_REJ_LENGTH (0u)
#define FW_E2E_REJ_CRC (1u)
#define FW_E2E_REJ_COUNTER (2u)

typedef struct {
    uint16_t data_id;
    uint8_t length; /**< the message's DLC */
    uint8_t sync;
    int8_t ref; /**< the reference counter, -1 when none */
    uint8_t ref_data[FW_E2E_MAX_LEN];
    uint8_t since; /**< the reference's age in periods (from when it was due), saturating */
    /* the period in progress */
    int32_t advance; /**< counter steps the period's accepted frames made */
    uint8_t late;    /**< periods the newest accepted frame was late (0 or 1) */
    bool ref_now;    /**< the reference was accepted in this period */
    bool first_now;  /**< this period took the first frame after power-on */
    uint8_t n_accepted;
    uint8_t accepted[FW_E2E_ACCEPT_MAX][FW_E2E_MAX_LEN];
} fw_e2e_rx_t;

/** A receiver of `length`-byte frames of `data_id`, in its power-on state. */
void fw_e2e_rx_init(fw_e2e_rx_t *rx, uint16_t data_id, uint8_t length);
/** Power-on state. */
void fw_e2e_rx_reset(fw_e2e_rx_t *rx);
/** The node's timeout for this message expired: the next good frame only resynchronises. */
void fw_e2e_rx_lost(fw_e2e_rx_t *rx);
/**
 * A tick starts, nothing accepted yet; the age counts on when `new_period` (false: a second
 * tick in the period that had one, as the frame trigger's position after its watchdog).
 */
void fw_e2e_rx_begin(fw_e2e_rx_t *rx, bool new_period);
/**
 * One frame of the period: FW_E2E_ACCEPTED (its payload appended to `accepted`) or the
 * FW_E2E_REJ_* code that refuses it. `*voided` is set to how many frames the period had
 * accepted and this one refuses as well (a different payload under the reference's counter:
 * `accepted` is emptied; or, in the first period after power-on, the oldest of a full
 * `accepted`, which goes): they are counter rejections too.
 */
uint8_t fw_e2e_rx_frame(fw_e2e_rx_t *rx, const uint8_t *data, uint8_t len, uint8_t *voided);
/** The period's frames are all in: an accepted frame restarts the age (at its lateness). */
void fw_e2e_rx_end(fw_e2e_rx_t *rx);

#endif /* FW_E2E_H */
