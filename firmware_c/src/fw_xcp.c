/**
 * @file fw_xcp.c
 * @brief The XCP command handler: CONNECT .. COPY_CAL_PAGE and the DAQ commands (fw_daq.c), as
 * firmware_model/xcp_slave.py.
 */
#include "fw_xcp.h"

#include <string.h>

#include "fw_le.h"
#include "fw_meas.h"
#include "fw_nvm.h"
#include "fw_xcp_codes.h"

#define PID_RES FW_XCP_PID_RES
#define PID_ERR FW_XCP_PID_ERR
#define RESOURCE_CALPAG (0x01u)
#define RESOURCE_DAQ (0x04u)
#define SESSION_STORE_CAL_REQ (0x01u)
#define SESSION_DAQ_RUNNING (0x40u)
#define SET_REQUEST_STORE_CAL (0x01u)
#define SET_CAL_PAGE_ECU (0x01u)
#define SET_CAL_PAGE_XCP (0x02u)
#define SET_CAL_PAGE_ALL (0x80u)
#define CHECKSUM_XCP_CRC_32 (0x09u)
#define SEGMENT (0u)
#define PROTOCOL_LAYER_VERSION (1u)
#define TRANSPORT_LAYER_VERSION (1u)
#define DRIVER_VERSION (0x10u)
#define COMM_MODE_BASIC (0x80u) /* Intel byte order, byte granularity, GET_COMM_MODE_INFO */

#if FW_XCP_STATUS_ADDR != FW_MEAS_STATUS_ADDR
#error "the status block's address differs from the measurement table's"
#endif

#define REGION_NONE (0)
#define REGION_CAL (1)
#define REGION_STATUS (2)

static const uint8_t key_salt[9] = {'p', 'n', 'e', 'u', 'b', 'e', 'n', 'c', 'h'};

static uint8_t err(uint8_t resp[FW_XCP_MAX_CTO], uint8_t code)
{
    resp[0] = PID_ERR;
    resp[1] = code;
    return 2u;
}

static uint8_t ok(uint8_t resp[FW_XCP_MAX_CTO])
{
    resp[0] = PID_RES;
    return 1u;
}

void fw_xcp_compute_key(const uint8_t seed[4], uint8_t key[4])
{
    fw_st_u32(key, fw_crc32(key_salt, (uint32_t)sizeof(key_salt), fw_crc32(seed, 4u, 0u)));
}

bool fw_xcp_init(fw_xcp_t *x, fw_cal_t *cal, bool locked, uint32_t seed_state,
                 const volatile uint32_t *ticks)
{
    if (seed_state == 0u) {
        return false;
    }
    memset(x, 0, sizeof(*x));
    x->cal = cal;
    x->locked_by_default = locked;
    x->seed_state = seed_state;
    x->xcp_page = FW_PAGE_WORKING;
    x->ticks = ticks;
    x->daq_on = true;
    fw_daq_reset(&x->daq);
    return true;
}

void fw_xcp_offer_daq(fw_xcp_t *x, bool on)
{
    x->daq_on = on;
    fw_daq_reset(&x->daq);
}

/** The session ended or restarted: every DAQ list stopped and freed. */
static void end_daq(fw_xcp_t *x)
{
    fw_daq_reset(&x->daq);
}

static void next_seed(fw_xcp_t *x)
{
    uint32_t s = x->seed_state;
    s ^= s << 13;
    s ^= s >> 17;
    s ^= s << 5;
    x->seed_state = s;
    fw_st_u32(x->seed, s);
    x->has_seed = true;
}

/** The region [address, address + length) lies inside, else REGION_NONE. */
static int region(uint32_t address, uint32_t length)
{
    const uint64_t end = (uint64_t)address + length;
    if (address >= FW_CAL_BASE_ADDR && end <= (uint64_t)FW_CAL_BASE_ADDR + FW_CAL_SIZE) {
        return REGION_CAL;
    }
    if (address >= FW_XCP_STATUS_ADDR && end <= (uint64_t)FW_XCP_STATUS_ADDR + FW_CAL_STATUS_SIZE) {
        return REGION_STATUS;
    }
    return REGION_NONE;
}

