/* Sensor sync: interpolation, extrapolation, and every reject path. */
#include <math.h>
#include <string.h>

#include "coneslam/cs_slam.h"
#include "cs_math.h"
#include "cs_sync.h"
#include "cs_test.h"

static cs_params_t params(void) {
    cs_params_t p;
    cs_params_default(&p);
    return p;
}

static cs_odom_entry_t e(cs_time_us_t t, double v, double yaw_rate_radps) {
    cs_odom_entry_t x;
    memset(&x, 0, sizeof x);
    x.stamp_us = t;
    x.speed_mps = v;
    x.yaw_rate_radps = yaw_rate_radps;
    return x;
}

static void interpolates_speed_linearly(void) {
    cs_params_t p = params();
    cs_sync_t s;
    cs_sync_init(&s);
    bool folded;
    /* Speed ramps 0 -> 10 m/s over 1 s: distance to t is 5 t^2. */
    cs_odom_entry_t a = e(0, 0.0, 0.0), b = e(1000000, 10.0, 0.0);
    CS_CHECK_EQ_INT(cs_sync_push(&s, &a, &folded), CS_OK);
    CS_CHECK_EQ_INT(cs_sync_push(&s, &b, &folded), CS_OK);
    CS_CHECK_EQ_INT(cs_sync_check_frame(&s, &p, 500000), CS_OK);
    cs_motion_t m;
    bool extra;
    cs_sync_advance(&s, 500000, &m, &extra);
    CS_CHECK(!extra);
    /* One midpoint piece of a linear ramp is exact: 0.5 s at the 2.5 m/s midpoint speed. */
    CS_CHECK_NEAR(m.dx_m, 1.25, 1e-12);
    cs_sync_advance(&s, 1000000, &m, &extra);
    CS_CHECK_NEAR(m.dx_m, 3.75, 1e-12);
}

static void extrapolates_from_newest(void) {
    cs_params_t p = params();
    cs_sync_t s;
    cs_sync_init(&s);
    bool folded, extra;
    cs_odom_entry_t a = e(0, 4.0, 0.0), b = e(100000, 4.0, 0.0);
    (void)cs_sync_push(&s, &a, &folded);
    (void)cs_sync_push(&s, &b, &folded);
    CS_CHECK_EQ_INT(cs_sync_check_frame(&s, &p, 150000), CS_OK);
    cs_motion_t m;
    cs_sync_advance(&s, 150000, &m, &extra);
    CS_CHECK(extra);
    CS_CHECK_NEAR(m.dx_m, 0.6, 1e-12);
}

static void rejects(void) {
    cs_params_t p = params();
    cs_sync_t s;
    cs_sync_init(&s);
    CS_CHECK_EQ_INT(cs_sync_check_frame(&s, &p, 10), CS_E_NO_ODOM);
    bool folded, extra;
    cs_odom_entry_t a = e(1000, 1.0, 0.0), b = e(2000, 1.0, 0.0), old = e(1500, 1.0, 0.0);
    (void)cs_sync_push(&s, &a, &folded);
    (void)cs_sync_push(&s, &b, &folded);
    CS_CHECK_EQ_INT(cs_sync_push(&s, &old, &folded), CS_E_STALE);
    CS_CHECK_EQ_INT(cs_sync_push(&s, &b, &folded), CS_E_STALE);    /* equal stamp */
    CS_CHECK_EQ_INT(cs_sync_check_frame(&s, &p, 500), CS_E_STALE); /* before the first odometry */
    CS_CHECK_EQ_INT(cs_sync_check_frame(&s, &p, 2000 + p.sync_max_extrapolation_us + 1), CS_E_FUTURE);
    CS_CHECK_EQ_INT(cs_sync_check_frame(&s, &p, 2000 + p.sync_max_extrapolation_us), CS_OK);
    cs_motion_t m;
    cs_sync_advance(&s, 1800, &m, &extra);
    CS_CHECK_EQ_INT(cs_sync_check_frame(&s, &p, 1800), CS_E_STALE); /* same frame again */
    CS_CHECK_EQ_INT(cs_sync_check_frame(&s, &p, 1700), CS_E_STALE);
}

