/**
 * @file fw_controllers.c
 * @brief ILC eq. 58, PID eq. 60, learning ILC, IT2 T-S fuzzy eq. 61, T-S observer.
 *
 * Line for line the arithmetic of firmware_model/controllers.py; the model's
 * docstrings hold the derivations, the notes here the worst cases.
 */
#include "fw_controllers.h"

#include <string.h>

#include "fw_fixedpoint.h"

/* cos^2(x) = 1 - s (1 - s (1/3 - s (2/45 - s/315))), s = x^2: Taylor to x^8, Q30 */
#define FW_COS2_C3_Q30 (357913941) /* 1/3 */
#define FW_COS2_C4_Q30 (47721859)  /* 2/45 */
#define FW_COS2_C5_Q30 (3408704)   /* 1/315 */

static int32_t sat_uv(int64_t u, int32_t lim)
{
    return (int32_t)fw_clamp(u, -(int64_t)lim, (int64_t)lim);
}

/**
 * Scaling and overflow: x_q30 = |x_q16| * 2^14 / 10^6 <= 2.17e8 (the product
 * 1.32e10 * 2^14 < 2^48); s = x_q30^2 >> 30 <= 4.4e7 (product < 2^56); each Horner
 * product s * t <= 4.4e7 * 2^30 < 2^56. Within 2 LSB (1.9e-9) of cos^2(x).
 */
int32_t fw_cos2_q30(int64_t x_q16)
{
    const int64_t lim = (int64_t)FW_E_ABS_MAX_UM * FW_Q16_ONE;
    int64_t ax = (x_q16 >= 0) ? x_q16 : -x_q16;
    int64_t x_q30;
    int64_t s;
    int64_t t;
    if (ax > lim) {
        ax = lim;
    }
    x_q30 = fw_div_round(ax * ((int64_t)1 << 14), FW_UM_PER_M);
    s = fw_rshift_round(x_q30 * x_q30, 30u);
    t = FW_COS2_C4_Q30 - fw_rshift_round(s * FW_COS2_C5_Q30, 30u);
    t = FW_COS2_C3_Q30 - fw_rshift_round(s * t, 30u);
    t = FW_Q30_ONE - fw_rshift_round(s * t, 30u);
    return (int32_t)(FW_Q30_ONE - fw_rshift_round(s * t, 30u));
}

/* ------------------------------------------------------------------ ILC of eq. 58 */
void fw_ilc58_init(fw_ilc58_t *s, const fw_params_t *p)
{
    s->m0_q16 = p->ilc_m0_q16;
    s->m1_q16 = p->ilc_m1_q16;
    s->keep_q16 = FW_Q16_ONE - p->ilc_alpha_q16;
    s->u_max_uv = p->u_max_mv * 1000;
}

void fw_ilc58_reset(fw_ilc58_t *s)
{
    s->u_uv = 0;
    s->e_prev_um = 0;
}

void fw_ilc58_track(fw_ilc58_t *s, int32_t u_uv, int32_t e_prev_um)
{
    s->u_uv = sat_uv(u_uv, s->u_max_uv);
    s->e_prev_um = e_prev_um;
}

/**
 * Scaling and overflow: one int64 accumulator in Q16 uV, keep * u + m0 e + m1 e_prev;
 * worst case 2^16 * 1.2e7 + 2 * 1.31e9 * 2.02e5 < 2^49. One rounding (rshift_round
 * by 16, <= 0.5 uV), then saturation to +-u_max.
 */
int32_t fw_ilc58_step(fw_ilc58_t *s, int32_t e_um)
{
    const int64_t acc = (int64_t)s->keep_q16 * s->u_uv + (int64_t)s->m0_q16 * e_um +
                        (int64_t)s->m1_q16 * s->e_prev_um;
    const int32_t u = sat_uv(fw_rshift_round(acc, 16u), s->u_max_uv);
    s->u_uv = u;
    s->e_prev_um = e_um;
    return u;
}

