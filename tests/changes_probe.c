/*
 * Map changes through a lap closure, as the live node hands them to /slam/map_updates: replays RUN_DIR
 * through the node's loop body and, every EVERY frames and on each frame whose back-end adoption count or
 * mode changed (what makes the live node publish at once), hands the core's changes on with
 * cs_node_loop_changes() (firmware/loop/cs_node_loop.c, the live node's drain) in batches of CAP entries and
 * at most CALLS core calls (0: CS_NODE_CHANGE_CALLS(CAP), the live node's bound). A consumer applies them
 * to its own map, as a subscriber that read /slam/map first would.
 * Checks: an UPDATED or REMOVED names a cone the consumer has, a NEW one it has not; after each drain
 * that emptied the core's queue and at the end, the consumer's map is the core's (same ids and tags, each
 * position within map_update_threshold_m). harness/tests/test_map_updates.py drives it.
 *   changes_probe RUN_DIR CAP EVERY CALLS [fastslam2|ekf]
 * One JSON line on stdout. Exit status: 0 ok, 1 a check failed, 2 bad arguments, 3 run directory unusable.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "coneslam/cs_slam.h"
#include "cs_node_loop.h"
#include "cs_replay.h"

static cs_slam_t g_slam;
static cs_node_loop_t g_loop;
static cs_map_change_t g_buf[CS_MAX_LANDMARKS];

typedef struct {
    uint32_t id;
    cs_tag_t tag;
    double x_m, y_m;
} cone_t;

/* The consumer's map: a plain list (at most every slot), searched linearly. */
static cone_t g_cons[CS_MAX_LANDMARKS];
static uint32_t g_n_cons;

typedef struct {
    uint32_t cap, every, calls;
    double threshold_m;
    uint64_t frames, drains, drains_incomplete, batches, largest_batch;
    uint64_t kinds[3];          /* NEW, UPDATED, REMOVED */
    uint64_t adoption_kinds[3]; /* the same, in the drains right after an adoption */
    uint64_t bad_new, bad_update, bad_remove;
    uint64_t checks, mismatches; /* consumer vs core after each complete drain */
    double max_dev_m;
    uint32_t adoptions, mode_changes;
    bool in_adoption;
    cs_mode_t mode;
} probe_t;

static probe_t g_p;

static int find(uint32_t id) {
    for (uint32_t i = 0; i < g_n_cons; i++) {
        if (g_cons[i].id == id) {
            return (int)i;
        }
    }
    return -1;
}

static void apply(void *ctx, const cs_map_change_t *ch, uint32_t n) {
    probe_t *p = ctx;
    p->batches++;
    p->largest_batch = n > p->largest_batch ? n : p->largest_batch;
    for (uint32_t k = 0; k < n; k++) {
        const cs_landmark_t *lm = &ch[k].landmark;
        int i = find(lm->id);
        unsigned kind = ch[k].kind == CS_CHANGE_NEW ? 0u : ch[k].kind == CS_CHANGE_UPDATED ? 1u : 2u;
        p->kinds[kind]++;
        if (p->in_adoption) {
            p->adoption_kinds[kind]++;
        }
        if (kind == 0u) {
            if (i >= 0 || g_n_cons >= CS_MAX_LANDMARKS) {
                p->bad_new++;
                continue;
            }
            g_cons[g_n_cons++] = (cone_t){lm->id, lm->tag, lm->x_m, lm->y_m};
        } else if (kind == 1u) {
            if (i < 0) {
                p->bad_update++;
                continue;
            }
            g_cons[i] = (cone_t){lm->id, lm->tag, lm->x_m, lm->y_m};
        } else {
            if (i < 0) {
                p->bad_remove++;
                continue;
            }
            g_cons[i] = g_cons[--g_n_cons];
        }
    }
}

/* The consumer's map against the core's confirmed map. */
static void compare(probe_t *p) {
    p->checks++;
    uint32_t n = 0;
    bool bad = false;
    cs_map_iter_t it = {0};
    cs_landmark_t lm;
    while (cs_slam_map_next(&g_slam, &it, &lm)) {
        n++;
        int i = find(lm.id);
        if (i < 0 || g_cons[i].tag != lm.tag) {
            bad = true;
            continue;
        }
        double d = hypot(g_cons[i].x_m - lm.x_m, g_cons[i].y_m - lm.y_m);
        p->max_dev_m = d > p->max_dev_m ? d : p->max_dev_m;
        bad = bad || d > p->threshold_m + 1e-9;
    }
    p->mismatches += bad || n != g_n_cons;
}

static void drain(probe_t *p) {
    p->drains++;
    if (cs_node_loop_changes(&g_loop, g_buf, p->cap, p->calls, apply, p)) {
        compare(p);
    } else {
        p->drains_incomplete++;
    }
}

