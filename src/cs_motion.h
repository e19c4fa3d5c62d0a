/* Motion model: the rear axle's speed from the wheels, exact arc integration of speed and yaw rate
 * (the yaw rate comes from the calibration, cs_calib.h), and the process noise: random walks in
 * distance, time and turning, with the heading-lateral coupling. */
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
/* The 3x3 process covariance in the world frame for a motion ending at heading yaw_rad. */
void cs_motion_covariance(const cs_params_t *p, const cs_motion_t *m, double yaw_rad, double q[3][3]);

#endif
