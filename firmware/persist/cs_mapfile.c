#define _POSIX_C_SOURCE 200809L
#include "cs_mapfile.h"

#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#define CSV_HEADER "id,tag,x,y,cov_xx,cov_xy,cov_yy,n_obs"
#define TRAILER_KEY "# crc32 = "
#define STAMP_MAX_US ((int64_t)1 << 62)

/* ---- CRC-32 -------------------------------------------------------------------------------------- */

static uint32_t crc_table_entry(uint32_t i) {
    uint32_t c = i;
    for (int k = 0; k < 8; k++) {
        c = (c & 1u) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
    }
    return c;
}

uint32_t cs_crc32(uint32_t crc, const void *data, size_t n) {
    /* The table is computed once into static storage; a constant function of its index, so two threads
     * racing on the first call write the same values. */
    static uint32_t table[256];
    static volatile int ready;
    if (!ready) {
        for (uint32_t i = 0; i < 256; i++) {
            table[i] = crc_table_entry(i);
        }
        ready = 1;
    }
    const unsigned char *p = data;
    crc = ~crc;
    for (size_t i = 0; i < n; i++) {
        crc = table[(crc ^ p[i]) & 0xFFu] ^ (crc >> 8);
    }
    return ~crc;
}

/* ---- names --------------------------------------------------------------------------------------- */

const char *cs_mapfile_status_str(cs_mapfile_status_t st) {
    switch (st) {
    case CS_MAPFILE_OK: return "ok";
    case CS_MAPFILE_E_EMPTY: return "empty";
    case CS_MAPFILE_E_MAGIC: return "not a map file";
    case CS_MAPFILE_E_VERSION: return "wrong format version";
    case CS_MAPFILE_E_TRUNCATED: return "truncated";
    case CS_MAPFILE_E_LINE: return "bad line";
    case CS_MAPFILE_E_SYNTAX: return "syntax";
    case CS_MAPFILE_E_RANGE: return "value out of range";
    case CS_MAPFILE_E_TOO_MANY: return "too many cones";
    case CS_MAPFILE_E_DUPLICATE: return "duplicate id";
    case CS_MAPFILE_E_COUNT: return "cone count";
    case CS_MAPFILE_E_CHECKSUM: return "checksum mismatch";
    case CS_MAPFILE_E_TRAILING: return "data after the trailer";
    case CS_MAPFILE_E_TOO_BIG: return "too big";
    case CS_MAPFILE_E_IO: return "i/o";
    case CS_MAPFILE_E_ARG: return "bad argument";
    }
    return "unknown";
}

const char *cs_mapfile_kind_name(cs_mapfile_kind_t kind) {
    switch (kind) {
    case CS_MAPFILE_KIND_MAP: return "map";
    case CS_MAPFILE_KIND_CHECKPOINT: return "checkpoint";
    case CS_MAPFILE_KIND_TRACK: return "track";
    }
    return "invalid";
}

static const char *algo_name(int a) {
    return a == CS_ALGO_FASTSLAM2 ? "fastslam2" : a == CS_ALGO_EKF ? "ekf" : "none";
}

/* ---- validity (shared by writer and reader, so what is written is what is read) ------------------ */

static bool finite(double v) {
    return v == v && v - v == 0.0;
}

static bool coord_ok(double v) {
    return finite(v) && fabs(v) <= CS_MAPFILE_MAX_COORD_M;
}

static bool var_ok(double v) {
    return finite(v) && v >= 0.0 && v <= CS_MAPFILE_MAX_VAR;
}

/* A 2x2 covariance: non-negative variances, |cov_xy| <= sqrt(xx yy) with a relative slack for rounding
 * (the filter symmetrises and clamps, but a product of two roundings can overshoot by an ulp or so). */
static bool cov2_ok(double xx, double xy, double yy) {
    return var_ok(xx) && var_ok(yy) && finite(xy) && xy * xy <= xx * yy * (1.0 + 1e-9) + 1e-300;
}

bool cs_mapfile_cone_valid(const cs_landmark_t *lm) {
    return lm != NULL && (int)lm->tag >= 0 && lm->tag < CS_TAG_COUNT && coord_ok(lm->x_m) && coord_ok(lm->y_m) &&
           cov2_ok(lm->cov_xx_m2, lm->cov_xy_m2, lm->cov_yy_m2);
}

static bool pose_valid(const cs_mapfile_t *m) {
    const double *c = m->pose_cov;
    return coord_ok(m->pose.x_m) && coord_ok(m->pose.y_m) && finite(m->pose.yaw_rad) && fabs(m->pose.yaw_rad) <= 4.0 &&
           var_ok(c[0]) && var_ok(c[3]) && var_ok(c[5]) && finite(c[1]) && finite(c[2]) && finite(c[4]) &&
           fabs(c[1]) <= CS_MAPFILE_MAX_VAR && fabs(c[2]) <= CS_MAPFILE_MAX_VAR && fabs(c[4]) <= CS_MAPFILE_MAX_VAR;
}

/* The calibration's doubles in file order, with their names. */
#define N_CALIB_D 10
#define N_CALIB_U 3
static const char *const k_calib_d_names[N_CALIB_D] = {
    "gyro_bias_radps",         "gyro_bias_sigma_radps",         "wheel_diff_scale", "wheel_diff_scale_sigma",
    "wheel_diff_offset_radpm", "wheel_diff_offset_sigma_radpm", "steer_offset_rad", "steer_offset_sigma_rad",
    "understeer_radpmps2",     "understeer_sigma_radpmps2",
};
static const char *const k_calib_u_names[N_CALIB_U] = {"n_standstill", "n_moving", "n_rejected"};

