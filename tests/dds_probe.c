/*
 * DDS interop probe for harness/tests/test_dds.py: opens the node's DDS adapter (firmware/dds/cs_dds.c) on a
 * domain, takes cone samples published by Python, prints every validated frame or rejection as one JSON
 * line on stdout, feeds accepted frames (with a stationary-car odometry sample at each stamp) into a real
 * core, and publishes the pose and map updates after each frame and the map and status at the end.
 * Then it waits for stdin to close (or "quit") so the Python side can read the topics, and exits 0.
 *
 *   dds_probe --domain N --samples N [--cap N] [--wait fd|waitset] [--timeout-s S] [--max-age-us N]
 *             [--max-future-us N] [--frame-id ID] [--loopback]
 *
 * stdout lines: {"event":"ready",...}, {"event":"frame",...}, {"event":"reject","reason":...},
 * {"event":"published",...}, {"event":"allocs",...} (malloc/calloc/realloc calls made on this thread
 * inside the adapter's calls, Cyclone's included). Exit status: 0 ok, 2 bad arguments or open failed,
 * 3 timeout waiting for samples.
 */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "coneslam/cs_slam.h"
#include "cs_dds.h"

/* ---- allocation counting on this thread (malloc interposed for the whole process) -------------- */
#ifndef CS_PROBE_NO_ALLOC_COUNT
extern void *__libc_malloc(size_t n);
extern void *__libc_calloc(size_t n, size_t m);
extern void *__libc_realloc(void *p, size_t n);
extern void __libc_free(void *p);
static _Thread_local int t_counting;
static _Thread_local unsigned long t_allocs;
static _Thread_local unsigned long t_frees;
void *malloc(size_t n) {
    if (t_counting) {
        t_allocs++;
    }
    return __libc_malloc(n);
}
void *calloc(size_t n, size_t m) {
    if (t_counting) {
        t_allocs++;
    }
    return __libc_calloc(n, m);
}
void *realloc(void *p, size_t n) {
    if (t_counting) {
        t_allocs++;
    }
    return __libc_realloc(p, n);
}
void free(void *p) {
    if (t_counting && p != NULL) {
        t_frees++;
    }
    __libc_free(p);
}
#define COUNT_BEGIN() (t_allocs = 0, t_frees = 0, t_counting = 1)
#define COUNT_END(acc_a, acc_f) (t_counting = 0, (acc_a) += t_allocs, (acc_f) += t_frees)
#define ALLOC_COUNTED 1
#else
#define COUNT_BEGIN() ((void)0)
#define COUNT_END(acc_a, acc_f) ((void)0)
#define ALLOC_COUNTED 0
#endif

typedef struct {
    unsigned long allocs, frees, calls;
} acc_t;

static acc_t g_take, g_take_none, g_map, g_pose, g_updates, g_status;

static cs_slam_t g_slam;
static cs_dds_t g_dds;
static cs_cone_obs_t g_cones[CS_DDS_MAX_CONES_IN];
static cs_map_change_t g_changes[256];

static cs_time_us_t now_us(void) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (cs_time_us_t)ts.tv_sec * 1000000 + ts.tv_nsec / 1000;
}

