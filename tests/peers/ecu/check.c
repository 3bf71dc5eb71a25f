/* ecu --selftest, --replay, --sim: the page's worked examples, a bit-exact replay of
 * `hil sim paper_sec5_2 --codec --out ref.csv`, and an offline closed loop with the page's
 * plant model (docs/ecu.md "The plant model") through the node and the frame codec. */
#define _POSIX_C_SOURCE 200809L

#include <fcntl.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "anneftcs.h"
#include "frames.h"
#include "node.h"
#include "receiver.h"

void ecu_make_settings(double ts, int mistune, long stop_after, struct ann_params *p, struct node_settings *ns,
                       struct rx_settings *rs);
int ecu_selftest(void);
int ecu_replay(const char *path, const struct ann_params *p);
struct options;
int ecu_sim_run(double ts, int mistune, int verbose);

static int failures = 0;

struct capture {
    int have_cmd, have_status;
    uint8_t cmd[8], status[8];
    int ncmd;
};

static void capture_send(void *ctx, uint16_t id, const uint8_t d[8])
{
    struct capture *c = ctx;
    if (id == ID_ACTUATOR_COMMAND) { memcpy(c->cmd, d, 8); c->have_cmd = 1; c->ncmd++; }
    if (id == ID_CONTROLLER_STATUS) { memcpy(c->status, d, 8); c->have_status = 1; }
}

static void capture_send_any(void *ctx, uint16_t id, const uint8_t d[8]) { capture_send(ctx, id, d); }


static int hexframe(const char *s, uint8_t f[8])
{
    unsigned v[8];
    if (sscanf(s, "%2x %2x %2x %2x %2x %2x %2x %2x", &v[0], &v[1], &v[2], &v[3], &v[4], &v[5], &v[6], &v[7]) != 8)
        return 0;
    for (int i = 0; i < 8; i++) f[i] = (uint8_t)v[i];
    return 1;
}

static void expect_frame(const char *what, const uint8_t got[8], const char *want)
{
    uint8_t w[8];
    hexframe(want, w);
    if (memcmp(got, w, 8) != 0) {
        failures++;
        printf("FAIL  %s: got %02X %02X %02X %02X %02X %02X %02X %02X, want %s\n", what, got[0], got[1], got[2], got[3],
               got[4], got[5], got[6], got[7], want);
    } else {
        printf("ok    %s: %s\n", what, want);
    }
}

static void expect_bits(const char *what, double got, double want)
{
    if (memcmp(&got, &want, sizeof got) != 0) {
        failures++;
        printf("FAIL  %s: got %.17g, want %.17g\n", what, got, want);
    } else {
        printf("ok    %s: %.17g\n", what, want);
    }
}

