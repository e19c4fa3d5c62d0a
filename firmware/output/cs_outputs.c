#define _POSIX_C_SOURCE 200809L
#include "cs_outputs.h"

#include <errno.h>
#include <string.h>
#include <sys/stat.h>

bool cs_mkdir_p(const char *dir) {
    char buf[4096];
    size_t n = strlen(dir);
    if (n == 0 || n >= sizeof buf) {
        return false;
    }
    memcpy(buf, dir, n + 1);
    for (size_t i = 1; i <= n; i++) {
        if (buf[i] == '/' || buf[i] == 0) {
            char c = buf[i];
            buf[i] = 0;
            if (mkdir(buf, 0775) != 0 && errno != EEXIST) {
                return false;
            }
            buf[i] = c;
        }
    }
    return true;
}

static FILE *open_in(const char *dir, const char *name, char *err, size_t err_len) {
    char path[4096];
    snprintf(path, sizeof path, "%s/%s", dir, name);
    FILE *f = fopen(path, "w");
    if (f == NULL) {
        snprintf(err, err_len, "%s: %s", path, strerror(errno));
    }
    return f;
}

bool cs_outputs_open(cs_outputs_t *o, const char *out_dir, double timeline_period_s, char *err, size_t err_len) {
    memset(o, 0, sizeof *o);
    if (!cs_mkdir_p(out_dir)) {
        snprintf(err, err_len, "%s: cannot create: %s", out_dir, strerror(errno));
        return false;
    }
    o->poses = open_in(out_dir, "poses.csv", err, err_len);
    if (o->poses == NULL) {
        goto fail;
    }
    fprintf(o->poses, "t,x,y,yaw\n");
    o->timeline_period_us = (int64_t)(timeline_period_s * 1e6);
    if (o->timeline_period_us > 0) {
        o->timeline = open_in(out_dir, "map_timeline.csv", err, err_len);
        if (o->timeline == NULL) {
            goto fail;
        }
        fprintf(o->timeline, "t,id,tag,x,y\n");
    }
    o->faults = open_in(out_dir, "faults.csv", err, err_len);
    if (o->faults == NULL) {
        goto fail;
    }
    fprintf(o->faults, "t,faults,names\n");
    o->events = open_in(out_dir, "events.csv", err, err_len);
    if (o->events == NULL) {
        goto fail;
    }
    fprintf(o->events, "stamp_us,event,detail\n");
    return true;
fail:
    cs_outputs_close(o);
    return false;
}

void cs_outputs_close(cs_outputs_t *o) {
    FILE **files[4] = {&o->poses, &o->timeline, &o->faults, &o->events};
    for (int i = 0; i < 4; i++) {
        if (*files[i] != NULL) {
            fclose(*files[i]);
            *files[i] = NULL;
        }
    }
}

/* events.csv rows for what changed in the back-end's record since the last frame. The detail is
 * space-separated key=value (no commas), core units. */
static void backend_events(cs_outputs_t *o, const cs_slam_t *slam, cs_time_us_t stamp_us) {
    cs_backend_status_t b;
    if (o->events == NULL || cs_slam_backend_status(slam, &b) != CS_OK) {
        return;
    }
    const cs_backend_status_t *p = &o->last_backend;
    FILE *f = o->events;
    long long t = (long long)stamp_us;
    if (o->have_backend && b.closures_accepted != p->closures_accepted) {
        fprintf(f, "%lld,closure,accepted=%u rejected=%u matches=%u shift_m=%.6f rot_rad=%.6f rms_m=%.6f\n", t,
                b.closures_accepted, b.closures_rejected, b.closure_matches, b.closure_shift_m, b.closure_rot_rad,
                b.closure_rms_m);
    }
    if (o->have_backend && b.adoptions != p->adoptions) {
        fprintf(f, "%lld,adoption,adoptions=%u cones=%u iterations=%u slices=%u max_correction_m=%.6f\n", t,
                b.adoptions, cs_slam_map_count(slam), b.iterations, b.slices, b.max_correction_m);
    }
    if (o->have_backend && b.numeric_failures != p->numeric_failures) {
        fprintf(f, "%lld,solve_abandoned,numeric_failures=%llu\n", t, (unsigned long long)b.numeric_failures);
    }
    if (!o->have_backend || b.mode != p->mode) {
        fprintf(f, "%lld,mode,%s\n", t, cs_mode_name(b.mode));
    }
    o->have_backend = true;
    o->last_backend = b;
}

