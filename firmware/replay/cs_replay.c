#define _POSIX_C_SOURCE 200809L
#include "cs_replay.h"

#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>

#include "cs_json.h"

#define MAX_MESSAGES 20
#define JSON_NODES (4 * CS_REPLAY_MAX_CONES_PER_LINE + 64)

static cs_json_node_t g_nodes[JSON_NODES];

static void report(cs_replay_t *r, const char *fmt, ...) {
    if (r->messages < MAX_MESSAGES && r->log != NULL) {
        va_list ap;
        va_start(ap, fmt);
        fprintf(r->log, "coneslam-node: ");
        vfprintf(r->log, fmt, ap);
        fprintf(r->log, "\n");
        va_end(ap);
    } else if (r->messages == MAX_MESSAGES && r->log != NULL) {
        fprintf(r->log, "coneslam-node: (further input problems are counted, not printed)\n");
    }
    r->messages++;
}

static int hexval(char c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* The line's head, "(SECONDS) IFACE ": the stamp into out->stamp_us, *pos past the interface name and
 * the spaces after it. */
static bool can_line_head(const char *line, size_t len, size_t *pos, cs_replay_can_t *out, const char **why) {
    size_t i = 0;
    if (i >= len || line[i] != '(') {
        *why = "expected '(' and a time stamp";
        return false;
    }
    size_t ts = ++i;
    while (i < len && line[i] != ')') {
        i++;
    }
    if (i >= len || !cs_parse_seconds_us(line + ts, i - ts, &out->stamp_us)) {
        *why = "bad time stamp";
        return false;
    }
    i++;
    if (i >= len || line[i] != ' ') {
        *why = "expected ' ' after the time stamp";
        return false;
    }
    while (i < len && line[i] == ' ') {
        i++;
    }
    size_t iface = i;
    while (i < len && line[i] != ' ') {
        i++;
    }
    if (i == iface || i >= len) {
        *why = "expected an interface name and a frame";
        return false;
    }
    while (i < len && line[i] == ' ') {
        i++;
    }
    *pos = i;
    return true;
}

/* "ID#" from *pos: 3 hex digits (standard, <= 0x7FF) or 8 (extended, <= 0x1FFFFFFF); *pos past the '#'. */
static bool can_line_id(const char *line, size_t len, size_t *pos, uint32_t *id_out, bool *extended, const char **why) {
    size_t i = *pos;
    uint32_t id = 0;
    while (i < len && line[i] != '#') {
        int h = hexval(line[i]);
        if (h < 0) {
            *why = "bad CAN id";
            return false;
        }
        id = id * 16u + (uint32_t)h;
        i++;
    }
    size_t id_len = i - *pos;
    if (i >= len || (id_len != 3 && id_len != 8) || (id_len == 3 && id > 0x7FFu) || (id_len == 8 && id > 0x1FFFFFFFu)) {
        *why = "bad CAN id (3 hex digits standard, 8 extended)";
        return false;
    }
    *pos = i + 1; /* '#' */
    *id_out = id;
    *extended = id_len == 8;
    return true;
}

/* The data from pos: pairs of hex digits (at most 8 bytes) into out->data, *n of them, then spaces and
 * the direction flag python-can and candump write (R received, T transmitted), or nothing. */
static bool can_line_data(const char *line, size_t len, size_t i, cs_replay_can_t *out, uint8_t *n_out,
                          const char **why) {
    uint8_t n = 0;
    while (i + 1 < len && line[i] != ' ') {
        int hi = hexval(line[i]), lo = hexval(line[i + 1]);
        if (hi < 0 || lo < 0) {
            *why = "bad data byte";
            return false;
        }
        if (n == 8) {
            *why = "more than 8 data bytes";
            return false;
        }
        out->data[n++] = (uint8_t)(hi * 16 + lo);
        i += 2;
    }
    if (i < len && line[i] != ' ') {
        *why = "odd number of hex digits in the data";
        return false;
    }
    while (i < len && line[i] == ' ') {
        i++;
    }
    if (i < len && !(i + 1 == len && (line[i] == 'R' || line[i] == 'T'))) {
        *why = "unexpected text after the frame";
        return false;
    }
    *n_out = n;
    return true;
}

/* "(1702570000.123456) vcan0 525#1A001A00 R" - candump -L, optional trailing direction flag. */
bool cs_replay_parse_can_line(const char *line, size_t len, cs_replay_can_t *out, bool *skipped, const char **why) {
    *skipped = false;
    while (len > 0 && (line[len - 1] == '\n' || line[len - 1] == '\r' || line[len - 1] == ' ')) {
        len--;
    }
    size_t i;
    uint32_t id;
    bool extended;
    if (!can_line_head(line, len, &i, out, why) || !can_line_id(line, len, &i, &id, &extended, why)) {
        return false;
    }
    if (i < len && (line[i] == '#' || line[i] == 'R')) {
        *skipped = true; /* CAN FD ("##") or remote request: not a classic data frame */
        return true;
    }
    uint8_t n;
    if (!can_line_data(line, len, i, out, &n, why)) {
        return false;
    }
    out->id = id | (extended ? 0x80000000u : 0u);
    out->len = n;
    for (uint8_t k = n; k < 8; k++) {
        out->data[k] = 0;
    }
    return true;
}

static bool tag_of(const cs_json_doc_t *doc, int32_t node, cs_tag_t *tag) {
    static const char *names[] = {"unknown", "blue", "yellow", "orange", "big_orange"};
    for (int i = 0; i < 5; i++) {
        if (cs_json_str_eq(doc, node, names[i])) {
            *tag = (cs_tag_t)i;
            return true;
        }
    }
    return false;
}

bool cs_replay_parse_cones_line(const char *line, size_t len, cs_replay_frame_t *frame, cs_cone_obs_t *cones,
                                uint32_t cap, uint32_t *n, uint32_t *bad_entries, uint32_t *over_cap,
                                const char **why) {
    cs_json_doc_t doc;
    *n = 0;
    *bad_entries = 0;
    *over_cap = 0;
    if (!cs_json_parse(&doc, line, len, g_nodes, JSON_NODES)) {
        *why = doc.err;
        return false;
    }
    if (doc.nodes[0].type != CS_JSON_OBJECT) {
        *why = "a line must be a JSON object";
        return false;
    }
    int32_t t = cs_json_get(&doc, 0, "t");
    if (!cs_json_time_us(&doc, t, &frame->stamp_us)) {
        *why = "missing or bad \"t\" (seconds)";
        return false;
    }
    int32_t trx = cs_json_get(&doc, 0, "t_rx");
    frame->arrival_us = frame->stamp_us;
    if (trx >= 0 && !cs_json_time_us(&doc, trx, &frame->arrival_us)) {
        *why = "bad \"t_rx\" (seconds)";
        return false;
    }
    int32_t arr = cs_json_get(&doc, 0, "cones");
    if (arr < 0 || doc.nodes[arr].type != CS_JSON_ARRAY) {
        *why = "missing \"cones\" array";
        return false;
    }
    for (int32_t c = doc.nodes[arr].first_child; c >= 0; c = doc.nodes[c].next_sibling) {
        double x, y;
        cs_tag_t tag = CS_TAG_UNKNOWN;
        int32_t tn = cs_json_get(&doc, c, "tag");
        if (!cs_json_number(&doc, cs_json_get(&doc, c, "x"), &x) ||
            !cs_json_number(&doc, cs_json_get(&doc, c, "y"), &y) || (tn >= 0 && !tag_of(&doc, tn, &tag))) {
            (*bad_entries)++;
            continue;
        }
        if (*n == cap) {
            (*over_cap)++;
            continue;
        }
        cones[*n].x_m = x;
        cones[*n].y_m = y;
        cones[*n].tag = tag;
        (*n)++;
    }
    return true;
}

typedef struct {
    char *data;
    size_t len;
} text_t;

static bool read_file(const char *path, text_t *t) {
    FILE *f = fopen(path, "rb");
    if (f == NULL) {
        return false;
    }
    size_t cap = 1 << 16, len = 0;
    char *buf = malloc(cap + 1);
    while (buf != NULL) {
        size_t got = fread(buf + len, 1, cap - len, f);
        len += got;
        if (len < cap) {
            break;
        }
        cap *= 2;
        char *nb = realloc(buf, cap + 1);
        if (nb == NULL) {
            free(buf);
            buf = NULL;
        }
        buf = nb;
    }
    bool ok = buf != NULL && !ferror(f);
    fclose(f);
    if (!ok) {
        free(buf);
        return false;
    }
    buf[len] = 0;
    t->data = buf;
    t->len = len;
    return true;
}

/* Lines of a loaded file: the next one (without '\n' and trailing '\r' / spaces) and its 1-based number;
 * blank lines are skipped. False at the end. */
typedef struct {
    const text_t *t;
    size_t pos;
    uint64_t lineno;
} lines_t;

static bool next_line(lines_t *it, const char **line, size_t *len) {
    while (it->pos < it->t->len) {
        size_t end = it->pos;
        while (end < it->t->len && it->t->data[end] != '\n') {
            end++;
        }
        it->lineno++;
        *line = it->t->data + it->pos;
        *len = end - it->pos;
        it->pos = end + 1;
        while (*len > 0 && ((*line)[*len - 1] == '\r' || (*line)[*len - 1] == ' ')) {
            (*len)--;
        }
        if (*len > 0) {
            return true;
        }
    }
    return false;
}

static bool grow(void **p, uint32_t *cap, uint32_t need, size_t elem) {
    if (need <= *cap) {
        return true;
    }
    uint32_t nc = *cap ? *cap : 1024;
    while (nc < need) {
        nc *= 2;
    }
    void *np = realloc(*p, (size_t)nc * elem);
    if (np == NULL) {
        return false;
    }
    *p = np;
    *cap = nc;
    return true;
}

static bool load_can(cs_replay_t *r, const char *path, char *err, size_t err_len) {
    text_t t;
    if (!read_file(path, &t)) {
        snprintf(err, err_len, "%s: %s", path, strerror(errno));
        return false;
    }
    uint32_t cap = 0;
    lines_t it = {&t, 0, 0};
    const char *line;
    size_t len;
    while (next_line(&it, &line, &len)) {
        uint64_t lineno = it.lineno;
        r->counters.can_lines++;
        cs_replay_can_t f;
        bool skipped;
        const char *why = NULL;
        if (!cs_replay_parse_can_line(line, len, &f, &skipped, &why)) {
            r->counters.can_malformed++;
            report(r, "%s:%llu: malformed CAN line (%s): skipped", path, (unsigned long long)lineno, why);
            continue;
        }
        if (skipped) {
            r->counters.can_fd_or_remote++;
            continue;
        }
        if (r->n_can > 0 && f.stamp_us < r->can[r->n_can - 1].stamp_us) {
            r->counters.out_of_order++;
        }
        if (!grow((void **)&r->can, &cap, r->n_can + 1, sizeof *r->can)) {
            free(t.data);
            snprintf(err, err_len, "%s: out of memory", path);
            return false;
        }
        r->can[r->n_can++] = f;
    }
    free(t.data);
    return true;
}

static bool load_cones(cs_replay_t *r, const char *path, char *err, size_t err_len) {
    text_t t;
    if (!read_file(path, &t)) {
        snprintf(err, err_len, "%s: %s", path, strerror(errno));
        return false;
    }
    static cs_cone_obs_t line_cones[CS_REPLAY_MAX_CONES_PER_LINE];
    uint32_t fcap = 0, ccap = 0;
    lines_t it = {&t, 0, 0};
    const char *line;
    size_t len;
    while (next_line(&it, &line, &len)) {
        uint64_t lineno = it.lineno;
        r->counters.cones_lines++;
        cs_replay_frame_t fr;
        uint32_t n, bad, over;
        const char *why = NULL;
        if (!cs_replay_parse_cones_line(line, len, &fr, line_cones, CS_REPLAY_MAX_CONES_PER_LINE, &n, &bad, &over,
                                        &why)) {
            r->counters.cones_malformed++;
            report(r, "%s:%llu: malformed perception line (%s): skipped", path, (unsigned long long)lineno, why);
            continue;
        }
        if (bad > 0) {
            r->counters.cones_bad_entries += bad;
            report(r, "%s:%llu: %u cone entr%s without finite x/y or with an unknown tag: dropped", path,
                   (unsigned long long)lineno, bad, bad == 1 ? "y" : "ies");
        }
        if (over > 0) {
            r->counters.cones_over_line_cap += over;
            report(r, "%s:%llu: %u cones beyond %d per line: dropped", path, (unsigned long long)lineno, over,
                   CS_REPLAY_MAX_CONES_PER_LINE);
        }
        if (r->n_frames > 0 && fr.arrival_us < r->frames[r->n_frames - 1].arrival_us) {
            r->counters.out_of_order++;
        }
        if (!grow((void **)&r->frames, &fcap, r->n_frames + 1, sizeof *r->frames) ||
            !grow((void **)&r->cones, &ccap, r->n_cones + n + 1, sizeof *r->cones)) {
            free(t.data);
            snprintf(err, err_len, "%s: out of memory", path);
            return false;
        }
        fr.first_cone = r->n_cones;
        fr.n_cones = n;
        memcpy(r->cones + r->n_cones, line_cones, (size_t)n * sizeof *line_cones);
        r->n_cones += n;
        r->frames[r->n_frames++] = fr;
    }
    free(t.data);
    return true;
}

/* "x,y,yaw[,...]": three numbers, each ended by a comma, the line's end or its newline (strtod reports
 * what it could not convert, which sscanf would not). */
static bool parse_car_start(const char *s, double *x, double *y, double *yaw) {
    double *out[3] = {x, y, yaw};
    for (int i = 0; i < 3; i++) {
        char *end;
        *out[i] = strtod(s, &end);
        if (end == s || (*end != ',' && *end != '\0' && *end != '\n' && *end != '\r')) {
            return false;
        }
        s = *end == ',' ? end + 1 : end;
    }
    return true;
}

/* car_start from an EUFS track CSV: the row "car_start,x,y,direction,...". */
static void load_start(cs_replay_t *r, const char *path) {
    FILE *f = fopen(path, "r");
    if (f == NULL) {
        return;
    }
    char line[512];
    while (fgets(line, sizeof line, f) != NULL) {
        if (strncmp(line, "car_start,", 10) == 0) {
            double x, y, yaw;
            if (parse_car_start(line + 10, &x, &y, &yaw) && isfinite(x) && isfinite(y) && isfinite(yaw)) {
                r->start.x_m = x;
                r->start.y_m = y;
                r->start.yaw_rad = yaw;
                r->have_start = true;
            } else {
                report(r, "%s: bad car_start row: starting at the origin", path);
            }
            break;
        }
    }
    fclose(f);
}

static bool load_meta(const char *path, cs_params_t *params, char *err, size_t err_len) {
    text_t t;
    if (!read_file(path, &t)) {
        return true; /* optional */
    }
    static cs_json_node_t nodes[8192];
    cs_json_doc_t doc;
    bool ok = true;
    if (!cs_json_parse(&doc, t.data, t.len, nodes, 8192)) {
        snprintf(err, err_len, "%s: not valid JSON at byte %zu: %s", path, doc.err_offset, doc.err);
        ok = false;
    } else {
        int32_t veh = cs_json_get(&doc, 0, "vehicle");
        if (veh >= 0 && doc.nodes[veh].type != CS_JSON_OBJECT) {
            snprintf(err, err_len, "%s: \"vehicle\" must be an object", path);
            ok = false;
        }
        static const char *keys[] = {"wheel_radius_m", "wheelbase_m", "track_width_m"};
        for (int k = 0; ok && veh >= 0 && k < 3; k++) {
            int32_t n = cs_json_get(&doc, veh, keys[k]);
            if (n < 0) {
                continue;
            }
            const cs_param_info_t *info = cs_params_find(keys[k]);
            double v;
            if (!cs_json_number(&doc, n, &v)) {
                snprintf(err, err_len, "%s: vehicle.%s is not a number", path, keys[k]);
                ok = false;
            } else if (!(v >= info->min && v <= info->max)) {
                snprintf(err, err_len, "%s: vehicle.%s = %g is out of range [%g, %g] %s", path, keys[k], v, info->min,
                         info->max, info->unit);
                ok = false;
            } else {
                cs_params_set(params, info, v);
            }
        }
    }
    free(t.data);
    return ok;
}

bool cs_replay_load(cs_replay_t *r, const char *dir, cs_params_t *params, char *err, size_t err_len) {
    FILE *log = r->log;
    memset(r, 0, sizeof *r);
    r->log = log;
    char path[4096];
    snprintf(path, sizeof path, "%s/meta.json", dir);
    if (!load_meta(path, params, err, err_len)) {
        return false;
    }
    snprintf(path, sizeof path, "%s/can.log", dir);
    if (!load_can(r, path, err, err_len)) {
        return false;
    }
    snprintf(path, sizeof path, "%s/cones.jsonl", dir);
    if (!load_cones(r, path, err, err_len)) {
        cs_replay_free(r);
        return false;
    }
    snprintf(path, sizeof path, "%s/track.csv", dir);
    load_start(r, path);
    return true;
}

void cs_replay_free(cs_replay_t *r) {
    free(r->can);
    free(r->frames);
    free(r->cones);
    r->can = NULL;
    r->frames = NULL;
    r->cones = NULL;
}

/* Stable order by arrival: each file is usually in arrival order already; where it is not, an index
 * merge sort (stable, unlike qsort) restores it. */
static void sort_by_arrival(const int64_t *key, uint32_t *idx, uint32_t *tmp, uint32_t n) {
    for (uint32_t w = 1; w < n; w *= 2) {
        for (uint32_t lo = 0; lo < n; lo += 2 * w) {
            uint32_t mid = lo + w < n ? lo + w : n, hi = lo + 2 * w < n ? lo + 2 * w : n;
            uint32_t a = lo, b = mid, k = lo;
            while (a < mid && b < hi) {
                tmp[k++] = key[idx[b]] < key[idx[a]] ? idx[b++] : idx[a++];
            }
            while (a < mid)
                tmp[k++] = idx[a++];
            while (b < hi)
                tmp[k++] = idx[b++];
        }
        memcpy(idx, tmp, (size_t)n * sizeof *idx);
    }
}

void cs_replay_run(const cs_replay_t *r, const cs_replay_sink_t *sink) {
    uint32_t nc = r->n_can, nf = r->n_frames;
    int64_t *ck = calloc((size_t)nc + 1, sizeof *ck);
    int64_t *fk = calloc((size_t)nf + 1, sizeof *fk);
    uint32_t *ci = calloc((size_t)nc + 1, sizeof *ci);
    uint32_t *fi = calloc((size_t)nf + 1, sizeof *fi);
    uint32_t *tmp = calloc((size_t)(nc > nf ? nc : nf) + 1, sizeof *tmp);
    if (!ck || !fk || !ci || !fi || !tmp) {
        free(ck), free(fk), free(ci), free(fi), free(tmp);
        fprintf(stderr, "coneslam-node: out of memory ordering the replay\n");
        return;
    }
    for (uint32_t i = 0; i < nc; i++) {
        ck[i] = r->can[i].stamp_us;
        ci[i] = i;
    }
    for (uint32_t i = 0; i < nf; i++) {
        fk[i] = r->frames[i].arrival_us;
        fi[i] = i;
    }
    sort_by_arrival(ck, ci, tmp, nc);
    sort_by_arrival(fk, fi, tmp, nf);
    uint32_t a = 0, b = 0;
    while (a < nc || b < nf) {
        bool take_can = b >= nf || (a < nc && ck[ci[a]] <= fk[fi[b]]);
        if (take_can) {
            sink->can(sink->ctx, &r->can[ci[a++]]);
        } else {
            const cs_replay_frame_t *fr = &r->frames[fi[b++]];
            cs_frame_t f = {fr->stamp_us, fr->n_cones, r->cones + fr->first_cone};
            sink->frame(sink->ctx, &f, fr->arrival_us);
        }
    }
    free(ck), free(fk), free(ci), free(fi), free(tmp);
}
