/* The node's file outputs (docs/formats.md): map.csv, poses.csv, map_timeline.csv, faults.csv, events.csv
 * and stats.json. */
#ifndef CONESLAM_FW_CS_OUTPUTS_H
#define CONESLAM_FW_CS_OUTPUTS_H

#include <stdbool.h>
#include <stdio.h>

#include "coneslam/cs_slam.h"
#include "cs_health.h"
#include "cs_node_loop.h"
#include "cs_replay.h"

typedef struct {
    FILE *poses;
    FILE *timeline;
    int64_t timeline_period_us;
    int64_t next_timeline_us;
    bool have_timeline;
    FILE *faults; /* faults.csv: one row per change of the health word */
    bool have_faults;
    uint32_t last_faults;
    FILE *events; /* events.csv: the back-end's mode changes, closures and adoptions */
    bool have_backend;
    cs_backend_status_t last_backend;
} cs_outputs_t;

/* What stats.json carries beside the loop's and the core's counters. Any member may be NULL. */
typedef struct {
    const cs_replay_counters_t *replay; /* replay: the run directory's line counters */
    const cs_health_t *health;          /* the health word at the end, and its transitions per bit */
    /* live: writes the adapter's own blocks (DDS counters, loop slips: the rest of /slam/status), each
     * as `  "name": {...},\n` */
    void (*write_live)(FILE *f, const void *ctx);
    const void *live_ctx;
} cs_outputs_extra_t;

/* mkdir -p: creates dir and its parents (0775); true when it exists afterwards. */
bool cs_mkdir_p(const char *dir);
/* Writes integer microseconds as exact decimal seconds ("1702570000.066667"): no binary rounding. */
void cs_print_seconds(FILE *f, cs_time_us_t t_us);

/* Opens OUT_DIR/poses.csv, OUT_DIR/map_timeline.csv, OUT_DIR/faults.csv and OUT_DIR/events.csv (creating
 * OUT_DIR if needed). */
bool cs_outputs_open(cs_outputs_t *o, const char *out_dir, double timeline_period_s, char *err, size_t err_len);
/* After each frame: one poses.csv row, a map snapshot when the timeline period has passed, and an
 * events.csv row for each change of the back-end's record (stamp_us,event,detail): `mode` with the mode's
 * name at the first frame and at every change, `closure` when one is accepted, `adoption` when a
 * corrected map is adopted, `solve_abandoned` when a solve fails. */
void cs_outputs_frame(cs_outputs_t *o, const cs_slam_t *slam, cs_time_us_t stamp_us);
/* events.csv only: the back-end's closure/adoption/mode changes since the last frame (after cs_slam_finish). */
void cs_outputs_backend(cs_outputs_t *o, const cs_slam_t *slam, cs_time_us_t stamp_us);
/* A faults.csv row (t, the word in hex, the names of its bits) when the word differs from the last row. */
void cs_outputs_faults(cs_outputs_t *o, cs_time_us_t t_us, uint32_t faults);
/* Closes whatever cs_outputs_open opened (a failed open has already closed its part); for a run that ends
 * before cs_outputs_finish. Idempotent. */
void cs_outputs_close(cs_outputs_t *o);
/* Writes OUT_DIR/map.csv and OUT_DIR/stats.json and closes everything. */
bool cs_outputs_finish(cs_outputs_t *o, const char *out_dir, const cs_node_loop_t *loop,
                       const cs_outputs_extra_t *extra, const char *algorithm, uint64_t seed, char *err,
                       size_t err_len);

#endif
