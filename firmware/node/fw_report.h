/* The node's summary line, and the small text builder it is written with: no printf, no heap,
 * so the host program and a board print the same line from the same code (the board through
 * semihosting, where newlib's printf would pull in its allocator). */
#ifndef FW_REPORT_H
#define FW_REPORT_H

#include <stddef.h>
#include <stdint.h>

#include "fw_node.h"
#include "fw_slcan.h"

/* Text into a fixed buffer, always NUL-terminated; what does not fit is cut (len stops at cap-1). */
typedef struct {
    char *buf;
    size_t cap;
    size_t len;
} fw_text;

void fw_text_init(fw_text *t, char *buf, size_t cap);
void fw_text_str(fw_text *t, const char *s);
void fw_text_u32(fw_text *t, uint32_t v);
/* v / 10^decimals with that many decimals (v >= 0), e.g. fw_text_fixed(t, 1234, 1) -> "123.4". */
void fw_text_fixed(fw_text *t, uint32_t v, uint32_t decimals);

/* "PROG: SCENARIO (CONTROLLER, MODE): frames received ... ; end: HOW" without a newline: what the
 * node and its SLCAN device counted (docs/firmware.md, "The firmware's summary line"); s NULL:
 * the node has no SLCAN device (a CAN bus), its part is left out. */
void fw_report(fw_text *t, const char *prog, const char *scenario, int32_t lockstep, const fw_node *nd,
               const fw_slcan *s, const char *how);

#endif /* FW_REPORT_H */
