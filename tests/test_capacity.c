/* Capacity overflow, built against a core with tiny capacities (see tests/CMakeLists.txt): more
 * cones than a frame holds, more landmarks than the map holds, an odometry ring that keeps folding.
 * Everything is counted, the filter keeps running, and the sanitizer build sees no bad access. */
#include <math.h>

#include "coneslam/cs_slam.h"
#include "cs_scene.h"
#include "cs_test.h"

_Static_assert(CS_MAX_LANDMARKS == 32 && CS_EKF_MAX_LANDMARKS == 16 && CS_MAX_CONES_PER_FRAME == 4,
               "test_capacity must be built against the small-capacity core");

static cs_slam_t g_slam;
static cs_scene_t g_scene;

static void run(cs_algorithm_t algo, uint32_t map_cap) {
    cs_scene_config_t cfg;
    cs_scene_default_config(&cfg);
    cfg.laps = 3.0;
    cs_scene_build(&g_scene, &cfg); /* 63 cones: twice the map's slots, four times the EKF's joint state */
    cs_params_t p;
    cs_scene_params(&g_scene, &p);
    CS_REQUIRE_EQ_INT(cs_slam_init(&g_slam, algo, &p, g_scene.start, 4), CS_OK);
    uint32_t frames = cs_scene_run(&g_scene, &g_slam, NULL, NULL, NULL, NULL, 0);
    const cs_counters_t *c = cs_slam_counters(&g_slam);
    CS_CHECK(frames > 500);
    CS_CHECK_EQ_INT(c->frames_accepted, frames);
    CS_CHECK(c->landmark_capacity_overflow > 0);
    CS_CHECK(c->cones_over_capacity > 0);
    CS_CHECK(c->odom_ring_folded > 0);
    CS_CHECK(cs_slam_map_count(&g_slam) <= map_cap);
    if (algo == CS_ALGO_EKF) {
        /* The joint state stays within its capacity; the rest of the map is frozen outside it. */
        CS_CHECK(g_slam.u.ekf.n_lm <= CS_EKF_MAX_LANDMARKS);
        CS_CHECK(g_slam.u.ekf.n_frozen > 0);
        CS_CHECK(g_slam.u.ekf.n_lm + g_slam.u.ekf.n_frozen <= CS_EKF_MAX_SLOTS);
    }
    cs_pose_estimate_t e;
    CS_CHECK_EQ_INT(cs_slam_get_pose(&g_slam, &e), CS_OK);
    CS_CHECK(isfinite(e.pose.x_m) && isfinite(e.pose.y_m) && isfinite(e.pose.yaw_rad));
    static cs_map_change_t ch[CS_MAX_LANDMARKS];
    uint32_t n;
    CS_CHECK_EQ_INT(cs_slam_changes(&g_slam, ch, CS_MAX_LANDMARKS, &n), CS_OK);
    printf("  %s: frames %u, map %u, landmark overflow %llu, cones over capacity %llu, ring folds %llu\n",
           algo == CS_ALGO_EKF ? "ekf" : "fastslam2", frames, cs_slam_map_count(&g_slam),
           (unsigned long long)c->landmark_capacity_overflow, (unsigned long long)c->cones_over_capacity,
           (unsigned long long)c->odom_ring_folded);
}

static void fastslam_overflow(void) {
    run(CS_ALGO_FASTSLAM2, CS_MAX_LANDMARKS);
}

static void ekf_overflow(void) {
    run(CS_ALGO_EKF, CS_EKF_MAX_SLOTS); /* ids span the slots, joint and frozen */
}

CS_TEST_MAIN(CS_CASE(fastslam_overflow), CS_CASE(ekf_overflow))
