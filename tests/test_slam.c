/* End to end through the public API on a synthetic ring of cones driven twice: both algorithms map
 * every cone within 0.3 m with no duplicates; runs are bit-identical for one seed; the map-update
 * view reports NEW, UPDATED and REMOVED; frames over capacity are clipped and counted. */
#include <math.h>
#include <string.h>

#include "coneslam/cs_slam.h"
#include "cs_scene.h"
#include "cs_test.h"

static cs_slam_t g_slam;
static cs_slam_t g_slam2;
static cs_scene_t g_scene;

typedef struct {
    double sum_sq_m2;
    double max_err_m;
    uint32_t n;
} pose_err_t;

static void track_pose(void *ctx, const cs_slam_t *slam, cs_time_us_t stamp_us, const cs_pose_t *truth,
                       uint32_t n_cones) {
    (void)stamp_us;
    (void)n_cones;
    pose_err_t *e = ctx;
    cs_pose_estimate_t est;
    if (cs_slam_get_pose(slam, &est) != CS_OK) {
        return;
    }
    double d = hypot(est.pose.x_m - truth->x_m, est.pose.y_m - truth->y_m);
    e->sum_sq_m2 += d * d;
    e->n++;
    if (d > e->max_err_m) {
        e->max_err_m = d;
    }
}

static void closed_loop(cs_algorithm_t algo) {
    cs_scene_config_t cfg;
    cs_scene_default_config(&cfg);
    cs_scene_build(&g_scene, &cfg);
    cs_params_t p;
    cs_scene_params(&g_scene, &p);
    CS_REQUIRE_EQ_INT(cs_slam_init(&g_slam, algo, &p, g_scene.start, 11), CS_OK);
    pose_err_t pe = {0};
    uint32_t frames = cs_scene_run(&g_scene, &g_slam, track_pose, &pe, NULL, NULL, 0);
    cs_scene_map_check_t mc;
    cs_scene_check_map(&g_scene, &g_slam, 0.3, &mc);
    printf("  %s: %u frames, %u cones: matched %u missing %u duplicates %u spurious %u, max err %.3f m, "
           "rms %.3f m; pose rms %.3f m max %.3f m; map %u\n",
           algo == CS_ALGO_EKF ? "ekf" : "fastslam2", frames, g_scene.n_cones, mc.matched, mc.missing, mc.duplicates,
           mc.spurious, mc.max_err_m, mc.rms_err_m, sqrt(pe.sum_sq_m2 / pe.n), pe.max_err_m,
           cs_slam_map_count(&g_slam));
    CS_CHECK_EQ_INT(mc.missing, 0);
    CS_CHECK_EQ_INT(mc.duplicates, 0);
    CS_CHECK_EQ_INT(mc.spurious, 0);
    CS_CHECK(mc.max_err_m <= 0.3);
    CS_CHECK(cs_slam_map_count(&g_slam) == g_scene.n_cones);
}

static void closed_loop_fastslam(void) {
    closed_loop(CS_ALGO_FASTSLAM2);
}

static void closed_loop_ekf(void) {
    closed_loop(CS_ALGO_EKF);
}

/* FNV-1a over the bytes of the pose and the map. */
static uint64_t digest(const cs_slam_t *slam) {
    uint64_t h = 1469598103934665603ull;
    cs_pose_estimate_t e;
    CS_IGNORE(cs_slam_get_pose(slam, &e));
    const unsigned char *b = (const unsigned char *)&e.pose;
    for (size_t i = 0; i < sizeof e.pose; i++) {
        h = (h ^ b[i]) * 1099511628211ull;
    }
    cs_map_iter_t it = {0};
    cs_landmark_t lm;
    while (cs_slam_map_next(slam, &it, &lm)) {
        double v[5] = {lm.x_m, lm.y_m, lm.cov_xx_m2, lm.cov_xy_m2, lm.cov_yy_m2};
        b = (const unsigned char *)v;
        for (size_t i = 0; i < sizeof v; i++) {
            h = (h ^ b[i]) * 1099511628211ull;
        }
        h = (h ^ lm.id) * 1099511628211ull;
    }
    return h;
}

/* g_scene: the default scene driven for the given laps; p: the parameters that go with it. */
static void build_scene(double laps, cs_params_t *p) {
    cs_scene_config_t cfg;
    cs_scene_default_config(&cfg);
    cfg.laps = laps;
    cs_scene_build(&g_scene, &cfg);
    cs_scene_params(&g_scene, p);
}

