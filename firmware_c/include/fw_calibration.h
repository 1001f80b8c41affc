/**
 * @file fw_calibration.h
 * @brief Calibration pages: the active set the controller runs on, the working page XCP
 * writes, and the validated all-or-nothing commit (firmware_model/calibration.py).
 *
 * A commit (XCP COPY_CAL_PAGE 1 -> 0) validates the whole working page; a valid set is
 * pending until the node takes it at the start of its next tick (fw_cal_take_commit),
 * so no control step runs on a mixed set. Validation, first failure reported: each
 * row's [min, max]; eqs. 52/57 rho(I - MP) = 1 - m0 P1 in [0, 1), i.e. 0 < m0 <= 1/P1;
 * eq. 52 sigma((I - MP)/2) < 1 (largest
 * singular value, exactly a^2 < 4 - 2|b|); the saturation bound |m0|, |m1| <= u_max /
 * 0.2 m. Every test is exact integer arithmetic on the raw values (the sigma test in
 * 96-bit, with a portable 64x64 -> 128-bit multiply).
 *
 * The XCP handler (CAN receive interrupt) and the tick share this state: every entry
 * point runs inside FW_CRITICAL_ENTER / FW_CRITICAL_EXIT.
 */
#ifndef FW_CALIBRATION_H
#define FW_CALIBRATION_H

#include <stdbool.h>
#include <stdint.h>

#include "fw_params.h"

#define FW_PAGE_ACTIVE (0u)
#define FW_PAGE_WORKING (1u)
#define FW_NO_PARAM (0xFFu)
#define FW_CAL_STATUS_SIZE (10u)

/* Eq. 55's nominal plant, 1e-9 m/V resolution; the saturation bound's stroke */
#define FW_P_DEN (1000000000)
#define FW_P1_NUM (99500)
#define FW_P2_NUM (98505)
#define FW_STROKE_UM (200000)

/* FaultFlags bits this module owns */
#define FW_FAULT_NVM (1u << 2)
#define FW_FAULT_COMMIT_REJECTED (1u << 3)

/** Which validation rule a rejected set broke (calibration.Rule). */
typedef enum {
    FW_RULE_NONE = 0,
    FW_RULE_RANGE = 1,
    FW_RULE_RHO = 2,
    FW_RULE_SIGMA = 3,
    FW_RULE_SATURATION = 4
} fw_rule_t;

/** State of the last commit request (calibration.CommitState). */
typedef enum {
    FW_COMMIT_IDLE = 0,
    FW_COMMIT_PENDING = 1,
    FW_COMMIT_APPLIED = 2,
    FW_COMMIT_REJECTED = 3
} fw_commit_state_t;

/** What became of the last NVM store request (calibration.StoreState). */
typedef enum {
    FW_STORE_NONE = 0,
    FW_STORE_STORING = 1,
    FW_STORE_STORED = 2,
    FW_STORE_NO_NVM = 3,
    FW_STORE_FAILED = 4
} fw_store_state_t;

/** A refused set: the rule and the parameter's row (FW_NO_PARAM with FW_RULE_NONE). */
typedef struct {
    uint8_t rule;
    uint8_t param;
} fw_rejection_t;

typedef struct {
    uint8_t active[FW_CAL_SIZE];  /**< page 0: what the controller runs on */
    uint8_t working[FW_CAL_SIZE]; /**< page 1: what XCP writes */
    uint8_t pending[FW_CAL_SIZE]; /**< a validated set the next tick takes */
    bool has_pending;
    uint8_t faults;
    uint8_t state; /**< fw_commit_state_t */
    fw_rejection_t last;
    uint16_t applied;
    uint16_t requests;
    bool store_requested;
    uint8_t store_state; /**< fw_store_state_t */
    uint8_t stores;
} fw_cal_t;

/** The first broken rule of a set, or {FW_RULE_NONE, FW_NO_PARAM}. */
fw_rejection_t fw_cal_validate(const fw_params_t *values);

/**
 * Pages start on `active` (the table's defaults if NULL) with the given fault bits.
 * Returns the set's rejection; a set that fails validation leaves `cal` unusable.
 */
fw_rejection_t fw_cal_init(fw_cal_t *cal, const fw_params_t *active, uint8_t fault_flags);

/* ---- the node's side */
/** Swap a pending set in (start of a control tick); true and the new set in `out`. */
bool fw_cal_take_commit(fw_cal_t *cal, fw_params_t *out);
uint8_t fw_cal_fault_flags(fw_cal_t *cal);
void fw_cal_active(fw_cal_t *cal, fw_params_t *out);

/* ---- the XCP side (bounds checked by the caller) */
void fw_cal_read(fw_cal_t *cal, uint8_t page, uint32_t offset, uint8_t *dst, uint32_t length);
/** Absolute write into the working page; false (nothing written) outside it or on padding. */
bool fw_cal_write_working(fw_cal_t *cal, uint32_t offset, const uint8_t *src, uint32_t length);
void fw_cal_reset_working(fw_cal_t *cal);
fw_rejection_t fw_cal_request_commit(fw_cal_t *cal);
void fw_cal_request_store(fw_cal_t *cal);
bool fw_cal_store_requested(fw_cal_t *cal);
/** The active set to store, if a store was requested (it stays pending until done/failed). */
bool fw_cal_take_store(fw_cal_t *cal, fw_params_t *out);
void fw_cal_store_done(fw_cal_t *cal);
void fw_cal_store_failed(fw_cal_t *cal, uint8_t store_state);
/** The read-only status block: state, rule, parameter, faults u8; applied, requests u16 LE;
 * store state, stores u8. */
void fw_cal_status_image(fw_cal_t *cal, uint8_t out[FW_CAL_STATUS_SIZE]);

#endif /* FW_CALIBRATION_H */
