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
    double dist_m;       /* path length driven (absolute) */
    double turn_rad;     /* heading change accumulated (absolute) */
    double dt_s;         /* time it took */
    double yaw_var_rad2; /* heading variance from the calibration's own uncertainty over the motion */
    double accel_mps2;   /* mean longitudinal acceleration over the motion (absolute): wheel slip grows with it */
    /* The gyro bias the yaw rate was corrected with, integrated over the time it was (moving, with a
     * gyro), that time, and the bias estimate's variance integrated the same way: the back-end re-does
     * the correction with what the calibration knows later (cs_be_heading_fix). */
    double gyro_bias_int_rad;
    double gyro_bias_dt_s;
    double gyro_bias_var_int_rad2ps;
} cs_motion_t;

/* One odometry sample as the motion model integrates it: the rear-axle speed and the yaw rate that
 * the calibration (cs_calib_t) made of the wheels, the steering and the gyro. */
typedef struct {
    cs_time_us_t stamp_us;
    double speed_mps;
    double yaw_rate_radps;
    double yaw_var_rate_rad2ps; /* heading variance per second that the yaw rate's calibration adds */
    bool gyro_corrected;        /* yaw_rate is the gyro less gyro_bias_radps (moving, with a gyro) */
    double gyro_bias_radps;     /* the bias estimate it was corrected with, and that estimate's variance */
    double gyro_bias_var_radps2;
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
    uint32_t n_standstill; /* samples learnt from at standstill */
    uint32_t n_moving;     /* samples learnt from while moving */
    uint32_t n_rejected;   /* innovations too large to be calibration (glitches) */
} cs_calib_t;

typedef struct {
    cs_odom_entry_t ring[CS_ODOM_RING_LEN];
    uint32_t head; /* index of the oldest entry */
    uint32_t count;
    bool have_base;
    cs_time_us_t first_us;                        /* the first sample ever: its stamp, speed and yaw rate (a */
    double first_speed_mps, first_yaw_rate_radps; /* resume's gap ends there; folds do not move it) */
    cs_time_us_t base_us;                         /* motion is integrated up to here ... */
    cs_motion_t pending;                          /* ... and this is the motion from the last frame to base_us */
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
    uint8_t votes[4]; /* colour votes: blue, yellow, orange, big orange */
} cs_lm_t;

#define CS_LM_ACTIVE 1u
#define CS_LM_CONFIRMED 2u
#define CS_LM_FIXED 4u /* adopted from the back-end in localisation mode: never moved or removed */

typedef struct {
    cs_lm_t lm[CS_LM_BLOCK];
} cs_lm_block_t;

typedef struct {
    cs_pose_t pose;
    double log_w;
    uint32_t block[CS_BLOCKS_PER_MAP]; /* pool index or CS_SLOT_NONE (no landmark in the block) */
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
    CS_OBS_NEW = 0,      /* far from every landmark: founds one */
    CS_OBS_MATCHED = 1,  /* updates assign[k] */
    CS_OBS_AMBIGUOUS = 2 /* near a landmark but not inside the gate (or its landmark was taken): ignored */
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
    uint32_t cur; /* which particle array is live */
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
    uint32_t hit_mark[CS_MAX_LANDMARKS]; /* == mark_counter: associated or founded in this particle's update */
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
    uint32_t hi_block; /* blocks at or above this have never held a landmark */
    cs_assoc_scratch_t scratch;
    cs_lm_block_t pool[CS_BLOCK_POOL];
} cs_fastslam_t;

