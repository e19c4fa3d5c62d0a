#include "cs_motion.h"

#include <math.h>

#include "cs_math.h"

void cs_motion_identity(cs_motion_t *m) {
    m->dx_m = 0.0;
    m->dy_m = 0.0;
    m->dyaw_rad = 0.0;
    m->dist_m = 0.0;
    m->turn_rad = 0.0;
    m->accel_mps2 = 0.0;
}

void cs_motion_compose(cs_motion_t *acc, const cs_motion_t *seg) {
    double s, c;
    cs_sincos(acc->dyaw_rad, &s, &c);
    acc->dx_m += c * seg->dx_m - s * seg->dy_m;
    acc->dy_m += s * seg->dx_m + c * seg->dy_m;
    acc->dyaw_rad = cs_wrap_pi(acc->dyaw_rad + seg->dyaw_rad);
    acc->dist_m += seg->dist_m;
    acc->turn_rad += seg->turn_rad;
}

void cs_motion_arc(double speed_mps, double yaw_rate_radps, double dt_s, cs_motion_t *out) {
    double dyaw = yaw_rate_radps * dt_s;
    double dist = speed_mps * dt_s;
    if (fabs(dyaw) < 1e-9) {
        /* Second-order expansion of the arc: exact to rounding for such small angles. */
        out->dx_m = dist * (1.0 - dyaw * dyaw / 6.0);
        out->dy_m = dist * dyaw * 0.5;
    } else {
        /* 1 - cos(a) = 2 sin^2(a/2): no cancellation for small turns. */
        double radius = dist / dyaw;
        double h = cs_sin(0.5 * dyaw);
        out->dx_m = radius * cs_sin(dyaw);
        out->dy_m = radius * 2.0 * h * h;
    }
    out->dyaw_rad = dyaw;
    out->dist_m = fabs(dist);
    out->turn_rad = fabs(dyaw);
    out->accel_mps2 = 0.0;
}

cs_pose_t cs_pose_apply(cs_pose_t pose, const cs_motion_t *m) {
    double s, c;
    cs_sincos(pose.yaw_rad, &s, &c);
    cs_pose_t out;
    out.x_m = pose.x_m + c * m->dx_m - s * m->dy_m;
    out.y_m = pose.y_m + s * m->dx_m + c * m->dy_m;
    out.yaw_rad = cs_wrap_pi(pose.yaw_rad + m->dyaw_rad);
    return out;
}

double cs_motion_speed_mps(const cs_params_t *p, const cs_odom_sample_t *s) {
    /* The rear wheels roll on the rear axle's arc; the front wheels on the steered arc, longer by
     * 1/cos(steer). Averaging left and right cancels the track-width difference to first order. */
    double rear = 0.5 * (s->wheel_rl_radps + s->wheel_rr_radps) * p->wheel_radius_m;
    double front = 0.5 * (s->wheel_fl_radps + s->wheel_fr_radps) * p->wheel_radius_m * cs_cos(s->steer_rad);
    return 0.5 * (rear + front);
}

/* Variance of the kinematic yaw rate from the steering sigma: d(kin)/d(steer) = v (1 + tan^2) / L. */
static double kin_var(const cs_params_t *p, double speed_mps, double t) {
    double dkin = fabs(speed_mps) * (1.0 + t * t) / p->wheelbase_m * p->steer_sigma_rad;
    return dkin * dkin + 1e-12;
}

double cs_motion_yaw_rate_radps(const cs_params_t *p, double speed_mps, double steer_rad, bool has_yaw_rate,
                                double yaw_rate_radps, double yaw_bias_var_radps2) {
    double t = cs_tan(steer_rad);
    double kin = speed_mps * t / p->wheelbase_m;
    if (!has_yaw_rate) {
        return kin;
    }
    double var_kin = kin_var(p, speed_mps, t);
    double var_gyro = p->yaw_rate_sigma_radps * p->yaw_rate_sigma_radps + yaw_bias_var_radps2;
    return (kin * var_gyro + yaw_rate_radps * var_kin) / (var_kin + var_gyro);
}

void cs_gyro_bias_init(const cs_params_t *p, cs_gyro_bias_t *g) {
    g->bias_radps = 0.0;
    g->var_radps2 = p->gyro_bias_sigma_radps * p->gyro_bias_sigma_radps;
    g->last_us = 0;
    g->have_last = false;
    g->n_updates = 0;
}

void cs_gyro_bias_update(const cs_params_t *p, cs_gyro_bias_t *g, cs_time_us_t stamp_us, double speed_mps,
                         double steer_rad, double yaw_rate_radps) {
    if (!(p->gyro_bias_sigma_radps > 0.0)) {
        return;
    }
    if (g->have_last && stamp_us > g->last_us) {
        double dt_s = (double)(stamp_us - g->last_us) * 1e-6;
        g->var_radps2 += p->gyro_bias_walk_radps * p->gyro_bias_walk_radps * dt_s;
        double cap = p->gyro_bias_sigma_radps * p->gyro_bias_sigma_radps;
        if (g->var_radps2 > cap) {
            g->var_radps2 = cap; /* never less certain than the prior */
        }
    }
    g->last_us = stamp_us;
    g->have_last = true;
    double t = cs_tan(steer_rad);
    double kin = speed_mps * t / p->wheelbase_m;
    /* Hard cornering is where tyre slip makes the kinematic rate wrong: learn only below the limit. */
    if (fabs(speed_mps * kin) > p->gyro_bias_max_lat_accel_mps2) {
        return;
    }
    double r = p->yaw_rate_sigma_radps * p->yaw_rate_sigma_radps + kin_var(p, speed_mps, t);
    double s = g->var_radps2 + r;
    double nu = (yaw_rate_radps - kin) - g->bias_radps;
    if (nu * nu > 25.0 * s) {
        return; /* a 5-sigma residual is a glitch (or slip), not bias */
    }
    double k = g->var_radps2 / s;
    g->bias_radps += k * nu;
    g->var_radps2 *= (1.0 - k);
    if (g->n_updates < UINT32_MAX) {
        g->n_updates++;
    }
}

void cs_motion_sigmas(const cs_params_t *p, const cs_motion_t *m, double *along_m, double *cross_m, double *yaw_rad) {
    /* Wheel slip makes the wheel-speed distance err in proportion to the acceleration, and in one
     * direction for a whole acceleration phase: a sigma that grows with |a| covers it. */
    *along_m = (p->noise_along_per_m + p->noise_along_per_mps2 * m->accel_mps2) * m->dist_m + p->noise_floor_m;
    *cross_m = p->noise_cross_per_m * m->dist_m + p->noise_floor_m;
    *yaw_rad = p->noise_yaw_per_m * m->dist_m + p->noise_yaw_per_rad * m->turn_rad + p->noise_floor_rad;
}

void cs_motion_covariance(const cs_params_t *p, const cs_motion_t *m, double yaw_rad, double q[3][3]) {
    double sa, sc, sy;
    cs_motion_sigmas(p, m, &sa, &sc, &sy);
    double s, c;
    cs_sincos(yaw_rad, &s, &c);
    double va = sa * sa, vc = sc * sc;
    q[0][0] = c * c * va + s * s * vc;
    q[1][1] = s * s * va + c * c * vc;
    q[0][1] = q[1][0] = c * s * (va - vc);
    q[0][2] = q[2][0] = 0.0;
    q[1][2] = q[2][1] = 0.0;
    q[2][2] = sy * sy;
}
