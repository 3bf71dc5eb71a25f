/* ecu: an ECU-style ANNEFTCS controller for `hil plant`, written from hil's published
 * documentation (docs/ecu.md, docs/buses.md, docs/hostile-bus.md, hil/configs/hil.dbc).
 *
 *   ecu --slcan-listen PORT [options]   an SLCAN (Lawicel) device on 127.0.0.1:PORT (TCP)
 *   ecu --socketcan IFACE [options]     a raw SocketCAN socket (Linux)
 *   ecu --selftest                      the page's worked frames, CRCs and controller steps
 *   ecu --replay REF.csv                u, s, fault_estimate against `hil sim ... --codec --out`
 *   ecu --sim                           offline closed loop with the page's plant (lockstep-like)
 * options: --ts S (0.01), --mistune, --lockstep, --stop-after N, --idle S (socketcan 3), --start-timeout S (60)
 *
 * The plant is the clock master: the firmware steps once per accepted PlantState and answers it
 * at once. C99, no heap. */
#define _POSIX_C_SOURCE 200809L
#define _DEFAULT_SOURCE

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
#endif

#include "anneftcs.h"
#include "frames.h"
#include "node.h"
#include "receiver.h"

static volatile sig_atomic_t g_stop = 0;
static void on_signal(int sig) { (void)sig; g_stop = 1; }

static double mono(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + (double)t.tv_nsec * 1e-9;
}

/* ---------------------------------------------------------------- options */

struct options {
    const char *slcan_port, *socketcan, *replay;
    int selftest, sim, mistune, lockstep;
    double ts, idle, start_timeout;
    long stop_after;
};

static void usage(void)
{
    fprintf(stderr, "usage: ecu (--slcan-listen PORT | --socketcan IFACE | --selftest | --replay REF.csv | --sim)\n"
                    "           [--ts S] [--mistune] [--lockstep] [--stop-after N] [--idle S] [--start-timeout S]\n");
    exit(2);
}

static void parse_args(int argc, char **argv, struct options *o)
{
    memset(o, 0, sizeof *o);
    o->ts = 0.01;
    o->idle = -1.0;
    o->start_timeout = 60.0;
    o->stop_after = -1;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
#define NEXT() (i + 1 < argc ? argv[++i] : (usage(), ""))
        if (!strcmp(a, "--slcan-listen")) o->slcan_port = NEXT();
        else if (!strcmp(a, "--socketcan")) o->socketcan = NEXT();
        else if (!strcmp(a, "--replay")) o->replay = NEXT();
        else if (!strcmp(a, "--selftest")) o->selftest = 1;
        else if (!strcmp(a, "--sim")) o->sim = 1;
        else if (!strcmp(a, "--mistune")) o->mistune = 1;
        else if (!strcmp(a, "--lockstep")) o->lockstep = 1;
        else if (!strcmp(a, "--ts")) o->ts = atof(NEXT());
        else if (!strcmp(a, "--idle")) o->idle = atof(NEXT());
        else if (!strcmp(a, "--start-timeout")) o->start_timeout = atof(NEXT());
        else if (!strcmp(a, "--stop-after")) o->stop_after = atol(NEXT());
        else usage();
#undef NEXT
    }
    if (!(o->ts > 0.0)) usage();
}

/* The deliberately bad tuning: the switching gain and the learning rate cut 100-fold, so u2
 * cannot learn the fault in time (y errors of order c1 f / c2), while the sliding surface
 * itself (c1, c2) still stabilises the plant: the run stays bounded. */
static void make_params(const struct options *o, struct ann_params *p)
{
    ann_params_paper_sec5_2(p, o->ts);
    if (o->mistune) {
        p->k = 0.15;
        p->learning_rate = 0.002;
    }
}

static void make_settings(const struct options *o, struct node_settings *ns, struct rx_settings *rs)
{
    memset(ns, 0, sizeof *ns);
    ns->ts = o->ts;
    ns->max_state_age = 3.0 * o->ts;
    ns->recover_cycles = 5;
    ns->safe_command = 0.0;
    ns->u_lim = 500.0;
    ns->du_rate = 2000.0;
    ns->stop_after = o->stop_after;
    ns->lockstep = o->lockstep;
    memset(rs, 0, sizeof *rs);
    rs->ts = o->ts;
    rs->max_delta = o->lockstep ? 1 : 3;          /* [hil.e2e] max_delta_lockstep, max_delta */
    rs->lockstep = o->lockstep;
    rs->silence = o->lockstep ? 20 * 0.05 : 3 * o->ts; /* 20 re-send intervals; max_delta sender periods */
    rs->sync_frames = 2;
    rs->x_lim[0] = rs->x_lim[1] = 50.0;
    rs->dx_rate[0] = rs->dx_rate[1] = 100.0;
}

/* ---------------------------------------------------------------- output buffering */