typedef struct {
    /* The joint state: the pose and at most ekf_max_landmarks landmarks. */
    uint32_t n_lm;
    double x[CS_EKF_DIM];
    uint32_t slot_of[CS_EKF_MAX_LANDMARKS]; /* state index -> slot */
    /* Slots (landmark ids) span CS_EKF_MAX_SLOTS: a landmark is joint (index_of[slot] is its state index)
     * or FROZEN (index_of[slot] == CS_SLOT_NONE, flags CS_LM_ACTIVE): kept outside the joint state with
     * its mean and 2x2 marginal covariance in lm[slot], still associated through the grid, and its
     * observations update the pose only. A free slot has flags 0. */
    cs_lm_t lm[CS_EKF_MAX_SLOTS];        /* by slot: meta of every landmark; mean/cov of frozen ones */
    uint32_t index_of[CS_EKF_MAX_SLOTS]; /* slot -> state index or CS_SLOT_NONE */
    uint32_t gen[CS_EKF_MAX_SLOTS];
    uint32_t seen_frame[CS_EKF_MAX_SLOTS]; /* frame counter when last associated (or entered) */
    uint32_t hit_mark[CS_EKF_MAX_SLOTS];   /* == mark_counter: associated (or maybe seen) this frame */
    double fej_m[CS_EKF_MAX_SLOTS][2];     /* first estimate of each landmark (the Jacobians' point, CS_EKF_FEJ) */
    double prior_pose[3];                  /* this frame's predicted pose, before its updates (CS_EKF_FEJ) */
    uint32_t free_stack[CS_EKF_MAX_SLOTS];
    uint32_t n_free;
    uint32_t n_frozen;
    uint32_t frame; /* frames updated since init */
    cs_grid_t grid;
    uint32_t cand[CS_MAX_CONES_PER_FRAME][CS_MAX_CANDIDATES];
    uint32_t n_cand[CS_MAX_CONES_PER_FRAME];
    uint32_t visible[CS_MAX_VISIBLE];
    uint32_t n_visible;
    uint32_t mark_counter;
    /* Delayed initialisation: cones seen fewer than lm_confirm_obs times, each a 2x2 estimate from the
     * filter's pose, outside the joint state. */
    cs_lm_t tent[CS_EKF_MAX_TENTATIVE];
    uint32_t tent_hit[CS_EKF_MAX_TENTATIVE]; /* == mark_counter: seen in this frame */
    uint32_t n_tent;
    cs_assoc_scratch_t scratch;
    double work[CS_EKF_DIM * 6];
    double P[CS_EKF_DIM * CS_EKF_DIM]; /* lower triangle is authoritative, row-major, stride CS_EKF_DIM */
} cs_ekf_t;

/* One cone of a corrected map (the back-end's output, handed to a filter to adopt): the slot and
 * generation it had in the filter when the back-end last saw it (so its id survives when the slot
 * still holds it), and its corrected mean, 2x2 covariance, observation count and colour votes. */
typedef struct {
    uint32_t slot;
    uint32_t gen;
    cs_lm_t lm;
} cs_map_lm_t;

/* ---- lap-closure back-end (src/backend/) ---------------------------------------------------- */

/* Calibration residuals the smoother estimates: gyro bias (rad/s), curvature (rad/m), distance scale (1),
 * wheel slip (1/(m/s^2): distance over-read per unit of kinetic-energy change). */
#define CS_BE_CAL_N 4

/* A keyframe: a pose variable of the smoother. */
typedef struct {
    cs_time_us_t stamp_us;
    cs_pose_t fe_pose;   /* the filter's pose here, in the filter's present frame (moved at each adoption) */
    cs_pose_t pose;      /* the variable: initial guess fe_pose, then the solution */
    cs_motion_t odo;     /* odometry from the previous keyframe to this one: the between factor */
    double dyaw_fix_rad; /* added to odo's heading change: the gyro bias re-estimated (cs_be_heading_fix) */
    double travel_m;     /* distance driven from the start to here */
    double speed_mps;    /* the odometry's speed here (the slip factor's regressor is its change) */
    uint32_t obs_first;  /* its range-bearing observations: obs[obs_first .. obs_first + n_obs) */
    uint32_t n_obs;
} cs_be_kf_t;

/* A range-bearing factor's measurement: the detection as a point in its keyframe's frame (a detection
 * of a frame between keyframes is carried there by the odometry since the keyframe), with its range
 * and the direction it was measured in, in that frame (the axes of its noise ellipse). */
typedef struct {
    double x_m;
    double y_m;
    double range_m;
    double bearing_rad;
    uint32_t kf;
    uint32_t lm; /* the cone it was recorded against (re-association may change it) */
    uint8_t tag; /* the detection's colour */
} cs_be_obs_t;

