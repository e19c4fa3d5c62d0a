/*
 * EKF SLAM: one joint Gaussian over the pose and every landmark (capacity ekf_max_landmarks), with
 * the association and life-cycle policy of cs_assoc.h. Landmark ids are slots, as in FastSLAM; a
 * slot maps to its rows of the state. The O(n^2) covariance work is in cs_ekf_shim.cpp.
 */
#include <math.h>
#include <string.h>

#include "cs_assoc.h"
#include "cs_ekf_shim.h"
#include "cs_filter.h"
#include "cs_grid.h"
#include "cs_math.h"
#include "cs_motion.h"

#define CS_EKF_REGRID_PER_FRAME 16u

static uint32_t dim_of(const cs_ekf_t *e) {
    return 3u + 2u * e->n_lm;
}

static double p_at(const cs_ekf_t *e, uint32_t r, uint32_t c) {
    return r >= c ? e->P[(size_t)r * CS_EKF_DIM + c] : e->P[(size_t)c * CS_EKF_DIM + r];
}

static uint32_t row_of(uint32_t index) {
    return 3u + 2u * index;
}

void cs_ekf_init(cs_slam_t *slam, cs_pose_t start) {
    cs_ekf_t *e = &slam->u.ekf;
    e->n_lm = 0;
    e->x[0] = start.x_m;
    e->x[1] = start.y_m;
    e->x[2] = start.yaw_rad;
    for (uint32_t r = 0; r < 3; r++) {
        for (uint32_t c = 0; c < 3; c++) {
            e->P[(size_t)r * CS_EKF_DIM + c] = 0.0;
        }
    }
    e->n_free = CS_EKF_MAX_LANDMARKS;
    for (uint32_t i = 0; i < CS_EKF_MAX_LANDMARKS; i++) {
        e->free_stack[i] = CS_EKF_MAX_LANDMARKS - 1u - i;
        e->index_of[i] = CS_SLOT_NONE;
        e->slot_of[i] = CS_SLOT_NONE;
        e->gen[i] = 0;
        e->hit_mark[i] = 0;
    }
    e->mark_counter = 0;
    e->n_visible = 0;
    e->n_tent = 0;
    cs_grid_init(&e->grid, slam->params.grid_cell_m);
}

static cs_pose_t pose_of(const cs_ekf_t *e) {
    cs_pose_t p = {e->x[0], e->x[1], e->x[2]};
    return p;
}

static void set_estimate(cs_slam_t *slam) {
    cs_ekf_t *e = &slam->u.ekf;
    slam->estimate.pose = pose_of(e);
    for (uint32_t r = 0; r < 3; r++) {
        for (uint32_t c = 0; c < 3; c++) {
            slam->estimate.cov[r][c] = p_at(e, r, c);
        }
    }
}

static void predict(cs_slam_t *slam, const cs_motion_t *mo) {
    cs_ekf_t *e = &slam->u.ekf;
    double s, c;
    cs_sincos(e->x[2], &s, &c);
    double f[9] = {1.0, 0.0, -s * mo->dx_m - c * mo->dy_m, 0.0, 1.0, c * mo->dx_m - s * mo->dy_m, 0.0, 0.0, 1.0};
    cs_pose_t np = cs_pose_apply(pose_of(e), mo);
    double q3[3][3];
    cs_motion_covariance(&slam->params, mo, np.yaw_rad, q3);
    double q[9];
    memcpy(q, q3, sizeof q);
    e->x[0] = np.x_m;
    e->x[1] = np.y_m;
    e->x[2] = np.yaw_rad;
    cs_ekf_shim_predict(e->P, dim_of(e), CS_EKF_DIM, f, q);
}

static uint32_t slot_alloc(cs_ekf_t *e) {
    if (e->n_free == 0) {
        return CS_SLOT_NONE;
    }
    return e->free_stack[--e->n_free];
}

static void remove_landmark(cs_slam_t *slam, uint32_t index) {
    cs_ekf_t *e = &slam->u.ekf;
    uint32_t slot = e->slot_of[index];
    uint32_t last = e->n_lm - 1u;
    cs_ekf_shim_remove(e->x, e->P, dim_of(e), CS_EKF_DIM, row_of(index));
    if (index != last) {
        uint32_t moved = e->slot_of[last];
        e->meta[index] = e->meta[last];
        e->slot_of[index] = moved;
        e->index_of[moved] = index;
        e->hit_mark[index] = e->hit_mark[last];
    }
    e->slot_of[last] = CS_SLOT_NONE;
    e->index_of[slot] = CS_SLOT_NONE;
    e->gen[slot]++;
    e->free_stack[e->n_free++] = slot;
    cs_grid_remove(&e->grid, slot);
    e->n_lm--;
    slam->counters.landmarks_removed++;
}

