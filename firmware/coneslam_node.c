/*
 * coneslam-node: the SLAM node.
 *
 *   coneslam-node [--config FILE] [--can IFACE] [--domain N] [--record DIR] [--out DIR] [--duration S]
 *   coneslam-node --replay RUN_DIR --out OUT_DIR [--algorithm fastslam2|ekf] [--config FILE] [--seed N]
 *   both: [--save-map FILE] [--map FILE]; live: [--checkpoint] [--checkpoint-dir DIR];
 *   replay: [--checkpoint-dir DIR] [--resume FILE [--resume-skip S]]   (docs/persistence.md)
 *
 * Live: SocketCAN odometry and Cyclone DDS cone frames in, map/pose/updates/status out (cs_live.h).
 * Replay: a recorded run directory (docs/formats.md) through the same loop body; writes map.csv, poses.csv,
 * map_timeline.csv, faults.csv, events.csv and stats.json into OUT_DIR. Exit status: 0 on success, 2 for a bad command line or
 * config, 3 for an unusable run directory or a CAN interface / DDS domain that cannot be opened.
 */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "coneslam/cs_slam.h"
#include "cs_checkpoint.h"
#include "cs_config_file.h"
#include "cs_live.h"
#include "cs_mapfile.h"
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
            "  --save-map FILE       write the map file at the end of the run ([persist] save_map)\n"
            "  --map FILE            start on a known map: a map file or a track CSV ([persist] start_map)\n"
            "  --checkpoint-dir DIR  checkpoints into DIR/checkpoint.map ([persist] checkpoint_dir; live: also\n"
            "                        turns checkpoints and resume on; replay: checkpoints by frame stamp)\n"
            "live options:\n"
            "  --can IFACE           CAN interface (overrides [can] can_interface), e.g. can0 or vcan0\n"
            "  --domain N            DDS domain id (overrides [dds] domain_id)\n"
            "  --dds-loopback        keep DDS on the loopback interface (tests)\n"
            "  --record DIR          record what the node consumes as a run directory (replayable)\n"
            "  --duration S          stop after S seconds (default: run until SIGINT/SIGTERM)\n"
            "  --checkpoint          checkpoint periodically and resume from a young checkpoint at start\n"
            "                        ([persist] checkpoint)\n"
            "replay options:\n"
            "  --replay DIR          run directory to replay\n"
            "  --timeline-period S   map snapshot period for map_timeline.csv in seconds (0: off; default 1)\n"
            "  --resume FILE         resume from a checkpoint: its map, calibration and pose, the inputs from its\n"
            "                        stamp on (an unusable file is set aside as FILE.bad-N; the run starts clean)\n"
            "  --resume-skip S       ... and skip S more seconds of input (the restart's gap; default 0)\n"
            "  -h, --help            this text\n");
}

typedef struct {
    cs_node_loop_t *loop;
    cs_outputs_t *out;
    cs_checkpoint_t *ckpt;        /* NULL: no checkpoints */
    bool persist_fault;           /* a resume file was refused (until a checkpoint is written) */
    int64_t skip_until_us;        /* --resume: inputs arriving before this are not fed (0: none) */
    bool have_last_frame;
    int64_t last_frame_stamp_us;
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
    in.persist_fault = in.persist_fault || c->persist_fault;
    if (c->ckpt != NULL) {
        cs_checkpoint_stats_t cs;
        cs_checkpoint_stats(c->ckpt, &cs);
        if (cs.written > 0 && !cs.last_failed) {
            c->persist_fault = false; /* a refused resume file is history once a checkpoint is written */
        }
        in.persist_fault = in.persist_fault || c->persist_fault || cs.last_failed;
    }
    in.have_frame = c->have_frame;
    in.frame_us = c->frame_us;
    in.events[CS_HEALTH_EV_CLOCK] += c->clock_flags;
    cs_outputs_faults(c->out, now_us, cs_health_update(&c->health, &in));
}

static void on_can(void *vctx, const cs_replay_can_t *f) {
    ctx_t *c = vctx;
    if (f->stamp_us < c->skip_until_us) {
        return;
    }
    cs_node_loop_can(c->loop, f->id, f->data, f->len, f->stamp_us);
    replay_health(c, f->stamp_us);
}

static void on_frame(void *vctx, const cs_frame_t *f, int64_t arrival_us) {
    ctx_t *c = vctx;
    if (arrival_us < c->skip_until_us) {
        return;
    }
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
    ctx_t *c = vctx;
    cs_outputs_frame(c->out, loop->slam, stamp_us);
    c->have_last_frame = true;
    c->last_frame_stamp_us = stamp_us;
    if (c->ckpt != NULL) {
        (void)cs_checkpoint_frame(c->ckpt, loop->slam, stamp_us);
    }
}

