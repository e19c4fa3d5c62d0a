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

_Static_assert(CS_MAX_PARTICLES >= 1 && CS_MAX_PARTICLES <= 8192, "CS_MAX_PARTICLES out of range 1..8192");
_Static_assert(CS_MAX_LANDMARKS >= 16 && CS_MAX_LANDMARKS <= 65536, "CS_MAX_LANDMARKS out of range 16..65536");
_Static_assert(CS_EKF_MAX_LANDMARKS >= 1 && CS_EKF_MAX_LANDMARKS <= 2048,
               "CS_EKF_MAX_LANDMARKS out of range 1..2048");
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

#endif