/* ------------------------------------------------------------------ PID of eq. 60 */
void fw_pid_init(fw_pid_t *s, const fw_params_t *p)
{
    const int64_t tf_x100_q16 = (int64_t)FW_PERIOD_HZ * p->pid_tf_q16; /* 100 Tf, Q16 */
    const int64_t den_q16 = tf_x100_q16 + FW_Q16_ONE;                 /* (Tf + T) / T */
    s->kp_q16 = p->pid_kp_q16;
    s->ki_t_q32 = fw_div_round((int64_t)p->pid_ki_q16 * FW_Q16_ONE, FW_PERIOD_HZ);
    s->a_q30 = fw_div_round(tf_x100_q16 * FW_Q30_ONE, den_q16);
    s->b_q16 = fw_div_round((int64_t)FW_PERIOD_HZ * p->pid_kd_q16 * FW_Q16_ONE, den_q16);
    s->i_max_q32 = (int64_t)p->pid_i_limit_mv * 1000 * ((int64_t)1 << 32);
    s->u_max_uv = p->u_max_mv * 1000;
}

void fw_pid_reset(fw_pid_t *s)
{
    s->i_q32 = 0;
    s->d_uv = 0;
    s->e_prev_um = 0;
    s->primed = false;
    s->p_uv = 0;
    s->i_uv = 0;
}

/** I such that P(e_prev) + I = u (|I| < 2.1e9 uV; * 2^32 < 2^63), D = 0. */
void fw_pid_track(fw_pid_t *s, int32_t u_uv, int32_t e_prev_um)
{
    const int64_t i_uv = (int64_t)u_uv - fw_rshift_round((int64_t)s->kp_q16 * e_prev_um, 16u);
    s->i_q32 = fw_clamp(i_uv * ((int64_t)1 << 32), -s->i_max_q32, s->i_max_q32);
    s->d_uv = 0;
    s->e_prev_um = e_prev_um;
    s->primed = true;
}

/**
 * Scaling and overflow: P = kp * e <= 6.6e8 * 2.02e5 < 2^57, rounded by 16 -> uV;
 * I in Q32 uV, |I| <= 1.2e7 * 2^32 < 2^56 after the clamp, increment
 * <= 4.3e11 * 2.02e5 < 2^57; D: a * d <= 2^30 * 2.4e7 < 2^55 and b * de
 * <= 3.3e9 * 4.04e5 < 2^51, each rounded to uV, sum clamped to +-24 V.
 * Output clamped to +-u_max; conditional integration when it saturates.
 */
int32_t fw_pid_step(fw_pid_t *s, int32_t e_um)
{
    int64_t p_uv;
    int64_t d_uv;
    int64_t i_q32;
    int64_t i_uv;
    int64_t u;
    if (!s->primed) {
        s->e_prev_um = e_um;
        s->primed = true;
    }
    p_uv = fw_rshift_round((int64_t)s->kp_q16 * e_um, 16u);
    d_uv = fw_rshift_round(s->a_q30 * s->d_uv, 30u) +
           fw_rshift_round(s->b_q16 * ((int64_t)e_um - s->e_prev_um), 16u);
    d_uv = fw_clamp(d_uv, -(int64_t)FW_D_ABS_MAX_UV, (int64_t)FW_D_ABS_MAX_UV);
    i_q32 = fw_clamp(s->i_q32 + s->ki_t_q32 * e_um, -s->i_max_q32, s->i_max_q32);
    i_uv = fw_rshift_round(i_q32, 32u);
    u = p_uv + i_uv + d_uv;
    if (u > s->u_max_uv) {
        u = s->u_max_uv;
        if (e_um > 0) { /* pushing further up: freeze the integrator */
            i_q32 = s->i_q32;
        }
    } else if (u < -(int64_t)s->u_max_uv) {
        u = -(int64_t)s->u_max_uv;
        if (e_um < 0) {
            i_q32 = s->i_q32;
        }
    }
    s->i_q32 = i_q32;
    s->d_uv = (int32_t)d_uv;
    s->e_prev_um = e_um;
    s->p_uv = (int32_t)p_uv;
    s->i_uv = (int32_t)i_uv;
    return (int32_t)u;
}

