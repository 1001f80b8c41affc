/**
 * @file fw_daq.c
 * @brief XCP dynamic DAQ: the pool, the DAQ commands, the events' DTOs, as
 * firmware_model/daq.py.
 */
#include "fw_daq.h"

#include <string.h>

#include "fw_calibration.h"
#include "fw_le.h"
#include "fw_meas.h"
#include "fw_xcp_codes.h"

#define SEQ_FREE (0u)
#define SEQ_DAQ (1u)
#define SEQ_ODT (2u)
#define SEQ_ENTRY (3u)

#define MAX_DAQ ((uint16_t)FW_DAQ_MAX_LISTS)
#define PROPERTIES (0x13u)       /* dynamic, prescaler, timestamps */
#define KEY_BYTE (0x30u)         /* IDF_ABS_ODT_NUMBER, one address extension, default */
#define GRANULARITY (1u)
#define TIMESTAMP_MODE (0x7Au)   /* unit 10 ms, fixed, 2 bytes */
#define TIMESTAMP_TICKS (1u)
#define EVENT_PROPERTIES (0x84u) /* DAQ, consistency per event channel */
#define EVENT_MAX_LISTS (0xFFu)

#define MODE_SELECTED (0x01u)
#define MODE_TIMESTAMP (0x10u)
#define MODE_RUNNING (0x40u)

/* list record: first_odt u16, odt_count u8, flags u8, event u16, prescaler, priority, counter */
#define L_FIRST_ODT (0u)
#define L_ODT_COUNT (2u)
#define L_FLAGS (3u)
#define L_EVENT (4u)
#define L_PRESCALER (6u)
#define L_PRIORITY (7u)
#define L_COUNTER (8u)
#define LF_ODTS_DONE (0x01u)
#define LF_CONFIGURED (0x02u)
#define LF_RUNNING (0x04u)
#define LF_SELECTED (0x08u)
/* ODT record: first_entry u16, entry_count u8, flags u8 */
#define O_FIRST_ENTRY (0u)
#define O_ENTRY_COUNT (2u)
#define O_FLAGS (3u)
#define OF_ENTRIES_DONE (0x01u)
/* entry record: address u32, size u8 */
#define E_ADDRESS (0u)
#define E_SIZE (4u)

#if FW_CAL_STATUS_SIZE == 0 || FW_MEAS_BASE_ADDR < FW_MEAS_STATUS_ADDR + FW_CAL_STATUS_SIZE
#error "the measurement block must follow the status block"
#endif

typedef struct {
    const uint8_t *meas;
    const uint8_t *status;
} memory_t;

/* ------------------------------------------------------------------ the pool's records */
static uint8_t *list_at(fw_daq_t *d, uint32_t i)
{
    return &d->pool[i * FW_DAQ_LIST_BYTES];
}

static uint8_t *odt_at(fw_daq_t *d, uint32_t j)
{
    return &d->pool[(uint32_t)d->list_count * FW_DAQ_LIST_BYTES + j * FW_DAQ_ODT_BYTES];
}

static uint8_t *entry_at(fw_daq_t *d, uint32_t e)
{
    return &d->pool[(uint32_t)d->list_count * FW_DAQ_LIST_BYTES +
                    (uint32_t)d->odt_count * FW_DAQ_ODT_BYTES + e * FW_DAQ_ENTRY_BYTES];
}

static const uint8_t *clist_at(const fw_daq_t *d, uint32_t i)
{
    return &d->pool[i * FW_DAQ_LIST_BYTES];
}

void fw_daq_reset(fw_daq_t *d)
{
    memset(d, 0, sizeof(*d));
    d->seq = SEQ_FREE;
}

uint32_t fw_daq_pool_used(const fw_daq_t *d)
{
    return (uint32_t)d->list_count * FW_DAQ_LIST_BYTES + (uint32_t)d->odt_count * FW_DAQ_ODT_BYTES +
           (uint32_t)d->entry_count * FW_DAQ_ENTRY_BYTES;
}

