/*
 * Back-end probe for the scipy reference test (harness/tests/test_backend_reference.py): reads a
 * smoothing problem as text on stdin, fills the back-end's record with it the way tests/test_backend.c
 * (build_lap) does, runs the solver (cs_be_solve_slice) to CS_BE_DONE and prints the solution.
 *
 * Input: one record a line, whitespace-separated; blank lines and lines starting with '#' are skipped.
 * Records come in this order (each group may be empty unless said otherwise):
 *
 *   param NAME VALUE       a cs_params_t field by its table name (cs_params_find); checked by
 *                          cs_params_check. be_enabled is forced (0 for init, then 1).
 *   prior X Y YAW          centre of keyframe 0's pose prior, where the filter was started (be->start;
 *                          default: keyframe 0's initial pose)
 *   calib B K S Q          initial calibration residuals: gyro bias rad/s, curvature rad/m, distance
 *                          scale 1, slip 1/(m/s^2) (default 0 0 0 0)
 *   kf X Y YAW DX DY DYAW DIST DT TURN YAW_VAR ACCEL SPEED
 *                          a keyframe (at least one): initial pose (m, m, rad), the odometry from the
 *                          previous keyframe (m, m, rad, m, s, rad, rad^2, m/s^2: cs_motion_t's fields;
 *                          DIST DT TURN YAW_VAR ACCEL >= 0; keyframe 0's odometry is read and ignored)
 *                          and the odometry's speed there (m/s)
 *   cone X Y COLOUR        a cone: initial position (m) and colour 0..4 (cs_tag_t: one colour vote;
 *                          0 = none). Cones and keyframes are numbered from 0 in input order.
 *   obs KF CONE X Y RANGE BEARING TAG
 *                          a detection of cone CONE from keyframe KF: the point in the keyframe's frame
 *                          (m), its range (m, >= 0) and bearing (rad) there, the detection's colour 0..4.
 *                          KF must not decrease from one obs to the next (the record's layout).
 *   end                    required: input that stops before it is refused as truncated
 *
 * Output (stdout, 17 significant digits), after a solve that reached CS_BE_DONE:
 *
 *   status done
 *   pose K X Y YAW         every keyframe's solved pose
 *   cone I X Y             every solved cone that is a root (not merged into another; seen >= 2 times)
 *   calib B K S Q          the solved calibration residuals (be->calib)
 *   iterations N           Levenberg-Marquardt iterations (be->status.iterations)
 *   cost INITIAL FINAL     cs_be_cost at the initial guess and at the solution (be->status)
 *   slices N               solver slices it took at be_work_per_frame
 *   moved O CONE           a detection the re-association moved to another cone (its final cone)
 *   merged I INTO          a cone the merge pass merged into another
 *
 * Exit status: 0 solved; 1 the solver gave up (the profile did not fit, the factorisation failed or
 * the slice bound ran out: "status abandoned" or "status unfinished" and the counts); 2 bad input
 * (a message naming the line on stderr, nothing on stdout).
 */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "backend/cs_be.h"
#include "coneslam/cs_slam.h"
#include "cs_motion.h"

#define LINE_MAX_CHARS 1024
#define MAX_TOKENS 16
/* Only a bound on the loop: the solver's iteration cap ends a solve long before. */
#define MAX_SLICES 100000000u

static cs_slam_t g_slam;
static uint32_t g_obs_lm_in[CS_BE_MAX_OBS]; /* each detection's cone as given, to report re-associations */

typedef enum {
    REC_PARAM = 0,
    REC_START = 1,
    REC_KF = 2,
    REC_CONE = 3,
    REC_OBS = 4,
    REC_END = 5
} rec_rank_t;

static unsigned long g_line;

static int fail(const char *msg) {
    fprintf(stderr, "backend_probe: line %lu: %s\n", g_line, msg);
    return 2;
}

/* Splits line into at most MAX_TOKENS tokens in place; returns the count or -1 if too many. */
static int split(char *line, char **tok) {
    int n = 0;
    char *p = line;
    for (;;) {
        while (*p == ' ' || *p == '\t' || *p == '\r' || *p == '\n') {
            p++;
        }
        if (*p == '\0') {
            return n;
        }
        if (n == MAX_TOKENS) {
            return -1;
        }
        tok[n++] = p;
        while (*p != '\0' && *p != ' ' && *p != '\t' && *p != '\r' && *p != '\n') {
            p++;
        }
        if (*p != '\0') {
            *p++ = '\0';
        }
    }
}

