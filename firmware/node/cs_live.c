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

#include <linux/can.h>

#include "coneslam/cs_slam.h"
#include "cs_checkpoint.h"
#include "cs_dds.h"
#include "cs_health.h"
#include "cs_latency.h"
#include "cs_node_loop.h"
#include "cs_outputs.h"
#include "cs_socketcan.h"

#define CAN_BURST 256u /* CAN frames consumed per cycle at most (100 Hz x 3 ids: ~3 per 10 ms) */
#define DDS_BURST 8u   /* cone samples consumed per cycle at most */
#define MAX_CHANGES 512u

/* cs_health.h's bits are the IDL's (firmware/dds/idl/coneslam_msgs.idl, generated into cs_dds.h): checked
 * here, where both are visible, so the two can never drift apart. */
_Static_assert(CS_FAULT_CAN_SILENT == CS_DDS_FAULT_CAN_SILENT, "fault bit differs from the IDL");
_Static_assert(CS_FAULT_PERCEPTION_SILENT == CS_DDS_FAULT_PERCEPTION_SILENT, "fault bit differs from the IDL");
_Static_assert(CS_FAULT_CAN_REJECTS == CS_DDS_FAULT_CAN_REJECTS, "fault bit differs from the IDL");
_Static_assert(CS_FAULT_PERCEPTION_REJECTS == CS_DDS_FAULT_PERCEPTION_REJECTS, "fault bit differs from the IDL");
_Static_assert(CS_FAULT_LOOP_SLIP == CS_DDS_FAULT_LOOP_SLIP, "fault bit differs from the IDL");
_Static_assert(CS_FAULT_NUMERIC == CS_DDS_FAULT_NUMERIC, "fault bit differs from the IDL");
_Static_assert(CS_FAULT_MAP_FULL == CS_DDS_FAULT_MAP_FULL, "fault bit differs from the IDL");
_Static_assert(CS_FAULT_LOW_NEFF == CS_DDS_FAULT_LOW_NEFF, "fault bit differs from the IDL");
_Static_assert(CS_FAULT_DDS_WRITE == CS_DDS_FAULT_DDS_WRITE, "fault bit differs from the IDL");
_Static_assert(CS_FAULT_CLOCK == CS_DDS_FAULT_CLOCK, "fault bit differs from the IDL");
_Static_assert(CS_FAULT_PERSIST == CS_DDS_FAULT_PERSIST, "fault bit differs from the IDL");
_Static_assert(CS_FAULT_CAN_DOWN == CS_DDS_FAULT_CAN_DOWN, "fault bit differs from the IDL");
_Static_assert(CS_FAULT_WHEEL_SILENT == CS_DDS_FAULT_WHEEL_SILENT, "fault bit differs from the IDL");
_Static_assert(CS_FAULT_STEER_SILENT == CS_DDS_FAULT_STEER_SILENT, "fault bit differs from the IDL");

