/*
 * Synthetic scenes for the C tests and the benchmark: a circular track of blue (inner) and yellow
 * (outer) cones driven counter-clockwise at constant speed, with odometry at 100 Hz and perception
 * frames at a fixed rate, both with seeded Gaussian noise. Ground truth is exact (closed form).
 */
#ifndef CONESLAM_TESTS_CS_SCENE_H
#define CONESLAM_TESTS_CS_SCENE_H

#include <stdint.h>

#include "coneslam/cs_slam.h"

#define CS_SCENE_MAX_CONES 4096

typedef struct {
    double centre_radius_m;
    double width_m;
    double spacing_m; /* along each boundary */
    double speed_mps;
    double laps;
    double odom_hz;
    double frame_hz;
    double sigma_range_m;
    double sigma_bearing_rad;
    double sigma_wheel_radps;
    double sigma_steer_rad;
    double max_range_m;
    double fov_rad;
    uint32_t max_cones_per_frame; /* nearest ones kept */
    uint64_t seed;
} cs_scene_config_t;

typedef struct {
    cs_scene_config_t cfg;
    uint32_t n_cones;
    double x_m[CS_SCENE_MAX_CONES];
    double y_m[CS_SCENE_MAX_CONES];
    cs_tag_t tag[CS_SCENE_MAX_CONES];
    cs_pose_t start;
} cs_scene_t;

/* Called after each frame with the update's latency measured by the caller (or 0). */
typedef void (*cs_scene_frame_cb_t)(void *ctx, const cs_slam_t *slam, cs_time_us_t stamp_us, const cs_pose_t *truth,
                                    uint32_t n_cones);
typedef uint64_t (*cs_scene_clock_cb_t)(void);

void cs_scene_default_config(cs_scene_config_t *cfg);
/* Centre radius chosen so the ring carries about n_cones cones. */
void cs_scene_config_for_cones(cs_scene_config_t *cfg, uint32_t n_cones);
void cs_scene_build(cs_scene_t *scene, const cs_scene_config_t *cfg);
cs_pose_t cs_scene_truth(const cs_scene_t *scene, double t_s);
/* Drives the scene through the filter. Returns the number of frames fed. latencies_us (may be NULL)
 * receives one figure per frame when clock is given (nanoseconds, monotonic). */
uint32_t cs_scene_run(const cs_scene_t *scene, cs_slam_t *slam, cs_scene_frame_cb_t cb, void *ctx,
                      cs_scene_clock_cb_t clock_ns, double *latencies_us, uint32_t max_latencies);
/* Params matching the scene's noise. */
void cs_scene_params(const cs_scene_t *scene, cs_params_t *p);

/* Map check: every cone has an estimate within tol_m, and no cone has more than one within 2*tol. */
typedef struct {
    uint32_t matched;
    uint32_t missing;
    uint32_t duplicates;
    uint32_t spurious; /* estimates within no cone's tol */
    double max_err_m;
    double rms_err_m;
} cs_scene_map_check_t;
void cs_scene_check_map(const cs_scene_t *scene, const cs_slam_t *slam, double tol_m, cs_scene_map_check_t *out);

#endif