static double *calib_d(cs_calibration_t *c, int i) {
    double *const p[N_CALIB_D] = {
        &c->gyro_bias_radps,           &c->gyro_bias_sigma_radps,   &c->wheel_diff_scale,
        &c->wheel_diff_scale_sigma,    &c->wheel_diff_offset_radpm, &c->wheel_diff_offset_sigma_radpm,
        &c->steer_offset_rad,          &c->steer_offset_sigma_rad,  &c->understeer_radpmps2,
        &c->understeer_sigma_radpmps2,
    };
    return p[i];
}

static uint32_t *calib_u(cs_calibration_t *c, int i) {
    uint32_t *const p[N_CALIB_U] = {&c->n_standstill, &c->n_moving, &c->n_rejected};
    return p[i];
}

static bool calib_valid(const cs_calibration_t *cin) {
    cs_calibration_t c = *cin;
    for (int i = 0; i < N_CALIB_D; i++) {
        double v = *calib_d(&c, i);
        if (!finite(v) || fabs(v) > CS_MAPFILE_MAX_CALIB || ((i & 1) && v < 0.0)) {
            return false;
        }
    }
    return true;
}

/* ---- from the core ------------------------------------------------------------------------------- */

void cs_mapfile_from_slam(const cs_slam_t *slam, cs_mapfile_kind_t kind, cs_time_us_t stamp_us, cs_mapfile_t *out) {
    out->kind = kind;
    out->stamp_us = stamp_us;
    out->algorithm = (int)slam->algorithm;
    cs_backend_status_t b;
    if (cs_slam_backend_status(slam, &b) == CS_OK) {
        out->mode = b.mode;
        out->closures = b.closures_accepted;
        out->adoptions = b.adoptions;
    } else {
        out->mode = CS_MODE_MAPPING;
        out->closures = out->adoptions = 0;
    }
    cs_pose_estimate_t e;
    out->have_pose = cs_slam_get_pose(slam, &e) == CS_OK;
    if (out->have_pose) {
        out->pose = e.pose;
        out->pose_cov[0] = e.cov[0][0], out->pose_cov[1] = e.cov[0][1], out->pose_cov[2] = e.cov[0][2];
        out->pose_cov[3] = e.cov[1][1], out->pose_cov[4] = e.cov[1][2], out->pose_cov[5] = e.cov[2][2];
    }
    out->have_calibration = cs_slam_calibration(slam, &out->calibration) == CS_OK;
    out->n_cones = 0;
    out->n_skipped = 0;
    cs_map_iter_t it = {0};
    cs_landmark_t lm;
    while (out->n_cones < CS_MAPFILE_MAX_CONES && cs_slam_map_next(slam, &it, &lm)) {
        if (cs_mapfile_cone_valid(&lm)) {
            out->cones[out->n_cones++] = lm;
        } else {
            out->n_skipped++;
        }
    }
}

/* ---- writer -------------------------------------------------------------------------------------- */

typedef struct {
    char *buf;
    size_t cap, n;
    bool overflow;
} wbuf_t;

static void put(wbuf_t *w, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void put(wbuf_t *w, const char *fmt, ...) {
    if (w->overflow) {
        return;
    }
    va_list ap;
    va_start(ap, fmt);
    int k = vsnprintf(w->buf + w->n, w->cap - w->n, fmt, ap);
    va_end(ap);
    if (k < 0 || (size_t)k >= w->cap - w->n) {
        w->overflow = true;
        return;
    }
    w->n += (size_t)k;
}

size_t cs_mapfile_write(const cs_mapfile_t *m, char *buf, size_t cap) {
    if (m == NULL || buf == NULL || cap == 0) {
        return 0;
    }
    wbuf_t w = {buf, cap, 0, false};
    uint32_t n = 0;
    for (uint32_t i = 0; i < m->n_cones && i < CS_MAPFILE_MAX_CONES; i++) {
        n += cs_mapfile_cone_valid(&m->cones[i]);
    }
    put(&w, CS_MAPFILE_MAGIC "%u\n", CS_MAPFILE_VERSION);
    put(&w, "# kind = %s\n", cs_mapfile_kind_name(m->kind));
    put(&w, "# stamp_us = %" PRId64 "\n", m->stamp_us < 0 ? (int64_t)0 : m->stamp_us);
    put(&w, "# algorithm = %s\n", algo_name(m->algorithm));
    put(&w, "# mode = %s\n", cs_mode_name(m->mode));
    put(&w, "# closures = %u\n", m->closures);
    put(&w, "# adoptions = %u\n", m->adoptions);
    if (m->have_pose && pose_valid(m)) {
        put(&w, "# pose = %.17g %.17g %.17g\n", m->pose.x_m, m->pose.y_m, m->pose.yaw_rad);
        const double *c = m->pose_cov;
        put(&w, "# pose_cov = %.17g %.17g %.17g %.17g %.17g %.17g\n", c[0], c[1], c[2], c[3], c[4], c[5]);
    } else {
        put(&w, "# pose = none\n# pose_cov = none\n");
    }
    if (m->have_calibration && calib_valid(&m->calibration)) {
        put(&w, "# calibration = present\n");
        cs_calibration_t c = m->calibration;
        for (int i = 0; i < N_CALIB_D; i++) {
            put(&w, "# calib.%s = %.17g\n", k_calib_d_names[i], *calib_d(&c, i));
        }
        for (int i = 0; i < N_CALIB_U; i++) {
            put(&w, "# calib.%s = %u\n", k_calib_u_names[i], *calib_u(&c, i));
        }
    } else {
        put(&w, "# calibration = none\n");
    }
    put(&w, "# cones = %u\n", n);
    put(&w, CSV_HEADER "\n");
    for (uint32_t i = 0; i < m->n_cones && i < CS_MAPFILE_MAX_CONES; i++) {
        const cs_landmark_t *lm = &m->cones[i];
        if (cs_mapfile_cone_valid(lm)) {
            put(&w, "%u,%s,%.17g,%.17g,%.17g,%.17g,%.17g,%u\n", lm->id, cs_tag_name(lm->tag), lm->x_m, lm->y_m,
                lm->cov_xx_m2, lm->cov_xy_m2, lm->cov_yy_m2, lm->n_obs);
        }
    }
    if (w.overflow) {
        return 0;
    }
    uint32_t crc = cs_crc32(0, buf, w.n);
    put(&w, TRAILER_KEY "%08x\n", crc);
    return w.overflow ? 0 : w.n;
}

/* ---- reader -------------------------------------------------------------------------------------- */

typedef struct {
    const char *buf;
    size_t len, pos;
    uint32_t line;                     /* number of the line in cur */
    char cur[CS_MAPFILE_MAX_LINE + 1]; /* the current line, NUL-terminated, without its newline */
    size_t cur_len;
    size_t cur_start; /* offset of the current line in buf */
    cs_mapfile_error_t *err;
} rd_t;

/* A reader at the start of buf, with err cleared (a parser's first step). */
static void rd_open(rd_t *r, const char *buf, size_t len, cs_mapfile_error_t *err) {
    memset(r, 0, sizeof *r);
    r->buf = buf, r->len = len, r->err = err;
    if (err != NULL) {
        err->status = CS_MAPFILE_OK, err->line = 0, err->msg[0] = '\0';
    }
}

static cs_mapfile_status_t fail(rd_t *r, cs_mapfile_status_t st, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));
static cs_mapfile_status_t fail(rd_t *r, cs_mapfile_status_t st, const char *fmt, ...) {
    if (r->err != NULL) {
        r->err->status = st;
        r->err->line = r->line;
        va_list ap;
        va_start(ap, fmt);
        int k = 0;
        if (r->line > 0) {
            k = snprintf(r->err->msg, sizeof r->err->msg, "line %u: ", r->line);
        }
        if (k < 0 || (size_t)k >= sizeof r->err->msg) {
            k = 0;
        }
        (void)vsnprintf(r->err->msg + k, sizeof r->err->msg - (size_t)k, fmt, ap);
        va_end(ap);
    }
    return st;
}

