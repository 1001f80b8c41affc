/**
 * @file fw_timing.h
 * @brief Timing figures of the control task, kept as an MCU keeps them: integers, O(1) per
 * tick, no sample buffer (firmware_model/timing.py).
 *
 * Over each window of FW_TIMING_WINDOW_TICKS ticks the two largest period errors and
 * reply latencies, which for 100 samples are the maximum and the 99th percentile
 * (nearest rank); late and missing feedback periods since the first arrival.
 */
#ifndef FW_TIMING_H
#define FW_TIMING_H

#include <stdbool.h>
#include <stdint.h>

#define FW_TIMING_WINDOW_TICKS (100u)
#define FW_TIMING_COUNT_MAX (255u)

typedef struct {
    int32_t first;
    int32_t second;
} fw_top2_t;

typedef struct {
    uint8_t missing;
    uint8_t late;
    bool prev_empty;
    bool started;
} fw_arrival_t;

typedef struct {
    fw_top2_t period_err;
    fw_top2_t reply;
    uint32_t ticks;
    fw_arrival_t feedback;
    int32_t p99_period_us; /**< figures of the last completed window */
    int32_t max_period_us;
    int32_t p99_reply_us;
} fw_timing_t;

void fw_timing_reset(fw_timing_t *t);
/** The timer's figures for this tick (negative lateness counts as 0). */
void fw_timing_note(fw_timing_t *t, int32_t period_err_us, int32_t reply_us);
/** Count this tick's feedback frames; true when a window has just completed. */
bool fw_timing_close_tick(fw_timing_t *t, uint32_t feedback_frames);

#endif /* FW_TIMING_H */