int ecu_selftest(void)
{
    uint8_t f[8];
    /* CRC check value */
    const uint8_t ascii[9] = {'1', '2', '3', '4', '5', '6', '7', '8', '9'};
    uint8_t chk = crc8_j1850_update(0xFF, ascii, 9) ^ 0xFF;
    if (chk != 0x4B) { failures++; printf("FAIL  CRC check value %02X\n", chk); }
    else printf("ok    CRC-8 SAE J1850 check value 4B\n");

    /* PlantState examples (our encoder, for the receiver's tests) */
    encode_plant_state(f, 0, 1.0, -1.0, 0); expect_frame("PlantState x0 Alive 0", f, "FC 00 A0 86 01 60 79 FE");
    encode_plant_state(f, 1, 1.0, -1.0, 0); expect_frame("PlantState x0 Alive 1", f, "A1 01 A0 86 01 60 79 FE");
    encode_plant_state(f, 2, 1.0, -1.0, 0); expect_frame("PlantState x0 Alive 2", f, "46 02 A0 86 01 60 79 FE");
    encode_plant_state(f, 3, 1.0, -1.0, 0); expect_frame("PlantState x0 Alive 3", f, "1B 03 A0 86 01 60 79 FE");
    encode_plant_state(f, 15, -0.5, 2.25, 1); expect_frame("PlantState safe Alive 15", f, "30 2F B0 3C FF E8 6E 03");
    encode_plant_state(f, 1, 100.0, -100.0, 0); expect_frame("PlantState saturated", f, "27 11 FF FF 7F 01 00 80");
    hexframe("29 01 41 82 01 FD 1C FE", f);
    struct plant_state ps;
    decode_plant_state(f, &ps);
    expect_bits("decode X1 raw 98881", ps.x1, 0.9888100000000001);
    expect_bits("decode X2 of state 1", ps.x2, -1.23651);

    /* ActuatorCommand */
    encode_actuator_command(f, 0, -28.22931021926556, 0, 0, 0); expect_frame("first command", f, "64 00 4B B1 FB 00 00 00");
    encode_actuator_command(f, 3, -12.3456, 0, 3, 1234); expect_frame("u -12.3456", f, "E7 03 C0 1D FE 03 D2 04");
    encode_actuator_command(f, 9, 0.0, 1, 7, 1234); expect_frame("safe command", f, "6B 29 00 00 00 07 D2 04");
    encode_actuator_command(f, 2, 1000.0, 0, 0, 5); expect_frame("u 1000 saturated", f, "6D 12 FF FF 7F 00 05 00");
    encode_actuator_command(f, 2, NAN, 0, 0, 5); expect_frame("u NaN", f, "94 02 00 00 80 00 05 00");
    encode_actuator_command(f, 1, -25.689583939238414, 0, 1, 1); expect_frame("command 1", f, "03 01 80 14 FC 01 01 00");
    encode_actuator_command(f, 2, -23.19313517995738, 0, 2, 2); expect_frame("command 2", f, "D5 02 05 76 FC 02 02 00");
    {
        double u; unsigned a, fl, ack, cyc;
        hexframe("64 00 4B B1 FB 00 00 00", f);
        decode_actuator_command(f, &u, &a, &fl, &ack, &cyc);
        expect_bits("decode U of the first command", u, -28.229300000000002);
    }
    /* ControllerStatus */
    encode_controller_status(f, 0, MODE_RUN, 0.0, 0.0, 0); expect_frame("status RUN", f, "09 10 00 00 00 00 00 00");
    encode_controller_status(f, 3, MODE_SAFE, 1.999, -0.04, 2); expect_frame("status SAFE", f, "8C 23 CF 07 FC FF 02 00");
    encode_controller_status(f, 1, MODE_RUN, -0.0007449999999922241, -1.478175171787278, 0);
    expect_frame("status 1", f, "B0 11 FF FF 6C FF 00 00");
    encode_controller_status(f, 2, MODE_RUN, -0.00019000000000124473, -1.4274600919793983, 0);
    expect_frame("status 2", f, "DB 12 00 00 71 FF 00 00");
    /* FaultTruth: only its CRC (this ECU never encodes it) */
    hexframe("A3 03 40 0D 03 DC 05 00", f);
    if (hil_e2e_crc(ID_FAULT_TRUTH, f) != f[0]) { failures++; printf("FAIL  FaultTruth CRC\n"); }
    else printf("ok    FaultTruth example CRC A3\n");
    hexframe("D5 00 00 00 00 00 00 00", f);
    if (hil_e2e_crc(ID_FAULT_TRUTH, f) != f[0]) { failures++; printf("FAIL  FaultTruth step 0 CRC\n"); }
    else printf("ok    FaultTruth step 0 CRC D5\n");

    /* the worked step */
    struct ann_params p;
    struct node_settings ns;
    struct rx_settings rs;
    ecu_make_settings(0.01, 0, -1, &p, &ns, &rs);
    static struct ann_state st;
    ann_reset(&st, &p);
    struct ann_out o;
    ann_step(&st, &p, 1.0, -1.0, 1, 1, &o);
    expect_bits("step 0 phi_0", st.phi[0], 0.7316156289466418);
    expect_bits("step 0 phi_4", st.phi[4], 0.8804564482285758);
    expect_bits("step 0 fhat", o.fhat, 0.0037692907730934784);
    expect_bits("step 0 u", o.u, -28.22931021926556);
    expect_bits("step 0 u2 after", st.u2, -0.0004523148927712174);
    expect_bits("G(1, -1)", ann_G(1.0, -1.0), 4.225540928492467);
    ann_step(&st, &p, 0.9888100000000001, -1.23651, 1, 1, &o);
    expect_bits("step 1 fhat", o.fhat, 0.0036648282126290005);
    expect_bits("step 1 s", o.s, -1.478175171787278);
    expect_bits("step 1 d_hat", o.d_hat, -0.0007449999999922241);
    expect_bits("step 1 u", o.u, -25.689583939238414);
    expect_bits("step 1 W_0 after", st.W[0], -0.002027020557820978);
    expect_bits("step 1 u2 after", st.u2, 0.14420009139619433);
    ann_step(&st, &p, 0.9754200000000001, -1.4411100000000001, 1, 1, &o);
    expect_bits("step 2 fhat", o.fhat, -0.014580091979377194);
    expect_bits("step 2 s", o.s, -1.4274600919793983);
    expect_bits("step 2 d_hat", o.d_hat, -0.00019000000000124473);
    expect_bits("step 2 u", o.u, -23.19313517995738);

    /* the receiver: a start needs two frames; a repeat is stale; a jump beyond 3 is refused */
    static struct receiver rx;
    rx_init(&rx, &rs);
    uint8_t a[8], b[8];
    encode_plant_state(a, 0, 1.0, -1.0, 0);
    encode_plant_state(b, 1, 1.0, -1.0, 0);
    int v0 = rx_frame(&rx, a, 8, 0.00).v, v1 = rx_frame(&rx, b, 8, 0.01).v, v2 = rx_frame(&rx, b, 8, 0.011).v;
    encode_plant_state(a, 6, 1.0, -1.0, 0);
    int v3 = rx_frame(&rx, a, 8, 0.02).v;
    encode_plant_state(a, 2, 1.5, -1.0, 0);
    int v4 = rx_frame(&rx, a, 8, 0.021).v; /* change 0.5 <= 1.0: accepted */
    encode_plant_state(a, 3, 2.6, -1.0, 0);
    int v5 = rx_frame(&rx, a, 8, 0.03).v; /* change 1.1 > 1.0: refused */
    a[3] ^= 0x10;
    int v6 = rx_frame(&rx, a, 8, 0.04).v;
    int rxok = v0 == V_SYNC && v1 == V_ACCEPTED && v2 == V_STALE && v3 == V_WRONG_SEQUENCE && v4 == V_ACCEPTED &&
               v5 == V_IMPLAUSIBLE_CHANGE && v6 == V_BAD_CRC;
    if (!rxok) { failures++; printf("FAIL  receiver %d %d %d %d %d %d %d\n", v0, v1, v2, v3, v4, v5, v6); }
    else printf("ok    receiver: sync, accepted, stale, wrong_sequence, accepted, implausible, bad_crc\n");

    /* the node: gaps of 2 and 3 periods are differenced, a larger one restarts the history; 3 Ts
     * without a state: SAFE (safe command, Safe bit); 5 fresh states in SAFE, then RUN again */
    {
        static struct node nd;
        static struct capture cap;
        memset(&cap, 0, sizeof cap);
        node_init(&nd, &ns, &p, &rs, capture_send_any, &cap);
        double t = 0.0;
        unsigned al = 0;
        struct rx_frame_in fr;
        memset(&fr, 0, sizeof fr);
        fr.id = ID_PLANT_STATE;
        fr.dlc = 8;
#define FEED(alive_, time_) do { encode_plant_state(fr.data, (alive_), 1.0, -1.0, 0); t = (time_); node_batch(&nd, &fr, 1, t); } while (0)
        FEED(0, 0.00); FEED(1, 0.01); FEED(2, 0.02); /* sync, then 2 steps */
        FEED(4, 0.04);                               /* 1 lost: n = 2 */
        FEED(7, 0.07);                               /* 2 lost: n = 3 */
        int ok1 = nd.steps == 4 && nd.gaps_differenced == 2 && nd.restarts == 0 && nd.rx.lost == 3;
        al = 7;
        /* a jump of 5 is out of the window: refused by the receiver until re-synchronised */
        FEED(12, 0.12); FEED(13, 0.13);
        int ok2 = nd.rx.counts[V_WRONG_SEQUENCE] == 1 && nd.steps == 5 && nd.restarts == 1;
        al = 13;
        /* silence: the watchdog sends the safe command once the state is older than 3 Ts */
        double tick = nd.next_tick;
        node_tick(&nd, tick);
        double u; unsigned a2, fl, ack, cyc;
        decode_actuator_command(cap.cmd, &u, &a2, &fl, &ack, &cyc);
        int ok3 = nd.mode == MODE_SAFE && (fl & FLAG_SAFE) && u == 0.0 && get_bits(cap.status, 12, 4) == MODE_SAFE;
        int safe_cmds = 0;
        for (int i = 1; i <= 6; i++) {
            al = (al + 1) & 0xF;
            FEED(al, tick + 0.01 * i);
            decode_actuator_command(cap.cmd, &u, &a2, &fl, &ack, &cyc);
            if (fl & FLAG_SAFE) safe_cmds++;
        }
        int ok4 = safe_cmds == 5 && nd.mode == MODE_RUN && !(fl & FLAG_SAFE) && ack == al && nd.restarts == 1;
#undef FEED
        if (!(ok1 && ok2 && ok3 && ok4)) {
            failures++;
            printf("FAIL  node: gaps %d, resync %d, watchdog %d, recovery %d (safe commands %d)\n", ok1, ok2, ok3, ok4,
                   safe_cmds);
        } else {
            printf("ok    node: gaps of 2 and 3 differenced, re-sync restarts, SAFE after 3 Ts, RUN after 5 fresh\n");
        }
    }

    printf("%s: %d failure(s)\n", failures ? "FAIL" : "PASS", failures);
    return failures ? 1 : 0;
}