static bool add_landmark(cs_slam_t *slam, const cs_obs_t *o, uint32_t mark) {
    cs_ekf_t *e = &slam->u.ekf;
    const cs_params_t *p = &slam->params;
    if (e->n_lm >= p->ekf_max_landmarks) {
        slam->counters.landmark_capacity_overflow++;
        return false;
    }
    uint32_t slot = slot_alloc(e);
    if (slot == CS_SLOT_NONE) {
        slam->counters.landmark_capacity_overflow++;
        return false;
    }
    cs_pose_t pose = pose_of(e);
    double s, c;
    cs_sincos(pose.yaw_rad + o->bearing_rad, &s, &c);
    double r = o->range_m;
    double m[2] = {pose.x_m + r * c, pose.y_m + r * s};
    double gx[6] = {1.0, 0.0, -r * s, 0.0, 1.0, r * c};
    double gz[4] = {c, -r * s, s, r * c};
    double rn[2][2];
    cs_obs_noise(p, r, rn);
    double rr[4] = {rn[0][0], rn[0][1], rn[1][0], rn[1][1]};
    uint32_t index = e->n_lm;
    cs_ekf_shim_augment(e->x, e->P, dim_of(e), CS_EKF_DIM, gx, gz, rr, m, e->work);
    e->n_lm++;
    e->slot_of[index] = slot;
    e->index_of[slot] = index;
    double cov[2][2] = {{p_at(e, row_of(index), row_of(index)), p_at(e, row_of(index) + 1, row_of(index))},
                        {p_at(e, row_of(index) + 1, row_of(index)), p_at(e, row_of(index) + 1, row_of(index) + 1)}};
    cs_lm_found(p, &e->meta[index], m[0], m[1], cov, o->tag);
    e->hit_mark[index] = mark;
    cs_grid_insert(&e->grid, slot, m[0], m[1]);
    return true; /* counted as created when it was founded (tentative_found) */
}

/* Predicted observation of landmark index from the current state, with Jacobians and S. */
static bool observe(const cs_slam_t *slam, uint32_t index, const cs_obs_t *o, double nu[2], double hx[6],
                    double hm[4], double rr[4], double s[4]) {
    const cs_ekf_t *e = &slam->u.ekf;
    cs_pose_t pose = pose_of(e);
    uint32_t row = row_of(index);
    double zr, zb, hx2[2][3], hm2[2][2], rn[2][2];
    if (!cs_obs_predict(&pose, e->x[row], e->x[row + 1], &zr, &zb, hx2, hm2)) {
        return false;
    }
    memcpy(hx, hx2, 6 * sizeof(double));
    memcpy(hm, hm2, 4 * sizeof(double));
    cs_obs_noise(&slam->params, o->range_m, rn);
    memcpy(rr, rn, 4 * sizeof(double));
    nu[0] = o->range_m - zr;
    nu[1] = cs_wrap_pi(o->bearing_rad - zb);
    cs_ekf_shim_innovation(e->P, CS_EKF_DIM, row, hx, hm, rr, s);
    return true;
}

/* ---- delayed initialisation: landmarks on probation, outside the joint state --------------------- */

/* Mahalanobis^2 between a detection placed from the filter's pose (mean, cov) and a tentative
 * landmark, plus the colour penalty. */
static double tentative_d2(const cs_params_t *p, const cs_lm_t *t, double mx, double my, double cov[2][2],
                           cs_tag_t tag) {
    double s[2][2] = {{t->pxx_m2 + cov[0][0], t->pxy_m2 + cov[0][1]}, {t->pxy_m2 + cov[1][0], t->pyy_m2 + cov[1][1]}};
    double nu[2] = {mx - t->mx_m, my - t->my_m};
    double d2;
    if (!cs_mahalanobis2(s, nu, &d2, NULL)) {
        return HUGE_VAL;
    }
    return d2 + (cs_tag_compatible(tag, cs_lm_tag(t)) ? 0.0 : p->assoc_tag_mismatch_d2);
}

static void tentative_remove(cs_ekf_t *e, uint32_t j) {
    e->n_tent--;
    e->tent[j] = e->tent[e->n_tent];
    e->tent_hit[j] = e->tent_hit[e->n_tent];
}