/* The next line into r->cur. CS_MAPFILE_OK, or E_TRUNCATED at the end (no more bytes, or a last line
 * without its newline), or E_LINE. */
static cs_mapfile_status_t next_line(rd_t *r) {
    r->line++;
    r->cur_start = r->pos;
    if (r->pos >= r->len) {
        return fail(r, CS_MAPFILE_E_TRUNCATED, "the file ends before its checksum trailer");
    }
    size_t i = 0;
    while (r->pos + i < r->len) {
        char c = r->buf[r->pos + i];
        if (c == '\n') {
            break;
        }
        if (c == '\0' || c == '\r') {
            return fail(r, CS_MAPFILE_E_LINE, "%s byte at column %zu", c ? "CR" : "NUL", i + 1);
        }
        if (i + 1 >= CS_MAPFILE_MAX_LINE) {
            return fail(r, CS_MAPFILE_E_LINE, "longer than %u bytes", CS_MAPFILE_MAX_LINE - 1u);
        }
        r->cur[i] = c;
        i++;
    }
    if (r->pos + i >= r->len) {
        return fail(r, CS_MAPFILE_E_TRUNCATED, "the file ends inside a line (no newline)");
    }
    r->cur[i] = '\0';
    r->cur_len = i;
    r->pos += i + 1;
    return CS_MAPFILE_OK;
}

/* "# key = " prefix check; *value receives the text after it. */
static cs_mapfile_status_t header_key(rd_t *r, const char *key, const char **value) {
    char want[64];
    int k = snprintf(want, sizeof want, "# %s = ", key);
    if (k <= 0 || (size_t)k >= sizeof want) {
        return fail(r, CS_MAPFILE_E_ARG, "internal: key too long");
    }
    if (strncmp(r->cur, want, (size_t)k) != 0) {
        return fail(r, CS_MAPFILE_E_SYNTAX, "expected '# %s = ...'", key);
    }
    *value = r->cur + k;
    return CS_MAPFILE_OK;
}

/* Unsigned decimal integer, digits only, no sign, no leading zero except "0", at most max. */
static bool parse_uint(const char *s, size_t n, uint64_t max, uint64_t *out) {
    if (n == 0 || n > 20 || (n > 1 && s[0] == '0')) {
        return false;
    }
    uint64_t v = 0;
    for (size_t i = 0; i < n; i++) {
        if (s[i] < '0' || s[i] > '9') {
            return false;
        }
        uint64_t d = (uint64_t)(s[i] - '0');
        if (v > (max - d) / 10u) {
            return false;
        }
        v = v * 10u + d;
    }
    *out = v;
    return true;
}

/* A finite decimal number (what %.17g writes, or a plain decimal): [-+]digits[.digits][e[-+]digits],
 * parsed completely. No inf, nan, hex, spaces. */