static void deterministic(cs_algorithm_t algo) {
    cs_params_t p;
    build_scene(1.0, &p);
    CS_REQUIRE_EQ_INT(cs_slam_init(&g_slam, algo, &p, g_scene.start, 5), CS_OK);
    CS_REQUIRE_EQ_INT(cs_slam_init(&g_slam2, algo, &p, g_scene.start, 5), CS_OK);
    (void)cs_scene_run(&g_scene, &g_slam, NULL, NULL, NULL, NULL, 0);
    (void)cs_scene_run(&g_scene, &g_slam2, NULL, NULL, NULL, NULL, 0);
    uint64_t a = digest(&g_slam), b = digest(&g_slam2);
    CS_CHECK(a == b);
    CS_CHECK(memcmp(cs_slam_counters(&g_slam), cs_slam_counters(&g_slam2), sizeof(cs_counters_t)) == 0);
    if (algo == CS_ALGO_FASTSLAM2) {
        /* A different seed must give different particles (otherwise the seed is not used). */
        CS_CHECK_EQ_INT(cs_slam_init(&g_slam2, algo, &p, g_scene.start, 6), CS_OK);
        (void)cs_scene_run(&g_scene, &g_slam2, NULL, NULL, NULL, NULL, 0);
        CS_CHECK(digest(&g_slam2) != a);
    }
    printf("  digest %016llx\n", (unsigned long long)a);
}

static void deterministic_fastslam(void) {
    deterministic(CS_ALGO_FASTSLAM2);
}

static void deterministic_ekf(void) {
    deterministic(CS_ALGO_EKF);
}

static void map_changes(void) {
    cs_params_t p;
    build_scene(0.5, &p);
    CS_REQUIRE_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_FASTSLAM2, &p, g_scene.start, 2), CS_OK);
    (void)cs_scene_run(&g_scene, &g_slam, NULL, NULL, NULL, NULL, 0);
    static cs_map_change_t ch[CS_MAX_LANDMARKS];
    uint32_t n;
    /* A small buffer: CS_E_FULL, and nothing is lost across calls. */
    uint32_t total = 0, calls = 0;
    cs_status_t st;
    do {
        st = cs_slam_changes(&g_slam, ch + total, 5, &n);
        CS_CHECK(n <= 5);
        for (uint32_t i = total; i < total + n; i++) {
            CS_CHECK_EQ_INT(ch[i].kind, CS_CHANGE_NEW);
        }
        total += n;
        calls++;
    } while (st == CS_E_FULL && calls < 1000);
    CS_CHECK_EQ_INT(st, CS_OK);
    CS_CHECK_EQ_INT(total, cs_slam_map_count(&g_slam));
    /* Nothing changed since: nothing to report. */
    CS_CHECK_EQ_INT(cs_slam_changes(&g_slam, ch, CS_MAX_LANDMARKS, &n), CS_OK);
    CS_CHECK_EQ_INT(n, 0);
    /* Ids are unique. */
    for (uint32_t i = 0; i < total; i++) {
        for (uint32_t j = i + 1; j < total; j++) {
            CS_CHECK(ch[i].landmark.id != ch[j].landmark.id);
        }
    }
    /* Nothing changed since the last read: nothing to report, whatever the threshold. */
    g_slam.params.map_update_threshold_m = 1e-6;
    CS_CHECK_EQ_INT(cs_slam_changes(&g_slam, ch, CS_MAX_LANDMARKS, &n), CS_OK);
    CS_CHECK_EQ_INT(n, 0);
    /* A landmark that disappears is REMOVED: force it by reinitialising (empty map). */
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam2, CS_ALGO_FASTSLAM2, &p, g_scene.start, 2), CS_OK);
    memcpy(g_slam2.reported, g_slam.reported, sizeof g_slam.reported);
    CS_CHECK_EQ_INT(cs_slam_changes(&g_slam2, ch, CS_MAX_LANDMARKS, &n), CS_OK);
    CS_CHECK_EQ_INT(n, total);
    for (uint32_t i = 0; i < n; i++) {
        CS_CHECK_EQ_INT(ch[i].kind, CS_CHANGE_REMOVED);
    }
}

typedef struct {
    cs_slam_t *slam;
    uint32_t kinds[3];
    uint32_t max_per_read;
} change_log_t;

static void read_changes(void *ctx, const cs_slam_t *slam, cs_time_us_t stamp_us, const cs_pose_t *truth,
                         uint32_t n_cones) {
    (void)slam;
    (void)stamp_us;
    (void)truth;
    (void)n_cones;
    change_log_t *log = ctx;
    static cs_map_change_t buf[CS_MAX_LANDMARKS];
    uint32_t n;
    if (cs_slam_changes(log->slam, buf, CS_MAX_LANDMARKS, &n) != CS_OK) {
        return;
    }
    for (uint32_t i = 0; i < n; i++) {
        log->kinds[buf[i].kind]++;
    }
    if (n > log->max_per_read) {
        log->max_per_read = n;
    }
}