/* ---------------------------------------------------------------- replay of ref.csv */

static char csvbuf[8 << 20];

int ecu_replay(const char *path, const struct ann_params *p)
{
    int fd = open(path, O_RDONLY);
    if (fd < 0) { perror(path); return 2; }
    size_t len = 0;
    for (;;) {
        ssize_t r = read(fd, csvbuf + len, sizeof csvbuf - 1 - len);
        if (r <= 0) break;
        len += (size_t)r;
    }
    close(fd);
    csvbuf[len] = 0;
    static struct ann_state st;
    ann_reset(&st, p);
    char *line = strchr(csvbuf, '\n'); /* skip the header */
    long rows = 0, bad_u = 0, bad_s = 0, bad_fe = 0;
    double worst = 0.0;
    while (line && *++line) {
        double v[10];
        char *q = line;
        int nv = 0;
        for (; nv < 10; nv++) {
            char *e;
            v[nv] = strtod(q, &e);
            if (e == q) break;
            q = (*e == ',') ? e + 1 : e;
        }
        if (nv < 10) break;
        struct ann_out o;
        ann_step(&st, p, v[2], v[3], 1, 1, &o);
        if (memcmp(&o.u, &v[4], 8)) bad_u++;
        if (memcmp(&o.s, &v[5], 8)) bad_s++;
        if (memcmp(&o.d_hat, &v[7], 8)) bad_fe++;
        if (fabs(o.u - v[4]) > worst) worst = fabs(o.u - v[4]);
        rows++;
        line = strchr(line, '\n');
    }
    printf("replay %s: %ld rows; differ in u %ld, s %ld, fault_estimate %ld; max |du| %g\n", path, rows, bad_u, bad_s,
           bad_fe, worst);
    return (rows > 0 && bad_u == 0 && bad_s == 0 && bad_fe == 0) ? 0 : 1;
}