bool fw_daq_running(const fw_daq_t *d)
{
    uint32_t i;
    for (i = 0u; i < d->list_count; i++) {
        if ((clist_at(d, i)[L_FLAGS] & LF_RUNNING) != 0u) {
            return true;
        }
    }
    return false;
}

bool fw_daq_active(const fw_daq_t *d, uint16_t event)
{
    uint32_t i;
    for (i = 0u; i < d->list_count; i++) {
        const uint8_t *l = clist_at(d, i);
        if ((l[L_FLAGS] & LF_RUNNING) != 0u && fw_ld_u16(&l[L_EVENT]) == event) {
            return true;
        }
    }
    return false;
}

bool fw_daq_due(const fw_daq_t *d, uint16_t event)
{
    uint32_t i;
    for (i = 0u; i < d->list_count; i++) {
        const uint8_t *l = clist_at(d, i);
        if ((l[L_FLAGS] & LF_RUNNING) != 0u && fw_ld_u16(&l[L_EVENT]) == event &&
            l[L_COUNTER] == 0u) {
            return true;
        }
    }
    return false;
}

bool fw_daq_is_command(uint8_t code)
{
    switch (code) {
    case CMD_FREE_DAQ:
    case CMD_ALLOC_DAQ:
    case CMD_ALLOC_ODT:
    case CMD_ALLOC_ODT_ENTRY:
    case CMD_SET_DAQ_PTR:
    case CMD_WRITE_DAQ:
    case CMD_SET_DAQ_LIST_MODE:
    case CMD_GET_DAQ_LIST_MODE:
    case CMD_START_STOP_DAQ_LIST:
    case CMD_START_STOP_SYNCH:
    case CMD_GET_DAQ_CLOCK:
    case CMD_GET_DAQ_PROCESSOR_INFO:
    case CMD_GET_DAQ_RESOLUTION_INFO:
    case CMD_GET_DAQ_EVENT_INFO:
        return true;
    default:
        return false;
    }
}

/** The region [address, address + size) lies inside: 1 the node's block, 2 status, 0 none. */
static int region_of(uint32_t address, uint32_t size)
{
    const uint64_t end = (uint64_t)address + size;
    if (address >= FW_MEAS_BASE_ADDR && end <= (uint64_t)FW_MEAS_BASE_ADDR + FW_MEAS_SIZE) {
        return 1;
    }
    if (address >= FW_MEAS_STATUS_ADDR && end <= (uint64_t)FW_MEAS_STATUS_ADDR + FW_CAL_STATUS_SIZE) {
        return 2;
    }
    return 0;
}

/* ------------------------------------------------------------------ commands */
static uint8_t err(uint8_t *resp, uint8_t code)
{
    resp[0] = FW_XCP_PID_ERR;
    resp[1] = code;
    return 2u;
}

static uint8_t ok(uint8_t *resp)
{
    resp[0] = FW_XCP_PID_RES;
    return 1u;
}

static bool fits_pool(const fw_daq_t *d, uint32_t more)
{
    return fw_daq_pool_used(d) + more <= FW_DAQ_POOL_BYTES;
}

