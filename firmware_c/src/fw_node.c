/**
 * @file fw_node.c
 * @brief The 100 Hz tick: receive and validate, state machine, control step, transmit.
 *
 * Step for step firmware_model/node.py (its docstring has the state machine, the
 * alive-counter and rate rules). Frame layouts and DBC ranges come from the
 * cantools-generated codec (generated/pneubench.h).
 */
#include "fw_node.h"

#include <string.h>

#include "fw_e2e.h"
#include "fw_fixedpoint.h"
#include "pneubench.h"

/* ------------------------------------------------------------------ setup */
int fw_node_init(fw_node_t *n, const fw_can_driver_t *driver, fw_cal_t *calibration,
                 const fw_params_t *params)
{
    const fw_params_t *p = (params != NULL) ? params : &fw_params_defaults;
    const int bad = fw_params_range_error(p);
    memset(n, 0, sizeof(*n));
    if (bad >= 0) {
        return bad;
    }
    n->driver = driver;
    n->calibration = calibration;
    n->params = *p;
    fw_ilc58_init(&n->ilc, p);
    fw_pid_init(&n->pid, p);
    fw_lilc_setup(&n->lilc, p);
    fw_it2_init(&n->it2, p);
    fw_tso_init(&n->tso, p);
    n->timing_on = false;
    n->trigger_frame = 0u;
    fw_node_reset(n);
    return -1;
}

void fw_node_reset(fw_node_t *n)
{
    n->state = FW_STATE_INIT;
    n->active_controller = FW_CTRL_ILC;
    memset(n->rejections, 0, sizeof(n->rejections));
    n->rejected_total = 0u;
    n->timeout_count = 0u;
    n->overrun_count = 0u;
    n->ignored_frames = 0u;
    n->tx_failures = 0u;
    n->ticks = 0u;
    n->fault_flags = 0u;
    n->overrun_pending = false;
    n->rx_fb.last = -1;
    n->rx_sp.last = -1;
    n->rx_exc.last = -1;
    n->tx_counter_vc = 0u;
    n->tx_counter_st = 0u;
    n->tx_counter_tm = 0u;
    n->fb_age = FW_AGE_MAX;
    n->sp_age = FW_AGE_MAX;
    n->pos_um = 0;
    n->has_pos_ref = false;
    n->pos_ref_um = 0;
    n->sp_um = 0;
    n->enable = 0u;
    n->trial_start = 0u;
    n->select = FW_CTRL_ILC;
    n->valid_run = 0u;
    n->enable_seen_low = false;
    n->u_mv = 0;
    n->u_uv = 0;
    n->e_um = 0;
    n->valve_timeout = 0u;
    n->pressure_a = 0u;
    n->pressure_b = 0u;
    n->exc_fresh = false;
    n->exc_age = FW_AGE_MAX;
    n->exc_uv = 0;
    n->exc_applied = 0u;
    if (n->timing_on) {
        fw_timing_reset(&n->timing);
    }
    fw_ilc58_reset(&n->ilc);
    fw_pid_reset(&n->pid);
    fw_lilc_reset(&n->lilc);
    fw_it2_reset(&n->it2);
    fw_tso_reset(&n->tso);
    fw_lilc_forget(&n->lilc); /* RAM at power-on: no stored trial */
}

void fw_node_enable_timing(fw_node_t *n, bool trigger_frame)
{
    n->timing_on = true;
    fw_timing_reset(&n->timing);
    n->trigger_frame = trigger_frame ? 1u : 0u;
}

void fw_node_note_timing(fw_node_t *n, int32_t period_err_us, int32_t reply_us)
{
    if (n->timing_on) {
        fw_timing_note(&n->timing, period_err_us, reply_us);
    }
}

void fw_node_note_overrun(fw_node_t *n)
{
    if (n->overrun_count < FW_OVERRUN_COUNT_MAX) {
        n->overrun_count++;
    }
    n->overrun_pending = true;
}

void fw_node_apply_params(fw_node_t *n, const fw_params_t *params)
{
    if (fw_params_range_error(params) >= 0) {
        n->state = FW_STATE_FAULT; /* cannot come through a validated commit */
        return;
    }
    n->params = *params;
    fw_ilc58_init(&n->ilc, params);
    fw_pid_init(&n->pid, params);
    fw_lilc_init(&n->lilc, params); /* keeps the stored trial unless lilc_trial_len changed */
    fw_it2_init(&n->it2, params);
    fw_tso_init(&n->tso, params);
}