/* ---------------------------------------------------------------- offline closed loop */

static double fault_eq22(double t)
{
    const double pi = 3.14159265358979323846;
    if (t < 10.0) return 0.0;
    if (t < 20.0) return 2.0;
    if (t < 30.0) return sin((t - 20.0) * (2.0 * pi / 10.0));
    return 0.0;
}

static void plant_interval(double *x1p, double *x2p, long k, double ts, int n, double u)
{
    double x1 = *x1p, x2 = *x2p, h = ts / n;
    for (int j = 0; j < n; j++) {
        double t0 = (double)(k * n + j) * h, tm = t0 + h / 2, t1 = (double)(k * n + j + 1) * h;
        double a1 = x2 + fault_eq22(t0), b1 = ann_G(x1, x2) + ann_Q(x1, x2) * u;
        double y1 = x1 + (h / 2) * a1, y2 = x2 + (h / 2) * b1;
        double a2 = y2 + fault_eq22(tm), b2 = ann_G(y1, y2) + ann_Q(y1, y2) * u;
        y1 = x1 + (h / 2) * a2; y2 = x2 + (h / 2) * b2;
        double a3 = y2 + fault_eq22(tm), b3 = ann_G(y1, y2) + ann_Q(y1, y2) * u;
        y1 = x1 + h * a3; y2 = x2 + h * b3;
        double a4 = y2 + fault_eq22(t1), b4 = ann_G(y1, y2) + ann_Q(y1, y2) * u;
        x1 = x1 + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4);
        x2 = x2 + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4);
    }
    *x1p = x1;
    *x2p = x2;
}

#define SIM_MAX 200000
static double sim_y[SIM_MAX], sim_x2[SIM_MAX], sim_f[SIM_MAX], sim_fe[SIM_MAX];