/* ------------------------------------------------------------------ learning ILC */
/**
 * -f <= Lp / C(1) < 2 - f in integers (see the model's learning_dc_ok).
 * Scaling and overflow: |num| <= 1.32e8 * 2^16 < 2^43, |den| < 2^32, so
 * (2^17 - f) * den < 2^49: int64 throughout.
 */
bool fw_learning_dc_ok(const fw_params_t *p)
{
    const int64_t lp = p->lilc_lp_q16;
    const int64_t f = p->lilc_forget_q16;
    int64_t num;
    int64_t den;
    if (p->lilc_fb_select == 1u) {
        if (p->pid_ki_q16 > 0) {
            return true;
        }
        num = lp * FW_Q16_ONE;
        den = p->pid_kp_q16;
    } else {
        if (p->ilc_alpha_q16 == 0) {
            return true;
        }
        num = lp * p->ilc_alpha_q16;
        den = (int64_t)p->ilc_m0_q16 + p->ilc_m1_q16;
    }
    if (den == 0) {
        return lp == 0;
    }
    if (den < 0) {
        num = -num;
        den = -den;
    }
    return (-f * den <= num) && (num < (2 * (int64_t)FW_Q16_ONE - f) * den);
}

static void lilc_fb_reset(fw_lilc_t *s)
{
    if (s->fb_select == 1) {
        fw_pid_reset(&s->fb_pid);
    } else {
        fw_ilc58_reset(&s->fb_ilc);
    }
}

static int32_t lilc_fb_step(fw_lilc_t *s, int32_t e_um)
{
    return (s->fb_select == 1) ? fw_pid_step(&s->fb_pid, e_um) : fw_ilc58_step(&s->fb_ilc, e_um);
}

void fw_lilc_setup(fw_lilc_t *s, const fw_params_t *p)
{
    memset(s, 0, sizeof(*s));
    s->fb_select = -1;
    s->n = 0; /* no trial length yet: init() forgets, which sets up the state */
    s->idx = -1;
    fw_lilc_init(s, p);
}

void fw_lilc_init(fw_lilc_t *s, const fw_params_t *p)
{
    int32_t n;
    if ((int16_t)p->lilc_fb_select != s->fb_select) {
        /* a new feedback law: derived and reset, as the model builds a new instance */
        s->fb_select = (int16_t)p->lilc_fb_select;
        if (s->fb_select == 1) {
            fw_pid_init(&s->fb_pid, p);
            fw_pid_reset(&s->fb_pid);
        } else {
            fw_ilc58_init(&s->fb_ilc, p);
            fw_ilc58_reset(&s->fb_ilc);
        }
    } else if (s->fb_select == 1) {
        fw_pid_init(&s->fb_pid, p);
    } else {
        fw_ilc58_init(&s->fb_ilc, p);
    }
    s->lp_q16 = p->lilc_lp_q16;
    s->ld_q16 = p->lilc_ld_q16;
    s->q_q16 = p->lilc_q_q16;
    s->keep_q16 = FW_Q16_ONE - p->lilc_forget_q16;
    s->lead = p->lilc_lead;
    s->ff_max_uv = p->lilc_ff_limit_mv * 1000;
    s->u_max_uv = p->u_max_mv * 1000;
    s->dc_ok = fw_learning_dc_ok(p);
    if (!s->dc_ok) {
        s->cur_valid = false; /* the trial in progress is not learned from either */
    }
    n = (p->lilc_trial_len < FW_LILC_N_MAX) ? (int32_t)p->lilc_trial_len : FW_LILC_N_MAX;
    s->sat_max = (n * (int32_t)p->lilc_sat_pct) / 100;
    if (n != s->n) {
        s->n = n;
        fw_lilc_forget(s);
    }
}

