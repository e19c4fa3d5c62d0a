/* Odometry self-calibration: a five-state Kalman filter over the car's systematic odometry errors,
 * and the yaw rate the motion model integrates, corrected by what it has learnt.
 *
 * States (cs_calib_t.x, SI units, index names in cs_state.h):
 *   gyro bias b (rad/s)                    gyro = r + b + noise
 *   wheel differential scale s (1)         rear-wheel yaw w = (v_RR - v_RL) / T = r (1 + s) + v o
 *   wheel differential offset o (rad/m)    a left/right rolling-radius mismatch: a yaw that grows with v
 *   steering offset d0 (rad)               measured road-wheel angle = true + d0
 *   understeer gradient k (rad/(m/s^2))    r = v tan(delta) / (L + k v^2)  (FS cars: 0-2.5 deg/g)
 * Measurements: at standstill (all four wheels still) the gyro reads its bias; moving, the gyro minus
 * the rear-wheel yaw (no steering in it) and the gyro against the kinematic yaw rate (steering offset,
 * understeer), jointly with their shared gyro noise; without a gyro, rear wheels against kinematics.
 * Which yaw is integrated: the bias-corrected gyro when there is one (at standstill exactly zero),
 * else the inverse-variance fusion of the corrected rear-wheel and kinematic rates.
 *
 * Deterministic: the core's own math, fixed loops, no heap. */
#ifndef CONESLAM_CS_CALIB_H
#define CONESLAM_CS_CALIB_H

#include "coneslam/cs_params.h"
#include "coneslam/cs_state.h"

/* What one odometry sample tells the calibration (speeds already in m/s with the nominal radius). */
typedef struct {
    cs_time_us_t stamp_us;
    double speed_mps;       /* rear-axle speed */
    double steer_rad;       /* measured road-wheel angle */
    double wheel_yaw_radps; /* (v_RR - v_RL) / track width */
    bool has_gyro;
    double gyro_radps;
    bool standstill; /* all four wheels read zero */
} cs_calib_input_t;

void cs_calib_init(const cs_params_t *p, cs_calib_t *c);
/* The yaw rate to integrate for this sample, corrected with what was learnt before it, and its
 * variance. */
void cs_calib_yaw_rate(const cs_params_t *p, const cs_calib_t *c, const cs_calib_input_t *in, double *rate_radps,
                       double *var_radps2);
/* Heading variance per second that what the calibration has not learnt yet adds (rad^2/s): its
 * yaw-rate uncertainty, as a random walk with a correlation time of calib_heading_corr_s. Large before
 * the bias is learnt (no standstill), small after. */
double cs_calib_heading_var_rate(const cs_params_t *p, const cs_calib_t *c, const cs_calib_input_t *in);
/* The rear-axle speed corrected for the rolling radius (from the rear-wheel yaw scale, learnt against
 * the gyro; see speed_scale_from_wheel_yaw). */
double cs_calib_speed_mps(const cs_params_t *p, const cs_calib_t *c, const cs_calib_input_t *in);
/* Learn from this sample (after cs_calib_yaw_rate used the earlier estimate). */
void cs_calib_update(const cs_params_t *p, cs_calib_t *c, const cs_calib_input_t *in);

#endif
