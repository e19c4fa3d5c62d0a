#include "cs_health.h"

#include <string.h>

/* Which bit each event counter drives. */
static const uint32_t k_event_bit[CS_HEALTH_EV_COUNT] = {
    CS_FAULT_CAN_REJECTS, CS_FAULT_PERCEPTION_REJECTS, CS_FAULT_LOOP_SLIP, CS_FAULT_NUMERIC,
    CS_FAULT_MAP_FULL,    CS_FAULT_DDS_WRITE,          CS_FAULT_CLOCK,
};

void cs_health_init(cs_health_t *h, const cs_health_config_t *cfg) {
    memset(h, 0, sizeof *h);
    h->cfg = *cfg;
}

/* A signal is silent when it never came, or its newest stamp is older than the timeout. A stamp ahead of
 * now (a clock step back) is not silence: the signal is there. */
static bool silent(bool have, int64_t stamp_us, int64_t now_us, int64_t timeout_us) {
    return !have || now_us - stamp_us > timeout_us;
}

uint32_t cs_health_update(cs_health_t *h, const cs_health_input_t *in) {
    uint32_t w = 0;
    if (in->can_down) {
        w |= CS_FAULT_CAN_DOWN;
    }
    if (silent(in->have_speed, in->speed_us, in->now_us, h->cfg.wheel_silence_us)) {
        w |= CS_FAULT_WHEEL_SILENT | CS_FAULT_CAN_SILENT;
    }
    if (silent(in->have_steer, in->steer_us, in->now_us, h->cfg.steer_silence_us)) {
        w |= CS_FAULT_STEER_SILENT | CS_FAULT_CAN_SILENT;
    }
    if (silent(in->have_frame, in->frame_us, in->now_us, h->cfg.perception_silence_us)) {
        w |= CS_FAULT_PERCEPTION_SILENT;
    }
    if (in->persist_fault) {
        w |= CS_FAULT_PERSIST;
    }
    if (in->n_particles > 0 && h->cfg.low_neff_ratio > 0.0 &&
        in->neff < h->cfg.low_neff_ratio * (double)in->n_particles) {
        w |= CS_FAULT_LOW_NEFF;
    }
    for (uint32_t e = 0; e < CS_HEALTH_EV_COUNT; e++) {
        /* The first sample only sets the baseline: counts from before the start are not news. A counter
         * that went backwards (a reset) is a new baseline too. */
        if (h->started && in->events[e] > h->last[e]) {
            h->rose[e] = true;
            h->rose_us[e] = in->now_us;
        }
        h->last[e] = in->events[e];
        /* |dt| against a stepped clock: a rise "in the future" ages out once the clock passes it. */
        if (h->rose[e]) {
            int64_t age = in->now_us - h->rose_us[e];
            if (age > h->cfg.hold_us || age < -h->cfg.hold_us) {
                h->rose[e] = false;
            } else {
                w |= k_event_bit[e];
            }
        }
    }
    h->started = true;
    uint32_t up = w & ~h->faults, down = h->faults & ~w;
    for (uint32_t b = 0; b < CS_FAULT_BITS; b++) {
        h->raised[b] += (up >> b) & 1u;
        h->cleared[b] += (down >> b) & 1u;
    }
    h->faults = w;
    h->seen |= w;
    return w;
}

const char *cs_health_bit_name(uint32_t bit) {
    static const char *const names[CS_FAULT_BITS] = {
        "CAN_SILENT",   "PERCEPTION_SILENT",
        "CAN_REJECTS",  "PERCEPTION_REJECTS",
        "LOOP_SLIP",    "NUMERIC",
        "MAP_FULL",     "LOW_NEFF",
        "DDS_WRITE",    "CLOCK",
        "PERSIST",      NULL,
        NULL,           NULL,
        NULL,           NULL,
        "CAN_DOWN",     "WHEEL_SILENT",
        "STEER_SILENT",
    };
    return bit < CS_FAULT_BITS ? names[bit] : NULL;
}