void fw_lilc_forget(fw_lilc_t *s)
{
    s->idx = -1;
    s->update_due = false;
    fw_lilc_reset(s);
    memset(s->uff, 0, sizeof(s->uff));
    memset(s->ebuf, 0, sizeof(s->ebuf));
    s->trials = 0u;
    s->updates = 0u;
    s->frozen = 0u;
}

void fw_lilc_reset(fw_lilc_t *s)
{
    if (s->idx >= 0 && s->idx < s->n) {
        s->frozen++;
    }
    s->idx = -1; /* no trial in progress */
    s->cur_valid = false;
    s->sat_count = 0;
    s->ff_uv = 0;
    lilc_fb_reset(s);
}

void fw_lilc_track(fw_lilc_t *s, int32_t u_uv, int32_t e_prev_um)
{
    if (s->fb_select == 1) {
        fw_pid_track(&s->fb_pid, u_uv - s->ff_uv, e_prev_um);
    } else {
        fw_ilc58_track(&s->fb_ilc, u_uv - s->ff_uv, e_prev_um);
    }
}

bool fw_lilc_trial_frozen(const fw_lilc_t *s)
{
    return s->idx >= 0 && !s->cur_valid;
}

static void lilc_advance(fw_lilc_t *s)
{
    s->idx++;
    if (s->idx == s->n) {
        if (s->cur_valid) {
            s->update_due = true;
        } else {
            s->frozen++;
        }
    }
}

void fw_lilc_note_missing(fw_lilc_t *s)
{
    s->cur_valid = false;
    if (s->idx >= 0 && s->idx < s->n) {
        lilc_advance(s);
    }
}

void fw_lilc_invalidate_trial(fw_lilc_t *s)
{
    s->cur_valid = false;
}

void fw_lilc_run_due_update(fw_lilc_t *s)
{
    if (s->update_due) {
        s->update_due = false;
        fw_lilc_learn(s);
        s->updates++;
    }
}

static void lilc_start_trial(fw_lilc_t *s)
{
    if (s->idx >= 0 && s->idx < s->n) {
        s->frozen++; /* cut short by an early TrialStart: not learned from */
    }
    s->trials++;
    s->idx = 0;
    s->cur_valid = s->dc_ok; /* a set that diverges at DC never learns */
    s->sat_count = 0;
}

/**
 * Scaling and overflow: the feedforward (|uff| <= 12 V) plus the feedback output
 * (<= u_max) is < 2^25 uV; saturated to +-u_max. A sample at the limit counts
 * against lilc_sat_pct.
 */
int32_t fw_lilc_step(fw_lilc_t *s, int32_t e_um, bool trial_start)
{
    bool in_trial;
    int32_t u;
    fw_lilc_run_due_update(s);
    if (trial_start) {
        lilc_start_trial(s);
    }
    in_trial = s->idx >= 0 && s->idx < s->n;
    if (in_trial) {
        s->ff_uv = s->uff[s->idx];
        s->ebuf[s->idx] = e_um;
    }
    u = sat_uv((int64_t)s->ff_uv + lilc_fb_step(s, e_um), s->u_max_uv);
    if (in_trial) {
        if (u == s->u_max_uv || u == -s->u_max_uv) {
            s->sat_count++;
            if (s->sat_count > s->sat_max) {
                s->cur_valid = false;
            }
        }
        lilc_advance(s);
    }
    return u;
}

/**
 * Update the stored trial from the one just recorded, in place.
 *
 * Scaling and overflow: w in Q16 uV, int64: keep * uff <= 2^16 * 1.2e7 < 2^40,
 * Lp * e <= 1.32e8 * 2.02e5 < 2^45, Ld * de <= 1.32e8 * 4.04e5 < 2^46: the sum
 * < 2^47; clamped to +-ff_max * 2^16 < 2^40. The filter state s is Q16 uV, int64;
 * q * s + (1 - q) * w < 2^56, rounded by 16. Between the passes s is stored as Q7 uV
 * (rshift_round by 9): |s| <= 1.2e7 * 2^7 < 2^31 fits the int32 buffer.
 */
