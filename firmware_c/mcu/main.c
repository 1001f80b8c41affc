/**
 * @file main.c
 * @brief How a board runs the firmware: static instances, the CAN receive interrupt, the
 * control task (on the 100 Hz timer, or in lock-step on each position frame) and its XCP DAQ
 * events, the NVM store in the main loop, and the tick probe.
 *
 * The runtime of an MCU port; `pneubench firmware-c footprint` compiles it with the
 * firmware, and `pneubench firmware-c build --target cortex-m4` links it with a board
 * (mcu/mps2_an386/). The board provides the fw_board_* functions of fw_board.h (its CAN
 * controller, a microsecond clock and a cycle counter, the NVM page, its timer) and calls
 * the three entry points. Nothing is allocated at run time.
 *
 * Two triggers, chosen by the board at boot (fw_board_frame_trigger):
 *
 * - the timer (real time): the control task is the 100 Hz timer interrupt. Its phase is
 *   aligned to the bus once per run: the first position frame (or the first after a second
 *   without one) sets the next interrupt TIMER_PHASE_US after it, as the bench's node
 *   processes keep their timers 3 ms after the plant's send on the shared grid. For the next
 *   ALIGN_FRAMES frames the timer follows the earliest arrival (a frame ALIGN_EARLIER_US or
 *   more ahead of the aligned phase sets it again): the first frame may have come late (a
 *   link or a bus relay that was busy), and the phase then holds the least delay the link
 *   has, so that a later frame has the whole TIMER_PHASE_US to arrive in and the task's
 *   frames leave as early as the link allows. Task timing is on (CONTROLLER_TIMING once a
 *   second).
 * - the frame (lock-step): the control task runs on each PLANT_FEEDBACK, pended at once
 *   from the receive interrupt, and never on the timer; no task timing. This is the
 *   in-process bench's firmware tick, frame for frame, for a bench that waits for the
 *   firmware's answer before its next period.
 */
#include <stdbool.h>
#include <stdint.h>
#include <string.h>

#include "fw_board.h"
#include "fw_calibration.h"
#include "fw_hal.h"
#include "fw_meas.h"
#include "fw_node.h"
#include "fw_nvm.h"
#include "fw_xcp.h"
#include "pneubench.h"

#define RX_FIFO_FRAMES (16u) /* a power of two */
#define PERIOD_US (10000u)
#define TIMER_PHASE_US (2000u)     /* the timer's interrupt after the position frame */
#define REALIGN_GAP_US (1000000u)  /* a position frame after this long without one: a new run */
#define ALIGN_FRAMES (100u)        /* after an alignment, the frames the timer follows (1 s) */
#define ALIGN_EARLIER_US (200)     /* a frame this much ahead of the phase sets it again */
#define ALIGN_EARLIEST_US (2500)   /* and at most this much (a later one is a late frame) */
#define OVERRUN_LATE_US (2000)     /* a control task this late is an overrun */

static fw_cal_t cal;
static fw_xcp_t xcp;
static fw_node_t node;
static fw_can_frame_t rx_fifo[RX_FIFO_FRAMES];
static volatile uint32_t rx_head; /* written by the CAN interrupt */
static volatile uint32_t rx_tail; /* written by the control task */
static bool frame_trigger;
static bool feedback_seen;
static uint32_t feedback_at_us; /* arrival of the newest PLANT_FEEDBACK */
static bool feedback_pending;
static uint32_t due_us;
static uint32_t align_frames; /* frames left in which the timer follows the earliest */
static int32_t reply_us;
static uint8_t meas[FW_MEAS_SIZE];                /* the measurable memory, the task's end */
static fw_daq_dto_t dtos[FW_DAQ_EVENT_DTO_LIMIT]; /* one event's DTOs */

volatile fw_tick_probe_t fw_tick_probe;

static bool driver_send(void *ctx, const fw_can_frame_t *frame)
{
    (void)ctx;
    return fw_board_can_send(frame);
}

