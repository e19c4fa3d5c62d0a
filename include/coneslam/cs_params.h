/*
 * coneslam tunables: one struct, documented defaults and units, and a table that describes every
 * field (name, unit, default, allowed range) so a config-file reader can map keys onto it and report
 * an out-of-range value by name without knowing the fields itself.
 *
 * Contract: pure data. cs_params_default() fills the defaults, cs_params_check() validates a struct
 * against the table. Parameters are read at start-up only; the core copies them at cs_slam_init().
 */
#ifndef CONESLAM_CS_PARAMS_H
#define CONESLAM_CS_PARAMS_H

#include <stddef.h>
#include <stdint.h>

#include "coneslam/cs_types.h"

typedef struct {
    /* --- vehicle geometry (defaults: an ADS-DV-like car) --- */
    double wheelbase_m;    /* rear axle to front axle */
    double wheel_radius_m; /* rolling radius: wheel rad/s * this = m/s */
    double track_width_m;  /* left to right wheel centre */

    /* --- odometry plausibility --- */
    double odom_max_speed_mps; /* a wheel faster than this is rejected as absurd */
    double odom_max_steer_rad; /* a road-wheel angle beyond this is rejected */

    /* --- motion noise: variances that grow with distance, time and turning (random walks), so the
     *     uncertainty after a stretch of road does not depend on how often frames arrive --- */
    double noise_along_m2_per_m;           /* along-track variance per metre driven (m^2/m) */
    double noise_along_slip_m2_per_m_mps2; /* more along-track variance per metre, per m/s^2 of |acceleration| */
    double noise_cross_m2_per_m;           /* across-track variance per metre driven (m^2/m) */
    double noise_yaw_rad2_per_m;           /* heading variance per metre driven (rad^2/m) */
    double noise_yaw_rad2_per_s;           /* heading variance per second: what the calibration has not learnt yet */
    double noise_yaw_rad2_per_rad;         /* heading variance per radian turned (yaw-rate scale errors) */

    /* --- odometry sensors --- */
    double steer_sigma_rad;       /* steering measurement sigma (noise, not offset) */
    double yaw_rate_sigma_radps;  /* gyro white-noise sigma per sample */
    double wheel_speed_sigma_mps; /* one wheel's speed sigma per sample (noise and quantisation) */
    double kin_model_sigma_rel;   /* relative error of the kinematic yaw rate beyond the understeer model */

    /* --- odometry self-calibration (src/cs_calib.h): prior sigmas of each learnt error --- */
    uint32_t calib_enabled;               /* 1: learn the errors below online; 0: trust the nominal car */
    double gyro_bias_sigma_radps;         /* prior sigma of the gyro bias */
    double gyro_bias_walk_radps;          /* random walk of the gyro bias per sqrt(second) (rad/s/sqrt(s)) */
    double wheel_diff_scale_sigma;        /* prior sigma of the rear-wheel yaw scale (track width, radii) */
    double wheel_diff_offset_sigma_radpm; /* prior sigma of the rear-wheel yaw per m/s (left/right radius mismatch) */
    double steer_offset_sigma_rad;        /* prior sigma of the steering sensor's offset */
    double
        understeer_sigma_radpmps2; /* prior sigma of the understeer gradient (rad per m/s^2 of lateral acceleration) */
    double calib_heading_corr_s;   /* heading noise per second += this x the yaw-rate calibration's variance */
    uint32_t speed_scale_from_wheel_yaw; /* 1: correct the speed by the rear-wheel yaw scale (radius error) */
    double calib_min_speed_mps;          /* moving slower than this (but not standing) teaches nothing */
    double calib_max_lat_accel_mps2;     /* the steering model is learnt from only below this lateral acceleration */

    /* --- sensor sync --- */
    int64_t sync_max_extrapolation_us; /* frame stamp may lead the newest odometry by at most this */

    /* --- perception model --- */
    double obs_sigma_range_m;     /* range sigma of a detection (thesis: 0.1 m) */
    double obs_sigma_bearing_rad; /* bearing sigma of a detection (thesis: 0.1 rad) */
    double obs_min_range_m;       /* closer detections are rejected (bearing is singular at 0) */
    double obs_max_range_m;       /* farther detections are rejected; also the visibility range */
    double obs_fov_rad;           /* full horizontal field of view, for the life-cycle's visibility */
    double obs_found_max_range_m; /* only detections this close found a landmark (far ones only update) */

    /* --- data association --- */
    double assoc_gate_chi2;       /* Mahalanobis^2 under which an observation updates a landmark */
    double new_landmark_chi2;     /* Mahalanobis^2 over which (to every landmark) it creates one */
    double assoc_search_radius_m; /* Euclidean radius in which candidates are looked for */
    double assoc_ambiguity_d2;    /* a match needs the runner-up this much Mahalanobis^2 worse, or is ambiguous */
    double assoc_tag_mismatch_d2; /* Mahalanobis^2 penalty of matching a landmark of another colour */
    double grid_cell_m;           /* spatial hash cell edge */

    /* --- landmark life-cycle --- */
    uint32_t lm_confirm_obs;          /* observations after which a tentative landmark is confirmed */
    uint32_t lm_tentative_max_misses; /* a tentative landmark missed this often while visible is removed */
    uint32_t lm_confirmed_max_misses; /* a confirmed one missed this often in a row while visible is removed */
    uint32_t lm_keep_obs;             /* a confirmed landmark seen this often is never removed for misses */
    double lm_visible_margin;         /* visibility uses this fraction of max range and of the FOV */

    /* --- FastSLAM 2.0 --- */
    uint32_t n_particles;           /* <= CS_MAX_PARTICLES */
    double resample_neff_ratio;     /* resample when N_eff < ratio * n_particles */
    double new_landmark_log_weight; /* log-likelihood credited to an observation that founds a landmark */

    /* --- EKF SLAM --- */
    uint32_t ekf_max_landmarks; /* <= CS_EKF_MAX_LANDMARKS */

    /* --- lap-closure back-end (src/backend/, docs/backend.md) --- */
    uint32_t be_enabled;         /* 1: record keyframes, detect the lap closure, smooth, adopt the map */
    double be_keyframe_dist_m;   /* a frame becomes a keyframe after this much driving ... */
    double be_keyframe_turn_rad; /* ... or this much turning since the last one */
    double be_record_radius_m;   /* an observation is recorded against the nearest mapped cone this close */
    double
        closure_start_travel_m;  /* > 0: the closure is the return to the start: stored cones first seen within this */
    double closure_min_travel_m; /* a stored cone takes part in a closure only if first seen this much driving ago */
    double closure_local_travel_m; /* the cones seen over this much recent driving form the local map */
    uint32_t closure_min_matches;  /* cones the local map must share with the stored map */
    double closure_drift_frac;     /* search window: this fraction of the driving between the two sightings ... */
    double closure_min_window_m;   /* ... but at least this */
    double closure_max_rot_rad;    /* heading drift searched, either way */
    double closure_match_radius_m; /* a local cone matches a stored one this close after the fit */
    double closure_max_rms_m;      /* the matched cones' residual after the fit must be below this */
    double
        closure_ambiguity_ratio; /* refused when a rival shift (>= 1.5 m away) explains this fraction of the matches */
    double be_resolve_travel_m;  /* after the closure, the whole record is solved again every this much driving */
    double be_odom_var_scale;    /* between factors: the motion noise's variances times this */
    uint32_t be_max_iterations;  /* Gauss-Newton (Levenberg-Marquardt) iterations per solve */
    double be_work_per_frame;    /* multiply-adds the solver may spend per frame (its real-time slice) */
    double be_huber_k;           /* range-bearing factors: Huber threshold in sigmas */
    double be_gyro_bias_sigma_radps; /* prior sigmas of the calibration residuals the back-end estimates */
    double be_curvature_sigma_radpm;
    uint32_t be_heading_fix;  /* 1: each stretch's heading re-corrected with the gyro bias known at the solve */
    uint32_t be_closure_jump; /* 1: an accepted closure moves the filter's pose onto the start's cones at once */
    double be_speed_scale_sigma;
    double be_slip_sigma_pmps2;
    double be_merge_radius_m;        /* after the solve, cones of one colour this close are one cone */
    uint32_t localise_after_closure; /* 1: the adopted map is fixed (localisation); 0: mapping goes on */
    double localise_clearance_m;     /* localising, a detection founds a cone only this far from every fixed one */

    /* --- re-localisation on a known map (cs_slam_load_map, docs/backend.md) --- */
    uint32_t reloc_min_cones;          /* local cones (seen twice) before the pose is searched for ... */
    double reloc_min_travel_m;         /* ... and driving (0: search from standstill) */
    double reloc_local_travel_m;       /* the local map keeps the cones seen over this much recent driving */
    double reloc_retry_travel_m;       /* a search that found nothing is run again after this much more driving */
    double reloc_max_travel_m;         /* not found after this much driving ... */
    double reloc_max_time_s;           /* ... or this much time since the first frame: reloc_failed */
    double reloc_rot_step_rad;         /* rotation step of the vote */
    double reloc_work_per_frame;       /* work units (pair tests) the search may spend per frame */
    double reloc_match_radius_m;       /* a local cone matches a known one this close after the fit */
    uint32_t reloc_min_matches;        /* cones that must match 1:1 ... */
    double reloc_min_match_frac;       /* ... and this fraction of the local map */
    double reloc_max_rms_m;            /* the matched cones' RMS residual after the fit must be below this */
    double reloc_ambiguity_ratio;      /* refused when a rival pose (1.5 m or 0.2 rad away) matches this fraction */
    double reloc_direct_radius_m;      /* a hint within this radius (>= 0; -1: never) ... */
    double reloc_direct_yaw_rad;       /* ... and heading window is informative: the direct search */
    uint32_t reloc_direct_min_matches; /* the direct search: known cones matched (each by two detections) */

    /* --- map-update message --- */
    double map_update_threshold_m; /* a landmark is reported UPDATED once it moved more than this */
} cs_params_t;

