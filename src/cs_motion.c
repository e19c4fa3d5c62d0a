#include "cs_motion.h"

#include <math.h>

#include "cs_math.h"

void cs_motion_identity(cs_motion_t *m) {
    m->dx_m = 0.0;
    m->dy_m = 0.0;
    m->dyaw_rad = 0.0;
    m->dist_m = 0.0;
    m->turn_rad = 0.0;
    m->dt_s = 0.0;
    m->yaw_var_rad2 = 0.0;
    m->accel_mps2 = 0.0;
    m->gyro_bias_int_rad = 0.0;
    m->gyro_bias_dt_s = 0.0;
    m->gyro_bias_var_int_rad2ps = 0.0;
}

void cs_motion_compose(cs_motion_t *acc, const cs_motion_t *seg) {
    double s, c;
    cs_sincos(acc->dyaw_rad, &s, &c);
    acc->dx_m += c * seg->dx_m - s * seg->dy_m;
    acc->dy_m += s * seg->dx_m + c * seg->dy_m;
    acc->dyaw_rad = cs_wrap_pi(acc->dyaw_rad + seg->dyaw_rad);
    acc->dist_m += seg->dist_m;
    acc->turn_rad += seg->turn_rad;
    acc->dt_s += seg->dt_s;
    acc->yaw_var_rad2 += seg->yaw_var_rad2;
    acc->gyro_bias_int_rad += seg->gyro_bias_int_rad;
    acc->gyro_bias_dt_s += seg->gyro_bias_dt_s;
    acc->gyro_bias_var_int_rad2ps += seg->gyro_bias_var_int_rad2ps;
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
    out->dt_s = dt_s;
    out->yaw_var_rad2 = 0.0;
    out->accel_mps2 = 0.0;
    out->gyro_bias_int_rad = 0.0;
    out->gyro_bias_dt_s = 0.0;
    out->gyro_bias_var_int_rad2ps = 0.0;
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

void cs_motion_covariance(const cs_params_t *p, const cs_motion_t *m, double yaw_rad, double q[3][3]) {
    /* Random walks in distance, time and turning: variances add, so splitting a motion into more
     * steps (a faster perception rate) gives the same total. */
    double d = m->dist_m;
    double va = (p->noise_along_m2_per_m + p->noise_along_slip_m2_per_m_mps2 * m->accel_mps2) * d;
    double vc = p->noise_cross_m2_per_m * d;
    double vy = p->noise_yaw_rad2_per_m * d + p->noise_yaw_rad2_per_s * m->dt_s +
                p->noise_yaw_rad2_per_rad * m->turn_rad + m->yaw_var_rad2;
    /* A heading error that builds up over the motion moves its end sideways: integrating a random
     * walk in heading over the distance d adds vy d^2 / 3 across track, correlated vy d / 2 with
     * the heading. (Kept positive definite: det = vc vy + vy^2 d^2 / 12.) */
    double vl = vc + vy * d * d / 3.0;
    double cly = vy * d / 2.0;
    double s, c;
    cs_sincos(yaw_rad, &s, &c);
    q[0][0] = c * c * va + s * s * vl;
    q[1][1] = s * s * va + c * c * vl;
    q[0][1] = q[1][0] = c * s * (va - vl);
    q[0][2] = q[2][0] = -s * cly;
    q[1][2] = q[2][1] = c * cly;
    q[2][2] = vy;
}
