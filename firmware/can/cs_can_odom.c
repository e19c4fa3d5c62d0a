#include "cs_can_odom.h"

#include <string.h>

#include "adsdv_2021_vcu_ai_interface_v2.h"

#define PI 3.14159265358979323846
#define RPM_TO_RADPS (2.0 * PI / 60.0)
#define DEG_TO_RAD (PI / 180.0)

void cs_can_odom_init(cs_can_odom_t *d, bool use_yaw_rate) {
    memset(d, 0, sizeof *d);
    d->steer_max_age_us = 50000;
    d->yaw_rate_max_age_us = 50000;
    d->use_yaw_rate = use_yaw_rate;
}

uint32_t cs_can_odom_ids(uint32_t *ids, uint32_t cap) {
    const uint32_t all[3] = {ADSDV_2021_VCU_AI_INTERFACE_V2_VCU2_AI_SPEEDS_FRAME_ID,
                             ADSDV_2021_VCU_AI_INTERFACE_V2_VCU2_AI_STEER_FRAME_ID,
                             ADSDV_2021_VCU_AI_INTERFACE_V2_AI2_LOG_DYNAMICS2_FRAME_ID};
    uint32_t n = 0;
    for (uint32_t i = 0; i < 3 && n < cap; i++) {
        ids[n++] = all[i];
    }
    return n;
}

static bool steer_frame(cs_can_odom_t *d, const uint8_t *data, uint8_t len, int64_t stamp_us) {
    struct adsdv_2021_vcu_ai_interface_v2_vcu2_ai_steer_t m;
    if (len != ADSDV_2021_VCU_AI_INTERFACE_V2_VCU2_AI_STEER_LENGTH) {
        d->counters.rejected_length++;
        return false;
    }
    if (adsdv_2021_vcu_ai_interface_v2_vcu2_ai_steer_unpack(&m, data, len) != 0) {
        d->counters.rejected_unpack++;
        return false;
    }
    if (!adsdv_2021_vcu_ai_interface_v2_vcu2_ai_steer_angle_is_in_range(m.angle)) {
        d->counters.rejected_range++;
        return false;
    }
    d->steer_rad = adsdv_2021_vcu_ai_interface_v2_vcu2_ai_steer_angle_decode(m.angle) * DEG_TO_RAD;
    d->steer_stamp_us = stamp_us;
    d->have_steer = true;
    d->counters.steers++;
    return false;
}

static bool yaw_frame(cs_can_odom_t *d, const uint8_t *data, uint8_t len, int64_t stamp_us) {
    struct adsdv_2021_vcu_ai_interface_v2_ai2_log_dynamics2_t m;
    if (len != ADSDV_2021_VCU_AI_INTERFACE_V2_AI2_LOG_DYNAMICS2_LENGTH) {
        d->counters.rejected_length++;
        return false;
    }
    if (adsdv_2021_vcu_ai_interface_v2_ai2_log_dynamics2_unpack(&m, data, len) != 0) {
        d->counters.rejected_unpack++;
        return false;
    }
    if (!adsdv_2021_vcu_ai_interface_v2_ai2_log_dynamics2_yaw_rate_degps_is_in_range(m.yaw_rate_degps)) {
        d->counters.rejected_range++;
        return false;
    }
    d->yaw_rate_radps = adsdv_2021_vcu_ai_interface_v2_ai2_log_dynamics2_yaw_rate_degps_decode(m.yaw_rate_degps) *
                        DEG_TO_RAD;
    d->yaw_stamp_us = stamp_us;
    d->have_yaw = true;
    d->counters.yaw_rates++;
    return false;
}

static bool speeds_frame(cs_can_odom_t *d, const uint8_t *data, uint8_t len, int64_t stamp_us, cs_odom_sample_t *out) {
    struct adsdv_2021_vcu_ai_interface_v2_vcu2_ai_speeds_t m;
    if (len != ADSDV_2021_VCU_AI_INTERFACE_V2_VCU2_AI_SPEEDS_LENGTH) {
        d->counters.rejected_length++;
        return false;
    }
    if (adsdv_2021_vcu_ai_interface_v2_vcu2_ai_speeds_unpack(&m, data, len) != 0) {
        d->counters.rejected_unpack++;
        return false;
    }
    if (!adsdv_2021_vcu_ai_interface_v2_vcu2_ai_speeds_fl_wheel_speed_is_in_range(m.fl_wheel_speed) ||
        !adsdv_2021_vcu_ai_interface_v2_vcu2_ai_speeds_fr_wheel_speed_is_in_range(m.fr_wheel_speed) ||
        !adsdv_2021_vcu_ai_interface_v2_vcu2_ai_speeds_rl_wheel_speed_is_in_range(m.rl_wheel_speed) ||
        !adsdv_2021_vcu_ai_interface_v2_vcu2_ai_speeds_rr_wheel_speed_is_in_range(m.rr_wheel_speed)) {
        d->counters.rejected_range++;
        return false;
    }
    d->counters.speeds++;
    if (!d->have_steer || stamp_us - d->steer_stamp_us > d->steer_max_age_us) {
        d->counters.speeds_without_steer++;
        return false;
    }
    memset(out, 0, sizeof *out);
    out->stamp_us = stamp_us;
    out->wheel_fl_radps = adsdv_2021_vcu_ai_interface_v2_vcu2_ai_speeds_fl_wheel_speed_decode(m.fl_wheel_speed) *
                          RPM_TO_RADPS;
    out->wheel_fr_radps = adsdv_2021_vcu_ai_interface_v2_vcu2_ai_speeds_fr_wheel_speed_decode(m.fr_wheel_speed) *
                          RPM_TO_RADPS;
    out->wheel_rl_radps = adsdv_2021_vcu_ai_interface_v2_vcu2_ai_speeds_rl_wheel_speed_decode(m.rl_wheel_speed) *
                          RPM_TO_RADPS;
    out->wheel_rr_radps = adsdv_2021_vcu_ai_interface_v2_vcu2_ai_speeds_rr_wheel_speed_decode(m.rr_wheel_speed) *
                          RPM_TO_RADPS;
    out->steer_rad = d->steer_rad;
    if (d->use_yaw_rate && d->have_yaw && stamp_us - d->yaw_stamp_us <= d->yaw_rate_max_age_us) {
        out->has_yaw_rate = true;
        out->yaw_rate_radps = d->yaw_rate_radps;
    }
    d->last_speed_us = stamp_us;
    d->counters.samples++;
    return true;
}

bool cs_can_odom_frame(cs_can_odom_t *d, uint32_t id, const uint8_t *data, uint8_t len, int64_t stamp_us,
                       cs_odom_sample_t *out) {
    d->counters.frames++;
    if (data == NULL && len > 0) {
        d->counters.rejected_length++;
        return false;
    }
    switch (id) {
    case ADSDV_2021_VCU_AI_INTERFACE_V2_VCU2_AI_SPEEDS_FRAME_ID: return speeds_frame(d, data, len, stamp_us, out);
    case ADSDV_2021_VCU_AI_INTERFACE_V2_VCU2_AI_STEER_FRAME_ID: return steer_frame(d, data, len, stamp_us);
    case ADSDV_2021_VCU_AI_INTERFACE_V2_AI2_LOG_DYNAMICS2_FRAME_ID: return yaw_frame(d, data, len, stamp_us);
    default: d->counters.ignored_id++; return false;
    }
}
