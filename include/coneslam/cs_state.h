/*
 * coneslam state layout. Public only so that callers can place the state (static storage in the node,
 * no heap): treat every field as private and go through cs_slam.h. Sizes derive from cs_config.h.
 *
 * Thread-safety: none; one state belongs to one thread.
 */
#ifndef CONESLAM_CS_STATE_H
#define CONESLAM_CS_STATE_H

#include <stdbool.h>
#include <stdint.h>

#include "coneslam/cs_config.h"
#include "coneslam/cs_params.h"
#include "coneslam/cs_types.h"

#define CS_SLOT_NONE UINT32_MAX
#define CS_BLOCKS_PER_MAP (CS_MAX_LANDMARKS / CS_LM_BLOCK)
#define CS_BLOCK_POOL (CS_MAX_PARTICLES * CS_BLOCKS_PER_MAP)
#define CS_EKF_DIM (3 + 2 * CS_EKF_MAX_LANDMARKS)
/* Landmarks considered for the life-cycle's miss check in one frame (the nearest ones). */
#define CS_MAX_VISIBLE 256

/* xoshiro256** */
typedef struct {
    uint64_t s[4];
} cs_rng_t;

/* Relative motion expressed in the frame of the pose it starts from. */
typedef struct {
    double dx_m;
    double dy_m;
    double dyaw_rad;
    double dist_m;    /* path length driven (absolute) */
    double turn_rad;  /* heading change accumulated (absolute) */
    double dt_s;      /* time it took */
    double yaw_var_rad2; /* heading variance from the calibration's own uncertainty over the motion */
    double accel_mps2; /* mean longitudinal acceleration over the motion (absolute): wheel slip grows with it */
} cs_motion_t;

/* One odometry sample as the motion model integrates it: the rear-axle speed and the yaw rate that
 * the calibration (cs_calib_t) made of the wheels, the steering and the gyro. */
typedef struct {
    cs_time_us_t stamp_us;
    double speed_mps;
    double yaw_rate_radps;
    double yaw_var_rate_rad2ps; /* heading variance per second that the yaw rate's calibration adds */
} cs_odom_entry_t;

/* Odometry self-calibration (src/cs_calib.h): a Kalman filter over five systematic errors. */
#define CS_CALIB_N 5
enum {
    CS_CAL_GYRO_BIAS = 0,    /* rad/s: gyro = r + b */
    CS_CAL_DIFF_SCALE = 1,   /* 1: rear-wheel yaw = r (1 + s) + v o */
    CS_CAL_DIFF_OFFSET = 2,  /* rad/m: o above (a left/right rolling-radius mismatch) */
    CS_CAL_STEER_OFFSET = 3, /* rad: measured road-wheel angle = true + d0 */
    CS_CAL_UNDERSTEER = 4    /* rad/(m/s^2): r = v tan(delta) / (L + k v^2) */
};

typedef struct {
    double x[CS_CALIB_N];
    double P[CS_CALIB_N][CS_CALIB_N];
    cs_time_us_t last_us;
    bool have_last;
    /* The yaw rate of the samples before this one, low-passed: the regressor of the rate-dependent
     * states. Taking the current sample's own rate would correlate the regressor with the
     * measurement's noise (errors in variables) and drag those states toward -1. */
    double rate_lp_radps;
    uint32_t n_standstill;   /* samples learnt from at standstill */
    uint32_t n_moving;       /* samples learnt from while moving */
    uint32_t n_rejected;     /* innovations too large to be calibration (glitches) */
} cs_calib_t;

typedef struct {
    cs_odom_entry_t ring[CS_ODOM_RING_LEN];
    uint32_t head;             /* index of the oldest entry */
    uint32_t count;
    bool have_base;
    cs_time_us_t base_us;      /* motion is integrated up to here ... */
    cs_motion_t pending;       /* ... and this is the motion from the last frame to base_us */
    bool have_frame;
    cs_time_us_t last_frame_us;
} cs_sync_t;

/* Spatial hash of landmark slots for candidate search. */
typedef struct {
    double cell_m;
    int32_t head[CS_GRID_BUCKETS];
    int32_t next[CS_MAX_LANDMARKS];
    int32_t prev[CS_MAX_LANDMARKS];
    int32_t bucket[CS_MAX_LANDMARKS];
    double x_m[CS_MAX_LANDMARKS];
    double y_m[CS_MAX_LANDMARKS];
    uint8_t in_grid[CS_MAX_LANDMARKS];
} cs_grid_t;

/* One landmark as one particle (or the EKF) believes it. 48 bytes. */
typedef struct {
    double mx_m;
    double my_m;
    double pxx_m2;
    double pxy_m2;
    double pyy_m2;
    uint16_t n_obs;
    uint8_t misses;
    uint8_t flags;
    uint8_t votes[4];  /* colour votes: blue, yellow, orange, big orange */
} cs_lm_t;

#define CS_LM_ACTIVE 1u
#define CS_LM_CONFIRMED 2u

typedef struct {
    cs_lm_t lm[CS_LM_BLOCK];
} cs_lm_block_t;

typedef struct {
    cs_pose_t pose;
    double log_w;
    uint32_t block[CS_BLOCKS_PER_MAP];  /* pool index or CS_SLOT_NONE (no landmark in the block) */
} cs_particle_t;

/* A preprocessed observation. */
typedef struct {
    double x_m;
    double y_m;
    double range_m;
    double bearing_rad;
    cs_tag_t tag;
} cs_obs_t;

/* Association working memory, reused for every particle (kept out of the stack). */
typedef struct {
    uint32_t obs;
    uint32_t slot;
    double d2;
    double det; /* of the innovation covariance, for the importance weight */
} cs_assoc_pair_t;