void cs_outputs_backend(cs_outputs_t *o, const cs_slam_t *slam, cs_time_us_t stamp_us) {
    backend_events(o, slam, stamp_us);
}

void cs_outputs_faults(cs_outputs_t *o, cs_time_us_t t_us, uint32_t faults) {
    if (o->faults == NULL || (o->have_faults && faults == o->last_faults)) {
        return;
    }
    o->have_faults = true;
    o->last_faults = faults;
    cs_print_seconds(o->faults, t_us);
    fprintf(o->faults, ",0x%05X,", faults);
    const char *sep = "";
    for (uint32_t b = 0; b < CS_FAULT_BITS; b++) {
        if ((faults >> b) & 1u) {
            fprintf(o->faults, "%s%s", sep, cs_health_bit_name(b));
            sep = "|";
        }
    }
    fputc('\n', o->faults);
}

void cs_print_seconds(FILE *f, cs_time_us_t t_us) {
    /* Exact decimal seconds from integer microseconds (no binary rounding of the stamp). */
    long long s = t_us / 1000000, us = t_us % 1000000;
    if (us < 0) {
        s -= 1;
        us += 1000000;
    }
    fprintf(f, "%lld.%06lld", s, us);
}

void cs_outputs_frame(cs_outputs_t *o, const cs_slam_t *slam, cs_time_us_t stamp_us) {
    backend_events(o, slam, stamp_us);
    cs_pose_estimate_t e;
    if (cs_slam_get_pose(slam, &e) == CS_OK && o->poses != NULL) {
        cs_print_seconds(o->poses, stamp_us);
        fprintf(o->poses, ",%.17g,%.17g,%.17g\n", e.pose.x_m, e.pose.y_m, e.pose.yaw_rad);
    }
    if (o->timeline == NULL) {
        return;
    }
    if (!o->have_timeline || stamp_us >= o->next_timeline_us) {
        o->have_timeline = true;
        o->next_timeline_us = stamp_us + o->timeline_period_us;
        cs_map_iter_t it = {0};
        cs_landmark_t lm;
        while (cs_slam_map_next(slam, &it, &lm)) {
            cs_print_seconds(o->timeline, stamp_us);
            fprintf(o->timeline, ",%u,%s,%.6f,%.6f\n", lm.id, cs_tag_name(lm.tag), lm.x_m, lm.y_m);
        }
    }
}

/* worst_stamp_us: the stamp of the slowest frame (< 0: not given, left out). */
static void latency_json(FILE *f, const char *name, const cs_latency_t *l, bool histogram,
                         cs_time_us_t worst_stamp_us) {
    fprintf(f,
            "  \"%s\": {\"count\": %llu, \"median\": %.1f, \"p99\": %.1f, \"max\": %.1f, \"mean\": %.2f, "
            "\"over_%d_us\": %llu",
            name, (unsigned long long)l->count, cs_latency_quantile_us(l, 0.5), cs_latency_quantile_us(l, 0.99),
            cs_latency_max_us(l), cs_latency_mean_us(l), CS_LAT_MAX_US, (unsigned long long)l->overflow);
    if (worst_stamp_us >= 0) {
        fprintf(f, ", \"max_stamp_us\": %lld", (long long)worst_stamp_us);
    }
    if (histogram) {
        /* Log-spaced bins from 1 us to CS_LAT_MAX_US for plotting. */
        static const uint32_t edges[] = {0,    2,    5,    10,   20,   50,    100,   150,   200,
                                         300,  400,  500,  600,  700,  800,   900,   1000,  1250,
                                         1500, 2000, 3000, 5000, 7500, 10000, 20000, 50000, CS_LAT_MAX_US};
        size_t ne = sizeof edges / sizeof edges[0];
        fprintf(f, ", \"histogram\": {\"edges_us\": [");
        for (size_t i = 0; i < ne; i++) {
            fprintf(f, "%s%u", i ? ", " : "", edges[i]);
        }
        fprintf(f, "], \"counts\": [");
        for (size_t i = 0; i + 1 < ne; i++) {
            uint64_t c = 0;
            for (uint32_t us = edges[i]; us < edges[i + 1]; us++) {
                c += l->hist[us];
            }
            fprintf(f, "%s%llu", i ? ", " : "", (unsigned long long)c);
        }
        fprintf(f, "]}");
    }
    fprintf(f, "}");
}

