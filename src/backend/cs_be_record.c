/* The back-end's record: a keyframe every be_keyframe_dist_m (or be_keyframe_turn_rad), each with
 * the odometry from the previous one and its detections, each detection tied to the filter's
 * landmark it belongs to (the nearest of its colour within be_record_radius_m at the filter's map
 * pose, so the tie is the filter's own association as its map shows it). */
#include <string.h>

#include "cs_assoc.h"
#include "cs_be.h"
#include "cs_filter.h"
#include "cs_grid.h"
#include "cs_math.h"
#include "cs_motion.h"

uint32_t cs_be_root(const cs_be_t *be, uint32_t lm) {
    /* Merges always point to a cone recorded earlier, so the chain ends within n_lm steps. */
    for (uint32_t guard = 0; guard < be->n_lm && be->lm[lm].merged_into != CS_SLOT_NONE; guard++) {
        lm = be->lm[lm].merged_into;
    }
    return lm;
}

void cs_be_obs_world(const cs_be_t *be, const cs_be_obs_t *z, double *x_m, double *y_m) {
    const cs_pose_t *x = &be->kf[z->kf].pose;
    double s, c;
    cs_sincos(x->yaw_rad, &s, &c);
    *x_m = x->x_m + c * z->x_m - s * z->y_m;
    *y_m = x->y_m + s * z->x_m + c * z->y_m;
}

cs_tag_t cs_be_lm_tag(const cs_be_lm_t *lm) {
    uint32_t best = 0;
    for (uint32_t t = 1; t < 4; t++) {
        if (lm->votes[t] > lm->votes[best]) {
            best = t;
        }
    }
    return lm->votes[best] == 0 ? CS_TAG_UNKNOWN : (cs_tag_t)(best + 1);
}

bool cs_be_fe_position(const cs_slam_t *slam, const cs_be_lm_t *lm, double *x_m, double *y_m) {
    cs_landmark_t fe;
    uint32_t slot = lm->fe_id % (uint32_t)CS_MAX_LANDMARKS;
    if (!cs_filter_landmark(slam, slot, &fe) || fe.id != lm->fe_id) {
        return false;
    }
    *x_m = fe.x_m;
    *y_m = fe.y_m;
    return true;
}

/* The record cone for the filter's landmark in slot (a new one if the slot holds a new landmark). */
static uint32_t record_cone(cs_slam_t *slam, const cs_landmark_t *fe, uint32_t kf) {
    cs_be_t *be = &slam->be;
    uint32_t slot = fe->id % (uint32_t)CS_MAX_LANDMARKS;
    if (be->lm_of_slot[slot] != CS_SLOT_NONE && be->id_of_slot[slot] == fe->id) {
        return be->lm_of_slot[slot];
    }
    if (be->n_lm >= CS_BE_MAX_LANDMARKS) {
        return CS_SLOT_NONE;
    }
    uint32_t i = be->n_lm++;
    cs_be_lm_t *lm = &be->lm[i];
    memset(lm, 0, sizeof *lm);
    lm->x_m = fe->x_m;
    lm->y_m = fe->y_m;
    lm->fe_id = fe->id;
    lm->first_kf = kf;
    lm->last_kf = kf;
    lm->merged_into = CS_SLOT_NONE;
    be->lm_of_slot[slot] = i;
    be->id_of_slot[slot] = fe->id;
    return i;
}

/* The filter's landmark this detection belongs to, or false. */
static bool nearest_landmark(const cs_slam_t *slam, const cs_pose_t *pose, const cs_obs_t *o, cs_landmark_t *out) {
    const cs_params_t *p = &slam->params;
    double s, c;
    cs_sincos(pose->yaw_rad, &s, &c);
    double wx = pose->x_m + c * o->x_m - s * o->y_m;
    double wy = pose->y_m + s * o->x_m + c * o->y_m;
    uint32_t cand[CS_MAX_CANDIDATES];
    bool overflow;
    /* The grid may hold a slot where its landmark was a while ago: search wider, judge by the map. */
    uint32_t n = cs_grid_query(cs_filter_grid(slam), wx, wy, p->be_record_radius_m + 2.0, cand, CS_MAX_CANDIDATES,
                               &overflow);
    double best_d2 = p->be_record_radius_m * p->be_record_radius_m;
    bool found = false;
    for (uint32_t i = 0; i < n; i++) {
        cs_landmark_t lm;
        if (!cs_filter_landmark(slam, cand[i], &lm) || !cs_tag_compatible(o->tag, lm.tag)) {
            continue;
        }
        double dx = lm.x_m - wx, dy = lm.y_m - wy, d2 = dx * dx + dy * dy;
        if (d2 <= best_d2) {
            best_d2 = d2;
            *out = lm;
            found = true;
        }
    }
    return found;
}

