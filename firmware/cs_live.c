#define _GNU_SOURCE
#include "cs_live.h"

#include <errno.h>
#include <poll.h>
#include <sched.h>
#include <signal.h>
#include <stdio.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>

#include "coneslam/cs_slam.h"
#include "cs_dds.h"
#include "cs_latency.h"
#include "cs_node_loop.h"
#include "cs_outputs.h"
#include "cs_socketcan.h"

#define CAN_BURST 256u  /* CAN frames consumed per cycle at most (100 Hz x 3 ids: ~3 per 10 ms) */
#define DDS_BURST 8u    /* cone samples consumed per cycle at most */
#define MAX_CHANGES 512u

#define FAULT_CAN_DOWN (1u << 16)     /* node-level bits beside the DDS adapter's CS_DDS_FAULT_* */
#define FAULT_WHEEL_SILENT (1u << 17)
#define FAULT_STEER_SILENT (1u << 18)

static volatile sig_atomic_t g_stop;

static void on_signal(int sig) {
    (void)sig;
    g_stop = 1;
}

static int64_t realtime_us(void) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (int64_t)ts.tv_sec * 1000000 + ts.tv_nsec / 1000;
}

static int64_t mono_us(void) {
    return (int64_t)(cs_monotonic_ns() / 1000u);
}

/* mlockall, SCHED_FIFO and CPU affinity where permitted; a clear warning where not. */
static void realtime_setup(const cs_node_config_t *cfg) {
    if (cfg->mlock && mlockall(MCL_CURRENT | MCL_FUTURE) != 0) {
        fprintf(stderr, "coneslam-node: warning: mlockall: %s (the loop may page-fault; raise RLIMIT_MEMLOCK)\n",
                strerror(errno));
    }
    if (cfg->rt_priority > 0) {
        struct sched_param sp = {.sched_priority = (int)cfg->rt_priority};
        if (sched_setscheduler(0, SCHED_FIFO, &sp) != 0) {
            fprintf(stderr, "coneslam-node: warning: SCHED_FIFO priority %u: %s (running SCHED_OTHER; grant "
                            "CAP_SYS_NICE or RLIMIT_RTPRIO)\n",
                    cfg->rt_priority, strerror(errno));
        }
    }
    if (cfg->cpu >= 0) {
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET((size_t)cfg->cpu, &set);
        if (sched_setaffinity(0, sizeof set, &set) != 0) {
            fprintf(stderr, "coneslam-node: warning: pinning to CPU %d: %s\n", cfg->cpu, strerror(errno));
        }
    }
}

/* ---- recording ---------------------------------------------------------------------------------- */

typedef struct {
    FILE *can;
    FILE *cones;
    const char *ifname;
} recorder_t;

static bool recorder_open(recorder_t *r, const cs_node_config_t *cfg, char *err, size_t err_len) {
    memset(r, 0, sizeof *r);
    if (cfg->record_dir[0] == '\0') {
        return true;
    }
    char path[512];
    if (!cs_mkdir_p(cfg->record_dir)) {
        snprintf(err, err_len, "%s: cannot create: %s", cfg->record_dir, strerror(errno));
        return false;
    }
    snprintf(path, sizeof path, "%s/can.log", cfg->record_dir);
    r->can = fopen(path, "w");
    snprintf(path, sizeof path, "%s/cones.jsonl", cfg->record_dir);
    r->cones = fopen(path, "w");
    snprintf(path, sizeof path, "%s/meta.json", cfg->record_dir);
    FILE *m = fopen(path, "w");
    if (r->can == NULL || r->cones == NULL || m == NULL) {
        snprintf(err, err_len, "%s: cannot write the recording: %s", cfg->record_dir, strerror(errno));
        return false;
    }
    fprintf(m,
            "{\n  \"source\": \"coneslam-node live recording\",\n  \"can_interface\": \"%s\",\n  \"vehicle\": "
            "{\"wheel_radius_m\": %.17g, \"wheelbase_m\": %.17g, \"track_width_m\": %.17g}\n}\n",
            cfg->can_interface, cfg->slam.wheel_radius_m, cfg->slam.wheelbase_m, cfg->slam.track_width_m);
    fclose(m);
    r->ifname = cfg->can_interface;
    return true;
}

