/*
 * coneslam node config file: reads an INI file (with inih) into the core's cs_params_t plus the node's
 * own settings, at start-up only.
 *
 * Every key lives in a table: the core's (cs_params_table(), include/coneslam/cs_params.h) and the
 * node's (cs_node_keys_table(), below). A new node setting is a new field in cs_node_config_t and a new
 * row in the node table, nothing else. The reader is strict: an unknown section or key, a key in the
 * wrong section, a duplicated key, a value that does not parse (completely), an out-of-range value or a
 * broken cross-field rule is an error whose message names the file, the line, the key and the value.
 * Keys the file does not set keep their defaults.
 *
 * Contract: no global state; reentrant (inih keeps no state between calls). Memory is the caller's:
 * *out and err. On failure *out is left untouched. Numbers are read with strtod/strtoll, which follow
 * the C locale the node runs in (the node never calls setlocale). Never aborts on file data: every
 * problem in the input is a CS_E_PARAM with a message.
 */
#ifndef CONESLAM_FIRMWARE_CS_CONFIG_FILE_H
#define CONESLAM_FIRMWARE_CS_CONFIG_FILE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "coneslam/cs_params.h"
#include "cs_health.h"
#include "coneslam/cs_types.h"

/* A size for the caller's error buffer that fits every message with a reasonable path. */
#define CS_CONFIG_ERR_LEN 512

typedef struct {
    cs_params_t slam; /* the core's tunables, sections [vehicle] ... [map] */

    /* --- [node] --- */
    cs_algorithm_t algorithm; /* which SLAM back end runs */
    uint64_t seed;            /* seed of the core's PRNG */
    char record_dir[256];     /* live: record what the node consumed as a run directory ("" = off) */

    /* --- [can] --- */
    char can_interface[32];      /* SocketCAN interface: can0 on the car, vcan0 in tests */
    bool use_yaw_rate;           /* fuse AI2LOG_Dynamics2's yaw rate when present */
    uint32_t wheel_silence_ms;   /* wheel speeds silent longer than this raise a fault bit */
    uint32_t steer_silence_ms;   /* steering silent longer than this raises a fault bit */
    uint32_t interface_check_ms; /* how often a missing or downed interface is looked for again */

    /* --- [dds] --- */
    uint32_t domain_id;             /* DDS domain (ROS_DOMAIN_ID) */
    char cones_frame_id[64];        /* the frame perception must stamp its cones in */
    double max_cone_range_m;        /* a cone farther than this makes the sample absurd: rejected */
    uint32_t max_stamp_age_ms;      /* a sample stamped older than this (vs. now) is rejected */
    uint32_t max_stamp_lead_ms;     /* a sample stamped further than this in the future is rejected */
    uint32_t perception_silence_ms; /* no cone frame accepted for this long raises PERCEPTION_SILENT */
    char interfaces[128];           /* network interfaces DDS binds to, comma-separated ("" = Cyclone's choice) */

    /* --- [fastslam], the node's own key beside the core's --- */
    double low_neff_ratio; /* N_eff below this x particles raises LOW_NEFF (0: never) */

    /* --- [loop] --- */
    uint32_t loop_period_ms;  /* the loop's cycle: it waits at most this long for input */
    double pose_rate_hz;      /* /slam/pose publish rate */
    double map_rate_hz;       /* /slam/map publish rate */
    double updates_rate_hz;   /* /slam/map_updates publish rate */
    double status_rate_hz;    /* /slam/status publish rate */
    double latency_budget_us; /* worst-case update latency the CI budget check allows */
    uint32_t rt_priority;     /* SCHED_FIFO priority (0: stay SCHED_OTHER) */
    int32_t cpu;              /* CPU to pin the loop to (-1: no pinning) */
    bool mlock;               /* mlockall(MCL_CURRENT | MCL_FUTURE) at start */

    /* --- [persist]: map files, known-map start, checkpoints, resume (docs/persistence.md) --- */
    char save_map[256];                 /* write the map file here at the end of a run ("" = off) */
    char start_map[256];                /* start on this known map: a map file or a track CSV ("" = off) */
    bool start_map_keep_mapping;        /* on a known map, map cones beyond the known ones */
    double start_map_cone_var_m2;       /* variance given to a track CSV's cones (they carry none) */
    double start_map_hint_radius_m;     /* the car is within this of the map's start pose (0: there; < 0: anywhere) */
    double start_map_hint_yaw_rad;      /* ... and its heading within this (>= pi: any) */
    bool checkpoint;                    /* live: checkpoint into checkpoint_dir and resume from it at start */
    char checkpoint_dir[256];           /* where checkpoint.map lives */
    double checkpoint_period_s;         /* a checkpoint this often (by frame stamp), and at every closure */
    double resume_max_age_s;            /* a checkpoint older than this is not resumed (0: never resume) */
    double resume_max_speed_mps;        /* a resume's window grows over the gap by at most this x gap ... */
    double resume_max_accel_mps2;       /* ... and by at most this x gap^2 / 2 (the speed's change) */
    double resume_max_yaw_rate_radps;   /* a resume's heading window grows by at most this x gap ... */
    double resume_max_yaw_accel_radps2; /* ... and by at most this x gap^2 / 2 (the yaw rate's change) */
} cs_node_config_t;