/* A cone variable. */
typedef struct {
    double x_m;
    double y_m;
    uint32_t fe_id;    /* the front end's id of the landmark the observations were recorded against */
    uint32_t first_kf; /* keyframe of its first observation */
    uint32_t last_kf;
    uint32_t n_obs;
    uint32_t n_total;     /* solution: observations of it and of the cones merged into it */
    uint32_t merged_into; /* CS_SLOT_NONE, or the cone a closure or the merge pass found it to be */
    uint16_t votes[4];    /* colour votes of its observations: blue, yellow, orange, big orange */
    double info[3];       /* solution: xx, xy, yy of its information from its own factors */
} cs_be_lm_t;

typedef enum {
    CS_BE_IDLE = 0,    /* recording */
    CS_BE_PREPARE,     /* order the variables, lay out the profile */
    CS_BE_EVALUATE,    /* the robust cost of the estimate (at the start, and of each trial step) */
    CS_BE_LINEARISE,   /* evaluate every factor at the current estimate, fill H and g */
    CS_BE_FACTOR,      /* Cholesky of the damped H, a bounded number of rows per frame */
    CS_BE_STEP,        /* solve, update, accept or reject the step */
    CS_BE_REASSOCIATE, /* move each detection to the solved cone it is nearest, if clearly nearer */
    CS_BE_MERGE,       /* merge cones the solution put on top of each other */
    CS_BE_DONE         /* solved: waiting to be adopted */
} cs_be_phase_t;