static void full_ring_folds_without_losing_distance(void) {
    cs_params_t p = params();
    cs_sync_t s;
    cs_sync_init(&s);
    bool folded, extra;
    uint32_t folds = 0;
    /* 3 x the ring at 100 Hz, 2 m/s: no frame in between, yet the whole distance must arrive. */
    uint32_t n = 3 * CS_ODOM_RING_LEN;
    for (uint32_t i = 0; i < n; i++) {
        cs_odom_entry_t x = e((cs_time_us_t)i * 10000, 2.0, 0.0);
        CS_CHECK_EQ_INT(cs_sync_push(&s, &x, &folded), CS_OK);
        folds += folded;
    }
    CS_CHECK_EQ_INT(folds, n - CS_ODOM_RING_LEN);
    cs_time_us_t t_end = (cs_time_us_t)(n - 1) * 10000;
    /* A frame older than what the ring still holds is rejected, not mis-integrated. */
    CS_CHECK_EQ_INT(cs_sync_check_frame(&s, &p, 50000), CS_E_STALE);
    CS_CHECK_EQ_INT(cs_sync_check_frame(&s, &p, t_end), CS_OK);
    /* The first sample is kept however far the base moved: a resume's gap ends there (cs_reloc.c), and the
     * first frame's motion starts there too. */
    CS_CHECK(s.base_us > 0);
    CS_CHECK_EQ_INT(s.first_us, 0);
    CS_CHECK_NEAR(s.first_speed_mps, 2.0, 0.0);
    cs_motion_t m;
    cs_sync_advance(&s, t_end, &m, &extra);
    CS_CHECK_NEAR(m.dx_m, 2.0 * (double)t_end * 1e-6, 1e-9);
}

static void slam_counts_rejections(void) {
    static cs_slam_t slam;
    cs_params_t p = params();
    cs_pose_t start = {0, 0, 0};
    CS_CHECK_EQ_INT(cs_slam_init(&slam, CS_ALGO_FASTSLAM2, &p, start, 1), CS_OK);
    cs_frame_t f = {1000, 0, NULL};
    CS_CHECK_EQ_INT(cs_slam_add_frame(&slam, &f), CS_E_NO_ODOM);
    cs_odom_sample_t o = {0};
    o.stamp_us = 1000;
    CS_CHECK_EQ_INT(cs_slam_add_odometry(&slam, &o), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_add_odometry(&slam, &o), CS_E_STALE);
    o.stamp_us = 2000;
    o.wheel_fl_radps = NAN;
    CS_CHECK_EQ_INT(cs_slam_add_odometry(&slam, &o), CS_E_INPUT);
    o.wheel_fl_radps = 1e6; /* far beyond odom_max_speed_mps */
    CS_CHECK_EQ_INT(cs_slam_add_odometry(&slam, &o), CS_E_INPUT);
    o.wheel_fl_radps = 0.0;
    o.steer_rad = 2.0;
    CS_CHECK_EQ_INT(cs_slam_add_odometry(&slam, &o), CS_E_INPUT);
    f.stamp_us = 1000 + p.sync_max_extrapolation_us + 1;
    CS_CHECK_EQ_INT(cs_slam_add_frame(&slam, &f), CS_E_FUTURE);
    f.stamp_us = 1500;
    CS_CHECK_EQ_INT(cs_slam_add_frame(&slam, &f), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_add_frame(&slam, &f), CS_E_STALE);
    const cs_counters_t *c = cs_slam_counters(&slam);
    CS_CHECK_EQ_INT(c->frames_rejected_no_odom, 1);
    CS_CHECK_EQ_INT(c->frames_rejected_future, 1);
    CS_CHECK_EQ_INT(c->frames_rejected_stale, 1);
    CS_CHECK_EQ_INT(c->frames_accepted, 1);
    CS_CHECK_EQ_INT(c->frames_extrapolated, 1);
    CS_CHECK_EQ_INT(c->odom_accepted, 1);
    CS_CHECK_EQ_INT(c->odom_rejected_stale, 1);
    CS_CHECK_EQ_INT(c->odom_rejected_input, 3);
}

CS_TEST_MAIN(CS_CASE(interpolates_speed_linearly), CS_CASE(extrapolates_from_newest), CS_CASE(rejects),
             CS_CASE(full_ring_folds_without_losing_distance), CS_CASE(slam_counts_rejections))
