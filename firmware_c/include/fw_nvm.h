/**
 * @file fw_nvm.h
 * @brief Non-volatile calibration image with a CRC-32 (firmware_model/nvm.py).
 *
 * Layout (little-endian): magic "PNVM" (4), format version 1 (u16), payload length
 * FW_CAL_SIZE (u16), layout id (u32, FW_NVM_LAYOUT_ID), the calibration image, CRC-32
 * (IEEE 802.3, as zlib.crc32) of everything before it. fw_nvm_decode never fails
 * hard: a missing, short, corrupt, foreign or out-of-date image, or one whose set
 * fails validation, gives the defaults, FW_FAULT_NVM and the reason.
 */
#ifndef FW_NVM_H
#define FW_NVM_H

#include <stdbool.h>
#include <stdint.h>

#include "fw_calibration.h"
#include "fw_params.h"

#define FW_NVM_VERSION (1u)
#define FW_NVM_HEADER_SIZE (12u)
#define FW_NVM_IMAGE_SIZE (FW_NVM_HEADER_SIZE + FW_CAL_SIZE + 4u)

/** Why the defaults are in use (nvm.decode's reasons, in its order). */
typedef enum {
    FW_NVM_OK = 0,
    FW_NVM_MISSING = 1,
    FW_NVM_BAD_LENGTH = 2,
    FW_NVM_BAD_MAGIC = 3,
    FW_NVM_BAD_CRC = 4,
    FW_NVM_OTHER_LAYOUT = 5,
    FW_NVM_INVALID_SET = 6
} fw_nvm_reason_t;

typedef struct {
    fw_params_t params;
    uint8_t fault_flags;
    uint8_t reason;           /**< fw_nvm_reason_t */
    fw_rejection_t rejection; /**< why the set was invalid (FW_NVM_INVALID_SET) */
} fw_nvm_load_t;

/** CRC-32/ISO-HDLC, table-driven; `crc` continues a previous result (0 to start). */
uint32_t fw_crc32(const uint8_t *data, uint32_t length, uint32_t crc);

/** The NVM image of `values` (FW_NVM_IMAGE_SIZE bytes). */
void fw_nvm_encode(uint8_t out[FW_NVM_IMAGE_SIZE], const fw_params_t *values);

/** Decode `length` bytes at `data` (NULL: no image exists). */
void fw_nvm_decode(fw_nvm_load_t *load, const uint8_t *data, uint32_t length);

#endif /* FW_NVM_H */
