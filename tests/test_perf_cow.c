/* The copy-on-write pool under the resampling that copies only the blocks below hi_block
 * (docs/performance.md): after every frame of a run that resamples every frame, each block's
 * refcount is the number of live particles that reference it, the free list holds exactly the
 * blocks nobody references, no particle references a block at or above hi_block, and the inactive
 * particle array references nothing (which is what lets resample skip the blocks above hi_block).
 * White-box: it reads cs_fastslam_t through cs_state.h. */
#include <stdint.h>

#include "coneslam/cs_slam.h"
#include "cs_scene.h"
#include "cs_test.h"

static cs_slam_t g_slam;
static cs_scene_t g_scene;
static uint32_t g_refs[CS_BLOCK_POOL];
static uint8_t g_free[CS_BLOCK_POOL];

typedef struct {
    uint32_t frames;
    uint32_t bad_refcount;   /* blocks whose refcount is not their reference count */
    uint32_t bad_free;       /* free-list entries that are referenced, or listed twice */
    uint32_t bad_free_count; /* frames where free + referenced blocks != the pool */
    uint32_t above_hi;       /* references at or above hi_block */
    uint32_t inactive_refs;  /* references held by the inactive particle array */
} cow_tally_t;

static void check_pool(void *ctx, const cs_slam_t *slam, cs_time_us_t stamp_us, const cs_pose_t *truth,
                       uint32_t n_cones) {
    (void)stamp_us;
    (void)truth;
    (void)n_cones;
    cow_tally_t *t = ctx;
    const cs_fastslam_t *fs = &slam->u.fs;
    memset(g_refs, 0, sizeof g_refs);
    memset(g_free, 0, sizeof g_free);
    for (uint32_t a = 0; a < 2; a++) {
        for (uint32_t i = 0; i < fs->n_particles; i++) {
            for (uint32_t b = 0; b < CS_BLOCKS_PER_MAP; b++) {
                uint32_t blk = fs->parts[a][i].block[b];
                if (blk == CS_SLOT_NONE) {
                    continue;
                }
                if (a != fs->cur) {
                    t->inactive_refs++;
                    continue;
                }
                t->above_hi += b >= fs->hi_block ? 1u : 0u;
                g_refs[blk]++;
            }
        }
    }
    uint32_t used = 0;
    for (uint32_t b = 0; b < CS_BLOCK_POOL; b++) {
        t->bad_refcount += fs->refcount[b] != g_refs[b] ? 1u : 0u;
        used += g_refs[b] > 0 ? 1u : 0u;
    }
    for (uint32_t k = 0; k < fs->n_pool_free; k++) {
        uint32_t b = fs->pool_free[k];
        t->bad_free += (g_refs[b] > 0 || g_free[b]) ? 1u : 0u;
        g_free[b] = 1;
    }
    t->bad_free_count += fs->n_pool_free + used != CS_BLOCK_POOL ? 1u : 0u;
    t->frames++;
}

static void pool_consistent_under_resampling(void) {
    cs_scene_config_t cfg;
    cs_scene_default_config(&cfg);
    cfg.laps = 1.3;
    cfg.max_cones_per_frame = 25;
    cs_scene_config_for_cones(&cfg, 200);
    cs_scene_build(&g_scene, &cfg);
    cs_params_t p;
    cs_scene_params(&g_scene, &p);
    p.n_particles = 60;
    p.resample_neff_ratio = 1.0; /* resample on every frame whose weights are not all equal */
    CS_REQUIRE(cs_slam_init(&g_slam, CS_ALGO_FASTSLAM2, &p, g_scene.start, 5) == CS_OK);
    cow_tally_t t = {0};
    (void)cs_scene_run(&g_scene, &g_slam, check_pool, &t, NULL, NULL, 0);
    const cs_counters_t *c = cs_slam_counters(&g_slam);
    printf("  %u frames, %llu resamples, %u landmarks, hi_block %u\n", t.frames, (unsigned long long)c->resamples,
           cs_slam_map_count(&g_slam), g_slam.u.fs.hi_block);
    CS_CHECK(t.frames > 100);
    CS_CHECK(c->resamples > t.frames / 2); /* the property is only tested if resampling ran */
    CS_CHECK(cs_slam_map_count(&g_slam) > 150);
    CS_CHECK_EQ_INT(t.bad_refcount, 0);
    CS_CHECK_EQ_INT(t.bad_free, 0);
    CS_CHECK_EQ_INT(t.bad_free_count, 0);
    CS_CHECK_EQ_INT(t.above_hi, 0);
    CS_CHECK_EQ_INT(t.inactive_refs, 0);
}

CS_TEST_MAIN(CS_CASE(pool_consistent_under_resampling))