static bool parse_double(const char *s, size_t n, double *out) {
    if (n == 0 || n > 40) {
        return false;
    }
    char tmp[48];
    size_t i = 0, digits = 0;
    if (s[i] == '-' || s[i] == '+') {
        i++;
    }
    while (i < n && s[i] >= '0' && s[i] <= '9') {
        i++, digits++;
    }
    if (i < n && s[i] == '.') {
        i++;
        while (i < n && s[i] >= '0' && s[i] <= '9') {
            i++, digits++;
        }
    }
    if (digits == 0) {
        return false;
    }
    if (i < n && (s[i] == 'e' || s[i] == 'E')) {
        i++;
        if (i < n && (s[i] == '-' || s[i] == '+')) {
            i++;
        }
        size_t ed = 0;
        while (i < n && s[i] >= '0' && s[i] <= '9') {
            i++, ed++;
        }
        if (ed == 0 || ed > 4) {
            return false;
        }
    }
    if (i != n) {
        return false;
    }
    memcpy(tmp, s, n);
    tmp[n] = '\0';
    char *end;
    errno = 0;
    double v = strtod(tmp, &end);
    if (end != tmp + n || !finite(v)) {
        return false;
    }
    *out = v;
    return true;
}

/* Splits text at sep into at most cap fields (pointers + lengths); returns the count, or cap + 1 when
 * there are more. */
static size_t split(const char *text, char sep, const char **f, size_t *fl, size_t cap) {
    size_t n = 0;
    const char *p = text;
    for (;;) {
        const char *q = strchr(p, sep);
        size_t l = q ? (size_t)(q - p) : strlen(p);
        if (n == cap) {
            return cap + 1;
        }
        f[n] = p, fl[n] = l, n++;
        if (q == NULL) {
            return n;
        }
        p = q + 1;
    }
}

static bool parse_doubles(const char *text, double *v, size_t count) {
    const char *f[8];
    size_t fl[8];
    if (count > 8 || split(text, ' ', f, fl, 8) != count) {
        return false;
    }
    for (size_t i = 0; i < count; i++) {
        if (!parse_double(f[i], fl[i], &v[i])) {
            return false;
        }
    }
    return true;
}

static bool parse_tag(const char *s, size_t n, cs_tag_t *out) {
    for (int t = 0; t < CS_TAG_COUNT; t++) {
        const char *name = cs_tag_name((cs_tag_t)t);
        if (strlen(name) == n && memcmp(name, s, n) == 0) {
            *out = (cs_tag_t)t;
            return true;
        }
    }
    return false;
}

static cs_mapfile_status_t header_u64(rd_t *r, const char *key, uint64_t max, uint64_t *out) {
    const char *v = ""; /* set by header_key when it returns OK */
    cs_mapfile_status_t st = header_key(r, key, &v);
    if (st != CS_MAPFILE_OK) {
        return st;
    }
    if (!parse_uint(v, strlen(v), max, out)) {
        return fail(r, CS_MAPFILE_E_RANGE, "%s = '%.40s': expected an integer in [0, %" PRIu64 "]", key, v, max);
    }
    return CS_MAPFILE_OK;
}

/* Reads a header line and checks its key; "next" reads the line first. */
#define NEXT() \
    do { \
        cs_mapfile_status_t st_ = next_line(r); \
        if (st_ != CS_MAPFILE_OK) return st_; \
    } while (0)
#define TRY(expr) \
    do { \
        cs_mapfile_status_t st_ = (expr); \
        if (st_ != CS_MAPFILE_OK) return st_; \
    } while (0)

/* A file's length: not empty, not more than a map or track file can be (what names which). */
static cs_mapfile_status_t check_length(rd_t *r, size_t len, const char *what) {
    if (len == 0) {
        return fail(r, CS_MAPFILE_E_EMPTY, "empty file");
    }
    if (len > CS_MAPFILE_MAX_BYTES) {
        return fail(r, CS_MAPFILE_E_TOO_BIG, "%zu bytes: more than a %s can be (%zu)", len, what,
                    (size_t)CS_MAPFILE_MAX_BYTES);
    }
    return CS_MAPFILE_OK;
}

/* The first line: the magic and a format version this node reads. */
static cs_mapfile_status_t parse_magic(rd_t *r) {
    NEXT();
    size_t ml = strlen(CS_MAPFILE_MAGIC);
    if (strncmp(r->cur, CS_MAPFILE_MAGIC, ml) != 0) {
        return fail(r, CS_MAPFILE_E_MAGIC, "not a coneslam map file (expected '%s%u')", CS_MAPFILE_MAGIC,
                    CS_MAPFILE_VERSION);
    }
    uint64_t ver;
    if (!parse_uint(r->cur + ml, strlen(r->cur + ml), UINT32_MAX, &ver)) {
        return fail(r, CS_MAPFILE_E_MAGIC, "bad version '%.20s'", r->cur + ml);
    }
    if (ver != CS_MAPFILE_VERSION) {
        return fail(r, CS_MAPFILE_E_VERSION, "format version %" PRIu64 "; this node reads version %u", ver,
                    CS_MAPFILE_VERSION);
    }
    return CS_MAPFILE_OK;
}

static cs_mapfile_status_t parse_kind(rd_t *r, cs_mapfile_t *m) {
    const char *v = ""; /* set by header_key when it returns OK */
    NEXT();
    TRY(header_key(r, "kind", &v));
    if (strcmp(v, "map") == 0) {
        m->kind = CS_MAPFILE_KIND_MAP;
    } else if (strcmp(v, "checkpoint") == 0) {
        m->kind = CS_MAPFILE_KIND_CHECKPOINT;
    } else {
        return fail(r, CS_MAPFILE_E_SYNTAX, "kind = '%.40s': expected map or checkpoint", v);
    }
    return CS_MAPFILE_OK;
}