#define FAULT_LOG_EVERY_US 10000000 /* a bit's raise/clear is logged at most once per 10 s */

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
            fprintf(stderr,
                    "coneslam-node: warning: SCHED_FIFO priority %u: %s (running SCHED_OTHER; grant "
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

static void recorder_close(recorder_t *r) {
    if (r->can) fclose(r->can);
    if (r->cones) fclose(r->cones);
    r->can = r->cones = NULL;
}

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
        if (m != NULL) fclose(m);
        recorder_close(r);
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

/* ---- the node's clock --------------------------------------------------------------------------- */

/* Live input stamps are CLOCK_REALTIME: the kernel's CAN receive stamps and the perception's header
 * stamps. NTP or PTP may step that clock; the core needs one continuous timeline (a step forward would
 * read as seconds of driving without odometry, a step back as odometry older than what it holds). The
 * node's clock is CLOCK_REALTIME minus every step seen since start. A step is a change of REALTIME -
 * MONOTONIC by more than CLOCK_STEP_US between two cycles (a slew moves it by microseconds per cycle).
 * Stamps taken on the stepped clock are moved back by the steps before anything uses them (CAN stamps,
 * accepted cone stamps, the health clock), so the core, the recording and the file outputs never see a
 * step; what is published goes out on CLOCK_REALTIME as it is. Each step is a CLOCK event. */
#define CLOCK_STEP_US 50000

typedef struct {
    int64_t rt_minus_mono_us; /* at the last cycle */
    int64_t step_us;          /* the steps since start: node clock = REALTIME - step_us */
    int64_t prev_step_us;     /* before the newest step: for a stamp taken just before it */
    uint64_t steps;
    int64_t max_step_us; /* the largest |step| */
    bool started;
} node_clock_t;

/* REALTIME - MONOTONIC, from a REALTIME read between two MONOTONIC reads at most 1 ms apart (a
 * preemption between the reads must not look like a step). */
static int64_t rt_minus_mono(void) {
    int64_t d = 0;
    for (int k = 0; k < 4; k++) {
        int64_t m0 = mono_us(), rt = realtime_us(), m1 = mono_us();
        d = rt - (m0 + m1) / 2;
        if (m1 - m0 <= 1000) {
            break;
        }
    }
    return d;
}

/* Once per cycle: finds a step since the last cycle. True when there was one. */
static bool clock_update(node_clock_t *c) {
    int64_t d = rt_minus_mono();
    int64_t jump = d - c->rt_minus_mono_us;
    c->rt_minus_mono_us = d;
    if (!c->started) {
        c->started = true;
        return false;
    }
    if (jump <= CLOCK_STEP_US && jump >= -CLOCK_STEP_US) {
        return false;
    }
    c->prev_step_us = c->step_us;
    c->step_us += jump;
    c->steps++;
    if (jump > c->max_step_us || -jump > c->max_step_us) {
        c->max_step_us = jump < 0 ? -jump : jump;
    }
    return true;
}

static int64_t node_now_us(const node_clock_t *c) {
    return realtime_us() - c->step_us;
}

/* A REALTIME stamp onto the node's clock: moved back by the steps, or by those before the newest when
 * that lands nearer now (a frame stamped before the step and read after it). */
static int64_t node_stamp_us(const node_clock_t *c, int64_t stamp_rt_us, int64_t now_node_us) {
    int64_t a = stamp_rt_us - c->step_us, b = stamp_rt_us - c->prev_step_us;
    int64_t da = a > now_node_us ? a - now_node_us : now_node_us - a;
    int64_t db = b > now_node_us ? b - now_node_us : now_node_us - b;
    return da <= db ? a : b;
}

/* ---- the loop ----------------------------------------------------------------------------------- */

/* Live mode's own: the adapters and their buffers. The core, loop, checkpoint writer and start map are
 * the caller's (live_t's node, cs_node_state.h), shared with replay mode. */
static cs_dds_t g_dds;
static cs_socketcan_t g_can;
static cs_cone_obs_t g_cones[CS_DDS_MAX_CONES_IN];
static cs_map_change_t g_changes[MAX_CHANGES];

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

/* Everything the loop carries from cycle to cycle. */
typedef struct {
    cs_node_state_t *node; /* the caller's: core, loop, checkpoint writer, start map */
    const cs_node_config_t *cfg;
    const char *algo;
    recorder_t rec;
    cs_outputs_t out;
    bool have_out;
    cs_health_t health;
    int64_t fault_logged_us[CS_FAULT_BITS];
    bool can_fault_logged;
    uint64_t slips;
    uint64_t publish_errors; /* publishes that did not succeed, whatever the reason */
    int64_t max_cycle_us;
    int64_t last_can_stamp; /* t_rx of recorded frames: the last CAN frame consumed before them */
    bool have_frame;
    int64_t frame_us; /* CLOCK_REALTIME when the core last accepted a frame */
    rate_t r_pose, r_map, r_upd, r_status;
    /* The back-end's mode and adoption count as last published: a change means the map was replaced
     * (cones moved, duplicates gone), so the map and its updates go out in the same cycle. */
    cs_mode_t be_mode;
    uint32_t be_adoptions;
    uint64_t map_republished; /* maps published out of period for an adoption or mode change */
    int64_t updates_stamp_us; /* stamp of the map updates being published */
    /* persistence (docs/persistence.md) */
    bool have_ckpt;
    bool persist_fault; /* a checkpoint refused at start (until one is written), or no checkpoints */
    bool have_last_frame;
    int64_t last_frame_stamp_us;
    const char *start; /* "resume", "map", "none" */
    int load_status;   /* cs_slam_load_map's (1: not tried) */
    uint32_t start_cones;
    double resume_age_s;
    bool refused;
    node_clock_t clock;
    /* what is open, for the one cleanup path (live_close) */
    bool have_can, have_dds;
} live_t;

static live_t g_live;

static void frame_hook(void *ctx, const cs_node_loop_t *loop, cs_time_us_t stamp_us) {
    live_t *L = ctx;
    if (L->have_out) {
        cs_outputs_frame(&L->out, loop->slam, stamp_us);
    }
    L->have_last_frame = true;
    L->last_frame_stamp_us = stamp_us;
    if (L->have_ckpt) {
        (void)cs_checkpoint_frame(&L->node->ckpt, loop->slam, stamp_us); /* a snapshot; the write is the writer's */
    }
}

/* CAN first: the odometry that covers a frame is in the core before the frame. */
static void live_inputs(live_t *L) {
    int64_t now = node_now_us(&L->clock);
    for (uint32_t k = 0; k < CAN_BURST; k++) {
        cs_can_rx_t rx;
        int r = cs_socketcan_read(&g_can, &rx);
        if (r <= 0) {
            break;
        }
        if (rx.is_error) {
            continue; /* counted by the adapter (error_frames): a bus problem, not our input */
        }
        rx.stamp_us = node_stamp_us(&L->clock, rx.stamp_us, now);
        record_can(&L->rec, &rx);
        cs_node_loop_can(&L->node->loop, rx.id, rx.data, rx.len, rx.stamp_us);
        L->last_can_stamp = rx.stamp_us;
    }
    cs_dds_drain_fd(&g_dds);
    for (uint32_t k = 0; k < DDS_BURST; k++) {
        cs_frame_t f;
        cs_dds_take_t t = cs_dds_take_cones(&g_dds, realtime_us(), &f, g_cones, CS_DDS_MAX_CONES_IN);
        if (t == CS_DDS_NONE || t == CS_DDS_ERROR) {
            break;
        }
        if (t == CS_DDS_FRAME) {
            f.stamp_us = node_stamp_us(&L->clock, f.stamp_us, now);
            record_frame(&L->rec, &f, L->last_can_stamp);
            if (cs_node_loop_frame(&L->node->loop, &f)) {
                L->have_frame = true;
                L->frame_us = node_now_us(&L->clock);
            }
        }
    }
}

/* Logs the bits that changed, each at most once per FAULT_LOG_EVERY_US (a flapping bit must not flood
 * the journal; its transitions are all counted in stats.json and faults.csv). */
static void log_fault_changes(live_t *L, uint32_t before, uint32_t after, int64_t now_mono) {
    uint32_t changed = before ^ after;
    for (uint32_t b = 0; b < CS_FAULT_BITS; b++) {
        if (!((changed >> b) & 1u) || cs_health_bit_name(b) == NULL) {
            continue;
        }
        if (L->fault_logged_us[b] != 0 && now_mono - L->fault_logged_us[b] < FAULT_LOG_EVERY_US) {
            continue;
        }
        L->fault_logged_us[b] = now_mono;
        fprintf(stderr, "coneslam-node: fault %s %s (faults 0x%05X)\n", cs_health_bit_name(b),
                (after >> b) & 1u ? "raised" : "cleared", after);
    }
}

/* The health word from the interface state, the loop's counters and the DDS adapter's. */
static uint32_t live_health(live_t *L) {
    uint32_t can_fault = cs_socketcan_poll_health(&g_can, mono_us());
    if (can_fault && !L->can_fault_logged) {
        fprintf(stderr, "coneslam-node: CAN %s fault (%s); running on what it has\n", L->cfg->can_interface,
                cs_socketcan_fault_name(can_fault & (~can_fault + 1u)));
        L->can_fault_logged = true;
    } else if (!can_fault && L->can_fault_logged) {
        fprintf(stderr, "coneslam-node: CAN %s back\n", L->cfg->can_interface);
        L->can_fault_logged = false;
    }
    int64_t now = node_now_us(&L->clock);
    cs_health_input_t in;
    cs_node_loop_health(&L->node->loop, now, &in);
    in.can_down = can_fault != 0;
    in.have_frame = L->have_frame;
    in.frame_us = L->frame_us;
    const cs_dds_counters_t *dc = cs_dds_counters(&g_dds);
    uint64_t dds_rejects = 0;
    for (uint32_t r = 0; r < CS_DDS_REJECT_COUNT; r++) {
        dds_rejects += dc->rejected[r];
    }
    in.events[CS_HEALTH_EV_CONE_REJECTS] += dds_rejects + dc->take_errors;
    in.events[CS_HEALTH_EV_CLOCK] += dc->rejected[CS_DDS_REJECT_TOO_OLD] + dc->rejected[CS_DDS_REJECT_FUTURE] +
                                     L->clock.steps;
    in.events[CS_HEALTH_EV_DDS_WRITE] = L->publish_errors;
    in.events[CS_HEALTH_EV_LOOP_SLIPS] = L->slips;
    in.persist_fault = in.persist_fault || L->persist_fault;
    if (L->have_ckpt) {
        cs_checkpoint_stats_t cs;
        cs_checkpoint_stats(&L->node->ckpt, &cs);
        if (cs.written > 0 && !cs.last_failed) {
            L->persist_fault = false;
        }
        in.persist_fault = in.persist_fault || L->persist_fault || cs.last_failed;
    }
    uint32_t before = L->health.faults;
    uint32_t w = cs_health_update(&L->health, &in);
    log_fault_changes(L, before, w, mono_us());
    if (L->have_out) {
        cs_outputs_faults(&L->out, now, w);
    }
    return w;
}

static void live_status(live_t *L, int64_t now_rt, uint32_t faults) {
    cs_dds_status_t s;
    memset(&s, 0, sizeof s);
    cs_dds_status_fill(&s, &L->node->slam, cs_dds_counters(&g_dds));
    s.stamp_us = now_rt;
    /* RELOCALISING (a known map, the pose not found yet) is not MAPPING: nothing is mapped or fused. */
    s.mode = s.backend_mode == CS_MODE_LOCALISING     ? CS_DDS_MODE_LOCALISATION
             : s.backend_mode == CS_MODE_RELOCALISING ? CS_DDS_MODE_RELOCALISATION
                                                      : CS_DDS_MODE_MAPPING;
    s.algorithm = L->algo;
    s.latency_count = L->node->loop.frame_latency.count;
    s.latency_median_us = (uint32_t)cs_latency_quantile_us(&L->node->loop.frame_latency, 0.5);
    s.latency_p99_us = (uint32_t)cs_latency_quantile_us(&L->node->loop.frame_latency, 0.99);
    s.latency_max_us = (uint32_t)cs_latency_max_us(&L->node->loop.frame_latency);
    s.loop_slips = L->slips;
    s.loop_max_cycle_us = (uint32_t)L->max_cycle_us;
    const cs_can_counters_t *cc = &L->node->loop.can.counters;
    s.can_frames = cc->frames;
    s.can_odom_samples = cc->samples;
    s.can_ignored_id = cc->ignored_id;
    s.can_rejected_length = cc->rejected_length;
    s.can_rejected_range = cc->rejected_range;
    s.can_rejected_unpack = cc->rejected_unpack;
    s.odom_rejected = L->node->loop.odom_rejected;
    s.cones_rejected_core = L->node->loop.frames_rejected;
    s.faults = faults;
    L->publish_errors += cs_dds_publish_status(&g_dds, &s) != CS_OK; /* DDS_WRITE from the next cycle on */
}

static void publish_changes(void *ctx, const cs_map_change_t *changes, uint32_t n) {
    live_t *L = ctx;
    L->publish_errors += cs_dds_publish_updates(&g_dds, changes, n, L->updates_stamp_us) != CS_OK;
}

/* Outputs at their rates. Every failed publish is counted (publish_errors; the adapter's writes_failed
 * counts the dds_write ones among them) and raises DDS_WRITE. */
static void live_publish(live_t *L, uint32_t faults) {
    int64_t now = mono_us();
    int64_t now_rt = realtime_us();
    if (due(&L->r_pose, now)) {
        cs_pose_estimate_t e;
        if (cs_slam_get_pose_predicted(&L->node->slam, &e) == CS_OK) {
            e.stamp_us += L->clock.step_us; /* the node's clock back onto CLOCK_REALTIME */
            L->publish_errors += cs_dds_publish_pose(&g_dds, &e, NULL) != CS_OK;
        }
    }
    /* An adoption (or any change of the back-end's mode) replaced the map: publish the corrected map and
     * every change now rather than at the next period. */
    cs_backend_status_t be;
    bool replaced = false;
    if (cs_slam_backend_status(&L->node->slam, &be) == CS_OK &&
        (be.mode != L->be_mode || be.adoptions != L->be_adoptions)) {
        replaced = true;
        L->be_mode = be.mode;
        L->be_adoptions = be.adoptions;
    }
    if (due(&L->r_upd, now) || replaced) {
        /* Everything pending, in batches (an adoption's moves and removals included). */
        L->updates_stamp_us = now_rt;
        /* CS_NODE_CHANGE_CALLS calls hand on all there can be, so false is the core refusing the drain
         * (ARG/STATE): counted with the failed publishes (DDS_WRITE), not dropped. */
        L->publish_errors += !cs_node_loop_changes(&L->node->loop, g_changes, MAX_CHANGES,
                                                   CS_NODE_CHANGE_CALLS(MAX_CHANGES), publish_changes, L);
    }
    if (due(&L->r_map, now) || replaced) {
        L->map_republished += replaced;
        L->publish_errors += cs_dds_publish_map(&g_dds, &L->node->slam, now_rt) != CS_OK;
    }
    if (due(&L->r_status, now)) {
        live_status(L, now_rt, faults);
    }
}

/* stats.json's live blocks: the DDS adapter's counters and the loop's, so that the file carries every
 * counter /slam/status does (and the publish counters beside them). */
static void live_stats_json(FILE *f, const void *ctx) {
    const live_t *L = ctx;
    const cs_dds_counters_t *d = cs_dds_counters(&g_dds);
    fprintf(f, "  \"dds\": {\"samples\": %llu, \"accepted\": %llu, \"cones_accepted\": %llu",
            (unsigned long long)d->samples, (unsigned long long)d->accepted, (unsigned long long)d->cones_accepted);
    for (uint32_t r = 1; r < CS_DDS_REJECT_COUNT; r++) {
        fprintf(f, ", \"rejected_%s\": %llu", cs_dds_reject_name((cs_dds_reject_t)r),
                (unsigned long long)d->rejected[r]);
    }
    fprintf(f,
            ", \"rejected_core\": %llu, \"no_data\": %llu, \"take_errors\": %llu, \"maps_published\": %llu, "
            "\"updates_published\": %llu, \"poses_published\": %llu, \"statuses_published\": %llu, "
            "\"writes_failed\": %llu, \"map_truncated\": %llu},\n",
            (unsigned long long)L->node->loop.frames_rejected, (unsigned long long)d->no_data,
            (unsigned long long)d->take_errors, (unsigned long long)d->maps_published,
            (unsigned long long)d->updates_published, (unsigned long long)d->poses_published,
            (unsigned long long)d->statuses_published, (unsigned long long)d->writes_failed,
            (unsigned long long)d->map_truncated);
    fprintf(f,
            "  \"live\": {\"loop_slips\": %llu, \"loop_max_cycle_us\": %lld, \"publish_errors\": %llu, "
            "\"map_republished\": %llu, ",
            (unsigned long long)L->slips, (long long)L->max_cycle_us, (unsigned long long)L->publish_errors,
            (unsigned long long)L->map_republished);
    const cs_socketcan_counters_t *sc = cs_socketcan_counters(&g_can);
    fprintf(f,
            "\"socketcan\": {\"rx_total\": %llu, \"frames\": %llu, \"dropped\": %llu, \"error_frames\": %llu, "
            "\"rejected_fd\": %llu, \"rejected_malformed\": %llu, \"read_errors\": %llu, \"faults_raised\": %llu, "
            "\"faults_cleared\": %llu, \"reopens\": %llu, \"reopen_failures\": %llu}, ",
            (unsigned long long)sc->rx_total, (unsigned long long)sc->frames, (unsigned long long)sc->dropped,
            (unsigned long long)sc->error_frames, (unsigned long long)sc->rejected_fd,
            (unsigned long long)sc->rejected_malformed, (unsigned long long)sc->read_errors,
            (unsigned long long)sc->faults_raised, (unsigned long long)sc->faults_cleared,
            (unsigned long long)sc->reopens, (unsigned long long)sc->reopen_failures);
    fprintf(f, "\"clock\": {\"steps\": %llu, \"step_us\": %lld, \"max_step_us\": %lld}},\n",
            (unsigned long long)L->clock.steps, (long long)L->clock.step_us, (long long)L->clock.max_step_us);
    cs_checkpoint_stats_t c;
    cs_checkpoint_stats(&L->node->ckpt, &c);
    fprintf(f,
            "  \"persist\": {\"start\": \"%s\", \"load_status\": %d, \"start_cones\": %u, \"resume_age_s\": %.3f, "
            "\"refused\": %s, \"checkpoints\": {\"enabled\": %s, \"snapshots\": %llu, \"superseded\": %llu, "
            "\"written\": %llu, \"failed\": %llu, \"last_stamp_us\": %lld, \"last_bytes\": %llu, "
            "\"max_snapshot_us\": %.1f, \"mean_snapshot_us\": %.1f, \"max_format_us\": %.1f, "
            "\"max_write_us\": %.1f}},\n",
            L->start, L->load_status, L->start_cones, L->resume_age_s, L->refused ? "true" : "false",
            L->cfg->checkpoint ? "true" : "false", (unsigned long long)c.snapshots, (unsigned long long)c.superseded,
            (unsigned long long)c.written, (unsigned long long)c.failed, (long long)c.last_stamp_us,
            (unsigned long long)c.last_bytes, (double)c.max_snapshot_ns / 1e3,
            c.snapshots ? (double)c.sum_snapshot_ns / 1e3 / (double)c.snapshots : 0.0, (double)c.max_format_ns / 1e3,
            (double)c.max_write_ns / 1e3);
}

/* The Cyclone configuration that binds DDS to [dds] interfaces: "lo" alone is the loopback
 * configuration (no multicast on lo: unicast discovery to 127.0.0.1); a list gives one NetworkInterface
 * each; "" leaves it to CYCLONEDDS_URI and Cyclone's defaults (NULL). */
static const char *dds_interfaces_xml(const char *list, char *buf, size_t cap) {
    if (list[0] == '\0') {
        return NULL;
    }
    if (strcmp(list, "lo") == 0) {
        return cs_dds_loopback_config();
    }
    size_t n = (size_t)snprintf(buf, cap, "<CycloneDDS><Domain id=\"any\"><General><Interfaces>");
    const char *p = list;
    while (*p != '\0' && n < cap) {
        size_t len = strcspn(p, ",");
        const char *name = p;
        while (len > 0 && (*name == ' ')) {
            name++, len--;
        }
        while (len > 0 && name[len - 1] == ' ') {
            len--;
        }
        if (len > 0) {
            n += (size_t)snprintf(buf + n, cap - n, "<NetworkInterface name=\"%.*s\"/>", (int)len, name);
        }
        p += strcspn(p, ",");
        p += *p == ',';
    }
    if (n < cap) {
        n += (size_t)snprintf(buf + n, cap - n, "</Interfaces></General></Domain></CycloneDDS>");
    }
    return n < cap ? buf : NULL;
}

/* CAN (error frames asked for: counted, never decoded), DDS and the recorder. Each one opened is marked
 * in L; on failure the caller's one cleanup path (live_close) closes what was. Returns 0 or 3. */
static int live_open(live_t *L, const cs_node_config_t *cfg, const cs_live_opts_t *opts) {
    char err[512];
    static char xml[1024];
    uint32_t ids[8];
    uint32_t n_ids = cs_can_odom_ids(ids, 8);
    cs_socketcan_opts_t so = cs_socketcan_defaults();
    so.health_period_us = (int64_t)cfg->interface_check_ms * 1000;
    so.err_mask = CAN_ERR_MASK;
    if (cs_socketcan_open_opts(&g_can, cfg->can_interface, ids, n_ids, &so, err, sizeof err) != CS_OK) {
        fprintf(stderr, "coneslam-node: CAN: %s\n", err);
        return 3;
    }
    L->have_can = true;
    cs_dds_config_t dcfg;
    cs_dds_config_default(&dcfg);
    dcfg.cyclone_config_xml = opts->dds_loopback ? cs_dds_loopback_config()
                                                 : dds_interfaces_xml(cfg->interfaces, xml, sizeof xml);
    dcfg.expected_frame_id = cfg->cones_frame_id;
    dcfg.max_range_m = cfg->max_cone_range_m;
    dcfg.max_age_us = (int64_t)cfg->max_stamp_age_ms * 1000;
    dcfg.max_future_us = (int64_t)cfg->max_stamp_lead_ms * 1000;
    if (cs_dds_open(&g_dds, cfg->domain_id, &dcfg, err, sizeof err) != CS_OK) {
        fprintf(stderr, "coneslam-node: DDS: %s\n", err);
        if (!opts->dds_loopback && cfg->interfaces[0] != '\0') {
            fprintf(stderr,
                    "coneslam-node: DDS is bound to [dds] interfaces = %s: does each exist and have an "
                    "address?\n",
                    cfg->interfaces);
        }
        return 3;
    }
    L->have_dds = true;
    if (!recorder_open(&L->rec, cfg, err, sizeof err)) {
        fprintf(stderr, "coneslam-node: %s\n", err);
        return 3;
    }
    return 0;
}

/* The file outputs, opened last (after the core's start), so that no later step can fail with them open
 * and unfinished: cs_outputs_finish writes and closes them. Returns 0 or 3. */
static int live_open_outputs(live_t *L, const cs_live_opts_t *opts) {
    char err[512];
    if (opts->out_dir == NULL) {
        return 0;
    }
    if (!cs_outputs_open(&L->out, opts->out_dir, 1.0, err, sizeof err)) {
        fprintf(stderr, "coneslam-node: %s\n", err);
        return 3;
    }
    L->have_out = true;
    return 0;
}

/* Everything live_open and live_start_checkpoints opened, whatever got that far: the one cleanup path. */
static void live_close(live_t *L) {
    recorder_close(&L->rec);
    if (L->have_ckpt) {
        cs_checkpoint_close(&L->node->ckpt); /* the waiting snapshot is written first */
        L->have_ckpt = false;
    }
    if (L->have_dds) {
        cs_dds_close(&g_dds);
        L->have_dds = false;
    }
    if (L->have_can) {
        cs_socketcan_close(&g_can);
        L->have_can = false;
    }
}

static void live_cycle_timing(live_t *L, int64_t cycle_start, int64_t period_us) {
    int64_t cycle = mono_us() - cycle_start;
    if (cycle > L->max_cycle_us) {
        L->max_cycle_us = cycle;
    }
    if (cycle > period_us) {
        L->slips++;
    }
}

/* The start: a young checkpoint in [persist] checkpoint_dir (when checkpointing), else start_map, else
 * an empty map. An unusable checkpoint is set aside and reported (PERSIST), and the node starts clean;
 * an unusable start_map is an error (exit 2: the operator asked for it). Fills *km when there is a map. */
static int live_start_map(live_t *L, const cs_node_config_t *cfg, cs_known_map_t *km, cs_pose_t *start) {
    cs_resume_rules_t rules = {cfg->start_map_hint_radius_m, cfg->start_map_hint_yaw_rad,
                               cfg->resume_max_speed_mps,    cfg->resume_max_yaw_rate_radps,
                               cfg->resume_max_accel_mps2,   cfg->resume_max_yaw_accel_radps2};
    cs_mapfile_t *known = &L->node->known;
    L->start = "none";
    L->load_status = 1;
    if (cfg->checkpoint && cfg->resume_max_age_s > 0.0) {
        static char path[4200], msg[9000];
        snprintf(path, sizeof path, "%s/%s", cfg->checkpoint_dir, CS_CHECKPOINT_NAME);
        cs_resume_t r = cs_checkpoint_read(path, true, L->node->filebuf, sizeof L->node->filebuf, known, msg,
                                           sizeof msg);
        if (r == CS_RESUME_BAD) {
            fprintf(stderr, "coneslam-node: resume: %s; starting clean\n", msg);
            L->persist_fault = true;
            L->refused = true;
        } else if (r == CS_RESUME_OK) {
            double age_s = (double)(realtime_us() - known->stamp_us) * 1e-6;
            L->resume_age_s = age_s;
            if (age_s > cfg->resume_max_age_s || age_s < -1.0) {
                fprintf(stderr,
                        "coneslam-node: resume: %s is %.1f s old (limit [persist] resume_max_age_s = %g s): "
                        "not resumed, starting clean\n",
                        path, age_s, cfg->resume_max_age_s);
            } else {
                cs_pose_t hint = known->have_pose ? known->pose : *start;
                *km = cs_resume_known_map(known, hint, &rules, known->mode != CS_MODE_LOCALISING, true);
                *start = hint;
                L->start = "resume";
                fprintf(stderr, "coneslam-node: resuming from %s, %.1f s old (mode %s, %u closures)\n", msg, age_s,
                        cs_mode_name(known->mode), known->closures);
                return 0;
            }
        }
    }
    if (cfg->start_map[0] != '\0') {
        cs_mapfile_error_t e;
        if (cs_mapfile_read_file(cfg->start_map, L->node->filebuf, sizeof L->node->filebuf, true,
                                 cfg->start_map_cone_var_m2, known, &e) != CS_MAPFILE_OK) {
            fprintf(stderr, "coneslam-node: start map %s: %s (%s)\n", cfg->start_map, e.msg,
                    cs_mapfile_status_str(e.status));
            return 2;
        }
        cs_pose_t hint = *start;
        if (known->have_pose) {
            hint = known->pose;
        } else {
            rules.hint_radius_m = -1.0;
            rules.hint_yaw_rad = 4.0;
        }
        *km = cs_resume_known_map(known, hint, &rules, cfg->start_map_keep_mapping, false);
        *start = hint;
        L->start = "map";
    }
    return 0;
}

/* The core on its start map (live_start_map): init, the known map loaded, or a clean start when the core
 * refuses it. Returns 0, or 2 when the start map or the core's init failed. */
static int live_start_core(live_t *L, const cs_node_config_t *cfg) {
    cs_health_config_t hc = cs_node_health_config(cfg);
    cs_health_init(&L->health, &hc);
    L->node->loop.on_frame = frame_hook;
    L->node->loop.hook_ctx = L;
    cs_pose_t start = {0.0, 0.0, 0.0};
    cs_known_map_t km;
    memset(&km, 0, sizeof km);
    int mrc = live_start_map(L, cfg, &km, &start);
    if (mrc != 0) {
        return mrc;
    }
    cs_status_t st = cs_node_loop_init(&L->node->loop, &L->node->slam, cfg->algorithm, &cfg->slam, start, cfg->seed,
                                       cfg->use_yaw_rate);
    if (st != CS_OK) {
        fprintf(stderr, "coneslam-node: core init failed: %s\n", cs_status_str(st));
        return 2;
    }
    if (km.cones == NULL) {
        return 0;
    }
    st = cs_persist_load_map(&L->node->slam, &km);
    L->load_status = (int)st;
    L->start_cones = km.n_cones;
    if (st == CS_OK) {
        fprintf(stderr, "coneslam-node: known map: %u cones, pose hint (%.2f, %.2f, %.2f) within %.1f m, %.2f rad%s\n",
                km.n_cones, start.x_m, start.y_m, start.yaw_rad, km.hint_radius_m, km.hint_yaw_rad,
                km.keep_mapping ? ", mapping new cones" : "");
        return 0;
    }
    fprintf(stderr, "coneslam-node: the core refused the %s map (%s)%s; starting clean\n", L->start, cs_status_str(st),
            st == CS_E_STATE ? " [this build has no cs_slam_load_map]" : "");
    L->persist_fault = true;
    return cs_node_loop_init(&L->node->loop, &L->node->slam, cfg->algorithm, &cfg->slam, start, cfg->seed,
                             cfg->use_yaw_rate) == CS_OK
               ? 0
               : 2;
}

/* The checkpoint writer thread, made here at init (SCHED_OTHER with a raised nice whatever the loop
 * gets); a failure is a warning and the PERSIST fault, not an exit. */
static void live_start_checkpoints(live_t *L, const cs_node_config_t *cfg) {
    char err[512];
    if (!cfg->checkpoint) {
        return;
    }
    if (cs_checkpoint_open(&L->node->ckpt, cfg->checkpoint_dir, cfg->checkpoint_period_s, err, sizeof err)) {
        L->have_ckpt = true;
    } else {
        fprintf(stderr, "coneslam-node: warning: %s: running without checkpoints\n", err);
        L->persist_fault = true;
    }
}

/* Cycles until a signal or the duration: wait for input, consume it, health, outputs, timing. */
static void live_loop(live_t *L, const cs_node_config_t *cfg, const cs_live_opts_t *opts) {
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    fprintf(stderr, "coneslam-node: live: %s on %s, DDS domain %u%s, %s\n", L->algo, cfg->can_interface, cfg->domain_id,
            opts->dds_loopback ? " (loopback)" : "", cfg->record_dir[0] ? cfg->record_dir : "not recording");
    int64_t t0 = mono_us();
    L->r_pose = rate(cfg->pose_rate_hz, t0), L->r_map = rate(cfg->map_rate_hz, t0);
    L->r_upd = rate(cfg->updates_rate_hz, t0), L->r_status = rate(cfg->status_rate_hz, t0);
    int64_t period_us = (int64_t)cfg->loop_period_ms * 1000;
    (void)clock_update(&L->clock);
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
        if (clock_update(&L->clock)) {
            fprintf(stderr,
                    "coneslam-node: CLOCK_REALTIME stepped by %+.6f s (%llu steps, %+.6f s in all): input "
                    "stamps moved back onto the node's clock\n",
                    (double)(L->clock.step_us - L->clock.prev_step_us) * 1e-6, (unsigned long long)L->clock.steps,
                    (double)L->clock.step_us * 1e-6);
        }
        live_inputs(L);
        live_publish(L, live_health(L));
        live_cycle_timing(L, cycle_start, period_us);
    }
}

