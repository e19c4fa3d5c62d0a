/*
 * The live node: SocketCAN in, Cyclone DDS in and out, in one single-threaded deterministic loop.
 *
 * Each cycle waits (poll) at most loop_period_ms for the CAN socket or the DDS reader, then drains a
 * bounded burst of each, CAN first: every CAN frame goes through the DBC codec to the core as it is read
 * (kernel receive stamps, in kernel order), every cone sample is validated by the DDS adapter and handed
 * to the core; the core fuses a frame at its own stamp with the odometry it holds. Outputs are published
 * at their configured rates. With record_dir set, everything consumed is written as a run directory, in
 * consumption order, so `coneslam-node --replay` of it feeds the core the same calls and reproduces the
 * final map bit for bit (each cone line's t_rx is the stamp of the last CAN frame consumed before it).
 * With [persist] checkpoint (--checkpoint), one more thread, created at start and never on the loop's
 * path: the checkpoint writer (cs_checkpoint.h); the loop only hands it a snapshot. At start a young
 * checkpoint is resumed, else [persist] start_map is loaded (docs/persistence.md); a recording of such a
 * run replays to the same map only with the same file given to --resume / --map.
 */
#ifndef CONESLAM_FW_CS_LIVE_H
#define CONESLAM_FW_CS_LIVE_H

#include <stdbool.h>

#include "cs_config_file.h"
#include "cs_node_state.h"

typedef struct {
    const char *out_dir;     /* final map.csv, poses.csv, stats.json here when not NULL */
    const char *config_path; /* for the log */
    bool dds_loopback;       /* confine DDS to loopback (tests) instead of CYCLONEDDS_URI / defaults */
    double duration_s;       /* stop after this long (0: until SIGINT/SIGTERM) */
} cs_live_opts_t;

/* Runs until a signal (or the duration) on node, the caller's (cs_node_state.h: its core, loop,
 * checkpoint writer and start map; initialised here, and the checkpoint writer closed before return).
 * Returns the process exit status: 0; 2 when the start map ([persist] start_map) cannot be read or the
 * core's init fails; 3 when the CAN interface, DDS, the recording or the outputs cannot be opened at
 * start, or the final outputs cannot be written (each with a clear message on stderr). Every exit goes
 * through one cleanup path: whatever was opened is closed. CLOCK_REALTIME steps are taken out of the
 * input stamps (the node's clock, in cs_live.c; counted in stats.json "live" "clock" and raised as the
 * CLOCK event). */
int cs_live_run(cs_node_state_t *node, const cs_node_config_t *cfg, const cs_live_opts_t *opts);

#endif
