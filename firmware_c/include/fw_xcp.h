/**
 * @file fw_xcp.h
 * @brief XCP slave (ASAM MCD-1 XCP 1.x, CAN transport) over the calibration memory
 * (firmware_model/xcp_slave.py).
 *
 * fw_xcp_handle takes one command packet (the payload of an XCP_MASTER frame) and
 * writes the response packet for an XCP_SLAVE frame; it returns the response's length,
 * 0 when the protocol sends nothing (any command but CONNECT while disconnected). It
 * never blocks and needs no control tick, as it runs in the CAN receive interrupt;
 * only the commit's swap waits for the tick (fw_cal_take_commit).
 *
 * Memory map (byte granularity, Intel byte order): FW_CAL_BASE_ADDR, FW_CAL_SIZE
 * bytes, two pages (1 working, read/write, the XCP default; 0 active, read-only);
 * FW_XCP_STATUS_ADDR, the commit status block, read-only. CAL/PAG is locked at every
 * CONNECT when built locked; key = CRC-32(seed + "pneubench"), little-endian. A
 * DOWNLOAD that touches the calibration struct's padding answers ERR_ACCESS_DENIED and
 * writes nothing. With DAQ offered (the default, fw_xcp_offer_daq), the dynamic DAQ commands
 * go to fw_daq.c; CONNECT, DISCONNECT and a wrong key stop and free every list.
 *
 * One master at a time: while a session is live, a CONNECT is answered only when it can
 * be the same master's retry (no other command since the last CONNECT); any other gets
 * no response. A session is live until DISCONNECT, a wrong key, or FW_XCP_SESSION_IDLE_TICKS
 * control ticks without a command, counted on the node's tick counter the slave is given
 * (without one, only DISCONNECT and a wrong key end it).
 */
#ifndef FW_XCP_H
#define FW_XCP_H

#include <stdbool.h>
#include <stdint.h>

#include "fw_calibration.h"
#include "fw_daq.h"

#define FW_XCP_STATUS_ADDR (0x20002000u)
#define FW_XCP_MAX_CTO (8u)
#define FW_XCP_MAX_DTO (8u)
#define FW_XCP_MAX_DOWNLOAD (FW_XCP_MAX_CTO - 2u)
#define FW_XCP_MAX_UPLOAD (FW_XCP_MAX_CTO - 1u)
#define FW_XCP_MAX_CHECKSUM_BLOCK (0x10000u)
#define FW_XCP_SEED_DEFAULT (0x2545F491u)
/** Control ticks (2 s) without any command after which a session is no longer live. */
#define FW_XCP_SESSION_IDLE_TICKS (200)

#if FW_CAL_BASE_ADDR + FW_CAL_SIZE > FW_XCP_STATUS_ADDR
#error "calibration image overlaps the XCP status block"
#endif

typedef struct {
    fw_cal_t *cal;
    bool locked_by_default;
    uint32_t seed_state; /**< xorshift32 state, non-zero */
    bool connected;
    uint8_t protection;
    uint32_t mta;
    uint8_t xcp_page;
    bool has_seed;
    uint8_t seed[4];
    const volatile uint32_t *ticks; /**< the node's tick counter (the idle clock), or NULL */
    uint32_t last_tick;             /**< *ticks at the last command answered */
    uint32_t since_connect;         /**< commands since the last CONNECT answered, saturating */
    uint32_t connects_refused;      /**< CONNECTs left unanswered while a session was live */
    bool daq_on;                    /**< DAQ offered (CONNECT's DAQ resource, the commands) */
    fw_daq_t daq;
} fw_xcp_t;

/**
 * A slave over `cal`, its session's idle clock read from `ticks` (the node's tick counter;
 * NULL: none); false (and nothing set up) for a zero seed state.
 */
bool fw_xcp_init(fw_xcp_t *x, fw_cal_t *cal, bool locked, uint32_t seed_state,
                 const volatile uint32_t *ticks);

/** One command packet of `len` bytes -> response length in `resp` (0: no response). */
uint8_t fw_xcp_handle(fw_xcp_t *x, const uint8_t *cto, uint8_t len, uint8_t resp[FW_XCP_MAX_CTO]);

/**
 * Offer DAQ or not (fw_xcp_init offers it): without, CONNECT announces CAL/PAG alone and
 * the DAQ commands answer ERR_CMD_UNKNOWN, as a build without DAQ. Frees every DAQ list.
 */
void fw_xcp_offer_daq(fw_xcp_t *x, bool on);

/** Whether a DAQ list runs on `event` in a live session. */
bool fw_xcp_daq_active(const fw_xcp_t *x, uint16_t event);

/** Whether a list is due at `event`'s occurrence now: the memory needs sampling only then. */
bool fw_xcp_daq_due(const fw_xcp_t *x, uint16_t event);

/**
 * At the end of `event`'s task: its DTOs into `out` (their number), from the node's
 * measurement block `meas` (FW_MEAS_SIZE bytes, fw_meas_sample; NULL when fw_xcp_daq_due
 * said no) and the status block read now; `timestamp` is the DAQ clock (the tick counter) at
 * the task's start.
 */
uint8_t fw_xcp_daq_event(fw_xcp_t *x, uint16_t event, const uint8_t *meas, uint16_t timestamp,
                         fw_daq_dto_t out[FW_DAQ_EVENT_DTO_LIMIT]);

/** The unlock key for a seed: CRC-32(seed + "pneubench"), little-endian. */
void fw_xcp_compute_key(const uint8_t seed[4], uint8_t key[4]);

#endif /* FW_XCP_H */