struct outbuf {
    int fd;
    int slcan; /* 1: SLCAN text lines; 0: SocketCAN struct can_frame */
    char text[4096];
    size_t len;
    unsigned long write_errors;
};

static void write_all(struct outbuf *ob, const void *p, size_t n)
{
    const char *c = p;
    while (n > 0) {
        ssize_t w = write(ob->fd, c, n);
        if (w < 0) {
            if (errno == EINTR) continue;
            if (errno == EAGAIN || errno == EWOULDBLOCK) {
                struct pollfd pf = {ob->fd, POLLOUT, 0};
                poll(&pf, 1, 10);
                continue;
            }
            ob->write_errors++;
            return;
        }
        c += w;
        n -= (size_t)w;
    }
}

static void out_send(void *ctx, uint16_t id, const uint8_t d[8])
{
    struct outbuf *ob = ctx;
    if (ob->slcan) {
        static const char hex[] = "0123456789ABCDEF";
        char *p = ob->text + ob->len;
        if (ob->len + 32 > sizeof ob->text) return;
        *p++ = 't';
        *p++ = hex[(id >> 8) & 0xF];
        *p++ = hex[(id >> 4) & 0xF];
        *p++ = hex[id & 0xF];
        *p++ = '8';
        for (int i = 0; i < 8; i++) {
            *p++ = hex[d[i] >> 4];
            *p++ = hex[d[i] & 0xF];
        }
        *p++ = '\r';
        ob->len = (size_t)(p - ob->text);
    } else {
#ifdef __linux__
        struct can_frame cf;
        memset(&cf, 0, sizeof cf);
        cf.can_id = id;
        cf.can_dlc = 8;
        memcpy(cf.data, d, 8);
        write_all(ob, &cf, sizeof cf);
#endif
    }
}

/* an SLCAN reply byte, in order with the frames */
static void out_char(struct outbuf *ob, char c)
{
    if (ob->len < sizeof ob->text) ob->text[ob->len++] = c;
}

static void out_flush(struct outbuf *ob)
{
    if (ob->slcan && ob->len) {
        write_all(ob, ob->text, ob->len);
        ob->len = 0;
    }
}

static int poll_timeout_ms(const struct node *nd, double now, double limit)
{
    double until = limit;
    if (nd->started && !nd->silent && !nd->set.lockstep && nd->next_tick < until) until = nd->next_tick;
    double ms = (until - now) * 1e3;
    if (ms < 0) return 0;
    if (ms > 1000) return 1000;
    return (int)ceil(ms);
}

/* ---------------------------------------------------------------- SLCAN device over TCP */

static int hexval(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    return -1;
}

/* parse one SLCAN frame line (without its '\r'); returns 1 for a data frame */
static int slcan_parse(const char *s, size_t n, struct rx_frame_in *f)
{
    int idlen;
    memset(f, 0, sizeof *f);
    if (n < 1) return 0;
    if (s[0] == 't' || s[0] == 'r') idlen = 3;
    else if (s[0] == 'T' || s[0] == 'R') idlen = 8;
    else return 0;
    f->ext = idlen == 8;
    f->rtr = s[0] == 'r' || s[0] == 'R';
    if (n < (size_t)(1 + idlen + 1)) return -1;
    uint32_t id = 0;
    for (int i = 0; i < idlen; i++) {
        int v = hexval(s[1 + i]);
        if (v < 0) return -1;
        id = (id << 4) | (uint32_t)v;
    }
    int dlc = hexval(s[1 + idlen]);
    if (dlc < 0 || dlc > 8) return -1;
    f->id = (uint16_t)(f->ext ? 0 : id);
    if (f->ext) f->id = 0xFFFF; /* no standard id: never one of ours */
    f->dlc = dlc;
    if (!f->rtr) {
        if (n < (size_t)(2 + idlen + 2 * dlc)) return -1;
        for (int i = 0; i < dlc; i++) {
            int hi = hexval(s[2 + idlen + 2 * i]), lo = hexval(s[3 + idlen + 2 * i]);
            if (hi < 0 || lo < 0) return -1;
            f->data[i] = (uint8_t)(hi << 4 | lo);
        }
    }
    return 1;
}

