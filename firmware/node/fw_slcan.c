/* An SLCAN (Lawicel) device over a byte stream (see fw_slcan.h). */
#include "fw_slcan.h"

#include <string.h>

static const char *const REFUSAL_NAMES[FW_SLCAN_REFUSALS] = {
    "junk", "overlong", "bad_length", "bad_hex", "closed", "unknown_command",
};

static const char HEX[] = "0123456789ABCDEF";

const char *fw_slcan_refusal_name(int32_t reason)
{
    return reason >= 0 && reason < FW_SLCAN_REFUSALS ? REFUSAL_NAMES[reason] : "?";
}

size_t fw_slcan_size(void)
{
    return sizeof(fw_slcan);
}

void fw_slcan_init(fw_slcan *s, fw_slcan_write_fn write, fw_slcan_frame_fn on_frame, void *ctx)
{
    memset(s, 0, sizeof *s);
    s->write = write;
    s->on_frame = on_frame;
    s->ctx = ctx;
}

int fw_slcan_sending(const fw_slcan *s)
{
    return s->open && !s->listen_only;
}

static void reply(fw_slcan *s, char c)
{
    const uint8_t b = (uint8_t)c;
    s->write(s->ctx, &b, 1);
}

static void answer(fw_slcan *s, const char *text)
{
    s->write(s->ctx, (const uint8_t *)text, strlen(text));
}

static void refuse(fw_slcan *s, fw_slcan_refusal why)
{
    s->refused[why]++;
    reply(s, '\a');
}

static int hexval(char c)
{
    if (c >= '0' && c <= '9')
        return c - '0';
    if (c >= 'A' && c <= 'F')
        return c - 'A' + 10;
    if (c >= 'a' && c <= 'f')
        return c - 'a' + 10;
    return -1;
}

/* n hex digits from p into *out; 0 when one is not a digit. */
static int hex_number(const char *p, size_t n, uint32_t *out)
{
    uint32_t v = 0;
    for (size_t i = 0; i < n; i++) {
        int d = hexval(p[i]);
        if (d < 0)
            return 0;
        v = (v << 4) | (uint32_t)d;
    }
    *out = v;
    return 1;
}

/* A frame line (t, T, r, R): the refusal, or FW_SLCAN_REFUSALS for a good frame in *f. */
static fw_slcan_refusal parse_frame(const char *line, size_t len, fw_can_frame *f)
{
    memset(f, 0, sizeof *f);
    f->extended = line[0] == 'T' || line[0] == 'R';
    f->remote = line[0] == 'r' || line[0] == 'R';
    size_t idlen = f->extended ? 8u : 3u;
    if (len < 1 + idlen + 1)
        return FW_SLCAN_BAD_LENGTH;
    uint32_t id, dlc;
    if (!hex_number(line + 1, idlen, &id) || !hex_number(line + 1 + idlen, 1, &dlc) || dlc > 8u)
        return FW_SLCAN_BAD_HEX;
    if ((f->extended && id > 0x1FFFFFFFu) || (!f->extended && id > 0x7FFu))
        return FW_SLCAN_BAD_HEX;
    size_t want = 1 + idlen + 1 + (f->remote ? 0u : 2u * dlc);
    if (len != want)
        return FW_SLCAN_BAD_LENGTH;
    f->id = id;
    f->dlc = (uint8_t)dlc;
    for (uint32_t i = 0; !f->remote && i < dlc; i++) {
        uint32_t byte;
        if (!hex_number(line + 2 + idlen + 2 * i, 2, &byte))
            return FW_SLCAN_BAD_HEX;
        f->data[i] = (uint8_t)byte;
    }
    return FW_SLCAN_REFUSALS;
}

/* Whether a command line with argument `arg` of `n` characters is well formed. */
static int digits(const char *arg, size_t n, size_t want, int hex)
{
    if (n != want)
        return 0;
    for (size_t i = 0; i < n; i++)
        if (hex ? hexval(arg[i]) < 0 : (arg[i] < '0' || arg[i] > '9'))
            return 0;
    return 1;
}

