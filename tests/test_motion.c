/* Motion model against closed-form arcs and straight lines. */
#include <math.h>

#include "coneslam/cs_params.h"
#include "cs_math.h"
#include "coneslam/cs_slam.h"
#include "cs_motion.h"
#include "cs_rng.h"
#include "cs_test.h"

static void straight_line(void) {
    cs_motion_t m;
    cs_motion_arc(10.0, 0.0, 0.5, &m);
    CS_CHECK_NEAR(m.dx_m, 5.0, 1e-12);
    CS_CHECK_NEAR(m.dy_m, 0.0, 1e-12);
    CS_CHECK_NEAR(m.dyaw_rad, 0.0, 0.0);
    cs_pose_t p = {1.0, 2.0, CS_HALF_PI};
    cs_pose_t q = cs_pose_apply(p, &m);
    CS_CHECK_NEAR(q.x_m, 1.0, 1e-12);
    CS_CHECK_NEAR(q.y_m, 7.0, 1e-12);
}

static void quarter_circle(void) {
    /* Radius 10 m at 5 m/s: a quarter circle takes (pi/2 * 10) / 5 s and ends at (10, 10). */
    double r = 10.0, v = 5.0, w = v / r;
    double t = CS_HALF_PI * r / v;
    cs_motion_t m;
    cs_motion_arc(v, w, t, &m);
    CS_CHECK_NEAR(m.dx_m, 10.0, 1e-9);
    CS_CHECK_NEAR(m.dy_m, 10.0, 1e-9);
    CS_CHECK_NEAR(m.dyaw_rad, CS_HALF_PI, 1e-12);
    CS_CHECK_NEAR(m.dist_m, CS_HALF_PI * r, 1e-9);
}

static void composition_equals_one_arc(void) {
    /* 1000 pieces of 1 ms compose to the same arc as one piece of 1 s. */
    cs_motion_t acc, piece, whole;
    cs_motion_identity(&acc);
    for (int i = 0; i < 1000; i++) {
        cs_motion_arc(8.0, 0.7, 0.001, &piece);
        cs_motion_compose(&acc, &piece);
    }
    cs_motion_arc(8.0, 0.7, 1.0, &whole);
    CS_CHECK_NEAR(acc.dx_m, whole.dx_m, 1e-9);
    CS_CHECK_NEAR(acc.dy_m, whole.dy_m, 1e-9);
    CS_CHECK_NEAR(acc.dyaw_rad, whole.dyaw_rad, 1e-12);
    CS_CHECK_NEAR(acc.dist_m, 8.0, 1e-9);
    CS_CHECK_NEAR(acc.turn_rad, 0.7, 1e-12);
    /* Closed form: chord of a 0.7 rad arc of radius 8/0.7. */
    double rad = 8.0 / 0.7;
    CS_CHECK_NEAR(whole.dx_m, rad * sin(0.7), 1e-12);
    CS_CHECK_NEAR(whole.dy_m, rad * (1.0 - cos(0.7)), 1e-12);
}

static void tiny_rate_is_continuous(void) {
    /* Either side of the straight-line branch's threshold, and well above it, the lateral offset of
     * an arc is dist * dyaw / 2 to second order: no jump, no cancellation (1 - cos loses it all). */
    const double rates[] = {0.99e-9, 1.01e-9, 1e-7, 1e-5};
    for (int i = 0; i < 4; i++) {
        cs_motion_t a;
        cs_motion_arc(10.0, rates[i], 1.0, &a);
        double dyaw = rates[i];
        CS_CHECK_NEAR(a.dy_m / (10.0 * dyaw * 0.5), 1.0, 1e-9);
        CS_CHECK_NEAR(a.dx_m, 10.0, 1e-9);
    }
}

static void wheel_speeds_to_speed(void) {
    cs_params_t p;
    cs_params_default(&p);
    double v = 6.0, steer = 0.2;
    cs_odom_sample_t s = {0};
    s.wheel_rl_radps = s.wheel_rr_radps = v / p.wheel_radius_m;
    s.wheel_fl_radps = s.wheel_fr_radps = v / p.wheel_radius_m / cos(steer);
    s.steer_rad = steer;
    CS_CHECK_NEAR(cs_motion_speed_mps(&p, &s), v, 1e-12);
}

static void noise_grows_with_distance_time_and_turning(void) {
    cs_params_t p;
    cs_params_default(&p);
    cs_motion_t a, b, c;
    cs_motion_arc(5.0, 0.0, 0.1, &a);
    cs_motion_arc(5.0, 0.0, 1.0, &b);
    cs_motion_arc(5.0, 1.0, 1.0, &c);
    double qa[3][3], qb[3][3], qc[3][3];
    cs_motion_covariance(&p, &a, 0.0, qa);
    cs_motion_covariance(&p, &b, 0.0, qb);
    cs_motion_covariance(&p, &c, 0.0, qc);
    CS_CHECK(qb[0][0] > qa[0][0] && qb[1][1] > qa[1][1] && qb[2][2] > qa[2][2]);
    CS_CHECK(qc[2][2] > qb[2][2]);
    /* Heading 0: along track is x, across is y, and a heading error moves the end sideways (+y for a
     * turn to the left): positive y-yaw correlation, none between x and yaw. */
    CS_CHECK_NEAR(qb[0][0], (p.noise_along_m2_per_m) * 5.0, 1e-15);
    CS_CHECK(qb[1][2] > 0.0);
    CS_CHECK_NEAR(qb[0][2], 0.0, 1e-18);
    double d = 5.0, vy = qb[2][2];
    CS_CHECK_NEAR(qb[1][1], p.noise_cross_m2_per_m * d + vy * d * d / 3.0, 1e-15);
    CS_CHECK_NEAR(qb[1][2], vy * d / 2.0, 1e-15);
    /* Heading +y: along-track variance lands on y. */
    double q[3][3];
    cs_motion_covariance(&p, &b, CS_HALF_PI, q);
    CS_CHECK_NEAR(q[1][1], qb[0][0], 1e-15);
    CS_CHECK_NEAR(q[0][0], qb[1][1], 1e-15);
    /* Standing still, the heading still grows with time (what the calibration has not learnt). */
    cs_motion_t still;
    cs_motion_arc(0.0, 0.0, 2.0, &still);
    cs_motion_covariance(&p, &still, 0.0, q);
    CS_CHECK_NEAR(q[2][2], p.noise_yaw_rad2_per_s * 2.0, 1e-18);
}

