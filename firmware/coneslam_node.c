/*
 * coneslam-node: the SLAM node.
 *
 *   coneslam-node [--config FILE] [--can IFACE] [--domain N] [--record DIR] [--out DIR] [--duration S]
 *   coneslam-node --replay RUN_DIR --out OUT_DIR [--algorithm fastslam2|ekf] [--config FILE] [--seed N]
 *
 * Live: SocketCAN odometry and Cyclone DDS cone frames in, map/pose/updates/status out (cs_live.h).
 * Replay: a recorded run directory (design.md §4) through the same loop body; writes map.csv, poses.csv,
 * map_timeline.csv and stats.json into OUT_DIR. Exit status: 0 on success, 2 for a bad command line or
 * config, 3 for an unusable run directory or a CAN interface / DDS domain that cannot be opened.
 */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "coneslam/cs_slam.h"
#include "cs_config_file.h"
#include "cs_live.h"
#include "cs_node_loop.h"
#include "cs_outputs.h"
#include "cs_replay.h"

static cs_slam_t g_slam;
static cs_node_loop_t g_loop;

static void usage(FILE *f) {
    fprintf(f,
            "usage: coneslam-node [--config FILE] [live options]         run live on CAN + DDS\n"
            "       coneslam-node --replay RUN_DIR --out OUT_DIR [options] replay a recorded run\n"
            "\n"
            "Live: wheel speeds and steering from SocketCAN ([can] can_interface), cone detections from DDS\n"
            "topic rt/perception/cones (eufs_msgs/ConeArrayWithCovariance, frame base_footprint); publishes\n"
            "rt/slam/map, rt/slam/map_updates, rt/slam/pose (nav_msgs/Odometry) and rt/slam/status on\n"
            "[dds] domain_id. SIGINT/SIGTERM stop it cleanly (final map and stats into --out).\n"
            "Replay: feeds RUN_DIR (can.log, cones.jsonl, optional meta.json and track.csv) through the same\n"
            "loop and writes map.csv, poses.csv, map_timeline.csv and stats.json into OUT_DIR.\n"
            "\n"
            "options:\n"
            "  --config FILE         INI config (see config/coneslam.ini); defaults apply without it\n"
            "  --algorithm NAME      fastslam2 (default) or ekf; overrides the config\n"
            "  --seed N              PRNG seed (unsigned 64-bit); overrides the config\n"
            "  --out DIR             output directory for map.csv, poses.csv, stats.json (created if missing)\n"
            "  --no-yaw-rate         ignore the yaw-rate frames even when the bus or log has them\n"
            "live options:\n"
            "  --can IFACE           CAN interface (overrides [can] can_interface), e.g. can0 or vcan0\n"
            "  --domain N            DDS domain id (overrides [dds] domain_id)\n"
            "  --dds-loopback        keep DDS on the loopback interface (tests)\n"
            "  --record DIR          record what the node consumes as a run directory (replayable)\n"
            "  --duration S          stop after S seconds (default: run until SIGINT/SIGTERM)\n"
            "replay options:\n"
            "  --replay DIR          run directory to replay\n"
            "  --timeline-period S   map snapshot period for map_timeline.csv in seconds (0: off; default 1)\n"
            "  -h, --help            this text\n");
}

typedef struct {
    cs_node_loop_t *loop;
    cs_outputs_t *out;
    cs_health_t health;
    int64_t max_age_us, max_lead_us; /* [dds] stamp limits: the replay flags, never rejects, stamps past them */
    uint64_t clock_flags;
    bool have_frame;
    int64_t frame_us;
} ctx_t;

/* The replay's health word after each input, on the recorded arrival clock: the same word the live node
 * would have computed at that moment from the same inputs (less what only live has: the interface
 * state, DDS validation, loop slips). Read-only: the map and poses do not depend on it. */
static void replay_health(ctx_t *c, int64_t now_us) {
    cs_health_input_t in;
    cs_node_loop_health(c->loop, now_us, &in);
    in.have_frame = c->have_frame;
    in.frame_us = c->frame_us;
    in.events[CS_HEALTH_EV_CLOCK] += c->clock_flags;
    cs_outputs_faults(c->out, now_us, cs_health_update(&c->health, &in));
}

static void on_can(void *vctx, const cs_replay_can_t *f) {
    ctx_t *c = vctx;
    cs_node_loop_can(c->loop, f->id, f->data, f->len, f->stamp_us);
    replay_health(c, f->stamp_us);
}

static void on_frame(void *vctx, const cs_frame_t *f, int64_t arrival_us) {
    ctx_t *c = vctx;
    /* A stamp the live node would have refused as too old or too far ahead of its clock (the recorded
     * arrival): the replay still processes the frame, as it always has, but says so. */
    if ((c->max_age_us > 0 && arrival_us - f->stamp_us > c->max_age_us) ||
        (c->max_lead_us >= 0 && f->stamp_us - arrival_us > c->max_lead_us)) {
        c->clock_flags++;
    }
    if (cs_node_loop_frame(c->loop, f)) {
        c->have_frame = true;
        c->frame_us = arrival_us;
    }
    replay_health(c, arrival_us);
}

