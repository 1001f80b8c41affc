/**
 * @file fw_slcan.c
 * @brief The Lawicel (slcan) line protocol, the node's side (fw_slcan.h).
 */
#include "fw_slcan.h"

#define CR ((uint8_t)'\r')
#define BEL ((uint8_t)0x07u)

static const char hex_digits[] = "0123456789ABCDEF";

void fw_slcan_init(fw_slcan_t *s)
{
    uint32_t i;
    s->len = 0u;
    s->too_long = false;
    s->open = false;
    s->listen_only = false;
    s->frames_in = 0u;
    s->frames_out = 0u;
    s->tx_closed = 0u;
    s->refused = 0u;
    for (i = 0u; i < FW_SLCAN_DROP_KINDS; i++) {
        s->dropped[i] = 0u;
    }
}

/** The value of one hex digit (either case), or -1. */
static int hex_value(char c)
{
    if (c >= '0' && c <= '9') {
        return c - '0';
    }
    if (c >= 'A' && c <= 'F') {
        return c - 'A' + 10;
    }
    if (c >= 'a' && c <= 'f') {
        return c - 'a' + 10;
    }
    return -1;
}

/** `n` hex digits from `p` as a number, or -1 if one is not a hex digit. */
static int32_t hex_number(const char *p, uint32_t n)
{
    int32_t v = 0;
    uint32_t i;
    for (i = 0u; i < n; i++) {
        const int d = hex_value(p[i]);
        if (d < 0) {
            return -1;
        }
        v = v * 16 + d;
    }
    return v;
}

/** A "tIIIL.." line as a frame; false if it is not a well-formed classic data frame. */
static bool parse_frame(const char *line, uint32_t len, fw_can_frame_t *frame)
{
    int32_t id;
    int dlc;
    uint32_t i;
    if (len < 5u) {
        return false;
    }
    id = hex_number(&line[1], 3u);
    dlc = hex_value(line[4]);
    if (id < 0 || id > 0x7FF || dlc < 0 || dlc > 8 || len != 5u + 2u * (uint32_t)dlc) {
        return false;
    }
    frame->id = (uint16_t)id;
    frame->len = (uint8_t)dlc;
    for (i = 0u; i < FW_CAN_MAX_DLEN; i++) {
        frame->data[i] = 0u;
    }
    for (i = 0u; i < (uint32_t)dlc; i++) {
        const int32_t b = hex_number(&line[5u + 2u * i], 2u);
        if (b < 0) {
            return false;
        }
        frame->data[i] = (uint8_t)b;
    }
    return true;
}

static uint8_t put_ok(uint8_t *reply)
{
    reply[0] = CR;
    return 1u;
}

static uint8_t put_refused(fw_slcan_t *s, uint8_t *reply)
{
    s->refused++;
    reply[0] = BEL;
    return 1u;
}

static uint8_t put_text(uint8_t *reply, const char *text)
{
    uint8_t n = 0u;
    while (text[n] != '\0' && n < FW_SLCAN_REPLY_MAX - 1u) {
        reply[n] = (uint8_t)text[n];
        n++;
    }
    reply[n] = CR;
    return (uint8_t)(n + 1u);
}

/** A frame line of a kind the node does not take: answered as sent, counted. */
static uint8_t drop_frame(fw_slcan_t *s, uint32_t kind, uint8_t *reply, bool extended)
{
    if (!s->open || s->listen_only) {
        return put_refused(s, reply);
    }
    s->dropped[kind]++;
    reply[0] = extended ? (uint8_t)'Z' : (uint8_t)'z';
    reply[1] = CR;
    return 2u;
}

