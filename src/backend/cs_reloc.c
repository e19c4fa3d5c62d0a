/* Known maps and re-localisation (cs_slam_load_map; docs/backend.md, "Known maps").
 *
 * Load: the known cones become the filter's fixed map (cs_fs_adopt / cs_ekf_adopt with fix, as the
 * back-end's adoption does), their ids kept; the calibration is restored; the back-end neither records
 * nor searches for a lap closure (it did not record this map, and its smoother's prior is the start of
 * a run, not a map), so the loaded map stays the reference for the whole run.
 *
 * Search: until the pose is found, frames are not fused (the filter would map them as new cones from a
 * wrong pose) but gathered into a local map in the car's odometry frame, each detection fused with its
 * own information (range noise along its line of sight, range x bearing noise across it), associated by
 * Mahalanobis distance, those wider than LOCAL_MAX_ACROSS_M across left out. Once it holds
 * reloc_min_cones cones seen twice and placed to LOCAL_READY_SIGMA_M (and the car drove
 * reloc_min_travel_m), the local map, taken about its centroid, is
 * voted onto the known map: for each rotation within the hint's heading window, every same-colour
 * (local, known) pair votes for the position of the centroid it implies, on 0.5 m cells, only where
 * the car's start then lies within the hint's radius (the same vote as the closure search,
 * cs_be_closure.c, over a wider window). The best cells of each rotation are fitted (1:1 nearest
 * matches, Procrustes, twice) and verified: enough matches and a fraction of the local map, colours
 * consistent (a local cone on a known cone of another colour, or beside one, is a conflict), the RMS,
 * and no rival pose 1.5 m or 0.2 rad away that matches nearly as many (a symmetric track: only the hint
 * can tell a skidpad's halves apart). The accepted pose is set in the filter with a covariance from the
 * fit and the mode becomes LOCALISING. Work is counted in pair tests and bounded per frame; a search
 * that fails is run again after reloc_retry_travel_m of driving. */
#include "cs_reloc.h"

#include <math.h>
#include <string.h>

#include "cs_assoc.h"
#include "cs_filter.h"
#include "cs_grid.h"
#include "cs_math.h"
#include "cs_motion.h"

#define CELL_M 0.5
#define CELL_LIMIT 32000 /* cells from the map's centre: +-16 km */
#define HASH_EMPTY UINT32_MAX
#define LOCAL_GATE_CHI2 9.21 /* a detection joins a local cone within this Mahalanobis distance^2 (99 %, 2 dof) */
#define LOCAL_FLOOR_M2 (0.05 * 0.05) /* added to a detection's variances: the odometry between frames */
#define LOCAL_MAX_ACROSS_M 0.8       /* detections wider than this across their bearing (sigma) are left out */
#define LOCAL_READY_SIGMA_M 0.2      /* a local cone placed this well is used by the search */
#define COV_FLOOR_M2 (0.02 * 0.02)
#define RIVAL_SHIFT_M 1.5
#define RIVAL_ROT_RAD 0.2
#define CONFLICT_M 2.5
/* The hint is where the car started; the local map reaches it through the odometry, whose drift grows
 * with the driving before the search: the hint's window widens by this much per metre driven. */
#define DRIFT_FRAC 0.03        /* of the distance (the closure search's default drift fraction) */
#define DRIFT_YAW_RADPM 0.0005 /* heading, rad per metre */
#define MATCH_UNITS 32u        /* work of matching one local cone (a grid query) in pair tests */
#define CELLS_PER_ROT 3u
#define MIN_VOTES 3u
#define PI 3.14159265358979323846
#define UNKNOWN_SIGMA_M 1e3 /* the pose's sigma while it is unknown (radius < 0) */

static bool finite(double v) {
    return v == v && v - v == 0.0;
}

static cs_tag_t votes_tag(const uint8_t votes[4]) {
    uint8_t best = 0;
    cs_tag_t tag = CS_TAG_UNKNOWN;
    for (int i = 0; i < 4; i++) {
        if (votes[i] > best) {
            best = votes[i];
            tag = (cs_tag_t)(i + 1);
        }
    }
    return tag;
}

static uint32_t slot_capacity(const cs_slam_t *slam) {
    /* Equal at the default capacities, not in general (cs_config.h). */
    /* NOLINTNEXTLINE(bugprone-branch-clone) */
    return slam->algorithm == CS_ALGO_EKF ? (uint32_t)CS_EKF_MAX_SLOTS : (uint32_t)CS_MAX_LANDMARKS;
}

void cs_reloc_init(cs_slam_t *slam) {
    slam->reloc.phase = CS_RELOC_OFF;
    slam->reloc.loaded = false;
}

bool cs_reloc_holding(const cs_slam_t *slam) {
    return slam->reloc.phase != CS_RELOC_OFF;
}

/* ---- load ------------------------------------------------------------------------------------- */

static bool cone_ok(const cs_landmark_t *c) {
    bool ok = finite(c->x_m) && finite(c->y_m) && finite(c->cov_xx_m2) && finite(c->cov_xy_m2) && finite(c->cov_yy_m2);
    ok = ok && (int)c->tag >= (int)CS_TAG_UNKNOWN && (int)c->tag < (int)CS_TAG_COUNT;
    return ok && c->cov_xx_m2 >= 0.0 && c->cov_yy_m2 >= 0.0 &&
           c->cov_xx_m2 * c->cov_yy_m2 >= c->cov_xy_m2 * c->cov_xy_m2;
}

static bool calib_ok(const cs_calibration_t *c) {
    const double v[10] = {c->gyro_bias_radps,          c->gyro_bias_sigma_radps,   c->wheel_diff_scale,
                          c->wheel_diff_scale_sigma,   c->wheel_diff_offset_radpm, c->wheel_diff_offset_sigma_radpm,
                          c->steer_offset_rad,         c->steer_offset_sigma_rad,  c->understeer_radpmps2,
                          c->understeer_sigma_radpmps2};
    for (int i = 0; i < 10; i++) {
        if (!finite(v[i]) || (i % 2 == 1 && v[i] < 0.0)) {
            return false;
        }
    }
    return true;
}

