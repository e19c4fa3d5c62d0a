/* Policy shared by both filters: observation preprocessing, the range-bearing measurement model,
 * colour rules, gated one-to-one association, and the landmark life-cycle (tentative until seen
 * lm_confirm_obs times; removed when missed where it should have been visible). */
#ifndef CONESLAM_CS_ASSOC_H
#define CONESLAM_CS_ASSOC_H

#include "coneslam/cs_params.h"
#include "coneslam/cs_state.h"
#include "cs_math.h"

#define CS_MAX_PAIRS (CS_MAX_CONES_PER_FRAME * CS_MAX_CANDIDATES)


/* Validates and converts a frame's cones; counts rejections. Returns how many were kept. */
uint32_t cs_obs_prepare(const cs_params_t *p, const cs_frame_t *frame, cs_obs_t *out, cs_counters_t *counters);

/* Whether a detection's colour fits a landmark's (unknown fits all). This, cs_lm_tag, cs_obs_predict and
 * cs_obs_noise run for every candidate of every particle: inline here, the same arithmetic. */
static inline bool cs_tag_compatible(cs_tag_t obs_tag, cs_tag_t lm_tag) {
    return obs_tag == CS_TAG_UNKNOWN || lm_tag == CS_TAG_UNKNOWN || obs_tag == lm_tag;
}

/* One-to-one nearest matching, one claim at a time: entry i has just claimed target pair[i] at distance
 * d2[i] (CS_SLOT_NONE: no claim). An earlier entry holding the same target keeps it when at least as
 * close (i's claim is dropped), else loses it. n counts the entries before i that hold a target; returns
 * the count including i. */
uint32_t cs_claim_unique(uint32_t *pair, const double *d2, uint32_t i, uint32_t n);

/* A landmark's colour: its most voted (the first of equals), unknown without votes. */
static inline cs_tag_t cs_lm_tag(const cs_lm_t *lm) {
    uint8_t best = 0;
    cs_tag_t tag = CS_TAG_UNKNOWN;
    for (int i = 0; i < 4; i++) {
        if (lm->votes[i] > best) {
            best = lm->votes[i];
            tag = (cs_tag_t)(i + 1);
        }
    }
    return tag;
}

/* Predicted range/bearing of landmark (mx, my) from pose, and the Jacobians w.r.t. the pose (2x3)
 * and the landmark (2x2). False when the landmark sits on the pose (no bearing). */
static inline bool cs_obs_predict(const cs_pose_t *pose, double mx_m, double my_m, double *range_m, double *bearing_rad,
                                  double hx[2][3], double hm[2][2]) {
    double dx = mx_m - pose->x_m, dy = my_m - pose->y_m;
    double q = dx * dx + dy * dy;
    if (!(q > 1e-12)) {
        return false;
    }
    double r = cs_sqrt(q);
    *range_m = r;
    *bearing_rad = cs_wrap_pi(cs_atan2(dy, dx) - pose->yaw_rad);
    hm[0][0] = dx / r;
    hm[0][1] = dy / r;
    hm[1][0] = -dy / q;
    hm[1][1] = dx / q;
    hx[0][0] = -hm[0][0];
    hx[0][1] = -hm[0][1];
    hx[0][2] = 0.0;
    hx[1][0] = -hm[1][0];
    hx[1][1] = -hm[1][1];
    hx[1][2] = -1.0;
    return true;
}

/* The measurement noise R (2x2) for an observation at range_m. */
static inline void cs_obs_noise(const cs_params_t *p, double range_m, double r[2][2]) {
    (void)range_m;
    r[0][0] = p->obs_sigma_range_m * p->obs_sigma_range_m;
    r[1][1] = p->obs_sigma_bearing_rad * p->obs_sigma_bearing_rad;
    r[0][1] = r[1][0] = 0.0;
}

/* Mahalanobis^2 of innovation nu under S; false when S is not positive definite. Also returns
 * log det S. */
bool cs_mahalanobis2(double s[2][2], const double nu[2], double *d2, double *log_det);

/* Greedy one-to-one assignment, smallest Mahalanobis first. pairs is sorted in place. min_d2[k] is
 * the smallest d2 of observation k over all its candidates of any colour (HUGE_VAL if none). An
 * observation far from every landmark founds one only within obs_found_max_range_m (obs may be NULL:
 * no range limit); a match whose runner-up free landmark is within assoc_ambiguity_d2 is ambiguous. */
void cs_assoc_solve(const cs_params_t *p, const cs_obs_t *obs, cs_assoc_pair_t *pairs, uint32_t n_pairs, uint32_t n_obs,
                    const double *min_d2, uint32_t *assign, cs_obs_fate_t *fate);

/* Radius around a detection's world position in which landmark candidates are looked for: the base
 * radius widened by three sigmas of the detection's cross-range and of the pose's uncertainty
 * (pose_var_xy_m2 = var x + var y), capped at four times the base. */
double cs_assoc_search_radius_m(const cs_params_t *p, double range_m, double pose_var_xy_m2, double pose_var_yaw_rad2);

/* Both filters' candidate search, once a frame from one pose (its yaw as sin_yaw, cos_yaw): the slots
 * of grid within the search radius of observation o's world position, at most CS_MAX_CANDIDATES into
 * cand; a longer list counts candidates_truncated. Returns how many were written. */
uint32_t cs_assoc_candidates(const cs_params_t *p, const cs_grid_t *grid, const cs_pose_t *pose, double sin_yaw,
                             double cos_yaw, const cs_obs_t *o, double pose_var_xy_m2, double pose_var_yaw_rad2,
                             uint32_t *cand, cs_counters_t *counters);
/* The slots of grid that may be visible from pose (the range limit widened by lm_visible_margin plus the
 * search radius), at most CS_MAX_VISIBLE into visible; a longer list counts visible_truncated. */
uint32_t cs_assoc_visible(const cs_params_t *p, const cs_grid_t *grid, const cs_pose_t *pose, uint32_t *visible,
                          cs_counters_t *counters);

/* Whether a landmark at (mx, my) should have been seen from pose: inside lm_visible_margin of the
 * range limits and of the field of view. */
bool cs_lm_visible(const cs_params_t *p, const cs_pose_t *pose, double mx_m, double my_m);

/* Visibility from one pose, precomputed so that each test is a few multiplications. */
typedef struct {
    double x_m, y_m, cos_yaw, sin_yaw;
    double min_range_m, max_range_m, cos_half_fov;
} cs_vis_t;
void cs_vis_init(const cs_params_t *p, const cs_pose_t *pose, cs_vis_t *vis);
bool cs_vis_test(const cs_vis_t *vis, double mx_m, double my_m);

/* A landmark was associated with an observation of tag. */
void cs_lm_hit(const cs_params_t *p, cs_lm_t *lm, cs_tag_t tag);
/* Initialises a landmark from its first observation. */
void cs_lm_found(const cs_params_t *p, cs_lm_t *lm, double mx_m, double my_m, double cov[2][2], cs_tag_t tag);
/* A visible landmark was not seen: true when the life-cycle removes it. */
bool cs_lm_missed(const cs_params_t *p, cs_lm_t *lm);

/* Initial landmark mean and covariance from a pose and an observation. */
void cs_lm_from_obs(const cs_params_t *p, const cs_pose_t *pose, const cs_obs_t *o, double *mx_m, double *my_m,
                    double cov[2][2]);

/* 2x2 EKF update of a landmark seen from a known pose (Joseph form). False on a numeric failure. */
bool cs_lm_update(const cs_params_t *p, const cs_pose_t *pose, const cs_obs_t *o, cs_lm_t *lm);

#endif
