/**
 * @file fw_e2e.c
 * @brief CRC-8 SAE J1850 (0x1D, init 0xFF, xorout 0xFF) by a 256-byte table in flash.
 */
#include "fw_e2e.h"

#include <string.h>

/* firmware_model/e2e.py's CRC8_TABLE (tests/firmware_c/test_firmware_c.py holds them equal) */
static const uint8_t fw_crc8_table[256] = {
    0x00u, 0x1Du, 0x3Au, 0x27u, 0x74u, 0x69u, 0x4Eu, 0x53u, 0xE8u, 0xF5u, 0xD2u, 0xCFu, 0x9Cu,
    0x81u, 0xA6u, 0xBBu, 0xCDu, 0xD0u, 0xF7u, 0xEAu, 0xB9u, 0xA4u, 0x83u, 0x9Eu, 0x25u, 0x38u,
    0x1Fu, 0x02u, 0x51u, 0x4Cu, 0x6Bu, 0x76u, 0x87u, 0x9Au, 0xBDu, 0xA0u, 0xF3u, 0xEEu, 0xC9u,
    0xD4u, 0x6Fu, 0x72u, 0x55u, 0x48u, 0x1Bu, 0x06u, 0x21u, 0x3Cu, 0x4Au, 0x57u, 0x70u, 0x6Du,
    0x3Eu, 0x23u, 0x04u, 0x19u, 0xA2u, 0xBFu, 0x98u, 0x85u, 0xD6u, 0xCBu, 0xECu, 0xF1u, 0x13u,
    0x0Eu, 0x29u, 0x34u, 0x67u, 0x7Au, 0x5Du, 0x40u, 0xFBu, 0xE6u, 0xC1u, 0xDCu, 0x8Fu, 0x92u,
    0xB5u, 0xA8u, 0xDEu, 0xC3u, 0xE4u, 0xF9u, 0xAAu, 0xB7u, 0x90u, 0x8Du, 0x36u, 0x2Bu, 0x0Cu,
    0x11u, 0x42u, 0x5Fu, 0x78u, 0x65u, 0x94u, 0x89u, 0xAEu, 0xB3u, 0xE0u, 0xFDu, 0xDAu, 0xC7u,
    0x7Cu, 0x61u, 0x46u, 0x5Bu, 0x08u, 0x15u, 0x32u, 0x2Fu, 0x59u, 0x44u, 0x63u, 0x7Eu, 0x2Du,
    0x30u, 0x17u, 0x0Au, 0xB1u, 0xACu, 0x8Bu, 0x96u, 0xC5u, 0xD8u, 0xFFu, 0xE2u, 0x26u, 0x3Bu,
    0x1Cu, 0x01u, 0x52u, 0x4Fu, 0x68u, 0x75u, 0xCEu, 0xD3u, 0xF4u, 0xE9u, 0xBAu, 0xA7u, 0x80u,
    0x9Du, 0xEBu, 0xF6u, 0xD1u, 0xCCu, 0x9Fu, 0x82u, 0xA5u, 0xB8u, 0x03u, 0x1Eu, 0x39u, 0x24u,
    0x77u, 0x6Au, 0x4Du, 0x50u, 0xA1u, 0xBCu, 0x9Bu, 0x86u, 0xD5u, 0xC8u, 0xEFu, 0xF2u, 0x49u,
    0x54u, 0x73u, 0x6Eu, 0x3Du, 0x20u, 0x07u, 0x1Au, 0x6Cu, 0x71u, 0x56u, 0x4Bu, 0x18u, 0x05u,
    0x22u, 0x3Fu, 0x84u, 0x99u, 0xBEu, 0xA3u, 0xF0u, 0xEDu, 0xCAu, 0xD7u, 0x35u, 0x28u, 0x0Fu,
    0x12u, 0x41u, 0x5Cu, 0x7Bu, 0x66u, 0xDDu, 0xC0u, 0xE7u, 0xFAu, 0xA9u, 0xB4u, 0x93u, 0x8Eu,
    0xF8u, 0xE5u, 0xC2u, 0xDFu, 0x8Cu, 0x91u, 0xB6u, 0xABu, 0x10u, 0x0Du, 0x2Au, 0x37u, 0x64u,
    0x79u, 0x5Eu, 0x43u, 0xB2u, 0xAFu, 0x88u, 0x95u, 0xC6u, 0xDBu, 0xFCu, 0xE1u, 0x5Au, 0x47u,
    0x60u, 0x7Du, 0x2Eu, 0x33u, 0x14u, 0x09u, 0x7Fu, 0x62u, 0x45u, 0x58u, 0x0Bu, 0x16u, 0x31u,
    0x2Cu, 0x97u, 0x8Au, 0xADu, 0xB0u, 0xE3u, 0xFEu, 0xD9u, 0xC4u,
};

uint8_t fw_crc8(uint16_t data_id, const uint8_t *data, uint8_t len)
{
    uint8_t crc = fw_crc8_table[FW_CRC8_INIT ^ (uint8_t)(data_id & 0xFFu)];
    uint8_t i;
    crc = fw_crc8_table[crc ^ (uint8_t)(data_id >> 8)];
    for (i = 1u; i < len; i++) {
        crc = fw_crc8_table[crc ^ data[i]];
    }
    return (uint8_t)(crc ^ FW_CRC8_XOROUT);
}

void fw_e2e_protect(uint16_t data_id, uint8_t *data, uint8_t len, uint8_t counter)
{
    data[1] = (uint8_t)((data[1] & 0xF0u) | (counter & 0x0Fu));
    data[0] = fw_crc8(data_id, data, len);
}

