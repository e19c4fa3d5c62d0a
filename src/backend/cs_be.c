/* The back-end's per-frame driver: record a keyframe, every few keyframes search for the lap
 * closure, on acceptance seed the smoother with the closure's correction, run a bounded solver
 * slice per frame, and hand the solved map and pose to the filter. One closure per run: after it
 * the map is fixed (localisation) or, with localise_after_closure = 0, the filter maps on; either way
 * recording goes on and the whole record is solved again once per lap, until the record is full. */
#include <string.h>

#include "cs_be.h"
#include "cs_filter.h"
#include "cs_grid.h"
#include "cs_math.h"
#include "cs_motion.h"

#define SEARCH_EVERY_KF 5u
/* A car at rest this long with keyframes not yet searched is searched at once (an autocross ends
 * standing a few metres past the line: the next keyframe, and with it the search, would never come). */
#define SEARCH_AT_REST_US 1000000

void cs_be_init(cs_slam_t *slam, cs_pose_t start) {
    cs_be_t *be = &slam->be;
    memset(&be->status, 0, sizeof be->status);
    be->status.mode = CS_MODE_MAPPING;
    be->n_kf = 1;
    be->n_obs = 0;
    be->n_lm = 0;
    memset(&be->kf[0], 0, sizeof be->kf[0]);
    be->start = start;
    be->kf[0].fe_pose = start;
    be->kf[0].pose = start;
    cs_motion_identity(&be->kf[0].odo);
    for (uint32_t i = 0; i < CS_MAX_LANDMARKS; i++) {
        be->lm_of_slot[i] = CS_SLOT_NONE;
        be->id_of_slot[i] = 0;
    }
    cs_motion_identity(&be->pending);
    be->recording = slam->params.be_enabled != 0;
    be->close_countdown = SEARCH_EVERY_KF;
    be->phase = CS_BE_IDLE;
    for (uint32_t i = 0; i < CS_BE_CAL_N; i++) {
        be->calib[i] = 0.0;
    }
    be->merge_rounds = 0;
    be->merged_n = 0;
    be->lap_travel_m = 0.0;
    be->next_solve_travel_m = 0.0;
    be->jumped = false;
    be->jump_kf = 0;
    be->jump_rot_rad = be->jump_tx_m = be->jump_ty_m = 0.0;
    be->status.keyframes = 1;
}

static void merge_pair(cs_be_t *be, uint32_t a, uint32_t b) {
    a = cs_be_root(be, a);
    b = cs_be_root(be, b);
    if (a == b) {
        return;
    }
    uint32_t keep = a < b ? a : b, gone = a < b ? b : a; /* the earlier cone stays */
    be->lm[gone].merged_into = keep;
    for (uint32_t t = 0; t < 4; t++) {
        uint32_t v = (uint32_t)be->lm[keep].votes[t] + be->lm[gone].votes[t];
        be->lm[keep].votes[t] = (uint16_t)(v > UINT16_MAX ? UINT16_MAX : v);
    }
}

/* The initial guess: the closure's correction spread over the lap in proportion to the driving
 * between the stored cones' first sighting and the start of the local map. Returns the lap's length. */
static double spread_correction(cs_be_t *be, double rot_rad, double tx_m, double ty_m, uint32_t k0) {
    double ta = 0.0;
    uint32_t n = 0;
    for (uint32_t i = 0; i < CS_BE_CLOSE_LOCAL; i++) {
        if (be->pair_stored[i] != CS_SLOT_NONE) {
            ta += be->kf[be->lm[be->pair_stored[i]].first_kf].travel_m;
            n++;
        }
    }
    ta = n > 0 ? ta / n : 0.0;
    double tb = be->kf[k0].travel_m;
    cs_pose_t pivot = be->kf[be->n_kf - 1].fe_pose;
    for (uint32_t k = 0; k < be->n_kf; k++) {
        double f = tb > ta ? (be->kf[k].travel_m - ta) / (tb - ta) : 1.0;
        f = f < 0.0 ? 0.0 : (f > 1.0 ? 1.0 : f);
        double s, c;
        cs_sincos(f * rot_rad, &s, &c);
        cs_pose_t *x = &be->kf[k].pose;
        double ax = x->x_m - pivot.x_m, ay = x->y_m - pivot.y_m;
        x->x_m = pivot.x_m + c * ax - s * ay + f * tx_m;
        x->y_m = pivot.y_m + s * ax + c * ay + f * ty_m;
        x->yaw_rad = cs_wrap_pi(x->yaw_rad + f * rot_rad);
    }
    return be->kf[be->n_kf - 1].travel_m - ta; /* the lap: from the stored cones' sighting to here */
}

