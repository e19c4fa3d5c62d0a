/* The map file (firmware/persist/cs_mapfile.h): exact round trips, the full-capacity bound, every truncation
 * and 10^4 bit flips of a sample refused or read back equal, wrong versions, oversize inputs, each
 * body error with a valid checksum, track CSVs as start maps, the atomic write and the set-aside of an
 * unusable checkpoint, and the checkpoint writer thread. Prints the size and timings of a 1000-cone map. */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "cs_checkpoint.h"
#include "cs_latency.h"
#include "cs_mapfile.h"
#include "cs_test.h"

static uint64_t g_rng = 0x9E3779B97F4A7C15ull;
static uint64_t rnd(void) {
    g_rng ^= g_rng << 13;
    g_rng ^= g_rng >> 7;
    g_rng ^= g_rng << 17;
    return g_rng;
}
static double urand(void) {
    return (double)(rnd() >> 11) * (1.0 / 9007199254740992.0);
}

static cs_mapfile_t g_a, g_b;
static char g_buf[CS_MAPFILE_MAX_BYTES];
static char g_buf2[CS_MAPFILE_MAX_BYTES];

/* A map of n cones with values of every kind %.17g can print: long mantissas, tiny and big exponents,
 * negative zero, zero covariance. */
static void sample(cs_mapfile_t *m, uint32_t n, bool worst_case) {
    memset(m, 0, sizeof *m);
    m->kind = CS_MAPFILE_KIND_CHECKPOINT;
    m->stamp_us = 1702570012345678;
    m->algorithm = CS_ALGO_FASTSLAM2;
    m->mode = CS_MODE_LOCALISING;
    m->closures = 1;
    m->adoptions = 3;
    m->have_pose = true;
    m->pose = (cs_pose_t){12.345678901234567, -0.1, 3.0999999999999996};
    double pc[6] = {1e-4, -2.5e-6, 1e-7, 2e-4, 3e-8, 1e-6};
    memcpy(m->pose_cov, pc, sizeof pc);
    m->have_calibration = true;
    cs_calibration_t c = {1.2e-3, 3e-4, -0.012, 0.004, 1e-5, 2e-6, -0.003, 1e-4, 0.002, 5e-4, 120, 34567, 3};
    m->calibration = c;
    m->n_cones = n;
    for (uint32_t i = 0; i < n; i++) {
        cs_landmark_t *lm = &m->cones[i];
        lm->id = worst_case ? 4000000000u + i : i * 7u + 3u;
        lm->tag = worst_case ? CS_TAG_BIG_ORANGE : (cs_tag_t)(i % CS_TAG_COUNT);
        if (worst_case) {
            /* The longest %.17g: sign, 17 digits, exponent of three digits. */
            lm->x_m = -1.2345678901234567e-300 * (1.0 + (double)i * 1e-9);
            lm->y_m = -9.8765432109876543e-299;
            lm->cov_xx_m2 = 1.2345678901234567e-200;
            lm->cov_yy_m2 = 1.2345678901234567e-200;
            lm->cov_xy_m2 = -1.2345678901234567e-201;
            lm->n_obs = 4294967295u;
        } else {
            lm->x_m = (urand() - 0.5) * 400.0;
            lm->y_m = i == 0 ? -0.0 : (urand() - 0.5) * 400.0;
            lm->cov_xx_m2 = i == 1 ? 0.0 : urand() * 0.01 + 1e-300;
            lm->cov_yy_m2 = i == 1 ? 0.0 : urand() * 0.01;
            lm->cov_xy_m2 = i == 1 ? 0.0 : (urand() - 0.5) * 1e-4 * sqrt(lm->cov_xx_m2 * lm->cov_yy_m2) * 1e4 * 0.5;
            if (lm->cov_xy_m2 * lm->cov_xy_m2 > lm->cov_xx_m2 * lm->cov_yy_m2) lm->cov_xy_m2 = 0.0;
            lm->n_obs = (uint32_t)(rnd() % 1000u);
        }
        lm->confirmed = true;
    }
}

