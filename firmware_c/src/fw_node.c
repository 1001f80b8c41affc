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
    fw_e2e_rx_init(&n->rx_fb, PNEUBENCH_PLANT_FEEDBACK_FRAME_ID, PNEUBENCH_PLANT_FEEDBACK_LENGTH);
    fw_e2e_rx_init(&n->rx_sp, PNEUBENCH_SETPOINT_FRAME_ID, PNEUBENCH_SETPOINT_LENGTH);
    fw_e2e_rx_init(&n->rx_exc, PNEUBENCH_EXCITATION_FRAME_ID, PNEUBENCH_EXCITATION_LENGTH);
    n->tx_counter_vc = 0u;
    n->tx_counter_st = 0u;
    n->tx_counter_tm = 0u;
    n->timing_reports = 0u;
    n->fb_age = FW_AGE_MAX;
    n->sp_age = FW_AGE_MAX;
    n->pos_um = 0;
    n->has_pos_ref = false;
    n->pos_ref_um = 0;
    n->rx_fb_last = -1;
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

/** One frame into a message's E2E receiver; what it refuses is counted by reason. */
static bool rx_e2e(fw_node_t *n, fw_e2e_rx_t *rx, const fw_can_frame_t *f)
{
    uint8_t voided;
    const uint8_t got = fw_e2e_rx_frame(rx, f->data, f->len, &voided);
    while (voided > 0u) {
        reject(n, FW_REJ_COUNTER);
        voided--;
    }
    if (got == FW_E2E_ACCEPTED) {
        return true;
    }
    reject(n, got);
    return false;
}

/** Range and rate checks of a feedback frame the receiver accepted; keep it if valid. */
static bool use_feedback(fw_node_t *n, const uint8_t *data, uint8_t delta)
{
    struct pneubench_plant_feedback_t m;
    int32_t pos_um;
    int32_t step_um;
    (void)pneubench_plant_feedback_unpack(&m, data, PNEUBENCH_PLANT_FEEDBACK_LENGTH);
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

/** Range check of a setpoint frame the receiver accepted; keep it if valid. */
static bool use_setpoint(fw_node_t *n, const uint8_t *data)
{
    struct pneubench_setpoint_t m;
    (void)pneubench_setpoint_unpack(&m, data, PNEUBENCH_SETPOINT_LENGTH);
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

/** Range check of an excitation frame the receiver accepted; keep it if valid. */
static void use_excitation(fw_node_t *n, const uint8_t *data)
{
    struct pneubench_excitation_t m;
    int32_t mv;
    (void)pneubench_excitation_unpack(&m, data, PNEUBENCH_EXCITATION_LENGTH);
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

/**
 * Step 2: every frame taken from the driver into its message's receiver, one period per
 * message; then the accepted frames, feedback, setpoint, excitation, each oldest first.
 */
static rx_result_t receive(fw_node_t *n, bool new_period)
{
    rx_result_t r = {false, false, false, 0u};
    fw_can_frame_t f;
    int8_t last;
    uint8_t i;
    fw_e2e_rx_begin(&n->rx_fb, new_period);
    fw_e2e_rx_begin(&n->rx_sp, new_period);
    fw_e2e_rx_begin(&n->rx_exc, new_period);
    while (n->driver->receive(n->driver->ctx, &f)) {
        if (f.id == PNEUBENCH_PLANT_FEEDBACK_FRAME_ID) {
            if (!rx_e2e(n, &n->rx_fb, &f)) {
                r.fb_bad = true;
            }
        } else if (f.id == PNEUBENCH_SETPOINT_FRAME_ID) {
            (void)rx_e2e(n, &n->rx_sp, &f);
        } else if (f.id == PNEUBENCH_EXCITATION_FRAME_ID) {
            (void)rx_e2e(n, &n->rx_exc, &f);
        } else {
            n->ignored_frames++; /* XCP and foreign ids: not ours */
        }
    }
    fw_e2e_rx_end(&n->rx_fb);
    fw_e2e_rx_end(&n->rx_sp);
    fw_e2e_rx_end(&n->rx_exc);
    last = n->rx_fb_last;
    for (i = 0u; i < n->rx_fb.n_accepted; i++) {
        const uint8_t *data = n->rx_fb.accepted[i];
        const uint8_t counter = (uint8_t)(data[1] & 0x0Fu);
        const uint8_t delta =
            (last >= 0) ? (uint8_t)((uint8_t)(counter - (uint8_t)last) & 0x0Fu) : 1u;
        last = (int8_t)counter;
        if (use_feedback(n, data, delta)) {
            r.fb_frames++;
        } else {
            r.fb_bad = true;
        }
    }
    n->rx_fb_last = last;
    for (i = 0u; i < n->rx_sp.n_accepted; i++) {
        if (use_setpoint(n, n->rx_sp.accepted[i])) {
            r.sp_ok = true;
        }
    }
    for (i = 0u; i < n->rx_exc.n_accepted; i++) {
        use_excitation(n, n->rx_exc.accepted[i]);
    }
    r.fb_ok = r.fb_frames > 0u;
    if (r.fb_ok && !r.fb_bad) {
        if (n->valid_run < FW_VALID_RUN_MAX) {
            n->valid_run++;
        }
    } else {
        n->valid_run = 0u;
    }
    return r;
}

/**
 * Periods since the last valid feedback and setpoint; whether each has timed out. The
 * period a message times out, its receiver is told (the next good frame only
 * re-establishes the counter reference).
 */
static void age(fw_node_t *n, const rx_result_t *r, bool *fb_timed_out, bool *sp_timed_out)
{
    if (r->fb_ok) {
        n->fb_age = 0u;
    } else if (n->fb_age < FW_AGE_MAX) {
        n->fb_age++;
        if (n->fb_age == n->params.fb_timeout_periods) {
            fw_e2e_rx_lost(&n->rx_fb);
            n->rx_fb_last = -1;
        }
    }
    if (r->sp_ok) {
        n->sp_age = 0u;
    } else if (n->sp_age < FW_AGE_MAX) {
        n->sp_age++;
        if (n->sp_age == n->params.sp_timeout_periods) {
            fw_e2e_rx_lost(&n->rx_sp);
        }
    }
    *fb_timed_out = n->fb_age >= n->params.fb_timeout_periods;
    if (*fb_timed_out) {
        n->has_pos_ref = false; /* a later frame starts afresh: no rate reference */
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
        if (n->exc_age == n->params.exc_timeout_periods) {
            fw_e2e_rx_lost(&n->rx_exc); /* the next experiment's first frame resynchronises */
        }
    }
    if (n->exc_age >= n->params.exc_timeout_periods) {
        n->exc_uv = 0;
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
    n->timing_reports++;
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
static void tick(fw_node_t *n, bool new_period)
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
    r = receive(n, new_period);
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
    if (new_period) {
        transmit(n); /* a second tick in the period sends nothing: its pair went out */
    }
    fw_lilc_run_due_update(&n->lilc); /* the trial-end update, once the command is out */
    if (n->timing_on && fw_timing_close_tick(&n->timing, r.fb_frames)) {
        transmit_timing(n);
    }
}

void fw_node_tick(fw_node_t *n)
{
    tick(n, true);
}

void fw_node_tick_same_period(fw_node_t *n)
{
    tick(n, false);
}
