/* An SLCAN (Lawicel) device over a byte stream: what python-can's `slcan` interface, slcand or
 * any serial CAN tool talks to (a UART on a board, a TCP socket on the host).
 *
 * Byte in, bytes out, nothing else: fw_slcan_feed takes the host's bytes one at a time (from a
 * UART interrupt or a socket read) and calls back with each frame line it accepted; replies and
 * frames leave through the write function. No OS call, no heap, no clock.
 *
 * Host lines, each ended by CR ('\r'; a LF is ignored, so CRLF hosts work):
 *   ""            nothing (python-can sends it to flush the line): answered CR
 *   C             close the channel                                  CR
 *   O, L          open it (L: listen only: frames in, none out)      CR
 *   Sn, sxxyy     bit rate (n 0..8; BTR registers), channel closed   CR (BEL while open)
 *   V, v, N, F, Zn, Mxxxxxxxx, mxxxxxxxx, X, Wn, Q   version, serial number, status, options: answered
 *   tIIIL<hex>    standard frame, L = 0..8 data bytes                 nothing (see below)
 *   TIIIIIIIIL<hex>, rIIIL, RIIIIIIIIL   extended and remote frames
 * Anything else is refused with BEL ('\a') and counted by reason: junk bytes (a control or
 * non-ASCII byte in the line), an over-long line, a frame whose length does not match its DLC,
 * a bad hex digit or DLC, a frame while the channel is closed, an unknown command. A refused
 * line never reaches the node, and the next line is parsed afresh (the CR is the resync point).
 *
 * Accepted frames are not acknowledged with "z\r": python-can never waits for it, and on a UART
 * every byte costs the loop time. Outgoing frames are "tIIIL<hex>\r" (upper-case hex), sent only
 * while the channel is open and not listen-only.
 */
#ifndef FW_SLCAN_H
#define FW_SLCAN_H

#include <stddef.h>
#include <stdint.h>

/* The longest valid line: "T" + 8 id digits + DLC + 16 data digits = 26 characters. */
#define FW_SLCAN_LINE_MAX 26
/* What fw_slcan_format writes at most: a standard or extended frame line and its CR. */
#define FW_SLCAN_FRAME_TEXT_MAX (FW_SLCAN_LINE_MAX + 1)

typedef struct {
    uint32_t id;
    int32_t extended;
    int32_t remote;
    uint8_t dlc;
    uint8_t data[8];
} fw_can_frame;

typedef enum {
    FW_SLCAN_JUNK = 0,         /* a control or non-ASCII byte in the line */
    FW_SLCAN_OVERLONG,         /* more than FW_SLCAN_LINE_MAX characters */
    FW_SLCAN_BAD_LENGTH,       /* a frame line longer or shorter than its DLC says */
    FW_SLCAN_BAD_HEX,          /* an id, DLC or data digit that is not one, or a DLC over 8 */
    FW_SLCAN_CLOSED,           /* a frame while the channel is closed */
    FW_SLCAN_UNKNOWN_COMMAND,  /* a command the device does not know, or not now (S while open) */
    FW_SLCAN_REFUSALS
} fw_slcan_refusal;

/* Reason names for a summary: "junk", "overlong", "bad_length", "bad_hex", "closed", "unknown_command". */
const char *fw_slcan_refusal_name(int32_t reason);

typedef void (*fw_slcan_write_fn)(void *ctx, const uint8_t *bytes, size_t n);
typedef void (*fw_slcan_frame_fn)(void *ctx, const fw_can_frame *frame);

typedef struct {
    fw_slcan_write_fn write;
    fw_slcan_frame_fn on_frame;
    void *ctx;
    char line[FW_SLCAN_LINE_MAX];
    size_t len;
    int32_t junk;     /* this line had a junk byte */
    int32_t overlong; /* this line ran past FW_SLCAN_LINE_MAX */
    int32_t open;     /* O or L received (and no C since) */
    int32_t listen_only;
    uint32_t lines;      /* lines ended (CR), refused ones included */
    uint32_t commands;   /* command lines answered CR (the empty line included) */
    uint32_t frames_in;  /* frame lines accepted and passed on */
    uint32_t frames_out; /* frame lines written */
    uint32_t frames_dropped; /* outgoing frames while closed or listen-only */
    uint32_t refused[FW_SLCAN_REFUSALS];
} fw_slcan;

void fw_slcan_init(fw_slcan *s, fw_slcan_write_fn write, fw_slcan_frame_fn on_frame, void *ctx);
/* One byte from the host. */
void fw_slcan_feed(fw_slcan *s, uint8_t byte);
/* Many bytes from the host, in order (fw_slcan_feed for each). */
void fw_slcan_feed_bytes(fw_slcan *s, const uint8_t *bytes, size_t n);
/* Whether frames may go out (channel open, not listen-only). */
int fw_slcan_sending(const fw_slcan *s);
/* A frame out to the host (dropped and counted while not sending). */
void fw_slcan_send(fw_slcan *s, const fw_can_frame *frame);
/* The frame's line with its CR into out (at least FW_SLCAN_FRAME_TEXT_MAX bytes); its length. */
size_t fw_slcan_format(const fw_can_frame *frame, char *out);
/* Refused lines for one reason (fw_slcan_refusal), and in all. */
uint32_t fw_slcan_refused_count(const fw_slcan *s, int32_t reason);
uint32_t fw_slcan_refused_total(const fw_slcan *s);

size_t fw_slcan_size(void);

#endif /* FW_SLCAN_H */