/* Bit-for-bit equality of what the file carries. */
static bool same(const cs_mapfile_t *a, const cs_mapfile_t *b) {
    if (a->kind != b->kind || a->stamp_us != b->stamp_us || a->algorithm != b->algorithm || a->mode != b->mode ||
        a->closures != b->closures || a->adoptions != b->adoptions || a->have_pose != b->have_pose ||
        a->have_calibration != b->have_calibration || a->n_cones != b->n_cones) {
        return false;
    }
    if (a->have_pose && (memcmp(&a->pose, &b->pose, sizeof a->pose) != 0 ||
                         memcmp(a->pose_cov, b->pose_cov, sizeof a->pose_cov) != 0)) {
        return false;
    }
    if (a->have_calibration && memcmp(&a->calibration, &b->calibration, sizeof a->calibration) != 0) {
        return false;
    }
    for (uint32_t i = 0; i < a->n_cones; i++) {
        const cs_landmark_t *x = &a->cones[i], *y = &b->cones[i];
        if (x->id != y->id || x->tag != y->tag || x->n_obs != y->n_obs || x->confirmed != y->confirmed ||
            memcmp(&x->x_m, &y->x_m, sizeof(double)) != 0 || memcmp(&x->y_m, &y->y_m, sizeof(double)) != 0 ||
            memcmp(&x->cov_xx_m2, &y->cov_xx_m2, sizeof(double)) != 0 ||
            memcmp(&x->cov_xy_m2, &y->cov_xy_m2, sizeof(double)) != 0 ||
            memcmp(&x->cov_yy_m2, &y->cov_yy_m2, sizeof(double)) != 0) {
            return false;
        }
    }
    return true;
}

static void round_trip_is_exact(void) {
    sample(&g_a, 300, false);
    size_t n = cs_mapfile_write(&g_a, g_buf, sizeof g_buf);
    CS_CHECK(n > 0);
    cs_mapfile_error_t e;
    CS_CHECK_EQ_INT(cs_mapfile_parse(g_buf, n, true, &g_b, &e), CS_MAPFILE_OK);
    CS_CHECK(same(&g_a, &g_b));
    /* Written again, the same bytes. */
    size_t n2 = cs_mapfile_write(&g_b, g_buf2, sizeof g_buf2);
    CS_CHECK(n2 == n && memcmp(g_buf, g_buf2, n) == 0);
    /* No pose, no calibration, an EKF map. */
    g_a.have_pose = false;
    g_a.have_calibration = false;
    g_a.algorithm = CS_ALGO_EKF;
    g_a.kind = CS_MAPFILE_KIND_MAP;
    n = cs_mapfile_write(&g_a, g_buf, sizeof g_buf);
    CS_CHECK_EQ_INT(cs_mapfile_parse(g_buf, n, true, &g_b, &e), CS_MAPFILE_OK);
    CS_CHECK(same(&g_a, &g_b));
    /* An empty map is a map. */
    g_a.n_cones = 0;
    n = cs_mapfile_write(&g_a, g_buf, sizeof g_buf);
    CS_CHECK_EQ_INT(cs_mapfile_parse(g_buf, n, true, &g_b, &e), CS_MAPFILE_OK);
    CS_CHECK_EQ_INT(g_b.n_cones, 0);
}

static void invalid_values_are_not_written(void) {
    sample(&g_a, 10, false);
    g_a.cones[3].x_m = NAN;
    g_a.cones[5].cov_xy_m2 = 1.0; /* not PSD */
    g_a.pose.yaw_rad = INFINITY;
    size_t n = cs_mapfile_write(&g_a, g_buf, sizeof g_buf);
    cs_mapfile_error_t e;
    CS_CHECK_EQ_INT(cs_mapfile_parse(g_buf, n, true, &g_b, &e), CS_MAPFILE_OK);
    CS_CHECK_EQ_INT(g_b.n_cones, 8);
    CS_CHECK(!g_b.have_pose);
    CS_CHECK(!cs_mapfile_cone_valid(&g_a.cones[3]));
}

