#include "cs_calib.h"

#include <math.h>
#include <string.h>

#include "cs_math.h"

/* Each state's variance grows by (this x its prior sigma)^2 per second, so the filter never freezes
 * (tyres warm, pressures change); the gyro bias has its own random walk. */
#define CS_CALIB_DRIFT_PER_SQRT_S 0.002
/* An innovation beyond this Mahalanobis^2 is a glitch (a kerb, a wheel in the air), not calibration.
 * Far out in the tails, so it does not bias what is learnt. */
#define CS_CALIB_OUTLIER_D2 50.0
/* Time constant of the lagged yaw-rate regressor (s): long enough to average the gyro's noise over
 * several samples, short against a corner's entry. */
#define CS_CALIB_RATE_LP_TAU_S 0.05
/* Every state stays within this many prior sigmas: the nominal car is a prior, not the truth, but a
 * car is never this far from it; a bound keeps a bad stretch of data from running away with one. */
#define CS_CALIB_MAX_PRIOR_SIGMAS 6.0

static double prior_sigma(const cs_params_t *p, int i) {
    switch (i) {
    case CS_CAL_GYRO_BIAS: return p->gyro_bias_sigma_radps;
    case CS_CAL_DIFF_SCALE: return p->wheel_diff_scale_sigma;
    case CS_CAL_DIFF_OFFSET: return p->wheel_diff_offset_sigma_radpm;
    case CS_CAL_STEER_OFFSET: return p->steer_offset_sigma_rad;
    case CS_CAL_UNDERSTEER: return p->understeer_sigma_radpmps2;
    default: return 0.0;
    }
}

void cs_calib_init(const cs_params_t *p, cs_calib_t *c) {
    memset(c, 0, sizeof *c);
    for (int i = 0; i < CS_CALIB_N; i++) {
        double s = prior_sigma(p, i);
        c->P[i][i] = s * s;
    }
}

/* Kinematic yaw rate with the learnt steering offset and understeer, and its partial derivatives. */
typedef struct {
    double rate_radps;
    double d_steer;      /* d rate / d measured steer (= -d rate / d steering offset) */
    double d_understeer; /* d rate / d k, with the lagged rate for the rate in it (see rate_lp_radps) */
} cs_kin_t;

static cs_kin_t kinematic(const cs_params_t *p, const cs_calib_t *c, const cs_calib_input_t *in) {
    cs_kin_t k;
    double t = cs_tan(in->steer_rad - c->x[CS_CAL_STEER_OFFSET]);
    double v = in->speed_mps;
    double den = p->wheelbase_m + c->x[CS_CAL_UNDERSTEER] * v * v;
    if (den < 0.5 * p->wheelbase_m) {
        den = 0.5 * p->wheelbase_m; /* an oversteer estimate never makes the car spin */
    }
    k.rate_radps = v * t / den;
    k.d_steer = v * (1.0 + t * t) / den;
    k.d_understeer = -c->rate_lp_radps * v * v / den;
    return k;
}

/* Variance of the kinematic rate from steering noise and what the model leaves out (slip angles
 * beyond a linear understeer gradient). */
static double kin_var(const cs_params_t *p, const cs_kin_t *k) {
    double ds = k->d_steer * p->steer_sigma_rad;
    double model = p->kin_model_sigma_rel * k->rate_radps;
    return ds * ds + model * model + 1e-12;
}

static double wheel_var(const cs_params_t *p) {
    double s = p->wheel_speed_sigma_mps / p->track_width_m;
    return 2.0 * s * s + 1e-12;
}

void cs_calib_yaw_rate(const cs_params_t *p, const cs_calib_t *c, const cs_calib_input_t *in, double *rate_radps,
                       double *var_radps2) {
    if (in->standstill) {
        *rate_radps = 0.0; /* zero-velocity update: a car whose wheels stand does not turn */
        *var_radps2 = 0.0;
        return;
    }
    if (in->has_gyro) {
        *rate_radps = in->gyro_radps - c->x[CS_CAL_GYRO_BIAS];
        *var_radps2 = p->yaw_rate_sigma_radps * p->yaw_rate_sigma_radps + c->P[CS_CAL_GYRO_BIAS][CS_CAL_GYRO_BIAS];
        return;
    }
    double v = in->speed_mps;
    double scale = 1.0 + c->x[CS_CAL_DIFF_SCALE];
    double rw = (in->wheel_yaw_radps - v * c->x[CS_CAL_DIFF_OFFSET]) / scale;
    double vw = (wheel_var(p) + v * v * c->P[CS_CAL_DIFF_OFFSET][CS_CAL_DIFF_OFFSET] +
                 rw * rw * c->P[CS_CAL_DIFF_SCALE][CS_CAL_DIFF_SCALE]) /
                (scale * scale);
    cs_kin_t k = kinematic(p, c, in);
    double vk = kin_var(p, &k) + k.d_steer * k.d_steer * c->P[CS_CAL_STEER_OFFSET][CS_CAL_STEER_OFFSET] +
                k.d_understeer * k.d_understeer * c->P[CS_CAL_UNDERSTEER][CS_CAL_UNDERSTEER];
    *rate_radps = (rw * vk + k.rate_radps * vw) / (vw + vk);
    *var_radps2 = vw * vk / (vw + vk);
}