/** Copy a readable block (checked by region()) into dst. */
static void read_block(fw_xcp_t *x, int where, uint32_t address, uint8_t *dst, uint32_t length)
{
    if (where == REGION_CAL) {
        fw_cal_read(x->cal, x->xcp_page, address - FW_CAL_BASE_ADDR, dst, length);
    } else {
        uint8_t status[FW_CAL_STATUS_SIZE];
        fw_cal_status_image(x->cal, status);
        memcpy(dst, &status[address - FW_XCP_STATUS_ADDR], length);
    }
}

static uint8_t cmd_connect(fw_xcp_t *x, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    if (len < 2u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    x->connected = true;
    x->protection = x->locked_by_default ? RESOURCE_CALPAG : 0u;
    x->mta = 0u;
    x->xcp_page = FW_PAGE_WORKING;
    x->has_seed = false;
    fw_cal_reset_working(x->cal);
    end_daq(x);
    (void)cto;
    resp[0] = PID_RES;
    resp[1] = (uint8_t)(RESOURCE_CALPAG | (x->daq_on ? RESOURCE_DAQ : 0u));
    resp[2] = COMM_MODE_BASIC;
    resp[3] = FW_XCP_MAX_CTO;
    resp[4] = (uint8_t)(FW_XCP_MAX_DTO & 0xFFu);
    resp[5] = (uint8_t)(FW_XCP_MAX_DTO >> 8);
    resp[6] = PROTOCOL_LAYER_VERSION;
    resp[7] = TRANSPORT_LAYER_VERSION;
    return 8u;
}

static uint8_t cmd_get_status(fw_xcp_t *x, uint8_t *resp)
{
    resp[0] = PID_RES;
    resp[1] = fw_cal_store_requested(x->cal) ? SESSION_STORE_CAL_REQ : 0u;
    if (x->daq_on && fw_daq_running(&x->daq)) {
        resp[1] = (uint8_t)(resp[1] | SESSION_DAQ_RUNNING);
    }
    resp[2] = x->protection;
    resp[3] = 0u;
    resp[4] = 0u;
    resp[5] = 0u;
    return 6u;
}

static uint8_t cmd_set_request(fw_xcp_t *x, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    if (len < 2u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    if (cto[1] != SET_REQUEST_STORE_CAL) {
        return err(resp, ERR_OUT_OF_RANGE);
    }
    if ((x->protection & RESOURCE_CALPAG) != 0u) {
        return err(resp, ERR_ACCESS_LOCKED);
    }
    fw_cal_request_store(x->cal);
    return ok(resp);
}

static uint8_t cmd_get_seed(fw_xcp_t *x, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    if (len < 3u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    if (cto[1] != 0u) {
        return err(resp, ERR_OUT_OF_RANGE); /* the whole seed fits one frame */
    }
    if (cto[2] != RESOURCE_CALPAG) {
        return err(resp, ERR_OUT_OF_RANGE);
    }
    if ((x->protection & cto[2]) == 0u) {
        x->has_seed = false;
        resp[0] = PID_RES;
        resp[1] = 0u;
        return 2u;
    }
    next_seed(x);
    resp[0] = PID_RES;
    resp[1] = 4u;
    memcpy(&resp[2], x->seed, 4u);
    return 6u;
}

static uint8_t cmd_unlock(fw_xcp_t *x, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    uint8_t expected[4];
    if (len < 2u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    if (!x->has_seed) {
        return err(resp, ERR_SEQUENCE);
    }
    if (cto[1] != 4u || len < 6u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    fw_xcp_compute_key(x->seed, expected);
    x->has_seed = false;
    if (memcmp(&cto[2], expected, 4u) != 0) {
        x->connected = false; /* wrong key: the slave goes to the disconnected state */
        end_daq(x);
        return err(resp, ERR_ACCESS_LOCKED);
    }
    x->protection = (uint8_t)(x->protection & ~RESOURCE_CALPAG);
    resp[0] = PID_RES;
    resp[1] = x->protection;
    return 2u;
}

static uint8_t cmd_set_mta(fw_xcp_t *x, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    if (len < 8u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    if (cto[3] != 0u) {
        return err(resp, ERR_OUT_OF_RANGE); /* only address extension 0 */
    }
    x->mta = fw_ld_u32(&cto[4]);
    return ok(resp);
}

static uint8_t upload_from(fw_xcp_t *x, uint32_t address, uint8_t n, uint8_t *resp)
{
    const int where = region(address, n);
    if (where == REGION_NONE) {
        return err(resp, ERR_ACCESS_DENIED);
    }
    read_block(x, where, address, &resp[1], n);
    x->mta = address + n;
    resp[0] = PID_RES;
    return (uint8_t)(1u + n);
}

static uint8_t cmd_upload(fw_xcp_t *x, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    if (len < 2u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    if (cto[1] < 1u || cto[1] > FW_XCP_MAX_UPLOAD) {
        return err(resp, ERR_OUT_OF_RANGE); /* no slave block mode on CAN here */
    }
    return upload_from(x, x->mta, cto[1], resp);
}

static uint8_t cmd_short_upload(fw_xcp_t *x, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    if (len < 8u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    if (cto[1] < 1u || cto[1] > FW_XCP_MAX_UPLOAD) {
        return err(resp, ERR_OUT_OF_RANGE);
    }
    if (cto[3] != 0u) {
        return err(resp, ERR_OUT_OF_RANGE);
    }
    return upload_from(x, fw_ld_u32(&cto[4]), cto[1], resp);
}

static uint8_t cmd_build_checksum(fw_xcp_t *x, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    uint8_t block[FW_CAL_SIZE > FW_CAL_STATUS_SIZE ? FW_CAL_SIZE : FW_CAL_STATUS_SIZE];
    uint32_t size;
    int where;
    if (len < 8u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    size = fw_ld_u32(&cto[4]);
    if (size < 1u || size > FW_XCP_MAX_CHECKSUM_BLOCK) {
        resp[0] = PID_ERR;
        resp[1] = ERR_OUT_OF_RANGE;
        resp[2] = 0u;
        resp[3] = 0u;
        fw_st_u32(&resp[4], FW_XCP_MAX_CHECKSUM_BLOCK);
        return 8u;
    }
    where = region(x->mta, size);
    if (where == REGION_NONE) {
        return err(resp, ERR_ACCESS_DENIED);
    }
    read_block(x, where, x->mta, block, size); /* a region holds at most sizeof(block) */
    x->mta += size;
    resp[0] = PID_RES;
    resp[1] = CHECKSUM_XCP_CRC_32;
    resp[2] = 0u;
    resp[3] = 0u;
    fw_st_u32(&resp[4], fw_crc32(block, size, 0u));
    return 8u;
}

static uint8_t cmd_download(fw_xcp_t *x, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    uint8_t n;
    int where;
    if ((x->protection & RESOURCE_CALPAG) != 0u) {
        return err(resp, ERR_ACCESS_LOCKED);
    }
    if (len < 2u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    n = cto[1];
    if (n < 1u || n > FW_XCP_MAX_DOWNLOAD) {
        return err(resp, ERR_OUT_OF_RANGE); /* no master block mode */
    }
    if ((uint32_t)len < 2u + n) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    where = region(x->mta, n);
    if (where == REGION_NONE) {
        return err(resp, ERR_ACCESS_DENIED);
    }
    if (where != REGION_CAL || x->xcp_page != FW_PAGE_WORKING) {
        return err(resp, ERR_WRITE_PROTECTED);
    }
    if (fw_params_touches_padding(x->mta - FW_CAL_BASE_ADDR, n)) {
        return err(resp, ERR_ACCESS_DENIED); /* no parameter there: nothing is written */
    }
    (void)fw_cal_write_working(x->cal, x->mta - FW_CAL_BASE_ADDR, &cto[2], n);
    x->mta += n;
    return ok(resp);
}

static uint8_t cmd_set_cal_page(fw_xcp_t *x, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    uint8_t mode;
    uint8_t page;
    if (len < 4u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    if ((x->protection & RESOURCE_CALPAG) != 0u) {
        return err(resp, ERR_ACCESS_LOCKED);
    }
    mode = cto[1];
    page = cto[3];
    if ((mode & SET_CAL_PAGE_ALL) == 0u && cto[2] != SEGMENT) {
        return err(resp, ERR_SEGMENT_NOT_VALID);
    }
    if (page != FW_PAGE_ACTIVE && page != FW_PAGE_WORKING) {
        return err(resp, ERR_PAGE_NOT_VALID);
    }
    if ((mode & (SET_CAL_PAGE_ECU | SET_CAL_PAGE_XCP)) == 0u || (mode & ~0x83u) != 0u) {
        return err(resp, ERR_MODE_NOT_VALID);
    }
    if ((mode & SET_CAL_PAGE_ECU) != 0u && page != FW_PAGE_ACTIVE) {
        return err(resp, ERR_MODE_NOT_VALID); /* the controller only runs on the active page */
    }
    if ((mode & SET_CAL_PAGE_XCP) != 0u) {
        x->xcp_page = page;
    }
    return ok(resp);
}

static uint8_t cmd_get_cal_page(fw_xcp_t *x, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    uint8_t page;
    if (len < 3u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    if (cto[2] != SEGMENT) {
        return err(resp, ERR_SEGMENT_NOT_VALID);
    }
    if (cto[1] == SET_CAL_PAGE_ECU) {
        page = FW_PAGE_ACTIVE;
    } else if (cto[1] == SET_CAL_PAGE_XCP) {
        page = x->xcp_page;
    } else {
        return err(resp, ERR_MODE_NOT_VALID);
    }
    resp[0] = PID_RES;
    resp[1] = 0u;
    resp[2] = 0u;
    resp[3] = page;
    return 4u;
}

static uint8_t cmd_copy_cal_page(fw_xcp_t *x, const uint8_t *cto, uint8_t len, uint8_t *resp)
{
    fw_rejection_t bad;
    if (len < 5u) {
        return err(resp, ERR_CMD_SYNTAX);
    }
    if ((x->protection & RESOURCE_CALPAG) != 0u) {
        return err(resp, ERR_ACCESS_LOCKED);
    }
    if (cto[1] != SEGMENT || cto[3] != SEGMENT) {
        return err(resp, ERR_SEGMENT_NOT_VALID);
    }
    if (cto[2] == FW_PAGE_ACTIVE && cto[4] == FW_PAGE_WORKING) {
        fw_cal_reset_working(x->cal);
        return ok(resp);
    }
    if (cto[2] != FW_PAGE_WORKING || cto[4] != FW_PAGE_ACTIVE) {
        return err(resp, ERR_PAGE_NOT_VALID);
    }
    bad = fw_cal_request_commit(x->cal);
    if (bad.rule != (uint8_t)FW_RULE_NONE) {
        resp[0] = PID_ERR;
        resp[1] = ERR_OUT_OF_RANGE;
        resp[2] = bad.rule;
        resp[3] = bad.param;
        return 4u;
    }
    return ok(resp);
}

/**
 * One master at a time: a CONNECT while a session is live is answered only as the same
 * master's retry (no command since the last CONNECT) or after the session went idle.
 * Scaling and overflow: the idle time is the signed 64-bit difference of two uint32 tick
 * counts, so a tick counter restarted from 0 is never taken for an idle session.
 */
static bool session_admits(fw_xcp_t *x, uint8_t code)
{
    const uint32_t now = (x->ticks != NULL) ? *x->ticks : 0u;
    if (code == CMD_CONNECT && x->connected) {
        const bool idle = x->ticks != NULL &&
                          (int64_t)now - (int64_t)x->last_tick >= FW_XCP_SESSION_IDLE_TICKS;
        if (x->since_connect != 0u && !idle) {
            x->connects_refused++;
            return false;
        }
    }
    x->last_tick = now;
    if (code == CMD_CONNECT) {
        x->since_connect = 0u;
    } else if (x->since_connect < UINT32_MAX) {
        x->since_connect++;
    }
    return true;
}

uint8_t fw_xcp_handle(fw_xcp_t *x, const uint8_t *cto, uint8_t len, uint8_t resp[FW_XCP_MAX_CTO])
{
    if (len == 0u) {
        return 0u;
    }
    if (!x->connected && cto[0] != CMD_CONNECT) {
        return 0u;
    }
    if (!session_admits(x, cto[0])) {
        return 0u; /* another master: the one in session keeps its answers */
    }
    if (x->daq_on && fw_daq_is_command(cto[0])) {
        const uint32_t clock = (x->ticks != NULL) ? *x->ticks : 0u;
        return fw_daq_handle(&x->daq, cto, len, resp, clock);
    }
    switch (cto[0]) {
    case CMD_CONNECT:
        return cmd_connect(x, cto, len, resp);
    case CMD_DISCONNECT:
        x->connected = false;
        x->has_seed = false;
        end_daq(x);
        return ok(resp);
    case CMD_GET_STATUS:
        return cmd_get_status(x, resp);
    case CMD_SYNCH:
        return err(resp, ERR_CMD_SYNCH);
    case CMD_GET_COMM_MODE_INFO:
        memset(resp, 0, FW_XCP_MAX_CTO);
        resp[0] = PID_RES;
        resp[7] = DRIVER_VERSION;
        return 8u;
    case CMD_SET_REQUEST:
        return cmd_set_request(x, cto, len, resp);
    case CMD_GET_SEED:
        return cmd_get_seed(x, cto, len, resp);
    case CMD_UNLOCK:
        return cmd_unlock(x, cto, len, resp);
    case CMD_SET_MTA:
        return cmd_set_mta(x, cto, len, resp);
    case CMD_UPLOAD:
        return cmd_upload(x, cto, len, resp);
    case CMD_SHORT_UPLOAD:
        return cmd_short_upload(x, cto, len, resp);
    case CMD_BUILD_CHECKSUM:
        return cmd_build_checksum(x, cto, len, resp);
    case CMD_DOWNLOAD:
        return cmd_download(x, cto, len, resp);
    case CMD_SET_CAL_PAGE:
        return cmd_set_cal_page(x, cto, len, resp);
    case CMD_GET_CAL_PAGE:
        return cmd_get_cal_page(x, cto, len, resp);
    case CMD_GET_PAG_PROCESSOR_INFO:
        resp[0] = PID_RES;
        resp[1] = 1u; /* one segment */
        resp[2] = 0u; /* no freeze mode */
        return 3u;
    case CMD_COPY_CAL_PAGE:
        return cmd_copy_cal_page(x, cto, len, resp);
    default:
        return err(resp, ERR_CMD_UNKNOWN);
    }
}

bool fw_xcp_daq_active(const fw_xcp_t *x, uint16_t event)
{
    return x->daq_on && x->connected && fw_daq_active(&x->daq, event);
}

bool fw_xcp_daq_due(const fw_xcp_t *x, uint16_t event)
{
    return x->daq_on && x->connected && fw_daq_due(&x->daq, event);
}

uint8_t fw_xcp_daq_event(fw_xcp_t *x, uint16_t event, const uint8_t *meas, uint16_t timestamp,
                         fw_daq_dto_t out[FW_DAQ_EVENT_DTO_LIMIT])
{
    uint8_t status[FW_CAL_STATUS_SIZE];
    if (!x->daq_on || !x->connected || !fw_daq_active(&x->daq, event)) {
        return 0u;
    }
    if (meas == NULL) {
        return fw_daq_event(&x->daq, event, NULL, NULL, timestamp, out); /* prescalers count */
    }
    fw_cal_status_image(x->cal, status);
    return fw_daq_event(&x->daq, event, meas, status, timestamp, out);
}
