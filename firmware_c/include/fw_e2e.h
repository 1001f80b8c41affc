/**
 * @file fw_e2e.h
 * @brief E2E protection of the cyclic frames: CRC-8 SAE J1850 over the data id and bytes
 * 1..DLC-1 in byte 0, a 4-bit alive counter in the low nibble of byte 1 (firmware_model/e2e.py).
 */
#ifndef FW_E2E_H
#define FW_E2E_H

#include <stdbool.h>
#include <stdint.h>

#define FW_CRC8_POLY (0x1Du)
#define FW_CRC8_INIT (0xFFu)
#define FW_CRC8_XOROUT (0xFFu)

/** CRC-8 SAE J1850 over [data_id & 0xFF, data_id >> 8] + data[1..len-1]; len >= 1. */
uint8_t fw_crc8(uint16_t data_id, const uint8_t *data, uint8_t len);

/** Write the alive counter (low nibble of byte 1, high nibble kept), then the CRC in byte 0. */
void fw_e2e_protect(uint16_t data_id, uint8_t *data, uint8_t len, uint8_t counter);

#endif /* FW_E2E_H */