static bool driver_receive(void *ctx, fw_can_frame_t *frame)
{
    (void)ctx;
    if (rx_tail == rx_head) {
        return false;
    }
    *frame = rx_fifo[rx_tail & (RX_FIFO_FRAMES - 1u)];
    rx_tail = rx_tail + 1u;
    return true;
}

static const fw_can_driver_t driver = {driver_send, driver_receive, 0};

static void probe_note(uint32_t cost)
{
    volatile fw_tick_probe_t *p = &fw_tick_probe;
    const uint32_t lo = p->sum_lo + cost;
    if (p->ticks == 0u || cost < p->min) {
        p->min = cost;
    }
    if (p->ticks == 0u || cost > p->max) {
        p->max = cost;
        p->max_tick = p->ticks;
    }
    p->last = cost;
    if (lo < p->sum_lo) {
        p->sum_hi = p->sum_hi + 1u;
    }
    p->sum_lo = lo;
    p->ticks = p->ticks + 1u;
}

/**
 * One XCP DAQ event at the end of its task: sample the measurable memory if a list is due,
 * queue the DTOs (the XCP handler runs in the CAN receive interrupt: masked meanwhile).
 */
static void daq_event(uint16_t event)
{
    const uint8_t *img = 0;
    uint8_t n;
    uint8_t i;
    FW_CRITICAL_ENTER();
    if (fw_xcp_daq_due(&xcp, event)) {
        fw_meas_sample(meas, &node);
        img = meas;
    }
    n = fw_xcp_daq_event(&xcp, event, img, (uint16_t)((node.ticks - 1u) & 0xFFFFu), dtos);
    FW_CRITICAL_EXIT();
    for (i = 0u; i < n; i++) {
        fw_can_frame_t f;
        f.id = PNEUBENCH_XCP_SLAVE_FRAME_ID;
        f.len = dtos[i].len;
        memcpy(f.data, dtos[i].data, dtos[i].len);
        (void)fw_board_can_send(&f); /* a full mailbox drops the DTO, as a DAQ queue would */
    }
}

/** One control tick, measured; then its DAQ events, and its frames go out. */
static void control_step(void)
{
    const uint32_t start = fw_board_cycles();
    const uint32_t reports = node.timing_reports;
    fw_node_tick(&node);
    probe_note(fw_board_cycles() - start);
    daq_event(FW_DAQ_EVENT_CONTROL);
    if (node.timing_reports != reports) {
        daq_event(FW_DAQ_EVENT_TIMING); /* the 1 s timing window closed */
    }
    fw_board_can_flush();
}

/**
 * The timer's phase at a position frame's arrival (timer trigger): aligned at a run's first
 * frame, then moved to any frame of the next ALIGN_FRAMES that came at least ALIGN_EARLIER_US
 * (and at most ALIGN_EARLIEST_US) ahead of it. How far ahead is read on the period's circle:
 * the next interrupt is due at due_us, TIMER_PHASE_US after an arrival on the phase.
 */
static void timer_follow(uint32_t now)
{
    bool align = !feedback_seen || now - feedback_at_us > REALIGN_GAP_US;
    if (align) {
        align_frames = ALIGN_FRAMES;
    } else if (align_frames > 0u) {
        const int32_t period = (int32_t)PERIOD_US;
        const int32_t off = ((int32_t)(due_us - now) - (int32_t)TIMER_PHASE_US) % period;
        const int32_t ahead = (off + period) % period; /* C99: off has the dividend's sign */
        align_frames = align_frames - 1u;
        align = ahead >= ALIGN_EARLIER_US && ahead <= ALIGN_EARLIEST_US;
    }
    if (align) {
        fw_board_timer_align(TIMER_PHASE_US);
        due_us = now + TIMER_PHASE_US;
    }
}

/**
 * CAN receive interrupt: XCP is answered at once; every other frame waits for the tick.
 * The board's controller is set up for classic 11-bit data frames (extended-id, remote,
 * CAN FD and error frames never reach this ISR), as the bench's driver drops them and
 * counts them by kind.
 */