/* What the odometry calibration learnt: value and 1-sigma of each error, in the core's units. */
static void calibration_json(FILE *s, const cs_slam_t *slam) {
    cs_calibration_t cal;
    if (cs_slam_calibration(slam, &cal) != CS_OK) {
        return;
    }
    fprintf(s,
            "  \"calibration\": {\"gyro_bias_radps\": %.9g, \"gyro_bias_sigma_radps\": %.9g, "
            "\"wheel_diff_scale\": %.9g, \"wheel_diff_scale_sigma\": %.9g, "
            "\"wheel_diff_offset_radpm\": %.9g, \"wheel_diff_offset_sigma_radpm\": %.9g, "
            "\"steer_offset_rad\": %.9g, \"steer_offset_sigma_rad\": %.9g, "
            "\"understeer_radpmps2\": %.9g, \"understeer_sigma_radpmps2\": %.9g, "
            "\"n_standstill\": %u, \"n_moving\": %u, \"n_rejected\": %u},\n",
            cal.gyro_bias_radps, cal.gyro_bias_sigma_radps, cal.wheel_diff_scale, cal.wheel_diff_scale_sigma,
            cal.wheel_diff_offset_radpm, cal.wheel_diff_offset_sigma_radpm, cal.steer_offset_rad,
            cal.steer_offset_sigma_rad, cal.understeer_radpmps2, cal.understeer_sigma_radpmps2, cal.n_standstill,
            cal.n_moving, cal.n_rejected);
}

/* The lap-closure back-end: mode, the closure, the last solve (core units). */
static void backend_json(FILE *s, const cs_slam_t *slam) {
    cs_backend_status_t b;
    if (cs_slam_backend_status(slam, &b) != CS_OK) {
        return;
    }
    fprintf(s,
            "  \"backend\": {\"mode\": \"%s\", \"closures_accepted\": %u, \"closures_rejected\": %u, "
            "\"closure_stamp_us\": %lld, \"adopted_stamp_us\": %lld, \"closure_matches\": %u, "
            "\"closure_shift_m\": %.9g, \"closure_rot_rad\": %.9g, \"closure_rms_m\": %.9g, "
            "\"keyframes\": %u, \"landmarks\": %u, \"observations\": %u, \"variables\": %u, "
            "\"profile_entries\": %u, \"iterations\": %u, "
            "\"slices\": %u, \"cost_initial\": %.9g, \"cost_final\": %.9g, \"max_correction_m\": %.9g, "
            "\"record_overflow\": %llu, \"numeric_failures\": %llu, \"calib_gyro_bias_radps\": %.9g, "
            "\"calib_curvature_radpm\": %.9g, \"calib_speed_scale\": %.9g, \"calib_slip_pmps2\": %.9g, "
            "\"adoptions\": %u, \"frames_solving\": %llu},\n",
            cs_mode_name(b.mode), b.closures_accepted, b.closures_rejected, (long long)b.closure_stamp_us,
            (long long)b.adopted_stamp_us, b.closure_matches, b.closure_shift_m, b.closure_rot_rad, b.closure_rms_m,
            b.keyframes, b.landmarks, b.observations, b.variables, b.profile_entries, b.iterations, b.slices,
            b.cost_initial, b.cost_final, b.max_correction_m, (unsigned long long)b.record_overflow,
            (unsigned long long)b.numeric_failures, b.calib_gyro_bias_radps, b.calib_curvature_radpm,
            b.calib_speed_scale, b.calib_slip_pmps2, b.adoptions, (unsigned long long)b.frames_solving);
#ifndef CS_NO_LOAD_MAP /* a core without known maps (cs_checkpoint.h) has no reloc fields */
    /* The re-localisation on a known map (cs_slam_load_map; docs/backend.md, "Known maps"). */
    fprintf(s,
            "  \"reloc\": {\"loaded\": %s, \"found\": %s, \"failed\": %s, \"known_cones\": %u, \"frames\": %u, "
            "\"searches\": %u, \"rejected\": %u, \"local_cones\": %u, \"matches\": %u, \"rival_matches\": %u, "
            "\"rms_m\": %.9g, \"travel_m\": %.9g, \"gap_s\": %.9g, \"stamp_us\": %lld, \"work\": %llu},\n",
            b.reloc_loaded ? "true" : "false", b.reloc_found ? "true" : "false", b.reloc_failed ? "true" : "false",
            b.reloc_known_cones, b.reloc_frames, b.reloc_searches, b.reloc_rejected, b.reloc_local_cones,
            b.reloc_matches, b.reloc_rival_matches, b.reloc_rms_m, b.reloc_travel_m, b.reloc_gap_s,
            (long long)b.reloc_stamp_us, (unsigned long long)b.reloc_work);
#endif
}

