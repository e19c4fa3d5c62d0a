/* The error contract of the public API (include/coneslam/cs_slam.h, cs_params.h, cs_types.h): every code each function's "Returns:"
 * list names is provoked here and checked, and the rejection counters that go with the input errors.
 * Black-box: only the public headers, except the last case, which breaks an internal invariant on
 * purpose to show that CS_ASSERT (src/cs_assert.h) is compiled into this test's core and stops it.
 * Linked against coneslam_core_checked (CS_ASSERTS=1, tests/CMakeLists.txt). */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <signal.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include "coneslam/cs_slam.h"
#include "cs_assert.h"
#include "cs_test.h"

static cs_slam_t g_slam;
static cs_slam_t g_uninit; /* zeroed static storage: never initialised */
static cs_landmark_t g_cones[CS_MAX_LANDMARKS + 1];

static const cs_pose_t k_origin = {0.0, 0.0, 0.0};

static cs_odom_sample_t still_at(cs_time_us_t stamp_us) {
    cs_odom_sample_t s;
    memset(&s, 0, sizeof s);
    s.stamp_us = stamp_us;
    return s;
}

static cs_frame_t frame_at(cs_time_us_t stamp_us, const cs_cone_obs_t *cones, uint32_t n) {
    cs_frame_t f = {stamp_us, n, cones};
    return f;
}

/* A fresh FastSLAM state at the origin with default parameters; CS_OK or the failing status. */
static cs_status_t fresh(cs_algorithm_t algo) {
    cs_params_t p;
    cs_params_default(&p);
    return cs_slam_init(&g_slam, algo, &p, k_origin, 1);
}

static cs_landmark_t cone(double x_m, double y_m) {
    cs_landmark_t c;
    memset(&c, 0, sizeof c);
    c.tag = CS_TAG_BLUE;
    c.x_m = x_m;
    c.y_m = y_m;
    c.cov_xx_m2 = c.cov_yy_m2 = 0.01;
    c.confirmed = true;
    return c;
}

static cs_known_map_t known(uint32_t n) {
    for (uint32_t i = 0; i < n; i++) {
        g_cones[i] = cone(5.0 + 2.0 * (double)(i % 40), (double)(i / 40) * 3.0 - 2.0);
    }
    cs_known_map_t m;
    memset(&m, 0, sizeof m);
    m.cones = g_cones;
    m.n_cones = n;
    m.pose_hint = k_origin; /* radius 0, heading 0: the pose is given */
    m.keep_mapping = true;
    return m;
}

static void status_strings_are_distinct(void) {
    const cs_status_t all[] = {CS_OK,       CS_E_ARG,     CS_E_PARAM, CS_E_STATE,   CS_E_STALE,
                               CS_E_FUTURE, CS_E_NO_ODOM, CS_E_INPUT, CS_E_NUMERIC, CS_E_FULL};
    const size_t n = sizeof all / sizeof all[0];
    for (size_t i = 0; i < n; i++) {
        CS_CHECK(strcmp(cs_status_str(all[i]), "unknown status") != 0);
        for (size_t j = i + 1; j < n; j++) {
            CS_CHECK(all[i] != all[j]);
            CS_CHECK(strcmp(cs_status_str(all[i]), cs_status_str(all[j])) != 0);
        }
    }
    CS_CHECK(strcmp(cs_status_str((cs_status_t)-100), "unknown status") == 0);
    CS_CHECK(strcmp(cs_tag_name((cs_tag_t)99), "invalid") == 0);
    CS_CHECK(strcmp(cs_mode_name((cs_mode_t)99), "invalid") == 0);
}

static void params_check_codes(void) {
    cs_params_t p;
    cs_params_default(&p);
    const cs_param_info_t *bad = NULL;
    char msg[256];
    CS_CHECK_EQ_INT(cs_params_check(&p, &bad, msg, sizeof msg), CS_OK);
    CS_CHECK(bad == NULL);
    CS_CHECK_EQ_INT(cs_params_check(NULL, &bad, msg, sizeof msg), CS_E_ARG);
    p.wheel_radius_m = NAN;
    CS_CHECK_EQ_INT(cs_params_check(&p, &bad, msg, sizeof msg), CS_E_PARAM);
    CS_CHECK(bad != NULL && strcmp(bad->name, "wheel_radius_m") == 0);
    cs_params_default(&p);
    p.new_landmark_chi2 = p.assoc_gate_chi2 * 0.5; /* a cross-field rule: no entry, a message */
    CS_CHECK_EQ_INT(cs_params_check(&p, &bad, msg, sizeof msg), CS_E_PARAM);
    CS_CHECK(bad == NULL && strstr(msg, "new_landmark_chi2") != NULL);
    CS_CHECK(cs_params_find("wheel_radius_m") != NULL);
    CS_CHECK(cs_params_find("no_such_field") == NULL && cs_params_find(NULL) == NULL);
}