void fw_lilc_learn(fw_lilc_t *s)
{
    const int32_t n = s->n;
    const int32_t last = n - 1;
    const int64_t keep = s->keep_q16;
    const int64_t lp = s->lp_q16;
    const int64_t ld = s->ld_q16;
    const int64_t q = s->q_q16;
    const int64_t r = FW_Q16_ONE - q;
    const int64_t lim = (int64_t)s->ff_max_uv * FW_Q16_ONE;
    const int64_t mid = (int64_t)1 << FW_LILC_MID_SHIFT;
    int64_t acc = 0;
    int32_t i;
    for (i = 0; i < n; i++) {
        const int32_t j = i + s->lead;
        const int64_t e1 = (j < n) ? s->ebuf[j] : s->ebuf[last];
        const int64_t e0 = (j - 1 < n) ? s->ebuf[j - 1] : s->ebuf[last];
        int64_t w = keep * s->uff[i] + lp * e1 + ld * (e1 - e0);
        w = fw_clamp(w, -lim, lim);
        acc = (i == 0) ? w : fw_rshift_round(q * acc + r * w, 16u);
        s->uff[i] = (int32_t)fw_rshift_round(acc, FW_LILC_MID_SHIFT);
    }
    acc = (int64_t)s->uff[last] * mid;
    for (i = last; i >= 0; i--) {
        acc = fw_rshift_round(q * acc + r * ((int64_t)s->uff[i] * mid), 16u);
        s->uff[i] = (int32_t)fw_rshift_round(acc, 16u);
    }
}

/* ------------------------------------------------------------------ the fuzzy laws */
void fw_transfer_reset(fw_transfer_t *t)
{
    t->bump_q8 = 0;
    t->pending_uv = 0;
    t->armed = false;
}

void fw_transfer_arm(fw_transfer_t *t, int32_t u_uv)
{
    t->pending_uv = u_uv;
    t->armed = true;
}

/**
 * Scaling and overflow: the offset is Q8 uV, |bump| <= (1.2e7 + 4.9e7) * 2^8 < 2^34;
 * its decay product bump * 57344 < 2^50, rounded (<= 1/512 uV).
 */
int64_t fw_transfer_apply(fw_transfer_t *t, int64_t u_q8)
{
    if (t->armed) {
        t->bump_q8 = (int64_t)t->pending_uv * 256 - u_q8;
        t->armed = false;
    } else if (t->bump_q8 != 0) {
        t->bump_q8 = fw_rshift_round(t->bump_q8 * FW_TRANSFER_KEEP_Q16, 16u);
    }
    return u_q8 + t->bump_q8;
}

/** eta1 v1 + (1 - eta1) v2, Q8 uV: |sum| <= 2^30 * 6.2e9 < 2^63, one rounding by 30. */
static int64_t two_rules_q8(int64_t eta1_q30, int64_t v1_q8, int64_t v2_q8)
{
    return fw_rshift_round(eta1_q30 * v1_q8 + (FW_Q30_ONE - eta1_q30) * v2_q8, 30u);
}

void fw_it2_init(fw_it2_t *s, const fw_params_t *p)
{
    s->k1_q16 = p->it2_k1_q16;
    s->k2_q16 = p->it2_k2_q16;
    s->g1_q16 = p->it2_g1_q16;
    s->g2_q16 = p->it2_g2_q16;
    s->u_max_uv = p->u_max_mv * 1000;
}

void fw_it2_reset(fw_it2_t *s)
{
    s->e_prev_um = 0;
    fw_transfer_reset(&s->transfer);
}

void fw_it2_track(fw_it2_t *s, int32_t u_uv, int32_t e_prev_um)
{
    s->e_prev_um = e_prev_um;
    fw_transfer_arm(&s->transfer, u_uv);
}