static cs_status_t validate(const cs_slam_t *slam, const cs_known_map_t *map) {
    if (map->cones == NULL || map->n_cones == 0) {
        return CS_E_ARG;
    }
    const cs_pose_t *h = &map->pose_hint;
    if (!finite(h->x_m) || !finite(h->y_m) || !finite(h->yaw_rad) || !finite(map->hint_radius_m) ||
        !finite(map->hint_yaw_rad) || map->hint_yaw_rad < 0.0) {
        return CS_E_ARG;
    }
    if (map->calibration != NULL && !calib_ok(map->calibration)) {
        return CS_E_ARG;
    }
    for (uint32_t i = 0; i < map->n_cones; i++) {
        if (!cone_ok(&map->cones[i])) {
            return CS_E_ARG;
        }
    }
    if (map->n_cones > slot_capacity(slam)) {
        return CS_E_FULL;
    }
    return CS_OK;
}

/* A known cone as the filters hold a landmark: mean, covariance floored to positive definite (the
 * back-end's corrected map carries the same floor), its colour as a settled vote. */
static void to_map_lm(const cs_landmark_t *c, cs_map_lm_t *out) {
    memset(out, 0, sizeof *out);
    double xx = c->cov_xx_m2 > COV_FLOOR_M2 ? c->cov_xx_m2 : COV_FLOOR_M2;
    double yy = c->cov_yy_m2 > COV_FLOOR_M2 ? c->cov_yy_m2 : COV_FLOOR_M2;
    double xy = c->cov_xy_m2, lim = 0.99 * cs_sqrt(xx * yy);
    xy = xy > lim ? lim : (xy < -lim ? -lim : xy);
    out->lm.mx_m = c->x_m;
    out->lm.my_m = c->y_m;
    out->lm.pxx_m2 = xx;
    out->lm.pxy_m2 = xy;
    out->lm.pyy_m2 = yy;
    uint32_t n = c->n_obs > 0 ? c->n_obs : 1u;
    out->lm.n_obs = (uint16_t)(n > UINT16_MAX ? UINT16_MAX : n);
    out->lm.flags = CS_LM_ACTIVE | CS_LM_CONFIRMED | CS_LM_FIXED;
    if (c->tag != CS_TAG_UNKNOWN) {
        out->lm.votes[(int)c->tag - 1] = UINT8_MAX;
    }
}

/* Ids: a cone keeps its id when its slot (id mod CS_MAX_LANDMARKS) is within the filter's slots and no
 * earlier cone of the list claimed it (first claimant wins, as in an adoption); the others take the
 * lowest free slots. Then the slots are made to hold those generations in the fresh filter, so that
 * the adoption keeps them (it keeps a slot that holds the generation it is handed). */
static void assign_slots(cs_slam_t *slam, uint32_t n) {
    cs_reloc_t *r = &slam->reloc;
    uint32_t cap = slot_capacity(slam);
    for (uint32_t s = 0; s < CS_MAX_LANDMARKS; s++) {
        r->known_of_slot[s] = CS_SLOT_NONE;
    }
    for (uint32_t i = 0; i < n; i++) {
        uint32_t id = r->known[i].gen; /* the caller's id, parked here by cs_reloc_load */
        uint32_t slot = id % (uint32_t)CS_MAX_LANDMARKS;
        r->known[i].slot = CS_SLOT_NONE;
        if (slot < cap && r->known_of_slot[slot] == CS_SLOT_NONE) {
            r->known[i].slot = slot;
            r->known[i].gen = id / (uint32_t)CS_MAX_LANDMARKS;
            r->known_of_slot[slot] = i;
        }
    }
    uint32_t next = 0;
    for (uint32_t i = 0; i < n; i++) {
        if (r->known[i].slot != CS_SLOT_NONE) {
            continue;
        }
        while (r->known_of_slot[next] != CS_SLOT_NONE) {
            next++; /* n <= cap: a free slot exists */
        }
        r->known[i].slot = next;
        r->known[i].gen = 0;
        r->known_of_slot[next] = i;
    }
}

/* The fresh filter's slot tables made to hold the known map's slots and generations (no landmark data
 * yet: the adoption writes that). */
static void claim_slots(cs_slam_t *slam, uint32_t n) {
    const cs_reloc_t *r = &slam->reloc;
    if (slam->algorithm == CS_ALGO_EKF) {
        cs_ekf_t *e = &slam->u.ekf;
        for (uint32_t i = 0; i < n; i++) {
            e->gen[r->known[i].slot] = r->known[i].gen;
            e->lm[r->known[i].slot].flags = CS_LM_ACTIVE;
        }
        return; /* the adoption rebuilds the free list and the grid */
    }
    cs_fastslam_t *fs = &slam->u.fs;
    cs_slots_t *sl = &fs->slots;
    for (uint32_t i = 0; i < n; i++) {
        uint32_t s = r->known[i].slot;
        sl->used[s] = 1;
        sl->gen[s] = r->known[i].gen;
        sl->n_used++;
        if (s / CS_LM_BLOCK + 1u > fs->hi_block) {
            fs->hi_block = s / CS_LM_BLOCK + 1u;
        }
        cs_grid_insert(&fs->grid, s, r->known[i].lm.mx_m, r->known[i].lm.my_m);
    }
    /* The free stack pops the lowest free slot first, as after init. */
    sl->n_free = 0;
    for (uint32_t s = CS_MAX_LANDMARKS; s-- > 0;) {
        if (!sl->used[s]) {
            sl->free_stack[sl->n_free++] = s;
        }
    }
}

static void adopt(cs_slam_t *slam, const cs_pose_estimate_t *est) {
    const cs_reloc_t *r = &slam->reloc;
    if (slam->algorithm == CS_ALGO_EKF) {
        cs_ekf_adopt(slam, est, r->known, r->n_known, true);
    } else {
        cs_fs_adopt(slam, est, r->known, r->n_known, true);
    }
}