/* Each cone starts at the mean of its observations from the corrected keyframes. */
static void seed_cones(cs_be_t *be) {
    for (uint32_t i = 0; i < be->n_lm; i++) {
        be->lm[i].x_m = be->lm[i].y_m = 0.0;
        be->lm[i].info[0] = 0.0; /* count, for now */
    }
    for (uint32_t o = 0; o < be->n_obs; o++) {
        const cs_be_obs_t *z = &be->obs[o];
        cs_be_lm_t *m = &be->lm[cs_be_root(be, z->lm)];
        double wx, wy;
        cs_be_obs_world(be, z, &wx, &wy);
        m->x_m += wx;
        m->y_m += wy;
        m->info[0] += 1.0;
    }
    for (uint32_t i = 0; i < be->n_lm; i++) {
        if (be->lm[i].info[0] > 0.0) {
            be->lm[i].x_m /= be->lm[i].info[0];
            be->lm[i].y_m /= be->lm[i].info[0];
        }
        be->lm[i].info[0] = 0.0;
    }
}

void cs_be_heading_fix(cs_slam_t *slam) {
    cs_be_t *be = &slam->be;
    const cs_params_t *p = &slam->params;
    double b_t = slam->calib.x[CS_CAL_GYRO_BIAS], v_t = slam->calib.P[CS_CAL_GYRO_BIAS][CS_CAL_GYRO_BIAS];
    double q = p->gyro_bias_walk_radps * p->gyro_bias_walk_radps;
    cs_time_us_t t_end = be->kf[be->n_kf - 1].stamp_us;
    for (uint32_t k = 1; k < be->n_kf; k++) {
        const cs_motion_t *z = &be->kf[k].odo;
        double fix = 0.0;
        if (p->be_heading_fix && z->gyro_bias_dt_s > 0.0 && z->gyro_bias_var_int_rad2ps > 0.0) {
            double b_k = z->gyro_bias_int_rad / z->gyro_bias_dt_s,
                   v_k = z->gyro_bias_var_int_rad2ps / z->gyro_bias_dt_s;
            double v_back = v_t + q * ((double)(t_end - be->kf[k].stamp_us) * 1e-6 + 0.5 * z->dt_s);
            double b_s = (b_k * v_back + b_t * v_k) / (v_k + v_back);
            fix = (b_k - b_s) * z->gyro_bias_dt_s;
        }
        be->kf[k].dyaw_fix_rad = fix;
    }
}

static void start_solve(cs_slam_t *slam, double rot_rad, double tx_m, double ty_m) {
    cs_be_t *be = &slam->be;
    const cs_params_t *p = &slam->params;
    cs_be_heading_fix(slam);
    uint32_t last = be->n_kf - 1, k0 = last;
    while (k0 > 0 && be->kf[k0 - 1].travel_m >= be->kf[last].travel_m - p->closure_local_travel_m) {
        k0--;
    }
    be->lap_travel_m = spread_correction(be, rot_rad, tx_m, ty_m, k0);
    for (uint32_t i = 0; i < CS_BE_CLOSE_LOCAL; i++) {
        if (be->pair_local[i] != CS_SLOT_NONE && be->pair_stored[i] != CS_SLOT_NONE) {
            merge_pair(be, be->pair_local[i], be->pair_stored[i]);
        }
    }
    seed_cones(be);
    be->status.mode = CS_MODE_CLOSING;
    be->status.slices = 0;
    be->status.iterations = 0;
    be->merge_rounds = 0;
    be->phase = CS_BE_PREPARE;
}

static uint8_t clamp_u8(uint32_t v) {
    return (uint8_t)(v > 255u ? 255u : v);
}