static int run_slcan(const struct options *o, struct node *nd, struct outbuf *ob)
{
    int port = atoi(o->slcan_port);
    int ls = socket(AF_INET, SOCK_STREAM, 0);
    if (ls < 0) { perror("ecu: socket"); return 2; }
    int one = 1;
    setsockopt(ls, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    struct sockaddr_in sa;
    memset(&sa, 0, sizeof sa);
    sa.sin_family = AF_INET;
    sa.sin_port = htons((uint16_t)port);
    sa.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (bind(ls, (struct sockaddr *)&sa, sizeof sa) < 0 || listen(ls, 1) < 0) {
        perror("ecu: bind/listen");
        return 2;
    }
    fprintf(stderr, "ecu: slcan device listening on 127.0.0.1:%d\n", port);
    double t0 = mono();
    int cs = -1;
    while (cs < 0) {
        if (g_stop) { close(ls); node_summary(nd, "interrupted before a host connected"); return 0; }
        double left = o->start_timeout - (mono() - t0);
        if (left <= 0) {
            fprintf(stderr, "ecu: no host connected within %g s\n", o->start_timeout);
            close(ls);
            return 1;
        }
        struct pollfd pf = {ls, POLLIN, 0};
        int pr = poll(&pf, 1, (int)(left * 1e3) + 1);
        if (pr > 0) cs = accept(ls, NULL, NULL);
    }
    close(ls);
    setsockopt(cs, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    fcntl(cs, F_SETFL, fcntl(cs, F_GETFL) | O_NONBLOCK);
    ob->fd = cs;
    ob->slcan = 1;

    static char line[256];
    size_t llen = 0;
    int overlong = 0, open_ = 0;
    unsigned long commands = 0, bad_lines = 0;
    static struct rx_frame_in batch[256];
    const char *how = "host closed the connection";
    double connected = mono();
    for (;;) {
        double now = mono();
        if (g_stop) { how = "interrupted"; node_stop(nd); out_flush(ob); break; }
        double limit = now + 1.0;
        if (!nd->started && now - connected > o->start_timeout) { how = "no state within --start-timeout"; break; }
        if (nd->started && o->idle > 0) limit = nd->last_state_arrival + o->idle;
        if (nd->started && o->idle > 0 && now >= limit) { how = "idle"; break; }
        struct pollfd pf = {cs, POLLIN, 0};
        int pr = poll(&pf, 1, poll_timeout_ms(nd, now, limit));
        now = mono();
        if (pr > 0) {
            static char buf[8192];
            ssize_t r = read(cs, buf, sizeof buf);
            if (r == 0) break;
            if (r < 0) {
                if (errno == EINTR || errno == EAGAIN) continue;
                how = "connection error";
                break;
            }
#ifdef TCP_QUICKACK
            setsockopt(cs, IPPROTO_TCP, TCP_QUICKACK, &one, sizeof one); /* no delayed ACK against the host's Nagle */
#endif
            int nb = 0;
            for (ssize_t i = 0; i < r; i++) {
                char c = buf[i];
                if (c == '\n') continue;
                if (c != '\r') {
                    if (llen < sizeof line) line[llen++] = c;
                    else overlong = 1;
                    continue;
                }
                /* one line */
                if (overlong) bad_lines++;
                if (!overlong) {
                    struct rx_frame_in f;
                    int pr2 = slcan_parse(line, llen, &f);
                    if (pr2 == 1) {
                        if (!open_) {
                            out_char(ob, '\a'); /* Lawicel: no transmission while the channel is closed */
                        } else {
                            batch[nb++] = f;
                            if (nb == 256) { node_batch(nd, batch, nb, now); nb = 0; }
                        }
                    } else if (pr2 < 0) {
                        bad_lines++;
                        out_char(ob, '\a');
                    } else {
                        /* a command: C close, O / L open, S / s bitrate, empty ... answered OK */
                        commands++;
                        if (llen >= 1 && (line[0] == 'O' || line[0] == 'L')) open_ = 1;
                        if (llen >= 1 && line[0] == 'C') open_ = 0;
                        out_char(ob, '\r');
                    }
                }
                llen = 0;
                overlong = 0;
            }
            if (nb) node_batch(nd, batch, nb, now);
            out_flush(ob);
        }
        now = mono();
        while (nd->started && !nd->silent && !nd->set.lockstep && now >= nd->next_tick) node_tick(nd, now);
        out_flush(ob);
    }
    close(cs);
    static char how2[160];
    snprintf(how2, sizeof how2, "%s (slcan: %lu host commands answered, %lu bad lines)", how, commands, bad_lines);
    node_summary(nd, how2);
    return 0;
}

/* ---------------------------------------------------------------- SocketCAN */

static int run_socketcan(const struct options *o, struct node *nd, struct outbuf *ob)
{
#ifndef __linux__
    (void)o; (void)nd; (void)ob;
    fprintf(stderr, "ecu: SocketCAN needs Linux\n");
    return 2;
#else
    int s = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (s < 0) { perror("ecu: socket(PF_CAN)"); return 2; }
    struct ifreq ifr;
    memset(&ifr, 0, sizeof ifr);
    strncpy(ifr.ifr_name, o->socketcan, IFNAMSIZ - 1);
    if (ioctl(s, SIOCGIFINDEX, &ifr) < 0) { perror("ecu: SIOCGIFINDEX"); return 2; }
    /* kernel filters: exactly the standard data frames this node reads */
    struct can_filter flt[2] = {
        {ID_PLANT_STATE, CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_SFF_MASK},
        {ID_FAULT_TRUTH, CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_SFF_MASK},
    };
    setsockopt(s, SOL_CAN_RAW, CAN_RAW_FILTER, flt, sizeof flt);
    struct sockaddr_can addr;
    memset(&addr, 0, sizeof addr);
    addr.can_family = AF_CAN;
    addr.can_ifindex = ifr.ifr_ifindex;
    if (bind(s, (struct sockaddr *)&addr, sizeof addr) < 0) { perror("ecu: bind"); return 2; }
    fcntl(s, F_SETFL, fcntl(s, F_GETFL) | O_NONBLOCK);
    ob->fd = s;
    ob->slcan = 0;
    double idle = o->idle > 0 ? o->idle : 3.0;
    fprintf(stderr, "ecu: socketcan on %s\n", o->socketcan);
    double t0 = mono();
    const char *how = "idle";
    static struct rx_frame_in batch[256];
    for (;;) {
        double now = mono();
        if (g_stop) { how = "interrupted"; node_stop(nd); break; }
        if (!nd->started && now - t0 > o->start_timeout) { how = "no state within --start-timeout"; break; }
        double limit = nd->started ? nd->last_state_arrival + idle : now + 1.0;
        if (nd->started && now >= limit) { how = "idle"; node_stop(nd); break; }
        struct pollfd pf = {s, POLLIN, 0};
        int pr = poll(&pf, 1, poll_timeout_ms(nd, now, limit));
        now = mono();
        if (pr > 0) {
            int nb = 0;
            while (nb < 256) {
                struct can_frame cf;
                ssize_t r = read(s, &cf, sizeof cf);
                if (r < 0) { /* EAGAIN: drained; ENETDOWN: the bus went down, wait it out */
                    if (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR) {
                        struct timespec pause = {0, 1000000};
                        nanosleep(&pause, NULL);
                    }
                    break;
                }
                if (r != (ssize_t)sizeof cf) continue;
                struct rx_frame_in *f = &batch[nb++];
                memset(f, 0, sizeof *f);
                f->ext = (cf.can_id & CAN_EFF_FLAG) != 0;
                f->rtr = (cf.can_id & CAN_RTR_FLAG) != 0;
                f->id = f->ext ? 0xFFFF : (uint16_t)(cf.can_id & CAN_SFF_MASK);
                f->dlc = cf.can_dlc;
                memcpy(f->data, cf.data, 8);
            }
            if (nb) node_batch(nd, batch, nb, now);
        }
        now = mono();
        while (nd->started && !nd->silent && !nd->set.lockstep && now >= nd->next_tick) node_tick(nd, now);
    }
    close(s);
    node_summary(nd, how);
    if (ob->write_errors) fprintf(stderr, "ecu: %lu frames could not be sent\n", ob->write_errors);
    return 0;
#endif
}

/* ---------------------------------------------------------------- selftest, replay, sim */

int ecu_selftest(void);
int ecu_replay(const char *path, const struct ann_params *p);
int ecu_sim(const struct options *o);

int main(int argc, char **argv)
{
    struct options o;
    parse_args(argc, argv, &o);
    if (o.selftest) return ecu_selftest();
    struct ann_params prm;
    make_params(&o, &prm);
    if (o.replay) return ecu_replay(o.replay, &prm);
    if (o.sim) return ecu_sim(&o);
    if (!o.slcan_port && !o.socketcan) usage();

    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);

    static struct outbuf ob;
    static struct node nd;
    struct node_settings ns;
    struct rx_settings rs;
    make_settings(&o, &ns, &rs);
    node_init(&nd, &ns, &prm, &rs, out_send, &ob);
    fprintf(stderr, "ecu: ANNEFTCS paper_sec5_2%s, Ts %g s\n", o.mistune ? " (--mistune: k 0.15, learning_rate 0.002)" : "",
            o.ts);
    if (o.slcan_port) return run_slcan(&o, &nd, &ob);
    return run_socketcan(&o, &nd, &ob);
}

/* exported for check.c */
void ecu_make_settings(double ts, int mistune, long stop_after, struct ann_params *p, struct node_settings *ns,
                       struct rx_settings *rs);
void ecu_make_settings(double ts, int mistune, long stop_after, struct ann_params *p, struct node_settings *ns,
                       struct rx_settings *rs)
{
    struct options o;
    memset(&o, 0, sizeof o);
    o.ts = ts;
    o.mistune = mistune;
    o.stop_after = stop_after;
    make_params(&o, p);
    make_settings(&o, ns, rs);
}

int ecu_sim_run(double ts, int mistune, int verbose);
int ecu_sim(const struct options *o) { return ecu_sim_run(o->ts, o->mistune, 1); }