static void command(fw_slcan *s, const char *line, size_t len)
{
    const char *arg = line + 1;
    size_t n = len - 1;
    switch (line[0]) {
    case 'C':
        if (n != 0)
            break;
        s->open = 0;
        s->listen_only = 0;
        s->commands++;
        reply(s, '\r');
        return;
    case 'O':
    case 'L':
        if (n != 0)
            break;
        s->open = 1;
        s->listen_only = line[0] == 'L';
        s->commands++;
        reply(s, '\r');
        return;
    case 'S': /* S0..S8: 10 kbit/s .. 1 Mbit/s; the bus here has no bit rate, but a host sets one */
        if (s->open || !digits(arg, n, 1, 0) || arg[0] > '8')
            break;
        s->commands++;
        reply(s, '\r');
        return;
    case 's':
        if (s->open || !digits(arg, n, 4, 1))
            break;
        s->commands++;
        reply(s, '\r');
        return;
    case 'V': /* hardware and software version */
        if (n != 0)
            break;
        s->commands++;
        answer(s, "V0101\r");
        return;
    case 'v':
        if (n != 0)
            break;
        s->commands++;
        answer(s, "v0101\r");
        return;
    case 'N': /* serial number */
        if (n != 0)
            break;
        s->commands++;
        answer(s, "NHIL0\r");
        return;
    case 'F': /* status flags: no error */
        if (n != 0)
            break;
        s->commands++;
        answer(s, "F00\r");
        return;
    case 'Z': /* time stamps off/on: none are sent either way */
    case 'Q': /* auto-startup */
    case 'W': /* filter mode */
        if (!digits(arg, n, 1, 0))
            break;
        s->commands++;
        reply(s, '\r');
        return;
    case 'M': /* acceptance code and mask: everything is accepted */
    case 'm':
        if (!digits(arg, n, 8, 1))
            break;
        s->commands++;
        reply(s, '\r');
        return;
    case 'X': /* auto poll */
        if (!digits(arg, n, 1, 0))
            break;
        s->commands++;
        reply(s, '\r');
        return;
    default:
        break;
    }
    refuse(s, FW_SLCAN_UNKNOWN_COMMAND);
}

static void end_line(fw_slcan *s)
{
    const char *line = s->line;
    size_t len = s->len;
    s->lines++;
    if (s->junk) {
        refuse(s, FW_SLCAN_JUNK);
    } else if (s->overlong) {
        refuse(s, FW_SLCAN_OVERLONG);
    } else if (len == 0) {
        s->commands++;
        reply(s, '\r');
    } else if (line[0] == 't' || line[0] == 'T' || line[0] == 'r' || line[0] == 'R') {
        fw_can_frame f;
        fw_slcan_refusal why = parse_frame(line, len, &f);
        if (why != FW_SLCAN_REFUSALS) {
            refuse(s, why);
        } else if (!s->open) {
            refuse(s, FW_SLCAN_CLOSED); /* Lawicel: no frames while the channel is closed */
        } else {
            s->frames_in++;
            s->on_frame(s->ctx, &f);
        }
    } else {
        command(s, line, len);
    }
    s->len = 0;
    s->junk = 0;
    s->overlong = 0;
}

void fw_slcan_feed(fw_slcan *s, uint8_t byte)
{
    if (byte == '\r') {
        end_line(s);
        return;
    }
    if (byte == '\n')
        return; /* a CRLF host: the CR ended the line */
    if (byte < 0x20u || byte > 0x7Eu) {
        s->junk = 1; /* the whole line is refused at its CR; the next one starts clean */
        return;
    }
    if (s->len >= FW_SLCAN_LINE_MAX) {
        s->overlong = 1; /* bounded: the rest of the line is dropped, the CR resynchronises */
        return;
    }
    s->line[s->len++] = (char)byte;
}

void fw_slcan_feed_bytes(fw_slcan *s, const uint8_t *bytes, size_t n)
{
    for (size_t i = 0; i < n; i++)
        fw_slcan_feed(s, bytes[i]);
}

size_t fw_slcan_format(const fw_can_frame *frame, char *out)
{
    size_t n = 0;
    int idlen = frame->extended ? 8 : 3;
    uint8_t dlc = frame->dlc > 8u ? 8u : frame->dlc;
    out[n++] = frame->remote ? (frame->extended ? 'R' : 'r') : (frame->extended ? 'T' : 't');
    for (int i = idlen - 1; i >= 0; i--)
        out[n++] = HEX[(frame->id >> (4 * i)) & 0xFu];
    out[n++] = HEX[dlc];
    for (uint8_t i = 0; !frame->remote && i < dlc; i++) {
        out[n++] = HEX[frame->data[i] >> 4];
        out[n++] = HEX[frame->data[i] & 0xFu];
    }
    out[n++] = '\r';
    return n;
}

void fw_slcan_send(fw_slcan *s, const fw_can_frame *frame)
{
    if (!fw_slcan_sending(s)) {
        s->frames_dropped++;
        return;
    }
    char text[FW_SLCAN_FRAME_TEXT_MAX];
    size_t n = fw_slcan_format(frame, text);
    s->write(s->ctx, (const uint8_t *)text, n);
    s->frames_out++;
}

uint32_t fw_slcan_refused_count(const fw_slcan *s, int32_t reason)
{
    return reason >= 0 && reason < FW_SLCAN_REFUSALS ? s->refused[reason] : 0u;
}

uint32_t fw_slcan_refused_total(const fw_slcan *s)
{
    uint32_t total = 0;
    for (int i = 0; i < FW_SLCAN_REFUSALS; i++)
        total += s->refused[i];
    return total;
}