static void full_capacity_fits_the_bound(void) {
    sample(&g_a, CS_MAPFILE_MAX_CONES, true);
    size_t n = cs_mapfile_write(&g_a, g_buf, sizeof g_buf);
    CS_CHECK(n > 0 && n <= CS_MAPFILE_MAX_BYTES);
    cs_mapfile_error_t e;
    CS_CHECK_EQ_INT(cs_mapfile_parse(g_buf, n, true, &g_b, &e), CS_MAPFILE_OK);
    CS_CHECK(same(&g_a, &g_b));
    printf("  full capacity: %u cones, worst-case values: %zu bytes (bound %zu)\n", (unsigned)CS_MAPFILE_MAX_CONES, n,
           (size_t)CS_MAPFILE_MAX_BYTES);
    /* A buffer one byte short: the writer says so (0), never writes past it. */
    g_buf2[n - 1] = 'Z';
    CS_CHECK_EQ_INT(cs_mapfile_write(&g_a, g_buf2, n), 0); /* n bytes and the NUL */
    CS_CHECK_EQ_INT(cs_mapfile_write(&g_a, g_buf2, n + 1), n);
}

/* Rewrites the trailer of buf[0..n) for its body (tests of body errors behind a valid checksum). */
static size_t fix_crc(char *buf, size_t n) {
    char *t = NULL;
    for (size_t i = n - 1; i > 0; i--) {
        if (buf[i - 1] == '\n' && strncmp(buf + i, "# crc32 = ", 10) == 0) {
            t = buf + i;
            break;
        }
    }
    if (t == NULL) {
        return n;
    }
    uint32_t crc = cs_crc32(0, buf, (size_t)(t - buf));
    int k = snprintf(t, 20, "# crc32 = %08x\n", crc);
    return (size_t)(t - buf) + (size_t)k;
}

/* Replaces the first occurrence of from by to in buf[0..n) (and fixes the checksum); returns the new
 * length, 0 when from is not there. */
static size_t edit(const char *src, size_t n, const char *from, const char *to, char *dst) {
    const char *p = strstr(src, from);
    if (p == NULL) {
        return 0;
    }
    size_t pre = (size_t)(p - src), fl = strlen(from), tl = strlen(to);
    memcpy(dst, src, pre);
    memcpy(dst + pre, to, tl);
    memcpy(dst + pre + tl, p + fl, n - pre - fl);
    size_t m = n - fl + tl;
    dst[m] = '\0';
    return fix_crc(dst, m);
}

static size_t g_sample_len;
static void make_sample_file(void) {
    g_rng = 12345;
    sample(&g_a, 40, false);
    g_sample_len = cs_mapfile_write(&g_a, g_buf, sizeof g_buf);
    g_buf[g_sample_len] = '\0';
}

static cs_mapfile_status_t parse_edit(const char *from, const char *to) {
    size_t m = edit(g_buf, g_sample_len, from, to, g_buf2);
    CS_CHECK(m > 0);
    cs_mapfile_error_t e;
    cs_mapfile_status_t st = cs_mapfile_parse(g_buf2, m, true, &g_b, &e);
    if (st != CS_MAPFILE_OK) {
        CS_CHECK(e.msg[0] != '\0');
    }
    return st;
}

static void every_truncation_is_refused(void) {
    make_sample_file();
    cs_mapfile_error_t e;
    uint32_t refused = 0;
    for (size_t k = 0; k < g_sample_len; k++) {
        cs_mapfile_status_t st = cs_mapfile_parse(g_buf, k, true, &g_b, &e);
        refused += st != CS_MAPFILE_OK;
        if (st == CS_MAPFILE_OK) {
            fprintf(stderr, "truncation at %zu accepted\n", k);
        }
    }
    CS_CHECK_EQ_INT(refused, g_sample_len);
    printf("  %zu truncations of a %zu-byte file: all refused\n", g_sample_len, g_sample_len);
}