static uint8_t alloc_daq(fw_daq_t *d, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    uint16_t count;
    if (len < 4u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    if (fw_daq_running(d)) {
        return err(resp, ERR_DAQ_ACTIVE);
    }
    if (d->seq != SEQ_FREE) {
        return err(resp, ERR_SEQUENCE);
    }
    count = fw_ld_u16(&cto[2]);
    if (count == 0u) {
        return err(resp, ERR_OUT_OF_RANGE);
    }
    if (!fits_pool(d, (uint32_t)count * FW_DAQ_LIST_BYTES)) {
        return err(resp, ERR_MEMORY_OVERFLOW);
    }
    d->list_count = count;
    memset(d->pool, 0, (uint32_t)count * FW_DAQ_LIST_BYTES);
    d->seq = SEQ_DAQ;
    return ok(resp);
}

static uint8_t alloc_odt(fw_daq_t *d, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    uint8_t *l;
    uint8_t count;
    if (len < 5u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    if (fw_daq_running(d)) {
        return err(resp, ERR_DAQ_ACTIVE);
    }
    if (d->seq != SEQ_DAQ && d->seq != SEQ_ODT) {
        return err(resp, ERR_SEQUENCE);
    }
    if (fw_ld_u16(&cto[2]) >= d->list_count) {
        return err(resp, ERR_OUT_OF_RANGE);
    }
    l = list_at(d, fw_ld_u16(&cto[2]));
    if ((l[L_FLAGS] & LF_ODTS_DONE) != 0u) {
        return err(resp, ERR_SEQUENCE);
    }
    count = cto[4];
    if (count == 0u || (uint32_t)d->odt_count + count > FW_DAQ_PID_COUNT) {
        return err(resp, ERR_OUT_OF_RANGE);
    }
    if (!fits_pool(d, (uint32_t)count * FW_DAQ_ODT_BYTES)) {
        return err(resp, ERR_MEMORY_OVERFLOW);
    }
    fw_st_u16(&l[L_FIRST_ODT], d->odt_count);
    l[L_ODT_COUNT] = count;
    l[L_FLAGS] = (uint8_t)(l[L_FLAGS] | LF_ODTS_DONE);
    memset(odt_at(d, d->odt_count), 0, (uint32_t)count * FW_DAQ_ODT_BYTES);
    d->odt_count = (uint16_t)(d->odt_count + count);
    d->seq = SEQ_ODT;
    return ok(resp);
}

static uint8_t alloc_odt_entry(fw_daq_t *d, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    const uint8_t *l;
    uint8_t *o;
    uint8_t count;
    if (len < 6u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    if (fw_daq_running(d)) {
        return err(resp, ERR_DAQ_ACTIVE);
    }
    if (d->seq != SEQ_ODT && d->seq != SEQ_ENTRY) {
        return err(resp, ERR_SEQUENCE);
    }
    if (fw_ld_u16(&cto[2]) >= d->list_count) {
        return err(resp, ERR_OUT_OF_RANGE);
    }
    l = list_at(d, fw_ld_u16(&cto[2]));
    if (cto[4] >= l[L_ODT_COUNT]) {
        return err(resp, ERR_OUT_OF_RANGE);
    }
    o = odt_at(d, (uint32_t)fw_ld_u16(&l[L_FIRST_ODT]) + cto[4]);
    if ((o[O_FLAGS] & OF_ENTRIES_DONE) != 0u) {
        return err(resp, ERR_SEQUENCE);
    }
    count = cto[5];
    if (count > FW_DAQ_MAX_ENTRIES_PER_ODT) {
        return err(resp, ERR_OUT_OF_RANGE);
    }
    if (!fits_pool(d, (uint32_t)count * FW_DAQ_ENTRY_BYTES)) {
        return err(resp, ERR_MEMORY_OVERFLOW);
    }
    fw_st_u16(&o[O_FIRST_ENTRY], d->entry_count);
    o[O_ENTRY_COUNT] = count;
    o[O_FLAGS] = (uint8_t)(o[O_FLAGS] | OF_ENTRIES_DONE);
    memset(entry_at(d, d->entry_count), 0, (uint32_t)count * FW_DAQ_ENTRY_BYTES);
    d->entry_count = (uint16_t)(d->entry_count + count);
    d->seq = SEQ_ENTRY;
    return ok(resp);
}

static uint8_t set_daq_ptr(fw_daq_t *d, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    const uint8_t *l;
    const uint8_t *o;
    if (len < 6u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    if (fw_ld_u16(&cto[2]) >= d->list_count) {
        return err(resp, ERR_OUT_OF_RANGE);
    }
    l = list_at(d, fw_ld_u16(&cto[2]));
    if (cto[4] >= l[L_ODT_COUNT]) {
        return err(resp, ERR_OUT_OF_RANGE);
    }
    if ((l[L_FLAGS] & LF_RUNNING) != 0u) {
        return err(resp, ERR_DAQ_ACTIVE);
    }
    o = odt_at(d, (uint32_t)fw_ld_u16(&l[L_FIRST_ODT]) + cto[4]);
    if (cto[5] >= o[O_ENTRY_COUNT]) {
        return err(resp, ERR_OUT_OF_RANGE);
    }
    d->has_ptr = true;
    d->ptr_daq = fw_ld_u16(&cto[2]);
    d->ptr_odt = cto[4];
    d->ptr_entry = cto[5];
    return ok(resp);
}

static uint8_t write_daq(fw_daq_t *d, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    const uint8_t *l;
    const uint8_t *o;
    uint32_t address;
    uint32_t used = 0u;
    uint32_t first;
    uint8_t i;
    uint8_t *e;
    if (len < 8u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    if (!d->has_ptr) {
        return err(resp, ERR_SEQUENCE);
    }
    l = list_at(d, d->ptr_daq);
    if ((l[L_FLAGS] & LF_RUNNING) != 0u) {
        return err(resp, ERR_DAQ_ACTIVE);
    }
    o = odt_at(d, (uint32_t)fw_ld_u16(&l[L_FIRST_ODT]) + d->ptr_odt);
    if (d->ptr_entry >= o[O_ENTRY_COUNT]) {
        return err(resp, ERR_OUT_OF_RANGE);
    }
    if (cto[1] != 0xFFu || cto[2] < 1u || cto[2] > FW_DAQ_MAX_ODT_ENTRY_SIZE || cto[3] != 0u) {
        return err(resp, ERR_OUT_OF_RANGE);
    }
    address = fw_ld_u32(&cto[4]);
    if (region_of(address, cto[2]) == 0) {
        return err(resp, ERR_ACCESS_DENIED);
    }
    first = fw_ld_u16(&o[O_FIRST_ENTRY]);
    for (i = 0u; i < o[O_ENTRY_COUNT]; i++) {
        if (i != d->ptr_entry) {
            used += entry_at(d, first + i)[E_SIZE];
        }
    }
    if (used + cto[2] > ((d->ptr_odt == 0u) ? FW_DAQ_FIRST_ODT_CAPACITY : FW_DAQ_ODT_CAPACITY)) {
        return err(resp, ERR_DAQ_CONFIG);
    }
    e = entry_at(d, first + d->ptr_entry);
    fw_st_u32(&e[E_ADDRESS], address);
    e[E_SIZE] = cto[2];
    d->ptr_entry++;
    return ok(resp);
}

static uint8_t set_daq_list_mode(fw_daq_t *d, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    uint8_t *l;
    if (len < 8u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    if (fw_ld_u16(&cto[2]) >= d->list_count) {
        return err(resp, ERR_OUT_OF_RANGE);
    }
    l = list_at(d, fw_ld_u16(&cto[2]));
    if ((l[L_FLAGS] & LF_RUNNING) != 0u) {
        return err(resp, ERR_DAQ_ACTIVE);
    }
    if ((cto[1] & (uint8_t)~MODE_TIMESTAMP) != 0u) {
        return err(resp, ERR_MODE_NOT_VALID);
    }
    if (fw_ld_u16(&cto[4]) >= FW_DAQ_EVENT_COUNT || cto[6] == 0u) {
        return err(resp, ERR_OUT_OF_RANGE);
    }
    l[L_EVENT] = cto[4];
    l[L_EVENT + 1u] = cto[5];
    l[L_PRESCALER] = cto[6];
    l[L_PRIORITY] = cto[7];
    l[L_FLAGS] = (uint8_t)(l[L_FLAGS] | LF_CONFIGURED);
    return ok(resp);
}

static uint8_t get_daq_list_mode(fw_daq_t *d, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    const uint8_t *l;
    uint8_t mode = MODE_TIMESTAMP;
    if (len < 4u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    if (fw_ld_u16(&cto[2]) >= d->list_count) {
        return err(resp, ERR_OUT_OF_RANGE);
    }
    l = list_at(d, fw_ld_u16(&cto[2]));
    if ((l[L_FLAGS] & LF_SELECTED) != 0u) {
        mode |= MODE_SELECTED;
    }
    if ((l[L_FLAGS] & LF_RUNNING) != 0u) {
        mode |= MODE_RUNNING;
    }
    resp[0] = FW_XCP_PID_RES;
    resp[1] = mode;
    resp[2] = 0u;
    resp[3] = 0u;
    resp[4] = l[L_EVENT];
    resp[5] = l[L_EVENT + 1u];
    resp[6] = (l[L_FLAGS] & LF_CONFIGURED) != 0u ? l[L_PRESCALER] : 1u;
    resp[7] = l[L_PRIORITY];
    return 8u;
}

/** Whether the list's mode is set and every ODT's entries are allocated and written. */
static bool complete(fw_daq_t *d, const uint8_t *l)
{
    uint32_t j;
    uint32_t i;
    const uint32_t first_odt = fw_ld_u16(&l[L_FIRST_ODT]);
    if ((l[L_FLAGS] & LF_CONFIGURED) == 0u || l[L_ODT_COUNT] == 0u) {
        return false;
    }
    for (j = 0u; j < l[L_ODT_COUNT]; j++) {
        const uint8_t *o = odt_at(d, first_odt + j);
        const uint32_t first = fw_ld_u16(&o[O_FIRST_ENTRY]);
        if ((o[O_FLAGS] & OF_ENTRIES_DONE) == 0u) {
            return false;
        }
        for (i = 0u; i < o[O_ENTRY_COUNT]; i++) {
            if (entry_at(d, first + i)[E_SIZE] == 0u) {
                return false;
            }
        }
    }
    return true;
}

/** DTOs per occurrence of `event` of the lists started or selected on it, `besides` apart. */
static uint32_t event_dtos(const fw_daq_t *d, uint16_t event, int32_t besides)
{
    uint32_t sum = 0u;
    uint32_t i;
    for (i = 0u; i < d->list_count; i++) {
        const uint8_t *l = clist_at(d, i);
        if ((int32_t)i != besides && fw_ld_u16(&l[L_EVENT]) == event &&
            (l[L_FLAGS] & (LF_RUNNING | LF_SELECTED)) != 0u) {
            sum += l[L_ODT_COUNT];
        }
    }
    return sum;
}

static uint8_t start_stop_daq_list(fw_daq_t *d, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    uint8_t *l;
    uint16_t daq;
    if (len < 4u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    if (cto[1] > 2u) {
        return err(resp, ERR_MODE_NOT_VALID);
    }
    daq = fw_ld_u16(&cto[2]);
    if (daq >= d->list_count) {
        return err(resp, ERR_OUT_OF_RANGE);
    }
    l = list_at(d, daq);
    if (cto[1] == 0u) {
        l[L_FLAGS] = (uint8_t)(l[L_FLAGS] & ~(LF_RUNNING | LF_SELECTED));
    } else {
        if (!complete(d, l)) {
            return err(resp, ERR_DAQ_CONFIG);
        }
        if (event_dtos(d, fw_ld_u16(&l[L_EVENT]), (int32_t)daq) + l[L_ODT_COUNT] >
            FW_DAQ_EVENT_DTO_LIMIT) {
            return err(resp, ERR_DAQ_CONFIG); /* does not fit the event's period */
        }
        if (cto[1] == 1u) {
            l[L_FLAGS] = (uint8_t)((l[L_FLAGS] | LF_RUNNING) & ~LF_SELECTED);
            l[L_COUNTER] = 0u;
        } else {
            l[L_FLAGS] = (uint8_t)(l[L_FLAGS] | LF_SELECTED);
        }
    }
    resp[0] = FW_XCP_PID_RES;
    resp[1] = (uint8_t)fw_ld_u16(&l[L_FIRST_ODT]); /* below FW_DAQ_PID_COUNT */
    return 2u;
}

static uint8_t start_stop_synch(fw_daq_t *d, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    uint32_t i;
    bool any = false;
    if (len < 2u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    if (cto[1] > 2u) {
        return err(resp, ERR_MODE_NOT_VALID);
    }
    if (cto[1] == 0u) {
        for (i = 0u; i < d->list_count; i++) {
            uint8_t *l = list_at(d, i);
            l[L_FLAGS] = (uint8_t)(l[L_FLAGS] & ~(LF_RUNNING | LF_SELECTED));
        }
        return ok(resp);
    }
    for (i = 0u; i < d->list_count; i++) {
        any = any || (list_at(d, i)[L_FLAGS] & LF_SELECTED) != 0u;
    }
    if (!any) {
        return err(resp, ERR_DAQ_CONFIG);
    }
    if (cto[1] == 1u) {
        uint16_t event;
        for (event = 0u; event < FW_DAQ_EVENT_COUNT; event++) {
            if (event_dtos(d, event, -1) > FW_DAQ_EVENT_DTO_LIMIT) {
                return err(resp, ERR_DAQ_CONFIG); /* a selected list moved onto a full event */
            }
        }
    }
    for (i = 0u; i < d->list_count; i++) {
        uint8_t *l = list_at(d, i);
        if ((l[L_FLAGS] & LF_SELECTED) != 0u) {
            l[L_FLAGS] = (uint8_t)(l[L_FLAGS] & ~(LF_SELECTED | LF_RUNNING));
            if (cto[1] == 1u) {
                l[L_FLAGS] = (uint8_t)(l[L_FLAGS] | LF_RUNNING);
            }
            l[L_COUNTER] = 0u;
        }
    }
    return ok(resp);
}

static const struct {
    uint8_t cycle;
    uint8_t unit;
    uint8_t priority;
} events[FW_DAQ_EVENT_COUNT] = {{10u, 6u, 1u}, {1u, 9u, 0u}}; /* 10 ms; 1 s */

static uint8_t get_daq_event_info(const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    uint16_t event;
    if (len < 4u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    event = fw_ld_u16(&cto[2]);
    if (event >= FW_DAQ_EVENT_COUNT) {
        return err(resp, ERR_OUT_OF_RANGE);
    }
    resp[0] = FW_XCP_PID_RES;
    resp[1] = EVENT_PROPERTIES;
    resp[2] = EVENT_MAX_LISTS;
    resp[3] = 0u; /* no name to upload: the A2L has it */
    resp[4] = events[event].cycle;
    resp[5] = events[event].unit;
    resp[6] = events[event].priority;
    return 7u;
}

uint8_t fw_daq_handle(fw_daq_t *d, const uint8_t *cto, uint8_t len, uint8_t resp[8],
                      uint32_t clock)
{
    switch (cto[0]) {
    case CMD_FREE_DAQ:
        fw_daq_reset(d);
        return ok(resp);
    case CMD_ALLOC_DAQ:
        return alloc_daq(d, cto, len, resp);
    case CMD_ALLOC_ODT:
        return alloc_odt(d, cto, len, resp);
    case CMD_ALLOC_ODT_ENTRY:
        return alloc_odt_entry(d, cto, len, resp);
    case CMD_SET_DAQ_PTR:
        return set_daq_ptr(d, cto, len, resp);
    case CMD_WRITE_DAQ:
        return write_daq(d, cto, len, resp);
    case CMD_SET_DAQ_LIST_MODE:
        return set_daq_list_mode(d, cto, len, resp);
    case CMD_GET_DAQ_LIST_MODE:
        return get_daq_list_mode(d, cto, len, resp);
    case CMD_START_STOP_DAQ_LIST:
        return start_stop_daq_list(d, cto, len, resp);
    case CMD_START_STOP_SYNCH:
        return start_stop_synch(d, cto, len, resp);
    case CMD_GET_DAQ_CLOCK:
        resp[0] = FW_XCP_PID_RES;
        resp[1] = 0u;
        resp[2] = 0u;
        resp[3] = 0u;
        fw_st_u32(&resp[4], clock);
        return 8u;
    case CMD_GET_DAQ_PROCESSOR_INFO:
        resp[0] = FW_XCP_PID_RES;
        resp[1] = PROPERTIES;
        fw_st_u16(&resp[2], MAX_DAQ);
        fw_st_u16(&resp[4], (uint16_t)FW_DAQ_EVENT_COUNT);
        resp[6] = 0u; /* no predefined lists */
        resp[7] = KEY_BYTE;
        return 8u;
    case CMD_GET_DAQ_RESOLUTION_INFO:
        resp[0] = FW_XCP_PID_RES;
        resp[1] = GRANULARITY;
        resp[2] = FW_DAQ_MAX_ODT_ENTRY_SIZE;
        resp[3] = GRANULARITY;
        resp[4] = 0u; /* no STIM */
        resp[5] = TIMESTAMP_MODE;
        fw_st_u16(&resp[6], TIMESTAMP_TICKS);
        return 8u;
    case CMD_GET_DAQ_EVENT_INFO:
        return get_daq_event_info(cto, len, resp);
    default:
        return err(resp, ERR_CMD_UNKNOWN);
    }
}

/* ------------------------------------------------------------------ events */
/** One ODT's DTO: its PID, the timestamp in a list's first ODT, the entries' bytes. */
static void build_dto(fw_daq_t *d, uint32_t odt, bool first, uint16_t timestamp,
                      const memory_t *m, fw_daq_dto_t *dto)
{
    const uint8_t *o = odt_at(d, odt);
    const uint32_t first_entry = fw_ld_u16(&o[O_FIRST_ENTRY]);
    uint32_t i;
    uint8_t n = 0u;
    dto->data[n++] = (uint8_t)odt;
    if (first) {
        fw_st_u16(&dto->data[n], timestamp);
        n = (uint8_t)(n + FW_DAQ_TIMESTAMP_SIZE);
    }
    for (i = 0u; i < o[O_ENTRY_COUNT]; i++) {
        const uint8_t *e = entry_at(d, first_entry + i);
        const uint32_t address = fw_ld_u32(&e[E_ADDRESS]);
        const uint8_t size = e[E_SIZE];
        const uint8_t *src = (region_of(address, size) == 1)
                                 ? &m->meas[address - FW_MEAS_BASE_ADDR]
                                 : &m->status[address - FW_MEAS_STATUS_ADDR];
        memcpy(&dto->data[n], src, size); /* WRITE_DAQ checked the region and the ODT's size */
        n = (uint8_t)(n + size);
    }
    dto->len = n;
}

uint8_t fw_daq_event(fw_daq_t *d, uint16_t event, const uint8_t *meas, const uint8_t *status,
                     uint16_t timestamp, fw_daq_dto_t out[FW_DAQ_EVENT_DTO_LIMIT])
{
    const memory_t m = {meas, status};
    uint8_t n = 0u;
    uint32_t i;
    for (i = 0u; i < d->list_count; i++) {
        uint8_t *l = list_at(d, i);
        bool due;
        if ((l[L_FLAGS] & LF_RUNNING) == 0u || fw_ld_u16(&l[L_EVENT]) != event) {
            continue;
        }
        due = l[L_COUNTER] == 0u && meas != NULL && status != NULL;
        l[L_COUNTER] = (uint8_t)((l[L_COUNTER] + 1u) % l[L_PRESCALER]);
        if (due) {
            const uint32_t first_odt = fw_ld_u16(&l[L_FIRST_ODT]);
            uint32_t j;
            for (j = 0u; j < l[L_ODT_COUNT] && n < FW_DAQ_EVENT_DTO_LIMIT; j++) { /* start checked */
                build_dto(d, first_odt + j, j == 0u, timestamp, &m, &out[n]);
                n++;
            }
        }
    }
    return n;
}
