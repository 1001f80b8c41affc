/**
 * @file semihost.c
 * @brief ARM semihosting calls (semihost.h).
 */
#include "semihost.h"

#define SYS_OPEN (0x01u)
#define SYS_CLOSE (0x02u)
#define SYS_WRITE0 (0x04u)
#define SYS_WRITE (0x05u)
#define SYS_READ (0x06u)
#define SYS_FLEN (0x0Cu)
#define SYS_RENAME (0x0Fu)
#define SYS_GET_CMDLINE (0x15u)
#define SYS_EXIT (0x18u)
#define MODE_RB (1u)
#define MODE_WB (5u)
#define ADP_STOPPED_RUNTIME_ERROR (0x20023u)
#define PATH_MAX_CHARS (240u)

static int32_t call(uint32_t op, const void *arg)
{
    register uint32_t r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return (int32_t)r0;
}

static uint32_t length_of(const char *s)
{
    uint32_t n = 0u;
    while (s[n] != '\0') {
        n++;
    }
    return n;
}

static int32_t open_file(const char *path, uint32_t mode)
{
    const uint32_t block[3] = {(uint32_t)path, mode, length_of(path)};
    return call(SYS_OPEN, block);
}

static void close_file(int32_t handle)
{
    const uint32_t block[1] = {(uint32_t)handle};
    (void)call(SYS_CLOSE, block);
}

bool semihost_cmdline(char *buf, uint32_t capacity)
{
    uint32_t block[2] = {(uint32_t)buf, capacity};
    if (capacity == 0u || call(SYS_GET_CMDLINE, block) != 0) {
        return false;
    }
    buf[(block[1] < capacity) ? block[1] : capacity - 1u] = '\0';
    return true;
}

uint32_t semihost_read_file(const char *path, uint8_t *dst, uint32_t capacity)
{
    const int32_t handle = open_file(path, MODE_RB);
    int32_t length;
    uint32_t block[3];
    if (handle < 0) {
        return 0u;
    }
    block[0] = (uint32_t)handle;
    length = call(SYS_FLEN, block);
    if (length <= 0) {
        close_file(handle);
        return 0u;
    }
    if ((uint32_t)length < capacity) {
        capacity = (uint32_t)length;
    }
    block[1] = (uint32_t)dst;
    block[2] = capacity;
    length = call(SYS_READ, block); /* the bytes NOT read */
    close_file(handle);
    return (length >= 0 && (uint32_t)length <= capacity) ? capacity - (uint32_t)length : 0u;
}

bool semihost_write_file(const char *path, const uint8_t *src, uint32_t length)
{
    char tmp[PATH_MAX_CHARS + 5u];
    const uint32_t n = length_of(path);
    uint32_t block[4];
    int32_t handle;
    int32_t left;
    uint32_t i;
    if (n > PATH_MAX_CHARS) {
        return false;
    }
    for (i = 0u; i < n; i++) {
        tmp[i] = path[i];
    }
    tmp[n] = '.';
    tmp[n + 1u] = 't';
    tmp[n + 2u] = 'm';
    tmp[n + 3u] = 'p';
    tmp[n + 4u] = '\0';
    handle = open_file(tmp, MODE_WB);
    if (handle < 0) {
        return false;
    }
    block[0] = (uint32_t)handle;
    block[1] = (uint32_t)src;
    block[2] = length;
    left = call(SYS_WRITE, block); /* the bytes NOT written */
    close_file(handle);
    if (left != 0) {
        return false;
    }
    block[0] = (uint32_t)tmp;
    block[1] = n + 4u;
    block[2] = (uint32_t)path;
    block[3] = n;
    return call(SYS_RENAME, block) == 0;
}

void semihost_write0(const char *text)
{
    (void)call(SYS_WRITE0, text);
}

void semihost_fail(void)
{
    for (;;) {
        (void)call(SYS_EXIT, (const void *)ADP_STOPPED_RUNTIME_ERROR);
    }
}