static cs_mapfile_status_t parse_algorithm(rd_t *r, cs_mapfile_t *m) {
    const char *v = ""; /* set by header_key when it returns OK */
    NEXT();
    TRY(header_key(r, "algorithm", &v));
    if (strcmp(v, "fastslam2") == 0) {
        m->algorithm = CS_ALGO_FASTSLAM2;
    } else if (strcmp(v, "ekf") == 0) {
        m->algorithm = CS_ALGO_EKF;
    } else if (strcmp(v, "none") == 0) {
        m->algorithm = -1;
    } else {
        return fail(r, CS_MAPFILE_E_SYNTAX, "algorithm = '%.40s': expected fastslam2, ekf or none", v);
    }
    return CS_MAPFILE_OK;
}

static cs_mapfile_status_t parse_mode(rd_t *r, cs_mapfile_t *m) {
    const char *v = ""; /* set by header_key when it returns OK */
    NEXT();
    TRY(header_key(r, "mode", &v));
    bool mode_ok = false;
    /* Every mode the core names (cs_mode_name is "invalid" past the last one). */
    for (int k = 0; k < 16; k++) {
        const char *name = cs_mode_name((cs_mode_t)k);
        if (strcmp(name, "invalid") != 0 && strcmp(v, name) == 0) {
            m->mode = (cs_mode_t)k;
            mode_ok = true;
        }
    }
    if (!mode_ok) {
        return fail(r, CS_MAPFILE_E_SYNTAX, "mode = '%.40s': expected a mode of the core (MAPPING, CLOSING, ...)", v);
    }
    return CS_MAPFILE_OK;
}

/* "# pose = x y yaw" and "# pose_cov = ..." (both none, or both numbers in range). */
static cs_mapfile_status_t parse_pose(rd_t *r, cs_mapfile_t *m) {
    const char *v = ""; /* set by header_key when it returns OK */
    NEXT();
    TRY(header_key(r, "pose", &v));
    m->have_pose = strcmp(v, "none") != 0;
    if (m->have_pose) {
        double p[3];
        if (!parse_doubles(v, p, 3)) {
            return fail(r, CS_MAPFILE_E_RANGE, "pose: expected three numbers x_m y_m yaw_rad, or none");
        }
        m->pose = (cs_pose_t){p[0], p[1], p[2]};
    }
    NEXT();
    TRY(header_key(r, "pose_cov", &v));
    if (m->have_pose) {
        if (!parse_doubles(v, m->pose_cov, 6)) {
            return fail(r, CS_MAPFILE_E_RANGE, "pose_cov: expected six numbers xx xy xyaw yy yyaw yawyaw");
        }
        if (!pose_valid(m)) {
            return fail(r, CS_MAPFILE_E_RANGE, "pose or pose_cov out of range");
        }
    } else if (strcmp(v, "none") != 0) {
        return fail(r, CS_MAPFILE_E_SYNTAX, "pose_cov must be none when pose is none");
    } else {
        memset(&m->pose, 0, sizeof m->pose);
        memset(m->pose_cov, 0, sizeof m->pose_cov);
    }
    return CS_MAPFILE_OK;
}

/* The "# calib.<name> = ..." lines that follow "# calibration = present", in file order. */
static cs_mapfile_status_t parse_calib_values(rd_t *r, cs_calibration_t *c) {
    const char *v = ""; /* set by header_key when it returns OK */
    for (int i = 0; i < N_CALIB_D; i++) {
        char key[48];
        snprintf(key, sizeof key, "calib.%s", k_calib_d_names[i]);
        NEXT();
        TRY(header_key(r, key, &v));
        if (!parse_double(v, strlen(v), calib_d(c, i))) {
            return fail(r, CS_MAPFILE_E_RANGE, "%s = '%.40s': expected a finite number", key, v);
        }
    }
    for (int i = 0; i < N_CALIB_U; i++) {
        char key[48];
        uint64_t u = 0;
        snprintf(key, sizeof key, "calib.%s", k_calib_u_names[i]);
        NEXT();
        TRY(header_u64(r, key, UINT32_MAX, &u));
        *calib_u(c, i) = (uint32_t)u;
    }
    if (!calib_valid(c)) {
        return fail(r, CS_MAPFILE_E_RANGE, "calibration out of range (|value| <= %g, sigmas >= 0)",
                    CS_MAPFILE_MAX_CALIB);
    }
    return CS_MAPFILE_OK;
}

static cs_mapfile_status_t parse_calibration(rd_t *r, cs_mapfile_t *m) {
    const char *v = ""; /* set by header_key when it returns OK */
    NEXT();
    TRY(header_key(r, "calibration", &v));
    memset(&m->calibration, 0, sizeof m->calibration);
    if (strcmp(v, "present") == 0) {
        m->have_calibration = true;
        return parse_calib_values(r, &m->calibration);
    }
    if (strcmp(v, "none") == 0) {
        m->have_calibration = false;
        return CS_MAPFILE_OK;
    }
    return fail(r, CS_MAPFILE_E_SYNTAX, "calibration = '%.40s': expected present or none", v);
}

/* "# cones = N" within this node's capacity, then the CSV column header. */
static cs_mapfile_status_t parse_cone_count(rd_t *r, cs_mapfile_t *m) {
    uint64_t u = 0;
    NEXT();
    TRY(header_u64(r, "cones", UINT32_MAX, &u));
    if (u > CS_MAPFILE_MAX_CONES) {
        return fail(r, CS_MAPFILE_E_TOO_MANY, "cones = %" PRIu64 ": more than this node holds (%u)", u,
                    (unsigned)CS_MAPFILE_MAX_CONES);
    }
    m->n_cones = (uint32_t)u;
    NEXT();
    if (strcmp(r->cur, CSV_HEADER) != 0) {
        return fail(r, CS_MAPFILE_E_SYNTAX, "expected the column header '" CSV_HEADER "'");
    }
    return CS_MAPFILE_OK;
}

