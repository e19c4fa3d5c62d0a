/*
 * coneslam public types: status codes, poses, odometry samples, cone observations, landmarks.
 *
 * Contract: plain data, no functions with state. SI units, names carry them. Time is int64
 * microseconds on whatever clock the caller's inputs use (the core never reads a clock).
 */
#ifndef CONESLAM_CS_TYPES_H
#define CONESLAM_CS_TYPES_H

#include <stdbool.h>
#include <stdint.h>

#include "coneslam/cs_config.h"

#if defined(__GNUC__)
#define CS_NODISCARD __attribute__((warn_unused_result))
#else
#define CS_NODISCARD
#endif

typedef int64_t cs_time_us_t;

/* 0 is success; every failure is a distinct negative reason. */
typedef enum {
    CS_OK = 0,
    CS_E_ARG = -1,     /* a null pointer or an argument outside its documented range */
    CS_E_PARAM = -2,   /* a cs_params_t field outside its range (cs_params_check names it) */
    CS_E_STATE = -3,   /* call not valid in this state (e.g. not initialised) */
    CS_E_STALE = -4,   /* input older than what was already processed: rejected, counted */
    CS_E_FUTURE = -5,  /* perception stamp too far ahead of the newest odometry: rejected, counted */
    CS_E_NO_ODOM = -6, /* perception frame before any odometry: rejected, counted */
    CS_E_INPUT = -7,   /* non-finite or absurd input value: rejected, counted */
    CS_E_NUMERIC = -8, /* internal only: the back-end's factorisation (src/backend/cs_sky.h) reports a
                             * matrix that is not positive definite to its caller inside the core. No public
                             * function returns it: a failed factorisation skips that update and is counted
                             * (cs_counters_t.numeric_failures, cs_backend_status_t.numeric_failures). */
    CS_E_FULL = -9     /* an output buffer was too small: the rest is kept for the next call */
} cs_status_t;

/* A static string for each code ("unknown status" for any other value). */
const char *cs_status_str(cs_status_t status);

typedef enum {
    CS_ALGO_FASTSLAM2 = 0,
    CS_ALGO_EKF = 1
} cs_algorithm_t;

/* Cone classes as in the EUFS track files and the eufs_msgs cone message. */
typedef enum {
    CS_TAG_UNKNOWN = 0, /* colour not known: matches a landmark of any colour */
    CS_TAG_BLUE = 1,    /* left boundary */
    CS_TAG_YELLOW = 2,  /* right boundary */
    CS_TAG_ORANGE = 3,  /* small orange */
    CS_TAG_BIG_ORANGE = 4,
    CS_TAG_COUNT = 5
} cs_tag_t;

/* "unknown", "blue", "yellow", "orange", "big_orange"; "invalid" for any other value. A static string. */
const char *cs_tag_name(cs_tag_t tag);

/* Rear-axle pose in the world frame; yaw counter-clockwise from +x, in (-pi, pi]. */
typedef struct {
    double x_m;
    double y_m;
    double yaw_rad;
} cs_pose_t;

typedef struct {
    cs_time_us_t stamp_us;
    cs_pose_t pose;
    double cov[3][3]; /* over (x_m, y_m, yaw_rad): m^2, m*rad, rad^2 */
} cs_pose_estimate_t;

/* One odometry sample. Wheel speeds are angular (rad/s, positive forward); the CAN codec converts
 * from the bus's rpm. steer_rad is the road-wheel angle, positive to the left. */
typedef struct {
    cs_time_us_t stamp_us;
    double wheel_fl_radps;
    double wheel_fr_radps;
    double wheel_rl_radps;
    double wheel_rr_radps;
    double steer_rad;
    double yaw_rate_radps; /* used only when has_yaw_rate */
    bool has_yaw_rate;
} cs_odom_sample_t;

/* One detected cone, Cartesian in the vehicle frame (base_footprint: x forward, y left). */
typedef struct {
    double x_m;
    double y_m;
    cs_tag_t tag;
} cs_cone_obs_t;

typedef struct {
    cs_time_us_t stamp_us; /* capture time on the odometry's clock */
    uint32_t n_cones;
    const cs_cone_obs_t *cones;
} cs_frame_t;