static void restore_calibration(cs_slam_t *slam, const cs_calibration_t *c) {
    cs_calib_t *k = &slam->calib;
    const double x[CS_CALIB_N] = {c->gyro_bias_radps, c->wheel_diff_scale, c->wheel_diff_offset_radpm,
                                  c->steer_offset_rad, c->understeer_radpmps2};
    const double s[CS_CALIB_N] = {c->gyro_bias_sigma_radps, c->wheel_diff_scale_sigma, c->wheel_diff_offset_sigma_radpm,
                                  c->steer_offset_sigma_rad, c->understeer_sigma_radpmps2};
    for (int i = 0; i < CS_CALIB_N; i++) {
        k->x[i] = x[i];
        for (int j = 0; j < CS_CALIB_N; j++) {
            k->P[i][j] = i == j ? s[i] * s[i] : 0.0;
        }
    }
    k->n_standstill = c->n_standstill;
    k->n_moving = c->n_moving;
    k->n_rejected = c->n_rejected;
}

/* The estimate while the pose is unknown: the hint moved on by the odometry, with the hint's spread. */
static void hint_estimate(cs_slam_t *slam) {
    const cs_reloc_t *r = &slam->reloc;
    cs_motion_t m;
    cs_motion_identity(&m);
    m.dx_m = r->odo.x_m;
    m.dy_m = r->odo.y_m;
    m.dyaw_rad = r->odo.yaw_rad;
    slam->estimate.pose = cs_pose_apply(r->hint, &m);
    double sp = r->hint_radius_m < 0.0 ? UNKNOWN_SIGMA_M : r->hint_radius_m;
    double sy = r->hint_yaw_rad >= PI ? PI : r->hint_yaw_rad;
    memset(slam->estimate.cov, 0, sizeof slam->estimate.cov);
    slam->estimate.cov[0][0] = slam->estimate.cov[1][1] = sp * sp;
    slam->estimate.cov[2][2] = sy * sy;
}

cs_status_t cs_reloc_load(cs_slam_t *slam, const cs_known_map_t *map) {
    cs_reloc_t *r = &slam->reloc;
    if (r->loaded || slam->counters.frames_accepted > 0 || slam->sync.have_frame) {
        return CS_E_STATE;
    }
    cs_status_t st = validate(slam, map);
    if (st != CS_OK) {
        return st;
    }
    uint32_t n = map->n_cones;
    double sx = 0.0, sy = 0.0;
    for (uint32_t i = 0; i < n; i++) {
        to_map_lm(&map->cones[i], &r->known[i]);
        r->known[i].gen = map->cones[i].id; /* assign_slots turns the id into slot and generation */
        sx += map->cones[i].x_m;
        sy += map->cones[i].y_m;
    }
    r->n_known = n;
    r->ref_x_m = sx / (double)n;
    r->ref_y_m = sy / (double)n;
    assign_slots(slam, n);
    claim_slots(slam, n);
    r->hint = map->pose_hint;
    r->hint.yaw_rad = cs_wrap_pi(r->hint.yaw_rad);
    r->hint_radius_m = map->hint_radius_m;
    r->hint_yaw_rad = map->hint_yaw_rad;
    r->odo.x_m = r->odo.y_m = r->odo.yaw_rad = 0.0;
    r->travel_m = 0.0;
    r->have_first = false;
    r->first_us = 0;
    r->next_search_m = 0.0;
    r->n_local = 0;
    r->n_top = 0;
    r->n_used = 0;
    for (uint32_t s = 0; s < CS_RELOC_HASH; s++) {
        r->hash_key[s] = HASH_EMPTY;
        r->hash_count[s] = 0;
    }
    if (map->calibration != NULL) {
        restore_calibration(slam, map->calibration);
    }
    if (!map->keep_mapping) {
        /* Localisation only: no detection founds a cone (both filters found only within this range). */
        slam->params.obs_found_max_range_m = 0.0;
    }
    /* The filter holds the map from now on, at the hint (all particles there). */
    cs_pose_estimate_t est;
    memset(&est, 0, sizeof est);
    est.pose = r->hint;
    adopt(slam, &est);
    r->loaded = true;
    /* The back-end: no record, no closure against a map it did not record, no re-solve. */
    cs_be_t *be = &slam->be;
    be->recording = false;
    be->status.reloc_loaded = true;
    be->status.reloc_known_cones = cs_slam_map_count(slam);
    if (r->hint_radius_m == 0.0 && r->hint_yaw_rad == 0.0) {
        /* The pose is given (a start at the track's start pose): localise from the first frame. */
        r->phase = CS_RELOC_OFF;
        be->status.mode = CS_MODE_LOCALISING;
        be->status.reloc_found = true;
    } else {
        r->phase = CS_RELOC_GATHER;
        be->status.mode = CS_MODE_RELOCALISING;
        hint_estimate(slam);
    }
    return CS_OK;
}

/* ---- the local map -------------------------------------------------------------------------------- */

static void local_evict_old(cs_reloc_t *r, double keep_from_m) {
    uint32_t k = 0;
    for (uint32_t i = 0; i < r->n_local; i++) {
        if (r->local[i].last_travel_m >= keep_from_m) {
            r->local[k++] = r->local[i];
        }
    }
    r->n_local = k;
}

/* The local cone's covariance (its information inverted); false while it has no information. */
static bool local_cov(const cs_reloc_cone_t *l, double *xx, double *xy, double *yy) {
    double det = l->info_xx * l->info_yy - l->info_xy * l->info_xy;
    if (!(det > 0.0)) {
        return false;
    }
    *xx = l->info_yy / det;
    *xy = -l->info_xy / det;
    *yy = l->info_xx / det;
    return true;
}

/* A detection joins the local cone of its colour it is likeliest to be (Mahalanobis distance over both
 * covariances within LOCAL_GATE_CHI2), else starts one; it is fused with its own information, so a far
 * detection (sigma across its bearing = range x obs_sigma_bearing_rad: 1 m at 10 m) moves a cone seen
 * from close by little. An unweighted mean within 1 m left the local maps of simulated runs with a
 * median error of 0.5-0.7 m against the truth (docs/backend.md). */