static uint64_t mono_us(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

static bool parse_i64(const char *s, long long *out) {
    char *end;
    errno = 0;
    long long v = strtoll(s, &end, 10);
    if (errno != 0 || end == s || *end != 0) {
        return false;
    }
    *out = v;
    return true;
}

static void print_counters(const cs_dds_counters_t *c) {
    printf("\"samples\":%llu,\"accepted\":%llu,\"cones_accepted\":%llu,\"no_data\":%llu,\"rejected\":{",
           (unsigned long long)c->samples, (unsigned long long)c->accepted, (unsigned long long)c->cones_accepted,
           (unsigned long long)c->no_data);
    for (int r = 1; r < CS_DDS_REJECT_COUNT; r++) {
        printf("%s\"%s\":%llu", r > 1 ? "," : "", cs_dds_reject_name((cs_dds_reject_t)r),
               (unsigned long long)c->rejected[r]);
    }
    printf("}");
}

static void print_acc(const char *name, const acc_t *a, bool last) {
    printf("\"%s\":{\"calls\":%lu,\"allocs\":%lu,\"frees\":%lu}%s", name, a->calls, a->allocs, a->frees,
           last ? "" : ",");
}

/* One accepted frame: odometry (car standing at the start pose) up to its stamp, the frame, then the
 * pose and the map changes on DDS. */
static void process_frame(const cs_frame_t *f, cs_time_us_t *last_odom_us, uint64_t *max_update_us,
                          uint64_t *n_updates) {
    if (f->stamp_us > *last_odom_us) {
        cs_odom_sample_t o = {0};
        o.stamp_us = f->stamp_us;
        if (cs_slam_add_odometry(&g_slam, &o) == CS_OK) {
            *last_odom_us = f->stamp_us;
        }
    }
    uint64_t t0 = mono_us();
    cs_status_t st = cs_slam_add_frame(&g_slam, f);
    uint64_t dt = mono_us() - t0;
    if (dt > *max_update_us) {
        *max_update_us = dt;
    }
    (*n_updates)++;
    printf(",\"core\":\"%s\"", cs_status_str(st));
    cs_pose_estimate_t e;
    if (cs_slam_get_pose(&g_slam, &e) == CS_OK) {
        const cs_dds_twist_t tw = {0.0, 0.0, 0.01, 0.001};
        COUNT_BEGIN();
        cs_status_t ps = cs_dds_publish_pose(&g_dds, &e, &tw);
        COUNT_END(g_pose.allocs, g_pose.frees);
        g_pose.calls++;
        if (ps != CS_OK) {
            printf(",\"pose_write\":\"%s\"", cs_status_str(ps));
        }
    }
    uint32_t n;
    cs_status_t cst;
    do {
        cst = cs_slam_changes(&g_slam, g_changes, 256, &n);
        if (n > 0) {
            COUNT_BEGIN();
            cs_status_t us = cs_dds_publish_updates(&g_dds, g_changes, n, f->stamp_us);
            COUNT_END(g_updates.allocs, g_updates.frees);
            g_updates.calls++;
            if (us != CS_OK) {
                printf(",\"updates_write\":\"%s\"", cs_status_str(us));
            }
        }
    } while (cst == CS_E_FULL);
}

int main(int argc, char **argv) {
    long long domain = -1, samples = -1, cap = CS_MAX_CONES_PER_FRAME, timeout_s = 20;
    long long max_age_us = 500000, max_future_us = 100000;
    const char *wait_kind = "fd", *frame_id = "base_footprint";
    bool loopback = false;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        long long *num = NULL;
        if (strcmp(a, "--loopback") == 0) {
            loopback = true;
            continue;
        }
        if (v == NULL) {
            fprintf(stderr, "dds_probe: %s needs a value\n", a);
            return 2;
        }
        i++;
        if (strcmp(a, "--domain") == 0)
            num = &domain;
        else if (strcmp(a, "--samples") == 0)
            num = &samples;
        else if (strcmp(a, "--cap") == 0)
            num = &cap;
        else if (strcmp(a, "--timeout-s") == 0)
            num = &timeout_s;
        else if (strcmp(a, "--max-age-us") == 0)
            num = &max_age_us;
        else if (strcmp(a, "--max-future-us") == 0)
            num = &max_future_us;
        else if (strcmp(a, "--wait") == 0)
            wait_kind = v;
        else if (strcmp(a, "--frame-id") == 0)
            frame_id = v;
        else {
            fprintf(stderr, "dds_probe: unknown argument '%s'\n", a);
            return 2;
        }
        if (num != NULL && !parse_i64(v, num)) {
            fprintf(stderr, "dds_probe: %s '%s': expected an integer\n", a, v);
            return 2;
        }
    }
    const bool use_fd = strcmp(wait_kind, "fd") == 0;
    if (domain < 0 || domain > (long long)UINT32_MAX || samples < 0 || cap < 1 || cap > CS_DDS_MAX_CONES_IN ||
        (!use_fd && strcmp(wait_kind, "waitset") != 0)) {
        fprintf(stderr, "dds_probe: need --domain N --samples N, --cap in 1..%d, --wait fd|waitset\n",
                CS_DDS_MAX_CONES_IN);
        return 2;
    }

    cs_dds_config_t cfg;
    cs_dds_config_default(&cfg);
    cfg.cyclone_config_xml = loopback ? cs_dds_loopback_config() : NULL;
    cfg.expected_frame_id = frame_id;
    cfg.max_age_us = max_age_us;
    cfg.max_future_us = max_future_us;
    cfg.cones_depth = 16; /* the test paces itself; a deep queue makes it independent of scheduling */
    char err[256];
    if (cs_dds_open(&g_dds, (uint32_t)domain, &cfg, err, sizeof err) != CS_OK) {
        fprintf(stderr, "dds_probe: %s\n", err);
        return 2;
    }
    cs_params_t params;
    cs_params_default(&params);
    if (cs_slam_init(&g_slam, CS_ALGO_FASTSLAM2, &params, (cs_pose_t){0.0, 0.0, 0.0}, 1) != CS_OK) {
        fprintf(stderr, "dds_probe: cs_slam_init failed\n");
        cs_dds_close(&g_dds);
        return 2;
    }
    printf("{\"event\":\"ready\",\"domain\":%lld,\"cap\":%lld,\"wait\":\"%s\",\"alloc_counted\":%d}\n", domain, cap,
           wait_kind, ALLOC_COUNTED);
    fflush(stdout);

    cs_time_us_t last_odom_us = INT64_MIN;
    uint64_t max_update_us = 0, n_updates = 0;
    long long taken = 0;
    const uint64_t deadline = mono_us() + (uint64_t)timeout_s * 1000000u;
    int rc = 0;
    while (taken < samples) {
        if (mono_us() > deadline) {
            fprintf(stderr, "dds_probe: timeout after %lld of %lld samples\n", taken, samples);
            rc = 3;
            break;
        }
        if (use_fd) {
            struct pollfd p = {cs_dds_fd(&g_dds), POLLIN, 0};
            (void)poll(&p, 1, 100);
            cs_dds_drain_fd(&g_dds);
        } else {
            (void)cs_dds_wait(&g_dds, 100000);
        }
        for (;;) {
            cs_frame_t f;
            COUNT_BEGIN();
            cs_dds_take_t t = cs_dds_take_cones(&g_dds, now_us(), &f, g_cones, (uint32_t)cap);
            if (t == CS_DDS_NONE) {
                COUNT_END(g_take_none.allocs, g_take_none.frees);
                g_take_none.calls++;
                break;
            }
            COUNT_END(g_take.allocs, g_take.frees);
            g_take.calls++;
            taken++;
            if (t == CS_DDS_FRAME) {
                printf("{\"event\":\"frame\",\"stamp_us\":%lld,\"n\":%u,\"cones\":[", (long long)f.stamp_us, f.n_cones);
                for (uint32_t i = 0; i < f.n_cones; i++) {
                    printf("%s[%.17g,%.17g,%d]", i ? "," : "", f.cones[i].x_m, f.cones[i].y_m, (int)f.cones[i].tag);
                }
                printf("]");
                process_frame(&f, &last_odom_us, &max_update_us, &n_updates);
                printf("}\n");
            } else if (t == CS_DDS_REJECTED) {
                printf("{\"event\":\"reject\",\"reason\":\"%s\"}\n", cs_dds_reject_name(cs_dds_last_reject(&g_dds)));
            } else {
                printf("{\"event\":\"error\"}\n");
            }
            fflush(stdout);
            if (taken >= samples) {
                break;
            }
        }
    }

    /* The end: the whole map and a status, both transient-local, so a reader gets them even if it
     * joined late. */
    cs_time_us_t t_end = now_us();
    COUNT_BEGIN();
    cs_status_t ms = cs_dds_publish_map(&g_dds, &g_slam, t_end);
    COUNT_END(g_map.allocs, g_map.frees);
    g_map.calls++;
    cs_dds_status_t st;
    memset(&st, 0, sizeof st);
    st.stamp_us = t_end;
    st.mode = CS_DDS_MODE_MAPPING;
    st.algorithm = "fastslam2";
    st.lap = 0;
    st.latency_count = n_updates;
    st.latency_max_us = (uint32_t)(max_update_us > UINT32_MAX ? UINT32_MAX : max_update_us);
    cs_dds_status_fill(&st, &g_slam, cs_dds_counters(&g_dds));
    const cs_dds_counters_t *c = cs_dds_counters(&g_dds);
    uint64_t rejected = 0;
    for (int r = 1; r < CS_DDS_REJECT_COUNT; r++) {
        rejected += c->rejected[r];
    }
    st.faults = rejected > 0 ? CS_DDS_FAULT_PERCEPTION_REJECTS : 0u;
    COUNT_BEGIN();
    cs_status_t ss = cs_dds_publish_status(&g_dds, &st);
    COUNT_END(g_status.allocs, g_status.frees);
    g_status.calls++;
    printf("{\"event\":\"published\",\"map\":\"%s\",\"status\":\"%s\",\"map_cones\":%u,", cs_status_str(ms),
           cs_status_str(ss), cs_slam_map_count(&g_slam));
    print_counters(c);
    printf(",\"maps_published\":%llu,\"poses_published\":%llu,\"updates_published\":%llu,\"writes_failed\":%llu}\n",
           (unsigned long long)c->maps_published, (unsigned long long)c->poses_published,
           (unsigned long long)c->updates_published, (unsigned long long)c->writes_failed);
    printf("{\"event\":\"allocs\",");
    print_acc("take", &g_take, false);
    print_acc("take_none", &g_take_none, false);
    print_acc("publish_pose", &g_pose, false);
    print_acc("publish_updates", &g_updates, false);
    print_acc("publish_map", &g_map, false);
    print_acc("publish_status", &g_status, true);
    printf("}\n");
    fflush(stdout);

    /* Stay up (the writers keep the data) until the test is done reading. */
    char line[64];
    while (fgets(line, sizeof line, stdin) != NULL) {
        if (strncmp(line, "quit", 4) == 0) {
            break;
        }
    }
    cs_dds_close(&g_dds);
    return rc;
}