/* ------------------------------------------------------------------ the laws by code */
static void law_reset(fw_node_t *n, uint8_t code)
{
    switch (code) {
    case FW_CTRL_PID:
        fw_pid_reset(&n->pid);
        break;
    case FW_CTRL_LEARNING_ILC:
        fw_lilc_reset(&n->lilc);
        break;
    case FW_CTRL_IT2_FUZZY:
        fw_it2_reset(&n->it2);
        break;
    case FW_CTRL_TS_OBSERVER:
        fw_tso_reset(&n->tso);
        break;
    default:
        fw_ilc58_reset(&n->ilc);
        break;
    }
}

static void law_track(fw_node_t *n, uint8_t code, int32_t u_uv, int32_t e_prev_um)
{
    switch (code) {
    case FW_CTRL_PID:
        fw_pid_track(&n->pid, u_uv, e_prev_um);
        break;
    case FW_CTRL_LEARNING_ILC:
        fw_lilc_track(&n->lilc, u_uv, e_prev_um);
        break;
    case FW_CTRL_IT2_FUZZY:
        fw_it2_track(&n->it2, u_uv, e_prev_um);
        break;
    case FW_CTRL_TS_OBSERVER:
        fw_tso_track(&n->tso, u_uv, e_prev_um);
        break;
    default:
        fw_ilc58_track(&n->ilc, u_uv, e_prev_um);
        break;
    }
}

/** The laws whose step takes the error alone. */
static int32_t law_step(fw_node_t *n, uint8_t code, int32_t e_um)
{
    switch (code) {
    case FW_CTRL_PID:
        return fw_pid_step(&n->pid, e_um);
    case FW_CTRL_IT2_FUZZY:
        return fw_it2_step(&n->it2, e_um);
    case FW_CTRL_TS_OBSERVER:
        return fw_tso_step(&n->tso, e_um);
    default:
        return fw_ilc58_step(&n->ilc, e_um);
    }
}

/* ------------------------------------------------------------------ rx */
static void reject(fw_node_t *n, uint8_t reason)
{
    n->rejections[reason]++;
    if (n->rejected_total < FW_REJECTED_FRAMES_MAX) {
        n->rejected_total++;
    }
}

/** Delta 1..FW_COUNTER_MAX_DELTA if accepted, else 0; the reference moves to `counter`. */
static uint8_t rx_counter_check(fw_rx_counter_t *rx, uint8_t counter)
{
    const int8_t last = rx->last;
    uint8_t delta;
    rx->last = (int8_t)counter;
    if (last < 0) {
        return 1u;
    }
    delta = (uint8_t)((counter - (uint8_t)last) & 0x0Fu);
    if (delta == 0u || delta > FW_COUNTER_MAX_DELTA) {
        return 0u;
    }
    return delta;
}

/** Length, CRC and alive-counter checks of every received frame: the step, or 0. */
static uint8_t rx_e2e(fw_node_t *n, const fw_can_frame_t *f, uint8_t length, fw_rx_counter_t *rx)
{
    uint8_t delta;
    if (f->len != length) {
        reject(n, FW_REJ_LENGTH);
        return 0u;
    }
    if (f->data[0] != fw_crc8(f->id, f->data, f->len)) {
        reject(n, FW_REJ_CRC);
        return 0u;
    }
    delta = rx_counter_check(rx, (uint8_t)(f->data[1] & 0x0Fu));
    if (delta == 0u) {
        reject(n, FW_REJ_COUNTER);
    }
    return delta;
}

static bool rx_feedback(fw_node_t *n, const fw_can_frame_t *f)
{
    struct pneubench_plant_feedback_t m;
    int32_t pos_um;
    int32_t step_um;
    const uint8_t delta = rx_e2e(n, f, PNEUBENCH_PLANT_FEEDBACK_LENGTH, &n->rx_fb);
    if (delta == 0u) {
        return false;
    }
    (void)pneubench_plant_feedback_unpack(&m, f->data, f->len);
    if (!pneubench_plant_feedback_rod_position_is_in_range(m.rod_position) ||
        !pneubench_plant_feedback_pressure_a_is_in_range(m.pressure_a) ||
        !pneubench_plant_feedback_pressure_b_is_in_range(m.pressure_b)) {
        reject(n, FW_REJ_RANGE);
        return false;
    }
    pos_um = (int32_t)m.rod_position - FW_POSITION_OFFSET_UM;
    if (n->has_pos_ref) {
        step_um = (pos_um >= n->pos_ref_um) ? pos_um - n->pos_ref_um : n->pos_ref_um - pos_um;
        if ((int64_t)step_um > (int64_t)n->params.max_step_um * delta) {
            reject(n, FW_REJ_RATE);
            return false;
        }
    }
    n->has_pos_ref = true;
    n->pos_ref_um = pos_um;
    n->pos_um = pos_um;
    n->valve_timeout = m.valve_timeout;
    n->pressure_a = m.pressure_a;
    n->pressure_b = m.pressure_b;
    return true;
}