/* The corrected map: every solved cone seen at least lm_confirm_obs times. */
static uint32_t corrected_map(cs_slam_t *slam) {
    cs_be_t *be = &slam->be;
    const double floor_m2 = 0.02 * 0.02;
    uint32_t n = 0;
    for (uint32_t v = be->node_kf_n; v < be->n_nodes; v++) {
        uint32_t i = be->node_lm[v - be->node_kf_n];
        cs_be_lm_t *m = &be->lm[i];
        uint32_t total = m->n_total;
        double det = m->info[0] * m->info[2] - m->info[1] * m->info[1];
        if (m->merged_into != CS_SLOT_NONE || total < slam->params.lm_confirm_obs || !(det > 0.0)) {
            continue;
        }
        be->out_lm[n] = i;
        cs_map_lm_t *out = &be->out[n++];
        memset(out, 0, sizeof *out);
        out->slot = m->fe_id % (uint32_t)CS_MAX_LANDMARKS;
        out->gen = m->fe_id / (uint32_t)CS_MAX_LANDMARKS;
        out->lm.mx_m = m->x_m;
        out->lm.my_m = m->y_m;
        out->lm.pxx_m2 = m->info[2] / det + floor_m2;
        out->lm.pxy_m2 = -m->info[1] / det;
        out->lm.pyy_m2 = m->info[0] / det + floor_m2;
        out->lm.n_obs = (uint16_t)(total > UINT16_MAX ? UINT16_MAX : total);
        out->lm.flags = CS_LM_ACTIVE | CS_LM_CONFIRMED;
        for (uint32_t t = 0; t < 4; t++) {
            out->lm.votes[t] = clamp_u8(m->votes[t]);
        }
    }
    return n;
}

/* After adoption each record cone's landmark may live in a fresh slot: find it (the filter holds it at
 * exactly the position handed over) and tie the slot back to the record cone, so that what the
 * filter associates from now on is recorded against the same cone. */
static void relink(cs_slam_t *slam, uint32_t n) {
    cs_be_t *be = &slam->be;
    for (uint32_t v = be->node_kf_n; v < be->n_nodes; v++) {
        uint32_t i = be->node_lm[v - be->node_kf_n];
        if (be->lm[i].merged_into == CS_SLOT_NONE) {
            be->lm[i].fe_id = UINT32_MAX; /* not adopted: no landmark of the filter is this cone */
        }
    }
    for (uint32_t i = 0; i < n; i++) {
        const cs_map_lm_t *m = &be->out[i];
        uint32_t cand[CS_MAX_CANDIDATES];
        bool overflow;
        uint32_t nc = cs_grid_query(cs_filter_grid(slam), m->lm.mx_m, m->lm.my_m, 0.01, cand, CS_MAX_CANDIDATES,
                                    &overflow);
        for (uint32_t c = 0; c < nc; c++) {
            cs_landmark_t fe;
            if (cs_filter_landmark(slam, cand[c], &fe) && fe.x_m == m->lm.mx_m && fe.y_m == m->lm.my_m) {
                uint32_t r = be->out_lm[i];
                be->lm[r].fe_id = fe.id;
                be->lm_of_slot[cand[c]] = r;
                be->id_of_slot[cand[c]] = fe.id;
                break;
            }
        }
    }
}

/* Keyframes and cones recorded while the solve ran are in the frame the filter had then: move them by
 * the correction the last solved keyframe got, so the next solve starts from a consistent guess. */
/* A point moved from the filter's frame at keyframe `last` onto the solution there. */
static void reanchor(const cs_be_kf_t *last, double *x_m, double *y_m) {
    double s0, c0, s1, c1;
    cs_sincos(last->fe_pose.yaw_rad, &s0, &c0);
    cs_sincos(last->pose.yaw_rad, &s1, &c1);
    double lx = c0 * (*x_m - last->fe_pose.x_m) + s0 * (*y_m - last->fe_pose.y_m);
    double ly = -s0 * (*x_m - last->fe_pose.x_m) + c0 * (*y_m - last->fe_pose.y_m);
    *x_m = last->pose.x_m + c1 * lx - s1 * ly;
    *y_m = last->pose.y_m + s1 * lx + c1 * ly;
}

/* A point or pose of the filter's frame after the closure's jump taken back to the frame before it
 * (the one the solve's keyframes were recorded in). */