static bool parse_double(const char *s, double *out) {
    char *end;
    errno = 0;
    double v = strtod(s, &end);
    if (end == s || *end != '\0' || errno == ERANGE || !isfinite(v)) {
        return false;
    }
    *out = v;
    return true;
}

/* A non-negative integer below limit. */
static bool parse_index(const char *s, uint32_t limit, uint32_t *out) {
    char *end;
    if (*s < '0' || *s > '9') {
        return false;
    }
    errno = 0;
    unsigned long long v = strtoull(s, &end, 10);
    if (end == s || *end != '\0' || errno == ERANGE || v >= limit) {
        return false;
    }
    *out = (uint32_t)v;
    return true;
}

static bool parse_doubles(char **tok, int n, double *out) {
    for (int i = 0; i < n; i++) {
        if (!parse_double(tok[i], &out[i])) {
            return false;
        }
    }
    return true;
}

typedef struct {
    cs_params_t params;
    bool inited;
    bool have_prior;
    cs_pose_t prior;
    double calib[CS_BE_CAL_N];
    uint32_t last_obs_kf;
} probe_t;

static int start_record(probe_t *pr) {
    const cs_param_info_t *bad = NULL;
    char msg[160];
    msg[0] = '\0';
    pr->params.be_enabled = 0; /* the probe drives the back-end itself: the filter records nothing */
    if (cs_params_check(&pr->params, &bad, msg, sizeof msg) != CS_OK) {
        fprintf(stderr, "backend_probe: parameters refused: %s\n",
                msg[0] != '\0' ? msg : (bad != NULL ? bad->name : "a cross-field rule"));
        return 2;
    }
    cs_pose_t origin = {0.0, 0.0, 0.0};
    cs_status_t st = cs_slam_init(&g_slam, CS_ALGO_EKF, &pr->params, origin, 1);
    if (st != CS_OK) {
        fprintf(stderr, "backend_probe: cs_slam_init failed: %s\n", cs_status_str(st));
        return 2;
    }
    g_slam.params.be_enabled = 1;
    cs_be_t *be = &g_slam.be;
    be->n_kf = 0;
    be->n_obs = 0;
    be->n_lm = 0;
    pr->inited = true;
    return 0;
}

static int read_kf(char **tok, int n) {
    cs_be_t *be = &g_slam.be;
    double v[12];
    if (n != 13 || !parse_doubles(tok + 1, 12, v)) {
        return fail("kf needs 12 finite numbers: X Y YAW DX DY DYAW DIST DT TURN YAW_VAR ACCEL SPEED");
    }
    for (int i = 6; i < 11; i++) {
        if (v[i] < 0.0) {
            return fail("kf: DIST DT TURN YAW_VAR ACCEL must be >= 0");
        }
    }
    if (be->n_kf >= CS_BE_MAX_KEYFRAMES) {
        return fail("more keyframes than CS_BE_MAX_KEYFRAMES");
    }
    cs_be_kf_t *kf = &be->kf[be->n_kf];
    memset(kf, 0, sizeof *kf);
    kf->stamp_us = (cs_time_us_t)be->n_kf;
    kf->pose.x_m = v[0];
    kf->pose.y_m = v[1];
    kf->pose.yaw_rad = v[2];
    kf->fe_pose = kf->pose;
    cs_motion_identity(&kf->odo);
    if (be->n_kf > 0) {
        kf->odo.dx_m = v[3];
        kf->odo.dy_m = v[4];
        kf->odo.dyaw_rad = v[5];
        kf->odo.dist_m = v[6];
        kf->odo.dt_s = v[7];
        kf->odo.turn_rad = v[8];
        kf->odo.yaw_var_rad2 = v[9];
        kf->odo.accel_mps2 = v[10];
        kf->travel_m = be->kf[be->n_kf - 1].travel_m + v[6];
    }
    kf->speed_mps = v[11];
    kf->obs_first = 0;
    kf->n_obs = 0;
    be->n_kf++;
    return 0;
}

