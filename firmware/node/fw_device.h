/* The node behind an SLCAN device over a byte stream: what a port with a UART or a socket feeds
 * (firmware/port/host, firmware/port/mps2-an500). The device's frames go to the node, the node's
 * frames out through the device, and the node sends only while the host has the channel open. */
#ifndef FW_DEVICE_H
#define FW_DEVICE_H

#include <stddef.h>
#include <stdint.h>

#include "fw_node.h"
#include "fw_slcan.h"

typedef struct {
    fw_slcan slcan;
    fw_node node;
    double now; /* the arrival time of the bytes being fed */
    fw_slcan_write_fn write;
    void *write_ctx;
} fw_device;

/* 0, or -1 as fw_node_init; the bytes the device answers with go to write(write_ctx, ...). */
int fw_device_init(fw_device *d, const fw_node_params *p, const fw_scenario *sc, fw_slcan_write_fn write,
                   void *write_ctx);
/* Bytes from the host that arrived at `now` (s), in order. */
void fw_device_feed(fw_device *d, const uint8_t *bytes, size_t n, double now);

#endif /* FW_DEVICE_H */
