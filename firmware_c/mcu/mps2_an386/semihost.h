/**
 * @file semihost.h
 * @brief ARM semihosting: the emulator's host files and its exit, from the firmware.
 *
 * QEMU (`-semihosting-config enable=on,target=native`) services `bkpt 0xAB`: the board
 * reads its start-up arguments (SYS_GET_CMDLINE), its NVM image from a host file and
 * stores it there, and reports a fault and stops the emulator. On a real board without a
 * debugger attached the same instruction faults: this is the emulated board's only.
 */
#ifndef SEMIHOST_H
#define SEMIHOST_H

#include <stdbool.h>
#include <stdint.h>

/** The start-up arguments, NUL-terminated, into buf; false if there are none. */
bool semihost_cmdline(char *buf, uint32_t capacity);
/** The whole host file `path` into dst (at most capacity bytes); bytes read, 0: none. */
uint32_t semihost_read_file(const char *path, uint8_t *dst, uint32_t capacity);
/** Write `length` bytes to `path` whole: into PATH.tmp, then renamed over PATH. */
bool semihost_write_file(const char *path, const uint8_t *src, uint32_t length);
/** A line on the emulator's standard error. */
void semihost_write0(const char *text);
/** Stop the emulator with a failure status (a fault the firmware cannot go on from). */
void semihost_fail(void) __attribute__((noreturn));

#endif /* SEMIHOST_H */
