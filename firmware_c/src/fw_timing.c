/**
 * @file fw_timing.c
 * @brief Window maxima of the control task's lateness and reply latency, feedback counts.
 */
#include "fw_timing.h"

#include <string.h>

static void top2_add(fw_top2_t *t, int32_t value)
{
    if (value > t->first) {
        t->second = t->first;
        t->first = value;
    } else if (value > t->second) {
        t->second = value;
    }
}

/** A period with no frame is missing; two frames right after an empty one: one late. */
static void arrival_close(fw_arrival_t *a, uint32_t frames)
{
    if (frames > 0u) {
        a->started = true;
    }
    if (!a->started) {
        return;
    }
    if (frames == 0u) {
        if (a->missing < FW_TIMING_COUNT_MAX) {
            a->missing++;
        }
    } else if (frames >= 2u && a->prev_empty && a->late < FW_TIMING_COUNT_MAX) {
        a->late++;
    }
    a->prev_empty = frames == 0u;
}

void fw_timing_reset(fw_timing_t *t)
{
    memset(t, 0, sizeof(*t));
}

void fw_timing_note(fw_timing_t *t, int32_t period_err_us, int32_t reply_us)
{
    top2_add(&t->period_err, (period_err_us > 0) ? period_err_us : 0);
    top2_add(&t->reply, (reply_us > 0) ? reply_us : 0);
}

bool fw_timing_close_tick(fw_timing_t *t, uint32_t feedback_frames)
{
    arrival_close(&t->feedback, feedback_frames);
    t->ticks++;
    if (t->ticks < FW_TIMING_WINDOW_TICKS) {
        return false;
    }
    t->p99_period_us = t->period_err.second;
    t->max_period_us = t->period_err.first;
    t->p99_reply_us = t->reply.second;
    t->period_err.first = 0;
    t->period_err.second = 0;
    t->reply.first = 0;
    t->reply.second = 0;
    t->ticks = 0u;
    return true;
}
