/* The node behind an SLCAN device (fw_device.h). */
#include "fw_device.h"

#include <string.h>

/* fw_slcan's frame callback: a frame from the host goes to the node. */
static void device_frame(void *ctx, const fw_can_frame *f)
{
    fw_device *d = ctx;
    /* A frame comes only while the channel is open; an "O" earlier in this batch opened it. */
    fw_node_set_sending(&d->node, fw_slcan_sending(&d->slcan));
    (void)fw_node_frame(&d->node, f->id, f->extended, f->data, f->remote ? 0u : f->dlc, d->now);
}

/* The node's send: a classic frame out through the SLCAN device. */
static void device_send(void *ctx, uint32_t id, const uint8_t data[8])
{
    fw_device *d = ctx;
    fw_can_frame f;
    memset(&f, 0, sizeof f);
    f.id = id;
    f.dlc = 8;
    memcpy(f.data, data, 8);
    fw_slcan_send(&d->slcan, &f);
}

static void device_write(void *ctx, const uint8_t *bytes, size_t n)
{
    fw_device *d = ctx;
    d->write(d->write_ctx, bytes, n);
}

int fw_device_init(fw_device *d, const fw_node_params *p, const fw_scenario *sc, fw_slcan_write_fn write,
                   void *write_ctx)
{
    memset(d, 0, sizeof *d);
    d->write = write;
    d->write_ctx = write_ctx;
    if (fw_node_init(&d->node, p, sc, device_send, d) != 0)
        return -1;
    fw_slcan_init(&d->slcan, device_write, device_frame, d);
    fw_node_set_sending(&d->node, 0); /* until the host opens the channel */
    return 0;
}

void fw_device_feed(fw_device *d, const uint8_t *bytes, size_t n, double now)
{
    d->now = now;
    fw_slcan_feed_bytes(&d->slcan, bytes, n);
    fw_node_set_sending(&d->node, fw_slcan_sending(&d->slcan));
}