static void local_add(cs_reloc_t *r, const cs_params_t *p, const cs_obs_t *o) {
    double s, c;
    cs_sincos(r->odo.yaw_rad, &s, &c);
    double x = r->odo.x_m + c * o->x_m - s * o->y_m, y = r->odo.y_m + s * o->x_m + c * o->y_m;
    /* The detection's covariance in the odometry frame: range along its line of sight, range x bearing
     * across it. */
    double range = cs_sqrt(o->x_m * o->x_m + o->y_m * o->y_m);
    double ux = 1.0, uy = 0.0;
    if (range > 1e-6) {
        double bx = o->x_m / range, by = o->y_m / range;
        ux = c * bx - s * by;
        uy = s * bx + c * by;
    }
    if (range * p->obs_sigma_bearing_rad > LOCAL_MAX_ACROSS_M) {
        return; /* too wide across its bearing to tell two neighbouring cones apart: joins the wrong one */
    }
    double vr = p->obs_sigma_range_m * p->obs_sigma_range_m + LOCAL_FLOOR_M2;
    double vt = range * p->obs_sigma_bearing_rad * range * p->obs_sigma_bearing_rad + LOCAL_FLOOR_M2;
    double zxx = vr * ux * ux + vt * uy * uy, zxy = (vr - vt) * ux * uy, zyy = vr * uy * uy + vt * ux * ux;
    uint32_t best = CS_SLOT_NONE;
    double best_m2 = LOCAL_GATE_CHI2;
    for (uint32_t i = 0; i < r->n_local; i++) {
        cs_reloc_cone_t *l = &r->local[i];
        double pxx, pxy, pyy;
        if (!cs_tag_compatible(o->tag, votes_tag(l->votes)) || !local_cov(l, &pxx, &pxy, &pyy)) {
            continue;
        }
        double dx = x - l->x_m, dy = y - l->y_m;
        double sxx = pxx + zxx, sxy = pxy + zxy, syy = pyy + zyy, det = sxx * syy - sxy * sxy;
        if (!(det > 0.0)) {
            continue;
        }
        double m2 = (syy * dx * dx - 2.0 * sxy * dx * dy + sxx * dy * dy) / det;
        if (m2 < best_m2) {
            best_m2 = m2;
            best = i;
        }
    }
    if (best == CS_SLOT_NONE) {
        if (r->n_local < CS_RELOC_LOCAL) {
            best = r->n_local++;
        } else {
            /* Full: the cone seen longest ago gives way, if it was not seen in this frame. */
            uint32_t old = 0;
            for (uint32_t i = 1; i < r->n_local; i++) {
                if (r->local[i].last_travel_m < r->local[old].last_travel_m) {
                    old = i;
                }
            }
            if (r->local[old].last_travel_m >= r->travel_m) {
                return;
            }
            best = old;
        }
        memset(&r->local[best], 0, sizeof r->local[best]);
    }
    cs_reloc_cone_t *l = &r->local[best];
    double det = zxx * zyy - zxy * zxy; /* > 0: both variances carry the floor */
    double ixx = zyy / det, ixy = -zxy / det, iyy = zxx / det;
    l->info_xx += ixx;
    l->info_xy += ixy;
    l->info_yy += iyy;
    l->info_x += ixx * x + ixy * y;
    l->info_y += ixy * x + iyy * y;
    double lxx, lxy, lyy;
    if (local_cov(l, &lxx, &lxy, &lyy)) {
        l->x_m = lxx * l->info_x + lxy * l->info_y;
        l->y_m = lxy * l->info_x + lyy * l->info_y;
    }
    l->n++;
    if (o->tag != CS_TAG_UNKNOWN && l->votes[(int)o->tag - 1] < UINT8_MAX) {
        l->votes[(int)o->tag - 1]++;
    }
    l->last_travel_m = r->travel_m;
}

/* A local cone the search may use: seen twice and placed to within LOCAL_READY_SIGMA_M (the root of
 * its covariance's larger diagonal entry). */
static bool local_usable(const cs_reloc_cone_t *l) {
    double xx, xy, yy;
    if (l->n < 2 || !local_cov(l, &xx, &xy, &yy)) {
        return false;
    }
    double v = xx > yy ? xx : yy;
    return v <= LOCAL_READY_SIGMA_M * LOCAL_READY_SIGMA_M;
}

static uint32_t local_ready(const cs_reloc_t *r) {
    uint32_t n = 0;
    for (uint32_t i = 0; i < r->n_local; i++) {
        n += local_usable(&r->local[i]) ? 1u : 0u;
    }
    return n;
}

/* ---- the search ----------------------------------------------------------------------------------- */

static bool any_heading(const cs_reloc_t *r) {
    return r->hint_yaw_rad >= PI;
}

/* Snapshot of the local map, the known cones the hint's window reaches, the rotations to vote over. */
static void search_start(cs_slam_t *slam) {
    cs_reloc_t *r = &slam->reloc;
    const cs_params_t *p = &slam->params;
    uint32_t n = 0;
    double cx = 0.0, cy = 0.0, reach = 0.0;
    for (uint32_t i = 0; i < r->n_local; i++) {
        const cs_reloc_cone_t *l = &r->local[i];
        if (!local_usable(l)) {
            continue;
        }
        r->s_x_m[n] = l->x_m;
        r->s_y_m[n] = l->y_m;
        r->s_tag[n] = votes_tag(l->votes);
        cx += r->s_x_m[n];
        cy += r->s_y_m[n];
        double d = cs_sqrt(r->s_x_m[n] * r->s_x_m[n] + r->s_y_m[n] * r->s_y_m[n]);
        reach = d > reach ? d : reach;
        n++;
    }
    r->s_n = n;
    r->s_cx_m = cx / (double)n;
    r->s_cy_m = cy / (double)n;
    r->n_win = 0;
    r->s_slack_m = DRIFT_FRAC * r->travel_m;
    r->s_yaw_slack_rad = DRIFT_YAW_RADPM * r->travel_m;
    double lim = r->hint_radius_m + r->s_slack_m + reach + p->reloc_match_radius_m + CELL_M;
    for (uint32_t k = 0; k < r->n_known; k++) {
        double dx = r->known[k].lm.mx_m - r->hint.x_m, dy = r->known[k].lm.my_m - r->hint.y_m;
        if (r->hint_radius_m < 0.0 || dx * dx + dy * dy <= lim * lim) {
            r->win_x_m[r->n_win] = r->known[k].lm.mx_m;
            r->win_y_m[r->n_win] = r->known[k].lm.my_m;
            r->win_tag[r->n_win] = (uint8_t)cs_lm_tag(&r->known[k].lm);
            r->n_win++;
        }
    }
    double step = p->reloc_rot_step_rad;
    if (any_heading(r)) {
        r->n_rot = (uint32_t)ceil(2.0 * PI / step);
        r->rot_step_rad = 2.0 * PI / (double)r->n_rot;
        r->rot0_rad = -PI;
    } else {
        double w = r->hint_yaw_rad + r->s_yaw_slack_rad;
        w = w < PI ? w : PI;
        r->n_rot = 2u * (uint32_t)ceil(w / step) + 1u;
        r->rot_step_rad = r->n_rot > 1 ? 2.0 * w / (double)(r->n_rot - 1u) : 0.0;
        r->rot0_rad = -w;
    }
    r->rot_cursor = 0;
    r->loc_cursor = 0;
    r->n_top = 0;
    r->fit_cursor = 0;
    r->phase = CS_RELOC_VOTE;
    slam->be.status.reloc_searches++;
    slam->be.status.reloc_local_cones = n;
}

