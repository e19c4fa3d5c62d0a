/*
 * The node's one deterministic loop body, shared by live and replay: inputs arrive here in the order
 * the node consumed them (CAN frames and perception frames), are decoded and handed to the core,
 * and each core call is timed with CLOCK_MONOTONIC. The same sequence of calls gives the same bits,
 * whichever adapter produced it. No heap; one thread.
 */
#ifndef CONESLAM_FW_CS_NODE_LOOP_H
#define CONESLAM_FW_CS_NODE_LOOP_H

#include <stdint.h>

#include "coneslam/cs_slam.h"
#include "cs_can_odom.h"
#include "cs_health.h"
#include "cs_latency.h"

typedef struct cs_node_loop cs_node_loop_t;
/* Called after every accepted perception frame. */
typedef void (*cs_frame_hook_t)(void *ctx, const cs_node_loop_t *loop, cs_time_us_t stamp_us);

struct cs_node_loop {
    cs_slam_t *slam;
    cs_can_odom_t can;
    cs_latency_t frame_latency;
    cs_latency_t odom_latency;
    /* The frames of frame_latency in which the lap-closure back-end worked: closing_latency those in
     * mode CLOSING before or after the call (the closure's smoothing, ending in its adoption);
     * solve_latency every frame that ran a solver slice, the re-solves after the closure included. */
    cs_latency_t closing_latency;
    cs_latency_t solve_latency;
    /* Stamp of the slowest frame of each (0: none yet), to find it in poses.csv and events.csv. */
    cs_time_us_t frame_worst_stamp_us, closing_worst_stamp_us, solve_worst_stamp_us;
    uint64_t frames_in;
    uint64_t frames_rejected; /* by the core: stale, future, no odometry (by reason in its counters) */
    uint64_t odom_rejected;
    cs_frame_hook_t on_frame;
    void *hook_ctx;
};

cs_status_t cs_node_loop_init(cs_node_loop_t *loop, cs_slam_t *slam, cs_algorithm_t algorithm,
                              const cs_params_t *params, cs_pose_t start, uint64_t seed, bool use_yaw_rate);
void cs_node_loop_can(cs_node_loop_t *loop, uint32_t id, const uint8_t *data, uint8_t len, int64_t stamp_us);
/* True when the core accepted the frame. */
bool cs_node_loop_frame(cs_node_loop_t *loop, const cs_frame_t *frame);
/* Hands the core's pending map changes (cs_slam_changes) to sink in batches of at most cap, buf being the
 * caller's buffer of cap entries, calling the core at most max_calls times: a full buffer is handed on
 * and the core resumes where it stopped. True when everything pending went out; false when some is
 * left (the next call resumes: nothing is lost) or the core refused the call (CS_E_ARG, CS_E_STATE: a
 * state not initialised, a bug of the caller's; nothing was handed on). An adoption can move every cone
 * and remove duplicates: CS_NODE_CHANGE_CALLS(cap) calls hand on everything there can be (a REMOVED and
 * a NEW per slot). */
typedef void (*cs_changes_sink_t)(void *ctx, const cs_map_change_t *changes, uint32_t n);
#define CS_NODE_CHANGE_CALLS(cap) ((2u * (uint32_t)CS_MAX_LANDMARKS + (cap)-1u) / (cap) + 1u)
bool cs_node_loop_changes(cs_node_loop_t *loop, cs_map_change_t *buf, uint32_t cap, uint32_t max_calls,
                          cs_changes_sink_t sink, void *ctx);
/* The health inputs the loop body knows (CAN stamps and rejections, the core's counters, N_eff) at
 * now_us; the adapter adds its own (interface state, DDS counters, loop slips, the newest frame). */
void cs_node_loop_health(const cs_node_loop_t *loop, int64_t now_us, cs_health_input_t *in);

#endif
