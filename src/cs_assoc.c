#include "cs_assoc.h"

#include <math.h>
#include <string.h>

#include "cs_grid.h"
#include "cs_math.h"

static bool finite(double v) {
    return v == v && v - v == 0.0;
}

uint32_t cs_obs_prepare(const cs_params_t *p, const cs_frame_t *frame, cs_obs_t *out, cs_counters_t *counters) {
    uint32_t n = 0;
    uint32_t n_in = frame->n_cones;
    if (n_in > 0 && frame->cones == NULL) {
        counters->cones_rejected_input += n_in;
        return 0;
    }
    for (uint32_t i = 0; i < n_in; i++) {
        const cs_cone_obs_t *c = &frame->cones[i];
        if (!finite(c->x_m) || !finite(c->y_m) || (int)c->tag < 0 || (int)c->tag >= CS_TAG_COUNT) {
            counters->cones_rejected_input++;
            continue;
        }
        double r = cs_hypot2(c->x_m, c->y_m);
        if (r < p->obs_min_range_m || r > p->obs_max_range_m) {
            counters->cones_rejected_input++;
            continue;
        }
        if (n == CS_MAX_CONES_PER_FRAME) {
            counters->cones_over_capacity++;
            continue;
        }
        cs_obs_t *o = &out[n++];
        o->x_m = c->x_m;
        o->y_m = c->y_m;
        o->range_m = r;
        o->bearing_rad = cs_atan2(c->y_m, c->x_m);
        o->tag = c->tag;
        counters->cones_accepted++;
    }
    return n;
}

uint32_t cs_claim_unique(uint32_t *pair, const double *d2, uint32_t i, uint32_t n) {
    for (uint32_t k = 0; k < i && pair[i] != CS_SLOT_NONE; k++) {
        if (pair[k] == pair[i]) {
            if (d2[k] <= d2[i]) {
                pair[i] = CS_SLOT_NONE;
            } else {
                pair[k] = CS_SLOT_NONE;
                n--;
            }
        }
    }
    return pair[i] != CS_SLOT_NONE ? n + 1u : n;
}

bool cs_mahalanobis2(double s[2][2], const double nu[2], double *d2, double *log_det) {
    double det = s[0][0] * s[1][1] - s[0][1] * s[1][0];
    if (!(det > 0.0) || !(s[0][0] > 0.0) || !finite(det)) {
        return false;
    }
    /* nu^T S^-1 nu with S^-1 = adj(S) / det. */
    double v = (s[1][1] * nu[0] * nu[0] - (s[0][1] + s[1][0]) * nu[0] * nu[1] + s[0][0] * nu[1] * nu[1]) / det;
    *d2 = v;
    if (log_det != NULL) {
        *log_det = cs_log(det);
    }
    return finite(v);
}

/* Insertion sort by d2: stable, deterministic, and the pair lists are short. */
static void sort_pairs(cs_assoc_pair_t *pairs, uint32_t n_pairs) {
    for (uint32_t i = 1; i < n_pairs; i++) {
        cs_assoc_pair_t key = pairs[i];
        uint32_t j = i;
        while (j > 0 && pairs[j - 1].d2 > key.d2) {
            pairs[j] = pairs[j - 1];
            j--;
        }
        pairs[j] = key;
    }
}

/* The slots the observations hold, one bit a slot: a test is one load where a scan of assign[] was
 * n_obs compares per pair. A slot beyond the bitmap (none in a consistent state) falls back to the
 * scan, so the answer never depends on the capacity. */
#define TAKEN_WORDS ((CS_MAX_LANDMARKS + 63u) / 64u)
typedef struct {
    uint64_t bits[TAKEN_WORDS];
    const uint32_t *assign;
    uint32_t n_obs;
} taken_t;

static bool taken_has(const taken_t *t, uint32_t slot) {
    if (slot < CS_MAX_LANDMARKS) {
        return ((t->bits[slot >> 6] >> (slot & 63u)) & 1u) != 0u;
    }
    for (uint32_t o = 0; o < t->n_obs; o++) {
        if (t->assign[o] == slot) {
            return true;
        }
    }
    return false;
}

static void taken_set(taken_t *t, uint32_t slot) {
    if (slot < CS_MAX_LANDMARKS) {
        t->bits[slot >> 6] |= (uint64_t)1u << (slot & 63u);
    }
}

/* Greedy one-to-one matching in order of d2 within the gate; best_pair[k] is the index of the pair
 * that matched observation k. */