/* The rotation (odometry frame -> world) of vote rotation index i. */
static double rot_of(const cs_reloc_t *r, uint32_t i) {
    return cs_wrap_pi(r->hint.yaw_rad + r->rot0_rad + r->rot_step_rad * (double)i);
}

static uint32_t hash_find(const cs_reloc_t *r, uint32_t key) {
    uint32_t h = (uint32_t)(((uint64_t)key * 0x9E3779B97F4A7C15ull) >> 40) & (CS_RELOC_HASH - 1u);
    for (uint32_t probe = 0; probe < CS_RELOC_HASH; probe++) {
        uint32_t s = (h + probe) & (CS_RELOC_HASH - 1u);
        if (r->hash_key[s] == key || r->hash_key[s] == HASH_EMPTY) {
            return s;
        }
    }
    return HASH_EMPTY;
}

static void vote_cone(cs_reloc_t *r, uint32_t i, double sn, double cn, double gx, double gy, double lim2) {
    double ax = r->s_x_m[i] - r->s_cx_m, ay = r->s_y_m[i] - r->s_cy_m;
    /* The centroid's position relative to the cells' origin, in cells, offset to stay positive (so a
     * conversion to an integer is the floor). */
    double qx = (cn * ax - sn * ay + r->ref_x_m) / CELL_M - 32768.5,
           qy = (sn * ax + cn * ay + r->ref_y_m) / CELL_M - 32768.5;
    double gcx = (gx - r->ref_x_m) / CELL_M + 32768.5, gcy = (gy - r->ref_y_m) / CELL_M + 32768.5;
    double lim2_cells = lim2 / (CELL_M * CELL_M);
    cs_tag_t tag = r->s_tag[i];
    for (uint32_t w = 0; w < r->n_win; w++) {
        if (tag != CS_TAG_UNKNOWN && r->win_tag[w] != (uint8_t)CS_TAG_UNKNOWN && r->win_tag[w] != (uint8_t)tag) {
            continue; /* cs_tag_compatible, inline */
        }
        double vx = r->win_x_m[w] * (1.0 / CELL_M) - qx,
               vy = r->win_y_m[w] * (1.0 / CELL_M) - qy; /* the centroid, if i is this cone */
        if (lim2 >= 0.0 && (vx - gcx) * (vx - gcx) + (vy - gcy) * (vy - gcy) > lim2_cells) {
            continue;
        }
        if (!(vx >= 32768.0 - CELL_LIMIT && vx < 32768.0 + CELL_LIMIT && vy >= 32768.0 - CELL_LIMIT &&
              vy < 32768.0 + CELL_LIMIT)) {
            continue;
        }
        uint32_t key = ((uint32_t)vx << 16) | (uint32_t)vy;
        uint32_t s = hash_find(r, key);
        if (s == HASH_EMPTY || (r->hash_key[s] == HASH_EMPTY && r->n_used >= CS_RELOC_HASH * 3u / 4u)) {
            continue; /* table full: the votes already cast decide */
        }
        if (r->hash_key[s] == HASH_EMPTY) {
            r->hash_key[s] = key;
            r->hash_used[r->n_used++] = s;
        }
        if (r->hash_count[s] < UINT16_MAX) {
            r->hash_count[s]++;
        }
    }
}

static void cell_centre(const cs_reloc_t *r, uint32_t key, double *x_m, double *y_m) {
    *x_m = r->ref_x_m + ((double)(key >> 16) - 32768.0) * CELL_M;
    *y_m = r->ref_y_m + ((double)(key & 0xffffu) - 32768.0) * CELL_M;
}

/* Offers a voted hypothesis to the best-voted list: one per neighbourhood (1 m, 1.5 rotation steps),
 * the more voted wins; ties keep the earlier. */
static void top_offer(cs_reloc_t *r, const cs_reloc_hyp_t *h) {
    for (uint32_t t = 0; t < r->n_top; t++) {
        double dx = r->top[t].cx_m - h->cx_m, dy = r->top[t].cy_m - h->cy_m;
        double dr = cs_wrap_pi(r->top[t].rot_rad - h->rot_rad);
        dr = dr < 0.0 ? -dr : dr;
        if (dx * dx + dy * dy < 1.0 && dr <= 1.5 * r->rot_step_rad) {
            if (h->votes <= r->top[t].votes) {
                return;
            }
            for (uint32_t u = t; u + 1 < r->n_top; u++) {
                r->top[u] = r->top[u + 1];
            }
            r->n_top--;
            break;
        }
    }
    uint32_t pos = r->n_top;
    while (pos > 0 && r->top[pos - 1].votes < h->votes) {
        pos--;
    }
    if (pos >= CS_RELOC_TOP) {
        return;
    }
    uint32_t last = r->n_top < CS_RELOC_TOP ? r->n_top : CS_RELOC_TOP - 1u;
    for (uint32_t u = last; u > pos; u--) {
        r->top[u] = r->top[u - 1];
    }
    r->top[pos] = *h;
    if (r->n_top < CS_RELOC_TOP) {
        r->n_top++;
    }
}