static void map_updates_while_driving(void) {
    /* Read the changes after every frame, as the node's publisher does: every landmark first comes as
     * NEW, landmarks that move by more than the threshold as UPDATED; a big threshold silences UPDATED. */
    cs_params_t p;
    build_scene(1.0, &p);
    p.map_update_threshold_m = 0.01;
    CS_REQUIRE_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_EKF, &p, g_scene.start, 3), CS_OK);
    change_log_t fine = {&g_slam, {0, 0, 0}, 0};
    (void)cs_scene_run(&g_scene, &g_slam, read_changes, &fine, NULL, NULL, 0);
    CS_CHECK(fine.kinds[CS_CHANGE_NEW] >= g_scene.n_cones);
    CS_CHECK(fine.kinds[CS_CHANGE_UPDATED] > g_scene.n_cones); /* estimates keep improving: many updates */
    p.map_update_threshold_m = 10.0;
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_EKF, &p, g_scene.start, 3), CS_OK);
    change_log_t coarse = {&g_slam, {0, 0, 0}, 0};
    (void)cs_scene_run(&g_scene, &g_slam, read_changes, &coarse, NULL, NULL, 0);
    CS_CHECK_EQ_INT(coarse.kinds[CS_CHANGE_NEW], fine.kinds[CS_CHANGE_NEW]);
    CS_CHECK_EQ_INT(coarse.kinds[CS_CHANGE_UPDATED], 0);
    printf("  threshold 0.01 m: %u NEW, %u UPDATED, %u REMOVED; threshold 10 m: %u UPDATED\n",
           fine.kinds[CS_CHANGE_NEW], fine.kinds[CS_CHANGE_UPDATED], fine.kinds[CS_CHANGE_REMOVED],
           coarse.kinds[CS_CHANGE_UPDATED]);
}

static void frame_over_capacity(void) {
    static cs_cone_obs_t cones[CS_MAX_CONES_PER_FRAME + 10];
    cs_params_t p;
    cs_params_default(&p);
    cs_pose_t start = {0, 0, 0};
    CS_REQUIRE_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_FASTSLAM2, &p, start, 1), CS_OK);
    cs_odom_sample_t o = {0};
    o.stamp_us = 100;
    CS_CHECK_EQ_INT(cs_slam_add_odometry(&g_slam, &o), CS_OK);
    for (uint32_t i = 0; i < CS_MAX_CONES_PER_FRAME + 10; i++) {
        cones[i].x_m = 2.0 + 0.1 * (double)i;
        cones[i].y_m = (i % 2) ? 1.5 : -1.5;
        cones[i].tag = CS_TAG_BLUE;
    }
    cones[3].x_m = NAN;          /* rejected */
    cones[4].tag = (cs_tag_t)99; /* rejected */
    cones[5].x_m = 1000.0;       /* beyond range: rejected */
    cs_frame_t f = {100, CS_MAX_CONES_PER_FRAME + 10, cones};
    CS_CHECK_EQ_INT(cs_slam_add_frame(&g_slam, &f), CS_OK);
    const cs_counters_t *c = cs_slam_counters(&g_slam);
    CS_CHECK_EQ_INT(c->cones_rejected_input, 3);
    CS_CHECK_EQ_INT(c->cones_accepted, CS_MAX_CONES_PER_FRAME);
    CS_CHECK_EQ_INT(c->cones_over_capacity, 7);
    /* NULL cones with a count: rejected, not dereferenced. */
    cs_frame_t bad = {200, 5, NULL};
    o.stamp_us = 200;
    CS_CHECK_EQ_INT(cs_slam_add_odometry(&g_slam, &o), CS_OK);
    CS_CHECK_EQ_INT(cs_slam_add_frame(&g_slam, &bad), CS_OK);
    CS_CHECK_EQ_INT(c->cones_rejected_input, 8);
}

static void bad_arguments(void) {
    cs_params_t p;
    cs_params_default(&p);
    cs_pose_t start = {0, 0, 0};
    CS_CHECK_EQ_INT(cs_slam_init(NULL, CS_ALGO_EKF, &p, start, 1), CS_E_ARG);
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, (cs_algorithm_t)7, &p, start, 1), CS_E_ARG);
    p.n_particles = CS_MAX_PARTICLES + 1;
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_FASTSLAM2, &p, start, 1), CS_E_PARAM);
    cs_odom_sample_t o = {0};
    CS_CHECK_EQ_INT(cs_slam_add_odometry(&g_slam, &o), CS_E_STATE); /* failed init leaves it unusable */
    CS_CHECK_EQ_INT(cs_slam_finish(&g_slam), CS_E_STATE);
    CS_CHECK_EQ_INT(cs_slam_finish(NULL), CS_E_ARG);
    cs_params_default(&p);
    start.x_m = NAN;
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_FASTSLAM2, &p, start, 1), CS_E_ARG);
}