void fw_board_can_rx_isr(const fw_can_frame_t *frame)
{
    if (frame->id == PNEUBENCH_XCP_MASTER_FRAME_ID) {
        fw_can_frame_t resp;
        resp.id = PNEUBENCH_XCP_SLAVE_FRAME_ID;
        resp.len = fw_xcp_handle(&xcp, frame->data, frame->len, resp.data);
        if (resp.len > 0u) {
            (void)fw_board_can_send(&resp);
            fw_board_can_flush();
        }
        return;
    }
    if (frame->id == PNEUBENCH_PLANT_FEEDBACK_FRAME_ID) {
        const uint32_t now = fw_board_time_us();
        if (!frame_trigger) {
            timer_follow(now);
        }
        feedback_seen = true;
        feedback_at_us = now;
        feedback_pending = true;
    }
    if (rx_head - rx_tail < RX_FIFO_FRAMES) {
        rx_fifo[rx_head & (RX_FIFO_FRAMES - 1u)] = *frame;
        rx_head = rx_head + 1u;
    } else { /* the FIFO overflowed, the frame is lost (the node sees a missing period) */
        fw_tick_probe.rx_overflows = fw_tick_probe.rx_overflows + 1u;
    }
    if (frame_trigger && frame->id == PNEUBENCH_PLANT_FEEDBACK_FRAME_ID) {
        fw_board_pend_tick();
    }
}

/** 100 Hz timer interrupt: the control task, with its lateness and last reply latency. */
void fw_board_timer_isr(void)
{
    const uint32_t now = fw_board_time_us();
    const int32_t late_us = (int32_t)(now - due_us);
    if (frame_trigger) {
        return; /* lock-step: the position frames tick the node, never the timer */
    }
    due_us += PERIOD_US;
    if (late_us > OVERRUN_LATE_US) {
        fw_node_note_overrun(&node);
    }
    fw_node_note_timing(&node, late_us, reply_us);
    control_step();
    if (feedback_pending) {
        reply_us = (int32_t)(fw_board_time_us() - feedback_at_us);
        feedback_pending = false;
    }
}

/** Lock-step: the control task pended by the position frame's arrival. */
void fw_board_tick_isr(void)
{
    if (frame_trigger) {
        control_step();
    }
}

int main(void)
{
    static uint8_t image[FW_NVM_IMAGE_SIZE];
    fw_nvm_load_t load;
    const uint32_t n = fw_board_nvm_read(image, FW_NVM_IMAGE_SIZE);
    frame_trigger = fw_board_frame_trigger();
    fw_nvm_decode(&load, (n > 0u) ? image : 0, n);
    (void)fw_cal_init(&cal, &load.params, load.fault_flags); /* a decoded set is valid */
    (void)fw_xcp_init(&xcp, &cal, true, FW_XCP_SEED_DEFAULT, &node.ticks); /* idle clock */
    /* DAQ on the timer (real time), as `pneubench firmware`; in lock-step the calibration-only
       slave of the in-process bench without --measure, so that the traces are its own */
    fw_xcp_offer_daq(&xcp, !frame_trigger);
    (void)fw_node_init(&node, &driver, &cal, &load.params);
    fw_tick_probe.magic = FW_TICK_PROBE_MAGIC;
    if (!frame_trigger) {
        fw_node_enable_timing(&node, false);
        due_us = fw_board_time_us() + PERIOD_US;
        fw_board_timer_start();
    }
    fw_board_can_start();
    for (;;) {
        fw_params_t active;
        if (fw_cal_take_store(&cal, &active)) { /* XCP SET_REQUEST STORE_CAL_REQ */
            fw_nvm_encode(image, &active);
            if (fw_board_nvm_write(image, FW_NVM_IMAGE_SIZE)) {
                fw_cal_store_done(&cal);
            } else {
                fw_cal_store_failed(&cal, (uint8_t)FW_STORE_FAILED);
            }
        }
        fw_board_wait_for_interrupt();
    }
}
