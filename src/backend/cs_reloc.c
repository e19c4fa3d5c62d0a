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
 * that fails is run again after reloc_retry_travel_m of driving.
 *
 * With an informative hint (params.reloc_direct_*: a start pose with a radius, a resume) the direct
 * search replaces the wait for a placed local map: the vote's hypotheses are fitted on the last frames'
 * raw detections, each weighted by its own covariance, and verified by the same rules with the residual
 * judged against the noise (each matched cone's detections fused, chi^2); see "the direct search". */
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
/* A resume's gap that widens a given pose's window by no more than this leaves the pose given. */
#define GAP_GIVEN_M 0.1
#define GAP_GIVEN_RAD 0.05
#define GAP_UNKNOWN_S 1.0 /* the gap assumed when the first sample is not after the hint's stamp */

static double min2(double a, double b) {
    return a < b ? a : b;
}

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
    const double gap[4] = {map->hint_max_speed_mps, map->hint_max_accel_mps2, map->hint_max_yaw_rate_radps,
                           map->hint_max_yaw_accel_radps2};
    for (int i = 0; i < 4; i++) {
        if (!finite(gap[i]) || gap[i] < 0.0) {
            return CS_E_ARG;
        }
    }
    if (map->hint_stamp_us < 0) {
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
    if (map->n_cones > cs_filter_slot_capacity(slam)) {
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
    uint32_t cap = cs_filter_slot_capacity(slam);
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
    /* (a resume before its first frame: the gap, and so the window, is not known yet) */
    bool gap_pending = r->hint_stamp_us != 0 && !r->have_first;
    double sp = r->hint_radius_m < 0.0 || gap_pending ? UNKNOWN_SIGMA_M : r->hint_radius_m;
    double sy = r->hint_yaw_rad >= PI || gap_pending ? PI : r->hint_yaw_rad;
    memset(slam->estimate.cov, 0, sizeof slam->estimate.cov);
    slam->estimate.cov[0][0] = slam->estimate.cov[1][1] = sp * sp;
    slam->estimate.cov[2][2] = sy * sy;
}

/* The hint is informative enough for the direct search (params.reloc_direct_*). */
static void set_direct(cs_slam_t *slam) {
    cs_reloc_t *r = &slam->reloc;
    r->direct = r->hint_radius_m >= 0.0 && r->hint_radius_m <= slam->params.reloc_direct_radius_m &&
                r->hint_yaw_rad <= slam->params.reloc_direct_yaw_rad;
}

/* The filter on the known map at the hint, certain. */
static void adopt_at_hint(cs_slam_t *slam) {
    cs_pose_estimate_t est;
    memset(&est, 0, sizeof est);
    est.pose = slam->reloc.hint;
    adopt(slam, &est);
}

/* The pose is the hint: no search, the filter localises from this frame on. */
static void given(cs_slam_t *slam) {
    slam->reloc.phase = CS_RELOC_OFF;
    slam->be.status.mode = CS_MODE_LOCALISING;
    slam->be.status.reloc_found = true;
}

/* The hint and its window as the map gives them, and the search that goes with it: a given start pose
 * with a radius, or a resume within about two seconds of its checkpoint, the direct search (see "The
 * direct search" below); wider, or no hint (global localisation), the placed-local-map search. A
 * resume's gap widens the window at the first frame (cs_reloc_first_frame), which decides again. */
static void set_hint(cs_slam_t *slam, const cs_known_map_t *map) {
    cs_reloc_t *r = &slam->reloc;
    r->hint = map->pose_hint;
    r->hint.yaw_rad = cs_wrap_pi(r->hint.yaw_rad);
    r->hint_radius_m = map->hint_radius_m;
    r->hint_yaw_rad = map->hint_yaw_rad;
    r->hint_stamp_us = map->hint_stamp_us;
    r->hint_max_speed_mps = map->hint_max_speed_mps;
    r->hint_max_accel_mps2 = map->hint_max_accel_mps2;
    r->hint_max_yaw_rate_radps = map->hint_max_yaw_rate_radps;
    r->hint_max_yaw_accel_radps2 = map->hint_max_yaw_accel_radps2;
    set_direct(slam);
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
    set_hint(slam, map);
    r->odo.x_m = r->odo.y_m = r->odo.yaw_rad = 0.0;
    r->travel_m = 0.0;
    r->have_first = false;
    r->first_us = 0;
    r->next_search_m = 0.0;
    r->n_local = 0;
    r->n_det = 0;
    r->det_next = 0;
    memset(r->det_count, 0, sizeof r->det_count);
    r->s_n_det = 0;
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
    adopt_at_hint(slam); /* the filter holds the map from now on, at the hint (all particles there) */
    r->loaded = true;
    /* The back-end: no record, no closure against a map it did not record, no re-solve. */
    cs_be_t *be = &slam->be;
    be->recording = false;
    be->status.reloc_loaded = true;
    be->status.reloc_known_cones = cs_slam_map_count(slam);
    if (r->hint_radius_m == 0.0 && r->hint_yaw_rad == 0.0 && r->hint_stamp_us == 0) {
        /* The pose is given (a start at the track's start pose): localise from the first frame. */
        given(slam);
    } else {
        /* (with a gap, cs_reloc_first_frame judges the window once the gap is known) */
        r->phase = CS_RELOC_GATHER;
        be->status.mode = CS_MODE_RELOCALISING;
        hint_estimate(slam);
    }
    return CS_OK;
}

/* The first frame of a resume after a gap (hint_stamp_us): the hint moved on over the gap, from its
 * stamp to the first odometry sample, at that sample's speed and yaw rate (a car that kept driving
 * through the restart), its window widened by what the gap may hide: the speed's change (bounded by the
 * acceleration or the top speed) and 5 % of the distance for the speed's error; the yaw rate's change
 * (bounded by the yaw acceleration or the top yaw rate), on the heading and, through the distance driven
 * meanwhile, across the path. Then the widened window decides, as a load without a gap does: a given
 * pose, the direct search or the wider one. A first sample at or before the hint's stamp (a clock
 * stepped back) leaves the hint where it is, with the window of a GAP_UNKNOWN_S gap. */
void cs_reloc_first_frame(cs_slam_t *slam) {
    cs_reloc_t *r = &slam->reloc;
    const cs_sync_t *sy = &slam->sync;
    if (r->have_first || r->hint_stamp_us == 0 || r->phase == CS_RELOC_OFF || !sy->have_base) {
        return;
    }
    double dt = (double)(sy->first_us - r->hint_stamp_us) * 1e-6;
    double v = sy->first_speed_mps, gap = dt > 0.0 ? dt : GAP_UNKNOWN_S;
    if (dt > 0.0) {
        cs_motion_t m;
        cs_motion_arc(v, sy->first_yaw_rate_radps, dt, &m);
        r->hint = cs_pose_apply(r->hint, &m);
    }
    double grow_yaw = min2(0.5 * r->hint_max_yaw_accel_radps2 * gap * gap, r->hint_max_yaw_rate_radps * gap);
    double across = fabs(v) * min2(r->hint_max_yaw_accel_radps2 * gap * gap * gap / 6.0,
                                   0.5 * r->hint_max_yaw_rate_radps * gap * gap);
    double grow = min2(0.5 * r->hint_max_accel_mps2 * gap * gap, r->hint_max_speed_mps * gap) + 0.05 * fabs(v * gap) +
                  across;
    bool given_pose = r->hint_radius_m == 0.0 && r->hint_yaw_rad == 0.0;
    if (dt <= 0.0 || !given_pose || grow > GAP_GIVEN_M || grow_yaw > GAP_GIVEN_RAD) {
        /* (a gap within a sample or two of a given pose leaves it given) */
        r->hint_radius_m += r->hint_radius_m >= 0.0 ? grow : 0.0;
        r->hint_yaw_rad = min2(r->hint_yaw_rad + grow_yaw, PI);
    }
    slam->be.status.reloc_gap_s = dt;
    set_direct(slam);
    if (r->hint_radius_m == 0.0 && r->hint_yaw_rad == 0.0) {
        adopt_at_hint(slam); /* the moved hint */
        given(slam);
    } else {
        hint_estimate(slam);
    }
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

/* The direct search keeps the raw detection (the last CS_RELOC_DETS), each with its own covariance in the
 * odometry frame: obs_sigma_range_m along its line of sight (ux, uy), range x obs_sigma_bearing_rad across,
 * and no cut on its width: the fit weighs it, a far detection still fixes its range. */
static void det_add(cs_reloc_t *r, const cs_params_t *p, double x, double y, double ux, double uy, double range,
                    cs_tag_t tag) {
    double vr = p->obs_sigma_range_m * p->obs_sigma_range_m + COV_FLOOR_M2;
    double vt = range * p->obs_sigma_bearing_rad * range * p->obs_sigma_bearing_rad + COV_FLOOR_M2;
    cs_reloc_det_t *d = &r->det[r->det_next];
    d->x_m = x;
    d->y_m = y;
    d->xx_m2 = vr * ux * ux + vt * uy * uy;
    d->xy_m2 = (vr - vt) * ux * uy;
    d->yy_m2 = vr * uy * uy + vt * ux * ux;
    d->travel_m = r->travel_m;
    d->tag = tag;
    r->det_next = (r->det_next + 1u) % (uint32_t)CS_RELOC_DETS;
    if (r->n_det < CS_RELOC_DETS) {
        r->n_det++;
    }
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
    if (r->direct) {
        det_add(r, p, x, y, ux, uy, range, o->tag);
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
 * its covariance's larger diagonal entry). The direct search takes every cone seen twice, however wide:
 * its fit weighs each by its own covariance (a cone seen once may be a false detection). */
static bool local_usable(const cs_reloc_t *r, const cs_reloc_cone_t *l) {
    double xx, xy, yy;
    if (l->n < 2 || !local_cov(l, &xx, &xy, &yy)) {
        return false;
    }
    double v = xx > yy ? xx : yy;
    return r->direct || v <= LOCAL_READY_SIGMA_M * LOCAL_READY_SIGMA_M;
}

static uint32_t local_ready(const cs_reloc_t *r) {
    uint32_t n = 0;
    for (uint32_t i = 0; i < r->n_local; i++) {
        n += local_usable(r, &r->local[i]) ? 1u : 0u;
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
        if (!local_usable(r, l)) {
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
    if (r->direct) {
        memcpy(r->s_det, r->det, (size_t)r->n_det * sizeof r->det[0]); /* the ring's order does not matter */
        r->s_n_det = r->n_det;
    }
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
    slam->be.status.reloc_local_cones = r->direct ? r->s_n_det : n; /* the direct search fits detections */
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
    cs_procrustes_t f = {0};
    for (uint32_t i = 0; i < r->s_n; i++) {
        if (pair[i] != CS_SLOT_NONE) {
            const cs_lm_t *q = &r->known[pair[i]].lm;
            cs_procrustes_add_mean(&f, r->s_x_m[i] - r->s_cx_m, r->s_y_m[i] - r->s_cy_m, q->mx_m - r->ref_x_m,
                                   q->my_m - r->ref_y_m);
        }
    }
    h->n = f.n;
    if (!cs_procrustes_means(&f)) {
        h->rms_m = HUGE_VAL;
        return;
    }
    for (uint32_t i = 0; i < r->s_n; i++) {
        if (pair[i] != CS_SLOT_NONE) {
            const cs_lm_t *q = &r->known[pair[i]].lm;
            cs_procrustes_add_cross(&f, r->s_x_m[i] - r->s_cx_m, r->s_y_m[i] - r->s_cy_m, q->mx_m - r->ref_x_m,
                                    q->my_m - r->ref_y_m);
        }
    }
    h->rot_rad = cs_procrustes_rotation(&f);
    double sn, cn;
    cs_sincos(h->rot_rad, &sn, &cn);
    h->cx_m = r->ref_x_m + f.bx - (cn * f.ax - sn * f.ay);
    h->cy_m = r->ref_y_m + f.by - (sn * f.ax + cn * f.ay);
    double sse = 0;
    for (uint32_t i = 0; i < r->s_n; i++) {
        if (pair[i] != CS_SLOT_NONE) {
            double lx = r->s_x_m[i] - r->s_cx_m, ly = r->s_y_m[i] - r->s_cy_m;
            double dx = h->cx_m + cn * lx - sn * ly - r->known[pair[i]].lm.mx_m;
            double dy = h->cy_m + sn * lx + cn * ly - r->known[pair[i]].lm.my_m;
            sse += dx * dx + dy * dy;
        }
    }
    h->rms_m = cs_sqrt(sse / f.n);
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

/* ---- the direct search ------------------------------------------------------------------------------
 * With an informative hint (params.reloc_direct_*) the search does not wait for a placed local map. The
 * local map only votes (its cones seen twice, however wide: the vote's hypotheses); each voted
 * hypothesis, and the hint itself, is then fitted on the raw detections of the last frames (the last
 * CS_RELOC_DETS), carried into the odometry frame, each weighted by its own covariance: a far detection, a
 * metre wide across its bearing, still fixes the pose along its line of sight to obs_sigma_range_m.
 * Detections are not clustered first: an elongated cloud of detections of one far cone splits into two
 * local cones, each biased apart across the bearing and each claiming to be placed to 0.2 m (skidpad's
 * first frames). Each detection goes to its likeliest known cone by Mahalanobis distance (its covariance
 * rotated into the world, plus the known cone's, plus the odometry's drift at it), the fit is a
 * Gauss-Newton step on (rotation, centroid) per round, and the verification is the search's: enough known
 * cones matched (each by two detections or more: a false detection is seen once), a fraction of the
 * detections matched, colours consistent, the residual within the noise (the matched detections' chi^2
 * within its 99 % bound, instead of a fixed RMS), and no rival pose matching nearly as many cones. */

#define DIRECT_SLACK_M2 (CELL_M * CELL_M) /* the voted hypothesis's own error (a cell, a rotation step) ... */
#define DIRECT_SLACK_ROUNDS 2             /* ... taken into the first rounds' matching */
#define DIRECT_ROUNDS 4
#define DIRECT_QUERY_MAX_M (2.0 * CONFLICT_M) /* the widest grid query of a match */
#define DIRECT_MIN_DETS 2u                    /* detections that make a known cone matched */
#define CHI2_Z99 2.326                        /* the 99 % point of the normal distribution */

/* Detection d's matching covariance on known cone k under the rotation (c, s): its covariance rotated
 * into the world, the known cone's, the odometry's drift at it (DRIFT_FRAC of the driving taken as a
 * 3-sigma bound) and the hypothesis's slack. */
static void det_cov(const cs_reloc_det_t *d, const cs_map_lm_t *k, double c, double s, double extra_m2, double *sxx,
                    double *sxy, double *syy) {
    double a = d->xx_m2, b = d->xy_m2, e = d->yy_m2, drift = DRIFT_FRAC * d->travel_m / 3.0;
    *sxx = c * c * a - 2.0 * c * s * b + s * s * e + k->lm.pxx_m2 + drift * drift + extra_m2;
    *syy = s * s * a + 2.0 * c * s * b + c * c * e + k->lm.pyy_m2 + drift * drift + extra_m2;
    *sxy = c * s * (a - e) + (c * c - s * s) * b + k->lm.pxy_m2;
}

/* Each detection's likeliest colour-compatible known cone under h (Mahalanobis distance within
 * LOCAL_GATE_CHI2, from the filter's grid); several detections may take one known cone (the frames see it
 * again). d2_of holds each match's distance^2. Counts the conflicts: detections that match no cone of
 * their colour but lie within the gate of one of another colour. */
static uint32_t match_dets(const cs_slam_t *slam, const cs_reloc_hyp_t *h, double extra_m2, uint32_t *pair,
                           double *d2_of, uint32_t *conflicts) {
    const cs_reloc_t *r = &slam->reloc;
    const cs_grid_t *g = cs_filter_grid(slam);
    double sn, cn;
    cs_sincos(h->rot_rad, &sn, &cn);
    uint32_t n = 0;
    *conflicts = 0;
    for (uint32_t i = 0; i < r->s_n_det; i++) {
        const cs_reloc_det_t *d = &r->s_det[i];
        double ax = d->x_m - r->s_cx_m, ay = d->y_m - r->s_cy_m;
        double qx = h->cx_m + cn * ax - sn * ay, qy = h->cy_m + sn * ax + cn * ay;
        double drift = DRIFT_FRAC * d->travel_m / 3.0;
        double rad = cs_sqrt(LOCAL_GATE_CHI2 * (d->xx_m2 + d->yy_m2 + drift * drift + extra_m2 + COV_FLOOR_M2));
        rad = rad < DIRECT_QUERY_MAX_M ? rad : DIRECT_QUERY_MAX_M;
        uint32_t cand[CS_MAX_CANDIDATES];
        bool overflow, other = false;
        uint32_t nc = cs_grid_query(g, qx, qy, rad, cand, CS_MAX_CANDIDATES, &overflow);
        pair[i] = CS_SLOT_NONE;
        d2_of[i] = LOCAL_GATE_CHI2;
        for (uint32_t c = 0; c < nc; c++) {
            uint32_t k = cand[c] < CS_MAX_LANDMARKS ? r->known_of_slot[cand[c]] : CS_SLOT_NONE;
            if (k == CS_SLOT_NONE) {
                continue;
            }
            double sxx, sxy, syy;
            det_cov(d, &r->known[k], cn, sn, extra_m2, &sxx, &sxy, &syy);
            double det = sxx * syy - sxy * sxy;
            if (!(det > 0.0)) {
                continue;
            }
            double dx = r->known[k].lm.mx_m - qx, dy = r->known[k].lm.my_m - qy;
            double m2 = (syy * dx * dx - 2.0 * sxy * dx * dy + sxx * dy * dy) / det;
            if (!cs_tag_compatible(d->tag, cs_lm_tag(&r->known[k].lm))) {
                other = other || m2 <= LOCAL_GATE_CHI2;
                continue;
            }
            if (m2 < d2_of[i]) {
                d2_of[i] = m2;
                pair[i] = k;
            }
        }
        if (pair[i] != CS_SLOT_NONE) {
            n++;
        } else if (other) {
            (*conflicts)++;
        }
    }
    return n;
}

/* The inverse of a symmetric 3x3 matrix; false unless it is positive definite. */
static bool inv3_spd(double a[3][3], double out[3][3]) {
    if (!(a[0][0] > 0.0) || !(a[0][0] * a[1][1] - a[0][1] * a[1][0] > 0.0)) {
        return false;
    }
    double c00 = a[1][1] * a[2][2] - a[1][2] * a[2][1], c01 = a[1][2] * a[2][0] - a[1][0] * a[2][2];
    double c02 = a[1][0] * a[2][1] - a[1][1] * a[2][0];
    double det = a[0][0] * c00 + a[0][1] * c01 + a[0][2] * c02;
    if (!(det > 0.0)) {
        return false;
    }
    out[0][0] = c00 / det;
    out[0][1] = out[1][0] = c01 / det;
    out[0][2] = out[2][0] = c02 / det;
    out[1][1] = (a[0][0] * a[2][2] - a[0][2] * a[2][0]) / det;
    out[1][2] = out[2][1] = (a[0][2] * a[1][0] - a[0][0] * a[1][2]) / det;
    out[2][2] = (a[0][0] * a[1][1] - a[0][1] * a[1][0]) / det;
    return true;
}

/* One Gauss-Newton step of the weighted rigid fit over the matched detections: the residual of detection
 * i on its known cone, e = c + R(rot) a_i - q_k, weighted by the inverse of its matching covariance;
 * parameters (rot, cx, cy). Moves h; cov_out (when not NULL) gets the fit's covariance (the inverse of
 * the normal matrix at the pose before the step). False when the normal matrix is singular (h unchanged). */
static bool gn_step(const cs_reloc_t *r, const uint32_t *pair, double extra_m2, cs_reloc_hyp_t *h,
                    double cov_out[3][3]) {
    double sn, cn;
    cs_sincos(h->rot_rad, &sn, &cn);
    double hm[3][3] = {{0.0}}, gv[3] = {0.0};
    uint32_t n = 0;
    for (uint32_t i = 0; i < r->s_n_det; i++) {
        uint32_t k = pair[i];
        if (k == CS_SLOT_NONE) {
            continue;
        }
        const cs_reloc_det_t *d = &r->s_det[i];
        double ax = d->x_m - r->s_cx_m, ay = d->y_m - r->s_cy_m;
        double rx = cn * ax - sn * ay, ry = sn * ax + cn * ay;
        double e[2] = {h->cx_m + rx - r->known[k].lm.mx_m, h->cy_m + ry - r->known[k].lm.my_m};
        double sxx, sxy, syy;
        det_cov(d, &r->known[k], cn, sn, extra_m2, &sxx, &sxy, &syy);
        double det = sxx * syy - sxy * sxy;
        if (!(det > 0.0)) {
            continue;
        }
        double w[2][2] = {{syy / det, -sxy / det}, {-sxy / det, sxx / det}};
        /* J = [d/d rot, d/d cx, d/d cy] = [[-ry, 1, 0], [rx, 0, 1]] */
        double j[2][3] = {{-ry, 1.0, 0.0}, {rx, 0.0, 1.0}};
        for (int a = 0; a < 3; a++) {
            double wj0 = w[0][0] * j[0][a] + w[0][1] * j[1][a], wj1 = w[1][0] * j[0][a] + w[1][1] * j[1][a];
            gv[a] += wj0 * e[0] + wj1 * e[1];
            for (int b = 0; b < 3; b++) {
                hm[a][b] += wj0 * j[0][b] + wj1 * j[1][b];
            }
        }
        n++;
    }
    double inv[3][3];
    if (n < 2 || !inv3_spd(hm, inv)) {
        return false;
    }
    double dl[3];
    for (int a = 0; a < 3; a++) {
        dl[a] = -(inv[a][0] * gv[0] + inv[a][1] * gv[1] + inv[a][2] * gv[2]);
    }
    h->rot_rad = cs_wrap_pi(h->rot_rad + dl[0]);
    h->cx_m += dl[1];
    h->cy_m += dl[2];
    if (cov_out != NULL) {
        memcpy(cov_out, inv, sizeof inv);
    }
    return true;
}

/* The known cones matched by DIRECT_MIN_DETS detections or more (pair: each detection's known cone under
 * h) and the chi^2 of their residuals: each such cone's detections fused by their information (each
 * detection's own covariance rotated into the world, plus the odometry's drift at it) against the known
 * cone (its covariance added). This is what tells a wrong map: each detection alone is metres wide
 * across its bearing and lets a straight of another track pass, but twenty of them fused place the cone
 * to a few centimetres, and a cone 0.4 m off shows. Counted in r->det_count / det_info (left all zero). */
static uint32_t cones_matched(cs_reloc_t *r, const cs_reloc_hyp_t *h, const uint32_t *pair, double *chi2) {
    double sn, cn;
    cs_sincos(h->rot_rad, &sn, &cn);
    for (uint32_t i = 0; i < r->s_n_det; i++) {
        uint32_t k = pair[i];
        if (k == CS_SLOT_NONE) {
            continue;
        }
        const cs_reloc_det_t *d = &r->s_det[i];
        double ax = d->x_m - r->s_cx_m, ay = d->y_m - r->s_cy_m;
        double px = h->cx_m + cn * ax - sn * ay, py = h->cy_m + sn * ax + cn * ay;
        cs_map_lm_t zero;
        memset(&zero, 0, sizeof zero);
        double sxx, sxy, syy;
        det_cov(d, &zero, cn, sn, 0.0, &sxx, &sxy, &syy);
        double det = sxx * syy - sxy * sxy; /* > 0: the detection's variances carry the floor */
        double ixx = syy / det, ixy = -sxy / det, iyy = sxx / det;
        double *a = r->det_info[k];
        a[0] += ixx;
        a[1] += ixy;
        a[2] += iyy;
        a[3] += ixx * px + ixy * py;
        a[4] += ixy * px + iyy * py;
        r->det_count[k]++;
    }
    uint32_t n = 0;
    *chi2 = 0.0;
    for (uint32_t i = 0; i < r->s_n_det; i++) {
        uint32_t k = pair[i];
        if (k == CS_SLOT_NONE || r->det_count[k] == 0) {
            continue; /* (a cone already summed and cleared) */
        }
        double *a = r->det_info[k], det = a[0] * a[2] - a[1] * a[1];
        if (r->det_count[k] >= DIRECT_MIN_DETS && det > 0.0) {
            double pxx = a[2] / det, pxy = -a[1] / det, pyy = a[0] / det;
            double dx = pxx * a[3] + pxy * a[4] - r->known[k].lm.mx_m,
                   dy = pxy * a[3] + pyy * a[4] - r->known[k].lm.my_m;
            double sxx = pxx + r->known[k].lm.pxx_m2, sxy = pxy + r->known[k].lm.pxy_m2,
                   syy = pyy + r->known[k].lm.pyy_m2;
            double ds = sxx * syy - sxy * sxy;
            if (ds > 0.0) {
                *chi2 += (syy * dx * dx - 2.0 * sxy * dx * dy + sxx * dy * dy) / ds;
                n++;
            }
        }
        r->det_count[k] = 0;
        memset(a, 0, sizeof r->det_info[k]);
    }
    return n;
}

/* The direct search's fit of one hypothesis: DIRECT_ROUNDS of matching and a Gauss-Newton step (the
 * first with the hypothesis's slack), then the final matches: the cones matched, the conflicts, the chi^2
 * and the RMS (reported only). */
static void fit_direct(cs_slam_t *slam, cs_reloc_hyp_t *h) {
    cs_reloc_t *r = &slam->reloc;
    uint32_t pair[CS_RELOC_DETS];
    double d2[CS_RELOC_DETS];
    uint32_t conflicts;
    for (int round = 0; round < DIRECT_ROUNDS; round++) {
        double extra = round < DIRECT_SLACK_ROUNDS ? DIRECT_SLACK_M2 : 0.0;
        (void)match_dets(slam, h, extra, pair, d2, &conflicts);
        (void)gn_step(r, pair, extra, h, NULL);
    }
    h->n_det = match_dets(slam, h, 0.0, pair, d2, &conflicts);
    h->conflicts = conflicts;
    h->n = cones_matched(r, h, pair, &h->nis_sum);
    double sn, cn, sse = 0.0;
    cs_sincos(h->rot_rad, &sn, &cn);
    for (uint32_t i = 0; i < r->s_n_det; i++) {
        if (pair[i] != CS_SLOT_NONE) {
            const cs_reloc_det_t *d = &r->s_det[i];
            double lx = d->x_m - r->s_cx_m, ly = d->y_m - r->s_cy_m;
            double dx = h->cx_m + cn * lx - sn * ly - r->known[pair[i]].lm.mx_m;
            double dy = h->cy_m + sn * lx + cn * ly - r->known[pair[i]].lm.my_m;
            sse += dx * dx + dy * dy;
        }
    }
    h->rms_m = h->n_det > 0 ? cs_sqrt(sse / (double)h->n_det) : HUGE_VAL;
}

/* The 99 % point of chi^2 with k degrees of freedom (Wilson-Hilferty; within 1 % for k >= 3). */
static double chi2_99(double k) {
    double v = 2.0 / (9.0 * k), t = 1.0 - v + CHI2_Z99 * cs_sqrt(v);
    return k * t * t * t;
}

/* The direct search's verification of h beyond the rival rule: enough cones, a fraction of the detections
 * matched, few conflicts, the matched cones' chi^2 (cones_matched) within its 99 % bound at 2 n - 3
 * degrees of freedom (two per cone, three fitted). */
static bool direct_ok(const cs_params_t *p, const cs_reloc_t *r, const cs_reloc_hyp_t *h) {
    return h->n >= p->reloc_direct_min_matches && (double)h->n_det >= p->reloc_min_match_frac * (double)r->s_n_det &&
           4u * h->conflicts <= h->n_det && h->nis_sum <= chi2_99(2.0 * (double)h->n - 3.0);
}

/* The hint itself as a hypothesis of the direct search (the car started at it): fitted unless the vote
 * found one near it or the list is full of better-voted ones. */
static void offer_hint(cs_reloc_t *r) {
    double sn, cn;
    cs_sincos(r->hint.yaw_rad, &sn, &cn);
    cs_reloc_hyp_t h;
    memset(&h, 0, sizeof h);
    h.rot_rad = r->hint.yaw_rad;
    h.cx_m = r->hint.x_m + cn * r->s_cx_m - sn * r->s_cy_m;
    h.cy_m = r->hint.y_m + sn * r->s_cx_m + cn * r->s_cy_m;
    top_offer(r, &h);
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
        if (r->direct) {
            fit_direct(slam, h);
            if (!within_hint(r, h)) {
                h->n = 0;
            }
            *work += (double)((DIRECT_ROUNDS + 1u) * (MATCH_UNITS + 4u) * r->s_n_det); /* a match and a step */
            continue;
        }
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

static void found(cs_slam_t *slam, const cs_reloc_hyp_t *h, cs_time_us_t stamp_us);

/* The direct search's pose covariance: the weighted fit's (the inverse of its normal matrix, scaled up
 * when the matches' chi^2 per degree of freedom exceeds 1), carried to the car by its lever arm (dx, dy)
 * from the centroid. False when the normal matrix is singular. */
static bool direct_cov(const cs_slam_t *slam, const cs_reloc_hyp_t *h, double dx, double dy, cs_pose_estimate_t *est) {
    const cs_reloc_t *r = &slam->reloc;
    uint32_t pair[CS_RELOC_DETS];
    double d2[CS_RELOC_DETS];
    uint32_t conflicts;
    (void)match_dets(slam, h, 0.0, pair, d2, &conflicts);
    cs_reloc_hyp_t probe = *h; /* the step is only taken for its normal matrix */
    double p[3][3];
    if (!gn_step(r, pair, 0.0, &probe, p)) {
        return false;
    }
    double dof = 2.0 * (double)h->n - 3.0, scale = dof > 0.0 && h->nis_sum > dof ? h->nis_sum / dof : 1.0;
    /* (x, y, yaw) = centroid + R(rot) l, rot + odo yaw: rows of d/d(rot, cx, cy). */
    const double j[3][3] = {{-dy, 1.0, 0.0}, {dx, 0.0, 1.0}, {1.0, 0.0, 0.0}};
    for (int a = 0; a < 3; a++) {
        for (int b = 0; b < 3; b++) {
            double v = 0.0;
            for (int u = 0; u < 3; u++) {
                for (int w = 0; w < 3; w++) {
                    v += j[a][u] * p[u][w] * j[b][w];
                }
            }
            est->cov[a][b] = scale * v;
        }
    }
    for (int a = 0; a < 3; a++) {
        for (int b = 0; b < a; b++) {
            est->cov[a][b] = est->cov[b][a]; /* symmetric to the bit */
        }
    }
    est->cov[0][0] += COV_FLOOR_M2;
    est->cov[1][1] += COV_FLOOR_M2;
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
    if (r->direct && direct_cov(slam, h, dx, dy, &est)) {
        adopt(slam, &est);
        found(slam, h, stamp_us);
        return;
    }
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
    found(slam, h, stamp_us);
}

static void found(cs_slam_t *slam, const cs_reloc_hyp_t *h, cs_time_us_t stamp_us) {
    cs_reloc_t *r = &slam->reloc;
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
        /* (the direct search ranks equal counts by chi^2: its RMS mixes wide and narrow cones) */
        bool better = r->direct ? h->nis_sum < r->top[best == CS_SLOT_NONE ? 0 : best].nis_sum
                                : h->rms_m < r->top[best == CS_SLOT_NONE ? 0 : best].rms_m;
        if (best == CS_SLOT_NONE || h->n > r->top[best].n || (h->n == r->top[best].n && better)) {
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
        bool fit_ok = r->direct
                          ? direct_ok(p, r, h)
                          : h->n >= p->reloc_min_matches && (double)h->n >= p->reloc_min_match_frac * (double)r->s_n &&
                                h->rms_m <= p->reloc_max_rms_m && 4u * h->conflicts <= h->n;
        ok = fit_ok && (double)rival < p->reloc_ambiguity_ratio * (double)h->n;
    }
    if (ok) {
        accept(slam, &r->top[best], stamp_us);
        return;
    }
    st->reloc_rejected++;
    r->phase = CS_RELOC_GATHER;
    /* The direct search runs again on the next frame (its local map grows with every frame, standing or
     * driving; a narrow window keeps it cheap), the other after more driving. */
    r->next_search_m = r->travel_m + (r->direct ? 0.0 : p->reloc_retry_travel_m);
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
    /* (the direct search needs the local map only to vote: three cones seen twice make a vote) */
    uint32_t ready_cones = r->direct ? MIN_VOTES : p->reloc_min_cones;
    if (r->phase == CS_RELOC_GATHER && r->travel_m >= p->reloc_min_travel_m && r->travel_m >= r->next_search_m &&
        local_ready(r) >= ready_cones) {
        search_start(slam);
    }
    if (r->phase == CS_RELOC_VOTE && vote_slice(slam, &work)) {
        r->phase = CS_RELOC_FIT;
        if (r->direct) {
            offer_hint(r);
        }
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