/* The car standing at the origin: odometry at rest and a frame of n cones, both stamped at i x 66 ms. */
static void still_frame(int i, uint32_t n, const cs_cone_obs_t *c) {
    cs_odom_sample_t o = {0};
    o.stamp_us = (cs_time_us_t)i * 66000;
    CS_CHECK_EQ_INT(cs_slam_add_odometry(&g_slam, &o), CS_OK);
    cs_frame_t f = {o.stamp_us, n, c};
    CS_CHECK_EQ_INT(cs_slam_add_frame(&g_slam, &f), CS_OK);
}

/* The map's first landmark (zeroed, with a failed check, when the map is empty). */
static cs_landmark_t first_landmark(void) {
    cs_map_iter_t it = {0};
    cs_landmark_t lm;
    memset(&lm, 0, sizeof lm);
    CS_CHECK(cs_slam_map_next(&g_slam, &it, &lm));
    return lm;
}

/* A cone seen blue and then, now and then, with a swapped (yellow) tag: the swapped detections do not
 * found a second landmark beside it; the map keeps one blue cone. */
static void swapped_colour_makes_no_duplicate(cs_algorithm_t algo) {
    cs_params_t p;
    cs_params_default(&p);
    cs_pose_t start = {0, 0, 0};
    CS_REQUIRE_EQ_INT(cs_slam_init(&g_slam, algo, &p, start, 5), CS_OK);
    for (int i = 0; i < 30; i++) {
        cs_cone_obs_t c = {6.0, 1.5, (i % 5 == 4) ? CS_TAG_YELLOW : CS_TAG_BLUE};
        still_frame(i, 1, &c);
    }
    CS_CHECK_EQ_INT(cs_slam_map_count(&g_slam), 1);
    CS_CHECK_EQ_INT(cs_slam_counters(&g_slam)->landmarks_created, 1);
    CS_CHECK_EQ_INT(first_landmark().tag, CS_TAG_BLUE);
}

/* EKF delayed initialisation: a one-off detection (a false positive) never takes a row of the joint
 * state and is dropped after its misses; a cone seen lm_confirm_obs times enters it, confirmed. */
static void ekf_probation(void) {
    cs_params_t p;
    cs_params_default(&p);
    cs_pose_t start = {0, 0, 0};
    CS_REQUIRE_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_EKF, &p, start, 5), CS_OK);
    for (int i = 0; i < 12; i++) {
        cs_cone_obs_t c[2] = {{6.0, 1.5, CS_TAG_BLUE}, {4.0, -1.0, CS_TAG_YELLOW}};
        still_frame(i, i == 0 ? 2u : 1u, c); /* the yellow one only in the first frame */
        if (i == (int)p.lm_confirm_obs - 2) {
            CS_CHECK_EQ_INT(g_slam.u.ekf.n_lm, 0); /* both still on probation */
            CS_CHECK_EQ_INT(g_slam.u.ekf.n_tent, 2);
        }
    }
    CS_CHECK_EQ_INT(g_slam.u.ekf.n_lm, 1);
    CS_CHECK_EQ_INT(g_slam.u.ekf.n_tent, 0);
    CS_CHECK_EQ_INT(cs_slam_map_count(&g_slam), 1);
    CS_CHECK_EQ_INT(cs_slam_counters(&g_slam)->landmarks_created, 2);
    CS_CHECK_EQ_INT(cs_slam_counters(&g_slam)->landmarks_removed, 1);
    cs_landmark_t lm = first_landmark();
    CS_CHECK_EQ_INT(lm.tag, CS_TAG_BLUE);
    CS_CHECK(lm.n_obs == 12);
    CS_CHECK_NEAR(lm.x_m, 6.0, 1e-6);
    CS_CHECK_NEAR(lm.y_m, 1.5, 1e-6);
}

static void swapped_colour_fastslam(void) {
    swapped_colour_makes_no_duplicate(CS_ALGO_FASTSLAM2);
}

static void swapped_colour_ekf(void) {
    swapped_colour_makes_no_duplicate(CS_ALGO_EKF);
}

CS_TEST_MAIN(CS_CASE(ekf_probation), CS_CASE(closed_loop_fastslam), CS_CASE(closed_loop_ekf),
             CS_CASE(deterministic_fastslam), CS_CASE(deterministic_ekf), CS_CASE(map_changes),
             CS_CASE(map_updates_while_driving), CS_CASE(frame_over_capacity), CS_CASE(bad_arguments),
             CS_CASE(swapped_colour_fastslam), CS_CASE(swapped_colour_ekf))
