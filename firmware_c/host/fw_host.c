/**
 * @file fw_host.c
 * @brief The host build's CAN driver over packed frame buffers.
 */
#include "fw_host.h"

#include <string.h>

#include "fw_e2e.h"
#include "fw_fixedpoint.h"
#include "fw_le.h"

static bool host_receive(void *ctx, fw_can_frame_t *frame)
{
    fw_host_driver_t *d = (fw_host_driver_t *)ctx;
    const uint8_t *rec;
    if (d->rx_next >= d->rx_count) {
        return false;
    }
    rec = &d->rx[d->rx_next * FW_HOST_FRAME_BYTES];
    d->rx_next++;
    frame->id = fw_ld_u16(rec);
    frame->len = rec[2]; /* as received: a longer (CAN FD) payload fails the length check */
    memcpy(frame->data, &rec[3], FW_CAN_MAX_DLEN);
    return true;
}

static bool host_send(void *ctx, const fw_can_frame_t *frame)
{
    fw_host_driver_t *d = (fw_host_driver_t *)ctx;
    uint8_t *rec;
    if (d->tx_count >= FW_HOST_TX_MAX) {
        return false; /* every mailbox full */
    }
    rec = &d->tx[d->tx_count * FW_HOST_FRAME_BYTES];
    d->tx_count++;
    fw_st_u16(rec, frame->id);
    rec[2] = frame->len;
    memcpy(&rec[3], frame->data, FW_CAN_MAX_DLEN);
    return true;
}

void fw_host_driver_init(fw_host_driver_t *d)
{
    memset(d, 0, sizeof(*d));
    d->driver.send = host_send;
    d->driver.receive = host_receive;
    d->driver.ctx = d;
}

uint32_t fw_host_tick(fw_node_t *n, fw_host_driver_t *d, const uint8_t *rx, uint32_t rx_count,
                      bool new_period)
{
    d->rx = rx;
    d->rx_count = rx_count;
    d->rx_next = 0u;
    d->tx_count = 0u;
    if (new_period) {
        fw_node_tick(n);
    } else {
        fw_node_tick_same_period(n);
    }
    d->rx = NULL;
    d->rx_count = 0u;
    return d->tx_count;
}

uint32_t fw_host_run(fw_node_t *n, fw_host_driver_t *d, uint8_t *rx, uint32_t rx_count,
                     uint32_t ticks)
{
    uint32_t sum = 0u;
    uint32_t k;
    uint32_t i;
    for (k = 0u; k < ticks; k++) {
        for (i = 0u; i < rx_count; i++) {
            uint8_t *rec = &rx[i * FW_HOST_FRAME_BYTES];
            const uint16_t id = fw_ld_u16(rec);
            const uint8_t len = (rec[2] <= FW_CAN_MAX_DLEN) ? rec[2] : (uint8_t)FW_CAN_MAX_DLEN;
            if (len >= 2u) {
                fw_e2e_protect(id, &rec[3], len, (uint8_t)((rec[4] + 1u) & 0x0Fu));
            }
        }
        (void)fw_host_tick(n, d, rx, rx_count, true);
        for (i = 0u; i < d->tx_count * FW_HOST_FRAME_BYTES; i++) {
            sum = sum * 31u + d->tx[i];
        }
    }
    return sum;
}

int64_t fw_host_ssat(int64_t x, unsigned bits)
{
    return fw_ssat(x, bits);
}

int64_t fw_host_div_round(int64_t a, int64_t b)
{
    return fw_div_round(a, b);
}

int64_t fw_host_rshift_round(int64_t x, unsigned n)
{
    return fw_rshift_round(x, n);
}