static void on_accepted(void *ctx, const cs_node_loop_t *loop, cs_time_us_t stamp_us) {
    (void)stamp_us;
    probe_t *p = ctx;
    p->frames++;
    cs_backend_status_t b;
    bool changed = false;
    if (cs_slam_backend_status(loop->slam, &b) == CS_OK && (b.adoptions != p->adoptions || b.mode != p->mode)) {
        changed = b.adoptions != p->adoptions;
        p->mode_changes += b.mode != p->mode;
        p->adoptions = b.adoptions;
        p->mode = b.mode;
        p->in_adoption = changed;
        drain(p);
        p->in_adoption = false;
    } else if (p->frames % p->every == 0) {
        drain(p);
    }
}

static void on_can(void *ctx, const cs_replay_can_t *f) {
    (void)ctx;
    cs_node_loop_can(&g_loop, f->id, f->data, f->len, f->stamp_us);
}

static void on_frame(void *ctx, const cs_frame_t *f, int64_t arrival_us) {
    (void)ctx;
    (void)arrival_us;
    (void)cs_node_loop_frame(&g_loop, f);
}

static bool parse_u32(const char *s, uint32_t lo, uint32_t hi, uint32_t *out) {
    char *end = NULL;
    long v = strtol(s, &end, 10);
    if (end == s || *end != 0 || v < (long)lo || v > (long)hi) {
        return false;
    }
    *out = (uint32_t)v;
    return true;
}

int main(int argc, char **argv) {
    probe_t *p = &g_p;
    if (argc < 5 || argc > 6 || !parse_u32(argv[2], 2, CS_MAX_LANDMARKS, &p->cap) ||
        !parse_u32(argv[3], 1, 1000000, &p->every) || !parse_u32(argv[4], 0, 1000000, &p->calls) ||
        (argc == 6 && strcmp(argv[5], "fastslam2") != 0 && strcmp(argv[5], "ekf") != 0)) {
        fprintf(stderr, "usage: changes_probe RUN_DIR CAP(2..%d) EVERY(>=1) CALLS(0: the live bound) [fastslam2|ekf]\n",
                CS_MAX_LANDMARKS);
        return 2;
    }
    if (p->calls == 0) {
        p->calls = CS_NODE_CHANGE_CALLS(p->cap);
    }
    cs_algorithm_t algo = argc == 6 && strcmp(argv[5], "ekf") == 0 ? CS_ALGO_EKF : CS_ALGO_FASTSLAM2;
    cs_params_t params;
    cs_params_default(&params);
    static cs_replay_t replay;
    replay.log = stderr;
    char err[4200];
    if (!cs_replay_load(&replay, argv[1], &params, err, sizeof err)) {
        fprintf(stderr, "changes_probe: %s\n", err);
        return 3;
    }
    p->threshold_m = params.map_update_threshold_m;
    g_loop.on_frame = on_accepted;
    g_loop.hook_ctx = p;
    cs_pose_t start = replay.have_start ? replay.start : (cs_pose_t){0.0, 0.0, 0.0};
    if (cs_node_loop_init(&g_loop, &g_slam, algo, &params, start, 1, true) != CS_OK) {
        fprintf(stderr, "changes_probe: core init failed\n");
        cs_replay_free(&replay);
        return 3;
    }
    cs_replay_sink_t sink = {on_can, on_frame, p};
    cs_replay_run(&replay, &sink);
    /* The end: everything still pending, however many calls it takes. */
    p->calls = CS_NODE_CHANGE_CALLS(p->cap);
    drain(p);
    printf("{\"frames\": %llu, \"adoptions\": %u, \"mode_changes\": %u, \"mode\": \"%s\", \"cap\": %u, \"drains\": "
           "%llu, "
           "\"drains_incomplete\": %llu, \"batches\": %llu, \"largest_batch\": %llu, \"new\": %llu, \"updated\": %llu, "
           "\"removed\": %llu, \"adoption_new\": %llu, \"adoption_updated\": %llu, \"adoption_removed\": %llu, "
           "\"bad_new\": %llu, \"bad_update\": %llu, \"bad_remove\": %llu, \"checks\": %llu, \"mismatches\": %llu, "
           "\"max_dev_m\": %.9g, \"map\": %u, \"consumer\": %u}\n",
           (unsigned long long)p->frames, p->adoptions, p->mode_changes, cs_mode_name(p->mode), p->cap,
           (unsigned long long)p->drains, (unsigned long long)p->drains_incomplete, (unsigned long long)p->batches,
           (unsigned long long)p->largest_batch, (unsigned long long)p->kinds[0], (unsigned long long)p->kinds[1],
           (unsigned long long)p->kinds[2], (unsigned long long)p->adoption_kinds[0],
           (unsigned long long)p->adoption_kinds[1], (unsigned long long)p->adoption_kinds[2],
           (unsigned long long)p->bad_new, (unsigned long long)p->bad_update, (unsigned long long)p->bad_remove,
           (unsigned long long)p->checks, (unsigned long long)p->mismatches, p->max_dev_m, cs_slam_map_count(&g_slam),
           g_n_cons);
    cs_replay_free(&replay);
    bool ok = p->bad_new + p->bad_update + p->bad_remove + p->mismatches == 0 && p->checks > 0;
    return ok ? 0 : 1;
}