/* stats.json's "persist" block (only when a persistence feature is in use: the golden outputs of a
 * default replay stay as they were). */
typedef struct {
    const char *start;            /* "resume", "map" or "none" */
    const char *start_file;
    int load_status;              /* cs_slam_load_map's, or 1: not tried */
    uint32_t start_cones;
    bool refused;                 /* the resume file was unusable (set aside) */
    cs_checkpoint_t *ckpt;
    const char *save_map;
    bool saved;
    uint32_t saved_cones;
    size_t saved_bytes;
} persist_info_t;

static void json_str(FILE *f, const char *s) {
    fputc('"', f);
    for (; s != NULL && *s; s++) {
        if (*s == '"' || *s == '\\') fputc('\\', f);
        if ((unsigned char)*s >= 0x20) fputc(*s, f);
    }
    fputc('"', f);
}

static void persist_stats_json(FILE *f, const void *vctx) {
    const persist_info_t *p = vctx;
    fprintf(f, "  \"persist\": {\"start\": ");
    json_str(f, p->start);
    fprintf(f, ", \"start_file\": ");
    json_str(f, p->start_file ? p->start_file : "");
    fprintf(f, ", \"load_status\": %d, \"start_cones\": %u, \"refused\": %s", p->load_status, p->start_cones,
            p->refused ? "true" : "false");
    if (p->ckpt != NULL) {
        cs_checkpoint_stats_t s;
        cs_checkpoint_stats(p->ckpt, &s);
        fprintf(f, ", \"checkpoints\": {\"snapshots\": %llu, \"superseded\": %llu, \"written\": %llu, "
                   "\"failed\": %llu, \"last_stamp_us\": %lld, \"last_bytes\": %llu, \"max_snapshot_us\": %.1f, "
                   "\"mean_snapshot_us\": %.1f, \"max_format_us\": %.1f, \"max_write_us\": %.1f}",
                (unsigned long long)s.snapshots, (unsigned long long)s.superseded, (unsigned long long)s.written,
                (unsigned long long)s.failed, (long long)s.last_stamp_us, (unsigned long long)s.last_bytes,
                (double)s.max_snapshot_ns / 1e3,
                s.snapshots ? (double)s.sum_snapshot_ns / 1e3 / (double)s.snapshots : 0.0,
                (double)s.max_format_ns / 1e3, (double)s.max_write_ns / 1e3);
    }
    fprintf(f, ", \"save_map\": ");
    json_str(f, p->save_map ? p->save_map : "");
    fprintf(f, ", \"saved\": %s, \"saved_cones\": %u, \"saved_bytes\": %zu},\n", p->saved ? "true" : "false",
            p->saved_cones, p->saved_bytes);
}

static cs_mapfile_t g_known;          /* the map the node starts on (resume or --map) */
static char g_filebuf[CS_MAPFILE_MAX_BYTES];
static cs_checkpoint_t g_ckpt;

