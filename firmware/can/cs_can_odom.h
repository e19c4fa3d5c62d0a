/*
 * CAN frames -> odometry samples, through the codec generated from the DBC (firmware/can/gen/).
 * Raw bus units (rpm, deg, deg/s) stop here: out come cs_odom_sample_t in rad/s and rad.
 *
 * A sample is emitted for every wheel-speed frame (VCU2AI_Speeds), carrying the newest steering
 * angle (VCU2AI_Steer) and, when fresh, the newest yaw rate (AI2LOG_Dynamics2). Frames with an
 * unknown id, a wrong length or an out-of-range signal are rejected and counted, never decoded.
 * Not thread-safe; no heap.
 */
#ifndef CONESLAM_FW_CS_CAN_ODOM_H
#define CONESLAM_FW_CS_CAN_ODOM_H

#include <stdbool.h>
#include <stdint.h>

#include "coneslam/cs_types.h"

typedef struct {
    uint64_t frames;
    uint64_t speeds;
    uint64_t steers;
    uint64_t yaw_rates;
    uint64_t ignored_id; /* ids on the bus that carry nothing for SLAM */
    uint64_t rejected_length;
    uint64_t rejected_range; /* a signal outside its DBC range */
    uint64_t rejected_unpack;
    uint64_t speeds_without_steer; /* wheel speeds before any steering (or with steering too old) */
    uint64_t samples;
} cs_can_counters_t;

typedef struct {
    int64_t steer_max_age_us;    /* steering older than this does not go into a sample */
    int64_t yaw_rate_max_age_us; /* a yaw rate older than this is left out of a sample */
    bool use_yaw_rate;
    bool have_steer;
    int64_t steer_stamp_us;
    double steer_rad;
    bool have_yaw;
    int64_t yaw_stamp_us;
    double yaw_rate_radps;
    int64_t last_speed_us;
    cs_can_counters_t counters;
} cs_can_odom_t;

void cs_can_odom_init(cs_can_odom_t *d, bool use_yaw_rate);
/* The CAN ids the node listens to (for kernel filters). Returns how many (<= cap). */
uint32_t cs_can_odom_ids(uint32_t *ids, uint32_t cap);
/* Decodes one classic CAN frame received at stamp_us. Returns true when *out holds a new sample. */
bool cs_can_odom_frame(cs_can_odom_t *d, uint32_t id, const uint8_t *data, uint8_t len, int64_t stamp_us,
                       cs_odom_sample_t *out);

#endif
