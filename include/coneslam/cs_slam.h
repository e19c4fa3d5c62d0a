/*
 * coneslam: cone-landmark SLAM (FastSLAM 2.0 or EKF SLAM) over caller-owned, fixed-size state.
 *
 * Contract
 * - The caller places one cs_slam_t (static storage: it is tens of MB at the default capacities) and
 *   owns every buffer passed in. The core never allocates, never reads a clock and does no I/O.
 * - Feed odometry samples and perception frames in any interleaving; each stream must be in stamp
 *   order (late or out-of-order input is rejected and counted, never processed). A frame is fused
 *   with the odometry integrated up to its stamp, so feed the odometry that covers a frame first
 *   (the node orders inputs by stamp).
 * - Same params, seed and inputs give bit-identical outputs on any machine.
 * - Not thread-safe: one state, one thread. Work per call is bounded by the capacities.
 *
 * Errors: every function that returns cs_status_t lists under "Returns:" each code it can return; no
 * other code comes back (tests/test_contract.c provokes every one). Common to all of them: CS_E_ARG for a
 * NULL pointer argument, CS_E_STATE for a cs_slam_t that cs_slam_init has not initialised successfully
 * (CS_E_ARG wins when both apply). A rejected input is also counted (cs_counters_t) and changes nothing
 * else. CS_E_NUMERIC is never returned: a failed factorisation is a counted, skipped update.
 */
#ifndef CONESLAM_CS_SLAM_H
#define CONESLAM_CS_SLAM_H

#include "coneslam/cs_params.h"
#include "coneslam/cs_state.h"
#include "coneslam/cs_types.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Starts a filter at the given world pose (the track's car_start), with certainty. params are copied
 * and checked; n_particles and ekf_max_landmarks must be within the compile-time capacities. Any failure
 * leaves slam not initialised (every other call on it then returns CS_E_STATE).
 * Returns: CS_OK; CS_E_ARG (slam or params NULL, algorithm not a cs_algorithm_t, start not finite);
 * CS_E_PARAM (cs_params_check refuses params). */
CS_NODISCARD cs_status_t cs_slam_init(cs_slam_t *slam, cs_algorithm_t algorithm, const cs_params_t *params,
                                      cs_pose_t start, uint64_t seed);

/* One odometry sample.
 * Returns: CS_OK; CS_E_ARG (slam or sample NULL); CS_E_STATE (not initialised); CS_E_INPUT (a non-finite
 * value, a wheel beyond odom_max_speed_mps, steering beyond odom_max_steer_rad, a yaw rate beyond 10 rad/s;
 * counted in odom_rejected_input); CS_E_STALE (stamp not after the newest sample's; odom_rejected_stale). */
CS_NODISCARD cs_status_t cs_slam_add_odometry(cs_slam_t *slam, const cs_odom_sample_t *sample);

/* One perception frame: predict to its stamp, associate, update, manage the landmark life-cycle.
 * Cones beyond CS_MAX_CONES_PER_FRAME, or individually bad (or n_cones > 0 with cones NULL), are dropped
 * and counted; the rest of the frame is processed.
 * Returns: CS_OK; CS_E_ARG (slam or frame NULL); CS_E_STATE (not initialised); rejections of the whole
 * frame, each counted by reason: CS_E_NO_ODOM (no odometry yet), CS_E_STALE (not after the last fused
 * frame, or older than the odometry history held), CS_E_FUTURE (leads the newest odometry by more than
 * sync_max_extrapolation_us). */
CS_NODISCARD cs_status_t cs_slam_add_frame(cs_slam_t *slam, const cs_frame_t *frame);

/* The pose at the last processed frame (the weighted mean for FastSLAM), with its covariance.
 * Returns: CS_OK; CS_E_ARG (slam or out NULL); CS_E_STATE (not initialised). */
CS_NODISCARD cs_status_t cs_slam_get_pose(const cs_slam_t *slam, cs_pose_estimate_t *out);

/* Dead-reckons the estimate forward with the odometry received since the last frame, to the newest
 * odometry stamp; the covariance is the last frame's (this is for publishing between frames).
 * Returns: CS_OK; CS_E_ARG (slam or out NULL); CS_E_STATE (not initialised). */
CS_NODISCARD cs_status_t cs_slam_get_pose_predicted(const cs_slam_t *slam, cs_pose_estimate_t *out);

/* Map iteration over the confirmed landmarks (FastSLAM: of the best particle), in slot order:
 *   cs_map_iter_t it = {0}; cs_landmark_t lm; while (cs_slam_map_next(slam, &it, &lm)) { ... }
 * cs_slam_map_next returns false at the end, and for a NULL argument or a state not initialised;
 * cs_slam_map_count counts the same landmarks (0 for NULL or not initialised). */
typedef struct {
    uint32_t next_slot;
} cs_map_iter_t;
bool cs_slam_map_next(const cs_slam_t *slam, cs_map_iter_t *it, cs_landmark_t *out);
uint32_t cs_slam_map_count(const cs_slam_t *slam);

/* The landmarks that changed since the last call: NEW (first reported), UPDATED (moved more than
 * params.map_update_threshold_m since last reported, or changed colour), REMOVED (reported before,
 * gone now). Writes at most cap entries (out may be NULL when cap is 0) and their number to *n_out.
 * Returns: CS_OK (*n_out is all there was); CS_E_FULL (more are pending: call again, nothing is lost);
 * CS_E_ARG (slam or n_out NULL, or out NULL with cap > 0; *n_out untouched);
 * CS_E_STATE (not initialised; *n_out = 0). */