/* A rotation's votes are all cast: its best cells (2 cells apart) are offered, the table emptied. */
static void rotation_done(cs_reloc_t *r, double rot_rad) {
    uint32_t best[CELLS_PER_ROT];
    uint32_t nb = 0;
    for (uint32_t u = 0; u < r->n_used; u++) {
        uint32_t s = r->hash_used[u];
        uint32_t c = r->hash_count[s];
        if (c < MIN_VOTES) {
            continue;
        }
        int32_t kx = (int32_t)(r->hash_key[s] >> 16), ky = (int32_t)(r->hash_key[s] & 0xffffu);
        bool dominated = false;
        for (uint32_t b = 0; b < nb && !dominated; b++) {
            int32_t bx = (int32_t)(r->hash_key[best[b]] >> 16), by = (int32_t)(r->hash_key[best[b]] & 0xffffu);
            if (bx - kx <= 2 && kx - bx <= 2 && by - ky <= 2 && ky - by <= 2) {
                if (c > r->hash_count[best[b]]) {
                    best[b] = s; /* (may leave two near ones; the list's neighbourhood rule keeps one) */
                }
                dominated = true;
            }
        }
        if (dominated) {
            continue;
        }
        if (nb < CELLS_PER_ROT) {
            best[nb++] = s;
            continue;
        }
        uint32_t worst = 0;
        for (uint32_t b = 1; b < nb; b++) {
            if (r->hash_count[best[b]] < r->hash_count[best[worst]]) {
                worst = b;
            }
        }
        if (c > r->hash_count[best[worst]]) {
            best[worst] = s;
        }
    }
    for (uint32_t b = 0; b < nb; b++) {
        cs_reloc_hyp_t h;
        memset(&h, 0, sizeof h);
        h.rot_rad = rot_rad;
        cell_centre(r, r->hash_key[best[b]], &h.cx_m, &h.cy_m);
        h.votes = r->hash_count[best[b]];
        top_offer(r, &h);
    }
    for (uint32_t u = 0; u < r->n_used; u++) {
        r->hash_key[r->hash_used[u]] = HASH_EMPTY;
        r->hash_count[r->hash_used[u]] = 0;
    }
    r->n_used = 0;
}

/* One slice of the vote; true when every rotation is done. */
static bool vote_slice(cs_slam_t *slam, double *work) {
    cs_reloc_t *r = &slam->reloc;
    const double budget = slam->params.reloc_work_per_frame;
    while (r->rot_cursor < r->n_rot) {
        double rot = rot_of(r, r->rot_cursor), sn, cn;
        cs_sincos(rot, &sn, &cn);
        /* Where the centroid must lie for the car's start (the odometry frame's origin) to be at the hint. */
        double gx = r->hint.x_m + cn * r->s_cx_m - sn * r->s_cy_m, gy = r->hint.y_m + sn * r->s_cx_m + cn * r->s_cy_m;
        double lim = r->hint_radius_m + r->s_slack_m + CELL_M, lim2 = r->hint_radius_m < 0.0 ? -1.0 : lim * lim;
        while (r->loc_cursor < r->s_n) {
            if (*work >= budget) {
                return false;
            }
            vote_cone(r, r->loc_cursor, sn, cn, gx, gy, lim2);
            *work += (double)r->n_win;
            r->loc_cursor++;
        }
        *work += 0.25 * (double)r->n_used; /* the scan of this rotation's cells (a quarter of a pair test each) */
        rotation_done(r, rot);
        r->loc_cursor = 0;
        r->rot_cursor++;
    }
    return true;
}

/* Greedy 1:1 matching of the local cones under h (nearest colour-compatible known cone within the
 * match radius, from the filter's grid; one known cone, one local cone: the closer claim wins).
 * Counts the conflicts: unmatched local cones with a known cone within CONFLICT_M. */
static uint32_t match(const cs_slam_t *slam, const cs_reloc_hyp_t *h, uint32_t *pair, double *d2_of,
                      uint32_t *conflicts) {
    const cs_reloc_t *r = &slam->reloc;
    const cs_grid_t *g = cs_filter_grid(slam);
    double sn, cn, mr = slam->params.reloc_match_radius_m, r2 = mr * mr;
    cs_sincos(h->rot_rad, &sn, &cn);
    uint32_t n = 0;
    for (uint32_t i = 0; i < r->s_n; i++) {
        double ax = r->s_x_m[i] - r->s_cx_m, ay = r->s_y_m[i] - r->s_cy_m;
        double qx = h->cx_m + cn * ax - sn * ay, qy = h->cy_m + sn * ax + cn * ay;
        uint32_t cand[CS_MAX_CANDIDATES];
        bool overflow;
        uint32_t nc = cs_grid_query(g, qx, qy, mr, cand, CS_MAX_CANDIDATES, &overflow);
        pair[i] = CS_SLOT_NONE;
        d2_of[i] = r2;
        for (uint32_t c = 0; c < nc; c++) {
            uint32_t k = cand[c] < CS_MAX_LANDMARKS ? r->known_of_slot[cand[c]] : CS_SLOT_NONE;
            if (k == CS_SLOT_NONE || !cs_tag_compatible(r->s_tag[i], cs_lm_tag(&r->known[k].lm))) {
                continue;
            }
            double dx = r->known[k].lm.mx_m - qx, dy = r->known[k].lm.my_m - qy, d2 = dx * dx + dy * dy;
            if (d2 < d2_of[i]) {
                d2_of[i] = d2;
                pair[i] = k;
            }
        }
        n = cs_claim_unique(pair, d2_of, i, n); /* one known cone, one local cone */
    }
    *conflicts = 0;
    for (uint32_t i = 0; i < r->s_n; i++) {
        if (pair[i] != CS_SLOT_NONE) {
            continue;
        }
        double ax = r->s_x_m[i] - r->s_cx_m, ay = r->s_y_m[i] - r->s_cy_m;
        double qx = h->cx_m + cn * ax - sn * ay, qy = h->cy_m + sn * ax + cn * ay;
        uint32_t cand[1];
        bool overflow;
        if (cs_grid_query(g, qx, qy, CONFLICT_M, cand, 1, &overflow) > 0) {
            (*conflicts)++;
        }
    }
    return n;
}

