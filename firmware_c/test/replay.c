/**
 * @file replay.c
 * @brief Replay harness: the C firmware alone, fed a recorded bench run's inputs, tick by tick.
 *
 * A host program (not firmware): host/bench/replay.py turns a lock-step trace into
 * these lines on stdin and compares what comes back with the frames the trace holds.
 * Built with -fsanitize=address,undefined it runs the whole firmware (node, laws,
 * calibration, XCP handler) under the sanitizers without Python in the process.
 *
 *   P <hex>             boot: the calibration image (FW_CAL_SIZE bytes), fault flags 0
 *   X <hex>             an XCP_MASTER packet  -> "R <hex>" (or "R -": no response)
 *   F <id> <len> <hex>  a frame the node receives this period (id and len in hex)
 *   T                   tick                  -> "O <id> <len> <hex>" per frame sent, then "E"
 *
 * Exit status 0 after the last line; 2 on malformed input or a refused boot set.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fw_host.h"
#include "fw_le.h"
#include "fw_node.h"
#include "fw_xcp.h"

#define MAX_RX (4096u)
#define LINE_MAX_CHARS (1024)

static fw_cal_t cal;
static fw_xcp_t xcp;
static fw_node_t node;
static fw_host_driver_t drv;
static uint8_t rx[MAX_RX * FW_HOST_FRAME_BYTES];

static int hex_nibble(char c)
{
    if (c >= '0' && c <= '9') {
        return c - '0';
    }
    if (c >= 'a' && c <= 'f') {
        return c - 'a' + 10;
    }
    if (c >= 'A' && c <= 'F') {
        return c - 'A' + 10;
    }
    return -1;
}

/** Parse up to `max` bytes of hex at `s` into `out`; the count, or -1 on a bad digit. */
static int parse_hex(const char *s, uint8_t *out, int max)
{
    int n = 0;
    while (s[0] != '\0' && s[0] != '\n' && s[0] != ' ') {
        const int hi = hex_nibble(s[0]);
        const int lo = hex_nibble(s[1]);
        if (hi < 0 || lo < 0 || n >= max) {
            return -1;
        }
        out[n++] = (uint8_t)((hi << 4) | lo);
        s += 2;
    }
    return n;
}

static void print_hex(const uint8_t *data, uint32_t n)
{
    uint32_t i;
    for (i = 0u; i < n; i++) {
        printf("%02x", data[i]);
    }
}

static int fail(const char *why, long line)
{
    fprintf(stderr, "replay: line %ld: %s\n", line, why);
    return 2;
}

int main(void)
{
    char line[LINE_MAX_CHARS];
    uint8_t buf[FW_CAN_MAX_DLEN + 64];
    uint32_t n_rx = 0u;
    long lineno = 0;
    int booted = 0;
    while (fgets(line, (int)sizeof(line), stdin) != NULL) {
        lineno++;
        if (line[0] == 'P') {
            fw_params_t p;
            uint8_t img[FW_CAL_SIZE];
            if (parse_hex(&line[2], img, (int)FW_CAL_SIZE) != (int)FW_CAL_SIZE) {
                return fail("P needs the whole calibration image", lineno);
            }
            fw_params_unpack(&p, img);
            if (fw_cal_init(&cal, &p, 0u).rule != (uint8_t)FW_RULE_NONE ||
                !fw_xcp_init(&xcp, &cal, true, FW_XCP_SEED_DEFAULT, &node.ticks)) {
                return fail("the boot set is refused", lineno);
            }
            fw_host_driver_init(&drv);
            if (fw_node_init(&node, &drv.driver, &cal, &p) >= 0) {
                return fail("the boot set is outside the limits", lineno);
            }
            booted = 1;
        } else if (!booted) {
            return fail("no P line first", lineno);
        } else if (line[0] == 'X') {
            uint8_t resp[FW_XCP_MAX_CTO];
            const int n = parse_hex(&line[2], buf, (int)sizeof(buf));
            uint8_t got;
            if (n < 0) {
                return fail("bad XCP packet", lineno);
            }
            got = fw_xcp_handle(&xcp, buf, (uint8_t)n, resp);
            printf("R ");
            if (got == 0u) {
                printf("-");
            } else {
                print_hex(resp, got);
            }
            printf("\n");
        } else if (line[0] == 'F') {
            unsigned id;
            unsigned len;
            int at = 0;
            uint8_t *rec;
            if (n_rx >= MAX_RX || sscanf(&line[2], "%x %x %n", &id, &len, &at) != 2 || at == 0) {
                return fail("bad frame", lineno);
            }
            rec = &rx[n_rx * FW_HOST_FRAME_BYTES];
            memset(rec, 0, FW_HOST_FRAME_BYTES);
            fw_st_u16(rec, (uint16_t)(id & 0xFFFFu));
            rec[2] = (uint8_t)(len & 0xFFu);
            memset(buf, 0, sizeof(buf));
            if (parse_hex(&line[2 + at], buf, (int)sizeof(buf)) < 0) {
                return fail("bad frame data", lineno);
            }
            memcpy(&rec[3], buf, FW_CAN_MAX_DLEN);
            n_rx++;
        } else if (line[0] == 'T') {
            const uint32_t n_tx = fw_host_tick(&node, &drv, rx, n_rx, true);
            uint32_t i;
            for (i = 0u; i < n_tx; i++) {
                const uint8_t *rec = &drv.tx[i * FW_HOST_FRAME_BYTES];
                printf("O %x %x ", (unsigned)fw_ld_u16(rec), (unsigned)rec[2]);
                print_hex(&rec[3], rec[2]);
                printf("\n");
            }
            printf("E\n");
            n_rx = 0u;
        } else if (line[0] != '\n' && line[0] != '#') {
            return fail("unknown line", lineno);
        }
    }
    return 0;
}
