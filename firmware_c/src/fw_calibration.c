/**
 * @file fw_calibration.c
 * @brief Active and working pages, the validated commit, the NVM store handshake.
 */
#include "fw_calibration.h"

#include <string.h>

#include "fw_fixedpoint.h"
#include "fw_hal.h"

/* ---------------------------------------------------------------- 128-bit helpers */
typedef struct {
    uint64_t hi;
    uint64_t lo;
} u128_t;

/** a * b, exact, from four 32x32 -> 64-bit products (no compiler 128-bit type needed). */
static u128_t mul_u64(uint64_t a, uint64_t b)
{
    const uint64_t a0 = a & 0xFFFFFFFFu;
    const uint64_t a1 = a >> 32;
    const uint64_t b0 = b & 0xFFFFFFFFu;
    const uint64_t b1 = b >> 32;
    const uint64_t p00 = a0 * b0;
    const uint64_t p01 = a0 * b1;
    const uint64_t p10 = a1 * b0;
    const uint64_t p11 = a1 * b1;
    const uint64_t mid = (p00 >> 32) + (p01 & 0xFFFFFFFFu) + (p10 & 0xFFFFFFFFu);
    u128_t r;
    r.lo = (mid << 32) | (p00 & 0xFFFFFFFFu);
    r.hi = p11 + (p01 >> 32) + (p10 >> 32) + (mid >> 32);
    return r;
}

static u128_t add_u128(u128_t a, u128_t b)
{
    u128_t r;
    r.lo = a.lo + b.lo;
    r.hi = a.hi + b.hi + ((r.lo < a.lo) ? 1u : 0u);
    return r;
}

static bool lt_u128(u128_t a, u128_t b)
{
    return (a.hi < b.hi) || (a.hi == b.hi && a.lo < b.lo);
}

static uint64_t mag(int64_t x)
{
    return (x < 0) ? (uint64_t)0 - (uint64_t)x : (uint64_t)x;
}

/* ---------------------------------------------------------------- the rules */
/**
 * 0 < m0 P1 <= 1, i.e. the eigenvalue 1 - m0 P1 in [0, 1) (eq. 57; m0 = m0_raw / 2^16).
 * Scaling and overflow: m0_raw < 2^31 times P1_NUM (< 2^17) < 2^48 in an int64.
 */
static bool rho_ok(int32_t m0_raw)
{
    return m0_raw > 0 && (int64_t)m0_raw * FW_P1_NUM <= (int64_t)FW_Q16_ONE * FW_P_DEN;
}

/** a^2 < 4 - 2|b| scaled by D = 2^16 * 1e9: a_n^2 + 2 |b_n| D < 4 D^2 (up to 2^95). */
static bool sigma_ok(int32_t m0_raw, int32_t m1_raw)
{
    const int64_t d = (int64_t)FW_Q16_ONE * FW_P_DEN;
    const int64_t a_n = d - (int64_t)m0_raw * FW_P1_NUM;
    const int64_t b_n = (int64_t)m0_raw * FW_P2_NUM + (int64_t)m1_raw * FW_P1_NUM;
    const u128_t lhs = add_u128(mul_u64(mag(a_n), mag(a_n)), mul_u64(2u * mag(b_n), (uint64_t)d));
    return lt_u128(lhs, mul_u64(2u * (uint64_t)d, 2u * (uint64_t)d));
}

/** |gain| [V/m] * STROKE [m] <= u_max [V]: |g| * STROKE_UM <= u_max_mv * 2^16 * 1000. */
static bool saturation_ok(int32_t gain_raw, int32_t u_max_mv)
{
    return (int64_t)mag(gain_raw) * FW_STROKE_UM <= (int64_t)u_max_mv * FW_Q16_ONE * 1000;
}

static fw_rejection_t rejection(fw_rule_t rule, int param)
{
    fw_rejection_t r;
    r.rule = (uint8_t)rule;
    r.param = (uint8_t)param;
    return r;
}

fw_rejection_t fw_cal_validate(const fw_params_t *values)
{
    const int bad = fw_params_range_error(values);
    if (bad >= 0) {
        return rejection(FW_RULE_RANGE, bad);
    }
    if (!rho_ok(values->ilc_m0_q16)) {
        return rejection(FW_RULE_RHO, FW_P_ILC_M0_Q16);
    }
    if (!sigma_ok(values->ilc_m0_q16, values->ilc_m1_q16)) {
        return rejection(FW_RULE_SIGMA, FW_P_ILC_M1_Q16);
    }
    if (!saturation_ok(values->ilc_m0_q16, values->u_max_mv)) {
        return rejection(FW_RULE_SATURATION, FW_P_ILC_M0_Q16);
    }
    if (!saturation_ok(values->ilc_m1_q16, values->u_max_mv)) {
        return rejection(FW_RULE_SATURATION, FW_P_ILC_M1_Q16);
    }
    return rejection(FW_RULE_NONE, FW_NO_PARAM);
}

/* ---------------------------------------------------------------- the pages */
fw_rejection_t fw_cal_init(fw_cal_t *cal, const fw_params_t *active, uint8_t fault_flags)
{
    const fw_params_t *values = (active != NULL) ? active : &fw_params_defaults;
    const fw_rejection_t bad = fw_cal_validate(values);
    memset(cal, 0, sizeof(*cal));
    if (bad.rule != (uint8_t)FW_RULE_NONE) {
        return bad;
    }
    fw_params_pack(cal->active, values);
    memcpy(cal->working, cal->active, FW_CAL_SIZE);
    cal->faults = fault_flags;
    cal->state = (uint8_t)FW_COMMIT_IDLE;
    cal->last = rejection(FW_RULE_NONE, FW_NO_PARAM);
    cal->store_state = (uint8_t)FW_STORE_NONE;
    return bad;
}