static int read_cone(char **tok, int n) {
    cs_be_t *be = &g_slam.be;
    double v[2];
    uint32_t colour;
    if (n != 4 || !parse_doubles(tok + 1, 2, v) || !parse_index(tok[3], CS_TAG_COUNT, &colour)) {
        return fail("cone needs X Y COLOUR (finite, finite, 0..4)");
    }
    if (be->n_lm >= CS_BE_MAX_LANDMARKS) {
        return fail("more cones than CS_BE_MAX_LANDMARKS");
    }
    cs_be_lm_t *lm = &be->lm[be->n_lm];
    memset(lm, 0, sizeof *lm);
    lm->x_m = v[0];
    lm->y_m = v[1];
    lm->fe_id = be->n_lm;
    lm->merged_into = CS_SLOT_NONE;
    if (colour > 0) {
        lm->votes[colour - 1] = 1;
    }
    be->n_lm++;
    return 0;
}

static int read_obs(probe_t *pr, char **tok, int n) {
    cs_be_t *be = &g_slam.be;
    uint32_t kf, cone, tag;
    double v[4];
    if (n != 8 || !parse_index(tok[1], be->n_kf, &kf) || !parse_index(tok[2], be->n_lm, &cone) ||
        !parse_doubles(tok + 3, 4, v) || !parse_index(tok[7], CS_TAG_COUNT, &tag)) {
        return fail("obs needs KF CONE X Y RANGE BEARING TAG (an existing keyframe and cone, finite values, tag 0..4)");
    }
    if (v[2] < 0.0) {
        return fail("obs: RANGE must be >= 0");
    }
    if (be->n_obs > 0 && kf < pr->last_obs_kf) {
        return fail("obs: KF decreases (detections must be in keyframe order)");
    }
    if (be->n_obs >= CS_BE_MAX_OBS) {
        return fail("more observations than CS_BE_MAX_OBS");
    }
    cs_be_obs_t *o = &be->obs[be->n_obs];
    memset(o, 0, sizeof *o);
    o->x_m = v[0];
    o->y_m = v[1];
    o->range_m = v[2];
    o->bearing_rad = v[3];
    o->kf = kf;
    o->lm = cone;
    o->tag = (uint8_t)tag;
    g_obs_lm_in[be->n_obs] = cone;
    cs_be_kf_t *k = &be->kf[kf];
    if (k->n_obs == 0) {
        k->obs_first = be->n_obs;
    }
    k->n_obs++;
    cs_be_lm_t *lm = &be->lm[cone];
    if (lm->n_obs == 0) {
        lm->first_kf = kf;
    }
    lm->n_obs++;
    lm->last_kf = kf;
    pr->last_obs_kf = kf;
    be->n_obs++;
    return 0;
}

static int parse(probe_t *pr) {
    char line[LINE_MAX_CHARS];
    char *tok[MAX_TOKENS];
    rec_rank_t rank = REC_PARAM;
    g_line = 0;
    while (fgets(line, sizeof line, stdin) != NULL) {
        g_line++;
        size_t len = strlen(line);
        if (len == sizeof line - 1 && line[len - 1] != '\n' && !feof(stdin)) {
            return fail("line too long");
        }
        int n = split(line, tok);
        if (n < 0) {
            return fail("too many fields");
        }
        if (n == 0 || tok[0][0] == '#') {
            continue;
        }
        const char *kw = tok[0];
        rec_rank_t r;
        if (strcmp(kw, "param") == 0) {
            r = REC_PARAM;
        } else if (strcmp(kw, "prior") == 0 || strcmp(kw, "calib") == 0) {
            r = REC_START;
        } else if (strcmp(kw, "kf") == 0) {
            r = REC_KF;
        } else if (strcmp(kw, "cone") == 0) {
            r = REC_CONE;
        } else if (strcmp(kw, "obs") == 0) {
            r = REC_OBS;
        } else if (strcmp(kw, "end") == 0) {
            r = REC_END;
        } else {
            return fail("unknown record (param, prior, calib, kf, cone, obs, end)");
        }
        if (r < rank) {
            return fail("record out of order (param, prior/calib, kf, cone, obs, end)");
        }
        rank = r;
        if (r > REC_PARAM && !pr->inited) {
            int st = start_record(pr);
            if (st != 0) {
                return st;
            }
        }
        int st = 0;
        switch (r) {
        case REC_PARAM: {
            double v;
            const cs_param_info_t *info = n == 3 ? cs_params_find(tok[1]) : NULL;
            if (n != 3 || !parse_double(tok[2], &v)) {
                return fail("param needs NAME VALUE (a finite number)");
            }
            if (info == NULL) {
                return fail("param: not a cs_params_t field");
            }
            cs_params_set(&pr->params, info, v);
            break;
        }
        case REC_START: {
            double v[CS_BE_CAL_N];
            bool is_prior = strcmp(kw, "prior") == 0;
            int want = is_prior ? 3 : CS_BE_CAL_N;
            if (n != want + 1 || !parse_doubles(tok + 1, want, v)) {
                return fail(is_prior ? "prior needs X Y YAW (finite)" : "calib needs B K S Q (finite)");
            }
            if (is_prior) {
                pr->have_prior = true;
                pr->prior.x_m = v[0];
                pr->prior.y_m = v[1];
                pr->prior.yaw_rad = v[2];
            } else {
                memcpy(pr->calib, v, sizeof pr->calib);
            }
            break;
        }
        case REC_KF: st = read_kf(tok, n); break;
        case REC_CONE:
            if (g_slam.be.n_kf == 0) {
                return fail("cone before any kf");
            }
            st = read_cone(tok, n);
            break;
        case REC_OBS: st = read_obs(pr, tok, n); break;
        case REC_END:
            if (n != 1) {
                return fail("end takes no fields");
            }
            if (g_slam.be.n_kf == 0) {
                return fail("no keyframes");
            }
            return 0;
        }
        if (st != 0) {
            return st;
        }
    }
    if (ferror(stdin)) {
        fprintf(stderr, "backend_probe: read error\n");
        return 2;
    }
    fprintf(stderr, "backend_probe: input ended without 'end' (truncated?)\n");
    return 2;
}