static void unjump_point(const cs_be_t *be, double *x_m, double *y_m) {
    double s, c;
    cs_sincos(be->jump_rot_rad, &s, &c);
    double dx = *x_m - be->jump_tx_m, dy = *y_m - be->jump_ty_m;
    *x_m = c * dx + s * dy;
    *y_m = -s * dx + c * dy;
}

/* The jump came after keyframe k was recorded: what was recorded after it is in the moved frame. */
static bool jumped_since(const cs_be_t *be, const cs_be_kf_t *k) {
    return be->jumped && (uint32_t)(k - be->kf) < be->jump_kf;
}

static void unjump_pose(const cs_be_t *be, cs_pose_t *x) {
    unjump_point(be, &x->x_m, &x->y_m);
    x->yaw_rad = cs_wrap_pi(x->yaw_rad - be->jump_rot_rad);
}

static void carry_unsolved(cs_be_t *be, const cs_be_kf_t *last) {
    double dyaw = cs_wrap_pi(last->pose.yaw_rad - last->fe_pose.yaw_rad);
    for (uint32_t k = be->s_kf; k < be->n_kf; k++) {
        cs_pose_t *x = &be->kf[k].pose;
        if (jumped_since(be, last) && k >= be->jump_kf) {
            unjump_pose(be, x);
        }
        reanchor(last, &x->x_m, &x->y_m);
        x->yaw_rad = cs_wrap_pi(x->yaw_rad + dyaw);
    }
    for (uint32_t i = be->s_lm; i < be->n_lm; i++) {
        if (jumped_since(be, last) && be->lm[i].first_kf >= be->jump_kf) {
            unjump_point(be, &be->lm[i].x_m, &be->lm[i].y_m);
        }
        reanchor(last, &be->lm[i].x_m, &be->lm[i].y_m);
    }
}

static void adopt(cs_slam_t *slam, cs_time_us_t stamp_us) {
    cs_be_t *be = &slam->be;
    uint32_t n = corrected_map(slam);
    /* The pose: the solved last keyframe, moved on by what the filter drove since it. */
    const cs_be_kf_t *k = &be->kf[be->s_kf - 1];
    cs_pose_t now = cs_filter_map_pose(slam);
    if (jumped_since(be, k)) {
        unjump_pose(be, &now);
    }
    double s, c;
    cs_sincos(k->fe_pose.yaw_rad, &s, &c);
    cs_motion_t d;
    cs_motion_identity(&d);
    d.dx_m = c * (now.x_m - k->fe_pose.x_m) + s * (now.y_m - k->fe_pose.y_m);
    d.dy_m = -s * (now.x_m - k->fe_pose.x_m) + c * (now.y_m - k->fe_pose.y_m);
    d.dyaw_rad = cs_wrap_pi(now.yaw_rad - k->fe_pose.yaw_rad);
    cs_pose_estimate_t est = slam->estimate;
    est.pose = cs_pose_apply(k->pose, &d);
    carry_unsolved(be, k);
    /* The filter is re-anchored on the solution: its frame is the solution's from now on. */
    for (uint32_t i = 0; i < be->n_kf; i++) {
        be->kf[i].fe_pose = be->kf[i].pose;
    }
    bool fix = slam->params.localise_after_closure != 0;
    if (slam->algorithm == CS_ALGO_EKF) {
        cs_ekf_adopt(slam, &est, be->out, n, fix);
    } else {
        cs_fs_adopt(slam, &est, be->out, n, fix);
    }
    relink(slam, n);
    be->jumped = false;
    be->status.mode = fix ? CS_MODE_LOCALISING : CS_MODE_MAPPING;
    be->status.adopted_stamp_us = stamp_us;
    be->status.adoptions++;
    be->next_solve_travel_m = be->kf[be->n_kf - 1].travel_m + slam->params.be_resolve_travel_m;
    be->phase = CS_BE_IDLE;
}

/* A re-solve over everything recorded so far, once per lap after the closure: each lap's detections
 * of the fixed map sharpen it. */
static void start_resolve(cs_slam_t *slam) {
    cs_be_t *be = &slam->be;
    cs_be_heading_fix(slam);
    be->merge_rounds = 0;
    be->status.iterations = 0;
    be->status.slices = 0;
    be->phase = CS_BE_PREPARE;
}