static void bit_flips_are_refused_or_equal(void) {
    make_sample_file();
    memcpy(g_buf2, g_buf, g_sample_len);
    cs_mapfile_error_t e;
    uint32_t refused = 0, equal = 0, wrong = 0;
    uint32_t by_status[16] = {0};
    for (int i = 0; i < 10000; i++) {
        size_t pos = (size_t)(rnd() % g_sample_len);
        unsigned bit = (unsigned)(rnd() % 8u);
        g_buf2[pos] = (char)((unsigned char)g_buf2[pos] ^ (1u << bit));
        cs_mapfile_status_t st = cs_mapfile_parse(g_buf2, g_sample_len, true, &g_b, &e);
        if (st != CS_MAPFILE_OK) {
            refused++;
            by_status[(unsigned)(-(int)st) & 15u]++;
        } else if (same(&g_a, &g_b)) {
            equal++;
        } else {
            wrong++;
        }
        g_buf2[pos] = g_buf[pos];
    }
    CS_CHECK_EQ_INT(wrong, 0);
    CS_CHECK_EQ_INT(refused + equal, 10000);
    printf("  10^4 bit flips: %u refused (checksum %u, syntax %u, range %u, line %u, other %u), %u equal, %u wrong\n",
           refused, by_status[11], by_status[6], by_status[7], by_status[5],
           refused - by_status[11] - by_status[6] - by_status[7] - by_status[5], equal, wrong);
}

static void wrong_version_and_magic(void) {
    make_sample_file();
    CS_CHECK_EQ_INT(parse_edit("# coneslam-map v1\n", "# coneslam-map v2\n"), CS_MAPFILE_E_VERSION);
    CS_CHECK_EQ_INT(parse_edit("# coneslam-map v1\n", "# coneslam-map v0\n"), CS_MAPFILE_E_VERSION);
    CS_CHECK_EQ_INT(parse_edit("# coneslam-map v1\n", "# coneslam-map v10\n"), CS_MAPFILE_E_VERSION);
    CS_CHECK_EQ_INT(parse_edit("# coneslam-map v1\n", "# coneslam-map v\n"), CS_MAPFILE_E_MAGIC);
    CS_CHECK_EQ_INT(parse_edit("# coneslam-map v1\n", "id,tag,x,y\n"), CS_MAPFILE_E_MAGIC);
    cs_mapfile_error_t e;
    CS_CHECK_EQ_INT(cs_mapfile_parse(g_buf, 0, true, &g_b, &e), CS_MAPFILE_E_EMPTY);
}

static void oversize_is_refused(void) {
    make_sample_file();
    /* More cones declared than the node holds. */
    char want[64];
    snprintf(want, sizeof want, "# cones = %u\n", (unsigned)CS_MAPFILE_MAX_CONES + 1u);
    CS_CHECK_EQ_INT(parse_edit("# cones = 40\n", want), CS_MAPFILE_E_TOO_MANY);
    CS_CHECK_EQ_INT(parse_edit("# cones = 40\n", "# cones = 99999999999999999999999\n"), CS_MAPFILE_E_RANGE);
    /* More bytes than a map file can be. */
    static char big[CS_MAPFILE_MAX_BYTES + 2];
    memset(big, '#', sizeof big);
    cs_mapfile_error_t e;
    CS_CHECK_EQ_INT(cs_mapfile_parse(big, sizeof big, true, &g_b, &e), CS_MAPFILE_E_TOO_BIG);
    /* A line over the bound. */
    char longline[CS_MAPFILE_MAX_LINE + 40];
    memset(longline, '1', sizeof longline);
    memcpy(longline, "# kind = ", 9);
    longline[sizeof longline - 1] = '\0';
    CS_CHECK_EQ_INT(parse_edit("# kind = checkpoint", longline), CS_MAPFILE_E_LINE);
}

