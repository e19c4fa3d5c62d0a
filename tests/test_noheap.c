/* No heap in the core: malloc, calloc, realloc and free are interposed for the whole process and
 * counted from init to the end of a long run of each algorithm. (Not built with sanitizers, which
 * own the allocator.) */
#include <stddef.h>
#include <stdint.h>

#include "coneslam/cs_slam.h"
#include "cs_scene.h"
#include "cs_heapcount.h"
#include "cs_test.h"

static cs_slam_t g_slam;
static cs_scene_t g_scene;

static void counter_works(void) {
    /* The control: an allocation inside the window is seen. */
    g_calls = 0;
    g_counting = 1;
    void *volatile p = malloc(32);
    free(p);
    g_counting = 0;
    CS_CHECK_EQ_INT(g_calls, 2);
}

static void run(cs_algorithm_t algo) {
    cs_scene_config_t cfg;
    cs_scene_default_config(&cfg);
    cfg.laps = 4.0;
    cs_scene_build(&g_scene, &cfg);
    cs_params_t p;
    cs_scene_params(&g_scene, &p);
    static cs_map_change_t changes[64];
    g_calls = 0;
    g_counting = 1;
    cs_status_t st = cs_slam_init(&g_slam, algo, &p, g_scene.start, 9);
    uint32_t frames = cs_scene_run(&g_scene, &g_slam, NULL, NULL, NULL, NULL, 0);
    uint32_t n;
    cs_status_t cst;
    do {
        cst = cs_slam_changes(&g_slam, changes, 64, &n);
    } while (cst == CS_E_FULL);
    cs_pose_estimate_t e;
    cs_status_t pst = cs_slam_get_pose_predicted(&g_slam, &e);
    uint32_t map = cs_slam_map_count(&g_slam);
    g_counting = 0;
    CS_CHECK_EQ_INT(st, CS_OK);
    CS_CHECK_EQ_INT(pst, CS_OK);
    CS_CHECK(frames > 700);
    CS_CHECK(map > 0);
    CS_CHECK_EQ_INT(g_calls, 0);
    printf("  %s: %u frames, map %u, heap calls %lu\n", algo == CS_ALGO_EKF ? "ekf" : "fastslam2", frames, map,
           (unsigned long)g_calls);
}

static void fastslam_no_heap(void) {
    run(CS_ALGO_FASTSLAM2);
}

static void ekf_no_heap(void) {
    run(CS_ALGO_EKF);
}

CS_TEST_MAIN(CS_CASE(counter_works), CS_CASE(fastslam_no_heap), CS_CASE(ekf_no_heap))