/* Writes the map file of slam at stamp_us to path (atomically). */
static bool save_map(const char *path, const cs_slam_t *slam, cs_time_us_t stamp_us, persist_info_t *pi) {
    char err[512];
    if (!cs_persist_save_map(path, slam, stamp_us, &pi->saved_cones, &pi->saved_bytes, err, sizeof err)) {
        fprintf(stderr, "coneslam-node: --save-map: %s\n", err);
        return false;
    }
    pi->saved = true;
    fprintf(stderr, "coneslam-node: map file %s: %u cones, %zu bytes\n", path, pi->saved_cones, pi->saved_bytes);
    return true;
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
    const char *save_map_path = NULL, *map_path = NULL, *ckpt_dir = NULL, *resume_path = NULL;
    double timeline_s = 1.0, duration_s = 0.0, resume_skip_s = 0.0;
    bool use_yaw = true, yaw_flag = false, dds_loopback = false, ckpt_flag = false;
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
        } else if (strcmp(a, "--checkpoint") == 0) {
            ckpt_flag = true;
        } else if ((strcmp(a, "--save-map") == 0 || strcmp(a, "--map") == 0 || strcmp(a, "--checkpoint-dir") == 0 ||
                    strcmp(a, "--resume") == 0 || strcmp(a, "--resume-skip") == 0)) {
            if (v == NULL || v[0] == '\0') {
                fprintf(stderr, "coneslam-node: %s needs a value\n", a);
                return 2;
            }
            i++;
            if (strcmp(a, "--save-map") == 0) save_map_path = v;
            else if (strcmp(a, "--map") == 0) map_path = v;
            else if (strcmp(a, "--checkpoint-dir") == 0) ckpt_dir = v;
            else if (strcmp(a, "--resume") == 0) resume_path = v;
            else {
                char *end;
                resume_skip_s = strtod(v, &end);
                if (*end != 0 || !(resume_skip_s >= 0.0 && resume_skip_s <= 86400.0)) {
                    fprintf(stderr, "coneslam-node: --resume-skip '%s': expected seconds in [0, 86400]\n", v);
                    return 2;
                }
            }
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
    if (replay_dir != NULL && (can_if || domain_text || record_dir || duration_s > 0.0 || dds_loopback || ckpt_flag)) {
        fprintf(stderr, "coneslam-node: --can, --domain, --record, --duration, --dds-loopback and --checkpoint are "
                        "live options; they do not go with --replay\n");
        return 2;
    }
    if (replay_dir == NULL && resume_path != NULL) {
        fprintf(stderr, "coneslam-node: --resume is a replay option (live resumes from [persist] checkpoint_dir)\n");
        return 2;
    }
    if (resume_path == NULL && resume_skip_s > 0.0) {
        fprintf(stderr, "coneslam-node: --resume-skip goes with --resume\n");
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
    const char *const paths[3] = {save_map_path, map_path, ckpt_dir};
    char *const fields[3] = {cfg.save_map, cfg.start_map, cfg.checkpoint_dir};
    for (int k = 0; k < 3; k++) {
        if (paths[k] != NULL) {
            if (strlen(paths[k]) >= sizeof cfg.save_map) {
                fprintf(stderr, "coneslam-node: '%s': path too long\n", paths[k]);
                return 2;
            }
            snprintf(fields[k], sizeof cfg.save_map, "%s", paths[k]);
        }
    }
    if (replay_dir == NULL && (ckpt_flag || ckpt_dir != NULL)) {
        cfg.checkpoint = true;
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

    /* The start: a checkpoint to resume (--resume), a known map (--map / start_map), or an empty map. */
    static ctx_t ctx;
    static persist_info_t pi;
    pi.start = "none";
    pi.load_status = 1;
    pi.save_map = cfg.save_map[0] ? cfg.save_map : NULL;
    bool persist_used = resume_path != NULL || cfg.start_map[0] || ckpt_dir != NULL || cfg.save_map[0];
    bool have_known = false, keep_mapping = false;
    cs_pose_t hint = start;
    double age_s = 0.0;
    cs_resume_rules_t rules = {cfg.start_map_hint_radius_m, cfg.start_map_hint_yaw_rad, cfg.resume_max_speed_mps,
                               cfg.resume_max_yaw_rate_radps};
    if (resume_path != NULL) {
        static char msg[8800];
        pi.start_file = resume_path;
        cs_resume_t r = cs_checkpoint_read(resume_path, true, g_filebuf, sizeof g_filebuf, &g_known, msg, sizeof msg);
        if (r == CS_RESUME_OK) {
            have_known = true;
            hint = g_known.have_pose ? g_known.pose : start;
            if (!g_known.have_pose) rules.hint_radius_m = -1.0;
            age_s = resume_skip_s;
            keep_mapping = g_known.mode != CS_MODE_LOCALISING;
            /* What the checkpoint holds is done: the inputs after its stamp (and the restart's gap) follow. */
            ctx.skip_until_us = g_known.stamp_us + 1 + (int64_t)(resume_skip_s * 1e6);
            pi.start = "resume";
            fprintf(stderr, "coneslam-node: resuming from %s (mode %s, %u closures)\n", msg, cs_mode_name(g_known.mode),
                    g_known.closures);
        } else {
            fprintf(stderr, "coneslam-node: resume: %s; starting clean\n", msg);
            ctx.persist_fault = true;
            pi.refused = true;
        }
    } else if (cfg.start_map[0] != '\0') {
        cs_mapfile_error_t e;
        pi.start_file = cfg.start_map;
        if (cs_mapfile_read_file(cfg.start_map, g_filebuf, sizeof g_filebuf, true, cfg.start_map_cone_var_m2, &g_known,
                                 &e) != CS_MAPFILE_OK) {
            fprintf(stderr, "coneslam-node: start map %s: %s (%s)\n", cfg.start_map, e.msg,
                    cs_mapfile_status_str(e.status));
            cs_replay_free(&replay);
            return 3;
        }
        have_known = true;
        keep_mapping = cfg.start_map_keep_mapping;
        /* The run's own start (its track.csv) is where the car stands; else the map's. */
        if (replay.have_start) {
            hint = replay.start;
        } else if (g_known.have_pose) {
            hint = g_known.pose;
        } else {
            rules.hint_radius_m = -1.0;
            rules.hint_yaw_rad = 4.0;
        }
        pi.start = "map";
    }
    if (have_known) {
        start = hint;
    }

    static cs_outputs_t out;
    if (!cs_outputs_open(&out, out_dir, timeline_s, rerr, sizeof rerr)) {
        fprintf(stderr, "coneslam-node: %s\n", rerr);
        cs_replay_free(&replay);
        return 3;
    }
    ctx.loop = &g_loop;
    ctx.out = &out;
    g_loop.on_frame = frame_hook;
    g_loop.hook_ctx = &ctx;
    bool use_yaw_rate = yaw_flag ? use_yaw : cfg.use_yaw_rate;
    cs_status_t st = cs_node_loop_init(&g_loop, &g_slam, cfg.algorithm, &cfg.slam, start, cfg.seed, use_yaw_rate);
    if (st != CS_OK) {
        fprintf(stderr, "coneslam-node: core init failed: %s\n", cs_status_str(st));
        cs_replay_free(&replay);
        return 2;
    }
    if (have_known) {
        cs_known_map_t km = cs_resume_known_map(&g_known, hint, age_s, &rules, keep_mapping);
        st = cs_persist_load_map(&g_slam, &km);
        pi.load_status = (int)st;
        pi.start_cones = g_known.n_cones;
        if (st == CS_OK) {
            fprintf(stderr,
                    "coneslam-node: known map: %u cones, pose hint (%.2f, %.2f, %.2f) within %.1f m, %.2f rad%s\n",
                    km.n_cones, hint.x_m, hint.y_m, hint.yaw_rad, km.hint_radius_m, km.hint_yaw_rad,
                    km.keep_mapping ? ", mapping new cones" : "");
        } else if (resume_path != NULL) {
            fprintf(stderr, "coneslam-node: resume: the core refused the checkpoint's map (%s)%s; starting clean\n",
                    cs_status_str(st), st == CS_E_STATE ? " [this build has no cs_slam_load_map]" : "");
            ctx.persist_fault = true;
            st = cs_node_loop_init(&g_loop, &g_slam, cfg.algorithm, &cfg.slam, start, cfg.seed, use_yaw_rate);
            if (st != CS_OK) {
                cs_replay_free(&replay);
                return 2;
            }
        } else {
            fprintf(stderr, "coneslam-node: start map %s: the core refused it (%s)%s\n", cfg.start_map,
                    cs_status_str(st), st == CS_E_STATE ? " [this build has no cs_slam_load_map]" : "");
            cs_replay_free(&replay);
            return 3;
        }
    }
    if (ckpt_dir != NULL) {
        char cerr[512];
        if (!cs_checkpoint_open(&g_ckpt, cfg.checkpoint_dir, cfg.checkpoint_period_s, cerr, sizeof cerr)) {
            fprintf(stderr, "coneslam-node: %s\n", cerr);
            cs_replay_free(&replay);
            return 3;
        }
        ctx.ckpt = &g_ckpt;
        pi.ckpt = &g_ckpt;
    }
    ctx.max_age_us = (int64_t)cfg.max_stamp_age_ms * 1000;
    ctx.max_lead_us = (int64_t)cfg.max_stamp_lead_ms * 1000;
    cs_health_config_t hc = cs_node_health_config(&cfg);
    cs_health_init(&ctx.health, &hc);
    cs_replay_sink_t sink = {on_can, on_frame, &ctx};
    cs_replay_run(&replay, &sink);
    /* The input is over: a back-end solve still in its slices ends and is adopted, so the final map is the
     * one the next frames would have had (events.csv gets its adoption at the last frame's stamp). */
    if (cs_slam_finish(&g_slam) == CS_OK && ctx.have_last_frame) {
        cs_outputs_backend(&out, &g_slam, ctx.last_frame_stamp_us);
        if (ctx.ckpt != NULL) {
            (void)cs_checkpoint_frame(ctx.ckpt, &g_slam, ctx.last_frame_stamp_us); /* its adoption's checkpoint */
        }
    }
    if (ctx.ckpt != NULL) {
        cs_checkpoint_close(ctx.ckpt); /* what waits is written before the run ends */
    }
    bool saved_ok = true;
    if (cfg.save_map[0] != '\0') {
        saved_ok = save_map(cfg.save_map, &g_slam, ctx.have_last_frame ? ctx.last_frame_stamp_us : 0, &pi);
    }
    const char *algo = cfg.algorithm == CS_ALGO_EKF ? "ekf" : "fastslam2";
    cs_outputs_extra_t extra = {&replay.counters, &ctx.health, persist_used ? persist_stats_json : NULL, &pi};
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
    int rc = ok && saved_ok ? 0 : 3;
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
