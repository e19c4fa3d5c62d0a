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
    /* Kinematic yaw rate v tan(d) / L; a yaw-rate measurement pulls the fused value toward it. */
    double kin = cs_motion_yaw_rate_radps(&p, v, steer, false, 0.0, 0.0);
    CS_CHECK_NEAR(kin, v * tan(steer) / p.wheelbase_m, 1e-12);
    double fused = cs_motion_yaw_rate_radps(&p, v, steer, true, kin + 0.1, 0.0);
    CS_CHECK(fused > kin && fused < kin + 0.1);
    /* At standstill the kinematic rate is exact (zero), so it dominates any gyro offset. */
    CS_CHECK_NEAR(cs_motion_yaw_rate_radps(&p, 0.0, 0.3, true, 0.05, 0.0), 0.0, 1e-6);
}

static void noise_grows_with_distance_and_turning(void) {
    cs_params_t p;
    cs_params_default(&p);
    cs_motion_t a, b, c;
    cs_motion_arc(5.0, 0.0, 0.1, &a);
    cs_motion_arc(5.0, 0.0, 1.0, &b);
    cs_motion_arc(5.0, 1.0, 1.0, &c);
    double sa1, sc1, sy1, sa2, sc2, sy2, sa3, sc3, sy3;
    cs_motion_sigmas(&p, &a, &sa1, &sc1, &sy1);
    cs_motion_sigmas(&p, &b, &sa2, &sc2, &sy2);
    cs_motion_sigmas(&p, &c, &sa3, &sc3, &sy3);
    CS_CHECK(sa2 > sa1 && sc2 > sc1 && sy2 > sy1);
    CS_CHECK(sy3 > sy2);
    double q[3][3];
    cs_motion_covariance(&p, &b, CS_HALF_PI, q);
    /* Heading +y: along-track variance lands on y. */
    CS_CHECK_NEAR(q[1][1], sa2 * sa2, 1e-15);
    CS_CHECK_NEAR(q[0][0], sc2 * sc2, 1e-15);
}

/* The gyro bias estimate converges to the true bias: fast at standstill (the kinematic rate is exactly
 * zero there), and while driving a noisy, steered course; it ignores hard cornering. */
static void gyro_bias_converges(void) {
    cs_params_t p;
    cs_params_default(&p);
    CS_CHECK(p.gyro_bias_sigma_radps > 0.0); /* on by default */
    const double bias = 0.00175;             /* 0.1 deg/s */
    cs_rng_t rng;
    cs_rng_seed(&rng, 7);
    cs_gyro_bias_t g;
    cs_gyro_bias_init(&p, &g);
    CS_CHECK_NEAR(g.bias_radps, 0.0, 0.0);
    cs_time_us_t t = 0;
    /* 1 s standing still at 100 Hz. */
    for (int i = 0; i < 100; i++, t += 10000) {
        cs_gyro_bias_update(&p, &g, t, 0.0, 0.0, bias + p.yaw_rate_sigma_radps * cs_rng_gauss(&rng));
    }
    CS_CHECK_NEAR(g.bias_radps, bias, 4.0 * p.yaw_rate_sigma_radps / 10.0); /* 4 sigma of a 100-sample mean */
    /* Reset, then 60 s of driving at 8 m/s with a slowly weaving, noisily measured steering angle. */
    cs_gyro_bias_init(&p, &g);
    double worst_late = 0.0;
    for (int i = 0; i < 6000; i++, t += 10000) {
        double steer = 0.05 * cs_sin(0.01 * (double)i);
        double v = 8.0;
        double rate = v * cs_tan(steer) / p.wheelbase_m;
        double steer_meas = steer + p.steer_sigma_rad * cs_rng_gauss(&rng);
        cs_gyro_bias_update(&p, &g, t, v, steer_meas, rate + bias + p.yaw_rate_sigma_radps * cs_rng_gauss(&rng));
        if (i > 3000 && fabs(g.bias_radps - bias) > worst_late) {
            worst_late = fabs(g.bias_radps - bias);
        }
    }
    CS_CHECK(worst_late < 0.3 * bias);
    CS_CHECK(g.var_radps2 < 2e-7); /* sigma under 0.45 mrad/s: the random walk keeps it from zero */
    /* Hard cornering (lateral acceleration above the limit) teaches nothing, even a wildly off rate. */
    double before = g.bias_radps;
    uint32_t n_before = g.n_updates;
    double steer = 0.3, v = 10.0; /* v^2 tan(steer) / L ~ 20 m/s^2 */
    cs_gyro_bias_update(&p, &g, t, v, steer, v * cs_tan(steer) / p.wheelbase_m + 0.5);
    CS_CHECK_NEAR(g.bias_radps, before, 0.0);
    CS_CHECK_EQ_INT(g.n_updates, n_before);
    /* Off when the prior sigma is zero. */
    p.gyro_bias_sigma_radps = 0.0;
    cs_gyro_bias_init(&p, &g);
    cs_gyro_bias_update(&p, &g, t, 0.0, 0.0, 0.1);
    CS_CHECK_NEAR(g.bias_radps, 0.0, 0.0);
}

/* End to end through cs_slam: a straight, standing start with a biased gyro. With the bias learnt,
 * the heading stays put; the old 90 %-gyro fusion without it drifted by the bias times the time. */
static cs_slam_t g_slam;
static double heading_after_drive(const cs_params_t *p) {
    cs_pose_t start = {0.0, 0.0, 0.0};
    if (cs_slam_init(&g_slam, CS_ALGO_EKF, p, start, 1) != CS_OK) {
        return 1e9;
    }
    cs_rng_t rng;
    cs_rng_seed(&rng, 3);
    const double bias = 0.00175;
    for (int i = 0; i < 3000; i++) { /* 2 s standing, then 28 s at 10 m/s, straight */
        double v = i < 200 ? 0.0 : 10.0;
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
    p.gyro_bias_sigma_radps = 0.0;
    double without = heading_after_drive(&p);
    CS_CHECK(fabs(with) < 0.005);   /* < 0.3 deg after 30 s */
    CS_CHECK(fabs(without) > 0.02); /* the bias alone: ~0.9 x 0.00175 rad/s x 28 s = 0.044 rad */
}

/* Wheel slip grows with acceleration: so does the along-track sigma. */
static void along_noise_grows_with_acceleration(void) {
    cs_params_t p;
    cs_params_default(&p);
    cs_motion_t m;
    cs_motion_arc(5.0, 0.0, 0.1, &m);
    double sa0, sc0, sy0, sa1, sc1, sy1;
    cs_motion_sigmas(&p, &m, &sa0, &sc0, &sy0);
    m.accel_mps2 = 4.0;
    cs_motion_sigmas(&p, &m, &sa1, &sc1, &sy1);
    CS_CHECK_NEAR(sa1 - sa0, p.noise_along_per_mps2 * 4.0 * m.dist_m, 1e-15);
    CS_CHECK_NEAR(sc1, sc0, 0.0);
    CS_CHECK_NEAR(sy1, sy0, 0.0);
}

CS_TEST_MAIN(CS_CASE(straight_line), CS_CASE(quarter_circle), CS_CASE(composition_equals_one_arc),
             CS_CASE(tiny_rate_is_continuous), CS_CASE(wheel_speeds_to_speed),
             CS_CASE(noise_grows_with_distance_and_turning), CS_CASE(gyro_bias_converges),
             CS_CASE(biased_gyro_does_not_drift_heading), CS_CASE(along_noise_grows_with_acceleration))