/* Ties each detection to the filter's landmark it belongs to (at the filter's present map pose) and
 * records it in keyframe kf's frame, carried there by the odometry `carry` from kf to this frame. */
static void record_observations(cs_slam_t *slam, uint32_t kf, const cs_motion_t *carry, const cs_obs_t *obs,
                                uint32_t n_obs) {
    cs_be_t *be = &slam->be;
    cs_be_kf_t *k = &be->kf[kf];
    cs_pose_t now = cs_filter_map_pose(slam);
    double cs_, cc;
    cs_sincos(carry->dyaw_rad, &cs_, &cc);
    for (uint32_t i = 0; i < n_obs; i++) {
        cs_landmark_t fe = {0};
        if (!nearest_landmark(slam, &now, &obs[i], &fe)) {
            continue;
        }
        uint32_t lm = record_cone(slam, &fe, kf);
        if (lm == CS_SLOT_NONE || be->n_obs >= CS_BE_MAX_OBS) {
            be->status.record_overflow++;
            continue;
        }
        cs_be_obs_t *z = &be->obs[be->n_obs++];
        z->x_m = carry->dx_m + cc * obs[i].x_m - cs_ * obs[i].y_m;
        z->y_m = carry->dy_m + cs_ * obs[i].x_m + cc * obs[i].y_m;
        z->range_m = obs[i].range_m;
        z->bearing_rad = cs_wrap_pi(carry->dyaw_rad + obs[i].bearing_rad);
        z->kf = kf;
        z->lm = lm;
        z->tag = (uint8_t)obs[i].tag;
        k->n_obs++;
        cs_be_lm_t *l = &be->lm[lm];
        l->n_obs++;
        l->last_kf = kf;
        if (obs[i].tag >= CS_TAG_BLUE && obs[i].tag <= CS_TAG_BIG_ORANGE && l->votes[obs[i].tag - 1] < UINT16_MAX) {
            l->votes[obs[i].tag - 1]++;
        }
    }
}

bool cs_be_record(cs_slam_t *slam, cs_time_us_t stamp_us, const cs_motion_t *motion, const cs_obs_t *obs,
                  uint32_t n_obs) {
    cs_be_t *be = &slam->be;
    const cs_params_t *p = &slam->params;
    double accel = be->pending.accel_mps2 > motion->accel_mps2 ? be->pending.accel_mps2 : motion->accel_mps2;
    cs_motion_compose(&be->pending, motion);
    be->pending.accel_mps2 = accel; /* the hardest acceleration of the stretch sets its slip noise */
    if (be->n_kf == 1 && be->pending.dist_m < 1e-3) {
        /* Still standing at the start: the car is where it was put, and whatever heading the odometry
         * integrated is gyro bias the calibration is learning. The first between factor starts when
         * the wheels turn, so the start pose's certainty reaches the lap. */
        cs_motion_identity(&be->pending);
    }
    bool new_kf = be->pending.dist_m >= p->be_keyframe_dist_m || be->pending.turn_rad >= p->be_keyframe_turn_rad;
    if (new_kf && be->n_kf >= CS_BE_MAX_KEYFRAMES) {
        be->status.record_overflow++;
        return false;
    }
    if (!new_kf) {
        /* Between keyframes: the detections join the last keyframe. */
        record_observations(slam, be->n_kf - 1, &be->pending, obs, n_obs);
        be->status.observations = be->n_obs;
        be->status.landmarks = be->n_lm;
        return false;
    }
    uint32_t kf = be->n_kf++;
    cs_be_kf_t *k = &be->kf[kf];
    k->stamp_us = stamp_us;
    k->fe_pose = cs_filter_map_pose(slam);
    k->pose = k->fe_pose;
    k->odo = be->pending;
    k->dyaw_fix_rad = 0.0;
    k->travel_m = be->kf[kf - 1].travel_m + be->pending.dist_m;
    k->speed_mps = slam->sync.count > 0
                       ? slam->sync.ring[(slam->sync.head + slam->sync.count - 1) % CS_ODOM_RING_LEN].speed_mps
                       : 0.0;
    k->obs_first = be->n_obs;
    k->n_obs = 0;
    cs_motion_identity(&be->pending);
    record_observations(slam, kf, &be->pending, obs, n_obs);
    be->status.keyframes = be->n_kf;
    be->status.landmarks = be->n_lm;
    be->status.observations = be->n_obs;
    return true;
}
