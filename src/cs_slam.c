/* The public API: input checks and counters, sensor sync, dispatch to the filter, and the map and
 * map-update views that both filters share through their slot tables. */
#include "coneslam/cs_slam.h"

#include <string.h>

#include "backend/cs_be.h"
#include "backend/cs_reloc.h"
#include "cs_assert.h"
#include "cs_assoc.h"
#include "cs_calib.h"
#include "cs_filter.h"
#include "cs_math.h"
#include "cs_motion.h"
#include "cs_rng.h"
#include "cs_sync.h"

const char *cs_status_str(cs_status_t status) {
    switch (status) {
    case CS_OK: return "ok";
    case CS_E_ARG: return "bad argument";
    case CS_E_PARAM: return "parameter out of range";
    case CS_E_STATE: return "not initialised";
    case CS_E_STALE: return "stale input";
    case CS_E_FUTURE: return "stamp too far ahead of odometry";
    case CS_E_NO_ODOM: return "no odometry yet";
    case CS_E_INPUT: return "invalid input value";
    case CS_E_NUMERIC: return "numeric failure";
    case CS_E_FULL: return "output buffer full";
    }
    return "unknown status";
}

const char *cs_mode_name(cs_mode_t mode) {
    switch (mode) {
    case CS_MODE_MAPPING: return "MAPPING";
    case CS_MODE_CLOSING: return "CLOSING";
    case CS_MODE_LOCALISING: return "LOCALISING";
    case CS_MODE_RELOCALISING: return "RELOCALISING";
    }
    return "invalid";
}

const char *cs_tag_name(cs_tag_t tag) {
    switch (tag) {
    case CS_TAG_UNKNOWN: return "unknown";
    case CS_TAG_BLUE: return "blue";
    case CS_TAG_YELLOW: return "yellow";
    case CS_TAG_ORANGE: return "orange";
    case CS_TAG_BIG_ORANGE: return "big_orange";
    case CS_TAG_COUNT: break;
    }
    return "invalid";
}

static bool finite(double v) {
    return v == v && v - v == 0.0;
}

static bool ready(const cs_slam_t *slam) {
    return slam != NULL && slam->magic == CS_MAGIC;
}


static bool landmark_at(const cs_slam_t *slam, uint32_t slot, cs_landmark_t *out) {
    return slam->algorithm == CS_ALGO_EKF ? cs_ekf_landmark(slam, slot, out) : cs_fs_landmark(slam, slot, out);
}

cs_pose_t cs_filter_map_pose(const cs_slam_t *slam) {
    return slam->algorithm == CS_ALGO_EKF ? slam->estimate.pose : cs_fs_best_pose(slam);
}

void cs_filter_move_pose(cs_slam_t *slam, double rot_rad, double tx_m, double ty_m) {
    if (slam->algorithm == CS_ALGO_EKF) {
        cs_ekf_move_pose(slam, rot_rad, tx_m, ty_m);
    } else {
        cs_fs_move_pose(slam, rot_rad, tx_m, ty_m);
    }
}

const cs_grid_t *cs_filter_grid(const cs_slam_t *slam) {
    return slam->algorithm == CS_ALGO_EKF ? &slam->u.ekf.grid : &slam->u.fs.grid;
}

bool cs_filter_landmark(const cs_slam_t *slam, uint32_t slot, cs_landmark_t *out) {
    return slot < cs_filter_slot_capacity(slam) && landmark_at(slam, slot, out);
}

cs_status_t cs_slam_init(cs_slam_t *slam, cs_algorithm_t algorithm, const cs_params_t *params, cs_pose_t start,
                         uint64_t seed) {
    if (slam == NULL) {
        return CS_E_ARG;
    }
    slam->magic = 0; /* any failure below leaves the state not initialised */
    if (params == NULL) {
        return CS_E_ARG;
    }
    if (algorithm != CS_ALGO_FASTSLAM2 && algorithm != CS_ALGO_EKF) {
        return CS_E_ARG;
    }
    if (!finite(start.x_m) || !finite(start.y_m) || !finite(start.yaw_rad)) {
        return CS_E_ARG;
    }
    if (cs_params_check(params, NULL, NULL, 0) != CS_OK) {
        return CS_E_PARAM;
    }
    slam->algorithm = algorithm;
    slam->params = *params;
    memset(&slam->counters, 0, sizeof slam->counters);
    cs_sync_init(&slam->sync);
    cs_calib_init(params, &slam->calib);
    cs_rng_seed(&slam->rng, seed);
    start.yaw_rad = cs_wrap_pi(start.yaw_rad);
    memset(&slam->estimate, 0, sizeof slam->estimate);
    slam->estimate.pose = start;
    slam->change_cursor = 0;
    for (uint32_t i = 0; i < CS_MAX_LANDMARKS; i++) {
        slam->reported[i].reported = 0;
    }
    if (algorithm == CS_ALGO_EKF) {
        cs_ekf_init(slam, start);
    } else {
        cs_fs_init(slam, start);
    }
    cs_be_init(slam, start);
    cs_reloc_init(slam);
    slam->magic = CS_MAGIC;
    return CS_OK;
}