bool fw_cal_take_commit(fw_cal_t *cal, fw_params_t *out)
{
    bool taken = false;
    FW_CRITICAL_ENTER();
    if (cal->has_pending) {
        memcpy(cal->active, cal->pending, FW_CAL_SIZE);
        cal->has_pending = false;
        cal->state = (uint8_t)FW_COMMIT_APPLIED;
        cal->applied = (uint16_t)(cal->applied + 1u);
        fw_params_unpack(out, cal->active);
        taken = true;
    }
    FW_CRITICAL_EXIT();
    return taken;
}

uint8_t fw_cal_fault_flags(fw_cal_t *cal)
{
    uint8_t faults;
    FW_CRITICAL_ENTER();
    faults = cal->faults;
    FW_CRITICAL_EXIT();
    return faults;
}

void fw_cal_active(fw_cal_t *cal, fw_params_t *out)
{
    FW_CRITICAL_ENTER();
    fw_params_unpack(out, cal->active);
    FW_CRITICAL_EXIT();
}

void fw_cal_read(fw_cal_t *cal, uint8_t page, uint32_t offset, uint8_t *dst, uint32_t length)
{
    FW_CRITICAL_ENTER();
    memcpy(dst, ((page == FW_PAGE_ACTIVE) ? cal->active : cal->working) + offset, length);
    FW_CRITICAL_EXIT();
}

bool fw_cal_write_working(fw_cal_t *cal, uint32_t offset, const uint8_t *src, uint32_t length)
{
    if (offset > FW_CAL_SIZE || length > FW_CAL_SIZE - offset) {
        return false;
    }
    if (fw_params_touches_padding(offset, length)) {
        return false; /* the struct's padding stays zero: no parameter lives there */
    }
    FW_CRITICAL_ENTER();
    memcpy(&cal->working[offset], src, length);
    FW_CRITICAL_EXIT();
    return true;
}

void fw_cal_reset_working(fw_cal_t *cal)
{
    FW_CRITICAL_ENTER();
    memcpy(cal->working, cal->active, FW_CAL_SIZE);
    FW_CRITICAL_EXIT();
}

fw_rejection_t fw_cal_request_commit(fw_cal_t *cal)
{
    fw_params_t values;
    fw_rejection_t bad;
    FW_CRITICAL_ENTER();
    cal->requests = (uint16_t)(cal->requests + 1u);
    fw_params_unpack(&values, cal->working);
    bad = fw_cal_validate(&values);
    if (bad.rule != (uint8_t)FW_RULE_NONE) {
        cal->state = (uint8_t)FW_COMMIT_REJECTED;
        cal->last = bad;
        cal->faults = (uint8_t)(cal->faults | FW_FAULT_COMMIT_REJECTED);
    } else {
        memcpy(cal->pending, cal->working, FW_CAL_SIZE);
        cal->has_pending = true;
        cal->state = (uint8_t)FW_COMMIT_PENDING;
        cal->last = bad;
        cal->faults = (uint8_t)(cal->faults & ~FW_FAULT_COMMIT_REJECTED);
    }
    FW_CRITICAL_EXIT();
    return bad;
}

void fw_cal_request_store(fw_cal_t *cal)
{
    FW_CRITICAL_ENTER();
    cal->store_requested = true;
    cal->store_state = (uint8_t)FW_STORE_STORING;
    FW_CRITICAL_EXIT();
}

bool fw_cal_store_requested(fw_cal_t *cal)
{
    bool requested;
    FW_CRITICAL_ENTER();
    requested = cal->store_requested;
    FW_CRITICAL_EXIT();
    return requested;
}

bool fw_cal_take_store(fw_cal_t *cal, fw_params_t *out)
{
    bool requested;
    FW_CRITICAL_ENTER();
    requested = cal->store_requested;
    if (requested) {
        fw_params_unpack(out, cal->active);
    }
    FW_CRITICAL_EXIT();
    return requested;
}

void fw_cal_store_done(fw_cal_t *cal)
{
    FW_CRITICAL_ENTER();
    cal->faults = (uint8_t)(cal->faults & ~FW_FAULT_NVM);
    cal->store_requested = false;
    cal->store_state = (uint8_t)FW_STORE_STORED;
    cal->stores = (uint8_t)(cal->stores + 1u);
    FW_CRITICAL_EXIT();
}

void fw_cal_store_failed(fw_cal_t *cal, uint8_t store_state)
{
    FW_CRITICAL_ENTER();
    cal->store_requested = false;
    cal->store_state = store_state;
    FW_CRITICAL_EXIT();
}

void fw_cal_status_image(fw_cal_t *cal, uint8_t out[FW_CAL_STATUS_SIZE])
{
    FW_CRITICAL_ENTER();
    out[0] = cal->state;
    out[1] = cal->last.rule;
    out[2] = cal->last.param;
    out[3] = cal->faults;
    out[4] = (uint8_t)(cal->applied & 0xFFu);
    out[5] = (uint8_t)(cal->applied >> 8);
    out[6] = (uint8_t)(cal->requests & 0xFFu);
    out[7] = (uint8_t)(cal->requests >> 8);
    out[8] = cal->store_state;
    out[9] = cal->stores;
    FW_CRITICAL_EXIT();
}
