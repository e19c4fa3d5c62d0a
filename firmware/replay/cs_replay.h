/*
 * The replay adapter: reads a recorded run directory (docs/formats.md) into memory at start-up and
 * yields its inputs in the order the node consumed them: by arrival time (CAN: the log stamp; cones:
 * "t_rx" when the line has it, else its capture stamp "t"), CAN first on equal times, file order
 * otherwise. A malformed line is reported with file and line number, counted, and skipped.
 * Allocates while loading (this is start-up), never while the loop runs.
 */
#ifndef CONESLAM_FW_CS_REPLAY_H
#define CONESLAM_FW_CS_REPLAY_H

#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>

#include "coneslam/cs_params.h"
#include "coneslam/cs_types.h"

#define CS_REPLAY_MAX_CONES_PER_LINE 1024

typedef struct {
    int64_t stamp_us;
    uint32_t id;
    uint8_t len;
    uint8_t data[8];
} cs_replay_can_t;

typedef struct {
    int64_t stamp_us;
    int64_t arrival_us;
    uint32_t first_cone;
    uint32_t n_cones;
} cs_replay_frame_t;

typedef struct {
    uint64_t can_lines;
    uint64_t can_malformed;
    uint64_t can_fd_or_remote; /* well-formed but not a classic data frame: skipped */
    uint64_t cones_lines;
    uint64_t cones_malformed;
    uint64_t cones_bad_entries; /* a cone entry without finite x/y or with an unknown tag */
    uint64_t cones_over_line_cap;
    uint64_t out_of_order; /* lines whose arrival time went backwards (sorted stably) */
} cs_replay_counters_t;

typedef struct {
    cs_replay_can_t *can;
    uint32_t n_can;
    cs_replay_frame_t *frames;
    uint32_t n_frames;
    cs_cone_obs_t *cones;
    uint32_t n_cones;
    bool have_start;
    cs_pose_t start; /* from track.csv's car_start, when present */
    cs_replay_counters_t counters;
    uint32_t messages; /* problems printed so far (capped) */
    FILE *log;         /* where problems are reported (stderr) */
} cs_replay_t;

/* Loads DIR/can.log and DIR/cones.jsonl (both required), DIR/track.csv (optional: the start pose)
 * and DIR/meta.json (optional: "vehicle" geometry applied to *params, range-checked). Returns false
 * with a message in err when the directory is unusable (a missing file, a bad meta.json value). */
bool cs_replay_load(cs_replay_t *r, const char *dir, cs_params_t *params, char *err, size_t err_len);
void cs_replay_free(cs_replay_t *r);

/* Parsers, public for tests and fuzzing. */
bool cs_replay_parse_can_line(const char *line, size_t len, cs_replay_can_t *out, bool *skipped, const char **why);
/* Parses one cones.jsonl line into cones[0..cap); *n receives the count kept. */
bool cs_replay_parse_cones_line(const char *line, size_t len, cs_replay_frame_t *frame, cs_cone_obs_t *cones,
                                uint32_t cap, uint32_t *n, uint32_t *bad_entries, uint32_t *over_cap, const char **why);

/* Merged consumption order: calls can() or frame() for every input. */
typedef struct {
    void (*can)(void *ctx, const cs_replay_can_t *f);
    void (*frame)(void *ctx, const cs_frame_t *f, int64_t arrival_us);
    void *ctx;
} cs_replay_sink_t;
void cs_replay_run(const cs_replay_t *r, const cs_replay_sink_t *sink);

#endif