static bool rx_setpoint(fw_node_t *n, const fw_can_frame_t *f)
{
    struct pneubench_setpoint_t m;
    if (rx_e2e(n, f, PNEUBENCH_SETPOINT_LENGTH, &n->rx_sp) == 0u) {
        return false;
    }
    (void)pneubench_setpoint_unpack(&m, f->data, f->len);
    if (!pneubench_setpoint_controller_select_is_in_range(m.controller_select) ||
        !pneubench_setpoint_position_setpoint_is_in_range(m.position_setpoint)) {
        reject(n, FW_REJ_RANGE);
        return false;
    }
    n->sp_um = (int32_t)m.position_setpoint - FW_POSITION_OFFSET_UM;
    n->enable = m.enable;
    n->select = m.controller_select;
    n->trial_start |= m.trial_start; /* latched until this tick's control step */
    if (m.enable == 0u) {
        n->enable_seen_low = true;
    }
    return true;
}

static void rx_excitation(fw_node_t *n, const fw_can_frame_t *f)
{
    struct pneubench_excitation_t m;
    int32_t mv;
    if (rx_e2e(n, f, PNEUBENCH_EXCITATION_LENGTH, &n->rx_exc) == 0u) {
        return;
    }
    (void)pneubench_excitation_unpack(&m, f->data, f->len);
    mv = m.excitation_voltage;
    if (!pneubench_excitation_excitation_voltage_is_in_range(m.excitation_voltage) ||
        ((mv >= 0) ? mv : -mv) > n->params.exc_limit_mv) {
        reject(n, FW_REJ_RANGE);
        return;
    }
    n->exc_uv = mv * 1000;
    n->exc_fresh = true;
}

typedef struct {
    bool fb_ok;
    bool sp_ok;
    bool fb_bad;
    uint32_t fb_frames;
} rx_result_t;

/** Step 2: check every frame taken from the driver. */
static rx_result_t receive(fw_node_t *n)
{
    rx_result_t r = {false, false, false, 0u};
    fw_can_frame_t f;
    while (n->driver->receive(n->driver->ctx, &f)) {
        if (f.id == PNEUBENCH_PLANT_FEEDBACK_FRAME_ID) {
            if (rx_feedback(n, &f)) {
                r.fb_ok = true;
                r.fb_frames++;
                if (n->valid_run < FW_VALID_RUN_MAX) {
                    n->valid_run++;
                }
            } else {
                r.fb_bad = true;
                n->valid_run = 0u;
            }
        } else if (f.id == PNEUBENCH_SETPOINT_FRAME_ID) {
            if (rx_setpoint(n, &f)) {
                r.sp_ok = true;
            }
        } else if (f.id == PNEUBENCH_EXCITATION_FRAME_ID) {
            rx_excitation(n, &f);
        } else {
            n->ignored_frames++; /* XCP and foreign ids: not ours */
        }
    }
    return r;
}

/** Periods since the last valid feedback and setpoint; whether each has timed out. */
static void age(fw_node_t *n, const rx_result_t *r, bool *fb_timed_out, bool *sp_timed_out)
{
    if (r->fb_ok) {
        n->fb_age = 0u;
    } else {
        if (n->fb_age < FW_AGE_MAX) {
            n->fb_age++;
        }
        n->valid_run = 0u;
    }
    if (r->sp_ok) {
        n->sp_age = 0u;
    } else if (n->sp_age < FW_AGE_MAX) {
        n->sp_age++;
    }
    *fb_timed_out = n->fb_age >= n->params.fb_timeout_periods;
    if (*fb_timed_out) {
        /* a later frame starts afresh: any counter, no rate reference */
        n->rx_fb.last = -1;
        n->has_pos_ref = false;
    }
    *sp_timed_out = n->sp_age >= n->params.sp_timeout_periods;
}

/** The excitation is fresh for exc_timeout_periods periods after a valid frame. */
static void age_excitation(fw_node_t *n)
{
    if (n->exc_fresh) {
        n->exc_age = 0u;
        n->exc_fresh = false;
    } else if (n->exc_age < FW_AGE_MAX) {
        n->exc_age++;
    }
    if (n->exc_age >= n->params.exc_timeout_periods) {
        n->exc_uv = 0;
        n->rx_exc.last = -1; /* a new experiment starts with any counter */
    }
}