typedef enum {
    CS_PARAM_DOUBLE = 0,
    CS_PARAM_U32 = 1,
    CS_PARAM_I64 = 2
} cs_param_type_t;

typedef struct {
    const char *name;    /* the field's name; also the config-file key */
    const char *section; /* the config-file section it is written under */
    const char *unit;    /* "m", "rad", "1", ... */
    const char *doc;     /* one line */
    cs_param_type_t type;
    size_t offset; /* offsetof(cs_params_t, field) */
    double def;
    double min; /* inclusive */
    double max; /* inclusive */
} cs_param_info_t;

/* The table of every field, in declaration order. *count receives its length. */
const cs_param_info_t *cs_params_table(uint32_t *count);
/* The entry of the field called name; NULL when there is none (or name is NULL). */
const cs_param_info_t *cs_params_find(const char *name);

void cs_params_default(cs_params_t *params);

/* Reads/writes one field as a double through its table entry. */
double cs_params_get(const cs_params_t *params, const cs_param_info_t *info);
void cs_params_set(cs_params_t *params, const cs_param_info_t *info, double value);

/* Checks every field against its range and the cross-field rules (e.g. new_landmark_chi2 >=
 * assoc_gate_chi2). bad and msg may be NULL; *bad is set to NULL first.
 * Returns: CS_OK; CS_E_ARG (params NULL); CS_E_PARAM (a field out of range: *bad is its entry, or a
 * cross-field rule broken: *bad stays NULL; msg explains either). */
CS_NODISCARD cs_status_t cs_params_check(const cs_params_t *params, const cs_param_info_t **bad, char *msg,
                                         size_t msg_len);

#endif