static void match_greedy(const cs_params_t *p, const cs_assoc_pair_t *pairs, uint32_t n_pairs, taken_t *taken,
                         uint32_t *assign, cs_obs_fate_t *fate, uint32_t *best_pair) {
    for (uint32_t i = 0; i < n_pairs; i++) {
        const cs_assoc_pair_t *pr = &pairs[i];
        if (pr->d2 >= p->assoc_gate_chi2) {
            break;
        }
        if (assign[pr->obs] != CS_SLOT_NONE) {
            continue;
        }
        if (taken_has(taken, pr->slot)) {
            continue;
        }
        assign[pr->obs] = pr->slot;
        taken_set(taken, pr->slot);
        fate[pr->obs] = CS_OBS_MATCHED;
        best_pair[pr->obs] = i;
    }
}

/* Runner-up test: a match stands only if no other free landmark explains the observation almost
 * as well (landmarks that other observations took are not rivals). Pairs are sorted, so each
 * observation's first rival in the list is its best one. */
static void reject_ambiguous(const cs_params_t *p, const cs_assoc_pair_t *pairs, uint32_t n_pairs, uint32_t n_obs,
                             const taken_t *taken, const uint32_t *best_pair, uint32_t *assign, cs_obs_fate_t *fate) {
    uint8_t checked[CS_MAX_CONES_PER_FRAME];
    for (uint32_t k = 0; k < n_obs; k++) {
        checked[k] = fate[k] != CS_OBS_MATCHED;
    }
    for (uint32_t i = 0; i < n_pairs; i++) {
        const cs_assoc_pair_t *pr = &pairs[i];
        uint32_t k = pr->obs;
        if (checked[k] || pr->slot == assign[k]) {
            continue;
        }
        if (pr->d2 - pairs[best_pair[k]].d2 >= p->assoc_ambiguity_d2) {
            checked[k] = 1;
            continue;
        }
        if (taken_has(taken, pr->slot)) { /* by another observation: k's own slot is assign[k] */
            continue;
        }
        checked[k] = 1;
        fate[k] = CS_OBS_AMBIGUOUS;
    }
    /* Un-assign only after the scan, so a rejected match still made its landmark taken for others. */
    for (uint32_t k = 0; k < n_obs; k++) {
        if (fate[k] == CS_OBS_AMBIGUOUS) {
            assign[k] = CS_SLOT_NONE;
        }
    }
}

void cs_assoc_solve(const cs_params_t *p, const cs_obs_t *obs, cs_assoc_pair_t *pairs, uint32_t n_pairs, uint32_t n_obs,
                    const double *min_d2, uint32_t *assign, cs_obs_fate_t *fate) {
    sort_pairs(pairs, n_pairs);
    for (uint32_t k = 0; k < n_obs; k++) {
        assign[k] = CS_SLOT_NONE;
        /* A far detection's position is too uncertain to found a landmark on: it may only update. */
        bool may_found = obs == NULL || obs[k].range_m <= p->obs_found_max_range_m;
        fate[k] = (min_d2[k] >= p->new_landmark_chi2 && may_found) ? CS_OBS_NEW : CS_OBS_AMBIGUOUS;
    }
    uint32_t best_pair[CS_MAX_CONES_PER_FRAME];
    taken_t taken;
    memset(taken.bits, 0, sizeof taken.bits);
    taken.assign = assign;
    taken.n_obs = n_obs;
    match_greedy(p, pairs, n_pairs, &taken, assign, fate, best_pair);
    if (p->assoc_ambiguity_d2 > 0.0) {
        reject_ambiguous(p, pairs, n_pairs, n_obs, &taken, best_pair, assign, fate);
    }
}

double cs_assoc_search_radius_m(const cs_params_t *p, double range_m, double pose_var_xy_m2, double pose_var_yaw_rad2) {
    /* Three sigmas of where the detection can land around its landmark: its own cross-range spread
     * (range x bearing sigma: 1.5 m at 15 m for 0.1 rad) and the pose's, on top of the base radius
     * that covers landmark and range error. A far detection outside the base radius would otherwise
     * find no candidate and found a duplicate. */
    double pxy = pose_var_xy_m2;
    double pyaw = pose_var_yaw_rad2;
    double spread = range_m * p->obs_sigma_bearing_rad + cs_sqrt(pxy > 0.0 ? pxy : 0.0) +
                    range_m * cs_sqrt(pyaw > 0.0 ? pyaw : 0.0);
    double r = p->assoc_search_radius_m + 3.0 * spread;
    double cap = 4.0 * p->assoc_search_radius_m; /* bounds the grid cells one query visits */
    return r < cap ? r : cap;
}