double cs_calib_heading_var_rate(const cs_params_t *p, const cs_calib_t *c, const cs_calib_input_t *in) {
    if (in->standstill) {
        return 0.0;
    }
    /* Without a gyro nothing is learnt while moving, so nothing shrinks: the configured noise covers it. */
    double var = in->has_gyro ? c->P[CS_CAL_GYRO_BIAS][CS_CAL_GYRO_BIAS] : 0.0;
    return var * p->calib_heading_corr_s;
}

/* The variances' growth over dt_s (0 for the first sample: nothing to grow over). */
static void drift(const cs_params_t *p, cs_calib_t *c, double dt_s) {
    if (dt_s > 0.0) {
        for (int i = 0; i < CS_CALIB_N; i++) {
            double s = prior_sigma(p, i) * CS_CALIB_DRIFT_PER_SQRT_S;
            c->P[i][i] += s * s * dt_s;
        }
        c->P[CS_CAL_GYRO_BIAS][CS_CAL_GYRO_BIAS] += p->gyro_bias_walk_radps * p->gyro_bias_walk_radps * dt_s;
        for (int i = 0; i < CS_CALIB_N; i++) {
            /* Never less certain than the prior: scale the state's row and column together, which
             * keeps P positive definite (capping the diagonal alone would not). */
            double cap = prior_sigma(p, i) * prior_sigma(p, i);
            if (c->P[i][i] > cap && cap > 0.0) {
                double f = cs_sqrt(cap / c->P[i][i]);
                for (int j = 0; j < CS_CALIB_N; j++) {
                    c->P[i][j] *= f;
                    c->P[j][i] *= f;
                }
            }
        }
    }
}

/* PH^T (n x m) for the m rows of H. */
static void kf_cov_ht(const cs_calib_t *c, int m, double h[2][CS_CALIB_N], double ph[CS_CALIB_N][2]) {
    for (int i = 0; i < CS_CALIB_N; i++) {
        for (int a = 0; a < m; a++) {
            for (int j = 0; j < CS_CALIB_N; j++) {
                ph[i][a] += c->P[i][j] * h[a][j];
            }
        }
    }
}

/* S^-1 for S = H P H^T + R (the unit matrix past m), and the innovation's Mahalanobis^2 nu^T S^-1 nu.
 * False for a singular S. */
static bool kf_innovation(int m, const double nu[2], double h[2][CS_CALIB_N], double ph[CS_CALIB_N][2], double r[2][2],
                          double si[2][2], double *d2) {
    double s[2][2] = {{1.0, 0.0}, {0.0, 1.0}};
    for (int a = 0; a < m; a++) {
        for (int b = 0; b < m; b++) {
            double v = r[a][b];
            for (int j = 0; j < CS_CALIB_N; j++) {
                v += h[a][j] * ph[j][b];
            }
            s[a][b] = v;
        }
    }
    double det = s[0][0] * s[1][1] - s[0][1] * s[1][0];
    if (!(det > 0.0) || !(s[0][0] > 0.0)) {
        return false;
    }
    si[0][0] = s[1][1] / det, si[0][1] = -s[0][1] / det;
    si[1][0] = -s[1][0] / det, si[1][1] = s[0][0] / det;
    if (m == 1) {
        si[0][0] = 1.0 / s[0][0];
    }
    double q = 0.0;
    for (int a = 0; a < m; a++) {
        for (int b = 0; b < m; b++) {
            q += nu[a] * si[a][b] * nu[b];
        }
    }
    *d2 = q;
    return true;
}

