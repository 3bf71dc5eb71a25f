/* hil-fw-sil: the firmware node as a host program (software in the loop), an SLCAN device on a
 * TCP socket that python-can's slcan interface reaches as socket://127.0.0.1:PORT.
 *
 *   hil-fw-sil --slcan-listen PORT [--scenario NAME] [--lockstep] [--start-timeout S] [--parent-pid PID]
 *   hil-fw-sil --socketcan IFACE [--scenario NAME] [--lockstep] [--parent-pid PID]     (Linux)
 *
 * Listens on 127.0.0.1:PORT (0: a free port), says "hil-fw-sil: slcan device listening on
 * 127.0.0.1:PORT" on stdout, accepts one connection (TCP_NODELAY), and runs the node of
 * firmware/node on it with the scenario's generated parameters (generated/params.h,
 * generated/node_params.h) until the host closes the connection (exit 0) or SIGINT/SIGTERM
 * (the safe command and ControllerStatus STOPPED go out first, exit 0). One summary line on
 * stderr at the end. Exit 1: no host within --start-timeout (default 30 s) or the parent
 * (--parent-pid) is gone; 2: usage or socket error.
 *
 * With --socketcan the node is on a raw SocketCAN socket instead (vcan0, can0: the kernel filters
 * the plant's two ids), a controller on the bus as an ECU is; it says "hil-fw-sil: socketcan on
 * IFACE" on stdout and runs until SIGINT/SIGTERM or the parent is gone (a bus has no end).
 *
 * This file is the port: the sockets, the clock (CLOCK_MONOTONIC), the signals. firmware/node and
 * firmware/core make no OS call; a board's port gives them a UART and a timer instead.
 */
#define _POSIX_C_SOURCE 200809L
#define _DEFAULT_SOURCE /* TCP_QUICKACK */

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <sys/socket.h>

#ifdef __linux__
#include <linux/can.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <sys/ioctl.h>
#include <sys/prctl.h>
#endif

#include "../../core/fw_core.h"
#include "../../node/fw_device.h"
#include "../../node/fw_node.h"
#include "../../node/fw_report.h"
#include "../../node/fw_slcan.h"

#define PROG "hil-fw-sil"

static volatile sig_atomic_t g_stop = 0;

static void on_signal(int sig)
{
    g_stop = sig;
}

static double mono(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + (double)t.tv_nsec * 1e-9;
}

/* ---- options ---------------------------------------------------------------------------- */

typedef struct {
    long port;
    const char *can_iface; /* --socketcan: the bus instead of the SLCAN socket */
    const char *scenario;
    int lockstep;
    double start_timeout;
    long parent_pid;
} options;

static void usage(const char *why)
{
    if (why != NULL)
        fprintf(stderr, PROG ": %s\n", why);
    fprintf(stderr, "usage: " PROG " --slcan-listen PORT [--scenario NAME] [--lockstep] [--start-timeout S] "
                    "[--parent-pid PID]\n       " PROG " --socketcan IFACE [--scenario NAME] [--lockstep] "
                    "[--parent-pid PID]\nscenarios:");
    for (size_t i = 0; i < fw_scenario_count(); i++)
        fprintf(stderr, " %s", fw_scenario_at(i)->name);
    fprintf(stderr, "\n");
    exit(2);
}

static double number(const char *text, const char *flag)
{
    char *end;
    double v = strtod(text, &end);
    if (*text == '\0' || *end != '\0' || !isfinite(v)) {
        fprintf(stderr, PROG ": %s %s: not a number\n", flag, text);
        exit(2);
    }
    return v;
}

