/*
 * coneslam compile-time capacities.
 *
 * Contract: every array in the core derives its size from these macros. Each one can be overridden
 * by the build (-DCS_MAX_PARTICLES=...), and each is range-checked here so a bad override fails the
 * build rather than the car. No state lives in this header.
 */
#ifndef CONESLAM_CS_CONFIG_H
#define CONESLAM_CS_CONFIG_H

/* FastSLAM 2.0: most particles a filter can run with (cs_params_t.n_particles <= this). */
#ifndef CS_MAX_PARTICLES
#define CS_MAX_PARTICLES 512
#endif

/* FastSLAM 2.0: landmark slots per map (ids live in these slots; tentative landmarks count). */
#ifndef CS_MAX_LANDMARKS
#define CS_MAX_LANDMARKS 1536
#endif

/* EKF SLAM: landmarks in the joint state. The covariance is (3 + 2n)^2 doubles at capacity. */
#ifndef CS_EKF_MAX_LANDMARKS
#define CS_EKF_MAX_LANDMARKS 256
#endif

/* EKF SLAM: landmark slots (ids). At most CS_EKF_MAX_LANDMARKS of them are in the joint state; the rest
 * are frozen (kept with their marginal covariance, matched, updating the pose only). */
#ifndef CS_EKF_MAX_SLOTS
#define CS_EKF_MAX_SLOTS CS_MAX_LANDMARKS
#endif

/* EKF SLAM: first-estimate Jacobians (Huang, Mourikis, Roumeliotis 2008): 1 linearises every landmark
 * observation at the landmark's first estimate and the frame's predicted pose, and the motion at the
 * predicted poses, so the filter gains no information along the unobservable directions (the global
 * position and heading); 0 linearises at the current estimates (the textbook EKF). Off by default:
 * on the robustness cases it lowered the median NEES a little but broke two runs further
 * (harness/nees.py; the overconfidence there comes mostly from the motion model). */
#ifndef CS_EKF_FEJ
#define CS_EKF_FEJ 0
#endif

/* EKF SLAM: landmarks on probation (delayed initialisation). A new cone is tracked here, outside the
 * joint state, until seen lm_confirm_obs times; only then does it take a row of the covariance, so
 * false positives and one-off detections never cost joint-state capacity or corrupt the pose. */
#ifndef CS_EKF_MAX_TENTATIVE
#define CS_EKF_MAX_TENTATIVE 64
#endif

/* Cones accepted from one perception frame; the rest of a larger frame is counted and dropped. */
#ifndef CS_MAX_CONES_PER_FRAME
#define CS_MAX_CONES_PER_FRAME 64
#endif

/* Odometry samples kept for sensor sync (100 Hz CAN: 64 samples = 0.64 s of history). */
#ifndef CS_ODOM_RING_LEN
#define CS_ODOM_RING_LEN 64
#endif

/* Landmarks per copy-on-write block of a FastSLAM particle's map. A power of two. */
#ifndef CS_LM_BLOCK
#define CS_LM_BLOCK 16
#endif

/* Spatial hash grid used for association candidates: number of buckets (a power of two). */
#ifndef CS_GRID_BUCKETS
#define CS_GRID_BUCKETS 4096
#endif

/* Association candidates kept per observation (the nearest ones inside the search radius). */
#ifndef CS_MAX_CANDIDATES
#define CS_MAX_CANDIDATES 8
#endif

/* Lap-closure back-end (src/backend/): keyframe poses recorded for the smoother (one per
 * be_keyframe_dist_m driven: 2048 cover a 2 km lap at 1 m). */
#ifndef CS_BE_MAX_KEYFRAMES
#define CS_BE_MAX_KEYFRAMES 2048
#endif

/* Back-end: cones in the record (duplicates a drifted lap founded count until a closure merges them). */
#ifndef CS_BE_MAX_LANDMARKS
#define CS_BE_MAX_LANDMARKS 2048
#endif

/* Back-end: range-bearing observations in the record (every detection tied to a cone: ~5000 per 500 m). */
#ifndef CS_BE_MAX_OBS
#define CS_BE_MAX_OBS 65536
#endif

/* Back-end: entries of the normal equations' profile (skyline) storage; 8 bytes each. */
#ifndef CS_BE_PROFILE
#define CS_BE_PROFILE 2097152
#endif

/* Back-end: cones in the recent local map and in the stored map that a closure search compares. */
#ifndef CS_BE_CLOSE_LOCAL
#define CS_BE_CLOSE_LOCAL 64
#endif
#ifndef CS_BE_CLOSE_STORED
#define CS_BE_CLOSE_STORED 256
#endif

/* Re-localisation on a known map (cs_slam_load_map, src/backend/cs_reloc.c): cones of the local map the
 * car builds in its odometry frame while the pose is searched for, and the entries of the vote's
 * translation hash (one rotation at a time; a power of two). */