static void frame_hook(void *vctx, const cs_node_loop_t *loop, cs_time_us_t stamp_us) {
    cs_outputs_frame((cs_outputs_t *)vctx, loop->slam, stamp_us);
}

static bool parse_u64(const char *s, uint64_t *out) {
    if (s == NULL || *s == 0 || *s == '-') {
        return false;
    }
    char *end;
    errno = 0;
    unsigned long long v = strtoull(s, &end, 10);
    if (errno != 0 || *end != 0) {
        return false;
    }
    *out = (uint64_t)v;
    return true;
}

int main(int argc, char **argv) {
    const char *replay_dir = NULL, *out_dir = NULL, *config_path = NULL, *algo_name = NULL;
    const char *seed_text = NULL, *can_if = NULL, *domain_text = NULL, *record_dir = NULL;
    double timeline_s = 1.0, duration_s = 0.0;
    bool use_yaw = true, yaw_flag = false, dds_loopback = false;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (strcmp(a, "-h") == 0 || strcmp(a, "--help") == 0) {
            usage(stdout);
            return 0;
        } else if (strcmp(a, "--no-yaw-rate") == 0) {
            use_yaw = false;
            yaw_flag = true;
        } else if (strcmp(a, "--dds-loopback") == 0) {
            dds_loopback = true;
        } else if (strcmp(a, "--replay") == 0 || strcmp(a, "--out") == 0 || strcmp(a, "--config") == 0 ||
                   strcmp(a, "--algorithm") == 0 || strcmp(a, "--seed") == 0 || strcmp(a, "--timeline-period") == 0 ||
                   strcmp(a, "--can") == 0 || strcmp(a, "--domain") == 0 || strcmp(a, "--record") == 0 ||
                   strcmp(a, "--duration") == 0) {
            if (v == NULL) {
                fprintf(stderr, "coneslam-node: %s needs a value\n", a);
                return 2;
            }
            i++;
            if (strcmp(a, "--replay") == 0) replay_dir = v;
            else if (strcmp(a, "--out") == 0) out_dir = v;
            else if (strcmp(a, "--config") == 0) config_path = v;
            else if (strcmp(a, "--algorithm") == 0) algo_name = v;
            else if (strcmp(a, "--seed") == 0) seed_text = v;
            else if (strcmp(a, "--can") == 0) can_if = v;
            else if (strcmp(a, "--domain") == 0) domain_text = v;
            else if (strcmp(a, "--record") == 0) record_dir = v;
            else if (strcmp(a, "--duration") == 0) {
                char *end;
                duration_s = strtod(v, &end);
                if (*end != 0 || !(duration_s > 0.0 && duration_s <= 1e7)) {
                    fprintf(stderr, "coneslam-node: --duration '%s': expected seconds > 0\n", v);
                    return 2;
                }
            } else {
                char *end;
                timeline_s = strtod(v, &end);
                if (*end != 0 || !(timeline_s >= 0.0 && timeline_s <= 3600.0)) {
                    fprintf(stderr, "coneslam-node: --timeline-period '%s': expected seconds in [0, 3600]\n", v);
                    return 2;
                }
            }
        } else {
            fprintf(stderr, "coneslam-node: unknown argument '%s' (see --help)\n", a);
            return 2;
        }
    }
    if (replay_dir != NULL && out_dir == NULL) {
        fprintf(stderr, "coneslam-node: --out OUT_DIR is required with --replay\n");
        usage(stderr);
        return 2;
    }
    if (replay_dir != NULL && (can_if || domain_text || record_dir || duration_s > 0.0 || dds_loopback)) {
        fprintf(stderr, "coneslam-node: --can, --domain, --record, --duration and --dds-loopback are live options; "
                        "they do not go with --replay\n");
        return 2;
    }

    static cs_node_config_t cfg;
    char err[CS_CONFIG_ERR_LEN];
    cs_node_config_default(&cfg);
    if (config_path != NULL && cs_config_load_file(config_path, &cfg, err, sizeof err) != CS_OK) {
        fprintf(stderr, "coneslam-node: %s\n", err);
        return 2;
    }
    if (algo_name != NULL) {
        if (strcmp(algo_name, "fastslam2") == 0) {
            cfg.algorithm = CS_ALGO_FASTSLAM2;
        } else if (strcmp(algo_name, "ekf") == 0) {
            cfg.algorithm = CS_ALGO_EKF;
        } else {
            fprintf(stderr, "coneslam-node: --algorithm '%s': expected fastslam2 or ekf\n", algo_name);
            return 2;
        }
    }
    if (seed_text != NULL && !parse_u64(seed_text, &cfg.seed)) {
        fprintf(stderr, "coneslam-node: --seed '%s': expected an unsigned 64-bit integer\n", seed_text);
        return 2;
    }

    if (replay_dir == NULL) {
        if (can_if != NULL) {
            if (strlen(can_if) >= sizeof cfg.can_interface) {
                fprintf(stderr, "coneslam-node: --can '%s': interface name too long\n", can_if);
                return 2;
            }
            snprintf(cfg.can_interface, sizeof cfg.can_interface, "%s", can_if);
        }
        if (domain_text != NULL) {
            uint64_t d;
            if (!parse_u64(domain_text, &d) || d > 232) {
                fprintf(stderr, "coneslam-node: --domain '%s': expected an integer in [0, 232]\n", domain_text);
                return 2;
            }
            cfg.domain_id = (uint32_t)d;
        }
        if (record_dir != NULL) {
            if (strlen(record_dir) >= sizeof cfg.record_dir) {
                fprintf(stderr, "coneslam-node: --record: path too long\n");
                return 2;
            }
            snprintf(cfg.record_dir, sizeof cfg.record_dir, "%s", record_dir);
        }
        if (yaw_flag) {
            cfg.use_yaw_rate = use_yaw;
        }
        cs_live_opts_t lo = {out_dir, config_path, dds_loopback, duration_s};
        return cs_live_run(&cfg, &lo);
    }

    static cs_replay_t replay;
    replay.log = stderr;
    char rerr[4200];
    if (!cs_replay_load(&replay, replay_dir, &cfg.slam, rerr, sizeof rerr)) {
        fprintf(stderr, "coneslam-node: unusable run directory: %s\n", rerr);
        return 3;
    }
    const cs_param_info_t *bad = NULL;
    if (cs_params_check(&cfg.slam, &bad, err, sizeof err) != CS_OK) {
        fprintf(stderr, "coneslam-node: parameters after applying %s/meta.json: %s\n", replay_dir, err);
        cs_replay_free(&replay);
        return 3;
    }
    cs_pose_t start = replay.have_start ? replay.start : (cs_pose_t){0.0, 0.0, 0.0};

    static cs_outputs_t out;
    if (!cs_outputs_open(&out, out_dir, timeline_s, rerr, sizeof rerr)) {
        fprintf(stderr, "coneslam-node: %s\n", rerr);
        cs_replay_free(&replay);
        return 3;
    }
    g_loop.on_frame = frame_hook;
    g_loop.hook_ctx = &out;
    cs_status_t st = cs_node_loop_init(&g_loop, &g_slam, cfg.algorithm, &cfg.slam, start, cfg.seed,
                                       yaw_flag ? use_yaw : cfg.use_yaw_rate);
    if (st != CS_OK) {
        fprintf(stderr, "coneslam-node: core init failed: %s\n", cs_status_str(st));
        cs_replay_free(&replay);
        return 2;
    }
    static ctx_t ctx;
    ctx.loop = &g_loop;
    ctx.out = &out;
    ctx.max_age_us = (int64_t)cfg.max_stamp_age_ms * 1000;
    ctx.max_lead_us = (int64_t)cfg.max_stamp_lead_ms * 1000;
    cs_health_config_t hc = cs_node_health_config(&cfg);
    cs_health_init(&ctx.health, &hc);
    cs_replay_sink_t sink = {on_can, on_frame, &ctx};
    cs_replay_run(&replay, &sink);
    const char *algo = cfg.algorithm == CS_ALGO_EKF ? "ekf" : "fastslam2";
    cs_outputs_extra_t extra = {&replay.counters, &ctx.health, NULL, NULL};
    bool ok = cs_outputs_finish(&out, out_dir, &g_loop, &extra, algo, cfg.seed, rerr, sizeof rerr);
    if (!ok) {
        fprintf(stderr, "coneslam-node: %s\n", rerr);
    }
    const cs_counters_t *c = cs_slam_counters(&g_slam);
    fprintf(stderr,
            "coneslam-node: %s: %llu frames (%llu rejected), %llu odometry samples, map %u cones; update latency "
            "median %.0f us, p99 %.0f us, max %.0f us\n",
            algo, (unsigned long long)c->frames_accepted, (unsigned long long)g_loop.frames_rejected,
            (unsigned long long)c->odom_accepted, cs_slam_map_count(&g_slam),
            cs_latency_quantile_us(&g_loop.frame_latency, 0.5), cs_latency_quantile_us(&g_loop.frame_latency, 0.99),
            cs_latency_max_us(&g_loop.frame_latency));
    int rc = ok ? 0 : 3;
    if (ok && g_loop.can.counters.samples == 0) {
        fprintf(stderr, "coneslam-node: unusable run directory: no odometry could be decoded from %s/can.log\n",
                replay_dir);
        rc = 3;
    } else if (ok && c->frames_accepted == 0) {
        fprintf(stderr, "coneslam-node: unusable run directory: no perception frame could be processed\n");
        rc = 3;
    }
    cs_replay_free(&replay);
    return rc;
}
