/*
 * The node's config file. inih splits lines into sections and key = value pairs; this file feeds it
 * lines through its own reader (which counts them, so every message has a line number whatever inih's
 * build options, and which rejects what inih would silently accept or mangle: over-long lines, NUL
 * bytes, junk after a section header, indented lines that inih would glue onto the previous value),
 * then maps each pair onto the core's table or the node's table and checks the value.
 */
#include "cs_config_file.h"

#include <ctype.h>
#include <errno.h>
#include <float.h>
#include <inttypes.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <ini.h>

#if defined(__GNUC__)
#define CS_PRINTF(fmt_idx, arg_idx) __attribute__((format(printf, fmt_idx, arg_idx)))
#else
#define CS_PRINTF(fmt_idx, arg_idx)
#endif

/* CHOICE fields are stored as int; an enum of another size would need its own case. */
_Static_assert(sizeof(cs_algorithm_t) == sizeof(int), "cs_algorithm_t is not int-sized");
_Static_assert(sizeof(long long) == sizeof(int64_t), "strtoll must cover int64_t exactly");

/* A config file has a few hundred lines; this bounds the work on hostile input and keeps inih's int
 * line counter far from overflow. */
#define CS_CONFIG_MAX_LINES 100000
/* Rows per table the duplicate tracker can hold; cs_config_load_* fail loudly if a table outgrows it. */
#define CS_CONFIG_MAX_ROWS 128
/* Longest name or value quoted back in a message. */
#define CS_SHOW_MAX 60
#define CS_NAME_MAX 64
/* Room for any number as text (%.17g of a double, an int64). */
#define CS_NUM_TEXT 40

/* ---- the node's table ---------------------------------------------------------------------------- */

static const cs_node_choice_t k_algorithms[] = {
    {"fastslam2", CS_ALGO_FASTSLAM2},
    {"ekf", CS_ALGO_EKF},
    {NULL, 0},
};