int ecu_sim_run(double ts, int mistune, int verbose)
{
    struct ann_params p;
    struct node_settings ns;
    struct rx_settings rs;
    ecu_make_settings(ts, mistune, -1, &p, &ns, &rs);
    static struct node nd;
    static struct capture cap;
    memset(&cap, 0, sizeof cap);
    node_init(&nd, &ns, &p, &rs, capture_send, &cap);
    long steps = (long)floor(30.0 / ts + 0.5);
    if (steps > SIM_MAX) steps = SIM_MAX;
    double x1 = 1.0, x2 = -1.0, maxabs = 0.0;
    unsigned alive = 0;
    int safe_flag = 0, waited = 0;
    /* the wait start: x0 every Ts until a command answers */
    for (;;) {
        struct rx_frame_in fr;
        memset(&fr, 0, sizeof fr);
        fr.id = ID_PLANT_STATE;
        fr.dlc = 8;
        encode_plant_state(fr.data, alive, x1, x2, 0);
        alive = (alive + 1) & 0xF;
        node_batch(&nd, &fr, 1, waited * ts);
        waited++;
        if (cap.have_cmd || waited > 100) break;
    }
    long k;
    for (k = 0; k < steps; k++) {
        if (k > 0) {
            struct rx_frame_in fr;
            memset(&fr, 0, sizeof fr);
            fr.id = ID_PLANT_STATE;
            fr.dlc = 8;
            encode_plant_state(fr.data, alive, x1, x2, safe_flag);
            alive = (alive + 1) & 0xF;
            cap.have_cmd = cap.have_status = 0;
            node_batch(&nd, &fr, 1, (waited + k) * ts);
        }
        double u = 0.0, fe = NAN;
        unsigned a, fl, ack, cyc;
        safe_flag = 1;
        if (cap.have_cmd && decode_actuator_command(cap.cmd, &u, &a, &fl, &ack, &cyc) && !(fl & FLAG_SAFE)) safe_flag = 0;
        if (safe_flag) u = 0.0;
        if (cap.have_status) {
            double v;
            if (decode_signed(get_bits(cap.status, 16, 16), 0.001, 16, &v)) fe = v;
        }
        sim_y[k] = x1; sim_x2[k] = x2; sim_f[k] = fault_eq22((double)k * ts); sim_fe[k] = fe;
        plant_interval(&x1, &x2, k, ts, 10, u);
        if (!(fabs(x1) < 1e6 && fabs(x2) < 1e6)) { k++; break; }
        if (fabs(x1) > maxabs) maxabs = fabs(x1);
    }
    long n = k;
    struct { const char *metric; double a, b, max; } crit[] = {
        {"max_abs_y", 8, 10, 0.05}, {"max_abs_y", 18, 20, 0.05}, {"max_abs_y", 28, 30, 0.05},
        {"rms_y", 22, 30, 0.08},    {"max_abs_x2", 0, 30, 5.0},  {"max_abs_fault_error", 18, 20, 0.1},
    };
    int failed = 0;
    for (size_t c = 0; c < sizeof crit / sizeof crit[0]; c++) {
        double acc = 0.0;
        long cnt = 0;
        for (long i = 0; i < n; i++) {
            double t = (double)i * ts;
            if (t < crit[c].a || t >= crit[c].b) continue;
            double v;
            if (!strcmp(crit[c].metric, "max_abs_y")) v = fabs(sim_y[i]);
            else if (!strcmp(crit[c].metric, "rms_y")) v = sim_y[i] * sim_y[i];
            else if (!strcmp(crit[c].metric, "max_abs_x2")) v = fabs(sim_x2[i]);
            else v = fabs(sim_fe[i] - sim_f[i]);
            if (!strcmp(crit[c].metric, "rms_y")) acc += v;
            else if (v > acc || v != v) acc = v;
            cnt++;
        }
        if (!strcmp(crit[c].metric, "rms_y") && cnt) acc = sqrt(acc / (double)cnt);
        int pass = cnt > 0 && acc <= crit[c].max;
        failed |= !pass;
        if (verbose)
            printf("  %s  %s over [%g, %g) s  measured %.5g, limit <= %g\n", pass ? "PASS" : "FAIL", crit[c].metric,
                   crit[c].a, crit[c].b, acc, crit[c].max);
    }
    if (verbose) {
        printf("sim: Ts %g, %ld steps, %s, max|y| overall %.5g, plant safe steps %lu (node: rate-limited %lu)\n", ts, n,
               mistune ? "mistune" : "paper_sec5_2", maxabs, nd.safe_commands, nd.rate_limited);
        node_summary(&nd, "sim");
    }
    return failed;
}