void fw_e2e_rx_init(fw_e2e_rx_t *rx, uint16_t data_id, uint8_t length)
{
    memset(rx, 0, sizeof(*rx));
    rx->data_id = data_id;
    rx->length = (length <= FW_E2E_MAX_LEN) ? length : (uint8_t)FW_E2E_MAX_LEN;
    fw_e2e_rx_reset(rx);
}

void fw_e2e_rx_reset(fw_e2e_rx_t *rx)
{
    rx->sync = FW_E2E_SYNC_POWER_ON;
    rx->ref = -1;
    memset(rx->ref_data, 0, sizeof(rx->ref_data));
    rx->since = 0u;
    rx->advance = 0;
    rx->late = 0u;
    rx->ref_now = false;
    rx->first_now = false;
    rx->n_accepted = 0u;
}

void fw_e2e_rx_lost(fw_e2e_rx_t *rx)
{
    rx->sync = FW_E2E_SYNC_NO_DATA;
    rx->ref = -1;
}

void fw_e2e_rx_begin(fw_e2e_rx_t *rx, bool new_period)
{
    if (new_period && rx->since < FW_E2E_COUNTER_AGE_MAX) {
        rx->since++;
    }
    rx->advance = 0;
    rx->late = 0u;
    rx->ref_now = false;
    rx->first_now = false;
    rx->n_accepted = 0u;
}

/** The new reference, not used: the next frame in sequence is the first accepted. */
static void candidate(fw_e2e_rx_t *rx, uint8_t counter, const uint8_t *data)
{
    rx->ref = (int8_t)counter;
    memcpy(rx->ref_data, data, rx->length);
    rx->since = 0u; /* taken as on time: a later frame shows whether it was late */
}

static uint8_t accept(fw_e2e_rx_t *rx, uint8_t counter, const uint8_t *data, int32_t advance,
                      uint8_t late)
{
    if (rx->n_accepted >= FW_E2E_ACCEPT_MAX) {
        return FW_E2E_REJ_COUNTER; /* unreachable: FW_E2E_ACCEPT_MAX is the rule's bound */
    }
    rx->advance = advance;
    rx->late = late;
    rx->sync = FW_E2E_SYNC_OK;
    rx->ref = (int8_t)counter;
    memcpy(rx->ref_data, data, rx->length);
    memcpy(rx->accepted[rx->n_accepted], data, rx->length);
    rx->n_accepted++;
    rx->ref_now = true;
    return FW_E2E_ACCEPTED;
}

/**
 * Scaling and overflow: counters are 4-bit, delta = (c - ref) mod 16 in 0..15; the advance
 * is at most `since` (<= 255) once accepted, so advance + delta <= 270 in an int32.
 */
uint8_t fw_e2e_rx_frame(fw_e2e_rx_t *rx, const uint8_t *data, uint8_t len, uint8_t *voided)
{
    uint8_t c;
    int32_t delta;
    int32_t total;
    *voided = 0u;
    if (len != rx->length) {
        return FW_E2E_REJ_LENGTH;
    }
    if (data[0] != fw_crc8(rx->data_id, data, len)) {
        return FW_E2E_REJ_CRC;
    }
    c = (uint8_t)(data[1] & 0x0Fu);
    if (rx->sync == FW_E2E_SYNC_POWER_ON) {
        rx->first_now = true;
        return accept(rx, c, data, rx->advance, 0u); /* the first after power-on, as it is */
    }
    if (rx->ref < 0) {
        candidate(rx, c, data); /* no data: the new reference, not used */
        return FW_E2E_REJ_COUNTER;
    }
    delta = (int32_t)((uint8_t)(c - (uint8_t)rx->ref) & 0x0Fu);
    if (delta == 0) {
        if (rx->ref_now && memcmp(data, rx->ref_data, rx->length) != 0) {
            *voided = rx->n_accepted; /* two payloads under one counter: none is used */
            rx->n_accepted = 0u;
            rx->ref_now = false;
        }
        return FW_E2E_REJ_COUNTER;
    }
    if (rx->first_now) {
        /* after the first frame, its period's frames in sequence; the newest taken as on time */
        if (delta != 1) {
            return FW_E2E_REJ_COUNTER;
        }
        if (rx->n_accepted == FW_E2E_ACCEPT_MAX) { /* the newest kept: the oldest goes */
            memmove(rx->accepted[0], rx->accepted[1],
                    sizeof(rx->accepted[0]) * (FW_E2E_ACCEPT_MAX - 1u));
            rx->n_accepted--;
            *voided = 1u;
        }
        return accept(rx, c, data, rx->advance, 0u);
    }
    total = rx->advance + delta;
    if (delta > FW_E2E_COUNTER_MAX_DELTA || total > (int32_t)rx->since ||
        total < (int32_t)rx->since - 1) {
        if (rx->sync == FW_E2E_SYNC_NO_DATA) {
            candidate(rx, c, data);
        }
        return FW_E2E_REJ_COUNTER; /* ahead of time, or behind it */
    }
    /* total is since - 1 or since here: the frame is 1 or 0 periods late */
    return accept(rx, c, data, total, (uint8_t)((int32_t)rx->since - total));
}

void fw_e2e_rx_end(fw_e2e_rx_t *rx)
{
    if (rx->n_accepted > 0u) {
        rx->since = rx->late; /* the reference's age from the period it was due in */
    }
}