/* The gain K = PH^T S^-1 and the state's step x += K nu. */
static void kf_gain_step(cs_calib_t *c, int m, const double nu[2], double ph[CS_CALIB_N][2], double si[2][2],
                         double k[CS_CALIB_N][2]) {
    for (int i = 0; i < CS_CALIB_N; i++) {
        for (int a = 0; a < m; a++) {
            for (int b = 0; b < m; b++) {
                k[i][a] += ph[i][b] * si[b][a];
            }
            c->x[i] += k[i][a] * nu[a];
        }
    }
}

/* P := (I - K H) P (I - K H)^T + K R K^T, symmetrised. */
static void kf_joseph(cs_calib_t *c, int m, double h[2][CS_CALIB_N], double r[2][2], double k[CS_CALIB_N][2]) {
    double ikh[CS_CALIB_N][CS_CALIB_N], t[CS_CALIB_N][CS_CALIB_N], np[CS_CALIB_N][CS_CALIB_N];
    for (int i = 0; i < CS_CALIB_N; i++) {
        for (int j = 0; j < CS_CALIB_N; j++) {
            double v = (i == j) ? 1.0 : 0.0;
            for (int a = 0; a < m; a++) {
                v -= k[i][a] * h[a][j];
            }
            ikh[i][j] = v;
        }
    }
    for (int i = 0; i < CS_CALIB_N; i++) {
        for (int j = 0; j < CS_CALIB_N; j++) {
            double v = 0.0;
            for (int l = 0; l < CS_CALIB_N; l++) {
                v += ikh[i][l] * c->P[l][j];
            }
            t[i][j] = v;
        }
    }
    for (int i = 0; i < CS_CALIB_N; i++) {
        for (int j = 0; j < CS_CALIB_N; j++) {
            double v = 0.0;
            for (int l = 0; l < CS_CALIB_N; l++) {
                v += t[i][l] * ikh[j][l];
            }
            for (int a = 0; a < m; a++) {
                for (int b = 0; b < m; b++) {
                    v += k[i][a] * r[a][b] * k[j][b];
                }
            }
            np[i][j] = v;
        }
    }
    for (int i = 0; i < CS_CALIB_N; i++) {
        for (int j = 0; j < CS_CALIB_N; j++) {
            c->P[i][j] = 0.5 * (np[i][j] + np[j][i]);
        }
    }
}

/* One Kalman update with m (1 or 2) scalar measurements: innovation nu, rows of H, noise R.
 * Joseph form, symmetrised. Returns false (nothing changed) for an outlier or a singular S. */
static bool kf_update(cs_calib_t *c, int m, const double nu[2], double h[2][CS_CALIB_N], double r[2][2]) {
    double ph[CS_CALIB_N][2] = {{0}};
    kf_cov_ht(c, m, h, ph);
    double si[2][2];
    double d2;
    if (!kf_innovation(m, nu, h, ph, r, si, &d2)) {
        return false;
    }
    if (d2 > CS_CALIB_OUTLIER_D2) {
        c->n_rejected++;
        return false;
    }
    double k[CS_CALIB_N][2] = {{0}};
    kf_gain_step(c, m, nu, ph, si, k);
    kf_joseph(c, m, h, r, k);
    return true;
}

double cs_calib_speed_mps(const cs_params_t *p, const cs_calib_t *c, const cs_calib_input_t *in) {
    if (!p->speed_scale_from_wheel_yaw || !in->has_gyro) {
        return in->speed_mps;
    }
    /* Rear-wheel yaw reads r R_nominal / R_true = r (1 + s) when the track width is right, so the
     * speed the nominal radius gives is the true one times (1 + s). */
    return in->speed_mps / (1.0 + c->x[CS_CAL_DIFF_SCALE]);
}

