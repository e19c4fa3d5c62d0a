/* The lap-closure back-end: a record of keyframe poses, cones and range-bearing observations made
 * while mapping (cs_be_record.c); the search for the return to mapped ground (cs_be_closure.c); a
 * smoother over the whole record — poses, cones and three calibration residuals from between,
 * range-bearing and prior factors, by Levenberg-Marquardt on the sparse normal equations
 * (cs_be_factors.c, cs_be_solve.c); and the hand-over of its map to the filter (cs_be.c).
 *
 * Real time: the solver runs inside cs_slam_add_frame, a bounded slice (params.be_work_per_frame
 * multiply-adds) per frame, so the frame latency holds while it runs and replay and live runs give
 * the same bits. State lives in cs_slam_t.be; no heap. */
#ifndef CONESLAM_CS_BE_H
#define CONESLAM_CS_BE_H

#include "coneslam/cs_state.h"

/* ---- cs_be.c: per-frame driver -------------------------------------------------------------- */
void cs_be_init(cs_slam_t *slam, cs_pose_t start);
/* After the filter's update of a frame: record, search for a closure, run a solver slice, adopt. */
void cs_be_frame(cs_slam_t *slam, cs_time_us_t stamp_us, const cs_motion_t *motion, const cs_obs_t *obs,
                 uint32_t n_obs);
/* End of input: a pending solve runs to its end and is adopted at stamp_us (see cs_slam_finish). */
void cs_be_finish(cs_slam_t *slam, cs_time_us_t stamp_us);
/* Sets each keyframe's dyaw_fix_rad (when a solve starts): the heading each stretch would have had
 * with the gyro bias known now. The front end corrected a stretch with the estimate it had then (b_k,
 * variance v_k); the calibration's present estimate (b_T, v_T), carried back to the stretch through the
 * bias's random walk (v_T + q tau), is a later look at the same bias. Their inverse-variance blend is the
 * bias applied: it follows b_T where the early estimate was unsure (a car that moves off without
 * standing still first: its first seconds turn the whole lap about the start) and b_k where the walk
 * since makes b_T stale. */
void cs_be_heading_fix(cs_slam_t *slam);

/* ---- cs_be_record.c ------------------------------------------------------------------------- */
/* Adds a keyframe at the filter's map pose if the car moved far enough; true if one was added. */
bool cs_be_record(cs_slam_t *slam, cs_time_us_t stamp_us, const cs_motion_t *motion, const cs_obs_t *obs,
                  uint32_t n_obs);
/* The cone a record cone is after merges. */
uint32_t cs_be_root(const cs_be_t *be, uint32_t lm);
/* The filter's current position of a record cone (false when the filter no longer holds it). */
bool cs_be_fe_position(const cs_slam_t *slam, const cs_be_lm_t *lm, double *x_m, double *y_m);
cs_tag_t cs_be_lm_tag(const cs_be_lm_t *lm);
/* Where a detection puts its cone, seen from its keyframe's current estimate. */
void cs_be_obs_world(const cs_be_t *be, const cs_be_obs_t *z, double *x_m, double *y_m);

/* ---- cs_be_closure.c ------------------------------------------------------------------------ */
/* Searches the last keyframe's surroundings for a closure. On acceptance fills be->pair_local /
 * pair_stored and the status, returns true and the transform (rotation about the last keyframe's
 * filter pose, then shift) that carries the local map onto the stored one. */
bool cs_be_closure_search(cs_slam_t *slam, double *rot_rad, double *tx_m, double *ty_m);

/* ---- cs_be_factors.c: residuals and Jacobians ------------------------------------------------ */
/* Keyframe k's odometry as the between factor uses it: the recorded motion with its heading re-corrected
 * (dyaw_fix_rad, set when a solve starts). */
cs_motion_t cs_be_odometry(const cs_be_t *be, uint32_t k);
/* Between factor of keyframes i -> j with odometry z, the change dke of v^2/2 over it, and the
 * calibration residuals cal (gyro bias rad/s, curvature rad/m, speed scale, slip 1/(m/s^2)):
 * e (3), de/dxi (3x3), de/dxj (3x3), de/dcal (3xCS_BE_CAL_N). */
void cs_be_between(const cs_pose_t *xi, const cs_pose_t *xj, const cs_motion_t *z, double dke_m2ps2,
                   const double cal[CS_BE_CAL_N], double e[3], double ji[3][3], double jj[3][3],
                   double jc[3][CS_BE_CAL_N]);
/* The change of v^2/2 from keyframe k - 1 to k. */
double cs_be_dke(const cs_be_t *be, uint32_t k);
/* Range-bearing factor (as the vehicle-frame point): e (2), de/dpose (2x3), de/dcone (2x2). */
void cs_be_rangebearing(const cs_pose_t *x, double mx_m, double my_m, const cs_be_obs_t *z, double e[2],
                        double jx[2][3], double jm[2][2]);
/* The time over which the gyro-bias residual acts in a between factor. */
double cs_be_moving_s(const cs_motion_t *z);
/* Information of each factor. */
void cs_be_between_info(const cs_params_t *p, const cs_motion_t *z, double w[3][3]);
void cs_be_rangebearing_info(const cs_params_t *p, const cs_be_obs_t *z, double w[2][2]);

/* ---- cs_be_solve.c -------------------------------------------------------------------------- */
/* One slice of solver work; returns true when the phase reached CS_BE_DONE. */
bool cs_be_solve_slice(cs_slam_t *slam);
/* The robust cost of the record at its current estimate. */
double cs_be_cost(const cs_slam_t *slam);

#endif