/* The same stretch of road in one step or in ten: the same process covariance (random walks add), so
 * the filter's trust in odometry does not depend on the perception rate. */
static void noise_does_not_depend_on_the_step(void) {
    cs_params_t p;
    cs_params_default(&p);
    cs_motion_t whole, piece;
    cs_motion_arc(8.0, 0.0, 1.0, &whole);
    double qw[3][3], qp[3][3], sum[3][3] = {{0}};
    cs_motion_covariance(&p, &whole, 0.0, qw);
    cs_motion_arc(8.0, 0.0, 0.1, &piece);
    cs_motion_covariance(&p, &piece, 0.0, qp);
    for (int i = 0; i < 3; i++) {
        sum[i][i] = 10.0 * qp[i][i];
    }
    CS_CHECK_NEAR(sum[0][0], qw[0][0], 1e-15);
    CS_CHECK_NEAR(sum[2][2], qw[2][2], 1e-15);
    /* across track, the coupling term makes one long step more uncertain than ten short ones only by
     * the heading error carried within the step: the random-walk part is the same */
    CS_CHECK(sum[1][1] <= qw[1][1] && sum[1][1] >= p.noise_cross_m2_per_m * 8.0 - 1e-15);
}

/* End to end through cs_slam: a straight, standing start with a biased gyro. With the bias learnt at
 * standstill, the heading stays put; without calibration it drifts by the bias times the time. */
static cs_slam_t g_slam;
static double heading_after_drive(const cs_params_t *p) {
    cs_pose_t start = {0.0, 0.0, 0.0};
    if (cs_slam_init(&g_slam, CS_ALGO_EKF, p, start, 1) != CS_OK) {
        return 1e9;
    }
    cs_rng_t rng;
    cs_rng_seed(&rng, 3);
    const double bias = 0.00175;
    for (int i = 0; i < 3000; i++) { /* 5 s standing, then 25 s at 10 m/s, straight */
        double v = i < 500 ? 0.0 : 10.0;
        cs_odom_sample_t s = {0};
        s.stamp_us = (cs_time_us_t)i * 10000;
        s.wheel_fl_radps = s.wheel_fr_radps = s.wheel_rl_radps = s.wheel_rr_radps = v / p->wheel_radius_m;
        s.steer_rad = p->steer_sigma_rad * cs_rng_gauss(&rng);
        s.has_yaw_rate = true;
        s.yaw_rate_radps = bias + p->yaw_rate_sigma_radps * cs_rng_gauss(&rng);
        if (cs_slam_add_odometry(&g_slam, &s) != CS_OK) {
            return 1e9;
        }
        if (i % 7 == 6) {
            cs_frame_t f = {s.stamp_us, 0, NULL};
            if (cs_slam_add_frame(&g_slam, &f) != CS_OK) {
                return 1e9;
            }
        }
    }
    cs_pose_estimate_t e;
    if (cs_slam_get_pose(&g_slam, &e) != CS_OK) {
        return 1e9;
    }
    return e.pose.yaw_rad;
}

static void biased_gyro_does_not_drift_heading(void) {
    cs_params_t p;
    cs_params_default(&p);
    double with = heading_after_drive(&p);
    p.calib_enabled = 0;
    double without = heading_after_drive(&p);
    /* 5 s of standstill learn the bias to sigma 0.005 / sqrt(500) = 2.2e-4 rad/s; over 25 s at a
     * constant speed nothing tells the bias from a rear-wheel radius mismatch, so that is what is
     * left: 3 sigma = 0.017 rad. Uncalibrated: 0.00175 rad/s x 25 s = 0.044 rad. */
    CS_CHECK(fabs(with) < 0.017);
    CS_CHECK(fabs(without) > 0.035);
}

/* Wheel slip grows with acceleration: so does the along-track variance. */
static void along_noise_grows_with_acceleration(void) {
    cs_params_t p;
    cs_params_default(&p);
    cs_motion_t m;
    cs_motion_arc(5.0, 0.0, 0.1, &m);
    double q0[3][3], q1[3][3];
    cs_motion_covariance(&p, &m, 0.0, q0);
    m.accel_mps2 = 4.0;
    cs_motion_covariance(&p, &m, 0.0, q1);
    CS_CHECK_NEAR(q1[0][0] - q0[0][0], p.noise_along_slip_m2_per_m_mps2 * 4.0 * m.dist_m, 1e-15);
    CS_CHECK_NEAR(q1[1][1], q0[1][1], 0.0);
    CS_CHECK_NEAR(q1[2][2], q0[2][2], 0.0);
}

CS_TEST_MAIN(CS_CASE(straight_line), CS_CASE(quarter_circle), CS_CASE(composition_equals_one_arc),
             CS_CASE(tiny_rate_is_continuous), CS_CASE(wheel_speeds_to_speed),
             CS_CASE(noise_grows_with_distance_time_and_turning), CS_CASE(noise_does_not_depend_on_the_step),
             CS_CASE(biased_gyro_does_not_drift_heading), CS_CASE(along_noise_grows_with_acceleration))
