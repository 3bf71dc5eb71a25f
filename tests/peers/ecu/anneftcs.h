/* ANNEFTCS firmware step, written from docs/ecu.md ("The controller: ANNEFTCS", "One step"). */
#ifndef ECU_ANNEFTCS_H
#define ECU_ANNEFTCS_H

#define ANN_MAX_CENTRES 32

struct ann_params {
    double ts;            /* controller period = plant period, s */
    double c1, c2, k;     /* surface and switching gains */
    double learning_rate; /* 1/gamma */
    double delta;         /* boundary layer of the smooth sign */
    int p;                /* number of RBF centres */
    double zmin[3], zmax[3];
    double sigma;
    double u_max;         /* |u| limit (has_u_max when > 0) */
    double keep;          /* 1.0: the paper's law, no leakage */
};

struct ann_state {
    double W[ANN_MAX_CENTRES];
    double phi[ANN_MAX_CENTRES];
    double u2, d_hat, px1, px2;
    int have_prev;
};

struct ann_out {
    double u, s, d_hat, fhat, u1, u2_used;
};

void ann_params_paper_sec5_2(struct ann_params *p, double ts);
void ann_reset(struct ann_state *st, const struct ann_params *p);
void ann_forget_history(struct ann_state *st); /* the previous sample is forgotten; W, u2, d_hat kept */
void ann_step(struct ann_state *st, const struct ann_params *p, double x1, double x2, int adapt, int n,
              struct ann_out *out);

/* system21: G = -x1 - 3 x2 + exp(0.8 x1), Q = 1 */
double ann_G(double x1, double x2);
double ann_Q(double x1, double x2);

#endif