static void print_solution(const cs_be_t *be, uint32_t slices) {
    for (uint32_t k = 0; k < be->n_kf; k++) {
        const cs_pose_t *x = &be->kf[k].pose;
        printf("pose %u %.17g %.17g %.17g\n", k, x->x_m, x->y_m, x->yaw_rad);
    }
    for (uint32_t i = 0; i < be->n_lm; i++) {
        /* node_of_lm holds the last numbering's node (UINT32_MAX: not a variable, seen too seldom). */
        if (be->lm[i].merged_into == CS_SLOT_NONE && be->node_of_lm[i] != UINT32_MAX) {
            printf("cone %u %.17g %.17g\n", i, be->lm[i].x_m, be->lm[i].y_m);
        }
    }
    printf("calib %.17g %.17g %.17g %.17g\n", be->calib[0], be->calib[1], be->calib[2], be->calib[3]);
    printf("iterations %u\n", be->status.iterations);
    printf("cost %.17g %.17g\n", be->status.cost_initial, be->status.cost_final);
    printf("slices %u\n", slices);
    for (uint32_t o = 0; o < be->n_obs; o++) {
        if (be->obs[o].lm != g_obs_lm_in[o]) {
            printf("moved %u %u\n", o, be->obs[o].lm);
        }
    }
    for (uint32_t i = 0; i < be->n_lm; i++) {
        if (be->lm[i].merged_into != CS_SLOT_NONE) {
            printf("merged %u %u\n", i, be->lm[i].merged_into);
        }
    }
}

int main(void) {
    static probe_t pr;
    memset(&pr, 0, sizeof pr);
    cs_params_default(&pr.params);
    int st = parse(&pr);
    if (st != 0) {
        return st;
    }
    cs_be_t *be = &g_slam.be;
    /* Keyframe 0's prior is about where the filter was started (cs_be_init's start). */
    be->start = pr.have_prior ? pr.prior : be->kf[0].pose;
    memcpy(be->calib, pr.calib, sizeof be->calib);
    be->phase = CS_BE_PREPARE;
    be->merge_rounds = 0;
    be->merged_n = 0;
    be->status.mode = CS_MODE_CLOSING;
    be->status.keyframes = be->n_kf;
    be->status.landmarks = be->n_lm;
    be->status.observations = be->n_obs;
    uint32_t slices = 0;
    bool done = false;
    while (slices < MAX_SLICES) {
        slices++;
        done = cs_be_solve_slice(&g_slam);
        if (done || be->phase == CS_BE_IDLE) {
            break;
        }
    }
    if (!done) {
        printf("status %s\n", be->phase == CS_BE_IDLE ? "abandoned" : "unfinished");
        printf("iterations %u\n", be->status.iterations);
        printf("slices %u\n", slices);
        fprintf(stderr, "backend_probe: the solve did not finish (%s; %llu numeric failures)\n",
                be->phase == CS_BE_IDLE ? "abandoned" : "slice bound reached",
                (unsigned long long)be->status.numeric_failures);
        return 1;
    }
    printf("status done\n");
    print_solution(be, slices);
    return 0;
}
