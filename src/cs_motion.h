/* Motion model: a kinematic bicycle about the rear axle driven by wheel speeds and the road-wheel
 * angle, an optional measured yaw rate fused by inverse variance, exact arc integration, and the
 * process-noise sigmas that grow with distance and turning. */
#ifndef CONESLAM_CS_MOTION_H
#define CONESLAM_CS_MOTION_H

#include "coneslam/cs_params.h"
#include "coneslam/cs_state.h"

void cs_motion_identity(cs_motion_t *m);
/* acc := acc followed by seg (seg is expressed in the frame where acc ends). */
void cs_motion_compose(cs_motion_t *acc, const cs_motion_t *seg);
/* Constant speed and yaw rate for dt_s: the exact arc (a straight line when the rate is ~0). */
void cs_motion_arc(double speed_mps, double yaw_rate_radps, double dt_s, cs_motion_t *out);
/* The pose reached from pose by motion m. */
cs_pose_t cs_pose_apply(cs_pose_t pose, const cs_motion_t *m);

/* Rear-axle speed from the four wheel speeds (rad/s) and the road-wheel angle. */
double cs_motion_speed_mps(const cs_params_t *p, const cs_odom_sample_t *s);
/* Yaw rate: kinematic v*tan(steer)/L, fused by inverse variance with a measured rate when present
 * (whose variance is the gyro's plus yaw_bias_var_radps2, the uncertainty of its bias correction). */
double cs_motion_yaw_rate_radps(const cs_params_t *p, double speed_mps, double steer_rad, bool has_yaw_rate,
                                double yaw_rate_radps, double yaw_bias_var_radps2);
/* Online gyro bias estimate (off when gyro_bias_sigma_radps is 0). */
void cs_gyro_bias_init(const cs_params_t *p, cs_gyro_bias_t *g);
/* One gyro sample with the speed and steering of the same instant. */
void cs_gyro_bias_update(const cs_params_t *p, cs_gyro_bias_t *g, cs_time_us_t stamp_us, double speed_mps,
                         double steer_rad, double yaw_rate_radps);
/* Process-noise sigmas of a motion: along and across track (m) and heading (rad). */
void cs_motion_sigmas(const cs_params_t *p, const cs_motion_t *m, double *along_m, double *cross_m, double *yaw_rad);
/* The 3x3 process covariance in the world frame for a motion ending at heading yaw_rad. */
void cs_motion_covariance(const cs_params_t *p, const cs_motion_t *m, double yaw_rad, double q[3][3]);

#endif
