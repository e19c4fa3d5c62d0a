/* Status.lap (firmware/dds/idl/coneslam_msgs.idl) as cs_dds_status_fill (firmware/dds/cs_dds.c) sets it for
 * /slam/status, live and in the probes: the laps the core's back-end has closed. A real core drives the
 * synthetic ring twice; the lap is 0 on every frame before the back-end accepts the lap closure and 1
 * from that frame on, always equal to cs_backend_status_t.closures_accepted. */
#include <string.h>

#include "coneslam/cs_slam.h"
#include "cs_dds.h"
#include "cs_scene.h"
#include "cs_test.h"

static cs_slam_t g_slam;
static cs_scene_t g_scene;

typedef struct {
    uint32_t frames;
    uint32_t frames_lap0;
    uint32_t frames_lap1;
    uint32_t mismatches; /* frames where lap != closures_accepted */
    uint32_t went_back;  /* frames where lap dropped */
    uint32_t last_lap;
    cs_time_us_t first_lap1_us;
} lap_track_t;

static void on_frame(void *ctx, const cs_slam_t *slam, cs_time_us_t stamp_us, const cs_pose_t *truth,
                     uint32_t n_cones) {
    (void)truth;
    (void)n_cones;
    lap_track_t *t = ctx;
    cs_dds_status_t st;
    memset(&st, 0, sizeof st);
    st.lap = 99; /* filled from the core, whatever the caller had */
    cs_dds_status_fill(&st, slam, NULL);
    cs_backend_status_t b;
    if (cs_slam_backend_status(slam, &b) != CS_OK) {
        t->mismatches++;
        return;
    }
    t->frames++;
    t->mismatches += st.lap != b.closures_accepted;
    t->went_back += st.lap < t->last_lap;
    if (st.lap == 0) {
        t->frames_lap0++;
    } else if (st.lap == 1) {
        if (t->frames_lap1++ == 0) {
            t->first_lap1_us = stamp_us;
        }
    }
    t->last_lap = st.lap;
}

static void lap_follows_the_closure(cs_algorithm_t algo) {
    cs_scene_config_t cfg;
    cs_scene_default_config(&cfg);
    cs_scene_build(&g_scene, &cfg);
    cs_params_t p;
    cs_scene_params(&g_scene, &p);
    CS_REQUIRE_EQ_INT(cs_slam_init(&g_slam, algo, &p, g_scene.start, 3), CS_OK);
    cs_dds_status_t st;
    memset(&st, 0, sizeof st);
    st.lap = 99;
    cs_dds_status_fill(&st, &g_slam, NULL);
    CS_CHECK_EQ_INT(st.lap, 0); /* a fresh core: the first lap */
    lap_track_t t;
    memset(&t, 0, sizeof t);
    uint32_t frames = cs_scene_run(&g_scene, &g_slam, on_frame, &t, NULL, NULL, 0);
    cs_backend_status_t b;
    CS_REQUIRE_EQ_INT(cs_slam_backend_status(&g_slam, &b), CS_OK);
    printf("  %s: %u frames (%.1f laps): lap 0 on %u, lap 1 on %u from %.2f s; closure at %.2f s\n",
           algo == CS_ALGO_EKF ? "ekf" : "fastslam2", frames, cfg.laps, t.frames_lap0, t.frames_lap1,
           (double)t.first_lap1_us * 1e-6, (double)b.closure_stamp_us * 1e-6);
    CS_REQUIRE_EQ_INT(b.closures_accepted, 1); /* two laps of the ring: one closure */
    CS_CHECK_EQ_INT(t.frames, frames);
    CS_CHECK_EQ_INT(t.mismatches, 0);
    CS_CHECK_EQ_INT(t.went_back, 0);
    CS_CHECK(t.frames_lap0 > 0 && t.frames_lap1 > 0);
    CS_CHECK_EQ_INT(t.frames_lap0 + t.frames_lap1, frames);
    /* The closure is accepted at a frame after the keyframe it names: lap 1 from then on. */
    CS_CHECK(t.first_lap1_us >= b.closure_stamp_us);
    memset(&st, 0, sizeof st);
    cs_dds_status_fill(&st, &g_slam, NULL);
    CS_CHECK_EQ_INT(st.lap, 1);
    CS_CHECK_EQ_INT(st.closures_accepted, 1);
    /* No core: the caller's lap is left as it was. */
    st.lap = 7;
    cs_dds_status_fill(&st, NULL, NULL);
    CS_CHECK_EQ_INT(st.lap, 7);
}

static void lap_follows_the_closure_fastslam(void) {
    lap_follows_the_closure(CS_ALGO_FASTSLAM2);
}

static void lap_follows_the_closure_ekf(void) {
    lap_follows_the_closure(CS_ALGO_EKF);
}

CS_TEST_MAIN(CS_CASE(lap_follows_the_closure_fastslam), CS_CASE(lap_follows_the_closure_ekf))