static void record_can(recorder_t *r, const cs_can_rx_t *f) {
    if (r->can == NULL) {
        return;
    }
    fputc('(', r->can);
    cs_print_seconds(r->can, f->stamp_us);
    fprintf(r->can, ") %s %03X#", r->ifname, f->id);
    for (uint8_t i = 0; i < f->len; i++) {
        fprintf(r->can, "%02X", f->data[i]);
    }
    fputs(" R\n", r->can);
}

static void record_frame(recorder_t *r, const cs_frame_t *f, int64_t t_rx_us) {
    if (r->cones == NULL) {
        return;
    }
    fputs("{\"t\": ", r->cones);
    cs_print_seconds(r->cones, f->stamp_us);
    fputs(", \"t_rx\": ", r->cones);
    cs_print_seconds(r->cones, t_rx_us);
    fputs(", \"cones\": [", r->cones);
    for (uint32_t i = 0; i < f->n_cones; i++) {
        /* %.17g: the replay's strtod gives back exactly these doubles. */
        fprintf(r->cones, "%s{\"x\": %.17g, \"y\": %.17g, \"tag\": \"%s\"}", i ? ", " : "", f->cones[i].x_m,
                f->cones[i].y_m, cs_tag_name(f->cones[i].tag));
    }
    fputs("]}\n", r->cones);
}

static void recorder_close(recorder_t *r) {
    if (r->can) fclose(r->can);
    if (r->cones) fclose(r->cones);
    r->can = r->cones = NULL;
}

/* ---- the loop ----------------------------------------------------------------------------------- */

static cs_slam_t g_slam;
static cs_node_loop_t g_loop;
static cs_dds_t g_dds;
static cs_socketcan_t g_can;
static cs_cone_obs_t g_cones[CS_DDS_MAX_CONES_IN];
static cs_map_change_t g_changes[MAX_CHANGES];

typedef struct {
    cs_outputs_t *out;
} hook_ctx_t;

static void frame_hook(void *ctx, const cs_node_loop_t *loop, cs_time_us_t stamp_us) {
    hook_ctx_t *h = ctx;
    if (h->out != NULL) {
        cs_outputs_frame(h->out, loop->slam, stamp_us);
    }
}

typedef struct {
    int64_t period_us;
    int64_t next_us;
} rate_t;

static rate_t rate(double hz, int64_t now) {
    rate_t r = {(int64_t)(1e6 / hz), now};
    return r;
}

static bool due(rate_t *r, int64_t now) {
    if (now < r->next_us) {
        return false;
    }
    r->next_us += r->period_us;
    if (r->next_us <= now) {
        r->next_us = now + r->period_us; /* fell behind: skip, don't burst */
    }
    return true;
}

