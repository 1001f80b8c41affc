/**
 * @file fw_daq.h
 * @brief XCP dynamic DAQ over the measurable memory: lists, ODTs and entries in one fixed
 * pool, the events' DTOs (firmware_model/daq.py).
 *
 * The configuration lives in a byte pool of FW_DAQ_POOL_BYTES, as the XCP standard's
 * sequence lays it down: FW_DAQ_LIST_BYTES per list (allocated first, by ALLOC_DAQ), then
 * FW_DAQ_ODT_BYTES per ODT (ALLOC_ODT, list by list), then FW_DAQ_ENTRY_BYTES per ODT
 * entry (ALLOC_ODT_ENTRY), each record little-endian at its place in the pool; an
 * allocation beyond the pool answers ERR_MEMORY_OVERFLOW and allocates nothing. Every rule
 * (the sequence, what a running list refuses, what an entry may address, the event's DTO
 * limit) and every response byte is the model's; its module docstring has them.
 *
 * A DTO (classic CAN, at most 8 bytes): the absolute ODT number, the 16-bit timestamp in a
 * list's first ODT, the entries' bytes. fw_daq_event copies an event's due lists from one
 * snapshot of the measurable memory (the node's block, fw_meas_sample, and the status
 * block), so a sample is one tick's state.
 */
#ifndef FW_DAQ_H
#define FW_DAQ_H

#include <stdbool.h>
#include <stdint.h>

#define FW_DAQ_MAX_DTO (8u)
#define FW_DAQ_POOL_BYTES (1024u)
#define FW_DAQ_LIST_BYTES (12u)
#define FW_DAQ_ODT_BYTES (8u)
#define FW_DAQ_ENTRY_BYTES (5u)
#define FW_DAQ_MAX_LISTS (FW_DAQ_POOL_BYTES / FW_DAQ_LIST_BYTES)
#define FW_DAQ_MAX_ODT_ENTRY_SIZE (4u)
#define FW_DAQ_TIMESTAMP_SIZE (2u)
#define FW_DAQ_ODT_CAPACITY (FW_DAQ_MAX_DTO - 1u)
#define FW_DAQ_FIRST_ODT_CAPACITY (FW_DAQ_ODT_CAPACITY - FW_DAQ_TIMESTAMP_SIZE)
#define FW_DAQ_MAX_ENTRIES_PER_ODT (FW_DAQ_ODT_CAPACITY)
#define FW_DAQ_PID_COUNT (0xFCu)
/** DTOs one event occurrence may send: 16 frames take 43 % of a 10 ms period at 500 kbit/s. */
#define FW_DAQ_EVENT_DTO_LIMIT (16u)

#define FW_DAQ_EVENT_CONTROL (0u) /**< the 10 ms control task's end */
#define FW_DAQ_EVENT_TIMING (1u)  /**< the 1 s timing window closed (CONTROLLER_TIMING sent) */
#define FW_DAQ_EVENT_COUNT (2u)

typedef struct {
    uint8_t len;
    uint8_t data[FW_DAQ_MAX_DTO];
} fw_daq_dto_t;

typedef struct {
    uint8_t pool[FW_DAQ_POOL_BYTES];
    uint16_t list_count;
    uint16_t odt_count;
    uint16_t entry_count;
    uint8_t seq; /**< where the allocation sequence stands (freed, lists, ODTs, entries) */
    bool has_ptr;
    uint16_t ptr_daq; /**< SET_DAQ_PTR: list, relative ODT, relative entry */
    uint8_t ptr_odt;
    uint8_t ptr_entry;
} fw_daq_t;

/** FREE_DAQ: every list stopped and freed. */
void fw_daq_reset(fw_daq_t *d);

/** Whether a DAQ command code is one fw_daq_handle answers. */
bool fw_daq_is_command(uint8_t code);

/**
 * One DAQ command packet of `len` bytes -> the response's length in `resp` (always one:
 * positive, or ERR with its code). `clock`: the DAQ clock now (GET_DAQ_CLOCK).
 */
uint8_t fw_daq_handle(fw_daq_t *d, const uint8_t *cto, uint8_t len, uint8_t resp[8],
                      uint32_t clock);

/** Whether any list is running (GET_STATUS's DAQ_RUNNING). */
bool fw_daq_running(const fw_daq_t *d);

/** Whether a list is running on `event` (a caller samples the memory only then). */
bool fw_daq_active(const fw_daq_t *d, uint16_t event);

/** Whether a list running on `event` samples at its next occurrence (its prescaler came round). */
bool fw_daq_due(const fw_daq_t *d, uint16_t event);

/** Bytes of the pool the configuration takes. */
uint32_t fw_daq_pool_used(const fw_daq_t *d);

/**
 * The DTOs of `event` now into `out`, in list then ODT order; their number (0: nothing due).
 * `meas` is the node's measurement block (FW_MEAS_SIZE bytes), `status` the status block
 * (FW_CAL_STATUS_SIZE bytes), `timestamp` the DAQ clock at the task's start. Both may be NULL
 * when fw_daq_due says no list is due (the prescalers count, nothing is sent).
 */
uint8_t fw_daq_event(fw_daq_t *d, uint16_t event, const uint8_t *meas, const uint8_t *status,
                     uint16_t timestamp, fw_daq_dto_t out[FW_DAQ_EVENT_DTO_LIMIT]);

#endif /* FW_DAQ_H */