/** Answer one complete line; true (and `frame`) for a data frame the node takes. */
static bool take_line(fw_slcan_t *s, fw_can_frame_t *frame, uint8_t *reply, uint8_t *reply_len)
{
    const char *line = s->line;
    const uint32_t len = s->len;
    *reply_len = 0u;
    if (s->too_long) { /* a CAN FD payload, or garbage: the whole line is dropped */
        const bool fd = line[0] == 'd' || line[0] == 'D' || line[0] == 'b' || line[0] == 'B';
        *reply_len = drop_frame(s, fd ? FW_SLCAN_DROP_FD : FW_SLCAN_DROP_MALFORMED, reply, false);
        return false;
    }
    if (len == 0u) {
        return false; /* a bare CR clears a partial command: nothing to answer */
    }
    switch (line[0]) {
    case 't':
        if (!s->open || s->listen_only) {
            s->dropped[FW_SLCAN_DROP_CLOSED]++;
            *reply_len = put_refused(s, reply);
            return false;
        }
        if (!parse_frame(line, len, frame)) {
            *reply_len = drop_frame(s, FW_SLCAN_DROP_MALFORMED, reply, false);
            return false;
        }
        s->frames_in++;
        reply[0] = (uint8_t)'z';
        reply[1] = CR;
        *reply_len = 2u;
        return true;
    case 'T':
        *reply_len = drop_frame(s, FW_SLCAN_DROP_EXTENDED, reply, true);
        return false;
    case 'r':
    case 'R':
        *reply_len = drop_frame(s, FW_SLCAN_DROP_REMOTE, reply, line[0] == 'R');
        return false;
    case 'd':
    case 'D':
    case 'b':
    case 'B':
        *reply_len = drop_frame(s, FW_SLCAN_DROP_FD, reply, false);
        return false;
    case 'O': /* also when open: a PC that went away without 'C' may open it again */
    case 'L':
        s->open = true;
        s->listen_only = line[0] == 'L';
        *reply_len = put_ok(reply);
        return false;
    case 'C':
        s->open = false;
        s->listen_only = false;
        *reply_len = put_ok(reply);
        return false;
    case 'S':
    case 's':
    case 'M':
    case 'm':
        *reply_len = s->open ? put_refused(s, reply) : put_ok(reply);
        return false;
    case 'X':
    case 'Q':
        *reply_len = put_ok(reply);
        return false;
    case 'Z': /* timestamps: only "off" (this line stamps nothing) */
        *reply_len = (len == 2u && line[1] == '0') ? put_ok(reply) : put_refused(s, reply);
        return false;
    case 'V':
        *reply_len = put_text(reply, "V0101");
        return false;
    case 'N':
        *reply_len = put_text(reply, "NPB01");
        return false;
    case 'F':
        *reply_len = put_text(reply, "F00");
        return false;
    default: /* Y (a CAN FD data rate) and anything unknown */
        *reply_len = put_refused(s, reply);
        return false;
    }
}

bool fw_slcan_feed(fw_slcan_t *s, uint8_t byte, fw_can_frame_t *frame, uint8_t *reply,
                   uint8_t *reply_len)
{
    bool taken;
    *reply_len = 0u;
    if (byte != CR) {
        if (s->len < FW_SLCAN_LINE_MAX) {
            s->line[s->len] = (char)byte;
            s->len++;
        } else {
            s->too_long = true; /* keep the first characters: they name the kind */
        }
        return false;
    }
    taken = take_line(s, frame, reply, reply_len);
    s->len = 0u;
    s->too_long = false;
    return taken;
}

uint8_t fw_slcan_encode(fw_slcan_t *s, const fw_can_frame_t *frame, uint8_t *out)
{
    uint32_t i;
    uint32_t n = 0u;
    if (!s->open || frame->len > FW_CAN_MAX_DLEN || frame->id > 0x7FFu) {
        s->tx_closed++;
        return 0u;
    }
    out[n++] = (uint8_t)'t';
    out[n++] = (uint8_t)hex_digits[(frame->id >> 8) & 0xFu];
    out[n++] = (uint8_t)hex_digits[(frame->id >> 4) & 0xFu];
    out[n++] = (uint8_t)hex_digits[frame->id & 0xFu];
    out[n++] = (uint8_t)hex_digits[frame->len];
    for (i = 0u; i < frame->len; i++) {
        out[n++] = (uint8_t)hex_digits[frame->data[i] >> 4];
        out[n++] = (uint8_t)hex_digits[frame->data[i] & 0xFu];
    }
    out[n++] = CR;
    s->frames_out++;
    return (uint8_t)n;
}
