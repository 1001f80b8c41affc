/**
 * @file fw_fixedpoint.h
 * @brief The integer primitives every fixed-point operation of the firmware goes through.
 *
 * The C of firmware_model/fixedpoint.py: the Python model defines these helpers to
 * compute exactly what this C computes, and tests/firmware_c/test_firmware_c.py holds the two
 * equal. C99 semantics: `/` truncates toward zero, `%` takes the sign of the dividend.
 *
 * - fw_ssat(): saturate to a signed width, as ARM __SSAT (CMSIS-Core).
 * - fw_div_round(), fw_rshift_round(): round to nearest, half away from zero (C lround),
 *   in integers only, no double rounding.
 *
 * The firmware saturates; it never relies on wrap-around. Signed values are never
 * shifted left (undefined in C for negative values): a left shift by n is written as
 * a multiplication by a power of two, as Python's `<<` on negative ints behaves.
 */
#ifndef FW_FIXEDPOINT_H
#define FW_FIXEDPOINT_H

#include <stdint.h>

#define FW_Q16_ONE ((int32_t)65536)
#define FW_Q30_ONE ((int32_t)1073741824)

/**
 * Saturate x to a signed `bits`-bit integer (1..63), as ARM __SSAT(x, bits).
 * Scaling and overflow: none / saturates to [-2^(bits-1), 2^(bits-1) - 1].
 */
static inline int64_t fw_ssat(int64_t x, unsigned bits)
{
    const int64_t hi = (int64_t)((((uint64_t)1) << (bits - 1u)) - 1u);
    const int64_t lo = -hi - 1;
    return (x > hi) ? hi : ((x < lo) ? lo : x);
}

/** Clamp x to [lo, hi] (lo <= hi). */
static inline int64_t fw_clamp(int64_t x, int64_t lo, int64_t hi)
{
    return (x < lo) ? lo : ((x > hi) ? hi : x);
}

/**
 * a / b rounded to nearest, half away from zero: (a + b/2) / b when a and b have the
 * same sign, else (a - b/2) / b, with C's truncating division. Exact for every pair.
 * Scaling and overflow: the +- b/2 needs one bit of headroom; b != 0.
 */
static inline int64_t fw_div_round(int64_t a, int64_t b)
{
    const int64_t half = b / 2;
    return (((a < 0) == (b < 0)) ? (a + half) : (a - half)) / b;
}

/**
 * Arithmetic right shift by n bits (1..62) rounding to nearest, half away from zero:
 * fw_div_round(x, 2^n). Scaling: divides by 2^n. Overflow: the + h needs one bit of
 * headroom, which every caller has (int64 accumulators below 2^62).
 */
static inline int64_t fw_rshift_round(int64_t x, unsigned n)
{
    const int64_t h = (int64_t)1 << (n - 1u);
    return (x >= 0) ? ((x + h) >> n) : -((h - x) >> n);
}

#endif /* FW_FIXEDPOINT_H */