static void init_codes(void) {
    cs_params_t p;
    cs_params_default(&p);
    CS_CHECK_EQ_INT(cs_slam_init(NULL, CS_ALGO_FASTSLAM2, &p, k_origin, 1), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_FASTSLAM2, NULL, k_origin, 1), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, (cs_algorithm_t)7, &p, k_origin, 1), CS_E_ARG);
    cs_pose_t nan_start = {0.0, NAN, 0.0};
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_EKF, &p, nan_start, 1), CS_E_ARG);
    cs_pose_t inf_start = {INFINITY, 0.0, 0.0};
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_EKF, &p, inf_start, 1), CS_E_ARG);
    p.n_particles = (uint32_t)CS_MAX_PARTICLES + 1u;
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_FASTSLAM2, &p, k_origin, 1), CS_E_PARAM);
    cs_params_default(&p);
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_FASTSLAM2, &p, k_origin, 1), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_EKF, &p, k_origin, 1), CS_OK);
    /* A failed init leaves even a state that was initialised not initialised. */
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_EKF, NULL, k_origin, 1), CS_E_ARG);
    cs_pose_estimate_t e;
    CS_CHECK_EQ_INT(cs_slam_get_pose(&g_slam, &e), CS_E_STATE);
    CS_REQUIRE_EQ_INT(fresh(CS_ALGO_FASTSLAM2), CS_OK);
    p.wheel_radius_m = -1.0;
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_FASTSLAM2, &p, k_origin, 1), CS_E_PARAM);
    CS_CHECK_EQ_INT(cs_slam_get_pose(&g_slam, &e), CS_E_STATE);
}

static void add_odometry_codes(void) {
    cs_odom_sample_t s = still_at(1000);
    CS_CHECK_EQ_INT(cs_slam_add_odometry(NULL, &s), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_add_odometry(&g_uninit, NULL), CS_E_ARG); /* ARG wins over STATE */
    CS_CHECK_EQ_INT(cs_slam_add_odometry(&g_uninit, &s), CS_E_STATE);
    CS_REQUIRE_EQ_INT(fresh(CS_ALGO_FASTSLAM2), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_add_odometry(&g_slam, NULL), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_add_odometry(&g_slam, &s), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_add_odometry(&g_slam, &s), CS_E_STALE); /* same stamp */
    cs_odom_sample_t older = still_at(999);
    CS_CHECK_EQ_INT(cs_slam_add_odometry(&g_slam, &older), CS_E_STALE);
    const double k_bad[] = {NAN, INFINITY, 1e6};
    for (int i = 0; i < 3; i++) {
        cs_odom_sample_t b = still_at(2000 + i);
        b.wheel_rl_radps = k_bad[i];
        CS_CHECK_EQ_INT(cs_slam_add_odometry(&g_slam, &b), CS_E_INPUT);
    }
    cs_odom_sample_t steer = still_at(3000);
    steer.steer_rad = 3.0;
    CS_CHECK_EQ_INT(cs_slam_add_odometry(&g_slam, &steer), CS_E_INPUT);
    cs_odom_sample_t gyro = still_at(3001);
    gyro.has_yaw_rate = true;
    gyro.yaw_rate_radps = 11.0;
    CS_CHECK_EQ_INT(cs_slam_add_odometry(&g_slam, &gyro), CS_E_INPUT);
    gyro.yaw_rate_radps = 11.0;
    gyro.has_yaw_rate = false; /* an unused yaw rate is not judged */
    CS_CHECK_EQ_INT(cs_slam_add_odometry(&g_slam, &gyro), CS_OK);
    const cs_counters_t *c = cs_slam_counters(&g_slam);
    CS_CHECK_EQ_INT(c->odom_accepted, 2);
    CS_CHECK_EQ_INT(c->odom_rejected_stale, 2);
    CS_CHECK_EQ_INT(c->odom_rejected_input, 5);
}