static void body_errors_behind_a_valid_checksum(void) {
    make_sample_file();
    char row[128];
    snprintf(row, sizeof row, "\n%u,", g_a.cones[1].id);
    char dup[128];
    snprintf(dup, sizeof dup, "\n%u,", g_a.cones[0].id);
    CS_CHECK_EQ_INT(parse_edit(row, dup), CS_MAPFILE_E_DUPLICATE);
    CS_CHECK_EQ_INT(parse_edit(",blue,", ",purple,"), CS_MAPFILE_E_SYNTAX);
    CS_CHECK_EQ_INT(parse_edit("# cones = 40\n", "# cones = 41\n"), CS_MAPFILE_E_COUNT);
    CS_CHECK_EQ_INT(parse_edit("# cones = 40\n", "# cones = 39\n"), CS_MAPFILE_E_COUNT);
    CS_CHECK_EQ_INT(parse_edit("# kind = checkpoint", "# kind = snapshot"), CS_MAPFILE_E_SYNTAX);
    CS_CHECK_EQ_INT(parse_edit("# mode = LOCALISING", "# mode = FLYING"), CS_MAPFILE_E_SYNTAX);
    CS_CHECK_EQ_INT(parse_edit("# stamp_us = 1702570012345678", "# stamp_us = -1"), CS_MAPFILE_E_RANGE);
    CS_CHECK_EQ_INT(parse_edit("# stamp_us = 1702570012345678", "# stamp_us = 01"), CS_MAPFILE_E_RANGE);
    CS_CHECK_EQ_INT(parse_edit("# closures = 1\n", "# closures = 4294967296\n"), CS_MAPFILE_E_RANGE);
    CS_CHECK_EQ_INT(parse_edit("# adoptions = 3\n", ""), CS_MAPFILE_E_SYNTAX);
    CS_CHECK_EQ_INT(parse_edit("# calib.n_moving", "# calib.n_mooving"), CS_MAPFILE_E_SYNTAX);
    CS_CHECK_EQ_INT(parse_edit("# pose = 12.345678901234567", "# pose = nan"), CS_MAPFILE_E_RANGE);
    CS_CHECK_EQ_INT(parse_edit("# pose = 12.345678901234567", "# pose = 0x1p3"), CS_MAPFILE_E_RANGE);
    CS_CHECK_EQ_INT(parse_edit("# pose = 12.345678901234567", "# pose =  12.345678901234567"), CS_MAPFILE_E_RANGE);
    CS_CHECK_EQ_INT(parse_edit("# pose = 12.345678901234567", "# pose = 1e999"), CS_MAPFILE_E_RANGE);
    CS_CHECK_EQ_INT(parse_edit("# pose = 12.345678901234567", "# pose = 2e6"), CS_MAPFILE_E_RANGE);
    CS_CHECK_EQ_INT(parse_edit("# calib.gyro_bias_sigma_radps = ", "# calib.gyro_bias_sigma_radps = -"),
                    CS_MAPFILE_E_RANGE);
    CS_CHECK_EQ_INT(parse_edit("id,tag,x,y,cov_xx,cov_xy,cov_yy,n_obs\n", "id,tag,x,y\n"), CS_MAPFILE_E_SYNTAX);
    /* Replace cone 0's row by a non-PSD one (same count). */
    const char *p = strstr(g_buf, "cov_yy,n_obs\n");
    CS_CHECK(p != NULL);
    if (p != NULL) {
        p += strlen("cov_yy,n_obs\n");
        const char *q = strchr(p, '\n');
        char orig[200];
        snprintf(orig, sizeof orig, "%.*s\n", (int)(q - p), p);
        CS_CHECK_EQ_INT(parse_edit(orig, "999999,blue,1,2,1,5,1,3\n"), CS_MAPFILE_E_RANGE);
        CS_CHECK_EQ_INT(parse_edit(orig, "999999,blue,1,2,-1,0,1,3\n"), CS_MAPFILE_E_RANGE);
        CS_CHECK_EQ_INT(parse_edit(orig, "999999,blue,inf,2,1,0,1,3\n"), CS_MAPFILE_E_RANGE);
        CS_CHECK_EQ_INT(parse_edit(orig, "999999,blue,1,2,1,0,1,3,\n"), CS_MAPFILE_E_SYNTAX);
        CS_CHECK_EQ_INT(parse_edit(orig, "999999,blue,1,2,1,0,1\n"), CS_MAPFILE_E_SYNTAX);
        CS_CHECK_EQ_INT(parse_edit(orig, "999999,blue,1,2,1,0,1,3,4\n"), CS_MAPFILE_E_SYNTAX);
        CS_CHECK_EQ_INT(parse_edit(orig, "999999,blue,1,2,1,0,1,3\r\n"), CS_MAPFILE_E_LINE);
        CS_CHECK_EQ_INT(parse_edit(orig, "999999,blue,1,2,1,0,1,-3\n"), CS_MAPFILE_E_RANGE);
        CS_CHECK_EQ_INT(parse_edit(orig, "999999,blue,1,2,1,0,1,3\n"), CS_MAPFILE_OK);
    }
    /* Bytes after the trailer; a trailer in upper case; a wrong checksum. */
    memcpy(g_buf2, g_buf, g_sample_len);
    memcpy(g_buf2 + g_sample_len, "x\n", 2);
    cs_mapfile_error_t e;
    CS_CHECK_EQ_INT(cs_mapfile_parse(g_buf2, g_sample_len + 2, true, &g_b, &e), CS_MAPFILE_E_TRAILING);
    memcpy(g_buf2, g_buf, g_sample_len);
    g_buf2[g_sample_len - 2] = g_buf2[g_sample_len - 2] == '0' ? '1' : '0';
    CS_CHECK_EQ_INT(cs_mapfile_parse(g_buf2, g_sample_len, true, &g_b, &e), CS_MAPFILE_E_CHECKSUM);
    CS_CHECK(strstr(e.msg, "checksum") != NULL);
    CS_CHECK_EQ_INT(cs_mapfile_parse(g_buf2, g_sample_len, false, &g_b, &e), CS_MAPFILE_OK);
}

