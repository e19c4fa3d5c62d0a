/*
 * EKF SLAM: one joint Gaussian over the pose and at most ekf_max_landmarks landmarks, with the
 * association and life-cycle policy of cs_assoc.h. Landmark ids are slots, as in FastSLAM, over a slot
 * space of CS_EKF_MAX_SLOTS; a joint landmark's slot maps to its rows of the state.
 *
 * Capacity beyond the joint state: when a landmark must enter a full joint state, the joint landmark
 * seen longest ago (ties: the farthest from the car) is FROZEN: it leaves the joint state with its mean
 * and 2x2 marginal covariance (its correlations are dropped), stays in the grid and in the published
 * map, and an observation of it updates the pose only, its covariance added to the measurement noise.
 * A frozen landmark observed again re-enters the joint state (evicting in turn the one seen longest
 * ago), uncorrelated with the rest, and is then updated jointly: the joint state follows the car as a
 * window over the map, so the landmarks around the car keep being refined on every lap. Landmarks
 * adopted from the back-end with fix (localisation mode) stay frozen for good.
 *
 * With CS_EKF_FEJ (off by default, see cs_config.h) every Jacobian is taken at first estimates (Huang et al. 2008): a
 * landmark's at its first mean, the pose's at the frame's prediction, so the linearised system keeps
 * the true one's unobservable directions and the filter does not grow confident about them.
 *
 * Updates are sequential, one observation at a time, most certain match first; each is re-gated at
 * the state the earlier ones left and skipped (counted ambiguous) when it no longer passes the gate.
 * The O(n^2) covariance work is in cs_ekf_shim.cpp, in Joseph form; a failed factorisation skips the
 * update and is counted in numeric_failures. Per-frame work is bounded by the joint state, the
 * frame's candidates (grid queries) and CS_MAX_VISIBLE, never by the number of frozen landmarks.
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

/* One landmark's predicted measurement for one observation: innovation, Jacobians, the noise R (for
 * a frozen landmark R + Hm Pm Hm^T) and the innovation covariance S. */
typedef struct {
    double nu[2];
    double hx[6];
    double hm[4];
    double rr[4];
    double s[4];
    uint32_t index; /* state index, CS_SLOT_NONE when frozen */
} cs_ekf_meas_t;

static uint32_t dim_of(const cs_ekf_t *e) {
    return 3u + 2u * e->n_lm;
}

static double p_at(const cs_ekf_t *e, uint32_t r, uint32_t c) {
    return r >= c ? e->P[(size_t)r * CS_EKF_DIM + c] : e->P[(size_t)c * CS_EKF_DIM + r];
}

static uint32_t row_of(uint32_t index) {
    return 3u + 2u * index;
}

static bool in_use(const cs_ekf_t *e, uint32_t slot) {
    return slot < CS_EKF_MAX_SLOTS && (e->lm[slot].flags & CS_LM_ACTIVE) != 0;
}

static void slots_clear(cs_ekf_t *e) {
    for (uint32_t i = 0; i < CS_EKF_MAX_LANDMARKS; i++) {
        e->slot_of[i] = CS_SLOT_NONE;
    }
    e->n_lm = 0;
    e->n_frozen = 0;
    e->n_tent = 0;
    e->n_visible = 0;
}