static void add_frame_codes(void) {
    cs_frame_t f = frame_at(10000, NULL, 0);
    CS_CHECK_EQ_INT(cs_slam_add_frame(NULL, &f), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_add_frame(&g_uninit, NULL), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_add_frame(&g_uninit, &f), CS_E_STATE);
    CS_REQUIRE_EQ_INT(fresh(CS_ALGO_FASTSLAM2), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_add_frame(&g_slam, NULL), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_add_frame(&g_slam, &f), CS_E_NO_ODOM);
    for (cs_time_us_t t = 0; t <= 50000; t += 10000) {
        cs_odom_sample_t s = still_at(t);
        CS_REQUIRE_EQ_INT(cs_slam_add_odometry(&g_slam, &s), CS_OK);
    }
    const cs_cone_obs_t cones[2] = {{5.0, 1.5, CS_TAG_BLUE}, {5.0, -1.5, CS_TAG_YELLOW}};
    f = frame_at(20000, cones, 2);
    CS_CHECK_EQ_INT(cs_slam_add_frame(&g_slam, &f), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_add_frame(&g_slam, &f), CS_E_STALE); /* not after the last fused frame */
    f.stamp_us = 15000;
    CS_CHECK_EQ_INT(cs_slam_add_frame(&g_slam, &f), CS_E_STALE);
    cs_params_t p;
    cs_params_default(&p);
    f.stamp_us = 50000 + p.sync_max_extrapolation_us + 1;
    CS_CHECK_EQ_INT(cs_slam_add_frame(&g_slam, &f), CS_E_FUTURE);
    f.stamp_us = 50000 + p.sync_max_extrapolation_us; /* exactly at the limit: extrapolated, accepted */
    CS_CHECK_EQ_INT(cs_slam_add_frame(&g_slam, &f), CS_OK);
    /* Bad cones are dropped and counted; the frame itself is accepted. */
    cs_frame_t no_cones = frame_at(f.stamp_us + 1, NULL, 3);
    CS_CHECK_EQ_INT(cs_slam_add_frame(&g_slam, &no_cones), CS_E_FUTURE);
    cs_odom_sample_t s = still_at(f.stamp_us + 10);
    CS_REQUIRE_EQ_INT(cs_slam_add_odometry(&g_slam, &s), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_add_frame(&g_slam, &no_cones), CS_OK);
    const cs_counters_t *c = cs_slam_counters(&g_slam);
    CS_CHECK_EQ_INT(c->frames_accepted, 3);
    CS_CHECK_EQ_INT(c->frames_rejected_no_odom, 1);
    CS_CHECK_EQ_INT(c->frames_rejected_stale, 2);
    CS_CHECK_EQ_INT(c->frames_rejected_future, 2);
    CS_CHECK_EQ_INT(c->cones_rejected_input, 3);
}

/* A frame older than the odometry history the ring still holds is stale too. */
static void add_frame_before_history_is_stale(void) {
    CS_REQUIRE_EQ_INT(fresh(CS_ALGO_EKF), CS_OK);
    for (cs_time_us_t k = 0; k < 4 * CS_ODOM_RING_LEN; k++) {
        cs_odom_sample_t s = still_at(k * 10000);
        CS_REQUIRE_EQ_INT(cs_slam_add_odometry(&g_slam, &s), CS_OK);
    }
    CS_CHECK(cs_slam_counters(&g_slam)->odom_ring_folded > 0);
    cs_frame_t f = frame_at(5000, NULL, 0);
    CS_CHECK_EQ_INT(cs_slam_add_frame(&g_slam, &f), CS_E_STALE);
    CS_CHECK_EQ_INT(cs_slam_counters(&g_slam)->frames_rejected_stale, 1);
}