static void crc_matches_zlib(void) {
    /* zlib.crc32(b"123456789") == 0xcbf43926, the standard check value. */
    CS_CHECK_EQ_INT(cs_crc32(0, "123456789", 9), 0xCBF43926u);
    CS_CHECK_EQ_INT(cs_crc32(cs_crc32(0, "1234", 4), "56789", 5), 0xCBF43926u);
}

static void track_csv_is_a_start_map(void) {
    cs_mapfile_error_t e;
    static char buf[CS_MAPFILE_MAX_BYTES];
    CS_CHECK_EQ_INT(cs_mapfile_read_file(CS_TRACKS_DIR "/skidpad.csv", buf, sizeof buf, true, 0.01, &g_b, &e),
                    CS_MAPFILE_OK);
    CS_CHECK(g_b.n_cones > 50);
    CS_CHECK(g_b.have_pose);
    CS_CHECK(!g_b.have_calibration);
    CS_CHECK_EQ_INT(g_b.kind, CS_MAPFILE_KIND_TRACK);
    CS_CHECK_NEAR(g_b.cones[0].cov_xx_m2, 0.01, 0.0);
    CS_CHECK_EQ_INT(cs_mapfile_read_file(CS_TRACKS_DIR "/acceleration.csv", buf, sizeof buf, true, 0.01, &g_b, &e),
                    CS_MAPFILE_OK);
    CS_CHECK(g_b.n_cones > 40 && g_b.have_pose);
    /* Not allowed where only map files go (a checkpoint). */
    CS_CHECK_EQ_INT(cs_mapfile_read_file(CS_TRACKS_DIR "/acceleration.csv", buf, sizeof buf, false, 0.01, &g_b, &e),
                    CS_MAPFILE_E_MAGIC);
    const char *bad = "tag,x,y\nblue,1,nan\n";
    CS_CHECK_EQ_INT(cs_mapfile_parse_track_csv(bad, strlen(bad), 0.01, &g_b, &e), CS_MAPFILE_E_RANGE);
    bad = "tag,x,y\nred,1,2\n";
    CS_CHECK_EQ_INT(cs_mapfile_parse_track_csv(bad, strlen(bad), 0.01, &g_b, &e), CS_MAPFILE_E_SYNTAX);
    bad = "tag,x,y\n";
    CS_CHECK_EQ_INT(cs_mapfile_parse_track_csv(bad, strlen(bad), 0.01, &g_b, &e), CS_MAPFILE_E_COUNT);
    const char *ok = "blue,1,2\nyellow,3,4";
    CS_CHECK_EQ_INT(cs_mapfile_parse_track_csv(ok, strlen(ok), 0.01, &g_b, &e), CS_MAPFILE_OK);
    CS_CHECK_EQ_INT(g_b.n_cones, 2);
    CS_CHECK(!g_b.have_pose);
}