/* Procrustes over the matched pairs: the rotation and the centroid's position that fit them best;
 * sets h's transform, n and rms. */
static void fit(const cs_reloc_t *r, const uint32_t *pair, cs_reloc_hyp_t *h) {
    double ax = 0, ay = 0, bx = 0, by = 0;
    uint32_t n = 0;
    for (uint32_t i = 0; i < r->s_n; i++) {
        if (pair[i] != CS_SLOT_NONE) {
            ax += r->s_x_m[i] - r->s_cx_m;
            ay += r->s_y_m[i] - r->s_cy_m;
            bx += r->known[pair[i]].lm.mx_m - r->ref_x_m;
            by += r->known[pair[i]].lm.my_m - r->ref_y_m;
            n++;
        }
    }
    h->n = n;
    if (n < 2) {
        h->rms_m = HUGE_VAL;
        return;
    }
    ax /= n, ay /= n, bx /= n, by /= n;
    double sdot = 0, scross = 0;
    for (uint32_t i = 0; i < r->s_n; i++) {
        if (pair[i] != CS_SLOT_NONE) {
            double px = r->s_x_m[i] - r->s_cx_m - ax, py = r->s_y_m[i] - r->s_cy_m - ay;
            double qx = r->known[pair[i]].lm.mx_m - r->ref_x_m - bx, qy = r->known[pair[i]].lm.my_m - r->ref_y_m - by;
            sdot += px * qx + py * qy;
            scross += px * qy - py * qx;
        }
    }
    h->rot_rad = cs_atan2(scross, sdot);
    double sn, cn;
    cs_sincos(h->rot_rad, &sn, &cn);
    h->cx_m = r->ref_x_m + bx - (cn * ax - sn * ay);
    h->cy_m = r->ref_y_m + by - (sn * ax + cn * ay);
    double sse = 0;
    for (uint32_t i = 0; i < r->s_n; i++) {
        if (pair[i] != CS_SLOT_NONE) {
            double lx = r->s_x_m[i] - r->s_cx_m, ly = r->s_y_m[i] - r->s_cy_m;
            double dx = h->cx_m + cn * lx - sn * ly - r->known[pair[i]].lm.mx_m;
            double dy = h->cy_m + sn * lx + cn * ly - r->known[pair[i]].lm.my_m;
            sse += dx * dx + dy * dy;
        }
    }
    h->rms_m = cs_sqrt(sse / n);
}

/* The car's start (the odometry frame's origin) in the world under h. */
static cs_pose_t origin_of(const cs_reloc_t *r, const cs_reloc_hyp_t *h) {
    double sn, cn;
    cs_sincos(h->rot_rad, &sn, &cn);
    cs_pose_t o = {h->cx_m - (cn * r->s_cx_m - sn * r->s_cy_m), h->cy_m - (sn * r->s_cx_m + cn * r->s_cy_m),
                   h->rot_rad};
    return o;
}

static bool within_hint(const cs_reloc_t *r, const cs_reloc_hyp_t *h) {
    cs_pose_t o = origin_of(r, h);
    double dx = o.x_m - r->hint.x_m, dy = o.y_m - r->hint.y_m, lim = r->hint_radius_m + r->s_slack_m + 2.0 * CELL_M;
    double dyaw = cs_wrap_pi(o.yaw_rad - r->hint.yaw_rad);
    dyaw = dyaw < 0.0 ? -dyaw : dyaw;
    return (r->hint_radius_m < 0.0 || dx * dx + dy * dy <= lim * lim) &&
           (any_heading(r) || dyaw <= r->hint_yaw_rad + r->s_yaw_slack_rad + 2.0 * r->rot_step_rad);
}

/* One slice of fitting; true when every voted hypothesis is fitted. */
static bool fit_slice(cs_slam_t *slam, double *work) {
    cs_reloc_t *r = &slam->reloc;
    uint32_t pair[CS_RELOC_LOCAL];
    double d2[CS_RELOC_LOCAL];
    while (r->fit_cursor < r->n_top) {
        if (*work >= slam->params.reloc_work_per_frame) {
            return false;
        }
        cs_reloc_hyp_t *h = &r->top[r->fit_cursor++];
        uint32_t conflicts;
        for (int round = 0; round < 2; round++) {
            (void)match(slam, h, pair, d2, &conflicts);
            fit(r, pair, h);
        }
        h->n = match(slam, h, pair, d2, &conflicts);
        fit(r, pair, h); /* the residual of the final matches (their transform moves by noise only) */
        h->n = match(slam, h, pair, d2, &conflicts);
        h->conflicts = conflicts;
        if (!within_hint(r, h)) {
            h->n = 0; /* the fit left the hint's window */
        }
        *work += 4.0 * (double)(MATCH_UNITS * r->s_n);
    }
    return true;
}

/* The accepted pose: the car now, and a covariance from the fit (the residual as each matched cone's
 * noise: sigma^2 / n on the centroid, sigma^2 / sum(r^2) on the rotation, carried to the car). */