/* A tentative landmark seen lm_confirm_obs times enters the joint state, initialised from this
 * observation at the current pose (so its correlations with the pose are right), with its history. */
static void tentative_promote(cs_slam_t *slam, uint32_t j, const cs_obs_t *o, uint32_t mark) {
    cs_ekf_t *e = &slam->u.ekf;
    if (add_landmark(slam, o, mark)) {
        /* The mean is the probation's fused estimate (several observations); the covariance and its
         * correlations stay those of the latest observation alone: larger than the truth, so the
         * landmark starts conservative rather than overconfident. */
        uint32_t index = e->n_lm - 1, row = row_of(index);
        e->x[row] = e->tent[j].mx_m;
        e->x[row + 1] = e->tent[j].my_m;
        cs_grid_move(&e->grid, e->slot_of[index], e->x[row], e->x[row + 1]);
        cs_lm_t *m = &e->meta[index];
        m->n_obs = e->tent[j].n_obs;
        memcpy(m->votes, e->tent[j].votes, sizeof m->votes);
        m->flags |= CS_LM_CONFIRMED;
    }
    tentative_remove(e, j);
}

/* A detection far from every landmark, joint or tentative, founds a tentative one (or, when one
 * observation confirms, a joint one at once). A full buffer is counted as a capacity overflow. */
static void tentative_found(cs_slam_t *slam, const cs_obs_t *o, double mx, double my, double cov[2][2],
                            uint32_t mark) {
    cs_ekf_t *e = &slam->u.ekf;
    const cs_params_t *p = &slam->params;
    if (p->lm_confirm_obs <= 1) {
        if (add_landmark(slam, o, mark)) {
            slam->counters.landmarks_created++;
        }
        return;
    }
    if (e->n_tent >= CS_EKF_MAX_TENTATIVE) {
        slam->counters.landmark_capacity_overflow++;
        return;
    }
    uint32_t j = e->n_tent++;
    memset(&e->tent[j], 0, sizeof e->tent[j]);
    cs_lm_found(p, &e->tent[j], mx, my, cov, o->tag);
    e->tent_hit[j] = mark;
    slam->counters.landmarks_created++;
}

/* Detections no joint landmark explains: each updates its nearest tentative landmark (one to one,
 * best first), founds a new one when far from all, or is ignored in between. */
static void tentative_observe(cs_slam_t *slam, const cs_obs_t *obs, uint32_t n_obs, uint32_t mark) {
    cs_ekf_t *e = &slam->u.ekf;
    const cs_params_t *p = &slam->params;
    const cs_assoc_scratch_t *sc = &e->scratch;
    cs_pose_t pose = pose_of(e);
    uint32_t order[CS_MAX_CONES_PER_FRAME], best[CS_MAX_CONES_PER_FRAME], n = 0;
    double best_d2[CS_MAX_CONES_PER_FRAME];
    double mx[CS_MAX_CONES_PER_FRAME], my[CS_MAX_CONES_PER_FRAME], cov[CS_MAX_CONES_PER_FRAME][2][2];
    for (uint32_t k = 0; k < n_obs; k++) {
        if (sc->fate[k] != CS_OBS_NEW) {
            continue;
        }
        cs_lm_from_obs(p, &pose, &obs[k], &mx[k], &my[k], cov[k]);
        best[k] = CS_SLOT_NONE;
        best_d2[k] = HUGE_VAL;
        for (uint32_t j = 0; j < e->n_tent; j++) {
            double d2 = tentative_d2(p, &e->tent[j], mx[k], my[k], cov[k], obs[k].tag);
            if (d2 < best_d2[k]) {
                best_d2[k] = d2;
                best[k] = j;
            }
        }
        /* insertion by best d2: the most certain matches claim their landmark first */
        uint32_t i = n++;
        while (i > 0 && best_d2[order[i - 1]] > best_d2[k]) {
            order[i] = order[i - 1];
            i--;
        }
        order[i] = k;
    }
    uint32_t n_old = e->n_tent;
    uint32_t hit_by[CS_EKF_MAX_TENTATIVE];
    for (uint32_t j = 0; j < n_old; j++) {
        hit_by[j] = CS_SLOT_NONE;
    }
    for (uint32_t i = 0; i < n; i++) {
        uint32_t k = order[i], j = best[k];
        if (best_d2[k] < p->assoc_gate_chi2 && j < n_old && hit_by[j] == CS_SLOT_NONE) {
            if (cs_lm_update(p, &pose, &obs[k], &e->tent[j])) {
                cs_lm_hit(p, &e->tent[j], obs[k].tag);
            } else {
                slam->counters.numeric_failures++;
            }
            e->tent_hit[j] = mark;
            hit_by[j] = k;
            slam->counters.associations++;
        } else if (best_d2[k] >= p->new_landmark_chi2) {
            tentative_found(slam, &obs[k], mx[k], my[k], cov[k], mark);
        } else {
            slam->counters.ambiguous_ignored++;
        }
    }
    /* Promote after matching (best[] indexes the old entries), from the highest index down: a removal
     * moves the last entry, which is either a new one (one observation) or one already visited. */
    for (uint32_t j = n_old; j-- > 0;) {
        if (hit_by[j] != CS_SLOT_NONE && e->tent[j].n_obs >= p->lm_confirm_obs) {
            tentative_promote(slam, j, &obs[hit_by[j]], mark);
        }
    }
}