/* The header lines in their fixed order, each checked as it is read. */
static cs_mapfile_status_t parse_header(rd_t *r, cs_mapfile_t *m) {
    uint64_t u = 0; /* set by header_u64 when it returns OK */
    TRY(parse_magic(r));
    TRY(parse_kind(r, m));
    NEXT();
    TRY(header_u64(r, "stamp_us", (uint64_t)STAMP_MAX_US, &u));
    m->stamp_us = (int64_t)u;
    TRY(parse_algorithm(r, m));
    TRY(parse_mode(r, m));
    NEXT();
    TRY(header_u64(r, "closures", UINT32_MAX, &u));
    m->closures = (uint32_t)u;
    NEXT();
    TRY(header_u64(r, "adoptions", UINT32_MAX, &u));
    m->adoptions = (uint32_t)u;
    TRY(parse_pose(r, m));
    TRY(parse_calibration(r, m));
    return parse_cone_count(r, m);
}

static cs_mapfile_status_t parse_cone(rd_t *r, cs_landmark_t *lm) {
    const char *f[9];
    size_t fl[9];
    size_t n = split(r->cur, ',', f, fl, 8);
    if (n != 8) {
        return fail(r, CS_MAPFILE_E_SYNTAX, "expected 8 fields (" CSV_HEADER "), got %s%zu", n > 8 ? "more than " : "",
                    n > 8 ? (size_t)8 : n);
    }
    uint64_t u;
    memset(lm, 0, sizeof *lm);
    if (!parse_uint(f[0], fl[0], UINT32_MAX, &u)) {
        return fail(r, CS_MAPFILE_E_RANGE, "id: expected an integer in [0, 4294967295]");
    }
    lm->id = (uint32_t)u;
    if (!parse_tag(f[1], fl[1], &lm->tag)) {
        return fail(r, CS_MAPFILE_E_SYNTAX, "tag: expected blue, yellow, orange, big_orange or unknown");
    }
    double v[5];
    static const char *const names[5] = {"x", "y", "cov_xx", "cov_xy", "cov_yy"};
    for (int i = 0; i < 5; i++) {
        if (!parse_double(f[2 + i], fl[2 + i], &v[i])) {
            return fail(r, CS_MAPFILE_E_RANGE, "%s: expected a finite number", names[i]);
        }
    }
    if (!parse_uint(f[7], fl[7], UINT32_MAX, &u)) {
        return fail(r, CS_MAPFILE_E_RANGE, "n_obs: expected an integer in [0, 4294967295]");
    }
    lm->n_obs = (uint32_t)u;
    lm->x_m = v[0], lm->y_m = v[1], lm->cov_xx_m2 = v[2], lm->cov_xy_m2 = v[3], lm->cov_yy_m2 = v[4];
    lm->confirmed = true;
    if (!cs_mapfile_cone_valid(lm)) {
        return fail(r, CS_MAPFILE_E_RANGE,
                    "cone %u out of range (|x|, |y| <= %g m, variances in [0, %g], "
                    "covariance positive semi-definite)",
                    lm->id, CS_MAPFILE_MAX_COORD_M, CS_MAPFILE_MAX_VAR);
    }
    return CS_MAPFILE_OK;
}

static int cmp_u32(const void *a, const void *b) {
    uint32_t x = *(const uint32_t *)a, y = *(const uint32_t *)b;
    return x < y ? -1 : x > y;
}

/* Unique ids: sorted copy (qsort: start-up or the writer thread, never the core; the order of equal
 * keys does not matter here). */
static bool ids_unique(const cs_mapfile_t *m, uint32_t *dup) {
    static _Thread_local uint32_t ids[CS_MAPFILE_MAX_CONES];
    for (uint32_t i = 0; i < m->n_cones; i++) {
        ids[i] = m->cones[i].id;
    }
    qsort(ids, m->n_cones, sizeof ids[0], cmp_u32);
    for (uint32_t i = 1; i < m->n_cones; i++) {
        if (ids[i] == ids[i - 1]) {
            *dup = ids[i];
            return false;
        }
    }
    return true;
}

cs_mapfile_status_t cs_mapfile_parse(const char *buf, size_t len, bool verify_crc, cs_mapfile_t *out,
                                     cs_mapfile_error_t *err) {
    rd_t rd;
    rd_t *r = &rd;
    rd_open(r, buf, len, err);
    if (buf == NULL || out == NULL) {
        return fail(r, CS_MAPFILE_E_ARG, "null argument");
    }
    TRY(check_length(r, len, "map file"));
    memset(out, 0, offsetof(cs_mapfile_t, cones));
    TRY(parse_header(r, out));
    uint32_t declared = out->n_cones;
    uint32_t n = 0;
    for (;;) {
        NEXT();
        if (strncmp(r->cur, "#", 1) == 0) {
            break;
        }
        if (n >= declared) {
            return fail(r, declared >= CS_MAPFILE_MAX_CONES ? CS_MAPFILE_E_TOO_MANY : CS_MAPFILE_E_COUNT,
                        "more cone rows than the declared %u", declared);
        }
        TRY(parse_cone(r, &out->cones[n]));
        n++;
    }
    if (n != declared) {
        return fail(r, CS_MAPFILE_E_COUNT, "%u cone rows, the header declares %u", n, declared);
    }
    size_t tl = strlen(TRAILER_KEY);
    uint64_t crc;
    if (strncmp(r->cur, TRAILER_KEY, tl) != 0 || r->cur_len != tl + 8) {
        return fail(r, CS_MAPFILE_E_SYNTAX, "expected the trailer '" TRAILER_KEY "xxxxxxxx' (8 hex digits)");
    }
    crc = 0;
    for (size_t i = tl; i < tl + 8; i++) {
        char c = r->cur[i];
        int d = (c >= '0' && c <= '9') ? c - '0' : (c >= 'a' && c <= 'f') ? c - 'a' + 10 : -1;
        if (d < 0) {
            return fail(r, CS_MAPFILE_E_SYNTAX, "checksum: expected 8 lower-case hex digits");
        }
        crc = crc * 16u + (uint64_t)d;
    }
    if (r->pos != r->len) {
        return fail(r, CS_MAPFILE_E_TRAILING, "%zu bytes after the checksum trailer", r->len - r->pos);
    }
    uint32_t have = cs_crc32(0, buf, r->cur_start);
    if (verify_crc && have != (uint32_t)crc) {
        return fail(r, CS_MAPFILE_E_CHECKSUM, "checksum %08x, the body's is %08x: the file is corrupt", (uint32_t)crc,
                    have);
    }
    uint32_t dup;
    if (!ids_unique(out, &dup)) {
        r->line = 0;
        return fail(r, CS_MAPFILE_E_DUPLICATE, "cone id %u appears twice", dup);
    }
    return CS_MAPFILE_OK;
}