CS_NODISCARD cs_status_t cs_slam_changes(cs_slam_t *slam, cs_map_change_t *out, uint32_t cap, uint32_t *n_out);

/* The counters (monotonic from cs_slam_init). NULL for a NULL slam; for a state not initialised the
 * pointer is valid but the values mean nothing. */
const cs_counters_t *cs_slam_counters(const cs_slam_t *slam);

/* FastSLAM: effective particle count after the last frame; EKF: 1. 0.0 for NULL or not initialised. */
double cs_slam_neff(const cs_slam_t *slam);

/* The odometry calibration learnt so far (gyro bias, rear-wheel yaw scale and offset, steering offset,
 * understeer gradient) with 1-sigma uncertainties.
 * Returns: CS_OK; CS_E_ARG (slam or out NULL); CS_E_STATE (not initialised). */
CS_NODISCARD cs_status_t cs_slam_calibration(const cs_slam_t *slam, cs_calibration_t *out);

/* The input is over (the end of a replay, a car that stopped): a back-end solve still running in its
 * per-frame slices runs to its end now and its map is adopted, as the next frames would have done. Not for
 * the real-time loop: it takes up to the whole solve's time at once (bounded by be_max_iterations per round
 * and the merge rounds). Returns: CS_OK (also when nothing was running); CS_E_ARG (slam NULL);
 * CS_E_STATE (not initialised). */
CS_NODISCARD cs_status_t cs_slam_finish(cs_slam_t *slam);

/* The lap-closure back-end's mode, closure and last solve (see docs/backend.md).
 * Returns: CS_OK; CS_E_ARG (slam or out NULL); CS_E_STATE (not initialised). */
CS_NODISCARD cs_status_t cs_slam_backend_status(const cs_slam_t *slam, cs_backend_status_t *out);

/* A known map to localise on: a saved map, a checkpoint, a known layout (skidpad, acceleration). */
typedef struct {
    const cs_landmark_t *cones; /* world frame, with covariances; ids are kept */
    uint32_t n_cones;
    const cs_calibration_t *calibration; /* NULL: learn the odometry calibration from scratch */
    cs_pose_t pose_hint;                 /* where the car probably is ... */
    double hint_radius_m;                /* ... within this distance (< 0: anywhere on the map) */
    double hint_yaw_rad;                 /* ... and this heading error (>= pi: any heading) */
    bool keep_mapping;                   /* map cones beyond the known ones (else localise only) */
    /* A resume after a gap (a checkpoint's pose, the car driving on meanwhile): the time the hint held
     * (0: at the first odometry sample, no gap). Later, the core moves the hint on to its first odometry
     * sample at that sample's speed and yaw rate, and widens the window over the gap dt by
     * min(hint_max_accel_mps2 dt^2 / 2, hint_max_speed_mps dt) + 5 % of the distance moved, and the
     * heading's by min(hint_max_yaw_accel_radps2 dt^2 / 2, hint_max_yaw_rate_radps dt). */
    cs_time_us_t hint_stamp_us;
    double hint_max_speed_mps;
    double hint_max_accel_mps2;
    double hint_max_yaw_rate_radps;
    double hint_max_yaw_accel_radps2;
} cs_known_map_t;

/* After cs_slam_init and before the first frame: take map as the fixed map and localise on it. The
 * pose is searched for over the first frames (within the hint) and tracked on the map once found; see
 * cs_slam_backend_status for the mode.
 * Returns: CS_OK; CS_E_ARG (slam, map or map->cones NULL, n_cones 0, a non-finite value, a bad tag, and
 * the cases below); CS_E_STATE (not initialised, a map already loaded, frames already processed);
 * CS_E_FULL (more cones than the filter has slots: CS_MAX_LANDMARKS, EKF CS_EKF_MAX_SLOTS). The checks
 * run in that order: a state error wins over a bad map.
 *
 * In detail (docs/backend.md, "Known maps and re-localisation"):
 * - The map and calibration are copied; nothing is kept of the caller's buffers. Nothing changes unless
 *   every check passes. CS_E_ARG also for n_cones == 0, a variance < 0 or |cov_xy| > sqrt(xx yy), a
 *   heading window < 0, a calibration sigma < 0, a gap bound (hint_max_*) < 0 or not finite, a
 *   hint_stamp_us < 0; CS_E_STATE also for a state not initialised or a map
 *   already loaded. Odometry before the load is fine (a given calibration replaces what it taught).
 * - Ids: a cone keeps its id when its slot (id % CS_MAX_LANDMARKS) is one of the filter's and no earlier
 *   cone of the list has it; the others get new ids. Variances are floored at (2 cm)^2. n_obs and
 *   confirmed are informational: every loaded cone is confirmed and fixed.
 * - pose_hint is the car's pose at the first odometry sample (or, with hint_stamp_us, at that time; see
 *   above: the window is then judged at the first frame). hint_radius_m == 0 and hint_yaw_rad == 0 (after
 *   the gap's widening): the pose is given; the filter starts there, certain, localising from the first
 *   frame. Otherwise frames are held
 *   (not fused, nothing mapped) until the search finds the pose; reloc_failed reports a search that has
 *   not found it within params.reloc_max_travel_m / reloc_max_time_s.
 * - keep_mapping false: localisation only, no cone is added. true: the known cones stay fixed, and cones
 *   are added where nothing is mapped (FastSLAM: beyond localise_clearance_m of a fixed cone).
 * - With a known map the back-end records nothing, searches no lap closure and re-solves nothing: the
 *   loaded map is the reference for the whole run. */
CS_NODISCARD cs_status_t cs_slam_load_map(cs_slam_t *slam, const cs_known_map_t *map);

#ifdef __cplusplus
}
#endif

#endif