static void getter_codes(void) {
    cs_pose_estimate_t e;
    cs_calibration_t cal;
    cs_backend_status_t b;
    CS_CHECK_EQ_INT(cs_slam_get_pose(NULL, &e), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_get_pose(&g_uninit, NULL), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_get_pose(&g_uninit, &e), CS_E_STATE);
    CS_CHECK_EQ_INT(cs_slam_get_pose_predicted(NULL, &e), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_get_pose_predicted(&g_uninit, NULL), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_get_pose_predicted(&g_uninit, &e), CS_E_STATE);
    CS_CHECK_EQ_INT(cs_slam_calibration(NULL, &cal), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_calibration(&g_uninit, NULL), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_calibration(&g_uninit, &cal), CS_E_STATE);
    CS_CHECK_EQ_INT(cs_slam_backend_status(NULL, &b), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_backend_status(&g_uninit, NULL), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_backend_status(&g_uninit, &b), CS_E_STATE);
    CS_CHECK_EQ_INT(cs_slam_finish(NULL), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_finish(&g_uninit), CS_E_STATE);
    CS_CHECK(cs_slam_counters(NULL) == NULL);
    CS_CHECK(cs_slam_neff(NULL) == 0.0 && cs_slam_neff(&g_uninit) == 0.0);
    cs_map_iter_t it = {0};
    cs_landmark_t lm;
    CS_CHECK(!cs_slam_map_next(NULL, &it, &lm) && !cs_slam_map_next(&g_uninit, &it, &lm));
    CS_CHECK(cs_slam_map_count(NULL) == 0 && cs_slam_map_count(&g_uninit) == 0);

    CS_REQUIRE_EQ_INT(fresh(CS_ALGO_FASTSLAM2), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_get_pose(&g_slam, &e), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_get_pose_predicted(&g_slam, &e), CS_OK); /* no odometry yet: the last frame's */
    cs_odom_sample_t s = still_at(100);
    CS_REQUIRE_EQ_INT(cs_slam_add_odometry(&g_slam, &s), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_get_pose_predicted(&g_slam, &e), CS_OK);
    CS_CHECK_EQ_INT(e.stamp_us, 100);
    CS_CHECK_EQ_INT(cs_slam_calibration(&g_slam, &cal), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_backend_status(&g_slam, &b), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_finish(&g_slam), CS_OK); /* nothing running: still OK */
    CS_CHECK(cs_slam_neff(&g_slam) > 0.0);
    CS_CHECK(cs_slam_counters(&g_slam) != NULL);
    CS_CHECK(!cs_slam_map_next(&g_slam, NULL, &lm) && !cs_slam_map_next(&g_slam, &it, NULL));
}

static void changes_codes(void) {
    cs_map_change_t out[4];
    uint32_t n = 77;
    CS_CHECK_EQ_INT(cs_slam_changes(NULL, out, 4, &n), CS_E_ARG);
    CS_CHECK_EQ_INT(n, 77);
    CS_CHECK_EQ_INT(cs_slam_changes(&g_uninit, out, 4, NULL), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_changes(&g_uninit, out, 4, &n), CS_E_STATE);
    CS_CHECK_EQ_INT(n, 0);
    CS_REQUIRE_EQ_INT(fresh(CS_ALGO_FASTSLAM2), CS_OK);
    n = 77;
    CS_CHECK_EQ_INT(cs_slam_changes(&g_slam, NULL, 4, &n), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_changes(&g_slam, NULL, 0, &n), CS_OK); /* out may be NULL with cap 0 */
    CS_CHECK_EQ_INT(n, 0);
    cs_known_map_t m = known(3);
    CS_REQUIRE_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_changes(&g_slam, out, 2, &n), CS_E_FULL);
    CS_CHECK_EQ_INT(n, 2);
    CS_CHECK_EQ_INT(cs_slam_changes(&g_slam, out, 4, &n), CS_OK); /* the rest, nothing lost */
    CS_CHECK_EQ_INT(n, 1);
    CS_CHECK_EQ_INT(cs_slam_changes(&g_slam, NULL, 0, &n), CS_OK);
    CS_CHECK_EQ_INT(n, 0);
}