uint32_t cs_assoc_candidates(const cs_params_t *p, const cs_grid_t *grid, const cs_pose_t *pose, double sin_yaw,
                             double cos_yaw, const cs_obs_t *o, double pose_var_xy_m2, double pose_var_yaw_rad2,
                             uint32_t *cand, cs_counters_t *counters) {
    bool overflow;
    double wx = pose->x_m + cos_yaw * o->x_m - sin_yaw * o->y_m;
    double wy = pose->y_m + sin_yaw * o->x_m + cos_yaw * o->y_m;
    uint32_t n = cs_grid_query(grid, wx, wy, cs_assoc_search_radius_m(p, o->range_m, pose_var_xy_m2, pose_var_yaw_rad2),
                               cand, CS_MAX_CANDIDATES, &overflow);
    if (overflow) {
        counters->candidates_truncated++;
    }
    return n;
}

uint32_t cs_assoc_visible(const cs_params_t *p, const cs_grid_t *grid, const cs_pose_t *pose, uint32_t *visible,
                          cs_counters_t *counters) {
    bool overflow;
    uint32_t n = cs_grid_query(grid, pose->x_m, pose->y_m,
                               p->obs_max_range_m * p->lm_visible_margin + p->assoc_search_radius_m, visible,
                               CS_MAX_VISIBLE, &overflow);
    if (overflow) {
        counters->visible_truncated++;
    }
    return n;
}

void cs_vis_init(const cs_params_t *p, const cs_pose_t *pose, cs_vis_t *vis) {
    double m = p->lm_visible_margin;
    vis->x_m = pose->x_m;
    vis->y_m = pose->y_m;
    cs_sincos(pose->yaw_rad, &vis->sin_yaw, &vis->cos_yaw);
    vis->min_range_m = p->obs_min_range_m / m;
    vis->max_range_m = p->obs_max_range_m * m;
    double half = 0.5 * p->obs_fov_rad * m;
    vis->cos_half_fov = half >= CS_PI ? -2.0 : cs_cos(half);
}

bool cs_vis_test(const cs_vis_t *vis, double mx_m, double my_m) {
    double dx = mx_m - vis->x_m, dy = my_m - vis->y_m;
    double r = cs_hypot2(dx, dy);
    if (r > vis->max_range_m || r < vis->min_range_m) {
        return false;
    }
    /* Inside the field of view iff the angle to the heading is under half of it: cos compare. */
    double forward = vis->cos_yaw * dx + vis->sin_yaw * dy;
    return forward > r * vis->cos_half_fov;
}

bool cs_lm_visible(const cs_params_t *p, const cs_pose_t *pose, double mx_m, double my_m) {
    cs_vis_t vis;
    cs_vis_init(p, pose, &vis);
    return cs_vis_test(&vis, mx_m, my_m);
}

void cs_lm_hit(const cs_params_t *p, cs_lm_t *lm, cs_tag_t tag) {
    if (lm->n_obs < UINT16_MAX) {
        lm->n_obs++;
    }
    lm->misses = 0;
    if (tag != CS_TAG_UNKNOWN) {
        int i = (int)tag - 1;
        if (lm->votes[i] == UINT8_MAX) {
            for (int k = 0; k < 4; k++) {
                lm->votes[k] = (uint8_t)(lm->votes[k] / 2);
            }
        }
        lm->votes[i]++;
    }
    if (lm->n_obs >= p->lm_confirm_obs) {
        lm->flags |= CS_LM_CONFIRMED;
    }
}

void cs_lm_found(const cs_params_t *p, cs_lm_t *lm, double mx_m, double my_m, double cov[2][2], cs_tag_t tag) {
    lm->mx_m = mx_m;
    lm->my_m = my_m;
    lm->pxx_m2 = cov[0][0];
    lm->pxy_m2 = 0.5 * (cov[0][1] + cov[1][0]);
    lm->pyy_m2 = cov[1][1];
    lm->n_obs = 0;
    lm->misses = 0;
    lm->flags = CS_LM_ACTIVE;
    for (int k = 0; k < 4; k++) {
        lm->votes[k] = 0;
    }
    cs_lm_hit(p, lm, tag);
}

bool cs_lm_missed(const cs_params_t *p, cs_lm_t *lm) {
    if (lm->misses < UINT8_MAX) {
        lm->misses++;
    }
    if ((lm->flags & CS_LM_CONFIRMED) && lm->n_obs >= p->lm_keep_obs) {
        return false; /* seen this often, it is a cone: missing it now means the pose drifted, or it hid */
    }
    uint32_t limit = (lm->flags & CS_LM_CONFIRMED) ? p->lm_confirmed_max_misses : p->lm_tentative_max_misses;
    if (limit > UINT8_MAX) {
        limit = UINT8_MAX;
    }
    return lm->misses >= limit;
}