cs_status_t cs_slam_add_odometry(cs_slam_t *slam, const cs_odom_sample_t *sample) {
    if (!ready(slam) || sample == NULL) {
        return slam == NULL || sample == NULL ? CS_E_ARG : CS_E_STATE;
    }
    const cs_params_t *p = &slam->params;
    double w[4] = {sample->wheel_fl_radps, sample->wheel_fr_radps, sample->wheel_rl_radps, sample->wheel_rr_radps};
    bool ok = finite(sample->steer_rad) && (!sample->has_yaw_rate || finite(sample->yaw_rate_radps));
    double max_w = p->odom_max_speed_mps / p->wheel_radius_m;
    for (int i = 0; i < 4; i++) {
        ok = ok && finite(w[i]) && w[i] <= max_w && w[i] >= -max_w;
    }
    ok = ok && sample->steer_rad <= p->odom_max_steer_rad && sample->steer_rad >= -p->odom_max_steer_rad;
    /* A yaw rate beyond 10 rad/s is no car's. */
    ok = ok && (!sample->has_yaw_rate || (sample->yaw_rate_radps < 10.0 && sample->yaw_rate_radps > -10.0));
    if (!ok) {
        slam->counters.odom_rejected_input++;
        return CS_E_INPUT;
    }
    if (slam->sync.count > 0 &&
        sample->stamp_us <= slam->sync.ring[(slam->sync.head + slam->sync.count - 1) % CS_ODOM_RING_LEN].stamp_us) {
        slam->counters.odom_rejected_stale++;
        return CS_E_STALE;
    }
    cs_calib_input_t in;
    in.stamp_us = sample->stamp_us;
    in.speed_mps = cs_motion_speed_mps(p, sample);
    in.steer_rad = sample->steer_rad;
    in.wheel_yaw_radps = (sample->wheel_rr_radps - sample->wheel_rl_radps) * p->wheel_radius_m / p->track_width_m;
    in.has_gyro = sample->has_yaw_rate;
    in.gyro_radps = sample->has_yaw_rate ? sample->yaw_rate_radps : 0.0;
    in.standstill = w[0] == 0.0 && w[1] == 0.0 && w[2] == 0.0 && w[3] == 0.0;
    cs_odom_entry_t e;
    e.stamp_us = sample->stamp_us;
    e.speed_mps = cs_calib_speed_mps(p, &slam->calib, &in);
    /* Correct with what was learnt from earlier samples, then learn from this one. */
    double rate_var;
    cs_calib_yaw_rate(p, &slam->calib, &in, &e.yaw_rate_radps, &rate_var);
    e.yaw_var_rate_rad2ps = cs_calib_heading_var_rate(p, &slam->calib, &in);
    e.gyro_corrected = in.has_gyro && !in.standstill;
    e.gyro_bias_radps = e.gyro_corrected ? slam->calib.x[CS_CAL_GYRO_BIAS] : 0.0;
    e.gyro_bias_var_radps2 = e.gyro_corrected ? slam->calib.P[CS_CAL_GYRO_BIAS][CS_CAL_GYRO_BIAS] : 0.0;
    cs_calib_update(p, &slam->calib, &in);
    bool folded;
    cs_status_t st = cs_sync_push(&slam->sync, &e, &folded);
    if (st != CS_OK) {
        slam->counters.odom_rejected_stale++;
        return st;
    }
    if (folded) {
        slam->counters.odom_ring_folded++;
    }
    slam->counters.odom_accepted++;
    return CS_OK;
}