/* Tentative landmarks that should have been seen and were not: lm_tentative_max_misses removes one. */
static void tentative_misses(cs_slam_t *slam, const cs_vis_t *vis, uint32_t mark) {
    cs_ekf_t *e = &slam->u.ekf;
    for (uint32_t j = e->n_tent; j-- > 0;) {
        if (e->tent_hit[j] == mark || !cs_vis_test(vis, e->tent[j].mx_m, e->tent[j].my_m)) {
            continue;
        }
        if (cs_lm_missed(&slam->params, &e->tent[j])) {
            tentative_remove(e, j);
            slam->counters.landmarks_removed++;
        }
    }
}

void cs_ekf_update(cs_slam_t *slam, const cs_motion_t *motion, const cs_obs_t *obs, uint32_t n_obs) {
    cs_ekf_t *e = &slam->u.ekf;
    const cs_params_t *p = &slam->params;
    cs_assoc_scratch_t *sc = &e->scratch;
    predict(slam, motion);

    cs_pose_t pose = pose_of(e);
    double sn, cn;
    cs_sincos(pose.yaw_rad, &sn, &cn);
    bool overflow;
    uint32_t n_pairs = 0;
    double var_xy = p_at(e, 0, 0) + p_at(e, 1, 1), var_yaw = p_at(e, 2, 2);
    for (uint32_t k = 0; k < n_obs; k++) {
        double wx = pose.x_m + cn * obs[k].x_m - sn * obs[k].y_m;
        double wy = pose.y_m + sn * obs[k].x_m + cn * obs[k].y_m;
        e->n_cand[k] =
            cs_grid_query(&e->grid, wx, wy, cs_assoc_search_radius_m(p, obs[k].range_m, var_xy, var_yaw),
                          e->cand[k], CS_MAX_CANDIDATES, &overflow);
        sc->min_d2[k] = HUGE_VAL;
        for (uint32_t c = 0; c < e->n_cand[k]; c++) {
            uint32_t slot = e->cand[k][c];
            uint32_t index = e->index_of[slot];
            if (index == CS_SLOT_NONE) {
                continue;
            }
            double tag_d2 =
                cs_tag_compatible(obs[k].tag, cs_lm_tag(&e->meta[index])) ? 0.0 : p->assoc_tag_mismatch_d2;
            double nu[2], hx[6], hm[4], rr[4], s[4], d2;
            if (!observe(slam, index, &obs[k], nu, hx, hm, rr, s)) {
                continue;
            }
            double s2[2][2] = {{s[0], s[1]}, {s[2], s[3]}};
            if (!cs_mahalanobis2(s2, nu, &d2, NULL)) {
                continue;
            }
            if (d2 < sc->min_d2[k]) {
                sc->min_d2[k] = d2;
            }
            d2 += tag_d2;
            if (d2 < p->new_landmark_chi2) {
                sc->pairs[n_pairs].obs = k;
                sc->pairs[n_pairs].slot = slot;
                sc->pairs[n_pairs].d2 = d2;
                n_pairs++;
            }
        }
    }
    e->n_visible = cs_grid_query(&e->grid, pose.x_m, pose.y_m,
                                 p->obs_max_range_m * p->lm_visible_margin + p->assoc_search_radius_m, e->visible,
                                 CS_MAX_VISIBLE, &overflow);
    cs_assoc_solve(p, obs, sc->pairs, n_pairs, n_obs, sc->min_d2, sc->assign, sc->fate);

    if (++e->mark_counter == 0) {
        for (uint32_t i = 0; i < CS_EKF_MAX_LANDMARKS; i++) {
            e->hit_mark[i] = 0;
        }
        e->mark_counter = 1;
    }
    uint32_t mark = e->mark_counter;
    /* A landmark an ambiguous observation may have seen is not missed. */
    for (uint32_t i = 0; i < n_pairs; i++) {
        uint32_t index = e->index_of[sc->pairs[i].slot];
        if (sc->fate[sc->pairs[i].obs] == CS_OBS_AMBIGUOUS && index != CS_SLOT_NONE) {
            e->hit_mark[index] = mark;
        }
    }
    /* Sequential updates: each observation is linearised at the state the previous one left. */
    for (uint32_t k = 0; k < n_obs; k++) {
        if (sc->fate[k] != CS_OBS_MATCHED) {
            continue;
        }
        uint32_t index = e->index_of[sc->assign[k]];
        double nu[2], hx[6], hm[4], rr[4], s[4];
        if (index == CS_SLOT_NONE || !observe(slam, index, &obs[k], nu, hx, hm, rr, s) ||
            cs_ekf_shim_update(e->x, e->P, dim_of(e), CS_EKF_DIM, row_of(index), hx, hm, rr, nu, e->work) != 0) {
            slam->counters.numeric_failures++;
            continue;
        }
        e->x[2] = cs_wrap_pi(e->x[2]);
        cs_lm_hit(p, &e->meta[index], obs[k].tag);
        e->hit_mark[index] = mark;
        slam->counters.associations++;
    }
    for (uint32_t k = 0; k < n_obs; k++) {
        if (sc->fate[k] == CS_OBS_AMBIGUOUS) {
            slam->counters.ambiguous_ignored++;
        }
    }
    tentative_observe(slam, obs, n_obs, mark);

    /* Life-cycle misses. Removal moves the last landmark into the freed rows, so look slots up. */
    pose = pose_of(e);
    cs_vis_t vis;
    cs_vis_init(p, &pose, &vis);
    tentative_misses(slam, &vis, mark);
    for (uint32_t v = 0; v < e->n_visible; v++) {
        uint32_t index = e->index_of[e->visible[v]];
        if (index == CS_SLOT_NONE || e->hit_mark[index] == mark) {
            continue;
        }
        uint32_t row = row_of(index);
        if (!cs_vis_test(&vis, e->x[row], e->x[row + 1])) {
            continue;
        }
        if (cs_lm_missed(p, &e->meta[index])) {
            remove_landmark(slam, index);
        }
    }

    /* Keep the grid near the estimates: observed landmarks now, and a few others each frame (a
     * correction moves landmarks that were not observed, too). */
    for (uint32_t k = 0; k < n_obs; k++) {
        if (sc->fate[k] == CS_OBS_MATCHED) {
            uint32_t index = e->index_of[sc->assign[k]];
            if (index != CS_SLOT_NONE) {
                cs_grid_move(&e->grid, sc->assign[k], e->x[row_of(index)], e->x[row_of(index) + 1]);
            }
        }
    }
    for (uint32_t k = 0; k < CS_EKF_REGRID_PER_FRAME && e->n_lm > 0; k++) {
        uint32_t index = (mark * CS_EKF_REGRID_PER_FRAME + k) % e->n_lm;
        cs_grid_move(&e->grid, e->slot_of[index], e->x[row_of(index)], e->x[row_of(index) + 1]);
    }
    set_estimate(slam);
}

bool cs_ekf_landmark(const cs_slam_t *slam, uint32_t slot, cs_landmark_t *out) {
    const cs_ekf_t *e = &slam->u.ekf;
    if (slot >= CS_EKF_MAX_LANDMARKS || e->index_of[slot] == CS_SLOT_NONE) {
        return false;
    }
    uint32_t index = e->index_of[slot];
    uint32_t row = row_of(index);
    const cs_lm_t *m = &e->meta[index];
    out->id = slot + (uint32_t)CS_MAX_LANDMARKS * e->gen[slot];
    out->tag = cs_lm_tag(m);
    out->x_m = e->x[row];
    out->y_m = e->x[row + 1];
    out->cov_xx_m2 = p_at(e, row, row);
    out->cov_xy_m2 = p_at(e, row + 1, row);
    out->cov_yy_m2 = p_at(e, row + 1, row + 1);
    out->n_obs = m->n_obs;
    out->confirmed = (m->flags & CS_LM_CONFIRMED) != 0;
    return true;
}
