/* The parameter table: defaults, units and ranges of every cs_params_t field, in one place. */
#include "coneslam/cs_params.h"

#include <stdio.h>
#include <string.h>

#define P_D(sec, field, unit, def, lo, hi, doc) \
    { #field, sec, unit, doc, CS_PARAM_DOUBLE, offsetof(cs_params_t, field), def, lo, hi }
#define P_U(sec, field, unit, def, lo, hi, doc) \
    { #field, sec, unit, doc, CS_PARAM_U32, offsetof(cs_params_t, field), def, lo, hi }
#define P_I(sec, field, unit, def, lo, hi, doc) \
    { #field, sec, unit, doc, CS_PARAM_I64, offsetof(cs_params_t, field), def, lo, hi }

static const cs_param_info_t k_table[] = {
    P_D("vehicle", wheelbase_m, "m", 1.530, 0.5, 5.0, "rear axle to front axle (ADS-DV: 1.530 m)"),
    P_D("vehicle", wheel_radius_m, "m", 0.253, 0.05, 1.0, "rolling radius; wheel rad/s times this is m/s"),
    P_D("vehicle", track_width_m, "m", 1.201, 0.3, 3.0, "left to right wheel centre (ADS-DV: 1.201 m)"),

    P_D("motion", odom_max_speed_mps, "m/s", 40.0, 1.0, 150.0, "a wheel speed above this is rejected"),
    P_D("motion", odom_max_steer_rad, "rad", 0.6, 0.05, 1.5, "a road-wheel angle beyond this is rejected"),
    P_D("motion", noise_along_m2_per_m, "m^2/m", 4e-5, 0.0, 1.0,
        "along-track variance per metre driven (random walk: sigma 6 mm after 1 m, 2 cm after 10 m)"),
    P_D("motion", noise_along_slip_m2_per_m_mps2, "m^2/m/(m/s^2)", 4e-5, 0.0, 1.0,
        "more along-track variance per metre driven, per m/s^2 of acceleration (wheel slip)"),
    P_D("motion", noise_cross_m2_per_m, "m^2/m", 1e-5, 0.0, 1.0, "across-track variance per metre driven"),
    P_D("motion", noise_yaw_rad2_per_m, "rad^2/m", 1e-7, 0.0, 1.0, "heading variance per metre driven"),
    P_D("motion", noise_yaw_rad2_per_s, "rad^2/s", 2e-7, 0.0, 1.0,
        "heading variance per second, beyond what the calibration says it has not learnt"),
    P_D("motion", noise_yaw_rad2_per_rad, "rad^2/rad", 1e-6, 0.0, 1.0,
        "heading variance per radian turned (yaw-rate scale errors)"),
    P_D("motion", steer_sigma_rad, "rad", 0.002, 1e-5, 0.5, "steering measurement noise sigma"),
    P_D("motion", yaw_rate_sigma_radps, "rad/s", 0.005, 1e-5, 1.0, "gyro white-noise sigma per sample"),
    P_D("motion", wheel_speed_sigma_mps, "m/s", 0.015, 1e-5, 1.0,
        "one wheel's speed sigma per sample (noise and quantisation; ADS-DV: 1 rpm = 0.026 m/s)"),
    P_D("motion", kin_model_sigma_rel, "1", 0.05, 0.0, 1.0,
        "relative error of the kinematic yaw rate that the understeer model leaves"),

    P_U("calibration", calib_enabled, "1", 1.0, 0.0, 1.0,
        "1: learn gyro bias, rear-wheel yaw scale/offset, steering offset and understeer online"),
    P_D("calibration", gyro_bias_sigma_radps, "rad/s", 0.01, 0.0, 1.0, "prior sigma of the gyro bias"),
    P_D("calibration", gyro_bias_walk_radps, "rad/s/sqrt(s)", 1e-4, 0.0, 0.1, "random walk of the gyro bias"),
    P_D("calibration", wheel_diff_scale_sigma, "1", 0.03, 0.0, 1.0,
        "prior sigma of the rear-wheel yaw scale (effective track width, radii)"),
    P_D("calibration", wheel_diff_offset_sigma_radpm, "rad/m", 0.005, 0.0, 1.0,
        "prior sigma of the rear-wheel yaw per m/s of speed (left/right rolling-radius mismatch)"),
    P_D("calibration", steer_offset_sigma_rad, "rad", 0.02, 0.0, 0.5, "prior sigma of the steering sensor's offset"),
    P_D("calibration", understeer_sigma_radpmps2, "rad/(m/s^2)", 0.005, 0.0, 1.0,
        "prior sigma of the understeer gradient (0.005: 2.8 deg/g)"),
    P_D("calibration", calib_heading_corr_s, "s", 1.0, 0.0, 100.0,
        "heading variance per second += this x the variance of the yaw-rate calibration (its unlearnt error "
        "as a random walk of this correlation time)"),
    P_U("calibration", speed_scale_from_wheel_yaw, "1", 1.0, 0.0, 1.0,
        "1: scale the speed by the rear-wheel yaw scale learnt against the gyro (a rolling-radius error; "
        "assumes the track width is right, which a tape measure gets to 0.5 %)"),
    P_D("calibration", calib_min_speed_mps, "m/s", 1.0, 0.0, 50.0,
        "moving slower than this (but not standing) teaches the calibration nothing"),
    P_D("calibration", calib_max_lat_accel_mps2, "m/s^2", 6.0, 0.0, 50.0,
        "the steering model is learnt only below this lateral acceleration (tyres well below the limit)"),

    P_I("sync", sync_max_extrapolation_us, "us", 100000.0, 0.0, 2000000.0,
        "a frame may lead the newest odometry by at most this"),

    P_D("perception", obs_sigma_range_m, "m", 0.1, 1e-4, 5.0, "range sigma of a detection"),
    P_D("perception", obs_sigma_bearing_rad, "rad", 0.1, 1e-5, 1.0, "bearing sigma of a detection"),
    P_D("perception", obs_min_range_m, "m", 0.5, 0.05, 10.0, "closer detections are rejected"),
    P_D("perception", obs_max_range_m, "m", 20.0, 1.0, 200.0, "farther detections are rejected"),
    P_D("perception", obs_fov_rad, "rad", 1.92, 0.1, 6.2832, "full horizontal field of view"),
    P_D("perception", obs_found_max_range_m, "m", 200.0, 0.05, 200.0,
        "only detections within this range found a landmark; farther ones only update"),

    P_D("association", assoc_gate_chi2, "1", 9.21, 0.1, 1000.0,
        "Mahalanobis^2 under which an observation updates a landmark (9.21: 99 %, 2 dof)"),
    P_D("association", new_landmark_chi2, "1", 25.0, 0.1, 10000.0,
        "Mahalanobis^2 over which, to every landmark, an observation founds a new one"),
    P_D("association", assoc_search_radius_m, "m", 3.0, 0.1, 50.0, "radius searched for candidates"),
    P_D("association", assoc_ambiguity_d2, "1", 4.0, 0.0, 1000.0,
        "a match is ambiguous unless the runner-up landmark is this much Mahalanobis^2 worse"),
    P_D("association", assoc_tag_mismatch_d2, "1", 8.0, 0.0, 10000.0,
        "Mahalanobis^2 penalty for matching a landmark of another colour (swapped tags)"),
    P_D("association", grid_cell_m, "m", 2.0, 0.1, 100.0, "spatial hash cell edge"),

    P_U("lifecycle", lm_confirm_obs, "1", 3.0, 1.0, 1000.0, "observations that confirm a landmark"),
    P_U("lifecycle", lm_tentative_max_misses, "1", 3.0, 1.0, 1000.0,
        "misses while visible that remove a tentative landmark"),
    P_U("lifecycle", lm_confirmed_max_misses, "1", 15.0, 1.0, 100000.0,
        "misses in a row while visible that remove a confirmed landmark"),
    P_U("lifecycle", lm_keep_obs, "1", 10.0, 1.0, 100000.0,
        "a confirmed landmark seen this often is never removed for misses (a drift or an occlusion is no reason)"),
    P_D("lifecycle", lm_visible_margin, "1", 0.8, 0.1, 1.0,
        "fraction of max range and FOV inside which a landmark counts as visible"),

    P_U("fastslam", n_particles, "1", (CS_MAX_PARTICLES < 100 ? (double)CS_MAX_PARTICLES : 100.0), 1.0,
        (double)CS_MAX_PARTICLES, "particles"),
    P_D("fastslam", resample_neff_ratio, "1", 0.5, 0.0, 1.0, "resample when N_eff < ratio * particles"),
    P_D("fastslam", new_landmark_log_weight, "1", -6.0, -1000.0, 0.0,
        "log-likelihood credited to an observation that founds a landmark"),

    P_U("ekf", ekf_max_landmarks, "1", (double)CS_EKF_MAX_LANDMARKS, 1.0, (double)CS_EKF_MAX_LANDMARKS,
        "landmarks in the joint state"),

    P_U("backend", be_enabled, "1", 1.0, 0.0, 1.0,
        "1: record keyframes, detect the lap closure, smooth the lap and adopt the corrected map"),
    P_D("backend", be_keyframe_dist_m, "m", 2.0, 0.05, 50.0, "a frame becomes a keyframe after this much driving"),
    P_D("backend", be_keyframe_turn_rad, "rad", 0.2, 0.01, 3.0, "... or after this much turning"),
    P_D("backend", be_record_radius_m, "m", 1.0, 0.05, 10.0,
        "an observation is recorded against the nearest mapped cone of its colour this close"),
    P_D("backend", closure_start_travel_m, "m", 60.0, 0.0, 100000.0,
        "> 0: a closure is the return to the start: only cones first seen this close to it (in driving) are matched"),
    P_D("backend", closure_min_travel_m, "m", 60.0, 1.0, 100000.0,
        "a stored cone takes part in a closure only if first seen this much driving ago"),
    P_D("backend", closure_local_travel_m, "m", 50.0, 1.0, 1000.0,
        "the cones seen over this much recent driving form the local map matched at a closure"),
    P_U("backend", closure_min_matches, "1", 10.0, 3.0, 1000.0, "cones the local map must share with the stored map"),
    P_D("backend", closure_drift_frac, "1", 0.03, 0.0, 1.0,
        "closure search window: this fraction of the driving between the two sightings ..."),
    P_D("backend", closure_min_window_m, "m", 3.0, 0.1, 1000.0, "... but at least this"),
    P_D("backend", closure_max_rot_rad, "rad", 0.1, 0.0, 0.5, "heading drift searched at a closure, either way"),
    P_D("backend", closure_match_radius_m, "m", 0.8, 0.05, 10.0,
        "a local cone matches a stored one this close after the fit"),
    P_D("backend", closure_max_rms_m, "m", 0.35, 0.01, 10.0,
        "the matched cones' RMS residual after the fit must be below this"),
    P_D("backend", closure_ambiguity_ratio, "1", 0.7, 0.0, 1.0,
        "a closure is refused when a rival shift 1.5 m or more away explains this fraction of its matches"),
    P_D("backend", be_resolve_travel_m, "m", 200.0, 1.0, 100000.0,
        "after the closure the whole record is solved again every this much driving (each lap sharpens the map)"),
    P_D("backend", be_odom_var_scale, "1", 1.0, 0.01, 1e4, "between factors: the motion noise's variances times this"),
    P_U("backend", be_max_iterations, "1", 10.0, 1.0, 1000.0,
        "Levenberg-Marquardt iterations per round of a solve (a round ends with re-association and merging)"),
    P_D("backend", be_work_per_frame, "1", 5e5, 1e4, 1e10,
        "multiply-adds the solver may spend per frame (its real-time slice)"),
    P_D("backend", be_huber_k, "1", 2.0, 0.1, 100.0, "range-bearing factors: Huber threshold in sigmas"),
    P_D("backend", be_gyro_bias_sigma_radps, "rad/s", 1e-6, 1e-6, 1.0,
        "prior sigma of the gyro-bias residual on top of the online calibration (freed, it turned whole laps)"),
    P_D("backend", be_curvature_sigma_radpm, "rad/m", 1e-6, 1e-6, 1.0,
        "prior sigma of the heading-per-metre residual on top of the online calibration (likewise)"),
    P_U("backend", be_heading_fix, "1", 1.0, 0.0, 1.0,
        "1: re-correct each stretch's heading with the gyro bias as known at the solve (docs/backend.md)"),
    P_U("backend", be_closure_jump, "1", 1.0, 0.0, 1.0,
        "1: an accepted closure moves the filter's pose by the closure's correction at once (docs/backend.md)"),
    P_D("backend", be_speed_scale_sigma, "1", 0.02, 1e-6, 1.0, "prior sigma of the distance-scale residual"),
    P_D("backend", be_slip_sigma_pmps2, "1/(m/s^2)", 0.01, 1e-6, 1.0,
        "prior sigma of the wheel slip the back-end estimates (distance over-read per m/s^2 of acceleration)"),
    P_D("backend", be_merge_radius_m, "m", 0.5, 0.0, 5.0,
        "after the solve, cones of one colour this close are one cone"),
    P_U("backend", localise_after_closure, "1", 1.0, 0.0, 1.0,
        "1: the adopted map is fixed and the pose tracked against it; 0: mapping goes on after the closure"),
    P_D("backend", localise_clearance_m, "m", 2.0, 0.0, 50.0,
        "localising on the fixed map, a detection founds a new cone only this far from every fixed one"),

    P_U("reloc", reloc_min_cones, "1", 8.0, 3.0, (double)CS_RELOC_LOCAL,
        "on a known map: local cones (each seen twice) gathered before the pose is searched for ..."),
    P_D("reloc", reloc_min_travel_m, "m", 0.0, 0.0, 1000.0, "... and driving before it (0: search from standstill)"),
    P_D("reloc", reloc_local_travel_m, "m", 40.0, 1.0, 1000.0,
        "the local map keeps the cones seen over this much recent driving"),
    P_D("reloc", reloc_retry_travel_m, "m", 4.0, 0.1, 1000.0,
        "a search that found no pose is run again after this much more driving"),
    P_D("reloc", reloc_max_travel_m, "m", 150.0, 1.0, 100000.0,
        "the pose not found after this much driving ... (reloc_failed: the node raises a fault)"),
    P_D("reloc", reloc_max_time_s, "s", 60.0, 0.1, 100000.0, "... or this much time since the first frame"),
    P_D("reloc", reloc_rot_step_rad, "rad", 0.02, 0.002, 0.2, "rotation step of the pose vote"),
    P_D("reloc", reloc_work_per_frame, "1", 2e5, 1e3, 1e10,
        "work units the search may spend per frame (one unit: one pair test of the vote, about 5 ns)"),
    P_D("reloc", reloc_match_radius_m, "m", 0.8, 0.05, 10.0,
        "a local cone matches a known one this close after the fit"),
    P_U("reloc", reloc_min_matches, "1", 8.0, 3.0, 1000.0, "cones that must match one-to-one for a pose ..."),
    P_D("reloc", reloc_min_match_frac, "1", 0.6, 0.0, 1.0, "... and this fraction of the local map's cones"),
    P_D("reloc", reloc_max_rms_m, "m", 0.2, 0.01, 10.0,
        "the matched cones' RMS residual after the fit must be below this"),
    P_D("reloc", reloc_ambiguity_ratio, "1", 0.8, 0.0, 1.0,
        "a pose is refused when a rival 1.5 m or 0.2 rad away matches this fraction of its cones (a symmetric track)"),
    P_D("reloc", reloc_direct_radius_m, "m", 30.0, -1.0, 1000.0,
        "a hint this narrow (radius >= 0; 30: a resume within 1 s at 30 m/s) ... (-1: never)"),
    P_D("reloc", reloc_direct_yaw_rad, "rad", 2.0, 0.0, 4.0,
        "... and heading window is informative: the pose is fitted on the first frames' detections, no placed local "
        "map awaited"),
    P_U("reloc", reloc_direct_min_matches, "1", 6.0, 3.0, 1000.0,
        "the direct search: known cones each matched by two detections (a straight from a standing start: 3 pairs)"),
    P_D("map", map_update_threshold_m, "m", 0.05, 0.0, 10.0, "movement after which a landmark is UPDATED"),
};

const cs_param_info_t *cs_params_table(uint32_t *count) {
    if (count != NULL) {
        *count = (uint32_t)(sizeof k_table / sizeof k_table[0]);
    }
    return k_table;
}

const cs_param_info_t *cs_params_find(const char *name) {
    if (name == NULL) {
        return NULL;
    }
    for (size_t i = 0; i < sizeof k_table / sizeof k_table[0]; i++) {
        if (strcmp(k_table[i].name, name) == 0) {
            return &k_table[i];
        }
    }
    return NULL;
}

double cs_params_get(const cs_params_t *params, const cs_param_info_t *info) {
    const unsigned char *base = (const unsigned char *)params + info->offset;
    switch (info->type) {
    case CS_PARAM_U32: {
        uint32_t v;
        memcpy(&v, base, sizeof v);
        return (double)v;
    }
    case CS_PARAM_I64: {
        int64_t v;
        memcpy(&v, base, sizeof v);
        return (double)v;
    }
    case CS_PARAM_DOUBLE:
    default: {
        double v;
        memcpy(&v, base, sizeof v);
        return v;
    }
    }
}

void cs_params_set(cs_params_t *params, const cs_param_info_t *info, double value) {
    unsigned char *base = (unsigned char *)params + info->offset;
    switch (info->type) {
    case CS_PARAM_U32: {
        uint32_t v = (value <= 0.0) ? 0u : (value >= 4294967295.0) ? UINT32_MAX : (uint32_t)value;
        memcpy(base, &v, sizeof v);
        break;
    }
    case CS_PARAM_I64: {
        int64_t v = (int64_t)value;
        memcpy(base, &v, sizeof v);
        break;
    }
    case CS_PARAM_DOUBLE:
    default: memcpy(base, &value, sizeof value); break;
    }
}

void cs_params_default(cs_params_t *params) {
    if (params == NULL) {
        return;
    }
    memset(params, 0, sizeof *params);
    for (size_t i = 0; i < sizeof k_table / sizeof k_table[0]; i++) {
        cs_params_set(params, &k_table[i], k_table[i].def);
    }
}

cs_status_t cs_params_check(const cs_params_t *params, const cs_param_info_t **bad, char *msg, size_t msg_len) {
    if (bad != NULL) {
        *bad = NULL;
    }
    if (params == NULL) {
        return CS_E_ARG;
    }
    for (size_t i = 0; i < sizeof k_table / sizeof k_table[0]; i++) {
        const cs_param_info_t *info = &k_table[i];
        double v = cs_params_get(params, info);
        /* The negated comparison also rejects NaN. */
        if (!(v >= info->min && v <= info->max)) {
            if (bad != NULL) {
                *bad = info;
            }
            if (msg != NULL && msg_len > 0) {
                snprintf(msg, msg_len, "%s.%s = %.9g is out of range [%.9g, %.9g] %s", info->section, info->name, v,
                         info->min, info->max, info->unit);
            }
            return CS_E_PARAM;
        }
    }
    if (params->new_landmark_chi2 < params->assoc_gate_chi2) {
        if (msg != NULL && msg_len > 0) {
            snprintf(msg, msg_len, "association.new_landmark_chi2 = %.9g must be >= association.assoc_gate_chi2 = %.9g",
                     params->new_landmark_chi2, params->assoc_gate_chi2);
        }
        return CS_E_PARAM;
    }
    if (params->obs_max_range_m <= params->obs_min_range_m) {
        if (msg != NULL && msg_len > 0) {
            snprintf(msg, msg_len, "perception.obs_max_range_m = %.9g must be > perception.obs_min_range_m = %.9g",
                     params->obs_max_range_m, params->obs_min_range_m);
        }
        return CS_E_PARAM;
    }
    return CS_OK;
}