static void parse(int argc, char **argv, options *o)
{
    memset(o, 0, sizeof *o);
    o->port = -1;
    o->scenario = "paper_sec5_2";
    o->start_timeout = 30.0;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (strcmp(a, "--lockstep") == 0) {
            o->lockstep = 1;
            continue;
        }
        if (strcmp(a, "--help") == 0 || strcmp(a, "-h") == 0)
            usage(NULL);
        if (v == NULL)
            usage("an option is missing its value, or unknown");
        if (strcmp(a, "--slcan-listen") == 0)
            o->port = (long)number(v, a);
        else if (strcmp(a, "--scenario") == 0)
            o->scenario = v;
        else if (strcmp(a, "--socketcan") == 0)
            o->can_iface = v;
        else if (strcmp(a, "--start-timeout") == 0)
            o->start_timeout = number(v, a);
        else if (strcmp(a, "--parent-pid") == 0)
            o->parent_pid = (long)number(v, a);
        else
            usage("unknown option");
        i++;
    }
    if (o->can_iface != NULL && o->port >= 0)
        usage("--slcan-listen or --socketcan, not both");
    if (o->can_iface == NULL && (o->port < 0 || o->port > 65535))
        usage("--slcan-listen PORT (0..65535; 0: any free port) or --socketcan IFACE is required");
    if (!(o->start_timeout > 0.0))
        usage("--start-timeout must be > 0 s");
}

/* ---- the connection: bytes out, buffered per batch of input ------------------------------- */

typedef struct {
    int fd;
    uint8_t buf[8192];
    size_t len;
    unsigned long write_errors;
} link_out;

static void write_all(link_out *out, const uint8_t *p, size_t n)
{
    while (n > 0) {
        ssize_t w = write(out->fd, p, n);
        if (w < 0) {
            if (errno == EINTR)
                continue;
            if (errno == EAGAIN || errno == EWOULDBLOCK) {
                struct pollfd pf = {out->fd, POLLOUT, 0};
                (void)poll(&pf, 1, 100);
                continue;
            }
            out->write_errors++; /* the host is gone: its EOF ends the loop */
            return;
        }
        p += w;
        n -= (size_t)w;
    }
}

static void flush_out(link_out *out)
{
    if (out->len > 0) {
        write_all(out, out->buf, out->len);
        out->len = 0;
    }
}

/* fw_slcan's write: replies and frames, in order, written once per batch (one segment). */
static void slcan_write(void *ctx, const uint8_t *bytes, size_t n)
{
    link_out *out = ctx;
    if (out->len + n > sizeof out->buf)
        flush_out(out);
    memcpy(out->buf + out->len, bytes, n);
    out->len += n;
}

typedef struct {
    fw_device dev; /* the node behind its SLCAN device (firmware/node/fw_device.h) */
    link_out out;
    int can_fd; /* --socketcan: the raw CAN socket (-1: SLCAN) */
} device;

/* ---- the summary line ----------------------------------------------------------------- */

static void summary(const device *d, const options *o, const char *how)
{
    static char line[1024];
    fw_text t;
    fw_text_init(&t, line, sizeof line);
    fw_report(&t, PROG, o->scenario, o->lockstep, &d->dev.node, d->can_fd >= 0 ? NULL : &d->dev.slcan, how);
    fprintf(stderr, "%s\n", line);
}

/* ---- the loop ----------------------------------------------------------------------------- */

static int parent_gone(const options *o)
{
    return o->parent_pid > 0 && (long)getppid() != o->parent_pid;
}