typedef struct {
    /* record */
    cs_pose_t start; /* where the filter was started: the prior of keyframe 0 */
    uint32_t n_kf;
    uint32_t n_obs;
    uint32_t n_lm;
    cs_be_kf_t kf[CS_BE_MAX_KEYFRAMES];
    cs_be_obs_t obs[CS_BE_MAX_OBS];
    cs_be_lm_t lm[CS_BE_MAX_LANDMARKS];
    uint32_t lm_of_slot[CS_MAX_LANDMARKS]; /* front-end slot -> record cone (CS_SLOT_NONE) ... */
    uint32_t id_of_slot[CS_MAX_LANDMARKS]; /* ... valid while the slot still holds this id */
    cs_motion_t pending;                   /* odometry since the last keyframe */
    bool recording;
    uint32_t close_countdown; /* keyframes until the next closure search */
    /* closure search scratch */
    uint32_t local[CS_BE_CLOSE_LOCAL];
    uint32_t stored[CS_BE_CLOSE_STORED];
    uint32_t hyp_key[4096];
    uint16_t hyp_count[4096];
    uint32_t hyp_pairs[8 * CS_BE_CLOSE_LOCAL]; /* the refined hypotheses' matches */
    uint32_t pair_local[CS_BE_CLOSE_LOCAL];    /* the accepted hypothesis: local cone i matches stored pair_stored[i] */
    uint32_t pair_stored[CS_BE_CLOSE_LOCAL];
    /* solver: the record as the solve took it (recording continues behind it), the variables in the
     * elimination order, the profile (skyline) of H and its Cholesky factor */
    uint32_t s_kf;
    uint32_t s_obs;
    uint32_t s_lm;
    uint32_t node_kf_n; /* nodes: keyframes 0..n_kf-1, then the solved cones */
    uint32_t n_nodes;
    uint32_t node_lm[CS_BE_MAX_LANDMARKS]; /* node n_kf + i -> cone */
    uint32_t node_of_lm[CS_BE_MAX_LANDMARKS];
    uint32_t order[CS_BE_MAX_KEYFRAMES + CS_BE_MAX_LANDMARKS];  /* position -> node */
    uint32_t pos_of[CS_BE_MAX_KEYFRAMES + CS_BE_MAX_LANDMARKS]; /* node -> position */
    uint32_t var_of[CS_BE_MAX_KEYFRAMES + CS_BE_MAX_LANDMARKS]; /* node -> first scalar variable */
    uint32_t adj_start[CS_BE_MAX_KEYFRAMES + CS_BE_MAX_LANDMARKS + 1];
    uint32_t adj[2 * (CS_BE_MAX_KEYFRAMES + CS_BE_MAX_OBS)];
    uint32_t bfs_level[CS_BE_MAX_KEYFRAMES + CS_BE_MAX_LANDMARKS];
    uint32_t n_var;
    uint32_t first_col[3 * CS_BE_MAX_KEYFRAMES + 2 * CS_BE_MAX_LANDMARKS + CS_BE_CAL_N];
    uint32_t row_ptr[3 * CS_BE_MAX_KEYFRAMES + 2 * CS_BE_MAX_LANDMARKS + CS_BE_CAL_N + 1];
    double g[3 * CS_BE_MAX_KEYFRAMES + 2 * CS_BE_MAX_LANDMARKS + CS_BE_CAL_N];
    double dx[3 * CS_BE_MAX_KEYFRAMES + 2 * CS_BE_MAX_LANDMARKS + CS_BE_CAL_N];
    double h[CS_BE_PROFILE];
    cs_pose_t saved_pose[CS_BE_MAX_KEYFRAMES]; /* the estimate before a step, for a rejected one */
    double saved_lm[CS_BE_MAX_LANDMARKS][2];
    double calib[CS_BE_CAL_N];
    double saved_calib[CS_BE_CAL_N];
    /* solver progress */
    cs_be_phase_t phase;
    uint32_t row_cursor;       /* the factorisation's, re-association's and merge's next row */
    uint32_t fcursor;          /* the next factor to evaluate or linearise */
    uint32_t round_iterations; /* iterations since the last prepare */
    bool eval_trial;           /* the evaluation is of a trial step (else of the start) */
    double eval_cost;
    double step_moved_m;
    uint32_t merge_rounds;
    uint32_t merged_n;        /* cones merged or detections moved in this round so far */
    uint32_t cell_head[4096]; /* solved cones hashed by 2 m cell, for re-association */
    uint32_t cell_next[CS_BE_MAX_LANDMARKS];
    double lambda;
    double cost;
    cs_map_lm_t out[CS_BE_MAX_LANDMARKS]; /* the corrected map handed to the filter ... */
    uint32_t out_lm[CS_BE_MAX_LANDMARKS]; /* ... and the record cone of each entry */
    double lap_travel_m;                  /* driving from the stored cones' first sighting to the closure */
    double next_solve_travel_m;           /* the record is solved again once the car has driven this far */
    /* The closure's correction applied to the filter's pose when the closure was accepted (world' =
     * R(jump_rot) world + jump_t): keyframes from jump_kf on were recorded in the moved frame. */
    bool jumped;
    uint32_t jump_kf;
    double jump_rot_rad, jump_tx_m, jump_ty_m;
    cs_backend_status_t status;
} cs_be_t;

/* ---- re-localisation on a known map (src/backend/cs_reloc.c) ------------------------------------ */

/* A cone of the local map: detections gathered in the car's odometry frame (the frame in which the
 * first frame after the load found the car at the origin, heading 0) while the pose is searched for. */
typedef struct {
    double x_m;     /* the mean of its detections, each weighted by its information (range and */
    double y_m;     /* bearing noise: a far detection is metres wide across its bearing) */
    double info_xx; /* the information matrix (sum of the detections' inverse covariances, 1/m^2) */
    double info_xy;
    double info_yy;
    double info_x; /* ... and vector (sum of inverse covariance x point, 1/m) */
    double info_y;
    uint32_t n;           /* detections fused into it */
    uint8_t votes[4];     /* colour votes: blue, yellow, orange, big orange */
    double last_travel_m; /* driving at its last detection */
} cs_reloc_cone_t;

/* A raw detection in the odometry frame, kept for the direct search: its covariance there (range noise
 * along its line of sight, range x bearing noise across it) and the driving at it. */
typedef struct {
    double x_m;
    double y_m;
    double xx_m2;
    double xy_m2;
    double yy_m2;
    double travel_m;
    cs_tag_t tag;
} cs_reloc_det_t;

/* A pose hypothesis of the search: the local map rotated by rot_rad about its centroid, the centroid
 * put at (cx_m, cy_m) of the world. */