/* A mapped cone. id stays the same for the life of the landmark, across resampling. */
typedef struct {
    uint32_t id;
    cs_tag_t tag;
    double x_m;
    double y_m;
    double cov_xx_m2;
    double cov_xy_m2;
    double cov_yy_m2;
    uint32_t n_obs; /* times it was associated (incl. the observation that created it) */
    bool confirmed; /* false while tentative */
} cs_landmark_t;

typedef enum {
    CS_CHANGE_NEW = 0,
    CS_CHANGE_UPDATED = 1,
    CS_CHANGE_REMOVED = 2
} cs_change_kind_t;

/* One entry of the map-update message (/slam/map_updates, docs/topics.md). For REMOVED, the landmark holds the last
 * reported position. */
typedef struct {
    cs_change_kind_t kind;
    cs_landmark_t landmark;
} cs_map_change_t;

/* Counters of everything the core accepted, rejected or clipped. Monotonic from init. New fields go at
 * the end (stats.json and /slam/status name each field; docs/formats.md lists them). */
typedef struct {
    uint64_t odom_accepted;
    uint64_t odom_rejected_stale; /* stamp not after the newest sample */
    uint64_t odom_rejected_input; /* non-finite or absurd values */
    uint64_t frames_accepted;
    uint64_t frames_rejected_stale;  /* stamp not after the last processed frame, or before the history */
    uint64_t frames_rejected_future; /* stamp too far ahead of the newest odometry */
    uint64_t frames_rejected_no_odom;
    uint64_t frames_extrapolated; /* pose at stamp extrapolated from the newest sample */
    uint64_t cones_accepted;
    uint64_t cones_rejected_input; /* non-finite, out of range, or bad tag */
    uint64_t cones_over_capacity;  /* beyond CS_MAX_CONES_PER_FRAME */
    uint64_t landmarks_created;
    uint64_t landmarks_removed;
    uint64_t landmark_capacity_overflow; /* new landmark wanted, no free slot */
    uint64_t associations;
    uint64_t ambiguous_ignored; /* between the association gate and the new-landmark gate */
    uint64_t resamples;
    uint64_t numeric_failures;     /* a landmark update whose innovation covariance could not be inverted, or an
                                       * EKF factorisation that failed: that update was skipped */
    uint64_t odom_ring_folded;     /* ring full: oldest sample folded into the pending motion */
    uint64_t pool_exhausted;       /* FastSLAM: a landmark write found no free block in the copy-on-write pool
                                       * (the pool is sized so this cannot happen; a non-zero count is a bug,
                                       * CS_ASSERT in checked builds): that landmark's update was skipped */
    uint64_t candidates_truncated; /* an observation had more landmarks in its association search radius than
                                       * CS_MAX_CANDIDATES: only the nearest were considered */
    uint64_t visible_truncated;    /* a frame had more landmarks in range of the miss check than
                                       * CS_MAX_VISIBLE: only the nearest were checked for a miss */
} cs_counters_t;

/* What the odometry self-calibration has learnt (src/cs_calib.h), each with its 1-sigma. */
typedef struct {
    double gyro_bias_radps, gyro_bias_sigma_radps;                 /* gyro = yaw rate + this */
    double wheel_diff_scale, wheel_diff_scale_sigma;               /* rear-wheel yaw = rate (1 + this) + ... */
    double wheel_diff_offset_radpm, wheel_diff_offset_sigma_radpm; /* ... + speed * this */
    double steer_offset_rad, steer_offset_sigma_rad;               /* measured steering = true + this */
    double understeer_radpmps2, understeer_sigma_radpmps2;         /* rate = v tan(delta) / (L + this v^2) */
    uint32_t n_standstill;                                         /* samples learnt from standing */
    uint32_t n_moving;                                             /* samples learnt from moving */
    uint32_t n_rejected;                                           /* glitches not learnt from */
} cs_calibration_t;

/* What the filter is doing with its map (the lap-closure back-end, src/backend/). */
typedef enum {
    CS_MODE_MAPPING = 0,     /* building the map; no lap closure accepted yet */
    CS_MODE_CLOSING = 1,     /* a closure was accepted; the back-end is smoothing the lap (a bounded slice per frame) */
    CS_MODE_LOCALISING = 2,  /* the corrected map was adopted: the pose is tracked against it */
    CS_MODE_RELOCALISING = 3 /* a known map was loaded (cs_slam_load_map): the pose on it is being searched for */
} cs_mode_t;