/* ------------------------------------------------------------------ state and control */
static uint8_t enter_safe(fw_node_t *n, bool fb_timed_out)
{
    if (fb_timed_out && n->timeout_count < FW_TIMEOUT_COUNT_MAX) {
        n->timeout_count++;
    }
    n->enable_seen_low = false;
    n->valid_run = 0u;
    if (n->active_controller == FW_CTRL_LEARNING_ILC) {
        fw_lilc_invalidate_trial(&n->lilc);
    }
    return FW_STATE_SAFE;
}

/** Step 3: the state machine. */
static uint8_t next_state(fw_node_t *n, bool fb_ok, bool fb_timed_out, bool sp_timed_out)
{
    const uint8_t state = n->state;
    if (state == FW_STATE_RUN) {
        if (fb_timed_out || sp_timed_out) {
            return enter_safe(n, fb_timed_out);
        }
        if (n->enable == 0u) {
            return FW_STATE_READY;
        }
    } else if (state == FW_STATE_READY) {
        if (n->enable != 0u && n->fb_age == 0u && !sp_timed_out) {
            n->active_controller = n->select;
            law_reset(n, n->select);
            n->u_uv = 0;
            return FW_STATE_RUN;
        }
    } else if (state == FW_STATE_SAFE) {
        if (n->valid_run >= n->params.reenable_frames && n->enable_seen_low && !sp_timed_out) {
            return FW_STATE_READY;
        }
    } else if (state == FW_STATE_INIT) {
        if (fb_ok) {
            return FW_STATE_READY;
        }
    }
    return state;
}

/** Step 4 in RUN: the active law's step on fresh feedback, else hold the command. */
static void control(fw_node_t *n, bool data_bad)
{
    const uint8_t sel = n->select;
    int32_t e_um;
    int32_t u_uv;
    if (n->fb_age != 0u) {
        if (n->active_controller == FW_CTRL_LEARNING_ILC) {
            fw_lilc_note_missing(&n->lilc); /* stale period: hold the command */
        }
        return;
    }
    e_um = n->sp_um - n->pos_um;
    if (sel != n->active_controller) { /* bumpless switch */
        law_track(n, sel, n->u_uv, n->e_um);
        n->active_controller = sel;
    }
    if (sel == FW_CTRL_LEARNING_ILC) {
        if (data_bad) { /* this sample's error or command is not the cycle's */
            fw_lilc_invalidate_trial(&n->lilc);
        }
        u_uv = fw_lilc_step(&n->lilc, e_um, n->trial_start != 0u);
    } else {
        u_uv = law_step(n, sel, e_um);
    }
    n->u_uv = u_uv; /* the law's own output (what a switch takes over from) */
    n->e_um = e_um;
    if (n->exc_age < n->params.exc_timeout_periods) {
        const int64_t lim = (int64_t)n->params.u_max_mv * 1000;
        u_uv = (int32_t)fw_clamp((int64_t)u_uv + n->exc_uv, -lim, lim);
        n->exc_applied = 1u;
    } else {
        n->exc_applied = 0u;
    }
    n->u_mv = (int16_t)fw_div_round(u_uv, 1000);
}

/** Step 4 outside RUN: 0 V, laws frozen; the learning ILC's trial is spoilt. */
static void hold_zero(fw_node_t *n, uint8_t state)
{
    n->u_uv = 0;
    n->u_mv = 0;
    n->exc_applied = 0u;
    if (n->active_controller == FW_CTRL_LEARNING_ILC) {
        fw_lilc_invalidate_trial(&n->lilc);
    }
    if (state != FW_STATE_SAFE) {
        n->active_controller = n->select;
    }
}

static uint8_t flags(fw_node_t *n, bool fb_timed_out, bool sp_timed_out)
{
    uint32_t f = 0u;
    if (fb_timed_out) {
        f |= FW_FAULT_FB_TIMEOUT;
    }
    if (sp_timed_out) {
        f |= FW_FAULT_SP_TIMEOUT;
    }
    if (n->overrun_pending) {
        f |= FW_FAULT_OVERRUN;
        n->overrun_pending = false;
    }
    if (n->active_controller == FW_CTRL_LEARNING_ILC && fw_lilc_trial_frozen(&n->lilc)) {
        f |= FW_FAULT_LEARNING_FROZEN;
    }
    if (n->state == FW_STATE_FAULT) {
        f |= FW_FAULT_PARAMS_INVALID;
    }
    if (n->calibration != NULL) {
        f |= (uint32_t)fw_cal_fault_flags(n->calibration) &
             (FW_FAULT_NVM_DEFAULTS | FW_FAULT_CAL_REJECTED);
    }
    return (uint8_t)f;
}

