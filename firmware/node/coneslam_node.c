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
 * map_timeline.csv, faults.csv, events.csv and stats.json into OUT_DIR.
 *
 * Exit status, each failure with a message on stderr: 0 on success; 2 for a bad command line or config
 * file, or a core that refuses to start (cs_slam_init), and live for a start map that cannot be read;
 * 3 in replay for an unusable run directory (no odometry or no frame in it included), a start map that
 * cannot be read or that the core refuses, and an output, checkpoint or --save-map file that cannot be
 * written; 3 live for a CAN interface, DDS domain, recording or output directory that cannot be opened
 * and outputs that cannot be written at the end (cs_live.h).
 *
 * main only sequences: parse_args, load_config, then run_live or run_replay (start, core, run, finish); it
 * places the node's one cs_node_state_t (the ~60 MiB core, its loop, checkpoint writer and start map,
 * cs_node_state.h) and lends it to the mode that runs.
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
#include "cs_node_state.h"
#include "cs_outputs.h"
#include "cs_replay.h"

static void usage(FILE *f) {
    fprintf(f, "usage: coneslam-node [--config FILE] [live options]         run live on CAN + DDS\n"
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
    cs_node_state_t *node; /* main's: the core and loop the replay feeds, the checkpoint writer, the start map */
    cs_outputs_t *out;
    cs_checkpoint_t *ckpt; /* NULL: no checkpoints */
    bool persist_fault;    /* a resume file was refused (until a checkpoint is written) */
    int64_t skip_until_us; /* --resume: inputs arriving before this are not fed (0: none) */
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
    cs_node_loop_health(&c->node->loop, now_us, &in);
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
    cs_node_loop_can(&c->node->loop, f->id, f->data, f->len, f->stamp_us);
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
    if (cs_node_loop_frame(&c->node->loop, f)) {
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
    const char *start; /* "resume", "map" or "none" */
    const char *start_file;
    int load_status; /* cs_slam_load_map's, or 1: not tried */
    uint32_t start_cones;
    bool refused; /* the resume file was unusable (set aside) */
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
        fprintf(f,
                ", \"checkpoints\": {\"snapshots\": %llu, \"superseded\": %llu, \"written\": %llu, "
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

/* ---- the command line -------------------------------------------------------------------------- */

/* parse_args and the other steps return this to go on, else the process's exit status. */
#define GO_ON (-1)

/* The command line as given (the config file's values are in cs_node_config_t). */
typedef struct {
    const char *replay_dir, *out_dir, *config_path, *algo_name, *seed_text, *can_if, *domain_text, *record_dir;
    const char *save_map_path, *map_path, *ckpt_dir, *resume_path;
    double timeline_s, duration_s, resume_skip_s;
    bool use_yaw, yaw_flag, dds_loopback, ckpt_flag;
} args_t;

/* Options whose value must not be empty (paths and the resume gap) and the other options with a value. */
static const char *const k_persist_opts[] = {"--save-map", "--map",         "--checkpoint-dir",
                                             "--resume",   "--resume-skip", NULL};
static const char *const k_value_opts[] = {"--replay",    "--out",    "--config",
                                           "--algorithm", "--seed",   "--timeline-period",
                                           "--can",       "--domain", "--record",
                                           "--duration",  NULL};

static bool is_one_of(const char *a, const char *const *names) {
    for (; *names != NULL; names++) {
        if (strcmp(a, *names) == 0) {
            return true;
        }
    }
    return false;
}

/* One option with its value: stores a string, or checks and stores a number of seconds. */
static int take_value(args_t *a, const char *opt, const char *v) {
    const struct {
        const char *name;
        const char **dst;
    } strs[] = {
        {"--save-map", &a->save_map_path},  {"--map", &a->map_path},
        {"--checkpoint-dir", &a->ckpt_dir}, {"--resume", &a->resume_path},
        {"--replay", &a->replay_dir},       {"--out", &a->out_dir},
        {"--config", &a->config_path},      {"--algorithm", &a->algo_name},
        {"--seed", &a->seed_text},          {"--can", &a->can_if},
        {"--domain", &a->domain_text},      {"--record", &a->record_dir},
    };
    for (size_t k = 0; k < sizeof strs / sizeof strs[0]; k++) {
        if (strcmp(opt, strs[k].name) == 0) {
            *strs[k].dst = v;
            return GO_ON;
        }
    }
    char *end;
    double x = strtod(v, &end);
    if (strcmp(opt, "--resume-skip") == 0) {
        if (*end != 0 || !(x >= 0.0 && x <= 86400.0)) {
            fprintf(stderr, "coneslam-node: --resume-skip '%s': expected seconds in [0, 86400]\n", v);
            return 2;
        }
        a->resume_skip_s = x;
    } else if (strcmp(opt, "--duration") == 0) {
        if (*end != 0 || !(x > 0.0 && x <= 1e7)) {
            fprintf(stderr, "coneslam-node: --duration '%s': expected seconds > 0\n", v);
            return 2;
        }
        a->duration_s = x;
    } else { /* --timeline-period */
        if (*end != 0 || !(x >= 0.0 && x <= 3600.0)) {
            fprintf(stderr, "coneslam-node: --timeline-period '%s': expected seconds in [0, 3600]\n", v);
            return 2;
        }
        a->timeline_s = x;
    }
    return GO_ON;
}

/* The options that go together (live or replay, --resume-skip with --resume). */
static int check_combinations(const args_t *a) {
    if (a->replay_dir != NULL && a->out_dir == NULL) {
        fprintf(stderr, "coneslam-node: --out OUT_DIR is required with --replay\n");
        usage(stderr);
        return 2;
    }
    if (a->replay_dir != NULL &&
        (a->can_if || a->domain_text || a->record_dir || a->duration_s > 0.0 || a->dds_loopback || a->ckpt_flag)) {
        fprintf(stderr, "coneslam-node: --can, --domain, --record, --duration, --dds-loopback and --checkpoint are "
                        "live options; they do not go with --replay\n");
        return 2;
    }
    if (a->replay_dir == NULL && a->resume_path != NULL) {
        fprintf(stderr, "coneslam-node: --resume is a replay option (live resumes from [persist] checkpoint_dir)\n");
        return 2;
    }
    if (a->resume_path == NULL && a->resume_skip_s > 0.0) {
        fprintf(stderr, "coneslam-node: --resume-skip goes with --resume\n");
        return 2;
    }
    return GO_ON;
}

/* GO_ON, or the exit status: 0 after --help, 2 for a bad command line. */
static int parse_args(int argc, char **argv, args_t *a) {
    memset(a, 0, sizeof *a);
    a->timeline_s = 1.0;
    a->use_yaw = true;
    for (int i = 1; i < argc; i++) {
        const char *opt = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (strcmp(opt, "-h") == 0 || strcmp(opt, "--help") == 0) {
            usage(stdout);
            return 0;
        } else if (strcmp(opt, "--no-yaw-rate") == 0) {
            a->use_yaw = false;
            a->yaw_flag = true;
            continue;
        } else if (strcmp(opt, "--dds-loopback") == 0) {
            a->dds_loopback = true;
            continue;
        } else if (strcmp(opt, "--checkpoint") == 0) {
            a->ckpt_flag = true;
            continue;
        }
        bool persist = is_one_of(opt, k_persist_opts);
        if (!persist && !is_one_of(opt, k_value_opts)) {
            fprintf(stderr, "coneslam-node: unknown argument '%s' (see --help)\n", opt);
            return 2;
        }
        if (v == NULL || (persist && v[0] == '\0')) {
            fprintf(stderr, "coneslam-node: %s needs a value\n", opt);
            return 2;
        }
        i++;
        int rc = take_value(a, opt, v);
        if (rc != GO_ON) {
            return rc;
        }
    }
    return check_combinations(a);
}

/* ---- the config ------------------------------------------------------------------------------------ */

/* The config file (or the defaults), then the command line's overrides. GO_ON or exit status 2. */
static int load_config(const args_t *a, cs_node_config_t *cfg) {
    char err[CS_CONFIG_ERR_LEN];
    cs_node_config_default(cfg);
    if (a->config_path != NULL && cs_config_load_file(a->config_path, cfg, err, sizeof err) != CS_OK) {
        fprintf(stderr, "coneslam-node: %s\n", err);
        return 2;
    }
    if (a->algo_name != NULL) {
        if (strcmp(a->algo_name, "fastslam2") == 0) {
            cfg->algorithm = CS_ALGO_FASTSLAM2;
        } else if (strcmp(a->algo_name, "ekf") == 0) {
            cfg->algorithm = CS_ALGO_EKF;
        } else {
            fprintf(stderr, "coneslam-node: --algorithm '%s': expected fastslam2 or ekf\n", a->algo_name);
            return 2;
        }
    }
    if (a->seed_text != NULL && !parse_u64(a->seed_text, &cfg->seed)) {
        fprintf(stderr, "coneslam-node: --seed '%s': expected an unsigned 64-bit integer\n", a->seed_text);
        return 2;
    }
    const char *const paths[3] = {a->save_map_path, a->map_path, a->ckpt_dir};
    char *const fields[3] = {cfg->save_map, cfg->start_map, cfg->checkpoint_dir};
    for (int k = 0; k < 3; k++) {
        if (paths[k] != NULL) {
            if (strlen(paths[k]) >= sizeof cfg->save_map) {
                fprintf(stderr, "coneslam-node: '%s': path too long\n", paths[k]);
                return 2;
            }
            snprintf(fields[k], sizeof cfg->save_map, "%s", paths[k]);
        }
    }
    if (a->replay_dir == NULL && (a->ckpt_flag || a->ckpt_dir != NULL)) {
        cfg->checkpoint = true;
    }
    return GO_ON;
}

/* ---- live ------------------------------------------------------------------------------------------ */

/* The live options into the config, then the live node (cs_live.h) until a signal or the duration. */
static int run_live(const args_t *a, cs_node_config_t *cfg, cs_node_state_t *node) {
    if (a->can_if != NULL) {
        if (strlen(a->can_if) >= sizeof cfg->can_interface) {
            fprintf(stderr, "coneslam-node: --can '%s': interface name too long\n", a->can_if);
            return 2;
        }
        snprintf(cfg->can_interface, sizeof cfg->can_interface, "%s", a->can_if);
    }
    if (a->domain_text != NULL) {
        uint64_t d;
        if (!parse_u64(a->domain_text, &d) || d > 232) {
            fprintf(stderr, "coneslam-node: --domain '%s': expected an integer in [0, 232]\n", a->domain_text);
            return 2;
        }
        cfg->domain_id = (uint32_t)d;
    }
    if (a->record_dir != NULL) {
        if (strlen(a->record_dir) >= sizeof cfg->record_dir) {
            fprintf(stderr, "coneslam-node: --record: path too long\n");
            return 2;
        }
        snprintf(cfg->record_dir, sizeof cfg->record_dir, "%s", a->record_dir);
    }
    if (a->yaw_flag) {
        cfg->use_yaw_rate = a->use_yaw;
    }
    cs_live_opts_t lo = {a->out_dir, a->config_path, a->dds_loopback, a->duration_s};
    return cs_live_run(node, cfg, &lo);
}

/* ---- replay: the start ------------------------------------------------------------------------------ */

/* Where the replay's filter starts and, with a known map, how it is given to the core. */
typedef struct {
    cs_pose_t start; /* the filter's start pose */
    bool have_known; /* the node's known map holds a map to start on */
    bool keep_mapping;
    bool resume; /* the known map is a checkpoint resumed after a gap (cs_resume_known_map) */
    cs_pose_t hint;
    cs_resume_rules_t rules;
} replay_start_t;

/* --resume: the checkpoint's map, calibration and pose; an unusable file is set aside and the run starts
 * clean (with the persistence fault raised). */
static void start_from_resume(const args_t *a, ctx_t *ctx, persist_info_t *pi, replay_start_t *s) {
    static char msg[8800];
    cs_mapfile_t *known = &ctx->node->known;
    pi->start_file = a->resume_path;
    cs_resume_t r = cs_checkpoint_read(a->resume_path, true, ctx->node->filebuf, sizeof ctx->node->filebuf, known, msg,
                                       sizeof msg);
    if (r != CS_RESUME_OK) {
        fprintf(stderr, "coneslam-node: resume: %s; starting clean\n", msg);
        ctx->persist_fault = true;
        pi->refused = true;
        return;
    }
    s->have_known = true;
    s->hint = known->have_pose ? known->pose : s->start;
    s->keep_mapping = known->mode != CS_MODE_LOCALISING;
    s->resume = true;
    /* What the checkpoint holds is done: the inputs after its stamp (and the restart's gap) follow. */
    ctx->skip_until_us = known->stamp_us + 1 + (int64_t)(a->resume_skip_s * 1e6);
    pi->start = "resume";
    fprintf(stderr, "coneslam-node: resuming from %s (mode %s, %u closures)\n", msg, cs_mode_name(known->mode),
            known->closures);
}

/* --map / [persist] start_map: a map file or a track CSV. false when it cannot be read (exit 3). */
static bool start_from_map(cs_node_state_t *node, const cs_node_config_t *cfg, const cs_replay_t *replay,
                           persist_info_t *pi, replay_start_t *s) {
    cs_mapfile_error_t e;
    cs_mapfile_t *known = &node->known;
    pi->start_file = cfg->start_map;
    if (cs_mapfile_read_file(cfg->start_map, node->filebuf, sizeof node->filebuf, true, cfg->start_map_cone_var_m2,
                             known, &e) != CS_MAPFILE_OK) {
        fprintf(stderr, "coneslam-node: start map %s: %s (%s)\n", cfg->start_map, e.msg,
                cs_mapfile_status_str(e.status));
        return false;
    }
    s->have_known = true;
    s->keep_mapping = cfg->start_map_keep_mapping;
    /* The run's own start (its track.csv) is where the car stands; else the map's. */
    if (replay->have_start) {
        s->hint = replay->start;
    } else if (known->have_pose) {
        s->hint = known->pose;
    } else {
        s->rules.hint_radius_m = -1.0;
        s->rules.hint_yaw_rad = 4.0;
    }
    pi->start = "map";
    return true;
}

/* The start: a checkpoint to resume (--resume), a known map (--map / start_map), or an empty map.
 * false when the start map cannot be read. */
static bool choose_start(const args_t *a, const cs_node_config_t *cfg, const cs_replay_t *replay, ctx_t *ctx,
                         persist_info_t *pi, replay_start_t *s) {
    memset(s, 0, sizeof *s);
    s->start = replay->have_start ? replay->start : (cs_pose_t){0.0, 0.0, 0.0};
    s->hint = s->start;
    s->rules = (cs_resume_rules_t){cfg->start_map_hint_radius_m, cfg->start_map_hint_yaw_rad,
                                   cfg->resume_max_speed_mps,    cfg->resume_max_yaw_rate_radps,
                                   cfg->resume_max_accel_mps2,   cfg->resume_max_yaw_accel_radps2};
    pi->start = "none";
    pi->load_status = 1;
    pi->save_map = cfg->save_map[0] ? cfg->save_map : NULL;
    if (a->resume_path != NULL) {
        start_from_resume(a, ctx, pi, s);
    } else if (cfg->start_map[0] != '\0' && !start_from_map(ctx->node, cfg, replay, pi, s)) {
        return false;
    }
    if (s->have_known) {
        s->start = s->hint;
    }
    return true;
}

/* ---- replay: the core -------------------------------------------------------------------------------- */

/* The loop and the core at the start pose, then the known map. A checkpoint's map the core refuses starts
 * the run clean; a start map it refuses ends it. GO_ON, or exit status 2 (core init) or 3 (map refused). */
static int init_core(const args_t *a, const cs_node_config_t *cfg, const replay_start_t *s, ctx_t *ctx,
                     persist_info_t *pi) {
    cs_node_state_t *node = ctx->node;
    bool use_yaw_rate = a->yaw_flag ? a->use_yaw : cfg->use_yaw_rate;
    cs_status_t st = cs_node_loop_init(&node->loop, &node->slam, cfg->algorithm, &cfg->slam, s->start, cfg->seed,
                                       use_yaw_rate);
    if (st != CS_OK) {
        fprintf(stderr, "coneslam-node: core init failed: %s\n", cs_status_str(st));
        return 2;
    }
    if (!s->have_known) {
        return GO_ON;
    }
    cs_known_map_t km = cs_resume_known_map(&node->known, s->hint, &s->rules, s->keep_mapping, s->resume);
    st = cs_persist_load_map(&node->slam, &km);
    pi->load_status = (int)st;
    pi->start_cones = node->known.n_cones;
    if (st == CS_OK) {
        fprintf(stderr, "coneslam-node: known map: %u cones, pose hint (%.2f, %.2f, %.2f) within %.1f m, %.2f rad%s\n",
                km.n_cones, s->hint.x_m, s->hint.y_m, s->hint.yaw_rad, km.hint_radius_m, km.hint_yaw_rad,
                km.keep_mapping ? ", mapping new cones" : "");
        return GO_ON;
    }
    const char *no_load = st == CS_E_STATE ? " [this build has no cs_slam_load_map]" : "";
    if (a->resume_path == NULL) {
        fprintf(stderr, "coneslam-node: start map %s: the core refused it (%s)%s\n", cfg->start_map, cs_status_str(st),
                no_load);
        return 3;
    }
    fprintf(stderr, "coneslam-node: resume: the core refused the checkpoint's map (%s)%s; starting clean\n",
            cs_status_str(st), no_load);
    ctx->persist_fault = true;
    st = cs_node_loop_init(&node->loop, &node->slam, cfg->algorithm, &cfg->slam, s->start, cfg->seed, use_yaw_rate);
    return st == CS_OK ? GO_ON : 2;
}

/* ---- replay: the end ----------------------------------------------------------------------------------- */

static void print_summary(const cs_node_state_t *node, const char *algo) {
    const cs_counters_t *c = cs_slam_counters(&node->slam);
    fprintf(stderr,
            "coneslam-node: %s: %llu frames (%llu rejected), %llu odometry samples, map %u cones; update latency "
            "median %.0f us, p99 %.0f us, max %.0f us\n",
            algo, (unsigned long long)c->frames_accepted, (unsigned long long)node->loop.frames_rejected,
            (unsigned long long)c->odom_accepted, cs_slam_map_count(&node->slam),
            cs_latency_quantile_us(&node->loop.frame_latency, 0.5),
            cs_latency_quantile_us(&node->loop.frame_latency, 0.99), cs_latency_max_us(&node->loop.frame_latency));
}

/* The input is over: finish the back-end, the checkpoints, the map file, map.csv and stats.json; the exit
 * status (3 when an output failed or the run directory gave no odometry or no frame). */
static int finish_replay(const args_t *a, const cs_node_config_t *cfg, const cs_replay_t *replay, ctx_t *ctx,
                         persist_info_t *pi, bool persist_used) {
    cs_node_state_t *node = ctx->node;
    /* A back-end solve still in its slices ends and is adopted, so the final map is the one the next frames
     * would have had (events.csv gets its adoption at the last frame's stamp). */
    if (cs_slam_finish(&node->slam) == CS_OK && ctx->have_last_frame) {
        cs_outputs_backend(ctx->out, &node->slam, ctx->last_frame_stamp_us);
        if (ctx->ckpt != NULL) {
            (void)cs_checkpoint_frame(ctx->ckpt, &node->slam, ctx->last_frame_stamp_us); /* its adoption's checkpoint */
        }
    }
    if (ctx->ckpt != NULL) {
        cs_checkpoint_close(ctx->ckpt); /* what waits is written before the run ends */
    }
    bool saved_ok = true;
    if (cfg->save_map[0] != '\0') {
        saved_ok = save_map(cfg->save_map, &node->slam, ctx->have_last_frame ? ctx->last_frame_stamp_us : 0, pi);
    }
    const char *algo = cfg->algorithm == CS_ALGO_EKF ? "ekf" : "fastslam2";
    cs_outputs_extra_t extra = {&replay->counters, &ctx->health, persist_used ? persist_stats_json : NULL, pi};
    char err[4200];
    bool ok = cs_outputs_finish(ctx->out, a->out_dir, &node->loop, &extra, algo, cfg->seed, err, sizeof err);
    if (!ok) {
        fprintf(stderr, "coneslam-node: %s\n", err);
    }
    print_summary(node, algo);
    if (ok && node->loop.can.counters.samples == 0) {
        fprintf(stderr, "coneslam-node: unusable run directory: no odometry could be decoded from %s/can.log\n",
                a->replay_dir);
        return 3;
    }
    if (ok && cs_slam_counters(&node->slam)->frames_accepted == 0) {
        fprintf(stderr, "coneslam-node: unusable run directory: no perception frame could be processed\n");
        return 3;
    }
    return ok && saved_ok ? 0 : 3;
}

/* ---- replay ------------------------------------------------------------------------------------------- */

/* Replays a run directory through the loop into the outputs. One cleanup path: the outputs (when the run
 * ended before cs_outputs_finish) and the loaded run. */
static int run_replay(const args_t *a, cs_node_config_t *cfg, cs_node_state_t *node) {
    static cs_replay_t replay;
    static ctx_t ctx;
    static persist_info_t pi;
    static cs_outputs_t out;
    char err[4200];
    ctx.node = node;
    replay.log = stderr;
    if (!cs_replay_load(&replay, a->replay_dir, &cfg->slam, err, sizeof err)) {
        fprintf(stderr, "coneslam-node: unusable run directory: %s\n", err);
        return 3;
    }
    int rc = 3;
    const cs_param_info_t *bad = NULL;
    replay_start_t start;
    char perr[CS_CONFIG_ERR_LEN];
    if (cs_params_check(&cfg->slam, &bad, perr, sizeof perr) != CS_OK) {
        fprintf(stderr, "coneslam-node: parameters after applying %s/meta.json: %s\n", a->replay_dir, perr);
        goto done;
    }
    if (!choose_start(a, cfg, &replay, &ctx, &pi, &start)) {
        goto done;
    }
    if (!cs_outputs_open(&out, a->out_dir, a->timeline_s, err, sizeof err)) {
        fprintf(stderr, "coneslam-node: %s\n", err);
        goto done;
    }
    ctx.out = &out;
    node->loop.on_frame = frame_hook;
    node->loop.hook_ctx = &ctx;
    if ((rc = init_core(a, cfg, &start, &ctx, &pi)) != GO_ON) {
        goto done;
    }
    rc = 3;
    if (a->ckpt_dir != NULL) {
        char cerr[512];
        if (!cs_checkpoint_open(&node->ckpt, cfg->checkpoint_dir, cfg->checkpoint_period_s, cerr, sizeof cerr)) {
            fprintf(stderr, "coneslam-node: %s\n", cerr);
            goto done;
        }
        ctx.ckpt = &node->ckpt;
        pi.ckpt = &node->ckpt;
    }
    ctx.max_age_us = (int64_t)cfg->max_stamp_age_ms * 1000;
    ctx.max_lead_us = (int64_t)cfg->max_stamp_lead_ms * 1000;
    cs_health_config_t hc = cs_node_health_config(cfg);
    cs_health_init(&ctx.health, &hc);
    cs_replay_sink_t sink = {on_can, on_frame, &ctx};
    cs_replay_run(&replay, &sink);
    bool persist_used = a->resume_path != NULL || cfg->start_map[0] || a->ckpt_dir != NULL || cfg->save_map[0];
    rc = finish_replay(a, cfg, &replay, &ctx, &pi, persist_used);
done:
    cs_outputs_close(&out); /* nothing left after cs_outputs_finish; the files of a run that ended early */
    cs_replay_free(&replay);
    return rc;
}

int main(int argc, char **argv) {
    static cs_node_config_t cfg;
    static cs_node_state_t node; /* the one core (and loop, checkpoint writer, start map) of either mode */
    args_t a;
    int rc = parse_args(argc, argv, &a);
    if (rc == GO_ON) {
        rc = load_config(&a, &cfg);
    }
    if (rc != GO_ON) {
        return rc;
    }
    return a.replay_dir == NULL ? run_live(&a, &cfg, &node) : run_replay(&a, &cfg, &node);
}