/* "health": the word at the end, every bit ever set, and per bit how often it was raised and cleared. */
static void health_json(FILE *s, const cs_health_t *h) {
    fprintf(s, "  \"health\": {\"faults\": %u, \"seen\": %u, \"bits\": {", h->faults, h->seen);
    const char *sep = "";
    for (uint32_t b = 0; b < CS_FAULT_BITS; b++) {
        const char *name = cs_health_bit_name(b);
        if (name == NULL) {
            continue;
        }
        fprintf(s, "%s\"%s\": {\"bit\": %u, \"set\": %s, \"raised\": %llu, \"cleared\": %llu}", sep, name, 1u << b,
                (h->faults >> b) & 1u ? "true" : "false", (unsigned long long)h->raised[b],
                (unsigned long long)h->cleared[b]);
        sep = ", ";
    }
    fprintf(s, "}},\n");
}

/* The core's cs_counters_t, every field in declaration order. */
static void counters_json(FILE *s, const cs_counters_t *c) {
    fprintf(s, "  \"counters\": {\n");
#define C(name) fprintf(s, "    \"%s\": %llu,\n", #name, (unsigned long long)c->name)
    C(odom_accepted);
    C(odom_rejected_stale);
    C(odom_rejected_input);
    C(frames_accepted);
    C(frames_rejected_stale);
    C(frames_rejected_future);
    C(frames_rejected_no_odom);
    C(frames_extrapolated);
    C(cones_accepted);
    C(cones_rejected_input);
    C(cones_over_capacity);
    C(landmarks_created);
    C(landmarks_removed);
    C(landmark_capacity_overflow);
    C(associations);
    C(ambiguous_ignored);
    C(resamples);
    C(numeric_failures);
    C(odom_ring_folded);
    C(pool_exhausted);
    C(candidates_truncated);
    fprintf(s, "    \"visible_truncated\": %llu\n  },\n", (unsigned long long)c->visible_truncated);
#undef C
}

