/**
 * @file fw_le.h
 * @brief Little-endian loads and stores of the byte images (calibration, NVM, XCP packets),
 * written byte by byte so that they hold on any MCU byte order.
 */
#ifndef FW_LE_H
#define FW_LE_H

#include <stdint.h>

static inline uint8_t fw_ld_u8(const uint8_t *b)
{
    return b[0];
}

static inline uint16_t fw_ld_u16(const uint8_t *b)
{
    return (uint16_t)((uint16_t)b[0] | (uint16_t)((uint16_t)b[1] << 8));
}

static inline uint32_t fw_ld_u32(const uint8_t *b)
{
    return (uint32_t)b[0] | ((uint32_t)b[1] << 8) | ((uint32_t)b[2] << 16) |
           ((uint32_t)b[3] << 24);
}

static inline int16_t fw_ld_i16(const uint8_t *b)
{
    const uint16_t u = fw_ld_u16(b);
    return (int16_t)((u & 0x8000u) ? (int32_t)u - 65536 : (int32_t)u);
}

static inline int32_t fw_ld_i32(const uint8_t *b)
{
    const uint32_t u = fw_ld_u32(b);
    return (u & 0x80000000u) ? (int32_t)(u - 0x80000000u) - 2147483647 - 1 : (int32_t)u;
}

static inline void fw_st_u8(uint8_t *b, uint8_t v)
{
    b[0] = v;
}

static inline void fw_st_u16(uint8_t *b, uint16_t v)
{
    b[0] = (uint8_t)(v & 0xFFu);
    b[1] = (uint8_t)(v >> 8);
}

static inline void fw_st_u32(uint8_t *b, uint32_t v)
{
    b[0] = (uint8_t)(v & 0xFFu);
    b[1] = (uint8_t)((v >> 8) & 0xFFu);
    b[2] = (uint8_t)((v >> 16) & 0xFFu);
    b[3] = (uint8_t)(v >> 24);
}

static inline void fw_st_i16(uint8_t *b, int16_t v)
{
    fw_st_u16(b, (uint16_t)v);
}

static inline void fw_st_i32(uint8_t *b, int32_t v)
{
    fw_st_u32(b, (uint32_t)v);
}

#endif /* FW_LE_H */
