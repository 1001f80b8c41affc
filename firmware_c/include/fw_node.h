/**
 * @file fw_node.h
 * @brief The firmware's main loop body: one fw_node_tick per 100 Hz period
 * (firmware_model/node.py in C).
 *
 * Per tick: take a committed calibration; drain the CAN driver and validate the
 * period's frames (length, CRC and alive counter by each message's E2E receiver, then
 * range and rate); the state machine; the active
 * law's step in RUN plus a fresh identification excitation, 0 V otherwise; transmit
 * VALVE_COMMAND then CONTROLLER_STATUS (and CONTROLLER_TIMING once a second with
 * task timing on); then the learning ILC's trial-end update, once the command is out.
 * The model's module docstring gives the state machine and the frame rules.
 */
#ifndef FW_NODE_H
#define FW_NODE_H

#include <stdbool.h>
#include <stdint.h>

#include "fw_calibration.h"
#include "fw_controllers.h"
#include "fw_e2e.h"
#include "fw_hal.h"
#include "fw_params.h"
#include "fw_timing.h"

/* NodeState values of the DBC */
#define FW_STATE_INIT (0u)
#define FW_STATE_READY (1u)
#define FW_STATE_RUN (2u)
#define FW_STATE_SAFE (3u)
#define FW_STATE_FAULT (4u)

/* rejection reasons, the index into rejections[] (the E2E receiver's codes first) */
#define FW_REJ_LENGTH FW_E2E_REJ_LENGTH
#define FW_REJ_CRC FW_E2E_REJ_CRC
#define FW_REJ_COUNTER FW_E2E_REJ_COUNTER
#define FW_REJ_RANGE (3u)
#define FW_REJ_RATE (4u)
#define FW_REJ_COUNT (5u)

/* CONTROLLER_STATUS.FaultFlags bits (the DBC's BitNames) */
#define FW_FAULT_FB_TIMEOUT (1u << 0)
#define FW_FAULT_SP_TIMEOUT (1u << 1)
#define FW_FAULT_NVM_DEFAULTS (1u << 2)
#define FW_FAULT_CAL_REJECTED (1u << 3)
#define FW_FAULT_OVERRUN (1u << 4)
#define FW_FAULT_LEARNING_FROZEN (1u << 5)
#define FW_FAULT_PARAMS_INVALID (1u << 6)

#define FW_AGE_MAX (255u)
#define FW_REJECTED_FRAMES_MAX (255u)
#define FW_TIMEOUT_COUNT_MAX (63u)
#define FW_OVERRUN_COUNT_MAX (63u)
#define FW_VALID_RUN_MAX (255u)

/* the integer views of the DBC's raw values (firmware_model/codec.py) */
#define FW_POSITION_OFFSET_UM (1000)
#define FW_ROD_POSITION_RAW_MAX (202000u)
#define FW_PRESSURE_RAW_MAX (16000u)
#define FW_CONTROLLER_SELECT_RAW_MAX (4u)
#define FW_TIMING_P99_RAW_MAX (1023)
#define FW_TIMING_MAX_RAW_MAX (4095)

typedef struct {
    const fw_can_driver_t *driver;
    fw_cal_t *calibration; /**< NULL: no calibration side */
    fw_params_t params;    /**< the active set */
    fw_ilc58_t ilc;
    fw_pid_t pid;
    fw_lilc_t lilc;
    fw_it2_t it2;
    fw_tso_t tso;
    bool timing_on;
    uint8_t trigger_frame;
    fw_timing_t timing;

    uint8_t state;
    uint8_t active_controller;
    uint32_t rejections[FW_REJ_COUNT];
    uint8_t rejected_total;
    uint8_t timeout_count;
    uint8_t overrun_count;
    uint32_t ignored_frames;
    uint32_t tx_failures;
    uint32_t ticks;
    uint8_t fault_flags;
    bool overrun_pending;
    fw_e2e_rx_t rx_fb; /**< the E2E receivers, once per period */
    fw_e2e_rx_t rx_sp;
    fw_e2e_rx_t rx_exc;
    uint8_t tx_counter_vc;
    uint8_t tx_counter_st;
    uint8_t tx_counter_tm;
    uint32_t timing_reports; /**< CONTROLLER_TIMING frames sent (the DAQ's timing event) */
    uint8_t fb_age; /**< periods since the last valid feedback, saturating */
    uint8_t sp_age;
    int32_t pos_um; /**< newest valid rod position */
    bool has_pos_ref;
    int32_t pos_ref_um; /**< reference of the rate check */
    int8_t rx_fb_last;  /**< counter of the last accepted feedback (the rate check's step), -1 */
    int32_t sp_um;
    uint8_t enable;
    uint8_t trial_start;
    uint8_t select;
    uint32_t valid_run; /**< consecutive periods with valid feedback, none refused; saturating */
    bool enable_seen_low;
    int16_t u_mv;
    int32_t u_uv;
    int32_t e_um;
    uint8_t valve_timeout;
    uint16_t pressure_a;
    uint16_t pressure_b;
    bool exc_fresh;
    uint8_t exc_age;
    int32_t exc_uv;
    uint8_t exc_applied;
} fw_node_t;

/**
 * Set the node up on a driver, an optional calibration and its initial set (the
 * table's defaults if NULL): power-on state. Returns the first row outside its
 * limits (the node is then unusable), or -1.
 */
int fw_node_init(fw_node_t *n, const fw_can_driver_t *driver, fw_cal_t *calibration,
                 const fw_params_t *params);
/** Power-on state: INIT, counters zero, laws reset, the stored trial cleared. */
void fw_node_reset(fw_node_t *n);
/** One 100 Hz period. */
void fw_node_tick(fw_node_t *n);
/**
 * A second tick in the period that had one (the frame trigger: a position frame that came
 * after the watchdog's tick): the same step, but the E2E receivers do not count a period and
 * nothing is sent (the period's VALVE_COMMAND and CONTROLLER_STATUS went out with its first
 * tick; a second pair, two counts ahead, would be refused as ahead of time).
 */
void fw_node_tick_same_period(fw_node_t *n);
/** Run on a timer of its own: keep task timing and send CONTROLLER_TIMING each second. */
void fw_node_enable_timing(fw_node_t *n, bool trigger_frame);
/** The timer's figures for the coming tick: its lateness and the last reply latency (us). */
void fw_node_note_timing(fw_node_t *n, int32_t period_err_us, int32_t reply_us);
/** The tick started late (counted, reported in the next status frame). */
void fw_node_note_overrun(fw_node_t *n);
/** Make `params` the active set (laws re-derive, keep state); outside the limits: FAULT. */
void fw_node_apply_params(fw_node_t *n, const fw_params_t *params);

#endif /* FW_NODE_H */
