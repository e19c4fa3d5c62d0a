/*
 * Checkpoints of a running node (docs/persistence.md): at a period (by frame stamp, so a replay
 * checkpoints deterministically) and at every accepted closure or adopted map, the loop thread takes a
 * snapshot of the core's confirmed map, pose, calibration and back-end counts into one of two static
 * slots (bounded: one pass over the map, no I/O, no heap); a writer thread created at open, at normal
 * (SCHED_OTHER) priority with a raised nice value, formats the newest slot into its own static buffer and
 * writes DIR/checkpoint.map atomically (temp file in DIR, write, fsync, rename, fsync of DIR). The loop
 * never waits on I/O: the mutex guards only the hand-over of a slot; a snapshot taken while the writer
 * is still busy replaces the one waiting (counted as superseded).
 *
 * Also the start-up side: reading a checkpoint, setting an unusable one aside (renamed DIR/checkpoint.map
 * .bad-<n>, never deleted).
 *
 * Thread-safety: cs_checkpoint_frame and cs_checkpoint_stats from the loop thread only; the struct is the
 * caller's (static storage: it holds two cs_mapfile_t and the text buffer, about 0.6 MB).
 */
#ifndef CONESLAM_FW_CS_CHECKPOINT_H
#define CONESLAM_FW_CS_CHECKPOINT_H

#include <pthread.h>
#include <stdbool.h>
#include <stdint.h>

#include "cs_mapfile.h"

#define CS_CHECKPOINT_NAME "checkpoint.map"

typedef struct {
    uint64_t snapshots;       /* handed to the writer */
    uint64_t superseded;      /* replaced by a newer one before the writer took them */
    uint64_t written;         /* files written and renamed into place */
    uint64_t failed;          /* writes that failed (the previous file stays) */
    bool last_failed;         /* the newest write failed */
    int64_t last_stamp_us;    /* stamp of the newest file written */
    uint64_t max_snapshot_ns; /* loop thread: the longest snapshot ... */
    uint64_t sum_snapshot_ns; /* ... and the sum of all (mean = sum / snapshots) */
    uint64_t max_format_ns;   /* writer: the longest serialisation into text */
    uint64_t max_write_ns;    /* writer: the longest write + fsync + rename + directory fsync */
    uint64_t last_bytes;      /* size of the newest file */
    char last_error[256];
} cs_checkpoint_stats_t;

typedef enum {
    CS_CKPT_SLOT_FREE = 0,
    CS_CKPT_SLOT_FILLING = 1, /* the loop is taking a snapshot into it */
    CS_CKPT_SLOT_READY = 2,   /* waits for the writer */
    CS_CKPT_SLOT_WRITING = 3  /* the writer formats and writes it */
} cs_ckpt_slot_state_t;

typedef struct {
    bool open;
    char path[4096]; /* DIR/checkpoint.map */
    int64_t period_us;
    /* loop side */
    bool have_next;
    int64_t next_us; /* stamp at or after which the next periodic checkpoint is due */
    bool have_be;
    uint32_t closures, adoptions;
    /* shared, under mu */
    pthread_mutex_t mu;
    pthread_cond_t cv;
    pthread_t thread;
    bool stop;
    cs_ckpt_slot_state_t state[2];
    cs_checkpoint_stats_t stats;
    cs_mapfile_t slot[2];
    /* writer only */
    char text[CS_MAPFILE_MAX_BYTES];
} cs_checkpoint_t;

/* Creates DIR (mkdir -p) and starts the writer thread. period_s > 0. False with a message when the
 * directory cannot be made or the thread not started. */
bool cs_checkpoint_open(cs_checkpoint_t *c, const char *dir, double period_s, char *err, size_t err_len);

/* Loop thread, after each accepted frame: a snapshot when the period has passed since the last one (by
 * stamp; the first one a period after the first frame) or the back-end accepted a closure or adopted a
 * map since the last frame. True when one was handed to the writer. */
bool cs_checkpoint_frame(cs_checkpoint_t *c, const cs_slam_t *slam, cs_time_us_t stamp_us);

/* A copy of the counters (locks the mutex for the copy). */
void cs_checkpoint_stats(cs_checkpoint_t *c, cs_checkpoint_stats_t *out);

/* Lets the writer finish what is waiting, stops and joins it. */
void cs_checkpoint_close(cs_checkpoint_t *c);

typedef enum {
    CS_RESUME_NONE = 0, /* no file there */
    CS_RESUME_OK = 1,   /* *out holds a valid file */
    CS_RESUME_BAD = 2   /* unusable: set aside (renamed), msg says why and where */
} cs_resume_t;

/* Reads path (a checkpoint or a map file) into *out. An unusable file (unreadable, truncated, wrong
 * version, corrupt, out of range) is renamed to path.bad-<n> (the first n in 1..999 not taken) when
 * set_aside, and the message names the reason and the new name. buf: CS_MAPFILE_MAX_BYTES. */
cs_resume_t cs_checkpoint_read(const char *path, bool set_aside, char *buf, size_t cap, cs_mapfile_t *out, char *msg,
                               size_t msg_len);

/* How a checkpoint becomes the core's start (cs_known_map_t): the hint is the file's pose (or the
 * caller's), searched within hint_radius_m and hint_yaw_rad (a negative hint_radius_m: anywhere) once the
 * core has moved it on over the restart's gap, from the file's stamp to the first odometry sample, and
 * widened the window by what the gap may hide: the speed's change (max_accel_mps2, at most
 * max_speed_mps over the gap) and the yaw rate's (max_yaw_accel_radps2, at most max_yaw_rate_radps);
 * see cs_known_map_t. */
typedef struct {
    double hint_radius_m, hint_yaw_rad;
    double max_speed_mps, max_yaw_rate_radps, max_accel_mps2, max_yaw_accel_radps2;
} cs_resume_rules_t;

/* The known map over m's cones (pointers into m) for a car at hint. resume: the hint held at the file's
 * stamp and the car drove on (a restart's gap, judged by the core); a file without a pose has no gap
 * and is searched anywhere, at any heading (the hint is the caller's). Not a resume (a start map): the hint holds at the first odometry sample. */
cs_known_map_t cs_resume_known_map(const cs_mapfile_t *m, cs_pose_t hint, const cs_resume_rules_t *rules,
                                   bool keep_mapping, bool resume);

/* --save-map: the map file of slam at stamp_us, written atomically to path. *n_cones and *n_bytes
 * receive what was written. Uses static buffers: call from one thread, at the end of a run. */
bool cs_persist_save_map(const char *path, const cs_slam_t *slam, cs_time_us_t stamp_us, uint32_t *n_cones,
                         size_t *n_bytes, char *err, size_t err_len);

/* cs_slam_load_map (the core's re-localisation on a known map). In a build made with -DCS_NO_LOAD_MAP
 * (a core without it) CS_E_STATE, and the caller reports that the known map was not used. */
CS_NODISCARD cs_status_t cs_persist_load_map(cs_slam_t *slam, const cs_known_map_t *map);

#endif