/* After the loop: the log line, --save-map, map.csv and stats.json. Returns 0 or 3. */
static int live_finish(live_t *L, const cs_node_config_t *cfg, const cs_live_opts_t *opts) {
    char err[512];
    fprintf(stderr,
            "coneslam-node: stopping: %llu frames, map %u cones, %llu loop slips (max cycle %lld us), "
            "faults 0x%05X (ever set: 0x%05X)\n",
            (unsigned long long)L->node->loop.frame_latency.count, cs_slam_map_count(&L->node->slam),
            (unsigned long long)L->slips, (long long)L->max_cycle_us, L->health.faults, L->health.seen);
    recorder_close(&L->rec);
    if (L->have_ckpt) {
        cs_checkpoint_close(&L->node->ckpt); /* the waiting snapshot is written first */
        L->have_ckpt = false;
    }
    int rc = 0;
    if (cfg->save_map[0] != '\0') {
        uint32_t nc = 0;
        size_t nb = 0;
        if (cs_persist_save_map(cfg->save_map, &L->node->slam, L->have_last_frame ? L->last_frame_stamp_us : 0, &nc,
                                &nb, err, sizeof err)) {
            fprintf(stderr, "coneslam-node: map file %s: %u cones, %zu bytes\n", cfg->save_map, nc, nb);
        } else {
            fprintf(stderr, "coneslam-node: --save-map: %s\n", err);
            rc = 3;
        }
    }
    if (L->have_out) {
        cs_outputs_extra_t extra = {NULL, &L->health, live_stats_json, L};
        L->have_out = false;
        if (!cs_outputs_finish(&L->out, opts->out_dir, &L->node->loop, &extra, L->algo, cfg->seed, err, sizeof err)) {
            fprintf(stderr, "coneslam-node: %s\n", err);
            rc = 3;
        }
    }
    return rc;
}

int cs_live_run(cs_node_state_t *node, const cs_node_config_t *cfg, const cs_live_opts_t *opts) {
    realtime_setup(cfg);
    live_t *L = &g_live;
    memset(L, 0, sizeof *L);
    L->node = node;
    L->cfg = cfg;
    L->algo = cfg->algorithm == CS_ALGO_EKF ? "ekf" : "fastslam2";
    int rc = live_open(L, cfg, opts);
    if (rc == 0) {
        rc = live_start_core(L, cfg);
    }
    if (rc == 0) {
        live_start_checkpoints(L, cfg);
        rc = live_open_outputs(L, opts);
    }
    if (rc == 0) {
        live_loop(L, cfg, opts);
        rc = live_finish(L, cfg, opts);
    }
    live_close(L);
    return rc;
}