#define N_SIZE(field) sizeof(((cs_node_config_t *)0)->field)
#define N_ROW(sec, field, type, unit, def, lo, hi, choices, doc) \
    { #field, sec, unit, doc, type, offsetof(cs_node_config_t, field), N_SIZE(field), def, lo, hi, choices }
/* One macro per type; lo/hi are strings (or NULL for the field type's limit), def is the text the file
 * shows. */
#define N_STRING(sec, field, def, doc) N_ROW(sec, field, CS_NODE_KEY_STRING, "", def, NULL, NULL, NULL, doc)
#define N_BOOL(sec, field, def, doc) N_ROW(sec, field, CS_NODE_KEY_BOOL, "", def, NULL, NULL, NULL, doc)
#define N_INT(sec, field, unit, def, lo, hi, doc) N_ROW(sec, field, CS_NODE_KEY_INT, unit, def, lo, hi, NULL, doc)
#define N_UINT(sec, field, unit, def, lo, hi, doc) N_ROW(sec, field, CS_NODE_KEY_UINT, unit, def, lo, hi, NULL, doc)
#define N_DOUBLE(sec, field, unit, def, lo, hi, doc) N_ROW(sec, field, CS_NODE_KEY_DOUBLE, unit, def, lo, hi, NULL, doc)
#define N_CHOICE(sec, field, def, choices, doc) N_ROW(sec, field, CS_NODE_KEY_CHOICE, "", def, NULL, NULL, choices, doc)

static const cs_node_key_info_t k_node_keys[] = {
    N_CHOICE("node", algorithm, "fastslam2", k_algorithms,
             "SLAM back end: fastslam2 (particle filter) or ekf (one joint Gaussian)"),
    N_UINT("node", seed, "", "1", NULL, NULL, "seed of the core's PRNG; same seed and inputs give the same map"),
    N_STRING("node", record_dir, "", "live: write what the node consumed as a run directory here (empty: off)"),

    N_STRING("can", can_interface, "can0", "SocketCAN interface the odometry arrives on (vcan0 in tests)"),
    N_BOOL("can", use_yaw_rate, "true", "fuse the yaw rate of AI2LOG_Dynamics2 (0x501) when it is on the bus"),
    N_UINT("can", wheel_silence_ms, "ms", "100", "1", "10000", "wheel speeds silent this long raise a fault bit"),
    N_UINT("can", steer_silence_ms, "ms", "100", "1", "10000", "steering silent this long raises a fault bit"),
    N_UINT("can", interface_check_ms, "ms", "500", "10", "60000",
           "how often a missing or downed interface is looked for again"),

    N_UINT("dds", domain_id, "1", "0", "0", "232", "DDS domain id (ROS_DOMAIN_ID of the ROS 2 system)"),
    N_STRING("dds", cones_frame_id, "base_footprint", "frame_id perception must stamp its cone arrays with"),
    N_DOUBLE("dds", max_cone_range_m, "m", "60", "1", "1000", "a cone farther than this marks the sample absurd"),
    N_UINT("dds", max_stamp_age_ms, "ms", "500", "1", "60000", "a sample stamped older than this is rejected"),
    N_UINT("dds", max_stamp_lead_ms, "ms", "100", "0", "60000",
           "a sample stamped further than this in the future is rejected"),
    N_UINT("dds", perception_silence_ms, "ms", "500", "1", "60000",
           "no cone frame accepted this long raises a fault bit (PERCEPTION_SILENT)"),
    N_STRING("dds", interfaces, "eth0",
             "network interfaces DDS binds to, comma-separated (lo alone: loopback only; empty: CYCLONEDDS_URI "
             "or Cyclone's own choice)"),

    N_DOUBLE("fastslam", low_neff_ratio, "1", "0.1", "0", "1",
             "N_eff below this fraction of the particles raises a fault bit (LOW_NEFF; 0: never)"),

    N_UINT("loop", loop_period_ms, "ms", "5", "1", "1000", "the loop waits at most this long for input per cycle"),
    N_DOUBLE("loop", pose_rate_hz, "Hz", "50", "0.1", "1000", "/slam/pose publish rate"),
    N_DOUBLE("loop", map_rate_hz, "Hz", "2", "0.01", "100", "/slam/map publish rate"),
    N_DOUBLE("loop", updates_rate_hz, "Hz", "10", "0.1", "1000", "/slam/map_updates publish rate"),
    N_DOUBLE("loop", status_rate_hz, "Hz", "5", "0.1", "100", "/slam/status publish rate"),
    N_DOUBLE("loop", latency_budget_us, "us", "5000", "10", "1000000",
             "worst-case update latency allowed by the latency budget check (scripts/latency-budget.sh)"),
    N_UINT("loop", rt_priority, "1", "50", "0", "99", "SCHED_FIFO priority of the loop (0: stay SCHED_OTHER)"),
    N_INT("loop", cpu, "1", "-1", "-1", "1023", "CPU the loop is pinned to (-1: no pinning)"),
    N_BOOL("loop", mlock, "true", "lock all memory at start (mlockall) so the loop never page-faults"),

    N_STRING("persist", save_map, "",
             "write the map file (docs/persistence.md) here at the end of a run (empty: off; --save-map)"),
    N_STRING("persist", start_map, "",
             "start on this known map: a map file or a track CSV such as tracks/skidpad.csv (empty: off; --map)"),
    N_BOOL("persist", start_map_keep_mapping, "false",
           "on a known map, map new cones beyond the known ones (false: localise only)"),
    N_DOUBLE("persist", start_map_cone_var_m2, "m^2", "0.0025", "1e-06", "100",
             "variance of each cone of a track CSV start map (0.0025: sigma 5 cm)"),
    N_DOUBLE("persist", start_map_hint_radius_m, "m", "0", "-1", "10000",
             "the car starts within this of the map's start pose (track car_start, map file pose; 0 with a heading "
             "window of 0: exactly there, localising from the first frame; -1: anywhere on the map)"),
    N_DOUBLE("persist", start_map_hint_yaw_rad, "rad", "0", "0", "4",
             "... and its heading within this of the start heading (3.1416 or more: any heading)"),
    N_BOOL("persist", checkpoint, "false",
           "live: write checkpoints into checkpoint_dir and resume from a young one at start (--checkpoint; the "
           "systemd unit turns it on)"),
    N_STRING("persist", checkpoint_dir, "/var/lib/coneslam",
             "directory of checkpoint.map (the systemd unit's StateDirectory)"),
    N_DOUBLE("persist", checkpoint_period_s, "s", "2", "0.1", "3600",
             "a checkpoint this often (by frame stamp), and at every accepted closure and adopted map"),
    N_DOUBLE("persist", resume_max_age_s, "s", "60", "0", "86400",
             "a checkpoint older than this at start is not resumed (live; 0: never resume)"),
    N_DOUBLE("persist", resume_max_speed_mps, "m/s", "30", "0", "100",
             "resuming, the checkpoint's pose moves on over the gap at the first sample's speed and yaw rate; "
             "the car is searched for within start_map_hint_radius_m + the smaller of gap x this ..."),
    N_DOUBLE("persist", resume_max_accel_mps2, "m/s^2", "12", "0", "100",
             "... and this x gap^2 / 2 (the speed's change over the gap), + 5 % of the distance moved"),
    N_DOUBLE("persist", resume_max_yaw_rate_radps, "rad/s", "2", "0", "20",
             "... and its heading within start_map_hint_yaw_rad + the smaller of gap x this ..."),
    N_DOUBLE("persist", resume_max_yaw_accel_radps2, "rad/s^2", "3", "0", "100",
             "... and this x gap^2 / 2 (the yaw rate's change over the gap)"),
};

#define N_NODE_KEYS (sizeof k_node_keys / sizeof k_node_keys[0])

cs_health_config_t cs_node_health_config(const cs_node_config_t *cfg) {
    cs_health_config_t h;
    h.wheel_silence_us = (int64_t)cfg->wheel_silence_ms * 1000;
    h.steer_silence_us = (int64_t)cfg->steer_silence_ms * 1000;
    h.perception_silence_us = (int64_t)cfg->perception_silence_ms * 1000;
    h.hold_us = (int64_t)(2e6 / cfg->status_rate_hz);
    h.low_neff_ratio = cfg->low_neff_ratio;
    return h;
}

const cs_node_key_info_t *cs_node_keys_table(uint32_t *count) {
    if (count != NULL) {
        *count = (uint32_t)N_NODE_KEYS;
    }
    return k_node_keys;
}

const cs_node_key_info_t *cs_node_key_find(const char *name) {
    if (name == NULL) {
        return NULL;
    }
    for (size_t i = 0; i < N_NODE_KEYS; i++) {
        if (strcmp(k_node_keys[i].name, name) == 0) {
            return &k_node_keys[i];
        }
    }
    return NULL;
}

/* ---- messages ------------------------------------------------------------------------------------ */

static void msg_set(char *err, size_t err_len, const char *fmt, ...) CS_PRINTF(3, 4);
static void msg_set(char *err, size_t err_len, const char *fmt, ...) {
    if (err == NULL || err_len == 0) {
        return;
    }
    va_list ap;
    va_start(ap, fmt);
    (void)vsnprintf(err, err_len, fmt, ap);
    va_end(ap);
}

/* Text from the file, made safe to print: control bytes become '?', long text is cut with "...". */
typedef struct {
    char s[CS_SHOW_MAX + 4];
} cs_shown_t;

static cs_shown_t show(const char *text) {
    cs_shown_t out;
    size_t n = 0;
    for (; text != NULL && text[n] != '\0' && n < CS_SHOW_MAX; n++) {
        unsigned char c = (unsigned char)text[n];
        out.s[n] = (c < 0x20 || c == 0x7f) ? '?' : (char)c;
    }
    if (text != NULL && text[n] != '\0') {
        memcpy(&out.s[n], "...", 3);
        n += 3;
    }
    out.s[n] = '\0';
    return out;
}

/* The shortest text that reads back as the same double, plain where it can be: 0.5, 40, 6.2832, 1e-5. */
static void fmt_double(char *buf, size_t len, double v) {
    char tmp[CS_NUM_TEXT];
    char best[CS_NUM_TEXT] = "";
    for (int prec = 1; prec <= 17; prec++) {
        (void)snprintf(tmp, sizeof tmp, "%.*g", prec, v);
        if (strtod(tmp, NULL) != v) {
            continue;
        }
        if (strchr(tmp, 'e') == NULL) {
            (void)snprintf(buf, len, "%s", tmp);
            return;
        }
        if (best[0] == '\0') {
            memcpy(best, tmp, sizeof best);
        }
    }
    if (best[0] == '\0') {
        (void)snprintf(best, sizeof best, "%.17g", v);
    }
    /* "1e-05" -> "1e-5", "1.5e+20" -> "1.5e20" */
    char *e = strchr(best, 'e');
    if (e != NULL) {
        char *w = e + 1;
        const char *r = e + 1;
        if (*r == '+') {
            r++;
        } else if (*r == '-') {
            *w++ = *r++;
        }
        while (r[0] == '0' && r[1] != '\0') {
            r++;
        }
        memmove(w, r, strlen(r) + 1);
    }
    (void)snprintf(buf, len, "%s", best);
}

/* Units that mean "a plain number" are left out of messages. */
static const char *unit_suffix(const char *unit) {
    if (unit == NULL || unit[0] == '\0' || strcmp(unit, "1") == 0) {
        return "";
    }
    return unit;
}

/* ---- numbers ------------------------------------------------------------------------------------- */

typedef enum {
    NUM_OK = 0,
    NUM_EMPTY,     /* nothing after '=' */
    NUM_SYNTAX,    /* not a number, or trailing junk */
    NUM_NONFINITE, /* nan, inf, or a double overflow (1e999) */
    NUM_FRACTION,  /* a number, but not written as an integer */
    NUM_RANGE      /* an integer beyond what the field type holds */
} cs_num_status_t;

static cs_num_status_t parse_double(const char *s, double *out) {
    if (s[0] == '\0') {
        return NUM_EMPTY;
    }
    if (isspace((unsigned char)s[0])) {
        return NUM_SYNTAX; /* inih trims values; strtod would skip this silently */
    }
    char *end = NULL;
    errno = 0;
    double v = strtod(s, &end);
    if (end == s || *end != '\0') {
        return NUM_SYNTAX;
    }
    if (!isfinite(v)) {
        return NUM_NONFINITE;
    }
    *out = v; /* an underflow (1e-400) reads as 0 or a subnormal; the range check decides */
    return NUM_OK;
}

/* [+-]?[0-9]+ and nothing else: strtoll alone would accept leading space, and strtoull a minus. */
static bool is_integer_text(const char *s) {
    size_t i = (s[0] == '+' || s[0] == '-') ? 1u : 0u;
    if (s[i] == '\0') {
        return false;
    }
    for (; s[i] != '\0'; i++) {
        if (s[i] < '0' || s[i] > '9') {
            return false;
        }
    }
    return true;
}

static cs_num_status_t not_integer_reason(const char *s) {
    double d;
    cs_num_status_t st = parse_double(s, &d);
    return st == NUM_OK ? NUM_FRACTION : st;
}

static cs_num_status_t parse_i64(const char *s, int64_t *out) {
    if (s[0] == '\0') {
        return NUM_EMPTY;
    }
    if (!is_integer_text(s)) {
        return not_integer_reason(s);
    }
    errno = 0;
    long long v = strtoll(s, NULL, 10);
    if (errno == ERANGE) {
        return NUM_RANGE;
    }
    *out = (int64_t)v;
    return NUM_OK;
}

static cs_num_status_t parse_u64(const char *s, uint64_t *out) {
    if (s[0] == '\0') {
        return NUM_EMPTY;
    }
    if (!is_integer_text(s)) {
        return not_integer_reason(s);
    }
    if (s[0] == '-') {
        /* "-0" is zero; anything else negative is below an unsigned field's range. */
        if (strspn(s + 1, "0") != strlen(s + 1)) {
            return NUM_RANGE;
        }
        *out = 0;
        return NUM_OK;
    }
    errno = 0;
    unsigned long long v = strtoull(s, NULL, 10);
    if (errno == ERANGE) {
        return NUM_RANGE;
    }
    *out = (uint64_t)v;
    return NUM_OK;
}

static cs_status_t range_error(char *err, size_t err_len, const char *section, const char *name, const char *text,
                               const char *lo, const char *hi, const char *unit) {
    const char *u = unit_suffix(unit);
    msg_set(err, err_len, "%s.%s = %s is out of range [%s, %s]%s%s", section, name, show(text).s, lo, hi,
            u[0] != '\0' ? " " : "", u);
    return CS_E_PARAM;
}

static cs_status_t value_error(char *err, size_t err_len, const char *section, const char *name, const char *text,
                               cs_num_status_t st, const char *lo, const char *hi, const char *unit) {
    switch (st) {
    case NUM_EMPTY:
        msg_set(err, err_len, "%s.%s has no value (remove the line to keep the default)", section, name);
        break;
    case NUM_NONFINITE:
        msg_set(err, err_len, "%s.%s = '%s' is not a finite number", section, name, show(text).s);
        break;
    case NUM_FRACTION:
        msg_set(err, err_len, "%s.%s = '%s' is not an integer (write digits only: no fraction, no exponent)", section,
                name, show(text).s);
        break;
    case NUM_RANGE: return range_error(err, err_len, section, name, text, lo, hi, unit);
    case NUM_SYNTAX:
    case NUM_OK:
    default: msg_set(err, err_len, "%s.%s = '%s' is not a number", section, name, show(text).s); break;
    }
    return CS_E_PARAM;
}

/* ---- one value of each table --------------------------------------------------------------------- */

static cs_status_t core_value_parse(const cs_param_info_t *p, const char *text, cs_params_t *params, char *err,
                                    size_t err_len) {
    char lo[CS_NUM_TEXT];
    char hi[CS_NUM_TEXT];
    fmt_double(lo, sizeof lo, p->min);
    fmt_double(hi, sizeof hi, p->max);
    double v = 0.0;
    cs_num_status_t st;
    if (p->type == CS_PARAM_DOUBLE) {
        st = parse_double(text, &v);
    } else {
        int64_t i = 0;
        st = parse_i64(text, &i);
        v = (double)i;
    }
    if (st != NUM_OK) {
        return value_error(err, err_len, p->section, p->name, text, st, lo, hi, p->unit);
    }
    if (!(v >= p->min && v <= p->max)) {
        return range_error(err, err_len, p->section, p->name, text, lo, hi, p->unit);
    }
    cs_params_set(params, p, v); /* every integer in range is exact as a double */
    return CS_OK;
}

static cs_status_t bad_row(const cs_node_key_info_t *key, char *err, size_t err_len, const char *why) {
    msg_set(err, err_len, "internal: table row %s.%s: %s", key->section != NULL ? key->section : "?",
            key->name != NULL ? key->name : "?", why);
    return CS_E_ARG;
}

static cs_status_t parse_int_field(const cs_node_key_info_t *key, const char *text, unsigned char *field, char *err,
                                   size_t err_len) {
    int64_t type_lo;
    int64_t type_hi;
    if (key->size == sizeof(int32_t)) {
        type_lo = INT32_MIN;
        type_hi = INT32_MAX;
    } else if (key->size == sizeof(int64_t)) {
        type_lo = INT64_MIN;
        type_hi = INT64_MAX;
    } else {
        return bad_row(key, err, err_len, "INT field is neither 4 nor 8 bytes");
    }
    int64_t lo = type_lo;
    int64_t hi = type_hi;
    if ((key->min != NULL && parse_i64(key->min, &lo) != NUM_OK) ||
        (key->max != NULL && parse_i64(key->max, &hi) != NUM_OK) || lo < type_lo || hi > type_hi || lo > hi) {
        return bad_row(key, err, err_len, "bad range");
    }
    char lo_s[CS_NUM_TEXT];
    char hi_s[CS_NUM_TEXT];
    (void)snprintf(lo_s, sizeof lo_s, "%" PRId64, lo);
    (void)snprintf(hi_s, sizeof hi_s, "%" PRId64, hi);
    int64_t v = 0;
    cs_num_status_t st = parse_i64(text, &v);
    if (st != NUM_OK) {
        return value_error(err, err_len, key->section, key->name, text, st, lo_s, hi_s, key->unit);
    }
    if (v < lo || v > hi) {
        return range_error(err, err_len, key->section, key->name, text, lo_s, hi_s, key->unit);
    }
    if (key->size == sizeof(int32_t)) {
        int32_t v32 = (int32_t)v;
        memcpy(field, &v32, sizeof v32);
    } else {
        memcpy(field, &v, sizeof v);
    }
    return CS_OK;
}

static cs_status_t parse_uint_field(const cs_node_key_info_t *key, const char *text, unsigned char *field, char *err,
                                    size_t err_len) {
    uint64_t type_hi;
    if (key->size == sizeof(uint32_t)) {
        type_hi = UINT32_MAX;
    } else if (key->size == sizeof(uint64_t)) {
        type_hi = UINT64_MAX;
    } else {
        return bad_row(key, err, err_len, "UINT field is neither 4 nor 8 bytes");
    }
    uint64_t lo = 0;
    uint64_t hi = type_hi;
    if ((key->min != NULL && parse_u64(key->min, &lo) != NUM_OK) ||
        (key->max != NULL && parse_u64(key->max, &hi) != NUM_OK) || hi > type_hi || lo > hi) {
        return bad_row(key, err, err_len, "bad range");
    }
    char lo_s[CS_NUM_TEXT];
    char hi_s[CS_NUM_TEXT];
    (void)snprintf(lo_s, sizeof lo_s, "%" PRIu64, lo);
    (void)snprintf(hi_s, sizeof hi_s, "%" PRIu64, hi);
    uint64_t v = 0;
    cs_num_status_t st = parse_u64(text, &v);
    if (st != NUM_OK) {
        return value_error(err, err_len, key->section, key->name, text, st, lo_s, hi_s, key->unit);
    }
    if (v < lo || v > hi) {
        return range_error(err, err_len, key->section, key->name, text, lo_s, hi_s, key->unit);
    }
    if (key->size == sizeof(uint32_t)) {
        uint32_t v32 = (uint32_t)v;
        memcpy(field, &v32, sizeof v32);
    } else {
        memcpy(field, &v, sizeof v);
    }
    return CS_OK;
}

static cs_status_t parse_double_field(const cs_node_key_info_t *key, const char *text, unsigned char *field, char *err,
                                      size_t err_len) {
    if (key->size != sizeof(double)) {
        return bad_row(key, err, err_len, "DOUBLE field is not a double");
    }
    double lo = -DBL_MAX;
    double hi = DBL_MAX;
    if ((key->min != NULL && parse_double(key->min, &lo) != NUM_OK) ||
        (key->max != NULL && parse_double(key->max, &hi) != NUM_OK) || !(lo <= hi)) {
        return bad_row(key, err, err_len, "bad range");
    }
    const char *lo_s = key->min != NULL ? key->min : "-inf";
    const char *hi_s = key->max != NULL ? key->max : "inf";
    double v = 0.0;
    cs_num_status_t st = parse_double(text, &v);
    if (st != NUM_OK) {
        return value_error(err, err_len, key->section, key->name, text, st, lo_s, hi_s, key->unit);
    }
    if (!(v >= lo && v <= hi)) {
        return range_error(err, err_len, key->section, key->name, text, lo_s, hi_s, key->unit);
    }
    memcpy(field, &v, sizeof v);
    return CS_OK;
}

static cs_status_t parse_choice_field(const cs_node_key_info_t *key, const char *text, unsigned char *field, char *err,
                                      size_t err_len) {
    if (key->size != sizeof(int) || key->choices == NULL || key->choices[0].name == NULL) {
        return bad_row(key, err, err_len, "CHOICE needs an int-sized field and at least one choice");
    }
    for (size_t i = 0; key->choices[i].name != NULL; i++) {
        if (strcmp(key->choices[i].name, text) == 0) {
            int v = key->choices[i].value;
            memcpy(field, &v, sizeof v);
            return CS_OK;
        }
    }
    if (text[0] == '\0') {
        msg_set(err, err_len, "%s.%s has no value (remove the line to keep the default)", key->section, key->name);
        return CS_E_PARAM;
    }
    char names[160];
    size_t used = 0;
    names[0] = '\0';
    for (size_t i = 0; key->choices[i].name != NULL && used < sizeof names; i++) {
        int n = snprintf(names + used, sizeof names - used, "%s%s", i > 0 ? ", " : "", key->choices[i].name);
        used = n < 0 ? sizeof names : used + (size_t)n;
    }
    msg_set(err, err_len, "%s.%s = '%s' is not one of: %s", key->section, key->name, show(text).s, names);
    return CS_E_PARAM;
}

static cs_status_t node_value_parse(const cs_node_key_info_t *key, const char *text, void *base, char *err,
                                    size_t err_len) {
    if (key == NULL || text == NULL || base == NULL || key->name == NULL || key->section == NULL) {
        msg_set(err, err_len, "internal: null argument");
        return CS_E_ARG;
    }
    unsigned char *field = (unsigned char *)base + key->offset;
    switch (key->type) {
    case CS_NODE_KEY_STRING: {
        size_t n = strlen(text);
        /* A string whose default is empty means "off" when empty (e.g. record_dir); others need a value. */
        if (n == 0 && (key->def == NULL || key->def[0] != '\0')) {
            msg_set(err, err_len, "%s.%s has no value (remove the line to keep the default)", key->section, key->name);
            return CS_E_PARAM;
        }
        if (key->size == 0 || n >= key->size) {
            msg_set(err, err_len, "%s.%s = '%s' is too long (at most %zu characters)", key->section, key->name,
                    show(text).s, key->size > 0 ? key->size - 1 : 0);
            return CS_E_PARAM;
        }
        if (strchr(text, '"') != NULL) {
            msg_set(err, err_len, "%s.%s = '%s' contains a '\"' (write strings without quotes)", key->section,
                    key->name, show(text).s);
            return CS_E_PARAM;
        }
        memset(field, 0, key->size);
        memcpy(field, text, n + 1); /* n < key->size (checked above): with its terminator */
        return CS_OK;
    }
    case CS_NODE_KEY_BOOL: {
        if (key->size != sizeof(bool)) {
            return bad_row(key, err, err_len, "BOOL field is not a bool");
        }
        bool v;
        if (strcmp(text, "true") == 0) {
            v = true;
        } else if (strcmp(text, "false") == 0) {
            v = false;
        } else {
            msg_set(err, err_len, "%s.%s = '%s' is not true or false", key->section, key->name, show(text).s);
            return CS_E_PARAM;
        }
        memcpy(field, &v, sizeof v);
        return CS_OK;
    }
    case CS_NODE_KEY_INT: return parse_int_field(key, text, field, err, err_len);
    case CS_NODE_KEY_UINT: return parse_uint_field(key, text, field, err, err_len);
    case CS_NODE_KEY_DOUBLE: return parse_double_field(key, text, field, err, err_len);
    case CS_NODE_KEY_CHOICE: return parse_choice_field(key, text, field, err, err_len);
    default: return bad_row(key, err, err_len, "unknown type");
    }
}

cs_status_t cs_node_key_parse(const cs_node_key_info_t *key, const char *text, void *base, char *err, size_t err_len) {
    msg_set(err, err_len, "%s", "");
    return node_value_parse(key, text, base, err, err_len);
}

void cs_node_config_default(cs_node_config_t *cfg) {
    if (cfg == NULL) {
        return;
    }
    memset(cfg, 0, sizeof *cfg);
    cs_params_default(&cfg->slam);
    for (size_t i = 0; i < N_NODE_KEYS; i++) {
        /* The defaults are ours, not file data; the unit test proves every one of them parses. */
        (void)node_value_parse(&k_node_keys[i], k_node_keys[i].def, cfg, NULL, 0);
    }
}

/* ---- names: sections, keys, suggestions ---------------------------------------------------------- */

static bool section_known(const char *section) {
    uint32_t n_core = 0;
    const cs_param_info_t *core = cs_params_table(&n_core);
    for (uint32_t i = 0; i < n_core; i++) {
        if (strcmp(core[i].section, section) == 0) {
            return true;
        }
    }
    for (size_t i = 0; i < N_NODE_KEYS; i++) {
        if (strcmp(k_node_keys[i].section, section) == 0) {
            return true;
        }
    }
    return false;
}

/* Levenshtein distance, for "did you mean". Long strings are never close to our names. */
static size_t edit_distance(const char *a, const char *b) {
    size_t la = strlen(a);
    size_t lb = strlen(b);
    if (la > CS_NAME_MAX || lb > CS_NAME_MAX) {
        return SIZE_MAX;
    }
    size_t row[CS_NAME_MAX + 1];
    for (size_t j = 0; j <= lb; j++) {
        row[j] = j;
    }
    for (size_t i = 1; i <= la; i++) {
        size_t diag = row[0];
        row[0] = i;
        for (size_t j = 1; j <= lb; j++) {
            size_t up = row[j];
            size_t best = diag + (a[i - 1] != b[j - 1] ? 1u : 0u);
            if (up + 1 < best) {
                best = up + 1;
            }
            if (row[j - 1] + 1 < best) {
                best = row[j - 1] + 1;
            }
            row[j] = best;
            diag = up;
        }
    }
    return row[lb];
}

static bool close_enough(const char *typed, size_t dist) {
    /* about one edit in three: "wheelbase" finds wheelbase_m, "can" does not find map */
    size_t limit = (strlen(typed) + 1) / 3;
    return dist <= (limit > 1 ? limit : 1);
}

typedef struct {
    const char *name;
    const char *section;
    size_t dist;
} cs_suggestion_t;

static void consider(cs_suggestion_t *best, const char *typed, const char *want_section, const char *name,
                     const char *section) {
    size_t d = edit_distance(typed, name);
    size_t typed_len = strlen(typed);
    if (typed_len >= 3 && strncmp(typed, name, typed_len) == 0) {
        d = 1; /* an abbreviation ("algo") is as good as a one-letter typo */
    }
    /* On a tie, a key of the section the user is in wins. */
    if (d < best->dist || (d == best->dist && best->section != NULL && strcmp(best->section, want_section) != 0 &&
                           strcmp(section, want_section) == 0)) {
        best->name = name;
        best->section = section;
        best->dist = d;
    }
}

static cs_suggestion_t suggest_key(const char *typed, const char *section) {
    cs_suggestion_t best = {NULL, NULL, SIZE_MAX};
    uint32_t n_core = 0;
    const cs_param_info_t *core = cs_params_table(&n_core);
    for (uint32_t i = 0; i < n_core; i++) {
        consider(&best, typed, section, core[i].name, core[i].section);
    }
    for (size_t i = 0; i < N_NODE_KEYS; i++) {
        consider(&best, typed, section, k_node_keys[i].name, k_node_keys[i].section);
    }
    if (best.name == NULL || !close_enough(typed, best.dist)) {
        best.name = NULL;
    }
    return best;
}

static const char *suggest_section(const char *typed) {
    const char *best = NULL;
    size_t best_d = SIZE_MAX;
    uint32_t n_core = 0;
    const cs_param_info_t *core = cs_params_table(&n_core);
    for (uint32_t i = 0; i < n_core; i++) {
        size_t d = edit_distance(typed, core[i].section);
        if (d < best_d) {
            best_d = d;
            best = core[i].section;
        }
    }
    for (size_t i = 0; i < N_NODE_KEYS; i++) {
        size_t d = edit_distance(typed, k_node_keys[i].section);
        if (d < best_d) {
            best_d = d;
            best = k_node_keys[i].section;
        }
    }
    return (best != NULL && close_enough(typed, best_d)) ? best : NULL;
}

/* ---- the load: a reader that feeds inih, a handler that applies pairs ----------------------------- */

typedef struct {
    const char *file; /* for messages */
    FILE *fp;         /* either fp ... */
    const char *text; /* ... or text */
    size_t pos;
    int read_errno;      /* errno of a failed read, 0 if none */
    int line;            /* lines handed to inih so far = the line inih is on */
    bool key_in_section; /* mirrors inih's "previous name": an indented line would continue it */
    char last_key[CS_SHOW_MAX + 4];
    cs_node_config_t cfg; /* defaults, then the file; copied out only on success */
    uint32_t n_core;
    const cs_param_info_t *core;
    int core_line[CS_CONFIG_MAX_ROWS]; /* line that set each row, 0 = not set */
    int node_line[CS_CONFIG_MAX_ROWS];
    bool failed;
    int err_line;
    char *err;
    size_t err_len;
} cs_load_t;

static void fail_at(cs_load_t *ld, int line, const char *fmt, ...) CS_PRINTF(3, 4);
static void fail_at(cs_load_t *ld, int line, const char *fmt, ...) {
    if (ld->failed) {
        return; /* the first error is the one to fix */
    }
    ld->failed = true;
    ld->err_line = line;
    if (ld->err == NULL || ld->err_len == 0) {
        return;
    }
    int n = line > 0 ? snprintf(ld->err, ld->err_len, "%s:%d: ", ld->file, line)
                     : snprintf(ld->err, ld->err_len, "%s: ", ld->file);
    if (n < 0 || (size_t)n >= ld->err_len) {
        return;
    }
    va_list ap;
    va_start(ap, fmt);
    (void)vsnprintf(ld->err + n, ld->err_len - (size_t)n, fmt, ap);
    va_end(ap);
}

static int next_char(cs_load_t *ld) {
    if (ld->fp != NULL) {
        errno = 0; /* so a failed read reports its own errno, not a stale one */
        int c = getc(ld->fp);
        if (c == EOF && ferror(ld->fp) && ld->read_errno == 0) {
            ld->read_errno = errno != 0 ? errno : EIO;
        }
        return c;
    }
    if (ld->text[ld->pos] == '\0') {
        return EOF;
    }
    return (unsigned char)ld->text[ld->pos++];
}

/* Looks at a whole line before inih does, for what inih would accept silently or misreport. */
static void classify_line(cs_load_t *ld, const char *line) {
    const char *p = line;
    if (ld->line == 1 && (unsigned char)p[0] == 0xEF && (unsigned char)p[1] == 0xBB && (unsigned char)p[2] == 0xBF) {
        p += 3; /* UTF-8 BOM, which inih skips too */
    }
    const char *s = p;
    while (isspace((unsigned char)*s)) {
        s++;
    }
    if (*s == '\0' || *s == ';' || *s == '#') {
        return; /* blank or comment */
    }
    if (s > p && ld->key_in_section) {
        fail_at(ld, ld->line,
                "indented line would continue the value of '%s' (values are one line; remove the "
                "indentation)",
                ld->last_key);
        return;
    }
    if (*s == '[') {
        const char *close = strchr(s + 1, ']');
        if (close == NULL) {
            fail_at(ld, ld->line, "section header '%s' has no closing ']'", show(s).s);
            return;
        }
        char name[CS_NAME_MAX + 1];
        size_t len = (size_t)(close - (s + 1));
        const char *after = close + 1;
        while (isspace((unsigned char)*after)) {
            after++;
        }
        if (*after != '\0' && *after != ';' && *after != '#') {
            fail_at(ld, ld->line, "unexpected text '%s' after the section header", show(after).s);
            return;
        }
        if (len > CS_NAME_MAX) {
            len = CS_NAME_MAX; /* too long to be one of ours: still unknown below */
        }
        memcpy(name, s + 1, len);
        name[len] = '\0';
        if (!section_known(name)) {
            const char *hint = suggest_section(name);
            if (hint != NULL) {
                fail_at(ld, ld->line, "unknown section [%s]; did you mean [%s]?", show(name).s, hint);
            } else {
                fail_at(ld, ld->line, "unknown section [%s]", show(name).s);
            }
            return;
        }
        ld->key_in_section = false;
        return;
    }
    if (strpbrk(s, "=:") == NULL) {
        fail_at(ld, ld->line, "'%s' is neither a [section], a key = value pair nor a comment", show(s).s);
    }
}

/* inih's fgets-style reader: one whole line per call (with its '\n', as fgets gives it), or NULL to
 * stop. A line that does not fit is an error here; fgets would hand inih the rest as a new line. */
static char *reader(char *buf, int num, void *stream) {
    cs_load_t *ld = stream;
    if (ld->failed || num < 4) {
        return NULL;
    }
    const size_t max_content = (size_t)num - 3; /* inih: room for '\r', '\n' and the NUL */
    size_t len = 0;
    int last = 0;
    int c = next_char(ld);
    if (c == EOF) {
        return NULL;
    }
    if (ld->line >= CS_CONFIG_MAX_LINES) {
        fail_at(ld, ld->line + 1, "file has more than %d lines", CS_CONFIG_MAX_LINES);
        return NULL;
    }
    ld->line++;
    for (; c != EOF && c != '\n'; c = next_char(ld)) {
        if (c == '\0') {
            fail_at(ld, ld->line, "NUL byte in line");
            return NULL;
        }
        if (len <= max_content) {
            buf[len] = (char)c;
        }
        len++;
        last = c;
    }
    size_t content = (len > 0 && last == '\r') ? len - 1 : len;
    if (content > max_content) {
        fail_at(ld, ld->line, "line is longer than %zu characters", max_content);
        return NULL;
    }
    buf[len] = '\0';
    classify_line(ld, buf);
    if (ld->failed) {
        return NULL;
    }
    if (c == '\n') {
        buf[len++] = '\n';
        buf[len] = '\0';
    }
    return buf;
}

static int apply_pair(cs_load_t *ld, const char *section, const char *name, const char *value) {
    const int line = ld->line;
    char msg[CS_CONFIG_ERR_LEN];

    /* Find the row by section and name; failing that, by name alone, to say where it belongs. */
    const cs_param_info_t *core = NULL;
    const cs_node_key_info_t *node = NULL;
    const char *home = NULL;
    for (uint32_t i = 0; i < ld->n_core; i++) {
        if (strcmp(ld->core[i].name, name) == 0) {
            if (strcmp(ld->core[i].section, section) == 0) {
                core = &ld->core[i];
            } else if (home == NULL) {
                home = ld->core[i].section;
            }
        }
    }
    for (size_t i = 0; core == NULL && i < N_NODE_KEYS; i++) {
        if (strcmp(k_node_keys[i].name, name) == 0) {
            if (strcmp(k_node_keys[i].section, section) == 0) {
                node = &k_node_keys[i];
            } else if (home == NULL) {
                home = k_node_keys[i].section;
            }
        }
    }
    if (core == NULL && node == NULL) {
        if (name[0] == '\0') {
            fail_at(ld, line, "missing key name before '='");
        } else if (section[0] == '\0' && home != NULL) {
            fail_at(ld, line, "key '%s' is outside any section; it belongs in [%s]", show(name).s, home);
        } else if (home != NULL) {
            fail_at(ld, line, "key '%s' belongs in section [%s], not [%s]", show(name).s, home, show(section).s);
        } else if (section[0] != '\0' && !section_known(section)) {
            fail_at(ld, line, "unknown section [%s]", show(section).s); /* the reader normally says so first */
        } else {
            cs_suggestion_t hint = suggest_key(name, section);
            char where[CS_SHOW_MAX + 32];
            if (section[0] == '\0') {
                (void)snprintf(where, sizeof where, "outside any section");
            } else {
                (void)snprintf(where, sizeof where, "in section [%s]", section);
            }
            if (hint.name == NULL) {
                fail_at(ld, line, "unknown key '%s' %s", show(name).s, where);
            } else if (strcmp(hint.section, section) == 0) {
                fail_at(ld, line, "unknown key '%s' %s; did you mean '%s'?", show(name).s, where, hint.name);
            } else {
                fail_at(ld, line, "unknown key '%s' %s; did you mean '%s' in [%s]?", show(name).s, where, hint.name,
                        hint.section);
            }
        }
        return 0;
    }

    int *seen = core != NULL ? &ld->core_line[core - ld->core] : &ld->node_line[node - k_node_keys];
    if (*seen != 0) {
        fail_at(ld, line, "duplicate key %s.%s (first set on line %d)", section, name, *seen);
        return 0;
    }
    *seen = line;

    cs_status_t st = core != NULL ? core_value_parse(core, value, &ld->cfg.slam, msg, sizeof msg)
                                  : node_value_parse(node, value, &ld->cfg, msg, sizeof msg);
    if (st != CS_OK) {
        fail_at(ld, line, "%s", msg);
        return 0;
    }
    return 1;
}

#if INI_HANDLER_LINENO
static int handler(void *user, const char *section, const char *name, const char *value, int lineno) {
    (void)lineno; /* the reader counts lines whatever the build */
#else
static int handler(void *user, const char *section, const char *name, const char *value) {
#endif
    cs_load_t *ld = user;
    if (ld->failed) {
        return 0;
    }
    if (name == NULL) {
        return 1; /* a library built to call us on each new section: the reader checked it */
    }
    (void)snprintf(ld->last_key, sizeof ld->last_key, "%s", show(name).s);
    ld->key_in_section = true;
    return apply_pair(ld, section != NULL ? section : "", name, value != NULL ? value : "");
}

static cs_status_t load(cs_load_t *ld, cs_node_config_t *out) {
    ld->core = cs_params_table(&ld->n_core);
    if (ld->n_core > CS_CONFIG_MAX_ROWS || N_NODE_KEYS > CS_CONFIG_MAX_ROWS) {
        fail_at(ld, 0, "internal: a parameter table has more than %d rows", CS_CONFIG_MAX_ROWS);
        return CS_E_ARG;
    }
    cs_node_config_default(&ld->cfg);

    int rc = ini_parse_stream(reader, ld, handler, ld);

    if (ld->read_errno != 0) {
        ld->failed = false; /* a read error explains everything after it */
        fail_at(ld, 0, "cannot read: %s", strerror(ld->read_errno));
        return CS_E_PARAM;
    }
    if (rc > 0 && (!ld->failed || rc < ld->err_line)) {
        /* A line inih rejected before any line we rejected: its own syntax rules. */
        ld->failed = false;
        fail_at(ld, rc, "syntax error (expected [section], key = value, or a comment)");
        return CS_E_PARAM;
    }
    if (rc < 0 && !ld->failed) {
        fail_at(ld, 0, "inih failed (%d)", rc); /* -2: its line buffer could not be allocated */
        return CS_E_PARAM;
    }
    if (ld->failed) {
        return CS_E_PARAM;
    }

    /* Cross-field rules, once every key is in. */
    const cs_param_info_t *bad = NULL;
    char msg[CS_CONFIG_ERR_LEN];
    if (cs_params_check(&ld->cfg.slam, &bad, msg, sizeof msg) != CS_OK) {
        int line = (bad != NULL) ? ld->core_line[bad - ld->core] : 0;
        fail_at(ld, line, "%s", msg);
        return CS_E_PARAM;
    }
    /* Rules between node keys go here when there are any. */

    *out = ld->cfg;
    return CS_OK;
}

static void load_init(cs_load_t *ld, const char *file, char *err, size_t err_len) {
    memset(ld, 0, sizeof *ld);
    ld->file = file;
    ld->err = err;
    ld->err_len = err_len;
    msg_set(err, err_len, "%s", "");
}

cs_status_t cs_config_load_file(const char *path, cs_node_config_t *out, char *err, size_t err_len) {
    cs_load_t ld;
    load_init(&ld, path != NULL ? path : "(null)", err, err_len);
    if (path == NULL || out == NULL) {
        fail_at(&ld, 0, "null argument");
        return CS_E_ARG;
    }
    errno = 0;
    ld.fp = fopen(path, "r");
    if (ld.fp == NULL) {
        fail_at(&ld, 0, "cannot open config file: %s", strerror(errno != 0 ? errno : ENOENT));
        return CS_E_PARAM;
    }
    cs_status_t st = load(&ld, out);
    (void)fclose(ld.fp);
    return st;
}

cs_status_t cs_config_load_string(const char *text, cs_node_config_t *out, char *err, size_t err_len) {
    cs_load_t ld;
    load_init(&ld, "<string>", err, err_len);
    if (text == NULL || out == NULL) {
        fail_at(&ld, 0, "null argument");
        return CS_E_ARG;
    }
    ld.text = text;
    return load(&ld, out);
}
