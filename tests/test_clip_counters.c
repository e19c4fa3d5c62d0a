/* The counters for what the filters clip or cannot do, each apart from numeric_failures:
 * pool_exhausted (FastSLAM's copy-on-write block pool had no free block for a landmark write),
 * candidates_truncated (an observation's association search held more than CS_MAX_CANDIDATES
 * landmarks) and visible_truncated (more than CS_MAX_VISIBLE landmarks in range of the miss check).
 * Needs the increments in src/cs_fastslam.c and src/cs_ekf.c (issue 16, item 3). Linked against the
 * checked core (CS_ASSERTS=1): the block-refcount asserts run all along. */
#include <string.h>

#include "coneslam/cs_slam.h"
#include "cs_scene.h"
#include "cs_test.h"

static cs_slam_t g_slam;
static cs_scene_t g_scene;

typedef struct {
    uint32_t frames;
    uint32_t starve_at; /* 0: never */
} starve_t;

/* At frame starve_at the pool's free list is emptied (white-box: a refcount leak would do the same
 * over time); every landmark write that needs a new block from then on finds none. */
static void starve_pool(void *ctx, const cs_slam_t *slam, cs_time_us_t stamp_us, const cs_pose_t *truth,
                        uint32_t n_cones) {
    (void)slam;
    (void)stamp_us;
    (void)truth;
    (void)n_cones;
    starve_t *s = ctx;
    if (++s->frames == s->starve_at) {
        g_slam.u.fs.n_pool_free = 0;
    }
}

static void run_scene(cs_algorithm_t algo, const cs_scene_config_t *cfg, double search_radius_m, starve_t *starve) {
    cs_scene_build(&g_scene, cfg);
    cs_params_t p;
    cs_scene_params(&g_scene, &p);
    if (search_radius_m > 0.0) {
        p.assoc_search_radius_m = search_radius_m;
    }
    CS_REQUIRE_EQ_INT(cs_slam_init(&g_slam, algo, &p, g_scene.start, 5), CS_OK);
    (void)cs_scene_run(&g_scene, &g_slam, starve_pool, starve, NULL, NULL, 0);
}

static void pool_exhaustion_is_counted_apart(void) {
    cs_scene_config_t cfg;
    cs_scene_default_config(&cfg);
    starve_t none = {0, 0};
    run_scene(CS_ALGO_FASTSLAM2, &cfg, 0.0, &none);
    cs_counters_t intact = *cs_slam_counters(&g_slam);
    starve_t starve = {0, 40};
    run_scene(CS_ALGO_FASTSLAM2, &cfg, 0.0, &starve);
    const cs_counters_t *c = cs_slam_counters(&g_slam);
    printf("  intact: pool_exhausted %llu numeric_failures %llu; starved from frame 40: pool_exhausted %llu "
           "numeric_failures %llu\n",
           (unsigned long long)intact.pool_exhausted, (unsigned long long)intact.numeric_failures,
           (unsigned long long)c->pool_exhausted, (unsigned long long)c->numeric_failures);
    CS_CHECK_EQ_INT(intact.pool_exhausted, 0);
    CS_CHECK(c->pool_exhausted > 0);
    /* The skipped writes are not numeric failures: those stay what the landmark updates produce. */
    CS_CHECK(c->numeric_failures < c->pool_exhausted);
}

static void truncation_is_counted(cs_algorithm_t algo) {
    cs_scene_config_t cfg;
    cs_scene_default_config(&cfg);
    starve_t none = {0, 0};
    run_scene(algo, &cfg, 0.0, &none);
    cs_counters_t sparse = *cs_slam_counters(&g_slam);
    /* Cones every 0.5 m along both boundaries, a 6 m search radius and 30 m of range on a 15 m ring: dozens of
     * landmarks around each detection (CS_MAX_CANDIDATES is 8), the whole ring's ~380 within the miss
     * check's range (CS_MAX_VISIBLE 256). */
    cfg.spacing_m = 0.5;
    cfg.max_range_m = 30.0;
    cfg.laps = 1.0;
    run_scene(algo, &cfg, 6.0, &none);
    const cs_counters_t *c = cs_slam_counters(&g_slam);
    printf("  %s: default ring: candidates_truncated %llu visible_truncated %llu; dense ring (%u cones): %llu of "
           "%llu cones, %llu of %llu frames\n",
           algo == CS_ALGO_EKF ? "ekf" : "fastslam2", (unsigned long long)sparse.candidates_truncated,
           (unsigned long long)sparse.visible_truncated, g_scene.n_cones, (unsigned long long)c->candidates_truncated,
           (unsigned long long)c->cones_accepted, (unsigned long long)c->visible_truncated,
           (unsigned long long)c->frames_accepted);
    CS_CHECK_EQ_INT(sparse.candidates_truncated, 0);
    CS_CHECK_EQ_INT(sparse.visible_truncated, 0);
    CS_CHECK(c->candidates_truncated > 0);
    CS_CHECK(c->candidates_truncated <= c->cones_accepted); /* at most once per observation */
    CS_CHECK(c->visible_truncated > 0);
    CS_CHECK(c->visible_truncated <= c->frames_accepted); /* at most once per frame */
}

static void truncation_is_counted_fastslam(void) {
    truncation_is_counted(CS_ALGO_FASTSLAM2);
}

static void truncation_is_counted_ekf(void) {
    truncation_is_counted(CS_ALGO_EKF);
}

CS_TEST_MAIN(CS_CASE(pool_exhaustion_is_counted_apart), CS_CASE(truncation_is_counted_fastslam),
             CS_CASE(truncation_is_counted_ekf))