typedef enum {
    CS_OBS_NEW = 0,       /* far from every landmark: founds one */
    CS_OBS_MATCHED = 1,   /* updates assign[k] */
    CS_OBS_AMBIGUOUS = 2  /* near a landmark but not inside the gate (or its landmark was taken): ignored */
} cs_obs_fate_t;

typedef struct {
    cs_assoc_pair_t pairs[CS_MAX_CONES_PER_FRAME * CS_MAX_CANDIDATES];
    double min_d2[CS_MAX_CONES_PER_FRAME];
    uint32_t assign[CS_MAX_CONES_PER_FRAME];
    cs_obs_fate_t fate[CS_MAX_CONES_PER_FRAME];
} cs_assoc_scratch_t;

/* Landmark slots shared by every particle: a slot is one landmark id across the filter. */
typedef struct {
    uint32_t gen[CS_MAX_LANDMARKS];
    uint8_t used[CS_MAX_LANDMARKS];
    uint8_t gc_queued[CS_MAX_LANDMARKS];
    uint32_t free_stack[CS_MAX_LANDMARKS];
    uint32_t n_free;
    uint32_t gc_queue[CS_MAX_LANDMARKS];
    uint32_t gc_n;
    uint32_t sweep_cursor;
    uint32_t n_used;
} cs_slots_t;

typedef struct {
    uint32_t n_particles;
    uint32_t cur;  /* which particle array is live */
    uint32_t best;
    double neff;
    cs_particle_t parts[2][CS_MAX_PARTICLES];
    uint32_t refcount[CS_BLOCK_POOL];
    uint32_t pool_free[CS_BLOCK_POOL];
    uint32_t n_pool_free;
    cs_slots_t slots;
    cs_grid_t grid;
    /* per-frame scratch */
    uint32_t cand[CS_MAX_CONES_PER_FRAME][CS_MAX_CANDIDATES];
    uint32_t n_cand[CS_MAX_CONES_PER_FRAME];
    double cand_r2_m2[CS_MAX_CONES_PER_FRAME]; /* a particle skips candidates farther than this from the detection */
    uint32_t new_slot[CS_MAX_CONES_PER_FRAME];
    uint32_t visible[CS_MAX_VISIBLE];
    uint32_t n_visible;
    double weights[CS_MAX_PARTICLES];
    uint32_t resample_idx[CS_MAX_PARTICLES];
    uint32_t hit_mark[CS_MAX_LANDMARKS];  /* == mark_counter: associated or founded in this particle's update */
    /* Per-particle cache of a landmark's predicted measurement and innovation covariance: neighbouring
     * cones share candidates, and neither depends on which observation asks (R is the same for all). */
    uint32_t pred_mark[CS_MAX_LANDMARKS]; /* == pred_counter: pred_idx[slot] is valid for this particle */
    uint16_t pred_idx[CS_MAX_LANDMARKS];
    uint32_t pred_counter;
    struct {
        double zr_m, zb_rad;
        double s[2][2];
        bool ok;
    } pred[CS_MAX_CONES_PER_FRAME * CS_MAX_CANDIDATES];
    uint32_t mark_counter;
    uint32_t hi_block;                    /* blocks at or above this have never held a landmark */
    cs_assoc_scratch_t scratch;
    cs_lm_block_t pool[CS_BLOCK_POOL];
} cs_fastslam_t;

typedef struct {
    uint32_t n_lm;
    double x[CS_EKF_DIM];
    cs_lm_t meta[CS_EKF_MAX_LANDMARKS];      /* by state index; mean/cov fields unused */
    uint32_t slot_of[CS_EKF_MAX_LANDMARKS];  /* state index -> slot */
    uint32_t index_of[CS_EKF_MAX_LANDMARKS]; /* slot -> state index or CS_SLOT_NONE */
    uint32_t gen[CS_EKF_MAX_LANDMARKS];
    uint32_t free_stack[CS_EKF_MAX_LANDMARKS];
    uint32_t n_free;
    cs_grid_t grid;
    uint32_t cand[CS_MAX_CONES_PER_FRAME][CS_MAX_CANDIDATES];
    uint32_t n_cand[CS_MAX_CONES_PER_FRAME];
    uint32_t visible[CS_MAX_VISIBLE];
    uint32_t n_visible;
    uint32_t hit_mark[CS_EKF_MAX_LANDMARKS];
    uint32_t mark_counter;
    /* Delayed initialisation: cones seen fewer than lm_confirm_obs times, each a 2x2 estimate from the
     * filter's pose, outside the joint state. */
    cs_lm_t tent[CS_EKF_MAX_TENTATIVE];
    uint32_t tent_hit[CS_EKF_MAX_TENTATIVE]; /* == mark_counter: seen in this frame */
    uint32_t n_tent;
    cs_assoc_scratch_t scratch;
    double work[CS_EKF_DIM * 6];
    double P[CS_EKF_DIM * CS_EKF_DIM];  /* lower triangle is authoritative, row-major, stride CS_EKF_DIM */
} cs_ekf_t;

/* What the map-update message last told the consumer about a slot. */
typedef struct {
    uint32_t id;
    uint8_t reported;
    uint8_t tag;
    double x_m;
    double y_m;
} cs_reported_t;

typedef struct {
    uint32_t magic;
    cs_algorithm_t algorithm;
    cs_params_t params;
    cs_counters_t counters;
    cs_sync_t sync;
    cs_calib_t calib;
    cs_rng_t rng;
    cs_pose_estimate_t estimate;
    uint32_t change_cursor;
    cs_reported_t reported[CS_MAX_LANDMARKS];
    union {
        cs_fastslam_t fs;
        cs_ekf_t ekf;
    } u;
} cs_slam_t;

#endif