static void tmpdir(char *out, size_t n) {
    snprintf(out, n, "/tmp/test_mapfile.%d", (int)getpid());
    mkdir(out, 0700);
}

static void atomic_write_and_set_aside(void) {
    char dir[256], path[512], aside[600];
    tmpdir(dir, sizeof dir);
    snprintf(path, sizeof path, "%s/checkpoint.map", dir);
    make_sample_file();
    char err[256];
    CS_CHECK(cs_mapfile_write_atomic(path, g_buf, g_sample_len, err, sizeof err));
    static char rbuf[CS_MAPFILE_MAX_BYTES];
    char msg[600];
    CS_CHECK_EQ_INT(cs_checkpoint_read(path, true, rbuf, sizeof rbuf, &g_b, msg, sizeof msg), CS_RESUME_OK);
    CS_CHECK(same(&g_a, &g_b));
    /* A truncated one is set aside (renamed .bad-1, then .bad-2), never deleted. */
    for (int k = 1; k <= 2; k++) {
        CS_CHECK(cs_mapfile_write_atomic(path, g_buf, g_sample_len / 2, err, sizeof err));
        CS_CHECK_EQ_INT(cs_checkpoint_read(path, true, rbuf, sizeof rbuf, &g_b, msg, sizeof msg), CS_RESUME_BAD);
        CS_CHECK(strstr(msg, "truncated") != NULL);
        if (k == 1) printf("  %s\n", msg);
        snprintf(aside, sizeof aside, "%s.bad-%d", path, k);
        CS_CHECK(access(aside, F_OK) == 0);
        CS_CHECK(access(path, F_OK) != 0);
    }
    for (int k = 1; k <= 2; k++) {
        snprintf(aside, sizeof aside, "%s.bad-%d", path, k);
        unlink(aside);
    }
    CS_CHECK_EQ_INT(cs_checkpoint_read(path, true, rbuf, sizeof rbuf, &g_b, msg, sizeof msg), CS_RESUME_NONE);
    /* A directory that is not there: a clear failure. */
    CS_CHECK(!cs_mapfile_write_atomic("/nonexistent-dir/x.map", g_buf, g_sample_len, err, sizeof err));
    CS_CHECK(strstr(err, "/nonexistent-dir") != NULL);
    rmdir(dir);
}

static cs_slam_t g_slam;
static cs_checkpoint_t g_ckpt;

/* The figures of a 1000-cone map: file size, the loop's snapshot (from a real core), the writer's
 * serialisation and its atomic write. */
static void thousand_cones_figures(void) {
    g_rng = 777;
    sample(&g_a, 1000, false);
    static char buf[CS_MAPFILE_MAX_BYTES];
    uint64_t best = UINT64_MAX, t0;
    size_t n = 0;
    for (int i = 0; i < 20; i++) {
        t0 = cs_monotonic_ns();
        n = cs_mapfile_write(&g_a, buf, sizeof buf);
        uint64_t dt = cs_monotonic_ns() - t0;
        best = dt < best ? dt : best;
    }
    uint64_t parse_best = UINT64_MAX;
    cs_mapfile_error_t e;
    for (int i = 0; i < 20; i++) {
        t0 = cs_monotonic_ns();
        CS_IGNORE(cs_mapfile_parse(buf, n, true, &g_b, &e));
        uint64_t dt = cs_monotonic_ns() - t0;
        parse_best = dt < parse_best ? dt : parse_best;
    }
    char dir[256], path[512], err[256];
    tmpdir(dir, sizeof dir);
    snprintf(path, sizeof path, "%s/figures.map", dir);
    uint64_t wmax = 0, wsum = 0;
    for (int i = 0; i < 10; i++) {
        t0 = cs_monotonic_ns();
        CS_CHECK(cs_mapfile_write_atomic(path, buf, n, err, sizeof err));
        uint64_t dt = cs_monotonic_ns() - t0;
        wsum += dt;
        wmax = dt > wmax ? dt : wmax;
    }
    unlink(path);
    rmdir(dir);
    printf("  1000 cones: %zu bytes; serialise %.0f us, parse %.0f us (best of 20); atomic write (fsync, rename, "
           "dir fsync) mean %.0f us, max %.0f us (10, %s)\n",
           n, (double)best / 1e3, (double)parse_best / 1e3, (double)wsum / 1e4, (double)wmax / 1e3, dir);
}