typedef struct {
    double rot_rad;
    double cx_m;
    double cy_m;
    uint32_t votes;
    uint32_t n;         /* 1:1 matches after the fit */
    uint32_t conflicts; /* local cones next to known cones (or on one of another colour) without matching */
    double rms_m;
    double nis_sum; /* direct search: chi^2 of the matched cones (n: those matched by two detections or more) */
    uint32_t n_det; /* direct search: detections matched */
} cs_reloc_hyp_t;

#define CS_RELOC_TOP 16 /* hypotheses the vote hands to the fit */

typedef enum {
    CS_RELOC_OFF = 0, /* no known map (the default), or the pose was found: frames go to the filter */
    CS_RELOC_GATHER,  /* gathering the local map until a search is due */
    CS_RELOC_VOTE,    /* voting, a bounded slice per frame (rotation by rotation) */
    CS_RELOC_FIT      /* fitting and verifying the best-voted hypotheses, a bounded slice per frame */
} cs_reloc_phase_t;

typedef struct {
    cs_reloc_phase_t phase;
    bool loaded;
    cs_pose_t hint;
    double hint_radius_m;       /* < 0: anywhere */
    double hint_yaw_rad;        /* >= pi: any heading */
    bool direct;                /* the hint is informative (params.reloc_direct_*): the direct search */
    cs_time_us_t hint_stamp_us; /* the gap's start (cs_known_map_t), 0: none; moved on at the first frame */
    double hint_max_speed_mps, hint_max_accel_mps2, hint_max_yaw_rate_radps, hint_max_yaw_accel_radps2;
    uint32_t n_known;
    cs_map_lm_t known[CS_MAX_LANDMARKS];      /* the known map as the filter holds it (slot, generation) */
    uint32_t known_of_slot[CS_MAX_LANDMARKS]; /* filter slot -> known cone (CS_SLOT_NONE) */
    double ref_x_m, ref_y_m;                  /* origin of the vote's translation cells */
    /* the car in its odometry frame */
    cs_pose_t odo;
    double travel_m;
    cs_time_us_t first_us;
    bool have_first;
    double next_search_m; /* the next search once the car has driven this far */
    uint32_t n_local;
    cs_reloc_cone_t local[CS_RELOC_LOCAL];
    /* the running search: a snapshot of the local map (odometry frame) and its centroid */
    uint32_t s_n;
    double s_x_m[CS_RELOC_LOCAL];
    double s_y_m[CS_RELOC_LOCAL];
    cs_tag_t s_tag[CS_RELOC_LOCAL];
    double s_cx_m, s_cy_m;
    /* the direct search: the last detections (a ring) and the running search's snapshot of them */
    uint32_t n_det, det_next;
    cs_reloc_det_t det[CS_RELOC_DETS];
    uint32_t s_n_det;
    cs_reloc_det_t s_det[CS_RELOC_DETS];
    uint16_t det_count[CS_MAX_LANDMARKS]; /* scratch: detections per known cone (all zero between uses) ... */
    double det_info[CS_MAX_LANDMARKS][5]; /* ... and their information matrix (xx, xy, yy) and vector (x, y) */
    double s_slack_m, s_yaw_slack_rad;    /* the hint's window widened for the odometry's drift */
    uint32_t n_win;                       /* the known cones the hint's window can reach */
    double win_x_m[CS_MAX_LANDMARKS];
    double win_y_m[CS_MAX_LANDMARKS];
    uint8_t win_tag[CS_MAX_LANDMARKS];
    uint32_t n_rot, rot_cursor, loc_cursor;
    double rot0_rad, rot_step_rad;
    uint32_t hash_key[CS_RELOC_HASH]; /* one rotation's translation cells and their votes */
    uint16_t hash_count[CS_RELOC_HASH];
    uint32_t hash_used[CS_RELOC_HASH];
    uint32_t n_used;
    cs_reloc_hyp_t top[CS_RELOC_TOP];
    uint32_t n_top;
    uint32_t fit_cursor;
} cs_reloc_t;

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
    cs_be_t be;
    cs_reloc_t reloc;
    union {
        cs_fastslam_t fs;
        cs_ekf_t ekf;
    } u;
} cs_slam_t;

#endif