static void accept(cs_slam_t *slam, const cs_reloc_hyp_t *h, cs_time_us_t stamp_us) {
    cs_reloc_t *r = &slam->reloc;
    const cs_params_t *p = &slam->params;
    double sn, cn;
    cs_sincos(h->rot_rad, &sn, &cn);
    double lx = r->odo.x_m - r->s_cx_m, ly = r->odo.y_m - r->s_cy_m;
    double dx = cn * lx - sn * ly, dy = sn * lx + cn * ly;
    cs_pose_estimate_t est;
    memset(&est, 0, sizeof est);
    est.stamp_us = stamp_us;
    est.pose.x_m = h->cx_m + dx;
    est.pose.y_m = h->cy_m + dy;
    est.pose.yaw_rad = cs_wrap_pi(h->rot_rad + r->odo.yaw_rad);
    double s2 = h->rms_m * h->rms_m, floor_m2 = p->obs_sigma_range_m * p->obs_sigma_range_m;
    s2 = s2 > floor_m2 ? s2 : floor_m2;
    double sum_r2 = 0.0;
    uint32_t pair[CS_RELOC_LOCAL];
    double d2[CS_RELOC_LOCAL];
    uint32_t conflicts;
    (void)match(slam, h, pair, d2, &conflicts);
    for (uint32_t i = 0; i < r->s_n; i++) {
        if (pair[i] != CS_SLOT_NONE) {
            double ax = r->s_x_m[i] - r->s_cx_m, ay = r->s_y_m[i] - r->s_cy_m;
            sum_r2 += ax * ax + ay * ay;
        }
    }
    double var_c = s2 / (double)(h->n > 0 ? h->n : 1u), var_t = s2 / (sum_r2 > 1.0 ? sum_r2 : 1.0);
    /* (x, y, yaw) = centroid + R(rot) l: d/d(centroid) = I, d/d(rot) = (-dy, dx, 1). */
    est.cov[0][0] = var_c + var_t * dy * dy;
    est.cov[1][1] = var_c + var_t * dx * dx;
    est.cov[0][1] = est.cov[1][0] = -var_t * dx * dy;
    est.cov[0][2] = est.cov[2][0] = -var_t * dy;
    est.cov[1][2] = est.cov[2][1] = var_t * dx;
    est.cov[2][2] = var_t;
    adopt(slam, &est);
    r->phase = CS_RELOC_OFF;
    cs_backend_status_t *st = &slam->be.status;
    st->mode = CS_MODE_LOCALISING;
    st->reloc_found = true;
    st->reloc_failed = false;
    st->reloc_matches = h->n;
    st->reloc_rms_m = h->rms_m;
    st->reloc_stamp_us = stamp_us;
    st->reloc_travel_m = r->travel_m;
}

/* All hypotheses fitted: the best (most matches, then the smaller residual) is verified. */
static void decide(cs_slam_t *slam, cs_time_us_t stamp_us) {
    cs_reloc_t *r = &slam->reloc;
    const cs_params_t *p = &slam->params;
    uint32_t best = CS_SLOT_NONE;
    for (uint32_t t = 0; t < r->n_top; t++) {
        const cs_reloc_hyp_t *h = &r->top[t];
        if (best == CS_SLOT_NONE || h->n > r->top[best].n ||
            (h->n == r->top[best].n && h->rms_m < r->top[best].rms_m)) {
            best = t;
        }
    }
    cs_backend_status_t *st = &slam->be.status;
    uint32_t rival = 0;
    if (best != CS_SLOT_NONE) {
        cs_pose_t ob = origin_of(r, &r->top[best]);
        for (uint32_t t = 0; t < r->n_top; t++) {
            cs_pose_t o = origin_of(r, &r->top[t]);
            double dx = o.x_m - ob.x_m, dy = o.y_m - ob.y_m, dr = cs_wrap_pi(o.yaw_rad - ob.yaw_rad);
            dr = dr < 0.0 ? -dr : dr;
            /* Any other pose counts, however well it fits (as in the closure search). Discounting rivals
             * that fit clearly worse than the best was tried: it found poses on a straight after 2 m, but
             * also wrong ones, 60 m off, whose true pose had not made the best-voted list. */
            if ((dx * dx + dy * dy >= RIVAL_SHIFT_M * RIVAL_SHIFT_M || dr >= RIVAL_ROT_RAD) && r->top[t].n > rival) {
                rival = r->top[t].n;
            }
        }
    }
    st->reloc_rival_matches = rival;
    bool ok = best != CS_SLOT_NONE;
    if (ok) {
        const cs_reloc_hyp_t *h = &r->top[best];
        st->reloc_matches = h->n;
        st->reloc_rms_m = h->rms_m;
        ok = h->n >= p->reloc_min_matches && (double)h->n >= p->reloc_min_match_frac * (double)r->s_n &&
             h->rms_m <= p->reloc_max_rms_m && (double)rival < p->reloc_ambiguity_ratio * (double)h->n &&
             4u * h->conflicts <= h->n;
    }
    if (ok) {
        accept(slam, &r->top[best], stamp_us);
        return;
    }
    st->reloc_rejected++;
    r->phase = CS_RELOC_GATHER;
    r->next_search_m = r->travel_m + p->reloc_retry_travel_m;
}

void cs_reloc_frame(cs_slam_t *slam, cs_time_us_t stamp_us, const cs_motion_t *motion, const cs_obs_t *obs,
                    uint32_t n_obs) {
    cs_reloc_t *r = &slam->reloc;
    const cs_params_t *p = &slam->params;
    cs_backend_status_t *st = &slam->be.status;
    if (!r->have_first) {
        r->have_first = true;
        r->first_us = stamp_us;
    }
    r->odo = cs_pose_apply(r->odo, motion);
    r->travel_m += motion->dist_m;
    st->reloc_frames++;
    st->reloc_travel_m = r->travel_m;
    local_evict_old(r, r->travel_m - p->reloc_local_travel_m);
    for (uint32_t k = 0; k < n_obs; k++) {
        local_add(r, p, &obs[k]);
    }
    double work = 0.0;
    if (r->phase == CS_RELOC_GATHER && r->travel_m >= p->reloc_min_travel_m && r->travel_m >= r->next_search_m &&
        local_ready(r) >= p->reloc_min_cones) {
        search_start(slam);
    }
    if (r->phase == CS_RELOC_VOTE && vote_slice(slam, &work)) {
        r->phase = CS_RELOC_FIT;
    }
    if (r->phase == CS_RELOC_FIT && fit_slice(slam, &work)) {
        decide(slam, stamp_us);
    }
    st->reloc_work += (uint64_t)work;
    if (r->phase != CS_RELOC_OFF) {
        hint_estimate(slam);
        double since_s = (double)(stamp_us - r->first_us) * 1e-6;
        if (r->travel_m > p->reloc_max_travel_m || since_s > p->reloc_max_time_s) {
            st->reloc_failed = true;
        }
    }
}