/**
 * Scaling and overflow: each rule's K e + G e_prev is Q16 uV, <= 2 * 3.93e6 * 2.02e5
 * < 2^41 (|gains| <= 60 V/m), rounded by 8 to Q8 uV (<= 6.2e9); the weighted sum is
 * two_rules_q8. Output clamped to +-u_max.
 */
int32_t fw_it2_step(fw_it2_t *s, int32_t e_um)
{
    const int64_t e0 = e_um;
    const int64_t e1 = s->e_prev_um;
    const int64_t eta1 = fw_cos2_q30(e0 * FW_Q16_ONE);
    const int64_t v1 = fw_rshift_round(s->k1_q16 * e0 + s->g1_q16 * e1, 8u);
    const int64_t v2 = fw_rshift_round(s->k2_q16 * e0 + s->g2_q16 * e1, 8u);
    const int64_t u =
        fw_rshift_round(fw_transfer_apply(&s->transfer, two_rules_q8(eta1, v1, v2)), 8u);
    s->e_prev_um = e_um;
    return sat_uv(u, s->u_max_uv);
}

void fw_tso_init(fw_tso_t *s, const fw_params_t *p)
{
    s->k1_q16 = p->tso_k1_q16;
    s->k2_q16 = p->tso_k2_q16;
    s->a_q16 = p->tso_a_q16;
    s->b_q16 = p->tso_b_q16;
    s->l_q16 = p->tso_l_q16;
    s->u_max_uv = p->u_max_mv * 1000;
}

void fw_tso_reset(fw_tso_t *s)
{
    s->ehat_q16 = 0;
    s->u_prev_uv = 0;
    s->primed = false;
    fw_transfer_reset(&s->transfer);
}

void fw_tso_track(fw_tso_t *s, int32_t u_uv, int32_t e_prev_um)
{
    s->ehat_q16 = (int64_t)e_prev_um * FW_Q16_ONE;
    s->u_prev_uv = u_uv;
    s->primed = true;
    fw_transfer_arm(&s->transfer, u_uv);
}

/**
 * Scaling and overflow (|gains| <= 60 V/m, b <= 5000 um/V, a, l <= 1): the estimate is
 * Q16 um, clamped to +-E_ABS_MAX_UM (<= 1.32e10); a * e_hat <= 2^16 * 1.32e10 < 2^50
 * and b * u <= 3.3e8 * 1.2e7 < 2^52, each rounded once (the latter by 10^6 to Q16 um);
 * l (e - e_pred) <= 2^16 * 3.1e10 < 2^51; a rule's K e_hat is Q32 uV, <= 3.93e6 *
 * 1.32e10 < 2^56, rounded by 24 to Q8 uV. Output clamped to +-u_max.
 */
int32_t fw_tso_step(fw_tso_t *s, int32_t e_um)
{
    const int64_t e_q16 = (int64_t)e_um * FW_Q16_ONE;
    const int64_t lim_e = (int64_t)FW_E_ABS_MAX_UM * FW_Q16_ONE;
    int64_t pred;
    int64_t ehat;
    int64_t h1;
    int64_t v1;
    int64_t v2;
    int32_t u;
    if (s->primed) {
        pred = fw_rshift_round(s->a_q16 * s->ehat_q16, 16u) -
               fw_div_round((int64_t)s->b_q16 * s->u_prev_uv, FW_UM_PER_M);
    } else {
        pred = e_q16;
        s->primed = true;
    }
    ehat = fw_clamp(pred + fw_rshift_round(s->l_q16 * (e_q16 - pred), 16u), -lim_e, lim_e);
    h1 = fw_cos2_q30(ehat);
    v1 = fw_rshift_round(s->k1_q16 * ehat, 24u);
    v2 = fw_rshift_round(s->k2_q16 * ehat, 24u);
    u = sat_uv(fw_rshift_round(fw_transfer_apply(&s->transfer, two_rules_q8(h1, v1, v2)), 8u),
               s->u_max_uv);
    s->ehat_q16 = ehat;
    s->u_prev_uv = u;
    return u;
}