/* Slices of the per-frame size a finish may take: a 1000-cone lap's solve takes ~600, a re-solve fewer. */
#define FINISH_MAX_SLICES 100000u

/* The closure's correction (about the last keyframe: q = pivot + R(rot) (p - pivot) + t) applied to the
 * filter's pose at once, so that the next lap's detections meet the cones mapped at its start while the
 * solve runs, instead of founding them again from the drifted pose. */
static void jump(cs_slam_t *slam, double rot_rad, double tx_m, double ty_m) {
    cs_be_t *be = &slam->be;
    if (!slam->params.be_closure_jump || (rot_rad == 0.0 && tx_m == 0.0 && ty_m == 0.0)) {
        return;
    }
    const cs_pose_t *pivot = &be->kf[be->n_kf - 1].fe_pose;
    double s, c;
    cs_sincos(rot_rad, &s, &c);
    be->jump_rot_rad = rot_rad;
    be->jump_tx_m = pivot->x_m + tx_m - (c * pivot->x_m - s * pivot->y_m);
    be->jump_ty_m = pivot->y_m + ty_m - (s * pivot->x_m + c * pivot->y_m);
    be->jump_kf = be->n_kf;
    be->jumped = true;
    cs_filter_move_pose(slam, be->jump_rot_rad, be->jump_tx_m, be->jump_ty_m);
}

/* The closure search as this frame's work; an accepted closure's solve starts with the next frame. */
static void search(cs_slam_t *slam) {
    cs_be_t *be = &slam->be;
    be->close_countdown = SEARCH_EVERY_KF - 1u;
    double rot, tx, ty;
    if (cs_be_closure_search(slam, &rot, &tx, &ty)) {
        jump(slam, rot, tx, ty);
        start_solve(slam, rot, tx, ty);
    }
}

/* Keyframes were recorded since the last search and no closure is accepted yet. */
static bool search_pending(const cs_be_t *be) {
    return be->status.closures_accepted == 0 && be->phase == CS_BE_IDLE && be->close_countdown < SEARCH_EVERY_KF - 1u;
}

void cs_be_finish(cs_slam_t *slam, cs_time_us_t stamp_us) {
    cs_be_t *be = &slam->be;
    if (!slam->params.be_enabled) {
        return;
    }
    if (search_pending(be)) {
        search(slam); /* end of input: the car is at rest for good */
    }
    for (uint32_t n = 0; n < FINISH_MAX_SLICES && be->phase != CS_BE_IDLE && be->phase != CS_BE_DONE; n++) {
        (void)cs_be_solve_slice(slam);
    }
    if (be->phase == CS_BE_DONE) {
        adopt(slam, stamp_us);
    }
    be->status.solving = be->phase != CS_BE_IDLE;
}

void cs_be_frame(cs_slam_t *slam, cs_time_us_t stamp_us, const cs_motion_t *motion, const cs_obs_t *obs,
                 uint32_t n_obs) {
    cs_be_t *be = &slam->be;
    if (!slam->params.be_enabled) {
        return;
    }
    bool solving = be->phase != CS_BE_IDLE;
    bool new_kf = false;
    if (be->recording) {
        new_kf = cs_be_record(slam, stamp_us, motion, obs, n_obs);
    }
    if (!solving && new_kf) {
        double travel = be->kf[be->n_kf - 1].travel_m;
        if (be->status.closures_accepted > 0) {
            if (be->status.adoptions > 0 && travel >= be->next_solve_travel_m) {
                start_resolve(slam);
            }
        } else if (be->close_countdown > 0) {
            be->close_countdown--;
        } else {
            search(slam);
            return;
        }
    } else if (!new_kf && search_pending(be) && stamp_us - be->kf[be->n_kf - 1].stamp_us >= SEARCH_AT_REST_US) {
        search(slam);
        return;
    }
    if (be->phase != CS_BE_IDLE && be->phase != CS_BE_DONE) {
        be->status.frames_solving++;
        (void)cs_be_solve_slice(slam);
    } else if (be->phase == CS_BE_DONE) {
        adopt(slam, stamp_us); /* a frame of its own: the filter's map is rebuilt */
    }
    be->status.solving = be->phase != CS_BE_IDLE;
}