int cs_live_run(const cs_node_config_t *cfg, const cs_live_opts_t *opts) {
    char err[512];
    realtime_setup(cfg);

    uint32_t ids[8];
    uint32_t n_ids = cs_can_odom_ids(ids, 8);
    if (cs_socketcan_open(&g_can, cfg->can_interface, ids, n_ids, err, sizeof err) != CS_OK) {
        fprintf(stderr, "coneslam-node: CAN: %s\n", err);
        return 3;
    }
    cs_dds_config_t dcfg;
    cs_dds_config_default(&dcfg);
    dcfg.cyclone_config_xml = opts->dds_loopback ? cs_dds_loopback_config() : NULL;
    dcfg.expected_frame_id = cfg->cones_frame_id;
    dcfg.max_range_m = cfg->max_cone_range_m;
    dcfg.max_age_us = (int64_t)cfg->max_stamp_age_ms * 1000;
    dcfg.max_future_us = (int64_t)cfg->max_stamp_lead_ms * 1000;
    if (cs_dds_open(&g_dds, cfg->domain_id, &dcfg, err, sizeof err) != CS_OK) {
        fprintf(stderr, "coneslam-node: DDS: %s\n", err);
        cs_socketcan_close(&g_can);
        return 3;
    }
    recorder_t rec;
    if (!recorder_open(&rec, cfg, err, sizeof err)) {
        fprintf(stderr, "coneslam-node: %s\n", err);
        cs_dds_close(&g_dds);
        cs_socketcan_close(&g_can);
        return 3;
    }
    static cs_outputs_t out;
    hook_ctx_t hook = {NULL};
    if (opts->out_dir != NULL) {
        if (!cs_outputs_open(&out, opts->out_dir, 1.0, err, sizeof err)) {
            fprintf(stderr, "coneslam-node: %s\n", err);
            return 3;
        }
        hook.out = &out;
    }
    g_loop.on_frame = frame_hook;
    g_loop.hook_ctx = &hook;
    cs_pose_t start = {0.0, 0.0, 0.0};
    cs_status_t st = cs_node_loop_init(&g_loop, &g_slam, cfg->algorithm, &cfg->slam, start, cfg->seed,
                                       cfg->use_yaw_rate);
    if (st != CS_OK) {
        fprintf(stderr, "coneslam-node: core init failed: %s\n", cs_status_str(st));
        return 2;
    }
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);

    const char *algo = cfg->algorithm == CS_ALGO_EKF ? "ekf" : "fastslam2";
    fprintf(stderr, "coneslam-node: live: %s on %s, DDS domain %u%s, %s\n", algo, cfg->can_interface, cfg->domain_id,
            opts->dds_loopback ? " (loopback)" : "", cfg->record_dir[0] ? cfg->record_dir : "not recording");
    int64_t t0 = mono_us();
    rate_t r_pose = rate(cfg->pose_rate_hz, t0), r_map = rate(cfg->map_rate_hz, t0);
    rate_t r_upd = rate(cfg->updates_rate_hz, t0), r_status = rate(cfg->status_rate_hz, t0);
    int64_t period_us = (int64_t)cfg->loop_period_ms * 1000;
    uint64_t slips = 0;
    int64_t max_cycle_us = 0;
    int64_t last_can_stamp = 0; /* t_rx of recorded frames: the last CAN frame consumed before them */
    uint32_t faults = 0;
    bool can_fault_logged = false;
    while (!g_stop) {
        if (opts->duration_s > 0.0 && (double)(mono_us() - t0) * 1e-6 >= opts->duration_s) {
            break;
        }
        struct pollfd fds[2] = {{cs_socketcan_fd(&g_can), POLLIN, 0}, {cs_dds_fd(&g_dds), POLLIN, 0}};
        int pr = poll(fds, 2, (int)cfg->loop_period_ms);
        if (pr < 0 && errno != EINTR) {
            fprintf(stderr, "coneslam-node: poll: %s\n", strerror(errno));
        }
        int64_t cycle_start = mono_us();
        /* CAN first: the odometry that covers a frame is in the core before the frame. */
        for (uint32_t k = 0; k < CAN_BURST; k++) {
            cs_can_rx_t rx;
            int r = cs_socketcan_read(&g_can, &rx);
            if (r <= 0) {
                break;
            }
            if (rx.is_error) {
                continue;
            }
            record_can(&rec, &rx);
            cs_node_loop_can(&g_loop, rx.id, rx.data, rx.len, rx.stamp_us);
            last_can_stamp = rx.stamp_us;
        }
        cs_dds_drain_fd(&g_dds);
        for (uint32_t k = 0; k < DDS_BURST; k++) {
            cs_frame_t f;
            cs_dds_take_t t = cs_dds_take_cones(&g_dds, realtime_us(), &f, g_cones, CS_DDS_MAX_CONES_IN);
            if (t == CS_DDS_NONE || t == CS_DDS_ERROR) {
                break;
            }
            if (t == CS_DDS_FRAME) {
                record_frame(&rec, &f, last_can_stamp);
                cs_node_loop_frame(&g_loop, &f);
            }
        }
        /* Health: interface state, and silence of the signals the motion model needs. */
        uint32_t can_fault = cs_socketcan_poll_health(&g_can, mono_us());
        int64_t now_rt = realtime_us();
        faults &= ~(FAULT_CAN_DOWN | FAULT_WHEEL_SILENT | FAULT_STEER_SILENT);
        if (can_fault) {
            faults |= FAULT_CAN_DOWN;
            if (!can_fault_logged) {
                fprintf(stderr, "coneslam-node: CAN %s fault (%s); running on what it has\n", cfg->can_interface,
                        cs_socketcan_fault_name(can_fault & (~can_fault + 1u)));
                can_fault_logged = true;
            }
        } else if (can_fault_logged) {
            fprintf(stderr, "coneslam-node: CAN %s back\n", cfg->can_interface);
            can_fault_logged = false;
        }
        if (now_rt - g_loop.can.last_speed_us > (int64_t)cfg->wheel_silence_ms * 1000) {
            faults |= FAULT_WHEEL_SILENT;
        }
        if (!g_loop.can.have_steer || now_rt - g_loop.can.steer_stamp_us > (int64_t)cfg->steer_silence_ms * 1000) {
            faults |= FAULT_STEER_SILENT;
        }
        /* Outputs at their rates. */
        int64_t now = mono_us();
        if (due(&r_pose, now)) {
            cs_pose_estimate_t e;
            if (cs_slam_get_pose_predicted(&g_slam, &e) == CS_OK && cs_dds_publish_pose(&g_dds, &e, NULL) != CS_OK) {
                faults |= CS_DDS_FAULT_DDS_WRITE;
            }
        }
        if (due(&r_upd, now)) {
            uint32_t n;
            cs_status_t cst = cs_slam_changes(&g_slam, g_changes, MAX_CHANGES, &n);
            (void)cst; /* CS_E_FULL: the rest goes out next time */
            if (n > 0 && cs_dds_publish_updates(&g_dds, g_changes, n, now_rt) != CS_OK) {
                faults |= CS_DDS_FAULT_DDS_WRITE;
            }
        }
        if (due(&r_map, now) && cs_dds_publish_map(&g_dds, &g_slam, now_rt) != CS_OK) {
            faults |= CS_DDS_FAULT_DDS_WRITE;
        }
        if (due(&r_status, now)) {
            cs_dds_status_t s;
            memset(&s, 0, sizeof s);
            cs_dds_status_fill(&s, &g_slam, cs_dds_counters(&g_dds));
            s.stamp_us = now_rt;
            s.mode = CS_DDS_MODE_MAPPING;
            s.algorithm = algo;
            s.latency_count = g_loop.frame_latency.count;
            s.latency_median_us = (uint32_t)cs_latency_quantile_us(&g_loop.frame_latency, 0.5);
            s.latency_p99_us = (uint32_t)cs_latency_quantile_us(&g_loop.frame_latency, 0.99);
            s.latency_max_us = (uint32_t)cs_latency_max_us(&g_loop.frame_latency);
            s.loop_slips = slips;
            s.loop_max_cycle_us = (uint32_t)max_cycle_us;
            const cs_can_counters_t *cc = &g_loop.can.counters;
            s.can_frames = cc->frames;
            s.can_odom_samples = cc->samples;
            s.can_ignored_id = cc->ignored_id;
            s.can_rejected_length = cc->rejected_length;
            s.can_rejected_range = cc->rejected_range;
            s.can_rejected_unpack = cc->rejected_unpack;
            s.odom_rejected = g_loop.odom_rejected;
            s.cones_rejected_core = g_loop.frames_rejected;
            s.faults = faults | (slips ? CS_DDS_FAULT_LOOP_SLIP : 0u);
            if (cs_dds_publish_status(&g_dds, &s) != CS_OK) {
                faults |= CS_DDS_FAULT_DDS_WRITE;
            }
        }
        int64_t cycle = mono_us() - cycle_start;
        if (cycle > max_cycle_us) {
            max_cycle_us = cycle;
        }
        if (cycle > period_us) {
            slips++;
        }
    }
    fprintf(stderr, "coneslam-node: stopping: %llu frames, map %u cones, %llu loop slips (max cycle %lld us)\n",
            (unsigned long long)g_loop.frame_latency.count, cs_slam_map_count(&g_slam), (unsigned long long)slips,
            (long long)max_cycle_us);
    recorder_close(&rec);
    int rc = 0;
    if (opts->out_dir != NULL) {
        if (!cs_outputs_finish(&out, opts->out_dir, &g_loop, NULL, algo, cfg->seed, err, sizeof err)) {
            fprintf(stderr, "coneslam-node: %s\n", err);
            rc = 3;
        }
    }
    cs_dds_close(&g_dds);
    cs_socketcan_close(&g_can);
    return rc;
}