#ifndef CS_RELOC_LOCAL
#define CS_RELOC_LOCAL 64
#endif
#ifndef CS_RELOC_HASH
#define CS_RELOC_HASH 65536
#endif
/* ... and the raw detections the direct search (an informative hint) fits the pose on: the last this many,
 * about 2 s of the simulated camera's 15 frames a second. */
#ifndef CS_RELOC_DETS
#define CS_RELOC_DETS 384
#endif

_Static_assert(CS_RELOC_DETS >= 16 && CS_RELOC_DETS <= 8192, "CS_RELOC_DETS out of range 16..8192");
_Static_assert(CS_MAX_PARTICLES >= 1 && CS_MAX_PARTICLES <= 8192, "CS_MAX_PARTICLES out of range 1..8192");
_Static_assert(CS_MAX_LANDMARKS >= 16 && CS_MAX_LANDMARKS <= 65536, "CS_MAX_LANDMARKS out of range 16..65536");
_Static_assert(CS_EKF_MAX_LANDMARKS >= 1 && CS_EKF_MAX_LANDMARKS <= 2048, "CS_EKF_MAX_LANDMARKS out of range 1..2048");
_Static_assert(
    CS_EKF_MAX_SLOTS >= CS_EKF_MAX_LANDMARKS && CS_EKF_MAX_SLOTS <= CS_MAX_LANDMARKS,
    "CS_EKF_MAX_SLOTS out of range CS_EKF_MAX_LANDMARKS..CS_MAX_LANDMARKS (ids and the grid span CS_MAX_LANDMARKS)");
_Static_assert(CS_EKF_FEJ == 0 || CS_EKF_FEJ == 1, "CS_EKF_FEJ must be 0 or 1");
_Static_assert(CS_EKF_MAX_TENTATIVE >= 1 && CS_EKF_MAX_TENTATIVE <= 1024, "CS_EKF_MAX_TENTATIVE out of range 1..1024");
_Static_assert(CS_MAX_CONES_PER_FRAME >= 1 && CS_MAX_CONES_PER_FRAME <= 1024,
               "CS_MAX_CONES_PER_FRAME out of range 1..1024");
_Static_assert(CS_ODOM_RING_LEN >= 4 && CS_ODOM_RING_LEN <= 65536, "CS_ODOM_RING_LEN out of range 4..65536");
_Static_assert(CS_LM_BLOCK >= 4 && CS_LM_BLOCK <= 256 && (CS_LM_BLOCK & (CS_LM_BLOCK - 1)) == 0,
               "CS_LM_BLOCK must be a power of two in 4..256");
_Static_assert(CS_MAX_LANDMARKS % CS_LM_BLOCK == 0, "CS_MAX_LANDMARKS must be a multiple of CS_LM_BLOCK");
_Static_assert(CS_GRID_BUCKETS >= 64 && CS_GRID_BUCKETS <= (1 << 20) && (CS_GRID_BUCKETS & (CS_GRID_BUCKETS - 1)) == 0,
               "CS_GRID_BUCKETS must be a power of two in 64..2^20");
_Static_assert(CS_MAX_CANDIDATES >= 1 && CS_MAX_CANDIDATES <= 64, "CS_MAX_CANDIDATES out of range 1..64");

_Static_assert(CS_BE_MAX_KEYFRAMES >= 4 && CS_BE_MAX_KEYFRAMES <= 65535, "CS_BE_MAX_KEYFRAMES out of range 4..65535");
_Static_assert(CS_BE_MAX_LANDMARKS >= 4 && CS_BE_MAX_LANDMARKS <= 65535, "CS_BE_MAX_LANDMARKS out of range 4..65535");
_Static_assert(CS_BE_MAX_OBS >= 16 && CS_BE_MAX_OBS <= (1 << 24), "CS_BE_MAX_OBS out of range 16..2^24");
_Static_assert(CS_BE_PROFILE >= 1024 && CS_BE_PROFILE <= (1 << 28), "CS_BE_PROFILE out of range 1024..2^28");
_Static_assert(CS_BE_CLOSE_LOCAL >= 4 && CS_BE_CLOSE_LOCAL <= 1024, "CS_BE_CLOSE_LOCAL out of range 4..1024");
_Static_assert(CS_BE_CLOSE_STORED >= 4 && CS_BE_CLOSE_STORED <= 4096, "CS_BE_CLOSE_STORED out of range 4..4096");

_Static_assert(CS_RELOC_LOCAL >= 4 && CS_RELOC_LOCAL <= 1024, "CS_RELOC_LOCAL out of range 4..1024");
_Static_assert(CS_RELOC_HASH >= 1024 && CS_RELOC_HASH <= (1 << 22) && (CS_RELOC_HASH & (CS_RELOC_HASH - 1)) == 0,
               "CS_RELOC_HASH must be a power of two in 1024..2^22");

#endif
