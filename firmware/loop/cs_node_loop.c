#include "cs_node_loop.h"

#include <string.h>

cs_status_t cs_node_loop_init(cs_node_loop_t *loop, cs_slam_t *slam, cs_algorithm_t algorithm,
                              const cs_params_t *params, cs_pose_t start, uint64_t seed, bool use_yaw_rate) {
    cs_frame_hook_t hook = loop->on_frame;
    void *ctx = loop->hook_ctx;
    memset(loop, 0, sizeof *loop);
    loop->on_frame = hook;
    loop->hook_ctx = ctx;
    loop->slam = slam;
    cs_can_odom_init(&loop->can, use_yaw_rate);
    cs_latency_reset(&loop->frame_latency);
    cs_latency_reset(&loop->odom_latency);
    cs_latency_reset(&loop->closing_latency);
    cs_latency_reset(&loop->solve_latency);
    return cs_slam_init(slam, algorithm, params, start, seed);
}

void cs_node_loop_can(cs_node_loop_t *loop, uint32_t id, const uint8_t *data, uint8_t len, int64_t stamp_us) {
    cs_odom_sample_t s;
    if (!cs_can_odom_frame(&loop->can, id, data, len, stamp_us, &s)) {
        return;
    }
    uint64_t t0 = cs_monotonic_ns();
    cs_status_t st = cs_slam_add_odometry(loop->slam, &s);
    cs_latency_add(&loop->odom_latency, cs_monotonic_ns() - t0);
    if (st != CS_OK) {
        loop->odom_rejected++; /* the core counts it by reason */
    }
}

static void timed(cs_latency_t *l, cs_time_us_t *worst_stamp_us, uint64_t dt_ns, cs_time_us_t stamp_us) {
    if (l->count == 0 || dt_ns > l->max_ns) {
        *worst_stamp_us = stamp_us;
    }
    cs_latency_add(l, dt_ns);
}

bool cs_node_loop_frame(cs_node_loop_t *loop, const cs_frame_t *frame) {
    loop->frames_in++;
    /* The back-end's status on either side of the call, outside the timed span: whether this frame ran a
     * solver slice (its slice count or the frames it kept from the record moved, or a closure, adoption
     * or abandoned solve began or ended one) and whether it was in the closure's CLOSING mode. */
    cs_backend_status_t b0, b1;
    bool have_b = cs_slam_backend_status(loop->slam, &b0) == CS_OK;
    uint64_t t0 = cs_monotonic_ns();
    cs_status_t st = cs_slam_add_frame(loop->slam, frame);
    uint64_t dt = cs_monotonic_ns() - t0;
    if (st != CS_OK) {
        loop->frames_rejected++;
        return false;
    }
    timed(&loop->frame_latency, &loop->frame_worst_stamp_us, dt, frame->stamp_us);
    if (have_b && cs_slam_backend_status(loop->slam, &b1) == CS_OK) {
        if (b0.mode == CS_MODE_CLOSING || b1.mode == CS_MODE_CLOSING) {
            timed(&loop->closing_latency, &loop->closing_worst_stamp_us, dt, frame->stamp_us);
        }
        if (b1.frames_solving != b0.frames_solving || b1.adoptions != b0.adoptions ||
            b1.closures_accepted != b0.closures_accepted || b1.numeric_failures != b0.numeric_failures) {
            timed(&loop->solve_latency, &loop->solve_worst_stamp_us, dt, frame->stamp_us);
        }
    }
    if (loop->on_frame != NULL) {
        loop->on_frame(loop->hook_ctx, loop, frame->stamp_us);
    }
    return true;
}

bool cs_node_loop_changes(cs_node_loop_t *loop, cs_map_change_t *buf, uint32_t cap, uint32_t max_calls,
                          cs_changes_sink_t sink, void *ctx) {
    for (uint32_t k = 0; k < max_calls; k++) {
        uint32_t n = 0;
        cs_status_t st = cs_slam_changes(loop->slam, buf, cap, &n);
        if (n > 0) {
            sink(ctx, buf, n);
        }
        if (st != CS_E_FULL) {
            return st == CS_OK; /* CS_E_ARG / CS_E_STATE: the core refused the call; the caller hears of it */
        }
    }
    return false;
}

void cs_node_loop_health(const cs_node_loop_t *loop, int64_t now_us, cs_health_input_t *in) {
    memset(in, 0, sizeof *in);
    in->now_us = now_us;
    const cs_can_counters_t *cc = &loop->can.counters;
    in->have_speed = cc->speeds > 0;
    in->speed_us = loop->can.last_speed_us;
    in->have_steer = loop->can.have_steer;
    in->steer_us = loop->can.steer_stamp_us;
    /* A frame the decoder refused, or a sample the core refused: both are CAN input lost. Foreign ids
     * (ignored_id) are other traffic on a shared bus, not a fault. */
    in->events[CS_HEALTH_EV_CAN_REJECTS] = cc->rejected_length + cc->rejected_range + cc->rejected_unpack +
                                           loop->odom_rejected;
    in->events[CS_HEALTH_EV_CONE_REJECTS] = loop->frames_rejected;
    const cs_counters_t *c = cs_slam_counters(loop->slam);
    in->events[CS_HEALTH_EV_NUMERIC] = c->numeric_failures + c->pool_exhausted; /* a skipped update either way */
    in->events[CS_HEALTH_EV_MAP_FULL] = c->landmark_capacity_overflow;
    /* A frame stamped ahead of the newest odometry by more than the sync allows: the perception clock and
     * the CAN stamps (the node's clock) disagree. */
    in->events[CS_HEALTH_EV_CLOCK] = c->frames_rejected_future;
    /* A known map on which the pose could not be found (cs_reloc: reloc_failed) is the persistence
     * fault's business: the map the node was asked to start on is not usable (docs/persistence.md). */
#ifndef CS_NO_LOAD_MAP /* a core without known maps (cs_checkpoint.h) has no reloc_failed */
    cs_backend_status_t b;
    in->persist_fault = cs_slam_backend_status(loop->slam, &b) == CS_OK && b.reloc_failed;
#endif
    if (loop->slam->algorithm == CS_ALGO_FASTSLAM2 && c->frames_accepted > 0) {
        in->neff = cs_slam_neff(loop->slam);
        in->n_particles = loop->slam->params.n_particles;
    }
}