typedef enum {
    CS_NODE_KEY_STRING = 0, /* char[size] field; the value must fit with its NUL */
    CS_NODE_KEY_BOOL = 1,   /* bool field; "true" or "false" */
    CS_NODE_KEY_INT = 2,    /* int32_t or int64_t field (by size); decimal integer */
    CS_NODE_KEY_UINT = 3,   /* uint32_t or uint64_t field (by size); decimal integer */
    CS_NODE_KEY_DOUBLE = 4, /* double field; a finite number */
    CS_NODE_KEY_CHOICE = 5  /* an enum field (int-sized); one of the row's choice names */
} cs_node_key_type_t;

typedef struct {
    const char *name; /* as written in the file */
    int value;        /* the enum value stored */
} cs_node_choice_t;

typedef struct {
    const char *name;    /* the config-file key */
    const char *section; /* the section it is written under */
    const char *unit;    /* "m", "s", "1", ...; "" for strings, bools and choices */
    const char *doc;     /* one line */
    cs_node_key_type_t type;
    size_t offset;                   /* offsetof(cs_node_config_t, field) */
    size_t size;                     /* sizeof the field (a STRING's capacity, NUL included) */
    const char *def;                 /* the default, written exactly as in the file */
    const char *min;                 /* INT, UINT, DOUBLE: inclusive bounds, written as in the file; */
    const char *max;                 /*   NULL means the field type's own limit */
    const cs_node_choice_t *choices; /* CHOICE: allowed names, ended by {NULL, 0} */
} cs_node_key_info_t;

/* The node's keys, in file order. *count receives the length. */
const cs_node_key_info_t *cs_node_keys_table(uint32_t *count);
const cs_node_key_info_t *cs_node_key_find(const char *name);

/* The health word's thresholds from the config: the silence timeouts, the N_eff floor, and an event
 * hold of two status periods. */
cs_health_config_t cs_node_health_config(const cs_node_config_t *cfg);

/* The core's defaults (cs_params_default) and every node key's default. */
void cs_node_config_default(cs_node_config_t *cfg);

/* Parses one value written as in the file into the field key describes, in the struct at base
 * (normally a cs_node_config_t; the tests use their own rows). On failure the field is untouched and
 * err says "section.key = value ..." and why. Also the seam for a command-line override. */
CS_NODISCARD cs_status_t cs_node_key_parse(const cs_node_key_info_t *key, const char *text, void *base, char *err,
                                           size_t err_len);

/* Fills *out with the defaults, then applies the file at path. Errors start "path:line: ", or
 * "path: " for a file-level one (cannot open or read it, a cross-field rule). err may be NULL. */
CS_NODISCARD cs_status_t cs_config_load_file(const char *path, cs_node_config_t *out, char *err, size_t err_len);

/* The same for a NUL-terminated text (tests and fuzzing); messages name it "<string>". */
CS_NODISCARD cs_status_t cs_config_load_string(const char *text, cs_node_config_t *out, char *err, size_t err_len);

#endif
