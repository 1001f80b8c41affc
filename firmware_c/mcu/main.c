/**
 * @file main.c
 * @brief How a board runs the firmware: static instances, the CAN receive interrupt, the
 * 100 Hz timer interrupt (the control task, then its XCP DAQ events), the NVM store in the
 * main loop.
 *
 * The template for an MCU port; `pneubench firmware-c footprint` compiles it with the
 * firmware so that the static RAM it reports is the instances below. The board
 * provides the fw_board_* functions (its CAN controller, a microsecond timer, the
 * flash page that holds the NVM image) and calls the two ISR entry points. Nothing is
 * allocated at run time.
 */
#include <stdbool.h>
#include <stdint.h>
#include <string.h>

#include "fw_calibration.h"
#include "fw_hal.h"
#include "fw_meas.h"
#include "fw_node.h"
#include "fw_nvm.h"
#include "fw_xcp.h"
#include "pneubench.h"

/* ---- provided by the board */
extern bool fw_board_can_send(const fw_can_frame_t *frame);
extern uint32_t fw_board_time_us(void);
extern uint32_t fw_board_nvm_read(uint8_t *dst, uint32_t capacity); /* bytes read, 0: none */
extern bool fw_board_nvm_write(const uint8_t *src, uint32_t length);
extern void fw_board_wait_for_interrupt(void);

#define RX_FIFO_FRAMES (16u) /* a power of two */
#define PERIOD_US (10000u)

static fw_cal_t cal;
static fw_xcp_t xcp;
static fw_node_t node;
static fw_can_frame_t rx_fifo[RX_FIFO_FRAMES];
static volatile uint32_t rx_head; /* written by the CAN interrupt */
static volatile uint32_t rx_tail; /* written by the control tick */
static uint32_t feedback_at_us;   /* arrival of the newest PLANT_FEEDBACK */
static bool feedback_pending;
static uint32_t due_us;
static int32_t reply_us;
static uint8_t meas[FW_MEAS_SIZE];                /* the measurable memory, the task's end */
static fw_daq_dto_t dtos[FW_DAQ_EVENT_DTO_LIMIT]; /* one event's DTOs */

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
        }
        return;
    }
    if (frame->id == PNEUBENCH_PLANT_FEEDBACK_FRAME_ID) {
        feedback_at_us = fw_board_time_us();
        feedback_pending = true;
    }
    if (rx_head - rx_tail < RX_FIFO_FRAMES) {
        rx_fifo[rx_head & (RX_FIFO_FRAMES - 1u)] = *frame;
        rx_head = rx_head + 1u;
    } /* else: the FIFO overflowed, the frame is lost (the node sees a missing period) */
}

/**
 * One XCP DAQ event at the end of its task: sample the measurable memory if a list is due,
 * send the DTOs (the XCP handler runs in the CAN receive interrupt: masked meanwhile).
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

/** 100 Hz timer interrupt: the control task, with its lateness and last reply latency. */
void fw_board_timer_isr(void)
{
    const uint32_t now = fw_board_time_us();
    const int32_t late_us = (int32_t)(now - due_us);
    const uint32_t reports = node.timing_reports;
    due_us += PERIOD_US;
    if (late_us > 2000) {
        fw_node_note_overrun(&node);
    }
    fw_node_note_timing(&node, late_us, reply_us);
    fw_node_tick(&node);
    daq_event(FW_DAQ_EVENT_CONTROL);
    if (node.timing_reports != reports) {
        daq_event(FW_DAQ_EVENT_TIMING); /* the 1 s timing window closed */
    }
    if (feedback_pending) {
        reply_us = (int32_t)(fw_board_time_us() - feedback_at_us);
        feedback_pending = false;
    }
}

int main(void)
{
    static uint8_t image[FW_NVM_IMAGE_SIZE];
    fw_nvm_load_t load;
    const uint32_t n = fw_board_nvm_read(image, FW_NVM_IMAGE_SIZE);
    fw_nvm_decode(&load, (n > 0u) ? image : 0, n);
    (void)fw_cal_init(&cal, &load.params, load.fault_flags); /* a decoded set is valid */
    (void)fw_xcp_init(&xcp, &cal, true, FW_XCP_SEED_DEFAULT, &node.ticks); /* idle clock */
    (void)fw_node_init(&node, &driver, &cal, &load.params);
    fw_node_enable_timing(&node, false);
    due_us = fw_board_time_us() + PERIOD_US;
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