void cs_ekf_init(cs_slam_t *slam, cs_pose_t start) {
    cs_ekf_t *e = &slam->u.ekf;
    slots_clear(e);
    e->x[0] = start.x_m;
    e->x[1] = start.y_m;
    e->x[2] = start.yaw_rad;
    memcpy(e->prior_pose, e->x, sizeof e->prior_pose);
    for (uint32_t r = 0; r < 3; r++) {
        for (uint32_t c = 0; c < 3; c++) {
            e->P[(size_t)r * CS_EKF_DIM + c] = 0.0;
        }
    }
    e->n_free = CS_EKF_MAX_SLOTS;
    for (uint32_t i = 0; i < CS_EKF_MAX_SLOTS; i++) {
        e->free_stack[i] = CS_EKF_MAX_SLOTS - 1u - i;
        e->index_of[i] = CS_SLOT_NONE;
        e->gen[i] = 0;
        e->hit_mark[i] = 0;
        e->seen_frame[i] = 0;
        memset(&e->lm[i], 0, sizeof e->lm[i]);
    }
    e->mark_counter = 0;
    e->frame = 0;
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

/* A fresh frame mark (hit_mark == mark: touched in this frame); all marks are cleared on wrap-around. */
static uint32_t next_mark(cs_ekf_t *e) {
    if (++e->mark_counter == 0) {
        for (uint32_t i = 0; i < CS_EKF_MAX_SLOTS; i++) {
            e->hit_mark[i] = 0;
        }
        for (uint32_t j = 0; j < CS_EKF_MAX_TENTATIVE; j++) {
            e->tent_hit[j] = 0;
        }
        e->mark_counter = 1;
    }
    return e->mark_counter;
}

static void predict(cs_slam_t *slam, const cs_motion_t *mo) {
    cs_ekf_t *e = &slam->u.ekf;
    cs_pose_t np = cs_pose_apply(pose_of(e), mo);
#if CS_EKF_FEJ
    /* d(new position)/d(yaw) = the rotated motion = new minus old position; first estimates take both
     * positions as predicted (the old one before its frame's updates), so that consecutive Jacobians
     * agree on where the car was and the heading stays unobservable, as it is. */
    double f[9] = {1.0, 0.0, -(np.y_m - e->prior_pose[1]), 0.0, 1.0, np.x_m - e->prior_pose[0], 0.0, 0.0, 1.0};
#else
    double s, c;
    cs_sincos(e->x[2], &s, &c);
    double f[9] = {1.0, 0.0, -s * mo->dx_m - c * mo->dy_m, 0.0, 1.0, c * mo->dx_m - s * mo->dy_m, 0.0, 0.0, 1.0};
#endif
    double q3[3][3];
    cs_motion_covariance(&slam->params, mo, np.yaw_rad, q3);
    double q[9];
    memcpy(q, q3, sizeof q);
    e->x[0] = np.x_m;
    e->x[1] = np.y_m;
    e->x[2] = np.yaw_rad;
    memcpy(e->prior_pose, e->x, sizeof e->prior_pose);
    cs_ekf_shim_predict(e->P, dim_of(e), CS_EKF_DIM, f, q);
}

/* ---- slots: joint, frozen, free ---------------------------------------------------------------- */

static uint32_t slot_alloc(cs_ekf_t *e) {
    if (e->n_free == 0) {
        return CS_SLOT_NONE;
    }
    return e->free_stack[--e->n_free];
}

/* Takes landmark index out of the joint state (the last one moves into its rows). */
static void detach(cs_ekf_t *e, uint32_t index) {
    uint32_t slot = e->slot_of[index];
    uint32_t last = e->n_lm - 1u;
    cs_ekf_shim_remove(e->x, e->P, dim_of(e), CS_EKF_DIM, row_of(index));
    if (index != last) {
        uint32_t moved = e->slot_of[last];
        e->slot_of[index] = moved;
        e->index_of[moved] = index;
    }
    e->slot_of[last] = CS_SLOT_NONE;
    e->index_of[slot] = CS_SLOT_NONE;
    e->n_lm--;
}

/* Joint -> frozen: the mean and the 2x2 marginal stay, the correlations go. */
static void freeze(cs_ekf_t *e, uint32_t index) {
    uint32_t slot = e->slot_of[index], row = row_of(index);
    cs_lm_t *m = &e->lm[slot];
    m->mx_m = e->x[row];
    m->my_m = e->x[row + 1];
    m->pxx_m2 = p_at(e, row, row);
    m->pxy_m2 = p_at(e, row + 1, row);
    m->pyy_m2 = p_at(e, row + 1, row + 1);
    detach(e, index);
    e->n_frozen++;
    cs_grid_move(&e->grid, slot, m->mx_m, m->my_m);
}

/* A landmark the life-cycle removed, joint or frozen: its slot is freed and its id retired. */
static void remove_slot(cs_slam_t *slam, uint32_t slot) {
    cs_ekf_t *e = &slam->u.ekf;
    if (e->index_of[slot] != CS_SLOT_NONE) {
        detach(e, e->index_of[slot]);
    } else {
        e->n_frozen--;
    }
    e->lm[slot].flags = 0;
    e->gen[slot]++;
    e->free_stack[e->n_free++] = slot;
    cs_grid_remove(&e->grid, slot);
    slam->counters.landmarks_removed++;
}

/* Room for one more joint landmark: when the joint state is full, the landmark seen longest ago (ties:
 * the farthest from the car) is frozen. Landmarks touched in this frame are never chosen. O(n_lm). */
static bool make_room(cs_slam_t *slam, uint32_t mark) {
    cs_ekf_t *e = &slam->u.ekf;
    if (e->n_lm < slam->params.ekf_max_landmarks) {
        return true;
    }
    uint32_t best = CS_SLOT_NONE, best_age = 0;
    double best_d2 = -1.0;
    for (uint32_t i = 0; i < e->n_lm; i++) {
        uint32_t slot = e->slot_of[i], row = row_of(i);
        if (e->hit_mark[slot] == mark) {
            continue;
        }
        uint32_t age = e->frame - e->seen_frame[slot];
        double dx = e->x[row] - e->x[0], dy = e->x[row + 1] - e->x[1], d2 = dx * dx + dy * dy;
        if (best == CS_SLOT_NONE || age > best_age || (age == best_age && d2 > best_d2)) {
            best = i;
            best_age = age;
            best_d2 = d2;
        }
    }
    if (best == CS_SLOT_NONE) {
        return false;
    }
    freeze(e, best);
    return true;
}

/* A new landmark from observation o at the current pose, with its correlations. */
static bool add_landmark(cs_slam_t *slam, const cs_obs_t *o, uint32_t mark) {
    cs_ekf_t *e = &slam->u.ekf;
    const cs_params_t *p = &slam->params;
    if (e->n_free == 0 || !make_room(slam, mark)) {
        slam->counters.landmark_capacity_overflow++;
        return false;
    }
    uint32_t slot = slot_alloc(e);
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
    cs_lm_found(p, &e->lm[slot], m[0], m[1], cov, o->tag);
    e->hit_mark[slot] = mark;
    e->seen_frame[slot] = e->frame;
    e->fej_m[slot][0] = m[0];
    e->fej_m[slot][1] = m[1];
    cs_grid_insert(&e->grid, slot, m[0], m[1]);
    return true; /* counted as created when it was founded (tentative_found) */
}

/* Frozen -> joint, uncorrelated with the rest of the state (its correlations were dropped when it was
 * frozen); never for a fixed landmark. */
static bool reenter(cs_slam_t *slam, uint32_t slot, uint32_t mark) {
    cs_ekf_t *e = &slam->u.ekf;
    const cs_lm_t *m = &e->lm[slot];
    if ((m->flags & CS_LM_FIXED) || !make_room(slam, mark)) {
        return false;
    }
    double gx[6] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
    double gz[4] = {1.0, 0.0, 0.0, 1.0};
    double pm[4] = {m->pxx_m2, m->pxy_m2, m->pxy_m2, m->pyy_m2};
    double mean[2] = {m->mx_m, m->my_m};
    uint32_t index = e->n_lm;
    cs_ekf_shim_augment(e->x, e->P, dim_of(e), CS_EKF_DIM, gx, gz, pm, mean, e->work);
    e->n_lm++;
    e->slot_of[index] = slot;
    e->index_of[slot] = index;
    e->n_frozen--;
    return true;
}

/* ---- measurements ------------------------------------------------------------------------------ */

/* Predicted observation of the landmark in slot from the current state. */
static bool measure(const cs_slam_t *slam, uint32_t slot, const cs_obs_t *o, cs_ekf_meas_t *ms) {
    const cs_ekf_t *e = &slam->u.ekf;
    cs_pose_t pose = pose_of(e);
    uint32_t index = e->index_of[slot];
    const cs_lm_t *m = &e->lm[slot];
    double mx = index == CS_SLOT_NONE ? m->mx_m : e->x[row_of(index)];
    double my = index == CS_SLOT_NONE ? m->my_m : e->x[row_of(index) + 1];
    double zr, zb, hx2[2][3], hm2[2][2], rn[2][2];
    if (!cs_obs_predict(&pose, mx, my, &zr, &zb, hx2, hm2)) {
        return false;
    }
#if CS_EKF_FEJ
    /* The residual at the current estimate, the Jacobians at the first estimates (the landmark's first
     * mean, the frame's predicted pose); where those coincide (no bearing), the current ones stay. */
    cs_pose_t prior = {e->prior_pose[0], e->prior_pose[1], e->prior_pose[2]};
    double zr0, zb0;
    (void)cs_obs_predict(&prior, e->fej_m[slot][0], e->fej_m[slot][1], &zr0, &zb0, hx2, hm2);
#endif
    ms->index = index;
    memcpy(ms->hx, hx2, sizeof ms->hx);
    memcpy(ms->hm, hm2, sizeof ms->hm);
    cs_obs_noise(&slam->params, o->range_m, rn);
    ms->nu[0] = o->range_m - zr;
    ms->nu[1] = cs_wrap_pi(o->bearing_rad - zb);
    if (index != CS_SLOT_NONE) {
        memcpy(ms->rr, rn, sizeof ms->rr);
        cs_ekf_shim_innovation(e->P, CS_EKF_DIM, row_of(index), ms->hx, ms->hm, ms->rr, ms->s);
        return true;
    }
    /* Frozen: R + Hm Pm Hm^T is the noise of a pose-only measurement; S adds Hx Pxx Hx^T. */
    double pm[2][2] = {{m->pxx_m2, m->pxy_m2}, {m->pxy_m2, m->pyy_m2}};
    for (int i = 0; i < 2; i++) {
        for (int j = 0; j < 2; j++) {
            double v = rn[i][j], w = 0.0;
            for (int a = 0; a < 2; a++) {
                v += hm2[i][a] * (pm[a][0] * hm2[j][0] + pm[a][1] * hm2[j][1]);
            }
            for (int a = 0; a < 3; a++) {
                w += hx2[i][a] * (p_at(e, (uint32_t)a, 0) * hx2[j][0] + p_at(e, (uint32_t)a, 1) * hx2[j][1] +
                                  p_at(e, (uint32_t)a, 2) * hx2[j][2]);
            }
            ms->rr[2 * i + j] = v;
            ms->s[2 * i + j] = v + w;
        }
    }
    ms->rr[1] = ms->rr[2] = 0.5 * (ms->rr[1] + ms->rr[2]);
    ms->s[1] = ms->s[2] = 0.5 * (ms->s[1] + ms->s[2]);
    return true;
}

static bool meas_d2(const cs_ekf_meas_t *ms, double *d2) {
    double s2[2][2] = {{ms->s[0], ms->s[1]}, {ms->s[2], ms->s[3]}};
    return cs_mahalanobis2(s2, ms->nu, d2, NULL);
}

static double tag_penalty(const cs_params_t *p, const cs_ekf_t *e, uint32_t slot, cs_tag_t tag) {
    return cs_tag_compatible(tag, cs_lm_tag(&e->lm[slot])) ? 0.0 : p->assoc_tag_mismatch_d2;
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
        uint32_t index = e->n_lm - 1, row = row_of(index), slot = e->slot_of[index];
        e->x[row] = e->tent[j].mx_m;
        e->x[row + 1] = e->tent[j].my_m;
        e->fej_m[slot][0] = e->x[row];
        e->fej_m[slot][1] = e->x[row + 1];
        cs_grid_move(&e->grid, slot, e->x[row], e->x[row + 1]);
        cs_lm_t *m = &e->lm[slot];
        m->n_obs = e->tent[j].n_obs;
        memcpy(m->votes, e->tent[j].votes, sizeof m->votes);
        m->flags |= CS_LM_CONFIRMED;
    }
    tentative_remove(e, j);
}

