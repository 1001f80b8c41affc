/**
 * @file fw_controllers.h
 * @brief The position control laws in fixed point (firmware_model/controllers.py in C).
 *
 * CMSIS-DSP shape: one instance type per law; *_init derives the runtime coefficients
 * from the parameter struct (again on every accepted commit; state is kept), *_reset
 * clears state only, *_step is the one hot path, once per 100 Hz period, *_track takes
 * over bumplessly from the output applied before. Every step's "Scaling and overflow"
 * note is the model's, carried over; the model's docstrings give the derivations.
 *
 * Units: *_um micrometres (int32), *_uv microvolts (int32), *_mv millivolts, *_q16
 * Q16.16 (gains in V/m: gain * um = uV), *_q30 Q2.30, *_q32 Q32 (int64), *_q8 Q8 uV.
 * Inputs are bounded by the node's validation: |e_um| <= FW_E_ABS_MAX_UM.
 */
#ifndef FW_CONTROLLERS_H
#define FW_CONTROLLERS_H

#include <stdbool.h>
#include <stdint.h>

#include "fw_params.h"

#define FW_PERIOD_HZ (100)
#define FW_E_ABS_MAX_UM (202000)
#define FW_U_ABS_MAX_UV (12000000)
#define FW_D_ABS_MAX_UV (2 * FW_U_ABS_MAX_UV)
#define FW_LILC_N_MAX (1000)
#define FW_LILC_MID_SHIFT (9u)
#define FW_UM_PER_M (1000000)
#define FW_TRANSFER_KEEP_Q16 (57344)

/* ControllerSelect / ActiveController codes of the DBC */
#define FW_CTRL_ILC (0u)
#define FW_CTRL_PID (1u)
#define FW_CTRL_LEARNING_ILC (2u)
#define FW_CTRL_IT2_FUZZY (3u)
#define FW_CTRL_TS_OBSERVER (4u)

/** cos^2(x) in Q30 for an error x in metres given as Q16 micrometres (eq. 61's weight). */
int32_t fw_cos2_q30(int64_t x_q16);

/* ---------------------------------------------------------------- ILC of eq. 58 */
typedef struct {
    int32_t m0_q16;
    int32_t m1_q16;
    int32_t keep_q16;  /**< 1 - alpha */
    int32_t u_max_uv;
    int32_t u_uv;      /**< u[n-1], saturated */
    int32_t e_prev_um; /**< e[n-1] */
} fw_ilc58_t;

void fw_ilc58_init(fw_ilc58_t *s, const fw_params_t *p);
void fw_ilc58_reset(fw_ilc58_t *s);
void fw_ilc58_track(fw_ilc58_t *s, int32_t u_uv, int32_t e_prev_um);
int32_t fw_ilc58_step(fw_ilc58_t *s, int32_t e_um);

/* ---------------------------------------------------------------- PID of eq. 60 */
typedef struct {
    int32_t kp_q16;
    int64_t ki_t_q32; /**< Ki T, Q32 uV per um per sample */
    int64_t a_q30;    /**< Tf / (Tf + T) */
    int64_t b_q16;    /**< Kd / (Tf + T), Q16 V/m */
    int64_t i_max_q32;
    int32_t u_max_uv;
    int64_t i_q32;    /**< integrator, Q32 uV */
    int32_t d_uv;
    int32_t e_prev_um;
    bool primed;
    int32_t p_uv; /**< per-term outputs of the last step, for logging */
    int32_t i_uv;
} fw_pid_t;

void fw_pid_init(fw_pid_t *s, const fw_params_t *p);
void fw_pid_reset(fw_pid_t *s);
void fw_pid_track(fw_pid_t *s, int32_t u_uv, int32_t e_prev_um);
int32_t fw_pid_step(fw_pid_t *s, int32_t e_um);

/* ---------------------------------------------------------------- learning ILC */
/** The learning ILC's convergence condition at DC, exact on the raw values. */
bool fw_learning_dc_ok(const fw_params_t *p);

typedef struct {
    fw_ilc58_t fb_ilc; /**< stabilising feedback, lilc_fb_select = 0 */
    fw_pid_t fb_pid;   /**< lilc_fb_select = 1 */
    int16_t fb_select; /**< -1 before the first init */
    int32_t lp_q16;
    int32_t ld_q16;
    int32_t q_q16;
    int32_t keep_q16; /**< 1 - f */
    int32_t lead;
    int32_t n;       /**< trial length N, 0 before the first init */
    int32_t sat_max; /**< samples at the valve limit a valid trial may have */
    int32_t ff_max_uv;
    int32_t u_max_uv;
    int32_t uff[FW_LILC_N_MAX];  /**< stored feedforward, uV (Q7 uV between the passes) */
    int32_t ebuf[FW_LILC_N_MAX]; /**< recorded error, um */
    int32_t idx;                 /**< sample of the trial in progress, -1: none */
    bool cur_valid;
    int32_t sat_count;
    int32_t ff_uv;
    uint32_t trials;
    uint32_t updates;
    uint32_t frozen;
    bool update_due;
    bool dc_ok;
} fw_lilc_t;

/** First init (power-on): fb_select = -1, n = 0, then fw_lilc_init (which forgets). */
void fw_lilc_setup(fw_lilc_t *s, const fw_params_t *p);
void fw_lilc_init(fw_lilc_t *s, const fw_params_t *p);
void fw_lilc_forget(fw_lilc_t *s);
void fw_lilc_reset(fw_lilc_t *s);
void fw_lilc_track(fw_lilc_t *s, int32_t u_uv, int32_t e_prev_um);
bool fw_lilc_trial_frozen(const fw_lilc_t *s);
void fw_lilc_note_missing(fw_lilc_t *s);
void fw_lilc_invalidate_trial(fw_lilc_t *s);
void fw_lilc_run_due_update(fw_lilc_t *s);
int32_t fw_lilc_step(fw_lilc_t *s, int32_t e_um, bool trial_start);
void fw_lilc_learn(fw_lilc_t *s);

/* ---------------------------------------------------------------- the fuzzy laws */
typedef struct {
    int64_t bump_q8;
    int32_t pending_uv;
    bool armed;
} fw_transfer_t;

void fw_transfer_reset(fw_transfer_t *t);
void fw_transfer_arm(fw_transfer_t *t, int32_t u_uv);
int64_t fw_transfer_apply(fw_transfer_t *t, int64_t u_q8);

typedef struct {
    int32_t k1_q16;
    int32_t k2_q16;
    int32_t g1_q16;
    int32_t g2_q16;
    int32_t u_max_uv;
    int32_t e_prev_um;
    fw_transfer_t transfer;
} fw_it2_t;

void fw_it2_init(fw_it2_t *s, const fw_params_t *p);
void fw_it2_reset(fw_it2_t *s);
void fw_it2_track(fw_it2_t *s, int32_t u_uv, int32_t e_prev_um);
int32_t fw_it2_step(fw_it2_t *s, int32_t e_um);

typedef struct {
    int32_t k1_q16;
    int32_t k2_q16;
    int32_t a_q16;
    int32_t b_q16;
    int32_t l_q16;
    int32_t u_max_uv;
    int64_t ehat_q16;
    int32_t u_prev_uv;
    bool primed;
    fw_transfer_t transfer;
} fw_tso_t;

void fw_tso_init(fw_tso_t *s, const fw_params_t *p);
void fw_tso_reset(fw_tso_t *s);
void fw_tso_track(fw_tso_t *s, int32_t u_uv, int32_t e_prev_um);
int32_t fw_tso_step(fw_tso_t *s, int32_t e_um);

#endif /* FW_CONTROLLERS_H */