cs_status_t cs_slam_add_frame(cs_slam_t *slam, const cs_frame_t *frame) {
    if (!ready(slam) || frame == NULL) {
        return slam == NULL || frame == NULL ? CS_E_ARG : CS_E_STATE;
    }
    cs_status_t st = cs_sync_check_frame(&slam->sync, &slam->params, frame->stamp_us);
    if (st != CS_OK) {
        if (st == CS_E_NO_ODOM) {
            slam->counters.frames_rejected_no_odom++;
        } else if (st == CS_E_FUTURE) {
            slam->counters.frames_rejected_future++;
        } else {
            slam->counters.frames_rejected_stale++;
        }
        return st;
    }
    cs_obs_t obs[CS_MAX_CONES_PER_FRAME];
    uint32_t n = cs_obs_prepare(&slam->params, frame, obs, &slam->counters);
    if (cs_reloc_holding(slam)) {
        cs_reloc_first_frame(slam); /* a resume's gap: the hint moved on from the first odometry sample */
    }
    cs_motion_t motion;
    bool extrapolated;
    cs_sync_advance(&slam->sync, frame->stamp_us, &motion, &extrapolated);
    if (extrapolated) {
        slam->counters.frames_extrapolated++;
    }
    if (cs_reloc_holding(slam)) {
        /* A known map, the pose on it not found yet: the frame is held for the search, not fused. */
        cs_reloc_frame(slam, frame->stamp_us, &motion, obs, n);
    } else {
        if (slam->algorithm == CS_ALGO_EKF) {
            cs_ekf_update(slam, &motion, obs, n);
        } else {
            cs_fs_update(slam, &motion, obs, n);
        }
        cs_be_frame(slam, frame->stamp_us, &motion, obs, n);
    }
    slam->estimate.stamp_us = frame->stamp_us;
    slam->counters.frames_accepted++;
    return CS_OK;
}

cs_status_t cs_slam_get_pose(const cs_slam_t *slam, cs_pose_estimate_t *out) {
    if (slam == NULL || out == NULL) {
        return CS_E_ARG;
    }
    if (!ready(slam)) {
        return CS_E_STATE;
    }
    *out = slam->estimate;
    return CS_OK;
}

cs_status_t cs_slam_get_pose_predicted(const cs_slam_t *slam, cs_pose_estimate_t *out) {
    if (slam == NULL || out == NULL) {
        return CS_E_ARG;
    }
    if (!ready(slam)) {
        return CS_E_STATE;
    }
    *out = slam->estimate;
    if (slam->sync.count == 0) {
        return CS_OK;
    }
    cs_motion_t m;
    cs_sync_peek_newest(&slam->sync, &m);
    out->pose = cs_pose_apply(slam->estimate.pose, &m);
    const cs_odom_entry_t *newest = &slam->sync.ring[(slam->sync.head + slam->sync.count - 1) % CS_ODOM_RING_LEN];
    if (newest->stamp_us > out->stamp_us) {
        out->stamp_us = newest->stamp_us;
    }
    return CS_OK;
}

bool cs_slam_map_next(const cs_slam_t *slam, cs_map_iter_t *it, cs_landmark_t *out) {
    if (!ready(slam) || it == NULL || out == NULL) {
        return false;
    }
    uint32_t cap = cs_filter_slot_capacity(slam);
    while (it->next_slot < cap) {
        uint32_t slot = it->next_slot++;
        if (landmark_at(slam, slot, out) && out->confirmed) {
            return true;
        }
    }
    return false;
}

uint32_t cs_slam_map_count(const cs_slam_t *slam) {
    cs_map_iter_t it = {0};
    cs_landmark_t lm;
    uint32_t n = 0;
    while (cs_slam_map_next(slam, &it, &lm)) {
        n++;
    }
    return n;
}