/* ---- track CSV ----------------------------------------------------------------------------------- */

/* The next line of a track into r->cur; unlike a map file's, a track's last line may lack its newline. */
static cs_mapfile_status_t track_next_line(rd_t *r) {
    cs_mapfile_status_t st = next_line(r);
    if (st != CS_MAPFILE_E_TRUNCATED) {
        return st;
    }
    /* A track's last line may lack its newline: take the rest as the line. */
    size_t rest = r->len - r->cur_start;
    if (rest == 0 || rest >= CS_MAPFILE_MAX_LINE || memchr(r->buf + r->cur_start, '\0', rest) != NULL) {
        return fail(r, CS_MAPFILE_E_LINE, "bad last line");
    }
    memcpy(r->cur, r->buf + r->cur_start, rest);
    r->cur[rest] = '\0';
    r->pos = r->len;
    return CS_MAPFILE_OK;
}

/* A cone row (tag, then v = x, y, direction, x_variance, y_variance, xy_covariance) appended to out;
 * the file's covariance is kept only when both its variances reach the floor. */
static cs_mapfile_status_t track_add_cone(rd_t *r, const char *tag, size_t tag_len, const double v[6],
                                          double var_floor_m2, cs_mapfile_t *out) {
    cs_landmark_t lm;
    memset(&lm, 0, sizeof lm);
    if (!parse_tag(tag, tag_len, &lm.tag)) {
        return fail(r, CS_MAPFILE_E_SYNTAX,
                    "tag: expected blue, yellow, orange, big_orange, unknown, car_start "
                    "or midpoint");
    }
    if (out->n_cones >= CS_MAPFILE_MAX_CONES) {
        return fail(r, CS_MAPFILE_E_TOO_MANY, "more cones than this node holds (%u)", (unsigned)CS_MAPFILE_MAX_CONES);
    }
    lm.id = out->n_cones;
    lm.x_m = v[0], lm.y_m = v[1];
    bool file_cov = v[3] >= var_floor_m2 && v[4] >= var_floor_m2;
    lm.cov_xx_m2 = file_cov ? v[3] : var_floor_m2;
    lm.cov_yy_m2 = file_cov ? v[4] : var_floor_m2;
    lm.cov_xy_m2 = file_cov ? v[5] : 0.0;
    lm.confirmed = true;
    if (!cs_mapfile_cone_valid(&lm)) {
        return fail(r, CS_MAPFILE_E_RANGE, "cone covariance out of range");
    }
    out->cones[out->n_cones++] = lm;
    return CS_MAPFILE_OK;
}

/* One line of a track in r->cur: blank lines, the header and midpoints are skipped, car_start sets the
 * pose, any other row is a cone. */
static cs_mapfile_status_t parse_track_row(rd_t *r, double var_floor_m2, cs_mapfile_t *out) {
    const char *f[8];
    size_t fl[8];
    if (r->cur[0] == '\0') {
        return CS_MAPFILE_OK;
    }
    size_t n = split(r->cur, ',', f, fl, 7);
    if (n >= 2 && fl[0] == 3 && memcmp(f[0], "tag", 3) == 0 && fl[1] == 1 && f[1][0] == 'x') {
        return CS_MAPFILE_OK; /* the header */
    }
    if (n < 3 || n > 7) {
        return fail(r, CS_MAPFILE_E_SYNTAX, "expected tag,x,y[,direction,x_variance,y_variance,xy_covariance]");
    }
    double v[6] = {0, 0, 0, 0, 0, 0};
    for (size_t i = 1; i < n; i++) {
        if (!parse_double(f[i], fl[i], &v[i - 1])) {
            return fail(r, CS_MAPFILE_E_RANGE, "field %zu: expected a finite number", i + 1);
        }
    }
    if (!coord_ok(v[0]) || !coord_ok(v[1]) || fabs(v[2]) > 100.0) {
        return fail(r, CS_MAPFILE_E_RANGE, "position or direction out of range");
    }
    if (fl[0] == 9 && memcmp(f[0], "car_start", 9) == 0) {
        if (out->have_pose) {
            return fail(r, CS_MAPFILE_E_SYNTAX, "a second car_start row");
        }
        out->have_pose = true;
        out->pose = (cs_pose_t){v[0], v[1], v[2]};
        return CS_MAPFILE_OK;
    }
    if (fl[0] == 8 && memcmp(f[0], "midpoint", 8) == 0) {
        return CS_MAPFILE_OK;
    }
    return track_add_cone(r, f[0], fl[0], v, var_floor_m2, out);
}

