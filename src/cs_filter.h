/* The two filters behind cs_slam.h. Each update gets the motion since the last frame and the
 * frame's prepared observations, and leaves slam->estimate set. */
#ifndef CONESLAM_CS_FILTER_H
#define CONESLAM_CS_FILTER_H

#include "coneslam/cs_state.h"

void cs_fs_init(cs_slam_t *slam, cs_pose_t start);
void cs_fs_update(cs_slam_t *slam, const cs_motion_t *motion, const cs_obs_t *obs, uint32_t n_obs);
/* The landmark in slot as the best particle holds it; false if that slot holds no landmark there. */
bool cs_fs_landmark(const cs_slam_t *slam, uint32_t slot, cs_landmark_t *out);

/* Low-variance (systematic) resampling: idx[i] is the particle that slot i copies, for normalised
 * weights w and one uniform draw u01 in [0, 1). Particle j is copied floor(n w_j) or ceil(n w_j) times. */
void cs_resample_systematic(const double *w, uint32_t n, double u01, uint32_t *idx);

void cs_ekf_init(cs_slam_t *slam, cs_pose_t start);
void cs_ekf_update(cs_slam_t *slam, const cs_motion_t *motion, const cs_obs_t *obs, uint32_t n_obs);
bool cs_ekf_landmark(const cs_slam_t *slam, uint32_t slot, cs_landmark_t *out);

/* Adoption of a corrected map (the lap-closure back-end's output): the filter's map becomes exactly
 * lms[0..n) (a cone keeps its id when lms[i].slot still holds generation lms[i].gen, else it gets a
 * fresh slot; every other landmark and tentative is dropped) and its pose the given estimate. With
 * fix, the adopted cones are flagged CS_LM_FIXED: never moved, never removed for misses (localisation
 * on the fixed map); new cones may still be founded where nothing is mapped. */
void cs_fs_adopt(cs_slam_t *slam, const cs_pose_estimate_t *pose, const cs_map_lm_t *lms, uint32_t n, bool fix);
void cs_ekf_adopt(cs_slam_t *slam, const cs_pose_estimate_t *pose, const cs_map_lm_t *lms, uint32_t n, bool fix);

/* The filter seen by the back-end (cs_slam.c): the pose its map is consistent with (FastSLAM: the
 * best particle's; EKF: the estimate), its spatial grid of landmark slots, a landmark by slot. */
cs_pose_t cs_filter_map_pose(const cs_slam_t *slam);
/* The landmark slots (ids mod CS_MAX_LANDMARKS) the filter uses: CS_EKF_MAX_SLOTS or CS_MAX_LANDMARKS
 * (equal at the default capacities, not in general: cs_config.h). */
static inline uint32_t cs_filter_slot_capacity(const cs_slam_t *slam) {
    /* NOLINTNEXTLINE(bugprone-branch-clone) */
    return slam->algorithm == CS_ALGO_EKF ? (uint32_t)CS_EKF_MAX_SLOTS : (uint32_t)CS_MAX_LANDMARKS;
}
const cs_grid_t *cs_filter_grid(const cs_slam_t *slam);
bool cs_filter_landmark(const cs_slam_t *slam, uint32_t slot, cs_landmark_t *out);
cs_pose_t cs_fs_best_pose(const cs_slam_t *slam);
/* Moves the filter's pose (every particle's; the EKF's pose mean and its covariance rotated) by the
 * rigid transform world' = R(rot) world + t, its map untouched: a re-localisation on the map. */
void cs_filter_move_pose(cs_slam_t *slam, double rot_rad, double tx_m, double ty_m);
void cs_fs_move_pose(cs_slam_t *slam, double rot_rad, double tx_m, double ty_m);
void cs_ekf_move_pose(cs_slam_t *slam, double rot_rad, double tx_m, double ty_m);

#define CS_MAGIC 0x43534c4du /* "CSLM" */

#endif