/* ------------------------------------------------------------------ tx */
/** E2E CRC into byte 0, then transmit; a refused frame counts a tx failure. */
static void send_protected(fw_node_t *n, fw_can_frame_t *f)
{
    f->data[0] = fw_crc8(f->id, f->data, f->len);
    if (!n->driver->send(n->driver->ctx, f)) {
        n->tx_failures++;
    }
}

static uint8_t next_counter(uint8_t *counter)
{
    *counter = (uint8_t)((*counter + 1u) & 0x0Fu);
    return *counter;
}

static void transmit(fw_node_t *n)
{
    fw_can_frame_t f;
    struct pneubench_valve_command_t vc;
    struct pneubench_controller_status_t st;

    vc.crc = 0u;
    vc.alive_counter = next_counter(&n->tx_counter_vc);
    vc.excitation_applied = n->exc_applied;
    vc.valve_voltage = n->u_mv;
    f.id = PNEUBENCH_VALVE_COMMAND_FRAME_ID;
    f.len = (uint8_t)pneubench_valve_command_pack(f.data, &vc, sizeof(f.data));
    send_protected(n, &f);

    st.crc = 0u;
    st.alive_counter = next_counter(&n->tx_counter_st);
    st.node_state = n->state;
    st.active_controller = n->active_controller;
    st.fault_flags = n->fault_flags;
    st.tracking_error = (int16_t)fw_ssat(fw_div_round(n->e_um, 10), 16u);
    st.rejected_frames = n->rejected_total;
    st.timeout_count = n->timeout_count;
    st.overrun_count = n->overrun_count;
    f.id = PNEUBENCH_CONTROLLER_STATUS_FRAME_ID;
    f.len = (uint8_t)pneubench_controller_status_pack(f.data, &st, sizeof(f.data));
    send_protected(n, &f);
}

static uint16_t timing_raw(int32_t us, int32_t raw_max)
{
    const int64_t raw = fw_div_round(us, 10);
    return (uint16_t)((raw < raw_max) ? raw : raw_max);
}

static void transmit_timing(fw_node_t *n)
{
    fw_can_frame_t f;
    struct pneubench_controller_timing_t tm;
    tm.crc = 0u;
    tm.alive_counter = next_counter(&n->tx_counter_tm);
    tm.trigger = n->trigger_frame;
    tm.period_error_p99 = timing_raw(n->timing.p99_period_us, FW_TIMING_P99_RAW_MAX);
    tm.period_error_max = timing_raw(n->timing.max_period_us, FW_TIMING_MAX_RAW_MAX);
    tm.reply_latency_p99 = timing_raw(n->timing.p99_reply_us, FW_TIMING_P99_RAW_MAX);
    tm.late_frames = n->timing.feedback.late;
    tm.missing_frames = n->timing.feedback.missing;
    f.id = PNEUBENCH_CONTROLLER_TIMING_FRAME_ID;
    f.len = (uint8_t)pneubench_controller_timing_pack(f.data, &tm, sizeof(f.data));
    send_protected(n, &f);
}

/* ------------------------------------------------------------------ tick */
void fw_node_tick(fw_node_t *n)
{
    rx_result_t r;
    bool fb_timed_out;
    bool sp_timed_out;
    uint8_t state;
    fw_params_t committed;

    /* 1: a committed parameter set becomes active for this whole tick */
    if (n->calibration != NULL && fw_cal_take_commit(n->calibration, &committed)) {
        fw_node_apply_params(n, &committed);
    }
    r = receive(n);
    age(n, &r, &fb_timed_out, &sp_timed_out);
    age_excitation(n);
    state = next_state(n, r.fb_ok, fb_timed_out, sp_timed_out);
    n->state = state;
    if (state == FW_STATE_RUN) {
        control(n, r.fb_bad || !r.sp_ok || n->valve_timeout != 0u);
    } else {
        hold_zero(n, state);
    }
    n->trial_start = 0u;
    n->fault_flags = flags(n, fb_timed_out, sp_timed_out);
    n->ticks++;
    transmit(n);
    fw_lilc_run_due_update(&n->lilc); /* the trial-end update, once the command is out */
    if (n->timing_on && fw_timing_close_tick(&n->timing, r.fb_frames)) {
        transmit_timing(n);
    }
}