static int listen_on(long port, int *bound)
{
    int ls = socket(AF_INET, SOCK_STREAM, 0);
    if (ls < 0)
        return -1;
    int one = 1;
    (void)setsockopt(ls, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    struct sockaddr_in sa;
    memset(&sa, 0, sizeof sa);
    sa.sin_family = AF_INET;
    sa.sin_port = htons((uint16_t)port);
    sa.sin_addr.s_addr = htonl(INADDR_LOOPBACK); /* loopback only: nobody else reaches the loop */
    socklen_t len = sizeof sa;
    if (bind(ls, (struct sockaddr *)&sa, sizeof sa) < 0 || listen(ls, 1) < 0 ||
        getsockname(ls, (struct sockaddr *)&sa, &len) < 0) {
        close(ls);
        return -1;
    }
    *bound = ntohs(sa.sin_port);
    return ls;
}

/* Wait for the host; the connected socket, or -1 (timeout, signal, parent gone). */
static int accept_host(int ls, const options *o, const char **why)
{
    double end = mono() + o->start_timeout;
    for (;;) {
        if (g_stop) {
            *why = "interrupted before a host connected";
            return -1;
        }
        if (parent_gone(o)) {
            *why = "the parent process is gone";
            return -1;
        }
        double left = end - mono();
        if (left <= 0) {
            *why = "no host connected within --start-timeout";
            return -1;
        }
        struct pollfd pf = {ls, POLLIN, 0};
        int ms = left > 0.2 ? 200 : (int)ceil(left * 1e3);
        if (poll(&pf, 1, ms) > 0) {
            int cs = accept(ls, NULL, NULL);
            if (cs >= 0)
                return cs;
        }
    }
}

static int poll_ms(const fw_node *nd, double now)
{
    double when;
    int ms = 200; /* at most: signals and the parent are looked at this often */
    if (fw_node_next_tick(nd, &when)) {
        double wait = (when - now) * 1e3;
        if (wait < (double)ms)
            ms = wait <= 0.0 ? 0 : (int)ceil(wait);
    }
    return ms;
}

static const char *serve(device *d, const options *o)
{
    int one = 1;
    static uint8_t buf[4096];
    for (;;) {
        if (g_stop) {
            fw_node_stop(&d->dev.node); /* the safe command, then STOPPED, as hil's controller ends */
            flush_out(&d->out);
            return g_stop == SIGINT ? "interrupted (SIGINT)" : "stopped (SIGTERM)";
        }
        if (parent_gone(o))
            return "the parent process is gone";
        struct pollfd pf = {d->out.fd, POLLIN, 0};
        int pr = poll(&pf, 1, poll_ms(&d->dev.node, mono()));
        if (pr > 0) {
            ssize_t r = read(d->out.fd, buf, sizeof buf);
            if (r == 0)
                return "the host closed the connection";
            if (r < 0) {
                if (errno != EINTR && errno != EAGAIN && errno != EWOULDBLOCK)
                    return "connection error";
            } else {
#ifdef TCP_QUICKACK
                /* The host writes a state as two small segments (FaultTruth, then PlantState);
                 * with Nagle on its side, the second waits for our ACK: never delay it. */
                (void)setsockopt(d->out.fd, IPPROTO_TCP, TCP_QUICKACK, &one, sizeof one);
#endif
                /* the arrival of this batch: the port's receive time */
                fw_device_feed(&d->dev, buf, (size_t)r, mono());
            }
        }
        fw_node_tick(&d->dev.node, mono());
        flush_out(&d->out);
    }
}

/* ---- SocketCAN (Linux): the node on a CAN bus --------------------------------------------- */

#ifdef __linux__
/* The raw socket on IFACE, the kernel passing the plant's two frame kinds only (as hil's own
 * controller filters); -1 with errno. */
static int can_open(const char *iface)
{
    struct ifreq ifr;
    size_t n = strlen(iface);
    if (n == 0 || n >= sizeof ifr.ifr_name) {
        errno = ENODEV;
        return -1;
    }
    int s = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (s < 0)
        return -1;
    memset(&ifr, 0, sizeof ifr);
    memcpy(ifr.ifr_name, iface, n + 1);
    struct can_filter f[2] = {{HIL_PLANT_STATE_FRAME_ID, CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG},
                              {HIL_FAULT_TRUTH_FRAME_ID, CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG}};
    struct sockaddr_can a;
    memset(&a, 0, sizeof a);
    a.can_family = AF_CAN;
    if (ioctl(s, SIOCGIFINDEX, &ifr) < 0 || setsockopt(s, SOL_CAN_RAW, CAN_RAW_FILTER, f, sizeof f) < 0) {
        int e = errno;
        close(s);
        errno = e;
        return -1;
    }
    a.can_ifindex = ifr.ifr_ifindex;
    if (bind(s, (struct sockaddr *)&a, sizeof a) < 0) {
        int e = errno;
        close(s);
        errno = e;
        return -1;
    }
    (void)fcntl(s, F_SETFL, fcntl(s, F_GETFL) | O_NONBLOCK);
    return s;
}

/* The node's send on the bus: a full transmit queue (ENOBUFS) or a link down loses the frame,
 * counted, as a bus would. */
static void can_send(void *ctx, uint32_t id, const uint8_t data[8])
{
    device *d = ctx;
    struct can_frame f;
    memset(&f, 0, sizeof f);
    f.can_id = id;
    f.can_dlc = 8;
    memcpy(f.data, data, 8);
    if (write(d->can_fd, &f, sizeof f) != (ssize_t)sizeof f)
        d->out.write_errors++;
}

static const char *serve_can(device *d, const options *o)
{
    for (;;) {
        if (g_stop) {
            fw_node_stop(&d->dev.node);
            return g_stop == SIGINT ? "interrupted (SIGINT)" : "stopped (SIGTERM)";
        }
        if (parent_gone(o))
            return "the parent process is gone";
        struct pollfd pf = {d->can_fd, POLLIN, 0};
        if (poll(&pf, 1, poll_ms(&d->dev.node, mono())) > 0) {
            struct can_frame f;
            ssize_t r;
            while ((r = read(d->can_fd, &f, sizeof f)) == (ssize_t)sizeof f) {
                int ext = (f.can_id & CAN_EFF_FLAG) != 0;
                uint32_t id = f.can_id & (ext ? CAN_EFF_MASK : CAN_SFF_MASK);
                size_t len = (f.can_id & CAN_RTR_FLAG) ? 0u : f.can_dlc;
                (void)fw_node_frame(&d->dev.node, id, ext, f.data, len > 8u ? 8u : len, mono());
            }
            /* ENETDOWN: the link went down (it is said once); the node's watchdog sees the rest */
            if (r < 0 && errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR && errno != ENETDOWN)
                return "CAN socket error";
        }
        fw_node_tick(&d->dev.node, mono());
    }
}
#endif

int main(int argc, char **argv)
{
    options o;
    parse(argc, argv, &o);
    const fw_scenario *sc = fw_scenario_find(o.scenario);
    const fw_node_params *np = fw_node_params_find(o.scenario, o.lockstep);
    if (sc == NULL || np == NULL)
        usage("unknown scenario (the firmware carries the built-in scenarios' generated parameters)");

    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    (void)sigaction(SIGINT, &sa, NULL);
    (void)sigaction(SIGTERM, &sa, NULL);
    (void)signal(SIGPIPE, SIG_IGN);
#ifdef __linux__
    if (o.parent_pid > 0)
        (void)prctl(PR_SET_PDEATHSIG, SIGTERM); /* no firmware outlives the run that started it */
#endif
    if (parent_gone(&o)) {
        fprintf(stderr, PROG ": the parent process %ld is gone\n", o.parent_pid);
        return 1;
    }

    static device d;
    d.can_fd = -1;
    if (o.can_iface != NULL) {
#ifdef __linux__
        if (fw_node_init(&d.dev.node, np, sc, can_send, &d) != 0) {
            fprintf(stderr, PROG ": %s: no parameters for its controller\n", o.scenario);
            return 2;
        }
        d.can_fd = can_open(o.can_iface);
        if (d.can_fd < 0) {
            fprintf(stderr, PROG ": --socketcan %s: %s\n", o.can_iface, strerror(errno));
            return 2;
        }
        printf(PROG ": socketcan on %s\n", o.can_iface);
        fflush(stdout);
        const char *ended = serve_can(&d, &o);
        close(d.can_fd);
        summary(&d, &o, ended);
        if (d.out.write_errors)
            fprintf(stderr, PROG ": %lu frames could not be sent\n", d.out.write_errors);
        return 0;
#else
        usage("--socketcan is Linux's");
#endif
    }
    if (fw_device_init(&d.dev, np, sc, slcan_write, &d.out) != 0) {
        fprintf(stderr, PROG ": %s: no parameters for its controller\n", o.scenario);
        return 2;
    }

    int port = 0;
    int ls = listen_on(o.port, &port);
    if (ls < 0) {
        fprintf(stderr, PROG ": cannot listen on 127.0.0.1:%ld: %s\n", o.port, strerror(errno));
        return 2;
    }
    printf(PROG ": slcan device listening on 127.0.0.1:%d\n", port);
    fflush(stdout);
    const char *why = NULL;
    int cs = accept_host(ls, &o, &why);
    close(ls);
    if (cs < 0) {
        summary(&d, &o, why);
        return g_stop ? 0 : 1;
    }
    int one = 1;
    (void)setsockopt(cs, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one); /* replies go out at once */
    (void)fcntl(cs, F_SETFL, fcntl(cs, F_GETFL) | O_NONBLOCK);
    d.out.fd = cs;
    const char *how = serve(&d, &o);
    close(cs);
    summary(&d, &o, how);
    if (d.out.write_errors)
        fprintf(stderr, PROG ": %lu writes to the host failed\n", d.out.write_errors);
    return 0;
}
