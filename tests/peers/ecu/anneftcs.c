/* ANNEFTCS firmware step, from docs/ecu.md only ("One step", "Parameters of the built-in
 * scenarios", "The initial weights"). IEEE-754 doubles, the page's order of operations. */
#include "anneftcs.h"

#include <math.h>

/* W(0)_i = random.Random(1).random() * 0.001, i = 0..9, as the page lists them (exact). */
static const double W0_SEED1[10] = {
    0x1.19c84118490eap-13, 0x1.bc4ca17c41daap-11, 0x1.90701814850f9p-11, 0x1.0b7591faf9d0ap-12,
    0x1.03c02bf886c47p-11, 0x1.d75356c510edbp-12, 0x1.559f5410afbc1p-11, 0x1.9d84a7fd60273p-11,
    0x1.89acf6c2565f4p-14, 0x1.db977c0dd66c9p-16,
};

double ann_G(double x1, double x2) { return -x1 - 3.0 * x2 + exp(0.8 * x1); }
double ann_Q(double x1, double x2) { (void)x1; (void)x2; return 1.0; }

void ann_params_paper_sec5_2(struct ann_params *p, double ts)
{
    p->ts = ts;
    p->c1 = 12.0;
    p->c2 = 36.0;
    p->k = 15.0;
    p->learning_rate = 0.2;
    p->delta = 0.05;
    p->p = 10;
    p->zmin[0] = -1.0; p->zmin[1] = -1.0; p->zmin[2] = -3.0;
    p->zmax[0] = 1.0;  p->zmax[1] = 1.0;  p->zmax[2] = 3.0;
    p->sigma = 2.0;
    p->u_max = 100.0;
    p->keep = 1.0;
}

void ann_reset(struct ann_state *st, const struct ann_params *p)
{
    for (int i = 0; i < ANN_MAX_CENTRES; i++) {
        st->W[i] = (i < p->p && i < 10) ? W0_SEED1[i] : 0.0;
        st->phi[i] = 0.0;
    }
    st->u2 = 0.0;
    st->d_hat = 0.0;
    st->px1 = st->px2 = 0.0;
    st->have_prev = 0;
}

void ann_forget_history(struct ann_state *st) { st->have_prev = 0; }

void ann_step(struct ann_state *st, const struct ann_params *prm, double x1, double x2, int adapt, int n,
              struct ann_out *out)
{
    const double Ts = prm->ts;
    const int p = prm->p;
    const double inv_s2 = 1.0 / (prm->sigma * prm->sigma);
    double span = (n == 1) ? Ts : Ts * n;

    double a0 = (x1 - prm->zmin[0]) / (prm->zmax[0] - prm->zmin[0]);
    double a1 = (x2 - prm->zmin[1]) / (prm->zmax[1] - prm->zmin[1]);
    double a2 = (st->d_hat - prm->zmin[2]) / (prm->zmax[2] - prm->zmin[2]);
    double fhat = 0.0;
    for (int i = 0; i < p; i++) {
        double c = (p == 1) ? 0.5 : (double)i / (double)(p - 1);
        double d0 = a0 - c, d1 = a1 - c, d2 = a2 - c;
        st->phi[i] = exp(-(d0 * d0 + d1 * d1 + d2 * d2) * inv_s2);
        fhat += st->W[i] * st->phi[i];
    }

    double dh, s;
    if (!st->have_prev) {
        dh = st->d_hat;
        s = prm->c1 * dh + st->u2;
    } else {
        double dx1 = (x1 - st->px1) / span;
        double dx2 = (x2 - st->px2) / span;
        dh = dx1 - 0.5 * (x2 + st->px2);
        s = prm->c1 * dx1 + dx2 + fhat + prm->c2 * x1;
    }

    double g = ann_G(x1, x2), q = ann_Q(x1, x2);
    double ua = -g - prm->c1 * x2 - fhat - prm->c2 * x1;
    double v = ua + st->u2;
    double u = v / q;
    if (prm->u_max > 0.0 && fabs(u) > prm->u_max) u = copysign(prm->u_max, u);

    out->u2_used = st->u2;
    if (adapt) {
        double gain = Ts * prm->learning_rate * s;
        for (int i = 0; i < p; i++) st->W[i] = prm->keep * st->W[i] + gain * st->phi[i];
        double sg = s / (fabs(s) + prm->delta);
        double du2 = -prm->c1 * fhat - prm->k * sg;
        st->u2 = st->u2 + Ts * du2;
    }
    st->d_hat = dh;
    st->px1 = x1;
    st->px2 = x2;
    st->have_prev = 1;

    out->u = u;
    out->s = s;
    out->d_hat = dh;
    out->fhat = fhat;
    out->u1 = ua;
}