bool cs_outputs_finish(cs_outputs_t *o, const char *out_dir, const cs_node_loop_t *loop,
                       const cs_outputs_extra_t *extra, const char *algorithm, uint64_t seed, char *err,
                       size_t err_len) {
    const cs_replay_counters_t *rc = extra != NULL ? extra->replay : NULL;
    cs_outputs_close(o);
    FILE *m = open_in(out_dir, "map.csv", err, err_len);
    if (m == NULL) {
        return false;
    }
    fprintf(m, "id,tag,x,y,cov_xx,cov_xy,cov_yy,n_obs\n");
    cs_map_iter_t it = {0};
    cs_landmark_t lm;
    while (cs_slam_map_next(loop->slam, &it, &lm)) {
        fprintf(m, "%u,%s,%.17g,%.17g,%.17g,%.17g,%.17g,%u\n", lm.id, cs_tag_name(lm.tag), lm.x_m, lm.y_m, lm.cov_xx_m2,
                lm.cov_xy_m2, lm.cov_yy_m2, lm.n_obs);
    }
    fclose(m);
    FILE *s = open_in(out_dir, "stats.json", err, err_len);
    if (s == NULL) {
        return false;
    }
    const cs_can_counters_t *cc = &loop->can.counters;
    fprintf(s, "{\n  \"algorithm\": \"%s\",\n  \"seed\": %llu,\n  \"map_landmarks\": %u,\n", algorithm,
            (unsigned long long)seed, cs_slam_map_count(loop->slam));
    latency_json(s, "latency_us", &loop->frame_latency, true, loop->frame_worst_stamp_us);
    fprintf(s, ",\n");
    latency_json(s, "odom_latency_us", &loop->odom_latency, false, -1);
    fprintf(s, ",\n");
    latency_json(s, "closing_latency_us", &loop->closing_latency, false, loop->closing_worst_stamp_us);
    fprintf(s, ",\n");
    latency_json(s, "solve_latency_us", &loop->solve_latency, false, loop->solve_worst_stamp_us);
    fprintf(s, ",\n");
    counters_json(s, cs_slam_counters(loop->slam));
    calibration_json(s, loop->slam);
    backend_json(s, loop->slam);
    fprintf(s,
            "  \"can\": {\"frames\": %llu, \"speeds\": %llu, \"steers\": %llu, \"yaw_rates\": %llu, "
            "\"ignored_id\": %llu, \"rejected_length\": %llu, \"rejected_range\": %llu, \"rejected_unpack\": %llu, "
            "\"speeds_without_steer\": %llu, \"samples\": %llu},\n",
            (unsigned long long)cc->frames, (unsigned long long)cc->speeds, (unsigned long long)cc->steers,
            (unsigned long long)cc->yaw_rates, (unsigned long long)cc->ignored_id,
            (unsigned long long)cc->rejected_length, (unsigned long long)cc->rejected_range,
            (unsigned long long)cc->rejected_unpack, (unsigned long long)cc->speeds_without_steer,
            (unsigned long long)cc->samples);
    if (rc != NULL) {
        fprintf(s,
                "  \"replay\": {\"can_lines\": %llu, \"can_malformed\": %llu, \"can_fd_or_remote\": %llu, "
                "\"cones_lines\": %llu, \"cones_malformed\": %llu, \"cones_bad_entries\": %llu, "
                "\"cones_over_line_cap\": %llu, \"out_of_order\": %llu},\n",
                (unsigned long long)rc->can_lines, (unsigned long long)rc->can_malformed,
                (unsigned long long)rc->can_fd_or_remote, (unsigned long long)rc->cones_lines,
                (unsigned long long)rc->cones_malformed, (unsigned long long)rc->cones_bad_entries,
                (unsigned long long)rc->cones_over_line_cap, (unsigned long long)rc->out_of_order);
    }
    if (extra != NULL && extra->health != NULL) {
        health_json(s, extra->health);
    }
    if (extra != NULL && extra->write_live != NULL) {
        extra->write_live(s, extra->live_ctx);
    }
    fprintf(s, "  \"loop\": {\"frames_in\": %llu, \"frames_rejected\": %llu, \"odom_rejected\": %llu}\n}\n",
            (unsigned long long)loop->frames_in, (unsigned long long)loop->frames_rejected,
            (unsigned long long)loop->odom_rejected);
    fclose(s);
    return true;
}