/* The writer thread: snapshots by stamp period, a checkpoint file that parses after close. */
static void checkpoint_thread_writes_by_stamp(void) {
    cs_params_t p;
    cs_params_default(&p);
    CS_CHECK_EQ_INT(cs_slam_init(&g_slam, CS_ALGO_EKF, &p, (cs_pose_t){1.0, 2.0, 0.5}, 1), CS_OK);
    char dir[256], err[256];
    tmpdir(dir, sizeof dir);
    CS_CHECK(cs_checkpoint_open(&g_ckpt, dir, 0.5, err, sizeof err));
    uint32_t handed = 0;
    for (int64_t t = 1000000; t <= 3000000; t += 100000) {
        handed += cs_checkpoint_frame(&g_ckpt, &g_slam, t);
    }
    CS_CHECK_EQ_INT(handed, 4); /* at 1.5, 2.0, 2.5, 3.0 s */
    cs_checkpoint_close(&g_ckpt);
    cs_checkpoint_stats_t s;
    s = g_ckpt.stats;
    CS_CHECK_EQ_INT(s.snapshots, 4);
    CS_CHECK_EQ_INT(s.written + s.superseded, 4);
    CS_CHECK_EQ_INT(s.failed, 0);
    CS_CHECK_EQ_INT(s.last_stamp_us, 3000000);
    char path[512], msg[600];
    snprintf(path, sizeof path, "%s/" CS_CHECKPOINT_NAME, dir);
    static char rbuf[CS_MAPFILE_MAX_BYTES];
    CS_CHECK_EQ_INT(cs_checkpoint_read(path, false, rbuf, sizeof rbuf, &g_b, msg, sizeof msg), CS_RESUME_OK);
    CS_CHECK_EQ_INT(g_b.stamp_us, 3000000);
    CS_CHECK_EQ_INT(g_b.kind, CS_MAPFILE_KIND_CHECKPOINT);
    CS_CHECK_EQ_INT(g_b.algorithm, CS_ALGO_EKF);
    unlink(path);
    rmdir(dir);
    /* A directory that cannot be made. */
    CS_CHECK(!cs_checkpoint_open(&g_ckpt, "/proc/no/such", 1.0, err, sizeof err));
}

#ifdef CS_TEST_THREAD_ONLY
/* test_checkpoint: the writer thread (threads spin under qemu-user, so the aarch64 run leaves it out). */
CS_TEST_MAIN(CS_CASE(checkpoint_thread_writes_by_stamp))
#else
CS_TEST_MAIN(CS_CASE(crc_matches_zlib), CS_CASE(round_trip_is_exact), CS_CASE(invalid_values_are_not_written),
             CS_CASE(full_capacity_fits_the_bound), CS_CASE(every_truncation_is_refused),
             CS_CASE(bit_flips_are_refused_or_equal), CS_CASE(wrong_version_and_magic), CS_CASE(oversize_is_refused),
             CS_CASE(body_errors_behind_a_valid_checksum), CS_CASE(track_csv_is_a_start_map),
             CS_CASE(atomic_write_and_set_aside), CS_CASE(thousand_cones_figures))
#endif