void cs_lm_from_obs(const cs_params_t *p, const cs_pose_t *pose, const cs_obs_t *o, double *mx_m, double *my_m,
                    double cov[2][2]) {
    double s, c;
    cs_sincos(pose->yaw_rad + o->bearing_rad, &s, &c);
    *mx_m = pose->x_m + o->range_m * c;
    *my_m = pose->y_m + o->range_m * s;
    /* G = d(m)/d(range, bearing); cov = G R G^T. */
    double r[2][2];
    cs_obs_noise(p, o->range_m, r);
    double g[2][2] = {{c, -o->range_m * s}, {s, o->range_m * c}};
    double vr = r[0][0], vb = r[1][1];
    cov[0][0] = g[0][0] * g[0][0] * vr + g[0][1] * g[0][1] * vb;
    cov[1][1] = g[1][0] * g[1][0] * vr + g[1][1] * g[1][1] * vb;
    cov[0][1] = cov[1][0] = g[0][0] * g[1][0] * vr + g[0][1] * g[1][1] * vb;
}

bool cs_lm_update(const cs_params_t *p, const cs_pose_t *pose, const cs_obs_t *o, cs_lm_t *lm) {
    double zr, zb, hx[2][3], h[2][2];
    if (!cs_obs_predict(pose, lm->mx_m, lm->my_m, &zr, &zb, hx, h)) {
        return false;
    }
    double r[2][2];
    cs_obs_noise(p, o->range_m, r);
    double P[2][2] = {{lm->pxx_m2, lm->pxy_m2}, {lm->pxy_m2, lm->pyy_m2}};
    /* PH^T (2x2) and S = H P H^T + R. */
    double pht[2][2], s[2][2];
    for (int i = 0; i < 2; i++) {
        for (int j = 0; j < 2; j++) {
            pht[i][j] = P[i][0] * h[j][0] + P[i][1] * h[j][1];
        }
    }
    for (int i = 0; i < 2; i++) {
        for (int j = 0; j < 2; j++) {
            s[i][j] = h[i][0] * pht[0][j] + h[i][1] * pht[1][j] + r[i][j];
        }
    }
    s[0][1] = s[1][0] = 0.5 * (s[0][1] + s[1][0]);
    double det = s[0][0] * s[1][1] - s[0][1] * s[1][0];
    if (!(det > 0.0) || !finite(det)) {
        return false;
    }
    double si[2][2] = {{s[1][1] / det, -s[0][1] / det}, {-s[1][0] / det, s[0][0] / det}};
    double k[2][2];
    for (int i = 0; i < 2; i++) {
        for (int j = 0; j < 2; j++) {
            k[i][j] = pht[i][0] * si[0][j] + pht[i][1] * si[1][j];
        }
    }
    double nu[2] = {o->range_m - zr, cs_wrap_pi(o->bearing_rad - zb)};
    double mx = lm->mx_m + k[0][0] * nu[0] + k[0][1] * nu[1];
    double my = lm->my_m + k[1][0] * nu[0] + k[1][1] * nu[1];
    /* Joseph form: (I-KH) P (I-KH)^T + K R K^T keeps P symmetric positive definite. */
    double a[2][2];
    for (int i = 0; i < 2; i++) {
        for (int j = 0; j < 2; j++) {
            a[i][j] = (i == j ? 1.0 : 0.0) - (k[i][0] * h[0][j] + k[i][1] * h[1][j]);
        }
    }
    double ap[2][2], np[2][2];
    for (int i = 0; i < 2; i++) {
        for (int j = 0; j < 2; j++) {
            ap[i][j] = a[i][0] * P[0][j] + a[i][1] * P[1][j];
        }
    }
    for (int i = 0; i < 2; i++) {
        for (int j = 0; j < 2; j++) {
            np[i][j] = ap[i][0] * a[j][0] + ap[i][1] * a[j][1] + k[i][0] * r[0][0] * k[j][0] +
                       k[i][1] * r[1][1] * k[j][1];
        }
    }
    double pxy = 0.5 * (np[0][1] + np[1][0]);
    if (!finite(mx) || !finite(my) || !(np[0][0] > 0.0) || !(np[1][1] > 0.0) ||
        !(np[0][0] * np[1][1] - pxy * pxy > 0.0)) {
        return false;
    }
    lm->mx_m = mx;
    lm->my_m = my;
    lm->pxx_m2 = np[0][0];
    lm->pxy_m2 = pxy;
    lm->pyy_m2 = np[1][1];
    return true;
}