cs_status_t cs_slam_changes(cs_slam_t *slam, cs_map_change_t *out, uint32_t cap, uint32_t *n_out) {
    if (slam == NULL || n_out == NULL || (out == NULL && cap > 0)) {
        return CS_E_ARG;
    }
    *n_out = 0;
    if (!ready(slam)) {
        return CS_E_STATE;
    }
    uint32_t slots = cs_filter_slot_capacity(slam);
    CS_ASSERT(slam->change_cursor < slots); /* set only to a visited slot or 0 */
    double thr2 = slam->params.map_update_threshold_m * slam->params.map_update_threshold_m;
    uint32_t n = 0;
    /* One pass over the slots, resumable: a full buffer leaves the cursor where it stopped. */
    for (uint32_t visited = 0; visited < slots; visited++) {
        uint32_t slot = (slam->change_cursor + visited) % slots;
        cs_reported_t *rep = &slam->reported[slot];
        cs_landmark_t lm;
        bool present = landmark_at(slam, slot, &lm) && lm.confirmed;
        cs_map_change_t ch;
        int kinds = 0; /* how many entries this slot needs: REMOVED of an old id, then NEW/UPDATED */
        bool removed = rep->reported && (!present || lm.id != rep->id);
        bool added = present && (!rep->reported || lm.id != rep->id);
        bool moved = false;
        if (present && rep->reported && lm.id == rep->id) {
            double dx = lm.x_m - rep->x_m, dy = lm.y_m - rep->y_m;
            moved = dx * dx + dy * dy > thr2 || (uint8_t)lm.tag != rep->tag;
        }
        kinds = (removed ? 1 : 0) + ((added || moved) ? 1 : 0);
        if (kinds == 0) {
            continue;
        }
        if (n + (uint32_t)kinds > cap) {
            slam->change_cursor = slot;
            *n_out = n;
            return CS_E_FULL;
        }
        if (removed) {
            memset(&ch, 0, sizeof ch);
            ch.kind = CS_CHANGE_REMOVED;
            ch.landmark.id = rep->id;
            ch.landmark.tag = (cs_tag_t)rep->tag;
            ch.landmark.x_m = rep->x_m;
            ch.landmark.y_m = rep->y_m;
            out[n++] = ch;
            rep->reported = 0;
        }
        if (added || moved) {
            ch.kind = added ? CS_CHANGE_NEW : CS_CHANGE_UPDATED;
            ch.landmark = lm;
            out[n++] = ch;
            rep->reported = 1;
            rep->id = lm.id;
            rep->tag = (uint8_t)lm.tag;
            rep->x_m = lm.x_m;
            rep->y_m = lm.y_m;
        }
    }
    CS_ASSERT(n <= cap);
    slam->change_cursor = 0;
    *n_out = n;
    return CS_OK;
}

const cs_counters_t *cs_slam_counters(const cs_slam_t *slam) {
    return slam == NULL ? NULL : &slam->counters;
}

double cs_slam_neff(const cs_slam_t *slam) {
    if (!ready(slam)) {
        return 0.0;
    }
    return slam->algorithm == CS_ALGO_EKF ? 1.0 : slam->u.fs.neff;
}

cs_status_t cs_slam_calibration(const cs_slam_t *slam, cs_calibration_t *out) {
    if (slam == NULL || out == NULL) {
        return CS_E_ARG;
    }
    if (!ready(slam)) {
        return CS_E_STATE;
    }
    const cs_calib_t *c = &slam->calib;
    out->gyro_bias_radps = c->x[CS_CAL_GYRO_BIAS];
    out->gyro_bias_sigma_radps = cs_sqrt(c->P[CS_CAL_GYRO_BIAS][CS_CAL_GYRO_BIAS]);
    out->wheel_diff_scale = c->x[CS_CAL_DIFF_SCALE];
    out->wheel_diff_scale_sigma = cs_sqrt(c->P[CS_CAL_DIFF_SCALE][CS_CAL_DIFF_SCALE]);
    out->wheel_diff_offset_radpm = c->x[CS_CAL_DIFF_OFFSET];
    out->wheel_diff_offset_sigma_radpm = cs_sqrt(c->P[CS_CAL_DIFF_OFFSET][CS_CAL_DIFF_OFFSET]);
    out->steer_offset_rad = c->x[CS_CAL_STEER_OFFSET];
    out->steer_offset_sigma_rad = cs_sqrt(c->P[CS_CAL_STEER_OFFSET][CS_CAL_STEER_OFFSET]);
    out->understeer_radpmps2 = c->x[CS_CAL_UNDERSTEER];
    out->understeer_sigma_radpmps2 = cs_sqrt(c->P[CS_CAL_UNDERSTEER][CS_CAL_UNDERSTEER]);
    out->n_standstill = c->n_standstill;
    out->n_moving = c->n_moving;
    out->n_rejected = c->n_rejected;
    return CS_OK;
}

cs_status_t cs_slam_finish(cs_slam_t *slam) {
    if (slam == NULL) {
        return CS_E_ARG;
    }
    if (!ready(slam)) {
        return CS_E_STATE;
    }
    cs_be_finish(slam, slam->sync.last_frame_us);
    return CS_OK;
}

cs_status_t cs_slam_backend_status(const cs_slam_t *slam, cs_backend_status_t *out) {
    if (slam == NULL || out == NULL) {
        return CS_E_ARG;
    }
    if (!ready(slam)) {
        return CS_E_STATE;
    }
    *out = slam->be.status;
    return CS_OK;
}

cs_status_t cs_slam_load_map(cs_slam_t *slam, const cs_known_map_t *map) {
    if (slam == NULL || map == NULL) {
        return CS_E_ARG;
    }
    if (!ready(slam)) {
        return CS_E_STATE;
    }
    return cs_reloc_load(slam, map);
}