/* Moving with a gyro: (gyro - rear-wheel yaw) and (gyro - kinematic yaw) share the gyro's noise. */
static void update_moving_gyro(const cs_params_t *p, cs_calib_t *c, const cs_calib_input_t *in, bool use_kin) {
    double h[2][CS_CALIB_N] = {{0}};
    double r[2][2] = {{0}};
    double nu[2];
    double vg = p->yaw_rate_sigma_radps * p->yaw_rate_sigma_radps;
    double v = in->speed_mps;
    double rate = c->rate_lp_radps; /* the yaw the wheels and the steering see (lagged: no shared noise) */
    /* gyro - w = b - s r - o v */
    nu[0] = (in->gyro_radps - in->wheel_yaw_radps) -
            (c->x[CS_CAL_GYRO_BIAS] - c->x[CS_CAL_DIFF_SCALE] * rate - c->x[CS_CAL_DIFF_OFFSET] * v);
    h[0][CS_CAL_GYRO_BIAS] = 1.0;
    h[0][CS_CAL_DIFF_SCALE] = -rate;
    h[0][CS_CAL_DIFF_OFFSET] = -v;
    r[0][0] = vg + wheel_var(p);
    int m = 1;
    if (use_kin) {
        /* gyro = kin(d0, k) + b */
        cs_kin_t k = kinematic(p, c, in);
        nu[1] = in->gyro_radps - (k.rate_radps + c->x[CS_CAL_GYRO_BIAS]);
        h[1][CS_CAL_GYRO_BIAS] = 1.0;
        h[1][CS_CAL_STEER_OFFSET] = -k.d_steer;
        h[1][CS_CAL_UNDERSTEER] = k.d_understeer;
        r[1][1] = vg + kin_var(p, &k);
        r[0][1] = r[1][0] = vg;
        m = 2;
    }
    (void)kf_update(c, m, nu, h, r);
}

/* Keep every state within CS_CALIB_MAX_PRIOR_SIGMAS of the nominal car. */
static void bound(const cs_params_t *p, cs_calib_t *c) {
    for (int i = 0; i < CS_CALIB_N; i++) {
        double lim = CS_CALIB_MAX_PRIOR_SIGMAS * prior_sigma(p, i);
        if (c->x[i] > lim) {
            c->x[i] = lim;
        } else if (c->x[i] < -lim) {
            c->x[i] = -lim;
        }
    }
}

/* The lagged rate regressor, updated after this sample taught what it could. */
static void track_rate(const cs_params_t *p, cs_calib_t *c, const cs_calib_input_t *in, double dt_s) {
    double rate, var;
    cs_calib_yaw_rate(p, c, in, &rate, &var);
    double a = dt_s / (CS_CALIB_RATE_LP_TAU_S + dt_s);
    c->rate_lp_radps += a * (rate - c->rate_lp_radps);
}

static void learn(const cs_params_t *p, cs_calib_t *c, const cs_calib_input_t *in);

void cs_calib_update(const cs_params_t *p, cs_calib_t *c, const cs_calib_input_t *in) {
    if (!p->calib_enabled) {
        return;
    }
    /* One time step for both the variances' drift and the lagged-rate filter (the latter assumes 10 ms
     * for the first sample). */
    double dt_s = c->have_last && in->stamp_us > c->last_us ? (double)(in->stamp_us - c->last_us) * 1e-6 : 0.0;
    drift(p, c, dt_s);
    c->last_us = in->stamp_us;
    c->have_last = true;
    learn(p, c, in);
    bound(p, c);
    track_rate(p, c, in, dt_s > 0.0 ? dt_s : 0.01);
}

static void learn(const cs_params_t *p, cs_calib_t *c, const cs_calib_input_t *in) {
    if (in->standstill) {
        if (in->has_gyro) {
            double h[2][CS_CALIB_N] = {{0}};
            double r[2][2] = {{p->yaw_rate_sigma_radps * p->yaw_rate_sigma_radps, 0.0}, {0.0, 0.0}};
            double nu[2] = {in->gyro_radps - c->x[CS_CAL_GYRO_BIAS], 0.0};
            h[0][CS_CAL_GYRO_BIAS] = 1.0;
            if (kf_update(c, 1, nu, h, r)) {
                c->n_standstill++;
            }
        }
        return;
    }
    if (in->speed_mps < p->calib_min_speed_mps) {
        return; /* creeping: wheel quantisation swamps everything */
    }
    double rate_guess = in->has_gyro ? in->gyro_radps - c->x[CS_CAL_GYRO_BIAS] : in->wheel_yaw_radps;
    /* Near the tyres' limit the linear understeer model fails: steering says nothing reliable there. */
    bool use_kin = fabs(rate_guess * in->speed_mps) <= p->calib_max_lat_accel_mps2;
    /* Without a gyro nothing moving is learnt: rear wheels against steering tell only the difference
     * of their errors (a radius mismatch looks like a steering offset), and learning along that
     * unobservable direction drifts. The yaw rate is then the two nominal sources fused. */
    if (in->has_gyro) {
        update_moving_gyro(p, c, in, use_kin);
        c->n_moving++;
    }
}