/* A detection far from every landmark, joint, frozen or tentative, founds a tentative one (or, when one
 * observation confirms, a joint one at once). A full buffer is counted as a capacity overflow. */
static void tentative_found(cs_slam_t *slam, const cs_obs_t *o, double mx, double my, double cov[2][2], uint32_t mark) {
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

/* Room in the tentative buffer for n_new detections: the tentatives seen longest ago give way. A
 * tentative is removed by misses only while in view, so one the car drove past would stay for good:
 * on a long lap the buffer filled with them and new cones went unmapped. */
static void tentative_make_room(cs_slam_t *slam, uint32_t n_new, uint32_t mark) {
    cs_ekf_t *e = &slam->u.ekf;
    while (CS_EKF_MAX_TENTATIVE - e->n_tent < n_new) {
        uint32_t oldest = CS_SLOT_NONE;
        for (uint32_t j = 0; j < e->n_tent; j++) {
            if (e->tent_hit[j] != mark && (oldest == CS_SLOT_NONE || e->tent_hit[j] < e->tent_hit[oldest])) {
                oldest = j;
            }
        }
        if (oldest == CS_SLOT_NONE) {
            return; /* all seen in this frame: the founding overflows, counted there */
        }
        tentative_remove(e, oldest);
        slam->counters.landmarks_removed++;
    }
}

/* Detections no mapped landmark explains: each updates its nearest tentative landmark (one to one,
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
    uint32_t n_old = e->n_tent, found[CS_MAX_CONES_PER_FRAME], n_found = 0;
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
        } else if (best_d2[k] >= p->new_landmark_chi2 && (e->n_tent < CS_EKF_MAX_TENTATIVE || p->lm_confirm_obs <= 1)) {
            tentative_found(slam, &obs[k], mx[k], my[k], cov[k], mark);
        } else if (best_d2[k] >= p->new_landmark_chi2) {
            found[n_found++] = k; /* founded once the buffer has room */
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
    tentative_make_room(slam, n_found, mark);
    for (uint32_t i = 0; i < n_found; i++) {
        uint32_t k = found[i];
        tentative_found(slam, &obs[k], mx[k], my[k], cov[k], mark);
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

/* ---- one frame --------------------------------------------------------------------------------- */

/* Candidates of every observation (joint and frozen landmarks, through the grid) and their gated
 * pairs; also the visible set for the life-cycle. Returns the number of pairs. */
static uint32_t build_pairs(cs_slam_t *slam, const cs_obs_t *obs, uint32_t n_obs) {
    cs_ekf_t *e = &slam->u.ekf;
    const cs_params_t *p = &slam->params;
    cs_assoc_scratch_t *sc = &e->scratch;
    cs_pose_t pose = pose_of(e);
    double sn, cn;
    cs_sincos(pose.yaw_rad, &sn, &cn);
    uint32_t n_pairs = 0;
    double var_xy = p_at(e, 0, 0) + p_at(e, 1, 1), var_yaw = p_at(e, 2, 2);
    for (uint32_t k = 0; k < n_obs; k++) {
        e->n_cand[k] = cs_assoc_candidates(p, &e->grid, &pose, sn, cn, &obs[k], var_xy, var_yaw, e->cand[k],
                                           &slam->counters);
        sc->min_d2[k] = HUGE_VAL;
        for (uint32_t c = 0; c < e->n_cand[k]; c++) {
            uint32_t slot = e->cand[k][c];
            cs_ekf_meas_t ms;
            double d2;
            if (!in_use(e, slot) || !measure(slam, slot, &obs[k], &ms) || !meas_d2(&ms, &d2)) {
                continue;
            }
            if (d2 < sc->min_d2[k]) {
                sc->min_d2[k] = d2;
            }
            d2 += tag_penalty(p, e, slot, obs[k].tag);
            if (d2 < p->new_landmark_chi2) {
                sc->pairs[n_pairs].obs = k;
                sc->pairs[n_pairs].slot = slot;
                sc->pairs[n_pairs].d2 = d2;
                n_pairs++;
            }
        }
    }
    e->n_visible = cs_assoc_visible(p, &e->grid, &pose, e->visible, &slam->counters);
    return n_pairs;
}

/* One matched observation, at the state the earlier ones left: re-gated, then a joint update (a frozen
 * landmark re-enters first when it may) or a pose-only one (frozen, fixed or no room). */
static void apply_match(cs_slam_t *slam, const cs_obs_t *o, uint32_t slot, uint32_t mark) {
    cs_ekf_t *e = &slam->u.ekf;
    const cs_params_t *p = &slam->params;
    cs_ekf_meas_t ms;
    double d2;
    if (!measure(slam, slot, o, &ms) || !meas_d2(&ms, &d2)) {
        slam->counters.numeric_failures++;
        return;
    }
    if (d2 + tag_penalty(p, e, slot, o->tag) >= p->assoc_gate_chi2) {
        slam->counters.ambiguous_ignored++; /* an earlier update moved the state away from it */
        return;
    }
    if (ms.index == CS_SLOT_NONE && reenter(slam, slot, mark) && !measure(slam, slot, o, &ms)) {
        slam->counters.numeric_failures++;
        return;
    }
    int st = ms.index != CS_SLOT_NONE
                 ? cs_ekf_shim_update(e->x, e->P, dim_of(e), CS_EKF_DIM, row_of(ms.index), ms.hx, ms.hm, ms.rr, ms.nu,
                                      e->work)
                 : cs_ekf_shim_update_pose(e->x, e->P, dim_of(e), CS_EKF_DIM, ms.hx, ms.rr, ms.nu, e->work);
    if (st != 0) {
        slam->counters.numeric_failures++;
        return;
    }
    e->x[2] = cs_wrap_pi(e->x[2]);
    cs_lm_t *m = &e->lm[slot];
    if (m->flags & CS_LM_FIXED) {
        m->misses = 0; /* the adopted map stays as it was adopted: position, count and colour */
    } else {
        cs_lm_hit(p, m, o->tag);
    }
    e->seen_frame[slot] = e->frame;
    slam->counters.associations++;
}

/* Sequential updates, most certain match first (pairs are sorted by d2). Every landmark a match or an
 * ambiguous observation names is marked first: it is not missed, and not frozen to make room. */
static void apply_matches(cs_slam_t *slam, const cs_obs_t *obs, uint32_t n_obs, uint32_t n_pairs, uint32_t mark) {
    cs_ekf_t *e = &slam->u.ekf;
    const cs_assoc_scratch_t *sc = &e->scratch;
    for (uint32_t i = 0; i < n_pairs; i++) {
        cs_obs_fate_t fate = sc->fate[sc->pairs[i].obs];
        if (fate == CS_OBS_AMBIGUOUS || (fate == CS_OBS_MATCHED && sc->assign[sc->pairs[i].obs] == sc->pairs[i].slot)) {
            e->hit_mark[sc->pairs[i].slot] = mark;
        }
    }
    for (uint32_t i = 0; i < n_pairs; i++) {
        uint32_t k = sc->pairs[i].obs, slot = sc->pairs[i].slot;
        if (sc->fate[k] == CS_OBS_MATCHED && sc->assign[k] == slot) {
            apply_match(slam, &obs[k], slot, mark);
        }
    }
    for (uint32_t k = 0; k < n_obs; k++) {
        if (sc->fate[k] == CS_OBS_AMBIGUOUS) {
            slam->counters.ambiguous_ignored++;
        }
    }
}

/* Life-cycle misses of the visible mapped landmarks (fixed ones are never removed). */
static void landmark_misses(cs_slam_t *slam, const cs_vis_t *vis, uint32_t mark) {
    cs_ekf_t *e = &slam->u.ekf;
    for (uint32_t v = 0; v < e->n_visible; v++) {
        uint32_t slot = e->visible[v];
        if (!in_use(e, slot) || e->hit_mark[slot] == mark || (e->lm[slot].flags & CS_LM_FIXED)) {
            continue;
        }
        uint32_t index = e->index_of[slot];
        double mx = index == CS_SLOT_NONE ? e->lm[slot].mx_m : e->x[row_of(index)];
        double my = index == CS_SLOT_NONE ? e->lm[slot].my_m : e->x[row_of(index) + 1];
        if (cs_vis_test(vis, mx, my) && cs_lm_missed(&slam->params, &e->lm[slot])) {
            remove_slot(slam, slot);
        }
    }
}

/* Keep the grid near the estimates: observed joint landmarks now, and a few others each frame (a
 * correction moves joint landmarks that were not observed, too; frozen ones do not move). */
static void regrid(cs_ekf_t *e, uint32_t n_obs, uint32_t mark) {
    const cs_assoc_scratch_t *sc = &e->scratch;
    for (uint32_t k = 0; k < n_obs; k++) {
        uint32_t slot = sc->fate[k] == CS_OBS_MATCHED ? sc->assign[k] : CS_SLOT_NONE;
        if (slot < CS_EKF_MAX_SLOTS && e->index_of[slot] != CS_SLOT_NONE) {
            uint32_t row = row_of(e->index_of[slot]);
            cs_grid_move(&e->grid, slot, e->x[row], e->x[row + 1]);
        }
    }
    for (uint32_t k = 0; k < CS_EKF_REGRID_PER_FRAME && e->n_lm > 0; k++) {
        uint32_t index = (mark * CS_EKF_REGRID_PER_FRAME + k) % e->n_lm;
        cs_grid_move(&e->grid, e->slot_of[index], e->x[row_of(index)], e->x[row_of(index) + 1]);
    }
}

void cs_ekf_update(cs_slam_t *slam, const cs_motion_t *motion, const cs_obs_t *obs, uint32_t n_obs) {
    cs_ekf_t *e = &slam->u.ekf;
    const cs_params_t *p = &slam->params;
    cs_assoc_scratch_t *sc = &e->scratch;
    e->frame++;
    predict(slam, motion);
    uint32_t n_pairs = build_pairs(slam, obs, n_obs);
    cs_assoc_solve(p, obs, sc->pairs, n_pairs, n_obs, sc->min_d2, sc->assign, sc->fate);
    uint32_t mark = next_mark(e);
    apply_matches(slam, obs, n_obs, n_pairs, mark);
    tentative_observe(slam, obs, n_obs, mark);
    cs_pose_t pose = pose_of(e);
    cs_vis_t vis;
    cs_vis_init(p, &pose, &vis);
    tentative_misses(slam, &vis, mark);
    landmark_misses(slam, &vis, mark);
    regrid(e, n_obs, mark);
    set_estimate(slam);
}

static void p_set(cs_ekf_t *e, uint32_t r, uint32_t c, double v) {
    if (r >= c) {
        e->P[(size_t)r * CS_EKF_DIM + c] = v;
    } else {
        e->P[(size_t)c * CS_EKF_DIM + r] = v;
    }
}

void cs_ekf_move_pose(cs_slam_t *slam, double rot_rad, double tx_m, double ty_m) {
    cs_ekf_t *e = &slam->u.ekf;
    double s, c;
    cs_sincos(rot_rad, &s, &c);
    double px = e->x[0], py = e->x[1];
    e->x[0] = c * px - s * py + tx_m;
    e->x[1] = s * px + c * py + ty_m;
    e->x[2] = cs_wrap_pi(e->x[2] + rot_rad);
    /* P' = J P J^T with J = R(rot) on the position rows: the position's columns rotate, then its block. */
    uint32_t dim = dim_of(e);
    for (uint32_t k = 2; k < dim; k++) {
        double a = p_at(e, 0, k), b = p_at(e, 1, k);
        p_set(e, 0, k, c * a - s * b);
        p_set(e, 1, k, s * a + c * b);
    }
    double xx = p_at(e, 0, 0), xy = p_at(e, 0, 1), yy = p_at(e, 1, 1);
    p_set(e, 0, 0, c * c * xx - 2.0 * c * s * xy + s * s * yy);
    p_set(e, 1, 1, s * s * xx + 2.0 * c * s * xy + c * c * yy);
    p_set(e, 0, 1, c * s * (xx - yy) + (c * c - s * s) * xy);
    set_estimate(slam);
}

bool cs_ekf_landmark(const cs_slam_t *slam, uint32_t slot, cs_landmark_t *out) {
    const cs_ekf_t *e = &slam->u.ekf;
    if (!in_use(e, slot)) {
        return false;
    }
    const cs_lm_t *m = &e->lm[slot];
    uint32_t index = e->index_of[slot];
    out->id = slot + (uint32_t)CS_MAX_LANDMARKS * e->gen[slot];
    out->tag = cs_lm_tag(m);
    if (index == CS_SLOT_NONE) {
        out->x_m = m->mx_m;
        out->y_m = m->my_m;
        out->cov_xx_m2 = m->pxx_m2;
        out->cov_xy_m2 = m->pxy_m2;
        out->cov_yy_m2 = m->pyy_m2;
    } else {
        uint32_t row = row_of(index);
        out->x_m = e->x[row];
        out->y_m = e->x[row + 1];
        out->cov_xx_m2 = p_at(e, row, row);
        out->cov_xy_m2 = p_at(e, row + 1, row);
        out->cov_yy_m2 = p_at(e, row + 1, row + 1);
    }
    out->n_obs = m->n_obs;
    out->confirmed = (m->flags & CS_LM_CONFIRMED) != 0;
    return true;
}

/* ---- adoption of the back-end's corrected map --------------------------------------------------- */

static bool finite(double v) {
    return v == v && v - v == 0.0;
}

static bool map_lm_ok(const cs_lm_t *m) {
    double det = m->pxx_m2 * m->pyy_m2 - m->pxy_m2 * m->pxy_m2;
    return finite(m->mx_m) && finite(m->my_m) && finite(det) && m->pxx_m2 > 0.0 && m->pyy_m2 > 0.0 && det > 0.0;
}

static bool pose_ok(const cs_pose_estimate_t *pose) {
    bool ok = finite(pose->pose.x_m) && finite(pose->pose.y_m) && finite(pose->pose.yaw_rad);
    for (int r = 0; r < 3; r++) {
        for (int c = 0; c < 3; c++) {
            ok = ok && finite(pose->cov[r][c]);
        }
        ok = ok && pose->cov[r][r] >= 0.0;
    }
    return ok;
}

/* Whether lms[i] names a slot that holds its generation now (its id survives). */
static bool keeps_slot(const cs_ekf_t *e, const cs_map_lm_t *l) {
    return l->slot < CS_EKF_MAX_SLOTS && (e->lm[l->slot].flags & CS_LM_ACTIVE) && e->gen[l->slot] == l->gen;
}

/* Every slot not claimed (hit_mark == claim) is freed, its id retired when it held a landmark; the
 * joint state, the tentatives and the grid are emptied. */
static void adopt_clear(cs_slam_t *slam, uint32_t claim) {
    cs_ekf_t *e = &slam->u.ekf;
    slots_clear(e);
    e->n_free = 0;
    for (uint32_t i = CS_EKF_MAX_SLOTS; i-- > 0;) {
        e->index_of[i] = CS_SLOT_NONE;
        if (e->hit_mark[i] == claim) {
            continue;
        }
        if (e->lm[i].flags & CS_LM_ACTIVE) {
            e->gen[i]++;
            slam->counters.landmarks_removed++;
        }
        e->lm[i].flags = 0;
        e->free_stack[e->n_free++] = i;
    }
    cs_grid_init(&e->grid, slam->params.grid_cell_m);
}

static void adopt_pose(cs_slam_t *slam, const cs_pose_estimate_t *pose) {
    cs_ekf_t *e = &slam->u.ekf;
    e->x[0] = pose->pose.x_m;
    e->x[1] = pose->pose.y_m;
    e->x[2] = cs_wrap_pi(pose->pose.yaw_rad);
    memcpy(e->prior_pose, e->x, sizeof e->prior_pose);
    for (uint32_t r = 0; r < 3; r++) {
        for (uint32_t c = 0; c <= r; c++) {
            e->P[(size_t)r * CS_EKF_DIM + c] = 0.5 * (pose->cov[r][c] + pose->cov[c][r]);
        }
    }
    slam->estimate.stamp_us = pose->stamp_us;
    set_estimate(slam);
}

void cs_ekf_adopt(cs_slam_t *slam, const cs_pose_estimate_t *pose, const cs_map_lm_t *lms, uint32_t n, bool fix) {
    if (slam == NULL || pose == NULL || (lms == NULL && n > 0)) {
        return;
    }
    cs_ekf_t *e = &slam->u.ekf;
    if (!pose_ok(pose)) {
        slam->counters.numeric_failures++;
        return;
    }
    /* Claim the slots whose landmark survives (first claimant wins), free the rest, then fill. */
    uint32_t claim = next_mark(e), filled = next_mark(e);
    for (uint32_t i = 0; i < n; i++) {
        if (map_lm_ok(&lms[i].lm) && keeps_slot(e, &lms[i])) {
            e->hit_mark[lms[i].slot] = claim;
        }
    }
    adopt_clear(slam, claim);
    uint8_t flags = (uint8_t)(CS_LM_ACTIVE | CS_LM_CONFIRMED | (fix ? CS_LM_FIXED : 0u));
    for (uint32_t i = 0; i < n; i++) {
        const cs_map_lm_t *l = &lms[i];
        if (!map_lm_ok(&l->lm)) {
            slam->counters.numeric_failures++;
            continue;
        }
        bool keep = l->slot < CS_EKF_MAX_SLOTS && e->hit_mark[l->slot] == claim && e->gen[l->slot] == l->gen;
        uint32_t slot = keep ? l->slot : slot_alloc(e);
        if (slot == CS_SLOT_NONE) {
            slam->counters.landmark_capacity_overflow++;
            continue;
        }
        e->lm[slot] = l->lm;
        e->lm[slot].flags = flags;
        e->lm[slot].misses = 0;
        e->hit_mark[slot] = filled;
        e->seen_frame[slot] = e->frame;
        e->fej_m[slot][0] = l->lm.mx_m;
        e->fej_m[slot][1] = l->lm.my_m;
        e->n_frozen++;
        if (!keep) {
            slam->counters.landmarks_created++;
        }
        cs_grid_insert(&e->grid, slot, l->lm.mx_m, l->lm.my_m);
    }
    adopt_pose(slam, pose);
}