static void load_map_codes_for(cs_algorithm_t algo) {
    cs_known_map_t m = known(4);
    CS_CHECK_EQ_INT(cs_slam_load_map(NULL, &m), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_uninit, NULL), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_uninit, &m), CS_E_STATE);
    CS_REQUIRE_EQ_INT(fresh(algo), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, NULL), CS_E_ARG);
    /* Each bad map: CS_E_ARG, and nothing changes (the good map loads after all of them). */
    cs_known_map_t b = m;
    b.cones = NULL;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &b), CS_E_ARG);
    b = m;
    b.n_cones = 0;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &b), CS_E_ARG);
    b = m;
    b.pose_hint.yaw_rad = NAN;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &b), CS_E_ARG);
    b = m;
    b.hint_radius_m = INFINITY;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &b), CS_E_ARG);
    b = m;
    b.hint_yaw_rad = -0.1;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &b), CS_E_ARG);
    cs_calibration_t cal;
    memset(&cal, 0, sizeof cal);
    cal.gyro_bias_sigma_radps = -1.0;
    b = m;
    b.calibration = &cal;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &b), CS_E_ARG);
    g_cones[1].tag = (cs_tag_t)9;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_E_ARG);
    g_cones[1] = cone(7.0, -2.0);
    g_cones[2].cov_xx_m2 = -0.01;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_E_ARG);
    g_cones[2].cov_xx_m2 = 0.01;
    g_cones[2].cov_xy_m2 = 0.02; /* |cov_xy| > sqrt(xx yy) */
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_E_ARG);
    g_cones[2].cov_xy_m2 = 0.0;
    g_cones[3].y_m = NAN;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_E_ARG);
    g_cones[3].y_m = 1.0;
    uint32_t slots = algo == CS_ALGO_EKF ? (uint32_t)CS_EKF_MAX_SLOTS : (uint32_t)CS_MAX_LANDMARKS;
    cs_known_map_t big = known(slots + 1u);
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &big), CS_E_FULL);
    CS_CHECK_EQ_INT(cs_slam_map_count(&g_slam), 0);
    m = known(4);
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_map_count(&g_slam), 4);
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_E_STATE); /* already loaded */
    /* After a frame was processed: CS_E_STATE, and it wins over a bad map. */
    CS_REQUIRE_EQ_INT(fresh(algo), CS_OK);
    cs_odom_sample_t s = still_at(0);
    CS_REQUIRE_EQ_INT(cs_slam_add_odometry(&g_slam, &s), CS_OK);
    cs_frame_t f = frame_at(0, NULL, 0);
    CS_REQUIRE_EQ_INT(cs_slam_add_frame(&g_slam, &f), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &m), CS_E_STATE);
    b = m;
    b.n_cones = 0;
    CS_CHECK_EQ_INT(cs_slam_load_map(&g_slam, &b), CS_E_STATE);
}

static void load_map_codes_fastslam(void) {
    load_map_codes_for(CS_ALGO_FASTSLAM2);
}

static void load_map_codes_ekf(void) {
    load_map_codes_for(CS_ALGO_EKF);
}

/* CS_ASSERT is compiled into this test's core: a broken invariant (a change cursor outside the slot
 * table, which only a bug could write) aborts a child process instead of being papered over. */
static void assert_is_compiled_in_and_aborts(void) {
    CS_REQUIRE(CS_ASSERTS == 1);
    CS_REQUIRE_EQ_INT(fresh(CS_ALGO_FASTSLAM2), CS_OK);
    g_slam.change_cursor = UINT32_MAX;
    int fds[2];
    CS_REQUIRE(pipe(fds) == 0);
    fflush(stdout);
    fflush(stderr);
    pid_t pid = fork();
    CS_REQUIRE(pid >= 0);
    if (pid == 0) {
        /* No core file: under qemu-user dumping the emulated process took minutes. */
        struct rlimit no_core = {0, 0};
        (void)setrlimit(RLIMIT_CORE, &no_core);
        close(fds[0]);
        dup2(fds[1], 2); /* the assert's line goes to the parent, not into the test log */
        cs_map_change_t out[4];
        uint32_t n;
        (void)!cs_slam_changes(&g_slam, out, 4, &n);
        _exit(0);
    }
    close(fds[1]);
    char line[256] = {0};
    size_t got = 0;
    ssize_t r;
    while (got < sizeof line - 1 && (r = read(fds[0], line + got, sizeof line - 1 - got)) > 0) {
        got += (size_t)r;
    }
    close(fds[0]);
    int ws = 0;
    CS_REQUIRE(waitpid(pid, &ws, 0) == pid);
    CS_CHECK(WIFSIGNALED(ws) && WTERMSIG(ws) == SIGABRT);
    CS_CHECK(strstr(line, "cs_slam.c:") != NULL && strstr(line, "CS_ASSERT(slam->change_cursor < slots) failed"));
    g_slam.change_cursor = 0;
}

CS_TEST_MAIN(CS_CASE(status_strings_are_distinct), CS_CASE(params_check_codes), CS_CASE(init_codes),
             CS_CASE(add_odometry_codes), CS_CASE(add_frame_codes), CS_CASE(add_frame_before_history_is_stale),
             CS_CASE(getter_codes), CS_CASE(changes_codes), CS_CASE(load_map_codes_fastslam),
             CS_CASE(load_map_codes_ekf), CS_CASE(assert_is_compiled_in_and_aborts))