/* "MAPPING", "CLOSING", "LOCALISING", "RELOCALISING"; "invalid" for any other value. A static string. */
const char *cs_mode_name(cs_mode_t mode);

/* The back-end's record and its last solve. */
typedef struct {
    cs_mode_t mode;
    bool solving; /* a solve is running (a bounded slice per frame) or waits to be adopted */
    uint32_t closures_accepted;
    uint32_t closures_rejected;    /* candidates that failed verification (too few matches, ambiguous, residuals) */
    cs_time_us_t closure_stamp_us; /* frame of the accepted closure (0: none) */
    cs_time_us_t adopted_stamp_us; /* frame at which the corrected map was adopted (0: not yet) */
    uint32_t closure_matches;      /* cones matched between the returning car and the stored map */
    double closure_shift_m;        /* drift the closure found: translation ... */
    double closure_rot_rad;        /* ... and rotation of the recent map onto the stored one */
    double closure_rms_m;          /* residual of the matched cones after that fit */
    uint32_t keyframes;            /* poses in the record */
    uint32_t landmarks;            /* cones in the record */
    uint32_t observations;         /* range-bearing factors in the record */
    uint32_t variables;            /* scalar unknowns of the last solve ... */
    uint32_t profile_entries;      /* ... and the entries of its normal equations' profile (of CS_BE_PROFILE) */
    uint32_t iterations;           /* Gauss-Newton iterations of the last solve */
    uint32_t slices;               /* frames the last solve was spread over */
    double cost_initial;           /* robust cost before and after the last solve */
    double cost_final;
    double max_correction_m;      /* largest move of a keyframe by the last solve */
    uint64_t record_overflow;     /* keyframes, observations or landmarks not recorded for lack of room */
    uint64_t frames_solving;      /* frames that ran a slice of a solve */
    uint32_t adoptions;           /* solved maps handed to the filter (the closure's, then one per lap) */
    uint64_t numeric_failures;    /* solves abandoned: factorisation failed or profile over capacity */
    double calib_gyro_bias_radps; /* calibration residuals the back-end estimated on top of the online ones */
    double calib_curvature_radpm;
    double calib_speed_scale;
    double calib_slip_pmps2; /* distance over-read per m/s^2 of acceleration (wheel slip) */
    /* A known map (cs_slam_load_map) and the search for the pose on it (docs/backend.md). */
    bool reloc_loaded;            /* a known map was loaded: no lap closure is searched, the map is not re-solved */
    bool reloc_found;             /* the pose on the known map was found (or given: hint radius and heading 0) */
    bool reloc_failed;            /* not found within reloc_max_travel_m / reloc_max_time_s: the node raises a fault */
    uint32_t reloc_known_cones;   /* cones of the known map in the filter */
    uint32_t reloc_frames;        /* frames held for the search (not fused) before the pose was found */
    uint32_t reloc_searches;      /* searches run over the local map ... */
    uint32_t reloc_rejected;      /* ... and those that found no pose that passed verification */
    uint32_t reloc_local_cones;   /* cones of the local map (the car's odometry frame) at the last search
                                   * (the direct search, an informative hint: the detections it fitted) */
    uint32_t reloc_matches;       /* local cones matched 1:1 onto known cones by the accepted fit (the direct
                                   * search: known cones matched by two detections or more) ... */
    uint32_t reloc_rival_matches; /* ... and by the best rival pose (1.5 m or 0.2 rad away) of the last search */
    double reloc_rms_m;           /* residual of the matched cones after the accepted fit */
    double reloc_travel_m;        /* driving from the first frame to the pose's discovery (or so far) */
    double reloc_gap_s;           /* a resume's gap: the time the hint was moved on over (cs_known_map_t) */
    cs_time_us_t reloc_stamp_us;  /* frame at which the pose was found (0: not yet) */
    uint64_t reloc_work;          /* work units the searches spent (one a vote's pair test) */
} cs_backend_status_t;

#endif