cs_mapfile_status_t cs_mapfile_parse_track_csv(const char *buf, size_t len, double var_floor_m2, cs_mapfile_t *out,
                                               cs_mapfile_error_t *err) {
    rd_t rd;
    rd_t *r = &rd;
    rd_open(r, buf, len, err);
    if (buf == NULL || out == NULL || !var_ok(var_floor_m2)) {
        return fail(r, CS_MAPFILE_E_ARG, "null argument or bad variance floor");
    }
    TRY(check_length(r, len, "track file"));
    memset(out, 0, offsetof(cs_mapfile_t, cones));
    out->kind = CS_MAPFILE_KIND_TRACK;
    out->algorithm = -1;
    out->mode = CS_MODE_MAPPING;
    while (r->pos < r->len) {
        TRY(track_next_line(r));
        TRY(parse_track_row(r, var_floor_m2, out));
    }
    if (out->n_cones == 0) {
        r->line = 0;
        return fail(r, CS_MAPFILE_E_COUNT, "no cones");
    }
    return CS_MAPFILE_OK;
}

/* ---- files --------------------------------------------------------------------------------------- */

cs_mapfile_status_t cs_mapfile_read_file(const char *path, char *buf, size_t cap, bool allow_track, double var_floor_m2,
                                         cs_mapfile_t *out, cs_mapfile_error_t *err) {
    rd_t rd;
    memset(&rd, 0, sizeof rd);
    rd.err = err;
    if (path == NULL || buf == NULL || cap == 0 || out == NULL) {
        return fail(&rd, CS_MAPFILE_E_ARG, "null argument");
    }
    int fd = open(path, O_RDONLY | O_CLOEXEC);
    if (fd < 0) {
        return fail(&rd, CS_MAPFILE_E_IO, "cannot open: %s", strerror(errno));
    }
    size_t n = 0;
    for (;;) {
        if (n == cap) {
            char extra;
            ssize_t k = read(fd, &extra, 1);
            close(fd);
            if (k > 0) {
                return fail(&rd, CS_MAPFILE_E_TOO_BIG, "more than %zu bytes", cap);
            }
            break;
        }
        ssize_t k = read(fd, buf + n, cap - n);
        if (k < 0) {
            if (errno == EINTR) {
                continue;
            }
            int e = errno;
            close(fd);
            return fail(&rd, CS_MAPFILE_E_IO, "cannot read: %s", strerror(e));
        }
        if (k == 0) {
            close(fd);
            break;
        }
        n += (size_t)k;
    }
    size_t ml = strlen(CS_MAPFILE_MAGIC);
    if (allow_track && !(n >= ml && memcmp(buf, CS_MAPFILE_MAGIC, ml) == 0)) {
        return cs_mapfile_parse_track_csv(buf, n, var_floor_m2, out, err);
    }
    return cs_mapfile_parse(buf, n, true, out, err);
}

static bool write_all(int fd, const char *buf, size_t n) {
    size_t done = 0;
    while (done < n) {
        ssize_t k = write(fd, buf + done, n - done);
        if (k < 0) {
            if (errno == EINTR) {
                continue;
            }
            return false;
        }
        done += (size_t)k;
    }
    return true;
}

bool cs_mapfile_write_atomic(const char *path, const char *buf, size_t n, char *err, size_t err_len) {
    char tmp[4096], dir[4096];
    if (snprintf(tmp, sizeof tmp, "%s.tmp", path) >= (int)sizeof tmp) {
        snprintf(err, err_len, "%s: path too long", path);
        return false;
    }
    snprintf(dir, sizeof dir, "%s", path);
    char *slash = strrchr(dir, '/');
    if (slash == NULL) {
        snprintf(dir, sizeof dir, ".");
    } else if (slash == dir) {
        dir[1] = '\0';
    } else {
        *slash = '\0';
    }
    int fd = open(tmp, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0640);
    if (fd < 0) {
        snprintf(err, err_len, "%s: cannot create: %s", tmp, strerror(errno));
        return false;
    }
    if (!write_all(fd, buf, n) || fsync(fd) != 0) {
        snprintf(err, err_len, "%s: cannot write: %s", tmp, strerror(errno));
        close(fd);
        unlink(tmp);
        return false;
    }
    if (close(fd) != 0) {
        snprintf(err, err_len, "%s: close: %s", tmp, strerror(errno));
        unlink(tmp);
        return false;
    }
    if (rename(tmp, path) != 0) {
        snprintf(err, err_len, "%s: cannot rename to %s: %s", tmp, path, strerror(errno));
        unlink(tmp);
        return false;
    }
    int dfd = open(dir, O_RDONLY | O_DIRECTORY | O_CLOEXEC);
    if (dfd < 0 || fsync(dfd) != 0) {
        snprintf(err, err_len, "%s: directory fsync: %s", dir, strerror(errno));
        if (dfd >= 0) close(dfd);
        return false;
    }
    close(dfd);
    return true;
}

cs_known_map_t cs_mapfile_known_map(const cs_mapfile_t *m, cs_pose_t hint, double hint_radius_m, double hint_yaw_rad,
                                    bool keep_mapping) {
    cs_known_map_t k;
    memset(&k, 0, sizeof k);
    k.cones = m->cones;
    k.n_cones = m->n_cones;
    k.calibration = m->have_calibration ? &m->calibration : NULL;
    k.pose_hint = hint;
    k.hint_radius_m = hint_radius_m;
    k.hint_yaw_rad = hint_yaw_rad;
    k.keep_mapping = keep_mapping;
    return k;
}
