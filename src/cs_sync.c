#include "cs_sync.h"

#include <math.h>

#include "cs_motion.h"

static const cs_odom_entry_t *entry(const cs_sync_t *s, uint32_t i) {
    return &s->ring[(s->head + i) % CS_ODOM_RING_LEN];
}

void cs_sync_init(cs_sync_t *sync) {
    sync->head = 0;
    sync->count = 0;
    sync->have_base = false;
    sync->first_us = 0;
    sync->first_speed_mps = sync->first_yaw_rate_radps = 0.0;
    sync->base_us = 0;
    cs_motion_identity(&sync->pending);
    sync->have_frame = false;
    sync->last_frame_us = 0;
}

/* Speed and yaw rate at time t: linear between the samples that straddle t, the first before the
 * history, the newest after it. */
static void controls_at(const cs_sync_t *s, cs_time_us_t t, double *v, double *rate, double *var_rate) {
    const cs_odom_entry_t *first = entry(s, 0);
    const cs_odom_entry_t *last = entry(s, s->count - 1);
    const cs_odom_entry_t *a = first, *b = first;
    if (t >= last->stamp_us) {
        a = b = last;
    } else if (t > first->stamp_us) {
        for (uint32_t i = 1; i < s->count; i++) {
            b = entry(s, i);
            if (b->stamp_us > t) {
                a = entry(s, i - 1);
                break;
            }
        }
    }
    if (a == b) {
        *v = a->speed_mps;
        *rate = a->yaw_rate_radps;
        *var_rate = a->yaw_var_rate_rad2ps;
        return;
    }
    double f = (double)(t - a->stamp_us) / (double)(b->stamp_us - a->stamp_us);
    *v = a->speed_mps + f * (b->speed_mps - a->speed_mps);
    *rate = a->yaw_rate_radps + f * (b->yaw_rate_radps - a->yaw_rate_radps);
    *var_rate = b->yaw_var_rate_rad2ps;
}

/* The sample whose gyro-bias correction holds at time t: the one that ends the interval t is in (its
 * bias is the one its yaw rate was corrected with), the newest after the history. */
static const cs_odom_entry_t *bias_at(const cs_sync_t *s, cs_time_us_t t) {
    for (uint32_t i = 0; i < s->count; i++) {
        if (entry(s, i)->stamp_us >= t) {
            return entry(s, i);
        }
    }
    return entry(s, s->count - 1);
}

/* One piece [t0, t1] with the controls at its midpoint: for controls linear in time the midpoint
 * value is the exact average over the piece. */
static void integrate_piece(const cs_sync_t *s, cs_time_us_t t0, cs_time_us_t t1, cs_motion_t *acc) {
    if (t1 <= t0) {
        return;
    }
    double v, rate, var_rate;
    cs_time_us_t mid = t0 + (t1 - t0) / 2;
    controls_at(s, mid, &v, &rate, &var_rate);
    cs_motion_t seg;
    cs_motion_arc(v, rate, (double)(t1 - t0) * 1e-6, &seg);
    seg.yaw_var_rad2 = var_rate * seg.dt_s;
    const cs_odom_entry_t *b = bias_at(s, mid);
    if (b->gyro_corrected) {
        seg.gyro_bias_int_rad = b->gyro_bias_radps * seg.dt_s;
        seg.gyro_bias_dt_s = seg.dt_s;
        seg.gyro_bias_var_int_rad2ps = b->gyro_bias_var_radps2 * seg.dt_s;
    }
    cs_motion_compose(acc, &seg);
}

/* Motion from base_us to t through every sample stamp in between. */
static void integrate(const cs_sync_t *s, cs_time_us_t t, cs_motion_t *acc) {
    cs_time_us_t from = s->base_us;
    for (uint32_t i = 0; i < s->count && from < t; i++) {
        cs_time_us_t st = entry(s, i)->stamp_us;
        if (st <= from) {
            continue;
        }
        cs_time_us_t to = st < t ? st : t;
        integrate_piece(s, from, to, acc);
        from = to;
    }
    integrate_piece(s, from, t, acc);
}

cs_status_t cs_sync_push(cs_sync_t *sync, const cs_odom_entry_t *e, bool *folded) {
    *folded = false;
    if (sync->count > 0 && e->stamp_us <= entry(sync, sync->count - 1)->stamp_us) {
        return CS_E_STALE;
    }
    if (!sync->have_base) {
        sync->have_base = true;
        sync->base_us = e->stamp_us;
        sync->first_us = e->stamp_us;
        sync->first_speed_mps = e->speed_mps;
        sync->first_yaw_rate_radps = e->yaw_rate_radps;
    }
    if (sync->count == CS_ODOM_RING_LEN) {
        /* Fold [base, second-oldest stamp] into pending, then drop the oldest. */
        cs_time_us_t to = entry(sync, 1)->stamp_us;
        if (to > sync->base_us) {
            integrate(sync, to, &sync->pending);
            sync->base_us = to;
        }
        sync->head = (sync->head + 1) % CS_ODOM_RING_LEN;
        sync->count--;
        *folded = true;
    }
    sync->ring[(sync->head + sync->count) % CS_ODOM_RING_LEN] = *e;
    sync->count++;
    return CS_OK;
}

cs_status_t cs_sync_check_frame(const cs_sync_t *sync, const cs_params_t *p, cs_time_us_t t_us) {
    if (sync->count == 0) {
        return CS_E_NO_ODOM;
    }
    if (sync->have_frame && t_us <= sync->last_frame_us) {
        return CS_E_STALE;
    }
    if (t_us < sync->base_us) {
        return CS_E_STALE; /* before the odometry history we still hold */
    }
    if (t_us > entry(sync, sync->count - 1)->stamp_us + p->sync_max_extrapolation_us) {
        return CS_E_FUTURE;
    }
    return CS_OK;
}

void cs_sync_advance(cs_sync_t *sync, cs_time_us_t t_us, cs_motion_t *out, bool *extrapolated) {
    /* The mean acceleration since the last frame, from the speeds at both ends (per-sample
     * differences of quantised wheel speeds would be mostly noise). */
    double v0, v1, rate, var_rate;
    cs_time_us_t from_us = sync->have_frame ? sync->last_frame_us : sync->base_us;
    controls_at(sync, from_us, &v0, &rate, &var_rate);
    controls_at(sync, t_us, &v1, &rate, &var_rate);
    *out = sync->pending;
    integrate(sync, t_us, out);
    out->accel_mps2 = t_us > from_us ? fabs(v1 - v0) / ((double)(t_us - from_us) * 1e-6) : 0.0;
    *extrapolated = t_us > entry(sync, sync->count - 1)->stamp_us;
    cs_motion_identity(&sync->pending);
    sync->base_us = t_us;
    sync->have_frame = true;
    sync->last_frame_us = t_us;
    /* Keep the newest sample at or before t (it interpolates the next piece); drop older ones. */
    while (sync->count > 1 && entry(sync, 1)->stamp_us <= t_us) {
        sync->head = (sync->head + 1) % CS_ODOM_RING_LEN;
        sync->count--;
    }
}

void cs_sync_peek_newest(const cs_sync_t *sync, cs_motion_t *out) {
    *out = sync->pending;
    if (sync->count == 0) {
        return;
    }
    cs_time_us_t newest = entry(sync, sync->count - 1)->stamp_us;
    if (newest > sync->base_us) {
        integrate(sync, newest, out);
    }
}
